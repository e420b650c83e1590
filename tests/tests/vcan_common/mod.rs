//! Shared helpers of the vcan suite (`tests/vcan_*.rs`).
//!
//! Every test uses its own base CAN ID, so the tests of one binary can also run in
//! parallel on one vcan interface (natively) without answering each other's frames.

#![allow(dead_code)]

use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use can_protocol::{
    ActuatorCommand as CommandMsg, ActuatorMode, Axle, CanFrame, CanIdMap, FrameKind,
};
use rt_runner::bench::{Bench, BenchCounters, BenchPhase, SafeReason, SafetyLimits, Trip};
use rt_runner::cmd::child::RigProcess;
use rt_runner::config::BenchConfig;
use rt_runner::rt::{monotonic_now_ns, CyclePacer, WakeMode};
use rt_runner::transport::can::{CanCounters, FrameIo, RawCanSocket, RecvEvent};
use rt_runner::transport::InProcessController;

/// The rt-runner CLI built for this suite.
pub fn exe() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_vcan-rt-runner"))
}

/// True inside the qemu guest (timing is slow and noisy there).
pub fn guest() -> bool {
    std::env::var_os("VCAN_GUEST").is_some()
}

/// The vcan interface; panics loudly if it does not exist (never a silent pass).
pub fn iface() -> String {
    let name = std::env::var("HALFCAR_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into());
    assert!(
        Path::new(&format!("/sys/class/net/{name}")).exists(),
        "vcan interface `{name}` does not exist: the vcan suite needs SocketCAN \
         (run it with .ci/vcan-suite.sh, or create it: modprobe vcan; ip link add dev {name} type vcan; ip link set up {name})"
    );
    name
}

/// Per-cycle answer budget of the test loops: generous, so that a scheduling hiccup of
/// the (emulated) machine is not mistaken for a fault.
pub fn budget_ns() -> u64 {
    if guest() {
        100_000_000
    } else {
        20_000_000
    }
}

/// The pacer of the lockstep test loops: the run's own absolute-time grid
/// ([`CyclePacer`], a late answer still waited for up to [`budget_ns`]), so that cycle
/// k starts no sooner than k periods in. The bench counts its timeouts in cycles and
/// rig-sim's heartbeat runs on a clock, while its faults count answers: unpaced cycles,
/// as fast as the answers come (~0.35 ms in the guest), would make a cycle-counted
/// connect timeout, or a fault onset, shorter in time than in any real run (measured: a
/// low-pressure onset at answer 300 came before the rig's first 100 ms heartbeat had
/// made it ready).
pub fn lockstep_pacer(cfg: &BenchConfig) -> CyclePacer {
    CyclePacer::new(cfg.run.period_us * 1000, WakeMode::AbsoluteSleep)
}

/// Supervisor timeout of the test benches, cycles.
pub const TIMEOUT_CYCLES: u32 = 10;

/// A bench config on `iface` with base ID `base_id`: paper vehicle and controller, a
/// sine-sweep road that demands kN forces from the start.
pub fn config(base_id: u16) -> BenchConfig {
    let mut cfg = rt_runner::testing::sine_sweep_config();
    cfg.can.iface = iface();
    cfg.can.base_id = base_id;
    cfg.safety.feedback_timeout_cycles = TIMEOUT_CYCLES;
    cfg.validate().expect("test config is valid");
    cfg
}

/// The rig watchdog of the test rigs, ms: longer than one cycle's answer wait plus a
/// hiccup. The test loops wait up to [`budget_ns`] for an answer before the next command,
/// and rig-sim latches its safe state for good on a silence longer than its watchdog.
pub fn rig_watchdog_ms() -> u64 {
    (5 * budget_ns() / 1_000_000).max(100)
}

/// Starts `rig-sim` for `cfg`'s interface and base ID with extra `args` (and
/// `--watchdog-ms` [`rig_watchdog_ms`] unless `args` set it).
pub fn rig(cfg: &BenchConfig, args: &[&str]) -> RigProcess {
    let mut a: Vec<String> = vec![
        "--iface".into(),
        cfg.can.iface.clone(),
        "--base-id".into(),
        format!("{:#x}", cfg.can.base_id),
        "--quiet".into(),
    ];
    if !args.contains(&"--watchdog-ms") {
        a.extend(["--watchdog-ms".into(), rig_watchdog_ms().to_string()]);
    }
    a.extend(args.iter().map(|s| s.to_string()));
    RigProcess::spawn(exe(), &a, Duration::from_secs(30)).expect("rig-sim starts")
}

/// Captures every frame on the interface in a thread (a third socket), with its
/// receive time (CLOCK_MONOTONIC, ns).
pub struct Capture {
    frames: Arc<Mutex<Vec<(CanFrame, u64)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Capture {
    /// Starts capturing (the socket is open when this returns).
    pub fn start(iface: &str) -> Self {
        let mut sock = RawCanSocket::open_monitor(iface).expect("monitor socket");
        sock.set_recv_buffer(8 << 20);
        let frames = Arc::new(Mutex::new(Vec::with_capacity(1 << 16)));
        let stop = Arc::new(AtomicBool::new(false));
        let (f, s) = (frames.clone(), stop.clone());
        let thread = std::thread::spawn(move || loop {
            match sock.recv_until(monotonic_now_ns() + 20_000_000) {
                RecvEvent::Frame(fr, t_ns) => f.lock().unwrap().push((fr, t_ns)),
                RecvEvent::Timeout if s.load(Ordering::Relaxed) => break,
                _ => {}
            }
        });
        Self {
            frames,
            stop,
            thread: Some(thread),
        }
    }

    /// Runs `f` on what has been captured so far (frame, receive time), under the lock.
    pub fn with_frames<R>(&self, f: impl FnOnce(&[(CanFrame, u64)]) -> R) -> R {
        f(&self.frames.lock().unwrap())
    }

    /// Stops and returns everything captured, with receive times.
    pub fn finish_timed(mut self) -> Vec<(CanFrame, u64)> {
        // Let the last frames arrive before stopping.
        std::thread::sleep(Duration::from_millis(50));
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
        std::mem::take(&mut *self.frames.lock().unwrap())
    }

    /// Stops and returns everything captured.
    pub fn finish(self) -> Vec<CanFrame> {
        self.finish_timed().into_iter().map(|(f, _)| f).collect()
    }
}

/// What a CLI run printed and how it ended.
pub struct CliOutput {
    /// Exit code (`None`: killed by a signal).
    pub code: Option<i32>,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

/// A running rt-runner CLI process, its output collected by threads so it never blocks
/// on a full pipe.
pub struct CliChild {
    child: Child,
    args: Vec<String>,
    out: JoinHandle<String>,
    err: JoinHandle<String>,
}

impl CliChild {
    /// Starts the CLI with `args`.
    pub fn spawn(args: &[&str]) -> Self {
        let mut child = Command::new(exe())
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start rt-runner");
        let read = |mut r: Box<dyn std::io::Read + Send>| {
            std::thread::spawn(move || {
                let mut s = String::new();
                let _ = r.read_to_string(&mut s);
                s
            })
        };
        let out = read(Box::new(child.stdout.take().unwrap()));
        let err = read(Box::new(child.stderr.take().unwrap()));
        Self {
            child,
            args: args.iter().map(|a| a.to_string()).collect(),
            out,
            err,
        }
    }

    /// Its process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL, as a crash would end it.
    pub fn kill(&mut self) {
        self.child.kill().expect("SIGKILL the child");
    }

    /// True if it has exited.
    pub fn has_exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }

    /// Waits up to `timeout` for the exit (then kills it and fails the test).
    pub fn wait(mut self, timeout: Duration) -> CliOutput {
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break Some(s);
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                let _ = self.child.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let o = CliOutput {
            code: status.and_then(|s| s.code()),
            stdout: self.out.join().unwrap(),
            stderr: self.err.join().unwrap(),
        };
        assert!(
            status.is_some(),
            "rt-runner {:?} did not finish in {timeout:?}\nstdout:\n{}\nstderr:\n{}",
            self.args,
            o.stdout,
            o.stderr
        );
        o
    }
}

/// Runs the CLI with `args`, killing it after `timeout`.
pub fn cli(args: &[&str], timeout: Duration) -> CliOutput {
    CliChild::spawn(args).wait(timeout)
}

/// What `check_commands` saw.
#[derive(Debug, Default)]
pub struct CommandCheck {
    /// Command frames per axle.
    pub frames: [usize; 2],
    /// Largest |F| commanded, N.
    pub max_abs_n: f64,
    /// Whether any Force frame was sent, per axle.
    pub forced: [bool; 2],
    /// |F| of the last Force command before the first Disabled, per axle.
    pub disabled_after_n: [usize; 2],
}

/// Checks every ActuatorCommand frame of `ids` in `frames`: |F| ≤ max, |ΔF| ≤ max step
/// (plus encoding resolution), counters consecutive (the capture is complete), Disabled
/// before the first Force (connecting), and once Disabled follows Force, never Force
/// again; Disabled reached in the end.
pub fn check_commands(
    frames: &[CanFrame],
    ids: &CanIdMap,
    max_force_n: f64,
    max_step_n: f64,
) -> CommandCheck {
    let mut prev = [0.0f64; 2];
    let mut prev_counter: [Option<u8>; 2] = [None; 2];
    let mut disabled = [false; 2];
    let mut forced = [false; 2];
    let mut out = CommandCheck::default();
    let cmd_ids = Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a)));
    for f in frames.iter().filter(|f| cmd_ids.contains(&f.id)) {
        let (c, counter) = CommandMsg::decode(ids, f)
            .unwrap_or_else(|e| panic!("runner sent an undecodable command {f:?}: {e}"));
        let i = c.axle.index();
        if let Some(p) = prev_counter[i] {
            assert_eq!(
                counter.value(),
                (p + 1) & 0x0F,
                "axle {i}: command counter gap (capture incomplete or runner skipped a frame)"
            );
        }
        prev_counter[i] = Some(counter.value());
        out.frames[i] += 1;
        let f_n = c.force_setpoint_n;
        assert!(
            f_n.abs() <= max_force_n,
            "axle {i} frame {}: |F| = {f_n} N > {max_force_n} N",
            out.frames[i]
        );
        assert!(
            (f_n - prev[i]).abs() <= max_step_n + 0.011,
            "axle {i} frame {}: step {} N > {max_step_n} N ({} -> {f_n})",
            out.frames[i],
            (f_n - prev[i]).abs(),
            prev[i]
        );
        out.max_abs_n = out.max_abs_n.max(f_n.abs());
        match c.mode {
            // Disabled frames come first (connecting: no Force before the bench is
            // armed) and last; their setpoint tracks the measured force inside the
            // envelope.
            ActuatorMode::Disabled => {
                if forced[i] && !disabled[i] {
                    out.disabled_after_n[i] = out.frames[i];
                    disabled[i] = true;
                }
            }
            ActuatorMode::Force => {
                assert!(!disabled[i], "axle {i}: Force after Disabled");
                forced[i] = true;
            }
            ActuatorMode::SafeRamp => panic!("axle {i}: the runner never sends SafeRamp"),
        }
        prev[i] = f_n;
    }
    assert!(
        out.frames.iter().all(|&n| n > 0),
        "no command frames captured"
    );
    assert!(
        (0..2).all(|i| disabled[i] || !forced[i]),
        "the actuators were never disabled after force control"
    );
    out.forced = forced;
    out
}

/// Result of a bench run over CAN.
#[derive(Debug)]
pub struct Outcome {
    /// First cycle with a safe-state reason.
    pub entered: Option<u64>,
    /// Cycles run.
    pub cycles: u64,
    /// Why the bench went safe.
    pub reason: Option<SafeReason>,
    /// Bench counters.
    pub bench: BenchCounters,
    /// Link counters.
    pub can: CanCounters,
    /// Largest |measured force| while running, N.
    pub max_measured_n: f64,
    /// First cycle whose command enabled an actuator (force control began).
    pub first_enabled: Option<u64>,
    /// Every interlock trip.
    pub trips: Vec<Trip>,
}

/// Runs the paper controller over `CanActuators::open(cfg)` for up to `max_cycles`, each
/// cycle waiting at most [`budget_ns`] for its answers (not paced: the rig steps per
/// command, so wall time does not matter), then ramps down if still running. `each` runs
/// before every cycle.
pub fn run_bench(cfg: &BenchConfig, max_cycles: u64, mut each: impl FnMut(u64)) -> Outcome {
    let setup = cfg.model_setup().unwrap();
    let link = rt_runner::transport::can::open(cfg).unwrap_or_else(|e| panic!("{e}"));
    let controller = InProcessController(setup.control_law());
    let safety = SafetyLimits::from_section(&cfg.safety, &setup.actuator, setup.dt_s);
    let mut bench = Bench::new(&setup, link, controller, safety);
    let mut entered = None;
    let mut first_enabled = None;
    let mut max_measured_n = 0.0f64;
    let budget = budget_ns();
    let mut pacer = lockstep_pacer(cfg);
    let mut k = 0;
    // Ramp-down at 200 N per cycle from 5 kN takes 25 cycles; 200 is plenty.
    while k < max_cycles + 200 {
        if k == max_cycles {
            bench.request_safe_state(SafeReason::Completed);
        }
        each(k);
        let now = pacer.wait_next().actual_ns;
        let rec = bench.cycle(now, now + budget);
        if first_enabled.is_none() && rec.actuator.iter().any(|a| a.enabled) {
            first_enabled = Some(k);
        }
        if entered.is_none() && bench.safe_reason().is_some() {
            entered = Some(k);
        }
        if bench.phase() == BenchPhase::Active {
            max_measured_n = max_measured_n
                .max(rec.actuator[0].measured_n.abs())
                .max(rec.actuator[1].measured_n.abs());
        }
        k += 1;
        if bench.phase() == BenchPhase::Safe {
            // A few more Disabled frames, as the real loop keeps sending until it exits.
            for _ in 0..3 {
                let now = pacer.wait_next().actual_ns;
                bench.cycle(now, now + budget);
            }
            break;
        }
    }
    Outcome {
        entered,
        cycles: bench.cycles(),
        reason: bench.safe_reason(),
        bench: *bench.counters(),
        can: *bench.actuator_link().counters(),
        max_measured_n,
        first_enabled,
        trips: bench.trips().copied().collect(),
    }
}

/// A scratch directory under the target dir (exists in the guest: it is the path of
/// the test binaries' parent).
pub fn scratch(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().join("vcan-scratch").join(name);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs a rig verification tool (`slew-verify`, `watchdog-verify`) against a spawned
/// rig-sim on `base_id`, with `args` and `--junit` into the scratch directory `tool`;
/// returns its output and the JUnit XML it wrote (panics if it wrote none).
pub fn verify_tool(tool: &str, base_id: u16, args: &[String], name: &str) -> (CliOutput, String) {
    let iface = iface();
    let junit = scratch(tool).join(format!("{name}.xml"));
    let _ = std::fs::remove_file(&junit);
    let (b, j) = (format!("{base_id:#x}"), junit.display().to_string());
    let mut all = vec![
        tool,
        "--iface",
        &iface,
        "--base-id",
        &b,
        "--spawn-rig",
        "--junit",
        &j,
    ];
    all.extend(args.iter().map(String::as_str));
    let o = cli(&all, Duration::from_secs(300));
    let xml = std::fs::read_to_string(&junit).unwrap_or_else(|e| {
        panic!(
            "no JUnit file {j}: {e}\nstdout:\n{}\nstderr:\n{}",
            o.stdout, o.stderr
        )
    });
    eprintln!("{tool} {args:?}:\n{}", o.stdout);
    (o, xml)
}

/// The closed loop over CAN (`bench-configs/can-closed-loop.toml` as `text`, with `rig_args`
/// for its rig-sim) made to run in the qemu guest; on a real machine only `scheduling`
/// (extra `[scheduling]` keys, one a line) is added.
pub fn guest_closed_loop(text: &mut String, rig_args: &mut Vec<String>, scheduling: &str) {
    if !guest() {
        if !scheduling.is_empty() {
            text.push_str(&format!("\n[scheduling]\n{scheduling}"));
        }
        return;
    }
    // Measured in the guest. The emulator translates code on first use, so the first
    // ~10 ms of a run are slow: at 1 kHz the first answers miss their cycles and the
    // 10-cycle feedback timeout can trip at start-up, which a real machine never
    // sees. At 5 ms the same 10 cycles cover it. Each late answer then makes the
    // plant hold a force that is a 5 ms slew step (1 kN) stale, worth several % of
    // RMS, and late answers come from the host descheduling qemu. So rig-sim runs
    // on the loop's CPU at a priority above it, and answers inside the runner's
    // send. Measured: 0 late answers, RMS equal to 6 digits, 4 runs of 4.
    *text = text.replace("period_us = 1000", "period_us = 5000");
    assert!(text.contains("period_us = 5000"));
    let cpu = std::thread::available_parallelism().map_or(1, |n| n.get()) - 1;
    // FIFO, not the SCHED_DEADLINE default: under TCG one cycle's work can exceed a
    // deadline runtime budget. And the emulator's start-up makes plant time fall
    // behind the wall clock by design here (the rig steps per command), so the
    // time-slip and overrun-ratio guards are opened wide: these tests compare RMS and
    // soak the link, they do not judge timing.
    text.push_str(&format!(
            "\n[scheduling]\ncpu = {cpu}\npolicy = \"fifo\"\nmax_time_slip_ms = 600000\nmax_overrun_ratio = 1.0\n{scheduling}"
        ));
    rig_args.extend([
        "--cpu".to_string(),
        cpu.to_string(),
        "--rt-priority".into(),
        "90".into(),
    ]);
}

/// The last line of a command's stdout that is a JSON object (the `--json` report).
pub fn last_json(o: &CliOutput) -> serde_json::Value {
    let line = o
        .stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON in stdout:\n{}\nstderr:\n{}", o.stdout, o.stderr));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"))
}

/// `rt-runner run CONFIG --json --no-log`, checking the exit code if `code` is given →
/// (`metrics.rms_acc_mps2`, the JSON summary).
pub fn run_json(config: &Path, code: Option<i32>) -> (f64, serde_json::Value) {
    let c = config.display().to_string();
    let o = cli(&["run", &c, "--json", "--no-log"], Duration::from_secs(120));
    if let Some(code) = code {
        assert_eq!(
            o.code,
            Some(code),
            "rt-runner run {c}\nstdout:\n{}\nstderr:\n{}",
            o.stdout,
            o.stderr
        );
    }
    let line = o
        .stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON (exit {:?}): {}\n{}", o.code, o.stdout, o.stderr));
    let v: serde_json::Value = serde_json::from_str(line).unwrap();
    let rms = v["metrics"]["rms_acc_mps2"]
        .as_f64()
        .unwrap_or_else(|| panic!("no metrics.rms_acc_mps2: {v}"));
    (rms, v)
}
