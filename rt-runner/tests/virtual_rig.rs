//! `[virtual_rig]`: the in-process actuators' true dynamics differ from the nominal
//! `[actuator]` model in known ways (gain, bandwidth or a second-order valve, extra
//! delay). Identified from the closed loop's own commanded and measured forces (the
//! runner's offline cycle on an ISO 8608 road, `plant::ident`), each rig shows the
//! dynamics it was given; bad keys are refused naming them.

// Allowed: the fits go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::path::Path;

use plant::ident::{fit_actuator, welch_h1, ActuatorFit, FitOptions, OrderChoice, WelchOptions};
use rt_runner::config::BenchConfig;

fn config(virtual_rig: &str) -> BenchConfig {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
    let text = std::fs::read_to_string(dir.join("iso8608-class-c-60kmh.toml")).unwrap();
    BenchConfig::from_toml(&format!("{text}\n{virtual_rig}\n"), &dir)
        .unwrap_or_else(|e| panic!("{virtual_rig}: {e}"))
}

/// The fit of the front actuator's commanded-to-measured force over a 20 s offline run.
fn identify(cfg: &BenchConfig, order: OrderChoice) -> ActuatorFit {
    let setup = cfg.model_setup().unwrap();
    let (mut cmd, mut meas) = (Vec::new(), Vec::new());
    rt_runner::offline::run_case(&setup, 20.0, cfg.road.speed_kmh, |r| {
        cmd.push(r.actuator[0].commanded_n);
        meas.push(r.actuator[0].measured_n);
    });
    // Unshifted: the measured force of cycle k answers the command of cycle k − 1, the
    // one cycle of transport every rig has, and that is part of what is identified.
    let frf = welch_h1(&cmd, &meas, setup.dt_s, WelchOptions::default()).unwrap();
    fit_actuator(
        &frf,
        FitOptions {
            band_hz: (0.5, 100.0),
            min_coherence: 0.9,
            max_delay_s: 0.02,
            order,
        },
    )
    .inspect(|fit| eprintln!("identified: {fit:?}"))
    .unwrap_or_else(|e| panic!("{e}"))
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    ((a - b) / b).abs() <= rel
}

#[test]
fn a_slow_delayed_low_gain_rig_is_identified_as_such_and_the_nominal_one_as_nominal() {
    let nominal = identify(&config(""), OrderChoice::First);
    assert!(close(nominal.gain, 1.0, 0.02), "{nominal:?}");
    assert!(close(nominal.bandwidth_hz, 50.0, 0.05), "{nominal:?}");
    // A sampled lag held between samples shows half a cycle of delay.
    assert!((nominal.delay_s - 0.5e-3).abs() < 0.25e-3, "{nominal:?}");
    let rig = identify(
        &config("[virtual_rig]\ngain = 0.9\nbandwidth_hz = 30.0\nextra_delay_ms = 4.0"),
        OrderChoice::First,
    );
    assert!(close(rig.gain, 0.9, 0.02), "{rig:?}");
    assert!(close(rig.bandwidth_hz, 30.0, 0.05), "{rig:?}");
    assert!(
        (rig.delay_s - nominal.delay_s - 4.0e-3).abs() < 0.5e-3,
        "{rig:?} against {nominal:?}"
    );
}

#[test]
fn a_second_order_valve_is_fitted_with_the_second_order() {
    let rig = identify(
        &config("[virtual_rig]\norder = 2\nnatural_frequency_hz = 40.0\ndamping_ratio = 0.4"),
        OrderChoice::Auto,
    );
    assert_eq!(rig.order, 2, "{rig:?}");
    assert!(close(rig.bandwidth_hz, 40.0, 0.05), "{rig:?}");
    assert!(close(rig.gain, 1.0, 0.02), "{rig:?}");
}

#[test]
fn bad_virtual_rig_keys_are_refused_naming_the_key() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
    let text = std::fs::read_to_string(dir.join("iso8608-class-c-60kmh.toml")).unwrap();
    for (section, key) in [
        ("[virtual_rig]\norder = 3", "virtual_rig.order"),
        (
            "[virtual_rig]\nextra_delay_ms = 0.5",
            "virtual_rig.extra_delay_ms",
        ),
        (
            "[virtual_rig]\nextra_delay_ms = 65.0",
            "virtual_rig.delay_cycles",
        ),
        ("[virtual_rig]\ngain = 0.0", "virtual_rig.gain"),
        (
            "[virtual_rig]\norder = 2\ndamping_ratio = 0.5",
            "virtual_rig.natural_frequency_hz",
        ),
        (
            "[virtual_rig]\nnatural_frequency_hz = 40.0",
            "virtual_rig.natural_frequency_hz",
        ),
        ("[virtual_rig]\nstiffness = 1.0", "stiffness"),
    ] {
        let e = BenchConfig::from_toml(&format!("{text}\n{section}\n"), &dir)
            .err()
            .unwrap_or_else(|| panic!("{section}: accepted"))
            .to_string();
        assert!(e.contains(key), "{section}: {e}");
    }
    let can = text.replace("[run]\n", "[run]\nactuators = \"can\"\n");
    let e = BenchConfig::from_toml(&format!("{can}\n[virtual_rig]\ngain = 0.9\n"), &dir)
        .expect_err("virtual_rig with CAN actuators is refused")
        .to_string();
    assert!(
        e.contains("`virtual_rig`") && e.contains("in-process"),
        "{e}"
    );
}
