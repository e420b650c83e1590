//! Equations of motion (5)–(8) in matrix form (9) and state space (10), with the tyre model:
//! the paper's linear tyre, or a unilateral one whose total force never goes below zero
//! (the wheel leaves the road; [`HalfCarModel::contact`] says which wheels touch it).

use nalgebra::{Matrix4, Matrix4x2, SMatrix, SVector, Vector2, Vector4};

use crate::params::VehicleParams;

/// 8-state vector z = [xc, φ, x1, x2, ẋc, φ̇, ẋ1, ẋ2].
pub type StateVector = SVector<f64, 8>;
/// 8×8 system matrix.
pub type SystemMatrix = SMatrix<f64, 8, 8>;
/// 8×2 input matrix.
pub type InputMatrix = SMatrix<f64, 8, 2>;

/// Index of each state in [`StateVector`].
pub mod idx {
    /// Body bounce xc, m.
    pub const XC: usize = 0;
    /// Pitch φ, rad.
    pub const PITCH: usize = 1;
    /// Front wheel hop x1, m.
    pub const X1: usize = 2;
    /// Rear wheel hop x2, m.
    pub const X2: usize = 3;
    /// Body bounce velocity, m/s.
    pub const XC_DOT: usize = 4;
    /// Pitch rate, rad/s.
    pub const PITCH_RATE: usize = 5;
    /// Front wheel velocity, m/s.
    pub const X1_DOT: usize = 6;
    /// Rear wheel velocity, m/s.
    pub const X2_DOT: usize = 7;
}

/// The linear half-car model: M q̈ + C q̇ + K q = E_m y + B_m u with q = [xc, φ, x1, x2].
///
/// Sign conventions (Section III-D): displacements up positive, pitch nose-down positive,
/// road input up positive (a pothole is negative), actuator force u positive upward on
/// the body and downward on the wheel. Suspension deflections are
/// δ1 = xc − x1 − L1·φ and δ2 = xc − x2 + L2·φ (eqs. 2–3).
///
/// K and C are built as k·g·gᵀ from the deflection gradients g1 = [1, −L1, −1, 0] and
/// g2 = [1, L2, 0, −1]: this is eqs. (5)–(8) term by term, and it makes both matrices
/// symmetric by construction, which the modal analysis relies on.
#[derive(Clone, Debug, PartialEq)]
pub struct HalfCarModel {
    /// Vehicle parameters the matrices were built from.
    pub params: VehicleParams,
    /// Mass matrix M = diag(m, Iy, m1, m2).
    pub mass: Matrix4<f64>,
    /// Damping matrix C.
    pub damping: Matrix4<f64>,
    /// Stiffness matrix K (suspension plus tyres).
    pub stiffness: Matrix4<f64>,
    /// Road-input matrix E_m (tyre stiffness onto the wheels).
    pub road_input: Matrix4x2<f64>,
    /// Control-input matrix B_m (actuator force pairs).
    pub control_input: Matrix4x2<f64>,
    /// State matrix A = [[0, I], [−M⁻¹K, −M⁻¹C]].
    pub a: SystemMatrix,
    /// Control matrix B = [0; M⁻¹B_m].
    pub b: InputMatrix,
    /// Disturbance matrix E = [0; M⁻¹E_m].
    pub e: InputMatrix,
    pub(crate) coeffs: Coeffs,
    tyre: TyreModel,
    /// Static tyre loads [front, rear], N: what a unilateral tyre can give up.
    static_tyre_n: [f64; 2],
}

/// How a tyre carries load.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum TyreModel {
    /// kt·(y − x) at any deflection, tension included (the paper's eqs. (7)–(8)).
    #[default]
    Linear,
    /// The total force static + kt·(y − x) never goes below zero: the wheel leaves the
    /// road and flies free until it lands again.
    Unilateral,
}

/// Which tyres touch the road [front, rear].
pub type Contact = [bool; 2];

/// Scalar coefficients for the fast derivative.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Coeffs {
    pub(crate) l1: f64,
    pub(crate) l2: f64,
    pub(crate) k1: f64,
    pub(crate) k2: f64,
    pub(crate) c1: f64,
    pub(crate) c2: f64,
    pub(crate) kt1: f64,
    pub(crate) kt2: f64,
    pub(crate) inv_m: f64,
    pub(crate) inv_iy: f64,
    pub(crate) inv_m1: f64,
    pub(crate) inv_m2: f64,
}

impl HalfCarModel {
    /// Assembles M, C, K, E_m, B_m and the state-space matrices.
    ///
    /// `params` must already be validated ([`VehicleParams::validate`]); a zero mass
    /// here would give an infinite A.
    pub fn new(params: &VehicleParams) -> Self {
        let p = params;
        let (l1, l2) = (p.cg_to_front_axle_m, p.cg_to_rear_axle_m);
        let g1 = Vector4::new(1.0, -l1, -1.0, 0.0);
        let g2 = Vector4::new(1.0, l2, 0.0, -1.0);

        let mass = Matrix4::from_diagonal(&Vector4::new(
            p.sprung_mass_kg,
            p.pitch_inertia_kgm2,
            p.front_unsprung_mass_kg,
            p.rear_unsprung_mass_kg,
        ));
        let mut stiffness = g1 * g1.transpose() * p.front_spring_n_per_m
            + g2 * g2.transpose() * p.rear_spring_n_per_m;
        stiffness[(2, 2)] += p.front_tyre_n_per_m;
        stiffness[(3, 3)] += p.rear_tyre_n_per_m;
        let damping = g1 * g1.transpose() * p.front_damper_ns_per_m
            + g2 * g2.transpose() * p.rear_damper_ns_per_m;

        let mut road_input = Matrix4x2::zeros();
        road_input[(2, 0)] = p.front_tyre_n_per_m;
        road_input[(3, 1)] = p.rear_tyre_n_per_m;
        let mut control_input = Matrix4x2::zeros();
        control_input.set_column(0, &g1);
        control_input.set_column(1, &g2);

        let m_inv = Matrix4::from_diagonal(&mass.diagonal().map(|m| 1.0 / m));
        let mk = -(m_inv * stiffness);
        let mc = -(m_inv * damping);
        let mb = m_inv * control_input;
        let me = m_inv * road_input;

        let mut a = SystemMatrix::zeros();
        a.fixed_view_mut::<4, 4>(0, 4)
            .copy_from(&Matrix4::identity());
        a.fixed_view_mut::<4, 4>(4, 0).copy_from(&mk);
        a.fixed_view_mut::<4, 4>(4, 4).copy_from(&mc);
        let mut b = InputMatrix::zeros();
        b.fixed_view_mut::<4, 2>(4, 0).copy_from(&mb);
        let mut e = InputMatrix::zeros();
        e.fixed_view_mut::<4, 2>(4, 0).copy_from(&me);

        let coeffs = Coeffs {
            l1,
            l2,
            k1: p.front_spring_n_per_m,
            k2: p.rear_spring_n_per_m,
            c1: p.front_damper_ns_per_m,
            c2: p.rear_damper_ns_per_m,
            kt1: p.front_tyre_n_per_m,
            kt2: p.rear_tyre_n_per_m,
            inv_m: 1.0 / p.sprung_mass_kg,
            inv_iy: 1.0 / p.pitch_inertia_kgm2,
            inv_m1: 1.0 / p.front_unsprung_mass_kg,
            inv_m2: 1.0 / p.rear_unsprung_mass_kg,
        };
        Self {
            params: *p,
            mass,
            damping,
            stiffness,
            road_input,
            control_input,
            a,
            b,
            e,
            coeffs,
            tyre: TyreModel::Linear,
            static_tyre_n: p.static_tyre_load_n(),
        }
    }

    /// The same model with tyre model `tyre`.
    pub fn with_tyre(mut self, tyre: TyreModel) -> Self {
        self.tyre = tyre;
        self
    }

    /// The tyre model.
    pub fn tyre(&self) -> TyreModel {
        self.tyre
    }

    /// Which tyres carry load at state `z` on road `road_m`: always both for the linear
    /// tyre; for the unilateral one, those whose total force static + kt·(y − x) > 0.
    #[inline]
    pub fn contact(&self, z: &StateVector, road_m: &[f64; 2]) -> Contact {
        match self.tyre {
            TyreModel::Linear => [true; 2],
            TyreModel::Unilateral => {
                let c = &self.coeffs;
                [
                    self.static_tyre_n[0] + c.kt1 * (road_m[0] - z[2]) > 0.0,
                    self.static_tyre_n[1] + c.kt2 * (road_m[1] - z[3]) > 0.0,
                ]
            }
        }
    }

    /// ż = A z + B u + E y, evaluated term by term from eqs. (5)–(8).
    ///
    /// Equal to the matrix product (a test checks it) but about half the arithmetic,
    /// since A is mostly zeros; this runs four times per RK4 step on the 1 kHz path.
    #[inline]
    pub fn derivative(
        &self,
        z: &StateVector,
        force_n: &Vector2<f64>,
        road_m: &Vector2<f64>,
    ) -> StateVector {
        let contact = self.contact(z, &[road_m[0], road_m[1]]);
        self.derivative_in(z, force_n, road_m, contact)
    }

    /// ż with the tyre contact fixed to `contact` (a wheel off the road has no tyre
    /// force: its dynamic force is minus the static load). Each contact mode is smooth,
    /// so the integrator can step inside one mode at full order.
    #[inline]
    pub fn derivative_in(
        &self,
        z: &StateVector,
        force_n: &Vector2<f64>,
        road_m: &Vector2<f64>,
        contact: Contact,
    ) -> StateVector {
        let c = &self.coeffs;
        let (xc, ph, x1, x2, vc, w, v1, v2) = (z[0], z[1], z[2], z[3], z[4], z[5], z[6], z[7]);
        let d1 = xc - x1 - c.l1 * ph;
        let d2 = xc - x2 + c.l2 * ph;
        let dd1 = vc - v1 - c.l1 * w;
        let dd2 = vc - v2 + c.l2 * w;
        // Net force the front/rear suspension+actuator pair exerts on the wheel (up).
        let f1 = c.k1 * d1 + c.c1 * dd1 - force_n[0];
        let f2 = c.k2 * d2 + c.c2 * dd2 - force_n[1];
        StateVector::from([
            vc,
            w,
            v1,
            v2,
            -(f1 + f2) * c.inv_m,
            (c.l1 * f1 - c.l2 * f2) * c.inv_iy,
            (f1 - tyre_term(contact[0], c.kt1 * (x1 - road_m[0]), self.static_tyre_n[0]))
                * c.inv_m1,
            (f2 - tyre_term(contact[1], c.kt2 * (x2 - road_m[1]), self.static_tyre_n[1]))
                * c.inv_m2,
        ])
    }

    /// ż = A z + B u + E y by the matrices (reference for [`Self::derivative`]).
    pub fn derivative_by_matrices(
        &self,
        z: &StateVector,
        force_n: &Vector2<f64>,
        road_m: &Vector2<f64>,
    ) -> StateVector {
        self.a * z + self.b * force_n + self.e * road_m
    }

    /// Suspension deflections [δ1, δ2], m: the change of the body-to-wheel gap at each
    /// corner. Negative means the gap has closed (spring compressed beyond static).
    pub fn suspension_deflection_m(&self, z: &StateVector) -> [f64; 2] {
        let (l1, l2) = (
            self.params.cg_to_front_axle_m,
            self.params.cg_to_rear_axle_m,
        );
        [
            z[idx::XC] - z[idx::X1] - l1 * z[idx::PITCH],
            z[idx::XC] - z[idx::X2] + l2 * z[idx::PITCH],
        ]
    }

    /// Suspension deflection rates [δ̇1, δ̇2], m/s (eqs. 2–3).
    pub fn suspension_velocity_mps(&self, z: &StateVector) -> [f64; 2] {
        let (l1, l2) = (
            self.params.cg_to_front_axle_m,
            self.params.cg_to_rear_axle_m,
        );
        [
            z[idx::XC_DOT] - z[idx::X1_DOT] - l1 * z[idx::PITCH_RATE],
            z[idx::XC_DOT] - z[idx::X2_DOT] + l2 * z[idx::PITCH_RATE],
        ]
    }

    /// Absolute vertical body velocity at the front and rear suspension mounts, m/s.
    pub fn body_corner_velocity_mps(&self, z: &StateVector) -> [f64; 2] {
        let (l1, l2) = (
            self.params.cg_to_front_axle_m,
            self.params.cg_to_rear_axle_m,
        );
        [
            z[idx::XC_DOT] - l1 * z[idx::PITCH_RATE],
            z[idx::XC_DOT] + l2 * z[idx::PITCH_RATE],
        ]
    }

    /// Dynamic tyre forces kt·(y − x) [front, rear] (for the unilateral tyre never below
    /// minus the static load), N, positive when the tyre is
    /// compressed beyond its static load.
    pub fn dynamic_tyre_force_n(&self, z: &StateVector, road_m: &[f64; 2]) -> [f64; 2] {
        let f = [
            self.params.front_tyre_n_per_m * (road_m[0] - z[idx::X1]),
            self.params.rear_tyre_n_per_m * (road_m[1] - z[idx::X2]),
        ];
        match self.tyre {
            TyreModel::Linear => f,
            TyreModel::Unilateral => [
                f[0].max(-self.static_tyre_n[0]),
                f[1].max(-self.static_tyre_n[1]),
            ],
        }
    }

    /// Total mechanical energy ½q̇ᵀMq̇ + ½qᵀKq for zero road input, J.
    pub fn energy_j(&self, z: &StateVector) -> f64 {
        let q = z.fixed_rows::<4>(0);
        let v = z.fixed_rows::<4>(4);
        0.5 * (v.transpose() * self.mass * v)[(0, 0)]
            + 0.5 * (q.transpose() * self.stiffness * q)[(0, 0)]
    }
}

/// The wheel's tyre term kt·(x − y) in its equation of motion (minus the dynamic tyre
/// force): the spring in contact; off the road the dynamic force is minus the static
/// load (total zero), so the term is the static load. Continuous at the switch.
#[inline(always)]
fn tyre_term(contact: bool, kt_extension_n: f64, static_n: f64) -> f64 {
    if contact {
        kt_extension_n
    } else {
        static_n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> HalfCarModel {
        HalfCarModel::new(&VehicleParams::default())
    }

    #[test]
    fn matrices_are_symmetric() {
        let m = model();
        assert_eq!(m.stiffness, m.stiffness.transpose());
        assert_eq!(m.damping, m.damping.transpose());
    }

    /// Check the assembled matrices against eqs. (5)–(8) written out by hand.
    #[test]
    fn derivative_matches_printed_equations() {
        let p = VehicleParams::default();
        let m = model();
        let z = StateVector::from_column_slice(&[0.01, -0.02, 0.003, -0.004, 0.3, -0.1, 0.7, -0.5]);
        let u = Vector2::new(1200.0, -800.0);
        let y = Vector2::new(-0.03, 0.01);
        let dz = m.derivative(&z, &u, &y);

        let (xc, ph, x1, x2, xcd, phd, x1d, x2d) = (z[0], z[1], z[2], z[3], z[4], z[5], z[6], z[7]);
        let (l1, l2) = (p.cg_to_front_axle_m, p.cg_to_rear_axle_m);
        let d1 = xc - x1 - l1 * ph;
        let d1d = xcd - x1d - l1 * phd;
        let d2 = xc - x2 + l2 * ph;
        let d2d = xcd - x2d + l2 * phd;
        let (k1, k2, c1, c2) = (
            p.front_spring_n_per_m,
            p.rear_spring_n_per_m,
            p.front_damper_ns_per_m,
            p.rear_damper_ns_per_m,
        );
        let eq5 = (-k1 * d1 - c1 * d1d - k2 * d2 - c2 * d2d + u[0] + u[1]) / p.sprung_mass_kg;
        let eq6 = (l1 * (k1 * d1 + c1 * d1d - u[0]) - l2 * (k2 * d2 + c2 * d2d - u[1]))
            / p.pitch_inertia_kgm2;
        let eq7 = (-p.front_tyre_n_per_m * (x1 - y[0]) + k1 * d1 + c1 * d1d - u[0])
            / p.front_unsprung_mass_kg;
        let eq8 = (-p.rear_tyre_n_per_m * (x2 - y[1]) + k2 * d2 + c2 * d2d - u[1])
            / p.rear_unsprung_mass_kg;

        for (i, expected) in [xcd, phd, x1d, x2d, eq5, eq6, eq7, eq8]
            .into_iter()
            .enumerate()
        {
            let err = (dz[i] - expected).abs();
            assert!(
                err <= 1e-9 * expected.abs().max(1.0),
                "state {i}: {} vs {expected}",
                dz[i]
            );
        }
    }

    #[test]
    fn fast_derivative_equals_the_state_space_matrices() {
        let m = model();
        let z = StateVector::from_column_slice(&[0.02, 0.01, -0.01, 0.005, -0.4, 0.2, 1.1, -0.9]);
        let u = Vector2::new(-2500.0, 4000.0);
        let y = Vector2::new(0.05, -0.07);
        let fast = m.derivative(&z, &u, &y);
        let slow = m.derivative_by_matrices(&z, &u, &y);
        for i in 0..8 {
            assert!(
                (fast[i] - slow[i]).abs() <= 1e-9 * slow[i].abs().max(1.0),
                "state {i}: {} vs {}",
                fast[i],
                slow[i]
            );
        }
    }

    #[test]
    fn positive_pitch_compresses_front_and_extends_rear() {
        let m = model();
        let mut z = StateVector::zeros();
        z[idx::PITCH] = 0.01;
        let [d1, d2] = m.suspension_deflection_m(&z);
        assert!(d1 < 0.0 && d2 > 0.0, "δ1 = {d1}, δ2 = {d2}");
    }
}
