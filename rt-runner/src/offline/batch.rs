//! The batched lean cycle: [`LANES`] study cases stepped together, one per lane of a
//! vector register, each lane with the bits of its own [`run_kept_case`].
//!
//! The lanes are structures of arrays ([`plant::lanes`], [`controller::lanes`] and
//! [`KeptLanes`] here): each operation of the scalar lean cycle becomes one loop over the
//! lanes in the same order and without FMA. What stays per lane and scalar: the road
//! heights when the cases drive different roads (a shared road is evaluated once per
//! time), the bumpless enable ramp (a few hundred cycles
//! at the start, until every lane has handed over), and naming an envelope violation
//! (only when a lane leaves the envelope; the inside test itself is vectorised).
//!
//! The class batched: linear tyre, affine integrator, and passive, the plain LQR state
//! feedback ([`ControlLaw::StateFeedback`]), the comfort LQR with its Wk filter
//! ([`ControlLaw::WeightedStateFeedback`]) or the paper's skyhook-PID
//! ([`ControlLaw::SkyhookPid`]), which read the true state, its velocities and the
//! measured forces only, never the noisy measurements ([`BatchClass::of`]); the LQG
//! observer reads those and stays scalar. Every other
//! case, and a batch whose cases do not share one step, keeps the scalar lean cycle.
//! A lane that diverges keeps its metrics and divergence as of that cycle, as the
//! scalar case stops there, and is then held at rest while the others go on.

// Lane loops index several arrays in lockstep by the lane, which is the form LLVM
// vectorises; iterator zips over five arrays would only hide that.
#![allow(clippy::needless_range_loop)]

use controller::lanes::{
    ActuatorLanes, EnvelopeLanes, FeedbackLane, SkyhookLanes, StateFeedbackLanes,
};
use controller::{finite_or_zero, ActuatorModel, BumplessEnable, CommandEnvelope, ControlLaw};
use plant::lanes::{PlantLanes, WeightingLanes};
use plant::{HalfCarModel, IsoWeighting, PhysicalEnvelope, RoadInput, TyreModel, WeightingFilter};

use super::lean::{run_kept_case, KeptMetrics};
use super::{mode_name, Divergence};
use crate::bench::SafetyLimits;
use crate::config::{IntegratorKind, ModelSetup};

/// Cases per batch: eight f64 lanes are one AVX-512 register (two AVX ones).
pub const LANES: usize = 8;

/// Whether a case can run in a batch lane.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchClass {
    /// Passive, the plain or the comfort state feedback or the skyhook-PID, linear tyre,
    /// affine step: batchable.
    Lane,
    /// Any other law, tyre or integrator: the scalar lean cycle.
    Scalar,
}

impl BatchClass {
    /// Why `setup` runs in the scalar lean cycle (what keeps it out of the class), or
    /// `None` when it is batchable: every law but the LQG reads the true state, its
    /// velocities and the measured forces only.
    pub fn scalar_reason(setup: &ModelSetup) -> Option<&'static str> {
        let observed = match setup.control_law() {
            ControlLaw::StateFeedback(_)
            | ControlLaw::WeightedStateFeedback(_)
            | ControlLaw::SkyhookPid(_) => false,
            ControlLaw::ObservedStateFeedback(_) => true,
            ControlLaw::Compensated(_) => {
                return Some("the law compensates the identified actuator's delay or valve")
            }
        };
        if setup.rig.is_some() {
            Some("the actuator is an identified or virtual rig, not the nominal lag")
        } else if observed {
            Some("the LQG observer reads the noisy sensors")
        } else if setup.integrator != IntegratorKind::Affine {
            Some("plant.integrator is not \"affine\"")
        } else if setup.tyre != TyreModel::Linear {
            Some("the unilateral tyre has no affine step")
        } else {
            None
        }
    }

    /// The class of `setup`.
    pub fn of(setup: &ModelSetup) -> Self {
        match Self::scalar_reason(setup) {
            None => BatchClass::Lane,
            Some(_) => BatchClass::Scalar,
        }
    }
}

/// [`KeptMetrics`] over `L` lanes: the same accumulators, lane by lane, in the same
/// order.
#[derive(Debug, Clone, Copy)]
pub struct KeptLanes<const L: usize> {
    n: u64,
    sum_acc2: [f64; L],
    sum_pitch2: [f64; L],
    peak_acc: [f64; L],
    peak_force: [[f64; L]; 2],
    wk: WeightingLanes<L>,
    sum_wk2: [f64; L],
    sum_dyn_tyre2: [[f64; L]; 2],
    peak_wheel: [[f64; L]; 2],
    dt_s: f64,
}

impl<const L: usize> KeptLanes<L> {
    /// Fresh accumulators for samples every `dt_s`.
    pub fn new(dt_s: f64) -> Self {
        Self {
            n: 0,
            sum_acc2: [0.0; L],
            sum_pitch2: [0.0; L],
            peak_acc: [0.0; L],
            peak_force: [[0.0; L]; 2],
            wk: WeightingLanes::new(IsoWeighting::Wk, dt_s),
            sum_wk2: [0.0; L],
            sum_dyn_tyre2: [[0.0; L]; 2],
            peak_wheel: [[0.0; L]; 2],
            dt_s,
        }
    }

    /// One sample per lane: `KeptMetrics::push`'s fields, `[lane]` or `[axle][lane]`.
    #[inline(always)]
    fn push(
        &mut self,
        body_acc_mps2: &[f64; L],
        z: &[[f64; L]; 8],
        actuator_force_n: &[[f64; L]; 2],
        dynamic_tyre_force_n: &[[f64; L]; 2],
    ) {
        self.n += 1;
        for l in 0..L {
            let acc = body_acc_mps2[l];
            let a = acc.abs();
            self.sum_acc2[l] += acc * acc;
            self.sum_pitch2[l] += z[1][l] * z[1][l];
            if a > self.peak_acc[l] {
                self.peak_acc[l] = a;
            }
        }
        for i in 0..2 {
            for l in 0..L {
                self.peak_wheel[i][l] = self.peak_wheel[i][l].max(z[2 + i][l].abs());
                self.peak_force[i][l] = self.peak_force[i][l].max(actuator_force_n[i][l].abs());
                let d = dynamic_tyre_force_n[i][l];
                self.sum_dyn_tyre2[i][l] += d * d;
            }
        }
        let y = self.wk.step(body_acc_mps2);
        for l in 0..L {
            self.sum_wk2[l] += y[l] * y[l];
        }
    }

    /// Lane `lane`'s accumulators as a [`KeptMetrics`] (its [`KeptMetrics::value`]s;
    /// the Wk filter's state, which no value reads, is not carried over).
    pub fn lane(&self, lane: usize) -> KeptMetrics {
        KeptMetrics {
            n: self.n,
            sum_acc2: self.sum_acc2[lane],
            sum_pitch2: self.sum_pitch2[lane],
            peak_acc: self.peak_acc[lane],
            peak_force: [self.peak_force[0][lane], self.peak_force[1][lane]],
            wk: WeightingFilter::new(IsoWeighting::Wk, self.dt_s),
            sum_wk2: self.sum_wk2[lane],
            sum_dyn_tyre2: [self.sum_dyn_tyre2[0][lane], self.sum_dyn_tyre2[1][lane]],
            peak_wheel: [self.peak_wheel[0][lane], self.peak_wheel[1][lane]],
        }
    }
}

/// What one lane's case came to: [`run_kept_case`]'s result.
pub type KeptOutcome = (KeptMetrics, Option<Divergence>);

/// `L` cases of the batch class in one closed loop (see the module doc); no allocation
/// per cycle.
#[derive(Debug, Clone)]
pub struct KeptBatch<const L: usize = LANES> {
    plant: PlantLanes<L>,
    roads: [RoadInput; L],
    /// Every lane drives the same road (a study that varies the car, not the road): the
    /// heights are evaluated once per time and broadcast, the same values per lane.
    shared_road: bool,
    /// Every lane is passive: the command, and so the applied force, is +0.0 on every
    /// cycle (the envelope, the ramp and the actuator map +0.0 to +0.0 from rest), so
    /// the cycle skips them.
    all_passive: bool,
    law: StateFeedbackLanes<L>,
    /// The skyhook-PID lanes' laws, when there are any (their `law` lanes are passive).
    skyhook: Option<SkyhookLanes<L>>,
    bumpless: [BumplessEnable; L],
    /// Every live lane's ramp has handed over: requests pass through.
    bumpless_done: bool,
    envelope: EnvelopeLanes<L>,
    /// Front and rear actuators.
    actuators: [ActuatorLanes<L>; 2],
    /// The commands written last cycle, `[axle][lane]`.
    command_n: [[f64; L]; 2],
    metrics: KeptLanes<L>,
    plant_envelope: PhysicalEnvelope,
    /// The road heights at the end of the last step and that time's bits: the next
    /// cycle's heights when its time has the same bits (as the scalar plant's cache).
    road_end: ([[f64; L]; 2], u64),
    plant_cycles: u64,
    modes: [&'static str; L],
    /// `Some` once a lane's case is over.
    outcomes: [Option<KeptOutcome>; L],
    isa: Isa,
}

/// The widest vector unit the cycle may be compiled for on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Isa {
    Baseline,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx512,
}

impl Isa {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::is_x86_feature_detected!("avx") {
                return Isa::Avx;
            }
        }
        Isa::Baseline
    }
}

impl<const L: usize> KeptBatch<L> {
    /// The batch of `setups` (lane `l` is `setups[l]`), at the state the scalar
    /// [`super::lean::LeanCase`] is in at its first plant cycle.
    ///
    /// # Panics
    /// If a setup is not of [`BatchClass::Lane`] or the setups do not share one step
    /// `dt_s` (callers check with [`batchable`]).
    pub fn new(setups: &[&ModelSetup; L]) -> Self {
        assert!(
            batchable(setups),
            "a batch needs batch-class cases with one dt_s"
        );
        let dt_s = setups[0].dt_s;
        let limits = SafetyLimits::default();
        // The scalar case draws the sensor noise through the connect cycles and every
        // cycle after; no law of the class reads the measurements it corrupts, so a lane
        // draws none.
        let models: [HalfCarModel; L] = std::array::from_fn(|l| {
            HalfCarModel::new(&setups[l].vehicle).with_tyre(setups[l].tyre)
        });
        let control: [ControlLaw; L] = std::array::from_fn(|l| setups[l].control_law());
        let laws: [FeedbackLane; L] = control.map(|c| match c {
            ControlLaw::StateFeedback(f) => FeedbackLane::Plain(f),
            ControlLaw::WeightedStateFeedback(w) => FeedbackLane::Weighted(w),
            _ => FeedbackLane::Passive,
        });
        let actuator_models: [ActuatorModel; L] =
            std::array::from_fn(|l| ActuatorModel::new(setups[l].actuator, dt_s));
        let envelopes: [CommandEnvelope; L] = std::array::from_fn(|l| {
            let a = setups[l].actuator;
            CommandEnvelope::new(a.max_force_n, a.max_slew_n_per_s, dt_s)
                .expect("actuator limits validated with the config")
        });
        let roads: [RoadInput; L] = std::array::from_fn(|l| setups[l].road.clone());
        let shared_road = roads.iter().all(|r| r == &roads[0]);
        // A passive-mode skyhook is no lane of `skyhook` (`SkyhookLanes::new`).
        let skyhook = SkyhookLanes::new(&control.map(|c| match c {
            ControlLaw::SkyhookPid(c) => Some(c),
            _ => None,
        }));
        let all_passive = laws.iter().all(|l| *l == FeedbackLane::Passive) && !skyhook.any_active();
        let mut road_now = [[0.0; L]; 2];
        for (l, road) in roads.iter().enumerate() {
            let y = road.heights_m(0.0);
            road_now[0][l] = y[0];
            road_now[1][l] = y[1];
        }
        Self {
            plant: PlantLanes::new(&std::array::from_fn(|l| &models[l]), dt_s),
            roads,
            shared_road,
            all_passive,
            law: StateFeedbackLanes::of(&laws),
            skyhook: skyhook.any_active().then_some(skyhook),
            bumpless: std::array::from_fn(|l| {
                BumplessEnable::new(
                    limits.enable_ramp_slew_n_per_s(setups[l].actuator.max_slew_n_per_s),
                    dt_s,
                )
                .expect("enable slew validated with the config")
            }),
            bumpless_done: false,
            envelope: EnvelopeLanes::new(&envelopes),
            actuators: [ActuatorLanes::new(&actuator_models); 2],
            command_n: [[0.0; L]; 2],
            metrics: KeptLanes::new(dt_s),
            plant_envelope: limits.plant_envelope,
            road_end: (road_now, 0.0f64.to_bits()),
            plant_cycles: 0,
            modes: std::array::from_fn(|l| mode_name(setups[l].mode)),
            outcomes: std::array::from_fn(|_| None),
            isa: Isa::detect(),
        }
    }

    /// Plant cycles run so far.
    pub fn plant_cycles(&self) -> u64 {
        self.plant_cycles
    }

    /// Lanes whose case is still running.
    pub fn live_lanes(&self) -> usize {
        self.outcomes.iter().filter(|o| o.is_none()).count()
    }

    /// The road heights of every lane at `t_s`.
    #[inline]
    fn heights(&self, t_s: f64) -> [[f64; L]; 2] {
        if self.shared_road {
            let h = self.roads[0].heights_m(t_s);
            return [[h[0]; L], [h[1]; L]];
        }
        let mut y = [[0.0; L]; 2];
        for (l, road) in self.roads.iter().enumerate() {
            let h = road.heights_m(t_s);
            y[0][l] = h[0];
            y[1][l] = h[1];
        }
        y
    }

    /// One cycle of every lane, the scalar [`super::lean::LeanCase::cycle`]'s steps in
    /// its order. A lane that leaves the envelope ends its case here (its sample of this
    /// cycle counted).
    ///
    /// The binary is built for baseline x86-64 (two f64 per SSE2 register); on a CPU
    /// with AVX-512F or AVX (detected once, at `new`) the whole cycle is compiled again
    /// for the wider registers. Rust never contracts a·b + c into an FMA, so every
    /// path gives the same bits (as [`plant::AffineStep`]'s kernels).
    #[inline]
    pub fn cycle(&mut self) {
        #[cfg(target_arch = "x86_64")]
        {
            match self.isa {
                Isa::Avx512 => {
                    // SAFETY: `Isa::Avx512` is only set when the CPU reports avx512f.
                    return unsafe { self.cycle_avx512() };
                }
                Isa::Avx => {
                    // SAFETY: `Isa::Avx` is only set when the CPU reports avx.
                    return unsafe { self.cycle_avx() };
                }
                Isa::Baseline => {}
            }
        }
        self.cycle_lanes()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn cycle_avx512(&mut self) {
        self.cycle_lanes()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn cycle_avx(&mut self) {
        self.cycle_lanes()
    }

    #[inline(always)]
    fn cycle_lanes(&mut self) {
        let applied_n = if self.all_passive {
            [[0.0; L]; 2]
        } else {
            [
                self.actuators[0].step(&self.command_n[0]),
                self.actuators[1].step(&self.command_n[1]),
            ]
        };
        let t_s = self.plant.time_s();
        let y0 = if self.road_end.1 == t_s.to_bits() {
            self.road_end.0
        } else {
            self.heights(t_s)
        };
        let out = self.plant.observe(&applied_n, &y0);
        let z = *self.plant.state();
        let all_inside = plant::lanes::all_inside(&self.plant_envelope, &z, &out.body_acc_mps2);
        self.metrics.push(
            &out.body_acc_mps2,
            &z,
            &applied_n,
            &out.dynamic_tyre_force_n,
        );
        if !all_inside {
            self.end_lanes_outside(&z, &out.body_acc_mps2, t_s);
        }
        if !self.all_passive {
            let mut request = self.law.update(&z, &applied_n);
            if let Some(sky) = &mut self.skyhook {
                let r = sky.update(&out.suspension_velocity_mps, &out.body_corner_velocity_mps);
                for i in 0..2 {
                    for l in 0..L {
                        if sky.is_active(l) {
                            request[i][l] = r[i][l];
                        }
                    }
                }
            }
            let request = if self.bumpless_done {
                request.map(|r| r.map(finite_or_zero))
            } else {
                self.ramp(request)
            };
            self.command_n = self.envelope.apply(&request);
        }
        let dt = self.plant.dt_s();
        let yh = self.heights(t_s + 0.5 * dt);
        let t1 = t_s + dt;
        let y1 = self.heights(t1);
        self.plant.step(&applied_n, &y0, &yh, &y1);
        self.road_end = (y1, t1.to_bits());
        self.plant_cycles += 1;
    }

    /// The bumpless ramp lane by lane (its state is per lane and short-lived).
    fn ramp(&mut self, request: [[f64; L]; 2]) -> [[f64; L]; 2] {
        let mut out = [[0.0; L]; 2];
        let mut done = true;
        for l in 0..L {
            let r = self.bumpless[l].apply([request[0][l], request[1][l]]);
            out[0][l] = r[0];
            out[1][l] = r[1];
            done &= self.outcomes[l].is_some() || self.bumpless[l].is_done();
        }
        self.bumpless_done = done;
        out
    }

    /// Ends the case of every live lane the full envelope check refuses.
    #[cold]
    fn end_lanes_outside(&mut self, z: &[[f64; L]; 8], body_acc_mps2: &[f64; L], t_s: f64) {
        for l in 0..L {
            if self.outcomes[l].is_some() {
                continue;
            }
            let state: [f64; 8] = std::array::from_fn(|j| z[j][l]);
            if let Err(v) = self.plant_envelope.check(&state, body_acc_mps2[l]) {
                let d = Divergence::new(self.modes[l], self.plant_cycles, t_s, v);
                self.outcomes[l] = Some((self.metrics.lane(l), Some(d)));
                self.plant.rest_lane(l);
            }
        }
    }

    /// Runs every lane for `horizon_s` (or until every lane's case is over); each lane's
    /// [`run_kept_case`] result.
    pub fn run(mut self, horizon_s: f64) -> [KeptOutcome; L] {
        let cycles = (horizon_s / self.plant.dt_s()).round() as u64;
        while self.plant_cycles < cycles && self.live_lanes() > 0 {
            // A stop signal cuts a long case short; the command then exits 128 + N (130 for SIGINT).
            if self.plant_cycles.is_multiple_of(4096) && crate::process::stop_requested() {
                break;
            }
            self.cycle();
        }
        let metrics = self.metrics;
        let mut outcomes = self.outcomes;
        std::array::from_fn(|l| {
            outcomes[l]
                .take()
                .unwrap_or_else(|| (metrics.lane(l), None))
        })
    }
}

/// Whether `setups` can share a batch: all of [`BatchClass::Lane`] with one `dt_s`.
pub fn batchable(setups: &[&ModelSetup]) -> bool {
    setups.iter().all(|s| {
        BatchClass::of(s) == BatchClass::Lane && s.dt_s.to_bits() == setups[0].dt_s.to_bits()
    })
}

/// [`run_kept_case`] of each of `setups` (one per case, in order), the batchable ones
/// [`LANES`] at a time: a short last batch is padded with copies of its first case,
/// whose results are dropped. When `setups` are not all batchable together, every case
/// runs the scalar lean cycle. The results are the same bits either way.
pub fn run_kept_cases(setups: &[ModelSetup], horizon_s: f64) -> Vec<KeptOutcome> {
    let refs: Vec<&ModelSetup> = setups.iter().collect();
    if setups.is_empty() || !batchable(&refs) {
        return setups.iter().map(|s| run_kept_case(s, horizon_s)).collect();
    }
    let mut out = Vec::with_capacity(setups.len());
    for chunk in refs.chunks(LANES) {
        let lanes: [&ModelSetup; LANES] =
            std::array::from_fn(|l| *chunk.get(l).unwrap_or(&chunk[0]));
        let results = KeptBatch::<LANES>::new(&lanes).run(horizon_s);
        out.extend(results.into_iter().take(chunk.len()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BenchConfig;
    use controller::ControllerMode;

    /// Every instruction-set path of the cycle (the baseline build and the AVX one, which
    /// a CPU with AVX-512 never picks on its own) gives each lane its scalar case's bits.
    #[test]
    fn every_instruction_set_path_gives_the_scalar_bits() {
        let at = |file: &str| {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../bench-configs")
                .join(file);
            ModelSetup {
                integrator: IntegratorKind::Affine,
                ..BenchConfig::load(&path)
                    .unwrap()
                    .model_setup_at(40.0, 3.0)
                    .unwrap()
            }
        };
        let (plain, comfort, skyhook) = (
            at("control/lqr.toml"),
            at("control/comfort.toml"),
            at("paper-40kmh.toml"),
        );
        // Plain LQR, passive, comfort and skyhook-PID lanes side by side.
        let setups: [ModelSetup; LANES] = std::array::from_fn(|l| {
            let mut s = match l {
                2 | 5 => comfort.clone(),
                0 | 6 => skyhook.clone(),
                _ => plain.clone(),
            };
            s.vehicle.sprung_mass_kg *= 0.9 + 0.03 * l as f64;
            if l % 3 == 1 {
                s.mode = ControllerMode::Passive;
            }
            s
        });
        let refs: [&ModelSetup; LANES] = std::array::from_fn(|l| &setups[l]);
        let want: Vec<KeptOutcome> = setups.iter().map(|s| run_kept_case(s, 3.0)).collect();
        let mut isas = vec![Isa::Baseline];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx") {
                isas.push(Isa::Avx);
            }
            if std::is_x86_feature_detected!("avx512f") {
                isas.push(Isa::Avx512);
            }
        }
        for isa in isas {
            let mut batch = KeptBatch::<LANES>::new(&refs);
            batch.isa = isa;
            let got = batch.run(3.0);
            for (l, ((k, d), (w, wd))) in got.iter().zip(&want).enumerate() {
                assert_eq!(d.is_none(), wd.is_none(), "{isa:?} lane {l}");
                for m in crate::offline::lean::Metric::ALL {
                    assert_eq!(
                        k.value(m).to_bits(),
                        w.value(m).to_bits(),
                        "{isa:?} lane {l} {m}"
                    );
                }
            }
        }
    }
}
