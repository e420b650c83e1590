//! [`RigValve`]: one emulated rig actuator, either the nominal [`ActuatorModel`] (the
//! default, unchanged bit for bit) or a [`RigActuator`] with true dynamics that differ
//! from the config (`rig-sim --gain-error`, `--valve-order 2`; issue 25 item 5).

use controller::{ActuatorLimits, ActuatorModel, RigActuator, RigDynamics};

/// One actuator of the emulated rig.
#[derive(Debug, Clone)]
pub enum RigValve {
    /// The config's `[actuator]` model: first-order lag, unit gain.
    Nominal(ActuatorModel),
    /// True dynamics: a gain error, another bandwidth or a second-order valve. The
    /// rig's force and slew limits still come last. Boxed: its delay line is large, and
    /// the nominal rig should not carry it.
    True(Box<RigActuator>),
}

impl RigValve {
    /// `dynamics: None` is the nominal model of `limits`.
    pub fn new(limits: ActuatorLimits, dynamics: Option<RigDynamics>, dt_s: f64) -> Self {
        match dynamics {
            None => Self::Nominal(ActuatorModel::new(limits, dt_s)),
            Some(d) => Self::True(Box::new(RigActuator::new(limits, d, dt_s))),
        }
    }

    /// Force currently produced, N.
    pub fn force_n(&self) -> f64 {
        match self {
            Self::Nominal(m) => m.force_n(),
            Self::True(a) => a.force_n(),
        }
    }

    /// At rest at `force_n` (clamped to ±Fmax).
    pub fn reset_to(&mut self, force_n: f64) {
        match self {
            Self::Nominal(m) => m.reset_to(force_n),
            Self::True(a) => a.reset_to(force_n),
        }
    }

    /// One step toward a commanded force: the true dynamics produce `gain ×` it.
    pub fn step_command(&mut self, command_n: f64) -> f64 {
        match self {
            Self::Nominal(m) => m.step(command_n),
            Self::True(a) => a.step(command_n),
        }
    }

    /// One step of a disabled actuator relaxing toward `rest_n` (zero or the specimen's
    /// preload). Rest is where the specimen is, not a command, so a gain error does not
    /// scale it: the valve is driven with `rest_n / gain`, which it settles at.
    pub fn step_to_rest(&mut self, rest_n: f64) -> f64 {
        match self {
            Self::Nominal(m) => m.step(rest_n),
            Self::True(a) => {
                let gain = a.dynamics().gain;
                a.step(rest_n / gain)
            }
        }
    }
}
