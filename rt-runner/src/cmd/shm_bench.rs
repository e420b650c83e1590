//! `rt-runner shm-bench`: round-trip latency of the runner ↔ controller exchange (the real
//! [`ShmController`] against a real `rt-runner controller` process), measured in the same
//! run as a bare iceoryx2 ping-pong of the same payloads against a trivial echo process.
//!
//! The two alternate in blocks, so a change of machine load during the run hits both
//! alike; only one peer is ever active, so the two never compete for a CPU.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use controller::SuspensionSensors;
use serde_json::json;

use crate::cmd::args::PeerArgs;
use crate::cmd::controller::report;
use crate::config::{BenchConfig, ModelSetup, PolicyName};
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::rt::{
    apply_rt, monotonic_now_ns, CyclePacer, RtObtained, RtRequest, SchedError, WakeMode,
};
use crate::transport::shm::exchange::{ConnectError, Exchange, ExchangeSpec};
use crate::transport::shm::service::{Role, ServiceNames};
use crate::transport::shm::session::RunnerSession;
use crate::transport::shm::watch::{PeerHandle, PeerSlot};
use crate::transport::shm::wire::{
    controller_fingerprint, ActuatorCommandSample, SensorFeedbackSample,
};
use crate::transport::shm::{ShmController, ShmControllerCounters, ShmLinkConfig};
use crate::transport::ControllerLink;

/// Target for the p99 round trip, µs.
pub const TARGET_P99_US: f64 = 10.0;
/// Target for the exchange/bare ratio at p99.
pub const TARGET_RATIO: f64 = 1.5;

/// Options of `rt-runner shm-bench`.
#[derive(Debug, clap::Args)]
pub struct ShmBenchArgs {
    /// Bench config (default: the built-in paper configuration; `-` reads it from stdin).
    pub config: Option<PathBuf>,
    /// Measured exchanges per transport.
    #[arg(long, default_value_t = 20_000)]
    pub exchanges: u64,
    /// Exchanges per block; the transports alternate block by block. The first 20 of a
    /// block wake a blocked peer and are not measured.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..))]
    pub block: u64,
    /// Bench id, overriding the config's (default `shm-bench` without a config).
    #[arg(long)]
    pub bench_id: Option<String>,
    /// Pin the runner side to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Pin the controller and the echo to this CPU.
    #[arg(long)]
    pub peer_cpu: Option<usize>,
    /// SCHED_FIFO priority of the runner side (peers run one below).
    #[arg(long)]
    pub priority: Option<i32>,
    /// Scheduling policy of all three processes.
    #[arg(long, value_enum)]
    pub policy: Option<PolicyName>,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also measure a foreign controller: this Python script (e.g.
    /// `examples/python/controller.py`, run by `$HALFCAR_PYTHON` or `python3`) on bench id
    /// `<bench id>-py`, in the same alternation of blocks.
    #[arg(long, value_name = "SCRIPT")]
    pub python: Option<PathBuf>,
}

/// Options of the hidden `rt-runner shm-echo` (the peer of the bare ping-pong).
#[derive(Debug, clap::Args)]
pub struct ShmEchoArgs {
    /// Config, bench id and scheduling.
    #[command(flatten)]
    pub peer: PeerArgs,
}

/// Runs the echo: answers each ping with a pong of the same `seq`, nothing else.
pub fn echo_main(args: &ShmEchoArgs) -> CmdResult {
    let tag = "rt-runner shm-echo";
    let (cfg, setup) = args.peer.load()?;
    let names = ServiceNames::new(&cfg.run.bench_id);
    let spec = args.peer.spec(
        &cfg,
        &setup,
        Role::Echo,
        (names.bench_ping, names.bench_pong),
        controller_fingerprint(&setup),
        true,
    );
    let (end, stats) = args
        .peer
        .serve(tag, &cfg, &spec, |s: &SensorFeedbackSample, _| {
            ActuatorCommandSample {
                seq: s.seq,
                ..Default::default()
            }
        });
    report(
        tag,
        &cfg.run.bench_id,
        &end,
        &format!("echoed {}", stats.served),
    )
}

/// Latency summary of one transport, µs.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Latency {
    /// Measured exchanges.
    pub n: u64,
    /// Exchanges with no answer inside the budget (not in the percentiles).
    pub missed: u64,
    /// Median, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
}

impl Latency {
    fn of(h: &hdrhistogram::Histogram<u64>, missed: u64) -> Self {
        let q = |x: f64| h.value_at_quantile(x) as f64 / 1e3;
        Self {
            n: h.len(),
            missed,
            p50_us: q(0.5),
            p90_us: q(0.9),
            p99_us: q(0.99),
            p999_us: q(0.999),
            max_us: h.max() as f64 / 1e3,
        }
    }

    fn row(&self, label: &str) -> String {
        format!(
            "{label:<24}{:>8}{:>9.2}{:>9.2}{:>9.2}{:>9.2}{:>9.2}{:>8}",
            self.n, self.p50_us, self.p90_us, self.p99_us, self.p999_us, self.max_us, self.missed
        )
    }
}

struct Peers {
    children: Vec<(&'static str, Child)>,
}

impl Peers {
    fn spawn(
        what: &'static str,
        sub: &str,
        config_arg: &Path,
        stdin_text: Option<&str>,
        extra: &[String],
    ) -> Result<(&'static str, Child), CmdError> {
        let exe =
            std::env::current_exe().map_err(|e| CmdError::fault(format!("own executable: {e}")))?;
        let mut c = Command::new(exe);
        c.arg(sub).arg(config_arg).args(extra);
        Self::spawn_command(what, c, stdin_text)
    }

    fn spawn_command(
        what: &'static str,
        mut c: Command,
        stdin_text: Option<&str>,
    ) -> Result<(&'static str, Child), CmdError> {
        c.stdin(if stdin_text.is_some() {
            Stdio::piped()
        } else {
            Stdio::null()
        });
        c.stdout(Stdio::null()).stderr(Stdio::piped());
        let mut child = c
            .spawn()
            .map_err(|e| CmdError::fault(format!("cannot start the {what} ({c:?}): {e}")))?;
        if let (Some(text), Some(mut stdin)) = (stdin_text, child.stdin.take()) {
            let _ = stdin.write_all(text.as_bytes());
        }
        Ok((what, child))
    }

    /// Waits for the peers to exit (they do once stopped); kills stragglers.
    fn finish(mut self) -> Vec<String> {
        let mut problems = Vec::new();
        let t0 = Instant::now();
        for (what, c) in &mut self.children {
            loop {
                match c.try_wait() {
                    Ok(Some(st)) if st.success() => break,
                    Ok(Some(st)) => {
                        let mut err = String::new();
                        if let Some(mut e) = c.stderr.take() {
                            let _ = std::io::Read::read_to_string(&mut e, &mut err);
                        }
                        problems.push(format!("{what} exited with {st}: {}", err.trim()));
                        break;
                    }
                    Ok(None) if t0.elapsed() < Duration::from_secs(3) => {
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    _ => {
                        let _ = c.kill();
                        let _ = c.wait();
                        problems.push(format!("{what} did not exit; killed"));
                        break;
                    }
                }
            }
        }
        self.children.clear();
        problems
    }
}

impl Drop for Peers {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The config of a benchmark: the file (or a minimal built-in one, handed to the peers
/// on their stdin as `-`), with the command line applied and validated.
struct BenchSetup {
    cfg: BenchConfig,
    /// What the peers get as their config argument.
    config_arg: PathBuf,
    /// The built-in config's text, for the peers' stdin.
    stdin_text: Option<String>,
}

impl BenchSetup {
    fn load(args: &ShmBenchArgs) -> Result<Self, CmdError> {
        let refused = CmdError::refused;
        let (mut cfg, config_arg, stdin_text) = match &args.config {
            // From stdin: the peers get the same text on theirs, as for the built-in one.
            Some(p) if p.as_path() == Path::new("-") => {
                let text =
                    crate::cmd::args::read_stdin_text(crate::config::MAX_TOML_BYTES, "config")?;
                (
                    crate::cmd::args::load_config_text(&text)?,
                    p.clone(),
                    Some(text),
                )
            }
            Some(p) => (
                BenchConfig::load(p).map_err(|e| refused(e.to_string()))?,
                p.clone(),
                None,
            ),
            None => {
                let text = "[run]\nbench_id = \"shm-bench\"\n[log]\nenabled = false\n".to_string();
                (
                    BenchConfig::from_toml(&text, Path::new("."))
                        .map_err(|e| refused(e.to_string()))?,
                    PathBuf::from("-"),
                    Some(text),
                )
            }
        };
        if let Some(id) = &args.bench_id {
            cfg.run.bench_id = id.clone();
        }
        if let Some(p) = args.policy {
            cfg.scheduling.policy = p;
        }
        if let Some(p) = args.priority {
            cfg.scheduling.priority = p;
        }
        cfg.scheduling.cpu = args.cpu;
        cfg.validate()
            .and_then(|()| cfg.validate_shm())
            .map_err(|e| refused(e.to_string()))?;
        Ok(Self {
            cfg,
            config_arg,
            stdin_text,
        })
    }

    /// The peers' priority: one below the runner's, so a spinning peer never starves it.
    fn peer_priority(&self) -> i32 {
        (self.cfg.scheduling.priority - 1).max(1)
    }

    /// The extra arguments of the Rust peers (`controller`, `shm-echo`).
    fn peer_args(&self, args: &ShmBenchArgs) -> Vec<String> {
        let mut extra = vec!["--bench-id".to_string(), self.cfg.run.bench_id.clone()];
        extra.extend(["--priority".to_string(), self.peer_priority().to_string()]);
        if let Some(p) = args.policy {
            extra.extend([
                "--policy".to_string(),
                match p {
                    PolicyName::Other => "other",
                    _ => "fifo",
                }
                .to_string(),
            ]);
        }
        if let Some(c) = args.peer_cpu {
            extra.extend(["--cpu".to_string(), c.to_string()]);
        }
        extra
    }

    /// Starts the foreign (Python) controller `script` under bench id `py_id`.
    fn spawn_python(
        &self,
        script: &Path,
        py_id: &str,
        args: &ShmBenchArgs,
    ) -> Result<(&'static str, Child), CmdError> {
        let python = std::env::var("HALFCAR_PYTHON").unwrap_or_else(|_| "python3".into());
        let mut c = Command::new(python);
        c.arg(script)
            .arg(&self.config_arg)
            .args(["--bench-id", py_id]);
        // The same policy and priority as the Rust peers (0: SCHED_OTHER).
        let prio = match self.cfg.scheduling.policy {
            PolicyName::Other => 0,
            _ => self.peer_priority(),
        };
        c.args(["--priority", &prio.to_string()]);
        if let Some(cpu) = args.peer_cpu {
            c.args(["--cpu", &cpu.to_string()]);
        }
        Peers::spawn_command("python controller", c, self.stdin_text.as_deref())
    }
}

/// What the benchmark thread connects to and how long it measures.
struct Plan<'a> {
    cfg: &'a BenchConfig,
    setup: &'a ModelSetup,
    ping_spec: ExchangeSpec,
    controller_peer: PeerHandle,
    echo_peer: PeerHandle,
    /// The Python controller's bench id and peer handle, if there is one.
    python: Option<(String, PeerHandle)>,
    /// Exchanges per transport.
    n: u64,
    /// Exchanges per block before switching transport.
    block: u64,
}

/// The benchmark thread's result.
struct Measured {
    rt: RtObtained,
    full: Latency,
    bare: Latency,
    counters: ShmControllerCounters,
    py: Option<(Latency, ShmControllerCounters)>,
}

/// One bare ping-pong: sends `seq` to the echo peer and spins for its answer until
/// `budget_ns` after `t0`. True if it came back in time.
fn ping_round_trip(
    ping: &mut Exchange<SensorFeedbackSample, ActuatorCommandSample>,
    seq: u64,
    t0: u64,
    budget_ns: u64,
) -> bool {
    let sample = SensorFeedbackSample {
        seq,
        runner_mono_ns: t0,
        ..Default::default()
    };
    let ok = ping.publisher.send_copy(sample).is_ok();
    let _ = ping.notifier.notify();
    if !ok {
        return false;
    }
    loop {
        if let Ok(Some(a)) = ping.subscriber.receive() {
            if a.seq == seq {
                return true;
            }
            continue;
        }
        if monotonic_now_ns() - t0 > budget_ns {
            return false;
        }
        core::hint::spin_loop();
    }
}

/// Why the benchmark thread could not measure.
#[derive(Debug, thiserror::Error)]
enum MeasureError {
    /// The measuring thread's scheduling could not be applied.
    #[error("scheduling: {0}")]
    Scheduling(#[from] SchedError),
    /// A peer could not be connected (or a stop signal ended the wait).
    #[error(transparent)]
    Connect(#[from] ConnectError),
    /// The thread panicked.
    #[error("the benchmark thread panicked")]
    Panicked,
}

impl From<MeasureError> for CmdError {
    /// A stop signal while connecting is a stop (exit 128 + N, 130 for SIGINT); everything else is a fault
    /// (exit 1): the peers had been started.
    fn from(e: MeasureError) -> Self {
        match e {
            MeasureError::Connect(c) if c.exit() == Exit::Interrupted => c.into(),
            other => CmdError::fault(other.to_string()),
        }
    }
}

/// The benchmark thread: connects to the peers, then alternates the transports block by
/// block until each has `plan.n` measured exchanges.
fn measure(plan: Plan<'_>) -> Result<Measured, MeasureError> {
    let cfg = plan.cfg;
    let setup = plan.setup;
    let req = RtRequest::from_scheduling(&cfg.scheduling, cfg.run.period_us, &Default::default());
    let period_ns = cfg.run.period_us * 1000;
    let budget_ns = cfg.shm.answer_budget_us * 1000;
    let (n, block) = (plan.n, plan.block);
    let rt = apply_rt(&req)?;
    let mut ctrl = ShmController::connect(
        &ShmLinkConfig::controller(cfg, setup),
        setup,
        plan.controller_peer,
    )?;
    let mut ping: Exchange<SensorFeedbackSample, ActuatorCommandSample> =
        Exchange::connect(plan.ping_spec, plan.echo_peer)?;
    let mut py_ctrl = match plan.python {
        Some((py_id, peer)) => {
            let link = ShmLinkConfig {
                bench_id: py_id,
                ..ShmLinkConfig::controller(cfg, setup)
            };
            Some(ShmController::connect(&link, setup, peer)?)
        }
        None => None,
    };
    // Phase 0: our controller, 1: the bare ping-pong, 2: the Python controller.
    let phases = if py_ctrl.is_some() { 3 } else { 2 };
    let new_hist = || {
        hdrhistogram::Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3)
            .expect("static histogram bounds")
    };
    let mut h = [new_hist(), new_hist(), new_hist()];
    let mut miss = [0u64; 3];
    let mut seq = [0u64; 3];
    let warm = 20;
    let mut pacer = CyclePacer::new(period_ns, WakeMode::AbsoluteSleep);
    let mut phase = 0;
    let done = |h: &[hdrhistogram::Histogram<u64>; 3], miss: &[u64; 3]| {
        (0..phases).all(|p| h[p].len() + miss[p] >= n)
    };
    while !done(&h, &miss) {
        for k in 0..block {
            let w = pacer.wait_next();
            let measured = k >= warm && h[phase].len() + miss[phase] < n;
            let t0 = monotonic_now_ns();
            let ok = if phase == 1 {
                ping_round_trip(&mut ping, seq[1], t0, budget_ns)
            } else {
                let x = seq[phase] as f64 * 1e-3;
                let sensors = SuspensionSensors {
                    body_corner_velocity_mps: [0.1 * x.sin(), 0.1 * x.cos()],
                    suspension_velocity_mps: [0.05 * x.cos(), 0.05 * x.sin()],
                    ..SuspensionSensors::default()
                };
                let c = match phase {
                    0 => &mut ctrl,
                    _ => py_ctrl
                        .as_mut()
                        .expect("a third phase has a Python controller"),
                };
                c.update(seq[phase], &sensors, w.scheduled_ns + budget_ns * 2)
                    .is_ok()
            };
            let dt = monotonic_now_ns() - t0;
            seq[phase] += 1;
            if measured {
                if ok {
                    let _ = h[phase].record(dt.max(1));
                } else {
                    miss[phase] += 1;
                }
            }
        }
        phase = (phase + 1) % phases;
    }
    ctrl.stop();
    ping.stop();
    let py = py_ctrl.as_mut().map(|c| {
        c.stop();
        (Latency::of(&h[2], miss[2]), *c.counters())
    });
    Ok(Measured {
        rt,
        full: Latency::of(&h[0], miss[0]),
        bare: Latency::of(&h[1], miss[1]),
        counters: *ctrl.counters(),
        py,
    })
}

/// The report of a benchmark: one JSON object with `json`, else the table.
fn report_text(
    cfg: &BenchConfig,
    plan: (u64, u64),
    m: &Measured,
    problems: &[String],
    json: bool,
) -> String {
    use std::fmt::Write as _;
    let (n, block) = plan;
    let bench_id = &cfg.run.bench_id;
    let Measured {
        rt,
        full,
        bare,
        counters,
        py,
    } = m;
    let ratio_p50 = full.p50_us / bare.p50_us;
    let ratio_p99 = full.p99_us / bare.p99_us;
    let p99_pass = full.p99_us <= TARGET_P99_US;
    let ratio_pass = ratio_p99 <= TARGET_RATIO;
    if json {
        let v = json!({
            "bench_id": bench_id,
            "exchanges": n,
            "block": block,
            "period_us": cfg.run.period_us,
            "answer_budget_us": cfg.shm.answer_budget_us,
            "scheduling": rt.to_string(),
            "controller_exchange": full,
            "bare_ping_pong": bare,
            "controller_counters": counters,
            "python_controller_exchange": py.map(|p| p.0),
            "python_controller_counters": py.map(|p| p.1),
            "ratio_python_rust": py.map(|p| json!({
                "p50": p.0.p50_us / full.p50_us, "p99": p.0.p99_us / full.p99_us,
            })),
            "ratio": { "p50": ratio_p50, "p99": ratio_p99 },
            "targets": {
                "p99_us": TARGET_P99_US, "p99_pass": p99_pass,
                "ratio_p99": TARGET_RATIO, "ratio_pass": ratio_pass,
            },
            "peer_problems": problems,
        });
        return format!("{v}\n");
    }
    let mut o = String::new();
    let _ = writeln!(
        o,
        "shm round trip, bench '{bench_id}': {n} exchanges per transport in blocks of {block}, period {} µs, budget {} µs",
        cfg.run.period_us, cfg.shm.answer_budget_us
    );
    let _ = writeln!(o, "scheduling: {rt}");
    let _ = writeln!(
        o,
        "{:<24}{:>8}{:>9}{:>9}{:>9}{:>9}{:>9}{:>8}",
        "µs", "n", "p50", "p90", "p99", "p99.9", "max", "missed"
    );
    let _ = writeln!(o, "{}", full.row("controller exchange"));
    let _ = writeln!(o, "{}", bare.row("bare iceoryx2 ping-pong"));
    if let Some((p, _)) = &py {
        let _ = writeln!(o, "{}", p.row("python controller.py"));
    }
    let _ = writeln!(
        o,
        "ratio exchange/bare: p50 {ratio_p50:.2}, p99 {ratio_p99:.2}"
    );
    if let Some((p, _)) = &py {
        let _ = writeln!(
            o,
            "ratio python/rust controller: p50 {:.2}, p99 {:.2}",
            p.p50_us / full.p50_us,
            p.p99_us / full.p99_us
        );
    }
    let _ = writeln!(
        o,
        "targets: p99 <= {TARGET_P99_US} µs {}; p99 ratio <= {TARGET_RATIO} {}",
        if p99_pass { "PASS" } else { "FAIL" },
        if ratio_pass { "PASS" } else { "FAIL" }
    );
    for p in problems {
        let _ = writeln!(o, "peer: {p}");
    }
    o
}

/// Runs `rt-runner shm-bench`.
pub fn main(args: &ShmBenchArgs) -> CmdResult {
    let refused = CmdError::refused;
    let b = BenchSetup::load(args)?;
    let cfg = &b.cfg;
    let setup = cfg.model_setup().map_err(|e| refused(e.to_string()))?;
    let bench_id = cfg.run.bench_id.clone();
    let rt_wanted = cfg.scheduling.policy != PolicyName::Other;

    let session =
        RunnerSession::open_for(&bench_id, rt_wanted).map_err(|e| refused(e.to_string()))?;
    let extra = b.peer_args(args);
    let text = b.stdin_text.as_deref();
    let mut peers = Peers {
        children: vec![
            Peers::spawn("controller", "controller", &b.config_arg, text, &extra)?,
            Peers::spawn("echo", "shm-echo", &b.config_arg, text, &extra)?,
        ],
    };
    // The foreign controller gets a bench id (and so a runner lock) of its own.
    let py_id = format!("{bench_id}-py");
    let py_session = match &args.python {
        Some(script) => {
            let session =
                RunnerSession::open_for(&py_id, rt_wanted).map_err(|e| refused(e.to_string()))?;
            peers.children.push(b.spawn_python(script, &py_id, args)?);
            Some(session)
        }
        None => None,
    };

    let names = ServiceNames::new(&bench_id);
    let plan = Plan {
        cfg,
        setup: &setup,
        ping_spec: ExchangeSpec {
            bench_id: bench_id.clone(),
            request_service: names.bench_ping,
            answer_service: names.bench_pong,
            peer: Role::Echo,
            fingerprint: controller_fingerprint(&setup),
            connect_timeout_ns: cfg.shm.connect_timeout_ms * 1_000_000,
            peer_command: "rt-runner shm-echo",
            fields: crate::transport::shm::wire::controller_fields(&setup),
            stop: crate::process::stop_flag(),
        },
        controller_peer: session.peer(PeerSlot::Controller),
        echo_peer: session.peer(PeerSlot::Rig),
        python: py_session
            .as_ref()
            .map(|s| (py_id.clone(), s.peer(PeerSlot::Controller))),
        n: args.exchanges.max(1),
        block: args.block,
    };
    let (n, block) = (plan.n, plan.block);
    // On a thread of its own: the scheduling it asks for is the measuring thread's only.
    let outcome = std::thread::scope(|s| {
        s.spawn(|| measure(plan))
            .join()
            .map_err(|_| MeasureError::Panicked)?
    });
    let problems = peers.finish();
    drop(session);
    drop(py_session);
    let m = outcome?;
    process::emit(
        &report_text(cfg, (n, block), &m, &problems, args.json),
        Exit::Completed,
    )
}
