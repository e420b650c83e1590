//! Jitter measurement: the paced loop with no plant, comparable to cyclictest.
//!
//! [`run_jitter`] does what `cyclictest -m -p PRIO -i PERIOD -l N` does with one
//! thread: hold `/dev/cpu_dma_latency` at 0, lock memory, switch a dedicated
//! thread to the real-time policy, then sleep to absolute grid points and
//! record `actual wake - programmed wake`. The loop count is
//! `duration / period`, like cyclictest's `-l`, so both tools sample the same
//! number of wakes.

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde::Serialize;

mod cyclictest;

use crate::cmd::args::parse_duration;
use crate::config::{PolicyName, SchedulingSection};
use crate::output::{self, Inputs};
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::rt::timing::{TimingStats, TimingSummary};
use crate::rt::{
    apply_rt, format_cpu_list, monotonic_now_ns, CpuDmaLatencyGuard, CyclePacer, RtObtained,
    RtRequest, SchedError, StepOutcome, WakeMode,
};

/// Options of `rt-runner jitter`.
#[derive(Debug, clap::Args)]
pub struct JitterArgs {
    /// How long to measure, e.g. 60s, 500ms, 2m (plain numbers are seconds; at most 1e7 s).
    #[arg(long, default_value = "10s", value_parser = parse_duration)]
    pub duration: Duration,
    /// Scheduling policy.
    #[arg(long, value_enum, default_value = "fifo")]
    pub policy: PolicyName,
    /// SCHED_FIFO priority (also the fallback priority for deadline).
    #[arg(long, default_value_t = 80)]
    pub priority: i32,
    /// Loop period in µs (cyclictest -i).
    #[arg(long, default_value_t = 1000)]
    pub interval_us: u64,
    /// SCHED_DEADLINE runtime in µs.
    #[arg(long, default_value_t = 200)]
    pub runtime_us: u64,
    /// Wait with sched_yield under SCHED_DEADLINE instead of clock_nanosleep.
    #[arg(long)]
    pub deadline_yield: bool,
    /// Pin to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Refuse to run without a real-time policy.
    #[arg(long)]
    pub require_rt: bool,
    /// Print JSON instead of the cyclictest-style text.
    #[arg(long)]
    pub json: bool,
    /// cyclictest's `-h` output as it printed it (`cyclictest -q -h N … > FILE`): our
    /// wake-up latency histogram is drawn over it into `--svg`, with both p50/p99/max.
    #[arg(long, value_name = "FILE")]
    pub against_cyclictest: Option<std::path::PathBuf>,
    /// Where `--against-cyclictest` writes its picture.
    #[arg(long, value_name = "SVG", default_value = "jitter-vs-cyclictest.svg")]
    pub svg: std::path::PathBuf,
}

/// `rt-runner jitter`.
pub fn main(a: &JitterArgs) -> CmdResult {
    if a.interval_us == 0
        || !(1..=99).contains(&a.priority)
        || (a.policy == PolicyName::Deadline && (a.runtime_us == 0 || a.runtime_us > a.interval_us))
    {
        return Err(CmdError::refused(
            "jitter: expected --interval-us > 0, --priority 1..=99 and 0 < --runtime-us <= --interval-us",
        ));
    }
    if let Some(cpu) = a.cpu {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cpu >= n {
            return Err(CmdError::refused(format!(
                "jitter: `--cpu` = {cpu}: expected a CPU index below {n}"
            )));
        }
    }
    if a.duration.as_nanos() < u128::from(a.interval_us) * 1000 {
        return Err(CmdError::refused(format!(
            "jitter: `--duration` = {:?}: expected at least one period (--interval-us {})",
            a.duration, a.interval_us
        )));
    }
    // The picture may not replace cyclictest's file; checked before anything is read.
    if let Some(p) = &a.against_cyclictest {
        let mut inputs = Inputs::new();
        inputs.add("the `--against-cyclictest` file", p);
        inputs.check_file("`--svg`", &a.svg)?;
    }
    // Read and check cyclictest's file before measuring, so a bad file costs no run.
    let against = match &a.against_cyclictest {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| {
                CmdError::refused(format!(
                    "jitter: `--against-cyclictest` {}: {e}",
                    p.display()
                ))
            })?;
            Some(cyclictest::parse(&text).map_err(|e| {
                CmdError::refused(format!(
                    "jitter: `--against-cyclictest` {}: {e}",
                    p.display()
                ))
            })?)
        }
        None => None,
    };
    let section = SchedulingSection {
        policy: a.policy,
        priority: a.priority,
        runtime_us: Some(a.runtime_us),
        deadline_us: None,
        cpu: a.cpu,
        lock_memory: true,
        require_rt: a.require_rt,
        ..SchedulingSection::default()
    };
    let rt = RtRequest::from_scheduling(&section, a.interval_us, &Default::default());
    let opts = JitterOptions {
        duration: a.duration,
        period_ns: a.interval_us * 1000,
        rt,
        wake_mode: if a.deadline_yield {
            WakeMode::DeadlineYield
        } else {
            WakeMode::AbsoluteSleep
        },
        cpu_dma_latency_zero: true,
    };
    let report = run_jitter(&opts, process::stop_flag()).map_err(|e| match e {
        // Not having real time with --require-rt is a refusal, as for `run` (exit 2).
        JitterError::Sched(SchedError::NoRealTime { .. }) | JitterError::InvalidOptions(_) => {
            CmdError::refused(format!("jitter: {e}"))
        }
        e => CmdError::fault(format!("jitter: {e}")),
    })?;
    let overlay = match &against {
        Some(ct) => Some(write_overlay(&report, ct, &a.svg)?),
        None => None,
    };
    let text = match (a.json, overlay) {
        (true, None) => format!("{}\n", report.to_json_string()),
        (true, Some(v)) => {
            let mut j = serde_json::to_value(report.to_json()).map_err(|e| CmdError::fault(e.to_string()))?;
            j["against_cyclictest"] = v;
            format!("{}\n", serde_json::to_string_pretty(&j).unwrap_or_default())
        }
        (false, None) => report.cyclictest_text(),
        (false, Some(v)) => format!(
            "{}against cyclictest ({} wakes): p50 {} / {} µs, p99 {} / {} µs, max {} / {} µs (rt-runner / cyclictest)\npicture: {}\n",
            report.cyclictest_text(),
            v["cyclictest"]["cycles"],
            v["rt_runner"]["p50_us"],
            v["cyclictest"]["p50_us"],
            v["rt_runner"]["p99_us"],
            v["cyclictest"]["p99_us"],
            v["rt_runner"]["max_us"],
            v["cyclictest"]["max_us"],
            a.svg.display()
        ),
    };
    let outcome = if process::stop_requested() {
        Exit::Interrupted
    } else {
        Exit::Completed
    };
    process::emit(&text, outcome)
}

/// Smallest stack given to the measurement thread; the pre-fault is added on top.
const MIN_THREAD_STACK_BYTES: usize = 512 * 1024;

/// What to measure.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JitterOptions {
    /// How long to run; the loop runs `duration / period_ns` cycles.
    pub duration: Duration,
    /// Loop period, ns (cyclictest `-i` is in µs).
    pub period_ns: u64,
    /// Real-time setup applied on the measurement thread.
    pub rt: RtRequest,
    /// How the loop waits for each cycle.
    pub wake_mode: WakeMode,
    /// Hold `/dev/cpu_dma_latency` at 0 µs while measuring, as cyclictest does
    /// unless given `--laptop`; without it deep C-states inflate latency.
    pub cpu_dma_latency_zero: bool,
}

impl JitterOptions {
    /// The equivalent of `cyclictest -m -p PRIORITY -i 1000` for `duration`.
    pub fn cyclictest_like(priority: i32, duration: Duration) -> Self {
        JitterOptions {
            duration,
            period_ns: 1_000_000,
            rt: RtRequest::fifo(priority),
            wake_mode: WakeMode::AbsoluteSleep,
            cpu_dma_latency_zero: true,
        }
    }

    /// Number of cycles the run will record.
    pub fn cycles(&self) -> u64 {
        (self.duration.as_nanos() / u128::from(self.period_ns.max(1))) as u64
    }
}

/// Outcome of a jitter run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JitterReport {
    /// Real-time setup as obtained on the measurement thread.
    pub rt: RtObtained,
    /// Wake mode actually used (deadline-yield degrades off `SCHED_DEADLINE`).
    pub wake_mode: WakeMode,
    /// Deadline-yield re-anchoring sleeps (`CyclePacer::resyncs`), 0 otherwise.
    pub pacer_resyncs: u64,
    /// Loop period, ns.
    pub period_ns: u64,
    /// Cycles the options asked for.
    pub requested_cycles: u64,
    /// Wall time from the first scheduled wake to the end of the loop, ns.
    pub elapsed_ns: u64,
    /// Whether `stop` ended the run before `requested_cycles`.
    pub stopped_early: bool,
    /// Result of holding `/dev/cpu_dma_latency` at 0.
    pub cpu_dma_latency: StepOutcome,
    /// Latency, loop-body time and period statistics.
    pub timing: TimingSummary,
    /// The wake-up latencies as (whole µs, count), as cyclictest's `-h` counts them.
    pub latency_us: Vec<(u64, u64)>,
}

/// Serialisable form of [`JitterReport`]; field names are the JSON keys.
#[derive(Clone, Debug, Serialize)]
pub struct JitterJson {
    /// Always `"rt-runner jitter"`, so scripts can tell report kinds apart.
    pub tool: &'static str,
    /// One-paragraph human summary of the real-time setup.
    pub rt_summary: String,
    /// Requested policy, e.g. `fifo 80`.
    pub requested_policy: String,
    /// Obtained policy, e.g. `SCHED_FIFO 80`.
    pub policy: String,
    /// Whether a real-time policy was obtained.
    pub realtime: bool,
    /// FIFO/RR priority, 0 otherwise.
    pub priority: i32,
    /// Why better policies were refused.
    pub fallbacks: Vec<String>,
    /// Whether `mlockall` succeeded.
    pub memory_locked: bool,
    /// Why memory is not locked, if it is not.
    pub memory_lock_note: Option<String>,
    /// CPUs the thread may run on, kernel list format.
    pub affinity: Option<String>,
    /// Why the requested affinity was not applied, if it was not.
    pub affinity_note: Option<String>,
    /// Whether `/dev/cpu_dma_latency` was held at 0.
    pub cpu_dma_latency_zero: bool,
    /// Kernel thread id of the measurement thread.
    pub tid: i32,
    /// `absolute_sleep` or `deadline_yield`.
    pub wake_mode: &'static str,
    /// Deadline-yield re-anchoring sleeps.
    pub pacer_resyncs: u64,
    /// Loop period, ns.
    pub period_ns: u64,
    /// Cycles asked for.
    pub requested_cycles: u64,
    /// Wall time of the loop, ns.
    pub elapsed_ns: u64,
    /// Whether the run was stopped before the requested cycles.
    pub stopped_early: bool,
    /// Timing statistics; `timing.latency` is the cyclictest-comparable figure.
    pub timing: TimingSummary,
}

impl JitterReport {
    /// The report as a serialisable struct.
    pub fn to_json(&self) -> JitterJson {
        JitterJson {
            tool: "rt-runner jitter",
            rt_summary: self.rt.to_string(),
            requested_policy: self.rt.requested.to_string(),
            policy: self.rt.policy.to_string(),
            realtime: self.rt.is_realtime(),
            priority: self.rt.policy.priority(),
            fallbacks: self.rt.fallbacks.clone(),
            memory_locked: self.rt.memory_locked.is_done(),
            memory_lock_note: self.rt.memory_locked.failure().map(str::to_owned),
            affinity: self.rt.affinity.as_deref().map(format_cpu_list),
            affinity_note: self.rt.affinity_outcome.failure().map(str::to_owned),
            cpu_dma_latency_zero: self.cpu_dma_latency.is_done(),
            tid: self.rt.tid,
            wake_mode: self.wake_mode.as_str(),
            pacer_resyncs: self.pacer_resyncs,
            period_ns: self.period_ns,
            requested_cycles: self.requested_cycles,
            elapsed_ns: self.elapsed_ns,
            stopped_early: self.stopped_early,
            timing: self.timing,
        }
    }

    /// Pretty-printed JSON of [`JitterReport::to_json`].
    pub fn to_json_string(&self) -> String {
        serde_json::to_string_pretty(&self.to_json()).expect("report serialises")
    }

    /// cyclictest-style text: setup comment lines, the `T:` summary line and
    /// the percentile table.
    pub fn cyclictest_text(&self) -> String {
        let dma = match &self.cpu_dma_latency {
            StepOutcome::Done => "# /dev/cpu_dma_latency set to 0us".to_string(),
            StepOutcome::NotRequested => "# /dev/cpu_dma_latency not set".to_string(),
            StepOutcome::Failed(why) => format!("# /dev/cpu_dma_latency not set: {why}"),
        };
        format!(
            "{dma}\n# {}; wake {} (resyncs {})\n{}\n{}\n",
            self.rt,
            self.wake_mode,
            self.pacer_resyncs,
            self.timing
                .cyclictest_line(0, self.rt.tid, self.rt.policy.priority(), self.period_ns),
            self.timing.percentile_table()
        )
    }
}

/// Why a jitter run could not produce a report.
#[derive(Debug, thiserror::Error)]
pub enum JitterError {
    /// Options that cannot be run (zero period, zero cycles).
    #[error("invalid jitter options: {0}")]
    InvalidOptions(String),
    /// The measurement thread could not be created.
    #[error("cannot spawn the measurement thread: {0}")]
    Spawn(#[source] io::Error),
    /// Real-time setup failed (e.g. `require_rt` without a real-time policy).
    #[error(transparent)]
    Sched(#[from] SchedError),
    /// The measurement thread panicked.
    #[error("the measurement thread panicked")]
    Panicked,
}

/// Runs the jitter measurement on a new thread and waits for it.
///
/// The calling thread is left untouched (its policy is not changed); it only
/// holds `/dev/cpu_dma_latency` open. Setting `stop` ends the run within one
/// period with the statistics so far (`stopped_early`).
///
/// # Errors
/// See [`JitterError`].
pub fn run_jitter(opts: &JitterOptions, stop: &AtomicBool) -> Result<JitterReport, JitterError> {
    if opts.period_ns == 0 {
        return Err(JitterError::InvalidOptions(
            "period must be positive".into(),
        ));
    }
    let cycles = opts.cycles();
    if cycles == 0 {
        return Err(JitterError::InvalidOptions(format!(
            "duration {:?} is shorter than one period",
            opts.duration
        )));
    }
    let (_dma_guard, cpu_dma_latency) = if opts.cpu_dma_latency_zero {
        match CpuDmaLatencyGuard::request(0) {
            Ok(guard) => (Some(guard), StepOutcome::Done),
            Err(e) => (None, StepOutcome::Failed(e.to_string())),
        }
    } else {
        (None, StepOutcome::NotRequested)
    };
    let stack_bytes = MIN_THREAD_STACK_BYTES + opts.rt.prefault_stack_bytes;

    std::thread::scope(|scope| {
        let handle = std::thread::Builder::new()
            .name("rt-jitter".into())
            .stack_size(stack_bytes)
            .spawn_scoped(scope, || measure(opts, cycles, stop))
            .map_err(JitterError::Spawn)?;
        let m = handle.join().map_err(|_| JitterError::Panicked)??;
        Ok(JitterReport {
            rt: m.rt,
            wake_mode: m.wake_mode,
            pacer_resyncs: m.pacer_resyncs,
            period_ns: opts.period_ns,
            requested_cycles: cycles,
            elapsed_ns: m.elapsed_ns,
            stopped_early: m.stopped_early,
            cpu_dma_latency,
            timing: m.timing,
            latency_us: m.latency_us,
        })
    })
}

/// Draws our histogram over cyclictest's into `svg`; returns both summaries (whole µs,
/// truncated as cyclictest reports them). A failed write is a fault (exit 1): the
/// measurement has run.
fn write_overlay(
    report: &JitterReport,
    ct: &cyclictest::CyclictestHistogram,
    svg: &std::path::Path,
) -> Result<serde_json::Value, CmdError> {
    let (ours, over) = cyclictest::bucket_ours(&report.latency_us, ct.counts.len());
    let max_us = report.timing.latency.max_ns / 1000;
    let chart = cyclictest::overlay_chart(&ours, over, max_us, ct);
    output::write_file(svg, chart.to_svg()).map_err(|e| CmdError::fault(format!("jitter: {e}")))?;
    let ours_ct = cyclictest::CyclictestHistogram {
        threads: 1,
        counts: ours,
        overflows: over,
        min_us: report.timing.latency.min_ns / 1000,
        max_us,
    };
    let side = |h: &cyclictest::CyclictestHistogram| {
        serde_json::json!({
            "cycles": h.cycles(),
            "overflows": h.overflows,
            "p50_us": h.percentile_us(0.5),
            "p99_us": h.percentile_us(0.99),
            "max_us": h.max_us,
        })
    };
    Ok(serde_json::json!({
        "svg": svg.display().to_string(),
        "histogram_us": ct.counts.len(),
        "cyclictest_threads": ct.threads,
        "rt_runner": side(&ours_ct),
        "cyclictest": side(ct),
    }))
}

/// What the measurement thread hands back.
struct Measured {
    rt: RtObtained,
    wake_mode: WakeMode,
    pacer_resyncs: u64,
    elapsed_ns: u64,
    stopped_early: bool,
    timing: TimingSummary,
    latency_us: Vec<(u64, u64)>,
}

/// Body of the measurement thread.
fn measure(opts: &JitterOptions, cycles: u64, stop: &AtomicBool) -> Result<Measured, SchedError> {
    let rt = apply_rt(&opts.rt)?;
    // Allocated after mlockall so MCL_FUTURE maps and locks its pages now.
    let mut stats = TimingStats::new();
    let mut pacer = CyclePacer::new(opts.period_ns, opts.wake_mode);
    let start_ns = pacer.epoch_ns();
    let mut prev_actual_ns = None::<u64>;
    let mut stopped_early = false;
    for _ in 0..cycles {
        if stop.load(Ordering::Relaxed) {
            stopped_early = true;
            break;
        }
        let wake = pacer.wait_next();
        let period_ns = prev_actual_ns.map_or(0, |p| wake.actual_ns.saturating_sub(p));
        prev_actual_ns = Some(wake.actual_ns);
        stats.record_missed(wake.missed);
        let exec_ns = monotonic_now_ns().saturating_sub(wake.actual_ns);
        stats.record_cycle(wake.latency_ns, exec_ns, period_ns, wake.missed > 0);
    }
    let elapsed_ns = monotonic_now_ns().saturating_sub(start_ns);
    Ok(Measured {
        rt,
        wake_mode: pacer.wake_mode(),
        pacer_resyncs: pacer.resyncs(),
        elapsed_ns,
        stopped_early,
        timing: stats.summary(),
        latency_us: stats.latency_us_counts(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn short_other_run(cycles: u64) -> JitterOptions {
        JitterOptions {
            duration: Duration::from_millis(cycles),
            period_ns: 1_000_000,
            rt: RtRequest::default(),
            wake_mode: WakeMode::AbsoluteSleep,
            cpu_dma_latency_zero: false,
        }
    }

    #[test]
    fn records_one_sample_per_cycle_and_serialises() {
        let report = run_jitter(&short_other_run(20), &AtomicBool::new(false)).expect("run");
        assert!(!report.stopped_early);
        assert_eq!(report.requested_cycles, 20);
        assert_eq!(report.timing.cycles, 20);
        assert_eq!(report.timing.latency.count, 20);
        // The first wake has no predecessor, so 19 periods.
        assert_eq!(report.timing.period.count, 19);
        let json: serde_json::Value =
            serde_json::from_str(&report.to_json_string()).expect("valid JSON");
        assert_eq!(json["tool"], "rt-runner jitter");
        assert_eq!(json["policy"], "SCHED_OTHER");
        assert_eq!(json["timing"]["cycles"], 20);
        assert!(json["timing"]["latency"]["p99_ns"].is_u64());
        let text = report.cyclictest_text();
        assert!(text.contains("I:1000 C:     20 Min:"), "{text}");
    }

    #[test]
    fn stop_flag_ends_the_run_early() {
        let report = run_jitter(&short_other_run(1000), &AtomicBool::new(true)).expect("run");
        assert!(report.stopped_early);
        assert_eq!(report.timing.cycles, 0);
    }

    #[test]
    fn rejects_runs_shorter_than_a_period() {
        let mut opts = short_other_run(0);
        opts.duration = Duration::from_micros(10);
        assert!(matches!(
            run_jitter(&opts, &AtomicBool::new(false)),
            Err(JitterError::InvalidOptions(_))
        ));
    }

    #[test]
    fn require_rt_failure_surfaces_as_sched_error() {
        let mut opts = short_other_run(5);
        opts.rt.require_rt = true;
        assert!(matches!(
            run_jitter(&opts, &AtomicBool::new(false)),
            Err(JitterError::Sched(SchedError::NoRealTime { .. }))
        ));
    }
}
