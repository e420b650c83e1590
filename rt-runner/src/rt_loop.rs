//! The real-time loop: [`RtLoop`] owns the bench, the timing statistics and the log
//! sink, and [`run_loop`] paces it cycle by cycle until the bench is safe.
//!
//! Each cycle on the loop thread is read → update → write → plant step → log hand-off,
//! with no allocation, lock or blocking I/O in steady state (see `tests/no_alloc.rs`).

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;

use plant::RideMetrics;

use crate::bench::{Bench, BenchCounters, BenchPhase, SafeReason, Trip};
use crate::config::{BenchConfig, LogErrorAction, OverrunName};
use crate::live::tune::TuneReader;
use crate::log::mcap::LogSink;
use crate::log::record::{FaultRecord, LogMessage, TimingRecord};
use crate::rt::timing::{TimingStats, TimingSummary};
use crate::rt::{
    monotonic_now_ns, CyclePacer, RtObtained, TimingGuard, TimingGuardSummary, TimingLimits, Wake,
    WakeMode,
};
use crate::transport::{ActuatorLink, ControllerLink, LinkStats};

/// Live figures the main thread shows on the progress line.
#[derive(Debug, Default)]
pub struct LiveStats {
    /// Cycles done.
    pub cycles: AtomicU64,
    /// Overruns so far.
    pub overruns: AtomicU64,
    /// Worst wake-up latency so far, ns.
    pub worst_latency_ns: AtomicI64,
}

/// The state the real-time thread owns: bench, pacer, statistics and log sink.
pub struct RtLoop<A: ActuatorLink, C: ControllerLink> {
    /// The closed loop.
    pub bench: Bench<A, C>,
    stats: TimingStats,
    sink: Option<LogSink>,
    live: Arc<LiveStats>,
    period_ns: u64,
    run_cycles: u64,
    overrun_abort_after: Option<u32>,
    consecutive_overruns: u32,
    prev_wake_ns: Option<u64>,
    reported_reason: bool,
    /// Counters at the previous cycle, to log each new transport event once.
    seen: BenchCounters,
    /// The phase at the previous cycle, to log each change once.
    seen_phase: BenchPhase,
    /// Trips already logged.
    seen_trips: usize,
    answer_budget_ns: u64,
    /// `log.on_error = "stop"`: a failed log write ends the run in the safe state.
    stop_on_log_error: bool,
    /// Overrun-ratio and time-base-slip limits (`rt::guard`).
    guard: TimingGuard,
    /// `--live-tune`: accepted parameter changes, taken at the start of a cycle.
    tune: Option<TuneReader>,
}

impl<A: ActuatorLink, C: ControllerLink> RtLoop<A, C> {
    /// A loop that runs `run_cycles` closed-loop cycles and then ramps down.
    pub fn new(
        bench: Bench<A, C>,
        cfg: &BenchConfig,
        sink: Option<LogSink>,
        live: Arc<LiveStats>,
    ) -> Self {
        let period_ns = cfg.run.period_us * 1000;
        Self {
            bench,
            stats: TimingStats::new(),
            sink,
            live,
            period_ns,
            run_cycles: (cfg.run.duration_s / cfg.dt_s()).round() as u64,
            overrun_abort_after: (cfg.scheduling.overrun == OverrunName::Abort)
                .then_some(cfg.scheduling.abort_after),
            consecutive_overruns: 0,
            prev_wake_ns: None,
            reported_reason: false,
            seen: BenchCounters::default(),
            seen_phase: BenchPhase::Connecting,
            seen_trips: 0,
            answer_budget_ns: (period_ns * 8) / 10,
            stop_on_log_error: cfg.log.on_error == LogErrorAction::Stop,
            guard: TimingGuard::new(TimingLimits::from_scheduling(&cfg.scheduling), period_ns),
            tune: None,
        }
    }

    /// `--live-tune`: take the changes the live view publishes, at the start of a cycle.
    pub fn set_tune(&mut self, reader: TuneReader) {
        self.tune = Some(reader);
    }

    fn fault(&self, kind: &'static str, detail: i64) {
        self.push_fault(FaultRecord::event(
            monotonic_now_ns(),
            self.bench.cycles(),
            kind,
            detail,
        ));
    }

    fn push_fault(&self, f: FaultRecord) {
        if let Some(sink) = &self.sink {
            sink.push(LogMessage::Fault(f));
        }
    }

    /// One `/fault` record per new trip (with its measured value and limit) and per
    /// lifecycle phase change. Both are rare: a run has a handful.
    #[inline]
    fn log_lifecycle(&mut self) {
        let phase = self.bench.phase();
        if phase != self.seen_phase {
            self.seen_phase = phase;
            self.fault(phase.as_str(), self.bench.cycles() as i64);
        }
        while self.seen_trips < self.bench.trip_count() {
            if let Some(t) = self.bench.trips().nth(self.seen_trips) {
                self.push_fault(FaultRecord {
                    t_mono_ns: monotonic_now_ns(),
                    cycle: t.cycle,
                    kind: t.reason.as_str(),
                    detail: i64::from(t.axle),
                    value: t.value,
                    limit: t.limit,
                });
            }
            self.seen_trips += 1;
        }
    }

    /// One paced cycle after `wake`. Returns false once the bench is in the safe state.
    #[inline]
    pub fn step(&mut self, wake: &Wake, stop: &AtomicBool) -> bool {
        if wake.missed > 0 {
            self.stats.record_missed(wake.missed);
        }
        if stop.load(Ordering::Relaxed) {
            self.bench.request_safe_state(SafeReason::Stopped);
        }
        if self.stop_on_log_error && self.sink.as_ref().is_some_and(LogSink::failed) {
            self.bench.request_safe_state(SafeReason::LogFailed);
        }
        if self.bench.plant_cycles() >= self.run_cycles {
            self.bench.request_safe_state(SafeReason::Completed);
        }
        if let Some(tune) = self.tune.as_mut() {
            // A cycle boundary: one atomic load unless a change is waiting.
            let cycle = self.bench.cycles();
            tune.poll(
                cycle,
                &mut self.bench,
                |b, law| b.retune_law(law),
                |b, force_n, slew_n_per_s| b.tighten_limits(force_n, slew_n_per_s),
            );
        }
        let deadline_ns = wake.scheduled_ns + self.answer_budget_ns;
        let mut rec = self.bench.cycle(wake.scheduled_ns, deadline_ns);
        let exec_ns = monotonic_now_ns().saturating_sub(wake.actual_ns);
        let period_ns = self
            .prev_wake_ns
            .map_or(0, |p| wake.actual_ns.saturating_sub(p));
        self.prev_wake_ns = Some(wake.actual_ns);
        let overrun =
            wake.missed > 0 || exec_ns > self.period_ns || wake.latency_ns > self.period_ns as i64;
        self.stats
            .record_cycle(wake.latency_ns, exec_ns, period_ns, overrun);
        rec.timing = TimingRecord {
            wake_latency_ns: wake.latency_ns,
            exec_ns,
            period_ns,
            overrun,
        };
        if let Some(sink) = &self.sink {
            sink.push(LogMessage::Cycle(rec));
        }
        if self.guard.observe(wake, overrun, self.bench.cycles()) {
            self.bench.request_safe_state(SafeReason::TimingCollapse);
        }
        self.consecutive_overruns = if overrun {
            self.consecutive_overruns + 1
        } else {
            0
        };
        if let Some(n) = self.overrun_abort_after {
            if self.consecutive_overruns >= n {
                self.bench.request_safe_state(SafeReason::Overruns);
            }
        }
        self.log_new_link_events();
        self.log_lifecycle();
        if !self.reported_reason {
            if let Some(reason) = self.bench.safe_reason() {
                self.reported_reason = true;
                // A trip has its own record, with its value and limit.
                if !matches!(reason, SafeReason::Tripped(_)) {
                    self.fault(reason.as_str(), self.bench.cycles() as i64);
                }
            }
        }
        self.live
            .cycles
            .store(self.bench.cycles(), Ordering::Relaxed);
        self.live
            .overruns
            .store(self.stats.overruns(), Ordering::Relaxed);
        self.live
            .worst_latency_ns
            .fetch_max(wake.latency_ns, Ordering::Relaxed);
        if self.bench.phase() == BenchPhase::Safe {
            self.fault("safe_state_entered", self.bench.cycles() as i64);
            return false;
        }
        true
    }

    /// Writes one `/fault` record per missed controller answer or missing/invalid
    /// feedback cycle. These are rare by design, so this is not per-cycle logging; the
    /// counts also go into the summary.
    #[inline]
    fn log_new_link_events(&mut self) {
        let now = *self.bench.counters();
        let seen = self.seen;
        if now == seen {
            return;
        }
        for (kind, before, after) in [
            (
                "controller_answer_missed",
                seen.controller_missed,
                now.controller_missed,
            ),
            (
                "controller_answer_invalid",
                seen.controller_invalid,
                now.controller_invalid,
            ),
            (
                "feedback_missing",
                seen.feedback_missing,
                now.feedback_missing,
            ),
            (
                "feedback_invalid",
                seen.feedback_invalid,
                now.feedback_invalid,
            ),
            ("tx_failed", seen.tx_failed, now.tx_failed),
        ] {
            if after > before {
                self.fault(kind, after as i64);
            }
        }
        self.seen = now;
    }

    /// Timing so far.
    pub fn timing(&self) -> TimingSummary {
        self.stats.summary()
    }
}

/// What the loop thread hands back: plain data, so the links themselves may be
/// thread-bound (iceoryx2 ports are `!Send`).
#[derive(Debug, Clone)]
pub struct LoopOutcome {
    /// What the scheduler gave the loop thread.
    pub rt: RtObtained,
    /// Wake mode in use.
    pub wake_mode: WakeMode,
    /// Timing statistics.
    pub timing: TimingSummary,
    /// What the timing guard saw (time-base slip, overrun ratio, a collapse).
    pub timing_guard: TimingGuardSummary,
    /// Ride metrics of the run.
    pub metrics: RideMetrics,
    /// Abnormal-event counters.
    pub counters: BenchCounters,
    /// Why the run ended.
    pub end_reason: SafeReason,
    /// Cycles run (including the ramp-down).
    pub cycles: u64,
    /// Names of the controller and actuator links.
    pub topology: (String, String),
    /// Transport statistics of the controller and actuator links.
    pub links: [LinkStats; 2],
    /// Every interlock trip, in order.
    pub trips: Vec<Trip>,
    /// `[stimulus]`: what was commanded and delivered.
    pub stimulus: Option<crate::stimulus::StimulusSummary>,
}

/// Paces `lp` on `pacer` until the bench reaches its safe state (or `stop` ends the
/// run through the safe ramp), then reads the statistics and shuts the links down.
/// The loop body, in the style of ros2_control's `run_control_loop_cycle`: wait, one
/// cycle, repeat.
pub fn run_loop<A: ActuatorLink, C: ControllerLink>(
    pacer: &mut CyclePacer,
    lp: &mut RtLoop<A, C>,
    stop: &AtomicBool,
    rt: RtObtained,
) -> LoopOutcome {
    loop {
        let w = pacer.wait_next();
        if !lp.step(&w, stop) {
            break;
        }
    }
    let b = &mut lp.bench;
    let outcome = LoopOutcome {
        wake_mode: pacer.wake_mode(),
        timing: lp.stats.summary(),
        timing_guard: lp.guard.summary(),
        metrics: b.metrics(),
        counters: *b.counters(),
        end_reason: b.safe_reason().unwrap_or(SafeReason::Completed),
        cycles: b.cycles(),
        links: [b.controller_link().stats(), b.actuator_link().stats()],
        trips: b.trips().copied().collect(),
        stimulus: b.stimulus().map(|s| s.summary()),
        topology: (
            b.controller_link().name().to_string(),
            b.actuator_link().name().to_string(),
        ),
        rt,
    };
    b.shutdown_links();
    outcome
}

#[cfg(test)]
mod log_error_tests {
    use super::*;
    use crate::bench::SafetyLimits;
    use crate::config::LogErrorAction;
    use crate::log::mcap::{LoggerOptions, McapLogger};
    use crate::rt::Wake;
    use std::sync::atomic::AtomicBool;
    use std::time::{Duration, Instant};

    /// Runs the loop with a log that fails (like a full disk) after 64 KiB; returns the
    /// reason the run ended and the cycles run.
    fn run_with_failing_log(action: LogErrorAction, cycles: u64) -> (SafeReason, u64) {
        let mut cfg = BenchConfig::paper_default();
        cfg.log.on_error = action;
        cfg.run.duration_s = cycles as f64 * cfg.dt_s();
        let path = std::env::temp_dir().join(format!(
            "halfcar-logerr-{}-{action:?}.mcap",
            std::process::id()
        ));
        let logger = McapLogger::start(LoggerOptions {
            flush_interval: Duration::from_millis(5),
            fail_after_bytes: Some(64 * 1024),
            compression: crate::log::mcap::LogCompression::None,
            ..LoggerOptions::new(&path)
        })
        .unwrap();
        let sink = logger.sink();
        let bench = Bench::in_process(&cfg.model_setup().unwrap(), SafetyLimits::default());
        let mut lp = RtLoop::new(bench, &cfg, Some(sink.clone()), Arc::default());
        let stop = AtomicBool::new(false);
        let t0 = Instant::now();
        let mut k = 0u64;
        loop {
            let now = monotonic_now_ns();
            let w = Wake {
                cycle: k,
                scheduled_ns: now,
                actual_ns: now,
                latency_ns: 0,
                missed: 0,
            };
            if !lp.step(&w, &stop) {
                break;
            }
            k += 1;
            // Give the logger thread time to hit the "disk full" while running.
            if k.is_multiple_of(100) {
                std::thread::sleep(Duration::from_millis(2));
            }
            assert!(t0.elapsed() < Duration::from_secs(60));
        }
        let t1 = Instant::now();
        while !sink.failed() && t1.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(sink.failed(), "the log must have failed");
        let err = logger.finish(serde_json::Value::Null, Default::default());
        assert!(err.is_err());
        std::fs::remove_file(&path).ok();
        (lp.bench.safe_reason().unwrap(), lp.bench.cycles())
    }

    #[test]
    fn a_failed_log_stops_the_run_by_default() {
        let (reason, cycles) = run_with_failing_log(LogErrorAction::Stop, 100_000);
        assert_eq!(reason, SafeReason::LogFailed);
        assert!(reason.is_fault());
        assert_eq!(reason.as_str(), "log_failed");
        assert!(cycles < 100_000, "stopped early: {cycles}");
    }

    #[test]
    fn a_failed_log_can_be_run_through() {
        let (reason, cycles) = run_with_failing_log(LogErrorAction::Continue, 3_000);
        assert_eq!(reason, SafeReason::Completed);
        assert!(cycles >= 3_000);
    }
}
