//! Speed of the numerical core: one plant step, one plant+controller+actuator step
//! (what the 1 kHz loop does per cycle), and a whole 10 s run, each with the RK4 and the
//! affine integrator side by side so that their ratio is measured under the same load.
//!
//! Targets: ≤ 100 ns per plant+controller step (plant/controller foundation); issue 13:
//! affine plant step ≤ 30 ns, full cycle (plant + controller + actuator + metrics)
//! ≤ 80 ns. The `full_10s_*` benches are the paper's pothole case, 10 000 cycles: their
//! time / 10 000 is the full cycle on a real case (the single-cycle benches drift off the
//! pothole onto a flat road after a few milliseconds of simulated time).
//! `plant_affine_step_batch8` steps eight cases in the lanes of one `AffineBatch`, next to
//! `plant_affine_kernel`, the scalar kernel alone (both without the road).

use std::hint::black_box;

use controller::{
    ActuatorLimits, ActuatorModel, CommandEnvelope, ControllerMode, ErrorSignal, PidGains,
    SkyhookPid, SuspensionSensors,
};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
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
    /// `Some`: the affine integrator; `None`: RK4.
    affine: Option<AffineStep>,
}

impl Loop {
    fn new(affine: bool) -> Self {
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
            affine: affine.then(|| AffineStep::new(&HalfCarModel::new(&p), 1e-3)),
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
        match &self.affine {
            Some(map) => self.plant.step_affine(map, &self.road, self.force),
            None => self.plant.step(&self.road, self.force),
        }
    }
}

fn benches(c: &mut Criterion) {
    let mut l = Loop::new(false);
    // Start the plant inside the pothole window, with a moving state; the steps criterion
    // times drift onto the flat road after ~27 iterations (0.3 m at 40 km/h), so these
    // figures hold no road cos() (see the module doc).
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
    // Eight cases' steps in the lanes of one batch (issue 13's structure of arrays):
    // criterion's time per batch over 8 is the step per case.
    let maps: [AffineStep; 8] = std::array::from_fn(|l| {
        let mut p = VehicleParams::default();
        p.sprung_mass_kg *= 0.9 + 0.025 * l as f64;
        AffineStep::new(&HalfCarModel::new(&p), 1e-3)
    });
    let batch = plant::AffineBatch::new(&maps);
    // State i of every lane starts at the parked plant's; a held force and road (the
    // lanes settle to a static deflection, never to subnormal numbers).
    let mut zb: [[f64; 8]; 8] = std::array::from_fn(|i| [plant.state()[i]; 8]);
    let wb = [100.0, -100.0, -0.05, -0.04, -0.05, -0.04, -0.05, -0.04].map(|v| [v; 8]);
    // The scalar kernel alone (no road, no nalgebra state), what one batch lane does.
    let mut zs: [f64; 8] = std::array::from_fn(|i| plant.state()[i]);
    let ws = [100.0, -100.0, -0.05, -0.04, -0.05, -0.04, -0.05, -0.04];
    c.bench_function("plant_affine_kernel", |b| {
        b.iter(|| {
            zs = maps[0].apply_arrays(black_box(&zs), black_box(&ws));
        })
    });
    let mut g = c.benchmark_group("plant_affine_step_batch8");
    g.throughput(Throughput::Elements(8));
    g.bench_function("8_cases", |b| {
        b.iter(|| {
            zb = batch.apply(black_box(&zb), black_box(&wb));
        })
    });
    g.finish();
    let mut fast_loop = Loop::new(true);
    for _ in 0..2100 {
        fast_loop.cycle();
    }
    c.bench_function("plant_controller_actuator_cycle_rk4", |b| {
        b.iter(|| l.cycle())
    });
    c.bench_function("plant_controller_actuator_cycle_affine", |b| {
        b.iter(|| fast_loop.cycle())
    });
    let mut g = c.benchmark_group("full_10s_run_active_40kmh");
    g.throughput(Throughput::Elements(10_000));
    for (name, affine) in [("rk4", false), ("affine", true)] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut l = Loop::new(affine);
                for _ in 0..10_000 {
                    l.cycle();
                }
                black_box(l.metrics.finish())
            })
        });
    }
    g.finish();
}

criterion_group!(core, benches);
criterion_main!(core);
