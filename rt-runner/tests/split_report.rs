//! `report` and `info` on a split set (`run --split-duration`; issue 24, item 7): given
//! any member or the set's base path they read the whole set in order as one run, `info`
//! lists the members with their cycle ranges, and a missing member is refused naming it.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::path::{Path, PathBuf};
use std::process::Command;

use rt_runner::log::split::member_path;

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "halfcar-split-report-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// Runs `rt-runner ARGS`: (exit code, stdout, stderr).
fn rt(args: &[&std::ffi::OsStr]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `/plant/state` messages in one file, counted by the mcap crate (not our reader).
fn plant_messages(path: &Path) -> usize {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .filter(|m| m.as_ref().unwrap().channel.topic == "/plant/state")
        .count()
}

/// A ~3 s run split every second: its base path, its members and the summary's cycles.
fn split_run(dir: &Path) -> (PathBuf, Vec<PathBuf>, u64) {
    let base = dir.join("run.mcap");
    let (code, stdout, stderr) = rt(&[
        "run".as_ref(),
        repo("bench-configs/paper-40kmh.toml").as_os_str(),
        "--json".as_ref(),
        "--log".as_ref(),
        base.as_os_str(),
        "--duration".as_ref(),
        "3s".as_ref(),
        "--split-duration".as_ref(),
        "1s".as_ref(),
    ]);
    assert_eq!(code, Some(0), "run: {stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let cycles = summary["cycles"]
        .as_u64()
        .or(summary["run"]["cycles"].as_u64())
        .unwrap_or_else(|| panic!("no cycle count in the run's summary: {stdout}"));
    let members: Vec<PathBuf> = (0..)
        .map(|i| member_path(&base, i))
        .take_while(|p| p.is_file())
        .collect();
    assert!(
        members.len() >= 3,
        "a 3 s run split every 1 s gives at least 3 files: {members:?}"
    );
    (base, members, cycles)
}

#[test]
fn report_and_info_read_the_whole_set_from_any_member_and_refuse_a_missing_one() {
    let dir = workdir("set");
    let (base, members, run_cycles) = split_run(&dir);
    let per_member: Vec<usize> = members.iter().map(|m| plant_messages(m)).collect();
    let total: usize = per_member.iter().sum();
    assert_eq!(
        total as u64, run_cycles,
        "the members together hold the run's cycles"
    );

    // info --json, from the middle member and from the base path: the whole run.
    for from in [&members[1], &base] {
        let (code, stdout, stderr) = rt(&["info".as_ref(), from.as_os_str(), "--json".as_ref()]);
        assert_eq!(code, Some(0), "info {}: {stderr}", from.display());
        let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(v["cycles"].as_u64(), Some(run_cycles), "{}", from.display());
        let listed = v["split"]["members"].as_array().expect("split.members");
        assert_eq!(listed.len(), members.len());
        let mut next = 0usize;
        for ((m, path), cycles) in listed.iter().zip(&members).zip(&per_member) {
            assert_eq!(m["path"].as_str(), Some(path.to_str().unwrap()));
            assert_eq!(m["cycles"].as_u64(), Some(*cycles as u64));
            assert_eq!(m["first_cycle"].as_u64(), Some(next as u64));
            next += cycles;
            assert_eq!(m["last_cycle"].as_u64(), Some(next as u64 - 1));
        }
        assert_eq!(
            v["end_reason"].as_str(),
            Some("completed"),
            "the summary is the last member's"
        );
    }
    // The text lists every member.
    let (code, text, stderr) = rt(&["info".as_ref(), members[0].as_os_str()]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        text.contains(&format!("split set:  {} files", members.len())),
        "{text}"
    );
    for m in &members {
        let name = m.file_name().unwrap().to_str().unwrap();
        assert!(text.contains(name), "info lists {name}:\n{text}");
    }

    // report on the first member: one run, every figure written.
    let out = dir.join("report");
    let (code, stdout, stderr) = rt(&[
        "report".as_ref(),
        members[0].as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, Some(0), "report: {stderr}");
    assert!(
        stdout.contains(&format!("split set of {} files", members.len())),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!("{run_cycles} cycles")),
        "the report covers every cycle of the run: {stdout}"
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let svgs = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "svg"))
        .count();
    assert!(svgs >= 4 && html.contains("<svg"), "{svgs} figures");

    // The middle member gone: exit 2 naming it, from any member and for both commands.
    std::fs::remove_file(&members[1]).unwrap();
    let missing = members[1].file_name().unwrap().to_str().unwrap();
    for cmd in ["info", "report"] {
        for from in [&members[0], &members[2]] {
            let (code, _, stderr) = rt(&[
                cmd.as_ref(),
                from.as_os_str(),
                "--out".as_ref(),
                dir.join("again").as_os_str(),
            ]
            .into_iter()
            .take(if cmd == "info" { 2 } else { 4 })
            .collect::<Vec<_>>());
            assert_eq!(code, Some(2), "{cmd} {}: {stderr}", from.display());
            assert!(
                stderr.contains(missing) && stderr.contains("missing"),
                "{cmd} names the missing member: {stderr}"
            );
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
