//! Parallel PID with a filtered derivative and back-calculation anti-windup.

/// Gains of one parallel PID channel, eq. (13)–(14).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct PidGains {
    /// Proportional gain Kp, N/(m/s).
    pub kp: f64,
    /// Integral gain Ki, N/m.
    pub ki: f64,
    /// Derivative gain Kd, N·s²/m.
    pub kd: f64,
    /// Derivative filter coefficient N, rad/s (the pole of N·s/(s + N)).
    pub derivative_filter_n: f64,
    /// Back-calculation anti-windup coefficient Kb, 1/s.
    pub anti_windup_kb: f64,
}

impl PidGains {
    /// The paper's Table 7 gains (Kp = 1200, Ki = 450, Kd = 500, N = 20). The paper does
    /// not state Kb; 1.0 is Simulink's PID-block default, which the paper used.
    pub const PAPER: PidGains = PidGains {
        kp: 1200.0,
        ki: 450.0,
        kd: 500.0,
        derivative_filter_n: 20.0,
        anti_windup_kb: 1.0,
    };

    /// Checks that every gain is finite and ≥ 0 and that the forward-Euler derivative
    /// filter is stable at `dt_s` (N·dt < 2).
    pub fn validate(&self, dt_s: f64) -> Result<(), crate::LimitError> {
        for (field, v) in [
            ("kp", self.kp),
            ("ki", self.ki),
            ("kd", self.kd),
            ("derivative_filter_n", self.derivative_filter_n),
            ("anti_windup_kb", self.anti_windup_kb),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(crate::LimitError {
                    field,
                    value: v,
                    expected: "a finite number >= 0",
                });
            }
        }
        if self.kd > 0.0
            && !(self.derivative_filter_n > 0.0 && self.derivative_filter_n * dt_s < 2.0)
        {
            return Err(crate::LimitError {
                field: "derivative_filter_n",
                value: self.derivative_filter_n,
                expected: "> 0 and < 2/dt (forward-Euler filter stability)",
            });
        }
        Ok(())
    }
}

impl Default for PidGains {
    fn default() -> Self {
        Self::PAPER
    }
}

/// The terms of one PID evaluation, N.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PidTerms {
    /// Error e, in the error signal's unit (m/s).
    pub error: f64,
    /// Proportional term Kp·e.
    pub p: f64,
    /// Integral term (state before this sample's update).
    pub i: f64,
    /// Filtered derivative term.
    pub d: f64,
    /// p + i + d before saturation.
    pub unsaturated: f64,
    /// Output clamped to the force limit.
    pub output: f64,
}

/// One discrete PID channel, sampled at the loop period.
///
/// Discretisation is forward Euler for both the integrator and the derivative filter,
/// as in Simulink's discrete PID block defaults:
/// d_k = N·(Kd·e_k − f_k), f_{k+1} = f_k + dt·d_k;
/// I_{k+1} = I_k + dt·(Ki·e_k + Kb·(u_sat,k − u_k)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pid {
    pub(crate) gains: PidGains,
    pub(crate) dt_s: f64,
    pub(crate) integral: f64,
    pub(crate) filter_state: f64,
}

impl Pid {
    /// A PID at rest.
    pub fn new(gains: PidGains, dt_s: f64) -> Self {
        Self {
            gains,
            dt_s,
            integral: 0.0,
            filter_state: 0.0,
        }
    }

    /// Gains in use.
    pub fn gains(&self) -> &PidGains {
        &self.gains
    }

    /// Integrator state, N.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Changes the gains between two samples, bumplessly where the state allows it:
    ///
    /// - `ki`: the integrator state is kept as ∫Ki·e (not ∫e), so the integral term is
    ///   continuous across a Ki change with no rescaling; the new Ki weights only the
    ///   errors from here on.
    /// - `kd`: the derivative filter's state tracks Kd·e, so it is rescaled by
    ///   Kd_new/Kd_old; the derivative term then scales smoothly instead of stepping by
    ///   N·ΔKd·e. From Kd = 0 there is nothing to rescale, and the state restarts at 0.
    /// - `kp`: the proportional term is memoryless; it takes the new gain at once. That
    ///   step (ΔKp·e) is the change asked for, and the envelope still clamps it.
    ///
    /// The caller validates `gains` first ([`PidGains::validate`]).
    pub fn set_gains(&mut self, gains: PidGains) {
        let old_kd = self.gains.kd;
        self.filter_state = if old_kd != 0.0 {
            self.filter_state * (gains.kd / old_kd)
        } else {
            0.0
        };
        self.gains = gains;
    }

    /// Resets the integrator and derivative filter to zero.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.filter_state = 0.0;
    }

    /// One sample: returns the terms, with the output clamped to ±`limit_n`.
    #[inline]
    pub fn update(&mut self, error: f64, limit_n: f64) -> PidTerms {
        let g = &self.gains;
        let p = g.kp * error;
        let d = g.derivative_filter_n * (g.kd * error - self.filter_state);
        let i = self.integral;
        let unsaturated = p + i + d;
        let output = unsaturated.clamp(-limit_n, limit_n);
        self.filter_state += self.dt_s * d;
        self.integral += self.dt_s * (g.ki * error + g.anti_windup_kb * (output - unsaturated));
        PidTerms {
            error,
            p,
            i,
            d,
            unsaturated,
            output,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A PID that has run `n` samples of a varying error.
    fn warmed(gains: PidGains, n: usize) -> Pid {
        let mut pid = Pid::new(gains, 1e-3);
        for k in 0..n {
            pid.update(0.1 * (k as f64 * 0.05).sin(), 5_000.0);
        }
        pid
    }

    #[test]
    fn a_ki_change_keeps_the_integral_term_continuous() {
        let mut pid = warmed(PidGains::PAPER, 500);
        let before = pid;
        pid.set_gains(PidGains {
            ki: 4.0 * PidGains::PAPER.ki,
            ..PidGains::PAPER
        });
        let (mut a, mut b) = (before, pid);
        let (ta, tb) = (a.update(0.05, 5_000.0), b.update(0.05, 5_000.0));
        assert!(ta.i != 0.0);
        assert_eq!(ta.i, tb.i, "the integral term does not step at the change");
        assert_eq!(ta.output, tb.output);
        // From then on the new Ki weights the error four times as much.
        let (ta, tb) = (a.update(0.05, 5_000.0), b.update(0.05, 5_000.0));
        let step = |t: PidTerms, u: PidTerms| t.i - u.i;
        assert!((step(tb, ta) - 3.0 * 1e-3 * PidGains::PAPER.ki * 0.05).abs() < 1e-9);
    }

    #[test]
    fn a_kd_change_scales_the_derivative_term_instead_of_stepping_it() {
        let mut pid = warmed(PidGains::PAPER, 500);
        let error = pid.filter_state / PidGains::PAPER.kd;
        let mut unchanged = pid;
        let d_before = unchanged.update(error, 5_000.0).d;
        pid.set_gains(PidGains {
            kd: 2.0 * PidGains::PAPER.kd,
            ..PidGains::PAPER
        });
        let d_after = pid.update(error, 5_000.0).d;
        // At the filter's own steady error both are ~0; without the rescale the new
        // Kd would step d by N·ΔKd·e.
        let n = PidGains::PAPER.derivative_filter_n;
        let unrescaled = n * PidGains::PAPER.kd * error;
        assert!(
            unrescaled.abs() > 1.0,
            "the test needs a visible step: {unrescaled}"
        );
        assert!(
            (d_after - 2.0 * d_before).abs() < 1e-6,
            "{d_after} vs {d_before}"
        );
    }

    #[test]
    fn proportional_only_is_kp_times_error() {
        let mut pid = Pid::new(
            PidGains {
                kp: 2.0,
                ki: 0.0,
                kd: 0.0,
                derivative_filter_n: 20.0,
                anti_windup_kb: 0.0,
            },
            1e-3,
        );
        assert_eq!(pid.update(3.0, 1e9).output, 6.0);
    }

    #[test]
    fn filtered_derivative_of_a_step_is_kd_n_then_decays_with_n() {
        let g = PidGains {
            kp: 0.0,
            ki: 0.0,
            kd: 500.0,
            derivative_filter_n: 20.0,
            anti_windup_kb: 0.0,
        };
        let dt = 1e-3;
        let mut pid = Pid::new(g, dt);
        let first = pid.update(1.0, 1e9).d;
        assert!((first - 500.0 * 20.0).abs() < 1e-9);
        // After 1/N seconds the continuous filter output is Kd·N·e^-1.
        let mut d = first;
        for _ in 0..50 {
            d = pid.update(1.0, 1e9).d;
        }
        let expected = 500.0 * 20.0 * (1.0f64 - 20.0 * dt).powi(50);
        assert!((d - expected).abs() < 1e-6, "{d} vs {expected}");
        assert!((d / (10_000.0 * libm::exp(-1.0)) - 1.0).abs() < 0.02);
    }

    #[test]
    fn integral_accumulates_ki_times_error() {
        let mut pid = Pid::new(
            PidGains {
                kp: 0.0,
                ki: 450.0,
                kd: 0.0,
                derivative_filter_n: 20.0,
                anti_windup_kb: 1.0,
            },
            1e-3,
        );
        for _ in 0..1000 {
            pid.update(0.1, 1e9);
        }
        assert!((pid.integral() - 45.0).abs() < 1e-9);
    }

    #[test]
    fn anti_windup_keeps_the_integrator_bounded_under_saturation() {
        let g = PidGains {
            kp: 1200.0,
            ki: 450.0,
            kd: 0.0,
            derivative_filter_n: 20.0,
            anti_windup_kb: 1.0,
        };
        let limit = 5000.0;
        let e = 10.0; // Kp·e = 12 kN: saturated from the first sample.
        let mut with_aw = Pid::new(g, 1e-3);
        let mut without = Pid::new(
            PidGains {
                anti_windup_kb: 0.0,
                ..g
            },
            1e-3,
        );
        let mut max_i: f64 = 0.0;
        for _ in 0..200_000 {
            with_aw.update(e, limit);
            without.update(e, limit);
            max_i = max_i.max(with_aw.integral().abs());
        }
        // Equilibrium of I' = Ki·e + Kb·(limit − (Kp·e + I)): I* = limit − Kp·e + Ki·e/Kb.
        let i_star = limit - g.kp * e + g.ki * e / g.anti_windup_kb;
        assert!(
            (with_aw.integral() - i_star).abs() < 1.0,
            "{} vs {i_star}",
            with_aw.integral()
        );
        assert!(max_i <= i_star.abs() + 1.0);
        // Without back-calculation the integrator grows without bound (Ki·e·t).
        assert!(without.integral() > 800_000.0);
    }
}
