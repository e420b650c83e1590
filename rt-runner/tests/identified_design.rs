//! `[actuator.model]`: a design against the identified rig (issue 25 item 2). On a rig at
//! 30 Hz with 4 ms of delay (`[virtual_rig]`), a harder-tuned comfort LQR designed with the
//! nominal 50 Hz actuator loses its margin and trips the following-error detector, while
//! the same weights designed with the identified model ride better with no trip; the
//! model reaches the design from an included file exactly as inline; bad models are
//! refused naming the key; and the shipped law's delay margin is confirmed on the
//! nonlinear real-time path, with extra delay 20% below and above it.

// Allowed: the figures go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn configs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs")
}

/// The shipped main-job config with its vehicle file made absolute, `edits` applied as
/// (old line start, new line) replacements, and `extra` appended.
fn shipped_with(edits: &[(&str, &str)], extra: &str) -> String {
    let text = std::fs::read_to_string(configs_dir().join("pothole-40kmh.toml")).unwrap();
    let vehicles = configs_dir().join("vehicles");
    let mut out = String::new();
    for line in text.lines() {
        let mut line = line.replace(
            "file = \"vehicles/",
            &format!("file = \"{}/", vehicles.display()),
        );
        for (old, new) in edits {
            if line.starts_with(old) {
                line = new.to_string();
            }
        }
        out.push_str(&line);
        out.push('\n');
    }
    out.push_str(extra);
    out
}

/// A fresh directory for one test.
fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-identified-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn rt_runner(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(args)
        .output()
        .expect("spawn rt-runner")
}

/// `run --no-log --json` of `cfg` (exit 0 or the fault's documented exit).
fn run(cfg: &Path) -> Value {
    let out = rt_runner(&["run", cfg.to_str().unwrap(), "--no-log", "--json"]);
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{}: no JSON ({e}); stderr: {}",
            cfg.display(),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// `rt-runner margins CFG --json ARGS`, which must succeed.
fn margins_json(cfg: &Path, args: &[&str]) -> Value {
    let mut all = vec!["margins", cfg.to_str().unwrap(), "--json"];
    all.extend_from_slice(args);
    let out = rt_runner(&all);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn trips(v: &Value) -> Vec<String> {
    v["trips"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["reason"].as_str().unwrap_or("?").to_string())
        .collect()
}

const RIG_30HZ_4MS: &str = "\n[virtual_rig]\nbandwidth_hz = 30.0\nextra_delay_ms = 4.0\n";
/// What identify reports for that rig: 4 cycles of extra delay plus the hold's half cycle.
const IDENTIFIED: &str =
    "\n[actuator.model]\norder = 1\ngain = 1.0\nbandwidth_hz = 30.0\ndelay_ms = 4.5\n";

/// A comfort LQR tuned harder than the shipped one (force weight 0.3 instead of 4.339):
/// its nominal design's delay margin (3 ms) is below the rig's 4 ms.
fn harder() -> Vec<(&'static str, &'static str)> {
    vec![
        ("force = ", "force = 0.3"),
        ("duration_s = ", "duration_s = 6.0"),
    ]
}

#[test]
fn the_design_on_the_identified_rig_beats_the_nominal_one_and_does_not_trip() {
    let dir = tmp("beats");
    let nominal = write(&dir, "nominal.toml", &shipped_with(&harder(), RIG_30HZ_4MS));
    let identified = write(
        &dir,
        "identified.toml",
        &shipped_with(&harder(), &format!("{RIG_30HZ_4MS}{IDENTIFIED}")),
    );
    let (n, i) = (run(&nominal), run(&identified));
    let rms = |v: &Value| v["metrics"]["rms_acc_mps2"].as_f64().unwrap();
    let margin = |v: &Value| v["control"]["margins"]["delay_margin_ms"].as_f64();
    eprintln!(
        "nominal design: RMS {:.4} m/s², trips {:?}, margin {:?} ms; identified: RMS {:.4}, trips {:?}, margin {:?} ms",
        rms(&n),
        trips(&n),
        margin(&n),
        rms(&i),
        trips(&i),
        margin(&i)
    );
    // The nominal design is reported for what it is on this rig: its margin (computed on
    // the nominal actuator) is below the rig's delay, and the rig does not follow it.
    assert!(margin(&n).is_some_and(|m| m < 4.0), "{:?}", margin(&n));
    assert!(
        trips(&n).iter().any(|t| t == "following_error"),
        "{:?}",
        trips(&n)
    );
    // The identified design: no trip at all, a margin beyond the rig's delay (it is
    // extra delay on top of the identified 4 cycles), and a better ride.
    assert!(trips(&i).is_empty(), "{:?}", trips(&i));
    assert!(margin(&i).is_some_and(|m| m > 0.0), "{:?}", margin(&i));
    assert!(
        rms(&i) < rms(&n),
        "identified {} vs nominal {}",
        rms(&i),
        rms(&n)
    );
    let passive = i["control"]["passive_baseline"]["rms_acc_mps2"]
        .as_f64()
        .unwrap();
    assert!(
        rms(&i) < 0.8 * passive,
        "identified {} vs passive {passive}",
        rms(&i)
    );
}

#[test]
fn an_included_model_file_is_the_inline_model_and_bad_ones_are_refused_naming_the_key() {
    let dir = tmp("include");
    let file = "# written by rt-runner identify\n[actuator.model]\norder = 1\ngain = 1.0\nbandwidth_hz = 30.0\ndelay_ms = 4.5\n\n[identification]\nresidual = 0.01\n[identification.front]\ngain = 1.0\n";
    write(&dir, "actuator-identified.toml", file);
    let inline = write(&dir, "inline.toml", &shipped_with(&[], IDENTIFIED));
    let included = write(
        &dir,
        "included.toml",
        &shipped_with(
            &[(
                "bandwidth_hz = 50.0",
                "bandwidth_hz = 50.0\nmodel_file = \"actuator-identified.toml\"",
            )],
            "",
        ),
    );
    let margins = |p: &Path| {
        let v = margins_json(p, &[]);
        (v["laws"].clone(), v["actuator_model"].clone())
    };
    let (a, b) = (margins(&inline), margins(&included));
    assert_eq!(a, b);
    assert_eq!(a.1["delay_ms"], 4.5);
    // --all-laws on the identified rig: the paper's skyhook-PID (2 ms of margin) is
    // unstable on 4 cycles of delay, and says so rather than refusing the table; the
    // LQG's loop is not modelled on an identified actuator, and says that.
    let shipped = configs_dir().join("identified-30hz-4ms.toml");
    let v = margins_json(&shipped, &["--all-laws"]);
    assert_eq!(v["laws"].as_array().unwrap().len(), 1, "{v}");
    assert!(
        v["unstable"][0]
            .as_str()
            .unwrap()
            .starts_with("skyhook_pid"),
        "{v}"
    );
    assert_eq!(v["not_computed"], serde_json::json!(["lqg"]));
    // The identified design is not the nominal one.
    let nominal = write(&dir, "nominal.toml", &shipped_with(&[], ""));
    assert_ne!(margins(&nominal).0, a.0);

    let refused = |name: &str, text: &str, key: &str| {
        let p = write(&dir, name, text);
        let out = rt_runner(&["margins", p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(key), "{name}: expected `{key}` in: {err}");
    };
    // A model file that sets a limit: the limits stay in the bench config.
    write(
        &dir,
        "with-limit.toml",
        "[actuator]\nmax_force_n = 9000.0\n[actuator.model]\norder = 1\ngain = 1.0\nbandwidth_hz = 30.0\ndelay_ms = 4.5\n",
    );
    refused(
        "limit-in-file.toml",
        &shipped_with(
            &[(
                "bandwidth_hz = 50.0",
                "bandwidth_hz = 50.0\nmodel_file = \"with-limit.toml\"",
            )],
            "",
        ),
        "actuator.model_file",
    );
    refused(
        "both.toml",
        &shipped_with(
            &[(
                "bandwidth_hz = 50.0",
                "bandwidth_hz = 50.0\nmodel_file = \"actuator-identified.toml\"",
            )],
            IDENTIFIED,
        ),
        "actuator.model_file",
    );
    refused(
        "missing-file.toml",
        &shipped_with(
            &[(
                "bandwidth_hz = 50.0",
                "bandwidth_hz = 50.0\nmodel_file = \"nowhere.toml\"",
            )],
            "",
        ),
        "actuator.model_file",
    );
    refused(
        "second-order-bw.toml",
        &shipped_with(
            &[],
            "\n[actuator.model]\norder = 2\ngain = 1.0\nbandwidth_hz = 30.0\ndelay_ms = 1.0\n",
        ),
        "actuator.model.bandwidth_hz",
    );
    refused(
        "long-delay.toml",
        &shipped_with(
            &[],
            "\n[actuator.model]\norder = 1\ngain = 1.0\nbandwidth_hz = 30.0\ndelay_ms = 40.0\n",
        ),
        "actuator.model.delay_ms",
    );
    refused(
        "zero-gain.toml",
        &shipped_with(
            &[],
            "\n[actuator.model]\norder = 1\ngain = 0.0\nbandwidth_hz = 30.0\ndelay_ms = 1.0\n",
        ),
        "actuator.model.gain",
    );
    refused(
        "plant-only-lqr.toml",
        &shipped_with(
            &[("actuator_model = ", "actuator_model = false")],
            IDENTIFIED,
        ),
        "controller.lqr.actuator_model",
    );
}

/// The shipped law's delay margin (27 ms, `rt-runner margins`), confirmed on the
/// nonlinear real-time path: the in-process rig is given extra delay 20% below and 20%
/// above it (`[virtual_rig] extra_delay_ms`; the following-error detector only indicates,
/// since the nominal model it compares with has no such delay). Below, the loop rings
/// but stays well inside the force limit; above, it grows until the force limit holds it.
#[test]
fn the_shipped_delay_margin_holds_on_the_real_time_path() {
    let dir = tmp("margin");
    let shipped = configs_dir().join("pothole-40kmh.toml");
    let v = margins_json(&shipped, &[]);
    let margin_ms = v["laws"][0]["margins"]["delay_margin_ms"].as_f64().unwrap();
    let max_force_n = 5000.0;
    let with_delay = |cycles: f64| {
        let text = shipped_with(
            &[
                ("duration_s = ", "duration_s = 8.0"),
                (
                    "following_error_action = ",
                    "following_error_action = \"indicate\"",
                ),
            ],
            &format!("\n[virtual_rig]\nextra_delay_ms = {cycles:.1}\n"),
        );
        let v = run(&write(&dir, &format!("delay-{cycles}.toml"), &text));
        let peak = v["metrics"]["peak_force_n"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f.as_f64().unwrap())
            .fold(0.0, f64::max);
        (v["metrics"]["rms_acc_mps2"].as_f64().unwrap(), peak)
    };
    let (below, above) = ((0.8 * margin_ms).floor(), (1.2 * margin_ms).ceil());
    let ((rms_below, peak_below), (rms_above, peak_above)) = (with_delay(below), with_delay(above));
    eprintln!(
        "margin {margin_ms} ms; {below} ms: RMS {rms_below:.3} m/s², peak force {peak_below:.0} N; {above} ms: RMS {rms_above:.3}, peak {peak_above:.0} N"
    );
    assert!(peak_below < 0.8 * max_force_n, "{peak_below}");
    assert!(peak_above > 0.9 * max_force_n, "{peak_above}");
    assert!(rms_above > 3.0 * rms_below, "{rms_above} vs {rms_below}");
}
