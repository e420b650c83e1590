//! `rt-runner run --live --live-tune`: parameters writable while running.
//!
//! - `--live-tune` without a token file is refused before anything runs (exit 2, naming
//!   both flags).
//! - A tightened force limit taken at the run's force peak keeps every command within
//!   the force and slew envelope (the real loop, `RtLoop` with its `TuneReader`).
//! - The real Foxglove client (`@foxglove/ws-protocol`'s `FoxgloveClient`,
//!   tests/ts/live-tune.mjs) against a short run: a loosening of `actuator.max_force_n`
//!   and a set of a key off the whitelist are refused with the validator's message and
//!   change nothing (the run's commands equal those of the same run without a client up to
//!   the gain change); `controller.kp` changes the run from the cycle `/params` records,
//!   and `/params` (live and in the log) holds old value, new value, client and cycle.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod live_common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use live_common::{
    config, free_port, node_json, read_log, same_json, spawn_node, ts_dir, wait_for, workdir,
};
use rt_runner::bench::{Bench, SafetyLimits};
use rt_runner::config::BenchConfig;
use rt_runner::live::tune::{check_change, TuneReader, TuneSlot, Tuning};
use rt_runner::rt::{CyclePacer, WakeMode};
use rt_runner::rt_loop::{LiveStats, RtLoop};
use serde_json::{json, Value};

fn rt_runner(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rt-runner"));
    c.args(args).stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

/// cycle → [front, rear] commanded force, from a log's `/actuator`.
fn commands(log: &BTreeMap<String, Vec<Value>>) -> BTreeMap<u64, [f64; 2]> {
    log["/actuator"]
        .iter()
        .map(|v| {
            let f = |c: &str| v[c]["commanded_n"].as_f64().unwrap();
            (v["cycle"].as_u64().unwrap(), [f("front"), f("rear")])
        })
        .collect()
}

#[test]
fn live_tune_without_a_token_file_is_refused_naming_the_flags() {
    let cfg = config();
    let cfg = cfg.to_str().unwrap();
    for extra in [
        &["--live-tune"][..],
        &["--live", "127.0.0.1:0", "--live-tune"][..],
    ] {
        let mut args = vec!["run", cfg, "--duration", "0.1", "--no-log"];
        args.extend_from_slice(extra);
        let out = rt_runner(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(
            stderr.contains("--live-tune") && stderr.contains("--live-token-file"),
            "{extra:?}: {stderr}"
        );
        assert!(
            !stderr.contains("cycles"),
            "{extra:?}: refused before anything ran: {stderr}"
        );
    }
}

/// The commands of an in-process run of `cfg` on the real loop, cycle by cycle;
/// `publish(cycle)` may publish a change before the cycle's step.
fn run_loop_with_tune(
    cfg: &BenchConfig,
    slot: &Arc<TuneSlot>,
    mut publish: impl FnMut(u64),
) -> Vec<[f64; 2]> {
    let setup = cfg.model_setup().unwrap();
    let bench = Bench::in_process(&setup, SafetyLimits::default());
    let mut lp = RtLoop::new(bench, cfg, None, Arc::new(LiveStats::default()));
    lp.set_tune(TuneReader::new(Arc::clone(slot), cfg));
    // A 200 µs pacer for the 1 ms plant step: the cycle's arithmetic does not see it.
    let mut pacer = CyclePacer::new(200_000, WakeMode::AbsoluteSleep);
    let stop = AtomicBool::new(false);
    let mut out = Vec::new();
    loop {
        let cycle = lp.bench.cycles();
        assert_eq!(cycle as usize, out.len());
        publish(cycle);
        let more = lp.step(&pacer.wait_next(), &stop);
        out.push(lp.bench.envelope().last_n());
        if !more {
            return out;
        }
    }
}

#[test]
fn a_force_limit_tightened_at_the_force_peak_comes_down_within_the_slew_limit() {
    let mut cfg = BenchConfig::paper_default();
    cfg.run.duration_s = 3.0;
    let slot = Arc::new(TuneSlot::default());
    let baseline = run_loop_with_tune(&cfg, &slot, |_| {});
    let magnitude = |f: &[f64; 2]| f[0].abs().max(f[1].abs());
    let (peak_cycle, peak_n) = baseline
        .iter()
        .enumerate()
        .map(|(c, f)| (c as u64, magnitude(f)))
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    // The lowest limit the paper config's safety margins allow (enable tolerance 1.5 kN).
    let limit_n = 1500.0;
    assert!(
        peak_n > limit_n + 1000.0,
        "the run must exceed the new limit for the test to mean anything: {peak_n} N"
    );
    let start = Tuning::of(&cfg);
    let (tight, _) = check_change(&cfg, &start, "actuator.max_force_n", limit_n).unwrap();

    // The same run, tightened just before the peak's cycle.
    let slot = Arc::new(TuneSlot::default());
    let tuned = run_loop_with_tune(&cfg, &slot, |c| {
        if c == peak_cycle {
            slot.publish(&tight);
        }
    });
    let (seq, applied_at, ok) = slot.applied();
    assert!(seq > 0 && ok, "the loop applied it");
    assert_eq!(
        applied_at, peak_cycle,
        "at the cycle boundary it was published before"
    );

    let c0 = peak_cycle as usize;
    assert_eq!(tuned[..c0], baseline[..c0], "nothing changed before it");
    let held_n = magnitude(&tuned[c0 - 1]);
    assert!(
        held_n > limit_n,
        "the force was above the new limit: {held_n} N"
    );
    let step_n = cfg.actuator.max_slew_n_per_s * cfg.dt_s();
    let mut prev = [0.0; 2];
    for (c, f) in tuned.iter().enumerate() {
        for i in 0..2 {
            assert!(
                (f[i] - prev[i]).abs() <= step_n + 1e-9,
                "cycle {c}: slew {} N",
                f[i] - prev[i]
            );
            assert!(
                f[i].abs() <= cfg.actuator.max_force_n,
                "cycle {c}: {} N",
                f[i]
            );
            if c >= c0 {
                // Down from the held force one step per cycle, never above it.
                let bound = limit_n.max(held_n - (c - c0 + 1) as f64 * step_n);
                assert!(
                    f[i].abs() <= bound + 1e-9,
                    "cycle {c}: {} N > {bound} N",
                    f[i]
                );
            }
        }
        prev = *f;
    }
    let settled = c0 + ((held_n - limit_n) / step_n).ceil() as usize;
    assert!(tuned[settled..].iter().all(|f| magnitude(f) <= limit_n));
}

#[test]
fn live_node_client_tunes_the_gain_and_a_loosening_changes_nothing() {
    let ts = ts_dir();
    let dir = workdir("node");
    let token = "tune-token-0123456789abcdef";
    let token_file = dir.join("token");
    std::fs::write(&token_file, format!("{token}\n")).unwrap();
    let port = free_port();
    let cfg = config();
    let cfg = cfg.to_str().unwrap();
    let (tuned_log, plain_log) = (dir.join("tuned.mcap"), dir.join("plain.mcap"));
    let child = rt_runner(&["run", cfg, "--duration", "5", "--json"])
        .args(["--log", tuned_log.to_str().unwrap()])
        .args(["--live", &format!("127.0.0.1:{port}")])
        .args([
            "--live-token-file",
            token_file.to_str().unwrap(),
            "--live-tune",
        ])
        .spawn()
        .unwrap();
    let plan = json!([
        { "after_s": 0.3, "parameters": [{ "name": "actuator.max_force_n", "value": 6000.5 }] },
        { "after_s": 0.6, "parameters": [{ "name": "config.controller.kp", "value": 3000.5 }] },
        // After the pothole (front 2.1 s, rear 2.35 s): the car moves, so a gain shows at once.
        { "after_s": 2.7, "parameters": [{ "name": "controller.kp", "value": 3000.5 }] },
    ]);
    let node = spawn_node(
        "live-tune.mjs",
        &[
            &format!("ws://127.0.0.1:{port}/?token={token}"),
            &plan.to_string(),
            "40",
        ],
    );
    let (code, _, stderr) = wait_for(child, Duration::from_secs(40));
    let seen = node_json(node);
    assert_eq!(code, 0, "{stderr}");

    // The same run with nobody connected.
    let plain = rt_runner(&["run", cfg, "--duration", "5", "--json"])
        .args(["--log", plain_log.to_str().unwrap()])
        .spawn()
        .unwrap();
    let (code, _, stderr) = wait_for(plain, Duration::from_secs(40));
    assert_eq!(code, 0, "{stderr}");

    // What the client was told: an error status for each refusal, with the validator's
    // message naming the key, and the values in use, unchanged where refused.
    let initial = &seen["initial"];
    let config_force = initial["actuator.max_force_n"].as_f64().unwrap();
    assert_eq!(config_force, 5000.0, "the config file's limit: {initial}");
    let statuses = seen["statuses"].as_array().unwrap();
    let status = |needle: &str| {
        statuses
            .iter()
            .find(|s| s["message"].as_str().unwrap().contains(needle))
            .unwrap_or_else(|| panic!("no status naming {needle}: {statuses:?}"))
    };
    let loosen = status("actuator.max_force_n");
    assert_eq!(loosen["level"], 2, "an error: {loosen}");
    assert!(
        loosen["message"]
            .as_str()
            .unwrap()
            .contains("only be tightened"),
        "{loosen}"
    );
    let off_list = status("config.controller.kp");
    assert_eq!(off_list["level"], 2, "{off_list}");
    assert!(
        off_list["message"]
            .as_str()
            .unwrap()
            .contains("not writable"),
        "{off_list}"
    );
    let gain = status("controller.kp =");
    assert_ne!(gain["level"], 2, "accepted: {gain}");
    let answers = &seen["answers"];
    assert_eq!(
        answers["step0"]["actuator.max_force_n"].as_f64(),
        Some(config_force)
    );
    assert_eq!(answers["step2"]["controller.kp"].as_f64(), Some(3000.5));

    // /params: the same three records live and in the log.
    let tuned = read_log(&tuned_log);
    let logged = &tuned["/params"];
    let live = seen["params"].as_array().unwrap();
    assert!(
        live.len() == logged.len() && live.iter().zip(logged).all(|(l, m)| same_json(l, m)),
        "live and log agree: {live:?} vs {logged:?}"
    );
    assert_eq!(logged.len(), 3, "{logged:?}");
    let (refused, not_writable, accepted) = (&logged[0], &logged[1], &logged[2]);
    assert_eq!(refused["key"], "actuator.max_force_n");
    assert_eq!(refused["accepted"], false);
    assert_eq!(
        (refused["old"].as_f64(), refused["new"].as_f64()),
        (Some(config_force), Some(6000.5))
    );
    assert!(
        refused["message"]
            .as_str()
            .unwrap()
            .contains("only be tightened"),
        "{refused}"
    );
    assert_eq!(not_writable["key"], "config.controller.kp");
    assert_eq!(
        (
            not_writable["accepted"].clone(),
            not_writable["old"].clone()
        ),
        (json!(false), Value::Null)
    );
    assert!(
        not_writable["message"]
            .as_str()
            .unwrap()
            .contains("not writable"),
        "{not_writable}"
    );
    assert_eq!(accepted["key"], "controller.kp");
    assert_eq!(accepted["accepted"], true);
    assert_eq!(accepted["message"], "");
    assert_eq!(
        accepted["old"].as_f64(),
        Some(initial["controller.kp"].as_f64().unwrap())
    );
    assert_eq!(accepted["new"].as_f64(), Some(3000.5));
    for r in logged {
        let client = r["client"]
            .as_str()
            .unwrap_or_else(|| panic!("no client: {r}"));
        assert!(client.starts_with("127.0.0.1:"), "{r}");
    }
    let refused_at = refused["cycle"].as_u64().unwrap();
    let changed_at = accepted["cycle"]
        .as_u64()
        .expect("the loop took the change");
    assert!(refused_at < changed_at, "{refused_at} then {changed_at}");

    // The run: identical to the one without a client through the refusals and the
    // pothole's kilonewtons, different from the recorded cycle of the gain change on.
    let (a, b) = (commands(&tuned), commands(&read_log(&plain_log)));
    assert!(a.contains_key(&refused_at) && a.contains_key(&changed_at));
    let first_diff = a
        .iter()
        .find(|(c, f)| b.get(c) != Some(f))
        .map(|(c, _)| *c)
        .expect("the gain change changed the run");
    assert!(
        first_diff >= changed_at && first_diff <= changed_at + 5,
        "first difference at cycle {first_diff}, the change at {changed_at}"
    );
    assert!(
        a.range(..changed_at).all(|(c, f)| b.get(c) == Some(f)),
        "nothing changed before the gain"
    );
    let peak_before = a
        .range(refused_at..changed_at)
        .map(|(_, f)| f[0].abs().max(f[1].abs()))
        .fold(0.0, f64::max);
    assert!(
        peak_before > 1000.0,
        "the pothole came between: {peak_before} N"
    );
    let summary = &tuned["/summary"][0]["run"];
    assert_eq!(summary["live"]["tune"], true, "{}", summary["live"]);
    assert_eq!(summary["live"]["refused_parameter_sets"], 2);

    // The other readers take the new channel: the Python checker (its schema and time
    // checks) and the TypeScript reader (@mcap/core) with its count.
    let checker = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_mcap.py");
    let out = Command::new("python3")
        .arg(&checker)
        .arg(&tuned_log)
        .output()
        .expect("python3 is needed for the MCAP checks");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "check_mcap.py failed:\n{text}");
    let out = Command::new("node")
        .arg(ts.join("count-topics.mjs"))
        .arg(&tuned_log)
        .output()
        .unwrap();
    let counts: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(counts["counts"]["/params"], 3, "{counts}");
    std::fs::remove_dir_all(&dir).ok();
}
