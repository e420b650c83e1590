//! Fixed-step integration of the half-car, and the plant that owns its state and time.
//!
//! - [`HalfCarPlant::step`]: classical RK4 with the force held over the step, for either
//!   tyre; with the unilateral tyre it locates each wheel's lift-off and landing inside the
//!   step and integrates each contact mode separately.
//! - [`AffineStep`]: the same RK4 step of the linear plant as one precomputed affine map
//!   (Φ, Γ, Ψ), applied by [`HalfCarPlant::step_affine`] (the studies' integrator; linear
//!   tyre only), with AVX and AVX-512 kernels chosen at run time.
//! - [`AffineBatch`]: `L` cases' affine maps as a structure of arrays, stepped together by
//!   the batched study cycle, each lane with the bits of its own scalar step.

use nalgebra::Vector2;

use crate::model::{idx, Contact, HalfCarModel, InputMatrix, StateVector, SystemMatrix, TyreModel};
use crate::road::RoadInput;

/// The simulated vehicle: model, state and time. Stepping never allocates.
#[derive(Clone, Debug)]
pub struct HalfCarPlant {
    model: HalfCarModel,
    state: StateVector,
    time_s: f64,
    step_count: u64,
    dt_s: f64,
    /// ż and y at the current time for the force last observed: the loop calls
    /// `observe` and then `step` with the same force, so RK4's first stage is reused.
    first_stage: Option<FirstStage>,
    /// The road heights last sampled by the affine step at its end time (and by
    /// `observe`), so the next cycle's `observe` and step do not evaluate them again.
    road_cache: Option<RoadSample>,
}

/// Road heights [y1, y2] sampled at one time from one road. Valid only for a call with
/// the bit-identical time on the same `RoadInput` (by address): a road is a pure
/// function of time, so a hit returns exactly what a fresh evaluation would.
#[derive(Clone, Copy, Debug)]
struct RoadSample {
    t_bits: u64,
    road_addr: usize,
    y_m: [f64; 2],
}

#[derive(Clone, Copy, Debug)]
struct FirstStage {
    force_n: [f64; 2],
    dz: StateVector,
}

/// What the plant exposes to sensors and logs at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlantOutputs {
    /// State z = [xc, φ, x1, x2, ẋc, φ̇, ẋ1, ẋ2].
    pub state: [f64; 8],
    /// Body (CG) vertical acceleration ẍc, m/s².
    pub body_acc_mps2: f64,
    /// Pitch acceleration φ̈, rad/s².
    pub pitch_acc_radps2: f64,
    /// Road heights [y1, y2], m.
    pub road_m: [f64; 2],
    /// Suspension deflection [δ1, δ2], m.
    pub suspension_deflection_m: [f64; 2],
    /// Suspension velocity [δ̇1, δ̇2], m/s.
    pub suspension_velocity_mps: [f64; 2],
    /// Absolute body velocity at the front and rear mounts, m/s.
    pub body_corner_velocity_mps: [f64; 2],
    /// Dynamic tyre force [front, rear], N (compression positive).
    pub dynamic_tyre_force_n: [f64; 2],
    /// Wheel vertical accelerations [ẍ1, ẍ2], m/s².
    pub wheel_acc_mps2: [f64; 2],
}

impl HalfCarPlant {
    /// A plant at rest at static equilibrium with time 0 and step `dt_s`.
    ///
    /// # Panics
    /// If `dt_s` is not finite and > 0 (configs are validated before this point).
    pub fn new(model: HalfCarModel, dt_s: f64) -> Self {
        assert!(dt_s.is_finite() && dt_s > 0.0, "dt_s must be > 0");
        Self {
            model,
            state: StateVector::zeros(),
            time_s: 0.0,
            step_count: 0,
            dt_s,
            first_stage: None,
            road_cache: None,
        }
    }

    /// The model the plant integrates.
    pub fn model(&self) -> &HalfCarModel {
        &self.model
    }

    /// Current state vector.
    pub fn state(&self) -> &StateVector {
        &self.state
    }

    /// Replaces the state (initial conditions for free-vibration runs).
    pub fn set_state(&mut self, z: StateVector) {
        self.state = z;
        self.first_stage = None;
        self.road_cache = None;
    }

    /// Road heights at `t_s`, from the cache when it holds exactly this time and road.
    #[inline]
    fn road_at(&self, road: &RoadInput, t_s: f64) -> [f64; 2] {
        match self.road_cache {
            Some(c) if c.t_bits == t_s.to_bits() && c.road_addr == road_addr(road) => c.y_m,
            _ => road.heights_m(t_s),
        }
    }

    /// Simulated time, s. Computed as steps × dt so it does not drift by summation.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Integration step, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Outputs at the current time, with `force_n` the actuator force currently applied
    /// (it enters the accelerations). A following [`Self::step`] with the same force
    /// reuses the derivative computed here (so pass the same road to both).
    pub fn observe(&mut self, road: &RoadInput, force_n: [f64; 2]) -> PlantOutputs {
        let y = self.road_at(road, self.time_s);
        self.road_cache = Some(RoadSample {
            t_bits: self.time_s.to_bits(),
            road_addr: road_addr(road),
            y_m: y,
        });
        let z = &self.state;
        let dz = self
            .model
            .derivative(z, &Vector2::from(force_n), &Vector2::from(y));
        self.first_stage = Some(FirstStage { force_n, dz });
        let mut state = [0.0; 8];
        state.copy_from_slice(z.as_slice());
        PlantOutputs {
            state,
            body_acc_mps2: dz[idx::XC_DOT],
            pitch_acc_radps2: dz[idx::PITCH_RATE],
            road_m: y,
            suspension_deflection_m: self.model.suspension_deflection_m(z),
            suspension_velocity_mps: self.model.suspension_velocity_mps(z),
            body_corner_velocity_mps: self.model.body_corner_velocity_mps(z),
            dynamic_tyre_force_n: self.model.dynamic_tyre_force_n(z, &y),
            wheel_acc_mps2: [dz[idx::X1_DOT], dz[idx::X2_DOT]],
        }
    }

    /// Advances one step of RK4 with the actuator force held (zero-order hold) over the
    /// step and the road evaluated at the sub-step times t, t + dt/2 and t + dt.
    #[inline]
    pub fn step(&mut self, road: &RoadInput, force_n: [f64; 2]) {
        if self.model.tyre() == TyreModel::Unilateral {
            self.step_with_contact_events(road, force_n);
        } else {
            self.step_rk4(road, force_n);
        }
    }

    /// Plain RK4 (each stage evaluates its own tyre contact).
    #[inline]
    fn step_rk4(&mut self, road: &RoadInput, force_n: [f64; 2]) {
        let dt = self.dt_s;
        let t = self.time_s;
        let u = Vector2::from(force_n);
        let yh = Vector2::from(road.heights_m(t + 0.5 * dt));
        let y1 = Vector2::from(road.heights_m(t + dt));
        let m = &self.model;
        let z = &self.state;
        let k1 = match self.first_stage.take() {
            Some(f) if f.force_n == force_n => f.dz,
            _ => m.derivative(z, &u, &Vector2::from(road.heights_m(t))),
        };
        let k2 = m.derivative(&(z + k1 * (0.5 * dt)), &u, &yh);
        let k3 = m.derivative(&(z + k2 * (0.5 * dt)), &u, &yh);
        let k4 = m.derivative(&(z + k3 * dt), &u, &y1);
        self.state += (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
        self.step_count += 1;
        self.time_s = self.step_count as f64 * dt;
    }

    /// One RK4 step of length `h` from (`z`, `t`) with the tyre contact held at
    /// `contact`: inside one contact mode the dynamics are smooth.
    fn rk4_in(
        &self,
        road: &RoadInput,
        z: &StateVector,
        t: f64,
        h: f64,
        u: &Vector2<f64>,
        contact: Contact,
    ) -> StateVector {
        let m = &self.model;
        let y = |t: f64| Vector2::from(road.heights_m(t));
        let (y0, yh, y1) = (y(t), y(t + 0.5 * h), y(t + h));
        let k1 = m.derivative_in(z, u, &y0, contact);
        let k2 = m.derivative_in(&(z + k1 * (0.5 * h)), u, &yh, contact);
        let k3 = m.derivative_in(&(z + k2 * (0.5 * h)), u, &yh, contact);
        let k4 = m.derivative_in(&(z + k3 * h), u, &y1, contact);
        z + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
    }

    /// The unilateral tyre's step: RK4 inside one contact mode, and where a wheel leaves
    /// or meets the road within the step, the event is located by bisection on the
    /// step length (to 1e-9 of the step) and the rest of the step is taken in the new
    /// mode. Stepping across the kink instead would cost RK4 its order (the test
    /// against a fine-step reference shows the difference). At most four events per
    /// step are located; a fifth is stepped across.
    fn step_with_contact_events(&mut self, road: &RoadInput, force_n: [f64; 2]) {
        const MAX_EVENTS: usize = 4;
        const BISECTIONS: usize = 30;
        self.first_stage = None;
        let u = Vector2::from(force_n);
        let t_end = (self.step_count + 1) as f64 * self.dt_s;
        let mut t = self.time_s;
        let mut z = self.state;
        let contact_at = |z: &StateVector, t: f64| self.model.contact(z, &road.heights_m(t));
        let mut mode = contact_at(&z, t);
        for event in 0..=MAX_EVENTS {
            let h = t_end - t;
            let trial = self.rk4_in(road, &z, t, h, &u, mode);
            let after = contact_at(&trial, t_end);
            if after == mode || event == MAX_EVENTS || h <= 0.0 {
                z = trial;
                break;
            }
            // The largest step that stays in `mode`.
            let (mut lo, mut hi) = (0.0, h);
            for _ in 0..BISECTIONS {
                let mid = 0.5 * (lo + hi);
                let zm = self.rk4_in(road, &z, t, mid, &u, mode);
                if contact_at(&zm, t + mid) == mode {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            z = self.rk4_in(road, &z, t, hi, &u, mode);
            t += hi;
            mode = contact_at(&z, t);
        }
        self.state = z;
        self.step_count += 1;
        self.time_s = self.step_count as f64 * self.dt_s;
    }
}

fn road_addr(road: &RoadInput) -> usize {
    core::ptr::from_ref(road) as usize
}

/// One RK4 step of the linear half-car as the exact affine map it is:
/// z⁺ = Φ z + Γ u + Ψ₀ y(t) + Ψ½ y(t + h/2) + Ψ₁ y(t + h), with the force u held over
/// the step. RK4 applied to ż = A z + B u + E y is linear in (z, u, y₀, y½, y₁), so each
/// matrix is RK4 run once on a unit vector of one input with the others zero; the map
/// then reproduces [`HalfCarPlant::step`] to rounding (a test checks 1e-12 relative over
/// a whole pothole run) at a fraction of the arithmetic: one 8×16 product instead of
/// four derivative evaluations. Linear tyre only: the unilateral tyre switches the model
/// inside a step.
///
/// The matrices are stored as the sixteen columns of [Φ | Γ | Ψ₀ | Ψ½ | Ψ₁] in plain
/// arrays: the product is then sixteen column updates of an 8-vector, which the compiler
/// keeps in SIMD registers (nalgebra's generic products of five small matrices built
/// four temporaries and were a third slower).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AffineStep {
    /// Columns: 0–7 Φ (state), 8–9 Γ (held forces), 10–11 Ψ₀, 12–13 Ψ½, 14–15 Ψ₁
    /// (front and rear road heights at t, t + h/2, t + h).
    cols: [[f64; 8]; 16],
    simd: Simd,
}

impl AffineStep {
    /// The map of one RK4 step of `h` seconds for `model` (linear tyre).
    pub fn new(model: &HalfCarModel, h: f64) -> Self {
        let f = |z: &StateVector, u: &Vector2<f64>, y: &Vector2<f64>| {
            model.derivative_by_matrices(z, u, y)
        };
        // One RK4 step with the three road samples given separately.
        let rk4 = |z: StateVector, u: Vector2<f64>, y: [Vector2<f64>; 3]| {
            let k1 = f(&z, &u, &y[0]);
            let k2 = f(&(z + k1 * (0.5 * h)), &u, &y[1]);
            let k3 = f(&(z + k2 * (0.5 * h)), &u, &y[1]);
            let k4 = f(&(z + k3 * h), &u, &y[2]);
            z + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
        };
        let zero2 = Vector2::zeros();
        let mut cols = [[0.0; 8]; 16];
        let mut put = |j: usize, v: StateVector| cols[j].copy_from_slice(v.as_slice());
        for j in 0..8 {
            let mut e = StateVector::zeros();
            e[j] = 1.0;
            put(j, rk4(e, zero2, [zero2; 3]));
        }
        for k in 0..2 {
            let mut e = Vector2::zeros();
            e[k] = 1.0;
            put(8 + k, rk4(StateVector::zeros(), e, [zero2; 3]));
            for s in 0..3 {
                let mut y = [zero2; 3];
                y[s] = e;
                put(10 + 2 * s + k, rk4(StateVector::zeros(), zero2, y));
            }
        }
        Self {
            cols,
            simd: Simd::detect(),
        }
    }

    /// Φ, the state's own propagation.
    pub fn phi(&self) -> SystemMatrix {
        SystemMatrix::from_fn(|r, c| self.cols[c][r])
    }

    /// Γ, the response to the held actuator forces.
    pub fn gamma(&self) -> InputMatrix {
        InputMatrix::from_fn(|r, c| self.cols[8 + c][r])
    }

    /// Ψ₀, Ψ½, Ψ₁: the response to the road heights at t, t + h/2 and t + h.
    pub fn psi(&self) -> [InputMatrix; 3] {
        [0, 1, 2].map(|s| InputMatrix::from_fn(|r, c| self.cols[10 + 2 * s + c][r]))
    }

    /// z⁺ for `z`, the held force `u` and the road samples `y` at t, t + h/2, t + h.
    #[inline]
    pub fn apply(&self, z: &StateVector, u: &Vector2<f64>, y: &[Vector2<f64>; 3]) -> StateVector {
        let mut zs = [0.0; 8];
        zs.copy_from_slice(z.as_slice());
        let w = [
            u[0], u[1], y[0][0], y[0][1], y[1][0], y[1][1], y[2][0], y[2][1],
        ];
        StateVector::from(self.apply_arrays(&zs, &w))
    }

    /// [`Self::apply`] on plain arrays: `w` = [u₁, u₂, y₁(t), y₂(t), y₁(t+h/2),
    /// y₂(t+h/2), y₁(t+h), y₂(t+h)].
    ///
    /// On x86-64 with AVX-512F or AVX (detected at run time) the same kernel is compiled
    /// for the wider vectors. Multiplications and additions stay separate (no FMA) and
    /// in the same order, so every path gives the same bits: a study's rows do not
    /// depend on which machine of a cluster ran them.
    #[inline]
    pub fn apply_arrays(&self, z: &[f64; 8], w: &[f64; 8]) -> [f64; 8] {
        #[cfg(target_arch = "x86_64")]
        {
            match self.simd {
                Simd::Avx512 => {
                    // SAFETY: `Simd::Avx512` is only set when the CPU reports avx512f.
                    return unsafe { affine_kernel_avx512(&self.cols, z, w) };
                }
                Simd::Avx => {
                    // SAFETY: `Simd::Avx` is only set when the CPU reports avx.
                    return unsafe { affine_kernel_avx(&self.cols, z, w) };
                }
                Simd::Baseline => {}
            }
        }
        affine_kernel(&self.cols, z, w)
    }
}

/// The widest vector unit [`AffineStep`] may use on this CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Simd {
    Baseline,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx512,
}

impl Simd {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                return Simd::Avx512;
            }
            if std::is_x86_feature_detected!("avx") {
                return Simd::Avx;
            }
        }
        Simd::Baseline
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn affine_kernel_avx512(c: &[[f64; 8]; 16], z: &[f64; 8], w: &[f64; 8]) -> [f64; 8] {
    affine_kernel(c, z, w)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn affine_kernel_avx(c: &[[f64; 8]; 16], z: &[f64; 8], w: &[f64; 8]) -> [f64; 8] {
    affine_kernel(c, z, w)
}

/// Σⱼ cⱼ·zⱼ + Σⱼ c₈₊ⱼ·wⱼ as four independent partial sums: one accumulator would chain
/// sixteen dependent additions (16 × the add latency); four chain four each.
#[inline(always)]
fn affine_kernel(c: &[[f64; 8]; 16], z: &[f64; 8], w: &[f64; 8]) -> [f64; 8] {
    let mut acc = [[0.0f64; 8]; 4];
    for r in 0..8 {
        acc[0][r] = c[0][r] * z[0];
        acc[1][r] = c[4][r] * z[4];
        acc[2][r] = c[8][r] * w[0];
        acc[3][r] = c[12][r] * w[4];
    }
    for j in 1..4 {
        for r in 0..8 {
            acc[0][r] += c[j][r] * z[j];
            acc[1][r] += c[4 + j][r] * z[4 + j];
            acc[2][r] += c[8 + j][r] * w[j];
            acc[3][r] += c[12 + j][r] * w[4 + j];
        }
    }
    let mut out = [0.0; 8];
    for r in 0..8 {
        out[r] = (acc[0][r] + acc[1][r]) + (acc[2][r] + acc[3][r]);
    }
    out
}

/// `L` cases' [`AffineStep`]s as one structure of arrays: every matrix entry, state and
/// input is an `[f64; L]` over the cases (lanes), so each operation of the kernel is one
/// loop over the lanes, which the compiler turns into vector instructions (8 lanes = one
/// AVX-512 register). A study's cases differ in their parameters, not in their structure,
/// so a batch of them steps together.
///
/// Per lane the kernel does the products and sums of [`AffineStep::apply_arrays`] in the
/// same order and without FMA, so every lane has the bits of its own scalar step.
#[derive(Clone, Debug)]
pub struct AffineBatch<const L: usize> {
    /// `cols[j][r][l]`: column `j`, row `r` of lane `l`'s map (columns as in
    /// [`AffineStep`]). Boxed: 1 KiB per lane.
    cols: Box<[[[f64; L]; 8]; 16]>,
    simd: Simd,
}

impl<const L: usize> AffineBatch<L> {
    /// The batch of `maps`, lane `l` being `maps[l]`.
    pub fn new(maps: &[AffineStep; L]) -> Self {
        let mut cols = Box::new([[[0.0; L]; 8]; 16]);
        for (l, m) in maps.iter().enumerate() {
            for j in 0..16 {
                for r in 0..8 {
                    cols[j][r][l] = m.cols[j][r];
                }
            }
        }
        Self {
            cols,
            simd: Simd::detect(),
        }
    }

    /// z⁺ of every lane: `z[i][l]` is state `i` of lane `l`, `w` the inputs as in
    /// [`AffineStep::apply_arrays`], lane by lane.
    #[inline]
    pub fn apply(&self, z: &[[f64; L]; 8], w: &[[f64; L]; 8]) -> [[f64; L]; 8] {
        #[cfg(target_arch = "x86_64")]
        {
            match self.simd {
                Simd::Avx512 => {
                    // SAFETY: `Simd::Avx512` is only set when the CPU reports avx512f.
                    return unsafe { batch_kernel_avx512(&self.cols, z, w) };
                }
                Simd::Avx => {
                    // SAFETY: `Simd::Avx` is only set when the CPU reports avx.
                    return unsafe { batch_kernel_avx(&self.cols, z, w) };
                }
                Simd::Baseline => {}
            }
        }
        batch_kernel(&self.cols, z, w)
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn batch_kernel_avx512<const L: usize>(
    c: &[[[f64; L]; 8]; 16],
    z: &[[f64; L]; 8],
    w: &[[f64; L]; 8],
) -> [[f64; L]; 8] {
    batch_kernel(c, z, w)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn batch_kernel_avx<const L: usize>(
    c: &[[[f64; L]; 8]; 16],
    z: &[[f64; L]; 8],
    w: &[[f64; L]; 8],
) -> [[f64; L]; 8] {
    batch_kernel(c, z, w)
}

/// [`affine_kernel`] lane by lane: the same four partial sums in the same order. One row
/// at a time, so the four accumulators are four `[f64; L]` (four registers at L = 8)
/// instead of 4 × 8 × L values that would not fit in the register file.
#[inline(always)]
fn batch_kernel<const L: usize>(
    c: &[[[f64; L]; 8]; 16],
    z: &[[f64; L]; 8],
    w: &[[f64; L]; 8],
) -> [[f64; L]; 8] {
    let mut out = [[0.0; L]; 8];
    for r in 0..8 {
        let mut acc = [[0.0f64; L]; 4];
        for l in 0..L {
            acc[0][l] = c[0][r][l] * z[0][l];
            acc[1][l] = c[4][r][l] * z[4][l];
            acc[2][l] = c[8][r][l] * w[0][l];
            acc[3][l] = c[12][r][l] * w[4][l];
        }
        for j in 1..4 {
            for l in 0..L {
                acc[0][l] += c[j][r][l] * z[j][l];
                acc[1][l] += c[4 + j][r][l] * z[4 + j][l];
                acc[2][l] += c[8 + j][r][l] * w[j][l];
                acc[3][l] += c[12 + j][r][l] * w[4 + j][l];
            }
        }
        for l in 0..L {
            out[r][l] = (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]);
        }
    }
    out
}

impl HalfCarPlant {
    /// One step by a precomputed [`AffineStep`] of this plant's model and step (the fast
    /// integrator of studies); the same result as [`Self::step`] to rounding.
    ///
    /// The road heights at the step's end are kept and reused by the next `observe` and
    /// step when they ask for the bit-identical time on the same road (so a cycle
    /// evaluates the road twice, not four times); drive one plant over one road, or call
    /// [`Self::set_state`] (which clears the cache) before changing it in place.
    #[inline]
    pub fn step_affine(&mut self, map: &AffineStep, road: &RoadInput, force_n: [f64; 2]) {
        let dt = self.dt_s;
        let t = self.time_s;
        let y0 = self.road_at(road, t);
        let yh = road.heights_m(t + 0.5 * dt);
        let t1 = t + dt;
        let y1 = road.heights_m(t1);
        self.first_stage = None;
        let mut z = [0.0; 8];
        z.copy_from_slice(self.state.as_slice());
        let w = [
            force_n[0], force_n[1], y0[0], y0[1], yh[0], yh[1], y1[0], y1[1],
        ];
        self.state = StateVector::from(map.apply_arrays(&z, &w));
        self.step_count += 1;
        self.time_s = self.step_count as f64 * dt;
        self.road_cache = Some(RoadSample {
            t_bits: t1.to_bits(),
            road_addr: road_addr(road),
            y_m: y1,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A batch of eight different vehicles, stepped together for 3000 steps with inputs
    /// that differ per lane, gives each lane the bits of its own scalar affine step.
    #[test]
    fn an_affine_batch_gives_each_lane_the_bits_of_its_scalar_step() {
        const L: usize = 8;
        let maps: [AffineStep; L] = std::array::from_fn(|l| {
            let mut p = VehicleParams::default();
            p.sprung_mass_kg *= 0.8 + 0.05 * l as f64;
            p.front_damper_ns_per_m *= 1.2 - 0.04 * l as f64;
            AffineStep::new(&HalfCarModel::new(&p), 1e-3)
        });
        assert_ne!(maps[0], maps[1], "the lanes are different cases");
        let batch = AffineBatch::new(&maps);
        let mut scalar = [[0.0; 8]; L];
        let mut z = [[0.0; L]; 8];
        for k in 0..3000 {
            let mut w = [[0.0; L]; 8];
            for (l, zl) in scalar.iter_mut().enumerate() {
                let t = k as f64 * 1e-3 + l as f64 * 0.1;
                let wl: [f64; 8] = std::array::from_fn(|i| {
                    let amp = if i < 2 { 800.0 } else { 0.02 };
                    amp * (40.0 * t + i as f64).sin()
                });
                for i in 0..8 {
                    w[i][l] = wl[i];
                }
                *zl = maps[l].apply_arrays(zl, &wl);
            }
            z = batch.apply(&z, &w);
            for (l, zl) in scalar.iter().enumerate() {
                for i in 0..8 {
                    assert_eq!(
                        z[i][l].to_bits(),
                        zl[i].to_bits(),
                        "step {k}, lane {l}, state {i}"
                    );
                }
            }
        }
        assert!(z[0].iter().all(|v| v.abs() > 0.0), "the lanes moved");
    }
    use crate::params::VehicleParams;
    use crate::road::{Haversine, RoadProfile};

    fn flat() -> RoadInput {
        RoadInput::new(RoadProfile::Flat, 10.0, 2.776).unwrap()
    }

    /// The paper's 100 mm × 300 mm pothole, reached by the front tyre at `start_s`.
    fn pothole(v_mps: f64, start_s: f64, wheelbase_m: f64) -> RoadInput {
        RoadInput::new(
            RoadProfile::Pothole(Haversine {
                start_m: start_s * v_mps,
                depth_m: 0.1,
                width_m: 0.3,
            }),
            v_mps,
            wheelbase_m,
        )
        .unwrap()
    }

    fn free_vibration_error(dt: f64) -> f64 {
        // Undamped model has an exact solution via the matrix exponential; compare with
        // a very fine RK4 run instead, which converges to it at O(dt^4).
        let mut p = VehicleParams::default();
        p.front_damper_ns_per_m = 0.0;
        p.rear_damper_ns_per_m = 0.0;
        let run = |dt: f64| {
            let mut plant = HalfCarPlant::new(HalfCarModel::new(&p), dt);
            let mut z = StateVector::zeros();
            z[idx::XC] = 0.01;
            z[idx::PITCH] = 0.005;
            z[idx::X1] = 0.002;
            plant.set_state(z);
            let n = (0.5 / dt).round() as usize;
            for _ in 0..n {
                plant.step(&flat(), [0.0, 0.0]);
            }
            *plant.state()
        };
        let reference = run(dt / 16.0);
        (run(dt) - reference).norm()
    }

    #[test]
    fn rk4_error_falls_about_16x_when_dt_halves() {
        let e1 = free_vibration_error(2e-3);
        let e2 = free_vibration_error(1e-3);
        let ratio = e1 / e2;
        assert!(
            (12.0..20.0).contains(&ratio),
            "error ratio {ratio} (e1 {e1}, e2 {e2}) not ~16"
        );
    }

    #[test]
    fn stays_at_rest_with_zero_input() {
        let mut plant = HalfCarPlant::new(HalfCarModel::new(&VehicleParams::default()), 1e-3);
        for _ in 0..10_000 {
            plant.step(&flat(), [0.0, 0.0]);
        }
        assert_eq!(plant.state().norm(), 0.0);
        assert!((plant.time_s() - 10.0).abs() < 1e-12);
    }

    #[test]
    fn passive_free_vibration_loses_energy_monotonically() {
        let model = HalfCarModel::new(&VehicleParams::default());
        let mut plant = HalfCarPlant::new(model.clone(), 1e-3);
        let mut z = StateVector::zeros();
        z[idx::XC] = 0.02;
        z[idx::PITCH] = -0.01;
        z[idx::X2_DOT] = 0.3;
        plant.set_state(z);
        let mut e_prev = model.energy_j(plant.state());
        let e0 = e_prev;
        for k in 0..5_000 {
            plant.step(&flat(), [0.0, 0.0]);
            let e = model.energy_j(plant.state());
            assert!(
                e <= e_prev * (1.0 + 1e-12),
                "energy rose at step {k}: {e_prev} -> {e}"
            );
            e_prev = e;
        }
        assert!(
            e_prev < 0.01 * e0,
            "5 s of damping should remove >99% of the energy"
        );
    }

    #[test]
    fn pothole_pulls_front_wheel_down_first_then_rear_after_tau() {
        let v = 40.0 / 3.6;
        let road = pothole(v, 1.0, 2.776);
        let mut plant = HalfCarPlant::new(HalfCarModel::new(&VehicleParams::default()), 1e-3);
        let threshold = -1e-3;
        let (mut t_front, mut t_rear) = (None, None);
        for _ in 0..3_000 {
            plant.step(&road, [0.0, 0.0]);
            let z = plant.state();
            if t_front.is_none() && z[idx::X1] < threshold {
                t_front = Some(plant.time_s());
            }
            if t_rear.is_none() && z[idx::X2] < threshold {
                t_rear = Some(plant.time_s());
            }
        }
        let (tf, tr) = (t_front.unwrap(), t_rear.unwrap());
        assert!(tf > 1.0 && tf < 1.03, "front wheel drops at {tf}");
        let tau = road.rear_delay_s();
        assert!(
            ((tr - tf) - tau).abs() < 2e-3,
            "rear lag {} vs tau {tau}",
            tr - tf
        );
    }

    /// The unilateral tyre on the paper's 20 km/h pothole (both wheels leave the road):
    /// with the contact events located, 1 ms steps stay within 1 µm of a 10 µs
    /// reference; stepping RK4 across the kink is at least 10x worse.
    #[test]
    fn unilateral_tyre_events_are_located_within_the_step() {
        let p = VehicleParams::default();
        let model = HalfCarModel::new(&p).with_tyre(TyreModel::Unilateral);
        let v = 20.0 / 3.6;
        let road = pothole(v, 0.1, p.wheelbase_m);
        let run = |dt: f64, located: bool| {
            let mut plant = HalfCarPlant::new(model.clone(), dt);
            let n = (1.0 / dt).round() as u64;
            let every = (1e-3 / dt).round() as u64;
            let mut wheel = Vec::new();
            let mut airborne = 0u32;
            for k in 0..n {
                if k % every == 0 {
                    let z = plant.state();
                    wheel.push([z[idx::X1], z[idx::X2]]);
                    let y = road.heights_m(plant.time_s());
                    airborne += u32::from(plant.model().contact(z, &y) != [true; 2]);
                }
                if located {
                    plant.step(&road, [0.0; 2]);
                } else {
                    plant.step_rk4(&road, [0.0; 2]);
                }
            }
            (wheel, airborne)
        };
        let (reference, airborne) = run(1e-5, true);
        assert!(airborne > 5, "no lift-off to test: {airborne} ms airborne");
        let err = |w: &[[f64; 2]]| {
            w.iter()
                .zip(&reference)
                .flat_map(|(a, b)| [(a[0] - b[0]).abs(), (a[1] - b[1]).abs()])
                .fold(0.0f64, f64::max)
        };
        let (located, _) = run(1e-3, true);
        let (across, _) = run(1e-3, false);
        let (e_loc, e_across) = (err(&located), err(&across));
        eprintln!("wheel error vs 10 µs: located {e_loc:.3e} m, across {e_across:.3e} m; {airborne} ms airborne");
        assert!(e_loc < 1e-6, "located: {e_loc} m");
        assert!(
            e_across > 10.0 * e_loc,
            "across {e_across} vs located {e_loc}"
        );
    }

    /// The affine map is RK4: a whole 40 km/h pothole run with a varying force stays
    /// within 1e-12 of the RK4 state, relative to the state's size.
    #[test]
    fn the_affine_map_reproduces_rk4_over_a_pothole_run() {
        let p = VehicleParams::default();
        let v = 40.0 / 3.6;
        let road = pothole(v, 0.2, p.wheelbase_m);
        let model = HalfCarModel::new(&p);
        let map = AffineStep::new(&model, 1e-3);
        let (mut a, mut b) = (
            HalfCarPlant::new(model.clone(), 1e-3),
            HalfCarPlant::new(model, 1e-3),
        );
        let mut worst = 0.0f64;
        for k in 0..3000 {
            let f = [
                800.0 * (k as f64 * 0.013).sin(),
                -500.0 * (k as f64 * 0.007).cos(),
            ];
            a.step(&road, f);
            b.step_affine(&map, &road, f);
            let scale = a.state().amax().max(1e-6);
            worst = worst.max((a.state() - b.state()).amax() / scale);
        }
        assert!(worst < 1e-12, "affine vs RK4: {worst:e} relative");
        // And it is not trivially equal: a map of another step size differs.
        let other = AffineStep::new(&HalfCarModel::new(&p), 2e-3);
        assert!((other.phi() - map.phi()).amax() > 1e-6);
    }

    /// Steps `plant` by the affine map with the road cache cleared before every step,
    /// so every road height is evaluated afresh: the reference for the cached path.
    fn affine_uncached(plant: &mut HalfCarPlant, map: &AffineStep, road: &RoadInput, f: [f64; 2]) {
        let z = *plant.state();
        plant.set_state(z);
        plant.step_affine(map, road, f);
    }

    fn kerb(v_mps: f64, at_s: f64) -> RoadInput {
        RoadInput::new(
            RoadProfile::Step {
                start_m: v_mps * at_s,
                height_m: 0.05,
            },
            v_mps,
            2.776,
        )
        .unwrap()
    }

    /// The road cache returns exactly what a fresh evaluation would, on a road with a
    /// discontinuity where it matters most: a kerb placed between the distance at a
    /// step's end time t + h and at the next step's start (k + 1)·h, where the two times
    /// differ in their last bit, so a cache keyed loosely would put the front tyre on
    /// the wrong side of the kerb. With and without an `observe` between the steps the
    /// cached run is bit-identical to the uncached one, and within 1e-12 of RK4.
    #[test]
    fn the_road_cache_is_exact_across_a_discontinuity() {
        let p = VehicleParams::default();
        let v = 36.0 / 3.6;
        let (dt, mut start_m) = (1e-3, None);
        for k in 300..1000u32 {
            let (end, next) = (f64::from(k) * dt + dt, f64::from(k + 1) * dt);
            if v * end != v * next {
                start_m = Some((v * end).max(v * next));
                break;
            }
        }
        let start_m = start_m.expect("a step whose end and next start differ");
        let road = RoadInput::new(
            RoadProfile::Step {
                start_m,
                height_m: 0.05,
            },
            v,
            2.776,
        )
        .unwrap();
        let model = HalfCarModel::new(&p);
        let map = AffineStep::new(&model, 1e-3);
        let mut cached = HalfCarPlant::new(model.clone(), 1e-3);
        let mut observed = HalfCarPlant::new(model.clone(), 1e-3);
        let mut fresh = HalfCarPlant::new(model.clone(), 1e-3);
        let mut rk4 = HalfCarPlant::new(model, 1e-3);
        let mut worst = 0.0f64;
        for k in 0..1500 {
            let f = [300.0 * (k as f64 * 0.01).sin(), 0.0];
            cached.step_affine(&map, &road, f);
            let out = observed.observe(&road, f);
            assert_eq!(out.road_m, road.heights_m(observed.time_s()), "step {k}");
            observed.step_affine(&map, &road, f);
            affine_uncached(&mut fresh, &map, &road, f);
            rk4.step(&road, f);
            for i in 0..8 {
                assert_eq!(
                    cached.state()[i].to_bits(),
                    fresh.state()[i].to_bits(),
                    "step {k}"
                );
                assert_eq!(
                    observed.state()[i].to_bits(),
                    fresh.state()[i].to_bits(),
                    "step {k}"
                );
            }
            let scale = rk4.state().amax().max(1e-6);
            worst = worst.max((rk4.state() - cached.state()).amax() / scale);
        }
        // The kerb did move the car (the test is not over a flat road).
        assert!(
            rk4.state()[idx::X1].abs() > 1e-3,
            "{}",
            rk4.state()[idx::X1]
        );
        assert!(worst < 1e-12, "cached affine vs RK4: {worst:e}");
    }

    /// Changing road mid-run (another `RoadInput`), or resetting the state, never reuses
    /// a height sampled from the old road.
    #[test]
    fn the_road_cache_follows_a_change_of_road_and_a_reset() {
        let p = VehicleParams::default();
        let v = 40.0 / 3.6;
        let (a, b) = (pothole(v, 0.1, p.wheelbase_m), kerb(v, 0.3));
        let model = HalfCarModel::new(&p);
        let map = AffineStep::new(&model, 1e-3);
        let mut cached = HalfCarPlant::new(model.clone(), 1e-3);
        let mut fresh = HalfCarPlant::new(model, 1e-3);
        for k in 0..600 {
            // Road a, then b from step 200; a reset to rest at step 400 on road a again.
            let road = if (200..400).contains(&k) { &b } else { &a };
            if k == 400 {
                cached.set_state(StateVector::zeros());
                fresh.set_state(StateVector::zeros());
            }
            cached.observe(road, [0.0; 2]);
            cached.step_affine(&map, road, [0.0; 2]);
            affine_uncached(&mut fresh, &map, road, [0.0; 2]);
            assert_eq!(cached.state(), fresh.state(), "step {k}");
        }
    }

    /// Every vector width of the affine kernel gives the same bits (no FMA, one order).
    #[test]
    fn the_affine_kernel_gives_the_same_bits_on_every_simd_path() {
        let map = AffineStep::new(&HalfCarModel::new(&VehicleParams::default()), 1e-3);
        for k in 0..200u32 {
            let x = |i: u32| {
                ((k * 16 + i) as f64 * 0.618_033_988_7).sin() * 10f64.powi((i % 7) as i32 - 3)
            };
            let z: [f64; 8] = core::array::from_fn(|i| x(i as u32));
            let w: [f64; 8] = core::array::from_fn(|i| x(8 + i as u32));
            let dispatched = map.apply_arrays(&z, &w);
            let baseline = affine_kernel(&map.cols, &z, &w);
            assert_eq!(dispatched.map(f64::to_bits), baseline.map(f64::to_bits));
        }
        eprintln!("affine kernel path on this CPU: {:?}", map.simd);
    }
}
