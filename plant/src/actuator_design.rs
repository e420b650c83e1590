//! The actuator a design assumes, in discrete time (issue 25: design against the rig that
//! was identified, not the paper's).
//!
//! The nominal model is the paper's: unit gain, a first-order lag at `[actuator]
//! bandwidth_hz`, and no delay beyond the loop's own cycle. An identified model (`rt-runner
//! identify`, `[actuator.model]`) has its own gain, a first- or second-order valve, and
//! whole cycles of extra delay. Per axle, from the command v (kN in the design) to the
//! applied force f (kN):
//!
//! - a delay line d₁ … d_D: d₁⁺ = v, dⱼ⁺ = dⱼ₋₁, and the valve is driven by d_D (by v
//!   when D = 0);
//! - order 1: f⁺ = (1 − α) f + α g·(valve input), α = 1 − e^(−2π·bandwidth·dt), exactly as
//!   the runner's `ActuatorModel` steps it;
//! - order 2: ḟ = ωₙ r, ṙ = ωₙ (g·input − f) − 2ζωₙ r, the zero-order-hold discretisation
//!   of it (r = ḟ/ωₙ keeps both states in kN, for the Riccati solve's conditioning).
//!
//! The two axles' states are laid out as [f_front, f_rear, (r_front, r_rear), d₁ front,
//! d₁ rear, d₂ front, …], so that the first two are the measured forces the nominal
//! design already feeds back, and a nominal model gives exactly the nominal design's
//! matrices (bit for bit).

use nalgebra::DMatrix;

/// Largest extra delay a design can compensate, cycles (the controller's command history
/// is a fixed array of this length).
pub const MAX_DESIGN_DELAY_CYCLES: u32 = 16;

/// The valve of a design model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DesignValve {
    /// A first-order lag.
    First {
        /// −3 dB bandwidth, Hz.
        bandwidth_hz: f64,
    },
    /// A second-order valve.
    Second {
        /// Natural frequency, Hz.
        natural_hz: f64,
        /// Damping ratio.
        damping_ratio: f64,
    },
}

/// The actuator (per axle, both axles alike) a design assumes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorDesignModel {
    /// Static gain, produced per commanded force.
    pub gain: f64,
    /// The valve.
    pub valve: DesignValve,
    /// Whole cycles of delay beyond the loop's own (0 for the nominal in-process path).
    pub delay_cycles: u32,
}

impl ActuatorDesignModel {
    /// The paper's actuator: unit gain, a first-order lag at `bandwidth_hz`, no extra
    /// delay.
    pub fn nominal(bandwidth_hz: f64) -> Self {
        Self {
            gain: 1.0,
            valve: DesignValve::First { bandwidth_hz },
            delay_cycles: 0,
        }
    }

    /// Valve states per axle (1 or 2).
    pub fn valve_states(&self) -> usize {
        match self.valve {
            DesignValve::First { .. } => 1,
            DesignValve::Second { .. } => 2,
        }
    }

    /// States of both axles together: 2 × (valve states + delay cycles).
    pub fn states(&self) -> usize {
        2 * (self.valve_states() + self.delay_cycles as usize)
    }

    /// Index (in the two-axle block) of axle `axle`'s delay state `j` (1-based: dⱼ holds
    /// the command of j cycles ago).
    pub fn delay_index(&self, axle: usize, j: usize) -> usize {
        2 * self.valve_states() + 2 * (j - 1) + axle
    }

    /// Checks the parameters; the message names the field.
    pub fn validate(&self, dt_s: f64) -> Result<(), String> {
        let nyquist_hz = 0.5 / dt_s;
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} = {v}: expected a finite number > 0"))
            }
        };
        positive("gain", self.gain)?;
        match self.valve {
            DesignValve::First { bandwidth_hz } => {
                positive("bandwidth_hz", bandwidth_hz)?;
                if bandwidth_hz >= nyquist_hz {
                    return Err(format!(
                        "bandwidth_hz = {bandwidth_hz}: expected below the Nyquist frequency {nyquist_hz} Hz"
                    ));
                }
            }
            DesignValve::Second {
                natural_hz,
                damping_ratio,
            } => {
                positive("natural_frequency_hz", natural_hz)?;
                positive("damping_ratio", damping_ratio)?;
                if natural_hz >= nyquist_hz {
                    return Err(format!(
                        "natural_frequency_hz = {natural_hz}: expected below the Nyquist frequency {nyquist_hz} Hz"
                    ));
                }
            }
        }
        if self.delay_cycles > MAX_DESIGN_DELAY_CYCLES {
            return Err(format!(
                "delay = {} cycles: a design compensates at most {MAX_DESIGN_DELAY_CYCLES} cycles",
                self.delay_cycles
            ));
        }
        Ok(())
    }

    /// The per-axle valve in discrete time: (A_v, B_v) of [f, (r)]⁺ = A_v [f, (r)] + B_v
    /// u, u the valve's input (the gain included in B_v).
    pub fn valve_discrete(&self, dt_s: f64) -> (DMatrix<f64>, DMatrix<f64>) {
        match self.valve {
            DesignValve::First { bandwidth_hz } => {
                let alpha = 1.0 - (-dt_s * 2.0 * core::f64::consts::PI * bandwidth_hz).exp();
                (
                    DMatrix::from_element(1, 1, 1.0 - alpha),
                    DMatrix::from_element(1, 1, alpha * self.gain),
                )
            }
            DesignValve::Second {
                natural_hz,
                damping_ratio,
            } => {
                let wn = 2.0 * core::f64::consts::PI * natural_hz;
                let mut m = DMatrix::<f64>::zeros(3, 3);
                m[(0, 1)] = wn * dt_s;
                m[(1, 0)] = -wn * dt_s;
                m[(1, 1)] = -2.0 * damping_ratio * wn * dt_s;
                m[(1, 2)] = wn * self.gain * dt_s;
                let e = m.exp();
                (
                    e.view((0, 0), (2, 2)).into_owned(),
                    e.view((0, 2), (2, 1)).into_owned(),
                )
            }
        }
    }

    /// Both axles in discrete time: (A_a, B_a) of ξ⁺ = A_a ξ + B_a v in the layout of the
    /// module doc, v the two commands.
    pub fn discrete(&self, dt_s: f64) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.states();
        let nv = self.valve_states();
        let d = self.delay_cycles as usize;
        let (av, bv) = self.valve_discrete(dt_s);
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut b = DMatrix::<f64>::zeros(n, 2);
        for axle in 0..2 {
            let v = |s: usize| 2 * s + axle; // valve state s of this axle
            for r in 0..nv {
                for c in 0..nv {
                    a[(v(r), v(c))] = av[(r, c)];
                }
                if d == 0 {
                    b[(v(r), axle)] = bv[(r, 0)];
                } else {
                    a[(v(r), self.delay_index(axle, d))] = bv[(r, 0)];
                }
            }
            if d > 0 {
                b[(self.delay_index(axle, 1), axle)] = 1.0;
                for j in 2..=d {
                    a[(self.delay_index(axle, j), self.delay_index(axle, j - 1))] = 1.0;
                }
            }
        }
        (a, b)
    }
}

/// What a state-feedback law needs beyond K and K_f to run a design on a non-nominal
/// actuator: the gains on its own past commands and, for a second-order valve, on the
/// valve's rate, with the rate's one-step model.
#[derive(Clone, Debug, PartialEq)]
pub struct ActuatorCompensation {
    /// The model the design assumed.
    pub model: ActuatorDesignModel,
    /// `past_commands[j][i][a]`: the gain (N/N) of output `i` on axle `a`'s command of
    /// j + 1 cycles ago; `model.delay_cycles` entries.
    pub past_commands: Vec<[[f64; 2]; 2]>,
    /// For a second-order valve: the gain of output `i` on axle `a`'s force rate, N per
    /// N/s (zero for a first-order one).
    pub k_rate: [[f64; 2]; 2],
    /// For a second-order valve: the rate's step ḟ⁺ = c[0]·f + c[1]·ḟ + c[2]·u (f and u
    /// in N, ḟ in N/s), u the valve's input; zero for a first-order one.
    pub rate_step: [f64; 3],
}

impl ActuatorCompensation {
    /// The compensation of `model` from the designed gain `k_kn` (columns 8 + the
    /// actuator block's index; kN per kN, the rate state in kN with r = ḟ/ωₙ).
    pub fn from_gain(model: ActuatorDesignModel, k_kn: &DMatrix<f64>, dt_s: f64) -> Self {
        let d = model.delay_cycles as usize;
        let past_commands = (1..=d)
            .map(|j| {
                core::array::from_fn(|i| {
                    core::array::from_fn(|a| k_kn[(i, 8 + model.delay_index(a, j))])
                })
            })
            .collect();
        let (mut k_rate, mut rate_step) = ([[0.0; 2]; 2], [0.0; 3]);
        if let DesignValve::Second { natural_hz, .. } = model.valve {
            let wn = 2.0 * core::f64::consts::PI * natural_hz;
            // r = ḟ/ωₙ: a gain per kN of r is 1/ωₙ per kN/s, the same per N/s.
            k_rate = core::array::from_fn(|i| core::array::from_fn(|a| k_kn[(i, 10 + a)] / wn));
            let (av, bv) = model.valve_discrete(dt_s);
            // r⁺ = av[1,0] f + av[1,1] r + bv[1] u, so ḟ⁺ = ωₙ r⁺.
            rate_step = [wn * av[(1, 0)], av[(1, 1)], wn * bv[(1, 0)]];
        }
        Self {
            model,
            past_commands,
            k_rate,
            rate_step,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step_response(m: &ActuatorDesignModel, steps: usize) -> Vec<f64> {
        let (a, b) = m.discrete(1e-3);
        let mut x = DMatrix::<f64>::zeros(m.states(), 1);
        let u = DMatrix::from_column_slice(2, 1, &[1.0, 0.0]);
        (0..steps)
            .map(|_| {
                x = &a * &x + &b * &u;
                x[(0, 0)]
            })
            .collect()
    }

    #[test]
    fn the_delay_line_delays_the_valve_by_whole_cycles() {
        let nominal = ActuatorDesignModel::nominal(30.0);
        let delayed = ActuatorDesignModel {
            delay_cycles: 4,
            ..nominal
        };
        let (r0, r4) = (step_response(&nominal, 40), step_response(&delayed, 44));
        assert_eq!(&r4[..4], &[0.0; 4]);
        for k in 0..40 {
            assert!((r4[k + 4] - r0[k]).abs() < 1e-15, "cycle {k}");
        }
        // The rear axle never moves.
        let (a, b) = delayed.discrete(1e-3);
        assert_eq!(a.nrows(), 10);
        assert_eq!(b[(delayed.delay_index(1, 1), 1)], 1.0);
    }

    #[test]
    fn the_gain_scales_the_steady_force_and_a_second_order_valve_settles_at_it() {
        for valve in [
            DesignValve::First { bandwidth_hz: 30.0 },
            DesignValve::Second {
                natural_hz: 40.0,
                damping_ratio: 0.4,
            },
        ] {
            let m = ActuatorDesignModel {
                gain: 0.9,
                valve,
                delay_cycles: 2,
            };
            let r = step_response(&m, 2000);
            assert!((r[1999] - 0.9).abs() < 1e-9, "{valve:?}: {}", r[1999]);
        }
        // ζ = 0.3 overshoots by e^(−πζ/√(1−ζ²)) = 37 %; the discretisation is exact (ZOH).
        let m = ActuatorDesignModel {
            gain: 1.0,
            valve: DesignValve::Second {
                natural_hz: 20.0,
                damping_ratio: 0.3,
            },
            delay_cycles: 0,
        };
        let peak = step_response(&m, 400).into_iter().fold(0.0, f64::max);
        let want = 1.0 + (-core::f64::consts::PI * 0.3 / (1.0f64 - 0.09).sqrt()).exp();
        assert!((peak - want).abs() < 0.01, "peak {peak}, want {want}");
    }

    /// The cost x₀ᵀ P x₀ of u = −K x on (A, B) with the stage weights (Q, R, N):
    /// P = Σ_k (Aᶜˡᵀ)ᵏ Q_c (Aᶜˡ)ᵏ by doubling.
    fn cost(m: &[DMatrix<f64>; 5], k: &DMatrix<f64>, x0: &DMatrix<f64>) -> f64 {
        let [a, b, q, r, n] = m;
        let acl = a - b * k;
        if crate::lqr::spectral_radius(&acl) >= 1.0 {
            return f64::INFINITY;
        }
        let qc = q - n * k - k.transpose() * n.transpose() + k.transpose() * r * k;
        let (mut p, mut ak) = (qc.clone(), acl.clone());
        for _ in 0..40 {
            p = &p + ak.transpose() * &p * &ak;
            ak = &ak * &ak;
        }
        (x0.transpose() * p * x0)[(0, 0)]
    }

    /// On a rig with 4 cycles of delay and a 30 Hz lag, the design that knows them has a
    /// lower LQR cost than the nominal design (its gain with zeros on the delay states)
    /// from every initial body state tried: the compensation is the optimal law, not
    /// merely a different one.
    #[test]
    fn the_design_on_the_true_actuator_beats_the_nominal_one_on_it() {
        use crate::lqr::LqrWeights;
        use crate::{HalfCarModel, VehicleParams};
        let model = HalfCarModel::new(&VehicleParams::CAMRY_2009);
        for force in [1e-2, 1.0] {
            let w = LqrWeights {
                body_acc: 1.0,
                pitch: 1e3,
                pitch_rate: 10.0,
                suspension_travel: 1e3,
                tyre_deflection: 1e4,
                force,
                actuator_model: true,
                ..LqrWeights::default()
            };
            known_beats_nominal(&model, &w);
        }
    }

    fn known_beats_nominal(model: &crate::HalfCarModel, w: &crate::lqr::LqrWeights) {
        use crate::lqr::{augmented, design, design_with_actuator, discretise_zoh};
        let dt = 1e-3;
        let rig = ActuatorDesignModel {
            gain: 1.0,
            valve: DesignValve::First { bandwidth_hz: 30.0 },
            delay_cycles: 4,
        };
        let (ad, bd) = discretise_zoh(&model.a, &(model.b * 1000.0), dt);
        let true_model = augmented(model, w, &ad, &bd, dt, &rig);
        let n = true_model[0].nrows();
        let gain = |d: &crate::LqrDesign| {
            let mut k = DMatrix::<f64>::zeros(2, n);
            for i in 0..2 {
                for j in 0..8 {
                    k[(i, j)] = d.k[i][j] / 1000.0;
                }
                for j in 0..2 {
                    k[(i, 8 + j)] = d.k_force[i][j];
                }
                if let Some(c) = &d.compensation {
                    for (lag, kj) in c.past_commands.iter().enumerate() {
                        for a in 0..2 {
                            k[(i, 8 + rig.delay_index(a, lag + 1))] = kj[i][a];
                        }
                    }
                }
            }
            k
        };
        let nominal = design(model, w, dt, 50.0).unwrap();
        let known = design_with_actuator(model, w, dt, &rig).unwrap();
        assert_eq!(known.compensation.as_ref().unwrap().past_commands.len(), 4);
        assert!(nominal.compensation.is_none());
        for state in [0usize, 1, 4, 5] {
            let mut x0 = DMatrix::<f64>::zeros(n, 1);
            x0[(state, 0)] = if state < 4 { 0.01 } else { 0.1 };
            let (jn, jk) = (
                cost(&true_model, &gain(&nominal), &x0),
                cost(&true_model, &gain(&known), &x0),
            );
            assert!(
                jk.is_finite() && jk < jn,
                "force weight {}, state {state}: known {jk}, nominal {jn}",
                w.force
            );
        }
    }

    #[test]
    fn out_of_range_models_are_refused_naming_the_field() {
        let bad = |m: ActuatorDesignModel, field: &str| {
            let e = m.validate(1e-3).unwrap_err();
            assert!(e.starts_with(field), "{e}");
        };
        let n = ActuatorDesignModel::nominal(50.0);
        bad(ActuatorDesignModel { gain: 0.0, ..n }, "gain");
        bad(ActuatorDesignModel::nominal(600.0), "bandwidth_hz");
        bad(
            ActuatorDesignModel {
                delay_cycles: 17,
                ..n
            },
            "delay",
        );
        bad(
            ActuatorDesignModel {
                valve: DesignValve::Second {
                    natural_hz: 40.0,
                    damping_ratio: -1.0,
                },
                ..n
            },
            "damping_ratio",
        );
        assert!(n.validate(1e-3).is_ok());
    }
}
