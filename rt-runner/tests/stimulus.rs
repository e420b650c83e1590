//! `[stimulus]` end to end (docs/stimulus.md): a sine and a sweep played in process
//! deliver the commanded amplitude and frequency within the configured actuator's
//! response (a 50 Hz first-order lag, exactly discretised, plus the loop's one cycle from
//! command to measurement), read from the MCAP log here; every command stays inside the
//! force and slew envelope; a drive file over the slew limit is refused at load (exit 2,
//! naming the file and the line) and no log is created.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::Command;

const DT: f64 = 1e-3;
const BANDWIDTH_HZ: f64 = 50.0;
const FADE_S: f64 = 0.25;

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-stim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs")
}

/// A run config over a flat road with `stimulus` (the `[stimulus]` table's body) and
/// the paper's actuator, in `dir`.
fn config(dir: &Path, duration_s: f64, stimulus: &str) -> PathBuf {
    let vehicle = configs().join("vehicles/camry-2009.toml");
    let text = format!(
        r#"
[run]
duration_s = {duration_s}
period_us = 1000
[vehicle]
file = "{}"
[road]
speed_kmh = 40.0
[road.profile]
kind = "flat"
[actuator]
max_force_n = 5000.0
max_slew_n_per_s = 200000.0
bandwidth_hz = {BANDWIDTH_HZ}
[scheduling]
policy = "other"
lock_memory = false
[stimulus]
{stimulus}
"#,
        vehicle.display()
    );
    let p = dir.join("stim.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Runs `rt-runner run CONFIG --json --log LOG`: (exit code, JSON or Null, stderr).
fn run(cfg: &Path, log: &Path) -> (i32, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(["run", cfg.to_str().unwrap(), "--json", "--log"])
        .arg(log)
        .output()
        .unwrap();
    let json = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (
        out.status.code().unwrap_or(-1),
        json,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// One `/actuator` record: per corner (commanded N, measured N, enabled).
type Cycle = [(f64, f64, bool); 2];

/// The `/actuator` records of a log, in order, read with the mcap crate.
fn actuator_trace(file: &Path) -> Vec<Cycle> {
    let bytes = std::fs::read(file).unwrap();
    let mut out = Vec::new();
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        if msg.channel.topic != "/actuator" {
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        let corner = |k: &str| {
            (
                v[k]["commanded_n"].as_f64().unwrap(),
                v[k]["measured_n"].as_f64().unwrap(),
                v[k]["enabled"].as_bool().unwrap(),
            )
        };
        out.push([corner("front"), corner("rear")]);
    }
    out
}

/// |F| ≤ 5 kN and |ΔF| ≤ 200 kN/s · 1 ms on every command.
fn assert_inside_envelope(trace: &[Cycle]) {
    let mut prev = [0.0f64; 2];
    for (k, c) in trace.iter().enumerate() {
        for i in 0..2 {
            assert!(c[i].0.abs() <= 5000.0, "cycle {k}: {} N", c[i].0);
            assert!(
                (c[i].0 - prev[i]).abs() <= 200.0 + 1e-6,
                "cycle {k}: slew {} N/cycle",
                c[i].0 - prev[i]
            );
            prev[i] = c[i].0;
        }
    }
}

/// The actuator's response at `f_hz`, from measured to commanded force as the log holds
/// them: the lag y[k+1] = y[k] + a·(u[k] − y[k]), a = 1 − exp(−dt/τ), τ = 1/(2π·fb),
/// and the record of cycle k holds u[k] with y[k] (read before u[k] was written):
/// H(z) = a / (z − (1 − a)). Returns (gain, phase lag rad).
fn actuator_response(f_hz: f64) -> (f64, f64) {
    let a = 1.0 - (-DT * 2.0 * PI * BANDWIDTH_HZ).exp();
    let w = 2.0 * PI * f_hz * DT;
    let (re, im) = (w.cos() - (1.0 - a), w.sin());
    (a / (re * re + im * im).sqrt(), im.atan2(re))
}

/// The first cycle that commands force: the stimulus's cycle 0.
fn first_enabled(trace: &[Cycle]) -> usize {
    trace
        .iter()
        .position(|c| c[0].2 || c[1].2)
        .expect("force control was reached")
}

/// Single-bin DFT of `y` against sin(2π f τ_j): (amplitude, phase lag rad).
fn tone(y: &[f64], f_hz: f64) -> (f64, f64) {
    let (mut c, mut s) = (0.0, 0.0);
    for (j, v) in y.iter().enumerate() {
        let ph = 2.0 * PI * f_hz * j as f64 * DT;
        c += v * ph.cos();
        s += v * ph.sin();
    }
    let n = y.len() as f64;
    (2.0 / n * (c * c + s * s).sqrt(), (-c).atan2(s))
}

#[test]
fn a_sine_delivers_its_amplitude_and_frequency_through_the_actuator_response() {
    let dir = workdir("sine");
    let log = dir.join("sine.mcap");
    let (a_n, f_hz, periods) = (1500.0, 8.0, 16.0);
    let cfg = config(
        &dir,
        3.0,
        &format!("kind = \"sine\"\namplitude_n = {a_n}\nfrequency_hz = {f_hz}\ncycles = {periods}\ncorners = \"rear\""),
    );
    let (code, json, stderr) = run(&cfg, &log);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(json["end_reason"], "completed");
    assert_eq!(json["trips"], serde_json::json!([]));
    assert_eq!(
        json["counters"]["slew_limited"], 0,
        "the stimulus was shaped by the envelope"
    );
    assert_eq!(json["counters"]["force_clipped"], 0);
    let trace = actuator_trace(&log);
    assert_inside_envelope(&trace);
    let k0 = first_enabled(&trace) + (FADE_S / DT) as usize;
    let n = (periods / f_hz / DT).round() as usize;
    let body = &trace[k0..k0 + n];
    // The command is the configured sine on the rear, nothing on the front.
    for (j, c) in body.iter().enumerate() {
        let want = a_n * (2.0 * PI * f_hz * j as f64 * DT).sin();
        assert!(
            (c[1].0 - want).abs() < 1e-6,
            "body cycle {j}: {} vs {want}",
            c[1].0
        );
        assert_eq!(c[0].0, 0.0, "the front is not driven");
    }
    let measured: Vec<f64> = body.iter().map(|c| c[1].1).collect();
    let (amp, lag) = tone(&measured, f_hz);
    let (gain, phase) = actuator_response(f_hz);
    assert!(
        (amp / (a_n * gain) - 1.0).abs() < 0.005,
        "delivered {amp} N, the actuator model passes {} N",
        a_n * gain
    );
    assert!(
        (lag - phase).abs() < 0.2f64.to_radians(),
        "lag {}°, the model {}°",
        lag.to_degrees(),
        phase.to_degrees()
    );
    // And the run's own measurement says the same.
    let d = &json["stimulus"]["delivered"];
    assert_eq!(json["stimulus"]["kind"], "sine");
    assert!(d["amplitude_n"][0].is_null(), "{d}");
    let reported = d["amplitude_n"][1].as_f64().unwrap();
    assert!((reported / (a_n * gain) - 1.0).abs() < 0.005, "{d}");
    let reported_lag = d["phase_lag_deg"][1].as_f64().unwrap();
    assert!((reported_lag - phase.to_degrees()).abs() < 0.2, "{d}");
    assert_eq!(d["periods_measured"], 16);
    // It starts and ends at zero: the fades.
    let k = first_enabled(&trace);
    assert_eq!(trace[k][1].0, 0.0);
    let end = k + n + 2 * (FADE_S / DT) as usize;
    assert!(trace[end..].iter().all(|c| c[1].0 == 0.0));
}

#[test]
fn a_log_sweep_moves_from_its_start_to_its_end_frequency_at_the_actuator_gain() {
    let dir = workdir("sweep");
    let log = dir.join("sweep.mcap");
    let (a_n, f0, f1, t_s): (f64, f64, f64, f64) = (500.0, 2.0, 40.0, 4.0);
    let cfg = config(
        &dir,
        5.0,
        &format!("kind = \"sweep\"\namplitude_n = {a_n}\nf_start_hz = {f0}\nf_end_hz = {f1}\nduration_s = {t_s}\nlaw = \"log\""),
    );
    let (code, json, stderr) = run(&cfg, &log);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(json["counters"]["slew_limited"], 0);
    let trace = actuator_trace(&log);
    assert_inside_envelope(&trace);
    let k0 = first_enabled(&trace) + (FADE_S / DT) as usize;
    let body = &trace[k0..k0 + (t_s / DT) as usize];
    // The command's upward zero crossings (interpolated between samples), body cycles.
    let ups: Vec<f64> = body
        .windows(2)
        .enumerate()
        .filter(|(_, p)| p[0][0].0 < 0.0 && p[1][0].0 >= 0.0)
        .map(|(i, p)| i as f64 + p[0][0].0 / (p[0][0].0 - p[1][0].0))
        .collect();
    for tau in [1.0, 2.0, 3.0, 3.5] {
        // The period around τ against the law's frequency at its middle.
        let i = ups
            .windows(2)
            .enumerate()
            .min_by(|a, b| {
                let d = |w: &[f64]| (0.5 * (w[0] + w[1]) * DT - tau).abs();
                d(a.1).total_cmp(&d(b.1))
            })
            .unwrap()
            .0;
        let mid = 0.5 * (ups[i] + ups[i + 1]);
        let f = f0 * (f1 / f0).powf(mid * DT / t_s);
        let f_cmd = 1.0 / ((ups[i + 1] - ups[i]) * DT);
        assert!(
            (f_cmd / f - 1.0).abs() < 0.01,
            "τ = {tau}: {f_cmd} Hz, the law {f} Hz"
        );
        // The applied force's peak over that period and the next against A·|H(f)|: the
        // chirp is slow enough (0.75 octave/s) that it is locally a sine.
        let w = &body[ups[i] as usize..ups[i + 2.min(ups.len() - 1 - i)] as usize];
        let peak = w.iter().map(|c| c[0].1.abs()).fold(0.0, f64::max);
        let (gain, _) = actuator_response(f);
        assert!(
            (peak / (a_n * gain) - 1.0).abs() < 0.02,
            "τ = {tau} ({f} Hz): peak {peak} N, the model {} N",
            a_n * gain
        );
    }
    assert_eq!(json["stimulus"]["kind"], "sweep");
    assert_eq!(
        json["stimulus"]["frequency_hz"],
        serde_json::json!([f0, f1])
    );
}

#[test]
fn a_drive_file_over_the_slew_limit_is_refused_at_load_naming_the_file_and_line() {
    let dir = workdir("drive");
    let log = dir.join("drive.mcap");
    // Line 5 jumps 1.5 kN within 5 ms, line 6 back: 300 kN/s resampled at 1 ms.
    std::fs::write(
        dir.join("steep.csv"),
        "time_s,force_front_n,force_rear_n\n0,0,0\n0.5,200,0\n1.0,200,0\n1.005,200,1700\n2,0,0\n",
    )
    .unwrap();
    let cfg = config(&dir, 4.0, "kind = \"drive\"\nfile = \"steep.csv\"");
    let (code, json, stderr) = run(&cfg, &log);
    assert_eq!(code, 2, "{stderr}");
    assert!(json.is_null(), "a refusal prints no report: {json}");
    assert!(stderr.contains("stimulus.file"), "{stderr}");
    assert!(stderr.contains("steep.csv line 5"), "{stderr}");
    assert!(stderr.contains("max_slew_n_per_s"), "{stderr}");
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("drive"))
        .collect();
    assert!(left.is_empty(), "nothing may be written: {left:?}");

    // The same file within the limit plays: 1.5 kN over 50 ms is 30 kN/s.
    std::fs::write(
        dir.join("steep.csv"),
        "time_s,force_front_n,force_rear_n\n0,0,0\n0.5,200,0\n1.0,200,0\n1.05,200,1700\n2,0,0\n",
    )
    .unwrap();
    let (code, json, stderr) = run(&cfg, &log);
    assert_eq!(code, 0, "{stderr}");
    let trace = actuator_trace(&log);
    assert_inside_envelope(&trace);
    let k0 = first_enabled(&trace) + (FADE_S / DT) as usize;
    // Resampled linearly: 1.025 s is halfway up the rear's ramp.
    assert!(
        (trace[k0 + 1025][1].0 - 850.0).abs() < 1e-6,
        "{:?}",
        trace[k0 + 1025]
    );
    assert!(
        (trace[k0 + 250][0].0 - 100.0).abs() < 1e-6,
        "{:?}",
        trace[k0 + 250]
    );
    assert_eq!(json["stimulus"]["kind"], "drive");
}

#[test]
fn stimuli_beyond_the_limits_are_refused_naming_the_key() {
    let dir = workdir("limits");
    let log = dir.join("limits.mcap");
    for (stimulus, key, what) in [
        (
            "kind = \"sine\"\namplitude_n = 6000\nfrequency_hz = 1\ncycles = 2",
            "stimulus.amplitude_n",
            "max_force_n",
        ),
        (
            "kind = \"sine\"\namplitude_n = 2000\nfrequency_hz = 20\ncycles = 2",
            "stimulus.amplitude_n",
            "max_slew_n_per_s",
        ),
        (
            "kind = \"sweep\"\namplitude_n = 10\nf_start_hz = 1\nf_end_hz = 600\nduration_s = 1",
            "stimulus.f_end_hz",
            "Nyquist",
        ),
        (
            "kind = \"dwell\"\nforce_n = 1000\nduration_s = 3.9",
            "stimulus.duration_s",
            "run.duration_s",
        ),
        (
            "kind = \"drive\"\nfile = \"absent.csv\"",
            "stimulus.file",
            "absent.csv",
        ),
    ] {
        let cfg = config(&dir, 4.0, stimulus);
        let (code, _, stderr) = run(&cfg, &log);
        assert_eq!(code, 2, "{stimulus}: {stderr}");
        assert!(
            stderr.contains(key) && stderr.contains(what),
            "{stimulus}: {stderr}"
        );
        assert!(!log.exists());
    }
}
