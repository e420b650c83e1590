//! Long runs split into a set of files (`run --split-duration`, `--split-size`; issue 24,
//! item 7): each file finalised and readable on its own by the Python and TypeScript
//! readers, together holding every cycle exactly once.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use rt_runner::log::split::{member_path, read_metadata, set_of};

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-split-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn run(log: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .arg("run")
        .arg(repo("bench-configs/paper-40kmh.toml"))
        .arg("--json")
        .arg("--log")
        .arg(log)
        .args(extra)
        .output()
        .unwrap()
}

/// The `cycle` of every `/plant/state` message, and the `log_time`s, in file order.
fn cycles_of(path: &Path) -> (Vec<u64>, Vec<u64>) {
    let bytes = std::fs::read(path).unwrap();
    let (mut cycles, mut times) = (Vec::new(), Vec::new());
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/plant/state" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            cycles.push(v["cycle"].as_u64().unwrap());
            times.push(m.log_time);
        }
    }
    (cycles, times)
}

/// tests/python/check_mcap.py passes on the file.
fn python_reads(path: &Path) {
    let out = Command::new("python3")
        .arg(repo("tests/python/check_mcap.py"))
        .arg(path)
        .output()
        .expect("python3 is needed for the MCAP checks");
    assert!(
        out.status.success(),
        "check_mcap.py {}:\n{}{}",
        path.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The TypeScript `@mcap/core` reader (tests/ts) reads the file completely through its
/// index and counts `cycles` on `/plant/state`. Required, as for the other MCAP tests:
/// `scripts/install-test-deps.sh` installs node and tests/ts/node_modules.
fn typescript_reads(path: &Path, cycles: usize) {
    let ts = repo("tests/ts");
    assert!(
        ts.join("node_modules/@mcap/core").is_dir(),
        "tests/ts/node_modules is missing: run scripts/install-test-deps.sh (or `npm ci` in tests/ts)"
    );
    let out = Command::new("node")
        .arg(ts.join("count-topics.mjs"))
        .arg(path)
        .output()
        .expect("node is needed for the TypeScript MCAP reader");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "count-topics.mjs {}: {text}",
        path.display()
    );
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["complete"], true, "{}: {text}", path.display());
    assert_eq!(v["reader"], "indexed", "{}: {text}", path.display());
    assert_eq!(
        v["counts"]["/plant/state"],
        cycles as u64,
        "{}: {text}",
        path.display()
    );
}

/// Checks a finished set: every member finalised (no `.partial`), readable by both
/// readers, the cycles contiguous across members with none twice, `log_time` increasing
/// across the set, `/summary` only in the last member. Returns the members' sizes.
fn check_set(base: &Path, expect_files: Option<usize>, every_cycles: Option<usize>) -> Vec<u64> {
    let set = set_of(&member_path(base, 0)).unwrap();
    if let Some(n) = expect_files {
        assert_eq!(set.len(), n, "{set:?}");
    }
    assert!(!base.exists(), "the base name itself is never written");
    let mut all_cycles = Vec::new();
    let mut last_time = 0;
    let mut sizes = Vec::new();
    let mut first_times = Vec::new();
    for (i, member) in set.iter().enumerate() {
        assert_eq!(member, &member_path(base, i));
        assert!(!rt_runner::log::mcap::partial_path(member).exists());
        assert_eq!(set_of(member).unwrap(), set, "the set from member {i}");
        let md = read_metadata(member).unwrap();
        assert_eq!(md["split.index"], i.to_string());
        assert_eq!(md.contains_key("split.files"), i + 1 == set.len());
        assert!(
            md.contains_key("git_commit"),
            "member {i} has the run's provenance"
        );
        let (cycles, times) = cycles_of(member);
        assert!(!cycles.is_empty(), "member {i} is empty");
        if let Some(every) = every_cycles {
            // Cut by plant time: every member but the first and the last holds exactly the
            // duration's cycles; the first also the start-up cycles before plant time
            // runs (connecting, armed: well under a second), the last the rest of the run
            // and its final ramp.
            if i == 0 && set.len() > 1 {
                assert!(
                    (every..every + 1000).contains(&cycles.len()),
                    "member 0: {} cycles",
                    cycles.len()
                );
            } else if i + 1 < set.len() {
                assert_eq!(cycles.len(), every, "member {i}");
            } else {
                assert!(
                    cycles.len() >= every,
                    "the last member {i} holds the last {every} cycles and the ramp: {}",
                    cycles.len()
                );
            }
            if i > 0 {
                assert!(times[0] > first_times[i - 1], "member {i} opened early");
            }
        }
        first_times.push(times[0]);
        assert_eq!(md["cycles_written"], cycles.len().to_string());
        assert!(
            times[0] > last_time,
            "member {i} starts after the previous one ended"
        );
        last_time = *times.last().unwrap();
        python_reads(member);
        typescript_reads(member, cycles.len());
        all_cycles.extend(cycles);
        sizes.push(std::fs::metadata(member).unwrap().len());
    }
    let first = all_cycles[0];
    let expect: Vec<u64> = (first..first + all_cycles.len() as u64).collect();
    assert_eq!(
        all_cycles, expect,
        "cycles contiguous across the set, none twice"
    );
    sizes
}

#[test]
fn a_30_s_run_split_every_10_s_gives_3_finalised_files_holding_every_cycle_once() {
    let dir = workdir("duration");
    let base = dir.join("run.mcap");
    // Members are cut by plant time, and the final ramp stays in the last one: exactly
    // 3 files, the first two of exactly 10 000 cycles (1 ms period).
    let out = run(&base, &["--duration", "30s", "--split-duration", "10s"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    check_set(&base, Some(3), Some(10_000));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cycles = report["cycles"]
        .as_u64()
        .or(report["run"]["cycles"].as_u64());
    if let Some(cycles) = cycles {
        let total: usize = (0..3)
            .map(|i| cycles_of(&member_path(&base, i)).0.len())
            .sum();
        assert_eq!(
            total as u64, cycles,
            "the set holds every cycle the run reports"
        );
    }

    // The whole set is refused for a second run without --overwrite, naming a member.
    std::fs::remove_file(member_path(&base, 0)).unwrap();
    let again = run(&base, &["--duration", "1s", "--split-duration", "10s"]);
    assert_eq!(again.status.code(), Some(2));
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(
        err.contains("run_001.mcap") && err.contains("already exists"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn split_size_gives_files_under_the_size_plus_one_chunk() {
    let dir = workdir("size");
    let base = dir.join("run.mcap");
    let size: u64 = 64 * 1024;
    let out = run(&base, &["--duration", "6s", "--split-size", "64KiB"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sizes = check_set(&base, None, None);
    assert!(sizes.len() >= 2, "{sizes:?}");
    for (i, member) in set_of(&member_path(&base, 0)).unwrap().iter().enumerate() {
        let bytes = std::fs::read(member).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        // The data section: up to the end of the last chunk and its message indexes.
        let chunk_end = |c: &mcap::records::ChunkIndex| {
            c.chunk_start_offset + c.chunk_length + c.message_index_length
        };
        let data_end = summary.chunk_indexes.iter().map(chunk_end).max().unwrap();
        let biggest = summary
            .chunk_indexes
            .iter()
            .map(|c| c.chunk_length + c.message_index_length)
            .max()
            .unwrap();
        assert!(
            data_end <= size + biggest,
            "member {i}: data ends at {data_end} B, over {size} B + one chunk ({biggest} B)"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_split_values_are_refused_with_exit_2_naming_the_flag() {
    let dir = workdir("bad");
    let base = dir.join("run.mcap");
    for (flag, value) in [
        ("--split-duration", "0"),
        ("--split-duration", "500ms"),
        ("--split-size", "1"),
        ("--split-size", "12XB"),
    ] {
        let out = run(&base, &["--duration", "1s", flag, value]);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(flag) && err.contains(value),
            "{flag} {value}: {err}"
        );
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            0,
            "nothing written"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
