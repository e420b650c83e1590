//! The live `delay_margin` trip (issue 25 item 4) over the shm rig, which the host can run
//! without vcan: `rt-runner shm-rig --delay-us` answers every command late, the link
//! measures the round trip, and the bench compares the extra loop delay (docs/safety.md,
//! "Loop delay": ⌈(RTT − 1.25 P) / P⌉ cycles) with `safety.delay_margin.share` × the
//! designed loop's delay margin (`rt-runner margins`).
//!
//! The loop runs at 5 ms with the LQR law (its margin is many cycles there). The rig
//! delays only the answers to Force commands, so the bench connects and enables as
//! usual; the first 7 ms answer is still fresh (the shm feedback budget is 4 ms) and
//! measures as one extra cycle = 5 ms. The share is set from the margin the command
//! prints, so the test holds whatever model the design uses: with a limit of half a
//! cycle and the default persistence (0: the first measured one) the 7 ms rig trips
//! `delay_margin` and the ramp follows; a 3 ms rig (in time, inside the one cycle the
//! design assumes) completes under the same limit.
//!
//! Also: the config refusals of `[safety.delay_margin]` name the key.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod shm_common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use shm_common::{
    assert_commands_ramp_to_disabled, bin, mcap_messages, peer_cpu_args, run_json, runner_cpu_args,
    Cfg, Proc, WorkDir,
};

const PERIOD_MS: f64 = 5.0;
/// Attempts before giving up: this VM is shared, and a vCPU stall longer than the
/// feedback timeout is a `feedback_lost` the supervisor handled correctly.
const ATTEMPTS: usize = 3;

/// A 5 ms LQR config on `bench_id` with `[safety.delay_margin] share`.
fn config(dir: &WorkDir, bench_id: &'static str, file: &str, share: Option<f64>) -> PathBuf {
    let mut c = Cfg::new("in-process", "shm", bench_id);
    c.law = "lqr";
    if let Some(share) = share {
        c.extra = format!("\n[safety.delay_margin]\nshare = {share}\n");
    }
    let path = c.write(dir, file);
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("period_us = 1000", "period_us = 5000")
        .replace("duration_s = 4.0", "duration_s = 2.0")
        .replace("answer_budget_us = 700", "answer_budget_us = 4000")
        .replace("feedback_budget_us = 300", "feedback_budget_us = 4000");
    assert!(text.contains("period_us = 5000") && text.contains("feedback_budget_us = 4000"));
    std::fs::write(&path, text).unwrap();
    path
}

/// The designed loop's delay margin, ms, as `rt-runner margins --json` prints it.
fn margin_ms(cfg: &Path) -> f64 {
    let out = Command::new(bin())
        .args(["margins", cfg.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let ms = find_number(&v, "delay_margin_ms").unwrap_or_else(|| panic!("no margin: {v}"));
    assert!(
        ms > 2.0 * PERIOD_MS,
        "the test needs a margin of several cycles: {v}"
    );
    ms
}

/// The first number under `key`, anywhere in `v`.
fn find_number(v: &serde_json::Value, key: &str) -> Option<f64> {
    match v {
        serde_json::Value::Object(m) => m
            .get(key)
            .and_then(serde_json::Value::as_f64)
            .or_else(|| m.values().find_map(|x| find_number(x, key))),
        serde_json::Value::Array(a) => a.iter().find_map(|x| find_number(x, key)),
        _ => None,
    }
}

/// One run against `shm-rig --delay-us delay_us`; `None` after a stall (see ATTEMPTS).
fn run(cfg: &Path, log: &Path, delay_us: u64) -> Option<(i32, serde_json::Value, String)> {
    let delay = delay_us.to_string();
    let mut args = vec!["shm-rig", cfg.to_str().unwrap(), "--delay-us", &delay];
    args.extend(peer_cpu_args());
    let mut rig = Proc::spawn(&args);
    let mut args = vec!["--log", log.to_str().unwrap(), "--overwrite"];
    args.extend(runner_cpu_args());
    let (st, v, err) = run_json(cfg, &args);
    let _ = rig.wait(Duration::from_secs(10));
    let reason = v["end_reason"].as_str().unwrap_or_default().to_string();
    if reason.ends_with("_lost") {
        eprintln!("a stall ended the run ({reason}): {}", v["counters"]);
        return None;
    }
    Some((st.code().unwrap_or(-1), v, err))
}

#[test]
fn a_late_rig_beyond_the_share_trips_delay_margin_and_one_in_time_does_not() {
    let dir = WorkDir::new("delay-margin");
    let probe = config(&dir, "shmtest-dm", "probe.toml", None);
    let margin = margin_ms(&probe);
    // A limit of half a cycle: one extra cycle (5 ms) is beyond it.
    let trips = config(
        &dir,
        "shmtest-dm",
        "trips.toml",
        Some(0.5 * PERIOD_MS / margin),
    );
    let log = dir.join("run.mcap");
    let mut done = [false; 2];
    for attempt in 1..=ATTEMPTS {
        if !done[0] {
            // 7 ms round trips: one extra cycle, beyond the share.
            if let Some((code, v, err)) = run(&trips, &log, 7000) {
                assert_eq!(code, 1, "{v}\n{err}");
                assert_eq!(v["end_reason"], "delay_margin", "{v}");
                let trips: Vec<_> = v["trips"].as_array().unwrap().iter().collect();
                let t = trips
                    .iter()
                    .find(|t| t["reason"] == "delay_margin")
                    .unwrap_or_else(|| panic!("no delay_margin trip: {v}"));
                assert_eq!(t["action"], "ramp", "{t}");
                assert_eq!(t["value"].as_f64(), Some(PERIOD_MS), "{t}");
                let limit = t["limit"].as_f64().unwrap();
                assert!((limit - 0.5 * PERIOD_MS).abs() < 1e-9, "{t}");
                assert_eq!(trips[0]["reason"], "delay_margin", "{v}");
                // Within its persistence (0): on the first late answer, the one to the
                // first Force command, read in the cycle after it.
                let cycle = t["cycle"].as_u64().unwrap();
                let acts = mcap_messages(&log, "/actuator");
                let first_force = acts
                    .iter()
                    .position(|a| a["front"]["enabled"] == true)
                    .expect("force control was reached") as u64;
                assert!(
                    (first_force + 1..=first_force + 3).contains(&cycle),
                    "first Force command at record {first_force}, trip at cycle {cycle}: {t}"
                );
                let faults = mcap_messages(&log, "/fault");
                assert!(
                    faults.iter().any(|f| f["kind"] == "delay_margin"),
                    "{faults:?}"
                );
                // 200 kN/s × 5 ms per cycle.
                assert_commands_ramp_to_disabled(&log, 1000.0);
                done[0] = true;
            }
        }
        if !done[1] {
            // A 3 ms round trip is in time (inside the design's one cycle): no extra
            // delay, so no trip under the same limit.
            if let Some((code, v, err)) = run(&trips, &log, 3000) {
                assert_eq!(code, 0, "{v}\n{err}");
                assert_eq!(v["end_reason"], "completed", "{v}");
                assert_eq!(v["trips"].as_array().map(Vec::len), Some(0), "{v}");
                let fed = v["links"]["actuators"]["counters"]["feedback"]
                    .as_u64()
                    .unwrap();
                assert!(fed > 300, "the delayed rig answered in time: {v}");
                done[1] = true;
            }
        }
        if done.iter().all(|&d| d) {
            return;
        }
        eprintln!("attempt {attempt}: {done:?}");
    }
    panic!("stalls in every attempt: {done:?}");
}

#[test]
fn delay_margin_refusals_name_the_key() {
    let dir = WorkDir::new("delay-margin-refusals");
    for (extra, key, expected) in [
        ("share = 0.0", "safety.delay_margin.share", "(0, 1]"),
        ("share = 1.5", "safety.delay_margin.share", "(0, 1]"),
        ("share = nan", "safety.delay_margin.share", "(0, 1]"),
        (
            "persistence_ms = -1.0",
            "safety.delay_margin.persistence_ms",
            "0 to 1000",
        ),
        (
            "action = \"explode\"",
            "action",
            "unknown variant `explode`",
        ),
        ("shares = 0.5", "shares", "unknown field"),
    ] {
        let mut c = Cfg::new("in-process", "in-process", "shmtest-dmr");
        c.extra = format!("\n[safety.delay_margin]\n{extra}\n");
        let cfg = c.write(&dir, "bad.toml");
        let out = Command::new(bin())
            .args([
                "run",
                cfg.to_str().unwrap(),
                "--no-log",
                "--duration",
                "0.1",
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra}: {err}");
        assert!(
            err.contains(key) && err.contains(expected),
            "{extra}: {err}"
        );
    }
}
