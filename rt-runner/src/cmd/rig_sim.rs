//! `rt-runner rig-sim`: a separate process that behaves like the hydraulic rig on a CAN
//! interface, with fault injection.
//!
//! Every valid ActuatorCommand frame steps that axle's [`controller::ActuatorModel`] once
//! (lag → saturation → slew limit, from the config's `[actuator]` section or the CLI) and
//! the specimen it pushes against (m·x'' + c·x' + k·x = F, end stops at `--stroke-m`),
//! and is answered by one ActuatorFeedback frame. `Disabled`/`SafeRamp` commands ramp the
//! force to rest (zero, or `--preload-n`) through the same model. A RigStatus heartbeat
//! goes out every `--status-period-ms`.
//!
//! The watchdog (`--watchdog-ms`) is fed only by valid commands (good CRC, advancing
//! alive counter). On expiry, on a valid RunnerStatus `Fault`, or on an e-stop, the rig
//! latches its safe state until the re-arm sequence (`--rearm-frames` consecutive valid
//! `Disabled` commands on each axle); see [`crate::transport::can::rig_core`].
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
//! | `--stop-after-force N` | nothing sent once the axle has followed more than N `Force` commands (counted from the first, however long connecting took), ever after |
//! | `--fault-after N` | fault flag and RigStatus `Fault` from n > N |
//! | `--delay-us D` | every answer sent D µs after its command arrived |
//! | `--inject-from S` | the `--*-every` faults, `--force-scale` and `--delay-us` apply only from answer S on |
//! | `--specimen-break-after N` | from n > N: no specimen stiffness, load cell ≈ 0, piston runs to its stop at 0.5 m/s |
//! | `--stuck-after N` | from n > N the measured force repeats answer N's |
//! | `--force-scale K` | measured = K × actual |
//! | `--pressure-low-after N` | pressure `Low` from n > N |
//! | `--estop-after N` | RigStatus `estop` from answer N (of either axle): force to rest at once, latched |
//! | `--estop-clear-after M` | `estop` clears at answer M; the rig stays latched until re-armed |
//! | `--never-ready` | RigStatus `Init` forever, `Force` refused |
//! | `--no-heartbeat` | no RigStatus at all |
//! | `--mode-lie` | feedback says `Disabled`, enabled = 0, while the rig follows `Force` |
//! | `--preload-n F` | the load cell reads F at rest; `Force` starts from F |
//! | `--watchdog-feeds-on-any-frame` | deliberately broken: any frame on a command ID feeds the watchdog, no latch |
//!
//! True dynamics that differ from the config (issue 25 item 5), so the nominal model is
//! wrong in known ways: `--gain-error K` (the force produced per force commanded, e.g.
//! 0.9), `--valve-order 2` with `--natural-frequency-hz` and `--damping-ratio` (a
//! second-order servo-valve instead of the first-order lag), `--bandwidth-hz` (another
//! first-order bandwidth), `--deadband-n` and `--delay-us` (transport delay). Any of the
//! first three puts a [`controller::RigActuator`] in place of the nominal model; the
//! rig's force and slew limits still come last. Without them the rig is the nominal
//! model, bit for bit. The READY line states the dynamics in use.

use std::io::Write as _;

use can_protocol::{Axle, CanFrame, CanIdMap, FrameKind, Node};
use controller::{ActuatorLimits, RigDynamics, ValveOrder};

use crate::cmd::args::CanBusArgs;
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::rt::monotonic_now_ns;
use crate::transport::can::rig_core::{
    FaultPlan, RigBehaviour, RigCore, RigStats, SpecimenParams, WatchdogConfig,
    DEFAULT_REARM_FRAMES,
};
use crate::transport::can::{
    FrameIo, RawCanSocket, RecvEvent, SendError, SocketError, ALL_ERRORS_MASK,
};

/// First line rig-sim prints on stdout once its socket listens.
pub const READY_PREFIX: &str = "rig-sim: ready";

/// `rt-runner rig-sim` options.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RigSimArgs {
    /// Config (the rig's `[actuator]` limits), interface and base id.
    #[command(flatten)]
    pub bus: CanBusArgs,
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
    /// True static gain of the actuator: the force produced per force commanded (0.9
    /// produces 90 % of every command; 1 is the nominal model), in (0, 2].
    #[arg(long, value_name = "K")]
    pub gain_error: Option<f64>,
    /// Order of the servo-valve: 1 (a first-order lag at `--bandwidth-hz`, the default)
    /// or 2 (needs `--natural-frequency-hz` and `--damping-ratio`).
    #[arg(long, value_name = "1|2")]
    pub valve_order: Option<u8>,
    /// `--valve-order 2`: the valve's natural frequency, Hz (at most 0.3 × Nyquist).
    #[arg(long, value_name = "HZ")]
    pub natural_frequency_hz: Option<f64>,
    /// `--valve-order 2`: the valve's damping ratio, in (0, 5].
    #[arg(long, value_name = "ZETA")]
    pub damping_ratio: Option<f64>,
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
    /// Stop answering for good once an axle has followed more than N `Force` commands
    /// (the count starts at force control, not at the first command).
    #[arg(long, value_name = "N")]
    pub stop_after_force: Option<u64>,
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
    /// Latch the safe state (ramp to rest on the rig's own clock) after this long without
    /// a valid command, ms (0: never). Armed by the first valid command.
    #[arg(long, default_value_t = 100)]
    pub watchdog_ms: u64,
    /// Consecutive valid `Disabled` commands on each axle that re-arm a latched rig.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_REARM_FRAMES)]
    pub rearm_frames: u64,
    /// Deliberately broken watchdog: any frame on a command ID feeds it (bad CRC too),
    /// and its safe state ends on the next one (no latch). Only for proving that
    /// `watchdog-verify` fails.
    #[arg(long)]
    pub watchdog_feeds_on_any_frame: bool,
    /// Specimen stiffness, N/m.
    #[arg(long, default_value_t = 1e6)]
    pub specimen_stiffness_n_per_m: f64,
    /// Specimen (moving) mass, kg.
    #[arg(long, default_value_t = 20.0)]
    pub specimen_mass_kg: f64,
    /// Piston end stops at ±this, m (overtravel from 95%).
    #[arg(long, default_value_t = 0.1)]
    pub stroke_m: f64,
    /// Break the specimen after N answers: the load cell reads ~0 and the piston runs to
    /// its stop.
    #[arg(long, value_name = "N")]
    pub specimen_break_after: Option<u64>,
    /// Freeze the measured force after N answers.
    #[arg(long, value_name = "N")]
    pub stuck_after: Option<u64>,
    /// Load-cell gain error: measured = K × actual (from `--inject-from`).
    #[arg(long, value_name = "K", default_value_t = 1.0)]
    pub force_scale: f64,
    /// Report hydraulic pressure `Low` after N answers.
    #[arg(long, value_name = "N")]
    pub pressure_low_after: Option<u64>,
    /// Open the e-stop chain at answer N: RigStatus estop=1, force to rest at once,
    /// safe state latched.
    #[arg(long, value_name = "N")]
    pub estop_after: Option<u64>,
    /// Close the e-stop chain again at answer M (the rig stays latched until re-armed).
    #[arg(long, value_name = "M")]
    pub estop_clear_after: Option<u64>,
    /// Never become ready: RigStatus `Init`, `Force` commands refused.
    #[arg(long)]
    pub never_ready: bool,
    /// Send no RigStatus frames at all.
    #[arg(long)]
    pub no_heartbeat: bool,
    /// Report mode `Disabled` and enabled=0 while actually following `Force` commands.
    #[arg(long)]
    pub mode_lie: bool,
    /// Specimen preload, N: the load cell reads it at rest, and `Force` starts from it.
    #[arg(long, value_name = "F", default_value_t = 0.0)]
    pub preload_n: f64,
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

/// A `--drop-burst` value that is not `START:LEN`; the message quotes it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BurstError {
    /// No `:`.
    #[error("`{0}`: expected START:LEN, e.g. 100:20")]
    Syntax(String),
    /// START is not a whole number.
    #[error("`{text}`: START: {source}")]
    Start {
        /// The value as given.
        text: String,
        /// Why it did not parse.
        source: std::num::ParseIntError,
    },
    /// LEN is not a whole number.
    #[error("`{text}`: LEN: {source}")]
    Len {
        /// The value as given.
        text: String,
        /// Why it did not parse.
        source: std::num::ParseIntError,
    },
    /// START or LEN is 0.
    #[error("`{0}`: START and LEN must be at least 1 (answers count from 1)")]
    Zero(String),
}

fn parse_burst(s: &str) -> Result<(u64, u64), BurstError> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| BurstError::Syntax(s.to_string()))?;
    let start = a
        .trim()
        .parse::<u64>()
        .map_err(|source| BurstError::Start {
            text: s.to_string(),
            source,
        })?;
    let len = b.trim().parse::<u64>().map_err(|source| BurstError::Len {
        text: s.to_string(),
        source,
    })?;
    if start == 0 || len == 0 {
        return Err(BurstError::Zero(s.to_string()));
    }
    Ok((start, len))
}

/// Answers waiting for `--delay-us` (`ecu-sim --late-us`), in arrival order (the delay
/// is the same for all).
pub(crate) struct DelayQueue {
    buf: [(u64, CanFrame); 512],
    head: usize,
    len: usize,
}

impl DelayQueue {
    pub(crate) fn new() -> Self {
        Self {
            buf: [(0, CanFrame::default()); 512],
            head: 0,
            len: 0,
        }
    }

    pub(crate) fn push(&mut self, due_ns: u64, f: CanFrame) -> bool {
        if self.len == self.buf.len() {
            return false;
        }
        let i = (self.head + self.len) % self.buf.len();
        self.buf[i] = (due_ns, f);
        self.len += 1;
        true
    }

    pub(crate) fn next_due(&self) -> Option<u64> {
        (self.len > 0).then(|| self.buf[self.head].0)
    }

    pub(crate) fn pop_due(&mut self, now_ns: u64) -> Option<CanFrame> {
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
    /// Noise, deadband, faults, true dynamics.
    pub behaviour: RigBehaviour,
}

/// The true dynamics the flags ask for (`None`: none of `--gain-error`, `--valve-order`,
/// `--natural-frequency-hz`, `--damping-ratio`, so the nominal model), validated by
/// [`RigDynamics::validate`]; errors name the flag.
pub fn true_dynamics(
    args: &RigSimArgs,
    limits: &ActuatorLimits,
    dt_s: f64,
) -> Result<Option<RigDynamics>, CmdError> {
    let second_order = [
        ("--natural-frequency-hz", args.natural_frequency_hz),
        ("--damping-ratio", args.damping_ratio),
    ];
    if args.gain_error.is_none()
        && args.valve_order.is_none()
        && second_order.iter().all(|(_, v)| v.is_none())
    {
        return Ok(None);
    }
    let valve = match args.valve_order.unwrap_or(1) {
        1 => {
            if let Some((flag, _)) = second_order.iter().find(|(_, v)| v.is_some()) {
                return Err(CmdError::refused(format!(
                    "{flag}: a second-order valve's flag: add `--valve-order 2`, or remove it"
                )));
            }
            ValveOrder::First {
                bandwidth_hz: limits.bandwidth_hz,
            }
        }
        2 => {
            if args.bandwidth_hz.is_some() {
                return Err(CmdError::refused(
                    "--bandwidth-hz: the first-order bandwidth; `--valve-order 2` takes                      `--natural-frequency-hz` and `--damping-ratio`",
                ));
            }
            let [natural_hz, damping_ratio] = second_order.map(|(flag, v)| {
                v.ok_or_else(|| {
                    CmdError::refused(format!(
                        "{flag}: missing; `--valve-order 2` needs `--natural-frequency-hz`                          and `--damping-ratio`"
                    ))
                })
            });
            ValveOrder::Second {
                natural_hz: natural_hz?,
                damping_ratio: damping_ratio?,
            }
        }
        other => {
            return Err(CmdError::refused(format!(
                "--valve-order {other}: expected 1 (a first-order lag) or 2 (a second-order valve)"
            )))
        }
    };
    let d = RigDynamics {
        gain: args.gain_error.unwrap_or(1.0),
        valve,
        // The deadband stays the rig's own (`--deadband-n`, before the valve either way)
        // and the delay is on the wire (`--delay-us`).
        deadband_n: 0.0,
        delay_cycles: 0,
    };
    d.validate(dt_s).map_err(|e| {
        // `validate` spells the field as the `[virtual_rig]` key; here it is a flag.
        let flag = match e.field {
            "virtual_rig.gain" => "--gain-error".to_string(),
            f => format!(
                "--{}",
                f.trim_start_matches("virtual_rig.").replace('_', "-")
            ),
        };
        CmdError::refused(format!("{flag} {}: expected {}", e.value, e.expected))
    })?;
    Ok(Some(d))
}

/// The READY line's description of the true dynamics (additive keys).
fn dynamics_keys(b: &RigBehaviour, limits: &ActuatorLimits, delay_us: u64) -> String {
    let valve = match b.true_dynamics.map(|d| d.valve) {
        Some(ValveOrder::Second {
            natural_hz,
            damping_ratio,
        }) => {
            format!("valve_order=2 natural_frequency_hz={natural_hz} damping_ratio={damping_ratio}")
        }
        Some(ValveOrder::First { bandwidth_hz }) => {
            format!("valve_order=1 true_bandwidth_hz={bandwidth_hz}")
        }
        None => format!("valve_order=1 true_bandwidth_hz={}", limits.bandwidth_hz),
    };
    format!(
        "gain={} {valve} deadband_n={} delay_us={delay_us}",
        b.true_dynamics.map_or(1.0, |d| d.gain),
        b.deadband_n
    )
}

/// Resolves config + CLI. Every error is a refusal (exit 2), except a stop signal while
/// the config is read (exit 128 + N, 130 for SIGINT), which keeps its own exit code.
pub fn setup(args: &RigSimArgs) -> Result<RigSetup, CmdError> {
    let cfg = args.bus.resolve()?;
    let ids =
        CanIdMap::new(cfg.can.base_id).map_err(|e| CmdError::refused(format!("--base-id: {e}")))?;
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
    limits.validate().map_err(|e| {
        CmdError::refused(format!(
            "rig {}: = {}: expected {}",
            e.field, e.value, e.expected
        ))
    })?;
    let non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !non_negative(args.noise_n) || !non_negative(args.deadband_n) {
        return Err(CmdError::refused(
            "--noise-n and --deadband-n: expected finite values ≥ 0",
        ));
    }
    if !(args.force_scale.is_finite() && args.force_scale.abs() <= 10.0) {
        return Err(CmdError::refused(format!(
            "--force-scale {}: expected a finite gain within ±10",
            args.force_scale
        )));
    }
    if !(args.preload_n.is_finite() && args.preload_n.abs() <= limits.max_force_n) {
        return Err(CmdError::refused(format!(
            "--preload-n {}: expected |F| ≤ the rig's force limit {} N",
            args.preload_n, limits.max_force_n
        )));
    }
    if args.rearm_frames == 0 {
        return Err(CmdError::refused("--rearm-frames 0: expected N ≥ 1"));
    }
    let faults = FaultPlan {
        drop_every: args.drop_every,
        drop_burst: args.drop_burst,
        corrupt_crc_every: args.corrupt_crc_every,
        repeat_counter_every: args.repeat_counter_every,
        stop_after: args.stop_after,
        stop_after_force: args.stop_after_force,
        fault_after: args.fault_after,
        inject_from: args.inject_from,
        specimen_break_after: args.specimen_break_after,
        stuck_after: args.stuck_after,
        pressure_low_after: args.pressure_low_after,
        estop_after: args.estop_after,
        estop_clear_after: args.estop_clear_after,
        never_ready: args.never_ready,
        no_heartbeat: args.no_heartbeat,
        mode_lie: args.mode_lie,
    };
    faults.validate().map_err(|e| CmdError::refused(e.msg))?;
    let specimen = SpecimenParams {
        stiffness_n_per_m: args.specimen_stiffness_n_per_m,
        mass_kg: args.specimen_mass_kg,
        stroke_m: args.stroke_m,
        ..SpecimenParams::default()
    };
    specimen.validate().map_err(|e| CmdError::refused(e.msg))?;
    let true_dynamics = true_dynamics(args, &limits, cfg.dt_s())?;
    Ok(RigSetup {
        iface: cfg.can.rig_iface().to_string(),
        ids,
        limits,
        dt_s: cfg.dt_s(),
        behaviour: RigBehaviour {
            noise_n: args.noise_n,
            noise_seed: args.noise_seed,
            deadband_n: args.deadband_n,
            faults,
            force_scale: args.force_scale,
            preload_n: args.preload_n,
            specimen,
            watchdog: WatchdogConfig {
                timeout_ns: args.watchdog_ms * 1_000_000,
                rearm_frames: args.rearm_frames,
                feeds_on_any_frame: args.watchdog_feeds_on_any_frame,
            },
            true_dynamics,
        },
    })
}

/// `rt-runner rig-sim`.
pub fn main(args: &RigSimArgs) -> CmdResult {
    let setup = setup(args)?;
    if args.rt_priority.is_some() || args.cpu.is_some() {
        let req = crate::rt::RtRequest {
            policy: match args.rt_priority {
                Some(priority) => crate::rt::SchedPolicy::Fifo { priority },
                None => crate::rt::SchedPolicy::Other,
            },
            cpu_affinity: args.cpu.map(|c| vec![c]),
            require_rt: args.rt_priority.is_some(),
            ..crate::rt::RtRequest::default()
        };
        crate::rt::apply_rt(&req).map_err(|e| CmdError::refused(format!("scheduling: {e}")))?;
    }
    let stats = run(args, &setup).map_err(|e| CmdError::fault(e.to_string()))?;
    if !args.quiet {
        crate::process::stderr_line(format_args!(
            "rig-sim: done {}",
            serde_json::to_string(&stats).unwrap_or_default()
        ));
    }
    Ok(Exit::Completed)
}

/// Why a simulator loop (`rig-sim`, `ecu-sim`) ended early. Both end the command with a
/// fault (exit 1), as before: the simulator had started and the bench may have seen it.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The socket could not be opened.
    #[error(transparent)]
    Socket(#[from] SocketError),
    /// The interface failed while the simulator was running.
    #[error("CAN interface `{iface}` failed: {source}")]
    Down {
        /// The interface.
        iface: String,
        /// The OS error.
        source: std::io::Error,
    },
}

fn run(args: &RigSimArgs, s: &RigSetup) -> Result<RigStats, SimError> {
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
    // What the socket side did (answers, failures, error frames); the rest is the core's.
    let mut io = RigStats::default();
    let mut echoed = [0u64; 2];
    let mut delayed = DelayQueue::new();
    let delay_ns = args.delay_us * 1000;
    let status_ns = args.status_period_ms * 1_000_000;
    let start = monotonic_now_ns();
    let mut next_status = start;
    {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(
            out,
            "{READY_PREFIX} iface={} base_id={:#05x} mode={} max_force_n={} slew_n_per_s={} bandwidth_hz={} dt_s={} \
             watchdog_ms={} status_period_ms={} rearm_frames={} {}",
            s.iface,
            ids.base_id(),
            if args.echo { "echo" } else { "rig" },
            s.limits.max_force_n,
            s.limits.max_slew_n_per_s,
            s.limits.bandwidth_hz,
            s.dt_s,
            args.watchdog_ms,
            args.status_period_ms,
            args.rearm_frames,
            dynamics_keys(&s.behaviour, &s.limits, args.delay_us),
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
    // Receive first, then run the clock: a rig that was descheduled finds the commands
    // queued meanwhile before it looks at its watchdog, so its own stall is never taken
    // for a silent runner.
    let mut wake = start;
    while !process::stop_requested() {
        match sock.recv_until(wake) {
            RecvEvent::Frame(f, t_ns) => {
                if args.echo {
                    if let Some(i) = cmd_ids.iter().position(|&id| id == f.id) {
                        echoed[i] += 1;
                        let back = CanFrame { id: fb_ids[i], ..f };
                        send_with_retry(&mut sock, &back, &mut io);
                    }
                } else if let Some((i, answer)) = core.on_frame(&f, t_ns) {
                    let delayed_from = core.stats().commands_rx[i] >= args.inject_from;
                    if delay_ns == 0 || !delayed_from {
                        send_with_retry(&mut sock, &answer, &mut io);
                    } else if !delayed.push(t_ns + delay_ns, answer) {
                        io.tx_failed += 1;
                    }
                }
            }
            RecvEvent::Error(_) => io.error_frames += 1,
            RecvEvent::Unexpected | RecvEvent::Timeout => {}
            RecvEvent::Down(e) => {
                return Err(SimError::Down {
                    iface: s.iface.clone(),
                    source: std::io::Error::from_raw_os_error(e),
                })
            }
        }
        let now = monotonic_now_ns();
        while let Some(f) = delayed.pop_due(now) {
            send_with_retry(&mut sock, &f, &mut io);
        }
        if done(&core, &echoed) && delayed.next_due().is_none() {
            break;
        }
        if !args.echo {
            core.tick(now);
            if status_ns > 0 && now >= next_status {
                // A heartbeat is not an answer: its failure is only counted.
                if let Some(f) = core.status_frame(((now - start) / 1_000_000) as u32) {
                    if sock.send(&f).is_err() {
                        io.tx_failed += 1;
                    }
                }
                next_status = now + status_ns;
            }
        }
        // Wake for the next due answer, heartbeat or rig clock step, and at least every
        // 20 ms to look at the stop flag.
        wake = now + 20_000_000;
        if let Some(d) = delayed.next_due() {
            wake = wake.min(d);
        }
        if !args.echo {
            if status_ns > 0 {
                wake = wake.min(next_status);
            }
            if let Some(t) = core.next_tick_ns() {
                wake = wake.min(t);
            }
        }
    }
    let mut stats = *core.stats();
    if args.echo {
        stats.commands_rx = echoed;
    }
    stats.answers_tx = io.answers_tx;
    stats.tx_failed = io.tx_failed;
    stats.error_frames = io.error_frames;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        rig: RigSimArgs,
    }

    fn setup_with(flags: &[&str]) -> Result<RigSetup, CmdError> {
        use clap::Parser as _;
        let argv = std::iter::once("rig-sim").chain(flags.iter().copied());
        setup(&Cli::try_parse_from(argv).expect("flags parse").rig)
    }

    fn refusal(flags: &[&str]) -> String {
        let e = setup_with(flags).expect_err("refused");
        assert_eq!(e.exit, Exit::Refused, "{}", e.msg);
        e.msg
    }

    #[test]
    fn true_dynamics_flags_build_the_rig_they_name() {
        // No flag: the nominal model, as before.
        assert_eq!(setup_with(&[]).unwrap().behaviour.true_dynamics, None);
        let s = setup_with(&["--gain-error", "0.9", "--deadband-n", "50"]).unwrap();
        let d = s.behaviour.true_dynamics.expect("true dynamics");
        assert_eq!(d.gain, 0.9);
        assert_eq!(
            d.valve,
            ValveOrder::First {
                bandwidth_hz: s.limits.bandwidth_hz
            }
        );
        assert_eq!((d.deadband_n, d.delay_cycles), (0.0, 0));
        assert_eq!(s.behaviour.deadband_n, 50.0);
        let keys = dynamics_keys(&s.behaviour, &s.limits, 3000);
        assert!(
            keys.starts_with("gain=0.9 valve_order=1 ")
                && keys.ends_with(" deadband_n=50 delay_us=3000"),
            "{keys}"
        );
        let s = setup_with(&[
            "--valve-order",
            "2",
            "--natural-frequency-hz",
            "40",
            "--damping-ratio",
            "0.3",
        ])
        .unwrap();
        let d = s.behaviour.true_dynamics.expect("true dynamics");
        assert_eq!(d.gain, 1.0);
        assert_eq!(
            d.valve,
            ValveOrder::Second {
                natural_hz: 40.0,
                damping_ratio: 0.3
            }
        );
        let keys = dynamics_keys(&s.behaviour, &s.limits, 0);
        assert!(
            keys.contains("valve_order=2 natural_frequency_hz=40 damping_ratio=0.3"),
            "{keys}"
        );
    }

    #[test]
    fn true_dynamics_refusals_name_the_flag() {
        for (flags, names) in [
            (&["--gain-error", "0"][..], "--gain-error 0"),
            (&["--gain-error", "2.5"], "--gain-error 2.5"),
            (&["--gain-error", "NaN"], "--gain-error"),
            (&["--valve-order", "3"], "--valve-order 3"),
            (&["--natural-frequency-hz", "40"], "--natural-frequency-hz"),
            (
                &["--valve-order", "1", "--damping-ratio", "0.5"],
                "--damping-ratio",
            ),
            (
                &["--valve-order", "2", "--natural-frequency-hz", "40"],
                "--damping-ratio: missing",
            ),
            (
                &[
                    "--valve-order",
                    "2",
                    "--damping-ratio",
                    "0.5",
                    "--natural-frequency-hz",
                    "400",
                ],
                "--natural-frequency-hz 400",
            ),
            (
                &[
                    "--valve-order",
                    "2",
                    "--natural-frequency-hz",
                    "40",
                    "--damping-ratio",
                    "0",
                ],
                "--damping-ratio 0",
            ),
            (
                &[
                    "--valve-order",
                    "2",
                    "--natural-frequency-hz",
                    "40",
                    "--damping-ratio",
                    "0.5",
                    "--bandwidth-hz",
                    "30",
                ],
                "--bandwidth-hz",
            ),
            (
                &["--gain-error", "0.9", "--bandwidth-hz", "600"],
                "--bandwidth-hz",
            ),
        ] {
            let msg = refusal(flags);
            assert!(msg.starts_with(names), "{flags:?}: {msg}");
        }
    }

    #[test]
    fn burst_arguments_parse_or_name_the_problem() {
        assert_eq!(parse_burst("100:20"), Ok((100, 20)));
        assert!(parse_burst("0:5").is_err() && parse_burst("7").is_err());
    }
}
