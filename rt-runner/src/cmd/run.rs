//! `rt-runner run`: the closed loop paced in real time (the main job).
//!
//! Threads: the real-time loop thread (policy from config, memory locked), the MCAP
//! logger thread (fed by a bounded channel, never blocking the loop), and the main
//! thread (progress line, signals, final report). The topology (`run.controller`,
//! `run.actuators`) picks the links; the loop itself is [`crate::rt_loop::run_loop`].

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write as _};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::bench::{Bench, SafeReason, SafetyLimits, Trip, TripReason};
use crate::cmd::arming::{ArmArgs, RigGuard};
use crate::config::{ArmName, BenchConfig, ModelSetup, Placement, PolicyName, WakeName};
use crate::live::{LiveOptions, LiveTap, LiveView, OperatorStop};
use crate::log::mcap::file::LogTarget;
use crate::log::mcap::{LogSink, LoggerOptions, McapLogger, PendingLog};
use crate::log::split::SplitOptions;
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::report::RunReport;
use crate::rt::{apply_rt, CyclePacer, RtObtained, RtRequest, WakeMode};
use crate::rt_loop::{run_loop, LiveStats, LoopOutcome, RtLoop};
use crate::transport::{ActuatorLink, ControllerLink, InProcessActuators, InProcessController};

/// Options of `rt-runner run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Bench config (TOML), e.g. bench-configs/pothole-40kmh.toml.
    pub config: PathBuf,
    /// Scheduling policy, overriding `scheduling.policy`.
    #[arg(long, value_enum)]
    pub policy: Option<PolicyName>,
    /// SCHED_FIFO priority 1–99, overriding `scheduling.priority`.
    #[arg(long)]
    pub priority: Option<i32>,
    /// Refuse to run unless a real-time policy (deadline or fifo) is obtained.
    #[arg(long)]
    pub require_rt: bool,
    /// Run length, overriding `run.duration_s`: 10s, 500ms, 2m, 1h, or plain seconds.
    #[arg(long, value_name = "DURATION", value_parser = crate::cmd::args::parse_duration_s)]
    pub duration: Option<f64>,
    /// MCAP log path, overriding `log.path`.
    #[arg(long, value_name = "FILE", conflicts_with = "no_log")]
    pub log: Option<PathBuf>,
    /// Replace an existing log file (without it an existing log is refused, exit 2).
    #[arg(long)]
    pub overwrite: bool,
    /// Do not write an MCAP log.
    #[arg(long)]
    pub no_log: bool,
    /// Pin the loop thread to this CPU, overriding `scheduling.cpu`.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Print the end-of-run summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// A `KEY=VALUE` for the log's metadata (as `tag.KEY`), e.g. `--tag operator=jdoe
    /// --tag specimen=S-04 --tag test-id=T-17`; repeatable, each key once. A key is a letter
    /// then letters, digits, `_`, `-` or `.` (at most 32); a value 1–256 printable bytes.
    #[arg(long = "tag", value_name = "KEY=VALUE")]
    pub tags: Vec<crate::log::metadata::Tag>,
    /// Split the log into files of this much plant time each (10s, 5m, 1h; at least 1s),
    /// like rosbag2: `--log run.mcap` writes `run_000.mcap`, `run_001.mcap`, …, each
    /// finalised when it is closed; the last one also holds the final ramp, lists the set
    /// and holds `/summary`.
    #[arg(long, value_name = "DURATION", value_parser = parse_split_duration)]
    pub split_duration: Option<Duration>,
    /// Split the log into files of about this size (500MB, 1GiB, 64KiB; at least 64KiB):
    /// a file is closed at the first cycle after it reached the size, so it may exceed it
    /// by about one chunk. Combines with `--split-duration` (whichever comes first).
    #[arg(long, value_name = "SIZE", value_parser = crate::log::split::parse_size)]
    pub split_size: Option<u64>,
    /// `--arm`: needed to drive a real (non-virtual) CAN interface, and for every run
    /// with `safety.arm = "operator"`.
    #[command(flatten)]
    pub arm: ArmArgs,
    /// `--live [ADDR]` and its options: the Foxglove live view.
    #[command(flatten)]
    pub live: crate::cmd::args::LiveArgs,
}

/// Refuses a run that would drive real hardware without the operator's `--arm` (see
/// [`RigGuard`]). Virtual rigs (vcan, in process, shm) arm themselves unless
/// `safety.arm = "operator"`.
pub fn check_arming(cfg: &BenchConfig, guard: &RigGuard) -> Result<(), CmdError> {
    if guard.armed() {
        return Ok(());
    }
    if cfg.safety.arm == ArmName::Operator {
        return Err(CmdError::refused(
            "`safety.arm = \"operator\"`: this bench is armed by the operator; clear the rig and pass --arm",
        ));
    }
    if cfg.run.actuators == Placement::Can {
        guard.check_iface(cfg.can.rig_iface(), "would drive the rig")?;
    }
    Ok(())
}

/// `rt-runner run`. Exit codes: 0 completed, 1 fault (after the safe state; a latched
/// trip in any phase, the final ramp and a signal's ramp included), 2 refused (nothing
/// ran), 128 + N stopped by signal N (after the safe state; 130 SIGINT, 143 SIGTERM), 130
/// for an operator stop from the live view (the trip `operator_stop` in the summary).
pub fn main(args: &RunArgs) -> CmdResult {
    let live = args.live.options()?;
    let tags = crate::log::metadata::check_tags(&args.tags)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let mut cfg = crate::cmd::args::load_run_config(&args.config)?;
    let overrides = RunOverrides {
        policy: args.policy,
        priority: args.priority,
        require_rt: args.require_rt,
        duration_s: args.duration,
        log_path: args.log.clone(),
        no_log: args.no_log,
        cpu: args.cpu,
    };
    apply_overrides(&mut cfg, &overrides)?;
    check_arming(&cfg, &RigGuard::new("run", &args.arm))?;
    cfg.log.overwrite |= args.overwrite;
    if live.is_some() && !cfg.log.enabled {
        return Err(CmdError::refused(
            "--live: the live view is fed by the MCAP logger; drop --no-log (or set log.enabled = true)",
        ));
    }
    let ctx = RunContext {
        progress: !args.json,
        tags,
        live,
        split: SplitOptions {
            every: args.split_duration,
            max_bytes: args.split_size,
        },
    };
    let report = run(&cfg, &ctx)?;
    let text = if args.json {
        format!("{}\n", report.to_json())
    } else {
        let mut text = report.to_text();
        if let Some(p) = &report.log_path {
            text.push_str(&format!(
                "make a report: rt-runner report {}\n",
                p.display()
            ));
        }
        text
    };
    let reason = report.run.end_reason;
    if let Some(e) = &report.log_error {
        process::note(&format!("the MCAP log failed: {e}"));
    }
    let outcome = if reason.is_fault() {
        // A fault beats a stop by signal (a trip in the signal's ramp included); say that
        // a signal came too, so the operator knows why its exit code is not 128 + N.
        let during = match process::stop_signal() {
            0 => String::new(),
            sig => format!(" (signal {sig} also asked for a stop)"),
        };
        process::note(&format!(
            "run ended in the safe state after a fault: {}{during}",
            reason.as_str()
        ));
        Exit::Fault
    } else if report.log_error.is_some() {
        Exit::Fault
    } else if reason == SafeReason::Stopped {
        Exit::Interrupted
    } else {
        Exit::Completed
    };
    process::emit(&text, outcome)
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

/// Applies overrides and checks them the same way the config is checked.
pub fn apply_overrides(cfg: &mut BenchConfig, o: &RunOverrides) -> Result<(), CmdError> {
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
    cfg.validate().map_err(|e| CmdError::refused(e.to_string()))
}

fn wake_mode(cfg: &BenchConfig) -> WakeMode {
    match cfg.scheduling.wake {
        WakeName::AbsoluteSleep => WakeMode::AbsoluteSleep,
        WakeName::DeadlineYield => WakeMode::DeadlineYield,
    }
}

/// What a run takes besides its config.
#[derive(Clone, Debug, Default)]
pub struct RunContext {
    /// Show the live progress line on a terminal's stderr.
    pub progress: bool,
    /// The operator's `--tag`s, by key (checked by [`crate::log::metadata::check_tags`]).
    pub tags: BTreeMap<String, String>,
    /// `--split-duration`, `--split-size`: split the log into a set of files.
    pub split: SplitOptions,
    /// `--live`: the Foxglove live view.
    pub live: Option<LiveOptions>,
}

/// Parses a `--split-duration` with the CLI's duration parser: at least
/// [`MIN_SPLIT_DURATION`](crate::log::split::MIN_SPLIT_DURATION).
fn parse_split_duration(s: &str) -> Result<Duration, String> {
    let d = crate::cmd::args::parse_duration(s).map_err(|e| e.to_string())?;
    if d < crate::log::split::MIN_SPLIT_DURATION {
        return Err(format!("`{s}`: expected at least 1s"));
    }
    Ok(d)
}

/// Runs the configured bench in real time, with the transports the config names.
///
/// With `ctx.live`, the live view runs beside it (the log must be enabled); a live view
/// that cannot start is a refusal naming `--live`.
pub fn run(cfg: &BenchConfig, ctx: &RunContext) -> Result<RunReport, CmdError> {
    let setup = cfg
        .model_setup()
        .map_err(|e| CmdError::refused(e.to_string()))?;
    // Shared-memory links: the dead-node sweep and the single-instance lock come before
    // anything else (a refused second runner must not touch the first one's log), and
    // the liveness watcher lives on this thread for the whole run.
    let shm = crate::transport::shm::RunnerSession::open(cfg)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let peer = |slot| shm.as_ref().map(|s| s.peer(slot));
    let controller_peer = peer(crate::transport::shm::PeerSlot::Controller);
    match cfg.run.actuators {
        Placement::InProcess => with_controller(cfg, &setup, controller_peer, ctx, |_| {
            Ok(InProcessActuators::with_rig(
                setup.actuator,
                setup.rig,
                setup.dt_s,
            ))
        }),
        Placement::Can => with_controller(cfg, &setup, controller_peer, ctx, |sink| {
            let mut link = crate::transport::can::open(cfg)?;
            // Raw frames go to the MCAP `/can/frames` channel.
            link.set_frame_sink(sink);
            Ok(link)
        }),
        Placement::Shm => {
            let rig_peer =
                peer(crate::transport::shm::PeerSlot::Rig).expect("shm session for shm actuators");
            with_controller(cfg, &setup, controller_peer, ctx, |_sink| {
                Ok(crate::transport::shm::ShmActuators::connect(
                    &crate::transport::shm::ShmLinkConfig::rig(cfg, &setup),
                    &setup,
                    rig_peer,
                )?)
            })
        }
    }
}

/// Second half of the topology dispatch: picks the controller link.
fn with_controller<A, FA>(
    cfg: &BenchConfig,
    setup: &ModelSetup,
    shm_peer: Option<crate::transport::shm::PeerHandle>,
    ctx: &RunContext,
    make_actuators: FA,
) -> Result<RunReport, CmdError>
where
    A: ActuatorLink,
    FA: FnOnce(Option<LogSink>) -> Result<A, CmdError> + Send,
{
    // The designed loop's delay margin, once, before the loop (never in the cycle): the
    // `delay_margin` detector's limit is `safety.delay_margin.share` of it. A stimulus
    // closes no loop, so it has none.
    let delay_margin_ms = (cfg.stimulus.is_none())
        .then(|| crate::margins::design_margins(cfg))
        .flatten()
        .and_then(Result::ok)
        .and_then(|m| m.delay_margin_ms);
    let safety = SafetyLimits::from_section(&cfg.safety, &setup.actuator, setup.dt_s)
        .with_delay_margin_ms(delay_margin_ms);
    match cfg.run.controller {
        Placement::InProcess => run_bench(cfg, ctx, move |sink| {
            let controller = InProcessController(setup.control_law());
            Ok(Bench::new(setup, make_actuators(sink)?, controller, safety))
        }),
        Placement::Can => run_bench(cfg, ctx, move |sink| {
            let actuators = make_actuators(sink)?;
            let controller = crate::transport::can::open_controller(cfg)?;
            Ok(Bench::new(setup, actuators, controller, safety))
        }),
        Placement::Shm => {
            let peer = shm_peer.expect("shm session for an shm controller");
            run_bench(cfg, ctx, move |sink| {
                // Rig first: its hello proves the actuators answer before any controller
                // output could be commanded.
                let actuators = make_actuators(sink)?;
                let controller = crate::transport::shm::ShmController::connect(
                    &crate::transport::shm::ShmLinkConfig::controller(cfg, setup),
                    setup,
                    peer,
                )?;
                Ok(Bench::new(setup, actuators, controller, safety))
            })
        }
    }
}

/// Runs a bench in real time: logger, loop thread, progress, report.
///
/// `make_bench` runs on the loop thread after its scheduling policy and memory lock are
/// in place, so everything the loop touches is allocated there and thread-bound links
/// stay on their thread. Its error (a missing interface, a bench id in use) is reported
/// as a refusal to start: nothing has been commanded.
pub fn run_bench<A, C, F>(
    cfg: &BenchConfig,
    ctx: &RunContext,
    make_bench: F,
) -> Result<RunReport, CmdError>
where
    A: ActuatorLink,
    C: ControllerLink,
    F: FnOnce(Option<LogSink>) -> Result<Bench<A, C>, CmdError> + Send,
{
    let (target, pending) = claim_log(cfg, ctx.split)?;
    let mut logger: Option<McapLogger> = None;
    let sink = pending.as_ref().map(PendingLog::sink);
    let (view, tap) = start_live(cfg, ctx.live.as_ref(), sink.as_ref())?;
    let mut tap = tap;
    let live = Arc::new(LiveStats::default());
    let req = RtRequest::from_scheduling(&cfg.scheduling, cfg.run.period_us, &Default::default());
    let wake = wake_mode(cfg);
    let period_ns = cfg.run.period_us * 1000;
    let stop = process::stop_flag();
    let started = Instant::now();

    let (tx_started, rx_started) = std::sync::mpsc::channel::<Result<RtObtained, CmdError>>();
    // The main thread's answer once the run is accepted: start (the log exists) or not.
    let (tx_go, rx_go) = std::sync::mpsc::channel::<bool>();
    let loop_live = live.clone();
    // `--live-tune`: the loop takes accepted changes at its cycle boundaries.
    let tune = view
        .as_ref()
        .and_then(LiveView::tune_slot)
        .map(|slot| crate::live::tune::TuneReader::new(slot, cfg));
    let result = std::thread::scope(|scope| {
        let handle = std::thread::Builder::new()
            .name("halfcar-rt".into())
            .stack_size(8 << 20)
            .spawn_scoped(scope, move || {
                let rt = match apply_rt(&req) {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = tx_started.send(Err(CmdError::refused(format!("scheduling: {e}"))));
                        return None;
                    }
                };
                let mut bench = match make_bench(sink.clone()) {
                    Ok(b) => b,
                    Err(e) => {
                        // The links' errors carry their exit code: a wait (a handshake)
                        // ended by a signal is a stop, anything else a refusal.
                        let _ = tx_started.send(Err(e));
                        return None;
                    }
                };
                let _ = tx_started.send(Ok(rt.clone()));
                if !rx_go.recv().unwrap_or(false) {
                    // Nothing was commanded: close the links and end without a cycle.
                    bench.shutdown_links();
                    return None;
                }
                let mut lp = RtLoop::new(bench, cfg, sink, loop_live);
                if let Some(t) = tune {
                    lp.set_tune(t);
                }
                let mut pacer = CyclePacer::new(period_ns, wake);
                Some(run_loop(&mut pacer, &mut lp, stop, rt))
            })
            .map_err(|e| CmdError::fault(format!("cannot spawn the real-time thread: {e}")))?;

        match rx_started.recv() {
            Ok(Ok(rt)) => {
                // Accepted: now, and only now, the log file is created (on this thread,
                // so the logger does not inherit the loop's real-time policy).
                if let Some(p) = pending {
                    let started = match tap.take() {
                        Some(t) => p.start_with_tap(Box::new(t)),
                        None => p.start(),
                    };
                    match started {
                        Ok(l) => {
                            l.set_file_metadata(crate::log::metadata::run_metadata(
                                &cfg.source_text,
                                &rt,
                                &ctx.tags,
                            ));
                            logger = Some(l);
                        }
                        Err(e) => {
                            let _ = tx_go.send(false);
                            let _ = handle.join();
                            return Err(CmdError::refused(format!(
                                "config error: `log.path`: {e}"
                            )));
                        }
                    }
                }
                let _ = tx_go.send(true);
                process::note(&rt.to_string());
                if let Some(v) = &view {
                    process::note(&v.banner());
                }
            }
            Ok(Err(e)) => {
                let _ = handle.join();
                return Err(e);
            }
            Err(_) => {}
        }
        show_progress(&handle, &live, started, ctx.progress);
        handle
            .join()
            .map_err(|_| CmdError::fault("the real-time thread panicked"))
    })?;
    let Some(o) = result else {
        return Err(CmdError::fault("the real-time thread did not start"));
    };
    let report = finish_report(cfg, o, logger, period_ns, view, &ctx.tags);
    drop(target);
    Ok(report)
}

/// Claims the log path (locked, checked against the inputs and existing files,
/// directories created) and prepares the logger, before anything starts, so a path that
/// cannot be used is refused with nothing run. The file itself is created only once the
/// run is accepted (the bench is built and the scheduling obtained): a refused run
/// touches no log.
fn claim_log(
    cfg: &BenchConfig,
    split: SplitOptions,
) -> Result<(Option<LogTarget>, Option<PendingLog>), CmdError> {
    let target = if cfg.log.enabled {
        let path = PathBuf::from(&cfg.log.path);
        let inputs = crate::output::config_files(cfg);
        if split.enabled() && !cfg.log.overwrite {
            // The whole set is refused, not just its first name: a shorter run must not
            // leave an earlier run's later members looking like its own.
            if let Some(old) = crate::log::split::existing_members(&path).first() {
                return Err(CmdError::refused(format!(
                    "config error: `log.path`: {} already exists (a file of an earlier split log on {}): pass `--overwrite` (or set `log.overwrite = true`) to replace it, or choose another path",
                    old.display(),
                    path.display()
                )));
            }
        }
        let target = crate::log::mcap::file::LogTarget::claim(&path, cfg.log.overwrite, &inputs)
            .map_err(|e| CmdError::refused(format!("config error: `log.path`: {e}")))?;
        // A hard link to an input is refused too (LogTarget compares resolved paths);
        // the lock goes with `target`, and nothing else was created.
        let mut by_inode = crate::output::Inputs::new();
        by_inode.extend(inputs);
        by_inode
            .check_not_input("`log.path` (`--log`)", &path, &path)
            .map_err(|e| CmdError::refused(format!("config error: {e}")))?;
        Some(target)
    } else {
        None
    };
    let pending = match &target {
        Some(t) => {
            let opts = LoggerOptions {
                channel_capacity: cfg.log.channel_capacity,
                config_toml: cfg.source_text.clone(),
                // The vehicle and road as resolved now, so a report never re-reads files
                // that may have changed since.
                extra_attachments: crate::report::embed::resolved_attachments(cfg)
                    .map_err(|e| CmdError::refused(format!("config error: {e}")))?,
                flush_interval: Duration::from_millis(cfg.log.flush_interval_ms),
                compression: match cfg.log.compression {
                    crate::config::CompressionName::Zstd => crate::log::mcap::LogCompression::Zstd,
                    crate::config::CompressionName::Lz4 => crate::log::mcap::LogCompression::Lz4,
                    crate::config::CompressionName::None => crate::log::mcap::LogCompression::None,
                },
                write_partial: true,
                split,
                ..LoggerOptions::new(t.path())
            };
            Some(
                McapLogger::prepare(opts)
                    .map_err(|e| CmdError::refused(format!("config error: `log.path`: {e}")))?,
            )
        }
        None => None,
    };
    Ok((target, pending))
}

/// Until the loop thread ends: the live line on a terminal's stderr every 200 ms (with
/// `progress`), else a quiet 20 ms poll.
fn show_progress<T>(
    handle: &std::thread::ScopedJoinHandle<'_, T>,
    live: &LiveStats,
    started: Instant,
    progress: bool,
) {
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
        process::stderr_line(format_args!(""));
    }
}

/// The run's report: the passive baseline over the same simulated horizon, and the log
/// finalised with the summary in it (a failed finalisation is in the report, not an
/// error: the report is still printed).
fn finish_report(
    cfg: &BenchConfig,
    o: LoopOutcome,
    logger: Option<McapLogger>,
    period_ns: u64,
    view: Option<LiveView>,
    tags: &BTreeMap<String, String>,
) -> RunReport {
    // A run cut short by a signal or a fault compares with the same stretch of road.
    let horizon_s = o.metrics.samples as f64 * cfg.dt_s();
    // With a stimulus no law ran: no law to report, nor a baseline to compare it with.
    let control = cfg
        .model_setup()
        .ok()
        .filter(|_| cfg.stimulus.is_none())
        .map(|setup| crate::report::ControlSummary::of(&setup, horizon_s, cfg.road.speed_kmh))
        .map(|mut c| {
            c.margins = crate::margins::design_margins(cfg);
            c
        });
    let mut report = RunReport {
        control,
        run: o,
        log_dropped: 0,
        log_path: None,
        log_error: None,
        period_ns,
    };
    let end_reason = report.run.end_reason;
    let stop = view.as_ref().and_then(LiveView::operator_stop);
    if let Some(stop) = &stop {
        report.run.trips.push(operator_stop_trip(stop));
    }
    if let Some(logger) = logger {
        let dropped = logger.sink().dropped();
        report.log_dropped = dropped;
        let mut md = crate::log::metadata::run_metadata(&cfg.source_text, &report.run.rt, tags);
        md.insert(
            "policy_requested".into(),
            report.run.rt.requested.to_string(),
        );
        md.insert("policy_obtained".into(), report.run.rt.policy.to_string());
        md.insert("scheduling".into(), report.run.rt.to_string());
        md.insert("end_reason".into(), end_reason.as_str().into());
        md.extend(crate::margins::metadata(
            report.control.as_ref().and_then(|c| c.margins.as_ref()),
        ));
        let partial = logger.file_path().to_path_buf();
        let sink = logger.sink();
        let mut summary = report.to_json();
        if let Some(v) = &view {
            summary["live"] = v.summary();
        }
        match logger.finish(summary, md) {
            Ok(stats) => {
                report.log_dropped = stats.dropped;
                report.log_path = Some(stats.path);
            }
            Err(e) => {
                // The report is still printed and returned, with the failure in it; what
                // was written stays in the partial file, readable up to its last chunk.
                report.log_dropped = sink.dropped();
                report.log_path = Some(partial);
                report.log_error = Some(e.to_string());
            }
        }
    }
    report
}

/// Starts the live view before anything runs (an address in use is a refusal naming
/// `--live`), and returns the tap the logger will carry.
fn start_live(
    cfg: &BenchConfig,
    live: Option<&LiveOptions>,
    sink: Option<&LogSink>,
) -> Result<(Option<LiveView>, Option<LiveTap>), CmdError> {
    let Some(opts) = live else {
        return Ok((None, None));
    };
    let Some(sink) = sink else {
        return Err(CmdError::refused(
            "--live: the live view is fed by the MCAP logger; enable the log",
        ));
    };
    let (view, tap) =
        LiveView::start(opts, cfg, sink.clone()).map_err(|e| CmdError::refused(e.to_string()))?;
    Ok((Some(view), Some(tap)))
}

/// The operator stop as a trip of the summary: the safe ramp, both axles.
fn operator_stop_trip(stop: &OperatorStop) -> Trip {
    Trip {
        reason: TripReason::OperatorStop,
        action: controller::TripAction::Ramp,
        cycle: stop.cycle,
        axle: -1,
        value: f64::NAN,
        limit: f64::NAN,
    }
}
