//! Helpers for the shared-memory tests: configs, peer processes, runs.
//!
//! Every test uses its own fixed bench id (never a pid: each distinct iceoryx2 name
//! prefix leaves a file in /dev/shm) and its own working directory, removed at the end.

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The rt-runner binary under test.
pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_rt-runner")
}

/// A fresh working directory for `name`, removed on drop.
pub struct WorkDir(pub PathBuf);

impl WorkDir {
    /// Creates (or empties) the directory.
    pub fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("halfcar-shm-test-{name}"));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }

    /// A path inside it.
    pub fn join(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Topology and knobs of a generated config.
#[derive(Clone, Debug)]
pub struct Cfg {
    /// `run.controller`.
    pub controller: &'static str,
    /// `run.actuators`.
    pub actuators: &'static str,
    /// `run.bench_id`.
    pub bench_id: &'static str,
    /// `safety.controller_timeout_cycles`.
    pub controller_timeout_cycles: u32,
    /// Extra TOML appended at the end (e.g. a `[can]` section).
    pub extra: String,
    /// `controller.kp`.
    pub kp: f64,
    /// `controller.law`.
    pub law: &'static str,
}

impl Cfg {
    /// The paper pothole case on `bench_id` with the given placements.
    pub fn new(controller: &'static str, actuators: &'static str, bench_id: &'static str) -> Self {
        Self {
            controller,
            actuators,
            bench_id,
            controller_timeout_cycles: 5,
            extra: String::new(),
            kp: 1200.0,
            law: "skyhook_pid",
        }
    }

    /// Writes the config into `dir` as `file` and returns its path.
    pub fn write(&self, dir: &WorkDir, file: &str) -> PathBuf {
        let vehicle = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../bench-configs/vehicles/camry-2009.toml")
            .canonicalize()
            .unwrap();
        let log = dir.join(&format!("{file}.mcap"));
        let text = format!(
            r#"[run]
duration_s = 4.0
period_us = 1000
controller = "{controller}"
actuators = "{actuators}"
bench_id = "{bench_id}"

[vehicle]
file = "{vehicle}"

[road]
speed_kmh = 40.0

[road.profile]
kind = "pothole"
start_s = 2.1
depth_m = 0.100
width_m = 0.300

[controller]
mode = "active"
law = "{law}"
error_signal = "relative"
kp = {kp:?}
ki = 450.0
kd = 500.0
derivative_filter_n = 20.0
anti_windup_kb = 1.0

[actuator]
max_force_n = 5000.0
max_slew_n_per_s = 200000.0
bandwidth_hz = 50.0

[scheduling]
policy = "fifo"
priority = 80
lock_memory = true

[log]
enabled = true
path = "{log}"
flush_interval_ms = 500

[safety]
feedback_timeout_cycles = 10
controller_timeout_cycles = {k}

[shm]
answer_budget_us = 700
feedback_budget_us = 300
connect_timeout_ms = 15000
peer_timeout_ms = 50
{extra}
"#,
            controller = self.controller,
            actuators = self.actuators,
            bench_id = self.bench_id,
            law = self.law,
            vehicle = vehicle.display(),
            kp = self.kp,
            log = log.display(),
            k = self.controller_timeout_cycles,
            extra = self.extra,
        );
        let path = dir.join(file);
        std::fs::write(&path, text).unwrap();
        path
    }
}

/// A child process whose stderr is collected in the background; killed on drop.
pub struct Proc {
    /// The child.
    pub child: Child,
    stderr_lines: mpsc::Receiver<String>,
    /// Stderr seen so far.
    pub stderr: String,
    stdout: Option<std::process::ChildStdout>,
}

impl Proc {
    /// Starts `rt-runner ARGS...`.
    pub fn spawn(args: &[&str]) -> Self {
        let mut c = Command::new(bin());
        c.args(args);
        Self::spawn_command(c)
    }

    /// Starts any command (a foreign peer), with the same stderr collection.
    pub fn spawn_command(mut c: Command) -> Self {
        let mut child = c
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {c:?}: {e}"));
        let err = child.stderr.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stdout = child.stdout.take();
        Self {
            child,
            stderr_lines: rx,
            stderr: String::new(),
            stdout,
        }
    }

    /// Pid of the child.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    fn pump(&mut self) {
        while let Ok(l) = self.stderr_lines.try_recv() {
            self.stderr.push_str(&l);
            self.stderr.push('\n');
        }
    }

    /// Waits until stderr contains `needle` (panics after `timeout`).
    pub fn wait_for_stderr(&mut self, needle: &str, timeout: Duration) {
        let t0 = Instant::now();
        loop {
            self.pump();
            if self.stderr.contains(needle) {
                return;
            }
            if let Ok(Some(st)) = self.child.try_wait() {
                std::thread::sleep(Duration::from_millis(50));
                self.pump();
                panic!(
                    "process exited ({st}) before printing {needle:?}:\n{}",
                    self.stderr
                );
            }
            assert!(
                t0.elapsed() < timeout,
                "no {needle:?} within {timeout:?}:\n{}",
                self.stderr
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits for the exit (panics after `timeout`); returns the status, stdout and all of
    /// stderr.
    pub fn wait(&mut self, timeout: Duration) -> (ExitStatus, String, String) {
        let t0 = Instant::now();
        let st = loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                break st;
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                self.pump();
                panic!("process did not exit within {timeout:?}:\n{}", self.stderr);
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let mut out = String::new();
        if let Some(mut o) = self.stdout.take() {
            let _ = o.read_to_string(&mut out);
        }
        // The reader thread ends at EOF; give it a moment to hand over the last lines.
        std::thread::sleep(Duration::from_millis(50));
        self.pump();
        (st, out, self.stderr.clone())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// `rt-runner run CONFIG --json ARGS...` to completion: status, the JSON summary, stderr.
pub fn run_json(config: &Path, args: &[&str]) -> (ExitStatus, serde_json::Value, String) {
    let mut all = vec!["run", config.to_str().unwrap(), "--json"];
    all.extend_from_slice(args);
    let mut p = Proc::spawn(&all);
    let (st, out, err) = p.wait(Duration::from_secs(60));
    let v = serde_json::from_str(out.trim()).unwrap_or_else(|e| {
        panic!("no JSON summary ({e}), status {st}:\nstdout {out}\nstderr {err}")
    });
    (st, v, err)
}

/// `metrics.rms_acc_mps2` of a summary.
pub fn rms(v: &serde_json::Value) -> f64 {
    v["metrics"]["rms_acc_mps2"]
        .as_f64()
        .expect("metrics.rms_acc_mps2")
}

/// Asserts `a` and `b` agree within `rel` (relative).
pub fn assert_close(a: f64, b: f64, rel: f64, what: &str) {
    let d = ((a - b) / b).abs();
    assert!(
        d <= rel,
        "{what}: {a} vs {b} differ by {:.3} % (limit {:.3} %)",
        d * 100.0,
        rel * 100.0
    );
}

/// The MCAP checker (`tests/python/check_mcap.py FILE ARGS`): exit status and output.
pub fn check_mcap(file: &Path, args: &[&str]) -> (bool, String) {
    let checker = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_mcap.py");
    let out = Command::new("python3")
        .arg(&checker)
        .arg(file)
        .args(args)
        .output()
        .expect(
            "python3 is needed for the MCAP checks (pip install -r scripts/requirements-test.txt)",
        );
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

/// Decoded JSON messages of `topic` in an MCAP file.
pub fn mcap_messages(file: &Path, topic: &str) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(file).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect()
}

/// CPU pinning for a runner and its peers: the runner alone on CPU 0, the peers on CPU 1,
/// so a peer's spin window never shares a CPU with the loop (empty on a 1-CPU machine).
pub fn runner_cpu_args() -> Vec<&'static str> {
    if two_cpus() {
        vec!["--cpu", "0"]
    } else {
        vec![]
    }
}

/// See [`runner_cpu_args`].
pub fn peer_cpu_args() -> Vec<&'static str> {
    if two_cpus() {
        vec!["--cpu", "1"]
    } else {
        vec![]
    }
}

fn two_cpus() -> bool {
    std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2)
}

/// Judges one shm run against the in-process reference. Without a single missed answer
/// or feedback the shm run must be bit-identical (same code, same inputs). With misses
/// (held commands; this VM is shared and its vCPUs stall for milliseconds at times) the
/// metric must stay within `rel`.
pub fn judge(
    v: &serde_json::Value,
    reference: &serde_json::Value,
    rel: f64,
) -> Result<String, String> {
    let c = &v["counters"];
    let misses = c["controller_missed"].as_u64().unwrap() + c["feedback_missing"].as_u64().unwrap();
    let (a, b) = (rms(v), rms(reference));
    let d = ((a - b) / b).abs();
    let what = format!(
        "rms {a} vs in-process {b} ({:.4} %), {misses} missed answers/feedback",
        d * 100.0
    );
    if misses == 0 && a != b {
        return Err(format!("no misses, so the runs must be identical: {what}"));
    }
    if d > rel {
        return Err(what);
    }
    Ok(what)
}

/// The log of a run that lost its controller: `check_mcap.py` passes, `/fault` has
/// `controller_lost` and `safe_state_entered`, and the commands ramp to zero inside the
/// envelope (5 kN, 200 N per 1 ms cycle) and end disabled.
pub fn assert_controller_lost_log(log: &Path) {
    let (ok, report) = check_mcap(log, &[]);
    assert!(ok, "check_mcap.py failed:\n{report}");
    let faults = mcap_messages(log, "/fault");
    for kind in ["controller_lost", "safe_state_entered"] {
        assert!(
            faults.iter().any(|f| f["kind"] == kind),
            "no {kind} in /fault: {faults:?}"
        );
    }
    assert_commands_ramp_to_disabled(log, 200.0);
}

/// Every `/actuator` command of the log at `log` inside the envelope (5 kN, `max_step_n`
/// per cycle), the last one zero and disabled.
pub fn assert_commands_ramp_to_disabled(log: &Path, max_step_n: f64) {
    let acts = mcap_messages(log, "/actuator");
    assert!(!acts.is_empty(), "no /actuator records");
    let mut prev = [0.0f64; 2];
    for a in &acts {
        for (i, k) in ["front", "rear"].iter().enumerate() {
            let f = a[k]["commanded_n"].as_f64().unwrap();
            assert!(
                f.abs() <= 5000.0 && (f - prev[i]).abs() <= max_step_n + 1e-6,
                "{a}"
            );
            prev[i] = f;
        }
    }
    let last = acts.last().unwrap();
    for k in ["front", "rear"] {
        assert_eq!(last[k]["commanded_n"].as_f64().unwrap(), 0.0, "{last}");
        assert_eq!(last[k]["enabled"], false, "{last}");
    }
}

/// Runs `cfg` for 20 s with its log at `log` against the controller `ctrl` (already
/// started), SIGKILLs the controller 2.5 s into the run, and checks the runner's end: exit
/// 1, a message naming the dead controller's pid, `controller_lost` with the peer `dead`.
/// Returns the JSON summary.
pub fn kill_controller_mid_run(
    cfg: &Path,
    log: &Path,
    bench_id: &str,
    mut ctrl: Proc,
) -> serde_json::Value {
    let mut run = Proc::spawn(&[
        "run",
        cfg.to_str().unwrap(),
        "--json",
        "--duration",
        "20",
        "--log",
        log.to_str().unwrap(),
    ]);
    // Printed once the bench is built, i.e. after the hello exchange.
    run.wait_for_stderr("rt-runner: policy:", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(2500));
    let killed_pid = ctrl.pid();
    ctrl.child.kill().unwrap(); // SIGKILL
    let _ = ctrl.child.wait();

    let (st, out, err) = run.wait(Duration::from_secs(10));
    assert_eq!(st.code(), Some(1), "runner exit: {st}\n{err}");
    assert!(
        err.contains(&format!(
            "the controller process of bench '{bench_id}' (pid {killed_pid}) died"
        )),
        "no clear message naming the dead controller:\n{err}\n{out}"
    );
    assert!(err.contains("controller_lost"), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["end_reason"], "controller_lost", "{v}");
    assert_eq!(v["links"]["controller"]["peer_state"], "dead", "{v}");
    v
}
