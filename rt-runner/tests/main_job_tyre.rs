//! Issue 27, through the CLI: the main job (`bench-configs/pothole-40kmh.toml`) runs the
//! unilateral tyre, so its run prints no lift-off warning and no trips, and the passive
//! baseline `run` prints next to it is the passive run of the same tyre (not the paper's
//! linear one). A run whose model leaves its validity range still says so: the same job
//! with the linear tyre warns of the wheel lift-off.
//!
//! Each run is 3 s of real time (the pothole is at 2.1 s, the rear wheel 0.25 s later).

use std::path::{Path, PathBuf};
use std::process::Command;

use controller::ControllerMode;
use plant::TyreModel;
use rt_runner::config::{BenchConfig, ModelSetup};
use rt_runner::offline::run_case;

const BIN: &str = env!("CARGO_BIN_EXE_rt-runner");
const MAIN_JOB: &str = "bench-configs/pothole-40kmh.toml";

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// `rt-runner run CONFIG --duration 3s --no-log [extra]`: (stdout, stderr), exit 0 checked.
fn run(config: &Path, extra: &[&str]) -> (String, String) {
    let out = Command::new(BIN)
        .arg("run")
        .arg(config)
        .args(["--duration", "3s", "--no-log"])
        .args(extra)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{stderr}");
    (stdout, stderr)
}

/// The main job with `vehicle.tyre` set to `tyre`, written into a temporary directory (the
/// vehicle path made absolute).
fn main_job_with_tyre(tyre: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("halfcar-tyre-{tyre}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let vehicle = repo("bench-configs/vehicles/camry-2009.toml")
        .canonicalize()
        .unwrap();
    let text = std::fs::read_to_string(repo(MAIN_JOB)).unwrap();
    let from = "tyre = \"unilateral\"";
    assert_eq!(
        text.matches(from).count(),
        1,
        "the main job sets {from} once"
    );
    let text = text
        .replace(from, &format!("tyre = \"{tyre}\""))
        .replace("vehicles/camry-2009.toml", vehicle.to_str().unwrap());
    let path = dir.join("main-job.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The passive run of `setup` with `tyre` over `horizon_s`, offline.
fn passive_rms(setup: &ModelSetup, tyre: TyreModel, horizon_s: f64, speed_kmh: f64) -> f64 {
    let passive = ModelSetup {
        mode: ControllerMode::Passive,
        tyre,
        ..setup.clone()
    };
    run_case(&passive, horizon_s, speed_kmh, |_| {})
        .metrics
        .rms_acc_mps2
}

#[test]
fn the_main_job_runs_the_unilateral_tyre_against_the_passive_baseline_of_that_tyre() {
    let cfg = BenchConfig::load(&repo(MAIN_JOB)).unwrap();
    assert_eq!(cfg.tyre_model(), TyreModel::Unilateral);
    let setup = cfg.model_setup().unwrap();
    assert_eq!(setup.tyre, TyreModel::Unilateral);

    let (stdout, stderr) = run(&repo(MAIN_JOB), &["--json"]);
    let v: serde_json::Value =
        serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}\n{stderr}"));
    assert_eq!(v["end_reason"], "completed", "{v}");
    assert_eq!(v["trips"], serde_json::json!([]), "{v}");
    assert_eq!(v["metrics"]["wheel_lift_off"], false, "{v}");

    // The baseline `run` printed is the offline passive run of the same setup, the same
    // tyre and the same simulated horizon ...
    let samples = v["metrics"]["samples"].as_u64().unwrap();
    let horizon_s = samples as f64 * cfg.dt_s();
    let printed = v["control"]["passive_baseline"]["rms_acc_mps2"]
        .as_f64()
        .unwrap_or_else(|| panic!("no passive baseline: {v}"));
    let speed = cfg.road.speed_kmh;
    let unilateral = passive_rms(&setup, TyreModel::Unilateral, horizon_s, speed);
    let linear = passive_rms(&setup, TyreModel::Linear, horizon_s, speed);
    assert!(
        (printed - unilateral).abs() <= 1e-12 * unilateral,
        "printed passive RMS {printed} against the unilateral passive run's {unilateral}"
    );
    // ... and not the linear tyre's, which the pothole makes clearly different.
    assert!(
        (printed - linear).abs() > 0.02 * linear,
        "printed {printed}, linear {linear}, unilateral {unilateral}: the tyres must differ"
    );
    // The run itself beats that baseline.
    let active = v["metrics"]["rms_acc_mps2"].as_f64().unwrap();
    assert!(active < 0.8 * printed, "active {active}, passive {printed}");
}

#[test]
fn the_main_job_prints_no_lift_off_warning_and_the_linear_tyre_still_warns() {
    let (text, stderr) = run(&repo(MAIN_JOB), &[]);
    assert!(!text.contains("LIFT-OFF"), "{text}\n{stderr}");
    assert!(text.contains("trips: none"), "{text}\n{stderr}");

    // The same job on the paper's linear tyre leaves its model's validity range in the
    // pothole (the front wheel at about 2.105 s), and the report says so.
    let linear = main_job_with_tyre("linear");
    let (text, stderr) = run(&linear, &[]);
    assert!(
        text.contains("WHEEL LIFT-OFF at t = 2.1")
            && text.contains("the linear tyre model is not valid after this"),
        "{text}\n{stderr}"
    );
    std::fs::remove_dir_all(linear.parent().unwrap()).ok();
}
