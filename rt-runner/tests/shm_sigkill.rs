//! Killing the controller process (SIGKILL) mid-run: the runner detects the dead node,
//! ramps to the safe state, exits 1 with a clear message, and its MCAP file records the
//! `controller_lost` fault and is complete. Killing the runner: the controller and the
//! shm rig notice the dead runner and exit 1 with a clear message.

mod shm_common;

use std::time::Duration;

use shm_common::{check_mcap, mcap_messages, Cfg, Proc, WorkDir};

/// The two tests start real-time processes; run them one after the other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn killed_controller_brings_the_runner_to_the_safe_state() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = WorkDir::new("sigkill");
    // A miss limit well above the detection time, so the end is the liveness verdict
    // (PeerLost), not the miss counter, and a vCPU stall before the kill cannot end it.
    let mut cfg = Cfg::new("shm", "in-process", "shmtest-sigkill");
    cfg.controller_timeout_cycles = 20;
    let cfg = cfg.write(&dir, "shm.toml");
    let log = dir.join("run.mcap");

    let mut ctrl = Proc::spawn(&["controller", cfg.to_str().unwrap()]);
    let mut run = Proc::spawn(&[
        "run",
        cfg.to_str().unwrap(),
        "--json",
        "--duration",
        "20",
        "--log",
        log.to_str().unwrap(),
    ]);
    // Printed once the bench is built, i.e. after the hello exchange.
    run.wait_for_stderr("rt-runner: policy:", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(2500));
    let killed_pid = ctrl.pid();
    ctrl.child.kill().unwrap(); // SIGKILL
    let _ = ctrl.child.wait();

    let (st, out, err) = run.wait(Duration::from_secs(10));
    assert_eq!(st.code(), Some(1), "runner exit: {st}\n{err}");
    assert!(
        err.contains(&format!(
            "the controller process of bench 'shmtest-sigkill' (pid {killed_pid}) died"
        )),
        "no clear message naming the dead controller:\n{err}"
    );
    assert!(err.contains("controller_lost"), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["end_reason"], "controller_lost", "{v}");
    let cycles = v["cycles"].as_u64().unwrap();
    assert!(
        (2000..15000).contains(&cycles),
        "stopped after {cycles} cycles"
    );
    let c = &v["links"]["controller"];
    assert_eq!(c["peer_state"], "dead", "{c}");
    // The dead node is found within a cycle or two, long before the miss limit trips.
    assert!(c["peer_lost"].as_u64().unwrap() >= 1, "{c}");

    let (ok, report) = check_mcap(&log, &[]);
    assert!(ok, "check_mcap.py failed:\n{report}");
    let faults = mcap_messages(&log, "/fault");
    assert!(
        faults.iter().any(|f| f["kind"] == "controller_lost"),
        "no controller_lost fault in /fault: {faults:?}"
    );
    assert!(
        faults.iter().any(|f| f["kind"] == "safe_state_entered"),
        "{faults:?}"
    );

    // The safe state: commands reach zero within the slew envelope and the actuators end
    // disabled.
    let acts = mcap_messages(&log, "/actuator");
    let mut prev = [0.0f64; 2];
    for a in &acts {
        for (i, k) in ["front", "rear"].iter().enumerate() {
            let f = a[k]["commanded_n"].as_f64().unwrap();
            assert!(
                f.abs() <= 5000.0 && (f - prev[i]).abs() <= 200.0 + 1e-6,
                "{a}"
            );
            prev[i] = f;
        }
    }
    let last = acts.last().unwrap();
    for k in ["front", "rear"] {
        assert_eq!(last[k]["commanded_n"].as_f64().unwrap(), 0.0, "{last}");
        assert_eq!(last[k]["enabled"], false, "{last}");
    }
}

#[test]
fn killed_runner_ends_its_peers() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = WorkDir::new("sigkill-runner");
    let cfg = Cfg::new("shm", "shm", "shmtest-sigkill-runner").write(&dir, "shm.toml");
    let c = cfg.to_str().unwrap();
    let mut ctrl = Proc::spawn(&["controller", c]);
    let mut rig = Proc::spawn(&["shm-rig", c]);
    let mut run = Proc::spawn(&["run", c, "--duration", "20", "--no-log"]);
    run.wait_for_stderr("rt-runner: policy:", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1000));
    run.child.kill().unwrap(); // SIGKILL
    let _ = run.child.wait();
    for (p, tag) in [
        (&mut ctrl, "rt-runner controller"),
        (&mut rig, "rt-runner shm-rig"),
    ] {
        let (st, _, err) = p.wait(Duration::from_secs(10));
        assert_eq!(st.code(), Some(1), "{tag}: {st}\n{err}");
        assert!(
            err.contains(&format!(
                "{tag}: error: the runner of bench 'shmtest-sigkill-runner' is dead"
            )),
            "{tag} gave no clear message:\n{err}"
        );
    }
}
