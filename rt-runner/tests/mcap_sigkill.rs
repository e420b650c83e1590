//! A logger killed with SIGKILL leaves a file whose flushed part is fully readable, and
//! loses at most one flush interval of records (plus scheduling slack).
//!
//! The test re-executes its own binary as the writer (`HALFCAR_SIGKILL_CHILD=1`, running only
//! this test), kills it after ~2.5 s of 1 kHz logging, and checks the file both with the Rust
//! `mcap` crate and with `tests/python/check_mcap.py --truncated`. Python with `mcap` and
//! `jsonschema` is required: a missing package fails the test rather than skipping it.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rt_runner::log::mcap::{LoggerOptions, McapLogger, TOPIC_PLANT_STATE};
use rt_runner::log::record::{LogMessage, RawCanRecord};
use rt_runner::testing::synthetic_cycle;

const CHILD_ENV: &str = "HALFCAR_SIGKILL_CHILD";
const PATH_ENV: &str = "HALFCAR_SIGKILL_PATH";
/// The child's flush interval, ms (default 1000, the logger's maximum).
const FLUSH_ENV: &str = "HALFCAR_SIGKILL_FLUSH_MS";
/// Printed by the child after every push: `PUSHED <cycle>`.
const PUSHED: &str = "PUSHED ";
const BOUND_TEST_NAME: &str = "sigkill_loses_at_most_one_flush_interval";
const READY: &str = "HALFCAR_SIGKILL_CHILD_READY";
const TEST_NAME: &str = "sigkilled_logger_leaves_a_readable_file";
const PIP_LINE: &str = "pip install mcap==1.6.0 jsonschema==4.26.0";
/// At 1 kHz for ~2.5 s with a 1 s flush interval, at least the first two flushes survive.
const MIN_RECOVERED_CYCLES: u64 = 1_000;

#[test]
fn sigkilled_logger_leaves_a_readable_file() {
    if std::env::var_os(CHILD_ENV).is_some() {
        run_child(Path::new(
            &std::env::var_os(PATH_ENV).expect("child needs a path"),
        ));
    }
    let python = std::env::var("HALFCAR_PYTHON").unwrap_or_else(|_| "python3".into());
    require_python_packages(&python);

    let path = std::env::temp_dir().join(format!("halfcar-sigkill-{}.mcap", std::process::id()));
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", TEST_NAME, "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, "1")
        .env(PATH_ENV, &path)
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn the writer child");
    let stdout = BufReader::new(child.stdout.take().unwrap());
    let mut ready = false;
    for line in stdout.lines() {
        if line.expect("read child stdout").contains(READY) {
            ready = true;
            break;
        }
    }
    assert!(
        ready,
        "writer child exited before logging: {:?}",
        child.wait()
    );
    std::thread::sleep(Duration::from_millis(2_500));
    child.kill().expect("SIGKILL the writer"); // std's kill() is SIGKILL on Unix
    let status = child.wait().unwrap();
    assert!(
        !status.success(),
        "child should have died by the signal: {status}"
    );

    let rust_cycles = count_readable_cycles(&path);
    assert!(
        rust_cycles >= MIN_RECOVERED_CYCLES,
        "Rust mcap reader recovered only {rust_cycles} cycles"
    );

    let checker = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_mcap.py");
    let output = Command::new(&python)
        .arg(&checker)
        .arg(&path)
        .args(["--truncated", "--max-dropped", "0", "--min-cycles"])
        .arg(MIN_RECOVERED_CYCLES.to_string())
        .output()
        .expect("run check_mcap.py");
    let report = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "check_mcap.py --truncated failed ({}):\n{report}{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        report.contains(&format!("cycles {rust_cycles},")),
        "Python and Rust readers disagree (Rust read {rust_cycles} cycles):\n{report}"
    );
    std::fs::remove_file(&path).ok();
}

/// Fails the test (does not skip it) when the checker cannot run.
fn require_python_packages(python: &str) {
    let probe = Command::new(python)
        .args(["-c", "import mcap, jsonschema"])
        .output();
    match probe {
        Ok(out) if out.status.success() => {}
        Ok(out) => panic!(
            "{python} lacks the packages check_mcap.py needs; run `{PIP_LINE}`:\n{}",
            String::from_utf8_lossy(&out.stderr)
        ),
        Err(e) => panic!("cannot run `{python}` ({e}); install Python 3 and run `{PIP_LINE}`"),
    }
}

/// Cycles readable on `/plant/state` before the first unreadable record (the unfinished chunk).
fn count_readable_cycles(path: &PathBuf) -> u64 {
    let bytes = std::fs::read(path).expect("read the killed writer's file");
    let mut cycles = 0;
    for msg in mcap::MessageStream::new(&bytes).expect("file starts with MCAP magic") {
        match msg {
            Ok(m) if m.channel.topic == TOPIC_PLANT_STATE => cycles += 1,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    cycles
}

/// The writer: logs at 1 kHz until killed. Never finishes the file.
fn run_child(path: &Path) -> ! {
    let flush_ms: u64 = std::env::var(FLUSH_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000);
    let report = std::env::var_os(FLUSH_ENV).is_some();
    let logger = McapLogger::start(LoggerOptions {
        config_toml: "[sigkill]\n".into(),
        flush_interval: Duration::from_millis(flush_ms),
        ..LoggerOptions::new(path)
    })
    .expect("child: start logger");
    let sink = logger.sink();
    println!("{READY}");
    let start = Instant::now();
    for cycle in 0.. {
        let deadline = start + Duration::from_millis(cycle);
        if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let t = 1_000_000_000 + cycle * 1_000_000;
        sink.push(LogMessage::Cycle(synthetic_cycle(cycle, t)));
        if report {
            println!("{PUSHED}{cycle}");
        }
        if cycle.is_multiple_of(50) {
            sink.push(LogMessage::CanFrame(RawCanRecord {
                t_mono_ns: t,
                id: 0x200,
                dlc: 2,
                data: [0xAB, 0xCD, 0, 0, 0, 0, 0, 0],
                tx: false,
            }));
        }
        // An orphaned child must not log forever if the parent died.
        if start.elapsed() > Duration::from_secs(30) {
            std::process::abort();
        }
    }
    unreachable!()
}

/// With `log.flush_interval_ms = 100` (the default of `rt-runner run`), a SIGKILL loses at
/// most about 100 cycles at 1 kHz: what was pushed since the last closed chunk. The
/// documented bound is the flush interval plus a few ms; the test allows another 100 ms
/// for a loaded CI machine descheduling the logger thread.
#[test]
fn sigkill_loses_at_most_one_flush_interval() {
    if std::env::var_os(CHILD_ENV).is_some() {
        run_child(Path::new(
            &std::env::var_os(PATH_ENV).expect("child needs a path"),
        ));
    }
    const FLUSH_MS: u64 = 100;
    let path =
        std::env::temp_dir().join(format!("halfcar-sigkill-bound-{}.mcap", std::process::id()));
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            BOUND_TEST_NAME,
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, "1")
        .env(PATH_ENV, &path)
        .env(FLUSH_ENV, FLUSH_MS.to_string())
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn the writer child");
    let stdout = BufReader::new(child.stdout.take().unwrap());
    let last = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(u64::MAX));
    let seen = last.clone();
    let reader = std::thread::spawn(move || {
        for line in stdout.lines() {
            let Ok(line) = line else { break };
            if let Some(n) = line
                .strip_prefix(PUSHED)
                .and_then(|n| n.trim().parse().ok())
            {
                seen.store(n, std::sync::atomic::Ordering::Relaxed);
            }
        }
    });
    let t0 = Instant::now();
    while last.load(std::sync::atomic::Ordering::Relaxed) == u64::MAX {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the child never logged"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    // Kill at a point unrelated to the flush phase.
    std::thread::sleep(Duration::from_millis(1_537));
    let pushed = last.load(std::sync::atomic::Ordering::Relaxed) + 1;
    child.kill().expect("SIGKILL the writer");
    let _ = child.wait();
    let _ = reader.join();
    let recovered = count_readable_cycles(&path);
    let lost = pushed.saturating_sub(recovered);
    eprintln!("pushed {pushed}, recovered {recovered}, lost {lost} cycles (flush {FLUSH_MS} ms)");
    assert!(recovered > 1_000, "recovered only {recovered}");
    assert!(
        lost <= FLUSH_MS + 100,
        "a SIGKILL lost {lost} cycles at 1 kHz with a {FLUSH_MS} ms flush interval"
    );
    std::fs::remove_file(&path).ok();
}
