//! Linear stability of the fixed-step RK4 integrator for a given vehicle and period.
//!
//! [`HalfCarPlant::step`](crate::HalfCarPlant::step) is classical RK4 with the force held
//! over the step. On the free system ż = A z one step is z ← Φ z with
//! Φ = R(hA), R(z) = 1 + z + z²/2 + z³/6 + z⁴/24, so the error of any solution is
//! amplified per step by |R(hλ)| along each eigenvector of A. The run diverges
//! exponentially as soon as one eigenvalue λ of A has |R(hλ)| > 1; the held force and the
//! road only drive this map, they cannot stabilise it. The eigenvalues of Φ are R(hλ)
//! (spectral mapping), so max |R(hλ)| is exactly ρ(Φ), found from the eigenvalues of A
//! without forming or decomposing Φ. The half-car's eigenvalues are distinct for any
//! realistic parameters, so A is diagonalisable and ρ(Φ) ≤ 1 also means bounded (a
//! defective eigenvalue exactly on |R| = 1 would grow linearly; the margin below
//! ignores that measure-zero case).
//!
//! The fastest modes (wheel hop, ≈ 17 Hz on the stock car) set the limit: with
//! |hλ| ≈ 2.86 at the edge of RK4's stability region for their damping (ζ ≈ 0.28), the
//! stock car's limit is 26.235 ms, set by the front wheel hop mode (17.36 Hz).
//!
//! **Stability is not accuracy.** A period just inside the limit does not blow up, but RK4
//! then damps and detunes the wheel-hop modes heavily (at the edge |R| ≈ 1 means the mode
//! keeps its amplitude whatever its physical damping, and its phase per step is far from
//! ωh): the front hop's physical decay per step at 26 ms is e^(−ζωh) ≈ 0.45, RK4's is
//! ≈ 1. The paper's figures are reproduced at 1 ms, where RK4's error is O(h⁴) small;
//! a period that passes [`check_step`] is only one that cannot diverge.

use core::f64::consts::PI;
use core::fmt;

use nalgebra::{Complex, Matrix4, Schur, SVD};

use crate::modal::DominantDof;
use crate::model::HalfCarModel;

/// How far above 1 the amplification |R(hλ)| may be before a step counts as unstable.
///
/// An undamped mode (zero damping is a valid parameter) has Re λ = 0 exactly, but the
/// computed eigenvalue has a real part of rounding size (≈ 1e-15·|λ|), and on the
/// imaginary axis RK4 is only weakly dissipative (|R(iy)| ≈ 1 − y⁶/144 for small y). The
/// margin keeps such a mode from being called unstable at tiny steps. 1e-9 per step is a
/// growth of e over 1e9 steps (11.6 days at 1 kHz), far below anything a run can show,
/// and it moves the largest stable period by a relative 1e-9 or less, well under the
/// 1 µs resolution. A lightly damped mode near the boundary has |R| close to 1 on both
/// sides of it, so the limit found is where |R| crosses 1 + margin.
pub const AMPLIFICATION_MARGIN: f64 = 1e-9;

/// Resolution of the largest stable period, s (1 µs, the unit of a bench period).
pub const PERIOD_RESOLUTION_S: f64 = 1e-6;

/// RK4's amplification |R(z)| = |1 + z + z²/2 + z³/6 + z⁴/24| for z = hλ.
#[inline]
pub fn rk4_amplification(z: Complex<f64>) -> f64 {
    let one = Complex::new(1.0, 0.0);
    // Horner: 1 + z(1 + z/2(1 + z/3(1 + z/4))).
    (one + z * (one + z * 0.5 * (one + z / 3.0 * (one + z * 0.25)))).norm()
}

/// |R(z)|², the same polynomial without the square root: the stability scan evaluates it
/// thousands of times per eigenvalue, and `hypot` was most of a config check's time.
#[inline]
fn rk4_amplification_sq(z: Complex<f64>) -> f64 {
    let one = Complex::new(1.0, 0.0);
    (one + z * (one + z * 0.5 * (one + z / 3.0 * (one + z * 0.25)))).norm_sqr()
}

/// One eigenvalue of A (one of each complex-conjugate pair) and what RK4 does to it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModeAmplification {
    /// The degree of freedom that holds most of the mode's kinetic energy, named as in
    /// [`crate::modal`]; `None` if the mode shape could not be computed.
    pub dominant: Option<DominantDof>,
    /// Eigenvalue real part, 1/s.
    pub eigenvalue_re_per_s: f64,
    /// Eigenvalue imaginary part (≥ 0), rad/s.
    pub eigenvalue_im_radps: f64,
    /// Undamped natural frequency |λ|/2π, Hz.
    pub natural_freq_hz: f64,
    /// Damping ratio ζ = −Re λ/|λ|.
    pub damping_ratio: f64,
    /// |R(hλ)| at the period checked.
    pub amplification: f64,
    /// Largest step for which this eigenvalue alone is stable, s (not rounded);
    /// infinite for λ = 0, zero if no positive step is stable.
    pub max_stable_dt_s: f64,
}

impl fmt::Display for ModeAmplification {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.dominant {
            Some(d) => write!(f, "the {} mode", d.describe())?,
            None => f.write_str("the mode")?,
        }
        write!(
            f,
            " ({:.2} Hz, ζ={:.3})",
            self.natural_freq_hz, self.damping_ratio
        )
    }
}

/// A period RK4 integrates stably for this vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct StepStability {
    /// The period checked, s.
    pub dt_s: f64,
    /// Spectral radius of the one-step map, max |R(hλ)| (≤ 1 + [`AMPLIFICATION_MARGIN`]).
    pub spectral_radius: f64,
    /// Largest stable period, s, rounded down to [`PERIOD_RESOLUTION_S`] (0 if that is
    /// below one resolution step, which only a sub-µs `dt_s` can pass).
    pub max_stable_dt_s: f64,
    /// The mode that sets `max_stable_dt_s`.
    pub limiting_mode: ModeAmplification,
    /// Every eigenvalue (one per conjugate pair), ascending natural frequency.
    pub modes: Vec<ModeAmplification>,
}

/// A period at which RK4 diverges for this vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct UnstableStep {
    /// The period checked, s.
    pub dt_s: f64,
    /// The mode with the largest |R(hλ)| at `dt_s`. Its `amplification` is NaN if the
    /// eigenvalues could not be computed (a non-finite model).
    pub mode: ModeAmplification,
    /// Largest stable period, s, rounded down to [`PERIOD_RESOLUTION_S`]; `None` if not
    /// even one resolution step is stable.
    pub max_stable_dt_s: Option<f64>,
    /// The mode that sets `max_stable_dt_s` (often the same as `mode`).
    pub limiting_mode: ModeAmplification,
}

/// Formats seconds as milliseconds with at most 3 decimals (µs), trailing zeros dropped.
fn fmt_ms(dt_s: f64) -> String {
    let s = format!("{:.3}", dt_s * 1e3);
    let s = s.trim_end_matches('0').trim_end_matches('.');
    format!("{s} ms")
}

impl fmt::Display for UnstableStep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "step {} is unstable for RK4: ", fmt_ms(self.dt_s))?;
        let r = self.mode.amplification;
        if r.is_nan() {
            f.write_str("the eigenvalues of the model could not be computed")?;
        } else {
            let r_text = if r < 1e4 {
                format!("{r:.3}")
            } else {
                format!("{r:.3e}")
            };
            write!(f, "{} has |R(hλ)| = {r_text} > 1", self.mode)?;
        }
        match self.max_stable_dt_s {
            Some(max) => write!(
                f,
                "; the largest stable period for this vehicle is {}",
                fmt_ms(max)
            )?,
            None => f.write_str("; no period of 1 µs or more is stable for this vehicle")?,
        }
        if self.max_stable_dt_s.is_some() && self.limiting_mode.dominant != self.mode.dominant {
            write!(f, ", set by {}", self.limiting_mode)?;
        }
        Ok(())
    }
}

impl std::error::Error for UnstableStep {}

/// Is |R(hλ)| acceptable (NaN is not)?
#[inline]
fn is_stable(amplification: f64) -> bool {
    amplification <= 1.0 + AMPLIFICATION_MARGIN
}

/// The largest h > 0 such that |R(h'λ)| is stable for every 0 < h' ≤ h.
///
/// RK4's stability region meets every ray from the origin into the left half-plane in
/// one segment (a test scans the rays), and it lies inside |z| < 8 (there |z|⁴/24 exceeds
/// the other terms plus 2). A scan of |z| in steps of 0.002 finds the first unstable
/// point and bisection refines it to rounding precision.
fn eigen_max_stable_dt_s(lambda: Complex<f64>) -> f64 {
    let mag = lambda.norm();
    if mag == 0.0 {
        return f64::INFINITY;
    }
    if !mag.is_finite() {
        return 0.0;
    }
    let dir = lambda / mag;
    const LIMIT_SQ: f64 = (1.0 + AMPLIFICATION_MARGIN) * (1.0 + AMPLIFICATION_MARGIN);
    let unstable_at = |r: f64| {
        // Written as "not stable" so that NaN counts as unstable, as in `is_stable`.
        let stable = rk4_amplification_sq(dir * r) <= LIMIT_SQ;
        !stable
    };
    const R_MAX: f64 = 8.0;
    const SCAN_STEPS: usize = 4000;
    let mut lo = 0.0;
    let mut hi = R_MAX;
    for k in 1..=SCAN_STEPS {
        let r = R_MAX * k as f64 / SCAN_STEPS as f64;
        if unstable_at(r) {
            hi = r;
            break;
        }
        lo = r;
    }
    for _ in 0..64 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if unstable_at(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    lo / mag
}

/// Kinetic-energy-dominant DOF of the mode with eigenvalue λ, from the null vector of
/// λ²M + λC + K (the displacement half of A's eigenvector).
fn dominant_dof(model: &HalfCarModel, lambda: Complex<f64>) -> Option<DominantDof> {
    let c = |m: &Matrix4<f64>| m.map(|v| Complex::new(v, 0.0));
    let p = c(&model.mass) * (lambda * lambda) + c(&model.damping) * lambda + c(&model.stiffness);
    // Scale to O(1) so the SVD's absolute tolerance is meaningful.
    let scale = p.iter().fold(0.0f64, |a, v| a.max(v.norm()));
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    let svd = SVD::try_new(
        p / Complex::new(scale, 0.0),
        false,
        true,
        f64::EPSILON,
        10_000,
    )?;
    let v_t = svd.v_t?;
    // Sorted descending: the last row is the (conjugated) null vector.
    let phi = v_t.row(3);
    let m = model.mass.diagonal();
    let ke: [f64; 4] = core::array::from_fn(|j| m[j] * phi[j].norm_sqr());
    if ke.iter().any(|e| !e.is_finite()) {
        return None;
    }
    let dom = (0..4).max_by(|&a, &b| ke[a].total_cmp(&ke[b]))?;
    Some(
        [
            DominantDof::BodyBounce,
            DominantDof::BodyPitch,
            DominantDof::FrontWheelHop,
            DominantDof::RearWheelHop,
        ][dom],
    )
}

/// Eigenvalues of A with Im ≥ 0 (one per conjugate pair), or `None` if they cannot be
/// computed.
fn eigenvalues(model: &HalfCarModel) -> Option<Vec<Complex<f64>>> {
    if model.a.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let schur = Schur::try_new(model.a, f64::EPSILON, 100_000)?;
    let eigs = schur.complex_eigenvalues();
    if eigs.iter().any(|l| !(l.re.is_finite() && l.im.is_finite())) {
        return None;
    }
    // Conjugate pairs have the same |R|; keep the upper one. Real eigenvalues have
    // im = 0 (or ±rounding, which the threshold absorbs relative to |λ|).
    Some(
        eigs.iter()
            .filter_map(|l| {
                let tol = 1e-12 * l.norm();
                if l.im.abs() <= tol {
                    Some(Complex::new(l.re, 0.0))
                } else if l.im > 0.0 {
                    Some(*l)
                } else {
                    None
                }
            })
            .collect(),
    )
}

fn modes_at(model: &HalfCarModel, dt_s: f64) -> Option<Vec<ModeAmplification>> {
    let mut modes: Vec<ModeAmplification> = eigenvalues(model)?
        .into_iter()
        .map(|l| {
            let wn = l.norm();
            ModeAmplification {
                dominant: dominant_dof(model, l),
                eigenvalue_re_per_s: l.re,
                eigenvalue_im_radps: l.im.abs(),
                natural_freq_hz: wn / (2.0 * PI),
                damping_ratio: if wn > 0.0 { -l.re / wn } else { 0.0 },
                amplification: rk4_amplification(l * dt_s),
                max_stable_dt_s: eigen_max_stable_dt_s(l),
            }
        })
        .collect();
    modes.sort_by(|a, b| a.natural_freq_hz.total_cmp(&b.natural_freq_hz));
    Some(modes)
}

/// The whole number of [`PERIOD_RESOLUTION_S`] at or below `h_s` that is stable for
/// every mode, or `None` if that is zero.
fn round_down_stable(modes: &[ModeAmplification], h_s: f64) -> Option<f64> {
    let stable = |dt: f64| {
        modes.iter().all(|m| {
            is_stable(rk4_amplification(
                Complex::new(m.eigenvalue_re_per_s, m.eigenvalue_im_radps) * dt,
            ))
        })
    };
    let mut k = if h_s.is_finite() {
        (h_s / PERIOD_RESOLUTION_S).floor().min(1e15) as u64
    } else {
        // No oscillating or decaying mode limits the step (not a real vehicle).
        return Some(f64::MAX);
    };
    // Guard against the floor landing one ulp outside the boundary.
    while k > 0 && !stable(k as f64 * PERIOD_RESOLUTION_S) {
        k -= 1;
    }
    (k > 0).then_some(k as f64 * PERIOD_RESOLUTION_S)
}

/// The largest stable RK4 period for this model, s, rounded down to
/// [`PERIOD_RESOLUTION_S`]; `None` if not even 1 µs is stable or the model's eigenvalues
/// cannot be computed.
pub fn max_stable_dt_s(model: &HalfCarModel) -> Option<f64> {
    let modes = modes_at(model, PERIOD_RESOLUTION_S)?;
    let h = modes
        .iter()
        .map(|m| m.max_stable_dt_s)
        .fold(f64::INFINITY, f64::min);
    round_down_stable(&modes, h)
}

/// [`check_step`]'s verdict alone: `true` exactly when it returns `Ok`. It computes the
/// eigenvalues and their amplifications only, not the modes' shapes and stable
/// periods that explain a refusal, so a study validating 10^5 cars pays microseconds,
/// not the full analysis.
///
/// # Panics
/// If `dt_s` is not finite and > 0, as [`check_step`].
pub fn step_is_stable(model: &HalfCarModel, dt_s: f64) -> bool {
    assert!(dt_s.is_finite() && dt_s > 0.0, "dt_s must be > 0");
    let Some(eigs) = eigenvalues(model) else {
        return false;
    };
    // The worst mode as `check_step` picks it (total order: a NaN is the worst).
    eigs.iter()
        .map(|&l| rk4_amplification(l * dt_s))
        .max_by(f64::total_cmp)
        .is_some_and(is_stable)
}

/// Checks that RK4 at period `dt_s` cannot diverge on this model: every eigenvalue λ of A
/// must have |R(hλ)| ≤ 1 + [`AMPLIFICATION_MARGIN`]. Runs once at configuration time
/// (it allocates and takes well under a millisecond).
///
/// See the module documentation: a stable period is not necessarily an accurate one.
///
/// # Panics
/// If `dt_s` is not finite and > 0 (a period is validated before this point).
// The error carries two modes (136 bytes); it is built once per configuration, so
// boxing it would only make the API clumsier.
#[allow(clippy::result_large_err)]
pub fn check_step(model: &HalfCarModel, dt_s: f64) -> Result<StepStability, UnstableStep> {
    assert!(dt_s.is_finite() && dt_s > 0.0, "dt_s must be > 0");
    let Some(modes) = modes_at(model, dt_s) else {
        let nan = ModeAmplification {
            dominant: None,
            eigenvalue_re_per_s: f64::NAN,
            eigenvalue_im_radps: f64::NAN,
            natural_freq_hz: f64::NAN,
            damping_ratio: f64::NAN,
            amplification: f64::NAN,
            max_stable_dt_s: 0.0,
        };
        return Err(UnstableStep {
            dt_s,
            mode: nan,
            max_stable_dt_s: None,
            limiting_mode: nan,
        });
    };
    let worst = *modes
        .iter()
        .max_by(|a, b| a.amplification.total_cmp(&b.amplification))
        .expect("A has eight eigenvalues");
    let limiting_mode = *modes
        .iter()
        .min_by(|a, b| a.max_stable_dt_s.total_cmp(&b.max_stable_dt_s))
        .expect("A has eight eigenvalues");
    let max = round_down_stable(&modes, limiting_mode.max_stable_dt_s);
    if is_stable(worst.amplification) {
        Ok(StepStability {
            dt_s,
            spectral_radius: worst.amplification,
            // dt_s itself is stable, so the rounded limit is at least dt_s rounded down.
            max_stable_dt_s: max.unwrap_or(0.0),
            limiting_mode,
            modes,
        })
    } else {
        Err(UnstableStep {
            dt_s,
            mode: worst,
            max_stable_dt_s: max,
            limiting_mode,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrator::HalfCarPlant;
    use crate::model::{idx, StateVector};
    use crate::params::VehicleParams;
    use crate::road::{RoadInput, RoadProfile};

    fn stock() -> HalfCarModel {
        HalfCarModel::new(&VehicleParams::default())
    }

    #[test]
    fn stock_car_is_stable_at_1_and_10_ms() {
        for dt in [1e-3, 10e-3] {
            let s = check_step(&stock(), dt).unwrap();
            assert!(s.spectral_radius < 1.0, "{dt}: {}", s.spectral_radius);
            assert!(s.max_stable_dt_s > dt);
            assert_eq!(s.modes.len(), 4);
        }
    }

    #[test]
    fn stock_car_is_unstable_at_30_and_50_ms_and_names_a_wheel_hop_mode() {
        for dt in [30e-3, 50e-3] {
            let e = check_step(&stock(), dt).unwrap_err();
            assert!(e.mode.amplification > 1.0);
            assert!(matches!(
                e.mode.dominant,
                Some(DominantDof::FrontWheelHop | DominantDof::RearWheelHop)
            ));
            let msg = e.to_string();
            assert!(msg.contains("wheel hop mode ("), "{msg}");
            assert!(msg.contains("largest stable period for this vehicle is"));
            eprintln!("{msg}");
        }
        let e = check_step(&stock(), 50e-3).unwrap_err();
        assert!(e
            .to_string()
            .starts_with("step 50 ms is unstable for RK4: the "));
    }

    #[test]
    fn max_period_is_stable_and_two_microseconds_more_is_not() {
        let model = stock();
        let max = max_stable_dt_s(&model).unwrap();
        let s = check_step(&model, max).unwrap();
        assert_eq!(s.max_stable_dt_s, max);
        let e = check_step(&model, max + 2e-6).unwrap_err();
        assert_eq!(e.max_stable_dt_s, Some(max));
        // Whole microseconds.
        assert!((max * 1e6 - (max * 1e6).round()).abs() < 1e-6);
        eprintln!(
            "stock car: largest stable period {} ms, set by {}",
            max * 1e3,
            s.limiting_mode
        );
    }

    #[test]
    fn modes_map_to_the_modal_analysis_names_and_frequencies() {
        let model = stock();
        let s = check_step(&model, 1e-3).unwrap();
        let modal = crate::modal::analyse(&model);
        for (m, d) in s.modes.iter().zip(&modal.damped) {
            assert!((m.natural_freq_hz * 2.0 * PI / d.omega_n_radps - 1.0).abs() < 1e-9);
            assert!((m.damping_ratio - d.damping_ratio).abs() < 1e-9);
        }
        let mut names: Vec<_> = s.modes.iter().map(|m| m.dominant.unwrap()).collect();
        let mut expected: Vec<_> = modal.undamped.iter().map(|u| u.dominant).collect();
        assert_eq!(names, expected, "same order as the undamped modes");
        names.dedup();
        expected.dedup();
        assert_eq!(names.len(), 4);
    }

    #[test]
    fn stiff_tyre_or_feather_body_is_unstable_at_1_ms() {
        let mut p = VehicleParams::default();
        p.front_tyre_n_per_m = 1e15;
        let e = check_step(&HalfCarModel::new(&p), 1e-3).unwrap_err();
        assert_eq!(e.mode.dominant, Some(DominantDof::FrontWheelHop));
        assert_eq!(e.max_stable_dt_s, None, "limit is below 1 µs");
        assert!(e.to_string().contains("no period of 1 µs or more"), "{e}");

        let mut p = VehicleParams::default();
        p.sprung_mass_kg = 1e-9;
        let e = check_step(&HalfCarModel::new(&p), 1e-3).unwrap_err();
        assert!(e.mode.amplification > 1.0);
        assert_eq!(e.max_stable_dt_s, None);
    }

    #[test]
    fn undamped_car_is_not_called_unstable_at_small_steps() {
        let mut p = VehicleParams::default();
        p.front_damper_ns_per_m = 0.0;
        p.rear_damper_ns_per_m = 0.0;
        let model = HalfCarModel::new(&p);
        for dt in [1e-6, 1e-5, 1e-4, 1e-3] {
            check_step(&model, dt).unwrap();
        }
        assert!(max_stable_dt_s(&model).unwrap() > 20e-3);
    }

    /// The quick verdict is `check_step`'s, on each side of every car's limit, for
    /// undamped, stiff, feather-light and non-finite cars.
    #[test]
    fn the_quick_verdict_is_check_steps_verdict() {
        let mut cars = vec![VehicleParams::default()];
        let mut p = VehicleParams::default();
        p.front_damper_ns_per_m = 0.0;
        p.rear_damper_ns_per_m = 0.0;
        cars.push(p);
        let mut p = VehicleParams::default();
        p.front_tyre_n_per_m = 1e15;
        cars.push(p);
        let mut p = VehicleParams::default();
        p.sprung_mass_kg = 1e-9;
        cars.push(p);
        let mut p = VehicleParams::default();
        p.sprung_mass_kg = 0.0;
        cars.push(p);
        let (mut stable, mut unstable) = (0, 0);
        for p in &cars {
            let model = HalfCarModel::new(p);
            let limit = max_stable_dt_s(&model).unwrap_or(1e-3);
            for dt in [1e-6, 1e-3, limit, limit + 1e-6, limit * 1.5, 50e-3] {
                let full = check_step(&model, dt).is_ok();
                assert_eq!(step_is_stable(&model, dt), full, "{p:?} at {dt} s");
                if full {
                    stable += 1;
                } else {
                    unstable += 1;
                }
            }
        }
        assert!(
            stable >= 5 && unstable >= 5,
            "{stable} stable, {unstable} not"
        );
    }

    #[test]
    fn non_finite_model_is_reported_not_panicking() {
        let mut p = VehicleParams::default();
        p.sprung_mass_kg = 0.0; // unvalidated: A has infinities
        let e = check_step(&HalfCarModel::new(&p), 1e-3).unwrap_err();
        assert!(e.mode.amplification.is_nan());
        assert!(e.to_string().contains("could not be computed"), "{e}");
    }

    /// RK4's region meets each ray into the left half-plane in one segment, so the first
    /// crossing found by the scan is the limit (the scan in `eigen_max_stable_dt_s`
    /// relies on this).
    #[test]
    fn rk4_region_is_one_segment_along_every_left_half_plane_ray() {
        for k in 0..=180 {
            let theta = PI / 2.0 + PI * k as f64 / 180.0;
            let dir = Complex::new(theta.cos(), theta.sin());
            let mut transitions = 0;
            let mut prev = true;
            for i in 1..40_000 {
                let s = is_stable(rk4_amplification(dir * (i as f64 * 2e-4)));
                if s != prev {
                    transitions += 1;
                }
                prev = s;
            }
            assert_eq!(transitions, 1, "angle {theta}");
        }
        // The known real-axis and imaginary-axis limits.
        let real = eigen_max_stable_dt_s(Complex::new(-1.0, 0.0));
        assert!((real - 2.785_293_563).abs() < 1e-6, "{real}");
        let imag = eigen_max_stable_dt_s(Complex::new(0.0, 1.0));
        assert!((imag - 8f64.sqrt()).abs() < 1e-4, "{imag}");
    }

    fn free_response_growth(dt: f64) -> f64 {
        let model = stock();
        let mut plant = HalfCarPlant::new(model, dt);
        let mut z = StateVector::zeros();
        z[idx::XC] = 0.01;
        z[idx::PITCH] = 0.005;
        z[idx::X1] = 0.003;
        z[idx::X2] = -0.002;
        plant.set_state(z);
        let n0 = z.norm();
        let flat = RoadInput::new(RoadProfile::Flat, 10.0, 2.776).unwrap();
        let steps = (20.0 / dt) as usize; // 20 s of simulated time
        let mut peak = 0.0f64;
        for _ in 0..steps {
            plant.step(&flat, [0.0, 0.0]);
            let n = plant.state().norm();
            assert!(n.is_finite());
            peak = peak.max(n);
        }
        let last = plant.state().norm();
        eprintln!(
            "dt {dt}: peak/initial {}, final/initial {}",
            peak / n0,
            last / n0
        );
        last / n0
    }

    #[test]
    fn simulation_agrees_bounded_below_the_limit_growing_above() {
        let max = max_stable_dt_s(&stock()).unwrap();
        assert!(
            free_response_growth(0.98 * max) < 1.0,
            "decays below the limit"
        );
        assert!(
            free_response_growth(1.05 * max) > 1e3,
            "grows above the limit"
        );
    }
}
