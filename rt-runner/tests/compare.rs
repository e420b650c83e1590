//! `rt-runner compare` end to end (docs/stimulus.md, "compare"): the paper's skyhook-PID
//! (bench-configs/paper-40kmh.toml) against the main job (bench-configs/pothole-40kmh.toml)
//! is a regression, exit 1, with a JUnit failure naming the metric; a run against itself
//! (its --json against its own MCAP log) passes, exit 0; bad input is exit 2 naming the
//! file and the key.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn workdir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-compare-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(p)
}

fn rt_runner(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs `config` for 4 s (past the pothole at 2.1 s): writes NAME.json and NAME.mcap.
fn run(dir: &Path, config: &str, name: &str) -> (PathBuf, PathBuf) {
    let (json, log) = (
        dir.join(format!("{name}.json")),
        dir.join(format!("{name}.mcap")),
    );
    let out = rt_runner(&[
        "run".as_ref(),
        repo(config).as_os_str(),
        "--duration".as_ref(),
        "4".as_ref(),
        "--policy".as_ref(),
        "other".as_ref(),
        "--json".as_ref(),
        "--log".as_ref(),
        log.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{config}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::write(&json, &out.stdout).unwrap();
    (json, log)
}

fn compare(base: &Path, new: &Path, tol: &Path, extra: &[&std::ffi::OsStr]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "compare".as_ref(),
        base.as_os_str(),
        new.as_os_str(),
        "--tol".as_ref(),
        tol.as_os_str(),
    ];
    args.extend_from_slice(extra);
    rt_runner(&args)
}

#[test]
fn the_papers_pid_against_the_main_job_regresses_and_a_run_against_itself_passes() {
    let dir = workdir();
    let tol = repo("bench-configs/compare-tol.toml");
    let (main_json, main_log) = run(&dir, "bench-configs/pothole-40kmh.toml", "main");
    let (pid_json, _) = run(&dir, "bench-configs/paper-40kmh.toml", "pid");

    // The regression: the PID's RMS body acceleration is well above the LQR's.
    let junit = dir.join("junit.xml");
    let out = compare(
        &main_log,
        &pid_json,
        &tol,
        &["--junit".as_ref(), junit.as_os_str()],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout
        .lines()
        .find(|l| l.split_whitespace().nth(1) == Some("metrics.rms_acc_mps2"))
        .unwrap_or_else(|| panic!("no row for the metric: {stdout}"));
    assert!(line.starts_with("REGRESSED"), "{line}");
    assert!(stdout.trim_end().ends_with("FAIL"), "{stdout}");
    let xml = std::fs::read_to_string(&junit).unwrap();
    let case = xml
        .split("<testcase ")
        .find(|c| c.contains(r#"name="metrics.rms_acc_mps2""#))
        .unwrap_or_else(|| panic!("no test case for the metric: {xml}"));
    assert!(
        case.contains("<failure message=\"metrics.rms_acc_mps2: "),
        "{case}"
    );
    // The values in the message are the runs' own, read from their JSON here.
    let read = |p: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
    };
    let (b, n) = (
        read(&main_json)["metrics"]["rms_acc_mps2"]
            .as_f64()
            .unwrap(),
        read(&pid_json)["metrics"]["rms_acc_mps2"].as_f64().unwrap(),
    );
    assert!(n > 1.05 * b, "the deliberate regression is one: {b} → {n}");
    assert!(case.contains(&format!("{b:.6} → {n:.6}")), "{case}");
    // A comfort metric that improved is not a failure: only regressions fail.
    let failures = xml.matches("<failure").count();
    assert_eq!(
        xml.lines().next_back().map(str::trim),
        Some("</testsuites>")
    );
    assert!(xml.contains(&format!(r#"failures="{failures}""#)));

    // Against itself (the JSON it printed against the summary in its log): exit 0.
    let out = compare(&main_json, &main_log, &tol, &["--json".as_ref()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["pass"], true);
    assert_eq!(v["regressed"], 0);
    assert!(v["metrics"].as_u64().unwrap() > 50, "{v}");

    // Bad input: exit 2 naming the file (and the key).
    let bad_tol = dir.join("bad-tol.toml");
    std::fs::write(
        &bad_tol,
        "[[metric]]\npath = \"metrics.rms_acc_mps2\"\nrel = -0.1\n",
    )
    .unwrap();
    let out = compare(&main_json, &pid_json, &bad_tol, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("bad-tol.toml") && err.contains("metric[0].rel"),
        "{err}"
    );
    let not_json = dir.join("notes.txt");
    std::fs::write(&not_json, "hello").unwrap();
    let out = compare(&not_json, &pid_json, &tol, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("BASE") && err.contains("notes.txt"), "{err}");
    // --junit onto an input is refused before anything is written.
    let out = compare(
        &main_json,
        &pid_json,
        &tol,
        &["--junit".as_ref(), pid_json.as_os_str()],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        read(&pid_json)["metrics"].is_object(),
        "the input is intact"
    );
}
