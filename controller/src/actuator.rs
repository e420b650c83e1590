//! Hydraulic actuator model (Section III-L) and its limits.

use crate::LimitError;

/// Force, slew and bandwidth limits of a hydraulic actuator.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct ActuatorLimits {
    /// Saturation force Fmax, N (output within ±Fmax).
    pub max_force_n: f64,
    /// Slew-rate limit dFmax, N/s.
    pub max_slew_n_per_s: f64,
    /// First-order bandwidth fb, Hz (τ = 1/(2π·fb), eq. 17).
    pub bandwidth_hz: f64,
}

impl ActuatorLimits {
    /// The paper's hydraulic servo: ±5 kN, 200 kN/s, 50 Hz (Table 4).
    pub const PAPER: ActuatorLimits = ActuatorLimits {
        max_force_n: 5000.0,
        max_slew_n_per_s: 200_000.0,
        bandwidth_hz: 50.0,
    };

    /// Lag time constant τ = 1/(2π·fb), s.
    pub fn time_constant_s(&self) -> f64 {
        1.0 / (2.0 * core::f64::consts::PI * self.bandwidth_hz)
    }

    /// All three limits must be finite and > 0.
    pub fn validate(&self) -> Result<(), LimitError> {
        for (field, value) in [
            ("max_force_n", self.max_force_n),
            ("max_slew_n_per_s", self.max_slew_n_per_s),
            ("bandwidth_hz", self.bandwidth_hz),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(LimitError {
                    field,
                    value,
                    expected: "a finite number > 0",
                });
            }
        }
        Ok(())
    }
}

impl Default for ActuatorLimits {
    fn default() -> Self {
        Self::PAPER
    }
}

/// One actuator: command → first-order lag → saturation → rate limiter → force.
///
/// The order follows Section III-L (lag, then the saturation block "placed after the
/// bandwidth-lag block", then the rate limiter). Putting the rate limiter last is what
/// makes the output provably respect both limits: the lag output can move faster than
/// 200 kN/s (a 10 kN step through τ = 3.2 ms starts at 3 MN/s), and a limiter whose
/// input and previous output both lie in ±Fmax can only produce values in ±Fmax.
/// The lag is discretised exactly for a command held over the step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorModel {
    pub(crate) limits: ActuatorLimits,
    pub(crate) lag_coeff: f64,
    pub(crate) max_step_n: f64,
    pub(crate) lag_state_n: f64,
    pub(crate) force_n: f64,
}

impl ActuatorModel {
    /// An actuator at zero force, stepped every `dt_s`.
    pub fn new(limits: ActuatorLimits, dt_s: f64) -> Self {
        Self {
            limits,
            lag_coeff: 1.0 - libm::exp(-dt_s / limits.time_constant_s()),
            max_step_n: limits.max_slew_n_per_s * dt_s,
            lag_state_n: 0.0,
            force_n: 0.0,
        }
    }

    /// Limits in use.
    pub fn limits(&self) -> &ActuatorLimits {
        &self.limits
    }

    /// Force currently produced, N.
    pub fn force_n(&self) -> f64 {
        self.force_n
    }

    /// Puts the actuator at rest at `force_n`, as if that force had been commanded long
    /// enough for the lag to settle. A monitor that models the rig needs this at enable,
    /// when the rig is not at zero (preload) and a model started at zero would report a
    /// following error that the rig never had.
    ///
    /// The force is clamped to ±Fmax, so the output bound the model guarantees still
    /// holds; a non-finite force is taken as zero so the state can never become NaN.
    pub fn reset_to(&mut self, force_n: f64) {
        let f = if force_n.is_finite() {
            force_n.clamp(-self.limits.max_force_n, self.limits.max_force_n)
        } else {
            0.0
        };
        self.lag_state_n = f;
        self.force_n = f;
    }

    /// Advances one step with `command_n` held; returns the new output force.
    #[inline]
    pub fn step(&mut self, command_n: f64) -> f64 {
        self.lag_state_n += self.lag_coeff * (command_n - self.lag_state_n);
        let saturated = self
            .lag_state_n
            .clamp(-self.limits.max_force_n, self.limits.max_force_n);
        self.force_n += (saturated - self.force_n).clamp(-self.max_step_n, self.max_step_n);
        self.force_n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_never_exceeds_slew_or_saturation() {
        let dt = 1e-3;
        let lim = ActuatorLimits::PAPER;
        let mut a = ActuatorModel::new(lim, dt);
        let mut prev = 0.0;
        // Steps, huge commands, sign flips and a fast sine.
        let mut max_step: f64 = 0.0;
        let mut max_abs: f64 = 0.0;
        for k in 0..20_000 {
            let t = k as f64 * dt;
            let cmd = match k / 2000 {
                0 => 1e6,
                1 => -1e6,
                2 => 3000.0,
                3 => 8000.0 * libm::sin(2.0 * core::f64::consts::PI * 80.0 * t),
                _ => {
                    if k % 2 == 0 {
                        7000.0
                    } else {
                        -7000.0
                    }
                }
            };
            let f = a.step(cmd);
            max_step = max_step.max((f - prev).abs());
            max_abs = max_abs.max(f.abs());
            prev = f;
        }
        assert!(
            max_step <= lim.max_slew_n_per_s * dt * (1.0 + 1e-12),
            "step {max_step}"
        );
        assert!(max_abs <= lim.max_force_n, "force {max_abs}");
        // And it does reach the limits (the test would be vacuous otherwise).
        assert!(max_abs == lim.max_force_n);
        assert!((max_step - 200.0).abs() < 1e-9);
    }

    #[test]
    fn small_step_follows_the_first_order_lag() {
        let dt = 1e-3;
        let mut a = ActuatorModel::new(ActuatorLimits::PAPER, dt);
        // 100 N: slew never binds (lag rate at most 100/τ ≈ 31 kN/s).
        let tau = ActuatorLimits::PAPER.time_constant_s();
        assert!((tau - 0.00318).abs() < 1e-5);
        let mut f = 0.0;
        for _ in 0..10 {
            f = a.step(100.0);
        }
        let expected = 100.0 * (1.0 - libm::exp(-10.0 * dt / tau));
        assert!((f - expected).abs() < 1e-9, "{f} vs {expected}");
    }

    #[test]
    fn reset_to_holds_the_force_at_rest() {
        let mut a = ActuatorModel::new(ActuatorLimits::PAPER, 1e-3);
        a.reset_to(800.0);
        assert_eq!(a.force_n(), 800.0);
        // At rest: holding the same command keeps the force exactly.
        assert_eq!(a.step(800.0), 800.0);
        a.reset_to(1e9);
        assert_eq!(a.force_n(), 5000.0);
        a.reset_to(f64::NAN);
        assert_eq!(a.force_n(), 0.0);
        assert_eq!(a.step(0.0), 0.0);
    }

    #[test]
    fn rejects_non_positive_limits() {
        let mut l = ActuatorLimits::PAPER;
        l.max_slew_n_per_s = 0.0;
        assert_eq!(l.validate().unwrap_err().field, "max_slew_n_per_s");
    }
}
