//! `rt-runner info LOG.mcap [--json]` (issue 24 item 8) on a real run log, checked
//! against the Python `mcap` package's own reading of the same file, and on a log with
//! extra metadata (tags), which it prints whatever their keys.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use rt_runner::log::mcap::{LoggerOptions, McapLogger};
use rt_runner::log::record::LogMessage;
use rt_runner::testing::synthetic_cycle;

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-info-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn info(log: &Path, json: bool) -> (Option<i32>, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rt-runner"));
    c.arg("info").arg(log);
    if json {
        c.arg("--json");
    }
    let out = c.output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Message counts per topic as the Python `mcap` package reads them (None if it is not
/// installed: scripts/install-test-deps.sh installs it).
fn python_counts(log: &Path) -> Option<BTreeMap<String, u64>> {
    let script = r#"
import json, sys
from mcap.reader import make_reader
counts = {}
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    for schema, channel, message in r.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
print(json.dumps(counts))
"#;
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(log)
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "python mcap unavailable: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

#[test]
fn info_shows_a_real_runs_channels_counts_metadata_and_end_reason() {
    let dir = workdir("real");
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/paper-40kmh.toml");
    let log = dir.join("run.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(["run", cfg.to_str().unwrap(), "--duration", "0.3", "--log"])
        .arg(&log)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let (code, json, err) = info(&log, true);
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["complete"], true);
    assert_eq!(v["end_reason"], "completed");
    assert_eq!(v["trips"], serde_json::json!([]));
    assert_eq!(v["dropped"], 0);
    assert_eq!(v["bytes"], std::fs::metadata(&log).unwrap().len());
    let cycles = v["cycles"].as_u64().unwrap();
    assert!((300..400).contains(&cycles), "{cycles}");
    assert_eq!(v["expected_cycles"], 300, "the --duration the run had");
    // From the first to the last message's log time, one period per cycle (paced at
    // 1 kHz; an overrun on a loaded machine only lengthens it).
    let d = v["duration_s"].as_f64().unwrap();
    assert!(
        d >= (cycles - 1) as f64 * 1e-3 && d < cycles as f64 * 1e-3 + 0.1,
        "{d}"
    );
    let counts: BTreeMap<String, u64> = v["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap().to_string(),
                c["messages"].as_u64().unwrap(),
            )
        })
        .collect();
    for topic in [
        "/plant/state",
        "/road/input",
        "/controller",
        "/actuator",
        "/timing",
    ] {
        assert_eq!(counts[topic], cycles, "{topic}");
    }
    assert_eq!(counts["/summary"], 1);
    if let Some(py) = python_counts(&log) {
        for (topic, n) in &py {
            assert_eq!(
                counts.get(topic),
                Some(n),
                "{topic}: python mcap counts {n}"
            );
        }
        let ours: u64 = counts.values().sum();
        assert_eq!(ours, py.values().sum::<u64>(), "every message counted once");
    }
    let md = &v["metadata"]["halfcar-hil"];
    assert_eq!(md["cycles_written"], cycles.to_string());
    let names: Vec<&str> = v["attachments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["config.toml", "resolved.toml"], "{names:?}");
    let (start, end) = (
        v["start_time_ns"].as_u64().unwrap(),
        v["end_time_ns"].as_u64().unwrap(),
    );
    assert!(
        end > start && (end - start) as f64 * 1e-9 < d + 0.5,
        "{start} {end}"
    );

    let (code, text, err) = info(&log, false);
    assert_eq!(code, Some(0), "{err}");
    for want in [
        "file:       complete file: ",
        "end reason: completed",
        "trips:      none",
        "/plant/state",
        &format!("cycles:     {cycles} (configured: 300)"),
        "metadata halfcar-hil:",
        "resolved.toml",
    ] {
        assert!(text.contains(want), "{want:?} not in\n{text}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn info_prints_every_metadata_key_and_the_trips_of_the_summary() {
    let dir = workdir("tags");
    let log = dir.join("tagged.mcap");
    let logger = McapLogger::start(LoggerOptions {
        config_toml: "[run]\nduration_s = 0.05\nperiod_us = 1000\n".into(),
        ..LoggerOptions::new(&log)
    })
    .unwrap();
    let sink = logger.sink();
    for i in 0..50 {
        assert!(sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, 1_000_000 * (i + 1)))));
    }
    // What `run` hands the logger (RunReport::to_json); the logger puts it under `run`.
    let summary = serde_json::json!({
        "end_reason": "fault",
        "trips": [{ "kind": "following_error", "cycle": 42 }],
    });
    let metadata = BTreeMap::from([
        ("tag.operator".to_string(), "alice".to_string()),
        ("tag.specimen".to_string(), "damper #7".to_string()),
    ]);
    logger.finish(summary, metadata).unwrap();
    let (code, text, err) = info(&log, false);
    assert_eq!(code, Some(0), "{err}");
    for want in [
        "tag.operator = alice",
        "tag.specimen = damper #7",
        "end reason: fault",
        "following_error",
        "cycles:     50 (configured: 50)",
    ] {
        assert!(text.contains(want), "{want:?} not in\n{text}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
