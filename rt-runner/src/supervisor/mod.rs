//! The rig safety supervisor of one bench: the lifecycle, the interlocks, the trip log
//! and every detector's live state. No I/O, no plant and no clock of its own: each cycle
//! the [`crate::bench::Bench`] hands it what the links and the virtual car reported and
//! asks it what may go out.
//!
//! The lifecycle follows CiA 408's DISABLED → HOLD → ACTIVE with a latched fault and
//! MTS-style limit detectors (a limit, a persistence, an action); docs/safety.md has the
//! state diagram. Until the rig is ready and armed only Disabled commands leave the
//! bench, their setpoint tracking the measured force, so that the first Force command
//! equals the measured force (bumpless enable).
//!
//! One cycle, in the order the bench calls it:
//! 1. [`Supervisor::read`]: this cycle's feedback (or its absence) and the measured force;
//! 2. [`Supervisor::supervise`]: the lifecycle and the interlocks on the rig's report and
//!    the virtual car's outputs;
//! 3. [`Supervisor::controller_runs`] / [`Supervisor::controller_answer`]: whether the
//!    controller runs this cycle, and how its answer went;
//! 4. [`Supervisor::request`]: what goes to the command envelope (the measured force while
//!    Disabled, the controller's request through the enable ramp, the held force, zero);
//! 5. [`Supervisor::command`]: the envelope's output becomes the command to write;
//! 6. [`Supervisor::written`]: how the write went.
//!
//! A link that measures its answers' round trip (CAN, shm) reports it with
//! [`Supervisor::loop_delay`] between steps 1 and 2; `delay.rs` turns it into the extra
//! loop delay the `delay_margin` detector watches.

mod delay;
mod limits;
mod types;

use controller::{
    check_enable_force, ActuatorCommand, ActuatorLimits, BumplessEnable, CommandEnvelope,
    EnvelopeFlags, FollowingErrorMonitor, HydraulicPressure, LimitDetector, TripAction,
};
use plant::PlantOutputs;

use crate::transport::{ActuatorFeedback, LinkFault, RigHeartbeat, RigMode, RigReport, RigState};

use delay::extra_loop_delay_ms;
pub use limits::{DetectorLimit, SafetyLimits};
pub use types::{BenchCounters, BenchPhase, SafeReason, Trip, TripReason, MAX_TRIPS};

/// The recorded trips: a fixed array, so recording one does not allocate.
#[derive(Debug, Clone, Copy)]
struct TripLog {
    trips: [Option<Trip>; MAX_TRIPS],
    len: usize,
}

impl TripLog {
    const EMPTY: Self = Self {
        trips: [None; MAX_TRIPS],
        len: 0,
    };

    fn push(&mut self, t: Trip) {
        if self.len < MAX_TRIPS {
            self.trips[self.len] = Some(t);
            self.len += 1;
        }
    }

    fn iter(&self) -> impl Iterator<Item = &Trip> {
        self.trips[..self.len].iter().flatten()
    }
}

/// The live state of the limit detectors that share [`Supervisor::detect`].
#[derive(Debug, Clone, Copy)]
struct Detectors {
    stroke: LimitDetector,
    suspension_travel: LimitDetector,
    force_limit: LimitDetector,
    pressure: LimitDetector,
    rig_state: LimitDetector,
    delay_margin: LimitDetector,
}

/// The detectors that share [`Supervisor::detect`].
#[derive(Debug, Clone, Copy)]
enum DetectorKind {
    Stroke,
    SuspensionTravel,
    ForceLimit,
    Pressure,
    RigState,
    DelayMargin,
}

/// What the feedback read of one cycle gave the supervisor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FeedbackRead {
    /// Fresh feedback: the measured force and the rig's report.
    Fresh(ActuatorFeedback),
    /// No valid feedback this cycle; the link's latest heartbeat, if it keeps one apart
    /// from the feedback.
    Missing {
        /// Why.
        fault: LinkFault,
        /// The heartbeat the link saw meanwhile.
        heartbeat: Option<RigHeartbeat>,
    },
}

/// The rig safety supervisor: lifecycle, interlocks, trip log and detector state.
#[derive(Debug, Clone)]
pub struct Supervisor {
    limits: SafetyLimits,
    detectors: Detectors,
    following: FollowingErrorMonitor,
    bumpless: BumplessEnable,
    /// The envelope's largest step per cycle, N: the enable waits for the tracked
    /// setpoint to be within one step of the measured force.
    max_step_n: f64,
    phase: BenchPhase,
    safe_reason: Option<SafeReason>,
    /// A trip other than `indicate` happened: no Force command for the rest of the run.
    tripped: Option<TripReason>,
    trips: TripLog,
    counters: BenchCounters,
    /// The cycle being supervised (trips record it).
    cycle: u64,
    /// This cycle's feedback arrived.
    fresh: bool,
    /// The last measured force, held while feedback is missing, N.
    measured_force_n: [f64; 2],
    /// The last rig report.
    rig: RigReport,
    bad_feedback_run: u32,
    missed_controller_run: u32,
    ready_run: u32,
    /// The command that went out last: what this cycle's feedback answers.
    last_command: ActuatorCommand,
    /// Force commands answered so far (the first answer may still show Disabled).
    force_answers: u64,
    /// The command frozen by a `hold` trip, N.
    hold_n: [f64; 2],
    /// The fault was handed to the rig link ([`Supervisor::take_fault_report`]).
    fault_reported: bool,
    /// The loop period, ns (the unit of the extra loop delay).
    period_ns: u64,
    /// This cycle's measured extra loop delay, ms ([`Supervisor::loop_delay`]).
    loop_delay_ms: Option<f64>,
}

impl Supervisor {
    /// A supervisor in [`BenchPhase::Connecting`] for actuators with `actuator`'s limits,
    /// cycling every `dt_s`, whose commands pass `envelope` (the enable waits for the
    /// tracked setpoint to be within one of its steps of the measured force).
    ///
    /// # Panics
    /// If the limits or the period are not valid (configs are validated before this),
    /// and if a detector has an action it may not take
    /// ([`TripReason::allowed_actions`]): a latch such as the e-stop's cannot be turned
    /// into `indicate` by building the limits directly either.
    pub fn new(
        limits: SafetyLimits,
        actuator: &ActuatorLimits,
        dt_s: f64,
        envelope: &CommandEnvelope,
    ) -> Self {
        for (reason, action) in limits.actions() {
            if let Err(e) = reason.check_action(action) {
                panic!("the supervisor refuses its limits: {e}");
            }
        }
        let bumpless = BumplessEnable::new(
            limits.enable_ramp_slew_n_per_s(actuator.max_slew_n_per_s),
            dt_s,
        )
        .expect("enable slew validated with the config");
        let following = FollowingErrorMonitor::new(
            *actuator,
            dt_s,
            limits.following_error.limit,
            limits.following_error.detector(),
        )
        .expect("actuator limits validated with the config");
        Self {
            detectors: Detectors {
                stroke: limits.stroke.detector(),
                suspension_travel: limits.suspension_travel.detector(),
                force_limit: limits.force_limit.detector(),
                pressure: limits.pressure.detector(),
                rig_state: limits.rig_state.detector(),
                delay_margin: limits.delay_margin.detector(),
            },
            limits,
            following,
            bumpless,
            max_step_n: envelope.max_step_n(),
            phase: BenchPhase::Connecting,
            safe_reason: None,
            tripped: None,
            trips: TripLog::EMPTY,
            counters: BenchCounters::default(),
            cycle: 0,
            fresh: false,
            measured_force_n: [0.0; 2],
            rig: RigReport::default(),
            bad_feedback_run: 0,
            missed_controller_run: 0,
            ready_run: 0,
            last_command: ActuatorCommand::default(),
            force_answers: 0,
            hold_n: [0.0; 2],
            fault_reported: false,
            period_ns: ((dt_s * 1e9).round() as u64).max(1),
            loop_delay_ms: None,
        }
    }

    /// Expects the rig to follow `dynamics` (an identified `[actuator.model]`) rather
    /// than the nominal lag: the following-error monitor's model, with its band,
    /// persistence and action unchanged. Called once at setup, before the first cycle.
    pub fn expect_actuator(
        &mut self,
        dynamics: controller::RigDynamics,
        actuator: &ActuatorLimits,
        dt_s: f64,
    ) {
        self.following = FollowingErrorMonitor::with_dynamics(
            *actuator,
            dynamics,
            dt_s,
            self.limits.following_error.limit,
            self.limits.following_error.detector(),
        )
        .expect("the actuator model is validated with the config");
    }

    /// The configuration.
    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// Current phase.
    pub fn phase(&self) -> BenchPhase {
        self.phase
    }

    /// Why the bench left force control (or never reached it), if it has.
    pub fn safe_reason(&self) -> Option<SafeReason> {
        self.safe_reason
    }

    /// The trip that latched the bench out of force control, if any.
    pub fn tripped(&self) -> Option<TripReason> {
        self.tripped
    }

    /// Every trip recorded so far, in order.
    pub fn trips(&self) -> impl Iterator<Item = &Trip> {
        self.trips.iter()
    }

    /// Number of trips recorded so far.
    pub fn trip_count(&self) -> usize {
        self.trips.len
    }

    /// Abnormal-event counters.
    pub fn counters(&self) -> &BenchCounters {
        &self.counters
    }

    /// The measured force the plant sees: this cycle's, or the last one held, N.
    pub fn measured_force_n(&self) -> [f64; 2] {
        self.measured_force_n
    }

    /// The last rig report.
    pub fn rig_report(&self) -> &RigReport {
        &self.rig
    }

    /// The enable ramp.
    pub fn bumpless(&self) -> &BumplessEnable {
        &self.bumpless
    }

    /// The command that went out last.
    pub fn last_command(&self) -> &ActuatorCommand {
        &self.last_command
    }

    /// Leaves force control: a ramp to zero at the slew limit, or, before force control
    /// was ever enabled, straight to Safe (nothing to ramp). Idempotent; the first
    /// reason is kept.
    pub fn request_safe_state(&mut self, reason: SafeReason) {
        if self.safe_reason.is_none() {
            self.safe_reason = Some(reason);
        }
        match self.phase {
            BenchPhase::Active | BenchPhase::Holding => self.phase = BenchPhase::RampingDown,
            p if p.before_enable() => self.phase = BenchPhase::Safe,
            _ => {}
        }
    }

    /// Step 1: cycle `cycle`'s feedback. Missing feedback holds the last measured force
    /// (the plant stays continuous meanwhile); too much of it under force control, or a
    /// lost peer at any time, requests the safe state.
    pub fn read(&mut self, cycle: u64, feedback: FeedbackRead) {
        self.cycle = cycle;
        self.fresh = match feedback {
            FeedbackRead::Fresh(fb) => {
                self.measured_force_n = fb.measured_force_n;
                self.rig = fb.rig;
                self.bad_feedback_run = 0;
                true
            }
            FeedbackRead::Missing { fault, heartbeat } => {
                if let Some(hb) = heartbeat {
                    self.rig.heartbeat = hb;
                }
                match fault {
                    LinkFault::Invalid => self.counters.feedback_invalid += 1,
                    _ => self.counters.feedback_missing += 1,
                }
                self.bad_feedback_run += 1;
                // Before force control a silent rig is the connect timeout's business.
                if fault == LinkFault::PeerLost
                    || (self.phase.commands_force()
                        && self.bad_feedback_run > self.limits.feedback_timeout_cycles)
                {
                    self.request_safe_state(SafeReason::FeedbackLost(fault));
                }
                false
            }
        };
    }

    /// Step 1½: the round trip of this cycle's fresh answer, ns, as the link measured it
    /// (`None`: not measured, e.g. in process, or no fresh answer). The `delay_margin`
    /// detector sees it as the extra loop delay of `delay.rs` in step 2.
    #[inline]
    pub fn loop_delay(&mut self, round_trip_ns: Option<u64>) {
        self.loop_delay_ms = round_trip_ns
            .filter(|_| self.fresh)
            .map(|rtt| extra_loop_delay_ms(rtt, self.period_ns));
    }

    /// Step 2: the lifecycle and the interlocks, on the rig's report of step 1 at
    /// `now_ns` (CLOCK_MONOTONIC) and the virtual car's outputs `out` at the measured
    /// force.
    pub fn supervise(&mut self, now_ns: u64, out: &PlantOutputs) {
        let rig = self.rig;
        let fresh = self.fresh;
        let hb_age_ns = now_ns.saturating_sub(rig.heartbeat.received_ns);
        let hb_fresh = rig.heartbeat.state != RigState::Silent
            && hb_age_ns <= self.limits.rig_heartbeat_timeout_ns
            && !rig.heartbeat.stuck;

        // The e-stop acts in every phase and latches: no Force frame for the rest of the run.
        if rig.heartbeat.estop && !self.has_tripped(TripReason::Estop) {
            self.trip(TripReason::Estop, self.limits.estop_action, -1, 1.0, 0.0);
        }
        match self.phase {
            BenchPhase::Safe => {}
            p if p.before_enable() => self.supervise_enable(fresh, hb_fresh),
            _ => self.supervise_force_control(fresh, hb_fresh, hb_age_ns, out),
        }
    }

    /// Connecting → Ready → Armed → Active, with the connect timeout, the mode-lie check
    /// and the enable checks.
    fn supervise_enable(&mut self, fresh: bool, hb_fresh: bool) {
        let rig = self.rig;
        self.counters.connect_cycles += 1;
        // We command Disabled: a rig in force control is lying or not ours.
        if fresh && rig.mode.contains(&RigMode::Force) {
            let axle = if rig.mode[0] == RigMode::Force { 0 } else { 1 };
            self.trip(TripReason::ModeLie, TripAction::Disable, axle, 1.0, 0.0);
            return;
        }
        match self.phase {
            BenchPhase::Connecting => {
                let ready = fresh
                    && hb_fresh
                    && rig.heartbeat.state == RigState::Running
                    && rig.pressure.allows_force()
                    && !rig.heartbeat.estop;
                self.ready_run = if ready { self.ready_run + 1 } else { 0 };
                if self.ready_run >= self.limits.ready_cycles {
                    self.phase = BenchPhase::Ready;
                } else {
                    self.check_connect_timeout();
                }
            }
            // Arming is decided before the run starts (`--arm`, or a virtual rig).
            BenchPhase::Ready => self.phase = BenchPhase::Armed,
            BenchPhase::Armed => {
                let m = self.measured_force_n;
                let tol = self.limits.enable_force_tolerance_n;
                if let Err(axle) = check_enable_force(m, tol) {
                    self.trip(
                        TripReason::EnableForce,
                        TripAction::Disable,
                        axle as i8,
                        m[axle],
                        tol,
                    );
                    return;
                }
                // The tracked setpoint must have caught up with the measured force, so
                // that the first Force command is the measured force.
                let last = self.last_command.force_n;
                let step = self.max_step_n;
                if (0..2).all(|i| (last[i] - m[i]).abs() <= step) && fresh && hb_fresh {
                    self.bumpless.start(last);
                    self.following.reset_to(m);
                    self.force_answers = 0;
                    self.phase = BenchPhase::Active;
                } else {
                    self.check_connect_timeout();
                }
            }
            _ => unreachable!("supervise_enable runs before enable only"),
        }
    }

    /// The interlocks under force control (Active, Holding, RampingDown).
    fn supervise_force_control(
        &mut self,
        fresh: bool,
        hb_fresh: bool,
        hb_age_ns: u64,
        out: &PlantOutputs,
    ) {
        let rig = self.rig;
        if !hb_fresh && !self.has_tripped(TripReason::RigWatchdog) {
            let limit = self.limits.rig_heartbeat_timeout_ns as f64 * 1e-6;
            let action = self.limits.rig_heartbeat_action;
            self.trip(
                TripReason::RigWatchdog,
                action,
                -1,
                hb_age_ns as f64 * 1e-6,
                limit,
            );
        }
        if let Err(v) = self.limits.plant_envelope.check_outputs(out) {
            if !self.has_tripped(TripReason::PlantDiverged) {
                self.trip(
                    TripReason::PlantDiverged,
                    TripAction::Ramp,
                    -1,
                    v.value,
                    v.limit,
                );
            }
        }
        let (ax, d) = worst_of(out.suspension_deflection_m);
        let travel = self.limits.suspension_travel.limit;
        self.detect(DetectorKind::SuspensionTravel, d > travel, ax, d);
        if !fresh {
            return;
        }
        self.force_answers += 1;
        let commanded = self.last_command.enabled;
        // The first answer to the first Force command may still describe the Disabled one.
        if commanded.contains(&true) && self.force_answers > 1 {
            let not_forcing = (0..2)
                .any(|i| commanded[i] && (rig.mode[i] != RigMode::Force || !rig.enabled[i]))
                || matches!(rig.heartbeat.state, RigState::SafeState | RigState::Fault);
            self.detect(DetectorKind::RigState, not_forcing, -1, 1.0);
        }
        let (ax, x) = worst_of(rig.displacement_m);
        let over = x > self.limits.stroke.limit || rig.overtravel.contains(&true);
        self.detect(DetectorKind::Stroke, over, ax, x);
        let (ax, f) = worst_of(self.measured_force_n);
        let force_limit = self.limits.force_limit.limit;
        self.detect(DetectorKind::ForceLimit, f > force_limit, ax, f);
        let low = !rig.pressure.allows_force();
        self.detect(DetectorKind::Pressure, low, -1, pressure_code(rig.pressure));
        // A cycle without a measurement (none this cycle, or a link that measures none)
        // restarts the persistence: the detector needs a run of measured late answers.
        let delay_ms = self.loop_delay_ms.take();
        let late = delay_ms.is_some_and(|d| d > self.limits.delay_margin.limit);
        self.detect(DetectorKind::DelayMargin, late, -1, delay_ms.unwrap_or(0.0));
        let last = self.last_command;
        if let Some(t) = self
            .following
            .update(last.force_n, last.enabled, self.measured_force_n)
        {
            let (action, band) = (self.following.action(), self.following.following_error_n());
            self.trip(
                TripReason::FollowingError,
                action,
                t.axle as i8,
                t.error_n,
                band,
            );
        }
    }

    /// Step 3: whether the controller runs this cycle (only under active force control).
    pub fn controller_runs(&self) -> bool {
        self.phase == BenchPhase::Active
    }

    /// Step 3: how the controller's answer went. Too many misses in a row, or a lost
    /// peer, request the safe state.
    pub fn controller_answer(&mut self, answer: Result<(), LinkFault>) {
        match answer {
            Ok(()) => self.missed_controller_run = 0,
            Err(fault) => {
                self.counters.controller_missed += 1;
                if fault == LinkFault::Invalid {
                    self.counters.controller_invalid += 1;
                }
                self.missed_controller_run += 1;
                if self.missed_controller_run > self.limits.controller_timeout_cycles
                    || fault == LinkFault::PeerLost
                {
                    self.request_safe_state(SafeReason::ControllerLost(fault));
                }
            }
        }
    }

    /// Step 4: what goes to the command envelope, given the controller's latest request:
    /// before enable the measured force (Disabled, the setpoint tracks it: the bumpless
    /// enable), under force control the request through the enable ramp, the frozen force
    /// while holding, zero while ramping down or safe.
    #[inline]
    pub fn request(&mut self, controller_request_n: [f64; 2]) -> [f64; 2] {
        match self.phase {
            p if p.before_enable() => self.measured_force_n,
            BenchPhase::Active => self.bumpless.apply(controller_request_n),
            BenchPhase::Holding => self.hold_n,
            _ => [0.0; 2],
        }
    }

    /// Step 5: the command envelope's output (and what it did) becomes the command to
    /// write: Force only under force control, never after a latched trip other than a
    /// ramp in progress. A ramp that reached zero is Safe, and this command is already
    /// Disabled.
    #[inline]
    pub fn command(&mut self, force_n: [f64; 2], flags: &EnvelopeFlags) -> ActuatorCommand {
        self.counters.count_envelope(flags);
        if self.phase == BenchPhase::RampingDown && force_n == [0.0; 2] {
            self.phase = BenchPhase::Safe;
        }
        let command = ActuatorCommand {
            force_n,
            enabled: [self.phase.commands_force(); 2],
        };
        self.last_command = command;
        command
    }

    /// Step 5: true once, on the first Safe cycle after a fault: the rig link should be
    /// told, so that the rig latches its own safe state and needs a re-arm.
    pub fn take_fault_report(&mut self) -> bool {
        let report = self.phase == BenchPhase::Safe
            && !self.fault_reported
            && self.safe_reason.is_some_and(SafeReason::is_fault);
        self.fault_reported |= report;
        report
    }

    /// Step 6: how the write went. A transmit failure requests the safe state.
    pub fn written(&mut self, result: Result<(), LinkFault>) {
        if result.is_err() {
            self.counters.tx_failed += 1;
            self.request_safe_state(SafeReason::TxFailed);
        }
    }

    /// Whether the virtual car steps this cycle, `plant_cycles` steps in: simulated time
    /// starts with the first Force command and then runs to the end.
    pub fn plant_runs(&self, plant_cycles: u64) -> bool {
        !self.phase.before_enable() && (plant_cycles > 0 || self.last_command.enabled[0])
    }

    /// True once `reason` has tripped (each detector trips at most once per run).
    fn has_tripped(&self, reason: TripReason) -> bool {
        self.trips.iter().any(|t| t.reason == reason)
    }

    /// Records a trip and takes its action.
    fn trip(&mut self, reason: TripReason, action: TripAction, axle: i8, value: f64, limit: f64) {
        self.trips.push(Trip {
            reason,
            action,
            cycle: self.cycle,
            axle,
            value,
            limit,
        });
        if action == TripAction::Indicate {
            self.counters.trips_indicated += 1;
            return;
        }
        if self.tripped.is_none() {
            self.tripped = Some(reason);
        }
        // The run ends with its first fault. A stop that was none (the end of the run, a
        // signal) gives way to a trip during its ramp: a latched trip in any phase is a
        // fault, exit 1 (issue 23, item 3: a divergence in the final ramp was lost).
        if !self.safe_reason.is_some_and(SafeReason::is_fault) {
            self.safe_reason = Some(SafeReason::Tripped(reason));
        }
        match action {
            TripAction::Indicate => {}
            TripAction::Hold => {
                if self.phase == BenchPhase::Active {
                    self.phase = BenchPhase::Holding;
                    self.hold_n = self.last_command.force_n;
                } else if self.phase.before_enable() {
                    self.phase = BenchPhase::Safe;
                }
            }
            TripAction::Ramp => self.request_safe_state(SafeReason::Tripped(reason)),
            TripAction::Disable => {
                self.phase = BenchPhase::Safe;
            }
        }
    }

    /// Trips `rig_not_ready` once the connect phase has outlasted its timeout.
    fn check_connect_timeout(&mut self) {
        if self.counters.connect_cycles > self.limits.connect_timeout_cycles {
            let waited = self.counters.connect_cycles as f64;
            let limit = self.limits.connect_timeout_cycles as f64;
            self.trip(
                TripReason::RigNotReady,
                TripAction::Disable,
                -1,
                waited,
                limit,
            );
        }
    }

    /// Runs one detector on `exceeded`; trips once when it persists.
    fn detect(&mut self, which: DetectorKind, exceeded: bool, axle: i8, value: f64) {
        let (reason, d, limit) = match which {
            DetectorKind::Stroke => (
                TripReason::Stroke,
                &mut self.detectors.stroke,
                self.limits.stroke.limit,
            ),
            DetectorKind::SuspensionTravel => (
                TripReason::SuspensionTravel,
                &mut self.detectors.suspension_travel,
                self.limits.suspension_travel.limit,
            ),
            DetectorKind::ForceLimit => (
                TripReason::ForceLimit,
                &mut self.detectors.force_limit,
                self.limits.force_limit.limit,
            ),
            DetectorKind::Pressure => (
                TripReason::Pressure,
                &mut self.detectors.pressure,
                self.limits.pressure.limit,
            ),
            DetectorKind::RigState => (
                TripReason::RigState,
                &mut self.detectors.rig_state,
                self.limits.rig_state.limit,
            ),
            DetectorKind::DelayMargin => (
                TripReason::DelayMargin,
                &mut self.detectors.delay_margin,
                self.limits.delay_margin.limit,
            ),
        };
        if d.update(exceeded) {
            let action = d.action();
            self.trip(reason, action, axle, value, limit);
        }
    }
}

/// The axle with the larger |value|, and that |value|.
fn worst_of(v: [f64; 2]) -> (i8, f64) {
    // NaN counts as the worst: a comparison with NaN is false, so it is picked.
    let front_is_worse = v[0].abs() >= v[1].abs() || v[0].is_nan();
    if !front_is_worse {
        (1, v[1].abs())
    } else {
        (0, v[0].abs())
    }
}

/// Pressure as a number for the trip record: 0 off, 1 low, 2 high.
fn pressure_code(p: HydraulicPressure) -> f64 {
    match p {
        HydraulicPressure::Off => 0.0,
        HydraulicPressure::Low => 1.0,
        HydraulicPressure::High => 2.0,
    }
}

#[cfg(test)]
mod tests {
    //! The supervisor alone: no links, no plant. A rig is a [`RigReport`] and a measured
    //! force that each test writes; the car's outputs are a [`PlantOutputs`] at rest.
    use super::*;

    const DT_S: f64 = 1e-3;

    fn supervisor(limits: SafetyLimits) -> Supervisor {
        Supervisor::new(limits, &ActuatorLimits::PAPER, DT_S, &envelope())
    }

    fn at_rest() -> PlantOutputs {
        PlantOutputs {
            state: [0.0; 8],
            body_acc_mps2: 0.0,
            pitch_acc_radps2: 0.0,
            road_m: [0.0; 2],
            suspension_deflection_m: [0.0; 2],
            suspension_velocity_mps: [0.0; 2],
            body_corner_velocity_mps: [0.0; 2],
            dynamic_tyre_force_n: [0.0; 2],
            wheel_acc_mps2: [0.0; 2],
        }
    }

    /// One cycle as the bench runs it, with `feedback` and the controller's `request_n`;
    /// returns the command that would go out.
    fn cycle(
        s: &mut Supervisor,
        envelope: &mut CommandEnvelope,
        k: u64,
        feedback: FeedbackRead,
        request_n: [f64; 2],
    ) -> ActuatorCommand {
        s.read(k, feedback);
        s.supervise(k * 1_000_000, &at_rest());
        if s.controller_runs() {
            s.controller_answer(Ok(()));
        }
        let (force_n, flags) = envelope.apply(s.request(request_n));
        let command = s.command(force_n, &flags);
        s.written(Ok(()));
        command
    }

    /// A ready rig that follows `last`, measuring `force_n`, with a fresh heartbeat.
    fn ready(last: &ActuatorCommand, k: u64, force_n: [f64; 2]) -> FeedbackRead {
        FeedbackRead::Fresh(ActuatorFeedback {
            measured_force_n: force_n,
            rig: RigReport::following(last, k * 1_000_000),
        })
    }

    fn envelope() -> CommandEnvelope {
        let a = ActuatorLimits::PAPER;
        CommandEnvelope::new(a.max_force_n, a.max_slew_n_per_s, DT_S).unwrap()
    }

    #[test]
    fn a_ready_rig_reaches_force_control_after_its_ready_cycles_and_arming() {
        let limits = SafetyLimits::default();
        let (mut s, mut env) = (supervisor(limits), envelope());
        let mut last = ActuatorCommand::default();
        let mut first_force = None;
        for k in 0..100 {
            last = cycle(&mut s, &mut env, k, ready(&last, k, [0.0; 2]), [300.0; 2]);
            if last.enabled.contains(&true) {
                first_force.get_or_insert(k);
            }
        }
        // ready_cycles ready reports, one cycle Ready → Armed, then Armed → Active.
        assert_eq!(first_force, Some(u64::from(limits.ready_cycles) + 1));
        assert_eq!(s.phase(), BenchPhase::Active);
        assert_eq!(s.trip_count(), 0);
        // The enable ramp started from the measured zero and reached the request.
        assert_eq!(last.force_n, [300.0; 2]);
    }

    #[test]
    fn a_nan_measured_force_at_enable_trips_enable_force_not_rig_not_ready() {
        for (nan, axle) in [([f64::NAN, 0.0], 0), ([0.0, f64::NAN], 1)] {
            let limits = SafetyLimits::default();
            let (mut s, mut env) = (supervisor(limits), envelope());
            let mut last = ActuatorCommand::default();
            for k in 0..3000 {
                // Zero while connecting, then the load cell reads NaN from arming on.
                let armed = k > u64::from(limits.ready_cycles);
                let f = if armed { nan } else { [0.0; 2] };
                last = cycle(&mut s, &mut env, k, ready(&last, k, f), [0.0; 2]);
                assert!(!last.enabled.contains(&true), "Force at cycle {k}");
                if s.phase() == BenchPhase::Safe {
                    break;
                }
            }
            assert_eq!(s.phase(), BenchPhase::Safe);
            assert_eq!(s.tripped(), Some(TripReason::EnableForce));
            let t = s.trips().next().unwrap();
            assert_eq!((t.reason, t.axle), (TripReason::EnableForce, axle));
            assert!(t.value.is_nan());
            assert!(s.safe_reason().unwrap().is_fault());
        }
    }

    #[test]
    fn missing_feedback_under_force_control_ramps_after_its_timeout() {
        let limits = SafetyLimits {
            feedback_timeout_cycles: 3,
            ..SafetyLimits::default()
        };
        let (mut s, mut env) = (supervisor(limits), envelope());
        let mut last = ActuatorCommand::default();
        for k in 0..200 {
            last = cycle(
                &mut s,
                &mut env,
                k,
                ready(&last, k, last.force_n),
                [2000.0; 2],
            );
        }
        assert_eq!(s.phase(), BenchPhase::Active);
        let missing = FeedbackRead::Missing {
            fault: LinkFault::NoNewData,
            heartbeat: None,
        };
        for k in 200..203 {
            cycle(&mut s, &mut env, k, missing, [2000.0; 2]);
            assert_eq!(s.phase(), BenchPhase::Active, "cycle {k} is tolerated");
        }
        cycle(&mut s, &mut env, 203, missing, [2000.0; 2]);
        assert_eq!(s.phase(), BenchPhase::RampingDown);
        assert_eq!(
            s.safe_reason(),
            Some(SafeReason::FeedbackLost(LinkFault::NoNewData))
        );
        assert_eq!(s.counters().feedback_missing, 4);
    }

    #[test]
    fn a_lost_peer_before_enable_is_safe_at_once() {
        let (mut s, mut env) = (supervisor(SafetyLimits::default()), envelope());
        let lost = FeedbackRead::Missing {
            fault: LinkFault::PeerLost,
            heartbeat: None,
        };
        let c = cycle(&mut s, &mut env, 0, lost, [0.0; 2]);
        assert_eq!(s.phase(), BenchPhase::Safe);
        assert!(!c.enabled.contains(&true));
        assert!(s.take_fault_report(), "a fault is reported to the rig");
        assert!(!s.take_fault_report(), "once");
    }

    #[test]
    fn each_action_does_what_it_says() {
        // The stroke detector with each action, tripped under force control.
        for action in [
            TripAction::Indicate,
            TripAction::Hold,
            TripAction::Ramp,
            TripAction::Disable,
        ] {
            // The following-error detector: the one rig detector that may take all four
            // (TripReason::allowed_actions).
            let limits = SafetyLimits {
                following_error: DetectorLimit::from_ms(1000.0, 0.0, action, DT_S),
                ..SafetyLimits::default()
            };
            let (mut s, mut env) = (supervisor(limits), envelope());
            let mut last = ActuatorCommand::default();
            for k in 0..300 {
                last = cycle(
                    &mut s,
                    &mut env,
                    k,
                    ready(&last, k, last.force_n),
                    [1500.0; 2],
                );
            }
            // The rear measures 1.5 kN more than it was commanded: outside the 1 kN band.
            let measured = [last.force_n[0], last.force_n[1] + 1500.0];
            let fb = ready(&last, 300, measured);
            let held = last.force_n;
            let c = cycle(&mut s, &mut env, 300, fb, [-4000.0; 2]);
            let t = *s.trips().next().expect("the following error tripped");
            assert_eq!(
                (t.reason, t.axle, t.cycle),
                (TripReason::FollowingError, 1, 300)
            );
            match action {
                TripAction::Indicate => {
                    assert_eq!(s.phase(), BenchPhase::Active);
                    assert_eq!(s.counters().trips_indicated, 1);
                    assert_eq!(s.tripped(), None);
                }
                TripAction::Hold => {
                    assert_eq!(s.phase(), BenchPhase::Holding);
                    assert_eq!(c.force_n, held, "the command is frozen");
                    assert!(c.enabled.contains(&true));
                }
                TripAction::Ramp => {
                    assert_eq!(s.phase(), BenchPhase::RampingDown);
                    assert!(c.force_n[0].abs() < held[0].abs(), "ramping to zero");
                }
                TripAction::Disable => {
                    assert_eq!(s.phase(), BenchPhase::Safe);
                    assert!(!c.enabled.contains(&true));
                }
            }
            if action != TripAction::Indicate {
                assert_eq!(s.tripped(), Some(TripReason::FollowingError));
            }
        }
    }

    /// Brings a supervisor with `limits` into force control at `request_n`; returns the
    /// last command and the next cycle.
    fn into_force_control(
        s: &mut Supervisor,
        env: &mut CommandEnvelope,
        request_n: [f64; 2],
    ) -> (ActuatorCommand, u64) {
        let mut last = ActuatorCommand::default();
        for k in 0..300 {
            last = cycle(s, env, k, ready(&last, k, last.force_n), request_n);
        }
        assert_eq!(s.phase(), BenchPhase::Active);
        (last, 300)
    }

    #[test]
    fn a_trip_during_the_final_ramp_is_the_end_reason() {
        // Issue 23 item 3: the end of the run (or a signal) starts the ramp, a latched trip
        // during it must still end the run as a fault; an `indicate` one does not.
        for stop in [SafeReason::Completed, SafeReason::Stopped] {
            for action in [TripAction::Ramp, TripAction::Disable, TripAction::Indicate] {
                let limits = SafetyLimits {
                    stroke: DetectorLimit::from_ms(0.08, 0.0, action, DT_S),
                    ..SafetyLimits::default()
                };
                let (mut s, mut env) = (supervisor(limits), envelope());
                let (mut last, k0) = into_force_control(&mut s, &mut env, [3000.0; 2]);
                s.request_safe_state(stop);
                last = cycle(
                    &mut s,
                    &mut env,
                    k0,
                    ready(&last, k0, last.force_n),
                    [0.0; 2],
                );
                assert_eq!(s.phase(), BenchPhase::RampingDown, "{stop:?} {action:?}");
                assert_eq!(s.safe_reason(), Some(stop));
                // The piston overtravels in the ramp's second cycle.
                let mut k = k0 + 1;
                while s.phase() != BenchPhase::Safe && k < k0 + 100 {
                    let mut fb = ready(&last, k, last.force_n);
                    if let FeedbackRead::Fresh(f) = &mut fb {
                        f.rig.displacement_m = [0.09, 0.0];
                    }
                    last = cycle(&mut s, &mut env, k, fb, [0.0; 2]);
                    k += 1;
                }
                assert_eq!(s.phase(), BenchPhase::Safe);
                let t = *s.trips().next().expect("the stroke tripped");
                assert_eq!((t.reason, t.cycle), (TripReason::Stroke, k0 + 1));
                if action == TripAction::Indicate {
                    assert_eq!(
                        s.safe_reason(),
                        Some(stop),
                        "{stop:?}: indicate only counts"
                    );
                } else {
                    let ended = s.safe_reason().unwrap();
                    assert_eq!(ended, SafeReason::Tripped(TripReason::Stroke), "{stop:?}");
                    assert!(ended.is_fault());
                    assert!(s.take_fault_report(), "the rig is told of the fault");
                }
            }
        }
    }

    #[test]
    fn a_first_fault_stays_the_end_reason_when_a_trip_follows_in_its_ramp() {
        let (mut s, mut env) = (supervisor(SafetyLimits::default()), envelope());
        let (mut last, k0) = into_force_control(&mut s, &mut env, [3000.0; 2]);
        s.request_safe_state(SafeReason::TxFailed);
        for k in k0..k0 + 100 {
            let mut fb = ready(&last, k, last.force_n);
            if let FeedbackRead::Fresh(f) = &mut fb {
                f.rig.displacement_m = [0.09, 0.0];
            }
            last = cycle(&mut s, &mut env, k, fb, [0.0; 2]);
        }
        assert_eq!(s.phase(), BenchPhase::Safe);
        assert_eq!(s.trips().next().unwrap().reason, TripReason::Stroke);
        assert_eq!(s.safe_reason(), Some(SafeReason::TxFailed));
    }

    #[test]
    #[should_panic(expected = "safety.estop_action")]
    fn a_supervisor_built_with_an_indicating_estop_refuses() {
        // The e-stop latches whatever the limits say: built directly, not through the
        // config's validation, it is still refused.
        supervisor(SafetyLimits {
            estop_action: TripAction::Indicate,
            ..SafetyLimits::default()
        });
    }

    #[test]
    #[should_panic(expected = "safety.rig_state_action")]
    fn a_supervisor_built_with_a_holding_rig_state_detector_refuses() {
        supervisor(SafetyLimits {
            rig_state: DetectorLimit::from_ms(0.0, 0.0, TripAction::Hold, DT_S),
            ..SafetyLimits::default()
        });
    }

    #[test]
    fn random_schedules_never_command_force_outside_force_control() {
        // Seeded xorshift: every cycle draws the feedback (fresh, missing, invalid, lost),
        // the rig's mode, pressure, heartbeat and e-stop, the measured force and the
        // request (NaN and huge values included). Whatever happens: Force only in the
        // force-control phases and only after the ready and arming cycles; once the
        // phase has left force control it never returns to it; Safe is final; a latched
        // trip never sees Active again.
        let cases: u64 = std::env::var("SUPERVISOR_PROPERTY_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(400);
        let mut x: u64 = 0x2545_f491_4f6c_dd1d;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut reached_force = 0;
        for case in 0..cases {
            let limits = SafetyLimits::default();
            let (mut s, mut env) = (supervisor(limits), envelope());
            let mut last = ActuatorCommand::default();
            let mut left_force = false;
            // A fault rate per case, from none to every other cycle.
            let rate = next() % 64;
            for k in 0..1500u64 {
                let faulty = rate > 0 && next() % (rate + 1) == 0;
                let value = |r: u64| match r % 6 {
                    0 => f64::NAN,
                    1 => 1e9,
                    2 => -7000.0,
                    _ => (r % 4000) as f64 - 2000.0,
                };
                let mut fb = ready(&last, k, last.force_n);
                if faulty {
                    let r = next();
                    if let FeedbackRead::Fresh(f) = &mut fb {
                        match r % 9 {
                            0 => f.rig.mode = [RigMode::Force; 2],
                            1 => f.rig.pressure = HydraulicPressure::Low,
                            2 => f.rig.heartbeat.estop = true,
                            3 => f.rig.heartbeat.state = RigState::Fault,
                            4 => f.rig.heartbeat.received_ns = 0,
                            5 => f.measured_force_n[(r >> 8) as usize % 2] = value(r >> 16),
                            6 => f.rig.displacement_m = [0.5, 0.0],
                            _ => {}
                        }
                    }
                    if r % 9 == 7 {
                        fb = FeedbackRead::Missing {
                            fault: [LinkFault::NoNewData, LinkFault::Invalid]
                                [(r >> 4) as usize % 2],
                            heartbeat: None,
                        };
                    }
                    if r % 9 == 8 && r % 5 == 0 {
                        fb = FeedbackRead::Missing {
                            fault: LinkFault::PeerLost,
                            heartbeat: None,
                        };
                    }
                }
                let before = s.phase();
                let request = [value(next()), value(next())];
                last = cycle(&mut s, &mut env, k, fb, request);
                let phase = s.phase();
                let ctx = format!("case {case} cycle {k}: {before:?} → {phase:?}");
                assert_eq!(last.enabled, [phase.commands_force(); 2], "{ctx}");
                if last.enabled.contains(&true) {
                    assert!(
                        k > u64::from(limits.ready_cycles),
                        "{ctx}: Force before armed"
                    );
                }
                assert!(last.force_n.iter().all(|f| f.is_finite()), "{ctx}");
                if before == BenchPhase::Safe {
                    assert_eq!(phase, BenchPhase::Safe, "{ctx}: Safe is final");
                }
                if before.commands_force() && !phase.commands_force() {
                    left_force = true;
                }
                if left_force {
                    assert!(!phase.commands_force(), "{ctx}: force control again");
                }
                if s.tripped().is_some() {
                    assert_ne!(phase, BenchPhase::Active, "{ctx}: Active after a trip");
                }
                if phase == BenchPhase::Active {
                    reached_force += 1;
                }
            }
        }
        assert!(reached_force > 0, "no case reached force control");
    }

    /// Force control at 300 N, then `rtts` (one round trip per cycle, `None`: none
    /// measured) with a 2 ms delay margin at share 0.5 (a 1 ms limit) and a 10 ms
    /// persistence. Returns the supervisor and the commands of those cycles.
    fn with_round_trips(
        rtts: impl IntoIterator<Item = Option<u64>>,
    ) -> (Supervisor, Vec<ActuatorCommand>) {
        let mut limits = SafetyLimits::default();
        limits.delay_margin = DetectorLimit::from_ms(f64::INFINITY, 10.0, TripAction::Ramp, DT_S);
        let limits = limits.with_delay_margin_ms(Some(2.0));
        assert_eq!(limits.delay_margin.limit, 1.0);
        let (mut s, mut env) = (supervisor(limits), envelope());
        let (mut last, k0) = into_force_control(&mut s, &mut env, [300.0; 2]);
        let mut out = Vec::new();
        for (j, rtt) in rtts.into_iter().enumerate() {
            let k = k0 + j as u64;
            s.read(k, ready(&last, k, last.force_n));
            s.loop_delay(rtt);
            s.supervise(k * 1_000_000, &at_rest());
            if s.controller_runs() {
                s.controller_answer(Ok(()));
            }
            let (force_n, flags) = env.apply(s.request([300.0; 2]));
            last = s.command(force_n, &flags);
            out.push(last);
        }
        (s, out)
    }

    #[test]
    fn a_loop_delay_beyond_the_share_of_the_margin_trips_after_its_persistence() {
        const MS: u64 = 1_000_000;
        // 2.5 ms round trips: 2 extra cycles = 2 ms > 1 ms, on the 10th cycle.
        let (s, cmds) = with_round_trips([Some(2_500_000); 200]);
        let trips: Vec<_> = s.trips().collect();
        assert_eq!(trips.len(), 1, "{trips:?}");
        let t = trips[0];
        assert_eq!(
            (t.reason, t.action),
            (TripReason::DelayMargin, TripAction::Ramp)
        );
        assert_eq!((t.cycle, t.value, t.limit), (309, 2.0, 1.0));
        assert_eq!(TripReason::DelayMargin.as_str(), "delay_margin");
        assert_eq!(
            s.safe_reason(),
            Some(SafeReason::Tripped(TripReason::DelayMargin))
        );
        // The ramp follows: 300 N at 200 N per cycle, then disabled for good.
        assert!(cmds[..9]
            .iter()
            .all(|c| c.force_n == [300.0; 2] && c.enabled[0]));
        assert_eq!(cmds[9].force_n, [100.0; 2]);
        assert_eq!(cmds[10].force_n, [0.0; 2]);
        assert!(cmds[10..].iter().all(|c| c.enabled == [false; 2]));
        assert_eq!(s.phase(), BenchPhase::Safe);

        // Nine late cycles, one in time: the persistence starts over.
        let mut rtts = Vec::new();
        for _ in 0..20 {
            rtts.extend([Some(3 * MS); 9]);
            rtts.push(Some(MS / 2));
        }
        let (s, _) = with_round_trips(rtts);
        assert_eq!(s.trip_count(), 0);
        // One extra cycle (1.8 ms) is at the limit, not beyond it; a link that measures
        // nothing (in process), or a cycle without a fresh answer, never trips.
        for rtts in [vec![Some(1_800_000); 300], vec![None; 300]] {
            let (s, _) = with_round_trips(rtts);
            assert_eq!(s.trip_count(), 0);
            assert_eq!(s.phase(), BenchPhase::Active);
        }
        // Without a margin (passive, none within the scan), the limit is infinite.
        let off = SafetyLimits::default().with_delay_margin_ms(None);
        assert!(off.delay_margin.limit.is_infinite());
        assert_eq!(off.delay_margin.persistence_cycles, 0);
        assert_eq!(off.delay_margin.action, TripAction::Ramp);
    }
}
