//! `rt-runner run`: the closed loop paced in real time.
//!
//! Threads: the real-time loop thread (policy from config, memory locked), the MCAP
//! logger thread (fed by a bounded channel, never blocking the loop), and the main
//! thread (progress line, signals, final report). Each cycle on the loop thread is
//! read → update → write → plant step → log hand-off, with no allocation, lock or
//! blocking I/O in steady state (see `tests/no_alloc.rs`).

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write as _};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use controller::SkyhookPid;
use plant::RideMetrics;
use serde_json::json;

use crate::bench::{Bench, BenchCounters, BenchPhase, SafeReason, SafetyLimits};
use crate::config::{BenchConfig, ModelSetup, OverrunName, Placement, PolicyName, WakeName};
use crate::mcap_log::{LogSink, LoggerOptions, McapLogger};
use crate::record::{FaultRecord, LogMessage, TimingRecord};
use crate::sched::{
    apply_rt, monotonic_now_ns, CyclePacer, RtObtained, RtRequest, SchedPolicy, WakeMode,
};
use crate::timing::{TimingStats, TimingSummary};
use crate::transport::{ActuatorLink, ControllerLink, InProcessActuators, InProcessController};

/// Set by SIGINT/SIGTERM; polled once per cycle.
static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);
/// Which signal stopped us (0 = none).
static STOP_SIGNAL: AtomicI64 = AtomicI64::new(0);

extern "C" fn on_stop_signal(sig: libc::c_int) {
    // Only async-signal-safe work: two atomic stores.
    STOP_SIGNAL.store(i64::from(sig), Ordering::Relaxed);
    STOP_REQUESTED.store(true, Ordering::Relaxed);
}

/// Installs the SIGINT/SIGTERM handlers that request a safe stop.
pub fn install_stop_handlers() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to atomics, which is async-signal-safe.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_stop_signal as *const () as usize;
            sa.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

/// The flag the handlers set (also usable by tests and other modes).
pub fn stop_flag() -> &'static AtomicBool {
    &STOP_REQUESTED
}

/// Command-line overrides of the config.
#[derive(Debug, Clone, Default)]
pub struct RunOverrides {
    /// Scheduling policy.
    pub policy: Option<PolicyName>,
    /// FIFO priority.
    pub priority: Option<i32>,
    /// Fail without real time.
    pub require_rt: bool,
    /// Run length, s.
    pub duration_s: Option<f64>,
    /// MCAP path.
    pub log_path: Option<PathBuf>,
    /// Disable MCAP logging.
    pub no_log: bool,
    /// CPU to pin to.
    pub cpu: Option<usize>,
}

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

/// Everything a finished run reports.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// What the scheduler gave the loop thread.
    pub rt: RtObtained,
    /// Wake mode in use.
    pub wake_mode: WakeMode,
    /// Timing statistics.
    pub timing: TimingSummary,
    /// Ride metrics of the run.
    pub metrics: RideMetrics,
    /// Abnormal-event counters.
    pub counters: BenchCounters,
    /// Why the run ended.
    pub end_reason: SafeReason,
    /// Cycles run (including the ramp-down).
    pub cycles: u64,
    /// Records the logger dropped.
    pub log_dropped: u64,
    /// MCAP file written, if any.
    pub log_path: Option<PathBuf>,
    /// Names of the controller and actuator links.
    pub topology: (String, String),
    /// Loop period, ns.
    pub period_ns: u64,
    /// Transport statistics of the controller and actuator links.
    pub links: serde_json::Value,
}

impl RunReport {
    /// The end-of-run summary as JSON (also written into the MCAP `/summary`).
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "end_reason": self.end_reason.as_str(),
            "fault": self.end_reason.is_fault(),
            "cycles": self.cycles,
            "period_ns": self.period_ns,
            "topology": { "controller": self.topology.0, "actuators": self.topology.1 },
            "scheduling": {
                "requested": self.rt.requested.to_string(),
                "obtained": self.rt.policy.to_string(),
                "realtime": self.rt.is_realtime(),
                "fallbacks": self.rt.fallbacks,
                "wake_mode": self.wake_mode.as_str(),
                "summary": self.rt.to_string(),
            },
            "timing": self.timing,
            "metrics": self.metrics,
            "counters": self.counters,
            "log": { "path": self.log_path, "dropped": self.log_dropped },
            "links": self.links,
        })
    }

    /// Human-readable end-of-run summary: paper metrics next to timing statistics.
    pub fn to_text(&self) -> String {
        let m = &self.metrics;
        let t = &self.timing;
        let mut s = String::new();
        use std::fmt::Write as _;
        let _ = writeln!(
            s,
            "run ended: {} after {} cycles ({:.3} s)",
            self.end_reason.as_str(),
            self.cycles,
            self.cycles as f64 * self.period_ns as f64 * 1e-9
        );
        let _ = writeln!(
            s,
            "topology: controller {}, actuators {}",
            self.topology.0, self.topology.1
        );
        let _ = writeln!(s, "scheduling: {}; wake {}", self.rt, self.wake_mode);
        let _ = writeln!(s, "\nride metrics (paper Section III-N):");
        let _ = writeln!(
            s,
            "  RMS body acceleration   {:8.4} m/s²   peak {:7.3} m/s²",
            m.rms_acc_mps2, m.peak_acc_mps2
        );
        let _ = writeln!(
            s,
            "  peak body displacement  {:8.2} mm",
            m.peak_disp_m * 1e3
        );
        let _ = writeln!(
            s,
            "  RMS pitch               {:8.4} °      peak {:7.4} °",
            m.rms_pitch_rad.to_degrees(),
            m.peak_pitch_rad.to_degrees()
        );
        let _ = writeln!(
            s,
            "  peak wheel hop f/r      {:8.2} / {:.2} mm",
            m.peak_wheel_hop_m[0] * 1e3,
            m.peak_wheel_hop_m[1] * 1e3
        );
        let _ = writeln!(s, "  settling (5% of peak)   {:8.3} s", m.settling_s);
        let _ = writeln!(
            s,
            "  peak force f/r          {:8.0} / {:.0} N ({:.0}% / {:.0}% of limit)",
            m.peak_force_n[0],
            m.peak_force_n[1],
            m.force_utilisation[0] * 100.0,
            m.force_utilisation[1] * 100.0
        );
        let _ = writeln!(
            s,
            "  peak susp. deflection   {:8.2} / {:.2} mm",
            m.peak_suspension_deflection_m[0] * 1e3,
            m.peak_suspension_deflection_m[1] * 1e3
        );
        let _ = writeln!(
            s,
            "  peak dyn. tyre force    {:8.0} / {:.0} N",
            m.peak_dynamic_tyre_force_n[0], m.peak_dynamic_tyre_force_n[1]
        );
        if let Some(t_lift) = m.lift_off_t_s {
            let _ = writeln!(s, "  WHEEL LIFT-OFF at t = {t_lift:.3} s: total tyre force < 0; the linear tyre model is not valid after this");
        }
        let _ = writeln!(s, "\ntiming (cyclictest-comparable, µs):");
        let prio = match self.rt.policy.priority() {
            p if p > 0 => p,
            _ => 0,
        };
        let _ = writeln!(
            s,
            "{}",
            t.cyclictest_line(0, self.rt.tid, prio, self.period_ns)
        );
        s.push_str(&t.percentile_table());
        if !s.ends_with('\n') {
            s.push('\n');
        }
        let c = &self.counters;
        let _ = writeln!(
            s,
            "events: feedback missing {} invalid {}, controller missed {}, commands clipped {} slew-limited {}, non-finite {}, tx failed {}",
            c.feedback_missing, c.feedback_invalid, c.controller_missed, c.force_clipped, c.slew_limited, c.non_finite, c.tx_failed
        );
        match &self.log_path {
            Some(p) => {
                let _ = writeln!(
                    s,
                    "log: {} ({} records dropped)",
                    p.display(),
                    self.log_dropped
                );
            }
            None => {
                let _ = writeln!(s, "log: disabled");
            }
        }
        s
    }
}

/// Why a run could not start or finished abnormally.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Refused before anything started (exit 2).
    #[error("{0}")]
    Config(String),
    /// A failure after start.
    #[error("{0}")]
    Runtime(String),
}

/// Applies overrides and checks them the same way the config is checked.
pub fn apply_overrides(cfg: &mut BenchConfig, o: &RunOverrides) -> Result<(), RunError> {
    if let Some(p) = o.policy {
        cfg.scheduling.policy = p;
    }
    if let Some(p) = o.priority {
        cfg.scheduling.priority = p;
    }
    if o.require_rt {
        cfg.scheduling.require_rt = true;
    }
    if let Some(d) = o.duration_s {
        cfg.run.duration_s = d;
    }
    if let Some(p) = &o.log_path {
        cfg.log.path = p.display().to_string();
    }
    if o.no_log {
        cfg.log.enabled = false;
    }
    if o.cpu.is_some() {
        cfg.scheduling.cpu = o.cpu;
    }
    cfg.validate().map_err(|e| RunError::Config(e.to_string()))
}

/// The scheduling request for a config.
pub fn rt_request(cfg: &BenchConfig) -> RtRequest {
    let s = &cfg.scheduling;
    let period_ns = cfg.run.period_us * 1000;
    let base = match s.policy {
        PolicyName::Deadline => RtRequest {
            policy: SchedPolicy::Deadline {
                runtime_ns: s.runtime_us * 1000,
                deadline_ns: s.deadline_us.unwrap_or(cfg.run.period_us) * 1000,
                period_ns,
            },
            ..RtRequest::fifo(s.priority)
        },
        PolicyName::Fifo => RtRequest::fifo(s.priority),
        PolicyName::Other => RtRequest {
            lock_memory: s.lock_memory,
            prefault_stack_bytes: crate::sched::DEFAULT_PREFAULT_STACK_BYTES,
            ..RtRequest::default()
        },
    };
    RtRequest {
        cpu_affinity: s.cpu.map(|c| vec![c]),
        lock_memory: s.lock_memory,
        require_rt: s.require_rt,
        fallback_fifo_priority: s.priority,
        ..base
    }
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
    answer_budget_ns: u64,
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
            answer_budget_ns: (period_ns * 8) / 10,
        }
    }

    fn fault(&self, kind: &'static str, detail: i64) {
        if let Some(sink) = &self.sink {
            sink.push(LogMessage::Fault(FaultRecord {
                t_mono_ns: monotonic_now_ns(),
                cycle: self.bench.cycles(),
                kind,
                detail,
            }));
        }
    }

    /// One paced cycle after `wake`. Returns false once the bench is in the safe state.
    #[inline]
    pub fn step(&mut self, wake: &crate::sched::Wake, stop: &AtomicBool) -> bool {
        if wake.missed > 0 {
            self.stats.record_missed(wake.missed);
        }
        if stop.load(Ordering::Relaxed) {
            self.bench.request_safe_state(SafeReason::Stopped);
        }
        if self.bench.cycles() >= self.run_cycles {
            self.bench.request_safe_state(SafeReason::Completed);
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
        if !self.reported_reason {
            if let Some(reason) = self.bench.safe_reason() {
                self.reported_reason = true;
                self.fault(reason.as_str(), self.bench.cycles() as i64);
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

fn wake_mode(cfg: &BenchConfig) -> WakeMode {
    match cfg.scheduling.wake {
        WakeName::AbsoluteSleep => WakeMode::AbsoluteSleep,
        WakeName::DeadlineYield => WakeMode::DeadlineYield,
    }
}

/// Runs the configured bench in real time, with the transports the config names.
pub fn run(cfg: &BenchConfig, progress: bool) -> Result<RunReport, RunError> {
    let setup = cfg
        .model_setup()
        .map_err(|e| RunError::Config(e.to_string()))?;
    // Shared-memory links: the dead-node sweep and the single-instance lock come before
    // anything else (a refused second runner must not touch the first one's log), and
    // the liveness watcher lives on this thread for the whole run.
    let shm = crate::shm::RunnerSession::open(cfg).map_err(|e| RunError::Config(e.to_string()))?;
    let peer = |slot| shm.as_ref().map(|s| s.peer(slot));
    let controller_peer = peer(crate::shm::PeerSlot::Controller);
    match cfg.run.actuators {
        Placement::InProcess => with_controller(cfg, &setup, controller_peer, progress, |_| {
            Ok(InProcessActuators::new(setup.actuator, setup.dt_s))
        }),
        Placement::Can => with_controller(cfg, &setup, controller_peer, progress, |sink| {
            let mut link = crate::can::open(cfg)?;
            // Raw frames go to the MCAP `/can/frames` channel.
            link.set_frame_sink(sink);
            Ok(link)
        }),
        Placement::Shm => {
            let rig_peer = peer(crate::shm::PeerSlot::Rig).expect("shm session for shm actuators");
            with_controller(cfg, &setup, controller_peer, progress, |_sink| {
                crate::shm::ShmActuators::connect(cfg, &setup, rig_peer)
            })
        }
    }
}

/// Second half of the topology dispatch: picks the controller link.
fn with_controller<A, FA>(
    cfg: &BenchConfig,
    setup: &ModelSetup,
    shm_peer: Option<crate::shm::PeerHandle>,
    progress: bool,
    make_actuators: FA,
) -> Result<RunReport, RunError>
where
    A: ActuatorLink,
    FA: FnOnce(Option<LogSink>) -> Result<A, String> + Send,
{
    let safety = SafetyLimits {
        feedback_timeout_cycles: cfg.safety.feedback_timeout_cycles,
        controller_timeout_cycles: cfg.safety.controller_timeout_cycles,
    };
    match cfg.run.controller {
        Placement::InProcess | Placement::Can => run_bench(cfg, progress, move |sink| {
            let controller = InProcessController(SkyhookPid::new(
                setup.mode,
                setup.error_signal,
                setup.gains,
                setup.dt_s,
                setup.actuator.max_force_n,
            ));
            Ok(Bench::new(setup, make_actuators(sink)?, controller, safety))
        }),
        Placement::Shm => {
            let peer = shm_peer.expect("shm session for an shm controller");
            run_bench(cfg, progress, move |sink| {
                // Rig first: its hello proves the actuators answer before any controller
                // output could be commanded.
                let actuators = make_actuators(sink)?;
                let controller = crate::shm::ShmController::connect(cfg, setup, peer)?;
                Ok(Bench::new(setup, actuators, controller, safety))
            })
        }
    }
}

/// What the loop thread hands back: plain data, so the links themselves may be
/// thread-bound (iceoryx2 ports are `!Send`).
struct LoopOutcome {
    rt: RtObtained,
    wake_mode: WakeMode,
    timing: TimingSummary,
    metrics: RideMetrics,
    counters: BenchCounters,
    end_reason: SafeReason,
    cycles: u64,
    topology: (String, String),
    links: serde_json::Value,
}

/// Runs a bench in real time: logger, loop thread, progress, report.
///
/// `make_bench` runs on the loop thread after its scheduling policy and memory lock are
/// in place, so everything the loop touches is allocated there and thread-bound links
/// stay on their thread. Its error (a missing interface, a bench id in use) is reported
/// as a refusal to start: nothing has been commanded.
pub fn run_bench<A, C, F>(
    cfg: &BenchConfig,
    progress: bool,
    make_bench: F,
) -> Result<RunReport, RunError>
where
    A: ActuatorLink,
    C: ControllerLink,
    F: FnOnce(Option<LogSink>) -> Result<Bench<A, C>, String> + Send,
{
    // The log file is created before the loop starts, so an unwritable path is refused
    // with nothing run.
    let logger = if cfg.log.enabled {
        let path = PathBuf::from(&cfg.log.path);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| {
                RunError::Config(format!(
                    "config error: `log.path`: cannot create directory {}: {e}",
                    dir.display()
                ))
            })?;
        }
        let opts = LoggerOptions {
            channel_capacity: cfg.log.channel_capacity,
            config_toml: cfg.source_text.clone(),
            flush_interval: Duration::from_millis(cfg.log.flush_interval_ms),
            compression: match cfg.log.compression {
                crate::config::CompressionName::Zstd => crate::mcap_log::LogCompression::Zstd,
                crate::config::CompressionName::Lz4 => crate::mcap_log::LogCompression::Lz4,
                crate::config::CompressionName::None => crate::mcap_log::LogCompression::None,
            },
            ..LoggerOptions::new(path)
        };
        Some(
            McapLogger::start(opts)
                .map_err(|e| RunError::Config(format!("config error: `log.path`: {e}")))?,
        )
    } else {
        None
    };
    let sink = logger.as_ref().map(McapLogger::sink);
    let live = Arc::new(LiveStats::default());
    let req = rt_request(cfg);
    let wake = wake_mode(cfg);
    let period_ns = cfg.run.period_us * 1000;
    let stop = stop_flag();
    let started = Instant::now();

    let (tx_started, rx_started) = std::sync::mpsc::channel::<Result<RtObtained, RunError>>();
    let loop_live = live.clone();
    let result = std::thread::scope(|scope| {
        let handle = std::thread::Builder::new()
            .name("halfcar-rt".into())
            .stack_size(8 << 20)
            .spawn_scoped(scope, move || {
                let rt = match apply_rt(&req) {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = tx_started.send(Err(RunError::Config(format!("scheduling: {e}"))));
                        return None;
                    }
                };
                let bench = match make_bench(sink.clone()) {
                    Ok(b) => b,
                    Err(e) => {
                        let _ = tx_started.send(Err(RunError::Config(e)));
                        return None;
                    }
                };
                let _ = tx_started.send(Ok(rt.clone()));
                let topology = (
                    bench.controller_link().name().to_string(),
                    bench.actuator_link().name().to_string(),
                );
                let mut lp = RtLoop::new(bench, cfg, sink, loop_live);
                let mut pacer = CyclePacer::new(period_ns, wake);
                loop {
                    let w = pacer.wait_next();
                    if !lp.step(&w, stop) {
                        break;
                    }
                }
                let b = &lp.bench;
                Some(LoopOutcome {
                    wake_mode: pacer.wake_mode(),
                    timing: lp.timing(),
                    metrics: b.metrics(),
                    counters: *b.counters(),
                    end_reason: b.safe_reason().unwrap_or(SafeReason::Completed),
                    cycles: b.cycles(),
                    links: json!({
                        "controller": b.controller_link().stats_json(),
                        "actuators": b.actuator_link().stats_json(),
                    }),
                    topology,
                    rt,
                })
            })
            .map_err(|e| RunError::Runtime(format!("cannot spawn the real-time thread: {e}")))?;

        match rx_started.recv() {
            Ok(Ok(rt)) => eprintln!("rt-runner: {rt}"),
            Ok(Err(e)) => {
                let _ = handle.join();
                return Err(e);
            }
            Err(_) => {}
        }
        let tty = progress && std::io::stderr().is_terminal();
        while !handle.is_finished() {
            std::thread::sleep(Duration::from_millis(if tty { 200 } else { 20 }));
            if tty {
                let mut err = std::io::stderr().lock();
                let _ = write!(
                    err,
                    "\r{:7.2} s  cycles {:8}  overruns {:5}  worst latency {:7.1} µs   ",
                    started.elapsed().as_secs_f64(),
                    live.cycles.load(Ordering::Relaxed),
                    live.overruns.load(Ordering::Relaxed),
                    live.worst_latency_ns.load(Ordering::Relaxed) as f64 / 1e3
                );
                let _ = err.flush();
            }
        }
        if tty {
            eprintln!();
        }
        handle
            .join()
            .map_err(|_| RunError::Runtime("the real-time thread panicked".into()))
    })?;
    let Some(o) = result else {
        return Err(RunError::Runtime(
            "the real-time thread did not start".into(),
        ));
    };
    let mut report = RunReport {
        rt: o.rt,
        wake_mode: o.wake_mode,
        timing: o.timing,
        metrics: o.metrics,
        counters: o.counters,
        end_reason: o.end_reason,
        cycles: o.cycles,
        log_dropped: 0,
        log_path: None,
        topology: o.topology,
        period_ns,
        links: o.links,
    };
    let end_reason = report.end_reason;
    if let Some(logger) = logger {
        let dropped = logger.sink().dropped();
        report.log_dropped = dropped;
        let mut md = BTreeMap::new();
        md.insert("version".into(), env!("CARGO_PKG_VERSION").into());
        md.insert("host".into(), hostname());
        md.insert("kernel".into(), kernel_release());
        md.insert("policy_requested".into(), report.rt.requested.to_string());
        md.insert("policy_obtained".into(), report.rt.policy.to_string());
        md.insert("scheduling".into(), report.rt.to_string());
        md.insert("end_reason".into(), end_reason.as_str().into());
        let path = logger.path().to_path_buf();
        let stats = logger
            .finish(report.to_json(), md)
            .map_err(|e| RunError::Runtime(format!("finishing the MCAP log: {e}")))?;
        report.log_dropped = stats.dropped;
        report.log_path = Some(path);
    }
    Ok(report)
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

fn kernel_release() -> String {
    std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}
