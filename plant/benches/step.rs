//! Speed of the numerical core: one plant step, one plant+controller+actuator step
//! (what the 1 kHz loop does per cycle), and a whole 10 s run.
//!
//! Target (issue: plant/controller foundation): ≤ 100 ns per plant+controller step.

use std::hint::black_box;

use controller::{
    ActuatorLimits, ActuatorModel, CommandEnvelope, ControllerMode, ErrorSignal, PidGains,
    SkyhookPid, SuspensionSensors,
};
use criterion::{criterion_group, criterion_main, Criterion};
use plant::{
    AffineStep, HalfCarModel, HalfCarPlant, Haversine, MetricSample, MetricsAccumulator, RoadInput,
    RoadProfile, VehicleParams,
};

struct Loop {
    plant: HalfCarPlant,
    road: RoadInput,
    ctrl: SkyhookPid,
    env: CommandEnvelope,
    act: [ActuatorModel; 2],
    metrics: MetricsAccumulator,
    force: [f64; 2],
}

impl Loop {
    fn new() -> Self {
        let p = VehicleParams::default();
        let v = 40.0 / 3.6;
        let lim = ActuatorLimits::PAPER;
        Self {
            plant: HalfCarPlant::new(HalfCarModel::new(&p), 1e-3),
            road: RoadInput::new(
                RoadProfile::Pothole(Haversine {
                    start_m: 2.1 * v,
                    depth_m: 0.1,
                    width_m: 0.3,
                }),
                v,
                p.wheelbase_m,
            )
            .unwrap(),
            ctrl: SkyhookPid::new(
                ControllerMode::Active,
                ErrorSignal::Relative,
                PidGains::PAPER,
                1e-3,
                5000.0,
            ),
            env: CommandEnvelope::new(5000.0, 200_000.0, 1e-3).unwrap(),
            act: [ActuatorModel::new(lim, 1e-3), ActuatorModel::new(lim, 1e-3)],
            metrics: MetricsAccumulator::new(p.static_tyre_load_n(), 5000.0, 1e-3),
            force: [0.0; 2],
        }
    }

    #[inline]
    fn cycle(&mut self) {
        let out = self.plant.observe(&self.road, self.force);
        let sensors = SuspensionSensors {
            body_corner_velocity_mps: out.body_corner_velocity_mps,
            suspension_velocity_mps: out.suspension_velocity_mps,
            state: out.state,
            ..Default::default()
        };
        let req = self.ctrl.update(&sensors).force_request_n;
        let (cmd, _) = self.env.apply(req);
        self.force = [self.act[0].step(cmd[0]), self.act[1].step(cmd[1])];
        self.metrics.push(&MetricSample {
            t_s: self.plant.time_s(),
            body_acc_mps2: out.body_acc_mps2,
            body_disp_m: out.state[0],
            pitch_rad: out.state[1],
            wheel_disp_m: [out.state[2], out.state[3]],
            actuator_force_n: self.force,
            suspension_deflection_m: out.suspension_deflection_m,
            dynamic_tyre_force_n: out.dynamic_tyre_force_n,
            pitch_acc_radps2: out.pitch_acc_radps2,
        });
        self.plant.step(&self.road, self.force);
    }
}

fn benches(c: &mut Criterion) {
    let mut l = Loop::new();
    // Park the plant inside the pothole window so the road's cos() runs every step.
    for _ in 0..2100 {
        l.cycle();
    }
    let road = l.road.clone();
    let mut plant = l.plant.clone();
    c.bench_function("plant_rk4_step", |b| {
        b.iter(|| {
            plant.step(black_box(&road), black_box([100.0, -100.0]));
        })
    });
    // The same step by the precomputed affine map (issue 13), measured side by side.
    let map = AffineStep::new(plant.model(), plant.dt_s());
    let mut fast = plant.clone();
    c.bench_function("plant_affine_step", |b| {
        b.iter(|| {
            fast.step_affine(
                black_box(&map),
                black_box(&road),
                black_box([100.0, -100.0]),
            );
        })
    });
    c.bench_function("plant_controller_actuator_cycle", |b| b.iter(|| l.cycle()));
    c.bench_function("full_10s_run_active_40kmh", |b| {
        b.iter(|| {
            let mut l = Loop::new();
            for _ in 0..10_000 {
                l.cycle();
            }
            black_box(l.metrics.finish())
        })
    });
}

criterion_group!(core, benches);
criterion_main!(core);
