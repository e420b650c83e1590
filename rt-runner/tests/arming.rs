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

/// Every subcommand that sends frames that can move a rig: each must refuse a real or
/// unclassifiable interface without `--arm`.
const RIG_COMMANDING: [&str; 6] = [
    "run",
    "latency",
    "slew-verify",
    "watchdog-verify",
    "test",
    "identify",
];
/// Subcommands that take a CAN target but never command a rig: `rig-sim` is the
/// (emulated) rig itself, `ecu-sim` sends controller requests that the bench validates
/// and clips before anything reaches a rig (see `cmd/arming.rs`).
const CAN_NOT_RIG_COMMANDING: [&str; 2] = ["rig-sim", "ecu-sim"];
/// Subcommands without any CAN target.
const NO_CAN: [&str; 19] = [
    "report",
    "info",
    "compare",
    "margins",
    "completions",
    "manpage",
    "schema",
    "example",
    "jitter",
    "modes",
    "matrix",
    "sweep",
    "study",
    "tune",
    "controller",
    "shm-rig",
    "shm-bench",
    "shm-echo",
    "help",
];

#[test]
fn every_subcommand_is_classified_and_each_rig_command_takes_arm() {
    use clap::CommandFactory as _;
    let cli = rt_runner::cli::Cli::command();
    let mut seen = Vec::new();
    for sub in cli.get_subcommands() {
        let name = sub.get_name().to_string();
        let longs: Vec<&str> = sub.get_arguments().filter_map(|a| a.get_long()).collect();
        // `run` and `test` (a plan of runs and verifications) take their CAN target from
        // configs, not from `--iface`.
        let takes_can = longs.contains(&"iface") || name == "run" || name == "test";
        let rig = RIG_COMMANDING.contains(&name.as_str());
        let can = CAN_NOT_RIG_COMMANDING.contains(&name.as_str());
        assert!(
            rig || can || NO_CAN.contains(&name.as_str()),
            "subcommand `{name}` is not classified: add it to RIG_COMMANDING (and guard it \
             with cmd::arming::RigGuard), CAN_NOT_RIG_COMMANDING or NO_CAN"
        );
        assert_eq!(
            takes_can,
            rig || can,
            "`{name}`: takes a CAN target = {takes_can}, but is classified otherwise"
        );
        if rig {
            assert!(longs.contains(&"arm"), "`{name}` has no --arm");
            let alias = sub
                .get_arguments()
                .find(|a| a.get_long() == Some("allow-real-rig"))
                .unwrap_or_else(|| panic!("`{name}` lost the --allow-real-rig alias"));
            assert!(
                alias.is_hide_set(),
                "`{name}`: --allow-real-rig is not hidden"
            );
        } else {
            assert!(
                !longs.contains(&"arm"),
                "`{name}` takes --arm but is not guarded here"
            );
        }
        seen.push(name);
    }
    for name in RIG_COMMANDING.iter().chain(&CAN_NOT_RIG_COMMANDING) {
        assert!(seen.iter().any(|s| s == name), "no subcommand `{name}`");
    }
}

/// The arguments that point `cmd` at the interface `iface`, in a scratch `dir`.
fn rig_command_args(cmd: &str, dir: &Path, iface: &str) -> Vec<String> {
    if cmd == "run" || cmd == "test" {
        let cfg = write_config(
            dir,
            &format!("actuators = \"can\"\n[can]\niface = \"{iface}\"\n"),
        );
        if cmd == "test" {
            let plan = dir.join("plan.toml");
            std::fs::write(
                &plan,
                format!(
                    "[plan]\nname = \"arming\"\n[[step]]\nname = \"on-the-rig\"\nkind = \"run\"\nconfig = {:?}\n",
                    cfg.display().to_string()
                ),
            )
            .unwrap();
            let out = dir.join("plan-out").display().to_string();
            return vec![
                "test".into(),
                plan.display().to_string(),
                "--out".into(),
                out,
            ];
        }
        vec!["run".into(), cfg.display().to_string()]
    } else if cmd == "identify" {
        // Its outputs into the scratch directory, never the working directory.
        let out = dir.join("identify-out").display().to_string();
        vec![
            cmd.into(),
            "--iface".into(),
            iface.into(),
            "--out".into(),
            out,
        ]
    } else {
        vec![cmd.into(), "--iface".into(), iface.into()]
    }
}

fn run_args(args: &[String], sysfs: &Path) -> (Option<i32>, String) {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = rt_runner(&args, Some(sysfs));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn every_rig_command_refuses_a_real_or_unknown_interface_before_opening_it() {
    let dir = scratch("every");
    // `can7` is real (no devices/virtual entry); `can8` is not in this sysfs at all.
    let sys = dir.join("sys");
    std::fs::create_dir_all(sys.join("class/net/can7")).unwrap();
    std::fs::create_dir_all(sys.join("devices/virtual/net")).unwrap();
    for cmd in RIG_COMMANDING {
        for iface in ["can7", "can8"] {
            let args = rig_command_args(cmd, &dir, iface);
            let (code, err) = run_args(&args, &sys);
            assert_eq!(code, Some(2), "{cmd} on {iface}: {err}");
            assert!(
                err.contains("--arm") && err.contains(&format!("`{iface}`")) && err.contains(cmd),
                "{cmd} on {iface}: {err}"
            );
            // Refused by the guard, not by a socket that was opened and failed.
            assert!(
                !err.contains("cannot open CAN interface"),
                "{cmd} on {iface}: {err}"
            );
            assert!(
                !dir.join("run.mcap").exists()
                    && !dir.join("plan-out").exists()
                    && !dir.join("identify-out").exists(),
                "{cmd} on {iface} wrote a log"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_deprecated_allow_real_rig_still_arms_and_says_so() {
    let dir = scratch("alias");
    let sys = dir.join("sys");
    std::fs::create_dir_all(sys.join("class/net/can7")).unwrap();
    for cmd in RIG_COMMANDING {
        let mut args = rig_command_args(cmd, &dir, "can7");
        if cmd == "run" {
            args.push("--no-log".into());
        }
        args.push("--allow-real-rig".into());
        let (code, err) = run_args(&args, &sys);
        assert!(
            err.contains("--allow-real-rig is deprecated"),
            "{cmd}: {err}"
        );
        // Past the guard: the (absent) interface is opened and that fails instead.
        assert!(
            err.contains("cannot open CAN interface `can7`"),
            "{cmd}: {code:?} {err}"
        );
        assert!(!err.contains("pass --arm"), "{cmd}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
