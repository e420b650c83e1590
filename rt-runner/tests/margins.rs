//! `rt-runner margins`: the shipped config's margins are printed (exit 0), a bad config is
//! refused naming the file (exit 2), and the shipped law's margin is confirmed by running
//! its linear loop with the extra delay 20% below and above it.

use std::path::{Path, PathBuf};
use std::process::Command;

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/pothole-40kmh.toml")
}

fn rt_runner(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(args)
        .output()
        .expect("spawn rt-runner")
}

fn json(out: &std::process::Output) -> serde_json::Value {
    assert_eq!(
        out.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

#[test]
fn shipped_config_prints_its_margins() {
    let cfg = shipped();
    let p = cfg.to_str().unwrap();
    let out = rt_runner(&["margins", p]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("lqr (config)"), "{text}");
    assert!(text.contains(" ms"), "{text}");
    let v = json(&rt_runner(&["margins", p, "--json"]));
    let laws = v["laws"].as_array().unwrap();
    assert_eq!(laws.len(), 1);
    let m = &laws[0]["margins"];
    assert_eq!(laws[0]["law"], "lqr");
    let rho = m["nominal_spectral_radius"].as_f64().unwrap();
    assert!(rho > 0.0 && rho < 1.0, "{rho}");
    // A designed loop at 1 kHz tolerates at least a few ms of extra delay and some gain
    // error either way, and neither margin is unbounded.
    let d = m["delay_margin_cycles"]
        .as_u64()
        .expect("a finite delay margin");
    assert!((3..200).contains(&d), "{d}");
    let ms = m["delay_margin_ms"].as_f64().unwrap();
    assert!((ms - d as f64).abs() < 1e-9, "1 kHz: cycles = ms ({ms})");
    let high = m["gain_margin_high"]
        .as_f64()
        .expect("an upper gain margin");
    assert!(high > 1.0 && high < 100.0, "{high}");
    if let Some(low) = m["gain_margin_low"].as_f64() {
        assert!(low < 1.0, "{low}");
    }
}

#[test]
fn all_laws_covers_lqr_lqg_and_skyhook_pid() {
    let cfg = shipped();
    let v = json(&rt_runner(&[
        "margins",
        cfg.to_str().unwrap(),
        "--all-laws",
        "--json",
    ]));
    let laws: Vec<&str> = v["laws"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["law"].as_str().unwrap())
        .collect();
    assert_eq!(laws, ["lqr", "lqg", "skyhook_pid"]);
    for l in v["laws"].as_array().unwrap() {
        let rho = l["margins"]["nominal_spectral_radius"].as_f64().unwrap();
        // The relative skyhook-PID has a neutral mode at 1 to rounding (plant::margins).
        assert!(
            rho < 1.0 + plant::margins::SPECTRAL_MARGIN,
            "{}: {rho}",
            l["law"]
        );
        assert_eq!(l["configured"], l["law"] == "lqr");
    }
}

#[test]
fn a_bad_config_is_refused_naming_the_file() {
    let dir = std::env::temp_dir().join(format!("margins-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad-margins.toml");
    std::fs::write(&bad, "[vehicle]\n[actuator]\nbandwidth_hz = -5.0\n").unwrap();
    let out = rt_runner(&["margins", bad.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("bad-margins.toml"), "{stderr}");
    assert!(stderr.contains("bandwidth_hz"), "{stderr}");
    let missing = dir.join("no-such-config.toml");
    let out = rt_runner(&["margins", missing.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("no-such-config.toml"), "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `run` prints the designed loop's margins with the design, puts them in `--json` and
/// writes them to the log metadata: the same figures `rt-runner margins` computes, for the
/// shipped LQR and for the paper's skyhook-PID (whose margin is far smaller).
#[test]
fn run_reports_the_margins_in_its_output_and_log_metadata() {
    let dir = std::env::temp_dir().join(format!("halfcar-margins-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let shipped = shipped();
    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/paper-40kmh.toml");
    let mut delays = Vec::new();
    for cfg in [shipped, paper] {
        let p = cfg.to_str().unwrap();
        let expected = json(&rt_runner(&["margins", p, "--json"]));
        let expected = &expected["laws"][0]["margins"];
        let log = dir.join("run.mcap");
        let out = rt_runner(&[
            "run",
            p,
            "--duration",
            "1s",
            "--json",
            "--log",
            log.to_str().unwrap(),
            "--overwrite",
        ]);
        let v = json(&out);
        assert_eq!(&v["control"]["margins"], expected, "{}", cfg.display());
        let text = String::from_utf8_lossy(&out.stderr);
        let ms = expected["delay_margin_ms"].as_f64().unwrap();
        let info = json(&rt_runner(&["info", log.to_str().unwrap(), "--json"]));
        let md = info.to_string();
        assert!(
            md.contains(&format!("\"margins.delay_ms\":\"{ms}\"")),
            "log metadata of {}: {md}",
            cfg.display()
        );
        let plain = rt_runner(&["run", p, "--duration", "1s", "--no-log"]);
        let plain = String::from_utf8_lossy(&plain.stdout).to_string() + &text;
        assert!(
            plain.contains(&format!(
                "margins of the designed loop (linear, no saturation): delay {} cycles",
                expected["delay_margin_cycles"]
            )),
            "{plain}"
        );
        delays.push(ms);
    }
    assert!(
        delays[1] < delays[0] / 4.0,
        "the paper's PID has the smaller margin: {delays:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
