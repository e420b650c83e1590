//! `rt-runner identify` against the in-process rig with known true dynamics
//! (`[virtual_rig]`), unpaced (`--offline`): it recovers the rig's bandwidth, gain, delay
//! and order; nothing it commands leaves the envelope; the model file has exactly the
//! documented keys; bad flags are refused before anything runs or is written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("halfcar-identify-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A bench config (the paper's limits: ±5 kN, 200 kN/s, 1 kHz) with `virtual_rig` as
/// its `[virtual_rig]` body.
fn config(dir: &Path, virtual_rig: &str) -> PathBuf {
    let path = dir.join("bench.toml");
    std::fs::write(
        &path,
        format!("[run]\nduration_s = 1.0\n[road]\n[actuator]\n[virtual_rig]\n{virtual_rig}\n"),
    )
    .unwrap();
    path
}

fn identify(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rt-runner"));
    c.arg("identify")
        .arg(cfg)
        .arg("--offline")
        .arg("--out")
        .arg(out)
        .args(extra);
    c.output().expect("spawn rt-runner")
}

/// `identify --json` on a rig → (exit code, JSON, stderr).
fn identify_json(
    virtual_rig: &str,
    name: &str,
    extra: &[&str],
) -> (Option<i32>, serde_json::Value, PathBuf) {
    let dir = scratch(name);
    let cfg = config(&dir, virtual_rig);
    let out = dir.join("out");
    let junit = dir.join("JUNIT").display().to_string();
    let mut args = vec!["--json"];
    args.extend(
        extra
            .iter()
            .map(|a| if *a == "JUNIT" { junit.as_str() } else { a }),
    );
    let o = identify(&cfg, &out, &args);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!(
            "{e}: stdout {stdout}\nstderr {}",
            String::from_utf8_lossy(&o.stderr)
        )
    });
    (o.status.code(), v, out)
}

/// The true rig and the bounds it must be recovered within.
struct Truth {
    order: u64,
    bandwidth_hz: f64,
    gain: f64,
    /// The transport on top of the loop's own cycle, ms; the identified delay is that
    /// plus the zero-order hold's half cycle (0.5 ms at 1 kHz).
    extra_delay_ms: f64,
}

fn assert_recovered(v: &serde_json::Value, t: &Truth) {
    assert_eq!(v["pass"], true, "{v:#}");
    for axle in ["front", "rear"] {
        let f = &v["axles"][axle]["fit"];
        assert_eq!(f["order"].as_u64(), Some(t.order), "{axle}: {f}");
        let bw = if t.order == 1 {
            f["bandwidth_hz"].as_f64().unwrap()
        } else {
            f["natural_frequency_hz"].as_f64().unwrap()
        };
        assert!(
            ((bw - t.bandwidth_hz) / t.bandwidth_hz).abs() <= 0.05,
            "{axle}: bandwidth {bw} vs {}: {f}",
            t.bandwidth_hz
        );
        let gain = f["gain"].as_f64().unwrap();
        assert!(
            ((gain - t.gain) / t.gain).abs() <= 0.02,
            "{axle}: gain {gain} vs {}: {f}",
            t.gain
        );
        let delay = f["delay_ms"].as_f64().unwrap();
        let expected = t.extra_delay_ms + 0.5;
        assert!(
            (delay - expected).abs() <= 0.5,
            "{axle}: delay {delay} ms vs {expected} ms: {f}"
        );
    }
    assert_eq!(v["model_written"], true, "{v:#}");
}

#[test]
fn a_slow_weak_late_rig_is_recovered_and_nothing_leaves_the_envelope() {
    let (code, v, out) = identify_json(
        "gain = 0.9\nbandwidth_hz = 30.0\nextra_delay_ms = 6.0",
        "slow",
        &[],
    );
    assert_eq!(code, Some(0), "{v:#}");
    assert_recovered(
        &v,
        &Truth {
            order: 1,
            bandwidth_hz: 30.0,
            gain: 0.9,
            extra_delay_ms: 6.0,
        },
    );
    // The default amplitude (10 % of 5 kN) is lowered so that A·2π·100 Hz stays at 80 % of
    // 200 kN/s, and the report says so.
    let a = v["amplitude_n"].as_f64().unwrap();
    assert!(
        a < 0.8 * 200_000.0 / (std::f64::consts::TAU * 99.0) + 1.0 && a > 200.0,
        "{a}"
    );
    assert!(
        v["amplitude_lowered"].as_str().unwrap().contains("slew"),
        "{v:#}"
    );
    // Every command the bench wrote, every phase: |F| ≤ 5 kN and |ΔF| ≤ 200 kN/s · 1 ms.
    let csv = std::fs::read_to_string(out.join("identify-commands.csv")).unwrap();
    let mut prev = [0.0f64; 2];
    let (mut rows, mut peak) = (0, 0.0f64);
    for line in csv.lines().skip(1) {
        let cells: Vec<f64> = line
            .split(',')
            .skip(1)
            .map(|c| c.parse().unwrap())
            .collect();
        for i in 0..2 {
            assert!(cells[i].abs() <= 5000.0, "row {rows}: {line}");
            assert!(
                (cells[i] - prev[i]).abs() <= 200.0 + 1e-9,
                "row {rows}: step {} N: {line}",
                (cells[i] - prev[i]).abs()
            );
            peak = peak.max(cells[i].abs());
        }
        prev = [cells[0], cells[1]];
        rows += 1;
    }
    // The excitation really ran (on both axles, at about its amplitude) and ended at zero.
    assert!(rows > 18_000, "{rows} rows");
    assert!(
        peak > 0.9 * a && peak <= a + 1e-6,
        "peak {peak} vs amplitude {a}"
    );
    assert_eq!(prev, [0.0, 0.0]);
    for f in ["identify.svg", "identify.html", "actuator-identified.toml"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let html = std::fs::read_to_string(out.join("identify.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("nominal"), "html");
}

#[test]
fn a_fast_strong_rig_without_extra_delay_is_recovered() {
    let (code, v, _) = identify_json("gain = 1.1\nbandwidth_hz = 80.0", "fast", &[]);
    assert_eq!(code, Some(0), "{v:#}");
    assert_recovered(
        &v,
        &Truth {
            order: 1,
            bandwidth_hz: 80.0,
            gain: 1.1,
            extra_delay_ms: 0.0,
        },
    );
}

#[test]
fn a_second_order_valve_is_identified_as_order_2_and_written_so() {
    let (code, v, out) = identify_json(
        "order = 2\nnatural_frequency_hz = 50.0\ndamping_ratio = 0.5\nextra_delay_ms = 3.0",
        "valve",
        // A multisine this time: both signals must work.
        &["--signal", "multisine"],
    );
    assert_eq!(code, Some(0), "{v:#}");
    assert_recovered(
        &v,
        &Truth {
            order: 2,
            bandwidth_hz: 50.0,
            gain: 1.0,
            extra_delay_ms: 3.0,
        },
    );
    let z = v["axles"]["front"]["fit"]["damping_ratio"]
        .as_f64()
        .unwrap();
    assert!((z - 0.5).abs() <= 0.05, "ζ {z}");
    // The file: the leading comments, then exactly the documented keys of order 2.
    let text = std::fs::read_to_string(out.join("actuator-identified.toml")).unwrap();
    let first: Vec<&str> = text.lines().take(3).collect();
    assert!(
        first[0].starts_with("# Identified by `rt-runner identify` ")
            && first[0].contains(", link in_process.")
            && first[0].contains("bench.toml"),
        "{text}"
    );
    assert!(first[1].contains("[actuator] model_file = \"actuator-identified.toml\""));
    // Rounded to what the fit resolves, written as such (no 0.8973000000000001).
    assert!(!text.contains("00000"), "{text}");
    let t: toml::Table = text.parse().unwrap_or_else(|e| panic!("{e}\n{text}"));
    let keys = |v: &toml::Value| -> Vec<String> {
        let mut k: Vec<String> = v.as_table().unwrap().keys().cloned().collect();
        k.sort();
        k
    };
    let sorted = |k: &[&str]| -> Vec<String> {
        let mut k: Vec<String> = k.iter().map(|s| s.to_string()).collect();
        k.sort();
        k
    };
    assert_eq!(
        keys(&toml::Value::Table(t.clone())),
        sorted(&["actuator", "identification"])
    );
    assert_eq!(keys(&t["actuator"]), sorted(&["model"]));
    let model2 = [
        "order",
        "gain",
        "natural_frequency_hz",
        "damping_ratio",
        "delay_ms",
    ];
    assert_eq!(keys(&t["actuator"]["model"]), sorted(&model2));
    assert_eq!(t["actuator"]["model"]["order"].as_integer(), Some(2));
    let ident = &t["identification"];
    assert_eq!(
        keys(ident),
        sorted(&[
            "band_hz",
            "coherent_band_hz",
            "residual",
            "amplitude_n",
            "averages",
            "segment_s",
            "front",
            "rear"
        ])
    );
    let mut axle = model2.to_vec();
    axle.push("residual");
    assert_eq!(keys(&ident["front"]), sorted(&axle));
    assert_eq!(keys(&ident["rear"]), sorted(&axle));
    assert_eq!(ident["averages"].as_integer(), Some(8));
    let band = ident["band_hz"].as_array().unwrap();
    assert_eq!(
        (band[0].as_float(), band[1].as_float()),
        (Some(0.5), Some(100.0))
    );
}

#[test]
fn a_first_order_rig_writes_only_the_first_orders_keys() {
    let (code, v, out) = identify_json(
        "",
        "nominal",
        &["--segment-s", "1", "--averages", "4", "--f-lo", "1"],
    );
    assert_eq!(code, Some(0), "{v:#}");
    assert_recovered(
        &v,
        &Truth {
            order: 1,
            bandwidth_hz: 50.0,
            gain: 1.0,
            extra_delay_ms: 0.0,
        },
    );
    let t: toml::Table = std::fs::read_to_string(out.join("actuator-identified.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let mut k: Vec<&String> = t["actuator"]["model"].as_table().unwrap().keys().collect();
    k.sort();
    assert_eq!(k, ["bandwidth_hz", "delay_ms", "gain", "order"]);
    assert_eq!(v["averages"], 4);
}

#[test]
fn a_failed_criterion_exits_1_and_writes_no_model() {
    // No real fit reaches a residual of 1e-6.
    let (code, v, out) = identify_json(
        "",
        "strict",
        &[
            "--max-residual",
            "0.000001",
            "--segment-s",
            "0.5",
            "--averages",
            "2",
            "--f-lo",
            "2",
            "--junit",
            "JUNIT",
        ],
    );
    assert_eq!(code, Some(1), "{v:#}");
    assert_eq!(v["pass"], false);
    assert_eq!(v["model_written"], false);
    assert!(!out.join("actuator-identified.toml").exists());
    // One JUnit test case per criterion, the two residuals failed.
    let xml = std::fs::read_to_string(out.parent().unwrap().join("JUNIT")).unwrap();
    let cases = v["criteria"].as_array().unwrap().len();
    assert_eq!(cases, 11, "{v:#}");
    assert_eq!(xml.matches("<testcase ").count(), cases, "{xml}");
    assert!(xml.contains(r#"failures="2""#), "{xml}");
    // The report is written: it shows why.
    assert!(out.join("identify.html").is_file());
}

#[test]
fn bad_flags_and_an_existing_output_are_refused_before_anything_runs() {
    let dir = scratch("refused");
    let cfg = config(&dir, "");
    let out = dir.join("out");
    for (args, flag, what) in [
        (vec!["--f-hi", "500"], "--f-hi", "Nyquist"),
        (vec!["--f-hi", "600"], "--f-hi", "Nyquist"),
        (
            vec!["--amplitude-share", "0"],
            "--amplitude-share",
            "(0, 1]",
        ),
        (
            vec!["--amplitude-share", "1.5"],
            "--amplitude-share",
            "(0, 1]",
        ),
        (vec!["--f-lo", "0.1"], "--f-lo", "resolution"),
        (vec!["--averages", "1"], "--averages", "2 to 1000"),
    ] {
        let o = identify(&cfg, &out, &args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(flag) && err.contains(what), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?}: the output directory was created");
    }
    // An existing model file is not replaced without --overwrite.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("actuator-identified.toml"), "# mine\n").unwrap();
    let o = identify(&cfg, &out, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--overwrite"), "{err}");
    assert_eq!(
        std::fs::read_to_string(out.join("actuator-identified.toml")).unwrap(),
        "# mine\n"
    );
    assert!(!out.join("identify.html").exists());
    // A config with its own [stimulus] is refused naming the section.
    let stim = dir.join("stim.toml");
    std::fs::write(
        &stim,
        "[run]\nduration_s = 1.0\n[road]\n[actuator]\n[stimulus]\nkind = \"dwell\"\nforce_n = 100.0\nduration_s = 0.1\n",
    )
    .unwrap();
    let o = identify(&stim, &dir.join("out2"), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("[stimulus]"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
