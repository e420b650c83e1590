//! The lean offline cycle (`offline::lean`, what `study` runs, with every metric and with
//! only the kept ones) against the full `Bench` of `offline::run_case`: every metric bit
//! for bit, the same envelope counters (on the
//! cases that complete), and the same divergence (cycle, time, quantity, value) on cases that diverge. Metrics are
//! compared through `{:?}`, which prints every field of `RideMetrics` in the shortest
//! form that round-trips, so two strings are equal exactly when every f64 has the same
//! bits (and -0.0 differs from 0.0).

use std::path::{Path, PathBuf};

use controller::ControllerMode;
use rt_runner::bench::SafetyLimits;
use rt_runner::config::{BenchConfig, IntegratorKind, ModelSetup};
use rt_runner::offline::lean::{run_kept_case, run_lean_case, virtual_rig_connect_cycles};
use rt_runner::offline::{matrix_setups, run_case, CaseResult};
use rt_runner::study::{metric_of, Metric};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn load(rel: &str) -> BenchConfig {
    BenchConfig::load(&repo(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// Runs `setup` both ways and fails on the first difference. Returns the Bench's result.
fn assert_same(what: &str, setup: &ModelSetup, horizon_s: f64) -> CaseResult {
    let bench = run_case(setup, horizon_s, 0.0, |_| {});
    let lean = run_lean_case(setup, horizon_s);
    let (b, l) = (
        format!("{:?}", bench.metrics),
        format!("{:?}", lean.metrics),
    );
    if b != l {
        let diff: Vec<String> = b
            .split(", ")
            .zip(l.split(", "))
            .filter(|(x, y)| x != y)
            .take(4)
            .map(|(x, y)| format!("bench {x} / lean {y}"))
            .collect();
        panic!("{what}: metrics differ: {}", diff.join("; "));
    }
    assert_eq!(bench.divergence, lean.divergence, "{what}: divergence");
    // What `study` runs: only the kept metrics' accumulators.
    let (kept, kept_divergence) = run_kept_case(setup, horizon_s);
    for m in Metric::ALL {
        let (b, k) = (metric_of(&bench.metrics, m), kept.value(m));
        assert_eq!(
            b.to_bits(),
            k.to_bits(),
            "{what}: kept {m}: bench {b}, kept {k}"
        );
    }
    assert_eq!(bench.divergence, kept_divergence, "{what}: kept divergence");
    let c = &bench.counters;
    // On the diverged cycle the Bench's `plant_diverged` trip still sends one ramp-down
    // command through the envelope (possibly slew-limited); the lean case stops before
    // it. So the envelope counters are compared on the cases that completed.
    assert!(
        bench.diverged()
            || (c.force_clipped, c.slew_limited, c.non_finite)
                == (
                    lean.counters.force_clipped,
                    lean.counters.slew_limited,
                    lean.counters.non_finite
                ),
        "{what}: envelope counters: bench {c:?}, lean {:?}",
        lean.counters
    );
    // The lean case starts where the Bench's connect phase ends.
    assert_eq!(
        c.connect_cycles,
        virtual_rig_connect_cycles(&SafetyLimits::default()) + 1,
        "{what}: connect cycles"
    );
    bench
}

/// Each setup with the RK4 and the affine integrator (the matrix's and the study's
/// defaults).
fn both_integrators(setup: &ModelSetup) -> [(IntegratorKind, ModelSetup); 2] {
    [IntegratorKind::Rk4, IntegratorKind::Affine].map(|integrator| {
        (
            integrator,
            ModelSetup {
                integrator,
                ..setup.clone()
            },
        )
    })
}

fn assert_matrix_same(rel: &str) -> Vec<CaseResult> {
    let cfg = load(rel);
    let mut out = Vec::new();
    for (v, setup) in matrix_setups(&cfg).unwrap() {
        for (integrator, s) in both_integrators(&setup) {
            let what = format!(
                "{rel} {v} km/h {} {:?} {}",
                s.law_name(),
                s.error_signal,
                integrator.as_str()
            );
            let r = assert_same(&what, &s, cfg.matrix.horizon_s);
            assert!(!r.diverged(), "{what} diverged");
            assert_eq!(r.metrics.samples, 10_000, "{what}");
            out.push(r);
        }
    }
    out
}

#[test]
fn the_paper_matrix_is_bit_identical() {
    let results = assert_matrix_same("bench-configs/paper-matrix.toml");
    // Passive and skyhook-PID on both error signals at three speeds, two integrators.
    assert_eq!(results.len(), 18);
    assert!(results.iter().any(|r| r.controller == "active"));
}

#[test]
fn the_shipped_lqr_and_the_lqg_preset_are_bit_identical() {
    // Passive and LQR at 20/40/60 km/h.
    assert_eq!(
        assert_matrix_same("bench-configs/pothole-40kmh.toml").len(),
        12
    );
    let cfg = load("bench-configs/control/lqg.toml");
    let setup = cfg.model_setup_at(40.0, 10.0).unwrap();
    assert_eq!(setup.law_name(), "lqg");
    // The LQG law reads noisy sensors: the noise stream must line up with the Bench's
    // (which also draws it in its connect cycles).
    let noise = setup
        .observer
        .as_ref()
        .expect("an observer")
        .spec
        .noise_std();
    assert!(noise.iter().all(|&s| s > 0.0), "lqg.toml has sensor noise");
    assert_eq!(
        assert_matrix_same("bench-configs/control/lqg.toml").len(),
        12
    );
}

#[test]
fn table_9_variants_and_an_iso_road_are_bit_identical() {
    let cfg = load("bench-configs/sensitivity.toml");
    let base = cfg
        .model_setup_at(cfg.sweep.speed_kmh, cfg.sweep.horizon_s)
        .unwrap();
    type Variant = (&'static str, fn(&mut plant::VehicleParams));
    let variants: [Variant; 3] = [
        ("mass +10%", |p| p.sprung_mass_kg *= 1.1),
        ("stiffness -10%", |p| {
            p.front_spring_n_per_m *= 0.9;
            p.rear_spring_n_per_m *= 0.9;
        }),
        ("damping +25%", |p| {
            p.front_damper_ns_per_m *= 1.25;
            p.rear_damper_ns_per_m *= 1.25;
        }),
    ];
    for (name, f) in variants {
        let mut vehicle = base.vehicle;
        f(&mut vehicle);
        for signal in [
            controller::ErrorSignal::Relative,
            controller::ErrorSignal::Absolute,
        ] {
            let setup = ModelSetup {
                vehicle,
                error_signal: signal,
                mode: ControllerMode::Active,
                ..base.clone()
            };
            for (integrator, s) in both_integrators(&setup) {
                let what = format!("{name} {signal:?} {}", integrator.as_str());
                assert!(!assert_same(&what, &s, cfg.sweep.horizon_s).diverged());
            }
        }
    }
    let iso = load("bench-configs/iso8608-class-c-60kmh.toml");
    let setup = iso.model_setup_at(iso.road.speed_kmh, 10.0).unwrap();
    for mode in [ControllerMode::Passive, ControllerMode::Active] {
        for (integrator, s) in both_integrators(&ModelSetup {
            mode,
            ..setup.clone()
        }) {
            let what = format!("ISO 8608 {mode:?} {}", integrator.as_str());
            let r = assert_same(&what, &s, 10.0);
            assert!(!r.diverged() && r.metrics.rms_acc_mps2 > 0.0, "{what}");
        }
    }
}

#[test]
fn diverging_cases_diverge_on_the_same_cycle() {
    // A 1 m pothole: the front wheel leaves the envelope (a bounded state, passive and
    // active).
    let cfg = load("bench-configs/paper-matrix.toml");
    let mut deep = cfg.clone();
    if let rt_runner::config::ProfileSpec::Pothole { depth_m, .. } = &mut deep.road.profile {
        *depth_m = 1.0;
    } else {
        panic!("paper-matrix.toml is a pothole");
    }
    let setup = deep.model_setup_at(40.0, 10.0).unwrap();
    for mode in [ControllerMode::Passive, ControllerMode::Active] {
        for (integrator, s) in both_integrators(&ModelSetup {
            mode,
            ..setup.clone()
        }) {
            let what = format!("1 m pothole {mode:?} {}", integrator.as_str());
            let r = assert_same(&what, &s, 10.0);
            let d = r.divergence.expect("a 1 m pothole diverges");
            assert!(d.time_s > 2.0 && d.time_s < 3.0, "{what}: {d:?}");
        }
    }
    // An unstable period (26 ms on springs +90%: the wheel-hop mode grows without bound,
    // up to a non-finite state), built in code past the config's stability check.
    let base = cfg.model_setup_at(40.0, 10.0).unwrap();
    let mut vehicle = base.vehicle;
    vehicle.front_spring_n_per_m *= 1.9;
    vehicle.rear_spring_n_per_m *= 1.9;
    let mut actuator = base.actuator;
    actuator.bandwidth_hz = 15.0;
    let unstable = ModelSetup {
        vehicle,
        actuator,
        dt_s: 0.026,
        ..base
    };
    for (integrator, s) in both_integrators(&unstable) {
        let what = format!("26 ms, springs +90% {}", integrator.as_str());
        let r = assert_same(&what, &s, 10.0);
        let d = r.divergence.expect("an unstable step diverges");
        assert!(d.cycle > 1, "{what}: grows from rest: {d:?}");
    }
}

/// `study` rows come from the lean cycle: each kept metric equals, bit for bit, the
/// Bench's for the same case (the shipped Monte Carlo study's base and factors).
#[test]
fn study_rows_are_the_benchs_metrics() {
    let study = rt_runner::study::Study::load(&repo("bench-configs/studies/mass-speed.toml"))
        .expect("mass-speed.toml loads");
    for i in 0..3 {
        let row = study.run(i);
        assert_eq!(row.status, "ok", "case {i}");
        let setup = study.case_setup(i).unwrap();
        assert_eq!(
            setup.integrator,
            IntegratorKind::Affine,
            "the study default"
        );
        let passive = ModelSetup {
            mode: ControllerMode::Passive,
            ..setup.clone()
        };
        for (side, s, got) in [
            ("passive", &passive, &row.passive),
            ("active", &setup, &row.active),
        ] {
            let bench = run_case(s, study.horizon_s(), 0.0, |_| {});
            let want: Vec<u64> = study
                .metrics()
                .iter()
                .map(|m| rt_runner::study::metric_of(&bench.metrics, *m).to_bits())
                .collect();
            let got: Vec<u64> = got.iter().map(|v| v.to_bits()).collect();
            assert_eq!(got, want, "case {i} {side}");
        }
    }
}
