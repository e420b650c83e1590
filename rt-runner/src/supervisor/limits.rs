//! The supervisor's configuration: the `[safety]` section resolved for one period, plain
//! values only (every detector's live state is the [`super::Supervisor`]'s).

use controller::{ActuatorLimits, LimitDetector, TripAction};
use plant::PhysicalEnvelope;

use crate::config::{SafetySection, TripReason};

/// One detector's configuration: a limit, its persistence and its action. The live
/// state (how long the limit has been exceeded, whether it tripped) is the supervisor's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorLimit {
    /// The limit, in the detector's unit.
    pub limit: f64,
    /// Consecutive exceeded cycles before the trip (0 and 1 both trip at once).
    pub persistence_cycles: u32,
    /// What the supervisor does when it trips.
    pub action: TripAction,
}

impl DetectorLimit {
    /// A limit with a persistence given in ms, as config files state it, at `dt_s`.
    pub fn from_ms(limit: f64, persistence_ms: f64, action: TripAction, dt_s: f64) -> Self {
        Self {
            limit,
            persistence_cycles: controller::persistence_cycles_from_ms(persistence_ms, dt_s),
            action,
        }
    }

    /// A fresh detector for this limit.
    pub(super) fn detector(&self) -> LimitDetector {
        LimitDetector::new(self.persistence_cycles, self.action)
    }
}

/// The supervisor's configuration: the `[safety]` section resolved for one period. Plain
/// values only; every detector's state lives in the [`super::Supervisor`].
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
    pub stroke: DetectorLimit,
    /// Simulated suspension deflection, m.
    pub suspension_travel: DetectorLimit,
    /// Following-error band, N.
    pub following_error: DetectorLimit,
    /// Measured force above Fmax, N (the limit is the margin).
    pub force_limit: DetectorLimit,
    /// Pressure not High (the limit is unused).
    pub pressure: DetectorLimit,
    /// Rig not in force control while commanded (the limit is unused).
    pub rig_state: DetectorLimit,
    /// E-stop action.
    pub estop_action: TripAction,
    /// The measured extra loop delay, ms: the limit is `share` × the designed loop's
    /// delay margin once [`Self::with_delay_margin_ms`] has set it; infinite (never
    /// trips) without a margin.
    pub delay_margin: DetectorLimit,
    /// `safety.delay_margin.share`.
    pub delay_margin_share: f64,
    /// The plant's physical envelope.
    pub plant_envelope: PhysicalEnvelope,
}

impl SafetyLimits {
    /// The `[safety]` section resolved for the actuator limits and the period.
    pub fn from_section(s: &SafetySection, actuator: &ActuatorLimits, dt_s: f64) -> Self {
        let cycles = |ms: f64| (ms * 1e-3 / dt_s).ceil().max(1.0) as u64;
        let limit = |l, ms, action| DetectorLimit::from_ms(l, ms, action, dt_s);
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
            stroke: limit(s.stroke_limit_m, s.stroke_ms, s.stroke_action),
            suspension_travel: limit(
                s.suspension_travel_m,
                s.suspension_travel_ms,
                s.suspension_travel_action,
            ),
            following_error: limit(
                s.following_error_n,
                s.following_error_ms,
                s.following_error_action,
            ),
            force_limit: limit(
                actuator.max_force_n + s.force_margin_n,
                s.force_limit_ms,
                s.force_limit_action,
            ),
            pressure: limit(0.0, s.pressure_ms, s.pressure_action),
            rig_state: limit(0.0, s.rig_state_ms, s.rig_state_action),
            estop_action: s.estop_action,
            delay_margin: limit(
                f64::INFINITY,
                s.delay_margin.persistence_ms,
                s.delay_margin.action,
            ),
            delay_margin_share: s.delay_margin.share,
            plant_envelope: PhysicalEnvelope::DEFAULT,
        }
    }

    /// The limits with the designed loop's delay margin, ms (`margins::design_margins`,
    /// computed once at bench setup): the delay detector's limit becomes `share` × it.
    /// `None` (no margin: passive, none within the scan, or no design) leaves it off.
    pub fn with_delay_margin_ms(mut self, margin_ms: Option<f64>) -> Self {
        self.delay_margin.limit = match margin_ms {
            Some(m) if m.is_finite() && m > 0.0 => self.delay_margin_share * m,
            _ => f64::INFINITY,
        };
        self
    }

    /// Each detector with a configurable action, and its action here (what
    /// [`crate::config::SafetySection::actions`] is for the section).
    pub fn actions(&self) -> [(TripReason, TripAction); 9] {
        [
            (TripReason::Stroke, self.stroke.action),
            (TripReason::SuspensionTravel, self.suspension_travel.action),
            (TripReason::FollowingError, self.following_error.action),
            (TripReason::ForceLimit, self.force_limit.action),
            (TripReason::Pressure, self.pressure.action),
            (TripReason::RigState, self.rig_state.action),
            (TripReason::Estop, self.estop_action),
            (TripReason::RigWatchdog, self.rig_heartbeat_action),
            (TripReason::DelayMargin, self.delay_margin.action),
        ]
    }

    /// The slew of the enable ramp for actuators that slew at most `max_slew_n_per_s`.
    pub fn enable_ramp_slew_n_per_s(&self, max_slew_n_per_s: f64) -> f64 {
        self.enable_slew_n_per_s.min(max_slew_n_per_s)
    }
}

impl Default for SafetyLimits {
    /// The `[safety]` defaults for the paper's actuators at 1 kHz.
    fn default() -> Self {
        Self::from_section(&SafetySection::default(), &ActuatorLimits::default(), 1e-3)
    }
}
