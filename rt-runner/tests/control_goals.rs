//! The control-performance goals of docs/control.md on the committed configs: one
//! parameter set for the paper's 20/40/60 km/h pothole, the ±5 kN / 200 kN/s / 50 Hz
//! actuator chain in the loop, measured against passive. Where a goal is met its
//! threshold is asserted; where it is not, the measured level is asserted as a regression
//! floor (docs/control.md says which is which).

use std::path::{Path, PathBuf};

use rt_runner::config::BenchConfig;
use rt_runner::tune::{self, SpeedResult};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(p)
}

fn evaluate(name: &str) -> Vec<SpeedResult> {
    let cfg = BenchConfig::load(&repo(name)).unwrap();
    let rs = tune::evaluate(&cfg).unwrap();
    assert_eq!(rs.len(), 3, "{name}: the three paper speeds");
    for r in &rs {
        let m = &r.active.metrics;
        // Inside the limits: the envelope guarantees it; the metrics show it.
        assert!(
            m.peak_force_n.iter().all(|f| *f <= 5000.0 + 1e-9),
            "{name}: {m:?}"
        );
        assert_eq!(r.active.counters.non_finite, 0, "{name}");
        assert!(
            r.active.settling_s < 9.5,
            "{name} did not settle at {} km/h",
            r.speed_kmh
        );
    }
    rs
}

fn worst(rs: &[SpeedResult], f: fn(&SpeedResult) -> f64) -> f64 {
    rs.iter().map(f).fold(f64::INFINITY, f64::min)
}

fn average(rs: &[SpeedResult], f: fn(&SpeedResult) -> f64) -> f64 {
    rs.iter().map(f).sum::<f64>() / rs.len() as f64
}

#[test]
fn lqr_meets_the_comfort_goals() {
    let rs = evaluate("bench-configs/control/lqr.toml");
    let table = tune::comparison_table("lqr", &rs);
    // The goals, all met: >= 21% RMS body-acceleration reduction at every speed, >= 30% on
    // average, pitch reduction >= 50%.
    assert!(worst(&rs, SpeedResult::rms_reduction) >= 0.21, "{table}");
    assert!(average(&rs, SpeedResult::rms_reduction) >= 0.30, "{table}");
    assert!(worst(&rs, SpeedResult::pitch_reduction) >= 0.50, "{table}");
    // The road-holding cost stays where docs/control.md reports it (at most +24%).
    for r in &rs {
        assert!(r.tyre_force_increase() <= 0.25, "{table}");
    }
}

#[test]
fn the_comfort_preset_lowers_the_wk_rms_below_the_plain_lqr() {
    // control/comfort.toml: the LQR designed with the Wk filter in the model, tuned for the
    // Wk-weighted RMS (tune-comfort.toml). docs/control.md measures 27.8 / 30.0 / 38.3% Wk-RMS
    // reduction at 20/40/60 km/h, against 25.2 / 27.0 / 36.9% for control/lqr.toml; the
    // floors are those minus about two points.
    let cfg = BenchConfig::load(&repo("bench-configs/control/comfort.toml")).unwrap();
    let design = cfg.model_setup().unwrap().lqr.expect("an LQR design");
    assert!(design.wk.is_some(), "comfort.toml must be the Wk design");
    let rs = evaluate("bench-configs/control/comfort.toml");
    let plain = evaluate("bench-configs/control/lqr.toml");
    let table = tune::comparison_table("comfort", &rs)
        + &tune::comfort_table(&rs)
        + &tune::comparison_table("lqr", &plain)
        + &tune::comfort_table(&plain);
    for ((r, p), floor) in rs.iter().zip(&plain).zip([0.26, 0.28, 0.36]) {
        let v = r.speed_kmh;
        assert!(r.wk_rms_reduction() >= floor, "{v} km/h: {table}");
        assert!(
            r.active.metrics.wk_body_acc.rms < p.active.metrics.wk_body_acc.rms,
            "{v} km/h: the comfort preset must beat the plain LQR's Wk-RMS: {table}"
        );
        // The other goals still hold, and the road-holding cost stays bounded (measured
        // at most +24.9% tyre-force RMS).
        assert!(r.rms_reduction() >= 0.21, "{v} km/h: {table}");
        assert!(r.pitch_reduction() >= 0.50, "{v} km/h: {table}");
        assert!(r.tyre_force_increase() <= 0.27, "{v} km/h: {table}");
    }
}

#[test]
fn the_comfort_design_on_the_kalman_estimate_still_beats_the_plain_lqg_on_wk_rms() {
    // control/comfort-lqg.toml: the comfort design (weights tuned with the observer in the
    // loop, tune-comfort-lqg.toml) with the Wk filter driven by the estimate from the six
    // noisy sensors of control/lqg.toml. docs/control.md: Wk-RMS reduction 27.2 / 28.8 /
    // 37.0% against 25.3 / 26.7 / 36.0% for the plain LQG; floors about two points below.
    let cfg = BenchConfig::load(&repo("bench-configs/control/comfort-lqg.toml")).unwrap();
    let lqg = BenchConfig::load(&repo("bench-configs/control/lqg.toml")).unwrap();
    assert!(cfg.controller.lqr.body_acc_wk > 0.0, "a comfort design");
    assert_eq!(
        cfg.controller.observer, lqg.controller.observer,
        "the LQG sensors"
    );
    let rs = evaluate("bench-configs/control/comfort-lqg.toml");
    let plain = evaluate("bench-configs/control/lqg.toml");
    let table = tune::comparison_table("comfort lqg", &rs)
        + &tune::comfort_table(&rs)
        + &tune::comparison_table("lqg", &plain)
        + &tune::comfort_table(&plain);
    assert!(average(&rs, SpeedResult::rms_reduction) >= 0.30, "{table}");
    for ((r, p), floor) in rs.iter().zip(&plain).zip([0.25, 0.27, 0.35]) {
        let v = r.speed_kmh;
        assert!(r.wk_rms_reduction() >= floor, "{v} km/h: {table}");
        assert!(
            r.active.metrics.wk_body_acc.rms < p.active.metrics.wk_body_acc.rms,
            "{v} km/h: {table}"
        );
        // The best-law goals hold on the estimate too.
        assert!(r.rms_reduction() >= 0.21, "{v} km/h: {table}");
        assert!(r.pitch_reduction() >= 0.50, "{v} km/h: {table}");
        assert!(r.tyre_force_increase() <= 0.27, "{v} km/h: {table}");
    }
}

#[test]
fn the_wk_objective_scores_the_wk_rms_and_the_search_keeps_it_deterministic() {
    let mut cfg = BenchConfig::load(&repo("bench-configs/tune-comfort.toml")).unwrap();
    assert_eq!(cfg.tune.objective, rt_runner::config::TuneObjective::WkRms);
    cfg.matrix.speeds_kmh = vec![40.0];
    cfg.tune.starts = 1;
    cfg.tune.iterations = 3;
    let a = tune::tune(&cfg, |_, _| {}).unwrap();
    // At the start no constraint is active (RMS, pitch and tyre force are inside their
    // limits), so the score is (worst_weight + 1) x the Wk-RMS reduction of the one speed,
    // not of the plain RMS.
    let r = &a.start[0];
    let table = tune::comparison_table("start", &a.start) + &tune::comfort_table(&a.start);
    assert!(r.rms_reduction() > cfg.tune.min_rms_reduction, "{table}");
    let expected = (cfg.tune.worst_weight + 1.0) * r.wk_rms_reduction();
    assert!(
        (tune::score(&cfg, &a.start) - expected).abs() < 1e-12,
        "{table}"
    );
    assert!(
        (r.wk_rms_reduction() - r.rms_reduction()).abs() > 0.01,
        "{table}"
    );
    assert!(a.best_score >= tune::score(&cfg, &a.start));
    let b = tune::tune(&cfg, |_, _| {}).unwrap();
    assert_eq!(tune::snippet(&a.best), tune::snippet(&b.best));
    assert!(tune::snippet(&a.best).contains("body_acc_wk = "));
}

#[test]
fn tuned_skyhook_regression_floor() {
    let rs = evaluate("bench-configs/control/skyhook-tuned.toml");
    let table = tune::comparison_table("skyhook-tuned", &rs);
    // Goal NOT met: >= 15% at every speed. Regression floor at the measured level.
    assert!(worst(&rs, SpeedResult::rms_reduction) >= 0.14, "{table}");
    assert!(average(&rs, SpeedResult::rms_reduction) >= 0.16, "{table}");
}

#[test]
fn the_main_job_runs_the_comfort_preset_on_the_unilateral_tyre_and_meets_the_goals() {
    // The main job runs the comfort preset's law and weights on the unilateral tyre (issue
    // 27: on the linear tyre its wheels pull on the road in the pothole). Evaluated at
    // 20/40/60 km/h (its matrix: the defaults) against the passive baseline of the same
    // tyre. docs/control.md measures RMS 33.8 / 37.3 / 41.2%, pitch >= 50%.
    let main = BenchConfig::load(&repo("bench-configs/pothole-40kmh.toml")).unwrap();
    let comfort = BenchConfig::load(&repo("bench-configs/control/comfort.toml")).unwrap();
    assert_eq!(main.controller.law, comfort.controller.law);
    assert_eq!(
        main.controller.lqr, comfort.controller.lqr,
        "pothole-40kmh.toml must run the weights docs/control.md measures"
    );
    assert_eq!(main.tyre_model(), plant::TyreModel::Unilateral);
    assert_eq!(main.matrix.speeds_kmh, [20.0, 40.0, 60.0]);
    let rs = evaluate("bench-configs/pothole-40kmh.toml");
    let table = tune::comparison_table("main job (unilateral)", &rs) + &tune::comfort_table(&rs);
    for r in &rs {
        assert_eq!(
            r.passive.metrics.samples, r.active.metrics.samples,
            "{table}"
        );
        // The unilateral tyre never pulls: no lift-off warning, passive or active.
        assert!(
            !r.passive.wheel_lift_off && !r.active.wheel_lift_off,
            "{table}"
        );
        assert!(r.rms_reduction() >= 0.21, "{} km/h: {table}", r.speed_kmh);
        assert!(r.pitch_reduction() >= 0.50, "{} km/h: {table}", r.speed_kmh);
    }
    assert!(average(&rs, SpeedResult::rms_reduction) >= 0.30, "{table}");
    // The baseline is the unilateral tyre's: the linear tyre's passive run differs.
    let mut linear = main.clone();
    linear.vehicle.tyre = Some(plant::TyreModel::Linear);
    let lin = tune::evaluate(&linear).unwrap();
    for (u, l) in rs.iter().zip(&lin) {
        assert!(
            l.passive.wheel_lift_off,
            "{} km/h: the linear tyre lifts off",
            l.speed_kmh
        );
        assert!(
            (u.passive.rms_acc_mps2 - l.passive.rms_acc_mps2).abs() > 0.02 * l.passive.rms_acc_mps2,
            "{} km/h: {table}",
            u.speed_kmh
        );
    }
}

#[test]
fn the_paper_config_is_the_paper_controller() {
    let paper = BenchConfig::load(&repo("bench-configs/paper-40kmh.toml")).unwrap();
    let setup = paper.model_setup().unwrap();
    assert_eq!(setup.law_name(), "skyhook_pid");
    assert_eq!(setup.gains, controller::PidGains::PAPER);
    assert_eq!(setup.error_signal, controller::ErrorSignal::Relative);
}

#[test]
fn tune_is_deterministic_and_refuses_an_unsafe_derivative_filter() {
    let mut cfg = BenchConfig::load(&repo("bench-configs/tune-skyhook.toml")).unwrap();
    cfg.matrix.speeds_kmh = vec![40.0];
    cfg.matrix.horizon_s = 4.0;
    cfg.tune.starts = 2;
    cfg.tune.iterations = 6;
    let a = tune::tune(&cfg, |_, _| {}).unwrap();
    let b = tune::tune(&cfg, |_, _| {}).unwrap();
    assert_eq!(tune::snippet(&a.best), tune::snippet(&b.best));
    assert_eq!(a.best_score, b.best_score);
    assert!(a.best_score >= tune::score(&cfg, &a.start));
    assert!(a.best.controller.derivative_filter_n * cfg.dt_s() <= 0.9 + 1e-9);
    cfg.controller.derivative_filter_n = 1000.0; // N·dt = 1 at 1 ms
    let e = tune::tune(&cfg, |_, _| {}).unwrap_err();
    assert_eq!(e.key, "controller.derivative_filter_n");
}

#[test]
fn lqg_on_the_cars_sensors_is_still_a_real_gain_over_passive() {
    // The shipped LQR gain fed by the steady-state Kalman estimate from noisy corner
    // accelerometers, deflection sensors and wheel accelerometers (control/lqg.toml).
    let cfg = BenchConfig::load(&repo("bench-configs/control/lqg.toml")).unwrap();
    let lqr = BenchConfig::load(&repo("bench-configs/control/lqr.toml")).unwrap();
    assert_eq!(
        cfg.controller.lqr, lqr.controller.lqr,
        "lqg.toml must run the gain of lqr.toml"
    );
    assert_eq!(cfg.model_setup().unwrap().law_name(), "lqg");
    let rs = evaluate("bench-configs/control/lqg.toml");
    let full = evaluate("bench-configs/control/lqr.toml");
    let table = tune::comparison_table("lqg", &rs) + &tune::comparison_table("lqr", &full);
    // The best-law goals hold with the observer too (docs/control.md: 29.3 / 30.2 / 39.1%,
    // pitch >= 51.3%).
    assert!(worst(&rs, SpeedResult::rms_reduction) >= 0.21, "{table}");
    assert!(average(&rs, SpeedResult::rms_reduction) >= 0.30, "{table}");
    assert!(worst(&rs, SpeedResult::pitch_reduction) >= 0.50, "{table}");
    // And the estimate costs little against the full-state ideal, at every speed.
    for (o, f) in rs.iter().zip(&full) {
        assert!(
            o.rms_reduction() >= f.rms_reduction() - 0.03,
            "{} km/h: {table}",
            o.speed_kmh
        );
    }
    // Noise is seeded: the same config gives the same figures.
    let again = evaluate("bench-configs/control/lqg.toml");
    assert_eq!(rs[1].active.rms_acc_mps2, again[1].active.rms_acc_mps2);
}

#[test]
fn tune_gives_the_same_result_on_one_and_two_threads() {
    // The speeds run in parallel (rayon); the search must not depend on the thread count.
    let mut cfg = BenchConfig::load(&repo("bench-configs/tune-skyhook.toml")).unwrap();
    cfg.matrix.horizon_s = 4.0;
    cfg.tune.starts = 2;
    cfg.tune.iterations = 5;
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| tune::tune(&cfg, |_, _| {}).unwrap())
    };
    let (one, two) = (on(1), on(2));
    assert_eq!(tune::snippet(&one.best), tune::snippet(&two.best));
    assert_eq!(one.best_score.to_bits(), two.best_score.to_bits());
    assert_eq!(one.evaluations, two.evaluations);
    let rms = |o: &tune::TuneOutcome| -> Vec<u64> {
        o.results
            .iter()
            .map(|r| r.active.rms_acc_mps2.to_bits())
            .collect()
    };
    assert_eq!(rms(&one), rms(&two));
    assert_eq!(one.results.len(), 3, "the three speeds");
}
