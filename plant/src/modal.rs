//! Modal analysis: undamped natural frequencies and mode shapes, damped eigenvalues,
//! and the time-domain check of Table 8 (simulated free vibration vs. eigenvalues).

use core::f64::consts::PI;

use nalgebra::{Matrix4, SymmetricEigen, Vector4};

use crate::integrator::HalfCarPlant;
use crate::model::{HalfCarModel, StateVector};
use crate::road::{RoadInput, RoadProfile};

/// Which degree of freedom dominates a mode (by kinetic-energy share).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DominantDof {
    /// Body bounce xc.
    BodyBounce,
    /// Body pitch φ.
    BodyPitch,
    /// Front wheel hop x1.
    FrontWheelHop,
    /// Rear wheel hop x2.
    RearWheelHop,
}

impl DominantDof {
    /// Human-readable name, as in Table 5.
    pub fn describe(self) -> &'static str {
        match self {
            DominantDof::BodyBounce => "body bounce",
            DominantDof::BodyPitch => "body pitch",
            DominantDof::FrontWheelHop => "front wheel hop",
            DominantDof::RearWheelHop => "rear wheel hop",
        }
    }
}

/// One undamped mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UndampedMode {
    /// Natural frequency ω, rad/s.
    pub omega_radps: f64,
    /// Natural frequency f, Hz.
    pub freq_hz: f64,
    /// Mode shape over [xc, φ, x1, x2], scaled so the largest |component| is 1.
    pub shape: [f64; 4],
    /// Kinetic-energy share of each DOF in the mode (sums to 1).
    pub energy_share: [f64; 4],
    /// Dominant DOF.
    pub dominant: DominantDof,
}

/// One damped mode from the eigenvalues of A (an underdamped complex pair).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DampedMode {
    /// Eigenvalue real part, 1/s.
    pub real: f64,
    /// Eigenvalue imaginary part (damped frequency ωd), rad/s (> 0).
    pub imag: f64,
    /// Undamped natural frequency |λ|, rad/s.
    pub omega_n_radps: f64,
    /// Damping ratio ζ = −Re(λ)/|λ|.
    pub damping_ratio: f64,
}

/// Full modal analysis result.
#[derive(Clone, Debug, PartialEq)]
pub struct ModalAnalysis {
    /// Undamped modes, ascending frequency.
    pub undamped: [UndampedMode; 4],
    /// Damped modes, ascending natural frequency. Overdamped (real) eigenvalues are
    /// reported in `overdamped_real` instead.
    pub damped: Vec<DampedMode>,
    /// Real eigenvalues of A (overdamped motion), 1/s.
    pub overdamped_real: Vec<f64>,
}

/// Solves K φ = ω² M φ via the symmetric form M^−½ K M^−½ and the eigenvalues of A.
pub fn analyse(model: &HalfCarModel) -> ModalAnalysis {
    let m_diag = model.mass.diagonal();
    let m_inv_sqrt = Matrix4::from_diagonal(&m_diag.map(|m| 1.0 / m.sqrt()));
    let s = m_inv_sqrt * model.stiffness * m_inv_sqrt;
    let eig = SymmetricEigen::new(s);
    let mut order: Vec<usize> = (0..4).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let undamped = core::array::from_fn(|k| {
        let i = order[k];
        let omega = eig.eigenvalues[i].max(0.0).sqrt();
        let phi: Vector4<f64> = m_inv_sqrt * eig.eigenvectors.column(i);
        let max = phi
            .iter()
            .fold(0.0f64, |a, v| if v.abs() > a.abs() { *v } else { a });
        let shape_v = phi / max;
        let ke: Vector4<f64> = phi.component_mul(&phi).component_mul(&m_diag);
        let total = ke.sum();
        let energy_share = core::array::from_fn(|j| ke[j] / total);
        let dom = (0..4).max_by(|&a, &b| ke[a].total_cmp(&ke[b])).unwrap_or(0);
        UndampedMode {
            omega_radps: omega,
            freq_hz: omega / (2.0 * PI),
            shape: core::array::from_fn(|j| shape_v[j]),
            energy_share,
            dominant: [
                DominantDof::BodyBounce,
                DominantDof::BodyPitch,
                DominantDof::FrontWheelHop,
                DominantDof::RearWheelHop,
            ][dom],
        }
    });

    let eigs = model.a.complex_eigenvalues();
    let mut damped: Vec<DampedMode> = eigs
        .iter()
        .filter(|l| l.im > 1e-9)
        .map(|l| {
            let wn = l.norm();
            DampedMode {
                real: l.re,
                imag: l.im,
                omega_n_radps: wn,
                damping_ratio: -l.re / wn,
            }
        })
        .collect();
    damped.sort_by(|a, b| a.omega_n_radps.total_cmp(&b.omega_n_radps));
    let mut overdamped_real: Vec<f64> = eigs
        .iter()
        .filter(|l| l.im.abs() <= 1e-9)
        .map(|l| l.re)
        .collect();
    overdamped_real.sort_by(f64::total_cmp);
    ModalAnalysis {
        undamped,
        damped,
        overdamped_real,
    }
}

/// Frequency, Hz, measured from a time-domain simulation of the undamped model released
/// from mode `mode`'s shape, by interpolated zero crossings of the dominant coordinate.
///
/// This is the paper's Table 8 check: if the integrator and the eigen-solution agree,
/// a pure mode oscillates at exactly its eigenfrequency.
pub fn simulated_mode_frequency_hz(
    model: &HalfCarModel,
    mode: usize,
    dt_s: f64,
    duration_s: f64,
) -> f64 {
    let mut p = model.params;
    p.front_damper_ns_per_m = 0.0;
    p.rear_damper_ns_per_m = 0.0;
    let undamped_model = HalfCarModel::new(&p);
    let m = analyse(&undamped_model).undamped[mode];
    let dof = m
        .shape
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .map(|(i, _)| i)
        .unwrap_or(0);
    let mut z = StateVector::zeros();
    for j in 0..4 {
        z[j] = 0.01 * m.shape[j];
    }
    let flat = RoadInput {
        profile: RoadProfile::Flat,
        speed_mps: 1.0,
        wheelbase_m: p.wheelbase_m,
    };
    let mut plant = HalfCarPlant::new(undamped_model, dt_s);
    plant.set_state(z);
    let steps = (duration_s / dt_s) as usize;
    let mut prev = plant.state()[dof];
    let mut crossings: Vec<f64> = Vec::new();
    for k in 0..steps {
        plant.step(&flat, [0.0, 0.0]);
        let cur = plant.state()[dof];
        if prev == 0.0 || prev.signum() != cur.signum() {
            let frac = prev / (prev - cur);
            crossings.push((k as f64 + frac) * dt_s);
        }
        prev = cur;
    }
    if crossings.len() < 3 {
        return f64::NAN;
    }
    let half_periods = (crossings.len() - 1) as f64;
    let span = crossings[crossings.len() - 1] - crossings[0];
    half_periods / (2.0 * span)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::VehicleParams;

    /// Each DOF dominates exactly one mode, and the wheel-hop modes sit near their
    /// uncoupled estimates √((k + kt)/m_wheel). With Table 4's values the rear wheel
    /// hops lower than the front (its (k2 + kt2)/m2 is smaller), which is the opposite
    /// of Table 5's labelling; see docs/paper-reproduction.md.
    #[test]
    fn each_dof_dominates_one_mode_near_its_uncoupled_estimate() {
        let p = VehicleParams::default();
        let m = analyse(&HalfCarModel::new(&p));
        for w in m.undamped.windows(2) {
            assert!(w[0].freq_hz < w[1].freq_hz);
        }
        let find = |d: DominantDof| m.undamped.iter().find(|u| u.dominant == d).unwrap();
        assert_eq!(m.undamped[0].dominant, DominantDof::BodyBounce);
        assert_eq!(m.undamped[1].dominant, DominantDof::BodyPitch);
        let front_est =
            ((p.front_spring_n_per_m + p.front_tyre_n_per_m) / p.front_unsprung_mass_kg).sqrt()
                / (2.0 * PI);
        let rear_est = ((p.rear_spring_n_per_m + p.rear_tyre_n_per_m) / p.rear_unsprung_mass_kg)
            .sqrt()
            / (2.0 * PI);
        let front = find(DominantDof::FrontWheelHop).freq_hz;
        let rear = find(DominantDof::RearWheelHop).freq_hz;
        assert!(
            (front / front_est - 1.0).abs() < 0.01,
            "front hop {front} vs {front_est}"
        );
        assert!(
            (rear / rear_est - 1.0).abs() < 0.01,
            "rear hop {rear} vs {rear_est}"
        );
        assert_eq!(m.damped.len(), 4);
        for d in &m.damped {
            assert!(d.damping_ratio > 0.0 && d.damping_ratio < 1.0);
        }
    }

    /// Sanity check of the symmetric eigen solve against det(K − ω²M) = 0.
    #[test]
    fn eigenfrequencies_zero_the_characteristic_determinant() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let m = analyse(&model);
        for u in &m.undamped {
            let d = (model.stiffness - model.mass * u.omega_radps.powi(2)).determinant();
            let scale = model.stiffness.determinant().abs();
            assert!(d.abs() / scale < 1e-9, "det {d} at {} Hz", u.freq_hz);
        }
    }

    #[test]
    fn simulated_free_vibration_matches_eigenanalysis_within_0_1_percent() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let mut p = VehicleParams::default();
        p.front_damper_ns_per_m = 0.0;
        p.rear_damper_ns_per_m = 0.0;
        let eig = analyse(&HalfCarModel::new(&p));
        for mode in 0..4 {
            let f_sim = simulated_mode_frequency_hz(&model, mode, 1e-3, 10.0);
            let f_eig = eig.undamped[mode].freq_hz;
            let rel = (f_sim / f_eig - 1.0).abs();
            assert!(
                rel < 1e-3,
                "mode {mode}: simulated {f_sim} Hz vs eigen {f_eig} Hz ({:.4}%)",
                rel * 100.0
            );
        }
    }
}
