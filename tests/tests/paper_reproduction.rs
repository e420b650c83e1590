//! The passive column of the paper's Table 10 is a reproduction target: the printed
//! equations (5)–(17) with Table 4's parameters must give it. The figures below are the
//! paper's, typed from Table 10; nothing in the model is tuned to them.

use controller::{ControllerMode, ErrorSignal};
use rt_runner::config::BenchConfig;
use rt_runner::offline::{run_case, run_matrix};

const TABLE_10_PASSIVE: [(f64, f64, f64); 3] = [
    (20.0, 0.9528, 12.20),
    (40.0, 0.6759, 10.81),
    (60.0, 0.5055, 8.98),
];

fn paper_matrix() -> BenchConfig {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/paper-matrix.toml");
    BenchConfig::load(&path).unwrap()
}

#[test]
fn passive_rms_within_1_percent_and_peak_within_2_percent_of_table_10() {
    let results = run_matrix(&paper_matrix(), None).unwrap();
    for (v, rms, peak) in TABLE_10_PASSIVE {
        let r = results
            .iter()
            .find(|r| r.speed_kmh == v && r.controller == "passive")
            .unwrap();
        let rms_dev = r.rms_acc_mps2 / rms - 1.0;
        let peak_dev = r.peak_acc_mps2 / peak - 1.0;
        assert!(
            rms_dev.abs() < 0.01,
            "{v} km/h: RMS {} vs paper {rms} ({:+.2}%)",
            r.rms_acc_mps2,
            rms_dev * 100.0
        );
        assert!(
            peak_dev.abs() < 0.02,
            "{v} km/h: peak {} vs paper {peak} ({:+.2}%)",
            r.peak_acc_mps2,
            peak_dev * 100.0
        );
    }
}

#[test]
fn matrix_has_six_paper_cases_plus_the_absolute_skyhook() {
    let results = run_matrix(&paper_matrix(), None).unwrap();
    assert_eq!(results.len(), 9);
    for v in [20.0, 40.0, 60.0] {
        let at_v: Vec<_> = results.iter().filter(|r| r.speed_kmh == v).collect();
        assert_eq!(at_v.len(), 3);
        assert!(at_v
            .iter()
            .any(|r| r.controller == "passive" && r.peak_force_n == [0.0, 0.0]));
    }
}

#[test]
fn active_forces_stay_inside_the_actuator_limits() {
    for r in run_matrix(&paper_matrix(), None).unwrap() {
        for f in r.peak_force_n {
            assert!(
                f <= 5000.0,
                "{} km/h {}: {f} N",
                r.speed_kmh,
                r.error_signal
            );
        }
    }
}

#[test]
fn faster_speed_gives_a_shorter_rear_delay_and_lower_passive_rms() {
    // Table 6/10 trend: the pothole is crossed faster, so less energy enters.
    let cfg = paper_matrix();
    let rms: Vec<f64> = [20.0, 40.0, 60.0]
        .iter()
        .map(|&v| {
            let mut s = cfg.model_setup_at(v, 10.0).unwrap();
            s.mode = ControllerMode::Passive;
            s.error_signal = ErrorSignal::Relative;
            run_case(&s, 10.0, v, |_| {}).rms_acc_mps2
        })
        .collect();
    assert!(rms[0] > rms[1] && rms[1] > rms[2], "{rms:?}");
}

#[test]
fn matrix_json_has_the_documented_shape() {
    let results = run_matrix(&paper_matrix(), None).unwrap();
    let v = rt_runner::offline::matrix_json(&results);
    let cases = v["cases"].as_array().unwrap();
    for key in [
        "speed_kmh",
        "controller",
        "error_signal",
        "rms_acc_mps2",
        "peak_acc_mps2",
        "peak_disp_mm",
        "rms_pitch_deg",
        "peak_pitch_deg",
        "settling_s",
        "peak_force_n",
        "wheel_lift_off",
    ] {
        assert!(cases.iter().all(|c| !c[key].is_null()), "missing {key}");
    }
    assert!(cases
        .iter()
        .all(|c| c["peak_force_n"].as_array().unwrap().len() == 2));
}
