//! Issue 10 (hardening), end to end through the CLI: every stop is a safe stop, output
//! failures never panic, logs are never clobbered, inputs that are not files are refused,
//! the CLI flags behave the same in every command, and a diverged offline case is a
//! failure.
//!
//! The shm cases use their own bench ids (`hardening-*`). The disk-full case mounts a tiny
//! tmpfs and needs root (CI runs as root); without root it says so and checks nothing.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::io::{Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

use controller::ControllerMode;
use rt_runner::config::{BenchConfig, ModelSetup};
use rt_runner::offline::{matrix_json, run_case, run_matrix};

const BIN: &str = env!("CARGO_BIN_EXE_rt-runner");

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-hard-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// `bench-configs/NAME` written into `dir` with the vehicle path made absolute and
/// `edits` (from, to) applied.
fn config(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let vehicle = repo("bench-configs/vehicles/camry-2009.toml")
        .canonicalize()
        .unwrap();
    let mut text = std::fs::read_to_string(repo(&format!("bench-configs/{name}")))
        .unwrap()
        .replace("vehicles/camry-2009.toml", vehicle.to_str().unwrap());
    for (from, to) in edits {
        assert!(text.contains(from), "{name} has no {from:?}");
        text = text.replace(from, to);
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn rt(args: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.args(args);
    c
}

/// Waits for `child` at most `limit`, killing it after that (a hang is a failure).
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

fn output_within(mut cmd: Command, limit: Duration) -> Output {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut v = Vec::new();
        out.read_to_end(&mut v).ok();
        v
    });
    let t_err = std::thread::spawn(move || {
        let mut v = Vec::new();
        err.read_to_end(&mut v).ok();
        v
    });
    let status = wait_at_most(&mut child, limit);
    Output {
        status,
        stdout: t_out.join().unwrap(),
        stderr: t_err.join().unwrap(),
    }
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, sig) };
}

/// Waits until `child` has its SIGINT handler installed (bit 2 of `SigCgt` in
/// /proc/PID/status), the first thing `main` does. Before that the kernel's default action
/// applies, and on a loaded machine exec and the dynamic loader alone can take longer than a
/// test's few milliseconds: "5 ms after start" is measured from here.
fn wait_for_sigint_handler(child: &Child) {
    let status = format!("/proc/{}/status", child.id());
    let t0 = Instant::now();
    loop {
        let caught = std::fs::read_to_string(&status).ok().and_then(|text| {
            let hex = text.lines().find_map(|l| l.strip_prefix("SigCgt:"))?;
            u64::from_str_radix(hex.trim(), 16).ok()
        });
        if caught.is_some_and(|mask| mask & (1 << (libc::SIGINT - 1)) != 0) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the runner never installed a SIGINT handler ({status}: {caught:?})"
        );
        std::thread::sleep(Duration::from_micros(200));
    }
}

fn stderr_of(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn check_mcap(file: &Path, extra: &[&str]) -> (bool, String) {
    let out = Command::new("python3")
        .arg(repo("tests/python/check_mcap.py"))
        .arg(file)
        .args(extra)
        .output()
        .expect("python3 (pip install -r scripts/requirements-test.txt)");
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

// ---------------------------------------------------------------- 2. safe stops

#[test]
fn sighup_sigquit_and_sigusr1_are_safe_stops_with_exit_128_plus_the_signal() {
    let dir = workdir("signals");
    let cfg = config(&dir, "pothole-40kmh.toml", &[]);
    for (name, sig) in [
        ("hup", libc::SIGHUP),
        ("quit", libc::SIGQUIT),
        ("usr1", libc::SIGUSR1),
    ] {
        let log = dir.join(format!("{name}.mcap"));
        let mut child = rt(&[
            "run",
            cfg.to_str().unwrap(),
            "--duration",
            "30s",
            "--json",
            "--log",
            log.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
        std::thread::sleep(Duration::from_millis(700));
        signal(&child, sig);
        let st = wait_at_most(&mut child, Duration::from_secs(10));
        let mut text = String::new();
        child
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut text)
            .unwrap();
        assert_eq!(st.code(), Some(128 + sig), "{name}: {st}");
        let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
        assert_eq!(v["end_reason"], "stopped", "{name}");
        let (ok, report) = check_mcap(&log, &[]);
        assert!(ok, "{name}: the log must be finalised: {report}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_signal_while_reading_the_config_from_stdin_is_a_clean_exit() {
    // The handlers are installed before the config is read: a peer waiting for its
    // config on stdin ends cleanly (old code: killed by the signal).
    let mut child = rt(&["controller", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let _stdin = child.stdin.take(); // held open, never written
    std::thread::sleep(Duration::from_millis(300));
    signal(&child, libc::SIGINT);
    let st = wait_at_most(&mut child, Duration::from_secs(5));
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(st.code(), Some(130), "{st}: {err}");
    assert!(
        err.contains("stopped by a signal while reading the config"),
        "{err}"
    );
}

#[test]
fn a_sigint_right_after_start_ends_in_a_finished_log_or_a_clean_exit() {
    let dir = workdir("early");
    let cfg = config(&dir, "pothole-40kmh.toml", &[]);
    for delay_ms in [0u64, 5, 15, 40] {
        let log = dir.join(format!("early-{delay_ms}.mcap"));
        let mut child = rt(&[
            "run",
            cfg.to_str().unwrap(),
            "--duration",
            "20",
            "--log",
            log.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
        wait_for_sigint_handler(&child);
        std::thread::sleep(Duration::from_millis(delay_ms));
        signal(&child, libc::SIGINT);
        let st = wait_at_most(&mut child, Duration::from_secs(10));
        assert_eq!(st.code(), Some(130), "SIGINT after {delay_ms} ms: {st}");
        if log.exists() {
            let (ok, report) = check_mcap(&log, &[]);
            assert!(ok, "after {delay_ms} ms: {report}");
        }
        assert!(!dir.join(format!("early-{delay_ms}.mcap.partial")).exists());
        assert!(!dir.join(format!("early-{delay_ms}.mcap.lock")).exists());
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_signal_during_the_shm_hello_wait_stops_at_once() {
    let dir = workdir("hello");
    let cfg = config(
        &dir,
        "shm-closed-loop.toml",
        &[
            ("bench_id = \"shm0\"", "bench_id = \"hardening-hello\""),
            ("connect_timeout_ms = 30000", "connect_timeout_ms = 20000"),
        ],
    );
    let mut child = rt(&["run", cfg.to_str().unwrap(), "--no-log"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let t0 = Instant::now();
    signal(&child, libc::SIGTERM);
    let st = wait_at_most(&mut child, Duration::from_secs(30));
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(st.code(), Some(143), "{st}: {err}");
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    assert!(
        err.contains("stopped by a signal while waiting for the controller"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_failed_stdout_never_panics() {
    let dir = workdir("stdout");
    let cfg = config(&dir, "pothole-40kmh.toml", &[]);
    let c = cfg.to_str().unwrap();
    // ENOSPC: exit 74 with one line on stderr.
    for args in [
        vec!["run", c, "--duration", "0.2", "--no-log", "--json"],
        vec!["modes", c],
        vec!["example"],
    ] {
        let out = rt(&args)
            .stdout(std::fs::File::create("/dev/full").unwrap())
            .output()
            .unwrap();
        let err = stderr_of(&out);
        assert_eq!(out.status.code(), Some(74), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(err.contains("No space left on device"), "{args:?}: {err}");
    }
    // EPIPE: the reader is gone before the report is written; quiet exit 74.
    let mut child = rt(&["run", c, "--duration", "0.3", "--no-log", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let st = wait_at_most(&mut child, Duration::from_secs(10));
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(st.code(), Some(74), "{err}");
    assert!(
        !err.contains("panicked") && !err.contains("Broken pipe"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Issue 23 item 11: a stderr that cannot be written (full, or a reader that went away)
/// is ignored: the run completes, exits 0 and finishes its log.
#[test]
fn a_closed_or_full_stderr_never_panics() {
    let dir = workdir("stderr");
    let cfg = config(&dir, "pothole-40kmh.toml", &[]);
    let c = cfg.to_str().unwrap();
    for (k, full) in [(0, true), (1, false)] {
        let log = dir.join(format!("run{k}.mcap"));
        let mut cmd = rt(&[
            "run",
            c,
            "--duration",
            "0.3",
            "--log",
            log.to_str().unwrap(),
        ]);
        cmd.stdout(Stdio::null());
        let st = if full {
            // Every write fails with ENOSPC: `eprintln!` would panic (exit 101).
            cmd.stderr(std::fs::File::create("/dev/full").unwrap());
            wait_at_most(&mut cmd.spawn().unwrap(), Duration::from_secs(20))
        } else {
            // `run … 2>&1 >/dev/null | true`: the reader is gone at once (EPIPE).
            let mut child = cmd.stderr(Stdio::piped()).spawn().unwrap();
            drop(child.stderr.take());
            wait_at_most(&mut child, Duration::from_secs(20))
        };
        assert_eq!(
            st.code(),
            Some(0),
            "stderr {}: {st:?}",
            if full { "full" } else { "closed" }
        );
        assert!(log.exists(), "no finished log {}", log.display());
    }
    std::fs::remove_dir_all(&dir).ok();
}

// ---------------------------------------------------------------- 3. logs

#[test]
fn a_second_writer_on_the_same_log_is_refused_naming_the_owner() {
    let dir = workdir("lock");
    let cfg = config(&dir, "pothole-40kmh.toml", &[]);
    let log = dir.join("run.mcap");
    let (c, l) = (cfg.to_str().unwrap(), log.to_str().unwrap());
    let mut first = rt(&["run", c, "--duration", "3", "--log", l, "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    assert!(
        dir.join("run.mcap.partial").exists(),
        "written as NAME.partial"
    );
    assert!(!log.exists(), "the final name appears only when finalised");
    let second = output_within(
        rt(&["run", c, "--duration", "1", "--log", l, "--overwrite"]),
        Duration::from_secs(20),
    );
    let err = stderr_of(&second);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("pid {}", first.id())), "{err}");
    let st = wait_at_most(&mut first, Duration::from_secs(20));
    assert!(st.success(), "{st}");
    let (ok, report) = check_mcap(&log, &[]);
    assert!(ok, "the first run's log is intact: {report}");
    assert!(!dir.join("run.mcap.partial").exists());
    assert!(
        !dir.join("run.mcap.lock").exists(),
        "the lock goes with its run"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn existing_logs_and_inputs_are_never_overwritten() {
    let dir = workdir("clobber");
    let cfg = config(&dir, "pothole-40kmh.toml", &[]);
    let c = cfg.to_str().unwrap();
    let before = std::fs::read(&cfg).unwrap();
    let out = output_within(
        rt(&["run", c, "--duration", "0.1", "--log", c, "--overwrite"]),
        Duration::from_secs(20),
    );
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("is an input of this run (the config file"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&cfg).unwrap(),
        before,
        "the config is untouched"
    );

    let log = dir.join("run.mcap");
    std::fs::write(&log, b"an earlier run").unwrap();
    let l = log.to_str().unwrap();
    let out = output_within(
        rt(&["run", c, "--duration", "0.1", "--log", l]),
        Duration::from_secs(20),
    );
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("already exists") && err.contains("--overwrite"),
        "{err}"
    );
    assert_eq!(std::fs::read(&log).unwrap(), b"an earlier run");
    assert!(out.stdout.is_empty());

    let out = output_within(
        rt(&["run", c, "--duration", "0.1", "--log", l, "--overwrite"]),
        Duration::from_secs(20),
    );
    assert!(out.status.success(), "{}", stderr_of(&out));
    assert!(check_mcap(&log, &[]).0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_refused_run_leaves_an_existing_log_untouched() {
    let dir = workdir("refused");
    // No controller process ever answers: refused after the (short) connect timeout.
    let cfg = config(
        &dir,
        "shm-closed-loop.toml",
        &[
            ("bench_id = \"shm0\"", "bench_id = \"hardening-refused\""),
            ("connect_timeout_ms = 30000", "connect_timeout_ms = 300"),
        ],
    );
    let log = dir.join("run.mcap");
    std::fs::write(&log, b"the previous, good run").unwrap();
    let out = output_within(
        rt(&[
            "run",
            cfg.to_str().unwrap(),
            "--log",
            log.to_str().unwrap(),
            "--overwrite",
        ]),
        Duration::from_secs(30),
    );
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("no controller answered"), "{err}");
    assert_eq!(std::fs::read(&log).unwrap(), b"the previous, good run");
    assert!(
        !dir.join("run.mcap.partial").exists(),
        "nothing was created"
    );
    assert!(!dir.join("run.mcap.lock").exists());
    std::fs::remove_dir_all(&dir).ok();
}

fn is_root() -> bool {
    // SAFETY: geteuid cannot fail.
    unsafe { libc::geteuid() == 0 }
}

struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(dir).unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_stops_the_run_safely_or_continues_and_always_reports() {
    if !is_root() {
        eprintln!("not root: cannot mount a tmpfs; the loop-level tests cover log.on_error");
        return;
    }
    let dir = workdir("full");
    for (action, reason, min_cycles) in [
        ("stop", "log_failed", 0u64),
        ("continue", "completed", 4000),
    ] {
        let Some(fs) = Tmpfs::mount(&dir.join(format!("fs-{action}")), "256k") else {
            eprintln!("mount failed: skipping the disk-full case");
            return;
        };
        let cfg = config(
            &dir,
            "pothole-40kmh.toml",
            &[
                ("compression = \"zstd\"", "compression = \"none\""),
                (
                    "flush_interval_ms = 100",
                    &format!("flush_interval_ms = 100\non_error = \"{action}\""),
                ),
            ],
        );
        let log = fs.0.join("run.mcap");
        let out = output_within(
            rt(&[
                "run",
                cfg.to_str().unwrap(),
                "--duration",
                "4",
                "--json",
                "--log",
                log.to_str().unwrap(),
            ]),
            Duration::from_secs(60),
        );
        let err = stderr_of(&out);
        assert_eq!(out.status.code(), Some(1), "{action}: {err}");
        let v: serde_json::Value = serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| panic!("{action}: the full report is printed ({e}): {err}"));
        assert_eq!(v["end_reason"], reason, "{action}");
        assert!(v["cycles"].as_u64().unwrap() >= min_cycles, "{action}: {v}");
        let e = v["log"]["error"].as_str().unwrap_or_default();
        assert!(e.contains("No space left on device"), "{action}: {v}");
        assert!(err.contains("the MCAP log failed"), "{action}: {err}");
        let partial = PathBuf::from(v["log"]["path"].as_str().unwrap());
        assert!(partial.ends_with("run.mcap.partial"), "{partial:?}");
        assert!(!log.exists());
        let (ok, report) = check_mcap(&partial, &["--truncated", "--min-cycles", "50"]);
        assert!(ok, "{action}: what was written stays readable: {report}");
        drop(fs);
    }
    std::fs::remove_dir_all(&dir).ok();
}

// ---------------------------------------------------------------- 4. inputs

#[test]
fn inputs_that_are_not_regular_files_are_refused() {
    let dir = workdir("inputs");
    let fifo = dir.join("config.fifo");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a valid path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
    let big = dir.join("big.toml");
    {
        let mut f = std::fs::File::create(&big).unwrap();
        f.write_all(&std::fs::read(repo("bench-configs/example.toml")).unwrap())
            .unwrap();
        let line = format!("# {}\n", "x".repeat(1000));
        for _ in 0..5000 {
            f.write_all(line.as_bytes()).unwrap();
        }
    }
    for (path, expect) in [
        ("/dev/zero", "is a character device: expected a regular file"),
        ("/dev/null", "is a character device: expected a regular file"),
        (fifo.to_str().unwrap(), "is a FIFO (named pipe): expected a regular file; to read a config from a pipe pass `-`"),
        (big.to_str().unwrap(), "bytes: expected at most 4194304 (4 MiB)"),
        (dir.to_str().unwrap(), "is a directory"),
    ] {
        let out = output_within(rt(&["run", path, "--no-log"]), Duration::from_secs(20));
        let err = stderr_of(&out);
        assert_eq!(out.status.code(), Some(2), "{path}: {err}");
        assert!(err.contains(expect), "{path}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_config_on_stdin_needs_dash_and_the_example_runs() {
    let example = rt(&["example"]).output().unwrap();
    assert!(example.status.success());
    let mut child = rt(&["run", "-", "--duration", "0.2s", "--no-log", "--json"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(&example.stdout)
        .unwrap();
    let st = wait_at_most(&mut child, Duration::from_secs(20));
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(st.success(), "{st}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["end_reason"], "completed");
}

// ---------------------------------------------------------------- 5. clear errors, CLI

#[test]
fn cli_flags_are_consistent_across_commands() {
    let dir = workdir("cli");
    let cfg = config(&dir, "pothole-40kmh.toml", &[]);
    let c = cfg.to_str().unwrap();
    let cases: Vec<(Vec<&str>, Option<i32>, &str)> = vec![
        (
            vec!["run", c, "--duration", "0.2s", "--no-log"],
            Some(0),
            "",
        ),
        (
            vec!["run", c, "--duration", "1e12", "--no-log"],
            Some(2),
            "expected at most 1e7 s",
        ),
        (
            vec!["run", c, "--log", "x.mcap", "--no-log"],
            Some(2),
            "cannot be used with",
        ),
        (
            vec!["run", c, "--cpu", "99", "--no-log"],
            Some(2),
            "`scheduling.cpu` = 99: expected a CPU index below",
        ),
        (
            vec!["jitter", "--cpu", "99", "--duration", "0.1"],
            Some(2),
            "`--cpu` = 99: expected a CPU index below",
        ),
        (
            vec!["jitter", "--duration", "1e12"],
            Some(2),
            "expected at most 1e7 s",
        ),
        (
            vec![
                "jitter",
                "--require-rt",
                "--policy",
                "other",
                "--duration",
                "0.1",
            ],
            Some(2),
            "no real-time policy obtained",
        ),
    ];
    for (args, code, expect) in cases {
        let out = output_within(rt(&args), Duration::from_secs(30));
        let err = stderr_of(&out);
        assert_eq!(out.status.code(), code, "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_fingerprint_mismatch_names_the_key_and_both_values() {
    let dir = workdir("mismatch");
    let ids = [("bench_id = \"shm0\"", "bench_id = \"hardening-mismatch\"")];
    let runner = config(&dir, "shm-closed-loop.toml", &ids);
    let other = dir.join("controller.toml");
    std::fs::write(
        &other,
        std::fs::read_to_string(&runner)
            .unwrap()
            .replace("ki = 450.0", "ki = 500.0"),
    )
    .unwrap();
    let mut ctrl = rt(&["controller", other.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let out = output_within(
        rt(&["run", runner.to_str().unwrap(), "--no-log"]),
        Duration::from_secs(40),
    );
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("`controller.ki` = 500 in the controller, 450 here"),
        "{err}"
    );
    let st = wait_at_most(&mut ctrl, Duration::from_secs(10));
    let mut cerr = String::new();
    ctrl.stderr
        .take()
        .unwrap()
        .read_to_string(&mut cerr)
        .unwrap();
    assert_eq!(st.code(), Some(2), "{cerr}");
    assert!(
        cerr.contains("`controller.ki` = 450 in the runner, 500 here"),
        "{cerr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn shm_as_a_user_who_may_not_use_the_iceoryx2_directory_is_explained() {
    // Needs a root-owned /tmp/iceoryx2 that others may not write (mode 0750, what a
    // bench started as root leaves) and setpriv to run as nobody.
    use std::os::unix::fs::MetadataExt as _;
    let root_dir = Path::new("/tmp/iceoryx2");
    let applicable = is_root()
        && Path::new("/usr/bin/setpriv").exists()
        && std::fs::metadata(root_dir).is_ok_and(|m| m.uid() == 0 && m.mode() & 0o002 == 0);
    if !applicable {
        eprintln!("needs root, setpriv and a root-owned /tmp/iceoryx2: nothing checked");
        return;
    }
    let dir = workdir("nobody");
    std::fs::set_permissions(&dir, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let exe = dir.join("rt-runner");
    std::fs::copy(BIN, &exe).unwrap();
    let cfg = config(
        &dir,
        "shm-closed-loop.toml",
        &[("bench_id = \"shm0\"", "bench_id = \"hardening-nobody\"")],
    );
    let out = output_within(
        {
            let mut c = Command::new("/usr/bin/setpriv");
            c.args(["--reuid=65534", "--regid=65534", "--clear-groups"])
                .arg(&exe)
                .args(["run", cfg.to_str().unwrap(), "--no-log"]);
            c
        },
        Duration::from_secs(30),
    );
    let err = stderr_of(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("may not use iceoryx2's directory /tmp/iceoryx2"),
        "{err}"
    );
    assert!(err.contains("same user"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

// ---------------------------------------------------------------- 6. timing

#[test]
fn a_timing_collapse_is_a_fault_or_is_reported() {
    // 20 µs (the floor of the measured minimum) is more than a shared 2-core machine
    // keeps up with: cycles are skipped and plant time slips behind the wall clock.
    let dir = workdir("timing");
    let example = rt(&["example"]).output().unwrap().stdout;
    let text = String::from_utf8(example)
        .unwrap()
        .replace("period_us = 1000 ", "period_us = 20 ")
        .replace("max_time_slip_ms = 1000.0 ", "max_time_slip_ms = 2.0 ");
    for (action, reason, code) in [("stop", "timing_collapse", 1), ("report", "completed", 0)] {
        let cfg = dir.join(format!("{action}.toml"));
        std::fs::write(
            &cfg,
            text.replace(
                "on_timing_fault = \"stop\" ",
                &format!("on_timing_fault = \"{action}\" "),
            ),
        )
        .unwrap();
        let out = output_within(
            rt(&[
                "run",
                cfg.to_str().unwrap(),
                "--duration",
                "3",
                "--no-log",
                "--json",
            ]),
            Duration::from_secs(60),
        );
        let err = stderr_of(&out);
        assert_eq!(out.status.code(), Some(code), "{action}: {err}");
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["end_reason"], reason, "{action}: {v}");
        let g = &v["timing_guard"];
        assert!(!g["fault"].is_null(), "{action}: {g}");
        if action == "report" {
            // Ran to the end: the slip kept growing past the limit.
            assert!(g["max_time_slip_ms"].as_f64().unwrap() > 2.0, "{g}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

// Issue 10: a diverged case is a failure in the offline tables. `rt-runner matrix` and
// `rt-runner sweep` mark a case whose plant state becomes non-finite or leaves the
// physical envelope (`plant::PhysicalEnvelope`, the check behind the real-time loop's
// `plant_diverged` trip) as `status: "diverged"`, with the cycle and the quantity, show
// none of its figures as if they were results, and exit 1 with a message that names it.
// Cases that did not diverge keep their JSON exactly (no `status` key).

/// The paper matrix over a 1 m deep pothole (the analytic profiles accept up to 1 m): the
/// wheels follow the road far beyond the envelope's ±0.5 m, so every case leaves it.
const DEEP_POTHOLE: (&str, &str) = ("depth_m = 0.100", "depth_m = 1.000");

/// The sensitivity study at a 26 ms step, just inside the nominal Camry's largest stable
/// RK4 step (26.235 ms), with a +90 % spring stiffness that the sweep applies after
/// validation: the stiffer wheel-hop mode is unstable at this step.
const SWEEP_STIFF: (&str, &str) = ("stiffness_fraction = 0.10", "stiffness_fraction = 0.90");
const SWEEP_26MS: (&str, &str) = (
    "error_signals = [\"relative\", \"absolute\"]",
    "error_signals = [\"relative\", \"absolute\"]\n\n[run]\nperiod_us = 26000\n\n[actuator]\nbandwidth_hz = 15.0",
);

fn assert_diverged_case(c: &serde_json::Value, rms_keys: &[&str]) {
    assert_eq!(c["status"], "diverged", "{c}");
    let d = &c["divergence"];
    assert!(d["cycle"].is_u64(), "{c}");
    assert!(d["time_s"].is_f64(), "{c}");
    assert!(!d["quantity"].as_str().unwrap().is_empty(), "{c}");
    assert!(d["limit"].as_f64().unwrap() > 0.0, "{c}");
    assert!(!d["detail"].as_str().unwrap().is_empty(), "{c}");
    assert!(
        ["passive", "active"].contains(&d["controller"].as_str().unwrap()),
        "{c}"
    );
    for key in rms_keys {
        assert!(c[*key].is_null(), "a diverged case shows {key}: {c}");
    }
}

/// Runs the CLI with `args`, expects exit 1 and one JSON object on stdout: (it, stdout,
/// stderr).
fn failed_json(args: &[&str]) -> (serde_json::Value, String, String) {
    let out = rt(args).output().unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr_of(&out),
    );
    assert_eq!(out.status.code(), Some(1), "{args:?}\n{stdout}\n{stderr}");
    let v = serde_json::from_str(&stdout).expect(&stdout);
    (v, stdout, stderr)
}

#[test]
fn run_case_stops_at_the_first_cycle_outside_the_envelope() {
    let dir = workdir("diverged-case");
    let path = config(&dir, "paper-matrix.toml", &[DEEP_POTHOLE]);
    let cfg = BenchConfig::load(&path).unwrap();
    let base = cfg.model_setup_at(40.0, 10.0).unwrap();
    let setup = ModelSetup {
        mode: ControllerMode::Passive,
        ..base
    };
    let mut records = 0u64;
    let r = run_case(&setup, 10.0, 40.0, |_| records += 1);
    let d = r
        .divergence
        .as_ref()
        .expect("a 1 m pothole leaves the envelope");
    assert!(r.diverged());
    assert_eq!(d.controller, "passive");
    // It stops there: the diverged cycle is the last one simulated.
    assert_eq!(records, d.cycle + 1, "{d:?}");
    assert!(
        (d.time_s - d.cycle as f64 * setup.dt_s).abs() < 1e-9,
        "{d:?}"
    );
    // The front wheel reaches the pothole first (at 2.1 s).
    assert!(d.time_s > 2.0 && d.time_s < 3.0, "{d:?}");
    assert!(d.quantity.starts_with("front_wheel"), "{d:?}");
    assert!(!d.value.is_finite() || d.value.abs() > d.limit, "{d:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn matrix_marks_diverged_cases_failed_and_exits_1() {
    let dir = workdir("diverged-matrix");
    let path = config(&dir, "paper-matrix.toml", &[DEEP_POTHOLE]);
    let p = path.to_str().unwrap();

    let (v, _, stderr) = failed_json(&["matrix", p, "--json"]);
    let cases = v["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 9);
    for c in cases {
        assert_diverged_case(
            c,
            &[
                "rms_acc_mps2",
                "peak_acc_mps2",
                "peak_disp_mm",
                "rms_pitch_deg",
                "settling_s",
                "metrics",
            ],
        );
    }
    assert!(
        stderr.contains("matrix: FAILED: 9 of 9 cases diverged") && stderr.contains("cycle"),
        "{stderr}"
    );

    let out = rt(&["matrix", p]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("DIVERGED") && stdout.contains("FAILED"),
        "{stdout}"
    );
    assert!(stdout.contains("(diverged)"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_paper_matrix_has_no_divergence_and_keeps_its_json() {
    let cfg = BenchConfig::load(&repo("bench-configs/paper-matrix.toml")).unwrap();
    let results = run_matrix(&cfg, None).unwrap();
    assert!(results.iter().all(|r| !r.diverged()));
    let v = matrix_json(&results);
    for c in v["cases"].as_array().unwrap() {
        let keys: Vec<&str> = c.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        assert_eq!(
            keys,
            [
                "controller",
                "counters",
                "error_signal",
                "metrics",
                "peak_acc_mps2",
                "peak_disp_mm",
                "peak_force_n",
                "peak_pitch_deg",
                "rms_acc_mps2",
                "rms_pitch_deg",
                "settling_s",
                "speed_kmh",
                "wheel_lift_off"
            ],
            "{c}"
        );
    }
}

#[test]
fn sweep_marks_a_diverging_perturbation_failed_and_exits_1() {
    let dir = workdir("diverged-sweep");
    let path = config(&dir, "sensitivity.toml", &[SWEEP_STIFF, SWEEP_26MS]);
    let p = path.to_str().unwrap();

    let (v, stdout, stderr) = failed_json(&["sweep", p, "--json"]);
    let cases = v["cases"].as_array().unwrap();
    let stiff: Vec<_> = cases
        .iter()
        .filter(|c| c["name"] == "stiffness +90%")
        .collect();
    assert_eq!(stiff.len(), 2, "{stdout}");
    for c in &stiff {
        assert_diverged_case(
            c,
            &["rms_passive_mps2", "rms_active_mps2", "rms_improvement"],
        );
        assert_eq!(c["stable"], false, "{c}");
        assert_eq!(c["pass"], false, "{c}");
    }
    // Cases that did not diverge keep their shape: numbers, and no status.
    for c in cases.iter().filter(|c| c["status"].is_null()) {
        assert!(
            c.get("status").is_none() && c.get("divergence").is_none(),
            "{c}"
        );
        assert!(c["rms_passive_mps2"].is_f64(), "{c}");
    }
    assert!(
        stderr.contains("sweep: FAILED") && stderr.contains("stiffness +90%"),
        "{stderr}"
    );

    let out = rt(&["sweep", p]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("DIVERGED"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}
