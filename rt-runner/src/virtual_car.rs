//! The virtual car of a bench: the plant, its integrator, the road, the car's sensors
//! with their seeded noise, and the ride metrics. Pure numerics, no I/O and no
//! allocation per cycle.
//!
//! It is the one definition of the physics of a cycle. The real-time and offline
//! [`crate::bench::Bench`] and the lean study cycle ([`crate::offline::lean`], which is
//! also the scalar reference of the batched one) all step a `VirtualCar`: observe at the
//! measured force, read the sensors, sample the metrics, advance the plant with that
//! force held over the step.

use controller::SuspensionSensors;
use plant::{
    AffineStep, HalfCarModel, HalfCarPlant, MetricSample, MetricsAccumulator, PlantOutputs,
    RideMetrics, RoadInput, SensorNoise, TyreModel,
};

use crate::config::{IntegratorKind, ModelSetup};

/// Where a car's metric samples go: every metric ([`MetricsAccumulator`]) or only the
/// accumulators a study keeps ([`crate::offline::lean::KeptMetrics`]).
pub trait MetricSink {
    /// Adds one sample.
    fn push(&mut self, s: &MetricSample);
}

impl MetricSink for MetricsAccumulator {
    #[inline]
    fn push(&mut self, s: &MetricSample) {
        MetricsAccumulator::push(self, s);
    }
}

/// The accumulator of every ride metric for `setup`'s car, actuators and period.
pub fn every_metric(setup: &ModelSetup) -> MetricsAccumulator {
    MetricsAccumulator::new(
        setup.vehicle.static_tyre_load_n(),
        setup.actuator.max_force_n,
        setup.dt_s,
    )
}

/// The car on the bench: plant, integrator, road, sensor noise and the metric sink `M`.
#[derive(Debug, Clone)]
pub struct VirtualCar<M: MetricSink = MetricsAccumulator> {
    plant: HalfCarPlant,
    /// The plant's step as an affine map (`plant.integrator = "affine"`, linear tyre).
    affine: Option<AffineStep>,
    /// The car's sensor noise, seeded; `None` when silent, so that a car without an
    /// observer neither adds nor draws anything.
    sensor_noise: Option<SensorNoise>,
    road: RoadInput,
    metrics: M,
    plant_cycles: u64,
}

impl VirtualCar<MetricsAccumulator> {
    /// A car at rest for a resolved model (validated with its config), with every metric.
    pub fn new(setup: &ModelSetup) -> Self {
        Self::with_metrics(setup, every_metric(setup))
    }

    /// Every ride metric so far.
    pub fn metrics(&self) -> RideMetrics {
        self.metrics.finish()
    }
}

impl<M: MetricSink> VirtualCar<M> {
    /// [`VirtualCar::new`] with the metric samples going to `metrics`.
    pub fn with_metrics(setup: &ModelSetup, metrics: M) -> Self {
        let model = HalfCarModel::new(&setup.vehicle).with_tyre(setup.tyre);
        let sensor_noise = setup.sensor_noise();
        Self {
            // The map is exact only for the linear tyre (config validation refuses the
            // pair); a unilateral setup built in code keeps RK4 and its contact events.
            affine: (setup.integrator == IntegratorKind::Affine && setup.tyre == TyreModel::Linear)
                .then(|| AffineStep::new(&model, setup.dt_s)),
            plant: HalfCarPlant::new(model, setup.dt_s),
            sensor_noise: (!sensor_noise.is_silent()).then_some(sensor_noise),
            road: setup.road.clone(),
            metrics,
            plant_cycles: 0,
        }
    }

    /// What the car's state and sensors show with `applied_force_n` acting now.
    #[inline]
    pub fn observe(&mut self, applied_force_n: [f64; 2]) -> PlantOutputs {
        self.plant.observe(&self.road, applied_force_n)
    }

    /// The sensors a controller reads from `out` (observed at `applied_force_n`): the
    /// true state and velocities, the measured forces and the car's six sensors with
    /// their noise. Draws the noise, so call it once per cycle whatever the phase: the
    /// noise sequence then depends only on the seed and the cycle count.
    #[inline]
    pub fn sensors(&mut self, out: &PlantOutputs, applied_force_n: [f64; 2]) -> SuspensionSensors {
        let mut measurements = plant::kalman::measure(self.plant.model(), out);
        if let Some(noise) = &mut self.sensor_noise {
            noise.corrupt(&mut measurements);
        }
        SuspensionSensors {
            body_corner_velocity_mps: out.body_corner_velocity_mps,
            suspension_velocity_mps: out.suspension_velocity_mps,
            state: out.state,
            actuator_force_n: applied_force_n,
            measurements,
        }
    }

    /// Draws the sensor noise of `cycles` cycles whose measurements nobody reads (the
    /// lean cycle's stand-in for a bench's connect phase).
    pub fn skip_noise(&mut self, cycles: u64) {
        if let Some(noise) = &mut self.sensor_noise {
            let mut discard = [0.0; plant::kalman::MEASUREMENTS];
            for _ in 0..cycles {
                noise.corrupt(&mut discard);
            }
        }
    }

    /// Adds the metric sample of `out` (observed at `applied_force_n`) at the current
    /// simulated time.
    #[inline]
    pub fn sample(&mut self, out: &PlantOutputs, applied_force_n: [f64; 2]) {
        let z = out.state;
        self.metrics.push(&MetricSample {
            t_s: self.plant.time_s(),
            body_acc_mps2: out.body_acc_mps2,
            body_disp_m: z[0],
            pitch_rad: z[1],
            wheel_disp_m: [z[2], z[3]],
            actuator_force_n: applied_force_n,
            suspension_deflection_m: out.suspension_deflection_m,
            dynamic_tyre_force_n: out.dynamic_tyre_force_n,
            pitch_acc_radps2: out.pitch_acc_radps2,
        });
    }

    /// One plant step of the period with `applied_force_n` held over it.
    #[inline]
    pub fn advance(&mut self, applied_force_n: [f64; 2]) {
        match &self.affine {
            Some(map) => self.plant.step_affine(map, &self.road, applied_force_n),
            None => self.plant.step(&self.road, applied_force_n),
        }
        self.plant_cycles += 1;
    }

    /// One cycle of the car: the metric sample of `out`, then the step.
    #[inline]
    pub fn step(&mut self, out: &PlantOutputs, applied_force_n: [f64; 2]) {
        self.sample(out, applied_force_n);
        self.advance(applied_force_n);
    }

    /// Plant steps taken (simulated time / period).
    pub fn plant_cycles(&self) -> u64 {
        self.plant_cycles
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.plant.time_s()
    }

    /// The plant.
    pub fn plant(&self) -> &HalfCarPlant {
        &self.plant
    }

    /// The metric sink.
    pub fn sink(&self) -> &M {
        &self.metrics
    }

    /// The metric sink, to take its values at the end.
    pub fn into_sink(self) -> M {
        self.metrics
    }
}
