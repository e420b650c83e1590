//! [`RigCore`]: the emulated hydraulic rig behind CAN frames: two actuators, the
//! specimen they push against, the rig's own watchdog and safe-state latch, and fault
//! injection. One command frame in, one feedback frame out. The caller passes the time,
//! so host tests drive the watchdog on a synthetic clock. `rt-runner rig-sim` puts it on
//! a socket; `loopback::LoopbackRig` puts it behind the link in host tests.
//!
//! # Watchdog and latch
//!
//! Only a *valid* command feeds the watchdog: one of our two command IDs, good CRC, and
//! an alive counter that advances (E2E `Initial`, `Ok` or `OkSomeLost`). A corrupted or
//! replayed frame proves nothing about the runner being alive. When no valid command
//! arrives for [`WatchdogConfig::timeout_ns`] (armed by the first valid command), when a
//! valid RunnerStatus reports `Fault`, or when the e-stop chain opens, the rig *latches*
//! its safe state: the force ramps to rest on the rig's own clock, feedback says
//! `enabled = false` (mode `SafeRamp` while ramping, `Disabled` at rest), RigStatus says
//! `SafeState`, and `Force` commands are refused (answered as `Disabled`). Only the
//! re-arm sequence clears the latch: [`WatchdogConfig::rearm_frames`] consecutive valid
//! `Disabled` commands on *each* axle, with both actuators at rest and the e-stop closed.

use can_protocol::{
    ActuatorCommand as CommandMsg, ActuatorFeedback as FeedbackMsg, ActuatorFlags, ActuatorMode,
    AliveCounter, Axle, CanFrame, CanIdMap, E2eChecker, FrameKind, HydraulicPressure, Node,
    NodeState, NodeStatus,
};
use controller::{ActuatorLimits, RigDynamics};

use super::rig_valve::RigValve;
use super::FlagError;

/// Consecutive valid `Disabled` commands per axle that re-arm a latched rig (default of
/// `--rearm-frames`).
pub const DEFAULT_REARM_FRAMES: u64 = 10;

/// Distance from the rest force below which a disabled actuator counts as at rest, N.
/// The lag approaches rest only asymptotically; below this the model is put exactly at
/// rest, so a disabled rig reads its rest force (0, or the preload) to the last digit.
const REST_SNAP_N: f64 = 0.5;

/// Most idle steps one [`RigCore::tick`] catches up; the ramp to rest needs far fewer
/// (5 kN at 200 N per step is 25), so a long stall is not replayed step by step.
const MAX_IDLE_STEPS: u64 = 10_000;

/// The largest CAN alive-counter jump a valid command may make: up to two command frames
/// lost on the bus (`OkSomeLost`) still feed the watchdog. Larger jumps resynchronise.
const MAX_COMMAND_COUNTER_JUMP: u8 = 3;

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

/// The injected faults. Answers are counted per axle from 1: answer n replies to the
/// n-th valid command of that axle.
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
    /// `--stop-after-force N`: silent for good once the axle has followed N `Force`
    /// commands (counted from the first one, so however long the runner took to connect
    /// and arm, the silence starts N cycles into force control).
    pub stop_after_force: Option<u64>,
    /// `--fault-after`.
    pub fault_after: Option<u64>,
    /// `--inject-from` (0 and 1 both mean from the first answer).
    pub inject_from: u64,
    /// `--specimen-break-after N`: from answer N+1 the specimen is broken (no stiffness,
    /// the load cell reads ~0, the piston runs to its stop).
    pub specimen_break_after: Option<u64>,
    /// `--stuck-after N`: from answer N+1 the measured force repeats answer N's value.
    pub stuck_after: Option<u64>,
    /// `--pressure-low-after N`: from answer N+1 the pressure reads `Low`.
    pub pressure_low_after: Option<u64>,
    /// `--estop-after N`: the e-stop chain opens at answer N (of either axle).
    pub estop_after: Option<u64>,
    /// `--estop-clear-after M`: the e-stop chain closes again at answer M (> N); the rig
    /// stays latched until it is re-armed.
    pub estop_clear_after: Option<u64>,
    /// `--never-ready`: RigStatus `Init` forever, `Force` refused.
    pub never_ready: bool,
    /// `--no-heartbeat`: no RigStatus frames.
    pub no_heartbeat: bool,
    /// `--mode-lie`: feedback claims `Disabled` while the rig follows `Force` commands.
    pub mode_lie: bool,
}

impl FaultPlan {
    /// Rejects `every` values of 0 and an e-stop clear that does not follow its opening.
    pub fn validate(&self) -> Result<(), FlagError> {
        for (flag, v) in [
            ("--drop-every", self.drop_every),
            ("--corrupt-crc-every", self.corrupt_crc_every),
            ("--repeat-counter-every", self.repeat_counter_every),
        ] {
            if v == Some(0) {
                return Err(FlagError::new(flag, format!("{flag} 0: expected N ≥ 1")));
            }
        }
        if self.estop_after == Some(0) {
            return Err(FlagError::new(
                "--estop-after",
                "--estop-after 0: expected N ≥ 1 (answers count from 1)",
            ));
        }
        match (self.estop_after, self.estop_clear_after) {
            (None, Some(_)) => {
                return Err(FlagError::new(
                    "--estop-clear-after",
                    "--estop-clear-after needs --estop-after",
                ))
            }
            (Some(n), Some(m)) if m <= n => {
                return Err(FlagError::new(
                    "--estop-clear-after",
                    format!("--estop-clear-after {m}: expected an answer after --estop-after {n}"),
                ))
            }
            _ => {}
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

    /// True if the e-stop chain is open at answer `n`.
    pub fn estop_open(&self, n: u64) -> bool {
        self.estop_after.is_some_and(|s| n >= s) && self.estop_clear_after.is_none_or(|m| n < m)
    }
}

/// The rig's watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogConfig {
    /// Longest time without a valid command before the rig latches its safe state, ns
    /// (0: no watchdog, e.g. the untimed loopback). Armed by the first valid command.
    pub timeout_ns: u64,
    /// Consecutive valid `Disabled` commands per axle that clear the latch.
    pub rearm_frames: u64,
    /// Deliberately broken (`--watchdog-feeds-on-any-frame`): any frame on a command ID
    /// feeds the watchdog, and its safe state ends on the next such frame. It exists only
    /// to show that `rt-runner watchdog-verify` fails against a rig built that way.
    pub feeds_on_any_frame: bool,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            timeout_ns: 0,
            rearm_frames: DEFAULT_REARM_FRAMES,
            feeds_on_any_frame: false,
        }
    }
}

/// The specimen under each actuator and the piston's travel:
/// m·x'' + c·x' + k·x = F, with c = 2ζ√(k·m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpecimenParams {
    /// Stiffness k, N/m.
    pub stiffness_n_per_m: f64,
    /// Moving mass m, kg.
    pub mass_kg: f64,
    /// Damping ratio ζ (a little, so a force step does not ring for long).
    pub damping_ratio: f64,
    /// End stops at ±stroke, m.
    pub stroke_m: f64,
    /// Piston speed once the specimen is broken (the servo valve's flow limit), m/s.
    pub free_speed_m_per_s: f64,
}

impl Default for SpecimenParams {
    fn default() -> Self {
        Self {
            stiffness_n_per_m: 1e6,
            mass_kg: 20.0,
            damping_ratio: 0.1,
            stroke_m: 0.1,
            free_speed_m_per_s: 0.5,
        }
    }
}

impl SpecimenParams {
    /// Largest stroke the feedback's `displacement_m` signal can carry, m.
    pub const MAX_STROKE_M: f64 = 0.32;

    /// Stiffness and mass finite and > 0, damping ≥ 0, stroke in (0, 0.32] m.
    pub fn validate(&self) -> Result<(), FlagError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.stiffness_n_per_m) {
            return Err(FlagError::new(
                "--specimen-stiffness-n-per-m",
                format!(
                    "--specimen-stiffness-n-per-m {}: expected a finite value > 0",
                    self.stiffness_n_per_m
                ),
            ));
        }
        if !positive(self.mass_kg) {
            return Err(FlagError::new(
                "--specimen-mass-kg",
                format!(
                    "--specimen-mass-kg {}: expected a finite value > 0",
                    self.mass_kg
                ),
            ));
        }
        if !(positive(self.stroke_m) && self.stroke_m <= Self::MAX_STROKE_M) {
            return Err(FlagError::new(
                "--stroke-m",
                format!(
                    "--stroke-m {}: expected 0 < stroke ≤ {} m (the range of displacement_m)",
                    self.stroke_m,
                    Self::MAX_STROKE_M
                ),
            ));
        }
        let damping_ok = self.damping_ratio.is_finite() && self.damping_ratio >= 0.0;
        if !(damping_ok && positive(self.free_speed_m_per_s)) {
            return Err(FlagError::new(
                "damping_ratio",
                "specimen damping ≥ 0 and free speed > 0 expected",
            ));
        }
        Ok(())
    }
}

/// One piston and its specimen, stepped once per command period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Specimen {
    p: SpecimenParams,
    damping_n_s_per_m: f64,
    dt_s: f64,
    substeps: u32,
    x_m: f64,
    v_m_per_s: f64,
    broken: bool,
}

impl Specimen {
    /// A specimen at static equilibrium under `force_n`, stepped every `dt_s`.
    pub fn new(p: SpecimenParams, dt_s: f64, force_n: f64) -> Self {
        let omega = (p.stiffness_n_per_m / p.mass_kg).sqrt();
        // Semi-implicit Euler is stable for ω·h < 2; ω·h ≤ 0.05 also keeps it accurate
        // (35.6 Hz at the defaults: 5 sub-steps per 1 ms command).
        let substeps = ((dt_s * omega / 0.05).ceil() as u32).clamp(1, 1000);
        let mut s = Self {
            p,
            damping_n_s_per_m: 2.0 * p.damping_ratio * (p.stiffness_n_per_m * p.mass_kg).sqrt(),
            dt_s,
            substeps,
            x_m: 0.0,
            v_m_per_s: 0.0,
            broken: false,
        };
        s.x_m = s.clamp_to_stroke(force_n / p.stiffness_n_per_m);
        s
    }

    fn clamp_to_stroke(&mut self, x: f64) -> f64 {
        let s = self.p.stroke_m;
        if x.abs() >= s {
            // At the end stop: the piston cannot move further out.
            if self.v_m_per_s * x > 0.0 {
                self.v_m_per_s = 0.0;
            }
            s * x.signum()
        } else {
            x
        }
    }

    /// Advances one command period with the actuator force `force_n` held.
    pub fn step(&mut self, force_n: f64) {
        if self.broken {
            // Nothing resists: the piston runs at the valve's flow limit in the
            // direction of the force until the end stop.
            self.v_m_per_s = if force_n.abs() > 1.0 {
                self.p.free_speed_m_per_s * force_n.signum()
            } else {
                0.0
            };
            self.x_m = self.clamp_to_stroke(self.x_m + self.v_m_per_s * self.dt_s);
            return;
        }
        let h = self.dt_s / f64::from(self.substeps);
        let (k, m, c) = (
            self.p.stiffness_n_per_m,
            self.p.mass_kg,
            self.damping_n_s_per_m,
        );
        for _ in 0..self.substeps {
            self.v_m_per_s += h * (force_n - c * self.v_m_per_s - k * self.x_m) / m;
            self.x_m = self.clamp_to_stroke(self.x_m + h * self.v_m_per_s);
        }
    }

    /// The specimen breaks: from now on it has no stiffness.
    pub fn break_free(&mut self) {
        self.broken = true;
    }

    /// True once the specimen has broken.
    pub fn is_broken(&self) -> bool {
        self.broken
    }

    /// Piston displacement from centre, m.
    pub fn displacement_m(&self) -> f64 {
        self.x_m
    }

    /// The piston is at or near an end stop (≥ 95% of the stroke).
    pub fn overtravel(&self) -> bool {
        self.x_m.abs() >= 0.95 * self.p.stroke_m
    }
}

/// Rig behaviour besides the actuator limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigBehaviour {
    /// Measured-force noise, N (standard deviation).
    pub noise_n: f64,
    /// Noise seed.
    pub noise_seed: u64,
    /// Deadband, N.
    pub deadband_n: f64,
    /// Faults.
    pub faults: FaultPlan,
    /// Load-cell gain error (`--force-scale`): measured = K × actual, from answer
    /// `faults.inject_from` on (1: a correct load cell).
    pub force_scale: f64,
    /// Specimen preload (`--preload-n`), N: the force the load cell reads at rest, and
    /// where a disabled or latched actuator relaxes to.
    pub preload_n: f64,
    /// The specimen and the stroke.
    pub specimen: SpecimenParams,
    /// The watchdog (off by default: the loopback has no clock).
    pub watchdog: WatchdogConfig,
    /// True actuator dynamics that differ from the nominal `[actuator]` model (gain
    /// error, another bandwidth, a second-order valve); `None`: the nominal model, bit
    /// for bit. Its `deadband_n` and `delay_cycles` stay 0: the deadband is
    /// [`Self::deadband_n`] and transport delay is `--delay-us`, on the wire.
    pub true_dynamics: Option<RigDynamics>,
}

impl Default for RigBehaviour {
    fn default() -> Self {
        Self {
            noise_n: 0.0,
            noise_seed: 0,
            deadband_n: 0.0,
            faults: FaultPlan::default(),
            force_scale: 1.0,
            preload_n: 0.0,
            specimen: SpecimenParams::default(),
            watchdog: WatchdogConfig::default(),
            true_dynamics: None,
        }
    }
}

/// Why the rig latched its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SafeCause {
    /// No valid command for the watchdog time.
    Watchdog,
    /// A valid RunnerStatus reported `Fault`.
    RunnerFault,
    /// The e-stop chain opened.
    Estop,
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
    /// Commands not answered (`--stop-after`, `--stop-after-force`).
    pub silent: u64,
    /// Error frames seen.
    pub error_frames: u64,
    /// Transmit failures.
    pub tx_failed: u64,
    /// Times the watchdog latched the safe state.
    pub watchdog_trips: u64,
    /// Valid RunnerStatus frames reporting `Fault`.
    pub runner_fault_reports: u64,
    /// Times the e-stop chain opened.
    pub estops: u64,
    /// Times the safe state was latched, whatever the cause.
    pub latches: u64,
    /// Times the re-arm sequence cleared the latch.
    pub rearms: u64,
    /// `Force` commands refused (answered as disabled: latched, not ready or faulted).
    pub force_refused: u64,
    /// `Force` commands followed, per axle (what `--stop-after-force` counts).
    pub force_followed: [u64; 2],
}

/// The rig's logic, free of I/O: command frame in, feedback frame out.
#[derive(Debug, Clone)]
pub struct RigCore {
    ids: CanIdMap,
    cmd_ids: [u16; 2],
    runner_status_id: u16,
    models: [RigValve; 2],
    specimens: [Specimen; 2],
    max_step_n: f64,
    dt_ns: u64,
    limits: ActuatorLimits,
    cmd_checkers: [E2eChecker; 2],
    runner_status_checker: E2eChecker,
    fb_counter: [AliveCounter; 2],
    last_counter: [AliveCounter; 2],
    status_counter: AliveCounter,
    behaviour: RigBehaviour,
    rng: u64,
    stats: RigStats,
    faulted: bool,
    estop: bool,
    latched: Option<SafeCause>,
    rearm_count: [u64; 2],
    last_feed_ns: Option<u64>,
    last_step_ns: [u64; 2],
    frozen_n: [Option<f64>; 2],
}

impl RigCore {
    /// A rig at rest with `limits`, stepped every `dt_s` (one step per command).
    pub fn new(ids: CanIdMap, limits: ActuatorLimits, dt_s: f64, behaviour: RigBehaviour) -> Self {
        let checker =
            |k| E2eChecker::for_kind(k, MAX_COMMAND_COUNTER_JUMP).expect("3 is a valid max delta");
        let mut model = RigValve::new(limits, behaviour.true_dynamics, dt_s);
        // A preloaded specimen: the actuator starts where the load cell reads.
        model.reset_to(behaviour.preload_n);
        let specimen = Specimen::new(behaviour.specimen, dt_s, model.force_n());
        Self {
            ids,
            cmd_ids: Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a))),
            runner_status_id: ids.id(FrameKind::Status(Node::Runner)),
            models: [model.clone(), model],
            specimens: [specimen; 2],
            max_step_n: limits.max_slew_n_per_s * dt_s,
            dt_ns: ((dt_s * 1e9) as u64).max(1),
            limits,
            cmd_checkers: Axle::ALL.map(|a| checker(FrameKind::ActuatorCommand(a))),
            runner_status_checker: checker(FrameKind::Status(Node::Runner)),
            fb_counter: [AliveCounter::ZERO; 2],
            last_counter: [AliveCounter::ZERO; 2],
            status_counter: AliveCounter::ZERO,
            behaviour,
            rng: behaviour.noise_seed.max(1),
            stats: RigStats::default(),
            faulted: false,
            estop: false,
            latched: None,
            rearm_count: [0; 2],
            last_feed_ns: None,
            last_step_ns: [0; 2],
            frozen_n: [None; 2],
        }
    }

    /// Counters.
    pub fn stats(&self) -> &RigStats {
        &self.stats
    }

    /// Force each actuator produces now, N.
    #[cfg(test)] // what the in-memory loopback's tests read
    pub fn force_n(&self) -> [f64; 2] {
        [self.models[0].force_n(), self.models[1].force_n()]
    }

    /// Piston displacement of each actuator now, m.
    #[cfg(test)] // what the in-memory loopback's tests read
    pub fn displacement_m(&self) -> [f64; 2] {
        self.specimens.map(|s| s.displacement_m())
    }

    /// Why the safe state is latched, if it is.
    #[cfg(test)] // what the in-memory loopback's tests read
    pub fn safe_state(&self) -> Option<SafeCause> {
        self.latched
    }

    /// The force a disabled actuator relaxes to: the preload, N.
    fn rest_n(&self) -> f64 {
        let max = self.limits.max_force_n;
        self.behaviour.preload_n.clamp(-max, max)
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

    /// True if a `Force` command would be followed now.
    fn accepts_force(&self) -> bool {
        !self.faulted && !self.estop && self.latched.is_none() && !self.behaviour.faults.never_ready
    }

    fn latch(&mut self, cause: SafeCause, now_ns: u64) {
        if self.latched.is_none() {
            self.stats.latches += 1;
            // The ramp to rest starts now, on the rig's clock.
            self.last_step_ns = [now_ns; 2];
        }
        self.latched = Some(cause);
        self.rearm_count = [0; 2];
    }

    fn feed(&mut self, now_ns: u64) {
        self.last_feed_ns = Some(now_ns);
        if self.behaviour.watchdog.feeds_on_any_frame && self.latched == Some(SafeCause::Watchdog) {
            // The broken mode's old behaviour: the next frame ends the safe state.
            self.latched = None;
        }
    }

    /// Steps axle `i` toward `target_n`; a disabled actuator that has come within
    /// [`REST_SNAP_N`] of rest is put exactly at rest. Returns the force, N.
    fn step_axle(&mut self, i: usize, target_n: f64, disabled: bool, now_ns: u64) -> f64 {
        let rest = self.rest_n();
        let f = if disabled {
            self.models[i].step_to_rest(target_n)
        } else {
            self.models[i].step_command(target_n)
        };
        if disabled && (f - rest).abs() < REST_SNAP_N {
            self.models[i].reset_to(rest);
        }
        let f = self.models[i].force_n();
        self.specimens[i].step(f);
        self.last_step_ns[i] = now_ns;
        f
    }

    /// The rig's own clock: latches the safe state when the watchdog expires, and keeps a
    /// latched rig ramping toward rest when commands stop coming: one step per command
    /// period. A step is owed only once a whole period has passed without one, so a rig
    /// that still gets a command every period steps once per command, not twice (that
    /// would double its slew in wall time). Call it whenever [`Self::next_tick_ns`] is due
    /// (and freely in between).
    pub fn tick(&mut self, now_ns: u64) {
        let wd = self.behaviour.watchdog;
        if wd.timeout_ns > 0 && self.latched.is_none() {
            if let Some(t) = self.last_feed_ns {
                if now_ns.saturating_sub(t) > wd.timeout_ns {
                    self.stats.watchdog_trips += 1;
                    self.latch(SafeCause::Watchdog, now_ns);
                }
            }
        }
        if self.latched.is_none() {
            return;
        }
        let rest = self.rest_n();
        for i in 0..2 {
            // Periods since the last step, less the one the next command would use.
            let owed = (now_ns.saturating_sub(self.last_step_ns[i]) / self.dt_ns).saturating_sub(1);
            for _ in 0..owed.min(MAX_IDLE_STEPS) {
                let t = self.last_step_ns[i] + self.dt_ns;
                self.step_axle(i, rest, true, t);
            }
            if owed > MAX_IDLE_STEPS {
                self.last_step_ns[i] = now_ns;
            }
        }
    }

    /// When [`Self::tick`] has work next: the next ramp step of a latched rig, or the
    /// watchdog's expiry. `None`: nothing is pending.
    pub fn next_tick_ns(&self) -> Option<u64> {
        if self.latched.is_some() {
            let last = self.last_step_ns[0].min(self.last_step_ns[1]);
            return Some(last + 2 * self.dt_ns);
        }
        let t = self.behaviour.watchdog.timeout_ns;
        if t == 0 {
            return None;
        }
        self.last_feed_ns.map(|f| f + t + 1)
    }

    fn on_runner_status(&mut self, frame: &CanFrame, now_ns: u64) {
        self.stats.other_rx += 1;
        let status = self.runner_status_checker.check(Some(frame));
        if !status.is_new_valid_data() {
            return;
        }
        if let Ok((s, _)) = NodeStatus::decode(&self.ids, frame) {
            if s.state == NodeState::Fault {
                self.stats.runner_fault_reports += 1;
                self.latch(SafeCause::RunnerFault, now_ns);
            }
        }
    }

    /// Applies the faults that start (or end) at answer `n` of axle `i`.
    fn answer_faults(&mut self, i: usize, n: u64, now_ns: u64) {
        let f = self.behaviour.faults;
        if f.faulted(n) {
            self.faulted = true;
        }
        if f.specimen_break_after.is_some_and(|s| n > s) {
            self.specimens[i].break_free();
        }
        // The e-stop is one chain for the whole rig: count the answers of either axle.
        let rig_n = self.stats.commands_rx[0].max(self.stats.commands_rx[1]);
        let open = f.estop_open(rig_n);
        if open && !self.estop {
            // The e-stop chain dumps the pressure: no ramp, the force is gone at once.
            self.estop = true;
            self.stats.estops += 1;
            let rest = self.rest_n();
            for m in &mut self.models {
                m.reset_to(rest);
            }
            self.latch(SafeCause::Estop, now_ns);
        } else if !open && self.estop && f.estop_clear_after.is_some_and(|m| rig_n >= m) {
            // Closed again, but the latch holds until the re-arm sequence.
            self.estop = false;
        }
    }

    /// Counts a valid command of axle `i` toward the re-arm sequence and clears the
    /// latch once both axles have sent enough `Disabled` commands and are at rest.
    fn rearm(&mut self, i: usize, mode: ActuatorMode) {
        if self.latched.is_none() {
            return;
        }
        self.rearm_count[i] = if mode == ActuatorMode::Disabled {
            self.rearm_count[i] + 1
        } else {
            0
        };
        let rest = self.rest_n();
        let n = self.behaviour.watchdog.rearm_frames.max(1);
        let at_rest = self.models.iter().all(|m| m.force_n() == rest);
        if !self.estop && at_rest && self.rearm_count.iter().all(|&c| c >= n) {
            self.latched = None;
            self.rearm_count = [0; 2];
            self.stats.rearms += 1;
        }
    }

    /// The load-cell reading of axle `i` for answer `n` with the actuator at `force_n`.
    fn measured_n(&mut self, i: usize, n: u64, force_n: f64) -> f64 {
        if let Some(v) = self.frozen_n[i] {
            return v;
        }
        let b = self.behaviour;
        let scale = if n >= b.faults.inject_from {
            b.force_scale
        } else {
            1.0
        };
        // A broken specimen carries no load: the load cell reads (about) nothing.
        let load = if self.specimens[i].is_broken() {
            0.0
        } else {
            force_n
        };
        let noise = if b.noise_n > 0.0 {
            b.noise_n * self.gaussian()
        } else {
            0.0
        };
        let m = (scale * load + noise).clamp(-19_999.0, 19_999.0);
        if b.faults.stuck_after.is_some_and(|s| n >= s.max(1)) {
            self.frozen_n[i] = Some(m);
        }
        m
    }

    /// Handles one received frame at `now_ns` (CLOCK_MONOTONIC, or any clock the caller
    /// keeps consistent with [`Self::tick`]); returns the answer to send (axle index,
    /// frame), if any.
    pub fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) -> Option<(usize, CanFrame)> {
        if frame.id == self.runner_status_id {
            self.on_runner_status(frame, now_ns);
            return None;
        }
        let Some(i) = self.cmd_ids.iter().position(|&id| id == frame.id) else {
            self.stats.other_rx += 1;
            return None;
        };
        let any_frame_feeds = self.behaviour.watchdog.feeds_on_any_frame;
        if any_frame_feeds {
            self.feed(now_ns);
        }
        let status = self.cmd_checkers[i].check(Some(frame));
        let cmd = match CommandMsg::decode(&self.ids, frame) {
            Ok((c, _)) if status.is_new_valid_data() => c,
            _ => {
                // A rig never acts on a corrupted or stale command, and such a frame
                // proves nothing about the runner being alive: no watchdog feed.
                self.stats.commands_invalid += 1;
                return None;
            }
        };
        if !any_frame_feeds {
            self.feed(now_ns);
        }
        self.stats.commands_rx[i] += 1;
        let n = self.stats.commands_rx[i];
        self.answer_faults(i, n, now_ns);
        let prev = self.models[i].force_n();
        let follow = cmd.mode == ActuatorMode::Force && self.accepts_force();
        if cmd.mode == ActuatorMode::Force && !follow {
            self.stats.force_refused += 1;
        }
        let target = if follow {
            self.deadband(cmd.force_setpoint_n)
        } else {
            self.rest_n()
        };
        let force = self.step_axle(i, target, !follow, now_ns);
        self.rearm(i, cmd.mode);
        if follow {
            self.stats.force_followed[i] += 1;
        }
        let faults = &self.behaviour.faults;
        let action = if faults
            .stop_after_force
            .is_some_and(|s| self.stats.force_followed[i] > s)
        {
            FaultAction::Silent
        } else {
            faults.action(n)
        };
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
        let actual = if follow {
            ActuatorMode::Force
        } else if (force - self.rest_n()).abs() > REST_SNAP_N {
            ActuatorMode::SafeRamp
        } else {
            ActuatorMode::Disabled
        };
        let mode = if self.behaviour.faults.mode_lie {
            ActuatorMode::Disabled
        } else {
            actual
        };
        let pressure = if self
            .behaviour
            .faults
            .pressure_low_after
            .is_some_and(|s| n > s)
        {
            HydraulicPressure::Low
        } else {
            HydraulicPressure::High
        };
        let fb = FeedbackMsg {
            axle: Axle::ALL[i],
            mode,
            measured_force_n: self.measured_n(i, n, force),
            displacement_m: self.specimens[i].displacement_m(),
            flags: ActuatorFlags {
                enabled: mode == ActuatorMode::Force,
                saturated: force.abs() >= self.limits.max_force_n - 1e-6,
                slew_limited: (force - prev).abs() >= self.max_step_n - 1e-6,
                fault: self.faulted,
                overtravel: self.specimens[i].overtravel(),
                pressure,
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

    /// The state RigStatus reports now.
    pub fn node_state(&self) -> NodeState {
        if self.faulted {
            NodeState::Fault
        } else if self.behaviour.faults.never_ready {
            NodeState::Init
        } else if self.latched.is_some() {
            NodeState::SafeState
        } else {
            NodeState::Running
        }
    }

    /// The next RigStatus frame (`None` with `--no-heartbeat`).
    pub fn status_frame(&mut self, uptime_ms: u32) -> Option<CanFrame> {
        if self.behaviour.faults.no_heartbeat {
            return None;
        }
        let frame = NodeStatus {
            node: Node::Rig,
            state: self.node_state(),
            fault_code: u16::from(self.faulted),
            uptime_ms,
            estop: self.estop,
        }
        .encode(&self.ids, self.status_counter.post_inc())
        .expect("status fields are always encodable");
        Some(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use can_protocol::E2eStatus;

    const MS: u64 = 1_000_000;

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

    /// A rig and the runner's two command counters, driven on a synthetic 1 ms clock.
    struct Drive {
        ids: CanIdMap,
        rig: RigCore,
        c: [AliveCounter; 2],
        status_c: AliveCounter,
        now_ns: u64,
    }

    impl Drive {
        fn new(behaviour: RigBehaviour) -> Self {
            let ids = CanIdMap::DEFAULT;
            Self {
                ids,
                rig: RigCore::new(ids, ActuatorLimits::PAPER, 1e-3, behaviour),
                c: [AliveCounter::ZERO; 2],
                status_c: AliveCounter::ZERO,
                now_ns: 1_000 * MS,
            }
        }

        fn watchdog_ms(ms: u64) -> Self {
            Self::with_watchdog(ms, false)
        }

        /// A rig with a `ms` watchdog, deliberately fed by any frame if `broken`.
        fn with_watchdog(ms: u64, broken: bool) -> Self {
            Self::new(RigBehaviour {
                watchdog: WatchdogConfig {
                    timeout_ns: ms * MS,
                    feeds_on_any_frame: broken,
                    ..Default::default()
                },
                ..Default::default()
            })
        }

        /// 1 ms passes on the rig's clock.
        fn advance(&mut self, ms: u64) {
            for _ in 0..ms {
                self.now_ns += MS;
                self.rig.tick(self.now_ns);
            }
        }

        /// One valid command on axle `i`, and its decoded answer.
        fn send(&mut self, i: usize, mode: ActuatorMode, f: f64) -> Option<FeedbackMsg> {
            let frame = cmd(&self.ids, Axle::ALL[i], mode, f, &mut self.c[i]);
            let (_, fb) = self.rig.on_frame(&frame, self.now_ns)?;
            Some(FeedbackMsg::decode(&self.ids, &fb).unwrap().0)
        }

        /// One command per axle, 1 ms later; both answers.
        fn cycle(&mut self, mode: ActuatorMode, f: f64) -> [FeedbackMsg; 2] {
            self.advance(1);
            [0, 1].map(|i| self.send(i, mode, f).expect("answered"))
        }

        /// A command frame with a bad CRC on axle `i` (the counter still advances).
        fn send_bad_crc(&mut self, i: usize, f: f64) -> bool {
            let mut frame = cmd(
                &self.ids,
                Axle::ALL[i],
                ActuatorMode::Force,
                f,
                &mut self.c[i],
            );
            frame.data[0] ^= 0x5A;
            self.rig.on_frame(&frame, self.now_ns).is_some()
        }

        fn runner_status(&mut self, state: NodeState) {
            let frame = NodeStatus {
                node: Node::Runner,
                state,
                ..Default::default()
            }
            .encode(&self.ids, self.status_c.post_inc())
            .unwrap();
            assert!(self.rig.on_frame(&frame, self.now_ns).is_none());
        }

        fn status(&mut self) -> NodeStatus {
            let f = self.rig.status_frame(0).expect("heartbeat");
            NodeStatus::decode(&self.ids, &f).unwrap().0
        }

        /// Force commands until the rig holds `f` on both axles.
        fn hold(&mut self, f: f64) {
            for _ in 0..100 {
                self.cycle(ActuatorMode::Force, f);
            }
            assert!(self.rig.force_n().iter().all(|x| (x - f).abs() < 1.0));
        }
    }

    fn assert_refused(fb: &[FeedbackMsg; 2]) {
        for m in fb {
            assert_eq!(m.mode, ActuatorMode::Disabled, "{m:?}");
            assert!(!m.flags.enabled, "{m:?}");
            assert_eq!(m.measured_force_n, 0.0, "{m:?}");
        }
    }

    fn assert_following(fb: &[FeedbackMsg; 2]) {
        for m in fb {
            assert_eq!(m.mode, ActuatorMode::Force, "{m:?}");
            assert!(m.flags.enabled, "{m:?}");
        }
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
        assert!(FaultPlan {
            drop_every: Some(0),
            ..Default::default()
        }
        .validate()
        .is_err());
        let estop = |n, m| FaultPlan {
            estop_after: n,
            estop_clear_after: m,
            ..Default::default()
        };
        assert!(estop(Some(5), Some(5)).validate().is_err());
        assert!(estop(None, Some(5)).validate().is_err());
        let p = estop(Some(5), Some(8));
        assert!(p.validate().is_ok());
        assert_eq!(
            (1..=9).map(|n| p.estop_open(n)).collect::<Vec<_>>(),
            [false, false, false, false, true, true, true, false, false]
        );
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
                .on_frame(
                    &cmd(&ids, Axle::Front, ActuatorMode::Force, 5000.0, &mut c),
                    0,
                )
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
                .on_frame(
                    &cmd(&ids, Axle::Front, ActuatorMode::Disabled, 0.0, &mut c),
                    0,
                )
                .unwrap();
            let (m, _) = FeedbackMsg::decode(&ids, &fb).unwrap();
            assert!((m.measured_force_n - last).abs() <= 200.0 + 0.02);
            last = m.measured_force_n;
        }
        assert!(last.abs() < 0.5, "{last}");
        // A corrupted command is ignored, not acted on.
        let mut bad = cmd(&ids, Axle::Front, ActuatorMode::Force, 100.0, &mut c);
        bad.data[0] ^= 1;
        assert!(rig.on_frame(&bad, 0).is_none());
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
            let out = rig.on_frame(&cmd(&ids, Axle::Rear, ActuatorMode::Force, 10.0, &mut c), 0);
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

    #[test]
    fn normal_operation_reports_high_pressure_no_estop_and_running() {
        let mut d = Drive::watchdog_ms(100);
        assert_eq!(d.status().state, NodeState::Running);
        let fb = d.cycle(ActuatorMode::Force, 100.0);
        for m in &fb {
            assert_eq!(m.flags.pressure, HydraulicPressure::High);
            assert!(!m.flags.fault && !m.flags.overtravel);
        }
        assert_following(&fb);
        let s = d.status();
        assert_eq!((s.state, s.estop), (NodeState::Running, false));
    }

    #[test]
    fn bad_crc_frames_do_not_feed_the_watchdog() {
        for broken in [false, true] {
            let mut d = Drive::with_watchdog(100, broken);
            d.hold(1000.0);
            // From here on, only corrupted commands arrive, one per axle and ms.
            let mut tripped_after_ms = None;
            for ms in 1..=200 {
                d.advance(1);
                for i in 0..2 {
                    assert!(!d.send_bad_crc(i, 1000.0), "a bad frame was answered");
                }
                if tripped_after_ms.is_none() && d.rig.safe_state().is_some() {
                    tripped_after_ms = Some(ms);
                }
            }
            if broken {
                // The deliberately broken rig keeps being fed: no trip.
                assert_eq!(tripped_after_ms, None);
                assert_eq!(d.status().state, NodeState::Running);
                continue;
            }
            assert_eq!(tripped_after_ms, Some(101), "watchdog 100 ms");
            assert_eq!(d.rig.safe_state(), Some(SafeCause::Watchdog));
            assert_eq!(d.status().state, NodeState::SafeState);
            assert_eq!(d.rig.force_n(), [0.0; 2], "ramped to zero on its own");
            assert_eq!(d.rig.stats().commands_invalid, 400);
            assert_eq!(d.rig.stats().watchdog_trips, 1);
        }
    }

    #[test]
    fn watchdog_latches_until_the_rearm_sequence() {
        let mut d = Drive::watchdog_ms(100);
        d.hold(2000.0);
        // The runner goes silent. Before the timeout nothing changes.
        d.advance(100);
        assert_eq!(d.rig.safe_state(), None);
        assert!(d.rig.force_n().iter().all(|f| (f - 2000.0).abs() < 1e-6));
        d.advance(1);
        assert_eq!(d.rig.safe_state(), Some(SafeCause::Watchdog));
        // The ramp runs on the rig's clock at the slew limit: 2 kN at 200 N/ms.
        d.advance(9);
        assert!(d.rig.force_n().iter().all(|&f| f > 0.0 && f < 2000.0));
        d.advance(40);
        assert_eq!(d.rig.force_n(), [0.0; 2]);
        assert_eq!(d.status().state, NodeState::SafeState);
        // Valid Force commands do not end it (the old rig left SafeState here).
        for _ in 0..50 {
            assert_refused(&d.cycle(ActuatorMode::Force, 2000.0));
        }
        assert_eq!(d.status().state, NodeState::SafeState);
        // Nine Disabled frames, then Force: the sequence starts over.
        for _ in 0..9 {
            assert_refused(&d.cycle(ActuatorMode::Disabled, 0.0));
        }
        assert_refused(&d.cycle(ActuatorMode::Force, 100.0));
        // Ten on the front axle only: still latched.
        for _ in 0..10 {
            d.advance(1);
            d.send(0, ActuatorMode::Disabled, 0.0);
        }
        assert_eq!(d.rig.safe_state(), Some(SafeCause::Watchdog));
        // Ten consecutive on each axle: re-armed.
        for _ in 0..10 {
            d.cycle(ActuatorMode::Disabled, 0.0);
        }
        assert_eq!(d.rig.safe_state(), None);
        assert_eq!(d.status().state, NodeState::Running);
        let fb = d.cycle(ActuatorMode::Force, 100.0);
        assert_following(&fb);
        assert!(fb.iter().all(|m| m.measured_force_n > 0.0));
        let st = d.rig.stats();
        assert_eq!((st.latches, st.rearms, st.watchdog_trips), (1, 1, 1));
        assert_eq!(st.force_refused, 2 * 51);
    }

    #[test]
    fn broken_mode_leaves_the_safe_state_on_the_next_frame() {
        let mut d = Drive::with_watchdog(100, true);
        d.hold(500.0);
        d.advance(150);
        assert_eq!(d.rig.safe_state(), Some(SafeCause::Watchdog));
        assert_eq!(d.rig.force_n(), [0.0; 2]);
        // No latch: the next command, even a corrupted one, ends it.
        d.send_bad_crc(0, 0.0);
        assert_eq!(d.rig.safe_state(), None);
        assert_following(&d.cycle(ActuatorMode::Force, 200.0));
    }

    #[test]
    fn runner_status_fault_latches() {
        let mut d = Drive::watchdog_ms(0);
        d.hold(1000.0);
        d.runner_status(NodeState::Running);
        d.runner_status(NodeState::SafeState);
        assert_eq!(d.rig.safe_state(), None);
        // A corrupted Fault status is not believed.
        let mut bad = NodeStatus {
            node: Node::Runner,
            state: NodeState::Fault,
            ..Default::default()
        }
        .encode(&d.ids, d.status_c.post_inc())
        .unwrap();
        bad.data[0] ^= 1;
        assert!(d.rig.on_frame(&bad, d.now_ns).is_none());
        assert_eq!(d.rig.safe_state(), None);
        d.runner_status(NodeState::Fault);
        assert_eq!(d.rig.safe_state(), Some(SafeCause::RunnerFault));
        assert_eq!(d.status().state, NodeState::SafeState);
        // Commands keep coming: the rig ramps down at the slew limit, refusing Force.
        let fb = d.cycle(ActuatorMode::Force, 1000.0);
        for m in &fb {
            assert_eq!(m.mode, ActuatorMode::SafeRamp);
            assert!(!m.flags.enabled);
            assert!((m.measured_force_n - 800.0).abs() < 1.0, "{m:?}");
        }
        for _ in 0..30 {
            d.cycle(ActuatorMode::Force, 1000.0);
        }
        assert_refused(&d.cycle(ActuatorMode::Force, 1000.0));
        // The runner still reports Fault in the middle of a re-arm: it starts over.
        for _ in 0..8 {
            d.cycle(ActuatorMode::Disabled, 0.0);
        }
        d.runner_status(NodeState::Fault);
        for _ in 0..8 {
            d.cycle(ActuatorMode::Disabled, 0.0);
        }
        assert_eq!(d.rig.safe_state(), Some(SafeCause::RunnerFault));
        d.runner_status(NodeState::Running);
        for _ in 0..2 {
            d.cycle(ActuatorMode::Disabled, 0.0);
        }
        assert_eq!(d.rig.safe_state(), None);
        assert_eq!(d.rig.stats().runner_fault_reports, 2);
    }

    #[test]
    fn estop_disables_at_once_and_stays_latched_after_it_clears() {
        let mut d = Drive::new(RigBehaviour {
            faults: FaultPlan {
                estop_after: Some(150),
                estop_clear_after: Some(200),
                ..Default::default()
            },
            ..Default::default()
        });
        for _ in 0..149 {
            d.cycle(ActuatorMode::Force, 3000.0);
        }
        assert!(!d.status().estop);
        // Answer 150: the force is gone in that very answer, no ramp.
        assert_refused(&d.cycle(ActuatorMode::Force, 3000.0));
        let s = d.status();
        assert_eq!((s.state, s.estop), (NodeState::SafeState, true));
        assert_eq!(d.rig.safe_state(), Some(SafeCause::Estop));
        // While the chain is open, no number of Disabled frames re-arms the rig.
        for _ in 0..48 {
            d.cycle(ActuatorMode::Disabled, 0.0);
        }
        assert_eq!(d.rig.safe_state(), Some(SafeCause::Estop));
        // Answer 199 still refused; answer 200 closes the chain, and the latch holds
        // until a fresh re-arm sequence.
        assert_refused(&d.cycle(ActuatorMode::Force, 100.0));
        assert_refused(&d.cycle(ActuatorMode::Force, 100.0));
        let s = d.status();
        assert_eq!((s.state, s.estop), (NodeState::SafeState, false));
        for _ in 0..10 {
            d.cycle(ActuatorMode::Disabled, 0.0);
        }
        assert_eq!(d.status().state, NodeState::Running);
        assert_following(&d.cycle(ActuatorMode::Force, 100.0));
        assert_eq!(d.rig.stats().estops, 1);
    }

    #[test]
    fn stop_after_force_counts_from_force_control_and_stays_silent() {
        let mut d = Drive::new(RigBehaviour {
            faults: FaultPlan {
                stop_after_force: Some(5),
                ..Default::default()
            },
            ..Default::default()
        });
        // However long the runner stays disabled, those answers do not count.
        for _ in 0..40 {
            d.cycle(ActuatorMode::Disabled, 0.0);
        }
        for _ in 0..5 {
            assert_following(&d.cycle(ActuatorMode::Force, 200.0));
        }
        d.advance(1);
        assert!(d.send(0, ActuatorMode::Force, 200.0).is_none());
        assert!(d.send(1, ActuatorMode::Force, 200.0).is_none());
        // The silence is for good, whatever the runner sends next.
        d.advance(1);
        assert!(d.send(0, ActuatorMode::Disabled, 0.0).is_none());
        assert_eq!(d.rig.stats().force_followed, [6, 6]);
        assert_eq!(d.rig.stats().silent, 3);
    }

    #[test]
    fn never_ready_no_heartbeat_and_mode_lie() {
        let faults = |f: FaultPlan| RigBehaviour {
            faults: f,
            ..Default::default()
        };
        let mut d = Drive::new(faults(FaultPlan {
            never_ready: true,
            ..Default::default()
        }));
        for _ in 0..20 {
            assert_refused(&d.cycle(ActuatorMode::Force, 500.0));
        }
        assert_eq!(d.status().state, NodeState::Init);
        for _ in 0..20 {
            d.cycle(ActuatorMode::Disabled, 0.0);
        }
        assert_eq!(d.status().state, NodeState::Init);

        let mut d = Drive::new(faults(FaultPlan {
            no_heartbeat: true,
            ..Default::default()
        }));
        assert!(d.rig.status_frame(0).is_none());
        assert_following(&d.cycle(ActuatorMode::Force, 10.0));

        let mut d = Drive::new(faults(FaultPlan {
            mode_lie: true,
            ..Default::default()
        }));
        let mut last = [FeedbackMsg::default(); 2];
        for _ in 0..100 {
            last = d.cycle(ActuatorMode::Force, 1000.0);
            for m in &last {
                assert_eq!(m.mode, ActuatorMode::Disabled);
                assert!(!m.flags.enabled);
            }
        }
        // ... while it actually follows the command.
        assert!(last
            .iter()
            .all(|m| (m.measured_force_n - 1000.0).abs() < 1.0));
    }

    #[test]
    fn stuck_scale_and_pressure_faults() {
        let faults = |f: FaultPlan, scale: f64| RigBehaviour {
            faults: f,
            force_scale: scale,
            ..Default::default()
        };
        // Stuck after 10: answers 11.. repeat answer 10's value while the force rises.
        let mut d = Drive::new(faults(
            FaultPlan {
                stuck_after: Some(10),
                ..Default::default()
            },
            1.0,
        ));
        let mut seen = Vec::new();
        for _ in 0..60 {
            seen.push(d.cycle(ActuatorMode::Force, 5000.0)[0].measured_force_n);
        }
        assert!(seen[8] < seen[9], "{seen:?}");
        assert!(seen[10..].iter().all(|&v| v == seen[9]), "{seen:?}");
        assert!(d.rig.force_n()[0] > seen[9] + 1000.0);

        // Scale 1.5 from answer 50.
        let mut d = Drive::new(faults(
            FaultPlan {
                inject_from: 50,
                ..Default::default()
            },
            1.5,
        ));
        for n in 1..=60u64 {
            let fb = d.cycle(ActuatorMode::Force, 1000.0);
            let actual = d.rig.force_n()[1];
            let k = if n >= 50 { 1.5 } else { 1.0 };
            assert!((fb[1].measured_force_n - k * actual).abs() < 0.011, "{n}");
        }

        // Pressure Low after 5.
        let mut d = Drive::new(faults(
            FaultPlan {
                pressure_low_after: Some(5),
                ..Default::default()
            },
            1.0,
        ));
        let p: Vec<_> = (0..7)
            .map(|_| d.cycle(ActuatorMode::Force, 0.0)[0].flags.pressure)
            .collect();
        assert_eq!(p[4], HydraulicPressure::High);
        assert_eq!(p[5], HydraulicPressure::Low);
        assert_eq!(p[6], HydraulicPressure::Low);
    }

    #[test]
    fn preload_reads_at_rest_and_force_mode_starts_from_it() {
        let mut d = Drive::new(RigBehaviour {
            preload_n: 800.0,
            ..Default::default()
        });
        for _ in 0..5 {
            let fb = d.cycle(ActuatorMode::Disabled, 0.0);
            assert!(fb.iter().all(|m| m.measured_force_n == 800.0), "{fb:?}");
            assert!(fb.iter().all(|m| m.mode == ActuatorMode::Disabled));
        }
        // Enabled at the preload: no jump, no ramp from zero.
        let fb = d.cycle(ActuatorMode::Force, 800.0);
        assert!(fb.iter().all(|m| m.measured_force_n == 800.0), "{fb:?}");
        assert_following(&fb);
        // Static deflection under the preload: F / k.
        assert!((d.rig.displacement_m()[0] - 800.0 / 1e6).abs() < 1e-6);
    }

    #[test]
    fn true_dynamics_produce_what_they_say_and_rest_where_the_specimen_is() {
        let steady = |true_dynamics: Option<RigDynamics>, preload_n: f64| {
            let mut d = Drive::new(RigBehaviour {
                true_dynamics,
                preload_n,
                ..Default::default()
            });
            let mut fb = d.cycle(ActuatorMode::Force, 2000.0);
            for _ in 0..400 {
                fb = d.cycle(ActuatorMode::Force, 2000.0);
            }
            assert_following(&fb);
            (fb.map(|m| m.measured_force_n), d)
        };
        let nominal = RigDynamics::nominal(&ActuatorLimits::PAPER);
        let (nom, _) = steady(None, 0.0);
        let (low, _) = steady(
            Some(RigDynamics {
                gain: 0.9,
                ..nominal
            }),
            0.0,
        );
        for i in 0..2 {
            assert!((nom[i] - 2000.0).abs() < 0.02, "{nom:?}");
            assert!((low[i] - 0.9 * nom[i]).abs() < 0.02, "{low:?} vs {nom:?}");
        }
        // A light-damped second-order valve rings past the command, then settles on it.
        let mut d = Drive::new(RigBehaviour {
            true_dynamics: Some(RigDynamics {
                valve: controller::ValveOrder::Second {
                    natural_hz: 40.0,
                    damping_ratio: 0.3,
                },
                ..nominal
            }),
            ..Default::default()
        });
        let seen: Vec<f64> = (0..400)
            .map(|_| d.cycle(ActuatorMode::Force, 1000.0)[0].measured_force_n)
            .collect();
        assert!(
            seen.iter().cloned().fold(0.0, f64::max) > 1200.0,
            "no overshoot"
        );
        assert!((seen[399] - 1000.0).abs() < 5.0, "{}", seen[399]);
        // Disabled with a gain error and a preload: the rig relaxes to the preload itself
        // (not 0.9 of it), reads it exactly and says Disabled.
        let (_, mut d) = steady(
            Some(RigDynamics {
                gain: 0.9,
                ..nominal
            }),
            800.0,
        );
        let mut fb = d.cycle(ActuatorMode::Disabled, 0.0);
        for _ in 0..200 {
            fb = d.cycle(ActuatorMode::Disabled, 0.0);
        }
        assert!(fb.iter().all(|m| m.measured_force_n == 800.0), "{fb:?}");
        assert!(
            fb.iter().all(|m| m.mode == ActuatorMode::Disabled),
            "{fb:?}"
        );
    }

    #[test]
    fn displacement_follows_the_force_through_the_specimen() {
        let mut d = Drive::new(RigBehaviour::default());
        let mut x = Vec::new();
        for _ in 0..500 {
            x.push(d.cycle(ActuatorMode::Force, 1000.0)[0].displacement_m);
        }
        // Quasi-static: x = F / k = 1 mm, once the 35 Hz mode has died out.
        let settled = x[400..].iter().sum::<f64>() / 100.0;
        assert!((settled - 1e-3).abs() < 2e-5, "{settled}");
        assert!(x[400..].iter().all(|v| (v - 1e-3).abs() < 5e-5));
        assert!(x[2] > 0.0 && x[2] < settled, "{:?}", &x[..5]);
        // Twice the force, twice the displacement; opposite sign the other way.
        for _ in 0..500 {
            d.cycle(ActuatorMode::Force, -2000.0);
        }
        assert!((d.rig.displacement_m()[1] + 2e-3).abs() < 5e-5);

        // A soft specimen pushes the piston into its end stop: overtravel.
        let mut d = Drive::new(RigBehaviour {
            specimen: SpecimenParams {
                stiffness_n_per_m: 1e4,
                ..Default::default()
            },
            ..Default::default()
        });
        let mut fb = d.cycle(ActuatorMode::Force, 0.0);
        for _ in 0..2000 {
            fb = d.cycle(ActuatorMode::Force, 2000.0);
        }
        assert!(fb[0].flags.overtravel, "{fb:?}");
        assert!((fb[0].displacement_m - 0.1).abs() < 1e-5, "{fb:?}");
    }

    #[test]
    fn broken_specimen_runs_the_piston_to_its_stop() {
        let mut d = Drive::new(RigBehaviour {
            faults: FaultPlan {
                specimen_break_after: Some(300),
                ..Default::default()
            },
            ..Default::default()
        });
        for _ in 0..300 {
            d.cycle(ActuatorMode::Force, 1500.0);
        }
        let x0 = d.rig.displacement_m()[0];
        assert!((x0 - 1.5e-3).abs() < 1e-4 && d.rig.force_n()[0] > 1400.0);
        // Broken: the load cell reads nothing and the piston runs at 0.5 m/s.
        let fb = d.cycle(ActuatorMode::Force, 1500.0);
        assert_eq!(fb[0].measured_force_n, 0.0);
        assert!(
            (fb[0].displacement_m - (x0 + 0.5e-3)).abs() < 2e-5,
            "{fb:?}"
        );
        assert!(!fb[0].flags.overtravel);
        let mut steps = 1;
        while !d.cycle(ActuatorMode::Force, 1500.0)[0].flags.overtravel {
            steps += 1;
            assert!(steps < 1000, "never reached the stop");
        }
        // 95 mm from 1.5 mm at 0.5 mm per step.
        assert!((185..=190).contains(&steps), "{steps}");
        let mut fb = d.cycle(ActuatorMode::Force, 1500.0);
        for _ in 0..20 {
            fb = d.cycle(ActuatorMode::Force, 1500.0);
            assert!(fb[0].flags.overtravel && fb[1].flags.overtravel);
            assert!(fb[0].measured_force_n.abs() < 1e-9);
        }
        // At the end stop, and it stays there.
        assert_eq!(fb[0].displacement_m, 0.1);
        assert_eq!(d.rig.displacement_m(), [0.1; 2]);
    }
}
