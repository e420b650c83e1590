//! The batched lean cycle (`offline::batch`, eight study cases per vector register)
//! against the scalar lean cycle it replaces (`offline::lean::run_kept_case`, itself held
//! to the full `Bench` by `offline_lean`): every kept metric bit for bit and the same
//! divergence, lane by lane, on batches that mix vehicles, roads, actuators, passive and
//! active cases, lanes that diverge on different cycles among lanes that do not, and a
//! padded last batch. And `study`'s batched rows against its case-by-case rows, byte for
//! byte.

use std::path::{Path, PathBuf};

use controller::ControllerMode;
use rt_runner::config::{BenchConfig, IntegratorKind, ModelSetup};
use rt_runner::offline::batch::{batchable, run_kept_cases, BatchClass, KeptOutcome, LANES};
use rt_runner::offline::lean::run_kept_case;
use rt_runner::study::{Metric, Study};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn load(rel: &str) -> BenchConfig {
    BenchConfig::load(&repo(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// The plain LQR of the studies at `speed_kmh`, on the affine step, 10 s.
fn lqr_at(speed_kmh: f64) -> ModelSetup {
    let cfg = load("bench-configs/control/lqr.toml");
    ModelSetup {
        integrator: IntegratorKind::Affine,
        ..cfg.model_setup_at(speed_kmh, 10.0).unwrap()
    }
}

/// The comfort preset (the Wk-weighted LQR the main job runs) at `speed_kmh`, on the
/// affine step, 10 s.
fn comfort_at(speed_kmh: f64) -> ModelSetup {
    let cfg = load("bench-configs/control/comfort.toml");
    ModelSetup {
        integrator: IntegratorKind::Affine,
        ..cfg.model_setup_at(speed_kmh, 10.0).unwrap()
    }
}

/// The paper's skyhook-PID (Table 7 gains) with `signal` at `speed_kmh`, on the affine
/// step, 10 s.
fn skyhook_at(speed_kmh: f64, signal: controller::ErrorSignal) -> ModelSetup {
    let mut cfg = load("bench-configs/paper-40kmh.toml");
    cfg.controller.error_signal = signal;
    ModelSetup {
        integrator: IntegratorKind::Affine,
        ..cfg.model_setup_at(speed_kmh, 10.0).unwrap()
    }
}

fn with_mode(s: &ModelSetup, mode: ControllerMode) -> ModelSetup {
    ModelSetup { mode, ..s.clone() }
}

/// Each of `outcomes` against the scalar `run_kept_case` of its setup: every kept metric
/// with the same bits, the same divergence (through `{:?}`, so a NaN value compares).
fn assert_lanes_are_scalar(what: &str, setups: &[ModelSetup], outcomes: &[KeptOutcome]) {
    assert_eq!(outcomes.len(), setups.len(), "{what}: one outcome per case");
    for (l, (s, (kept, div))) in setups.iter().zip(outcomes).enumerate() {
        let (want, want_div) = run_kept_case(s, 10.0);
        for m in Metric::ALL {
            let (b, w) = (kept.value(m), want.value(m));
            assert_eq!(
                b.to_bits(),
                w.to_bits(),
                "{what}: case {l} {m}: batched {b}, scalar {w}"
            );
        }
        assert_eq!(
            format!("{div:?}"),
            format!("{want_div:?}"),
            "{what}: case {l} divergence"
        );
    }
}

/// Twenty cases (two full batches and a padded one): different vehicles, roads, speeds
/// and actuators per lane, passive, plain-LQR, comfort (Wk filter) and skyhook-PID
/// (relative and absolute) lanes side by side, kerbs at t = 0 (the enable ramp at work), lanes that diverge on different
/// cycles (a 1 m pothole passive, plain and comfort, and an LQR gain of the wrong sign)
/// among lanes that run the 10 s.
#[test]
fn each_lane_of_a_batch_is_its_scalar_case_bit_for_bit() {
    let base = lqr_at(40.0);
    let mut heavy = base.clone();
    heavy.vehicle.sprung_mass_kg *= 1.1;
    let mut soft = base.clone();
    soft.vehicle.front_damper_ns_per_m *= 0.8;
    soft.vehicle.rear_tyre_n_per_m *= 1.2;
    let mut deep_cfg = load("bench-configs/control/lqr.toml");
    if let rt_runner::config::ProfileSpec::Pothole { depth_m, .. } = &mut deep_cfg.road.profile {
        *depth_m = 1.0;
    } else {
        panic!("lqr.toml is a pothole");
    }
    let deep = ModelSetup {
        integrator: IntegratorKind::Affine,
        ..deep_cfg.model_setup_at(40.0, 10.0).unwrap()
    };
    let mut wrong_sign = base.clone();
    let design = wrong_sign.lqr.as_mut().expect("lqr.toml designs an LQR");
    for row in &mut design.k {
        for k in row.iter_mut() {
            *k *= -1.5;
        }
    }
    let mut slow = base.clone();
    slow.actuator.bandwidth_hz = 30.0;
    slow.actuator.max_force_n = 2500.0;
    slow.actuator.max_slew_n_per_s = 60_000.0;
    // A kerb at the start: the LQR asks for force from the second cycle, faster than
    // the enable ramp allows, so the ramp shapes the first commands.
    let mut kerb = base.clone();
    kerb.road = plant::RoadInput::new(
        plant::RoadProfile::Step {
            start_m: 0.0,
            height_m: 0.08,
        },
        40.0 / 3.6,
        kerb.vehicle.wheelbase_m,
    )
    .unwrap();
    // Both wheels already up a kerb at t = 0 and the front axle's gains zeroed: the
    // front hands over on the second cycle and the rear's ramp goes on alone (in the
    // other lanes the rear hands over first), so a batch that took one axle's handover
    // for the lane's would pass the rear's requests through unramped.
    let mut front_idle = base.clone();
    front_idle.road = plant::RoadInput::new(
        plant::RoadProfile::Step {
            start_m: -5.0,
            height_m: 0.08,
        },
        40.0 / 3.6,
        front_idle.vehicle.wheelbase_m,
    )
    .unwrap();
    let design = front_idle.lqr.as_mut().expect("lqr.toml designs an LQR");
    design.k[0] = [0.0; 8];
    design.k_force[0] = [0.0; 2];
    let mut light = lqr_at(80.0);
    light.vehicle.sprung_mass_kg *= 0.9;
    let comfort = comfort_at(40.0);
    let mut comfort_heavy = comfort_at(60.0);
    comfort_heavy.vehicle.sprung_mass_kg *= 1.15;
    comfort_heavy.vehicle.rear_damper_ns_per_m *= 0.7;
    let comfort_slow = ModelSetup {
        actuator: slow.actuator,
        ..comfort.clone()
    };
    let comfort_deep = ModelSetup {
        road: deep.road.clone(),
        ..comfort.clone()
    };
    let skyhook = skyhook_at(40.0, controller::ErrorSignal::Relative);
    let mut skyhook_absolute = skyhook_at(60.0, controller::ErrorSignal::Absolute);
    skyhook_absolute.vehicle.sprung_mass_kg *= 0.85;
    let skyhook_kerb = ModelSetup {
        road: kerb.road.clone(),
        ..skyhook.clone()
    };
    let active = ControllerMode::Active;
    let passive = ControllerMode::Passive;
    // `front_idle` first: in either grouping below it shares no batch with `kerb`,
    // whose front ramp outlasts its rear one.
    let setups = vec![
        with_mode(&front_idle, active),
        with_mode(&base, active),
        with_mode(&base, passive),
        with_mode(&heavy, active),
        with_mode(&deep, active),
        with_mode(&soft, passive),
        with_mode(&wrong_sign, active),
        with_mode(&slow, active),
        with_mode(&light, active),
        with_mode(&deep, passive),
        with_mode(&soft, active),
        with_mode(&skyhook_kerb, active),
        with_mode(&kerb, active),
        with_mode(&comfort, active),
        with_mode(&comfort_deep, active),
        with_mode(&comfort_slow, active),
        // Lane 0 of the padded batch.
        with_mode(&skyhook, active),
        with_mode(&light, passive),
        with_mode(&comfort_heavy, active),
        with_mode(&skyhook_absolute, active),
    ];
    let refs: Vec<&ModelSetup> = setups.iter().collect();
    assert!(batchable(&refs), "every case is of the batch class");
    assert!(setups.len() % LANES != 0, "the last batch is padded");
    let outcomes = run_kept_cases(&setups, 10.0);
    assert_lanes_are_scalar("mixed batch", &setups, &outcomes);
    // The test means something: lanes diverge on different cycles, others run through.
    let mut cycles: Vec<u64> = outcomes
        .iter()
        .filter_map(|(_, d)| d.as_ref().map(|d| d.cycle))
        .collect();
    cycles.dedup();
    assert!(
        cycles.len() >= 3,
        "three lanes diverge on different cycles: {cycles:?}"
    );
    assert!(
        outcomes[14].1.is_some(),
        "the comfort law in a 1 m pothole diverges"
    );
    // The comfort lanes (13, 15, 18) and the skyhook-PID ones (11, 16, 19).
    for l in [13, 15, 18, 11, 16, 19] {
        assert!(outcomes[l].1.is_none(), "lane {l} runs the 10 s");
        assert!(
            outcomes[l].0.value(Metric::PeakForce) > 100.0,
            "lane {l} acts"
        );
    }
    assert!(
        outcomes.iter().filter(|(_, d)| d.is_none()).count() >= 8,
        "most lanes run the 10 s"
    );
    // The same cases in another grouping (the padded batch first) give the same bits.
    let mut rotated = setups.clone();
    rotated.rotate_left(5);
    let outcomes = run_kept_cases(&rotated, 10.0);
    assert_lanes_are_scalar("rotated batch", &rotated, &outcomes);
}

/// A study's usual batch: one road shared by every lane (evaluated once and broadcast)
/// and a batch of passive lanes only (which skips the law, ramp, envelope and actuator,
/// as their force is +0.0 throughout), with vehicles that differ per lane and a lane
/// that diverges (a 15 kg body on the car's springs exceeds 100 m/s² in the pothole).
#[test]
fn a_shared_road_and_an_all_passive_batch_keep_the_scalar_bits() {
    let base = lqr_at(40.0);
    let vehicles: Vec<ModelSetup> = (0..LANES)
        .map(|l| {
            let mut s = base.clone();
            s.vehicle.sprung_mass_kg *= 0.85 + 0.04 * l as f64;
            s.vehicle.rear_damper_ns_per_m *= 1.2 - 0.05 * l as f64;
            if l == 5 {
                s.vehicle.sprung_mass_kg = 15.0;
            }
            s
        })
        .collect();
    assert!(vehicles.iter().all(|s| s.road == base.road), "one road");
    for mode in [ControllerMode::Active, ControllerMode::Passive] {
        let setups: Vec<ModelSetup> = vehicles.iter().map(|s| with_mode(s, mode)).collect();
        let outcomes = run_kept_cases(&setups, 10.0);
        assert_lanes_are_scalar(&format!("{mode:?} shared road"), &setups, &outcomes);
        let diverged: Vec<usize> = outcomes
            .iter()
            .enumerate()
            .filter_map(|(l, (_, d))| d.as_ref().map(|_| l))
            .collect();
        assert_eq!(diverged, [5], "{mode:?}: only the 15 kg body diverges");
        let peak_force = outcomes[0].0.value(Metric::PeakForce);
        match mode {
            ControllerMode::Passive => assert_eq!(peak_force.to_bits(), 0.0f64.to_bits()),
            _ => assert!(peak_force > 100.0, "{peak_force}"),
        }
    }
}

/// What the batch cannot run keeps the scalar cycle: the class says so, and a list
/// with one such case runs every case scalar, with the same results.
#[test]
fn cases_outside_the_class_run_scalar_with_the_same_results() {
    let base = lqr_at(40.0);
    let lqg = ModelSetup {
        integrator: IntegratorKind::Affine,
        ..load("bench-configs/control/lqg.toml")
            .model_setup_at(40.0, 10.0)
            .unwrap()
    };
    let skyhook = skyhook_at(40.0, controller::ErrorSignal::Relative);
    let rk4 = ModelSetup {
        integrator: IntegratorKind::Rk4,
        ..base.clone()
    };
    let unilateral = ModelSetup {
        tyre: plant::TyreModel::Unilateral,
        ..base.clone()
    };
    assert_eq!(BatchClass::of(&base), BatchClass::Lane);
    assert_eq!(
        BatchClass::of(&comfort_at(40.0)),
        BatchClass::Lane,
        "the comfort law reads the state and the measured forces only"
    );
    assert_eq!(
        BatchClass::of(&skyhook),
        BatchClass::Lane,
        "the skyhook-PID reads the true velocities only"
    );
    for (what, s) in [
        ("LQG (the observer reads the noisy sensors)", &lqg),
        ("RK4", &rk4),
        ("unilateral tyre", &unilateral),
    ] {
        assert_eq!(BatchClass::of(s), BatchClass::Scalar, "{what}");
    }
    let mut other_dt = base.clone();
    other_dt.dt_s = 5e-4;
    assert!(!batchable(&[&base, &other_dt]), "one step per batch");
    let setups = vec![base.clone(), lqg, skyhook, base];
    let outcomes = run_kept_cases(&setups, 10.0);
    assert_lanes_are_scalar("mixed classes", &setups, &outcomes);
}

/// `study`'s rows from batches (two full and a padded one) have the bytes of the rows
/// it runs case by case, and do not depend on where a batch starts: for the plain LQR
/// study and for the comfort preset's.
#[test]
fn study_rows_from_batches_are_the_case_by_case_rows() {
    for file in ["mc-100k.toml", "comfort-mass-speed.toml"] {
        let study = Study::load(&repo("bench-configs/studies").join(file)).unwrap();
        let cases: Vec<usize> = (0..21).collect();
        let single: Vec<String> = cases.iter().map(|&i| study.run(i).to_csv()).collect();
        let batched: Vec<String> = study.run_batch(&cases).iter().map(|r| r.to_csv()).collect();
        assert_eq!(batched, single, "{file}");
        let shifted: Vec<String> = study
            .run_batch(&cases[3..])
            .iter()
            .map(|r| r.to_csv())
            .collect();
        assert_eq!(shifted, single[3..], "{file}");
        assert!(
            single.iter().all(|r| r.contains(",ok,")),
            "{file}: {single:?}"
        );
    }
}
