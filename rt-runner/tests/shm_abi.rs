//! The shm wire ABI: `include/halfcar_shm.h` against `wire.rs`.
//!
//! * the Rust layout against fixed constants (a field moved in `wire.rs` fails here);
//! * `tests/c/layout_check.c`, compiled with `cc` against the header, against the Rust
//!   layout, flags, names, QoS and the fingerprint (a field moved in the header fails);
//! * the type names iceoryx2 sees against the header's.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use iceoryx2::prelude::ZeroCopySend;
use rt_runner::config::BenchConfig;
use rt_runner::transport::shm::service::{node_name, qos, Role, ServiceNames};
use rt_runner::transport::shm::wire::{self, *};

/// `(field, offset, size)`.
type Field = (&'static str, usize, usize);

/// The v3 layout, written out: `(struct, size, fields)`.
const EXPECTED: [(&str, usize, &[Field]); 3] = [
    (
        "halfcar_sensor_feedback_sample",
        208,
        &[
            ("abi_version", 0, 4),
            ("flags", 4, 4),
            ("seq", 8, 8),
            ("runner_mono_ns", 16, 8),
            ("config_fingerprint", 24, 8),
            ("body_corner_velocity_mps", 32, 16),
            ("suspension_velocity_mps", 48, 16),
            ("body_acc_mps2", 64, 8),
            ("pitch_rate_radps", 72, 8),
            ("state", 80, 64),
            ("actuator_force_n", 144, 16),
            ("measurements", 160, 48),
        ],
    ),
    (
        "halfcar_actuator_command_sample",
        152,
        &[
            ("abi_version", 0, 4),
            ("flags", 4, 4),
            ("seq", 8, 8),
            ("runner_mono_ns", 16, 8),
            ("config_fingerprint", 24, 8),
            ("peer_rx_mono_ns", 32, 8),
            ("peer_tx_mono_ns", 40, 8),
            ("force_n", 48, 16),
            ("enabled", 64, 2),
            ("reserved", 66, 6),
            ("error_mps", 72, 16),
            ("p_n", 88, 16),
            ("i_n", 104, 16),
            ("d_n", 120, 16),
            ("unsaturated_n", 136, 16),
        ],
    ),
    (
        "halfcar_actuator_feedback_sample",
        56,
        &[
            ("abi_version", 0, 4),
            ("flags", 4, 4),
            ("seq", 8, 8),
            ("runner_mono_ns", 16, 8),
            ("config_fingerprint", 24, 8),
            ("rig_mono_ns", 32, 8),
            ("measured_force_n", 40, 16),
        ],
    ),
];

#[test]
fn the_rust_layout_is_the_documented_one_without_hidden_padding() {
    assert_eq!(ABI_VERSION, 3);
    for (l, (name, size, fields)) in wire::layouts().iter().zip(EXPECTED) {
        assert_eq!(l.name, name);
        assert_eq!((l.size, l.align), (size, 8), "{name}");
        let got: Vec<Field> = l.fields.clone();
        assert_eq!(got, fields.to_vec(), "{name}");
        // Every byte belongs to a named field: no implicit padding anywhere.
        let mut end = 0;
        for (f, off, sz) in &got {
            assert_eq!(*off, end, "{name}.{f}: implicit padding before it");
            end = off + sz;
        }
        assert_eq!(end, size, "{name}: implicit padding at the end");
    }
    // A default sample is zero but for the ABI version.
    assert_eq!(SensorFeedbackSample::default().abi_version, ABI_VERSION);
    assert_eq!(ActuatorCommandSample::default().abi_version, ABI_VERSION);
    assert_eq!(ActuatorFeedbackSample::default().abi_version, ABI_VERSION);
}

#[test]
fn iceoryx2_sees_the_type_names_of_the_header() {
    // SAFETY: `type_name` only returns the `#[type_name]` string.
    let names = unsafe {
        [
            SensorFeedbackSample::type_name(),
            ActuatorCommandSample::type_name(),
            ActuatorFeedbackSample::type_name(),
        ]
    };
    assert_eq!(
        names,
        [SENSOR_TYPE_NAME, COMMAND_TYPE_NAME, FEEDBACK_TYPE_NAME]
    );
    for n in names {
        assert!(n.ends_with(&format!(".v{ABI_VERSION}")), "{n}");
    }
}

/// Compiles and runs `tests/c/layout_check.c`; its output as `kind name -> values`.
fn c_facts() -> BTreeMap<String, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out_dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let exe = out_dir.join("halfcar_layout_check");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let build = Command::new(&cc)
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I"])
        .arg(root.join("include"))
        .arg(root.join("tests/c/layout_check.c"))
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("`{cc}` is needed to check include/halfcar_shm.h: {e}"));
    assert!(
        build.status.success(),
        "tests/c/layout_check.c does not compile against include/halfcar_shm.h:\n{}",
        String::from_utf8_lossy(&build.stderr)
    );
    let run = Command::new(&exe).output().unwrap();
    assert!(run.status.success());
    let mut facts = BTreeMap::new();
    for line in String::from_utf8(run.stdout).unwrap().lines() {
        let mut it = line.splitn(3, ' ');
        let (kind, name, rest) = (it.next().unwrap(), it.next().unwrap(), it.next().unwrap());
        let key = match kind {
            "field" => {
                let (field, v) = rest.split_once(' ').unwrap();
                let prev = facts.insert(format!("field {name}.{field}"), v.to_string());
                assert!(prev.is_none(), "{line}");
                continue;
            }
            _ => format!("{kind} {name}"),
        };
        assert!(facts.insert(key, rest.to_string()).is_none(), "{line}");
    }
    facts
}

#[test]
fn the_c_header_matches_the_rust_side() {
    let c = c_facts();
    let mut expected = BTreeMap::new();
    let mut put = |k: String, v: String| {
        expected.insert(k, v);
    };
    for l in wire::layouts() {
        put(
            format!("struct {}", l.name),
            format!("{} {}", l.size, l.align),
        );
        for (f, off, sz) in &l.fields {
            put(format!("field {}.{f}", l.name), format!("{off} {sz}"));
        }
    }
    let consts: [(&str, u64); 20] = [
        ("ABI_VERSION", ABI_VERSION.into()),
        ("FLAG_HELLO", FLAG_HELLO.into()),
        ("FLAG_STOP", FLAG_STOP.into()),
        ("FLAG_BODY_ACC_VALID", FLAG_BODY_ACC_VALID.into()),
        ("FLAG_ENVELOPE_VIOLATION", FLAG_ENVELOPE_VIOLATION.into()),
        ("FLAG_RIG_SAFE_STATE", FLAG_RIG_SAFE_STATE.into()),
        ("FLAG_RIG_ENABLED_FRONT", FLAG_RIG_ENABLED_FRONT.into()),
        ("FLAG_RIG_ENABLED_REAR", FLAG_RIG_ENABLED_REAR.into()),
        ("FLAG_PRESSURE_LOW", FLAG_PRESSURE_LOW.into()),
        ("FLAG_RUNNER_FAULT", FLAG_RUNNER_FAULT.into()),
        ("FLAG_PLANT_STATE_VALID", FLAG_PLANT_STATE_VALID.into()),
        ("HELLO_SEQ_BASE", HELLO_SEQ_BASE),
        ("STOP_SEQ", STOP_SEQ),
        ("QOS_MAX_PUBLISHERS", qos::MAX_PUBLISHERS as u64),
        ("QOS_MAX_SUBSCRIBERS", qos::MAX_SUBSCRIBERS as u64),
        ("QOS_MAX_NODES", qos::MAX_NODES as u64),
        ("QOS_HISTORY_SIZE", qos::HISTORY_SIZE as u64),
        (
            "QOS_SUBSCRIBER_MAX_BUFFER_SIZE",
            qos::SUBSCRIBER_MAX_BUFFER_SIZE as u64,
        ),
        (
            "QOS_SUBSCRIBER_MAX_BORROWED_SAMPLES",
            qos::SUBSCRIBER_MAX_BORROWED_SAMPLES as u64,
        ),
        ("QOS_SAFE_OVERFLOW", qos::SAFE_OVERFLOW.into()),
    ];
    for (n, v) in consts {
        put(format!("const HALFCAR_SHM_{n}"), v.to_string());
    }
    let names = ServiceNames::new("shm0");
    for (n, v) in [
        ("SENSOR_TYPE_NAME", SENSOR_TYPE_NAME.to_string()),
        ("COMMAND_TYPE_NAME", COMMAND_TYPE_NAME.to_string()),
        ("FEEDBACK_TYPE_NAME", FEEDBACK_TYPE_NAME.to_string()),
        ("SERVICE_CONTROLLER_SENSOR", names.controller_sensor),
        ("SERVICE_CONTROLLER_COMMAND", names.controller_command),
        ("SERVICE_RIG_COMMAND", names.rig_command),
        ("SERVICE_RIG_FEEDBACK", names.rig_feedback),
        ("SERVICE_RUNNER_LOCK", names.runner_lock),
        ("NODE_RUNNER", node_name(Role::Runner, "shm0")),
        ("NODE_CONTROLLER", node_name(Role::Controller, "shm0")),
        ("NODE_RIG", node_name(Role::Rig, "shm0")),
    ] {
        put(format!("name HALFCAR_SHM_{n}"), v);
    }
    // The header's fingerprint functions, on the paper configuration.
    let setup = BenchConfig::paper_default().model_setup().unwrap();
    put(
        "fingerprint controller".into(),
        format!("{:016x}", controller_fingerprint(&setup)),
    );
    put(
        "fingerprint rig".into(),
        format!("{:016x}", rig_fingerprint(&setup)),
    );

    let mut diffs = Vec::new();
    for k in c.keys().chain(expected.keys()) {
        let (a, b) = (c.get(k), expected.get(k));
        if a != b
            && !diffs
                .iter()
                .any(|d: &String| d.starts_with(&format!("{k}:")))
        {
            diffs.push(format!("{k}: C {a:?}, Rust {b:?}"));
        }
    }
    assert!(
        diffs.is_empty(),
        "include/halfcar_shm.h and wire.rs disagree:\n{}",
        diffs.join("\n")
    );
}
