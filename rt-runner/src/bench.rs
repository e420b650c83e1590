//! One bench cycle — read feedback → supervise → controller update → write commands →
//! plant step → log record — and the rig safety supervisor around it. Used unchanged by
//! the offline matrix (unpaced) and the real-time loop (paced).
//!
//! The lifecycle follows CiA 408's DISABLED → HOLD → ACTIVE with a latched fault and
//! MTS-style limit detectors (a limit, a persistence, an action); docs/safety.md has the
//! state diagram. Until the rig is ready and armed only Disabled commands leave the
//! bench, their setpoint tracking the measured force, so that the first Force command
//! equals the measured force (bumpless enable). The plant does not step before the bench
//! is Active: simulated time starts when force control does.

use controller::{
    ActuatorCommand, BumplessEnable, CommandEnvelope, ControllerOutput, FollowingErrorMonitor,
    HydraulicPressure, LimitDetector, SuspensionSensors, TripAction,
};
use plant::{
    AffineStep, HalfCarModel, HalfCarPlant, MetricSample, MetricsAccumulator, PhysicalEnvelope,
    PlantOutputs, RideMetrics, RoadInput, TyreModel,
};

use crate::config::{IntegratorKind, ModelSetup, SafetySection};
use crate::log::record::{
    ActuatorRecord, CornerControlRecord, CycleRecord, PlantStateRecord, RoadRecord,
};
use crate::transport::{
    ActuatorLink, BodySensors, ControllerLink, InProcessActuators, InProcessController, LinkFault,
    RigMode, RigReport, RigState,
};

/// Where the bench is in its life (docs/safety.md has the diagram).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchPhase {
    /// Waiting for a ready rig: heartbeat Running, pressure High, valid feedback.
    /// Commands are Disabled.
    Connecting,
    /// The rig is ready; arming is next. Commands are Disabled.
    Ready,
    /// Armed: the enable checks run (measured force within tolerance). Commands are
    /// Disabled.
    Armed,
    /// Force control: the controller closes the loop.
    Active,
    /// A `hold` trip: the command is frozen at its last value, the controller stopped.
    Holding,
    /// Ramping commands to zero at the slew limit (a fault, a stop request or the end).
    RampingDown,
    /// Commands at zero (or disabled at once) and actuators disabled.
    Safe,
}

impl BenchPhase {
    /// Machine name, for logs.
    pub fn as_str(self) -> &'static str {
        match self {
            BenchPhase::Connecting => "connecting",
            BenchPhase::Ready => "ready",
            BenchPhase::Armed => "armed",
            BenchPhase::Active => "active",
            BenchPhase::Holding => "holding",
            BenchPhase::RampingDown => "ramping_down",
            BenchPhase::Safe => "safe",
        }
    }

    /// True while the bench commands force (mode Force on the wire).
    pub fn commands_force(self) -> bool {
        matches!(
            self,
            BenchPhase::Active | BenchPhase::Holding | BenchPhase::RampingDown
        )
    }

    /// True before force control was ever enabled.
    pub fn before_enable(self) -> bool {
        matches!(
            self,
            BenchPhase::Connecting | BenchPhase::Ready | BenchPhase::Armed
        )
    }
}

/// Why an interlock tripped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TripReason {
    /// The rig never became ready within `safety.connect_timeout_ms`.
    RigNotReady,
    /// The measured force at enable was above `safety.enable_force_tolerance_n`.
    EnableForce,
    /// We command Force and the rig reports Disabled, SafeRamp, not enabled, or a
    /// SafeState/Fault heartbeat.
    RigState,
    /// We command Disabled and the rig reports Force.
    ModeLie,
    /// Piston stroke beyond `safety.stroke_limit_m`, or the rig's overtravel bit.
    Stroke,
    /// The simulated suspension deflection beyond the bump-stop travel.
    SuspensionTravel,
    /// Measured force outside the following-error band around the expected force.
    FollowingError,
    /// Measured force beyond the force limit plus margin.
    ForceLimit,
    /// Hydraulic pressure not High while force is commanded.
    Pressure,
    /// The rig's e-stop chain opened.
    Estop,
    /// The rig's heartbeat is older than `safety.rig_heartbeat_timeout_ms`, or stuck.
    RigWatchdog,
    /// The plant state is non-finite or outside its physical envelope.
    PlantDiverged,
}

impl TripReason {
    /// Machine name, for `/fault`, the summary and the exit reason.
    pub fn as_str(self) -> &'static str {
        match self {
            TripReason::RigNotReady => "rig_not_ready",
            TripReason::EnableForce => "enable_force",
            TripReason::RigState => "rig_state",
            TripReason::ModeLie => "rig_mode_lie",
            TripReason::Stroke => "stroke",
            TripReason::SuspensionTravel => "suspension_travel",
            TripReason::FollowingError => "following_error",
            TripReason::ForceLimit => "force_limit",
            TripReason::Pressure => "pressure",
            TripReason::Estop => "estop",
            TripReason::RigWatchdog => "rig_watchdog",
            TripReason::PlantDiverged => "plant_diverged",
        }
    }
}

/// One interlock trip, as recorded.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Trip {
    /// What tripped.
    #[serde(serialize_with = "as_str_reason")]
    pub reason: TripReason,
    /// What the bench did.
    #[serde(serialize_with = "as_str_action")]
    pub action: TripAction,
    /// Cycle of the trip.
    pub cycle: u64,
    /// Axle (0 front, 1 rear), -1 for both or neither.
    pub axle: i8,
    /// The measured value that tripped (unit of the detector).
    pub value: f64,
    /// The limit it crossed.
    pub limit: f64,
}

fn as_str_reason<S: serde::Serializer>(r: &TripReason, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(r.as_str())
}

fn as_str_action<S: serde::Serializer>(a: &TripAction, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(a.as_str())
}

/// Trips kept per run (each detector latches, so a run has at most one of each).
pub const MAX_TRIPS: usize = 16;

/// Why the bench went to the safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafeReason {
    /// The run reached its configured duration.
    Completed,
    /// A stop was requested (a signal).
    Stopped,
    /// Actuator feedback lost or invalid for too many cycles.
    FeedbackLost(LinkFault),
    /// The remote controller missed too many cycles.
    ControllerLost(LinkFault),
    /// Too many consecutive timing overruns (`overrun = "abort"`).
    Overruns,
    /// A transmit failure.
    TxFailed,
    /// An interlock tripped.
    Tripped(TripReason),
    /// The MCAP log could not be written (e.g. a full disk) with `log.on_error = "stop"`.
    LogFailed,
    /// The loop's timing collapsed: too many overruns, or plant time fell too far behind
    /// the wall clock (`[scheduling]` `max_overrun_ratio`, `max_time_slip_ms`).
    TimingCollapse,
}

impl SafeReason {
    /// True for reasons that must end the run with a non-zero exit code.
    pub fn is_fault(self) -> bool {
        !matches!(self, SafeReason::Completed | SafeReason::Stopped)
    }

    /// Machine name, for logs and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            SafeReason::Completed => "completed",
            SafeReason::Stopped => "stopped",
            SafeReason::FeedbackLost(_) => "feedback_lost",
            SafeReason::ControllerLost(_) => "controller_lost",
            SafeReason::Overruns => "overruns",
            SafeReason::TxFailed => "tx_failed",
            SafeReason::Tripped(r) => r.as_str(),
            SafeReason::LogFailed => "log_failed",
            SafeReason::TimingCollapse => "timing_collapse",
        }
    }
}

/// Counters of everything abnormal, summarised at the end (never logged per cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BenchCounters {
    /// Cycles with no fresh actuator feedback.
    pub feedback_missing: u64,
    /// Cycles with invalid feedback.
    pub feedback_invalid: u64,
    /// Cycles the remote controller did not answer in time (last command held), all
    /// causes.
    pub controller_missed: u64,
    /// Of those, cycles whose answer arrived but was invalid (E2E, decoding, not valid).
    pub controller_invalid: u64,
    /// Commands clipped to the force limit.
    pub force_clipped: u64,
    /// Commands rate-limited by the slew envelope.
    pub slew_limited: u64,
    /// Non-finite controller outputs replaced by zero.
    pub non_finite: u64,
    /// Transmit failures.
    pub tx_failed: u64,
    /// Cycles spent before force control (connecting, ready, armed).
    pub connect_cycles: u64,
    /// Trips with action `indicate` (counted and logged, the run goes on).
    pub trips_indicated: u64,
}

/// One detector: a limit, its persistence and its action.
#[derive(Debug, Clone, Copy)]
pub struct Detector {
    /// The limit, in the detector's unit.
    pub limit: f64,
    /// Persistence and action.
    pub detector: LimitDetector,
}

impl Detector {
    fn new(limit: f64, persistence_ms: f64, action: TripAction, dt_s: f64) -> Self {
        Self {
            limit,
            detector: LimitDetector::from_ms(persistence_ms, dt_s, action),
        }
    }
}

/// Limits for the safety supervisor, resolved for one period.
#[derive(Debug, Clone, Copy)]
pub struct SafetyLimits {
    /// Consecutive bad-feedback cycles before the safe state.
    pub feedback_timeout_cycles: u32,
    /// Consecutive missed controller answers before the safe state.
    pub controller_timeout_cycles: u32,
    /// Cycles to wait for a ready rig.
    pub connect_timeout_cycles: u64,
    /// Consecutive ready cycles before the rig counts as ready.
    pub ready_cycles: u32,
    /// Largest measured force at enable, N.
    pub enable_force_tolerance_n: f64,
    /// Slew of the enable ramp, N/s.
    pub enable_slew_n_per_s: f64,
    /// Rig heartbeat age that trips, ns.
    pub rig_heartbeat_timeout_ns: u64,
    /// Heartbeat-watchdog action.
    pub rig_heartbeat_action: TripAction,
    /// Stroke |x|, m.
    pub stroke: Detector,
    /// Simulated suspension deflection, m.
    pub suspension_travel: Detector,
    /// Following-error band, N.
    pub following_error: Detector,
    /// Measured force above Fmax, N (the limit is the margin).
    pub force_limit: Detector,
    /// Pressure not High (the limit is unused).
    pub pressure: Detector,
    /// Rig not in force control while commanded (the limit is unused).
    pub rig_state: Detector,
    /// E-stop action.
    pub estop_action: TripAction,
    /// The plant's physical envelope.
    pub plant_envelope: PhysicalEnvelope,
}

impl SafetyLimits {
    /// The `[safety]` section resolved for the actuator limits and the period.
    pub fn from_section(
        s: &SafetySection,
        actuator: &controller::ActuatorLimits,
        dt_s: f64,
    ) -> Self {
        let cycles = |ms: f64| (ms * 1e-3 / dt_s).ceil().max(1.0) as u64;
        Self {
            feedback_timeout_cycles: s.feedback_timeout_cycles,
            controller_timeout_cycles: s.controller_timeout_cycles,
            connect_timeout_cycles: cycles(s.connect_timeout_ms as f64),
            ready_cycles: s.ready_cycles,
            enable_force_tolerance_n: s.enable_force_tolerance_n,
            enable_slew_n_per_s: s
                .enable_slew_n_per_s
                .unwrap_or(actuator.max_slew_n_per_s / 10.0),
            rig_heartbeat_timeout_ns: s.rig_heartbeat_timeout_ms * 1_000_000,
            rig_heartbeat_action: s.rig_heartbeat_action,
            stroke: Detector::new(s.stroke_limit_m, s.stroke_ms, s.stroke_action, dt_s),
            suspension_travel: Detector::new(
                s.suspension_travel_m,
                s.suspension_travel_ms,
                s.suspension_travel_action,
                dt_s,
            ),
            following_error: Detector::new(
                s.following_error_n,
                s.following_error_ms,
                s.following_error_action,
                dt_s,
            ),
            force_limit: Detector::new(
                actuator.max_force_n + s.force_margin_n,
                s.force_limit_ms,
                s.force_limit_action,
                dt_s,
            ),
            pressure: Detector::new(0.0, s.pressure_ms, s.pressure_action, dt_s),
            rig_state: Detector::new(0.0, s.rig_state_ms, s.rig_state_action, dt_s),
            estop_action: s.estop_action,
            plant_envelope: PhysicalEnvelope::DEFAULT,
        }
    }
}

impl Default for SafetyLimits {
    /// The `[safety]` defaults for the paper's actuators at 1 kHz.
    fn default() -> Self {
        Self::from_section(
            &SafetySection::default(),
            &controller::ActuatorLimits::default(),
            1e-3,
        )
    }
}

/// The recorded trips: a fixed array, so recording one does not allocate.
#[derive(Debug, Clone, Copy)]
struct TripLog {
    trips: [Option<Trip>; MAX_TRIPS],
    len: usize,
}

impl TripLog {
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

/// The closed loop: plant, road, links, envelope, supervisor, interlocks and metrics.
pub struct Bench<A: ActuatorLink, C: ControllerLink> {
    plant: HalfCarPlant,
    /// The plant's step as an affine map when `plant.integrator = "affine"`.
    affine: Option<AffineStep>,
    /// The noise of the car's sensors (`SuspensionSensors::measurements`), seeded.
    sensor_noise: plant::SensorNoise,
    road: RoadInput,
    actuators: A,
    controller: C,
    envelope: CommandEnvelope,
    metrics: MetricsAccumulator,
    safety: SafetyLimits,
    applied_force_n: [f64; 2],
    rig: RigReport,
    last_output: ControllerOutput,
    phase: BenchPhase,
    safe_reason: Option<SafeReason>,
    bad_feedback_run: u32,
    missed_controller_run: u32,
    counters: BenchCounters,
    cycle: u64,
    plant_cycles: u64,
    ready_run: u32,
    bumpless: BumplessEnable,
    /// [`ActuatorLink::report_fault`] was called.
    fault_reported: bool,
    following: FollowingErrorMonitor,
    /// The command written last cycle: what the feedback read this cycle answers.
    last_command: ActuatorCommand,
    /// Force commands answered so far (the first answer may still show Disabled).
    force_answers: u64,
    hold_n: [f64; 2],
    /// A trip other than `indicate` happened: no Force command for the rest of the run.
    tripped: Option<TripReason>,
    trips: TripLog,
}

/// The in-process topology.
pub type InProcessBench = Bench<InProcessActuators, InProcessController>;

impl InProcessBench {
    /// An in-process bench for a resolved model.
    pub fn in_process(setup: &ModelSetup, safety: SafetyLimits) -> Self {
        Bench::new(
            setup,
            InProcessActuators::new(setup.actuator, setup.dt_s),
            InProcessController(setup.control_law()),
            safety,
        )
    }
}

impl<A: ActuatorLink, C: ControllerLink> Bench<A, C> {
    /// Builds a bench with the given links. The setup must be validated.
    pub fn new(setup: &ModelSetup, actuators: A, controller: C, safety: SafetyLimits) -> Self {
        let model = HalfCarModel::new(&setup.vehicle).with_tyre(setup.tyre);
        let a = &setup.actuator;
        let envelope = CommandEnvelope::new(a.max_force_n, a.max_slew_n_per_s, setup.dt_s)
            .expect("actuator limits validated with the config");
        let bumpless = BumplessEnable::new(
            safety.enable_slew_n_per_s.min(a.max_slew_n_per_s),
            setup.dt_s,
        )
        .expect("enable slew validated with the config");
        let following = FollowingErrorMonitor::new(
            *a,
            setup.dt_s,
            safety.following_error.limit,
            safety.following_error.detector,
        )
        .expect("actuator limits validated with the config");
        Self {
            metrics: MetricsAccumulator::new(
                setup.vehicle.static_tyre_load_n(),
                a.max_force_n,
                setup.dt_s,
            ),
            // The map is exact only for the linear tyre (config validation refuses the
            // pair); a unilateral setup built in code keeps RK4 and its contact events.
            affine: (setup.integrator == IntegratorKind::Affine && setup.tyre == TyreModel::Linear)
                .then(|| AffineStep::new(&model, setup.dt_s)),
            plant: HalfCarPlant::new(model, setup.dt_s),
            sensor_noise: setup.sensor_noise(),
            road: setup.road.clone(),
            actuators,
            controller,
            envelope,
            safety,
            applied_force_n: [0.0; 2],
            rig: RigReport::default(),
            last_output: ControllerOutput::default(),
            phase: BenchPhase::Connecting,
            safe_reason: None,
            bad_feedback_run: 0,
            missed_controller_run: 0,
            counters: BenchCounters::default(),
            cycle: 0,
            plant_cycles: 0,
            ready_run: 0,
            bumpless,
            fault_reported: false,
            following,
            last_command: ActuatorCommand::default(),
            force_answers: 0,
            hold_n: [0.0; 2],
            tripped: None,
            trips: TripLog {
                trips: [None; MAX_TRIPS],
                len: 0,
            },
        }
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

    /// Ride metrics so far.
    pub fn metrics(&self) -> RideMetrics {
        self.metrics.finish()
    }

    /// Cycles run, from the first connecting cycle.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// Plant steps taken (simulated time / period): the plant starts with force control.
    pub fn plant_cycles(&self) -> u64 {
        self.plant_cycles
    }

    /// The plant.
    pub fn plant(&self) -> &HalfCarPlant {
        &self.plant
    }

    /// The last rig report.
    pub fn rig_report(&self) -> &RigReport {
        &self.rig
    }

    /// The actuator link (for transport statistics).
    pub fn actuator_link(&self) -> &A {
        &self.actuators
    }

    /// The controller link (for transport statistics).
    pub fn controller_link(&self) -> &C {
        &self.controller
    }

    /// Ends both links once the bench is safe (tells peer processes the run is over).
    /// Call once, after reading their statistics.
    pub fn shutdown_links(&mut self) {
        self.actuators.shutdown();
        self.controller.shutdown();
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
        match action {
            TripAction::Indicate => {}
            TripAction::Hold => {
                if self.safe_reason.is_none() {
                    self.safe_reason = Some(SafeReason::Tripped(reason));
                }
                if self.phase == BenchPhase::Active {
                    self.phase = BenchPhase::Holding;
                    self.hold_n = self.envelope.last_n();
                } else if self.phase.before_enable() {
                    self.phase = BenchPhase::Safe;
                }
            }
            TripAction::Ramp => self.request_safe_state(SafeReason::Tripped(reason)),
            TripAction::Disable => {
                if self.safe_reason.is_none() {
                    self.safe_reason = Some(SafeReason::Tripped(reason));
                }
                self.phase = BenchPhase::Safe;
            }
        }
    }

    /// Trips `rig_not_ready` once the connect phase has outlasted its timeout.
    fn check_connect_timeout(&mut self) {
        if self.counters.connect_cycles > self.safety.connect_timeout_cycles {
            let waited = self.counters.connect_cycles as f64;
            let limit = self.safety.connect_timeout_cycles as f64;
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
        let (reason, d) = match which {
            DetectorKind::Stroke => (TripReason::Stroke, &mut self.safety.stroke),
            DetectorKind::SuspensionTravel => (
                TripReason::SuspensionTravel,
                &mut self.safety.suspension_travel,
            ),
            DetectorKind::ForceLimit => (TripReason::ForceLimit, &mut self.safety.force_limit),
            DetectorKind::Pressure => (TripReason::Pressure, &mut self.safety.pressure),
            DetectorKind::RigState => (TripReason::RigState, &mut self.safety.rig_state),
        };
        if d.detector.update(exceeded) {
            let (action, limit) = (d.detector.action(), d.limit);
            self.trip(reason, action, axle, value, limit);
        }
    }

    /// The lifecycle and the interlocks, once per cycle after the read. `fresh`: this
    /// cycle's feedback arrived.
    fn supervise(&mut self, fresh: bool, now_ns: u64, out: &PlantOutputs) {
        let rig = self.rig;
        let hb_age_ns = now_ns.saturating_sub(rig.heartbeat.received_ns);
        let hb_fresh = rig.heartbeat.state != RigState::Silent
            && hb_age_ns <= self.safety.rig_heartbeat_timeout_ns
            && !rig.heartbeat.stuck;

        // The e-stop acts in every phase and latches: no Force frame for the rest of the run.
        if rig.heartbeat.estop && !self.has_tripped(TripReason::Estop) {
            let action = self.safety.estop_action;
            self.trip(TripReason::Estop, action, -1, 1.0, 0.0);
        }
        if self.phase == BenchPhase::Safe {
            return;
        }
        if self.phase.before_enable() {
            self.counters.connect_cycles += 1;
            // We command Disabled: a rig in force control is lying or not ours.
            if fresh && rig.mode.contains(&RigMode::Force) {
                let axle = if rig.mode[0] == RigMode::Force { 0 } else { 1 };
                self.trip(TripReason::ModeLie, TripAction::Disable, axle, 1.0, 0.0);
                return;
            }
        }
        match self.phase {
            BenchPhase::Connecting => {
                let ready = fresh
                    && hb_fresh
                    && rig.heartbeat.state == RigState::Running
                    && rig.pressure == HydraulicPressure::High
                    && !rig.heartbeat.estop;
                self.ready_run = if ready { self.ready_run + 1 } else { 0 };
                if self.ready_run >= self.safety.ready_cycles {
                    self.phase = BenchPhase::Ready;
                } else {
                    self.check_connect_timeout();
                }
                return;
            }
            // Arming is decided before the run starts (`--arm`, or a virtual rig).
            BenchPhase::Ready => {
                self.phase = BenchPhase::Armed;
                return;
            }
            BenchPhase::Armed => {
                let m = self.applied_force_n;
                let worst = if m[0].abs() >= m[1].abs() { 0 } else { 1 };
                let within = m[worst].abs() <= self.safety.enable_force_tolerance_n;
                if !within {
                    let tol = self.safety.enable_force_tolerance_n;
                    self.trip(
                        TripReason::EnableForce,
                        TripAction::Disable,
                        worst as i8,
                        m[worst],
                        tol,
                    );
                    return;
                }
                // The tracked setpoint must have caught up with the measured force, so
                // that the first Force command is the measured force.
                let step = self.envelope.max_step_n();
                let last = self.envelope.last_n();
                if (0..2).all(|i| (last[i] - m[i]).abs() <= step) && fresh && hb_fresh {
                    self.bumpless.start(last);
                    self.following.reset_to(m);
                    self.force_answers = 0;
                    self.phase = BenchPhase::Active;
                } else {
                    self.check_connect_timeout();
                }
                return;
            }
            _ => {}
        }

        // Force control (Active, Holding, RampingDown): the interlocks.
        if !hb_fresh {
            let action = self.safety.rig_heartbeat_action;
            if !self.has_tripped(TripReason::RigWatchdog) {
                let limit = self.safety.rig_heartbeat_timeout_ns as f64 * 1e-6;
                self.trip(
                    TripReason::RigWatchdog,
                    action,
                    -1,
                    hb_age_ns as f64 * 1e-6,
                    limit,
                );
            }
        }
        if let Err(v) = self.safety.plant_envelope.check_outputs(out) {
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
        let defl = out.suspension_deflection_m;
        let (ax, d) = worst_of(defl);
        let travel = self.safety.suspension_travel.limit;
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
        let over = x > self.safety.stroke.limit || rig.overtravel.contains(&true);
        self.detect(DetectorKind::Stroke, over, ax, x);
        let (ax, f) = worst_of(self.applied_force_n);
        self.detect(
            DetectorKind::ForceLimit,
            f > self.safety.force_limit.limit,
            ax,
            f,
        );
        let low = rig.pressure != HydraulicPressure::High;
        self.detect(DetectorKind::Pressure, low, -1, pressure_code(rig.pressure));
        if let Some(t) = self.following.update(
            self.last_command.force_n,
            self.last_command.enabled,
            self.applied_force_n,
        ) {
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

    /// Runs one cycle. `t_mono_ns` is the cycle's scheduled wake (CLOCK_MONOTONIC; the
    /// offline runs pass 0), `deadline_ns` bounds every wait inside it (offline:
    /// `u64::MAX`). Returns the record to log; `record.timing` is left for the caller.
    #[inline]
    pub fn cycle(&mut self, t_mono_ns: u64, deadline_ns: u64) -> CycleRecord {
        let cycle = self.cycle;

        // 1. Read: measured force of the previous command, and the rig's report.
        let fresh = match self.actuators.read_feedback(cycle, deadline_ns) {
            Ok(fb) => {
                self.applied_force_n = fb.measured_force_n;
                self.rig = fb.rig;
                self.bad_feedback_run = 0;
                true
            }
            Err(fault) => {
                if let Some(hb) = self.actuators.heartbeat() {
                    self.rig.heartbeat = hb;
                }
                match fault {
                    LinkFault::Invalid => self.counters.feedback_invalid += 1,
                    _ => self.counters.feedback_missing += 1,
                }
                self.bad_feedback_run += 1;
                // Holding the last measured force keeps the plant continuous meanwhile.
                // Before force control a silent rig is the connect timeout's business.
                if fault == LinkFault::PeerLost
                    || (self.phase.commands_force()
                        && self.bad_feedback_run > self.safety.feedback_timeout_cycles)
                {
                    self.request_safe_state(SafeReason::FeedbackLost(fault));
                }
                false
            }
        };

        // 2. Supervise: the lifecycle and the interlocks.
        let out = self.plant.observe(&self.road, self.applied_force_n);
        self.supervise(fresh, t_mono_ns, &out);
        let mut measurements = plant::kalman::measure(self.plant.model(), &out);
        // Drawn every cycle, whatever the phase, so the noise sequence depends only on the
        // seed and the cycle count.
        self.sensor_noise.corrupt(&mut measurements);
        let sensors = SuspensionSensors {
            body_corner_velocity_mps: out.body_corner_velocity_mps,
            suspension_velocity_mps: out.suspension_velocity_mps,
            state: out.state,
            actuator_force_n: self.applied_force_n,
            measurements,
        };

        // 3. Update: the controller runs only under force control.
        let request = match self.phase {
            // Disabled, the setpoint tracks the measured force (bumpless enable).
            p if p.before_enable() => self.applied_force_n,
            BenchPhase::Active => {
                self.controller.observe(&BodySensors {
                    suspension_deflection_m: out.suspension_deflection_m,
                    body_acc_mps2: out.body_acc_mps2,
                    pitch_rate_radps: out.state[5],
                    heave_velocity_mps: out.state[4],
                });
                match self.controller.update(cycle, &sensors, deadline_ns) {
                    Ok(o) => {
                        self.last_output = o;
                        self.missed_controller_run = 0;
                    }
                    Err(fault) => {
                        self.counters.controller_missed += 1;
                        if fault == LinkFault::Invalid {
                            self.counters.controller_invalid += 1;
                        }
                        self.missed_controller_run += 1;
                        if self.missed_controller_run > self.safety.controller_timeout_cycles
                            || fault == LinkFault::PeerLost
                        {
                            self.request_safe_state(SafeReason::ControllerLost(fault));
                        }
                    }
                }
                if self.phase == BenchPhase::Active {
                    self.bumpless.apply(self.last_output.force_request_n)
                } else {
                    [0.0; 2]
                }
            }
            BenchPhase::Holding => self.hold_n,
            _ => [0.0; 2],
        };
        let (force_cmd, flags) = self.envelope.apply(request);
        for i in 0..2 {
            self.counters.force_clipped += flags.force_clipped[i] as u64;
            self.counters.slew_limited += flags.slew_limited[i] as u64;
            self.counters.non_finite += flags.non_finite[i] as u64;
        }
        if self.phase == BenchPhase::RampingDown && force_cmd == [0.0; 2] {
            self.phase = BenchPhase::Safe;
        }
        // Force only under force control and never after a latched trip other than a
        // ramp in progress.
        let forcing = self.phase.commands_force();
        let command = ActuatorCommand {
            force_n: force_cmd,
            enabled: [forcing; 2],
        };

        // 4. Write. A latched fault is reported to the rig once force control is over,
        // so that it latches its own safe state and needs a re-arm.
        if self.phase == BenchPhase::Safe
            && !self.fault_reported
            && self.safe_reason.is_some_and(SafeReason::is_fault)
        {
            self.actuators.report_fault();
            self.fault_reported = true;
        }
        if self.actuators.write_command(cycle, &command).is_err() {
            self.counters.tx_failed += 1;
            self.request_safe_state(SafeReason::TxFailed);
        }
        self.last_command = command;

        // 5. Metrics at the sample, then the plant step with the measured force held.
        // Simulated time starts with force control.
        let z = out.state;
        let sim_time_s = self.plant.time_s();
        let plant_runs = !self.phase.before_enable() && (self.plant_cycles > 0 || forcing);
        if plant_runs {
            self.metrics.push(&MetricSample {
                t_s: sim_time_s,
                body_acc_mps2: out.body_acc_mps2,
                body_disp_m: z[0],
                pitch_rad: z[1],
                wheel_disp_m: [z[2], z[3]],
                actuator_force_n: self.applied_force_n,
                suspension_deflection_m: out.suspension_deflection_m,
                dynamic_tyre_force_n: out.dynamic_tyre_force_n,
                pitch_acc_radps2: out.pitch_acc_radps2,
            });
            match &self.affine {
                Some(map) => self
                    .plant
                    .step_affine(map, &self.road, self.applied_force_n),
                None => self.plant.step(&self.road, self.applied_force_n),
            }
            self.plant_cycles += 1;
        }
        self.cycle += 1;

        // 5. The log record.
        let t = &self.last_output.terms;
        let corner = |i: usize| CornerControlRecord {
            error_mps: t[i].error,
            p_n: t[i].p,
            i_n: t[i].i,
            d_n: t[i].d,
            command_n: force_cmd[i],
        };
        CycleRecord {
            cycle,
            t_mono_ns,
            sim_time_s,
            state: PlantStateRecord {
                xc_m: z[0],
                pitch_rad: z[1],
                x1_m: z[2],
                x2_m: z[3],
                xc_dot_mps: z[4],
                pitch_rate_radps: z[5],
                x1_dot_mps: z[6],
                x2_dot_mps: z[7],
                body_acc_mps2: out.body_acc_mps2,
            },
            road: RoadRecord {
                y1_m: out.road_m[0],
                y2_m: out.road_m[1],
            },
            controller: [corner(0), corner(1)],
            actuator: [0, 1].map(|i| ActuatorRecord {
                commanded_n: force_cmd[i],
                measured_n: self.applied_force_n[i],
                enabled: command.enabled[i],
            }),
            phase: self.phase.as_str(),
            timing: Default::default(),
        }
    }
}

/// The detectors that share [`Bench::detect`].
#[derive(Debug, Clone, Copy)]
enum DetectorKind {
    Stroke,
    SuspensionTravel,
    ForceLimit,
    Pressure,
    RigState,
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
    use super::*;
    use crate::config::BenchConfig;
    use crate::transport::ActuatorFeedback;
    use controller::{ActuatorLimits, ActuatorModel};

    /// A rig in memory whose report a test script changes cycle by cycle: an actuator
    /// model follows the Force commands; `script(cycle, &mut report, &mut force)` may
    /// lie, go silent (return false) or inject faults.
    struct ScriptedRig<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool> {
        models: [ActuatorModel; 2],
        pending: ActuatorCommand,
        preload_n: f64,
        script: F,
        sent: Vec<ActuatorCommand>,
    }

    impl<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool> ScriptedRig<F> {
        fn new(preload_n: f64, script: F) -> Self {
            let mut models = [ActuatorModel::new(ActuatorLimits::PAPER, 1e-3); 2];
            for m in &mut models {
                m.reset_to(preload_n);
            }
            Self {
                models,
                pending: ActuatorCommand::default(),
                preload_n,
                script,
                sent: Vec::new(),
            }
        }
    }

    impl<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool> ActuatorLink for ScriptedRig<F> {
        fn read_feedback(&mut self, c: u64, _d: u64) -> Result<ActuatorFeedback, LinkFault> {
            let mut f = [0.0; 2];
            for (i, m) in self.models.iter_mut().enumerate() {
                f[i] = if self.pending.enabled[i] {
                    m.step(self.pending.force_n[i])
                } else {
                    // Disabled, the preloaded specimen rests at its preload.
                    m.reset_to(self.preload_n);
                    self.preload_n
                };
            }
            let mut rig = RigReport::following(&self.pending, u64::MAX);
            if !(self.script)(c, &mut rig, &mut f) {
                return Err(LinkFault::NoNewData);
            }
            Ok(ActuatorFeedback {
                measured_force_n: f,
                rig,
            })
        }
        fn write_command(&mut self, _c: u64, cmd: &ActuatorCommand) -> Result<(), LinkFault> {
            self.pending = *cmd;
            self.sent.push(*cmd);
            Ok(())
        }
        fn name(&self) -> &'static str {
            "scripted"
        }
    }

    fn setup() -> ModelSetup {
        crate::testing::sine_sweep_config().model_setup().unwrap()
    }

    fn bench_with<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool>(
        preload_n: f64,
        safety: SafetyLimits,
        script: F,
    ) -> Bench<ScriptedRig<F>, InProcessController> {
        let s = setup();
        Bench::new(
            &s,
            ScriptedRig::new(preload_n, script),
            InProcessController(s.control_law()),
            safety,
        )
    }

    /// Runs until Safe or `max` cycles.
    fn run<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool>(
        b: &mut Bench<ScriptedRig<F>, InProcessController>,
        max: u64,
    ) {
        for _ in 0..max {
            b.cycle(0, u64::MAX);
            if b.phase() == BenchPhase::Safe {
                break;
            }
        }
    }

    /// The pass condition of every case: no Force before armed, |F| ≤ Fmax,
    /// |ΔF| ≤ slew·dt on every command, and no Force after the first Disabled that
    /// follows Force. Returns the index of the first Force command, if any.
    fn check_envelope(sent: &[ActuatorCommand], ready_cycles: u32) -> Option<usize> {
        let mut prev = [0.0f64; 2];
        let mut first_force = None;
        let mut disabled_after = false;
        for (k, c) in sent.iter().enumerate() {
            for (f, p) in c.force_n.iter().zip(prev) {
                assert!(f.abs() <= 5000.0, "cycle {k}: {c:?}");
                assert!((f - p).abs() <= 200.0 + 1e-9, "cycle {k}: {c:?}");
            }
            prev = c.force_n;
            let forcing = c.enabled.contains(&true);
            if forcing {
                assert!(!disabled_after, "Force after Disabled at cycle {k}");
                first_force.get_or_insert(k);
            } else if first_force.is_some() {
                disabled_after = true;
            }
        }
        if let Some(k) = first_force {
            assert!(
                k >= ready_cycles as usize,
                "Force at cycle {k}, before armed"
            );
        }
        first_force
    }

    #[test]
    fn lost_feedback_under_force_control_ramps_to_zero_then_disables_within_the_timeout() {
        let safety = SafetyLimits {
            feedback_timeout_cycles: 3,
            ..SafetyLimits::default()
        };
        let mut silent_from = None;
        let mut b = bench_with(0.0, safety, |c, _, _| {
            // Silent from cycle 300 on: well inside force control.
            if c >= 300 {
                silent_from.get_or_insert(c);
                return false;
            }
            true
        });
        run(&mut b, 2000);
        assert_eq!(b.phase(), BenchPhase::Safe);
        assert_eq!(
            b.safe_reason(),
            Some(SafeReason::FeedbackLost(LinkFault::NoNewData))
        );
        let sent = &b.actuator_link().sent;
        let first = check_envelope(sent, safety.ready_cycles).expect("force control reached");
        assert!(first < 300);
        // Cycles 300..=302 are tolerated; the 4th bad cycle (303) starts the ramp, and
        // the force commanded just before is a real one.
        assert!(
            sent[302].enabled[0] && sent[302].force_n[0].abs() > 100.0,
            "{:?}",
            sent[302]
        );
        assert!(b.safe_reason().unwrap().is_fault());
        assert!(!sent.last().unwrap().enabled[0]);
    }

    #[test]
    fn a_rig_that_never_gets_ready_gets_only_disabled_commands() {
        for script in [
            // Heartbeat Init forever.
            (|_c: u64, r: &mut RigReport, _f: &mut [f64; 2]| {
                r.heartbeat.state = RigState::Init;
                true
            }) as fn(u64, &mut RigReport, &mut [f64; 2]) -> bool,
            // No heartbeat at all.
            |_c, r, _f| {
                r.heartbeat = crate::transport::RigHeartbeat::default();
                true
            },
            // Pressure never High.
            |_c, r, _f| {
                r.pressure = HydraulicPressure::Low;
                true
            },
        ] {
            let safety = SafetyLimits::default();
            let mut b = bench_with(0.0, safety, script);
            run(&mut b, 10_000);
            assert_eq!(b.phase(), BenchPhase::Safe);
            assert_eq!(b.tripped(), Some(TripReason::RigNotReady));
            let sent = &b.actuator_link().sent;
            assert!(sent.iter().all(|c| !c.enabled.contains(&true)));
            // Within connect_timeout_ms (2000 cycles at 1 kHz) plus one.
            assert!(
                sent.len() as u64 <= safety.connect_timeout_cycles + 2,
                "{}",
                sent.len()
            );
            assert_eq!(b.plant_cycles(), 0, "the plant waits for force control");
        }
    }

    #[test]
    fn enable_is_bumpless_from_a_preloaded_rig() {
        let safety = SafetyLimits::default();
        let mut b = bench_with(800.0, safety, |_, _, _| true);
        run(&mut b, 3000);
        let sent = &b.actuator_link().sent;
        let k = check_envelope(sent, safety.ready_cycles).expect("force control reached");
        // The first Force command is the measured preload, not a step from zero.
        for i in 0..2 {
            assert!((sent[k].force_n[i] - 800.0).abs() <= 1e-9, "{:?}", sent[k]);
        }
        // Then the ramp to the controller's request never beats the enable slew, until
        // the handover.
        let step = safety.enable_slew_n_per_s * 1e-3;
        let mut handed_over = false;
        for w in sent[k..].windows(2) {
            let d = (w[1].force_n[0] - w[0].force_n[0]).abs();
            if d > step + 1e-9 {
                handed_over = true;
                break;
            }
        }
        assert!(
            handed_over || b.bumpless.is_done(),
            "the enable ramp never handed over"
        );
        assert_eq!(b.trip_count(), 0, "{:?}", b.trips().collect::<Vec<_>>());
    }

    #[test]
    fn an_enable_force_out_of_tolerance_is_refused() {
        let safety = SafetyLimits {
            enable_force_tolerance_n: 500.0,
            ..SafetyLimits::default()
        };
        let mut b = bench_with(800.0, safety, |_, _, _| true);
        run(&mut b, 3000);
        assert_eq!(b.tripped(), Some(TripReason::EnableForce));
        assert!(b
            .actuator_link()
            .sent
            .iter()
            .all(|c| !c.enabled.contains(&true)));
    }

    /// Runs a fault injected at cycle `onset` and returns the bench and the cycle the
    /// trip was recorded at.
    fn trip_at<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool>(
        safety: SafetyLimits,
        script: F,
        reason: TripReason,
    ) -> (Bench<ScriptedRig<F>, InProcessController>, u64) {
        let mut b = bench_with(0.0, safety, script);
        run(&mut b, 5000);
        let t = *b
            .trips()
            .find(|t| t.reason == reason)
            .unwrap_or_else(|| panic!("no {reason:?} trip: {:?}", b.trips().collect::<Vec<_>>()));
        check_envelope(&b.actuator_link().sent, safety.ready_cycles);
        (b, t.cycle)
    }

    #[test]
    fn each_detector_trips_within_its_persistence_and_takes_its_action() {
        let safety = SafetyLimits::default();
        let onset = 400;
        // Stroke: the piston runs out past the limit.
        let (b, k) = trip_at(
            safety,
            |c, r, _| {
                if c >= onset {
                    r.displacement_m = [0.0, 0.09];
                }
                true
            },
            TripReason::Stroke,
        );
        let p = u64::from(safety.stroke.detector.persistence_cycles());
        assert!((onset..=onset + p + 2).contains(&k), "stroke at {k}");
        assert_eq!(b.phase(), BenchPhase::Safe);
        assert_eq!(
            b.safe_reason(),
            Some(SafeReason::Tripped(TripReason::Stroke))
        );

        // Following error: the measured force freezes.
        let mut frozen = None;
        let (_, k) = trip_at(
            safety,
            |c, _, f| {
                if c >= onset {
                    *f = *frozen.get_or_insert(*f);
                }
                true
            },
            TripReason::FollowingError,
        );
        assert!(k >= onset, "following error at {k}, before the fault");

        // Pressure drops while force is commanded.
        let (_, k) = trip_at(
            safety,
            |c, r, _| {
                if c >= onset {
                    r.pressure = HydraulicPressure::Low;
                }
                true
            },
            TripReason::Pressure,
        );
        let p = u64::from(safety.pressure.detector.persistence_cycles());
        assert!((onset..=onset + p + 2).contains(&k), "pressure at {k}");

        // The rig reports Disabled while we command Force (a lying or dropped-out rig).
        let (_, k) = trip_at(
            safety,
            |c, r, _| {
                if c >= onset {
                    r.mode = [RigMode::Disabled; 2];
                }
                true
            },
            TripReason::RigState,
        );
        let p = u64::from(safety.rig_state.detector.persistence_cycles());
        assert!((onset..=onset + p + 2).contains(&k), "rig state at {k}");

        // RigStatus SafeState while Active.
        let (_, k) = trip_at(
            safety,
            |c, r, _| {
                if c >= onset {
                    r.heartbeat.state = RigState::SafeState;
                }
                true
            },
            TripReason::RigState,
        );
        assert!((onset..=onset + p + 2).contains(&k), "safe state at {k}");
    }

    #[test]
    fn the_estop_disables_at_once_and_latches_for_the_rest_of_the_run() {
        let safety = SafetyLimits::default();
        let (b, k) = trip_at(
            safety,
            |c, r, _| {
                r.heartbeat.estop = (300..400).contains(&c);
                true
            },
            TripReason::Estop,
        );
        assert_eq!(k, 300);
        let sent = &b.actuator_link().sent;
        // The command written in the trip cycle is already Disabled, and no Force follows.
        assert!(sent[300..].iter().all(|c| !c.enabled.contains(&true)));
        assert_eq!(b.phase(), BenchPhase::Safe);
    }

    #[test]
    fn a_rig_in_force_control_while_we_command_disabled_is_refused() {
        let mut b = bench_with(0.0, SafetyLimits::default(), |c, r, _| {
            if c == 5 {
                r.mode = [RigMode::Force; 2];
            }
            true
        });
        run(&mut b, 100);
        assert_eq!(b.tripped(), Some(TripReason::ModeLie));
        assert!(b
            .actuator_link()
            .sent
            .iter()
            .all(|c| !c.enabled.contains(&true)));
    }

    #[test]
    fn a_nominal_rig_never_trips() {
        let mut b = bench_with(0.0, SafetyLimits::default(), |_, _, _| true);
        for _ in 0..5000 {
            b.cycle(0, u64::MAX);
        }
        assert_eq!(b.phase(), BenchPhase::Active);
        assert_eq!(b.trip_count(), 0, "{:?}", b.trips().collect::<Vec<_>>());
        assert!(
            b.metrics().peak_force_n[0] > 1000.0,
            "the controller worked"
        );
    }

    #[test]
    fn random_fault_schedules_never_leave_the_envelope_and_end_disabled() {
        // A seeded xorshift schedule of rig faults: each case draws a fault kind and an
        // onset; whatever happens, every command stays in the envelope and the run ends
        // with the actuators disabled.
        let cases: u64 = std::env::var("BENCH_PROPERTY_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(300);
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for case in 0..cases {
            let kind = next() % 8;
            let onset = 30 + next() % 400;
            let mut frozen = None;
            let safety = SafetyLimits::default();
            let mut b = bench_with(0.0, safety, move |c, r, f| {
                if c < onset {
                    return true;
                }
                match kind {
                    0 => r.displacement_m[0] = 0.5,
                    1 => *f = *frozen.get_or_insert(*f),
                    2 => r.pressure = HydraulicPressure::Off,
                    3 => r.heartbeat.estop = true,
                    4 => r.mode = [RigMode::SafeRamp; 2],
                    5 => return false,
                    6 => f[1] = f64::NAN,
                    _ => r.heartbeat.state = RigState::Fault,
                }
                true
            });
            run(&mut b, 5000);
            assert_eq!(b.phase(), BenchPhase::Safe, "case {case} kind {kind}");
            let sent = &b.actuator_link().sent;
            check_envelope(sent, safety.ready_cycles);
            assert!(
                !sent.last().unwrap().enabled.contains(&true),
                "case {case} kind {kind} did not end disabled"
            );
        }
    }

    #[test]
    fn the_nominal_pothole_runs_at_20_40_60_kmh_have_no_trips() {
        let cfg = BenchConfig::paper_default();
        for v in [20.0, 40.0, 60.0] {
            let setup = cfg.model_setup_at(v, 10.0).unwrap();
            let mut b = Bench::in_process(&setup, SafetyLimits::default());
            while b.plant_cycles() < 10_000 {
                b.cycle(0, u64::MAX);
            }
            assert_eq!(b.phase(), BenchPhase::Active, "{v} km/h");
            assert_eq!(
                b.trip_count(),
                0,
                "{v} km/h: {:?}",
                b.trips().collect::<Vec<_>>()
            );
            assert!(
                b.metrics().peak_force_n[0] > 1000.0,
                "{v} km/h: the controller worked"
            );
        }
    }

    /// A rig script without captures.
    type ScriptFn = fn(u64, &mut RigReport, &mut [f64; 2]) -> bool;

    /// A bench whose stroke detector has `action`, with the piston past it from cycle 400.
    fn stroke_bench(action: TripAction) -> Bench<ScriptedRig<ScriptFn>, InProcessController> {
        let safety = SafetyLimits {
            stroke: Detector::new(0.08, 0.0, action, 1e-3),
            ..SafetyLimits::default()
        };
        let script: ScriptFn = |c, r, _| {
            if c >= 400 {
                r.displacement_m = [0.2, 0.0];
            }
            true
        };
        bench_with(0.0, safety, script)
    }

    #[test]
    fn a_hold_trip_freezes_the_command_then_ramps_at_the_end() {
        let mut b = stroke_bench(TripAction::Hold);
        let safety = b.safety;
        for _ in 0..600 {
            b.cycle(0, u64::MAX);
        }
        assert_eq!(b.phase(), BenchPhase::Holding);
        let sent = &b.actuator_link().sent;
        let k = b.trips().next().unwrap().cycle as usize;
        assert!(sent[k + 1..]
            .windows(2)
            .all(|w| w[0].force_n == w[1].force_n));
        b.request_safe_state(SafeReason::Completed);
        run(&mut b, 200);
        assert_eq!(b.phase(), BenchPhase::Safe);
        // The trip, not the end of the run, is why it ended.
        assert_eq!(
            b.safe_reason(),
            Some(SafeReason::Tripped(TripReason::Stroke))
        );
        check_envelope(&b.actuator_link().sent, safety.ready_cycles);
    }

    #[test]
    fn an_indicate_trip_is_counted_once_and_the_run_goes_on() {
        let mut b = stroke_bench(TripAction::Indicate);
        for _ in 0..800 {
            b.cycle(0, u64::MAX);
        }
        assert_eq!(b.phase(), BenchPhase::Active);
        assert_eq!(b.trip_count(), 1);
        assert_eq!(b.counters().trips_indicated, 1);
        assert_eq!(b.safe_reason(), None);
    }
}
