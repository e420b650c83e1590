//! `L` cases' actuator models, command envelopes and state-feedback laws as structures of
//! arrays, for the batched study cycle: every quantity is an `[f64; L]` over the cases
//! (lanes) and every operation a plain loop over the lanes, which the compiler turns into
//! vector instructions.
//!
//! These duplicate the arithmetic of [`ActuatorModel::step`], [`CommandEnvelope::apply`]
//! and [`StateFeedback::update_state`] lane by lane, in the same order and without FMA,
//! so that each lane has the bits of its scalar type (the tests below hold them to
//! that); a change to one must be made to both.

// Lane loops index several arrays in lockstep by the lane, which is the form LLVM
// vectorises; iterator zips over five arrays would only hide that.
#![allow(clippy::needless_range_loop)]

use crate::{ActuatorModel, CommandEnvelope, StateFeedback};

/// `f64::clamp` as core writes it (two compares, no NaN special case), so a lane
/// clamps to the same bits; without its `min <= max` assertion, which the lanes'
/// constructors inherit from the scalar types they copy.
#[inline(always)]
fn clamp(x: f64, min: f64, max: f64) -> f64 {
    let mut x = x;
    if x < min {
        x = min;
    }
    if x > max {
        x = max;
    }
    x
}

/// `L` [`ActuatorModel`]s (first-order lag, saturation, rate limit), one per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorLanes<const L: usize> {
    lag_coeff: [f64; L],
    max_force_n: [f64; L],
    max_step_n: [f64; L],
    lag_state_n: [f64; L],
    force_n: [f64; L],
}

impl<const L: usize> ActuatorLanes<L> {
    /// The lanes of `models`, in their current state.
    pub fn new(models: &[ActuatorModel; L]) -> Self {
        Self {
            lag_coeff: models.map(|m| m.lag_coeff),
            max_force_n: models.map(|m| m.limits.max_force_n),
            max_step_n: models.map(|m| m.max_step_n),
            lag_state_n: models.map(|m| m.lag_state_n),
            force_n: models.map(|m| m.force_n),
        }
    }

    /// [`ActuatorModel::step`] on every lane: `command_n[l]` held on lane `l`; the new
    /// output forces.
    #[inline]
    pub fn step(&mut self, command_n: &[f64; L]) -> [f64; L] {
        for l in 0..L {
            self.lag_state_n[l] += self.lag_coeff[l] * (command_n[l] - self.lag_state_n[l]);
            let saturated = clamp(
                self.lag_state_n[l],
                -self.max_force_n[l],
                self.max_force_n[l],
            );
            self.force_n[l] += clamp(
                saturated - self.force_n[l],
                -self.max_step_n[l],
                self.max_step_n[l],
            );
        }
        self.force_n
    }
}

/// `L` [`CommandEnvelope`]s, one per lane (the commands only: a study keeps no flags).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvelopeLanes<const L: usize> {
    max_force_n: [f64; L],
    max_step_n: [f64; L],
    last_n: [[f64; L]; 2],
}

impl<const L: usize> EnvelopeLanes<L> {
    /// The lanes of `envelopes`, in their current state.
    pub fn new(envelopes: &[CommandEnvelope; L]) -> Self {
        Self {
            max_force_n: envelopes.map(|e| e.max_force_n),
            max_step_n: envelopes.map(|e| e.max_step_n),
            last_n: [0, 1].map(|i| envelopes.map(|e| e.last_n[i])),
        }
    }

    /// [`CommandEnvelope::apply`] on every lane: `request_n[axle][lane]`; the commands in
    /// the same layout.
    #[inline]
    pub fn apply(&mut self, request_n: &[[f64; L]; 2]) -> [[f64; L]; 2] {
        for (last, request) in self.last_n.iter_mut().zip(request_n) {
            for l in 0..L {
                let r = if request[l].is_finite() {
                    request[l]
                } else {
                    0.0
                };
                let (max_force_n, max_step_n) = (self.max_force_n[l], self.max_step_n[l]);
                let clipped = clamp(r, -max_force_n, max_force_n);
                let limited = clamp(clipped - last[l], -max_step_n, max_step_n);
                last[l] = clamp(last[l] + limited, -max_force_n, max_force_n);
            }
        }
        self.last_n
    }
}

/// `L` control laws that are each either a [`StateFeedback`] or passive (zero force).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateFeedbackLanes<const L: usize> {
    /// `k[axle][state][lane]`.
    k: [[[f64; L]; 8]; 2],
    /// `k_force[axle][force][lane]`.
    k_force: [[[f64; L]; 2]; 2],
    force_limit_n: [f64; L],
    /// Lanes without a law request exactly zero, as the passive skyhook does.
    passive: [bool; L],
}

impl<const L: usize> StateFeedbackLanes<L> {
    /// Lane `l` runs `laws[l]`, or is passive when it is `None`.
    pub fn new(laws: &[Option<StateFeedback>; L]) -> Self {
        let mut s = Self {
            k: [[[0.0; L]; 8]; 2],
            k_force: [[[0.0; L]; 2]; 2],
            force_limit_n: [0.0; L],
            passive: [true; L],
        };
        for (l, law) in laws.iter().enumerate() {
            if let Some(f) = law {
                for i in 0..2 {
                    for j in 0..8 {
                        s.k[i][j][l] = f.k[i][j];
                    }
                    for j in 0..2 {
                        s.k_force[i][j][l] = f.k_force[i][j];
                    }
                }
                s.force_limit_n[l] = f.force_limit_n;
                s.passive[l] = false;
            }
        }
        s
    }

    /// [`StateFeedback::update_state`]'s force requests on every lane (0.0 on a passive
    /// lane): `x[state][lane]`, `force_n[axle][lane]`; the requests `[axle][lane]`.
    #[inline]
    pub fn update(&self, x: &[[f64; L]; 8], force_n: &[[f64; L]; 2]) -> [[f64; L]; 2] {
        let mut out = [[0.0; L]; 2];
        for i in 0..2 {
            let mut u = [0.0f64; L];
            for (kj, xj) in self.k[i].iter().zip(x) {
                for l in 0..L {
                    u[l] -= kj[l] * xj[l];
                }
            }
            for (kj, fj) in self.k_force[i].iter().zip(force_n) {
                for l in 0..L {
                    u[l] -= kj[l] * fj[l];
                }
            }
            for l in 0..L {
                let sat = clamp(u[l], -self.force_limit_n[l], self.force_limit_n[l]);
                out[i][l] = if self.passive[l] || !sat.is_finite() {
                    0.0
                } else {
                    sat
                };
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ActuatorLimits;

    const L: usize = 8;

    /// Wild inputs: huge, tiny, of both signs, ±∞ and NaN, different per lane.
    fn wild(k: u64, l: usize) -> f64 {
        let mut x = (k + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (l as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03);
        x ^= x >> 29;
        match x % 11 {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => f64::NEG_INFINITY,
            3 => -1e9,
            4 => 0.0,
            5 => -0.0,
            _ => ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 20_000.0,
        }
    }

    fn limits(l: usize) -> ActuatorLimits {
        ActuatorLimits {
            max_force_n: 3000.0 + 500.0 * l as f64,
            max_slew_n_per_s: 50_000.0 * (1 + l) as f64,
            bandwidth_hz: 20.0 + 5.0 * l as f64,
        }
    }

    #[test]
    fn each_actuator_lane_has_the_bits_of_its_scalar_model() {
        let mut scalar: [ActuatorModel; L] =
            core::array::from_fn(|l| ActuatorModel::new(limits(l), 1e-3));
        let mut lanes = ActuatorLanes::new(&scalar);
        for k in 0..20_000 {
            let cmd: [f64; L] = core::array::from_fn(|l| wild(k, l));
            let out = lanes.step(&cmd);
            for l in 0..L {
                let want = scalar[l].step(cmd[l]);
                assert_eq!(out[l].to_bits(), want.to_bits(), "cycle {k} lane {l}");
            }
        }
    }

    #[test]
    fn each_envelope_lane_has_the_bits_of_its_scalar_envelope() {
        let mut scalar: [CommandEnvelope; L] = core::array::from_fn(|l| {
            CommandEnvelope::new(limits(l).max_force_n, limits(l).max_slew_n_per_s, 1e-3).unwrap()
        });
        let mut lanes = EnvelopeLanes::new(&scalar);
        for k in 0..20_000 {
            let req: [[f64; L]; 2] = [0, 1].map(|i| core::array::from_fn(|l| wild(2 * k + i, l)));
            let out = lanes.apply(&req);
            for l in 0..L {
                let (want, _) = scalar[l].apply([req[0][l], req[1][l]]);
                for i in 0..2 {
                    assert_eq!(out[i][l].to_bits(), want[i].to_bits(), "cycle {k} lane {l}");
                }
            }
        }
    }

    #[test]
    fn each_law_lane_has_the_bits_of_its_state_feedback_or_is_passive_zero() {
        let laws: [Option<StateFeedback>; L] = core::array::from_fn(|l| {
            (l != 3).then(|| {
                let k = core::array::from_fn(|i| {
                    core::array::from_fn(|j| {
                        1000.0 * (j as f64 - 3.5) * (1.0 + 0.1 * (i + l) as f64)
                    })
                });
                let kf = [[0.01 * l as f64, -0.2], [0.3, 0.02 * l as f64]];
                StateFeedback::new(k, kf, 4000.0 + 100.0 * l as f64)
            })
        });
        let lanes = StateFeedbackLanes::new(&laws);
        for k in 0..5_000 {
            let x: [[f64; L]; 8] = core::array::from_fn(|j| {
                core::array::from_fn(|l| match wild(k * 10 + j as u64, l) {
                    v if v.is_finite() => v * 1e-4,
                    v => v,
                })
            });
            let f: [[f64; L]; 2] =
                [0, 1].map(|i| core::array::from_fn(|l| wild(k * 10 + 8 + i, l)));
            let out = lanes.update(&x, &f);
            for l in 0..L {
                let want = match &laws[l] {
                    Some(law) => {
                        law.update_state(&core::array::from_fn(|j| x[j][l]), &[f[0][l], f[1][l]])
                            .force_request_n
                    }
                    None => [0.0; 2],
                };
                for i in 0..2 {
                    assert_eq!(out[i][l].to_bits(), want[i].to_bits(), "cycle {k} lane {l}");
                }
            }
        }
    }
}
