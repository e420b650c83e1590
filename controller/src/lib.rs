//! The run-time control laws of the bench, and what every command passes through.
//!
//! - Laws ([`ControlLaw`], the one type the bench runs): the paper's skyhook-PID (Section
//!   III-K; [`skyhook`], [`pid`]), full-state feedback u = −K x (the LQR; [`state_feedback`]),
//!   its comfort form with the ISO 2631-1 Wk filter state ([`WeightedStateFeedback`]), and
//!   the LQG: the steady-state Kalman observer feeding the gain ([`observer`]). The gains
//!   are designed offline (`plant::lqr`, `plant::kalman`); here they only run.
//! - The hydraulic actuator model (Section III-L; [`actuator`]), the command safety
//!   envelope ([`envelope`]) and the pure logic of the rig interlocks ([`interlock`]).
//! - [`rig_dynamics`]: a rig whose actuator is not the nominal model (gain error, another
//!   order, deadband, extra delay), for commissioning tests without hardware.
//! - [`lanes`]: actuators, envelopes and laws as structures of arrays over `L` cases, for
//!   the batched study cycle.
//!
//! `no_std` and heap-free so the same code can run on an actuator ECU. Enable the `std`
//! feature for `std::error::Error` impls, `serde` for config (de)serialisation.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]

pub mod actuator;
pub mod compensation;
pub mod envelope;
pub mod interlock;
pub mod lanes;
pub mod observer;
pub mod pid;
pub mod rig_dynamics;
pub mod skyhook;
pub mod state_feedback;
pub mod stimulus;

pub use actuator::{ActuatorLimits, ActuatorModel};
pub use compensation::{ActuatorCompensator, CompensatedStateFeedback, MAX_COMPENSATED_DELAY};
pub use envelope::{ActuatorCommand, CommandEnvelope, EnvelopeFlags};
pub use interlock::{
    check_enable_force, finite_or_zero, persistence_cycles_from_ms, BumplessEnable,
    FollowingErrorMonitor, FollowingErrorTrip, HydraulicPressure, LimitDetector, TripAction,
};
pub use observer::{KalmanObserver, ObservedStateFeedback};
pub use pid::{Pid, PidGains, PidTerms};
pub use rig_dynamics::{
    RigActuator, RigDynamics, SimulatedActuator, ValveOrder, MAX_RIG_DELAY_CYCLES,
};
pub use skyhook::{ControllerMode, ControllerOutput, ErrorSignal, SkyhookPid, SuspensionSensors};
pub use state_feedback::{
    ControlLaw, LawTuning, StateFeedback, WeightedStateFeedback, WkFilter, WkState, WK_STATES,
};
pub use stimulus::{Corners, ForceStimulus, SweepLaw, ToneMeter, Waveform};

/// A controller or actuator parameter outside its allowed range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LimitError {
    /// The parameter's name, as spelled in config files.
    pub field: &'static str,
    /// The rejected value.
    pub value: f64,
    /// What was expected.
    pub expected: &'static str,
}

impl core::fmt::Display for LimitError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "`{}` = {} is invalid: expected {}",
            self.field, self.value, self.expected
        )
    }
}

#[cfg(feature = "std")]
extern crate std;

#[cfg(feature = "std")]
impl std::error::Error for LimitError {}
