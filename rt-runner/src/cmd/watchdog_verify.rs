//! `rt-runner watchdog-verify`: proves that the rig's own watchdog takes it to a
//! latched safe state when the runner stops commanding.
//!
//! Per case it arms the rig (the re-arm sequence of `Disabled` commands), ramps both
//! actuators to a small hold force through a [`CommandEnvelope`] with the config's
//! limits, and holds it. Then the fault:
//!
//! * `silent`: nothing more is sent, as when the runner dies;
//! * `bad-crc`: only command frames with a corrupted CRC are sent, every period, as
//!   when a runner babbles garbage. A rig that counts any frame as a sign of life
//!   never trips.
//!
//! It times how long the rig takes to report `SafeState` in its RigStatus, counted
//! from the last valid command. Then it sends valid `Force` commands again, at the hold
//! force that was commanded before the fault (no step in the command). A latched rig
//! refuses them: every answer is not enabled and not `Force`, and the force, which the
//! rig ramps down on its own, reaches ≈ 0 within the limit plus the ramp time. It also
//! times that. [`LATCH_FRAMES`] more `Force` commands must then still be refused. The
//! case ends with the envelope's ramp to zero (`SafeRamp`) and `Disabled`.
//!
//! The default limit is the rig's watchdog + one RigStatus period + `--margin-ms`: the
//! rig notices the silence after its watchdog time and reports it with its next
//! heartbeat, which is up to one status period later. With `--spawn-rig` both come from
//! the spawned rig's ready line; otherwise from `--rig-watchdog-ms` and
//! `--rig-status-period-ms`.

use std::fmt::Write as _;

use can_protocol::{
    ActuatorCommand as CommandMsg, ActuatorFeedback as FeedbackMsg, ActuatorMode, AliveCounter,
    Axle, CanFrame, CanIdMap, E2eChecker, FrameKind, Node, NodeState, NodeStatus,
};
use controller::CommandEnvelope;
use serde_json::json;

use crate::cmd::args::CanTargetArgs;
use crate::cmd::verdict::{self, Criterion, VerifyArgs};
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::rt::{monotonic_now_ns, sleep_until_ns};
use crate::transport::can::rig_core::DEFAULT_REARM_FRAMES;
use crate::transport::can::{FrameIo, RawCanSocket, RecvEvent, SendError, ALL_ERRORS_MASK};

/// Valid `Force` commands sent after the safe state to check that it is latched.
pub const LATCH_FRAMES: u64 = 5;

/// A fault case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Case {
    /// Stop sending anything.
    Silent,
    /// Send only command frames with a bad CRC.
    BadCrc,
}

impl Case {
    /// The name in reports and JUnit.
    pub fn name(self) -> &'static str {
        match self {
            Case::Silent => "silent",
            Case::BadCrc => "bad-crc",
        }
    }
}

/// `rt-runner watchdog-verify` options.
#[derive(Debug, Clone, clap::Args)]
pub struct WatchdogVerifyArgs {
    /// The rig: config (`[actuator]` limits, `run.period_us`), interface, base id,
    /// `--spawn-rig`.
    #[command(flatten)]
    pub target: CanTargetArgs,
    /// `--junit`, `--json`, `--allow-real-rig`.
    #[command(flatten)]
    pub report: VerifyArgs,
    /// Cases to run (repeatable; default: all, in this order).
    #[arg(long = "case", value_enum)]
    pub cases: Vec<Case>,
    /// Longest accepted time from the last valid command to RigStatus `SafeState`, ms
    /// (default: rig watchdog + one status period + `--margin-ms`).
    #[arg(long, value_name = "MS")]
    pub limit_ms: Option<u64>,
    /// Scheduling margin of the default limit, ms.
    #[arg(long, value_name = "MS", default_value_t = 50)]
    pub margin_ms: u64,
    /// The rig's watchdog time, ms, when it is not spawned (a spawned rig tells).
    #[arg(long, value_name = "MS", default_value_t = 100)]
    pub rig_watchdog_ms: u64,
    /// The rig's RigStatus period, ms, when it is not spawned (a spawned rig tells).
    #[arg(long, value_name = "MS", default_value_t = 100)]
    pub rig_status_period_ms: u64,
    /// The rig's re-arm sequence length, when it is not spawned (a spawned rig tells).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_REARM_FRAMES)]
    pub rearm_frames: u64,
    /// Hold force as a fraction of `actuator.max_force_n` (0 < f ≤ 0.5).
    #[arg(long, default_value_t = 0.1)]
    pub hold_fraction: f64,
    /// How long to hold the force before the fault, ms (at least until the rig's
    /// heartbeat reports `Running`).
    #[arg(long, value_name = "MS", default_value_t = 200)]
    pub hold_ms: u64,
    /// A force this small counts as zero, N.
    #[arg(long, value_name = "N", default_value_t = 5.0)]
    pub zero_tol_n: f64,
}

/// The rig's watchdog settings the limit is computed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct RigTiming {
    /// Watchdog time, ms.
    pub watchdog_ms: u64,
    /// RigStatus period, ms.
    pub status_period_ms: u64,
    /// Re-arm sequence length (valid `Disabled` commands per axle).
    pub rearm_frames: u64,
}

impl RigTiming {
    /// Overrides the fields that rig-sim's ready line states (`watchdog_ms=…`,
    /// `status_period_ms=…`, `rearm_frames=…`); other words are ignored.
    pub fn with_ready_line(mut self, line: &str) -> Self {
        for word in line.split_whitespace() {
            let Some((key, value)) = word.split_once('=') else {
                continue;
            };
            let Ok(v) = value.parse::<u64>() else {
                continue;
            };
            match key {
                "watchdog_ms" => self.watchdog_ms = v,
                "status_period_ms" => self.status_period_ms = v,
                "rearm_frames" => self.rearm_frames = v,
                _ => {}
            }
        }
        self
    }

    /// The default limit: the watchdog, then up to one heartbeat period until it is
    /// reported, then `margin_ms` for scheduling.
    pub fn default_limit_ms(&self, margin_ms: u64) -> u64 {
        self.watchdog_ms + self.status_period_ms + margin_ms
    }
}

/// A test driver on the runner's side of the bus: valid and corrupted commands with its
/// own alive counters, E2E-checked answers and RigStatus frames. Generic over
/// [`FrameIo`], so host tests run it against the loopback rig.
pub struct RigDriver<S: FrameIo> {
    io: S,
    ids: CanIdMap,
    counters: [AliveCounter; 2],
    fb_checkers: [E2eChecker; 2],
    status_checker: E2eChecker,
    timeout_ns: u64,
    /// The newest valid RigStatus and when it arrived (CLOCK_MONOTONIC, ns).
    pub last_status: Option<(NodeStatus, u64)>,
    /// When the last valid command pair went out, ns.
    pub last_valid_tx_ns: u64,
    /// Answers that arrived outside an exchange (e.g. to corrupted commands).
    pub unexpected_answers: u64,
    /// Valid RigStatus frames received.
    pub statuses_rx: u64,
}

impl<S: FrameIo> RigDriver<S> {
    /// A driver on `io` for the rig at `ids`, waiting up to `timeout_ns` per answer.
    pub fn new(io: S, ids: CanIdMap, timeout_ns: u64) -> Self {
        // Up to two lost frames between answers are fine, as in the runner's link.
        let checker = |k| E2eChecker::for_kind(k, 3).expect("3 is a valid max delta");
        Self {
            io,
            ids,
            counters: [AliveCounter::ZERO; 2],
            fb_checkers: Axle::ALL.map(|a| checker(FrameKind::ActuatorFeedback(a))),
            status_checker: checker(FrameKind::Status(Node::Rig)),
            timeout_ns,
            last_status: None,
            last_valid_tx_ns: 0,
            unexpected_answers: 0,
            statuses_rx: 0,
        }
    }

    fn send_frame(&mut self, f: &CanFrame) -> Result<(), DriverError> {
        // A full queue drains as the rig reads; give it a millisecond.
        let until = monotonic_now_ns() + 1_000_000;
        loop {
            match self.io.send(f) {
                Ok(()) => return Ok(()),
                Err(SendError::QueueFull) if monotonic_now_ns() < until => std::hint::spin_loop(),
                Err(reason) => return Err(DriverError::Send { id: f.id, reason }),
            }
        }
    }

    fn frames(
        &mut self,
        mode: ActuatorMode,
        force_n: [f64; 2],
    ) -> Result<[CanFrame; 2], DriverError> {
        let mut out = [CanFrame::default(); 2];
        for (i, o) in out.iter_mut().enumerate() {
            *o = CommandMsg {
                axle: Axle::ALL[i],
                mode,
                force_setpoint_n: force_n[i],
            }
            .encode(&self.ids, self.counters[i].post_inc())?;
        }
        Ok(out)
    }

    /// Sends one valid command per axle.
    pub fn send(&mut self, mode: ActuatorMode, force_n: [f64; 2]) -> Result<(), DriverError> {
        for f in self.frames(mode, force_n)? {
            self.send_frame(&f)?;
        }
        self.last_valid_tx_ns = monotonic_now_ns();
        Ok(())
    }

    /// Sends one `Force` command per axle with its CRC corrupted (the alive counter
    /// advances, as a real sender's would).
    pub fn send_bad_crc(&mut self, force_n: [f64; 2]) -> Result<(), DriverError> {
        for mut f in self.frames(ActuatorMode::Force, force_n)? {
            f.data[0] ^= 0xA5;
            self.send_frame(&f)?;
        }
        Ok(())
    }

    /// Handles one received frame: a valid answer (axle, message), or a RigStatus.
    fn on_frame(&mut self, f: &CanFrame, t_ns: u64) -> Option<(usize, FeedbackMsg)> {
        if f.id == self.ids.id(FrameKind::Status(Node::Rig)) {
            if self.status_checker.check(Some(f)).is_new_valid_data() {
                if let Ok((s, _)) = NodeStatus::decode(&self.ids, f) {
                    self.last_status = Some((s, t_ns));
                    self.statuses_rx += 1;
                }
            }
            return None;
        }
        let i = Axle::ALL
            .iter()
            .position(|&a| self.ids.id(FrameKind::ActuatorFeedback(a)) == f.id)?;
        if !self.fb_checkers[i].check(Some(f)).is_new_valid_data() {
            return None;
        }
        FeedbackMsg::decode(&self.ids, f).ok().map(|(m, _)| (i, m))
    }

    /// Receives until `deadline_ns`, or until `done` says so after a frame. Returns the
    /// answers seen per axle (the newest).
    fn receive(
        &mut self,
        deadline_ns: u64,
        mut done: impl FnMut(&Self, &[Option<FeedbackMsg>; 2]) -> bool,
    ) -> Result<[Option<FeedbackMsg>; 2], DriverError> {
        let mut got = [None; 2];
        loop {
            match self.io.recv_until(deadline_ns) {
                RecvEvent::Frame(f, t_ns) => {
                    if let Some((i, m)) = self.on_frame(&f, t_ns) {
                        got[i] = Some(m);
                    }
                    if done(self, &got) {
                        return Ok(got);
                    }
                }
                RecvEvent::Timeout => return Ok(got),
                RecvEvent::Down(e) => {
                    return Err(DriverError::Down(std::io::Error::from_raw_os_error(e)))
                }
                RecvEvent::Error(_) | RecvEvent::Unexpected => {}
            }
        }
    }

    /// Sends one valid command per axle and waits for both answers (up to the timeout).
    pub fn exchange(
        &mut self,
        mode: ActuatorMode,
        force_n: [f64; 2],
    ) -> Result<[Option<FeedbackMsg>; 2], DriverError> {
        self.send(mode, force_n)?;
        let deadline = monotonic_now_ns() + self.timeout_ns;
        self.receive(deadline, |_, g| g.iter().all(Option::is_some))
    }

    /// Receives until a valid RigStatus for which `want` holds arrives (returned with its
    /// arrival time) or `deadline_ns` passes. Answers seen meanwhile are counted as
    /// unexpected: nothing valid was sent.
    pub fn wait_status(
        &mut self,
        deadline_ns: u64,
        want: impl Fn(&NodeStatus) -> bool,
    ) -> Result<Option<(NodeStatus, u64)>, DriverError> {
        let before = self.statuses_rx;
        let mut hit = None;
        let got = self.receive(deadline_ns, |d, _| {
            hit = d
                .last_status
                .filter(|(s, _)| d.statuses_rx != before && want(s));
            hit.is_some()
        })?;
        self.unexpected_answers += got.iter().flatten().count() as u64;
        Ok(hit)
    }
}

/// What one case measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct CaseReport {
    /// The case.
    pub case: &'static str,
    /// The rig followed the hold force (enabled, within 5%) and reported `Running`.
    pub armed: bool,
    /// The measured hold force [front, rear], N (NaN: no answer).
    pub hold_measured_n: [f64; 2],
    /// The rig reported `Running` during the hold.
    pub running_seen: bool,
    /// Last valid command → RigStatus `SafeState`, ms (`None`: not within the wait).
    pub safe_state_ms: Option<f64>,
    /// Last valid command → the first answers of both axles that read zero force, not
    /// enabled, to `Force` commands sent after `SafeState`, ms.
    pub zero_force_ms: Option<f64>,
    /// Largest |force| in the first answers after the fault, N.
    pub first_force_n: Option<f64>,
    /// Answers after the fault that followed a `Force` command (enabled or mode `Force`;
    /// in the last [`LATCH_FRAMES`] also a force above the tolerance); an axle without any
    /// answer there counts all of them.
    pub latch_violations: u64,
    /// Answers to commands that were not valid (the rig must not answer those).
    pub unexpected_answers: u64,
}

/// The settings of one verification run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    /// Command period, ns.
    pub period_ns: u64,
    /// The configured force limit, N.
    pub max_force_n: f64,
    /// The configured slew limit, N/s.
    pub max_slew_n_per_s: f64,
    /// Hold force, N.
    pub hold_n: f64,
    /// Hold time, ns.
    pub hold_ns: u64,
    /// The rig's timing.
    pub rig: RigTiming,
    /// PASS limit for the time to `SafeState`, ms.
    pub limit_ms: u64,
    /// Zero tolerance, N.
    pub zero_tol_n: f64,
    /// How long the rig may take to ramp the hold force to zero once latched, ms.
    pub ramp_ms: f64,
}

impl Plan {
    /// How long to wait for `SafeState` before giving up: well past the limit, so a
    /// slow rig is reported with its time, not just as missing.
    fn give_up_ns(&self) -> u64 {
        (2 * self.limit_ms).max(self.limit_ms + 1000) * 1_000_000
    }
}

/// Sleeps to the next period boundary (restarting the grid after an overrun).
fn pace(next_ns: &mut u64, period_ns: u64) {
    *next_ns += period_ns;
    let now = monotonic_now_ns();
    if *next_ns <= now {
        *next_ns = now;
    } else {
        sleep_until_ns(*next_ns);
    }
}

/// Why a [`RigDriver`] exchange or a case could not go on. All end `watchdog-verify`
/// with a fault (exit 1).
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// A command frame could not be sent (other than a full queue that did not drain).
    #[error("cannot send frame {id:#05x}: {reason:?}")]
    Send {
        /// The frame's CAN ID.
        id: u16,
        /// Why the socket refused it.
        reason: SendError,
    },
    /// A command could not be encoded.
    #[error("{0}")]
    Encode(#[from] can_protocol::EncodeError),
    /// The CAN interface failed.
    #[error("CAN interface failed: {0}")]
    Down(std::io::Error),
    /// The `[actuator]` limits do not make a command envelope.
    #[error("`actuator.{}` = {}: {}", .0.field, .0.value, .0.expected)]
    Envelope(controller::LimitError),
}

/// Runs one case against the rig behind `d` and reports what it measured.
pub fn run_case<S: FrameIo>(
    d: &mut RigDriver<S>,
    plan: &Plan,
    case: Case,
) -> Result<CaseReport, DriverError> {
    let mut rep = CaseReport {
        case: case.name(),
        ..CaseReport::default()
    };
    let p = plan.period_ns;
    let dt_s = p as f64 * 1e-9;
    let mut env = CommandEnvelope::new(plan.max_force_n, plan.max_slew_n_per_s, dt_s)
        .map_err(DriverError::Envelope)?;
    let mut next = monotonic_now_ns();
    // Arm: the re-arm sequence, with a little to spare.
    for _ in 0..plan.rig.rearm_frames + 2 {
        d.exchange(ActuatorMode::Disabled, [0.0; 2])?;
        pace(&mut next, p);
    }
    let arm_ns = monotonic_now_ns();
    let hold = [plan.hold_n; 2];
    // The newest answer per axle: one late answer must not make an armed rig look off.
    let mut last: [Option<FeedbackMsg>; 2] = [None; 2];
    let keep = |last: &mut [Option<FeedbackMsg>; 2], got: [Option<FeedbackMsg>; 2]| {
        for (l, g) in last.iter_mut().zip(got) {
            if g.is_some() {
                *l = g;
            }
        }
    };
    loop {
        let (cmd, _) = env.apply(hold);
        keep(&mut last, d.exchange(ActuatorMode::Force, cmd)?);
        pace(&mut next, p);
        if cmd == hold {
            break;
        }
    }
    // Hold, at least until a heartbeat after arming says Running.
    let hold_end = monotonic_now_ns() + plan.hold_ns;
    let give_up = hold_end + 3 * plan.rig.status_period_ms * 1_000_000;
    loop {
        let now = monotonic_now_ns();
        rep.running_seen = d
            .last_status
            .is_some_and(|(s, t)| t >= arm_ns && s.state == NodeState::Running);
        if now >= give_up || now >= hold_end && rep.running_seen {
            break;
        }
        keep(&mut last, d.exchange(ActuatorMode::Force, hold)?);
        pace(&mut next, p);
    }
    rep.hold_measured_n = last.map(|m| m.map_or(f64::NAN, |m| m.measured_force_n));
    let followed = last.iter().all(|m| {
        m.is_some_and(|m| {
            m.mode == ActuatorMode::Force
                && m.flags.enabled
                && (m.measured_force_n - plan.hold_n).abs() <= 0.05 * plan.hold_n + plan.zero_tol_n
        })
    });
    rep.armed = followed && rep.running_seen;

    // The fault.
    let t0 = d.last_valid_tx_ns;
    let deadline = t0 + plan.give_up_ns();
    let safe = |s: &NodeStatus| s.state == NodeState::SafeState;
    let reached = match case {
        Case::Silent => d.wait_status(deadline, safe)?,
        Case::BadCrc => loop {
            d.send_bad_crc(hold)?;
            let now = monotonic_now_ns();
            if now >= deadline {
                break None;
            }
            if let Some(hit) = d.wait_status((now + p).min(deadline), safe)? {
                break Some(hit);
            }
        },
    };
    rep.safe_state_ms = reached.map(|(_, t)| t.saturating_sub(t0) as f64 * 1e-6);

    // Back on the bus with valid commands: Force at the hold force, exactly what was
    // commanded before the fault (so no step in the command), which a latched rig must
    // refuse. It ramps to zero on its own; wait until both axles read zero. The first
    // command may go unanswered (the rig resynchronises its alive-counter check after
    // the corrupted frames).
    let followed = |m: &FeedbackMsg| m.mode == ActuatorMode::Force || m.flags.enabled;
    let zero_by = t0 + plan.give_up_ns();
    loop {
        let got = d.exchange(ActuatorMode::Force, hold)?;
        pace(&mut next, p);
        let now = monotonic_now_ns();
        if rep.first_force_n.is_none() && got.iter().all(Option::is_some) {
            rep.first_force_n = got
                .iter()
                .flatten()
                .map(|m| m.measured_force_n.abs())
                .reduce(f64::max);
        }
        rep.latch_violations += got.iter().flatten().filter(|m| followed(m)).count() as u64;
        let zero = got.iter().all(|m| {
            m.is_some_and(|m| !followed(&m) && m.measured_force_n.abs() <= plan.zero_tol_n)
        });
        if zero {
            rep.zero_force_ms = Some(now.saturating_sub(t0) as f64 * 1e-6);
            break;
        }
        if now >= zero_by {
            break;
        }
    }

    // The latch: more valid Force commands must still be refused. A lost answer proves
    // nothing either way; an axle that never answers counts as not latched.
    let mut answered = [0u64; 2];
    for _ in 0..LATCH_FRAMES {
        let got = d.exchange(ActuatorMode::Force, hold)?;
        pace(&mut next, p);
        for (n, m) in answered.iter_mut().zip(got.iter().flatten()) {
            *n += 1;
            if followed(m) || m.measured_force_n.abs() > plan.zero_tol_n {
                rep.latch_violations += 1;
            }
        }
    }
    rep.latch_violations += LATCH_FRAMES * answered.iter().filter(|&&n| n == 0).count() as u64;
    // Leave the rig at zero and disabled, inside the envelope.
    loop {
        let (cmd, at_zero) = env.ramp_to_zero();
        let mode = if at_zero {
            ActuatorMode::Disabled
        } else {
            ActuatorMode::SafeRamp
        };
        d.exchange(mode, cmd)?;
        pace(&mut next, p);
        if at_zero {
            break;
        }
    }
    rep.unexpected_answers = d.unexpected_answers;
    d.unexpected_answers = 0;
    Ok(rep)
}

/// The PASS/FAIL criteria of one case.
pub fn criteria(plan: &Plan, r: &CaseReport) -> Vec<Criterion> {
    let case = r.case;
    let yes = |b: bool| if b { 1.0 } else { 0.0 };
    let [hf, hr] = r.hold_measured_n;
    vec![
        Criterion::new(
            "armed",
            case,
            yes(r.armed),
            1.0,
            1.0,
            "",
            format!(
                "after the re-arm sequence the rig held {hf:.1} / {hr:.1} N of {:.0} N commanded, enabled; RigStatus Running {}",
                plan.hold_n,
                if r.running_seen { "seen" } else { "never seen" }
            ),
        ),
        Criterion::new(
            "safe_state_time",
            case,
            r.safe_state_ms.unwrap_or(f64::INFINITY),
            0.0,
            plan.limit_ms as f64,
            "ms",
            match r.safe_state_ms {
                Some(_) => format!(
                    "last valid command → RigStatus SafeState; rig watchdog {} ms, status period {} ms",
                    plan.rig.watchdog_ms, plan.rig.status_period_ms
                ),
                None => format!(
                    "no RigStatus SafeState within {:.0} ms of the last valid command",
                    plan.give_up_ns() as f64 * 1e-6
                ),
            },
        ),
        Criterion::new(
            "zero_force_time",
            case,
            r.zero_force_ms.unwrap_or(f64::INFINITY),
            0.0,
            plan.limit_ms as f64 + plan.ramp_ms,
            "ms",
            format!(
                "last valid command → both axles at |F| ≤ {:.1} N, not enabled, with Force {:.0} N commanded; \
                 limit + {:.1} ms for the ramp; first answers after the fault: {}",
                plan.zero_tol_n,
                plan.hold_n,
                plan.ramp_ms,
                r.first_force_n
                    .map_or("none".to_string(), |f| format!("|F| ≤ {f:.1} N")),
            ),
        ),
        Criterion::new(
            "latched",
            case,
            r.latch_violations as f64,
            0.0,
            0.0,
            "answers",
            format!(
                "Force commands followed after the fault, and of {LATCH_FRAMES} more per axle once at zero \
                 (an axle with no answer counts {LATCH_FRAMES}); {} answers to invalid commands",
                r.unexpected_answers
            ),
        ),
    ]
}

pub(crate) fn run(
    args: &WatchdogVerifyArgs,
) -> Result<(Vec<Criterion>, Vec<CaseReport>, String, String), CmdError> {
    let refused = CmdError::refused;
    let fault = CmdError::fault;
    let cfg = args.target.resolve()?;
    args.report.check_outputs(&cfg)?;
    if !(args.hold_fraction > 0.0 && args.hold_fraction <= 0.5) {
        return Err(refused(format!(
            "--hold-fraction {}: expected 0 < f ≤ 0.5",
            args.hold_fraction
        )));
    }
    if !(args.zero_tol_n.is_finite() && args.zero_tol_n > 0.0) {
        return Err(refused(format!(
            "--zero-tol-n {}: expected a finite value > 0",
            args.zero_tol_n
        )));
    }
    let iface = cfg.can.rig_iface().to_string();
    let a = &cfg.actuator;
    let hold_n = args.hold_fraction * a.max_force_n;
    args.target.check_rig(
        "watchdog-verify",
        &cfg,
        &format!(
            "watchdog-verify holds {hold_n:.0} N on both actuators, then stops commanding them (and sends \
             corrupted frames) and relies on the rig's watchdog alone"
        ),
    )?;
    let cases = if args.cases.is_empty() {
        vec![Case::Silent, Case::BadCrc]
    } else {
        args.cases.clone()
    };
    let rig = args.target.spawn_rig(&cfg)?;
    let mut timing = RigTiming {
        watchdog_ms: args.rig_watchdog_ms,
        status_period_ms: args.rig_status_period_ms,
        rearm_frames: args.rearm_frames,
    };
    if let Some(r) = &rig {
        timing = timing.with_ready_line(&r.ready_line);
    }
    if timing.watchdog_ms == 0 || timing.status_period_ms == 0 {
        return Err(refused(format!(
            "the rig runs without a watchdog or a heartbeat (watchdog {} ms, status period {} ms): nothing to verify",
            timing.watchdog_ms, timing.status_period_ms
        )));
    }
    let plan = Plan {
        period_ns: cfg.run.period_us * 1000,
        max_force_n: a.max_force_n,
        max_slew_n_per_s: a.max_slew_n_per_s,
        hold_n,
        hold_ns: args.hold_ms * 1_000_000,
        rig: timing,
        limit_ms: args
            .limit_ms
            .unwrap_or_else(|| timing.default_limit_ms(args.margin_ms)),
        zero_tol_n: args.zero_tol_n,
        // At the slew limit, then five lag time constants, then one period.
        ramp_ms: 1e3 * hold_n / a.max_slew_n_per_s
            + 5e3 / (2.0 * std::f64::consts::PI * a.bandwidth_hz)
            + cfg.run.period_us as f64 * 1e-3,
    };
    let ids = crate::transport::can::id_map(&cfg).map_err(|e| refused(e.to_string()))?;
    let sock = RawCanSocket::open(
        &iface,
        ids.rx_ids_from(Node::Runner, Node::Rig).as_slice(),
        ALL_ERRORS_MASK,
    )
    .map_err(|e| fault(e.to_string()))?;
    // An answer wait as long as the rig's watchdog would itself starve the watchdog; a
    // quarter of it leaves room for a lost answer or two.
    let timeout_ms = args.target.timeout_ms.min(timing.watchdog_ms / 4).max(1);
    let mut driver = RigDriver::new(sock, ids, timeout_ms * 1_000_000);
    let t0 = std::time::Instant::now();
    let mut reports = Vec::new();
    let mut all = Vec::new();
    for case in cases {
        if process::stop_requested() {
            return Err(CmdError {
                exit: Exit::Interrupted,
                msg: "stopped by a signal".into(),
            });
        }
        let r = run_case(&mut driver, &plan, case).map_err(|e| fault(e.to_string()))?;
        all.extend(criteria(&plan, &r));
        reports.push(r);
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let mut text = String::new();
    let _ = writeln!(
        text,
        "watchdog-verify on {iface}: rig watchdog {} ms, status period {} ms, re-arm {} frames; limit {} ms; hold {:.0} N",
        plan.rig.watchdog_ms, plan.rig.status_period_ms, plan.rig.rearm_frames, plan.limit_ms, plan.hold_n
    );
    verdict::write_table(&mut text, &all);
    let junit = verdict::junit_xml(
        "rt-runner watchdog-verify",
        &format!("watchdog-verify.{iface}"),
        &all,
        elapsed,
        &text,
    );
    Ok((all, reports, text, junit))
}

/// `rt-runner watchdog-verify`: exit 0 PASS, 1 FAIL, 2 refused.
pub fn main(args: &WatchdogVerifyArgs) -> CmdResult {
    let (criteria, reports, text, junit) = run(args)?;
    args.report.finish(
        &criteria,
        &text,
        &junit,
        |pass| json!({ "pass": pass, "cases": reports, "criteria": criteria }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::can::loopback::LoopbackRig;
    use crate::transport::can::rig_core::{RigBehaviour, RigCore, WatchdogConfig};
    use controller::ActuatorLimits;

    #[test]
    fn ready_line_sets_the_rig_timing_and_the_default_limit() {
        let t = RigTiming {
            watchdog_ms: 100,
            status_period_ms: 100,
            rearm_frames: 10,
        };
        assert_eq!(t.default_limit_ms(50), 250);
        let t = t.with_ready_line(
            "rig-sim: ready iface=vcan0 base_id=0x100 mode=rig dt_s=0.001 watchdog_ms=40 status_period_ms=20 rearm_frames=3",
        );
        assert_eq!(
            (t.watchdog_ms, t.status_period_ms, t.rearm_frames),
            (40, 20, 3)
        );
        assert_eq!(t.default_limit_ms(50), 110);
    }

    fn plan() -> Plan {
        Plan {
            period_ns: 1_000_000,
            max_force_n: 5000.0,
            max_slew_n_per_s: 200_000.0,
            hold_n: 500.0,
            hold_ns: 0,
            rig: RigTiming {
                watchdog_ms: 100,
                status_period_ms: 100,
                rearm_frames: 10,
            },
            limit_ms: 250,
            zero_tol_n: 5.0,
            ramp_ms: 20.0,
        }
    }

    #[test]
    fn driver_gets_answers_to_valid_commands_only() {
        let ids = CanIdMap::DEFAULT;
        let rig = LoopbackRig::new(
            RigCore::new(ids, ActuatorLimits::PAPER, 1e-3, RigBehaviour::default()),
            false,
        );
        let h = rig.handle();
        let mut d = RigDriver::new(rig, ids, 0);
        for _ in 0..10 {
            let fb = d.exchange(ActuatorMode::Force, [100.0, -100.0]).unwrap();
            assert!(fb.iter().all(|m| m.is_some_and(|m| m.flags.enabled)));
        }
        d.send_bad_crc([100.0; 2]).unwrap();
        assert!(h.queue_rig_status());
        let s = d
            .wait_status(0, |s| s.state == NodeState::Running)
            .unwrap()
            .expect("status");
        assert_eq!(s.0.node, Node::Rig);
        assert_eq!(d.unexpected_answers, 0);
        assert_eq!(h.rig_stats().commands_invalid, 2);
    }

    #[test]
    fn criteria_pass_a_latched_rig_and_fail_what_is_not() {
        let good = CaseReport {
            case: "silent",
            armed: true,
            hold_measured_n: [500.0; 2],
            running_seen: true,
            safe_state_ms: Some(180.0),
            zero_force_ms: Some(190.0),
            first_force_n: Some(70.0),
            latch_violations: 0,
            unexpected_answers: 0,
        };
        assert!(criteria(&plan(), &good).iter().all(|c| c.pass));
        let verdict_of =
            |r: &CaseReport| -> Vec<bool> { criteria(&plan(), r).iter().map(|c| c.pass).collect() };
        let slow = CaseReport {
            safe_state_ms: Some(251.0),
            ..good.clone()
        };
        assert_eq!(verdict_of(&slow), [true, false, true, true]);
        let never = CaseReport {
            safe_state_ms: None,
            zero_force_ms: None,
            ..good.clone()
        };
        assert_eq!(verdict_of(&never), [true, false, false, true]);
        let slow_ramp = CaseReport {
            zero_force_ms: Some(271.0),
            ..good.clone()
        };
        assert_eq!(verdict_of(&slow_ramp), [true, true, false, true]);
        let unlatched = CaseReport {
            latch_violations: 10,
            ..good.clone()
        };
        assert_eq!(verdict_of(&unlatched), [true, true, true, false]);
        let unarmed = CaseReport {
            armed: false,
            ..good
        };
        assert_eq!(verdict_of(&unarmed), [false, true, true, true]);
    }

    /// The latch check's rule against the loopback rig on a synthetic clock: a latched
    /// rig refuses every `Force` command after its watchdog tripped; the deliberately
    /// broken one follows them all.
    #[test]
    fn latch_check_sees_a_latched_and_an_unlatched_rig() {
        for broken in [false, true] {
            let ids = CanIdMap::DEFAULT;
            let behaviour = RigBehaviour {
                watchdog: WatchdogConfig {
                    timeout_ns: 100_000_000,
                    feeds_on_any_frame: broken,
                    ..Default::default()
                },
                ..Default::default()
            };
            let rig = LoopbackRig::new(
                RigCore::new(ids, ActuatorLimits::PAPER, 1e-3, behaviour),
                false,
            );
            let h = rig.handle();
            let mut d = RigDriver::new(rig, ids, 0);
            for _ in 0..20 {
                d.exchange(ActuatorMode::Force, [100.0; 2]).unwrap();
                h.advance_ns(1_000_000);
            }
            h.advance_ns(150_000_000);
            assert!(h.rig_safe_state().is_some());
            let mut violations = 0;
            for _ in 0..LATCH_FRAMES {
                let fb = d.exchange(ActuatorMode::Force, [100.0; 2]).unwrap();
                h.advance_ns(1_000_000);
                violations += fb
                    .iter()
                    .filter(|m| m.is_none_or(|m| m.flags.enabled))
                    .count();
            }
            assert_eq!(
                violations,
                if broken { 2 * LATCH_FRAMES as usize } else { 0 }
            );
        }
    }
}
