//! A foreign controller: `examples/python/controller.py` (PyPI `iceoryx2==0.10.0`, the wire
//! ABI of `include/halfcar_shm.h`) against `rt-runner run` with `controller = "shm"`.
//!
//! * a 10 s closed loop at 1 kHz matches the in-process run of the same config (identical
//!   without misses, else within 0.5 %), with fewer than 1 % missed answers;
//! * a client claiming another ABI version, or running another config, is refused with a
//!   clear message on both sides (exit 2);
//! * a SIGKILLed Python controller takes the runner to the safe state.
//!
//! Python and its iceoryx2 package are required: without them these tests fail (they
//! never skip). `HALFCAR_PYTHON` names another interpreter (default `python3`).

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod shm_common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use shm_common::{
    assert_controller_lost_log, judge, kill_controller_mid_run, peer_cpu_args, run_json,
    runner_cpu_args, Cfg, Proc, WorkDir,
};

/// The tests start real-time processes; run them one after the other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn python() -> String {
    std::env::var("HALFCAR_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn client() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/python/controller.py")
}

/// Fails (never skips) when the interpreter or its iceoryx2 package is missing.
fn require_iceoryx2_python() {
    let out = Command::new(python())
        .args(["-c", "import iceoryx2, tomllib"])
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "{} is needed for the Python controller tests: {e}",
                python()
            )
        });
    assert!(
        out.status.success(),
        "the Python controller tests need iceoryx2==0.10.0 for {} (and Python >= 3.11): \
         pip install -r scripts/requirements-test.txt\n{}",
        python(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Starts `controller.py CONFIG ARGS...`.
fn spawn_client(config: &Path, args: &[&str]) -> Proc {
    let mut c = Command::new(python());
    c.arg(client()).arg(config).args(args);
    Proc::spawn_command(c)
}

/// Attempts of the closed loop: a run spoiled by a vCPU stall longer than the miss limit
/// is repeated; a wrong controller fails every attempt. (CI once lost two attempts in a
/// row to a 20 s window in which the Python process missed 8 % of its answers; each
/// attempt now prints the hypervisor's steal time so such a window shows for what it is.)
const ATTEMPTS: usize = 4;

/// The machine's steal time so far, in clock ticks, per CPU (`/proc/stat`): time the
/// hypervisor ran something else while this guest's vCPU wanted to run.
fn steal_ticks() -> Vec<u64> {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    stat.lines()
        .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
        .map(|l| {
            l.split_whitespace()
                .nth(8)
                .and_then(|v| v.parse().ok())
                .unwrap_or(0)
        })
        .collect()
}

#[test]
fn python_controller_closes_a_10_s_loop_at_1_khz_like_in_process() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_iceoryx2_python();
    let dir = WorkDir::new("python-loop");
    let id = "shmtest-python";
    let in_process = Cfg::new("in-process", "in-process", id).write(&dir, "inproc.toml");
    let shm = Cfg::new("shm", "in-process", id).write(&dir, "shm.toml");
    let (st, reference, err) = run_json(&in_process, &["--duration", "10", "--no-log"]);
    assert!(st.success(), "in-process run failed: {err}");

    let mut failures = Vec::new();
    for attempt in 1..=ATTEMPTS {
        let steal_before = steal_ticks();
        let mut py = spawn_client(&shm, &peer_cpu_args());
        let mut args = vec!["--duration", "10", "--no-log"];
        args.extend(runner_cpu_args());
        let (st, v, err) = run_json(&shm, &args);
        let steal: Vec<u64> = steal_ticks()
            .iter()
            .zip(&steal_before)
            .map(|(a, b)| a.saturating_sub(*b))
            .collect();
        let c = &v["links"]["controller"];
        eprintln!(
            "attempt {attempt}: end {}, answers {}, missed {}, late {}, rtt {}, steal ticks per cpu {steal:?}",
            v["end_reason"], c["answers"], c["missed"], c["late"], c["rtt_us"]
        );
        if v["end_reason"] == "controller_lost" && c["peer_state"] == "alive" {
            failures.push(format!(
                "safe state after {} misses (a stall; steal ticks per cpu {steal:?})",
                v["counters"]["controller_missed"]
            ));
            std::thread::sleep(Duration::from_secs(2));
            continue;
        }
        assert!(st.success(), "shm run failed ({st}):\n{err}\n{v}");
        assert_eq!(v["end_reason"], "completed", "{v}");
        let answers = c["answers"].as_u64().unwrap();
        let missed = v["counters"]["controller_missed"].as_u64().unwrap();
        assert_eq!(c["missed"].as_u64().unwrap(), missed, "{c}");
        assert_eq!(answers + missed, 10_000, "{c}");
        assert!(
            missed < 100,
            "{missed} of 10000 answers missed (limit 1 %): {c}"
        );
        let (st, _, perr) = py.wait(Duration::from_secs(10));
        assert!(st.success(), "controller.py should exit 0: {st}\n{perr}");
        assert!(
            perr.contains(&format!(
                "bench '{id}': the runner finished; served 10000 cycles"
            )),
            "{perr}"
        );
        match judge(&v, &reference, 0.005) {
            Ok(what) => {
                eprintln!("attempt {attempt}: {what}");
                return;
            }
            Err(why) => failures.push(why),
        }
    }
    panic!("the Python closed loop never matched the in-process run: {failures:#?}");
}

/// Runs the runner against a client started with `client_args` and `client_cfg`; both
/// must refuse (exit 2). Returns (runner stderr, client stderr).
fn refused_pair(dir: &WorkDir, client_cfg: &Cfg, client_args: &[&str]) -> (String, String) {
    let runner_cfg = Cfg::new("shm", "in-process", client_cfg.bench_id).write(dir, "run.toml");
    let client_cfg = client_cfg.write(dir, "client.toml");
    let mut py = spawn_client(&client_cfg, client_args);
    let mut run = Proc::spawn(&[
        "run",
        runner_cfg.to_str().unwrap(),
        "--duration",
        "2",
        "--no-log",
    ]);
    let (st, _, err) = run.wait(Duration::from_secs(30));
    assert_eq!(st.code(), Some(2), "the runner must refuse: {st}\n{err}");
    let (pst, _, perr) = py.wait(Duration::from_secs(10));
    assert_eq!(pst.code(), Some(2), "the client must refuse: {pst}\n{perr}");
    (err, perr)
}

#[test]
fn a_client_with_another_abi_version_or_config_is_refused_on_both_sides() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_iceoryx2_python();
    let dir = WorkDir::new("python-refused");
    let id = "shmtest-python-refused";

    let (err, perr) = refused_pair(
        &dir,
        &Cfg::new("shm", "in-process", id),
        &["--abi-version", "4"],
    );
    assert!(
        err.contains(&format!("the controller of bench '{id}' (pid "))
            && err.contains(
                "speaks shm wire ABI version 4, this runner version 3 (HALFCAR_SHM_ABI_VERSION in include/halfcar_shm.h)"
            ),
        "runner: {err}"
    );
    assert!(
        perr.contains(&format!(
            "bench '{id}': refused: the runner speaks shm wire ABI version 3, this client version 4"
        )),
        "client: {perr}"
    );

    let mut other = Cfg::new("shm", "in-process", id);
    other.kp = 1300.0;
    let (err, perr) = refused_pair(&dir, &other, &[]);
    assert!(
        err.contains("runs with a different configuration: `controller.kp` = 1300 in the controller, 1200 here"),
        "runner: {err}"
    );
    assert!(
        perr.contains("refused: the runner uses a different configuration: `controller.kp` = 1200.0 in the runner, 1300.0 here"),
        "client: {perr}"
    );
}

#[test]
fn a_killed_python_controller_takes_the_runner_to_the_safe_state() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_iceoryx2_python();
    let dir = WorkDir::new("python-kill");
    let id = "shmtest-python-kill";
    let mut cfg = Cfg::new("shm", "in-process", id);
    // Well above the detection time: the end is the liveness verdict, not the miss count.
    cfg.controller_timeout_cycles = 20;
    let cfg = cfg.write(&dir, "shm.toml");
    let log = dir.join("run.mcap");

    let py = spawn_client(&cfg, &peer_cpu_args());
    kill_controller_mid_run(&cfg, &log, id, py);
    // `/fault`, and the ramp to zero inside the envelope, ending disabled.
    assert_controller_lost_log(&log);
}
