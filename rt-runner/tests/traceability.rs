//! Where a log came from (issue 24, item 6): `--version` names the build's commit, the log's
//! metadata carries the commit, the config's SHA-256, the host, the kernel and the scheduling
//! obtained, and `--tag key=value` round-trips while bad tags are refused before anything runs.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn runner(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(args)
        .output()
        .unwrap()
}

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-trace-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/paper-40kmh.toml")
}

/// A command's trimmed stdout, or `None` if it cannot run or fails.
fn stdout_of(cmd: &mut Command) -> Option<String> {
    let out = cmd.output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

/// The commit `--version` names: 40 hex digits or `unknown`.
fn version_commit() -> String {
    let out = runner(&["--version"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let rest = text
        .strip_prefix(&format!("rt-runner {} (commit ", env!("CARGO_PKG_VERSION")))
        .unwrap_or_else(|| panic!("unexpected --version: {text}"));
    let (commit, tail) = rest.split_once(", dirty ").expect("the tree state");
    assert!(
        commit == "unknown"
            || (commit.len() == 40 && commit.bytes().all(|b| b.is_ascii_hexdigit())),
        "commit {commit:?} in {text}"
    );
    assert!(
        ["true)\n", "false)\n", "unknown)\n"].contains(&tail),
        "dirty state {tail:?} in {text}"
    );
    commit.to_owned()
}

#[test]
fn version_names_the_build_s_commit() {
    let commit = version_commit();
    // Built from this checkout: the commit is its HEAD (build.rs reruns when HEAD moves).
    let head = stdout_of(
        Command::new("git")
            .args(["rev-parse", "HEAD"])
            .current_dir(env!("CARGO_MANIFEST_DIR")),
    );
    if let Some(head) = head {
        assert_eq!(
            commit, head,
            "--version's commit is not this checkout's HEAD"
        );
    }
}

fn metadata(path: &Path) -> BTreeMap<String, String> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let md = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(md.name, "halfcar-hil");
    md.metadata
}

#[test]
fn the_log_s_metadata_names_the_build_config_host_kernel_scheduling_and_tags() {
    let dir = workdir("meta");
    let log = dir.join("run.mcap");
    let out = runner(&[
        "run",
        config().to_str().unwrap(),
        "--duration",
        "0.5",
        "--json",
        "--log",
        log.to_str().unwrap(),
        "--tag",
        "operator=J. Doe",
        "--tag",
        "specimen=S-04",
        "--tag",
        "test-id=T-17=rev.b",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let md = metadata(&log);

    assert_eq!(md["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(md["git_commit"], version_commit());
    assert!(["true", "false", "unknown"].contains(&md["git_dirty"].as_str()));
    // The config's hash, computed here with coreutils rather than the runner's code.
    let sha = stdout_of(Command::new("sha256sum").arg(config())).expect("sha256sum");
    assert_eq!(md["config_sha256"], sha.split_whitespace().next().unwrap());
    let uname = |flag| stdout_of(Command::new("uname").arg(flag)).expect("uname");
    assert_eq!(md["host"], uname("-n"));
    assert_eq!(md["kernel"], uname("-r"));
    assert_eq!(md["kernel_version"], uname("-v"));
    assert_eq!(md["machine"], uname("-m"));

    // The scheduling obtained: the same as the line the run printed.
    assert!(
        stderr.contains(&format!("policy: {} (requested ", md["sched.policy"])),
        "sched.policy {} vs {stderr}",
        md["sched.policy"]
    );
    let realtime = md["sched.realtime"] == "true";
    assert_eq!(
        realtime,
        md["sched.policy"].starts_with("SCHED_FIFO")
            || md["sched.policy"].starts_with("SCHED_DEADLINE")
            || md["sched.policy"].starts_with("SCHED_RR")
    );
    let priority: i32 = md["sched.priority"].parse().unwrap();
    assert_eq!(
        priority > 0,
        md["sched.policy"].starts_with("SCHED_FIFO") || md["sched.policy"].starts_with("SCHED_RR")
    );
    let locked = &md["sched.memory_locked"];
    assert!(locked == "true" || locked.starts_with("false"), "{locked}");
    assert_eq!(
        locked == "true",
        stderr.contains("; memory locked"),
        "{locked} vs {stderr}"
    );
    let affinity = &md["sched.affinity"];
    assert!(
        stderr.contains(&format!("affinity CPUs {affinity}")),
        "sched.affinity {affinity} vs {stderr}"
    );

    assert_eq!(md["tag.operator"], "J. Doe");
    assert_eq!(md["tag.specimen"], "S-04");
    assert_eq!(md["tag.test-id"], "T-17=rev.b");
    assert_eq!(md.keys().filter(|k| k.starts_with("tag.")).count(), 3);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_tags_are_refused_naming_the_tag_and_nothing_runs() {
    let dir = workdir("badtags");
    let log = dir.join("never.mcap");
    let many: Vec<String> = (0..33).map(|i| format!("k{i}=v")).collect();
    let long_value = format!("note={}", "x".repeat(257));
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["operator"], "`--tag operator`: expected KEY=VALUE"),
        (
            vec!["9lives=x"],
            "`--tag 9lives=x`: the key `9lives` must be a letter",
        ),
        (vec!["op er=x"], "`--tag op er=x`: the key `op er`"),
        (
            vec!["operator="],
            "`--tag operator=`: the value must be 1 to 256 bytes",
        ),
        (
            vec![long_value.as_str()],
            "the value must be 1 to 256 bytes, not 257",
        ),
        (vec!["note=a\u{7}b"], "must not contain control characters"),
        (
            vec!["operator=a", "specimen=b", "operator=c"],
            "`--tag operator=…` is given twice",
        ),
        (
            many.iter().map(String::as_str).collect(),
            "33 `--tag`s given: at most 32",
        ),
    ];
    for (tags, expected) in cases {
        let mut args = vec![
            "run".to_owned(),
            config().to_str().unwrap().to_owned(),
            "--duration".into(),
            "0.2".into(),
            "--log".into(),
            log.to_str().unwrap().to_owned(),
        ];
        for t in &tags {
            args.push("--tag".into());
            args.push((*t).to_owned());
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = runner(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{tags:?}: {stderr}");
        assert!(
            stderr.contains(expected),
            "{tags:?}: want {expected:?} in {stderr}"
        );
        assert!(!log.exists(), "{tags:?}: a refused run wrote a log");
    }
    std::fs::remove_dir_all(&dir).ok();
}
