//! Full-state feedback u = −K x (the LQR law; the gain is designed offline) and
//! [`ControlLaw`], the one controller type the bench runs.

use crate::compensation::CompensatedStateFeedback;
use crate::observer::ObservedStateFeedback;
use crate::pid::PidTerms;
use crate::skyhook::{ControllerOutput, SkyhookPid, SuspensionSensors};

/// u = −K x on the 8-state half-car x = [xc, φ, x1, x2, ẋc, φ̇, ẋ1, ẋ2], saturated at
/// the force limit. No state, no heap: one 2×8 product per sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateFeedback {
    pub(crate) k: [[f64; 8]; 2],
    pub(crate) k_force: [[f64; 2]; 2],
    pub(crate) force_limit_n: f64,
    /// 0–1 multiplier on u before the saturation (`live.output_scale`); 1 at start.
    pub(crate) output_scale: f64,
}

impl StateFeedback {
    /// A state-feedback law with gain `k` (rows [front, rear], N per state unit) and
    /// `k_force` on the measured actuator forces (N/N; zero for a design on the plant
    /// alone): u = −K x − K_f f.
    pub fn new(k: [[f64; 8]; 2], k_force: [[f64; 2]; 2], force_limit_n: f64) -> Self {
        Self {
            k,
            k_force,
            force_limit_n,
            output_scale: 1.0,
        }
    }

    /// Scales the law's output by `scale` (0 to 1) from the next sample on. The law has
    /// no state, so there is nothing to make bumpless: the request moves by (Δscale)·u at
    /// once, which the command envelope's slew limit then spreads out. At 1 the output is
    /// bit for bit the unscaled law's (u·1.0 is u).
    ///
    /// # Errors
    /// [`crate::LimitError`] for a scale outside 0–1 (or NaN): nothing changes.
    pub fn set_output_scale(&mut self, scale: f64) -> Result<(), crate::LimitError> {
        if !(0.0..=1.0).contains(&scale) {
            return Err(crate::LimitError {
                field: "output_scale",
                value: scale,
                expected: "0 to 1",
            });
        }
        self.output_scale = scale;
        Ok(())
    }

    /// The output scale in use.
    pub fn output_scale(&self) -> f64 {
        self.output_scale
    }

    /// The gain.
    pub fn gain(&self) -> &[[f64; 8]; 2] {
        &self.k
    }

    /// One sample on the true plant state.
    #[inline]
    pub fn update(&self, s: &SuspensionSensors) -> ControllerOutput {
        self.update_state(&s.state, &s.actuator_force_n)
    }

    /// One sample on a given state `x` (e.g. an observer's estimate) and measured forces.
    #[inline]
    pub fn update_state(&self, x: &[f64; 8], force_n: &[f64; 2]) -> ControllerOutput {
        self.update_state_plus(x, force_n, &[0.0; 2])
    }

    /// u = −K x − K_f f − `extra_n` (the comfort law's −K_w w), saturated. With
    /// `extra_n` zero this is bit for bit [`Self::update_state`]: u − 0.0 is u.
    #[inline]
    pub(crate) fn update_state_plus(
        &self,
        x: &[f64; 8],
        force_n: &[f64; 2],
        extra_n: &[f64; 2],
    ) -> ControllerOutput {
        let mut out = ControllerOutput::default();
        for (i, row) in self.k.iter().enumerate() {
            let mut u = 0.0;
            for (kij, xj) in row.iter().zip(x.iter()) {
                u -= kij * xj;
            }
            for (kij, fj) in self.k_force[i].iter().zip(force_n.iter()) {
                u -= kij * fj;
            }
            u -= extra_n[i];
            u *= self.output_scale;
            let sat = u.clamp(-self.force_limit_n, self.force_limit_n);
            out.force_request_n[i] = if sat.is_finite() { sat } else { 0.0 };
            out.terms[i] = PidTerms {
                p: u,
                unsaturated: u,
                output: out.force_request_n[i],
                ..PidTerms::default()
            };
        }
        out
    }
}

/// Number of states of the comfort law's Wk filter (Annex A's four biquads, two each).
pub const WK_STATES: usize = 8;

/// The discrete ISO 2631-1 Wk filter the comfort law runs (designed offline by
/// `plant::lqr`, in state space: w⁺ = A w + B a), and what drives it: the body (CG)
/// acceleration a = C_a x + D_a f from the state and the measured forces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WkFilter {
    /// A_w.
    pub a: [[f64; WK_STATES]; WK_STATES],
    /// B_w, filter-state units per m/s².
    pub b: [f64; WK_STATES],
    /// C_a, m/s² per unit of each plant state.
    pub c_acc: [f64; 8],
    /// D_a, m/s² per N of each actuator force [front, rear].
    pub d_acc_per_n: [f64; 2],
}

/// The Wk filter state of the comfort law and its gain: what the comfort law adds to a
/// state feedback, on the true state or on an observer's estimate. Fixed arrays, no heap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WkState {
    pub(crate) filter: WkFilter,
    pub(crate) k_wk: [[f64; WK_STATES]; 2],
    pub(crate) w: [f64; WK_STATES],
}

impl WkState {
    /// The filter at rest with K_w (rows [front, rear], N per filter-state unit).
    pub fn new(filter: WkFilter, k_wk: [[f64; WK_STATES]; 2]) -> Self {
        Self {
            filter,
            k_wk,
            w: [0.0; WK_STATES],
        }
    }

    /// The filter state w (m/s²-scaled delay registers).
    pub fn state(&self) -> &[f64; WK_STATES] {
        &self.w
    }

    /// K_w w, N [front, rear]: the command's filter term at this sample.
    #[inline]
    pub fn feedback_n(&self) -> [f64; 2] {
        let mut out = [0.0; 2];
        for (e, row) in out.iter_mut().zip(&self.k_wk) {
            for (kij, wj) in row.iter().zip(&self.w) {
                *e += kij * wj;
            }
        }
        out
    }

    /// Advances w with this sample's body acceleration a = C_a x + D_a f.
    #[inline]
    pub fn advance(&mut self, x: &[f64; 8], force_n: &[f64; 2]) {
        let f = &self.filter;
        let mut a = f.d_acc_per_n[0] * force_n[0] + f.d_acc_per_n[1] * force_n[1];
        for (cj, xj) in f.c_acc.iter().zip(x) {
            a += cj * xj;
        }
        // A non-finite sample must not poison the filter for the rest of the run: the
        // filter holds its state for this sample (the command was already made safe).
        if a.is_finite() {
            let mut next = [0.0; WK_STATES];
            for (ni, (ai, bi)) in next.iter_mut().zip(f.a.iter().zip(&f.b)) {
                let mut v = bi * a;
                for (aij, wj) in ai.iter().zip(&self.w) {
                    v += aij * wj;
                }
                *ni = v;
            }
            self.w = next;
        }
    }

    /// One sample of `feedback` with the filter term: the command from this sample's w
    /// (the design's w_k, which has not yet seen a_k), then w advanced with a_k.
    #[inline]
    pub fn update(
        &mut self,
        feedback: &StateFeedback,
        x: &[f64; 8],
        force_n: &[f64; 2],
    ) -> ControllerOutput {
        let out = feedback.update_state_plus(x, force_n, &self.feedback_n());
        self.advance(x, force_n);
        out
    }

    /// Back to a filter at rest.
    pub fn reset(&mut self) {
        self.w = [0.0; WK_STATES];
    }
}

/// The frequency-weighted ("comfort") LQR law: u = −K x − K_f f − K_w w, with w the
/// state of the Wk filter on the body acceleration, kept here and advanced once per
/// sample. Fixed arrays, no heap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WeightedStateFeedback {
    pub(crate) feedback: StateFeedback,
    pub(crate) wk: WkState,
}

impl WeightedStateFeedback {
    /// The law with gains `feedback` (K, K_f), the filter and K_w (rows [front, rear], N
    /// per filter-state unit), starting from a filter at rest.
    pub fn new(feedback: StateFeedback, filter: WkFilter, k_wk: [[f64; WK_STATES]; 2]) -> Self {
        Self {
            feedback,
            wk: WkState::new(filter, k_wk),
        }
    }

    /// The filter state w (m/s²-scaled delay registers).
    pub fn filter_state(&self) -> &[f64; WK_STATES] {
        self.wk.state()
    }

    /// One sample on the true plant state.
    #[inline]
    pub fn update(&mut self, s: &SuspensionSensors) -> ControllerOutput {
        self.wk
            .update(&self.feedback, &s.state, &s.actuator_force_n)
    }

    /// Back to a filter at rest.
    pub fn reset(&mut self) {
        self.wk.reset();
    }
}

/// What `--live-tune` may change on a running law ([`ControlLaw::retune`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LawTuning {
    /// Skyhook-PID Kp, N/(m/s).
    pub kp: f64,
    /// Skyhook-PID Ki, N/m.
    pub ki: f64,
    /// Skyhook-PID Kd, N·s²/m.
    pub kd: f64,
    /// 0–1 scale on a state-feedback law's output.
    pub output_scale: f64,
}

/// The control law a bench runs: the paper's skyhook-PID or full-state feedback.
// The LQG variant carries its observer's matrices (about 2 KB). Boxing it would need a heap,
// which the ECU build does not have; the law is built once per run and never moved per cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ControlLaw {
    /// Two SISO skyhook-PID loops (also the passive mode).
    SkyhookPid(SkyhookPid),
    /// u = −K x.
    StateFeedback(StateFeedback),
    /// u = −K x − K_f f − K_w w, w the Wk filter on the body acceleration (the comfort
    /// LQR).
    WeightedStateFeedback(WeightedStateFeedback),
    /// u = −K x̂, x̂ from a steady-state Kalman observer on the car's sensors (LQG).
    ObservedStateFeedback(ObservedStateFeedback),
    /// The LQR or LQG law designed on an identified actuator with delay or a
    /// second-order valve (its past commands and the valve rate in the law).
    Compensated(CompensatedStateFeedback),
}

impl ControlLaw {
    /// One sample.
    #[inline]
    pub fn update(&mut self, s: &SuspensionSensors) -> ControllerOutput {
        match self {
            ControlLaw::SkyhookPid(c) => c.update(s),
            ControlLaw::StateFeedback(c) => c.update(s),
            ControlLaw::WeightedStateFeedback(c) => c.update(s),
            ControlLaw::ObservedStateFeedback(c) => c.update(s),
            ControlLaw::Compensated(c) => c.update(s),
        }
    }

    /// Applies what `--live-tune` may change at a cycle boundary: the skyhook-PID's
    /// Kp, Ki, Kd (bumpless, [`SkyhookPid::set_gains`]; N and Kb kept) or the state
    /// feedback's output scale ([`StateFeedback::set_output_scale`]). The values that do
    /// not belong to this law are ignored; unchanged gains are not touched.
    ///
    /// # Errors
    /// [`crate::LimitError`] from the setter: nothing changes.
    pub fn retune(&mut self, t: &LawTuning) -> Result<(), crate::LimitError> {
        match self {
            ControlLaw::SkyhookPid(c) => {
                let g = *c.gains();
                if (g.kp, g.ki, g.kd) == (t.kp, t.ki, t.kd) {
                    return Ok(());
                }
                c.set_gains(crate::PidGains {
                    kp: t.kp,
                    ki: t.ki,
                    kd: t.kd,
                    ..g
                })
            }
            ControlLaw::StateFeedback(c) => c.set_output_scale(t.output_scale),
            ControlLaw::WeightedStateFeedback(c) => c.feedback.set_output_scale(t.output_scale),
            ControlLaw::ObservedStateFeedback(c) => c.feedback.set_output_scale(t.output_scale),
            ControlLaw::Compensated(c) => c.feedback.set_output_scale(t.output_scale),
        }
    }

    /// Clears any internal state.
    pub fn reset(&mut self) {
        match self {
            ControlLaw::SkyhookPid(c) => c.reset(),
            ControlLaw::ObservedStateFeedback(c) => c.reset(),
            ControlLaw::WeightedStateFeedback(c) => c.reset(),
            ControlLaw::Compensated(c) => c.reset(),
            ControlLaw::StateFeedback(_) => {}
        }
    }
}

impl From<SkyhookPid> for ControlLaw {
    fn from(c: SkyhookPid) -> Self {
        ControlLaw::SkyhookPid(c)
    }
}

impl From<CompensatedStateFeedback> for ControlLaw {
    fn from(c: CompensatedStateFeedback) -> Self {
        ControlLaw::Compensated(c)
    }
}

impl From<ObservedStateFeedback> for ControlLaw {
    fn from(c: ObservedStateFeedback) -> Self {
        ControlLaw::ObservedStateFeedback(c)
    }
}

impl From<WeightedStateFeedback> for ControlLaw {
    fn from(c: WeightedStateFeedback) -> Self {
        ControlLaw::WeightedStateFeedback(c)
    }
}

impl From<StateFeedback> for ControlLaw {
    fn from(c: StateFeedback) -> Self {
        ControlLaw::StateFeedback(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retune_changes_the_laws_own_values_only() {
        let g = crate::PidGains::PAPER;
        let sky = SkyhookPid::new(
            crate::ControllerMode::Active,
            crate::ErrorSignal::Relative,
            g,
            1e-3,
            5_000.0,
        );
        let mut law = ControlLaw::from(sky);
        let t = LawTuning {
            kp: 900.0,
            ki: g.ki,
            kd: g.kd,
            output_scale: 0.5,
        };
        law.retune(&t).unwrap();
        let ControlLaw::SkyhookPid(c) = &law else {
            unreachable!()
        };
        assert_eq!(
            (c.gains().kp, c.gains().derivative_filter_n),
            (900.0, g.derivative_filter_n)
        );
        let bad = LawTuning { kd: -1.0, ..t };
        assert!(law.retune(&bad).is_err());
        let mut sf = ControlLaw::from(StateFeedback::new([[1.0; 8]; 2], [[0.0; 2]; 2], 5_000.0));
        sf.retune(&t).unwrap();
        let ControlLaw::StateFeedback(c) = &sf else {
            unreachable!()
        };
        assert_eq!(c.output_scale(), 0.5);
        assert!(sf
            .retune(&LawTuning {
                output_scale: 2.0,
                ..t
            })
            .is_err());
    }

    #[test]
    fn the_output_scale_multiplies_the_request_and_refuses_outside_0_to_1() {
        let mut law = StateFeedback::new([[100.0; 8]; 2], [[0.0; 2]; 2], 5_000.0);
        let x = [0.01, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0];
        let full = law.update_state(&x, &[0.0; 2]).force_request_n;
        assert!(full[0] != 0.0);
        law.set_output_scale(0.25).unwrap();
        let quarter = law.update_state(&x, &[0.0; 2]).force_request_n;
        assert_eq!(quarter[0], full[0] * 0.25);
        for bad in [-0.1, 1.01, f64::NAN] {
            assert!(law.set_output_scale(bad).is_err(), "{bad}");
        }
        assert_eq!(law.output_scale(), 0.25, "a refusal changes nothing");
        law.set_output_scale(1.0).unwrap();
        assert_eq!(law.update_state(&x, &[0.0; 2]).force_request_n, full);
    }

    #[test]
    fn is_minus_k_x_and_saturates() {
        let mut k = [[0.0; 8]; 2];
        k[0][4] = 1000.0;
        k[1][1] = -2000.0;
        let c = StateFeedback::new(k, [[0.0; 2]; 2], 5000.0);
        let mut s = SuspensionSensors::default();
        s.state[4] = 0.5;
        s.state[1] = 0.1;
        assert_eq!(c.update(&s).force_request_n, [-500.0, 200.0]);
        s.state[4] = 100.0;
        assert_eq!(c.update(&s).force_request_n[0], -5000.0);
        s.state[4] = f64::NAN;
        assert_eq!(c.update(&s).force_request_n[0], 0.0);
    }

    /// A one-state toy filter w⁺ = 0.5 w + a with a = 2 x₀ + 0.001 f₀, K_w = [10, −20].
    fn toy_weighted() -> WeightedStateFeedback {
        let mut k = [[0.0; 8]; 2];
        k[0][0] = 100.0;
        let mut filter = WkFilter {
            a: [[0.0; WK_STATES]; WK_STATES],
            b: [0.0; WK_STATES],
            c_acc: [0.0; 8],
            d_acc_per_n: [0.001, 0.0],
        };
        filter.a[0][0] = 0.5;
        filter.b[0] = 1.0;
        filter.c_acc[0] = 2.0;
        let mut k_wk = [[0.0; WK_STATES]; 2];
        k_wk[0][0] = 10.0;
        k_wk[1][0] = -20.0;
        WeightedStateFeedback::new(StateFeedback::new(k, [[0.0; 2]; 2], 5000.0), filter, k_wk)
    }

    #[test]
    fn the_weighted_law_feeds_back_the_filter_state_it_advances() {
        let mut c = toy_weighted();
        let mut s = SuspensionSensors::default();
        s.state[0] = 1.0;
        s.actuator_force_n = [1000.0, 0.0];
        // Sample 0: w = 0, so u = −K x only; then w = 0.5·0 + (2·1 + 0.001·1000) = 3.
        assert_eq!(c.update(&s).force_request_n, [-100.0, 0.0]);
        assert_eq!(c.filter_state()[0], 3.0);
        // Sample 1: u = −100 − 10·3 and +20·3; then w = 1.5 + 3.
        assert_eq!(c.update(&s).force_request_n, [-130.0, 60.0]);
        assert_eq!(c.filter_state()[0], 4.5);
        // A non-finite acceleration holds the filter; reset clears it.
        s.state[0] = f64::NAN;
        assert_eq!(c.update(&s).force_request_n, [0.0, 0.0]);
        assert_eq!(c.filter_state()[0], 4.5);
        let mut law = ControlLaw::from(c);
        law.reset();
        let ControlLaw::WeightedStateFeedback(c) = law else {
            unreachable!()
        };
        assert_eq!(c.filter_state(), &[0.0; WK_STATES]);
    }

    #[test]
    fn a_zero_filter_gain_is_the_plain_law_bit_for_bit() {
        let mut k = [[0.0; 8]; 2];
        k[0] = [1.1e4, -3.3e3, 7.7e2, 1.9e1, 2.3e3, -4.1e2, 5.5e1, -6.7];
        k[1] = [-2.2e4, 3.1e3, -7.1e2, 1.3e1, -2.9e3, 4.7e2, -5.3e1, 6.1];
        let plain = StateFeedback::new(k, [[0.37, -0.01], [0.02, 0.41]], 5000.0);
        let mut c = toy_weighted();
        c.feedback = plain;
        c.wk.k_wk = [[0.0; WK_STATES]; 2];
        let mut s = SuspensionSensors::default();
        for i in 0..50 {
            let t = i as f64 * 0.37;
            s.state = core::array::from_fn(|j| (t + j as f64).sin() * 1e-2);
            s.actuator_force_n = [t.cos() * 900.0, -t.sin() * 700.0];
            let (a, b) = (plain.update(&s), c.update(&s));
            assert_eq!(a.force_request_n, b.force_request_n);
        }
    }
}
