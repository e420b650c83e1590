//! The rig over shared memory (`run.actuators = "shm"` + `rt-runner shm-rig`) behaves as
//! the in-process actuators: identical metrics without misses, within 0.5 % with a few,
//! with the controller in process and with the controller over shm too. A CAN rig that is not there is refused before
//! the controller is waited for.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod shm_common;

use std::time::Duration;

use shm_common::{judge, peer_cpu_args, run_json, runner_cpu_args, Cfg, Proc, WorkDir};

/// Attempts before giving up (see `shm_closed_loop.rs`).
const ATTEMPTS: usize = 3;

#[test]
fn shm_rig_matches_in_process_actuators() {
    let dir = WorkDir::new("rig");
    let reference = Cfg::new("in-process", "in-process", "shmtest-rig").write(&dir, "inproc.toml");
    let (st, reference, err) = run_json(&reference, &["--duration", "4", "--no-log"]);
    assert!(st.success(), "{err}");

    // Controller in process, rig over shm; then both over shm.
    for (controller, actuators, file) in [
        ("in-process", "shm", "rig.toml"),
        ("shm", "shm", "both.toml"),
    ] {
        let cfg = Cfg::new(controller, actuators, "shmtest-rig").write(&dir, file);
        let mut failures = Vec::new();
        for attempt in 1..=ATTEMPTS {
            let mut peers = Vec::new();
            let mut subs = vec!["shm-rig"];
            if controller == "shm" {
                subs.push("controller");
            }
            for sub in subs {
                let mut args = vec![sub, cfg.to_str().unwrap()];
                args.extend(peer_cpu_args());
                peers.push(Proc::spawn(&args));
            }
            let mut args = vec!["--duration", "4", "--no-log"];
            args.extend(runner_cpu_args());
            let (st, v, err) = run_json(&cfg, &args);
            let reason = v["end_reason"].as_str().unwrap_or_default().to_string();
            if reason == "controller_lost" || reason == "feedback_lost" {
                // A vCPU stall longer than a miss limit: the supervisor did its job.
                let why = format!(
                    "{file}: safe state ({reason}) after a stall: {}",
                    v["counters"]
                );
                eprintln!("attempt {attempt} failed: {why}");
                failures.push(why);
                continue;
            }
            assert!(st.success(), "{file}: {st}\n{err}");
            assert_eq!(v["end_reason"], "completed", "{v}");
            assert_eq!(v["topology"]["actuators"], "shm");
            let a = &v["links"]["actuators"]["counters"];
            assert!(a["feedback"].as_u64().unwrap() >= 3800, "{a}");
            assert_eq!(a["guard_adjusted"], 0, "{a}");
            assert_eq!(a["rig_envelope_violations"], 0, "{a}");
            assert_eq!(a["missed"], v["counters"]["feedback_missing"], "{a}");
            for p in &mut peers {
                let (st, _, err) = p.wait(Duration::from_secs(10));
                assert!(st.success(), "{err}");
                // A completed run never flags a runner fault to the rig.
                if err.contains("runner faults") {
                    assert!(err.contains(" 0 runner faults"), "{err}");
                }
            }
            match judge(&v, &reference, 0.005) {
                Ok(what) => {
                    eprintln!("{file} attempt {attempt}: {what}");
                    break;
                }
                Err(why) => {
                    eprintln!("{file} attempt {attempt} failed: {why}");
                    failures.push(why);
                }
            }
        }
        assert!(
            failures.len() < ATTEMPTS,
            "{file}: the shm rig never matched the in-process run: {failures:#?}"
        );
    }

    // Controller over shm, rig on a CAN interface that does not exist: refused (exit 2)
    // naming the interface, without waiting for a controller.
    let mut can = Cfg::new("shm", "can", "shmtest-rig");
    can.extra = "\n[can]\niface = \"vcanshm9\"\n".into();
    let cfg = can.write(&dir, "can.toml");
    let t0 = std::time::Instant::now();
    let (st, _, err) = {
        let mut p = Proc::spawn(&["run", cfg.to_str().unwrap(), "--no-log"]);
        p.wait(Duration::from_secs(20))
    };
    assert_eq!(st.code(), Some(2), "{err}");
    assert!(err.contains("vcanshm9"), "{err}");
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "waited for a controller first"
    );
}

/// A fault the rig only reports (low pressure) trips the runner; once safe, the runner
/// flags its commands `FLAG_RUNNER_FAULT` and the shm rig counts them and latches. A
/// completed run (above) flags none.
#[test]
fn a_runner_trip_is_flagged_to_the_shm_rig() {
    let dir = WorkDir::new("rig-fault");
    let cfg = Cfg::new("in-process", "shm", "shmtest-rigf").write(&dir, "rig.toml");
    let mut failures = Vec::new();
    for attempt in 1..=ATTEMPTS {
        let mut args = vec![
            "shm-rig",
            cfg.to_str().unwrap(),
            "--pressure-low-after",
            "1500",
        ];
        args.extend(peer_cpu_args());
        let mut rig = Proc::spawn(&args);
        let mut args = vec!["--duration", "4", "--no-log"];
        args.extend(runner_cpu_args());
        let (st, v, err) = run_json(&cfg, &args);
        let (rig_st, _, rig_err) = rig.wait(Duration::from_secs(10));
        let reason = v["end_reason"].as_str().unwrap_or_default().to_string();
        if reason.ends_with("_lost") {
            eprintln!("attempt {attempt}: safe state ({reason}) after a stall");
            failures.push(reason);
            continue;
        }
        assert_eq!(st.code(), Some(1), "{v}\n{err}");
        assert!(
            v["trips"]
                .as_array()
                .unwrap()
                .iter()
                .any(|t| t["reason"] == "pressure"),
            "{v}"
        );
        assert!(rig_st.success(), "{rig_err}");
        let n: u64 = rig_err
            .split(" runner faults")
            .next()
            .and_then(|s| s.rsplit(' ').next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no runner-fault count in: {rig_err}"));
        assert!(n >= 1, "the rig never saw FLAG_RUNNER_FAULT: {rig_err}");
        return;
    }
    panic!("every attempt stalled: {failures:?}");
}
