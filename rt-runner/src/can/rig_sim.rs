//! `rt-runner rig-sim`: a separate process that behaves like the hydraulic rig on a CAN
//! interface, with fault injection.
//!
//! Every ActuatorCommand frame steps that axle's [`ActuatorModel`] once (lag →
//! saturation → slew limit, from the config's `[actuator]` section or the CLI) and is
//! answered by one ActuatorFeedback frame. `Disabled`/`SafeRamp` commands ramp the force
//! to zero through the same model. A RigStatus heartbeat goes out every
//! `--status-period-ms`; if commands stop for `--watchdog-ms` the rig ramps down on its
//! own and reports `SafeState`.
//!
//! Fault injection counts answers per axle from 1 (answer n replies to the n-th command
//! of that axle; the runner reads answer n in its cycle n):
//!
//! | flag | effect on answer n |
//! | --- | --- |
//! | `--drop-every N` | not sent if n % N == 0 (lost on the bus: the alive counter still advances) |
//! | `--drop-burst S:L` | not sent for S ≤ n < S+L (counter advances) |
//! | `--corrupt-crc-every N` | CRC byte flipped if n % N == 0 |
//! | `--repeat-counter-every N` | sent with the previous answer's alive counter if n % N == 0 |
//! | `--stop-after N` | nothing sent for n > N (the heartbeat goes on) |
//! | `--fault-after N` | fault flag and RigStatus `Fault` from n > N |
//! | `--delay-us D` | every answer sent D µs after its command arrived |
//! | `--inject-from S` | the `--*-every` faults and `--delay-us` apply only from answer S on |

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use can_protocol::{
    ActuatorCommand as CommandMsg, ActuatorFeedback as FeedbackMsg, ActuatorFlags, ActuatorMode,
    AliveCounter, Axle, CanFrame, CanIdMap, E2eChecker, FrameKind, HydraulicPressure, Node,
    NodeState, NodeStatus,
};
use controller::{ActuatorLimits, ActuatorModel};

use super::socket::{FrameIo, RawCanSocket, RecvEvent, SendError, ALL_ERRORS_MASK};
use super::{install_stop_handlers, load_config, parse_id, stop_requested};
use crate::cli::{EXIT_CONFIG, EXIT_FAULT};
use crate::sched::monotonic_now_ns;

/// First line rig-sim prints on stdout once its socket listens.
pub const READY_PREFIX: &str = "rig-sim: ready";

/// `rt-runner rig-sim` options.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RigSimArgs {
    /// Bench config: `[can]` iface/base_id, `[actuator]` limits, `run.period_us`
    /// (default: the built-in paper configuration).
    pub config: Option<PathBuf>,
    /// CAN interface (overrides `can.iface`).
    #[arg(long)]
    pub iface: Option<String>,
    /// Base CAN id, e.g. 0x100 (overrides `can.base_id`).
    #[arg(long, value_parser = parse_id)]
    pub base_id: Option<u16>,
    /// Rig force limit, N (overrides `actuator.max_force_n`).
    #[arg(long)]
    pub max_force_n: Option<f64>,
    /// Rig slew limit, N/s (overrides `actuator.max_slew_n_per_s`; e.g. 400000 for a
    /// deliberately mis-configured rig).
    #[arg(long)]
    pub slew_n_per_s: Option<f64>,
    /// Rig bandwidth, Hz (overrides `actuator.bandwidth_hz`).
    #[arg(long)]
    pub bandwidth_hz: Option<f64>,
    /// Gaussian noise on the measured force, N (standard deviation).
    #[arg(long, default_value_t = 0.0)]
    pub noise_n: f64,
    /// Seed of the noise generator.
    #[arg(long, default_value_t = 1)]
    pub noise_seed: u64,
    /// Valve deadband: commands with |F| ≤ this are 0, larger ones are reduced by it, N.
    #[arg(long, default_value_t = 0.0)]
    pub deadband_n: f64,
    /// Send every answer this long after its command arrived, µs.
    #[arg(long, default_value_t = 0)]
    pub delay_us: u64,
    /// Drop every N-th answer (counter still advances: a frame lost on the bus).
    #[arg(long, value_name = "N")]
    pub drop_every: Option<u64>,
    /// Drop answers START..START+LEN (counter still advances).
    #[arg(long, value_name = "START:LEN", value_parser = parse_burst)]
    pub drop_burst: Option<(u64, u64)>,
    /// Flip the CRC of every N-th answer.
    #[arg(long, value_name = "N")]
    pub corrupt_crc_every: Option<u64>,
    /// Send every N-th answer with the previous answer's alive counter.
    #[arg(long, value_name = "N")]
    pub repeat_counter_every: Option<u64>,
    /// Stop answering after N answers per axle (the heartbeat continues).
    #[arg(long, value_name = "N")]
    pub stop_after: Option<u64>,
    /// The `--*-every` faults and `--delay-us` apply only from answer S on (default 1).
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub inject_from: u64,
    /// Report an actuator fault (feedback flag, RigStatus `Fault`) after N answers.
    #[arg(long, value_name = "N")]
    pub fault_after: Option<u64>,
    /// Exit after N commands per axle.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<u64>,
    /// Raw echo peer for the latency baseline: send every command frame back unchanged
    /// under the feedback ID of the same axle, no protocol, no model.
    #[arg(long)]
    pub echo: bool,
    /// RigStatus period, ms (0: no heartbeat).
    #[arg(long, default_value_t = 100)]
    pub status_period_ms: u64,
    /// Ramp down on the rig's own clock after this long without commands, ms (0: never).
    #[arg(long, default_value_t = 100)]
    pub watchdog_ms: u64,
    /// Run under SCHED_FIFO at this priority (1–99), so the emulator answers promptly.
    #[arg(long, value_name = "PRIO")]
    pub rt_priority: Option<i32>,
    /// Pin to this CPU (e.g. the runner's, so that a command and its answer need no
    /// cross-CPU wake-up).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// No summary on stderr at exit.
    #[arg(long)]
    pub quiet: bool,
}

fn parse_burst(s: &str) -> Result<(u64, u64), String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("`{s}`: expected START:LEN, e.g. 100:20"))?;
    let start = a
        .trim()
        .parse::<u64>()
        .map_err(|e| format!("`{s}`: START: {e}"))?;
    let len = b
        .trim()
        .parse::<u64>()
        .map_err(|e| format!("`{s}`: LEN: {e}"))?;
    if start == 0 || len == 0 {
        return Err(format!(
            "`{s}`: START and LEN must be at least 1 (answers count from 1)"
        ));
    }
    Ok((start, len))
}

/// What the rig does with one answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultAction {
    /// Send it normally.
    Answer,
    /// Lose it on the bus (the alive counter advances).
    Drop,
    /// Send it with a wrong CRC.
    CorruptCrc,
    /// Send it with the previous alive counter.
    RepeatCounter,
    /// Do not answer at all.
    Silent,
}

/// The injected faults.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultPlan {
    /// `--drop-every`.
    pub drop_every: Option<u64>,
    /// `--drop-burst` (start, length).
    pub drop_burst: Option<(u64, u64)>,
    /// `--corrupt-crc-every`.
    pub corrupt_crc_every: Option<u64>,
    /// `--repeat-counter-every`.
    pub repeat_counter_every: Option<u64>,
    /// `--stop-after`.
    pub stop_after: Option<u64>,
    /// `--fault-after`.
    pub fault_after: Option<u64>,
    /// `--inject-from` (0 and 1 both mean from the first answer).
    pub inject_from: u64,
}

impl FaultPlan {
    /// Rejects `every` values of 0.
    pub fn validate(&self) -> Result<(), String> {
        for (flag, v) in [
            ("--drop-every", self.drop_every),
            ("--corrupt-crc-every", self.corrupt_crc_every),
            ("--repeat-counter-every", self.repeat_counter_every),
        ] {
            if v == Some(0) {
                return Err(format!("{flag} 0: expected N ≥ 1"));
            }
        }
        Ok(())
    }

    /// The action for answer `n` (from 1). Silence wins over loss, loss over corruption.
    pub fn action(&self, n: u64) -> FaultAction {
        let every = |e: Option<u64>| {
            n >= self.inject_from && e.is_some_and(|e| e > 0 && n.is_multiple_of(e))
        };
        if self.stop_after.is_some_and(|s| n > s) {
            FaultAction::Silent
        } else if every(self.drop_every)
            || self.drop_burst.is_some_and(|(s, l)| n >= s && n < s + l)
        {
            FaultAction::Drop
        } else if every(self.corrupt_crc_every) {
            FaultAction::CorruptCrc
        } else if every(self.repeat_counter_every) {
            FaultAction::RepeatCounter
        } else {
            FaultAction::Answer
        }
    }

    /// True if the rig reports a fault from answer `n` on.
    pub fn faulted(&self, n: u64) -> bool {
        self.fault_after.is_some_and(|f| n > f)
    }
}

/// Rig behaviour besides the actuator limits.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RigBehaviour {
    /// Measured-force noise, N (standard deviation).
    pub noise_n: f64,
    /// Noise seed.
    pub noise_seed: u64,
    /// Deadband, N.
    pub deadband_n: f64,
    /// Faults.
    pub faults: FaultPlan,
}

/// What the rig did, for its exit summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RigStats {
    /// Valid commands received, per axle.
    pub commands_rx: [u64; 2],
    /// Command frames rejected (CRC, range, stale counter).
    pub commands_invalid: u64,
    /// Other frames from the runner (status, sensors).
    pub other_rx: u64,
    /// Answers sent.
    pub answers_tx: u64,
    /// Answers dropped on purpose.
    pub dropped: u64,
    /// Answers sent with a bad CRC.
    pub corrupted: u64,
    /// Answers sent with a repeated counter.
    pub repeated: u64,
    /// Commands not answered (`--stop-after`).
    pub silent: u64,
    /// Error frames seen.
    pub error_frames: u64,
    /// Transmit failures.
    pub tx_failed: u64,
    /// Times the watchdog ramped the rig down.
    pub watchdog_trips: u64,
}

/// The rig's logic, free of I/O: command frame in, feedback frame out.
#[derive(Debug, Clone)]
pub struct RigCore {
    ids: CanIdMap,
    cmd_ids: [u16; 2],
    models: [ActuatorModel; 2],
    max_step_n: f64,
    limits: ActuatorLimits,
    cmd_checkers: [E2eChecker; 2],
    fb_counter: [AliveCounter; 2],
    last_counter: [AliveCounter; 2],
    status_counter: AliveCounter,
    behaviour: RigBehaviour,
    rng: u64,
    stats: RigStats,
    faulted: bool,
}

impl RigCore {
    /// A rig at rest with `limits`, stepped every `dt_s` (one step per command).
    pub fn new(ids: CanIdMap, limits: ActuatorLimits, dt_s: f64, behaviour: RigBehaviour) -> Self {
        let checker = |a| {
            E2eChecker::for_kind(FrameKind::ActuatorCommand(a), 1).expect("1 is a valid max delta")
        };
        Self {
            ids,
            cmd_ids: Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a))),
            models: [
                ActuatorModel::new(limits, dt_s),
                ActuatorModel::new(limits, dt_s),
            ],
            max_step_n: limits.max_slew_n_per_s * dt_s,
            limits,
            cmd_checkers: [checker(Axle::Front), checker(Axle::Rear)],
            fb_counter: [AliveCounter::ZERO; 2],
            last_counter: [AliveCounter::ZERO; 2],
            status_counter: AliveCounter::ZERO,
            behaviour,
            rng: behaviour.noise_seed.max(1),
            stats: RigStats::default(),
            faulted: false,
        }
    }

    /// Counters.
    pub fn stats(&self) -> &RigStats {
        &self.stats
    }

    /// Force each actuator produces now, N.
    pub fn force_n(&self) -> [f64; 2] {
        [self.models[0].force_n(), self.models[1].force_n()]
    }

    /// True once `--fault-after` has fired.
    pub fn is_faulted(&self) -> bool {
        self.faulted
    }

    fn gaussian(&mut self) -> f64 {
        // xorshift64* → two uniforms → Box–Muller; deterministic per seed.
        let mut u = [0.0f64; 2];
        for v in &mut u {
            self.rng ^= self.rng >> 12;
            self.rng ^= self.rng << 25;
            self.rng ^= self.rng >> 27;
            let x = self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D);
            *v = ((x >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        }
        (-2.0 * u[0].ln()).sqrt() * (2.0 * std::f64::consts::PI * u[1]).cos()
    }

    fn deadband(&self, f: f64) -> f64 {
        let d = self.behaviour.deadband_n;
        if f.abs() <= d {
            0.0
        } else {
            f - d * f.signum()
        }
    }

    /// Handles one received frame; returns the answer to send (axle index, frame), if any.
    pub fn on_frame(&mut self, frame: &CanFrame) -> Option<(usize, CanFrame)> {
        let Some(i) = self.cmd_ids.iter().position(|&id| id == frame.id) else {
            self.stats.other_rx += 1;
            return None;
        };
        let status = self.cmd_checkers[i].check(Some(frame));
        let cmd = match CommandMsg::decode(&self.ids, frame) {
            Ok((c, _)) if status.is_new_valid_data() => c,
            _ => {
                // A rig never acts on a corrupted or stale command.
                self.stats.commands_invalid += 1;
                return None;
            }
        };
        self.stats.commands_rx[i] += 1;
        let n = self.stats.commands_rx[i];
        let prev = self.models[i].force_n();
        let target = match cmd.mode {
            ActuatorMode::Force if !self.faulted => self.deadband(cmd.force_setpoint_n),
            _ => 0.0,
        };
        let force = self.models[i].step(target);
        if self.behaviour.faults.faulted(n) {
            self.faulted = true;
        }
        let action = self.behaviour.faults.action(n);
        let counter = match action {
            FaultAction::Silent => {
                self.stats.silent += 1;
                return None;
            }
            FaultAction::RepeatCounter => self.last_counter[i],
            _ => self.fb_counter[i].post_inc(),
        };
        self.last_counter[i] = counter;
        if action == FaultAction::Drop {
            self.stats.dropped += 1;
            return None;
        }
        let mode = match cmd.mode {
            ActuatorMode::Force if !self.faulted => ActuatorMode::Force,
            _ if force.abs() > 0.5 => ActuatorMode::SafeRamp,
            _ => ActuatorMode::Disabled,
        };
        let noise = if self.behaviour.noise_n > 0.0 {
            self.behaviour.noise_n * self.gaussian()
        } else {
            0.0
        };
        let fb = FeedbackMsg {
            axle: Axle::ALL[i],
            mode,
            measured_force_n: (force + noise).clamp(-19_999.0, 19_999.0),
            displacement_m: 0.0,
            flags: ActuatorFlags {
                enabled: mode == ActuatorMode::Force,
                saturated: force.abs() >= self.limits.max_force_n - 1e-6,
                slew_limited: (force - prev).abs() >= self.max_step_n - 1e-6,
                fault: self.faulted,
                pressure: HydraulicPressure::High,
                ..ActuatorFlags::default()
            },
        };
        let mut out = fb.encode(&self.ids, counter).ok()?;
        match action {
            FaultAction::CorruptCrc => {
                out.data[0] ^= 0xA5;
                self.stats.corrupted += 1;
            }
            FaultAction::RepeatCounter => self.stats.repeated += 1,
            _ => {}
        }
        Some((i, out))
    }

    /// One step toward zero on the rig's own clock (watchdog ramp, no answer).
    pub fn idle_step(&mut self) {
        for m in &mut self.models {
            m.step(0.0);
        }
    }

    /// The next RigStatus frame.
    pub fn status_frame(&mut self, uptime_ms: u32, safe_state: bool) -> CanFrame {
        let state = if self.faulted {
            NodeState::Fault
        } else if safe_state {
            NodeState::SafeState
        } else {
            NodeState::Running
        };
        NodeStatus {
            node: Node::Rig,
            state,
            fault_code: u16::from(self.faulted),
            uptime_ms,
            estop: false,
        }
        .encode(&self.ids, self.status_counter.post_inc())
        .expect("status fields are always encodable")
    }
}

/// Answers waiting for `--delay-us`, in arrival order (the delay is the same for all).
struct DelayQueue {
    buf: [(u64, CanFrame); 512],
    head: usize,
    len: usize,
}

impl DelayQueue {
    fn new() -> Self {
        Self {
            buf: [(0, CanFrame::default()); 512],
            head: 0,
            len: 0,
        }
    }

    fn push(&mut self, due_ns: u64, f: CanFrame) -> bool {
        if self.len == self.buf.len() {
            return false;
        }
        let i = (self.head + self.len) % self.buf.len();
        self.buf[i] = (due_ns, f);
        self.len += 1;
        true
    }

    fn next_due(&self) -> Option<u64> {
        (self.len > 0).then(|| self.buf[self.head].0)
    }

    fn pop_due(&mut self, now_ns: u64) -> Option<CanFrame> {
        let (due, f) = self.buf[self.head];
        if self.len == 0 || due > now_ns {
            return None;
        }
        self.head = (self.head + 1) % self.buf.len();
        self.len -= 1;
        Some(f)
    }
}

fn send_with_retry(sock: &mut RawCanSocket, f: &CanFrame, stats: &mut RigStats) {
    let until = monotonic_now_ns() + 200_000;
    loop {
        match sock.send(f) {
            Ok(()) => {
                stats.answers_tx += 1;
                return;
            }
            Err(SendError::QueueFull) if monotonic_now_ns() < until => std::hint::spin_loop(),
            Err(_) => {
                stats.tx_failed += 1;
                return;
            }
        }
    }
}

/// Resolved rig-sim setup.
#[derive(Debug, Clone)]
pub struct RigSetup {
    /// Interface.
    pub iface: String,
    /// ID map.
    pub ids: CanIdMap,
    /// Actuator limits of the emulated rig.
    pub limits: ActuatorLimits,
    /// Step per command, s.
    pub dt_s: f64,
    /// Noise, deadband, faults.
    pub behaviour: RigBehaviour,
}

/// Resolves config + CLI.
pub fn setup(args: &RigSimArgs) -> Result<RigSetup, String> {
    let cfg = load_config(args.config.as_deref())?;
    let ids = CanIdMap::new(args.base_id.unwrap_or(cfg.can.base_id))
        .map_err(|e| format!("--base-id: {e}"))?;
    let mut limits = cfg.actuator.limits();
    if let Some(v) = args.max_force_n {
        limits.max_force_n = v;
    }
    if let Some(v) = args.slew_n_per_s {
        limits.max_slew_n_per_s = v;
    }
    if let Some(v) = args.bandwidth_hz {
        limits.bandwidth_hz = v;
    }
    limits
        .validate()
        .map_err(|e| format!("rig {}: = {}: expected {}", e.field, e.value, e.expected))?;
    let non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !non_negative(args.noise_n) || !non_negative(args.deadband_n) {
        return Err("--noise-n and --deadband-n: expected finite values ≥ 0".into());
    }
    let faults = FaultPlan {
        drop_every: args.drop_every,
        drop_burst: args.drop_burst,
        corrupt_crc_every: args.corrupt_crc_every,
        repeat_counter_every: args.repeat_counter_every,
        stop_after: args.stop_after,
        fault_after: args.fault_after,
        inject_from: args.inject_from,
    };
    faults.validate()?;
    Ok(RigSetup {
        iface: args.iface.clone().unwrap_or(cfg.can.iface.clone()),
        ids,
        limits,
        dt_s: cfg.dt_s(),
        behaviour: RigBehaviour {
            noise_n: args.noise_n,
            noise_seed: args.noise_seed,
            deadband_n: args.deadband_n,
            faults,
        },
    })
}

/// `rt-runner rig-sim`.
pub fn main(args: &RigSimArgs) -> ExitCode {
    let setup = match setup(args) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("rt-runner rig-sim: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    install_stop_handlers();
    if args.rt_priority.is_some() || args.cpu.is_some() {
        let req = crate::sched::RtRequest {
            policy: match args.rt_priority {
                Some(priority) => crate::sched::SchedPolicy::Fifo { priority },
                None => crate::sched::SchedPolicy::Other,
            },
            cpu_affinity: args.cpu.map(|c| vec![c]),
            require_rt: args.rt_priority.is_some(),
            ..crate::sched::RtRequest::default()
        };
        if let Err(e) = crate::sched::apply_rt(&req) {
            eprintln!("rt-runner rig-sim: scheduling: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    }
    match run(args, &setup) {
        Ok(stats) => {
            if !args.quiet {
                eprintln!(
                    "rig-sim: done {}",
                    serde_json::to_string(&stats).unwrap_or_default()
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("rt-runner rig-sim: {e}");
            ExitCode::from(EXIT_FAULT)
        }
    }
}

fn run(args: &RigSimArgs, s: &RigSetup) -> Result<RigStats, String> {
    let ids = s.ids;
    let cmd_ids = Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a)));
    let fb_ids = Axle::ALL.map(|a| ids.id(FrameKind::ActuatorFeedback(a)));
    let rx: Vec<u16> = if args.echo {
        cmd_ids.to_vec()
    } else {
        ids.rx_ids(Node::Rig).as_slice().to_vec()
    };
    let mut sock = RawCanSocket::open(&s.iface, &rx, ALL_ERRORS_MASK)?;
    let mut core = RigCore::new(ids, s.limits, s.dt_s, s.behaviour);
    let mut stats = RigStats::default();
    let mut echoed = [0u64; 2];
    let mut delayed = DelayQueue::new();
    let delay_ns = args.delay_us * 1000;
    let status_ns = args.status_period_ms * 1_000_000;
    let watchdog_ns = args.watchdog_ms * 1_000_000;
    let dt_ns = ((s.dt_s * 1e9) as u64).max(1);
    let start = monotonic_now_ns();
    let mut next_status = start;
    let mut last_cmd_ns = start;
    let mut next_idle_step = u64::MAX;
    let mut safe_state = false;
    {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(
            out,
            "{READY_PREFIX} iface={} base_id={:#05x} mode={} max_force_n={} slew_n_per_s={} bandwidth_hz={} dt_s={}",
            s.iface,
            ids.base_id(),
            if args.echo { "echo" } else { "rig" },
            s.limits.max_force_n,
            s.limits.max_slew_n_per_s,
            s.limits.bandwidth_hz,
            s.dt_s
        );
        let _ = out.flush();
    }
    let done = |core: &RigCore, echoed: &[u64; 2]| {
        args.max_frames.is_some_and(|m| {
            let got = if args.echo {
                *echoed
            } else {
                core.stats().commands_rx
            };
            got.iter().all(|&c| c >= m)
        })
    };
    while !stop_requested() {
        let now = monotonic_now_ns();
        while let Some(f) = delayed.pop_due(now) {
            send_with_retry(&mut sock, &f, &mut stats);
        }
        if done(&core, &echoed) && delayed.next_due().is_none() {
            break;
        }
        if !args.echo && status_ns > 0 && now >= next_status {
            let f = core.status_frame(((now - start) / 1_000_000) as u32, safe_state);
            // A heartbeat is not an answer: its failure is only counted.
            if sock.send(&f).is_err() {
                stats.tx_failed += 1;
            }
            next_status = now + status_ns;
        }
        if !args.echo && watchdog_ns > 0 && now.saturating_sub(last_cmd_ns) > watchdog_ns {
            if !safe_state {
                safe_state = true;
                stats.watchdog_trips += 1;
                next_idle_step = now;
            }
            while next_idle_step <= now {
                core.idle_step();
                next_idle_step += dt_ns;
            }
        }
        // Wake for the next due answer, heartbeat or watchdog step, and at least every
        // 20 ms to look at the stop flag.
        let mut wake = now + 20_000_000;
        if let Some(d) = delayed.next_due() {
            wake = wake.min(d);
        }
        if !args.echo && status_ns > 0 {
            wake = wake.min(next_status);
        }
        if safe_state {
            wake = wake.min(next_idle_step);
        } else if !args.echo && watchdog_ns > 0 {
            wake = wake.min(last_cmd_ns + watchdog_ns + 1);
        }
        match sock.recv_until(wake) {
            RecvEvent::Frame(f, t_ns) => {
                if args.echo {
                    if let Some(i) = cmd_ids.iter().position(|&id| id == f.id) {
                        echoed[i] += 1;
                        let back = CanFrame { id: fb_ids[i], ..f };
                        send_with_retry(&mut sock, &back, &mut stats);
                    }
                    continue;
                }
                let is_cmd = cmd_ids.contains(&f.id);
                if let Some((i, answer)) = core.on_frame(&f) {
                    let delayed_from = core.stats().commands_rx[i] >= args.inject_from;
                    if delay_ns == 0 || !delayed_from {
                        send_with_retry(&mut sock, &answer, &mut stats);
                    } else if !delayed.push(t_ns + delay_ns, answer) {
                        stats.tx_failed += 1;
                    }
                }
                if is_cmd {
                    last_cmd_ns = t_ns;
                    safe_state = false;
                }
            }
            RecvEvent::Error(_) => stats.error_frames += 1,
            RecvEvent::Unexpected | RecvEvent::Timeout => {}
            RecvEvent::Down(e) => {
                return Err(format!(
                    "CAN interface `{}` failed: {}",
                    s.iface,
                    std::io::Error::from_raw_os_error(e)
                ))
            }
        }
    }
    let c = core.stats();
    stats.commands_rx = if args.echo { echoed } else { c.commands_rx };
    stats.commands_invalid = c.commands_invalid;
    stats.other_rx = c.other_rx;
    stats.dropped = c.dropped;
    stats.corrupted = c.corrupted;
    stats.repeated = c.repeated;
    stats.silent = c.silent;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use can_protocol::E2eStatus;

    fn cmd(
        ids: &CanIdMap,
        axle: Axle,
        mode: ActuatorMode,
        f: f64,
        c: &mut AliveCounter,
    ) -> CanFrame {
        CommandMsg {
            axle,
            mode,
            force_setpoint_n: f,
        }
        .encode(ids, c.post_inc())
        .unwrap()
    }

    #[test]
    fn fault_plan_actions() {
        let p = FaultPlan {
            drop_burst: Some((10, 3)),
            corrupt_crc_every: Some(7),
            stop_after: Some(20),
            ..Default::default()
        };
        assert_eq!(p.action(9), FaultAction::Answer);
        assert_eq!(p.action(10), FaultAction::Drop);
        assert_eq!(p.action(12), FaultAction::Drop);
        assert_eq!(p.action(13), FaultAction::Answer);
        assert_eq!(p.action(14), FaultAction::CorruptCrc);
        assert_eq!(p.action(21), FaultAction::Silent);
        assert_eq!(parse_burst("100:20"), Ok((100, 20)));
        assert!(parse_burst("0:5").is_err() && parse_burst("7").is_err());
        assert!(FaultPlan {
            drop_every: Some(0),
            ..Default::default()
        }
        .validate()
        .is_err());
    }

    #[test]
    fn rig_answers_each_command_and_ramps_down_when_disabled() {
        let ids = CanIdMap::DEFAULT;
        let mut rig = RigCore::new(ids, ActuatorLimits::PAPER, 1e-3, RigBehaviour::default());
        let mut c = AliveCounter::ZERO;
        let mut checker =
            E2eChecker::for_kind(FrameKind::ActuatorFeedback(Axle::Front), 1).unwrap();
        let mut last = 0.0;
        for k in 0..40 {
            let (i, fb) = rig
                .on_frame(&cmd(&ids, Axle::Front, ActuatorMode::Force, 5000.0, &mut c))
                .unwrap();
            assert_eq!(i, 0);
            let s = checker.check(Some(&fb));
            assert!(s.is_new_valid_data(), "{k}: {s:?}");
            let (m, _) = FeedbackMsg::decode(&ids, &fb).unwrap();
            assert!((m.measured_force_n - last).abs() <= 200.0 + 0.02);
            last = m.measured_force_n;
        }
        assert!(last > 4900.0, "{last}");
        for _ in 0..200 {
            let (_, fb) = rig
                .on_frame(&cmd(&ids, Axle::Front, ActuatorMode::Disabled, 0.0, &mut c))
                .unwrap();
            let (m, _) = FeedbackMsg::decode(&ids, &fb).unwrap();
            assert!((m.measured_force_n - last).abs() <= 200.0 + 0.02);
            last = m.measured_force_n;
        }
        assert!(last.abs() < 0.5, "{last}");
        // A corrupted command is ignored, not acted on.
        let mut bad = cmd(&ids, Axle::Front, ActuatorMode::Force, 100.0, &mut c);
        bad.data[0] ^= 1;
        assert!(rig.on_frame(&bad).is_none());
        assert_eq!(rig.stats().commands_invalid, 1);
    }

    #[test]
    fn injected_faults_look_right_to_the_checker() {
        let ids = CanIdMap::DEFAULT;
        let behaviour = RigBehaviour {
            faults: FaultPlan {
                corrupt_crc_every: Some(5),
                repeat_counter_every: Some(7),
                drop_every: Some(11),
                ..Default::default()
            },
            ..Default::default()
        };
        let mut rig = RigCore::new(ids, ActuatorLimits::PAPER, 1e-3, behaviour);
        let mut c = AliveCounter::ZERO;
        let mut checker = E2eChecker::for_kind(FrameKind::ActuatorFeedback(Axle::Rear), 3).unwrap();
        // Up to 14 the faults do not overlap (answer 20 corrupt then 21 repeated would be Ok).
        for n in 1..=14u64 {
            let out = rig.on_frame(&cmd(&ids, Axle::Rear, ActuatorMode::Force, 10.0, &mut c));
            let expect = if n % 11 == 0 {
                None
            } else if n % 5 == 0 {
                Some(E2eStatus::WrongCrc)
            } else if n % 7 == 0 {
                Some(E2eStatus::Repeated)
            } else if n == 1 {
                Some(E2eStatus::Initial)
            } else if (n - 1) % 11 == 0 || (n - 1) % 5 == 0 {
                Some(E2eStatus::OkSomeLost)
            } else {
                Some(E2eStatus::Ok)
            };
            let got = out.map(|(_, f)| checker.check(Some(&f)));
            assert_eq!(got, expect, "answer {n}");
        }
    }
}
