//! One runner and one controller per bench id: a second one is refused with exit code 2
//! and a message naming the bench id and the owner's pid; a controller started with
//! another configuration is refused; the resources of a crashed run are cleaned up at the
//! next start.

mod shm_common;

use std::time::Duration;

use shm_common::{run_json, Cfg, Proc, WorkDir};

const BENCH: &str = "shmtest-single";

#[test]
fn second_instances_are_refused_and_crashed_runs_are_cleaned() {
    let dir = WorkDir::new("single");
    // A generous miss limit: the first pair must ride through vCPU stalls of this VM
    // while the refused processes start.
    let mut base = Cfg::new("shm", "in-process", BENCH);
    base.controller_timeout_cycles = 50;
    let cfg = base.write(&dir, "shm.toml");
    let c = cfg.to_str().unwrap();

    // 1. A second runner and a second controller while the first pair runs.
    let mut ctrl = Proc::spawn(&["controller", c]);
    let mut run = Proc::spawn(&["run", c, "--json", "--duration", "5", "--no-log"]);
    run.wait_for_stderr("rt-runner: policy:", Duration::from_secs(20));

    let mut second = Proc::spawn(&["run", c, "--json", "--duration", "1", "--no-log"]);
    let (st, _, err) = second.wait(Duration::from_secs(20));
    assert_eq!(st.code(), Some(2), "second runner: {st}\n{err}");
    let want = format!(
        "bench '{BENCH}' is already in use: a runner (pid {})",
        run.pid()
    );
    assert!(err.contains(&want), "expected {want:?} in:\n{err}");

    let mut second = Proc::spawn(&["controller", c]);
    let (st, _, err) = second.wait(Duration::from_secs(20));
    assert_eq!(st.code(), Some(2), "second controller: {st}\n{err}");
    let want = format!(
        "bench '{BENCH}' is already in use: a controller (pid {})",
        ctrl.pid()
    );
    assert!(err.contains(&want), "expected {want:?} in:\n{err}");

    // The first pair is undisturbed.
    let (st, out, err) = run.wait(Duration::from_secs(20));
    let (cst, _, cerr) = ctrl.wait(Duration::from_secs(10));
    assert!(
        st.success(),
        "first runner: {st}\n{err}\n{out}\ncontroller: {cerr}"
    );
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["end_reason"], "completed");
    assert!(cst.success(), "first controller: {cerr}");

    // 2. A controller with other gains: both sides refuse before cycle 0.
    let mut other = base.clone();
    other.kp = 1300.0;
    let other = other.write(&dir, "other.toml");
    let mut ctrl = Proc::spawn(&["controller", other.to_str().unwrap()]);
    let (st, v, err) = {
        let mut p = Proc::spawn(&["run", c, "--duration", "1", "--no-log"]);
        let (st, out, err) = p.wait(Duration::from_secs(30));
        (st, out, err)
    };
    assert_eq!(
        st.code(),
        Some(2),
        "runner vs mismatched controller: {st}\n{v}\n{err}"
    );
    assert!(err.contains("runs with a different configuration"), "{err}");
    let (st, _, err) = ctrl.wait(Duration::from_secs(10));
    assert_eq!(st.code(), Some(2), "mismatched controller: {err}");
    assert!(err.contains("uses a different configuration"), "{err}");

    // 3. Crash both (SIGKILL) mid-run; the next pair with the same bench id starts, after
    // the dead-node sweep, and completes.
    let mut ctrl = Proc::spawn(&["controller", c]);
    let mut run = Proc::spawn(&["run", c, "--json", "--duration", "20", "--no-log"]);
    run.wait_for_stderr("rt-runner: policy:", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    run.child.kill().unwrap();
    ctrl.child.kill().unwrap();
    let _ = run.child.wait();
    let _ = ctrl.child.wait();

    let mut ctrl = Proc::spawn(&["controller", c]);
    let (st, v, err) = run_json(&cfg, &["--duration", "1", "--no-log"]);
    assert!(st.success(), "runner after a crash: {st}\n{err}");
    assert_eq!(v["end_reason"], "completed", "{v}");
    let (st, _, ctrl_err) = ctrl.wait(Duration::from_secs(10));
    assert!(st.success(), "controller after a crash: {ctrl_err}");
    // Whichever of the two starts first sweeps the dead nodes of the crashed pair.
    assert!(
        err.contains("removed the stale resources of")
            || ctrl_err.contains("removed the stale resources of"),
        "no dead-node sweep reported:\nrunner: {err}\ncontroller: {ctrl_err}"
    );
}
