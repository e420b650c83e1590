//! What the supervisor reports: the bench's phase, why an interlock tripped, the trip
//! record, why the bench went safe, and the counters of everything abnormal.

use controller::{EnvelopeFlags, TripAction};

use crate::transport::LinkFault;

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
    /// The measured force at enable was above `safety.enable_force_tolerance_n`, or not
    /// a number.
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
    /// An operator asked for a stop from the live view (`run --live`, the `/bench/stop`
    /// service): the same safe ramp as SIGINT, recorded with the client's address.
    OperatorStop,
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
            TripReason::OperatorStop => "operator_stop",
        }
    }

    /// Every reason, for readers that classify `/fault` kinds (the live view's status).
    pub const ALL: [TripReason; 13] = [
        TripReason::RigNotReady,
        TripReason::EnableForce,
        TripReason::RigState,
        TripReason::ModeLie,
        TripReason::Stroke,
        TripReason::SuspensionTravel,
        TripReason::FollowingError,
        TripReason::ForceLimit,
        TripReason::Pressure,
        TripReason::Estop,
        TripReason::RigWatchdog,
        TripReason::PlantDiverged,
        TripReason::OperatorStop,
    ];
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

impl BenchCounters {
    /// Counts what the command envelope did to one command.
    #[inline]
    pub fn count_envelope(&mut self, flags: &EnvelopeFlags) {
        for i in 0..2 {
            self.force_clipped += flags.force_clipped[i] as u64;
            self.slew_limited += flags.slew_limited[i] as u64;
            self.non_finite += flags.non_finite[i] as u64;
        }
    }
}
