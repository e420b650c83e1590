//! `rt-runner run` end to end: the real-time run completes, its MCAP file passes the
//! official Python reader's checks, and SIGINT brings the commands to zero at the slew
//! limit and disables the actuators before the file is finalised.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-e2e-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/pothole-40kmh.toml")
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

#[test]
fn sigint_ramps_to_zero_disables_and_finalises_the_log() {
    let dir = workdir("sigint");
    let log = dir.join("run.mcap");
    // Passive would leave nothing to ramp; active at the pothole gives kN-level commands.
    let child = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args([
            "run",
            config().to_str().unwrap(),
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
    // Interrupt while the rear wheel is in the pothole (t ≈ 2.1 + 0.25 s), forces high.
    std::thread::sleep(Duration::from_millis(2380));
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

    let trace = actuator_trace(&log);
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
    std::fs::remove_dir_all(&dir).ok();
}
