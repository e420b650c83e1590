//! The steady-state Kalman observer of the LQG law (std, designed once per config) and the
//! sensors a real car has, with seeded noise.
//!
//! Measurements y (6): the front and rear corner body accelerations, the front and rear
//! suspension deflections and the front and rear wheel accelerations,
//!
//! y = C z + D f + v,
//!
//! with f the applied actuator force (measured, so known to the observer) and v white
//! sensor noise of the configured standard deviations. The road is what the car cannot
//! measure, so the observer estimates it: its state is ξ = [z, y1, y2], the road heights
//! under the tyres modelled as a first-order Markov process (ẏ = −y/τ_r + w, τ_r =
//! `road_correlation_s`, a random walk over a pothole's few tens of ms, but detectable:
//! the common height of body, wheels and road is not otherwise observable). The design
//! model is the ZOH discretisation at the loop period, ξ⁺ = A_d ξ + B_d f + G_d w, with
//! the road's increment per sample of std `road_noise_m`. The prediction covariance P
//! solves the filter DARE
//!
//! P = A_d P A_dᵀ − A_d P Cᵀ (C P Cᵀ + V)⁻¹ C P A_dᵀ + G_d W G_dᵀ,
//!
//! the dual of the control DARE (solved by the same doubling), and the gain is
//! L = P Cᵀ (C P Cᵀ + V)⁻¹. The run-time filter (current-estimate form) is
//! ξ̂ = ξ̂⁻ + L (y − C ξ̂⁻ − D f), ξ̂⁻ ← A_d ξ̂ + B_d f; its prediction error evolves as
//! e⁺ = A_d (I − L C) e. The state feedback uses the first 8 components of ξ̂.

use nalgebra::{DMatrix, SMatrix};

use crate::integrator::PlantOutputs;
use crate::lqr::{dare_residual, solve_dare, spectral_radius, LqrError};
use crate::model::{idx, HalfCarModel};

/// Number of measurements.
pub const MEASUREMENTS: usize = 6;

/// Observer states: the 8 plant states and the 2 road heights.
pub const STATES: usize = 10;

/// Names of the measurements, in order (for reports and errors).
pub const MEASUREMENT_NAMES: [&str; MEASUREMENTS] = [
    "front corner body acceleration",
    "rear corner body acceleration",
    "front suspension deflection",
    "rear suspension deflection",
    "front wheel acceleration",
    "rear wheel acceleration",
];

/// `[controller.observer]`: which state the state feedback uses, the sensor noise and the
/// observer's process-noise model.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields, default))]
pub struct ObserverSpec {
    /// `none`: the full plant state (the ideal); `kalman`: estimated from the sensors.
    pub kind: ObserverKind,
    /// Std of each corner body accelerometer's noise, m/s².
    pub body_acc_noise_mps2: f64,
    /// Std of each suspension deflection sensor's noise, m.
    pub deflection_noise_m: f64,
    /// Std of each wheel accelerometer's noise, m/s².
    pub wheel_acc_noise_mps2: f64,
    /// Std of the road height's change under each tyre per sample, m: the observer's
    /// process noise (its design only; the real road is the configured profile).
    pub road_noise_m: f64,
    /// Correlation time τ_r of the road-height model, s.
    pub road_correlation_s: f64,
    /// Seed of the sensor noise (the same seed gives the same noise, run after run).
    pub seed: u64,
}

/// `controller.observer.kind`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum ObserverKind {
    /// State feedback on the true plant state.
    #[default]
    None,
    /// State feedback on a steady-state Kalman estimate from the six sensors.
    Kalman,
}

impl Default for ObserverSpec {
    /// No observer; when enabled, automotive-grade sensors: 0.05 m/s² accelerometers on the
    /// body, 0.5 m/s² on the wheels, 0.5 mm deflection sensors.
    fn default() -> Self {
        Self {
            kind: ObserverKind::None,
            body_acc_noise_mps2: 0.05,
            deflection_noise_m: 5e-4,
            wheel_acc_noise_mps2: 0.5,
            road_noise_m: 0.01,
            road_correlation_s: 1.0,
            seed: 1,
        }
    }
}

impl ObserverSpec {
    /// The noise stds per measurement, in [`MEASUREMENT_NAMES`] order.
    pub fn noise_std(&self) -> [f64; MEASUREMENTS] {
        let (a, d, w) = (
            self.body_acc_noise_mps2,
            self.deflection_noise_m,
            self.wheel_acc_noise_mps2,
        );
        [a, a, d, d, w, w]
    }

    /// Every std finite and > 0 (V and W must be positive definite for the filter DARE).
    pub fn validate(&self) -> Result<(), LqrError> {
        for (field, v) in [
            ("body_acc_noise_mps2", self.body_acc_noise_mps2),
            ("deflection_noise_m", self.deflection_noise_m),
            ("wheel_acc_noise_mps2", self.wheel_acc_noise_mps2),
            ("road_noise_m", self.road_noise_m),
            ("road_correlation_s", self.road_correlation_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(LqrError::BadWeight {
                    field,
                    value: v,
                    expected: "a finite standard deviation > 0",
                });
            }
        }
        Ok(())
    }
}

/// A designed observer: the discrete model and the steady-state gain.
#[derive(Clone, Debug, PartialEq)]
pub struct ObserverDesign {
    /// What it was designed for.
    pub spec: ObserverSpec,
    /// A_d of ξ = [z, y1, y2] (row-major).
    pub a: [[f64; STATES]; STATES],
    /// B_d, per N of applied force (row-major).
    pub b: [[f64; 2]; STATES],
    /// C of the measurements (row-major).
    pub c: [[f64; STATES]; MEASUREMENTS],
    /// D, per N of applied force (row-major).
    pub d: [[f64; 2]; MEASUREMENTS],
    /// The steady-state Kalman gain L (row-major, state units per measurement unit).
    pub l: [[f64; MEASUREMENTS]; STATES],
    /// ‖filter DARE residual‖_F / ‖P‖_F.
    pub relative_residual: f64,
    /// Largest |eigenvalue| of the prediction-error dynamics A_d (I − L C) (< 1: the
    /// estimate converges).
    pub spectral_radius: f64,
    /// The steady-state prediction error std of each state (√diag P), state units.
    pub error_std: [f64; STATES],
}

/// The augmented continuous model ξ̇ = A ξ + B f (f in N) of ξ = [z, y1, y2].
fn augmented(
    model: &HalfCarModel,
    road_correlation_s: f64,
) -> (SMatrix<f64, STATES, STATES>, SMatrix<f64, STATES, 2>) {
    let mut a = SMatrix::<f64, STATES, STATES>::zeros();
    a.fixed_view_mut::<8, 8>(0, 0).copy_from(&model.a);
    a.fixed_view_mut::<8, 2>(0, 8).copy_from(&model.e);
    a[(8, 8)] = -1.0 / road_correlation_s;
    a[(9, 9)] = -1.0 / road_correlation_s;
    let mut b = SMatrix::<f64, STATES, 2>::zeros();
    b.fixed_view_mut::<8, 2>(0, 0).copy_from(&model.b);
    (a, b)
}

/// The measurement map y = C ξ + D f (f in N) of `model`, ξ = [z, y1, y2].
pub fn measurement_model(
    model: &HalfCarModel,
) -> (
    SMatrix<f64, MEASUREMENTS, STATES>,
    SMatrix<f64, MEASUREMENTS, 2>,
) {
    let (l1, l2) = (
        model.params.cg_to_front_axle_m,
        model.params.cg_to_rear_axle_m,
    );
    // The acceleration rows need the road's part (the tyre force), so they come from the
    // augmented A; the time constant does not enter them.
    let (a, b) = augmented(model, 1.0);
    let mut c = SMatrix::<f64, MEASUREMENTS, STATES>::zeros();
    let mut d = SMatrix::<f64, MEASUREMENTS, 2>::zeros();
    // Corner accelerations of the body: ẍc ∓ L φ̈ (front at −L1, rear at +L2).
    for (row, lever) in [(0, -l1), (1, l2)] {
        c.row_mut(row)
            .copy_from(&(a.row(idx::XC_DOT) + a.row(idx::PITCH_RATE) * lever));
        d.row_mut(row)
            .copy_from(&(b.row(idx::XC_DOT) + b.row(idx::PITCH_RATE) * lever));
    }
    c[(2, idx::XC)] = 1.0;
    c[(2, idx::X1)] = -1.0;
    c[(2, idx::PITCH)] = -l1;
    c[(3, idx::XC)] = 1.0;
    c[(3, idx::X2)] = -1.0;
    c[(3, idx::PITCH)] = l2;
    for (row, s) in [(4, idx::X1_DOT), (5, idx::X2_DOT)] {
        c.row_mut(row).copy_from(&a.row(s));
        d.row_mut(row).copy_from(&b.row(s));
    }
    (c, d)
}

/// The noiseless measurements of a plant sample (what [`measurement_model`] predicts for
/// the linear tyre).
pub fn measure(model: &HalfCarModel, out: &PlantOutputs) -> [f64; MEASUREMENTS] {
    let (l1, l2) = (
        model.params.cg_to_front_axle_m,
        model.params.cg_to_rear_axle_m,
    );
    [
        out.body_acc_mps2 - l1 * out.pitch_acc_radps2,
        out.body_acc_mps2 + l2 * out.pitch_acc_radps2,
        out.suspension_deflection_m[0],
        out.suspension_deflection_m[1],
        out.wheel_acc_mps2[0],
        out.wheel_acc_mps2[1],
    ]
}

/// Designs the steady-state observer for `model` at `dt_s`.
pub fn design_observer(
    model: &HalfCarModel,
    spec: &ObserverSpec,
    dt_s: f64,
) -> Result<ObserverDesign, LqrError> {
    spec.validate()?;
    let (ac, bc) = augmented(model, spec.road_correlation_s);
    // Exact ZOH of the augmented model via the matrix exponential of [[A, B], [0, 0]]·dt.
    let mut m = SMatrix::<f64, 12, 12>::zeros();
    m.fixed_view_mut::<STATES, STATES>(0, 0)
        .copy_from(&(ac * dt_s));
    m.fixed_view_mut::<STATES, 2>(0, STATES)
        .copy_from(&(bc * dt_s));
    let e = m.exp();
    let ad = e.fixed_view::<STATES, STATES>(0, 0).into_owned();
    let bd = e.fixed_view::<STATES, 2>(0, STATES).into_owned();
    let (c, d) = measurement_model(model);
    let a = DMatrix::from_column_slice(STATES, STATES, ad.as_slice());
    let cm = DMatrix::from_column_slice(MEASUREMENTS, STATES, c.as_slice());
    // The road's increment per sample drives the road states; it reaches the car through A.
    let mut q = DMatrix::<f64>::zeros(STATES, STATES);
    q[(8, 8)] = spec.road_noise_m.powi(2);
    q[(9, 9)] = spec.road_noise_m.powi(2);
    let q = (&q + q.transpose()) * 0.5;
    let v = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
        MEASUREMENTS,
        spec.noise_std().iter().map(|s| s * s),
    ));
    let zero = DMatrix::<f64>::zeros(STATES, MEASUREMENTS);
    // The filter DARE is the control DARE of (Aᵀ, Cᵀ).
    let (at, ct) = (a.transpose(), cm.transpose());
    let (p, _) = solve_dare(&at, &ct, &q, &v, &zero)?;
    let relative_residual = dare_residual(&at, &ct, &q, &v, &zero, &p);
    let s = &cm * &p * cm.transpose() + &v;
    // L = P Cᵀ S⁻¹, i.e. Lᵀ = S⁻¹ C P (S and P symmetric).
    let lt = s
        .lu()
        .solve(&(&cm * &p))
        .ok_or_else(|| LqrError::NoSolution("C P Cᵀ + V is singular".into()))?;
    let l = lt.transpose();
    let err = &a * (DMatrix::<f64>::identity(STATES, STATES) - &l * &cm);
    let spectral_radius = spectral_radius(&err);
    if spectral_radius.is_nan() || spectral_radius >= 1.0 {
        return Err(LqrError::NoSolution(format!(
            "the observer error dynamics are not stable (spectral radius {spectral_radius})"
        )));
    }
    Ok(ObserverDesign {
        spec: *spec,
        a: core::array::from_fn(|i| core::array::from_fn(|j| ad[(i, j)])),
        b: core::array::from_fn(|i| core::array::from_fn(|j| bd[(i, j)])),
        c: core::array::from_fn(|i| core::array::from_fn(|j| c[(i, j)])),
        d: core::array::from_fn(|i| core::array::from_fn(|j| d[(i, j)])),
        l: core::array::from_fn(|i| core::array::from_fn(|j| l[(i, j)])),
        relative_residual,
        spectral_radius,
        error_std: core::array::from_fn(|i| p[(i, i)].max(0.0).sqrt()),
    })
}

/// The closed loop of the bench's linear model with the LQG law: the car and the road
/// model ξ (10), the measured force f (2, the 50 Hz lag at `actuator_bandwidth_hz` with
/// one cycle of delay, f⁺ = (1 − α) f + α c) and the observer's prediction ξ̂⁻ (10), with
/// c = −K x̂ − K_f f; with the comfort design also the Wk filter w (8) on the estimated
/// body acceleration C_a x̂ + D_a f, and c has −K_w w. Returns its transition matrix
/// (22×22, or 30×30 with the filter) and largest |eigenvalue| (< 1: stable; no noise,
/// saturation or slew limit).
pub fn lqg_closed_loop(
    lqr: &crate::lqr::LqrDesign,
    obs: &ObserverDesign,
    actuator_bandwidth_hz: f64,
) -> (DMatrix<f64>, f64) {
    let nw = if lqr.wk.is_some() {
        crate::lqr::WK_STATES
    } else {
        0
    };
    let n = 2 * STATES + 2 + nw;
    let alpha = 1.0 - (-lqr.dt_s * 2.0 * core::f64::consts::PI * actuator_bandwidth_hz).exp();
    let a = DMatrix::from_fn(STATES, STATES, |i, j| obs.a[i][j]);
    let b = DMatrix::from_fn(STATES, 2, |i, j| obs.b[i][j]);
    let c = DMatrix::from_fn(MEASUREMENTS, STATES, |i, j| obs.c[i][j]);
    let l = DMatrix::from_fn(STATES, MEASUREMENTS, |i, j| obs.l[i][j]);
    // K on ξ̂ (zero on the road states) and K_f.
    let k = DMatrix::from_fn(2, STATES, |i, j| if j < 8 { lqr.k[i][j] } else { 0.0 });
    let kf = DMatrix::from_fn(2, 2, |i, j| lqr.k_force[i][j]);
    // ξ̂ = L C ξ + (I − L C) ξ̂⁻ (the D f terms cancel: f is known).
    let lc = &l * &c;
    let i_lc = DMatrix::<f64>::identity(STATES, STATES) - &lc;
    let (xi, f, p) = (0, STATES, STATES + 2);
    let mut m = DMatrix::<f64>::zeros(n, n);
    m.view_mut((xi, xi), (STATES, STATES)).copy_from(&a);
    m.view_mut((xi, f), (STATES, 2)).copy_from(&b);
    // c = −K L C ξ − K (I − L C) ξ̂⁻ − K_f f.
    let c_xi = -(&k * &lc);
    let c_p = -(&k * &i_lc);
    let c_f = -&kf;
    m.view_mut((f, xi), (2, STATES)).copy_from(&(&c_xi * alpha));
    m.view_mut((f, p), (2, STATES)).copy_from(&(&c_p * alpha));
    m.view_mut((f, f), (2, 2))
        .copy_from(&(DMatrix::<f64>::identity(2, 2) * (1.0 - alpha) + &c_f * alpha));
    // ξ̂⁻⁺ = A ξ̂ + B f.
    m.view_mut((p, xi), (STATES, STATES)).copy_from(&(&a * &lc));
    m.view_mut((p, p), (STATES, STATES))
        .copy_from(&(&a * &i_lc));
    m.view_mut((p, f), (STATES, 2)).copy_from(&b);
    if let Some(wk) = &lqr.wk {
        let w = p + STATES;
        let kw = DMatrix::from_fn(2, nw, |i, j| wk.k_wk[i][j]);
        m.view_mut((f, w), (2, nw)).copy_from(&(-&kw * alpha));
        // w⁺ = A_w w + B_w (C_a x̂ + D_a f), x̂ as above.
        let bw = DMatrix::from_fn(nw, 1, |i, _| wk.filter.b[i]);
        let ca = DMatrix::from_fn(1, STATES, |_, j| if j < 8 { wk.c_acc[j] } else { 0.0 });
        let da = DMatrix::from_fn(1, 2, |_, j| wk.d_acc_per_n[j]);
        m.view_mut((w, xi), (nw, STATES))
            .copy_from(&(&bw * &ca * &lc));
        m.view_mut((w, p), (nw, STATES))
            .copy_from(&(&bw * &ca * &i_lc));
        m.view_mut((w, f), (nw, 2)).copy_from(&(&bw * &da));
        m.view_mut((w, w), (nw, nw))
            .copy_from(&DMatrix::from_fn(nw, nw, |i, j| wk.filter.a[i][j]));
    }
    let rho = spectral_radius(&m);
    (m, rho)
}

/// Seeded white Gaussian sensor noise (xorshift64* and Box–Muller): the same seed gives
/// the same sequence, so an LQG run is repeatable. O(1), no allocation.
#[derive(Clone, Copy, Debug)]
pub struct SensorNoise {
    std: [f64; MEASUREMENTS],
    state: u64,
    spare: Option<f64>,
}

impl SensorNoise {
    /// Noise with `std` per measurement from `seed` (0 is replaced by a fixed non-zero
    /// seed: xorshift has no zero state).
    pub fn new(std: [f64; MEASUREMENTS], seed: u64) -> Self {
        Self {
            std,
            state: if seed == 0 {
                0x9E37_79B9_7F4A_7C15
            } else {
                seed
            },
            spare: None,
        }
    }

    fn uniform(&mut self) -> f64 {
        self.state ^= self.state >> 12;
        self.state ^= self.state << 25;
        self.state ^= self.state >> 27;
        let r = self.state.wrapping_mul(0x2545_F491_4F6C_DD1D);
        // (0, 1]: ln is finite.
        ((r >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    fn gaussian(&mut self) -> f64 {
        if let Some(g) = self.spare.take() {
            return g;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let t = 2.0 * core::f64::consts::PI * u2;
        self.spare = Some(r * t.sin());
        r * t.cos()
    }

    /// Every std is 0: [`Self::corrupt`] adds nothing and draws nothing, so a caller may
    /// skip it.
    #[inline]
    pub fn is_silent(&self) -> bool {
        self.std == [0.0; MEASUREMENTS]
    }

    /// Adds one sample of noise to each measurement.
    #[inline]
    pub fn corrupt(&mut self, y: &mut [f64; MEASUREMENTS]) {
        // Without an observer every std is 0 (`ModelSetup::sensor_noise`): the draws would
        // add exactly nothing, and the bench calls this every cycle, so skip their ln, sqrt
        // and sin/cos.
        if self.is_silent() {
            return;
        }
        for (yi, std) in y.iter_mut().zip(self.std) {
            *yi += std * self.gaussian();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::VehicleParams;
    use crate::road::{RoadInput, RoadProfile};
    use crate::HalfCarPlant;

    fn spec() -> ObserverSpec {
        ObserverSpec {
            kind: ObserverKind::Kalman,
            ..ObserverSpec::default()
        }
    }

    #[test]
    fn the_filter_riccati_equation_is_solved_and_the_error_dynamics_are_stable() {
        let model = HalfCarModel::new(&VehicleParams::default());
        for s in [
            spec(),
            ObserverSpec {
                road_noise_m: 1e-4,
                ..spec()
            },
            ObserverSpec {
                body_acc_noise_mps2: 1.0,
                deflection_noise_m: 1e-2,
                ..spec()
            },
        ] {
            let d = design_observer(&model, &s, 1e-3).unwrap();
            assert!(d.relative_residual < 1e-9, "{}", d.relative_residual);
            // Recompute A_d (I − L C) from the stored arrays, independently of the design.
            let a = SMatrix::<f64, STATES, STATES>::from_fn(|i, j| d.a[i][j]);
            let l = SMatrix::<f64, STATES, 6>::from_fn(|i, j| d.l[i][j]);
            let c = SMatrix::<f64, 6, STATES>::from_fn(|i, j| d.c[i][j]);
            let rho = (a * (SMatrix::<f64, STATES, STATES>::identity() - l * c))
                .complex_eigenvalues()
                .iter()
                .map(|x| x.norm())
                .fold(0.0, f64::max);
            assert!(rho < 1.0, "error dynamics rho {rho}");
            assert!((rho - d.spectral_radius).abs() < 1e-9);
        }
    }

    #[test]
    fn more_sensor_noise_means_a_smaller_gain_and_a_larger_error() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let quiet = design_observer(&model, &spec(), 1e-3).unwrap();
        let noisy = design_observer(
            &model,
            &ObserverSpec {
                body_acc_noise_mps2: 5.0,
                deflection_noise_m: 5e-2,
                wheel_acc_noise_mps2: 50.0,
                ..spec()
            },
            1e-3,
        )
        .unwrap();
        // The filter trusts noisier sensors less: a smaller gain overall, a larger error.
        let norm = |l: &[[f64; 6]; STATES]| l.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
        assert!(norm(&noisy.l) < norm(&quiet.l));
        for i in 0..STATES {
            assert!(noisy.error_std[i] > quiet.error_std[i], "state {i}");
        }
        assert!(noisy.error_std[idx::XC_DOT] > quiet.error_std[idx::XC_DOT]);
    }

    #[test]
    fn the_measurement_model_matches_the_plant_outputs_in_a_pothole() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let (c, d) = measurement_model(&model);
        let mut plant = HalfCarPlant::new(model.clone(), 1e-3);
        let pothole = RoadProfile::Pothole(crate::road::Haversine {
            start_m: 1.0,
            depth_m: 0.1,
            width_m: 0.3,
        });
        let road = RoadInput::new(pothole, 10.0, 2.7).unwrap();
        let f = [800.0, -300.0];
        // 115 ms: the front tyre is at the bottom of the pothole.
        for _ in 0..115 {
            plant.step(&road, f);
        }
        let out = plant.observe(&road, f);
        assert!(
            out.road_m[0] < -0.05,
            "not in the pothole: {:?}",
            out.road_m
        );
        let y = measure(&model, &out);
        let mut xi = [0.0; STATES];
        xi[..8].copy_from_slice(&out.state);
        xi[8..].copy_from_slice(&out.road_m);
        let z = nalgebra::SVector::<f64, STATES>::from(xi);
        let yp = c * z + d * nalgebra::Vector2::from(f);
        for i in 0..MEASUREMENTS {
            assert!(
                (y[i] - yp[i]).abs() < 1e-9 * (1.0 + y[i].abs()),
                "{}: {} vs {}",
                MEASUREMENT_NAMES[i],
                y[i],
                yp[i]
            );
        }
    }

    #[test]
    fn noise_is_repeatable_for_a_seed_and_has_the_configured_std() {
        let std = [0.05, 0.05, 5e-4, 5e-4, 0.5, 0.5];
        let (mut a, mut b, mut c) = (
            SensorNoise::new(std, 7),
            SensorNoise::new(std, 7),
            SensorNoise::new(std, 8),
        );
        let n = 20_000;
        let mut sum_sq = [0.0; MEASUREMENTS];
        let mut differs = false;
        for _ in 0..n {
            let (mut ya, mut yb, mut yc) = ([0.0; 6], [0.0; 6], [0.0; 6]);
            a.corrupt(&mut ya);
            b.corrupt(&mut yb);
            c.corrupt(&mut yc);
            assert_eq!(ya, yb);
            differs |= ya != yc;
            for i in 0..MEASUREMENTS {
                sum_sq[i] += ya[i] * ya[i];
            }
        }
        assert!(differs, "another seed gave the same noise");
        for i in 0..MEASUREMENTS {
            let s = (sum_sq[i] / n as f64).sqrt();
            assert!((s / std[i] - 1.0).abs() < 0.03, "{i}: std {s}");
        }
    }

    fn lqr() -> crate::lqr::LqrDesign {
        let w = crate::lqr::LqrWeights {
            body_acc: 1.0,
            pitch: 2905.0,
            pitch_rate: 75.92,
            suspension_travel: 1.1e-3,
            force: 0.63,
            actuator_model: true,
            ..crate::lqr::LqrWeights::default()
        };
        crate::lqr::design(
            &HalfCarModel::new(&VehicleParams::default()),
            &w,
            1e-3,
            50.0,
        )
        .unwrap()
    }

    #[test]
    fn the_lqg_closed_loop_is_stable_and_separates() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let obs = design_observer(&model, &spec(), 1e-3).unwrap();
        let k = lqr();
        let (m, rho) = lqg_closed_loop(&k, &obs, 50.0);
        assert!(rho < 1.0, "LQG closed loop rho {rho}");
        // Separation: the spectrum is the state feedback's (10, the LQR's own closed loop),
        // the observer error's (10) and the road model's two poles, which K does not see.
        let mut got: Vec<f64> = m.complex_eigenvalues().iter().map(|x| x.norm()).collect();
        let a = SMatrix::<f64, STATES, STATES>::from_fn(|i, j| obs.a[i][j]);
        let l = SMatrix::<f64, STATES, 6>::from_fn(|i, j| obs.l[i][j]);
        let c = SMatrix::<f64, 6, STATES>::from_fn(|i, j| obs.c[i][j]);
        let err = a * (SMatrix::<f64, STATES, STATES>::identity() - l * c);
        let mut want: Vec<f64> = err.complex_eigenvalues().iter().map(|x| x.norm()).collect();
        let alpha = 1.0 - (-1e-3 * 2.0 * core::f64::consts::PI * 50.0_f64).exp();
        let mut sf = SMatrix::<f64, 10, 10>::zeros();
        sf.fixed_view_mut::<8, 8>(0, 0)
            .copy_from(&a.fixed_view::<8, 8>(0, 0));
        sf.fixed_view_mut::<8, 2>(0, 8)
            .copy_from(&SMatrix::<f64, 8, 2>::from_fn(|i, j| obs.b[i][j]));
        for i in 0..2 {
            for j in 0..8 {
                sf[(8 + i, j)] = -alpha * k.k[i][j];
            }
            for j in 0..2 {
                sf[(8 + i, 8 + j)] =
                    -alpha * k.k_force[i][j] + if i == j { 1.0 - alpha } else { 0.0 };
            }
        }
        want.extend(sf.complex_eigenvalues().iter().map(|x| x.norm()));
        want.extend([a[(8, 8)], a[(9, 9)]]);
        got.sort_by(f64::total_cmp);
        want.sort_by(f64::total_cmp);
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "{got:?}\n{want:?}");
        }
        assert!(
            (sf.complex_eigenvalues()
                .iter()
                .map(|x| x.norm())
                .fold(0.0, f64::max)
                - k.spectral_radius)
                .abs()
                < 1e-9
        );
    }

    #[test]
    fn the_comfort_lqg_closed_loop_is_stable_and_separates() {
        // The comfort design (the Wk filter in the model, driven at run time by the
        // estimated acceleration): the 30-state loop's spectrum is the comfort state
        // feedback's (18, its design closed loop), the observer error's (10) and the road
        // model's two poles.
        let model = HalfCarModel::new(&VehicleParams::default());
        let obs = design_observer(&model, &spec(), 1e-3).unwrap();
        let w = crate::lqr::LqrWeights {
            body_acc_wk: 10.0,
            force: 4.3,
            ..lqr().weights
        };
        let k = crate::lqr::design(&model, &w, 1e-3, 50.0).unwrap();
        let wk = k.wk.expect("a comfort design");
        let (m, rho) = lqg_closed_loop(&k, &obs, 50.0);
        assert_eq!(m.nrows(), 2 * STATES + 2 + crate::lqr::WK_STATES);
        assert!(rho < 1.0, "comfort LQG closed loop rho {rho}");
        let mut got: Vec<f64> = m.complex_eigenvalues().iter().map(|x| x.norm()).collect();
        let a = DMatrix::from_fn(STATES, STATES, |i, j| obs.a[i][j]);
        let l = DMatrix::from_fn(STATES, 6, |i, j| obs.l[i][j]);
        let c = DMatrix::from_fn(6, STATES, |i, j| obs.c[i][j]);
        let err = &a * (DMatrix::<f64>::identity(STATES, STATES) - &l * &c);
        let mut want: Vec<f64> = err.complex_eigenvalues().iter().map(|x| x.norm()).collect();
        // The full-state comfort loop [z, f, w], built from the run-time pieces.
        let nw = crate::lqr::WK_STATES;
        let alpha = 1.0 - (-1e-3 * 2.0 * core::f64::consts::PI * 50.0_f64).exp();
        let mut sf = DMatrix::<f64>::zeros(10 + nw, 10 + nw);
        sf.view_mut((0, 0), (8, 8))
            .copy_from(&a.view((0, 0), (8, 8)));
        sf.view_mut((0, 8), (8, 2))
            .copy_from(&DMatrix::from_fn(8, 2, |i, j| obs.b[i][j]));
        for i in 0..2 {
            for j in 0..8 {
                sf[(8 + i, j)] = -alpha * k.k[i][j];
            }
            for j in 0..2 {
                sf[(8 + i, 8 + j)] =
                    -alpha * k.k_force[i][j] + if i == j { 1.0 - alpha } else { 0.0 };
            }
            for j in 0..nw {
                sf[(8 + i, 10 + j)] = -alpha * wk.k_wk[i][j];
            }
        }
        for i in 0..nw {
            for j in 0..8 {
                sf[(10 + i, j)] = wk.filter.b[i] * wk.c_acc[j];
            }
            for j in 0..2 {
                sf[(10 + i, 8 + j)] = wk.filter.b[i] * wk.d_acc_per_n[j];
            }
            for j in 0..nw {
                sf[(10 + i, 10 + j)] = wk.filter.a[i][j];
            }
        }
        let sf_rho = spectral_radius(&sf);
        assert!(
            (sf_rho - k.spectral_radius).abs() < 1e-9,
            "{sf_rho} vs {}",
            k.spectral_radius
        );
        want.extend(sf.complex_eigenvalues().iter().map(|x| x.norm()));
        want.extend([a[(8, 8)], a[(9, 9)]]);
        got.sort_by(f64::total_cmp);
        want.sort_by(f64::total_cmp);
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "{got:?}\n{want:?}");
        }
    }

    #[test]
    fn the_estimate_converges_on_a_noiseless_run() {
        // The run-time observer of the controller crate, on the plant through a pothole with
        // a force applied, from a wrong start. What the sensors see (deflections, the tyre
        // deflections through the wheel accelerations) converges fast; the common height and
        // heave velocity of car and road only through the road model's leak (τ_r = 1 s).
        let model = HalfCarModel::new(&VehicleParams::default());
        let obs = design_observer(&model, &spec(), 1e-3).unwrap();
        let mut o = controller::KalmanObserver::new(obs.a, obs.b, obs.c, obs.d, obs.l);
        let mut plant = HalfCarPlant::new(model.clone(), 1e-3);
        let pothole = RoadProfile::Pothole(crate::road::Haversine {
            start_m: 5.0,
            depth_m: 0.1,
            width_m: 0.3,
        });
        let road = RoadInput::new(pothole, 10.0, 2.7).unwrap();
        let mut z = crate::StateVector::zeros();
        z[idx::XC_DOT] = 0.3;
        z[idx::X1_DOT] = -0.5;
        plant.set_state(z);
        let (l1, l2) = (
            model.params.cg_to_front_axle_m,
            model.params.cg_to_rear_axle_m,
        );
        let relative = |x: &[f64]| {
            [
                x[0] - x[2] - l1 * x[1],
                x[0] - x[3] + l2 * x[1],
                x[2] - x[8],
                x[3] - x[9],
            ]
        };
        let (mut first, mut relative_late, mut all_late) = (0.0, 0.0_f64, 0.0_f64);
        for k in 0..15_000 {
            let f = [300.0 * (k as f64 * 0.01).sin(), -200.0];
            let out = plant.observe(&road, f);
            let xi = o.update(&measure(&model, &out), &f);
            let mut truth = [0.0; STATES];
            truth[..8].copy_from_slice(&out.state);
            truth[8..].copy_from_slice(&out.road_m);
            let e: Vec<f64> = xi.iter().zip(&truth).map(|(a, b)| a - b).collect();
            let e_max = e.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            if k == 0 {
                first = e_max;
            }
            // 1 s after the rear tyre left the pothole.
            if (2_000..3_000).contains(&k) {
                let r = relative(&e);
                relative_late = r.iter().fold(relative_late, |m, v| m.max(v.abs()));
            }
            if k >= 14_000 {
                all_late = all_late.max(e_max);
            }
            plant.step(&road, f);
        }
        assert!(first > 0.1, "the start was not wrong: {first}");
        // Below the deflection sensor's own noise std (0.5 mm) 1 s after the pothole.
        assert!(
            relative_late < 5e-4,
            "deflection estimate error {relative_late} m"
        );
        // The slow common mode has a time constant of about 2 s: 14 s take it down 500-fold.
        assert!(
            all_late < 2e-3 * first,
            "estimate error after 14 s {all_late} (start {first})"
        );
    }

    #[test]
    fn rejects_a_zero_noise() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let s = ObserverSpec {
            deflection_noise_m: 0.0,
            ..spec()
        };
        assert!(matches!(
            design_observer(&model, &s, 1e-3),
            Err(LqrError::BadWeight {
                field: "deflection_noise_m",
                ..
            })
        ));
    }
}
