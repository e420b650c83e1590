//! Offline LQR design for the half-car (std, allocation is fine here: it runs once per
//! config, never on the step path).
//!
//! The continuous model ż = A z + B u (road input zero) is discretised with a zero-order
//! hold at the loop period by the matrix exponential of [[A, B], [0, 0]]·dt. The cost is a
//! sum over samples of weighted outputs and force:
//!
//! J = Σ_k yₖᵀ W yₖ + uₖᵀ R_u uₖ, with y = C z + D u,
//!
//! where y holds the body (CG) acceleration (which has direct feedthrough D from the
//! force), body velocity, pitch, pitch rate, both suspension deflections and both tyre
//! deflections (the wheel displacements: the design model has the road at zero). That
//! gives the state weight Q = CᵀWC, the force weight R = DᵀWD + R_u and the cross weight
//! N = CᵀWD. The discrete algebraic Riccati equation
//!
//! X = AᵀXA − (AᵀXB + N)(R + BᵀXB)⁻¹(BᵀXA + Nᵀ) + Q
//!
//! is solved with the structured doubling algorithm (quadratic convergence) on the
//! cross-term-free form, and K = (R + BᵀXB)⁻¹(BᵀXA + Nᵀ), so that u = −K z.
//!
//! **Comfort (frequency-weighted) design.** With `body_acc_wk` > 0 the design state is
//! augmented with w, the state of the ISO 2631-1 Wk filter driven by the sampled body
//! acceleration a = C_a z + D_a f: w⁺ = A_w w + B_w a, a_w = C_w w + D_w a, and the cost
//! gains `body_acc_wk`·a_w². (A_w, B_w, C_w, D_w) is the state-space realisation of
//! [`crate::comfort::WeightingFilter`]'s Wk cascade at the loop period, all four Annex A
//! sections (band-limiting high-pass 0.4 Hz and low-pass 100 Hz, a–v transition Ht,
//! upward step Hs), so the cost weights exactly the signal the Wk-RMS metric reports.
//! Dropping the band limits would save four states but shift the weight by 16% at
//! 0.5 Hz (the high-pass, next to the ≈ 1 Hz body modes) and at 80 Hz (the low-pass);
//! the run-time cost of eight filter states is a few dozen multiply-adds per cycle.
//! The filter is driven by the acceleration at the sample instants, as the law runs it
//! (and as an accelerometer would feed it), not by the continuous acceleration between
//! samples: a joint ZOH of plant and filter would need the whole state in the filter's
//! update and would no longer be the filter the metric applies. The plant part stays the
//! ZOH above; with `actuator_model` the force f in a = C_a z + D_a f is the applied-force
//! state, otherwise the input. The gain gets eight more columns, u = −K z − K_f f − K_w w.

use nalgebra::{DMatrix, SMatrix};

use crate::actuator_design::{ActuatorCompensation, ActuatorDesignModel};
use crate::model::{idx, HalfCarModel, InputMatrix, SystemMatrix};

/// Number of weighted outputs in [`LqrWeights`].
const OUTPUTS: usize = 8;

/// The force scale used inside the solve (kN), so that R and the state weights have
/// comparable magnitudes; the returned gain is in N per state unit.
const FORCE_SCALE_N: f64 = 1000.0;

/// Weights of the LQR cost, per sample. Each multiplies the square of its quantity in SI
/// units, except `force`, which multiplies the square of each actuator force in kN.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields, default))]
pub struct LqrWeights {
    /// Body (CG) vertical acceleration, 1/(m/s²)².
    pub body_acc: f64,
    /// Body (CG) vertical velocity, 1/(m/s)².
    pub body_velocity: f64,
    /// Pitch angle, 1/rad².
    pub pitch: f64,
    /// Pitch rate, 1/(rad/s)².
    pub pitch_rate: f64,
    /// Suspension deflection (travel) at each corner, 1/m².
    pub suspension_travel: f64,
    /// Tyre deflection at each wheel, 1/m².
    pub tyre_deflection: f64,
    /// Actuator force at each corner, 1/kN² (with `actuator_model`: the command).
    pub force: f64,
    /// ISO 2631-1 Wk-weighted body (CG) vertical acceleration, 1/(m/s²)². Above 0 the
    /// design model carries the Wk filter's eight states (the "comfort" LQR); 0 (the
    /// default) is the design without them, bit for bit.
    pub body_acc_wk: f64,
    /// Design on the plant augmented with the actuator: the first-order lag at
    /// `[actuator] bandwidth_hz` and the one cycle of transport delay, so that the measured
    /// force is a state (fed back with its own gain). Without it the design is on the
    /// plant alone and the actuator chain is only in the evaluation.
    pub actuator_model: bool,
}

/// A designed gain and how well its Riccati equation is solved.
#[derive(Clone, Debug, PartialEq)]
pub struct LqrDesign {
    /// The weights it was designed for.
    pub weights: LqrWeights,
    /// Loop period, s.
    pub dt_s: f64,
    /// u = −K z − K_f f, rows [front, rear], N per state unit (z = [xc, φ, x1, x2, ẋc, φ̇,
    /// ẋ1, ẋ2]).
    pub k: [[f64; 8]; 2],
    /// K_f, the gain on the measured actuator forces [front, rear], N/N (zero unless
    /// `weights.actuator_model`).
    pub k_force: [[f64; 2]; 2],
    /// ‖DARE residual‖_F / ‖X‖_F.
    pub relative_residual: f64,
    /// Largest |eigenvalue| of the closed loop A_d − B_d K of the design model (< 1:
    /// stable; with `body_acc_wk` > 0 on the state augmented with the Wk filter).
    pub spectral_radius: f64,
    /// Doubling iterations used.
    pub iterations: u32,
    /// The Wk filter and its gain when `weights.body_acc_wk` > 0.
    pub wk: Option<WkDesign>,
    /// With `weights.actuator_model` and an actuator with delay or a second-order valve:
    /// the gains on the law's own past commands and on the valve rate.
    pub compensation: Option<ActuatorCompensation>,
}

/// Number of states of the Wk filter in the comfort design (four biquads).
pub const WK_STATES: usize = 8;

/// The discrete Wk filter in state space: w⁺ = A w + B a, a_w = C w + D a, with a the
/// body acceleration in m/s² (the filter states are in m/s² too).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct WkFilterModel {
    /// State transition A_w.
    pub a: [[f64; WK_STATES]; WK_STATES],
    /// Input column B_w.
    pub b: [f64; WK_STATES],
    /// Output row C_w.
    pub c: [f64; WK_STATES],
    /// Feedthrough D_w.
    pub d: f64,
}

/// The comfort part of a design: the filter the law runs, what drives it, and its gain.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct WkDesign {
    /// The discrete Wk filter at the design's `dt_s`.
    pub filter: WkFilterModel,
    /// C_a: body (CG) acceleration per unit of each plant state, a = C_a z + D_a f.
    pub c_acc: [f64; 8],
    /// D_a: body acceleration per N of each actuator force [front, rear], m/s² per N.
    pub d_acc_per_n: [f64; 2],
    /// K_w, rows [front, rear]: N per filter-state unit (m/s²).
    pub k_wk: [[f64; WK_STATES]; 2],
}

impl WkFilterModel {
    /// The state-space realisation of [`crate::comfort::WeightingFilter`]'s Wk cascade at
    /// `dt_s`: each transposed-direct-form-II biquad is x ↦ (A_i, B_i, C_i, D_i) with its
    /// two delay registers as states, and the sections are chained in series.
    pub fn new(dt_s: f64) -> Self {
        let wk = crate::comfort::WeightingFilter::new(crate::comfort::IsoWeighting::Wk, dt_s);
        let mut a = DMatrix::<f64>::zeros(0, 0);
        let mut b = DMatrix::<f64>::zeros(0, 1);
        let mut c = DMatrix::<f64>::zeros(1, 0);
        let mut d = 1.0;
        for ([b0, b1, b2], [a1, a2]) in wk.sections() {
            // y = b0 x + s0, s0⁺ = b1 x − a1 y + s1, s1⁺ = b2 x − a2 y.
            let ai = DMatrix::from_row_slice(2, 2, &[-a1, 1.0, -a2, 0.0]);
            let bi = DMatrix::from_column_slice(2, 1, &[b1 - a1 * b0, b2 - a2 * b0]);
            let ci = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
            // Series: the section's input is the cascade's output so far, C x + D u.
            let n = a.nrows();
            let mut an = DMatrix::<f64>::zeros(n + 2, n + 2);
            an.view_mut((0, 0), (n, n)).copy_from(&a);
            an.view_mut((n, 0), (2, n)).copy_from(&(&bi * &c));
            an.view_mut((n, n), (2, 2)).copy_from(&ai);
            let mut bn = DMatrix::<f64>::zeros(n + 2, 1);
            bn.view_mut((0, 0), (n, 1)).copy_from(&b);
            bn.view_mut((n, 0), (2, 1)).copy_from(&(&bi * d));
            let mut cn = DMatrix::<f64>::zeros(1, n + 2);
            cn.view_mut((0, 0), (1, n)).copy_from(&(&c * b0));
            cn.view_mut((0, n), (1, 2)).copy_from(&ci);
            (a, b, c, d) = (an, bn, cn, b0 * d);
        }
        assert_eq!(a.nrows(), WK_STATES, "Wk has four sections");
        Self {
            a: core::array::from_fn(|i| core::array::from_fn(|j| a[(i, j)])),
            b: core::array::from_fn(|i| b[i]),
            c: core::array::from_fn(|j| c[j]),
            d,
        }
    }

    /// One sample: returns a_w and advances the state `w`.
    pub fn step(&self, w: &mut [f64; WK_STATES], a_mps2: f64) -> f64 {
        let y = self.c.iter().zip(w.iter()).map(|(c, x)| c * x).sum::<f64>() + self.d * a_mps2;
        let next: [f64; WK_STATES] = core::array::from_fn(|i| {
            self.a[i]
                .iter()
                .zip(w.iter())
                .map(|(a, x)| a * x)
                .sum::<f64>()
                + self.b[i] * a_mps2
        });
        *w = next;
        y
    }

    /// |C (zI − A)⁻¹ B + D| at z = e^(j2πf·dt).
    pub fn gain(&self, f_hz: f64, dt_s: f64) -> f64 {
        use nalgebra::Complex;
        let z = Complex::from_polar(1.0, 2.0 * std::f64::consts::PI * f_hz * dt_s);
        let m = DMatrix::<Complex<f64>>::from_fn(WK_STATES, WK_STATES, |i, j| {
            let eye = if i == j { z } else { Complex::new(0.0, 0.0) };
            eye - Complex::new(self.a[i][j], 0.0)
        });
        let b = DMatrix::<Complex<f64>>::from_fn(WK_STATES, 1, |i, _| Complex::new(self.b[i], 0.0));
        let Some(x) = m.lu().solve(&b) else {
            return f64::INFINITY;
        };
        let h = (0..WK_STATES).fold(Complex::new(self.d, 0.0), |acc, i| acc + x[i] * self.c[i]);
        h.norm()
    }
}

/// Why a design failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LqrError {
    /// A weight is negative or not finite, or `force` is not > 0.
    #[error("LQR weight `{field}` = {value} is invalid: expected {expected}")]
    BadWeight {
        /// Config key.
        field: &'static str,
        /// Value.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
    /// The doubling iteration did not converge or produced a non-stabilising gain.
    #[error("LQR design failed: {0}")]
    NoSolution(String),
    /// The actuator model of the design is out of range (the message names the field).
    #[error("the design's actuator model: {0}")]
    BadActuator(String),
}

impl Default for LqrWeights {
    /// Body acceleration against force only (1 per (m/s²)², 0.01 per kN²).
    fn default() -> Self {
        Self {
            body_acc: 1.0,
            body_velocity: 0.0,
            pitch: 0.0,
            pitch_rate: 0.0,
            suspension_travel: 0.0,
            tyre_deflection: 0.0,
            force: 0.01,
            body_acc_wk: 0.0,
            actuator_model: false,
        }
    }
}

impl LqrWeights {
    /// Checks that every weight is finite and ≥ 0 and `force` > 0 (R must be positive
    /// definite).
    pub fn validate(&self) -> Result<(), LqrError> {
        for (field, v) in [
            ("body_acc", self.body_acc),
            ("body_velocity", self.body_velocity),
            ("pitch", self.pitch),
            ("pitch_rate", self.pitch_rate),
            ("suspension_travel", self.suspension_travel),
            ("tyre_deflection", self.tyre_deflection),
            ("body_acc_wk", self.body_acc_wk),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(LqrError::BadWeight {
                    field,
                    value: v,
                    expected: "a finite number >= 0",
                });
            }
        }
        if !(self.force.is_finite() && self.force > 0.0) {
            return Err(LqrError::BadWeight {
                field: "force",
                value: self.force,
                expected: "a finite number > 0 (the force weight keeps R positive definite)",
            });
        }
        Ok(())
    }
}

/// Zero-order-hold discretisation (A_d, B_d) of ż = A z + B u at `dt_s`.
pub fn discretise_zoh(a: &SystemMatrix, b: &InputMatrix, dt_s: f64) -> (SystemMatrix, InputMatrix) {
    let mut m = SMatrix::<f64, 10, 10>::zeros();
    m.fixed_view_mut::<8, 8>(0, 0).copy_from(&(a * dt_s));
    m.fixed_view_mut::<8, 2>(0, 8).copy_from(&(b * dt_s));
    let e = m.exp();
    (
        e.fixed_view::<8, 8>(0, 0).into_owned(),
        e.fixed_view::<8, 2>(0, 8).into_owned(),
    )
}

/// The output map y = C z + D u of the cost, u in kN, with the weights W on the diagonal.
fn outputs(
    model: &HalfCarModel,
    w: &LqrWeights,
) -> (
    SMatrix<f64, OUTPUTS, 8>,
    SMatrix<f64, OUTPUTS, 2>,
    SMatrix<f64, OUTPUTS, OUTPUTS>,
) {
    let (l1, l2) = (
        model.params.cg_to_front_axle_m,
        model.params.cg_to_rear_axle_m,
    );
    let mut c = SMatrix::<f64, OUTPUTS, 8>::zeros();
    let mut d = SMatrix::<f64, OUTPUTS, 2>::zeros();
    c.row_mut(0).copy_from(&model.a.row(idx::XC_DOT));
    d.row_mut(0)
        .copy_from(&(model.b.row(idx::XC_DOT) * FORCE_SCALE_N));
    c[(1, idx::XC_DOT)] = 1.0;
    c[(2, idx::PITCH)] = 1.0;
    c[(3, idx::PITCH_RATE)] = 1.0;
    // δ1 = xc − x1 − L1 φ, δ2 = xc − x2 + L2 φ.
    c[(4, idx::XC)] = 1.0;
    c[(4, idx::X1)] = -1.0;
    c[(4, idx::PITCH)] = -l1;
    c[(5, idx::XC)] = 1.0;
    c[(5, idx::X2)] = -1.0;
    c[(5, idx::PITCH)] = l2;
    c[(6, idx::X1)] = 1.0;
    c[(7, idx::X2)] = 1.0;
    let weights = nalgebra::SVector::<f64, OUTPUTS>::from([
        w.body_acc,
        w.body_velocity,
        w.pitch,
        w.pitch_rate,
        w.suspension_travel,
        w.suspension_travel,
        w.tyre_deflection,
        w.tyre_deflection,
    ]);
    (c, d, SMatrix::from_diagonal(&weights))
}

/// Solves the DARE X = AᵀXA − (AᵀXB + N)(R + BᵀXB)⁻¹(BᵀXA + Nᵀ) + Q by structured
/// doubling. Returns X and the iterations used.
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, u32), LqrError> {
    let nx = a.nrows();
    let r_inv = r
        .clone()
        .try_inverse()
        .ok_or_else(|| LqrError::NoSolution("R is singular".into()))?;
    // Remove the cross term: u = v − R⁻¹Nᵀz.
    let mut ak = a - b * &r_inv * n.transpose();
    let mut gk = b * &r_inv * b.transpose();
    let mut hk = q - n * &r_inv * n.transpose();
    let hk_sym = (&hk + hk.transpose()) * 0.5;
    hk = hk_sym;
    let eye = DMatrix::<f64>::identity(nx, nx);
    for it in 1..=100u32 {
        let w = &eye + &gk * &hk;
        let lu = w.lu();
        let w_inv_a = lu
            .solve(&ak)
            .ok_or_else(|| LqrError::NoSolution("I + G H singular in doubling".into()))?;
        let w_inv_g = lu
            .solve(&gk)
            .ok_or_else(|| LqrError::NoSolution("I + G H singular in doubling".into()))?;
        let a_next = &ak * &w_inv_a;
        let g_next = &gk + &ak * &w_inv_g * ak.transpose();
        let h_next = &hk + ak.transpose() * &hk * &w_inv_a;
        let change = (&h_next - &hk).norm() / h_next.norm().max(f64::MIN_POSITIVE);
        ak = a_next;
        gk = (&g_next + g_next.transpose()) * 0.5;
        hk = (&h_next + h_next.transpose()) * 0.5;
        if !hk.iter().all(|v| v.is_finite()) {
            return Err(LqrError::NoSolution(
                "the doubling iteration diverged".into(),
            ));
        }
        if change < 1e-14 {
            return Ok((hk, it));
        }
    }
    Err(LqrError::NoSolution(
        "the doubling iteration did not converge in 100 steps".into(),
    ))
}

/// The largest |eigenvalue| of `m` (< 1: a stable discrete loop); NaN when an eigenvalue
/// is.
pub(crate) fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    m.complex_eigenvalues()
        .iter()
        .map(|l| l.norm())
        .fold(0.0, f64::max)
}

/// ‖DARE residual‖_F / ‖X‖_F for a candidate X.
pub fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> f64 {
    let s = r + b.transpose() * x * b;
    let t = a.transpose() * x * b + n;
    let s_inv = s
        .try_inverse()
        .unwrap_or_else(|| DMatrix::zeros(b.ncols(), b.ncols()));
    let res = a.transpose() * x * a - x - &t * s_inv * t.transpose() + q;
    res.norm() / x.norm().max(f64::MIN_POSITIVE)
}

/// The discrete weights (Q, R, N) of `w` for `model`, u in kN.
fn discrete_weights(
    model: &HalfCarModel,
    w: &LqrWeights,
) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let (c, d, wm) = outputs(model, w);
    let q = c.transpose() * wm * c;
    let r = d.transpose() * wm * d + SMatrix::<f64, 2, 2>::identity() * w.force;
    let n = c.transpose() * wm * d;
    (
        DMatrix::from_column_slice(8, 8, q.as_slice()),
        DMatrix::from_column_slice(2, 2, r.as_slice()),
        DMatrix::from_column_slice(8, 2, n.as_slice()),
    )
}

/// The plant augmented with the actuator: ξ = [z, f, (r), d] (f the applied force, kN;
/// r and d the valve rate and delay states of [`ActuatorDesignModel::discrete`]), input
/// the command c: z⁺ = A_d z + B_d f, [f, r, d]⁺ = A_a [f, r, d] + B_a c. For the nominal
/// model that is f⁺ = (1 − α) f + α c with α = 1 − e^(−dt/τ). The cost weights
/// y = C z + D f and c, with no cross term.
pub(crate) fn augmented(
    model: &HalfCarModel,
    w: &LqrWeights,
    ad: &SystemMatrix,
    bd: &InputMatrix,
    dt_s: f64,
    actuator: &ActuatorDesignModel,
) -> [DMatrix<f64>; 5] {
    let (aa, ba) = actuator.discrete(dt_s);
    let n = 8 + aa.nrows();
    let mut a = DMatrix::<f64>::zeros(n, n);
    a.view_mut((0, 0), (8, 8)).copy_from(ad);
    a.view_mut((0, 8), (8, 2)).copy_from(bd);
    a.view_mut((8, 8), (n - 8, n - 8)).copy_from(&aa);
    let mut b = DMatrix::<f64>::zeros(n, 2);
    b.view_mut((8, 0), (n - 8, 2)).copy_from(&ba);
    let (c, d, wm) = outputs(model, w);
    let mut cd = DMatrix::<f64>::zeros(OUTPUTS, n);
    cd.view_mut((0, 0), (OUTPUTS, 8)).copy_from(&c);
    cd.view_mut((0, 8), (OUTPUTS, 2)).copy_from(&d);
    let wm = DMatrix::from_column_slice(OUTPUTS, OUTPUTS, wm.as_slice());
    let q = cd.transpose() * wm * &cd;
    let r = DMatrix::<f64>::identity(2, 2) * w.force;
    [a, b, q, r, DMatrix::zeros(n, 2)]
}

/// Designs K for `model` at `dt_s` with `weights`; `actuator_bandwidth_hz` is used only
/// with `weights.actuator_model` (the nominal actuator: [`design_with_actuator`] with
/// [`ActuatorDesignModel::nominal`]).
pub fn design(
    model: &HalfCarModel,
    weights: &LqrWeights,
    dt_s: f64,
    actuator_bandwidth_hz: f64,
) -> Result<LqrDesign, LqrError> {
    design_with_actuator(
        model,
        weights,
        dt_s,
        &ActuatorDesignModel::nominal(actuator_bandwidth_hz),
    )
}

/// Designs K for `model` at `dt_s` with `weights` and, with `weights.actuator_model`, the
/// actuator `actuator` in the design model (an identified one: its gain, valve order and
/// delay; the design then carries [`LqrDesign::compensation`] unless it is nominal in
/// all but gain and bandwidth).
pub fn design_with_actuator(
    model: &HalfCarModel,
    weights: &LqrWeights,
    dt_s: f64,
    actuator: &ActuatorDesignModel,
) -> Result<LqrDesign, LqrError> {
    weights.validate()?;
    if weights.actuator_model {
        actuator.validate(dt_s).map_err(LqrError::BadActuator)?;
    }
    let (ad, bd) = discretise_zoh(&model.a, &(model.b * FORCE_SCALE_N), dt_s);
    let wk_filter = (weights.body_acc_wk > 0.0).then(|| WkFilterModel::new(dt_s));
    let [a, b, q, r, n] = if let Some(filter) = &wk_filter {
        with_wk_filter(model, weights, filter, &ad, &bd, dt_s, actuator)
    } else if weights.actuator_model {
        augmented(model, weights, &ad, &bd, dt_s, actuator)
    } else {
        let (q, r, n) = discrete_weights(model, weights);
        [
            DMatrix::from_column_slice(8, 8, ad.as_slice()),
            DMatrix::from_column_slice(8, 2, bd.as_slice()),
            q,
            r,
            n,
        ]
    };
    let (x, iterations) = solve_dare(&a, &b, &q, &r, &n)?;
    let s = &r + b.transpose() * &x * &b;
    let rhs = b.transpose() * &x * &a + n.transpose();
    let k_kn = s
        .lu()
        .solve(&rhs)
        .ok_or_else(|| LqrError::NoSolution("R + BᵀXB is singular".into()))?;
    let relative_residual = dare_residual(&a, &b, &q, &r, &n, &x);
    let closed = &a - &b * &k_kn;
    let spectral_radius = spectral_radius(&closed);
    if spectral_radius.is_nan() || spectral_radius >= 1.0 {
        return Err(LqrError::NoSolution(format!(
            "the closed loop is not stable (spectral radius {spectral_radius})"
        )));
    }
    let mut k = [[0.0; 8]; 2];
    let mut k_force = [[0.0; 2]; 2];
    let actuator_states = if weights.actuator_model {
        actuator.states()
    } else {
        0
    };
    let force_states = actuator_states.min(2);
    for i in 0..2 {
        for j in 0..8 {
            k[i][j] = k_kn[(i, j)] * FORCE_SCALE_N;
        }
        for j in 0..force_states {
            // kN per kN: the same in N per N.
            k_force[i][j] = k_kn[(i, 8 + j)];
        }
    }
    let wk = wk_filter.map(|filter| {
        let (c, d, _) = outputs(model, weights);
        WkDesign {
            filter,
            c_acc: core::array::from_fn(|j| c[(0, j)]),
            d_acc_per_n: core::array::from_fn(|j| d[(0, j)] / FORCE_SCALE_N),
            k_wk: core::array::from_fn(|i| {
                core::array::from_fn(|j| k_kn[(i, 8 + actuator_states + j)] * FORCE_SCALE_N)
            }),
        }
    });
    Ok(LqrDesign {
        weights: *weights,
        dt_s,
        k,
        k_force,
        relative_residual,
        spectral_radius,
        iterations,
        wk,
        compensation: (actuator_states > 2)
            .then(|| ActuatorCompensation::from_gain(*actuator, &k_kn, dt_s)),
    })
}

/// The design model augmented with the Wk filter (and, with `actuator_model`, the
/// actuator as in [`augmented`]): ξ = [z, (f), w], input u (kN). The filter is driven by
/// the sampled body acceleration a = C_a z + D_a f (f the applied-force state with the
/// actuator model, the input without), and the cost adds `body_acc_wk`·a_w² with
/// a_w = C_w w + D_w a, feedthrough included (Q, R, N as in the module doc).
fn with_wk_filter(
    model: &HalfCarModel,
    w: &LqrWeights,
    filter: &WkFilterModel,
    ad: &SystemMatrix,
    bd: &InputMatrix,
    dt_s: f64,
    actuator: &ActuatorDesignModel,
) -> [DMatrix<f64>; 5] {
    let (c, d, wm) = outputs(model, w);
    // The base model and its cost outputs y = C_y ξ + D_y u; the acceleration row
    // a = C_ab ξ + D_ab u.
    let (base_a, base_b, cy, dy, c_ab, d_ab) = if w.actuator_model {
        let [a, b, ..] = augmented(model, w, ad, bd, dt_s, actuator);
        let mut cy = DMatrix::<f64>::zeros(OUTPUTS, a.nrows());
        cy.view_mut((0, 0), (OUTPUTS, 8)).copy_from(&c);
        cy.view_mut((0, 8), (OUTPUTS, 2)).copy_from(&d);
        let c_ab = cy.rows(0, 1).into_owned();
        (
            a,
            b,
            cy,
            DMatrix::zeros(OUTPUTS, 2),
            c_ab,
            DMatrix::zeros(1, 2),
        )
    } else {
        let cy = DMatrix::from_column_slice(OUTPUTS, 8, c.as_slice());
        let dy = DMatrix::from_column_slice(OUTPUTS, 2, d.as_slice());
        let (c_ab, d_ab) = (cy.rows(0, 1).into_owned(), dy.rows(0, 1).into_owned());
        (
            DMatrix::from_column_slice(8, 8, ad.as_slice()),
            DMatrix::from_column_slice(8, 2, bd.as_slice()),
            cy,
            dy,
            c_ab,
            d_ab,
        )
    };
    let nb = base_a.nrows();
    let n = nb + WK_STATES;
    let aw = DMatrix::from_fn(WK_STATES, WK_STATES, |i, j| filter.a[i][j]);
    let bw = DMatrix::from_fn(WK_STATES, 1, |i, _| filter.b[i]);
    let cw = DMatrix::from_fn(1, WK_STATES, |_, j| filter.c[j]);
    let mut a = DMatrix::<f64>::zeros(n, n);
    a.view_mut((0, 0), (nb, nb)).copy_from(&base_a);
    a.view_mut((nb, 0), (WK_STATES, nb))
        .copy_from(&(&bw * &c_ab));
    a.view_mut((nb, nb), (WK_STATES, WK_STATES)).copy_from(&aw);
    let mut b = DMatrix::<f64>::zeros(n, 2);
    b.view_mut((0, 0), (nb, 2)).copy_from(&base_b);
    b.view_mut((nb, 0), (WK_STATES, 2))
        .copy_from(&(&bw * &d_ab));
    // Outputs: the plain ones, then a_w.
    let mut ya = DMatrix::<f64>::zeros(OUTPUTS + 1, n);
    ya.view_mut((0, 0), (OUTPUTS, nb)).copy_from(&cy);
    ya.view_mut((OUTPUTS, 0), (1, nb))
        .copy_from(&(&c_ab * filter.d));
    ya.view_mut((OUTPUTS, nb), (1, WK_STATES)).copy_from(&cw);
    let mut yd = DMatrix::<f64>::zeros(OUTPUTS + 1, 2);
    yd.view_mut((0, 0), (OUTPUTS, 2)).copy_from(&dy);
    yd.view_mut((OUTPUTS, 0), (1, 2))
        .copy_from(&(&d_ab * filter.d));
    let mut wy = DMatrix::<f64>::zeros(OUTPUTS + 1, OUTPUTS + 1);
    wy.view_mut((0, 0), (OUTPUTS, OUTPUTS))
        .copy_from(&DMatrix::from_column_slice(OUTPUTS, OUTPUTS, wm.as_slice()));
    wy[(OUTPUTS, OUTPUTS)] = w.body_acc_wk;
    let q = ya.transpose() * &wy * &ya;
    let q = (&q + q.transpose()) * 0.5;
    let r = yd.transpose() * &wy * &yd + DMatrix::<f64>::identity(2, 2) * w.force;
    let nn = ya.transpose() * &wy * &yd;
    [a, b, q, r, nn]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::VehicleParams;

    fn weights() -> LqrWeights {
        LqrWeights {
            body_acc: 1.0,
            body_velocity: 0.0,
            pitch: 1e3,
            pitch_rate: 10.0,
            suspension_travel: 1e3,
            tyre_deflection: 1e4,
            force: 1e-2,
            body_acc_wk: 0.0,
            actuator_model: false,
        }
    }

    #[test]
    fn zoh_matches_a_fine_euler_integration() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let dt = 1e-3;
        let (ad, bd) = discretise_zoh(&model.a, &model.b, dt);
        // (I + A h)^n with n = 1000 sub-steps approximates e^{A dt} to O(h).
        let n = 1000;
        let h = dt / n as f64;
        let mut phi = SystemMatrix::identity();
        let mut gamma = InputMatrix::zeros();
        for _ in 0..n {
            gamma += phi * model.b * h;
            phi = (SystemMatrix::identity() + model.a * h) * phi;
        }
        assert!((ad - phi).norm() < 1e-4 * ad.norm(), "A_d");
        assert!((bd - gamma).norm() < 1e-3 * bd.norm(), "B_d");
    }

    #[test]
    fn dare_residual_is_small_and_the_closed_loop_is_stable() {
        let model = HalfCarModel::new(&VehicleParams::default());
        for w in [
            weights(),
            LqrWeights {
                body_acc: 10.0,
                force: 1e-3,
                ..weights()
            },
            LqrWeights {
                tyre_deflection: 0.0,
                suspension_travel: 0.0,
                ..weights()
            },
            LqrWeights {
                actuator_model: true,
                ..weights()
            },
        ] {
            let d = design(&model, &w, 1e-3, 50.0).unwrap();
            assert!(
                d.relative_residual < 1e-9,
                "residual {}",
                d.relative_residual
            );
            assert!(d.spectral_radius < 1.0, "rho {}", d.spectral_radius);
            if w.actuator_model {
                assert!(d.k_force.iter().flatten().any(|v| *v != 0.0));
                continue;
            }
            // Recompute the closed loop independently of design().
            let (ad, bd) = discretise_zoh(&model.a, &model.b, 1e-3);
            let k = SMatrix::<f64, 2, 8>::from_fn(|i, j| d.k[i][j]);
            let rho = (ad - bd * k)
                .complex_eigenvalues()
                .iter()
                .map(|l| l.norm())
                .fold(0.0, f64::max);
            assert!(rho < 1.0, "closed-loop spectral radius {rho}");
        }
    }

    #[test]
    fn the_gain_is_optimal_against_perturbations() {
        // The LQR cost from a fixed initial state rises for any perturbed gain.
        let model = HalfCarModel::new(&VehicleParams::default());
        let w = weights();
        let d = design(&model, &w, 1e-3, 50.0).unwrap();
        let (ad, bd) = discretise_zoh(&model.a, &model.b, 1e-3);
        let (c, dd, wm) = outputs(&model, &w);
        let cost = |k: &SMatrix<f64, 2, 8>| {
            let mut z = nalgebra::SVector::<f64, 8>::zeros();
            z[idx::XC] = 0.01;
            z[idx::PITCH] = 0.005;
            z[idx::X1_DOT] = 0.5;
            let mut j = 0.0;
            for _ in 0..20_000 {
                let u = -k * z;
                let y = c * z + dd * (u / FORCE_SCALE_N);
                j +=
                    (y.transpose() * wm * y)[(0, 0)] + w.force * (u / FORCE_SCALE_N).norm_squared();
                z = ad * z + bd * u;
            }
            j
        };
        let k = SMatrix::<f64, 2, 8>::from_fn(|i, j| d.k[i][j]);
        let j0 = cost(&k);
        for (i, j) in [(0, 0), (1, 5), (0, 6), (1, 4)] {
            for f in [0.9, 1.1] {
                let mut kp = k;
                kp[(i, j)] *= f;
                assert!(
                    cost(&kp) >= j0 * (1.0 - 1e-9),
                    "K[{i},{j}]·{f} lowered the cost"
                );
            }
        }
    }

    /// A comfort design on top of `weights()` (the Wk weight at 30× body_acc, as the
    /// preset's order of magnitude).
    fn comfort(actuator_model: bool) -> LqrWeights {
        LqrWeights {
            body_acc_wk: 30.0,
            actuator_model,
            ..weights()
        }
    }

    /// The Wk-augmented design model of `w` at `dt` (50 Hz actuator) as [A, B, Q, R, N],
    /// its DARE solution X and the gain K = (R + BᵀXB)⁻¹(BᵀXA + Nᵀ), in kN, built here
    /// and not read from `design`.
    fn wk_augmented_gain(
        model: &HalfCarModel,
        w: &LqrWeights,
        dt: f64,
    ) -> ([DMatrix<f64>; 5], DMatrix<f64>, DMatrix<f64>) {
        let filter = WkFilterModel::new(dt);
        let (ad, bd) = discretise_zoh(&model.a, &(model.b * FORCE_SCALE_N), dt);
        let [a, b, q, r, n] = with_wk_filter(
            model,
            w,
            &filter,
            &ad,
            &bd,
            dt,
            &ActuatorDesignModel::nominal(50.0),
        );
        let (x, _) = solve_dare(&a, &b, &q, &r, &n).unwrap();
        let s = &r + b.transpose() * &x * &b;
        let k = s
            .lu()
            .solve(&(b.transpose() * &x * &a + n.transpose()))
            .unwrap();
        ([a, b, q, r, n], x, k)
    }

    #[test]
    fn the_wk_realisation_is_the_metric_filter_and_matches_annex_a() {
        let dt = 1e-3;
        let ss = WkFilterModel::new(dt);
        let mut metric = crate::comfort::WeightingFilter::new(crate::comfort::IsoWeighting::Wk, dt);
        // Time domain: the same output sample by sample on a broadband input.
        let mut w = [0.0; WK_STATES];
        let mut worst = 0.0f64;
        let mut peak = 0.0f64;
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        for k in 0..20_000 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let noise = (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            let x = noise + (2.0 * std::f64::consts::PI * 1.3 * k as f64 * dt).sin();
            let (y_ss, y_metric) = (ss.step(&mut w, x), metric.step(x));
            worst = worst.max((y_ss - y_metric).abs());
            peak = peak.max(y_metric.abs());
        }
        assert!(
            worst < 1e-9 * peak,
            "state space vs biquads: {worst} of {peak}"
        );
        // Frequency domain, 0.5–80 Hz: the digital biquads to 1e-9, and Annex A's
        // analogue Wk (Ht·Hs with the band limits) within 1.5%, the tolerance the
        // standard's Table 3 test of `comfort` uses.
        for i in 0..=60 {
            let f = 0.5 * (80.0f64 / 0.5).powf(i as f64 / 60.0);
            let g = ss.gain(f, dt);
            let digital = metric.gain(f);
            let analog = crate::comfort::IsoWeighting::Wk.analog_gain(f);
            assert!(
                (g / digital - 1.0).abs() < 1e-9,
                "{f} Hz: {g} vs biquads {digital}"
            );
            assert!(
                (g / analog - 1.0).abs() < 0.015,
                "{f} Hz: {g} vs Annex A {analog}"
            );
        }
    }

    /// The closed loop of the design model [z, (f), w] in N built from what the law runs:
    /// K, K_f, K_w, the filter and its drive C_a, D_a from `d`, the ZOH plant per N and,
    /// with `actuator_model`, the lag with its one-cycle delay.
    fn runtime_closed_loop(
        model: &HalfCarModel,
        d: &LqrDesign,
        dt: f64,
        bandwidth_hz: f64,
    ) -> DMatrix<f64> {
        let actuator_model = d.weights.actuator_model;
        let wk = d.wk.expect("a comfort design");
        let (ad, bd) = discretise_zoh(&model.a, &model.b, dt);
        let nf = if actuator_model { 2 } else { 0 };
        let n = 8 + nf + WK_STATES;
        let alpha = 1.0 - (-dt * 2.0 * std::f64::consts::PI * bandwidth_hz).exp();
        let k = DMatrix::from_fn(2, n, |i, j| match j {
            0..=7 => d.k[i][j],
            _ if j < 8 + nf => d.k_force[i][j - 8],
            _ => wk.k_wk[i][j - 8 - nf],
        });
        let mut m = DMatrix::<f64>::zeros(n, n);
        m.view_mut((0, 0), (8, 8)).copy_from(&ad);
        let ca = DMatrix::from_fn(1, 8, |_, j| wk.c_acc[j]);
        let da = DMatrix::from_fn(1, 2, |_, j| wk.d_acc_per_n[j]);
        let bw = DMatrix::from_fn(WK_STATES, 1, |i, _| wk.filter.b[i]);
        let fw = 8 + nf;
        m.view_mut((fw, fw), (WK_STATES, WK_STATES))
            .copy_from(&DMatrix::from_fn(WK_STATES, WK_STATES, |i, j| {
                wk.filter.a[i][j]
            }));
        m.view_mut((fw, 0), (WK_STATES, 8)).copy_from(&(&bw * &ca));
        let bd = DMatrix::from_column_slice(8, 2, bd.as_slice());
        if actuator_model {
            // z⁺ = A z + B f, f⁺ = (1 − α) f + α u, w⁺ = A_w w + B_w (C_a z + D_a f).
            m.view_mut((0, 8), (8, 2)).copy_from(&bd);
            m.view_mut((fw, 8), (WK_STATES, 2)).copy_from(&(&bw * &da));
            let mut fr = DMatrix::<f64>::zeros(2, n);
            fr.view_mut((0, 8), (2, 2))
                .copy_from(&(DMatrix::<f64>::identity(2, 2) * (1.0 - alpha)));
            fr -= &k * alpha;
            m.view_mut((8, 0), (2, n)).copy_from(&fr);
        } else {
            // u = −K ξ applied directly: z⁺ = A z + B u, the filter sees D_a u.
            let top = m.view((0, 0), (8, n)).into_owned() - &bd * &k;
            m.view_mut((0, 0), (8, n)).copy_from(&top);
            let low = m.view((fw, 0), (WK_STATES, n)).into_owned() - &bw * &da * &k;
            m.view_mut((fw, 0), (WK_STATES, n)).copy_from(&low);
        }
        m
    }

    #[test]
    fn the_comfort_design_solves_its_dare_and_stabilises_the_augmented_loop() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let dt = 1e-3;
        for actuator_model in [false, true] {
            let w = comfort(actuator_model);
            let d = design(&model, &w, dt, 50.0).unwrap();
            assert!(
                d.relative_residual < 1e-9,
                "residual {}",
                d.relative_residual
            );
            assert!(d.spectral_radius < 1.0, "rho {}", d.spectral_radius);
            let wk = d.wk.expect("body_acc_wk > 0 designs the filter gain");
            assert!(
                wk.k_wk.iter().flatten().any(|v| v.abs() > 1.0),
                "{:?}",
                wk.k_wk
            );
            // The closed loop rebuilt from what the law runs (N, not kN; the filter driven
            // by a = C_a z + D_a f from the design's C_a, D_a) has the design's spectrum.
            let m = runtime_closed_loop(&model, &d, dt, 50.0);
            let rho = spectral_radius(&m);
            assert!(
                (rho - d.spectral_radius).abs() < 1e-9,
                "actuator_model {actuator_model}: rebuilt {rho} vs design {}",
                d.spectral_radius
            );
        }
    }

    #[test]
    fn the_run_time_law_follows_the_design_closed_loop() {
        // controller::WeightedStateFeedback on the design's own discrete model (the ZOH
        // plant, the actuator lag with its one-cycle delay, no saturation) reproduces
        // ξ⁺ = M ξ of the augmented closed loop, filter state included: the law commands
        // from w_k and then advances the filter with a_k, as the design assumes.
        let model = HalfCarModel::new(&VehicleParams::default());
        let dt = 1e-3;
        let d = design(&model, &comfort(true), dt, 50.0).unwrap();
        let wk = d.wk.unwrap();
        let m = runtime_closed_loop(&model, &d, dt, 50.0);
        let mut law = controller::WeightedStateFeedback::new(
            controller::StateFeedback::new(d.k, d.k_force, 1e12),
            controller::WkFilter {
                a: wk.filter.a,
                b: wk.filter.b,
                c_acc: wk.c_acc,
                d_acc_per_n: wk.d_acc_per_n,
            },
            wk.k_wk,
        );
        let (ad, bd) = discretise_zoh(&model.a, &model.b, dt);
        let alpha = 1.0 - (-dt * 2.0 * std::f64::consts::PI * 50.0).exp();
        let mut z = nalgebra::SVector::<f64, 8>::zeros();
        z[idx::XC] = 0.01;
        z[idx::X1_DOT] = 0.5;
        z[idx::PITCH_RATE] = -0.2;
        let mut f = [300.0, -200.0];
        let mut xi = nalgebra::DVector::<f64>::zeros(m.nrows());
        xi.rows_mut(0, 8).copy_from(&z);
        xi[8] = f[0];
        xi[9] = f[1];
        let mut s = controller::SuspensionSensors::default();
        let mut worst = 0.0f64;
        for _ in 0..3000 {
            s.state = core::array::from_fn(|i| z[i]);
            s.actuator_force_n = f;
            let u = law.update(&s).force_request_n;
            z = ad * z + bd * nalgebra::Vector2::from(f);
            f = core::array::from_fn(|i| (1.0 - alpha) * f[i] + alpha * u[i]);
            xi = &m * &xi;
            let scale = xi.rows(0, 8).norm().max(1e-6);
            worst = worst.max((xi.rows(0, 8) - z).norm() / scale);
            let w = law.filter_state();
            let wscale = xi.rows(10, WK_STATES).norm().max(1e-6);
            let werr = (0..WK_STATES)
                .map(|i| (xi[10 + i] - w[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            worst = worst.max(werr / wscale);
        }
        assert!(worst < 1e-9, "law vs design closed loop: {worst}");
    }

    #[test]
    fn a_zero_wk_weight_is_the_old_design_and_the_filter_states_decouple() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let dt = 1e-3;
        for actuator_model in [false, true] {
            let w = LqrWeights {
                actuator_model,
                ..weights()
            };
            // The public path: no filter, no extra columns.
            let old = design(&model, &w, dt, 50.0).unwrap();
            assert!(old.wk.is_none());
            // The augmented model with a zero Wk weight: the filter is observed by nothing
            // in the cost, so X and K on the plant states are the old ones and K_w = 0.
            let ([a, ..], _, k) = wk_augmented_gain(&model, &w, dt);
            let nb = a.nrows() - WK_STATES;
            let k_old = DMatrix::from_fn(2, nb, |i, j| {
                if j < 8 {
                    old.k[i][j] / FORCE_SCALE_N
                } else {
                    old.k_force[i][j - 8]
                }
            });
            let k_plant = k.columns(0, nb).into_owned();
            assert!(
                (&k_plant - &k_old).norm() < 1e-9 * k_old.norm(),
                "{k_plant} vs {k_old}"
            );
            assert!(k.columns(nb, WK_STATES).norm() < 1e-9 * k_old.norm());
        }
    }

    #[test]
    fn the_comfort_gain_lowers_the_wk_cost_against_the_plain_gain() {
        // On the augmented model, the comfort K is optimal for the cost with the Wk term:
        // the plain K (K_w = 0) is a stabilising competitor and must cost more, and the
        // simulated cost of the comfort K is ξ0ᵀ X ξ0.
        let model = HalfCarModel::new(&VehicleParams::default());
        let dt = 1e-3;
        let w = comfort(true);
        let plain = design(
            &model,
            &LqrWeights {
                body_acc_wk: 0.0,
                ..w
            },
            dt,
            50.0,
        )
        .unwrap();
        let ([a, b, q, r, n], x, k) = wk_augmented_gain(&model, &w, dt);
        let mut k_plain = DMatrix::<f64>::zeros(2, a.nrows());
        for i in 0..2 {
            for j in 0..8 {
                k_plain[(i, j)] = plain.k[i][j] / FORCE_SCALE_N;
            }
            for j in 0..2 {
                k_plain[(i, 8 + j)] = plain.k_force[i][j];
            }
        }
        let mut xi0 = nalgebra::DVector::<f64>::zeros(a.nrows());
        xi0[idx::XC] = 0.01;
        xi0[idx::X1_DOT] = 0.5;
        xi0[idx::X2] = -0.01;
        let cost = |k: &DMatrix<f64>| {
            let mut xi = xi0.clone();
            let mut j = 0.0;
            for _ in 0..30_000 {
                let u = -(k * &xi);
                j += (xi.transpose() * &q * &xi)[(0, 0)]
                    + 2.0 * (xi.transpose() * &n * &u)[(0, 0)]
                    + (u.transpose() * &r * &u)[(0, 0)];
                xi = &a * &xi + &b * &u;
            }
            j
        };
        let (j_comfort, j_plain) = (cost(&k), cost(&k_plain));
        let j_riccati = (xi0.transpose() * &x * &xi0)[(0, 0)];
        assert!(
            (j_comfort / j_riccati - 1.0).abs() < 1e-6,
            "{j_comfort} vs {j_riccati}"
        );
        assert!(
            j_comfort < j_plain,
            "comfort {j_comfort} vs plain {j_plain}"
        );
    }

    #[test]
    fn rejects_a_negative_wk_weight() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let w = LqrWeights {
            body_acc_wk: -1.0,
            ..weights()
        };
        assert!(matches!(
            design(&model, &w, 1e-3, 50.0),
            Err(LqrError::BadWeight {
                field: "body_acc_wk",
                ..
            })
        ));
    }

    #[test]
    fn rejects_a_zero_force_weight() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let w = LqrWeights {
            force: 0.0,
            ..weights()
        };
        assert!(matches!(
            design(&model, &w, 1e-3, 50.0),
            Err(LqrError::BadWeight { field: "force", .. })
        ));
    }
}
