//! Delay and gain margins of a designed loop, in discrete time (issue 25, item 3).
//!
//! The loop is broken at the actuator command: every law the runner runs, together with
//! the car and the actuator as the runner models them, is a linear system
//!
//! s⁺ = A s + B v,  c = C s,
//!
//! with s the car (ZOH at dt), the applied actuator forces (the first-order lag at
//! `[actuator] bandwidth_hz`, unit gain, f⁺ = (1 − α) f + α v with α = 1 − e^(−dt/τ)) and
//! the law's own states (Wk filter, observer, PID integrator and derivative filter), c the
//! law's command and v what reaches the lag. The nominal loop is v = c: the bench reads
//! (z_k, f_k), the law computes c_k, and the actuator applies f_{k+1} = lag(c_k) while the
//! plant steps with f_k, so the command already takes the one cycle of transport delay the
//! designs assume, and C has no feedthrough. A margin perturbs that nominal loop:
//! v_k = g · c_{k−d}, with d extra cycles of delay (a shift register of d commands per
//! corner, 2d more states) and a gain g on both corners' force.
//!
//! * **Delay margin**: the smallest d (cycles, and d·dt in ms) at which the spectral
//!   radius ρ of the perturbed loop reaches 1, scanning d = 0, 1, …, `max_delay_cycles`.
//!   The loop is stable at d − 1 and not at d, so the continuous-delay margin lies in
//!   (d − 1, d] cycles: the report is the integer d, the first delay that is unstable
//!   (no fractional refinement).
//! * **Gain margins**: the factors k_low < 1 < k_high at which ρ(g) at d = 0 first reaches
//!   1 going down from 1 and up from 1. A geometric grid of [`GAIN_GRID_STEPS`] points per
//!   side from 1 to `gain_cap` (and to 1/`gain_cap`) finds the first unstable point, then
//!   bisection narrows it to a relative [`GAIN_TOLERANCE`]; the reported factor is the
//!   unstable end of the final bracket. `None` when the loop stays stable to the cap. A
//!   window of instability narrower than a grid step could be missed; the margins of a
//!   designed loop are far wider than that.
//!
//! ρ ≥ 1 + [`SPECTRAL_MARGIN`] counts as unstable. The margin is for neutral modes: the
//! skyhook-PID on the relative velocity integrates the suspension velocity, whose integral
//! is the suspension deflection, so I + ki·deflection is (to rounding, 1e-12 here) constant
//! whatever the force: an eigenvalue at 1 that no delay or gain moves and that does not
//! grow. The eigenvalues are
//! nalgebra's (real Schur form); [`BrokenLoop::closed_loop`] is the matrix they come from,
//! so a test can confirm a margin by iterating it, independently of the eigen-solver.
//! Linear models only: saturation, the slew limit, anti-windup and noise are left out.

use core::fmt;

use nalgebra::DMatrix;

use crate::actuator_design::ActuatorDesignModel;
use crate::kalman::{lqg_closed_loop, ObserverDesign, STATES as OBSERVER_STATES};
use crate::lqr::{discretise_zoh, spectral_radius, LqrDesign, WK_STATES};
use crate::model::{idx, HalfCarModel};

/// How far above 1 the spectral radius may be before a loop counts as unstable: a
/// growth of e over 1e9 cycles (11.6 days at 1 kHz), far below anything a run shows, and
/// far above the 1e-12 of a neutral mode's computed eigenvalue (module doc).
pub const SPECTRAL_MARGIN: f64 = 1e-9;

/// Whether ρ says unstable (NaN included).
fn is_unstable(rho: f64) -> bool {
    rho.is_nan() || rho >= 1.0 + SPECTRAL_MARGIN
}

/// Default upper end of the delay scan, cycles (200 ms at 1 kHz).
pub const DEFAULT_MAX_DELAY_CYCLES: u32 = 200;

/// Default cap of the gain search: stable from 1/100 to 100 counts as no gain margin.
pub const DEFAULT_GAIN_CAP: f64 = 100.0;

/// Relative width of the bracket a gain margin is bisected to.
pub const GAIN_TOLERANCE: f64 = 1e-4;

/// Grid points per side of the gain search, geometric from 1 to the cap.
pub const GAIN_GRID_STEPS: u32 = 64;

/// Why margins could not be computed.
#[derive(Clone, Debug, PartialEq)]
pub enum MarginError {
    /// The matrices of a [`BrokenLoop`] do not fit together.
    Shape(String),
    /// The nominal loop (no extra delay, unit gain) is already unstable: the design is
    /// wrong, there is no margin to report.
    UnstableNominal {
        /// ρ of the nominal loop.
        spectral_radius: f64,
    },
    /// An option is out of range.
    BadOption(String),
}

impl fmt::Display for MarginError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Shape(s) => write!(f, "loop matrices: {s}"),
            Self::UnstableNominal { spectral_radius } => write!(
                f,
                "the nominal closed loop is unstable (spectral radius {spectral_radius:.9} > 1): the design has no margin"
            ),
            Self::BadOption(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for MarginError {}

/// The loop broken at the actuator command: s⁺ = A s + B v, c = C s (module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct BrokenLoop {
    /// A, n × n.
    pub a: DMatrix<f64>,
    /// B, n × m (m command channels: 2 for the half-car, front and rear).
    pub b: DMatrix<f64>,
    /// C, m × n.
    pub c: DMatrix<f64>,
    /// Loop period, s.
    pub dt_s: f64,
}

/// The skyhook-PID law linearised (no saturation, so no anti-windup): per corner
/// c = kp·e + I + N(kd·e − F), F⁺ = F + dt·N(kd·e − F), I⁺ = I + dt·ki·e, with e the
/// negated suspension (relative) or body-corner (absolute) velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PidLoop {
    /// Proportional gain, N/(m/s).
    pub kp: f64,
    /// Integral gain, N/m.
    pub ki: f64,
    /// Derivative gain, N/(m/s²).
    pub kd: f64,
    /// Derivative filter coefficient N, 1/s.
    pub derivative_filter_n: f64,
    /// `true`: the error is the body-corner (skyhook, absolute) velocity; `false`: the
    /// suspension (relative) velocity.
    pub absolute: bool,
}

/// α = 1 − e^(−dt·2π·bandwidth): the lag's per-cycle coefficient, as the runner's
/// `ActuatorModel` and the LQR's actuator model discretise it.
fn lag_alpha(dt_s: f64, bandwidth_hz: f64) -> f64 {
    1.0 - (-dt_s * 2.0 * core::f64::consts::PI * bandwidth_hz).exp()
}

/// Car (8) and the actuator `act` ([`ActuatorDesignModel::discrete`]) in an n-state
/// loop: the car and the two forces in the first ten states, as for the nominal model,
/// and the actuator's other states (valve rate, delay line) in the last ones, so that a
/// law's own states keep their places. The command v drives the actuator block.
fn car_and_model(
    model: &HalfCarModel,
    dt_s: f64,
    act: &ActuatorDesignModel,
    n: usize,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let (ad, bd) = discretise_zoh(&model.a, &model.b, dt_s);
    let (aa, ba) = act.discrete(dt_s);
    let extra = aa.nrows() - 2;
    let at = |l: usize| if l < 2 { 8 + l } else { n - extra + (l - 2) };
    let mut a = DMatrix::<f64>::zeros(n, n);
    a.view_mut((0, 0), (8, 8)).copy_from(&ad);
    a.view_mut((0, 8), (8, 2)).copy_from(&bd);
    let mut b = DMatrix::<f64>::zeros(n, 2);
    for r in 0..aa.nrows() {
        for c in 0..aa.ncols() {
            a[(at(r), at(c))] = aa[(r, c)];
        }
        for c in 0..2 {
            b[(at(r), c)] = ba[(r, c)];
        }
    }
    (a, b)
}

impl BrokenLoop {
    /// A loop from its matrices; errors if the shapes do not fit or dt is not positive.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        dt_s: f64,
    ) -> Result<Self, MarginError> {
        let n = a.nrows();
        let m = b.ncols();
        if a.ncols() != n || b.nrows() != n || c.nrows() != m || c.ncols() != n || m == 0 {
            return Err(MarginError::Shape(format!(
                "A {}×{}, B {}×{}, C {}×{}: expected A n×n, B n×m, C m×n with m ≥ 1",
                a.nrows(),
                a.ncols(),
                b.nrows(),
                b.ncols(),
                c.nrows(),
                c.ncols()
            )));
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(MarginError::BadOption(format!(
                "dt_s = {dt_s}: expected a positive period"
            )));
        }
        Ok(Self { a, b, c, dt_s })
    }

    /// The LQR law u = −K z − K_f f (− K_w w with the comfort design, w⁺ = A_w w +
    /// B_w (C_a z + D_a f)) on the true state, as `StateFeedback` and `WkState` run it.
    pub fn lqr(model: &HalfCarModel, design: &LqrDesign, bandwidth_hz: f64) -> Self {
        Self::lqr_on(model, design, &ActuatorDesignModel::nominal(bandwidth_hz))
    }

    /// [`Self::lqr`] on the actuator `act` (an identified one), with the law's own
    /// states when the design compensates it ([`LqrDesign::compensation`]): its past
    /// commands (c₁⁺ = c, cⱼ⁺ = cⱼ₋₁) and the valve rate it predicts. States [z, f, w,
    /// the law's past commands, its rate, the actuator's own states].
    pub fn lqr_on(model: &HalfCarModel, design: &LqrDesign, act: &ActuatorDesignModel) -> Self {
        let nw = if design.wk.is_some() { WK_STATES } else { 0 };
        let comp = design.compensation.as_ref();
        let d = comp.map_or(0, |c| c.past_commands.len());
        let rate = comp.is_some_and(|c| c.rate_step != [0.0; 3]);
        let nc = 2 * d + if rate { 2 } else { 0 };
        let n = 10 + nw + nc + (act.states() - 2);
        let (mut a, b) = car_and_model(model, design.dt_s, act, n);
        let past = |j: usize, axle: usize| 10 + nw + 2 * (j - 1) + axle;
        let rate_at = |axle: usize| 10 + nw + 2 * d + axle;
        let mut c = DMatrix::<f64>::zeros(2, n);
        for i in 0..2 {
            for j in 0..8 {
                c[(i, j)] = -design.k[i][j];
            }
            for j in 0..2 {
                c[(i, 8 + j)] = -design.k_force[i][j];
            }
        }
        if let Some(wk) = &design.wk {
            for i in 0..2 {
                for j in 0..WK_STATES {
                    c[(i, 10 + j)] = -wk.k_wk[i][j];
                }
            }
            for r in 0..WK_STATES {
                let bw = wk.filter.b[r];
                for j in 0..8 {
                    a[(10 + r, j)] = bw * wk.c_acc[j];
                }
                for j in 0..2 {
                    a[(10 + r, 8 + j)] = bw * wk.d_acc_per_n[j];
                }
                for j in 0..WK_STATES {
                    a[(10 + r, 10 + j)] = wk.filter.a[r][j];
                }
            }
        }
        if let Some(comp) = comp {
            for i in 0..2 {
                for (j, k) in comp.past_commands.iter().enumerate() {
                    for axle in 0..2 {
                        c[(i, past(j + 1, axle))] = -k[i][axle];
                    }
                }
                if rate {
                    for axle in 0..2 {
                        c[(i, rate_at(axle))] = -comp.k_rate[i][axle];
                    }
                }
            }
            for axle in 0..2 {
                if d > 0 {
                    for col in 0..n {
                        a[(past(1, axle), col)] = c[(axle, col)];
                    }
                    for j in 2..=d {
                        a[(past(j, axle), past(j - 1, axle))] = 1.0;
                    }
                }
                if rate {
                    let [cf, cr, cu] = comp.rate_step;
                    a[(rate_at(axle), 8 + axle)] += cf;
                    a[(rate_at(axle), rate_at(axle))] += cr;
                    if d > 0 {
                        a[(rate_at(axle), past(d, axle))] += cu;
                    } else {
                        for col in 0..n {
                            a[(rate_at(axle), col)] += cu * c[(axle, col)];
                        }
                    }
                }
            }
        }
        Self {
            a,
            b,
            c,
            dt_s: design.dt_s,
        }
    }

    /// The LQG law (the LQR gain on the Kalman prediction, as [`lqg_closed_loop`] models
    /// it), broken at the command: the force rows of that closed loop are
    /// f⁺ = (1 − α) f + α c, so c is read off them.
    pub fn lqg(design: &LqrDesign, observer: &ObserverDesign, bandwidth_hz: f64) -> Self {
        let (m, _) = lqg_closed_loop(design, observer, bandwidth_hz);
        let alpha = lag_alpha(design.dt_s, bandwidth_hz);
        let n = m.nrows();
        let f = OBSERVER_STATES;
        let mut a = m.clone();
        let mut b = DMatrix::<f64>::zeros(n, 2);
        let mut c = DMatrix::<f64>::zeros(2, n);
        for i in 0..2 {
            for j in 0..n {
                let lag = if j == f + i { 1.0 - alpha } else { 0.0 };
                c[(i, j)] = (m[(f + i, j)] - lag) / alpha;
                a[(f + i, j)] = lag;
            }
            b[(f + i, i)] = alpha;
        }
        Self {
            a,
            b,
            c,
            dt_s: design.dt_s,
        }
    }

    /// The skyhook-PID law of `pid` on the true state (states [z, f, I_front, I_rear,
    /// F_front, F_rear]).
    pub fn skyhook_pid(model: &HalfCarModel, pid: &PidLoop, dt_s: f64, bandwidth_hz: f64) -> Self {
        Self::skyhook_pid_on(
            model,
            pid,
            dt_s,
            &ActuatorDesignModel::nominal(bandwidth_hz),
        )
    }

    /// [`Self::skyhook_pid`] on the actuator `act` (an identified one; its own states
    /// after the law's).
    pub fn skyhook_pid_on(
        model: &HalfCarModel,
        pid: &PidLoop,
        dt_s: f64,
        act: &ActuatorDesignModel,
    ) -> Self {
        let n = 14 + act.states() - 2;
        let (mut a, b) = car_and_model(model, dt_s, act, n);
        // The velocity each corner's error negates, as rows on z (model.rs's formulas).
        let (l1, l2) = (
            model.params.cg_to_front_axle_m,
            model.params.cg_to_rear_axle_m,
        );
        let mut v = [[0.0; 8]; 2];
        v[0][idx::XC_DOT] = 1.0;
        v[0][idx::PITCH_RATE] = -l1;
        v[1][idx::XC_DOT] = 1.0;
        v[1][idx::PITCH_RATE] = l2;
        if !pid.absolute {
            v[0][idx::X1_DOT] = -1.0;
            v[1][idx::X2_DOT] = -1.0;
        }
        let big_n = pid.derivative_filter_n;
        let mut c = DMatrix::<f64>::zeros(2, n);
        for i in 0..2 {
            let (ii, fi) = (10 + i, 12 + i);
            for j in 0..8 {
                let e = -v[i][j];
                c[(i, j)] = (pid.kp + big_n * pid.kd) * e;
                a[(fi, j)] = dt_s * big_n * pid.kd * e;
                a[(ii, j)] = dt_s * pid.ki * e;
            }
            c[(i, ii)] = 1.0;
            c[(i, fi)] = -big_n;
            a[(ii, ii)] = 1.0;
            a[(fi, fi)] = 1.0 - dt_s * big_n;
        }
        Self { a, b, c, dt_s }
    }

    /// Number of states of the nominal loop.
    pub fn states(&self) -> usize {
        self.a.nrows()
    }

    /// The transition matrix of the loop with `delay_cycles` extra cycles of delay and
    /// `gain` on the command: [s, r_1 … r_d] with r_1⁺ = C s, r_i⁺ = r_{i−1} and
    /// s⁺ = A s + g B r_d (s⁺ = (A + g B C) s without extra delay).
    pub fn closed_loop(&self, delay_cycles: u32, gain: f64) -> DMatrix<f64> {
        let (n, m) = (self.states(), self.b.ncols());
        let d = delay_cycles as usize;
        if d == 0 {
            return &self.a + &self.b * &self.c * gain;
        }
        let total = n + m * d;
        let mut t = DMatrix::<f64>::zeros(total, total);
        t.view_mut((0, 0), (n, n)).copy_from(&self.a);
        t.view_mut((0, n + m * (d - 1)), (n, m))
            .copy_from(&(&self.b * gain));
        t.view_mut((n, 0), (m, n)).copy_from(&self.c);
        for i in 1..d {
            for ch in 0..m {
                t[(n + m * i + ch, n + m * (i - 1) + ch)] = 1.0;
            }
        }
        t
    }

    /// ρ of [`Self::closed_loop`].
    pub fn spectral_radius(&self, delay_cycles: u32, gain: f64) -> f64 {
        spectral_radius(&self.closed_loop(delay_cycles, gain))
    }
}

/// How far the margin searches go.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MarginOptions {
    /// Largest extra delay scanned, cycles.
    pub max_delay_cycles: u32,
    /// The gain search covers [1/cap, cap]; must be > 1.
    pub gain_cap: f64,
}

impl Default for MarginOptions {
    fn default() -> Self {
        Self {
            max_delay_cycles: DEFAULT_MAX_DELAY_CYCLES,
            gain_cap: DEFAULT_GAIN_CAP,
        }
    }
}

/// The margins of one loop.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct Margins {
    /// Loop period, s.
    pub dt_s: f64,
    /// ρ of the nominal loop (no extra delay, unit gain); < 1 + [`SPECTRAL_MARGIN`].
    pub nominal_spectral_radius: f64,
    /// The smallest extra delay, cycles, at which ρ ≥ 1 (the margin lies in (d − 1, d]);
    /// `None`: stable through `max_delay_cycles`.
    pub delay_margin_cycles: Option<u32>,
    /// The same in ms, d·dt.
    pub delay_margin_ms: Option<f64>,
    /// The delay scan's upper end, cycles.
    pub max_delay_cycles: u32,
    /// The gain factor below 1 at which the loop first loses stability; `None`: stable
    /// down to 1/`gain_cap`.
    pub gain_margin_low: Option<f64>,
    /// The gain factor above 1 at which the loop first loses stability; `None`: stable
    /// up to `gain_cap`.
    pub gain_margin_high: Option<f64>,
    /// The gain search's cap.
    pub gain_cap: f64,
}

/// The smallest d in 0..=`max` with ρ(d, 1) ≥ 1 + [`SPECTRAL_MARGIN`].
pub fn delay_margin_cycles(l: &BrokenLoop, max: u32) -> Option<u32> {
    (0..=max).find(|&d| is_unstable(l.spectral_radius(d, 1.0)))
}

/// The first gain from 1 towards `limit` (either side of 1) at which ρ(0, g) ≥ 1,
/// (+ [`SPECTRAL_MARGIN`]), bisected to [`GAIN_TOLERANCE`]; `None` if stable all the way
/// to `limit`.
pub fn gain_margin(l: &BrokenLoop, limit: f64) -> Option<f64> {
    let unstable = |g: f64| is_unstable(l.spectral_radius(0, g));
    let ratio = limit.ln() / f64::from(GAIN_GRID_STEPS);
    let mut stable_g = 1.0;
    let mut unstable_g = None;
    for i in 1..=GAIN_GRID_STEPS {
        let g = (ratio * f64::from(i)).exp();
        if unstable(g) {
            unstable_g = Some(g);
            break;
        }
        stable_g = g;
    }
    let mut bad = unstable_g?;
    while (bad / stable_g).ln().abs() > GAIN_TOLERANCE {
        let mid = (stable_g * bad).sqrt();
        if unstable(mid) {
            bad = mid;
        } else {
            stable_g = mid;
        }
    }
    Some(bad)
}

/// The delay and gain margins of `l`; an error if the nominal loop is unstable or an
/// option is out of range.
pub fn margins(l: &BrokenLoop, options: &MarginOptions) -> Result<Margins, MarginError> {
    if !(options.gain_cap.is_finite() && options.gain_cap > 1.0) {
        return Err(MarginError::BadOption(format!(
            "gain_cap = {}: expected a finite factor above 1",
            options.gain_cap
        )));
    }
    let nominal = l.spectral_radius(0, 1.0);
    if is_unstable(nominal) {
        return Err(MarginError::UnstableNominal {
            spectral_radius: nominal,
        });
    }
    let delay = delay_margin_cycles(l, options.max_delay_cycles);
    Ok(Margins {
        dt_s: l.dt_s,
        nominal_spectral_radius: nominal,
        delay_margin_cycles: delay,
        delay_margin_ms: delay.map(|d| f64::from(d) * l.dt_s * 1e3),
        max_delay_cycles: options.max_delay_cycles,
        gain_margin_low: gain_margin(l, 1.0 / options.gain_cap),
        gain_margin_high: gain_margin(l, options.gain_cap),
        gain_cap: options.gain_cap,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::VehicleParams;

    /// The scalar loop x⁺ = a x + v, c = −k x, so with d extra cycles
    /// x_{k+1} = a x_k − g k x_{k−d}.
    fn scalar(a: f64, k: f64) -> BrokenLoop {
        BrokenLoop::new(
            DMatrix::from_element(1, 1, a),
            DMatrix::from_element(1, 1, 1.0),
            DMatrix::from_element(1, 1, -k),
            1e-3,
        )
        .unwrap()
    }

    #[test]
    fn integrator_delay_margin_is_the_textbook_one() {
        // a = 1: z^(d+1) − z^d + k = 0. On |z| = 1, z = e^(iω): k = z^d (1 − z) and
        // 1 − e^(iω) = 2 sin(ω/2) e^(i(ω/2 − π/2)), so k is real and positive where
        // dω + ω/2 − π/2 = 0, ω = π/(2d + 1): the loop is stable iff
        // 0 < k < 2 sin(π/(2(2d + 1))) (d = 0: k < 2; d = 1: k < 1). For k = 0.3:
        // d = 4 allows 2 sin(π/18) = 0.347 > 0.3, d = 5 only 2 sin(π/22) = 0.285 < 0.3,
        // so the first unstable extra delay is 5 cycles.
        let l = scalar(1.0, 0.3);
        assert!(l.spectral_radius(4, 1.0) < 1.0);
        assert!(l.spectral_radius(5, 1.0) >= 1.0);
        let m = margins(&l, &MarginOptions::default()).unwrap();
        assert_eq!(m.delay_margin_cycles, Some(5));
        assert!((m.delay_margin_ms.unwrap() - 5.0).abs() < 1e-12);
        // And k = 0.2 is stable through d = 7 (2 sin(π/30) = 0.209) but not d = 8
        // (2 sin(π/34) = 0.184).
        assert_eq!(delay_margin_cycles(&scalar(1.0, 0.2), 50), Some(8));
        // A loop that is stable whatever the delay: |a| + |k| < 1.
        assert_eq!(delay_margin_cycles(&scalar(0.5, 0.3), 40), None);
    }

    #[test]
    fn gain_margins_of_scalar_loops_are_the_hand_computed_ones() {
        // d = 0: x⁺ = (a − g k) x, stable iff |a − g k| < 1.
        // a = 1.1, k = 1: 0.1 < g < 2.1 (an open-loop unstable plant has both margins).
        let m = margins(&scalar(1.1, 1.0), &MarginOptions::default()).unwrap();
        let (low, high) = (m.gain_margin_low.unwrap(), m.gain_margin_high.unwrap());
        assert!((low / 0.1 - 1.0).abs() < 2.0 * GAIN_TOLERANCE, "{low}");
        assert!((high / 2.1 - 1.0).abs() < 2.0 * GAIN_TOLERANCE, "{high}");
        // a = 1, k = 0.3: 0 < g < 2/0.3; no lower margin (stable down to the floor).
        let m = margins(&scalar(1.0, 0.3), &MarginOptions::default()).unwrap();
        assert_eq!(m.gain_margin_low, None);
        assert!((m.gain_margin_high.unwrap() / (2.0 / 0.3) - 1.0).abs() < 2.0 * GAIN_TOLERANCE);
        // a = 0.5, k = 0.01: stable for g < 150, beyond a cap of 100.
        let m = margins(&scalar(0.5, 0.01), &MarginOptions::default()).unwrap();
        assert_eq!(m.gain_margin_high, None);
    }

    #[test]
    fn an_unstable_nominal_loop_is_an_error() {
        let e = margins(&scalar(1.0, 2.5), &MarginOptions::default()).unwrap_err();
        assert!(matches!(e, MarginError::UnstableNominal { .. }), "{e}");
        assert!(e.to_string().contains("unstable"));
        let bad = MarginOptions {
            gain_cap: 1.0,
            ..MarginOptions::default()
        };
        assert!(margins(&scalar(0.5, 0.1), &bad).is_err());
        assert!(BrokenLoop::new(
            DMatrix::zeros(2, 2),
            DMatrix::zeros(2, 1),
            DMatrix::zeros(2, 2),
            1e-3
        )
        .is_err());
    }

    /// The shipped law: bench-configs/pothole-40kmh.toml's comfort LQR on the stock car
    /// at 1 kHz with the 50 Hz actuator.
    pub(crate) fn shipped() -> (HalfCarModel, LqrDesign) {
        let model = HalfCarModel::new(&VehicleParams::CAMRY_2009);
        let w = crate::lqr::LqrWeights {
            body_acc: 1.0,
            body_velocity: 0.0000002907,
            pitch: 95137.0,
            pitch_rate: 10.82,
            suspension_travel: 3.088,
            tyre_deflection: 0.01316,
            force: 4.339,
            body_acc_wk: 10.37,
            actuator_model: true,
        };
        let d = crate::lqr::design(&model, &w, 1e-3, 50.0).unwrap();
        (model, d)
    }

    #[test]
    fn lqr_loop_is_the_design_model_closed_loop() {
        // With the actuator in the design model, the nominal broken loop closed is the
        // design's own A − B K, built independently (kN there, N here).
        let (model, d) = shipped();
        let l = BrokenLoop::lqr(&model, &d, 50.0);
        assert_eq!(l.states(), 18);
        let rho = l.spectral_radius(0, 1.0);
        assert!(
            (rho - d.spectral_radius).abs() < 1e-9,
            "{rho} vs {}",
            d.spectral_radius
        );
    }

    #[test]
    fn lqg_loop_closes_to_the_lqg_closed_loop() {
        let (model, d) = shipped();
        let obs =
            crate::kalman::design_observer(&model, &crate::kalman::ObserverSpec::default(), 1e-3)
                .unwrap();
        let l = BrokenLoop::lqg(&d, &obs, 50.0);
        let (m, rho) = lqg_closed_loop(&d, &obs, 50.0);
        assert!((&l.closed_loop(0, 1.0) - &m).norm() < 1e-9 * m.norm());
        assert!((l.spectral_radius(0, 1.0) - rho).abs() < 1e-12);
    }

    /// ‖s‖ after iterating s⁺ = A s + g B c_{k−d}, c = C s (a ring buffer of commands,
    /// not the eigen-solver nor [`BrokenLoop::closed_loop`]) from `s0`, after each step.
    fn simulate(l: &BrokenLoop, d: usize, s0: &DMatrix<f64>, steps: usize) -> Vec<f64> {
        let mut s = s0.clone();
        let mut past: std::collections::VecDeque<DMatrix<f64>> =
            (0..d).map(|_| DMatrix::zeros(l.c.nrows(), 1)).collect();
        let mut norms = Vec::with_capacity(steps);
        for _ in 0..steps {
            past.push_back(&l.c * &s);
            let v = past.pop_front().unwrap();
            s = &l.a * &s + &l.b * v;
            norms.push(s.norm());
        }
        norms
    }

    #[test]
    fn shipped_law_margin_is_confirmed_by_iterating_the_loop() {
        let (model, d) = shipped();
        let l = BrokenLoop::lqr(&model, &d, 50.0);
        let m = margins(&l, &MarginOptions::default()).unwrap();
        let margin = m.delay_margin_cycles.expect("a finite delay margin") as f64;
        // 10 mm of body heave.
        let mut s0 = DMatrix::<f64>::zeros(l.states(), 1);
        s0[idx::XC] = 0.01;
        let n0 = s0.norm();
        let below = (0.8 * margin).floor() as usize;
        let above = (1.2 * margin).ceil() as usize;
        let steps = 20_000; // 20 s
                            // The norm mixes units (the force states are in N, a 10 mm heave asks for
                            // hundreds of them), so the criteria compare the run with itself: below the
                            // margin the last second is a thousandth of the first second's peak, above it
                            // the last second is a million times the first second's.
        let peak = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
        let calm = simulate(&l, below, &s0, steps);
        let (first, last) = (peak(&calm[..1000]), peak(&calm[steps - 1000..]));
        assert!(last < 1e-3 * first, "d = {below}: {first} then {last}");
        let wild = simulate(&l, above, &s0, steps);
        let (first, last) = (peak(&wild[..1000]), peak(&wild[steps - 1000..]));
        assert!(last > 1e6 * first, "d = {above}: {first} then {last}");
        assert!(first > n0, "the disturbance moved the loop");
    }
}
