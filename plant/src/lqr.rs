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

use nalgebra::{DMatrix, SMatrix};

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
    /// Largest |eigenvalue| of the closed loop A_d − B_d K (< 1: stable).
    pub spectral_radius: f64,
    /// Doubling iterations used.
    pub iterations: u32,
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

/// The plant augmented with the actuator: ξ = [z, f] (f the applied force, kN), input the
/// command c: z⁺ = A_d z + B_d f, f⁺ = (1 − α) f + α c with α = 1 − e^(−dt/τ). The cost
/// weights y = C z + D f and c, with no cross term.
fn augmented(
    model: &HalfCarModel,
    w: &LqrWeights,
    ad: &SystemMatrix,
    bd: &InputMatrix,
    dt_s: f64,
    bandwidth_hz: f64,
) -> [DMatrix<f64>; 5] {
    let alpha = 1.0 - (-dt_s * 2.0 * std::f64::consts::PI * bandwidth_hz).exp();
    let mut a = DMatrix::<f64>::zeros(10, 10);
    a.view_mut((0, 0), (8, 8)).copy_from(ad);
    a.view_mut((0, 8), (8, 2)).copy_from(bd);
    let mut b = DMatrix::<f64>::zeros(10, 2);
    for i in 0..2 {
        a[(8 + i, 8 + i)] = 1.0 - alpha;
        b[(8 + i, i)] = alpha;
    }
    let (c, d, wm) = outputs(model, w);
    let mut cd = DMatrix::<f64>::zeros(OUTPUTS, 10);
    cd.view_mut((0, 0), (OUTPUTS, 8)).copy_from(&c);
    cd.view_mut((0, 8), (OUTPUTS, 2)).copy_from(&d);
    let wm = DMatrix::from_column_slice(OUTPUTS, OUTPUTS, wm.as_slice());
    let q = cd.transpose() * wm * &cd;
    let r = DMatrix::<f64>::identity(2, 2) * w.force;
    [a, b, q, r, DMatrix::zeros(10, 2)]
}

/// Designs K for `model` at `dt_s` with `weights`; `actuator_bandwidth_hz` is used only
/// with `weights.actuator_model`.
pub fn design(
    model: &HalfCarModel,
    weights: &LqrWeights,
    dt_s: f64,
    actuator_bandwidth_hz: f64,
) -> Result<LqrDesign, LqrError> {
    weights.validate()?;
    let (ad, bd) = discretise_zoh(&model.a, &(model.b * FORCE_SCALE_N), dt_s);
    let [a, b, q, r, n] = if weights.actuator_model {
        augmented(model, weights, &ad, &bd, dt_s, actuator_bandwidth_hz)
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
    let spectral_radius = closed
        .complex_eigenvalues()
        .iter()
        .map(|l| l.norm())
        .fold(0.0, f64::max);
    if spectral_radius.is_nan() || spectral_radius >= 1.0 {
        return Err(LqrError::NoSolution(format!(
            "the closed loop is not stable (spectral radius {spectral_radius})"
        )));
    }
    let mut k = [[0.0; 8]; 2];
    let mut k_force = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..8 {
            k[i][j] = k_kn[(i, j)] * FORCE_SCALE_N;
        }
        for j in 0..k_kn.ncols() - 8 {
            // kN per kN: the same in N per N.
            k_force[i][j] = k_kn[(i, 8 + j)];
        }
    }
    Ok(LqrDesign {
        weights: *weights,
        dt_s,
        k,
        k_force,
        relative_residual,
        spectral_radius,
        iterations,
    })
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
