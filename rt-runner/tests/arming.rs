//! Arming: a run that would drive a real rig is refused without `--arm` (exit 2, before
//! anything is sent or written), and a virtual rig arms itself. What counts as real is
//! decided from sysfs, faked here with `RT_RUNNER_SYSFS_ROOT`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("halfcar-arming-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write_config(dir: &Path, body: &str) -> PathBuf {
    let vehicle = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../bench-configs/vehicles/camry-2009.toml")
        .canonicalize()
        .unwrap();
    let path = dir.join("bench.toml");
    std::fs::write(
        &path,
        format!(
            "[run]\nduration_s = 0.3\n{body}\n[vehicle]\nfile = \"{}\"\n[log]\npath = \"{}\"\n[road]\n[actuator]\n",
            vehicle.display(),
            dir.join("run.mcap").display()
        ),
    )
    .unwrap();
    path
}

fn rt_runner(args: &[&str], sysfs: Option<&Path>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rt-runner"));
    c.args(args);
    if let Some(root) = sysfs {
        c.env("RT_RUNNER_SYSFS_ROOT", root);
    }
    c.output().expect("spawn rt-runner")
}

#[test]
fn a_real_can_interface_is_refused_without_arm_before_anything_runs() {
    let dir = scratch("real");
    // A sysfs where `can7` is a real interface: present, and not under devices/virtual.
    let sys = dir.join("sys");
    std::fs::create_dir_all(sys.join("class/net/can7")).unwrap();
    std::fs::create_dir_all(sys.join("devices/virtual/net")).unwrap();
    let cfg = write_config(&dir, "actuators = \"can\"\n[can]\niface = \"can7\"\n");
    let out = rt_runner(&["run", cfg.to_str().unwrap()], Some(&sys));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--arm") && err.contains("can7"), "{err}");
    assert!(
        !dir.join("run.mcap").exists(),
        "a refused run wrote its log"
    );

    // The same interface under devices/virtual is a vcan: no --arm needed, so the run
    // gets as far as opening the (missing) socket, which is a different refusal.
    std::fs::create_dir_all(sys.join("devices/virtual/net/can7")).unwrap();
    let out = rt_runner(&["run", cfg.to_str().unwrap()], Some(&sys));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("--arm"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn operator_arming_needs_arm_even_in_process() {
    let dir = scratch("operator");
    let cfg = write_config(&dir, "[safety]\narm = \"operator\"\n");
    let out = rt_runner(&["run", cfg.to_str().unwrap(), "--no-log"], None);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--arm"), "{err}");

    let out = rt_runner(
        &["run", cfg.to_str().unwrap(), "--no-log", "--arm", "--json"],
        None,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["end_reason"], "completed", "{v}");
    assert_eq!(v["trips"], serde_json::json!([]), "{v}");
    // The virtual rig connected first: at least `safety.ready_cycles` (20) Disabled cycles.
    assert!(
        v["counters"]["connect_cycles"].as_u64().unwrap() >= 20,
        "{v}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
