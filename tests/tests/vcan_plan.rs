//! vcan suite, test plans (issue 26): `rt-runner test` runs a three-step CAN plan against
//! one `rig-sim` whose pressure drops low during step 2's force control. The plan stops at step 2 (exit
//! 1), the rig is left disabled, step 3 is reported not run, and every Force frame of
//! every step, read from a third socket, stays inside the envelope. Built only with
//! `--features vcan`, run in the qemu guest by `.ci/vcan-suite.sh`.
#![cfg(feature = "vcan")]
// Allowed: diagnostics go to the test harness's captured output (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod vcan_common;

use std::time::Duration;

use can_protocol::{ActuatorCommand as CommandMsg, ActuatorMode, Axle, CanIdMap, FrameKind};
use vcan_common::*;

/// This suite's base ID, clear of the other vcan suites' ranges.
const BASE_ID: u16 = 0x4c0;

#[test]
fn a_can_plan_stops_at_the_faulted_step_with_the_rig_disabled_and_the_rest_not_run() {
    let iface = iface();
    let dir = scratch("plan");
    let cfg_path = dir.join("can.toml");
    let base_line = format!("base_id = {BASE_ID:#x}");
    let mut text = include_str!("../../bench-configs/can-closed-loop.toml")
        .replace("iface = \"vcan0\"", &format!("iface = \"{iface}\""))
        .replace("base_id = 0x100", &base_line);
    let mut rig_args = vec![cfg_path.display().to_string()];
    guest_closed_loop(&mut text, &mut rig_args, "");
    assert!(text.contains(&base_line) && text.contains("actuators = \"can\""));
    std::fs::write(&cfg_path, &text).unwrap();
    let cfg = rt_runner::config::BenchConfig::load(&cfg_path).unwrap();
    // rig-sim counts answers per axle over its whole life, every command included (the
    // Disabled ones of connecting and of the ramp; each takes some 25 cycles). The onset
    // allows step 1's 0.5 s, 2 s of step 2 and 120 answers of connects and ramp: the
    // middle of step 2's 4 s of force control, at the guest's 5 ms and at 1 kHz alike.
    let cycles_per_s = 1e6 / cfg.run.period_us as f64;
    let onset = (2.5 * cycles_per_s) as u64 + 120;
    rig_args.extend(["--pressure-low-after".to_string(), onset.to_string()]);
    let plan = dir.join("plan.toml");
    let step = |name: &str, duration_s: f64| {
        format!(
            "[[step]]\nname = \"{name}\"\nkind = \"run\"\nbase = {:?}\noverrides = {{ \"run.duration_s\" = {duration_s:?} }}\ncriteria = [\"trips == []\"]\n\n",
            cfg_path.display().to_string()
        )
    };
    std::fs::write(
        &plan,
        format!(
            "[plan]\nname = \"can-fault\"\n\n{}{}{}",
            step("warm-up", 0.5),
            step("faulted", 4.0),
            step("after", 0.5)
        ),
    )
    .unwrap();
    let out = dir.join("out");
    let _ = std::fs::remove_dir_all(&out);

    let rig_args: Vec<&str> = rig_args.iter().map(String::as_str).collect();
    let rig = rig(&cfg, &rig_args);
    let cap = Capture::start(&iface);
    let (p, o) = (plan.display().to_string(), out.display().to_string());
    let run = cli(
        &["test", &p, "--out", &o, "--arm"],
        Duration::from_secs(300),
    );
    let timed = cap.finish_timed();
    drop(rig);
    eprintln!("stdout:\n{}\nstderr:\n{}", run.stdout, run.stderr);
    assert_eq!(run.code, Some(1), "the plan must fail at step 2");

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
    let status: Vec<&str> = report["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["status"].as_str().unwrap())
        .collect();
    assert_eq!(status, ["pass", "fail", "not-run"], "{report:#}");
    let step2 = &report["steps"][1];
    let trips = step2["report"]["trips"].to_string();
    // The pressure's own trip, in force control: step 2 re-armed a rig step 1 had left
    // disabled (a step that could not re-arm would end `rig_not_ready` instead).
    assert!(
        trips.contains("pressure") && !trips.contains("rig_not_ready"),
        "step 2's trips: {trips}"
    );
    assert!(step2["mcap"].is_string(), "step 2 kept its log: {step2}");
    assert!(report["steps"][2]["mcap"].is_null(), "step 3 never ran");

    // The steps' sessions, split where the bus went quiet (a step's commands come every
    // cycle; between steps the runner writes its outputs). Each session on its own: every
    // frame inside the envelope, alive counters consecutive (a session's counter starts
    // afresh), Disabled first and last.
    let ids = CanIdMap::new(BASE_ID).unwrap();
    let cmd_ids = [Axle::Front, Axle::Rear].map(|a| ids.id(FrameKind::ActuatorCommand(a)));
    let gap_ns = 20 * cfg.run.period_us * 1000;
    let mut sessions: Vec<Vec<can_protocol::CanFrame>> = Vec::new();
    let mut last_ns: Option<u64> = None;
    for (f, t) in timed.iter().filter(|(f, _)| cmd_ids.contains(&f.id)) {
        if last_ns.is_none_or(|l| t.saturating_sub(l) > gap_ns) {
            sessions.push(Vec::new());
        }
        sessions.last_mut().unwrap().push(*f);
        last_ns = Some(*t);
    }
    assert_eq!(sessions.len(), 2, "one session per step that ran");
    let a = &cfg.actuator;
    for (k, frames) in sessions.iter().enumerate() {
        let check = check_commands(frames, &ids, a.max_force_n, a.max_slew_n_per_s * cfg.dt_s());
        eprintln!("session {}: {check:?}", k + 1);
        let forced = frames
            .iter()
            .any(|f| CommandMsg::decode(&ids, f).unwrap().0.mode == ActuatorMode::Force);
        assert!(forced, "step {} reached force control", k + 1);
    }
    for axle in [Axle::Front, Axle::Rear] {
        let id = ids.id(FrameKind::ActuatorCommand(axle));
        let last = sessions[1]
            .iter()
            .rev()
            .find(|f| f.id == id)
            .map(|f| CommandMsg::decode(&ids, f).unwrap().0)
            .expect("command frames on the bus");
        assert_eq!(last.mode, ActuatorMode::Disabled, "{axle:?}: {last:?}");
    }
}

/// Two `rt-runner run` processes in a row against one rig-sim: the second reaches force
/// control and completes like the first (before the fix it ended `rig_not_ready`: the
/// rig drops the new session's first command as an E2E sequence error, and the runner,
/// pairing answers by count, saw every later answer as one behind).
#[test]
fn two_runs_in_a_row_against_one_rig_sim_both_complete() {
    let iface = iface();
    let dir = scratch("plan-two-runs");
    let cfg_path = dir.join("can.toml");
    let base_line = format!("base_id = {:#x}", BASE_ID + 0x40);
    let mut text = include_str!("../../bench-configs/can-closed-loop.toml")
        .replace("iface = \"vcan0\"", &format!("iface = \"{iface}\""))
        .replace("base_id = 0x100", &base_line)
        .replace("duration_s = 3.0", "duration_s = 0.5");
    let mut rig_args = vec![cfg_path.display().to_string()];
    guest_closed_loop(&mut text, &mut rig_args, "");
    assert!(text.contains("duration_s = 0.5") && text.contains(&base_line));
    std::fs::write(&cfg_path, &text).unwrap();
    let cfg = rt_runner::config::BenchConfig::load(&cfg_path).unwrap();
    let rig_args: Vec<&str> = rig_args.iter().map(String::as_str).collect();
    let rig = rig(&cfg, &rig_args);
    let c = cfg_path.display().to_string();
    for i in 1..=2 {
        let o = cli(
            &["run", &c, "--json", "--no-log", "--arm"],
            Duration::from_secs(60),
        );
        let v = last_json(&o);
        assert_eq!(
            (o.code, v["end_reason"].as_str()),
            (Some(0), Some("completed")),
            "run {i}: trips {}\nstderr:\n{}",
            v["trips"],
            o.stderr
        );
    }
    drop(rig);
}
