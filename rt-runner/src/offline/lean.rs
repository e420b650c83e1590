//! The lean offline cycle: the physics of one in-process [`Bench`](crate::bench::Bench)
//! cycle without the rig safety supervisor, for studies of 10^5 cases.
//!
//! A study runs a virtual rig: the in-process actuators always answer, never lie about
//! their mode, have no stroke, no pressure and no heartbeat, and the following-error
//! monitor compares the actuator model with itself. With the offline engine's
//! `SafetyLimits::default()` the only interlock that can change what the plant sees is
//! `plant_diverged`, and [`offline::run_case`](super::run_case) stops the case on the very
//! cycle it trips. Everything else the supervisor does per cycle (lifecycle, detectors,
//! the monitor's second actuator model, the cycle record) is work a study throws away:
//! about half of a study case's time in `perf`.
//!
//! What is kept, in the Bench's order: read the measured force (the two actuator models
//! stepped on last cycle's command), observe the plant, the sensors and their seeded
//! noise, the control law's own `update`, the bumpless enable ramp, the command envelope,
//! the metrics sample, the plant step. The Bench's connect phase is reproduced where it
//! touches the physics: it draws the sensor noise once per connect cycle and the
//! actuators sit at exactly zero. The envelope check on the observed state runs once per
//! cycle. `offline_lean` tests check every metric bit for bit against `run_case`.

use controller::{ActuatorModel, BumplessEnable, CommandEnvelope, ControlLaw, SuspensionSensors};
use plant::{
    AffineStep, EnvelopeViolation, HalfCarModel, HalfCarPlant, MetricSample, MetricsAccumulator,
    PhysicalEnvelope, RideMetrics, RoadInput, SensorNoise, TyreModel,
};

use super::{mode_name, Divergence};
use crate::bench::SafetyLimits;
use crate::config::{IntegratorKind, ModelSetup};

/// Cycles the in-process `Bench` spends before its first plant cycle with `limits`: it
/// needs `ready_cycles` consecutive ready reports (a virtual rig is ready from its first
/// cycle), then one cycle Ready → Armed; the Armed → Active cycle is the first plant
/// cycle. Each of these cycles draws the sensor noise once.
pub fn virtual_rig_connect_cycles(limits: &SafetyLimits) -> u64 {
    u64::from(limits.ready_cycles) + 1
}

/// One case's closed loop: plant, road, control law, bumpless enable, command envelope,
/// two actuator models and the metrics; no I/O and no allocation per cycle.
#[derive(Debug, Clone)]
pub struct LeanCase {
    plant: HalfCarPlant,
    /// The plant's step as an affine map (`plant.integrator = "affine"`, linear tyre).
    affine: Option<AffineStep>,
    sensor_noise: SensorNoise,
    road: RoadInput,
    law: ControlLaw,
    bumpless: BumplessEnable,
    envelope: CommandEnvelope,
    actuators: [ActuatorModel; 2],
    /// The command written last cycle: what the actuators answer this cycle.
    command_n: [f64; 2],
    metrics: MetricsAccumulator,
    plant_envelope: PhysicalEnvelope,
    plant_cycles: u64,
    counters: LeanCounters,
}

/// The command envelope's counters, as in [`crate::bench::BenchCounters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LeanCounters {
    /// Commands clipped to the force limit.
    pub force_clipped: u64,
    /// Commands rate-limited by the slew envelope.
    pub slew_limited: u64,
    /// Non-finite requests replaced by zero.
    pub non_finite: u64,
}

/// What [`run_lean_case`] returns.
#[derive(Debug, Clone)]
pub struct LeanOutcome {
    /// Every metric (up to and including the diverged cycle when the case diverged).
    pub metrics: RideMetrics,
    /// Set when the plant diverged: the case stopped there and failed.
    pub divergence: Option<Divergence>,
    /// Plant cycles completed (the diverged cycle, whose sample the metrics count, is
    /// not one of them).
    pub plant_cycles: u64,
    /// The command envelope's counters.
    pub counters: LeanCounters,
}

impl LeanOutcome {
    /// The plant diverged: the case failed.
    pub fn diverged(&self) -> bool {
        self.divergence.is_some()
    }
}

impl LeanCase {
    /// A case for a resolved model (validated with its config), at the state the
    /// in-process `Bench` is in at its first plant cycle.
    pub fn new(setup: &ModelSetup) -> Self {
        let limits = SafetyLimits::default();
        let model = HalfCarModel::new(&setup.vehicle).with_tyre(setup.tyre);
        let a = setup.actuator;
        let mut sensor_noise = setup.sensor_noise();
        // The Bench draws the noise every cycle whatever its phase; the draws do not
        // depend on the values they are added to.
        let mut discard = [0.0; plant::kalman::MEASUREMENTS];
        for _ in 0..virtual_rig_connect_cycles(&limits) {
            sensor_noise.corrupt(&mut discard);
        }
        Self {
            metrics: MetricsAccumulator::new(
                setup.vehicle.static_tyre_load_n(),
                a.max_force_n,
                setup.dt_s,
            ),
            affine: (setup.integrator == IntegratorKind::Affine && setup.tyre == TyreModel::Linear)
                .then(|| AffineStep::new(&model, setup.dt_s)),
            plant: HalfCarPlant::new(model, setup.dt_s),
            sensor_noise,
            road: setup.road.clone(),
            law: setup.control_law(),
            // The Bench starts the ramp from the measured force at enable, which a rig
            // that has only seen Disabled commands holds at exactly zero: `new` starts
            // it there.
            bumpless: BumplessEnable::new(
                limits.enable_slew_n_per_s.min(a.max_slew_n_per_s),
                setup.dt_s,
            )
            .expect("enable slew validated with the config"),
            envelope: CommandEnvelope::new(a.max_force_n, a.max_slew_n_per_s, setup.dt_s)
                .expect("actuator limits validated with the config"),
            // Stepped on zero through the connect phase, the models stay at exactly 0.
            actuators: [ActuatorModel::new(a, setup.dt_s); 2],
            command_n: [0.0; 2],
            plant_envelope: limits.plant_envelope,
            plant_cycles: 0,
            counters: LeanCounters::default(),
        }
    }

    /// Plant cycles run so far.
    pub fn plant_cycles(&self) -> u64 {
        self.plant_cycles
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.plant.time_s()
    }

    /// The metrics so far.
    pub fn metrics(&self) -> RideMetrics {
        self.metrics.finish()
    }

    /// The command envelope's counters so far.
    pub fn counters(&self) -> LeanCounters {
        self.counters
    }

    /// One cycle. `Err` when the observed state was non-finite or outside the physical
    /// envelope: the cycle's metric sample is then counted (as the Bench counts it) and
    /// the case is over; cycling on is meaningless.
    #[inline]
    pub fn cycle(&mut self) -> Result<(), EnvelopeViolation> {
        let mut applied_n = [0.0; 2];
        for (i, m) in self.actuators.iter_mut().enumerate() {
            applied_n[i] = m.step(self.command_n[i]);
        }
        let out = self.plant.observe(&self.road, applied_n);
        let inside = self.plant_envelope.check(&out.state, out.body_acc_mps2);
        let mut measurements = plant::kalman::measure(self.plant.model(), &out);
        self.sensor_noise.corrupt(&mut measurements);
        let z = out.state;
        self.metrics.push(&MetricSample {
            t_s: self.plant.time_s(),
            body_acc_mps2: out.body_acc_mps2,
            body_disp_m: z[0],
            pitch_rad: z[1],
            wheel_disp_m: [z[2], z[3]],
            actuator_force_n: applied_n,
            suspension_deflection_m: out.suspension_deflection_m,
            dynamic_tyre_force_n: out.dynamic_tyre_force_n,
            pitch_acc_radps2: out.pitch_acc_radps2,
        });
        inside?;
        let output = self.law.update(&SuspensionSensors {
            body_corner_velocity_mps: out.body_corner_velocity_mps,
            suspension_velocity_mps: out.suspension_velocity_mps,
            state: z,
            actuator_force_n: applied_n,
            measurements,
        });
        let request = self.bumpless.apply(output.force_request_n);
        let (command_n, flags) = self.envelope.apply(request);
        for i in 0..2 {
            self.counters.force_clipped += flags.force_clipped[i] as u64;
            self.counters.slew_limited += flags.slew_limited[i] as u64;
            self.counters.non_finite += flags.non_finite[i] as u64;
        }
        self.command_n = command_n;
        match &self.affine {
            Some(map) => self.plant.step_affine(map, &self.road, applied_n),
            None => self.plant.step(&self.road, applied_n),
        }
        self.plant_cycles += 1;
        Ok(())
    }
}

/// Runs one case for `horizon_s` with the lean cycle: the same metrics, bit for bit, and
/// the same divergence as [`super::run_case`], without the rig supervisor.
pub fn run_lean_case(setup: &ModelSetup, horizon_s: f64) -> LeanOutcome {
    let mut case = LeanCase::new(setup);
    let cycles = (horizon_s / setup.dt_s).round() as u64;
    let mut divergence = None;
    while case.plant_cycles < cycles {
        // A stop signal cuts a long case short; the command then exits 130.
        if case.plant_cycles.is_multiple_of(4096) && crate::process::stop_requested() {
            break;
        }
        let t_s = case.time_s();
        if let Err(v) = case.cycle() {
            divergence = Some(Divergence::new(
                mode_name(setup.mode),
                case.plant_cycles,
                t_s,
                v,
            ));
            break;
        }
    }
    LeanOutcome {
        metrics: case.metrics(),
        divergence,
        plant_cycles: case.plant_cycles,
        counters: case.counters,
    }
}
