//! Bad configs are refused before anything runs: exit code 2 and an error naming the key
//! and what was expected. The corpus is `tests/data/bad-configs/*.toml`; each file's first
//! line is `# expect: <text the error must contain>`.

use std::path::{Path, PathBuf};
use std::process::Command;

fn corpus() -> Vec<(PathBuf, String)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/bad-configs");
    let mut out = Vec::new();
    for entry in
        std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("cannot read {}: {e}", dir.display()))
    {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(&path).unwrap();
            let expect = text
                .lines()
                .next()
                .and_then(|l| l.strip_prefix("# expect: "))
                .unwrap_or_else(|| panic!("{} must start with `# expect: …`", path.display()))
                .to_string();
            out.push((path, expect));
        }
    }
    out.sort();
    assert!(out.len() >= 20, "the corpus shrank to {} files", out.len());
    out
}

fn rt_runner(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(args)
        .output()
        .expect("spawn rt-runner")
}

#[test]
fn every_bad_config_is_refused_with_its_specific_error() {
    let mut failures = Vec::new();
    for (path, expect) in corpus() {
        let p = path.to_str().unwrap();
        // `run` validates everything `matrix` does, plus the run-only keys.
        let out = rt_runner(&["run", p, "--no-log", "--duration", "0.01"]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        let name = path.file_name().unwrap().to_string_lossy();
        if out.status.code() != Some(2) {
            failures.push(format!(
                "{name}: exit {:?}, expected 2; stderr: {stderr}",
                out.status.code()
            ));
        } else if !stderr.contains(&expect) {
            failures.push(format!(
                "{name}: stderr does not contain {expect:?}:\n  {stderr}"
            ));
        } else if !stderr.contains(&*name) {
            failures.push(format!(
                "{name}: the error does not name the file:\n  {stderr}"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} bad configs not refused properly:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn unwritable_log_path_is_refused_before_the_run() {
    let dir = std::env::temp_dir().join(format!("halfcar-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A regular file where a directory is needed: nothing can be created below it.
    let blocker = dir.join("not-a-dir");
    std::fs::write(&blocker, b"x").unwrap();
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/pothole-40kmh.toml");
    let log = blocker.join("run.mcap");
    let out = rt_runner(&[
        "run",
        cfg.to_str().unwrap(),
        "--log",
        log.to_str().unwrap(),
        "--duration",
        "0.05",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    assert!(stderr.contains("log.path"), "{stderr}");
    assert!(
        stdout_is_empty(&out),
        "nothing may run: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    std::fs::remove_dir_all(&dir).ok();
}

fn stdout_is_empty(out: &std::process::Output) -> bool {
    out.stdout.is_empty()
}

#[test]
fn good_configs_in_bench_configs_all_load() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        // compare-tol.toml is not a bench config: `rt-runner compare`'s tolerances.
        if path.extension().is_some_and(|e| e == "toml") && !path.ends_with("compare-tol.toml") {
            rt_runner::config::BenchConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 3);
}
