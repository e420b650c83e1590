//! Issue 23, items 3 and 12, end to end through the CLI: every catchable terminating
//! signal is a safe stop (the ramp to zero at the slew limit, then Disabled, a finished
//! log) with exit code 128 + its number; a write past `ulimit -f` takes the log-failure
//! path instead of SIGXFSZ killing the loop; a trip during the final ramp is a fault.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::io::Read as _;
use std::os::unix::process::{CommandExt as _, ExitStatusExt as _};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_rt-runner");

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-sig-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `bench-configs/pothole-40kmh.toml` in `dir` with the vehicle path made absolute and
/// `edits` (from, to) applied.
fn config(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let vehicle = repo.join("bench-configs/vehicles/camry-2009.toml");
    let vehicle = vehicle.canonicalize().unwrap();
    let mut text = std::fs::read_to_string(repo.join("bench-configs/pothole-40kmh.toml"))
        .unwrap()
        .replace("vehicles/camry-2009.toml", vehicle.to_str().unwrap());
    for (from, to) in edits {
        assert!(text.contains(from), "pothole-40kmh.toml has no {from:?}");
        text = text.replace(from, to);
    }
    let path = dir.join("bench.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn wait_at_most(child: &mut Child, limit: Duration) -> ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            return st;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let st = child.wait().unwrap();
            panic!("still running after {limit:?} (killed: {st})");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Waits until `child` catches `sig` (its bit in `SigCgt` of /proc/PID/status): before
/// that the kernel's default action applies.
fn wait_for_handler(child: &Child, sig: i32) {
    let status = format!("/proc/{}/status", child.id());
    let t0 = Instant::now();
    loop {
        let caught = std::fs::read_to_string(&status).ok().and_then(|text| {
            let hex = text.lines().find_map(|l| l.strip_prefix("SigCgt:"))?;
            u64::from_str_radix(hex.trim(), 16).ok()
        });
        if caught.is_some_and(|mask| mask & (1 << (sig - 1)) != 0) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the runner never caught signal {sig} ({status}: {caught:?})"
        );
        std::thread::sleep(Duration::from_micros(500));
    }
}

/// The `/actuator` rows (commanded N, enabled per corner) and the `/summary` of a log.
fn read_log(file: &Path) -> (Vec<[(f64, bool); 2]>, serde_json::Value) {
    let bytes = std::fs::read(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    let (mut rows, mut summary) = (Vec::new(), serde_json::Value::Null);
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        match msg.channel.topic.as_str() {
            "/actuator" => {
                let corner = |k: &str| {
                    (
                        v[k]["commanded_n"].as_f64().unwrap(),
                        v[k]["enabled"].as_bool().unwrap(),
                    )
                };
                rows.push([corner("front"), corner("rear")]);
            }
            "/summary" => summary = v,
            _ => {}
        }
    }
    (rows, summary)
}

/// The safe stop in the log: Force was commanded, every step is within the slew limit
/// (200 N per 1 ms cycle), enable goes off only at zero, and the last command is
/// Disabled at zero.
fn assert_ramped_to_zero_then_disabled(name: &str, rows: &[[(f64, bool); 2]]) {
    assert!(
        rows.iter().any(|r| r[0].1 && r[1].1),
        "{name}: no Force command in the log"
    );
    for (k, w) in rows.windows(2).enumerate() {
        for (c, (now, before)) in w[1].iter().zip(&w[0]).enumerate() {
            let step = (now.0 - before.0).abs();
            assert!(
                step <= 200.0 + 1e-6,
                "{name}: row {k} corner {c} steps {step} N"
            );
        }
    }
    for r in rows {
        for c in r {
            assert!(
                c.1 || c.0 == 0.0,
                "{name}: disabled with {} N commanded",
                c.0
            );
        }
    }
    let last = rows.last().unwrap();
    assert_eq!(last.map(|c| c.1), [false, false], "{name}: ends disabled");
    assert_eq!(last.map(|c| c.0), [0.0, 0.0], "{name}: ends at zero");
}

#[test]
fn every_newly_handled_signal_is_a_safe_stop_with_exit_128_plus_its_number() {
    let dir = workdir("stop");
    // The pothole early, so that the commands are large when the signal comes.
    let cfg = config(&dir, &[("start_s = 2.1", "start_s = 0.3")]);
    for (name, sig) in [
        ("usr2", libc::SIGUSR2),
        ("alrm", libc::SIGALRM),
        ("xcpu", libc::SIGXCPU),
        ("vtalrm", libc::SIGVTALRM),
        ("prof", libc::SIGPROF),
        ("pwr", libc::SIGPWR),
        ("stkflt", libc::SIGSTKFLT),
    ] {
        let log = dir.join(format!("{name}.mcap"));
        let mut child = Command::new(BIN)
            .args(["run", cfg.to_str().unwrap(), "--duration", "30s", "--json"])
            .arg("--log")
            .arg(&log)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        wait_for_handler(&child, sig);
        std::thread::sleep(Duration::from_millis(500));
        // SAFETY: signalling our own child.
        unsafe { libc::kill(child.id() as i32, sig) };
        let st = wait_at_most(&mut child, Duration::from_secs(15));
        let mut text = String::new();
        child
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut text)
            .unwrap();
        assert_eq!(st.signal(), None, "{name}: killed by the signal");
        assert_eq!(st.code(), Some(128 + sig), "{name}: {st}");
        let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
        assert_eq!(v["end_reason"], "stopped", "{name}");
        let (rows, summary) = read_log(&log);
        assert_eq!(summary["run"]["end_reason"], "stopped", "{name}: /summary");
        assert_ramped_to_zero_then_disabled(name, &rows);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_write_past_ulimit_f_takes_the_log_failure_path() {
    let dir = workdir("fsize");
    let cfg = config(&dir, &[]);
    let log = dir.join("run.mcap");
    let mut cmd = Command::new(BIN);
    cmd.args(["run", cfg.to_str().unwrap(), "--duration", "20s", "--json"])
        .arg("--log")
        .arg(&log)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // SAFETY: setrlimit is async-signal-safe; the limit applies to the child only.
    unsafe {
        cmd.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: 256 << 10,
                rlim_max: 256 << 10,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = cmd.spawn().unwrap();
    let t0 = Instant::now();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    // Old code: killed by SIGXFSZ (rc 153 from a shell), no safe stop, a `.partial` log.
    assert_eq!(out.status.signal(), None, "killed by a signal: {err}");
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        t0.elapsed() < Duration::from_secs(15),
        "the run did not stop on the failed log"
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["end_reason"], "log_failed", "{err}");
    assert!(err.contains("the MCAP log failed"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_trip_during_the_final_ramp_is_a_fault() {
    // Issue 23 item 3: a 1 kg body on the unilateral tyre over an early pothole diverges
    // in the ramp at the end of a 1 s run (cycle ~1022). Old code: `completed`, exit 0.
    let dir = workdir("final-ramp");
    let cfg = config(
        &dir,
        &[
            ("start_s = 2.1", "start_s = 0.5"),
            (
                "tyre = \"unilateral\"",
                "sprung_mass_kg = 1.0\ntyre = \"unilateral\"",
            ),
        ],
    );
    let out = Command::new(BIN)
        .args(["run", cfg.to_str().unwrap(), "--duration", "1", "--json"])
        .arg("--no-log")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let trips = v["trips"].as_array().unwrap();
    let t = trips
        .iter()
        .find(|t| t["action"] != "indicate")
        .unwrap_or_else(|| panic!("no latched trip: {v}"));
    let reason = t["reason"].as_str().unwrap();
    // The trip came after the run's 1000 plant cycles (and the connect cycles): in the
    // final ramp, which is the case this test is about.
    assert!(t["cycle"].as_u64().unwrap() >= 1000, "{t}");
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(v["end_reason"], reason, "{v}");
    assert_eq!(v["fault"], true);
    assert!(
        err.contains(&format!("after a fault: {reason}")),
        "stderr: {err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
