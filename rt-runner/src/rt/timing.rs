//! Loop timing statistics: wake-up latency, execution time and period.
//!
//! [`TimingStats`] is filled on the real-time thread, so everything it needs is
//! allocated (and its pages touched) in [`TimingStats::new`]; recording is a
//! few adds and three histogram bucket increments. Reading it out
//! ([`TimingStats::summary`]) allocates and belongs after the loop or on
//! another thread's copy.

use std::fmt::Write as _;

use hdrhistogram::Histogram;
use serde::Serialize;

/// Largest value a histogram bucket tracks (1 s); larger values land in the
/// top bucket so recording never resizes, while min/max/mean stay exact.
pub const HISTOGRAM_MAX_NS: u64 = 1_000_000_000;
/// 3 significant digits: ≤ 0.1 % quantisation error, about 180 KiB per histogram.
const HISTOGRAM_SIGFIG: u8 = 3;

/// One timing figure: histogram for percentiles plus exact min/max/sum.
#[derive(Clone, Debug)]
struct Series {
    hist: Histogram<u64>,
    count: u64,
    sum_ns: u128,
    min_ns: u64,
    max_ns: u64,
}

impl Series {
    fn new() -> Self {
        let mut hist = Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, HISTOGRAM_SIGFIG)
            .expect("constant histogram bounds are valid");
        // The counts come from a zeroed allocation whose pages the kernel maps
        // lazily; writing them now moves those page faults out of the loop.
        hist.reset();
        Series {
            hist,
            count: 0,
            sum_ns: 0,
            min_ns: u64::MAX,
            max_ns: 0,
        }
    }

    #[inline]
    fn record(&mut self, value_ns: u64) {
        self.hist.saturating_record(value_ns);
        self.count += 1;
        self.sum_ns += u128::from(value_ns);
        self.min_ns = self.min_ns.min(value_ns);
        self.max_ns = self.max_ns.max(value_ns);
    }

    fn reset(&mut self) {
        self.hist.reset();
        self.count = 0;
        self.sum_ns = 0;
        self.min_ns = u64::MAX;
        self.max_ns = 0;
    }

    fn distribution(&self) -> Distribution {
        if self.count == 0 {
            return Distribution::default();
        }
        // hdrhistogram reports the top of a bucket; capping at the exact max
        // keeps p99.9 <= max when both fall in the same bucket.
        let q = |quantile: f64| self.hist.value_at_quantile(quantile).min(self.max_ns);
        Distribution {
            count: self.count,
            min_ns: self.min_ns,
            p50_ns: q(0.50),
            p90_ns: q(0.90),
            p99_ns: q(0.99),
            p999_ns: q(0.999),
            max_ns: self.max_ns,
            mean_ns: (self.sum_ns / u128::from(self.count)) as u64,
        }
    }
}

/// Per-cycle timing of the loop, preallocated, allocation-free to record into.
#[derive(Clone, Debug)]
pub struct TimingStats {
    latency: Series,
    exec: Series,
    period: Series,
    cycles: u64,
    overruns: u64,
    missed_cycles: u64,
    consecutive_overruns: u64,
    max_consecutive_overruns: u64,
    negative_latency_count: u64,
    most_negative_latency_ns: i64,
    last_latency_ns: i64,
}

impl Default for TimingStats {
    fn default() -> Self {
        Self::new()
    }
}

impl TimingStats {
    /// Allocates the three histograms (~0.5 MiB) and touches their pages.
    /// Create it after `mlockall` or at least before the loop starts.
    pub fn new() -> Self {
        TimingStats {
            latency: Series::new(),
            exec: Series::new(),
            period: Series::new(),
            cycles: 0,
            overruns: 0,
            missed_cycles: 0,
            consecutive_overruns: 0,
            max_consecutive_overruns: 0,
            negative_latency_count: 0,
            most_negative_latency_ns: 0,
            last_latency_ns: 0,
        }
    }

    /// Records one cycle; allocation-free.
    ///
    /// `latency_ns` is actual minus scheduled wake; a negative value (possible
    /// with deadline-yield pacing) is counted and recorded as 0. `exec_ns` is
    /// the cycle's own work time. `period_ns` is the time since the previous
    /// wake; pass 0 for the first cycle, which has none, and it is not
    /// recorded. `overrun` is the caller's verdict for this cycle (budget
    /// exceeded or cycles missed); runs of consecutive overruns are tracked.
    #[inline]
    pub fn record_cycle(&mut self, latency_ns: i64, exec_ns: u64, period_ns: u64, overrun: bool) {
        self.cycles += 1;
        self.last_latency_ns = latency_ns;
        if latency_ns < 0 {
            self.negative_latency_count += 1;
            self.most_negative_latency_ns = self.most_negative_latency_ns.min(latency_ns);
        }
        self.latency.record(latency_ns.max(0) as u64);
        self.exec.record(exec_ns);
        if period_ns > 0 {
            self.period.record(period_ns);
        }
        if overrun {
            self.overruns += 1;
            self.consecutive_overruns += 1;
            self.max_consecutive_overruns =
                self.max_consecutive_overruns.max(self.consecutive_overruns);
        } else {
            self.consecutive_overruns = 0;
        }
    }

    /// Adds grid points the pacer skipped (`Wake::missed`); allocation-free.
    #[inline]
    pub fn record_missed(&mut self, missed: u64) {
        self.missed_cycles += missed;
    }

    /// Cycles recorded so far.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Cycles flagged as overrun so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Grid points skipped so far.
    pub fn missed_cycles(&self) -> u64 {
        self.missed_cycles
    }

    /// Forgets everything recorded, keeping the allocations (e.g. after warm-up).
    pub fn reset(&mut self) {
        self.latency.reset();
        self.exec.reset();
        self.period.reset();
        self.cycles = 0;
        self.overruns = 0;
        self.missed_cycles = 0;
        self.consecutive_overruns = 0;
        self.max_consecutive_overruns = 0;
        self.negative_latency_count = 0;
        self.most_negative_latency_ns = 0;
        self.last_latency_ns = 0;
    }

    /// The wake-up latencies as (whole µs, count), ascending, truncated to the microsecond
    /// as cyclictest's `-h` histogram counts them (negative latencies as 0). Each histogram
    /// bucket goes by its lowest value, so a sample within the 3-digit resolution of a µs
    /// edge (64 ns at 100 µs) may land one µs low. Allocates: after the loop.
    pub fn latency_us_counts(&self) -> Vec<(u64, u64)> {
        let h = &self.latency.hist;
        let mut out: Vec<(u64, u64)> = Vec::new();
        for v in h.iter_recorded() {
            let us = h.lowest_equivalent(v.value_iterated_to()) / 1000;
            match out.last_mut() {
                Some((u, c)) if *u == us => *c += v.count_at_value(),
                _ => out.push((us, v.count_at_value())),
            }
        }
        out
    }

    /// Percentiles and counts of everything recorded; allocates, so not for the loop.
    pub fn summary(&self) -> TimingSummary {
        TimingSummary {
            cycles: self.cycles,
            overruns: self.overruns,
            missed_cycles: self.missed_cycles,
            max_consecutive_overruns: self.max_consecutive_overruns,
            negative_latency_count: self.negative_latency_count,
            most_negative_latency_ns: self.most_negative_latency_ns,
            last_latency_ns: self.last_latency_ns,
            latency: self.latency.distribution(),
            exec: self.exec.distribution(),
            period: self.period.distribution(),
        }
    }
}

/// Distribution of one figure, all in ns. Percentiles come from a 3-digit
/// HDR histogram (≤ 0.1 % high, capped at the exact max); min, max and mean
/// are exact. All zero when nothing was recorded.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Distribution {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample.
    pub min_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest sample.
    pub max_ns: u64,
    /// Mean, truncated to whole ns.
    pub mean_ns: u64,
}

/// Snapshot of [`TimingStats`], serialisable for JSON reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct TimingSummary {
    /// Cycles recorded.
    pub cycles: u64,
    /// Cycles flagged as overrun.
    pub overruns: u64,
    /// Grid points skipped by the pacer.
    pub missed_cycles: u64,
    /// Longest run of consecutive overrun cycles.
    pub max_consecutive_overruns: u64,
    /// Wakes before their grid point (recorded as 0 latency).
    pub negative_latency_count: u64,
    /// Most negative latency seen, 0 if none.
    pub most_negative_latency_ns: i64,
    /// Latency of the last cycle (cyclictest's `Act`).
    pub last_latency_ns: i64,
    /// Wake-up latency: actual minus scheduled wake, negatives clamped to 0.
    pub latency: Distribution,
    /// Execution time of the cycle body.
    pub exec: Distribution,
    /// Measured time between consecutive wakes.
    pub period: Distribution,
}

/// Whole µs truncated like cyclictest, which divides its ns difference by 1000.
fn us_trunc(ns: u64) -> u64 {
    ns / 1000
}

impl TimingSummary {
    /// One line in the format of `cyclictest -q`'s summary, latencies in whole
    /// µs truncated as cyclictest does, e.g.
    /// `T: 0 ( 8974) P:80 I:1000 C:   3000 Min:      4 Act:   69 Avg:   45 Max:    1377`.
    /// `thread` is cyclictest's thread index, `tid` the kernel thread id,
    /// `priority` the FIFO priority (0 for non-FIFO).
    pub fn cyclictest_line(
        &self,
        thread: usize,
        tid: i32,
        priority: i32,
        period_ns: u64,
    ) -> String {
        format!(
            "T:{thread:2} ({tid:5}) P:{priority:2} I:{} C:{:7} Min:{:7} Act:{:5} Avg:{:5} Max:{:8}",
            us_trunc(period_ns),
            self.cycles,
            us_trunc(self.latency.min_ns),
            us_trunc(self.last_latency_ns.max(0) as u64),
            us_trunc(self.latency.mean_ns),
            us_trunc(self.latency.max_ns),
        )
    }

    /// Percentile table in µs (one decimal) for latency, execution time and
    /// period, plus the counters; several lines, each starting with `#`.
    pub fn percentile_table(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# {:<10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "(us)", "count", "min", "p50", "p90", "p99", "p99.9", "max", "mean"
        );
        let us = |ns: u64| ns as f64 / 1000.0;
        for (name, d) in [
            ("latency", &self.latency),
            ("exec", &self.exec),
            ("period", &self.period),
        ] {
            let _ = writeln!(
                out,
                "# {:<10} {:>9} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
                name,
                d.count,
                us(d.min_ns),
                us(d.p50_ns),
                us(d.p90_ns),
                us(d.p99_ns),
                us(d.p999_ns),
                us(d.max_ns),
                us(d.mean_ns)
            );
        }
        let _ = write!(
            out,
            "# cycles {} overruns {} (max {} in a row) missed {} early-wakes {} (min {:.1} us)",
            self.cycles,
            self.overruns,
            self.max_consecutive_overruns,
            self.missed_cycles,
            self.negative_latency_count,
            self.most_negative_latency_ns as f64 / 1000.0
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_one_to_a_thousand() {
        let mut stats = TimingStats::new();
        // Latency 1..=1000 ns: below 2048 the 3-digit histogram is exact, so
        // the k-th percentile of n = 1000 samples is the ceil(k/100 * n)-th value.
        for v in 1..=1000u64 {
            stats.record_cycle(v as i64, 10 * v, 1_000_000, false);
        }
        let s = stats.summary();
        assert_eq!(s.cycles, 1000);
        assert_eq!(s.latency.count, 1000);
        assert_eq!(s.latency.min_ns, 1);
        assert_eq!(s.latency.p50_ns, 500);
        assert_eq!(s.latency.p90_ns, 900);
        assert_eq!(s.latency.p99_ns, 990);
        assert_eq!(s.latency.p999_ns, 999);
        assert_eq!(s.latency.max_ns, 1000);
        // (1 + 1000) / 2 = 500.5, truncated.
        assert_eq!(s.latency.mean_ns, 500);
        // Exec 10..=10000 in steps of 10: exact min/max/mean = 10, 10000, 5005.
        assert_eq!(s.exec.min_ns, 10);
        assert_eq!(s.exec.max_ns, 10_000);
        assert_eq!(s.exec.mean_ns, 5005);
        assert_eq!(s.period.min_ns, 1_000_000);
        assert_eq!(s.period.max_ns, 1_000_000);
    }

    #[test]
    fn percentiles_above_the_exact_range_stay_within_a_tenth_of_a_percent() {
        let mut stats = TimingStats::new();
        // 99 samples at 50 µs and one at 800 µs: p50 = p90 = p99 ≈ 50 µs,
        // p99.9 = max = 800 µs.
        for _ in 0..99 {
            stats.record_cycle(50_000, 0, 0, false);
        }
        stats.record_cycle(800_000, 0, 0, false);
        let s = stats.summary();
        for p in [s.latency.p50_ns, s.latency.p90_ns, s.latency.p99_ns] {
            assert!((50_000..=50_050).contains(&p), "{p}");
        }
        assert_eq!(s.latency.p999_ns, 800_000);
        assert_eq!(s.latency.max_ns, 800_000);
        // (99 * 50 000 + 800 000) / 100.
        assert_eq!(s.latency.mean_ns, 57_500);
        // Period 0 means "no previous wake" and is not a sample.
        assert_eq!(s.period.count, 0);
    }

    #[test]
    fn negative_latency_is_counted_and_clamped() {
        let mut stats = TimingStats::new();
        stats.record_cycle(-300, 1, 0, false);
        stats.record_cycle(-1200, 1, 0, false);
        stats.record_cycle(4000, 1, 0, false);
        let s = stats.summary();
        assert_eq!(s.negative_latency_count, 2);
        assert_eq!(s.most_negative_latency_ns, -1200);
        assert_eq!(s.latency.min_ns, 0);
        assert_eq!(s.latency.max_ns, 4000);
        // Mean of the clamped samples (0 + 0 + 4000) / 3.
        assert_eq!(s.latency.mean_ns, 1333);
        assert_eq!(s.last_latency_ns, 4000);
    }

    #[test]
    fn values_beyond_the_histogram_saturate_but_keep_exact_max() {
        let mut stats = TimingStats::new();
        stats.record_cycle(5_000_000_000, 0, 0, false);
        let s = stats.summary();
        assert_eq!(s.latency.max_ns, 5_000_000_000);
        assert!(s.latency.p99_ns >= HISTOGRAM_MAX_NS);
    }

    #[test]
    fn overrun_runs_and_missed_cycles() {
        let mut stats = TimingStats::new();
        for overrun in [true, true, false, true, true, true, false, true] {
            stats.record_cycle(0, 0, 0, overrun);
        }
        stats.record_missed(2);
        stats.record_missed(3);
        let s = stats.summary();
        assert_eq!(s.overruns, 6);
        assert_eq!(s.max_consecutive_overruns, 3);
        assert_eq!(s.missed_cycles, 5);
        stats.reset();
        assert_eq!(stats.summary(), TimingSummary::default());
    }

    #[test]
    fn cyclictest_line_matches_its_column_layout() {
        let mut stats = TimingStats::new();
        stats.record_cycle(4_900, 0, 0, false);
        stats.record_cycle(1_377_999, 0, 1_000_000, false);
        stats.record_cycle(69_400, 0, 1_000_000, false);
        let line = stats.summary().cyclictest_line(0, 8974, 80, 1_000_000);
        // Mean = (4900 + 1377999 + 69400) / 3 = 484099 ns -> 484 µs.
        assert_eq!(
            line,
            "T: 0 ( 8974) P:80 I:1000 C:      3 Min:      4 Act:   69 Avg:  484 Max:    1377"
        );
        let table = stats.summary().percentile_table();
        assert!(table.lines().all(|l| l.starts_with('#')));
        assert!(table.contains("latency"));
    }
}
