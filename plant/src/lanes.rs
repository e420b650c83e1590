//! `L` linear half-cars and their Wk weighting filters as structures of arrays, for the
//! batched study cycle: each lane is one case, every quantity an `[f64; L]`, every
//! operation a plain loop over the lanes (vector instructions at L = 8).
//!
//! Each lane does the arithmetic of the scalar types
//! ([`HalfCarPlant::observe`](crate::HalfCarPlant::observe)'s body acceleration and dynamic
//! tyre force, [`HalfCarPlant::step_affine`](crate::HalfCarPlant::step_affine), the
//! [`WeightingFilter`]) in the same order and without FMA, so it has their bits; the
//! tests below hold every lane to its scalar plant, and a change to one must be made to
//! both.

// The lane functions are `#[inline(always)]` so that the batched cycle's AVX and AVX-512
// copies (rt-runner's `offline::batch`) vectorise them at their width.
// Lane loops index several arrays in lockstep by the lane, which is the form LLVM
// vectorises; iterator zips over five arrays would only hide that.
#![allow(clippy::needless_range_loop)]

use crate::comfort::{IsoWeighting, WeightingFilter};
use crate::envelope::PhysicalEnvelope;
use crate::integrator::{AffineBatch, AffineStep};
use crate::model::{HalfCarModel, TyreModel};

/// What [`PlantLanes::observe`] gives per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneOutputs<const L: usize> {
    /// Body (CG) vertical acceleration ẍc, m/s².
    pub body_acc_mps2: [f64; L],
    /// Dynamic tyre force `[axle][lane]`, N (compression positive).
    pub dynamic_tyre_force_n: [[f64; L]; 2],
    /// Suspension deflection rate `[axle][lane]`, m/s (the skyhook-PID's relative error).
    pub suspension_velocity_mps: [[f64; L]; 2],
    /// Body velocity at the suspension mounts `[axle][lane]`, m/s (its absolute error).
    pub body_corner_velocity_mps: [[f64; L]; 2],
}

/// `L` linear-tyre half-cars stepped by their affine maps, all with one step and one
/// clock: the plant of `L` cases of one study.
#[derive(Clone, Debug)]
pub struct PlantLanes<const L: usize> {
    map: AffineBatch<L>,
    l1: [f64; L],
    l2: [f64; L],
    k1: [f64; L],
    k2: [f64; L],
    c1: [f64; L],
    c2: [f64; L],
    inv_m: [f64; L],
    /// The tyre rates as `dynamic_tyre_force_n` reads them (from the parameters).
    kt_front: [f64; L],
    kt_rear: [f64; L],
    /// `z[state][lane]`.
    z: [[f64; L]; 8],
    step_count: u64,
    dt_s: f64,
    time_s: f64,
}

impl<const L: usize> PlantLanes<L> {
    /// The plants of `models` at rest at time 0, stepped every `dt_s`.
    ///
    /// # Panics
    /// If a model has the unilateral tyre (its step is not affine) or `dt_s` is not
    /// finite and > 0, as [`crate::HalfCarPlant::new`].
    pub fn new(models: &[&HalfCarModel; L], dt_s: f64) -> Self {
        assert!(dt_s.is_finite() && dt_s > 0.0, "dt_s must be > 0");
        assert!(
            models.iter().all(|m| m.tyre() == TyreModel::Linear),
            "the affine step needs the linear tyre"
        );
        let maps: [AffineStep; L] = core::array::from_fn(|l| AffineStep::new(models[l], dt_s));
        let c = |f: fn(&HalfCarModel) -> f64| models.map(f);
        Self {
            map: AffineBatch::new(&maps),
            l1: c(|m| m.coeffs.l1),
            l2: c(|m| m.coeffs.l2),
            k1: c(|m| m.coeffs.k1),
            k2: c(|m| m.coeffs.k2),
            c1: c(|m| m.coeffs.c1),
            c2: c(|m| m.coeffs.c2),
            inv_m: c(|m| m.coeffs.inv_m),
            kt_front: c(|m| m.params.front_tyre_n_per_m),
            kt_rear: c(|m| m.params.rear_tyre_n_per_m),
            z: [[0.0; L]; 8],
            step_count: 0,
            dt_s,
            time_s: 0.0,
        }
    }

    /// The states, `[state][lane]`.
    pub fn state(&self) -> &[[f64; L]; 8] {
        &self.z
    }

    /// Puts lane `lane` back at rest (a lane whose case is over, so that it carries no
    /// non-finite values on).
    pub fn rest_lane(&mut self, lane: usize) {
        for zi in &mut self.z {
            zi[lane] = 0.0;
        }
    }

    /// Simulated time, s, as [`crate::HalfCarPlant::time_s`]: steps × dt.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Integration step, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The body acceleration, dynamic tyre forces and the skyhook-PID's velocities now,
    /// with `force_n[axle][lane]` applied and the road at `road_m[axle][lane]`:
    /// [`crate::HalfCarPlant::observe`]'s `body_acc_mps2`, `dynamic_tyre_force_n`,
    /// `suspension_velocity_mps` and `body_corner_velocity_mps`, lane by lane.
    #[inline(always)]
    pub fn observe(&self, force_n: &[[f64; L]; 2], road_m: &[[f64; L]; 2]) -> LaneOutputs<L> {
        let z = &self.z;
        let mut out = LaneOutputs {
            body_acc_mps2: [0.0; L],
            dynamic_tyre_force_n: [[0.0; L]; 2],
            suspension_velocity_mps: [[0.0; L]; 2],
            body_corner_velocity_mps: [[0.0; L]; 2],
        };
        for l in 0..L {
            let (xc, ph, x1, x2) = (z[0][l], z[1][l], z[2][l], z[3][l]);
            let (vc, w, v1, v2) = (z[4][l], z[5][l], z[6][l], z[7][l]);
            let d1 = xc - x1 - self.l1[l] * ph;
            let d2 = xc - x2 + self.l2[l] * ph;
            let dd1 = vc - v1 - self.l1[l] * w;
            let dd2 = vc - v2 + self.l2[l] * w;
            let f1 = self.k1[l] * d1 + self.c1[l] * dd1 - force_n[0][l];
            let f2 = self.k2[l] * d2 + self.c2[l] * dd2 - force_n[1][l];
            out.body_acc_mps2[l] = -(f1 + f2) * self.inv_m[l];
            out.dynamic_tyre_force_n[0][l] = self.kt_front[l] * (road_m[0][l] - x1);
            out.dynamic_tyre_force_n[1][l] = self.kt_rear[l] * (road_m[1][l] - x2);
            out.suspension_velocity_mps[0][l] = dd1;
            out.suspension_velocity_mps[1][l] = dd2;
            out.body_corner_velocity_mps[0][l] = vc - self.l1[l] * w;
            out.body_corner_velocity_mps[1][l] = vc + self.l2[l] * w;
        }
        out
    }

    /// One step of every lane, [`crate::HalfCarPlant::step_affine`]'s: the force
    /// `force_n[axle][lane]` held, the road `[axle][lane]` at t (`y0`), t + dt/2 (`yh`)
    /// and t + dt (`y1`).
    #[inline(always)]
    pub fn step(
        &mut self,
        force_n: &[[f64; L]; 2],
        y0: &[[f64; L]; 2],
        yh: &[[f64; L]; 2],
        y1: &[[f64; L]; 2],
    ) {
        let w = [
            force_n[0], force_n[1], y0[0], y0[1], yh[0], yh[1], y1[0], y1[1],
        ];
        self.z = self.map.apply(&self.z, &w);
        self.step_count += 1;
        self.time_s = self.step_count as f64 * self.dt_s;
    }
}

/// [`PhysicalEnvelope::check`]'s one-pass verdict over `L` lanes: whether every lane's
/// state `z[state][lane]` and body acceleration are inside (and so finite). Only when it
/// is `false` does a lane need the scalar check, which names its violation.
#[inline(always)]
pub fn all_inside<const L: usize>(
    envelope: &PhysicalEnvelope,
    z: &[[f64; L]; 8],
    body_acc_mps2: &[f64; L],
) -> bool {
    let lim = envelope.limits();
    let mut all = lim.iter().all(|l| l.is_finite());
    for l in 0..L {
        let mut inside = body_acc_mps2[l].abs() <= lim[8];
        for j in 0..8 {
            inside &= z[j][l].abs() <= lim[j];
        }
        all &= inside;
    }
    all
}

/// `L` [`WeightingFilter`]s of one weighting and one sample time (the coefficients are
/// shared, the filter states are per lane).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WeightingLanes<const L: usize> {
    b: [[f64; 3]; 4],
    a: [[f64; 2]; 4],
    /// `s[section][delay][lane]`.
    s: [[[f64; L]; 2]; 4],
    n: usize,
}

impl<const L: usize> WeightingLanes<L> {
    /// `L` fresh filters as [`WeightingFilter::new`]`(w, dt_s)`.
    pub fn new(w: IsoWeighting, dt_s: f64) -> Self {
        let f = WeightingFilter::new(w, dt_s);
        let mut lanes = Self {
            b: [[0.0; 3]; 4],
            a: [[0.0; 2]; 4],
            s: [[[0.0; L]; 2]; 4],
            n: 0,
        };
        for (k, (b, a)) in f.sections().enumerate() {
            lanes.b[k] = b;
            lanes.a[k] = a;
            lanes.n = k + 1;
        }
        lanes
    }

    /// Filters one sample per lane.
    #[inline(always)]
    pub fn step(&mut self, x: &[f64; L]) -> [f64; L] {
        let mut acc = *x;
        for k in 0..self.n {
            let (b, a, s) = (self.b[k], self.a[k], &mut self.s[k]);
            for l in 0..L {
                let y = b[0] * acc[l] + s[0][l];
                s[0][l] = b[1] * acc[l] - a[0] * y + s[1][l];
                s[1][l] = b[2] * acc[l] - a[1] * y;
                acc[l] = y;
            }
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::road::{Haversine, RoadInput, RoadProfile};
    use crate::{HalfCarPlant, VehicleParams};

    const L: usize = 8;

    /// Eight different vehicles with different forces per lane, over the paper's pothole:
    /// each lane's observed outputs and state have the bits of its own scalar plant
    /// stepped by its own affine map.
    #[test]
    fn each_plant_lane_has_the_bits_of_its_scalar_plant() {
        let models: [HalfCarModel; L] = core::array::from_fn(|l| {
            let mut p = VehicleParams::default();
            p.sprung_mass_kg *= 0.8 + 0.05 * l as f64;
            p.front_damper_ns_per_m *= 1.2 - 0.04 * l as f64;
            p.rear_tyre_n_per_m *= 0.9 + 0.03 * l as f64;
            HalfCarModel::new(&p)
        });
        let dt = 1e-3;
        let road = RoadInput::new(
            RoadProfile::Pothole(Haversine {
                start_m: 1.0,
                depth_m: 0.1,
                width_m: 0.3,
            }),
            11.1,
            2.7,
        )
        .unwrap();
        let mut scalar: [HalfCarPlant; L] =
            core::array::from_fn(|l| HalfCarPlant::new(models[l].clone(), dt));
        let maps: [AffineStep; L] = core::array::from_fn(|l| AffineStep::new(&models[l], dt));
        let mut lanes = PlantLanes::new(&core::array::from_fn(|l| &models[l]), dt);
        for k in 0..4000 {
            let f: [[f64; L]; 2] = [0, 1].map(|i| {
                core::array::from_fn(|l| 900.0 * (0.013 * k as f64 + (i + 2 * l) as f64).sin())
            });
            let t = lanes.time_s();
            let y0 = [0, 1].map(|i| core::array::from_fn(|_| road.heights_m(t)[i]));
            let yh = [0, 1].map(|i| core::array::from_fn(|_| road.heights_m(t + 0.5 * dt)[i]));
            let y1 = [0, 1].map(|i| core::array::from_fn(|_| road.heights_m(t + dt)[i]));
            let out = lanes.observe(&f, &y0);
            for l in 0..L {
                let fl = [f[0][l], f[1][l]];
                let want = scalar[l].observe(&road, fl);
                assert_eq!(
                    out.body_acc_mps2[l].to_bits(),
                    want.body_acc_mps2.to_bits(),
                    "step {k} lane {l}"
                );
                for i in 0..2 {
                    for (what, got, want) in [
                        (
                            "tyre force",
                            out.dynamic_tyre_force_n[i][l],
                            want.dynamic_tyre_force_n[i],
                        ),
                        (
                            "suspension velocity",
                            out.suspension_velocity_mps[i][l],
                            want.suspension_velocity_mps[i],
                        ),
                        (
                            "corner velocity",
                            out.body_corner_velocity_mps[i][l],
                            want.body_corner_velocity_mps[i],
                        ),
                    ] {
                        assert_eq!(
                            got.to_bits(),
                            want.to_bits(),
                            "step {k} lane {l} {what} {i}"
                        );
                    }
                }
                for (j, zj) in lanes.state().iter().enumerate() {
                    assert_eq!(
                        zj[l].to_bits(),
                        want.state[j].to_bits(),
                        "step {k} lane {l} state {j}"
                    );
                }
                scalar[l].step_affine(&maps[l], &road, fl);
            }
            lanes.step(&f, &y0, &yh, &y1);
            assert_eq!(lanes.time_s().to_bits(), scalar[0].time_s().to_bits());
        }
        assert!(
            lanes.state()[2].iter().any(|x| x.abs() > 1e-4),
            "the pothole moved the wheels"
        );
    }

    /// The lanes' verdict is "every lane's `check` is `Ok`", for each value of each lane
    /// at, past and far past its limit, NaN and ±∞, and with a limit that is not finite.
    #[test]
    fn all_inside_is_every_lanes_check() {
        for e in [
            PhysicalEnvelope::DEFAULT,
            PhysicalEnvelope {
                max_pitch_rad: f64::NAN,
                ..PhysicalEnvelope::DEFAULT
            },
        ] {
            let z0: [[f64; L]; 8] =
                core::array::from_fn(|j| core::array::from_fn(|l| 0.01 * (j + l) as f64 - 0.05));
            let acc0: [f64; L] = core::array::from_fn(|l| 2.0 - l as f64);
            let verdict = |z: &[[f64; L]; 8], acc: &[f64; L]| {
                (0..L).all(|l| e.check(&core::array::from_fn(|j| z[j][l]), acc[l]).is_ok())
            };
            assert_eq!(all_inside(&e, &z0, &acc0), verdict(&z0, &acc0));
            let mut outside = 0;
            for i in 0..9 {
                let limit = e.limits()[i];
                for v in [limit, limit * 1.5, f64::NAN, f64::NEG_INFINITY] {
                    let (mut z, mut acc) = (z0, acc0);
                    let lane = (i + 3) % L;
                    if i < 8 {
                        z[i][lane] = v;
                    } else {
                        acc[lane] = v;
                    }
                    let want = verdict(&z, &acc);
                    outside += usize::from(!want);
                    assert_eq!(all_inside(&e, &z, &acc), want, "value {i} = {v}, {e:?}");
                }
            }
            assert!(outside >= 27, "{outside} cases outside");
        }
    }

    #[test]
    fn each_weighting_lane_has_the_bits_of_its_scalar_filter() {
        for w in [IsoWeighting::Wk, IsoWeighting::We] {
            let mut scalar = [WeightingFilter::new(w, 1e-3); L];
            let mut lanes = WeightingLanes::<L>::new(w, 1e-3);
            for k in 0..5000 {
                let x: [f64; L] =
                    core::array::from_fn(|l| (0.05 * k as f64 * (1 + l) as f64).sin() * 3.0);
                let y = lanes.step(&x);
                for l in 0..L {
                    assert_eq!(
                        y[l].to_bits(),
                        scalar[l].step(x[l]).to_bits(),
                        "sample {k} lane {l}"
                    );
                }
            }
        }
    }
}
