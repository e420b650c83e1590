//! Killing the controller process (SIGKILL) mid-run: the runner detects the dead node,
//! ramps to the safe state, exits 1 with a clear message, and its MCAP file records the
//! `controller_lost` fault and is complete. Killing the runner: the controller and the
//! shm rig notice the dead runner and exit 1 with a clear message.

mod shm_common;

use std::time::Duration;

use shm_common::{assert_controller_lost_log, kill_controller_mid_run, Cfg, Proc, WorkDir};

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

    let ctrl = Proc::spawn(&["controller", cfg.to_str().unwrap()]);
    let v = kill_controller_mid_run(&cfg, &log, "shmtest-sigkill", ctrl);
    let cycles = v["cycles"].as_u64().unwrap();
    assert!(
        (2000..15000).contains(&cycles),
        "stopped after {cycles} cycles"
    );
    let c = &v["links"]["controller"];
    // The dead node is found within a cycle or two, long before the miss limit trips.
    assert!(c["peer_lost"].as_u64().unwrap() >= 1, "{c}");

    // The safe state: commands reach zero within the slew envelope and the actuators end
    // disabled.
    assert_controller_lost_log(&log);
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
