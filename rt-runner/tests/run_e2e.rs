//! `rt-runner run` end to end: the real-time run completes, its MCAP file passes the
//! official Python reader's checks, and SIGINT brings the commands to zero at the slew
//! limit and disables the actuators before the file is finalised.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-e2e-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/paper-40kmh.toml")
}

fn check_mcap(file: &Path, extra: &[&str]) -> String {
    let checker = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_mcap.py");
    let out = Command::new("python3")
        .arg(&checker)
        .arg(file)
        .args(extra)
        .output()
        .expect(
            "python3 is needed for the MCAP checks (pip install -r scripts/requirements-test.txt)",
        );
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "check_mcap.py failed:\n{text}");
    text
}

/// Reads `/actuator` messages back with the Rust mcap crate: (commanded, enabled) per corner.
fn actuator_trace(file: &Path) -> Vec<[(f64, bool); 2]> {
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
                v[k]["enabled"].as_bool().unwrap(),
            )
        };
        out.push([corner("front"), corner("rear")]);
    }
    out
}

fn assert_inside_envelope(trace: &[[(f64, bool); 2]]) {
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

#[test]
fn run_completes_and_its_mcap_passes_the_python_reader() {
    let dir = workdir("complete");
    let log = dir.join("run.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args([
            "run",
            config().to_str().unwrap(),
            "--duration",
            "3",
            "--json",
            "--log",
            log.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "exit {:?}: {stderr}",
        out.status.code()
    );
    assert!(
        stderr.contains("policy: SCHED_"),
        "the obtained policy must be reported: {stderr}"
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["end_reason"], "completed");
    let cycles = report["cycles"].as_u64().unwrap();
    // 3000 closed-loop cycles, then the ramp to zero and the cycle that disables.
    assert!((3001..3100).contains(&cycles), "cycles {cycles}");
    assert_eq!(report["timing"]["cycles"].as_u64().unwrap(), cycles);
    assert_eq!(report["log"]["dropped"].as_u64().unwrap(), 0);
    assert!(report["metrics"]["rms_acc_mps2"].as_f64().unwrap() > 0.1);
    let text = check_mcap(
        &log,
        &["--expect-cycles", &cycles.to_string(), "--max-dropped", "0"],
    );
    assert!(text.contains("OK"), "{text}");

    let trace = actuator_trace(&log);
    assert_eq!(trace.len() as u64, cycles);
    assert_inside_envelope(&trace);
    let last = trace.last().unwrap();
    assert_eq!(
        last.map(|c| c.1),
        [false, false],
        "actuators disabled at the end"
    );
    assert_eq!(last.map(|c| c.0), [0.0, 0.0]);
    std::fs::remove_dir_all(&dir).ok();
}

/// One `/actuator` record: its cycle and (commanded N, enabled) per corner.
type ActuatorRow = (u64, [(f64, bool); 2]);

/// Reads what is readable of a (possibly still growing) MCAP file: the `/actuator` rows
/// and the `/fault` records (kind, cycle), up to the first unreadable byte.
fn read_partial(file: &Path) -> (Vec<ActuatorRow>, Vec<(String, u64)>) {
    let (mut rows, mut faults) = (Vec::new(), Vec::new());
    let Ok(bytes) = std::fs::read(file) else {
        return (rows, faults);
    };
    let Ok(stream) = mcap::MessageStream::new(&bytes) else {
        return (rows, faults);
    };
    for msg in stream {
        let Ok(msg) = msg else { break };
        let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        match msg.channel.topic.as_str() {
            "/actuator" => {
                let corner = |k: &str| {
                    (
                        v[k]["commanded_n"].as_f64().unwrap(),
                        v[k]["enabled"].as_bool().unwrap(),
                    )
                };
                rows.push((
                    v["cycle"].as_u64().unwrap(),
                    [corner("front"), corner("rear")],
                ));
            }
            "/fault" => faults.push((
                v["kind"].as_str().unwrap().to_string(),
                v["cycle"].as_u64().unwrap(),
            )),
            _ => {}
        }
    }
    (rows, faults)
}

/// The larger |commanded force| of the two corners, N.
fn larger_force(c: &[(f64, bool); 2]) -> f64 {
    c[0].0.abs().max(c[1].0.abs())
}

#[test]
fn sigint_ramps_to_zero_disables_and_finalises_the_log() {
    let dir = workdir("sigint");
    let log = dir.join("run.mcap");
    // The pothole's kN commands last about half a second and swing through zero at the
    // wheel-hop frequency, so no signal timing could promise a large command to ramp from.
    // A 30 mm, 3 Hz sine road keeps them up for as long as the run lasts: the rear tyre
    // meets it τ = 0.25 s (three quarters of a period) after the front, so when one axle's
    // command crosses zero the other's is at its peak, and the larger of the two stays
    // above 2 kN from t = 1 s on (the paper controller, relative error, 5 kN limit).
    let text = std::fs::read_to_string(config()).unwrap();
    let vehicle =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/vehicles/camry-2009.toml");
    let (profile, rest) = text.split_at(text.find("\n[road.profile]").expect("[road.profile]"));
    let rest = &rest[rest.find("\n[controller]").expect("[controller]")..];
    let text = format!(
        "{profile}\n[road.profile]\nkind = \"sine_sweep\"\nstart_s = 0.5\nduration_s = 60.0\n\
         amplitude_m = 0.03\nstart_hz = 3.0\nend_hz = 3.0\n{rest}"
    )
    .replace(
        "file = \"vehicles/camry-2009.toml\"",
        &format!("file = \"{}\"", vehicle.display()),
    )
    // Flushed often, so the test sees the commands soon after they are sent.
    .replace("flush_interval_ms = 100", "flush_interval_ms = 20");
    assert!(text.contains("flush_interval_ms = 20") && text.contains(&*vehicle.to_string_lossy()));
    let cfg = dir.join("sine.toml");
    std::fs::write(&cfg, text).unwrap();

    let mut child = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args([
            "run",
            cfg.to_str().unwrap(),
            "--duration",
            "30",
            "--json",
            "--log",
            log.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Interrupt on what the log shows, not after a fixed time: once 200 cycles in a row
    // (0.2 s) have commanded more than 1 kN, whenever that is after start-up.
    let t0 = Instant::now();
    // While the run lasts the log is `NAME.partial`; it is renamed when finalised.
    let growing = rt_runner::log::mcap::partial_path(&log);
    loop {
        let (rows, _) = read_partial(&growing);
        let run = rows
            .iter()
            .rev()
            .take_while(|r| larger_force(&r.1) > 1000.0)
            .count();
        if run >= 200 {
            break;
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!("rt-runner exited ({st}) before the commands reached 1 kN");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no 0.2 s of commands above 1 kN in the log after 20 s ({} cycles logged)",
            rows.len()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let t_sig = Instant::now();
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    let stop_time = t_sig.elapsed();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "stderr: {stderr}");
    assert!(
        stop_time < Duration::from_secs(5),
        "stopping took {stop_time:?}"
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["end_reason"], "stopped");
    check_mcap(&log, &[]);

    let (rows, faults) = read_partial(&log);
    let trace: Vec<[(f64, bool); 2]> = rows.iter().map(|r| r.1).collect();
    assert_inside_envelope(&trace);
    let last = trace.last().unwrap();
    assert_eq!(last.map(|c| c.1), [false, false]);
    assert_eq!(last.map(|c| c.0), [0.0, 0.0]);
    // Enable went off only once the command had reached zero.
    for c in &trace {
        for corner in c {
            assert!(
                corner.1 || corner.0 == 0.0,
                "disabled with {} N commanded",
                corner.0
            );
        }
    }

    // The runner logs "stopped" after the cycle that saw the stop request, with the
    // number of cycles run by then: that cycle is the ramp's first, the one before it the
    // last Force command.
    let stopped: Vec<u64> = faults
        .iter()
        .filter(|(kind, _)| kind == "stopped")
        .map(|(_, cycle)| *cycle)
        .collect();
    assert_eq!(stopped.len(), 1, "{faults:?}");
    let first_ramp = stopped[0] - 1;
    let at = |cycle: u64| {
        rows.iter()
            .position(|r| r.0 == cycle)
            .unwrap_or_else(|| panic!("cycle {cycle} not in the log"))
    };
    let r = at(first_ramp) - 1;
    let before = rows[r].1;
    let f0 = larger_force(&before);
    assert!(
        before.iter().all(|c| c.1),
        "the last command before the ramp was not a Force command: {before:?}"
    );
    assert!(
        f0 > 1000.0,
        "the last Force command before the ramp was {f0} N: nothing to ramp"
    );
    // The ramp: every cycle moves each command exactly one slew step (200 N at 200 kN/s
    // and 1 ms) towards zero, or onto it, with the actuators enabled until both are there.
    let step_n = 200_000.0 * 1e-3;
    let mut k = r;
    while trace[k].iter().any(|c| c.0 != 0.0) {
        let (prev, next) = (trace[k], trace[k + 1]);
        for i in 0..2 {
            let want = prev[i].0.signum() * (prev[i].0.abs() - step_n).max(0.0);
            assert!(
                (next[i].0 - want).abs() <= 1e-6,
                "cycle {}: corner {i} went {} -> {} N, not one slew step towards zero",
                rows[k + 1].0,
                prev[i].0,
                next[i].0
            );
            assert!(next[i].1 || next[i].0 == 0.0);
        }
        k += 1;
    }
    let ramp_cycles = (k - r) as f64;
    eprintln!(
        "SIGINT {:?} after start: last Force command {f0:.0} N at cycle {}, ramp of {ramp_cycles} cycles",
        t_sig - t0,
        rows[r].0
    );
    assert!(
        ramp_cycles >= f0 / step_n,
        "the ramp from {f0} N took {ramp_cycles} cycles, less than |F|/(slew·dt) = {}",
        f0 / step_n
    );
    std::fs::remove_dir_all(&dir).ok();
}
