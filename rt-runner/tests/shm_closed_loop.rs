//! The controller in its own process (`run.controller = "shm"` + `rt-runner controller`)
//! computes what the in-process controller computes: without missed answers the two runs
//! of one config are identical, with a few (held commands) `metrics.rms_acc_mps2` agrees
//! within 0.5 %. For every law: the skyhook-PID (the corner velocities), the LQR (the
//! plant state and measured forces on the wire), the comfort LQR (its Wk filter in the
//! controller process) and the LQG (the six noisy car sensors).

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod shm_common;

use std::time::Duration;

use shm_common::{judge, peer_cpu_args, run_json, runner_cpu_args, Cfg, Proc, WorkDir};

/// Attempts before giving up: a run spoiled by a burst of vCPU stalls is repeated, a
/// wrong controller fails every attempt.
const ATTEMPTS: usize = 3;

#[test]
fn two_process_closed_loop_matches_in_process() {
    closed_loop_matches_in_process("shmtest-closed-loop", "skyhook_pid", "");
}

#[test]
fn two_process_lqr_matches_in_process() {
    closed_loop_matches_in_process(
        "shmtest-closed-loop-lqr",
        "lqr",
        "[controller.lqr]\nbody_acc = 1.0\npitch = 2905.0\npitch_rate = 75.9\nforce = 0.003\nactuator_model = true\n",
    );
}

#[test]
fn two_process_lqg_matches_in_process() {
    closed_loop_matches_in_process(
        "shmtest-closed-loop-lqg",
        "lqr",
        "[controller.lqr]\nbody_acc = 1.0\npitch = 2905.0\npitch_rate = 75.9\nforce = 0.003\nactuator_model = true\n\n[controller.observer]\nkind = \"kalman\"\n",
    );
}

#[test]
fn two_process_comfort_lqr_matches_in_process() {
    // control/comfort.toml's weights: the law's Wk filter runs in the controller process.
    closed_loop_matches_in_process(
        "shmtest-closed-loop-wk",
        "lqr",
        "[controller.lqr]\nbody_acc = 1.0\nbody_velocity = 0.0000002907\npitch = 95137.0\npitch_rate = 10.82\nsuspension_travel = 3.088\ntyre_deflection = 0.01316\nforce = 4.339\nbody_acc_wk = 10.37\nactuator_model = true\n",
    );
}

/// `law` with `extra` TOML, in process and over shm with `rt-runner controller`.
fn closed_loop_matches_in_process(id: &'static str, law: &'static str, extra: &str) {
    let dir = WorkDir::new(id);
    let cfg = |controller| Cfg {
        law,
        extra: extra.to_string(),
        ..Cfg::new(controller, "in-process", id)
    };
    let in_process = cfg("in-process").write(&dir, "inproc.toml");
    let shm = cfg("shm").write(&dir, "shm.toml");

    let (st, reference, err) = run_json(&in_process, &["--duration", "4", "--no-log"]);
    assert!(st.success(), "in-process run failed: {err}");

    let mut failures = Vec::new();
    for attempt in 1..=ATTEMPTS {
        let mut args = vec!["controller", shm.to_str().unwrap()];
        args.extend(peer_cpu_args());
        let mut ctrl = Proc::spawn(&args);
        let mut args = vec!["--duration", "4", "--no-log"];
        args.extend(runner_cpu_args());
        let (st, v, err) = run_json(&shm, &args);
        if v["end_reason"] == "controller_lost" && v["links"]["controller"]["peer_state"] == "alive"
        {
            // A vCPU stall longer than the miss limit: the supervisor did its job.
            let why = format!(
                "safe state after {} misses (stall)",
                v["counters"]["controller_missed"]
            );
            eprintln!("attempt {attempt} failed: {why}");
            failures.push(why);
            continue;
        }
        assert!(st.success(), "shm run failed ({st}):\n{err}\n{v}");
        assert_eq!(v["end_reason"], "completed", "{v}");
        assert_eq!(v["topology"]["controller"], "shm");
        let expected_law = if extra.contains("kalman") { "lqg" } else { law };
        assert_eq!(v["control"]["law"], expected_law, "{v}");
        let c = &v["links"]["controller"];
        let answers = c["answers"].as_u64().unwrap();
        let missed = v["counters"]["controller_missed"].as_u64().unwrap();
        assert_eq!(c["missed"].as_u64().unwrap(), missed, "{c}");
        assert_eq!(answers + missed, 4000, "{c}");
        // A broken link cannot pass: nearly all answers must arrive in time.
        assert!(
            answers >= 3800,
            "only {answers} in-time answers in 4000 cycles: {c}"
        );

        let (st, _, err) = ctrl.wait(Duration::from_secs(10));
        assert!(
            st.success(),
            "the controller should exit 0 when the runner finishes: {err}"
        );
        assert!(
            err.contains("the runner finished; served 4000 cycles"),
            "{err}"
        );
        match judge(&v, &reference, 0.005) {
            Ok(what) => {
                eprintln!("attempt {attempt}: {what}; rtt {}", c["rtt_us"]);
                return;
            }
            Err(why) => {
                eprintln!("attempt {attempt} failed: {why}");
                failures.push(why);
            }
        }
    }
    panic!("the shm closed loop never matched the in-process run: {failures:#?}");
}
