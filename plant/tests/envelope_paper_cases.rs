//! The paper's test matrix (100 mm × 300 mm pothole at t = 2.1 s, 20/40/60 km/h, 10 s at
//! 1 ms; passive and the active controller with both error signals, as in
//! `bench-configs/paper-matrix.toml`) must stay far inside the default
//! `PhysicalEnvelope`: every quantity below half its limit.

use controller::{
    ActuatorLimits, ActuatorModel, CommandEnvelope, ControllerMode, ErrorSignal, PidGains,
    SkyhookPid, SuspensionSensors,
};
use plant::envelope::EnvelopeQuantity;
use plant::{HalfCarModel, HalfCarPlant, Haversine, PhysicalEnvelope, RoadInput, RoadProfile};
use plant::{StateVector, VehicleParams};

const QUANTITIES: [EnvelopeQuantity; 9] = [
    EnvelopeQuantity::BodyDisplacement,
    EnvelopeQuantity::Pitch,
    EnvelopeQuantity::FrontWheelDisplacement,
    EnvelopeQuantity::RearWheelDisplacement,
    EnvelopeQuantity::BodyVelocity,
    EnvelopeQuantity::PitchRate,
    EnvelopeQuantity::FrontWheelVelocity,
    EnvelopeQuantity::RearWheelVelocity,
    EnvelopeQuantity::BodyAcceleration,
];

/// Peak |value| of each quantity over the run, in `QUANTITIES` order.
fn run_case(speed_kmh: f64, mode: ControllerMode, signal: ErrorSignal) -> [f64; 9] {
    let dt = 1e-3;
    let p = VehicleParams::default();
    let v = speed_kmh / 3.6;
    let road = RoadInput::new(
        RoadProfile::Pothole(Haversine {
            start_m: 2.1 * v,
            depth_m: 0.1,
            width_m: 0.3,
        }),
        v,
        p.wheelbase_m,
    )
    .unwrap();
    let mut plant = HalfCarPlant::new(HalfCarModel::new(&p), dt);
    let mut ctrl = SkyhookPid::new(mode, signal, PidGains::PAPER, dt, 5000.0);
    let mut env = CommandEnvelope::new(5000.0, 200_000.0, dt).unwrap();
    let lim = ActuatorLimits::PAPER;
    let mut act = [ActuatorModel::new(lim, dt), ActuatorModel::new(lim, dt)];
    let envelope = PhysicalEnvelope::default();
    let mut force = [0.0; 2];
    let mut peak = [0.0f64; 9];
    for _ in 0..10_000 {
        let out = plant.observe(&road, force);
        envelope
            .check_outputs(&out)
            .unwrap_or_else(|e| panic!("{speed_kmh} km/h {mode:?} {signal:?}: {e}"));
        for (p, v) in peak.iter_mut().zip(out.state) {
            *p = p.max(v.abs());
        }
        peak[8] = peak[8].max(out.body_acc_mps2.abs());
        let sensors = SuspensionSensors {
            body_corner_velocity_mps: out.body_corner_velocity_mps,
            suspension_velocity_mps: out.suspension_velocity_mps,
            state: out.state,
            ..Default::default()
        };
        let req = ctrl.update(&sensors).force_request_n;
        let (cmd, _) = env.apply(req);
        force = [act[0].step(cmd[0]), act[1].step(cmd[1])];
        plant.step(&road, force);
    }
    peak
}

#[test]
fn paper_cases_stay_below_half_of_every_default_limit() {
    let envelope = PhysicalEnvelope::default();
    let mut worst = [0.0f64; 9];
    for speed in [20.0, 40.0, 60.0] {
        for (mode, signal) in [
            (ControllerMode::Passive, ErrorSignal::Relative),
            (ControllerMode::Active, ErrorSignal::Relative),
            (ControllerMode::Active, ErrorSignal::Absolute),
        ] {
            let peak = run_case(speed, mode, signal);
            for (w, p) in worst.iter_mut().zip(peak) {
                *w = w.max(p);
            }
        }
    }
    let mut report = String::new();
    for (q, w) in QUANTITIES.iter().zip(worst) {
        let ratio = w / envelope.limit(*q);
        report += &format!(
            "{:28} peak {w:>9.4} {:5} limit {:>6} ratio {ratio:.3}\n",
            q.as_str(),
            q.unit(),
            envelope.limit(*q)
        );
    }
    eprintln!("{report}");
    for (q, w) in QUANTITIES.iter().zip(worst) {
        assert!(
            w < 0.5 * envelope.limit(*q),
            "{} peaks at {w} {}, over half its limit\n{report}",
            q.as_str(),
            q.unit()
        );
    }
}

#[test]
fn a_diverging_run_is_caught_within_a_few_dozen_steps() {
    // 30 ms is beyond the stock car's RK4 limit.
    let dt = 30e-3;
    let model = HalfCarModel::new(&VehicleParams::default());
    assert!(plant::check_step(&model, dt).is_err());
    let mut plant = HalfCarPlant::new(model, dt);
    let mut z = StateVector::zeros();
    z[2] = 0.01;
    plant.set_state(z);
    let flat = RoadInput::new(RoadProfile::Flat, 10.0, 2.776).unwrap();
    let envelope = PhysicalEnvelope::default();
    let mut caught = None;
    for k in 0..1000 {
        if let Err(e) = envelope.check_outputs(&plant.observe(&flat, [0.0; 2])) {
            caught = Some((k, e));
            break;
        }
        plant.step(&flat, [0.0; 2]);
    }
    let (k, e) = caught.expect("divergence caught");
    eprintln!("caught at step {k}: {e}");
    assert!(k < 100, "caught only at step {k}");
}
