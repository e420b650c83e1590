//! `L` cases' actuator models, command envelopes and state-feedback laws as structures of
//! arrays, for the batched study cycle: every quantity is an `[f64; L]` over the cases
//! (lanes) and every operation a plain loop over the lanes, which the compiler turns into
//! vector instructions.
//!
//! Their cycle functions are `#[inline(always)]`: the batched cycle is compiled again
//! for AVX and AVX-512 (`rt-runner`'s `offline::batch`), and a function it calls but does
//! not inline runs with the baseline's two lanes per register (measured: the comfort
//! law's update at a third of a study's time, out of line).
//!
//! These duplicate the arithmetic of [`ActuatorModel::step`], [`CommandEnvelope::apply`],
//! [`StateFeedback::update_state`], [`WeightedStateFeedback::update`] and
//! [`SkyhookPid::update`] lane by lane, in
//! the same order and without FMA, so that each lane has the bits of its scalar type (the
//! tests below hold them to that); a change to one must be made to both.

// Lane loops index several arrays in lockstep by the lane, which is the form LLVM
// vectorises; iterator zips over five arrays would only hide that.
#![allow(clippy::needless_range_loop)]

use crate::{
    ActuatorModel, CommandEnvelope, ControllerMode, ErrorSignal, SkyhookPid, StateFeedback,
    WeightedStateFeedback, WK_STATES,
};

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
    #[inline(always)]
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
    #[inline(always)]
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

/// The law of one lane of [`StateFeedbackLanes`].
// The comfort variant carries its filter (about 1 KB); a box would need a heap, which the
// ECU build does not have, and the lanes are built once per batch, never per cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FeedbackLane {
    /// Zero force, as the passive skyhook requests.
    Passive,
    /// u = −K x − K_f f ([`StateFeedback`]).
    Plain(StateFeedback),
    /// u = −K x − K_f f − K_w w with its Wk filter w ([`WeightedStateFeedback`], the
    /// comfort law), the filter at the state the law is in.
    Weighted(WeightedStateFeedback),
}

/// The Wk filter part of the comfort law over `L` lanes (zero on the other lanes).
#[derive(Clone, Copy, Debug, PartialEq)]
struct WkLanes<const L: usize> {
    /// `k_wk[axle][filter state][lane]`.
    k_wk: [[[f64; L]; WK_STATES]; 2],
    /// `a[i][j][lane]`: A_w.
    a: [[[f64; L]; WK_STATES]; WK_STATES],
    /// `b[i][lane]`: B_w.
    b: [[f64; L]; WK_STATES],
    /// `c_acc[state][lane]`: C_a.
    c_acc: [[f64; L]; 8],
    /// `d_acc_per_n[axle][lane]`: D_a.
    d_acc_per_n: [[f64; L]; 2],
    /// `w[i][lane]`: the filter state.
    w: [[f64; L]; WK_STATES],
}

/// `L` control laws that are each a [`StateFeedback`], a [`WeightedStateFeedback`] or
/// passive (zero force).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateFeedbackLanes<const L: usize> {
    /// `k[axle][state][lane]`.
    k: [[[f64; L]; 8]; 2],
    /// `k_force[axle][force][lane]`.
    k_force: [[[f64; L]; 2]; 2],
    force_limit_n: [f64; L],
    /// Each lane's [`StateFeedback::output_scale`] (1 unless a live tune lowered it).
    output_scale: [f64; L],
    /// Lanes without a law request exactly zero, as the passive skyhook does.
    passive: [bool; L],
    /// `Some` when a lane runs the comfort law; the plain lanes' filter is all zeros and
    /// their K_w w term is +0.0, which leaves u's bits as they are (u − 0.0 is u).
    wk: Option<WkLanes<L>>,
}

impl<const L: usize> StateFeedbackLanes<L> {
    /// Lane `l` runs `laws[l]`, or is passive when it is `None`.
    pub fn new(laws: &[Option<StateFeedback>; L]) -> Self {
        Self::of(&laws.map(|law| law.map_or(FeedbackLane::Passive, FeedbackLane::Plain)))
    }

    /// Lane `l` runs `laws[l]`.
    pub fn of(laws: &[FeedbackLane; L]) -> Self {
        let mut s = Self {
            k: [[[0.0; L]; 8]; 2],
            k_force: [[[0.0; L]; 2]; 2],
            force_limit_n: [0.0; L],
            output_scale: [1.0; L],
            passive: [true; L],
            wk: None,
        };
        for (l, law) in laws.iter().enumerate() {
            let f = match law {
                FeedbackLane::Passive => continue,
                FeedbackLane::Plain(f) => f,
                FeedbackLane::Weighted(w) => {
                    let wk = s.wk.get_or_insert(WkLanes {
                        k_wk: [[[0.0; L]; WK_STATES]; 2],
                        a: [[[0.0; L]; WK_STATES]; WK_STATES],
                        b: [[0.0; L]; WK_STATES],
                        c_acc: [[0.0; L]; 8],
                        d_acc_per_n: [[0.0; L]; 2],
                        w: [[0.0; L]; WK_STATES],
                    });
                    let (filter, state) = (&w.wk.filter, &w.wk);
                    for i in 0..WK_STATES {
                        for axle in 0..2 {
                            wk.k_wk[axle][i][l] = state.k_wk[axle][i];
                        }
                        for j in 0..WK_STATES {
                            wk.a[i][j][l] = filter.a[i][j];
                        }
                        wk.b[i][l] = filter.b[i];
                        wk.w[i][l] = state.w[i];
                    }
                    for j in 0..8 {
                        wk.c_acc[j][l] = filter.c_acc[j];
                    }
                    for axle in 0..2 {
                        wk.d_acc_per_n[axle][l] = filter.d_acc_per_n[axle];
                    }
                    &w.feedback
                }
            };
            for i in 0..2 {
                for j in 0..8 {
                    s.k[i][j][l] = f.k[i][j];
                }
                for j in 0..2 {
                    s.k_force[i][j][l] = f.k_force[i][j];
                }
            }
            s.force_limit_n[l] = f.force_limit_n;
            s.output_scale[l] = f.output_scale;
            s.passive[l] = false;
        }
        s
    }

    /// Each lane's law on `x[state][lane]` and `force_n[axle][lane]`: the force requests
    /// `[axle][lane]` (0.0 on a passive lane). A comfort lane's filter then advances
    /// with this sample, as [`WeightedStateFeedback::update`] does.
    #[inline(always)]
    pub fn update(&mut self, x: &[[f64; L]; 8], force_n: &[[f64; L]; 2]) -> [[f64; L]; 2] {
        let extra_n = match &self.wk {
            Some(wk) => wk.feedback_n(),
            None => [[0.0; L]; 2],
        };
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
            if self.wk.is_some() {
                for l in 0..L {
                    u[l] -= extra_n[i][l];
                }
            }
            for l in 0..L {
                // As the scalar law: u·1.0 is u, so the unscaled lanes keep their bits.
                u[l] *= self.output_scale[l];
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
        if let Some(wk) = &mut self.wk {
            wk.advance(x, force_n);
        }
        out
    }
}

impl<const L: usize> WkLanes<L> {
    /// [`crate::WkState::feedback_n`] per lane: K_w w, `[axle][lane]`.
    #[inline(always)]
    fn feedback_n(&self) -> [[f64; L]; 2] {
        let mut out = [[0.0; L]; 2];
        for (e, row) in out.iter_mut().zip(&self.k_wk) {
            for (kij, wj) in row.iter().zip(&self.w) {
                for l in 0..L {
                    e[l] += kij[l] * wj[l];
                }
            }
        }
        out
    }

    /// [`crate::WkState::advance`] per lane: a = D_a f + C_a x, and w⁺ = B_w a + A_w w
    /// where a is finite (elsewhere the lane's filter holds).
    #[inline(always)]
    fn advance(&mut self, x: &[[f64; L]; 8], force_n: &[[f64; L]; 2]) {
        let mut a = [0.0; L];
        for l in 0..L {
            a[l] = self.d_acc_per_n[0][l] * force_n[0][l] + self.d_acc_per_n[1][l] * force_n[1][l];
        }
        for (cj, xj) in self.c_acc.iter().zip(x) {
            for l in 0..L {
                a[l] += cj[l] * xj[l];
            }
        }
        let mut next = [[0.0; L]; WK_STATES];
        for (ni, (ai, bi)) in next.iter_mut().zip(self.a.iter().zip(&self.b)) {
            for l in 0..L {
                ni[l] = bi[l] * a[l];
            }
            for (aij, wj) in ai.iter().zip(&self.w) {
                for l in 0..L {
                    ni[l] += aij[l] * wj[l];
                }
            }
        }
        for (wi, ni) in self.w.iter_mut().zip(&next) {
            for l in 0..L {
                if a[l].is_finite() {
                    wi[l] = ni[l];
                }
            }
        }
    }
}

/// `L` skyhook-PID laws (the paper's), one per lane, or none on a lane (zero force): two
/// PIDs per lane on the negated suspension or body-corner velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkyhookLanes<const L: usize> {
    /// The lane runs an active skyhook-PID.
    active: [bool; L],
    /// The lane's error is the suspension velocity (`Relative`), else the body corner's.
    relative: [bool; L],
    kp: [f64; L],
    ki: [f64; L],
    kd: [f64; L],
    derivative_filter_n: [f64; L],
    anti_windup_kb: [f64; L],
    dt_s: [f64; L],
    force_limit_n: [f64; L],
    /// `integral[axle][lane]`, N.
    integral: [[f64; L]; 2],
    /// `filter_state[axle][lane]`: the derivative filter.
    filter_state: [[f64; L]; 2],
}

impl<const L: usize> SkyhookLanes<L> {
    /// Lane `l` runs `laws[l]` when it is an active skyhook-PID (both corners' PIDs as
    /// they are; one gain set and step per law, as [`SkyhookPid::new`] makes them), and
    /// requests zero otherwise.
    pub fn new(laws: &[Option<SkyhookPid>; L]) -> Self {
        let mut s = Self {
            active: [false; L],
            relative: [false; L],
            kp: [0.0; L],
            ki: [0.0; L],
            kd: [0.0; L],
            derivative_filter_n: [0.0; L],
            anti_windup_kb: [0.0; L],
            dt_s: [0.0; L],
            force_limit_n: [0.0; L],
            integral: [[0.0; L]; 2],
            filter_state: [[0.0; L]; 2],
        };
        for (l, law) in laws.iter().enumerate() {
            let Some(law) = law.filter(|c| c.mode == ControllerMode::Active) else {
                continue;
            };
            let pid = &law.corners[0];
            debug_assert_eq!(pid.gains, law.corners[1].gains);
            s.active[l] = true;
            s.relative[l] = law.error_signal == ErrorSignal::Relative;
            s.kp[l] = pid.gains.kp;
            s.ki[l] = pid.gains.ki;
            s.kd[l] = pid.gains.kd;
            s.derivative_filter_n[l] = pid.gains.derivative_filter_n;
            s.anti_windup_kb[l] = pid.gains.anti_windup_kb;
            s.dt_s[l] = pid.dt_s;
            s.force_limit_n[l] = law.force_limit_n;
            for axle in 0..2 {
                s.integral[axle][l] = law.corners[axle].integral;
                s.filter_state[axle][l] = law.corners[axle].filter_state;
            }
        }
        s
    }

    /// Whether any lane runs a skyhook-PID.
    pub fn any_active(&self) -> bool {
        self.active.iter().any(|&a| a)
    }

    /// Whether lane `lane` runs a skyhook-PID.
    pub fn is_active(&self, lane: usize) -> bool {
        self.active[lane]
    }

    /// [`SkyhookPid::update`]'s force requests on every lane from the suspension and
    /// body-corner velocities `[axle][lane]` (0.0 on a lane without the law; the
    /// output clamped, not checked for finiteness, as the scalar law's).
    #[inline(always)]
    pub fn update(
        &mut self,
        suspension_velocity_mps: &[[f64; L]; 2],
        body_corner_velocity_mps: &[[f64; L]; 2],
    ) -> [[f64; L]; 2] {
        let mut out = [[0.0; L]; 2];
        for axle in 0..2 {
            for l in 0..L {
                let v = if self.relative[l] {
                    suspension_velocity_mps[axle][l]
                } else {
                    body_corner_velocity_mps[axle][l]
                };
                let error = -v;
                let p = self.kp[l] * error;
                let d =
                    self.derivative_filter_n[l] * (self.kd[l] * error - self.filter_state[axle][l]);
                let i = self.integral[axle][l];
                let unsaturated = p + i + d;
                let output = clamp(unsaturated, -self.force_limit_n[l], self.force_limit_n[l]);
                self.filter_state[axle][l] += self.dt_s[l] * d;
                self.integral[axle][l] += self.dt_s[l]
                    * (self.ki[l] * error + self.anti_windup_kb[l] * (output - unsaturated));
                out[axle][l] = if self.active[l] { output } else { 0.0 };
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

    /// Sample `k`'s wild plant states `[state][lane]`, the finite ones scaled to metres.
    fn wild_state(k: u64) -> [[f64; L]; 8] {
        core::array::from_fn(|j| {
            core::array::from_fn(|l| match wild(k * 10 + j as u64, l) {
                v if v.is_finite() => v * 1e-4,
                v => v,
            })
        })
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

    /// Skyhook-PID lanes with different gains, limits and error signals, one in passive
    /// mode and one without the law: each lane's requests have the bits of its scalar
    /// [`SkyhookPid`] over 20 000 samples of wild velocities (saturating, non-finite).
    #[test]
    fn each_skyhook_lane_has_the_bits_of_its_scalar_law() {
        use crate::PidGains;
        let mut scalar: [Option<SkyhookPid>; L] = core::array::from_fn(|l| {
            (l != 4).then(|| {
                let gains = PidGains {
                    kp: 1200.0 * (1.0 + 0.1 * l as f64),
                    ki: 450.0 + 10.0 * l as f64,
                    kd: 500.0 - 20.0 * l as f64,
                    derivative_filter_n: 20.0 + l as f64,
                    anti_windup_kb: 0.5 + 0.5 * l as f64,
                };
                let mode = if l == 6 {
                    ControllerMode::Passive
                } else {
                    ControllerMode::Active
                };
                let signal = if l % 2 == 0 {
                    ErrorSignal::Relative
                } else {
                    ErrorSignal::Absolute
                };
                SkyhookPid::new(mode, signal, gains, 1e-3, 3000.0 + 300.0 * l as f64)
            })
        });
        let mut lanes = SkyhookLanes::new(&scalar);
        assert!(lanes.any_active() && !lanes.is_active(4) && !lanes.is_active(6));
        let mut saturated = 0;
        for k in 0..20_000 {
            // A 1.6 Hz swing of ±0.8 m/s with a little noise (the integrators wind up and
            // unwind, the limit is reached and left), a ±10 m/s kick now and then, and
            // non-finite ones only in the last 100 samples, as they poison a PID's state
            // for good (in both forms).
            let v = |i: u64, l: usize| match wild(4 * k + i, l) {
                w if k >= 19_900 => w,
                w if !w.is_finite() => 0.3,
                w if k % 997 == 0 => w.clamp(-1e4, 1e4) * 1e-3,
                w => {
                    0.8 * (0.01 * k as f64 + (l + 2 * i as usize) as f64).sin()
                        + w.clamp(-1e4, 1e4) * 1e-6
                }
            };
            let susp: [[f64; L]; 2] = [0, 1].map(|i| core::array::from_fn(|l| v(i, l)));
            let corner: [[f64; L]; 2] = [0, 1].map(|i| core::array::from_fn(|l| v(2 + i, l)));
            let out = lanes.update(&susp, &corner);
            for l in 0..L {
                let want = match &mut scalar[l] {
                    Some(law) => {
                        let sensors = crate::SuspensionSensors {
                            suspension_velocity_mps: [susp[0][l], susp[1][l]],
                            body_corner_velocity_mps: [corner[0][l], corner[1][l]],
                            ..Default::default()
                        };
                        law.update(&sensors).force_request_n
                    }
                    None => [0.0; 2],
                };
                for i in 0..2 {
                    assert_eq!(out[i][l].to_bits(), want[i].to_bits(), "cycle {k} lane {l}");
                    saturated += usize::from(out[i][l].abs() >= 3000.0);
                }
            }
        }
        // Both sides of the limit: of the six active lanes' 240 000 requests, between
        // a tenth and nine tenths saturated.
        assert!(
            (24_000..216_000).contains(&saturated),
            "{saturated} saturated requests"
        );
    }

    /// Lanes 0, 3 and 6 run the comfort law (each its own filter and K_w, one started
    /// away from rest), lane 5 is passive, the rest plain: every lane's requests have the
    /// bits of its scalar law over 5 000 samples of wild inputs, whose non-finite values
    /// make the filters hold.
    #[test]
    fn each_comfort_lane_has_the_bits_of_its_weighted_law() {
        use crate::WkFilter;
        let plain = |l: usize| {
            let k = core::array::from_fn(|i| {
                core::array::from_fn(|j| 800.0 * (j as f64 - 3.0) * (1.0 + 0.07 * (i + l) as f64))
            });
            StateFeedback::new(k, [[0.02, -0.1 * l as f64], [0.2, 0.01]], 4500.0)
        };
        let mut scalar: [FeedbackLane; L] = core::array::from_fn(|l| match l {
            5 => FeedbackLane::Passive,
            0 | 3 | 6 => {
                let s = 1.0 + 0.05 * l as f64;
                let filter = WkFilter {
                    // Stable: diagonal 0.9, off-diagonal ±0.01 (spectral radius < 1).
                    a: core::array::from_fn(|i| {
                        core::array::from_fn(|j| {
                            if i == j {
                                0.9
                            } else {
                                0.01 * (i as f64 - j as f64) * s
                            }
                        })
                    }),
                    b: core::array::from_fn(|i| 0.1 * (i + 1) as f64 * s),
                    c_acc: core::array::from_fn(|j| (j as f64 - 4.0) * 0.3 * s),
                    d_acc_per_n: [1e-3 * s, -7e-4],
                };
                let k_wk = [0, 1]
                    .map(|i| core::array::from_fn(|j| 50.0 * (j as f64 - 2.0 * i as f64) * s));
                let mut law = WeightedStateFeedback::new(plain(l), filter, k_wk);
                if l == 6 {
                    law.wk.w = core::array::from_fn(|i| 0.01 * i as f64);
                }
                FeedbackLane::Weighted(law)
            }
            _ => FeedbackLane::Plain(plain(l)),
        });
        let mut lanes = StateFeedbackLanes::of(&scalar);
        let mut held = 0;
        for k in 0..5_000 {
            let x = wild_state(k);
            let f: [[f64; L]; 2] =
                [0, 1].map(|i| core::array::from_fn(|l| wild(k * 10 + 8 + i, l) * 1e-2));
            let out = lanes.update(&x, &f);
            for l in 0..L {
                let xl: [f64; 8] = core::array::from_fn(|j| x[j][l]);
                let fl = [f[0][l], f[1][l]];
                let want = match &mut scalar[l] {
                    FeedbackLane::Passive => [0.0; 2],
                    FeedbackLane::Plain(law) => law.update_state(&xl, &fl).force_request_n,
                    FeedbackLane::Weighted(law) => {
                        let before = law.wk.w;
                        let r = law.wk.update(&law.feedback, &xl, &fl).force_request_n;
                        held += usize::from(law.wk.w == before);
                        r
                    }
                };
                for i in 0..2 {
                    assert_eq!(out[i][l].to_bits(), want[i].to_bits(), "cycle {k} lane {l}");
                }
            }
        }
        // The wild inputs exercise both branches of the filter: held and advanced.
        assert!(held > 100 && held < 3 * 5_000 - 100, "{held} held samples");
        for l in [0, 3, 6] {
            let FeedbackLane::Weighted(law) = &scalar[l] else {
                unreachable!()
            };
            assert!(law.wk.w.iter().all(|v| v.is_finite()) && law.wk.w.iter().any(|&v| v != 0.0));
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
        let mut lanes = StateFeedbackLanes::new(&laws);
        for k in 0..5_000 {
            let x = wild_state(k);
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
