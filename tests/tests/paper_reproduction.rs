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
fn active_columns_show_the_physics_of_each_error_signal() {
    // The thresholds are physics, not our output:
    // - absolute error (the classic skyhook): the P term is a damper from each body corner to
    //   an inertial reference. It takes energy out of the body modes without feeding road
    //   velocity in, so RMS body acceleration is below passive. Pitch gains most: its passive
    //   damping ratio is only ζ ≈ 0.1, the sky damper (Kp = 1200 N·s/m, about the passive
    //   c) roughly doubles it, and the D term on body acceleration adds an apparent pitch
    //   inertia Kd·(L1² + L2²) ≈ 2000 kg·m² to Iy = 1100 kg·m². The paper reports 35–54% less
    //   RMS pitch; the bound is 40% at every speed.
    // - relative error: the road under the tyre falls at up to π·depth/width·v ≈ 6–17 m/s at
    //   20–60 km/h, and the wheel, pushed down by the spring preload, follows at metres per
    //   second: Kp = 1200 N·s/m on that suspension velocity alone asks for more than 1 kN
    //   (far below the 5 kN clamp, so this is not the clamp restated).
    let results = run_matrix(&paper_matrix(), None).unwrap();
    let case = |v: f64, signal: &str| {
        results
            .iter()
            .find(|r| r.speed_kmh == v && r.error_signal == signal)
            .unwrap_or_else(|| panic!("no {signal} case at {v} km/h"))
    };
    for v in [20.0, 40.0, 60.0] {
        let passive = case(v, "none");
        assert_eq!(passive.controller, "passive");
        let absolute = case(v, "absolute");
        assert!(
            absolute.rms_acc_mps2 < passive.rms_acc_mps2,
            "{v} km/h: skyhook RMS {} not below passive {}",
            absolute.rms_acc_mps2,
            passive.rms_acc_mps2
        );
        assert!(
            absolute.rms_pitch_deg < 0.6 * passive.rms_pitch_deg,
            "{v} km/h: skyhook RMS pitch {} not 40% below passive {}",
            absolute.rms_pitch_deg,
            passive.rms_pitch_deg
        );
        let relative = case(v, "relative");
        let peak = relative.peak_force_n[0].max(relative.peak_force_n[1]);
        assert!(
            peak > 1000.0,
            "{v} km/h: relative error peak force {peak} N"
        );
        for r in [absolute, relative] {
            for f in r.peak_force_n {
                assert!(f <= 5000.0, "{v} km/h {}: {f} N", r.error_signal);
            }
        }
    }
}

/// Table 6: the rear tyre meets the road τ = wheelbase / v after the front one.
const TABLE_6_REAR_DELAY_S: [(f64, f64); 3] = [(20.0, 0.4997), (40.0, 0.2498), (60.0, 0.1666)];

/// The first time `y` (sampled every `dt_s` from t = 0) falls through `level`, linearly
/// interpolated between the two samples around the crossing.
fn first_crossing_down(y: &[f64], level: f64, dt_s: f64) -> f64 {
    let k = y
        .windows(2)
        .position(|w| w[0] > level && w[1] <= level)
        .expect("the tyre reaches the pothole");
    let (a, b) = (y[k], y[k + 1]);
    (k as f64 + (a - level) / (a - b)) * dt_s
}

#[test]
fn faster_speed_gives_a_shorter_rear_delay_and_lower_passive_rms() {
    // Table 6/10 trend: the pothole is crossed faster, so less energy enters.
    let cfg = paper_matrix();
    let mut rms = Vec::new();
    for (v, table_delay_s) in TABLE_6_REAR_DELAY_S {
        let mut s = cfg.model_setup_at(v, 10.0).unwrap();
        s.mode = ControllerMode::Passive;
        s.error_signal = ErrorSignal::Relative;
        let dt = s.dt_s;
        let tau = s.vehicle.wheelbase_m / (v / 3.6);
        let (mut front, mut rear) = (Vec::new(), Vec::new());
        let r = run_case(&s, 10.0, v, |c| {
            front.push(c.road.y1_m);
            rear.push(c.road.y2_m);
        });
        rms.push(r.rms_acc_mps2);
        // The impact in the time history: each tyre's road input passing half the depth
        // on the way into the pothole.
        let depth = front.iter().fold(0.0f64, |m, &y| m.min(y));
        assert!(depth < -0.09, "{v} km/h: pothole depth {depth} m");
        let lag = first_crossing_down(&rear, depth / 2.0, dt)
            - first_crossing_down(&front, depth / 2.0, dt);
        assert!(
            (lag - table_delay_s).abs() <= dt,
            "{v} km/h: front-to-rear lag {lag:.4} s, Table 6 {table_delay_s} s"
        );
        assert!(
            (lag - tau).abs() <= dt,
            "{v} km/h: front-to-rear lag {lag:.4} s, wheelbase/v {tau:.4} s"
        );
    }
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
