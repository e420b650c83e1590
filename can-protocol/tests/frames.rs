//! Encode/decode, range checks, error reporting and the ID map.

use can_protocol::layout::{self, SignalSpec};
use can_protocol::*;

const IDS: CanIdMap = CanIdMap::DEFAULT;

fn c(v: u8) -> AliveCounter {
    AliveCounter::new(v).unwrap()
}

/// Re-computes the CRC after a deliberate payload edit.
fn reseal(mut f: CanFrame, kind: FrameKind) -> CanFrame {
    f.data[0] = e2e_crc(kind.data_id(), &f.data);
    f
}

#[test]
fn id_map_default_and_offsets() {
    let expected = [
        0x100, 0x101, 0x110, 0x111, 0x120, 0x121, 0x122, 0x130, 0x131, 0x170, 0x171,
    ];
    for (kind, id) in FrameKind::ALL.iter().zip(expected) {
        assert_eq!(IDS.id(*kind), id, "{kind}");
        assert_eq!(IDS.classify(id), Some(*kind));
        assert_eq!(kind.data_id(), 0x4800 | (id - 0x100));
    }
    assert_eq!(CanIdMap::default(), IDS);
    assert_eq!(IDS.base_id(), DEFAULT_BASE_ID);
    for foreign in [
        0x000, 0x0FF, 0x102, 0x10F, 0x112, 0x123, 0x12F, 0x132, 0x16F, 0x172, 0x7FF,
    ] {
        assert_eq!(IDS.classify(foreign), None, "{foreign:#x}");
    }
}

#[test]
fn id_map_base_validation_and_shift() {
    assert_eq!(CanIdMap::MAX_BASE_ID, 0x78E);
    let top = CanIdMap::new(0x78E).unwrap();
    assert_eq!(top.id(FrameKind::Status(Node::Rig)), 0x7FF);
    let err = CanIdMap::new(0x78F).unwrap_err();
    assert_eq!(
        err,
        ConfigError::BaseIdTooLarge {
            base_id: 0x78F,
            max_base_id: 0x78E
        }
    );
    assert!(err.to_string().contains("0x78f"), "{err}");
    assert!(CanIdMap::new(0xFFFF).is_err());
    let m = CanIdMap::new(0x200).unwrap();
    assert_eq!(m.id(FrameKind::ActuatorFeedback(Axle::Rear)), 0x211);
    assert_eq!(
        m.classify(0x211),
        Some(FrameKind::ActuatorFeedback(Axle::Rear))
    );
    assert_eq!(m.classify(0x111), None);
    let zero = CanIdMap::new(0).unwrap();
    assert_eq!(
        zero.classify(0),
        Some(FrameKind::ActuatorCommand(Axle::Front))
    );
}

#[test]
fn rx_tx_lists_per_role() {
    assert_eq!(
        IDS.rx_ids(Node::Runner).as_slice(),
        &[0x110, 0x111, 0x130, 0x131, 0x171]
    );
    assert_eq!(IDS.rx_ids(Node::Rig).as_slice(), &[0x100, 0x101, 0x170]);
    assert_eq!(IDS.rx_ids(Node::Ecu).as_slice(), &[0x120, 0x121, 0x122]);
    assert_eq!(IDS.tx_ids(Node::Ecu).as_slice(), &[0x130, 0x131]);
    // One socket per peer: exact lists on a shared interface.
    assert_eq!(
        IDS.rx_ids_from(Node::Runner, Node::Rig).as_slice(),
        &[0x110, 0x111, 0x171]
    );
    assert_eq!(
        IDS.rx_ids_from(Node::Runner, Node::Ecu).as_slice(),
        &[0x130, 0x131]
    );
    assert_eq!(
        IDS.rx_ids_from(Node::Rig, Node::Runner),
        IDS.rx_ids(Node::Rig)
    );
    assert!(IDS.rx_ids_from(Node::Rig, Node::Ecu).is_empty());
    let mut tx: Vec<u16> = IDS.rx_ids(Node::Rig).iter().collect();
    tx.extend(&IDS.rx_ids(Node::Ecu));
    tx.sort_unstable();
    assert_eq!(IDS.tx_ids(Node::Runner).as_slice(), tx.as_slice());
    let mut all: Vec<u16> = Node::ALL
        .iter()
        .flat_map(|&n| IDS.rx_ids(n).as_slice().to_vec())
        .collect();
    all.sort_unstable();
    let want: Vec<u16> = FrameKind::ALL.iter().map(|k| IDS.id(*k)).collect();
    assert_eq!(all, want);
    for k in FrameKind::ALL {
        assert!(k.receiver().rx_kinds().contains(&k));
        assert!(k.sender().tx_kinds().contains(&k));
        assert_ne!(k.sender(), k.receiver());
    }
    assert_eq!(IDS.rx_ids(Node::Rig).len(), 3);
    assert!(!IDS.rx_ids(Node::Runner).is_empty());
}

#[test]
fn frame_kind_names() {
    let names: Vec<String> = FrameKind::ALL.iter().map(|k| k.to_string()).collect();
    assert_eq!(
        names,
        [
            "ActuatorCommand[0]",
            "ActuatorCommand[1]",
            "ActuatorFeedback[0]",
            "ActuatorFeedback[1]",
            "SensorFeedbackFront",
            "SensorFeedbackRear",
            "SensorFeedbackBody",
            "ControllerRequest[0]",
            "ControllerRequest[1]",
            "RunnerStatus",
            "RigStatus"
        ]
    );
    assert_eq!(
        FrameKind::ActuatorFeedback(Axle::Rear).dbc_name(),
        "ActuatorFeedback1"
    );
}

fn all_messages_at(pick: &dyn Fn(&SignalSpec) -> f64) -> Vec<Message> {
    let mut v: Vec<Message> = Vec::new();
    for axle in Axle::ALL {
        v.push(
            ActuatorCommand {
                axle,
                mode: ActuatorMode::Force,
                force_setpoint_n: pick(&layout::FORCE_SETPOINT_N),
            }
            .into(),
        );
        v.push(
            ActuatorFeedback {
                axle,
                mode: ActuatorMode::SafeRamp,
                measured_force_n: pick(&layout::MEASURED_FORCE_N),
                displacement_m: pick(&layout::DISPLACEMENT_M),
                flags: ActuatorFlags {
                    enabled: true,
                    saturated: false,
                    slew_limited: true,
                    fault: false,
                    overtravel: true,
                    pressure: match axle {
                        Axle::Front => HydraulicPressure::Low,
                        Axle::Rear => HydraulicPressure::High,
                    },
                },
            }
            .into(),
        );
        v.push(
            ControllerRequest {
                axle,
                sensor_counter: c(pick(&layout::SENSOR_COUNTER) as u8),
                force_request_n: pick(&layout::FORCE_REQUEST_N),
                valid: true,
            }
            .into(),
        );
        v.push(
            CornerSensorFeedback {
                axle,
                body_velocity_mps: pick(&layout::BODY_VELOCITY_MPS),
                suspension_velocity_mps: pick(&layout::SUSPENSION_VELOCITY_MPS),
                suspension_deflection_m: pick(&layout::SUSPENSION_DEFLECTION_M),
            }
            .into(),
        );
    }
    v.push(
        BodySensorFeedback {
            body_accel_mps2: pick(&layout::BODY_ACCEL_MPS2),
            pitch_rate_radps: pick(&layout::PITCH_RATE_RADPS),
            heave_velocity_mps: pick(&layout::HEAVE_VELOCITY_MPS),
        }
        .into(),
    );
    for node in [Node::Runner, Node::Rig] {
        v.push(
            NodeStatus {
                node,
                state: NodeState::Fault,
                fault_code: pick(&layout::FAULT_CODE) as u16,
                uptime_ms: pick(&layout::UPTIME_MS) as u32,
                // Reserved (always decoded false) in RunnerStatus.
                estop: node == Node::Rig,
            }
            .into(),
        );
    }
    v
}

#[test]
fn roundtrip_every_frame_at_extremes_is_exact() {
    let picks: [&dyn Fn(&SignalSpec) -> f64; 6] = [
        &|s| s.min(),
        &|s| s.max(),
        &|_| 0.0,
        &|s| s.to_physical(s.raw_min + 1),
        &|s| s.to_physical(s.raw_max - 1),
        &|s| if s.raw_min < 0 { -s.factor } else { 1.0 },
    ];
    for (i, pick) in picks.iter().enumerate() {
        let msgs = all_messages_at(*pick);
        assert_eq!(msgs.len(), FrameKind::ALL.len());
        for (j, msg) in msgs.iter().enumerate() {
            let counter = c(((i * 11 + j) % 16) as u8);
            let frame = msg.encode(&IDS, counter).unwrap();
            assert_eq!(frame.dlc, 8);
            assert_eq!(frame.id, IDS.id(msg.kind()));
            let (back, ctr) = Message::decode(&IDS, &frame).unwrap();
            // Values on the raw grid survive bit-exactly.
            assert_eq!(back, *msg, "pick {i}");
            assert_eq!(ctr, counter);
        }
    }
}

#[test]
fn known_encodings() {
    let f = ActuatorCommand {
        axle: Axle::Rear,
        mode: ActuatorMode::Force,
        force_setpoint_n: -1.0,
    }
    .encode(&IDS, c(5))
    .unwrap();
    assert_eq!(f.id, 0x101);
    // raw -100 = 0xFFFF9C as 24-bit little-endian; reserved bytes zero.
    assert_eq!(&f.data[1..], &[0x15, 0x9C, 0xFF, 0xFF, 0, 0, 0]);
    assert_eq!(f.data[0], e2e_crc(0x4801, &f.data));

    let f = NodeStatus {
        node: Node::Rig,
        state: NodeState::Running,
        fault_code: 0xBEEF,
        uptime_ms: 0x0102_0304,
        estop: false,
    }
    .encode(&IDS, c(15))
    .unwrap();
    assert_eq!(f.id, 0x171);
    assert_eq!(&f.data[1..], &[0x1F, 0xEF, 0xBE, 0x04, 0x03, 0x02, 0x01]);
}

#[test]
fn hydraulic_pressure_uses_bits_61_and_62() {
    let kind = FrameKind::ActuatorFeedback(Axle::Rear);
    for (p, byte7) in [
        (HydraulicPressure::High, 0x00),
        (HydraulicPressure::Low, 0x20),
        (HydraulicPressure::Off, 0x60),
    ] {
        let fb = ActuatorFeedback {
            axle: Axle::Rear,
            flags: ActuatorFlags {
                pressure: p,
                ..Default::default()
            },
            ..Default::default()
        };
        let f = fb.encode(&IDS, c(4)).unwrap();
        assert_eq!(f.data[7], byte7, "{p}");
        assert_eq!(ActuatorFeedback::decode(&IDS, &f).unwrap().0, fb);
    }
    // The default (what a rig that sets nothing sends) is Off, the safe value.
    let f = ActuatorFeedback::default().encode(&IDS, c(0)).unwrap();
    assert_eq!(f.data[7], 0x60);

    // pressure_off without pressure_low is undefined.
    let mut f = ActuatorFeedback {
        axle: Axle::Rear,
        ..Default::default()
    }
    .encode(&IDS, c(9))
    .unwrap();
    layout::PRESSURE_LOW.insert(&mut f.data, 0);
    let f = reseal(f, kind);
    let err = ActuatorFeedback::decode(&IDS, &f).unwrap_err();
    assert_eq!(
        err,
        DecodeError::InvalidCombination {
            id: 0x111,
            kind,
            field: "pressure_off",
            raw: 1,
            other: "pressure_low",
            other_raw: 0,
        }
    );
    assert_eq!(err, Message::decode(&IDS, &f).unwrap_err());
    assert_eq!(
        (err.id(), err.kind(), err.field()),
        (0x111, Some(kind), Some("pressure_off"))
    );
    assert_eq!(
        err.to_string(),
        "frame 0x111 (ActuatorFeedback[1]): field `pressure_off` = 1 is invalid together \
         with `pressure_low` = 0"
    );
    // The E2E checker alone still accepts it (the CRC is right): decoding is
    // what rejects it.
    let mut checker = E2eChecker::for_kind(kind, 3).unwrap();
    assert_eq!(checker.check(Some(&f)), E2eStatus::Initial);
}

#[test]
fn estop_is_bit_15_of_rig_status_only() {
    let rig = NodeStatus {
        node: Node::Rig,
        state: NodeState::Running,
        estop: true,
        ..Default::default()
    };
    let f = rig.encode(&IDS, c(3)).unwrap();
    assert_eq!(f.data[1], 0x93);
    assert_eq!(NodeStatus::decode(&IDS, &f).unwrap().0, rig);
    assert!(layout::MESSAGES[10].signal("estop").is_some());
    assert!(layout::MESSAGES[9].signal("estop").is_none());

    // RunnerStatus: the bit is reserved, written 0 and ignored on decode.
    let kind = FrameKind::Status(Node::Runner);
    let runner = NodeStatus {
        node: Node::Runner,
        estop: true,
        ..rig
    };
    let mut f = runner.encode(&IDS, c(3)).unwrap();
    assert_eq!(f.data[1], 0x13);
    let (back, _) = NodeStatus::decode(&IDS, &f).unwrap();
    assert_eq!(
        back,
        NodeStatus {
            estop: false,
            ..runner
        }
    );
    layout::ESTOP.insert(&mut f.data, 1);
    let (back, _) = NodeStatus::decode(&IDS, &reseal(f, kind)).unwrap();
    assert!(!back.estop);
    assert_eq!(back.state, NodeState::Running);
}

#[test]
fn rounding_is_to_nearest() {
    let enc = |v: f64| {
        let f = CornerSensorFeedback {
            body_velocity_mps: v,
            ..Default::default()
        }
        .encode(&IDS, c(0))
        .unwrap();
        CornerSensorFeedback::decode(&IDS, &f)
            .unwrap()
            .0
            .body_velocity_mps
    };
    assert_eq!(enc(1.23456), 1.2346);
    assert_eq!(enc(1.23454), 1.2345);
    assert_eq!(enc(-1.23456), -1.2346);
    assert_eq!(enc(-0.00004), 0.0);
    assert_eq!(enc(3.2767), 3.2767);
    for i in -300..300 {
        let v = f64::from(i) * 0.010_9;
        assert!((enc(v) - v).abs() <= 0.5e-4 + 1e-12, "{v}");
    }
}

#[test]
fn encode_rejects_out_of_range_and_non_finite() {
    // Every physical field of every message, just beyond each limit.
    let specs: [(&SignalSpec, FrameKind); 9] = [
        (
            &layout::FORCE_SETPOINT_N,
            FrameKind::ActuatorCommand(Axle::Front),
        ),
        (
            &layout::MEASURED_FORCE_N,
            FrameKind::ActuatorFeedback(Axle::Front),
        ),
        (
            &layout::DISPLACEMENT_M,
            FrameKind::ActuatorFeedback(Axle::Front),
        ),
        (
            &layout::BODY_VELOCITY_MPS,
            FrameKind::SensorFeedbackCorner(Axle::Front),
        ),
        (
            &layout::SUSPENSION_VELOCITY_MPS,
            FrameKind::SensorFeedbackCorner(Axle::Front),
        ),
        (
            &layout::SUSPENSION_DEFLECTION_M,
            FrameKind::SensorFeedbackCorner(Axle::Front),
        ),
        (&layout::BODY_ACCEL_MPS2, FrameKind::SensorFeedbackBody),
        (&layout::PITCH_RATE_RADPS, FrameKind::SensorFeedbackBody),
        (
            &layout::FORCE_REQUEST_N,
            FrameKind::ControllerRequest(Axle::Front),
        ),
    ];
    let mut tested = 0;
    for (spec, kind) in specs {
        let tiny = spec.factor * 1e-3;
        for bad in [
            spec.max() + tiny,
            spec.min() - tiny,
            spec.max() * 10.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ] {
            let pick = |s: &SignalSpec| if s.name == spec.name { bad } else { 0.0 };
            let msg = all_messages_at(&pick)
                .into_iter()
                .find(|m| m.kind() == kind)
                .unwrap();
            let err = msg.encode(&IDS, c(0)).unwrap_err();
            assert_eq!(err.field(), spec.name);
            let text = err.to_string();
            let head = format!(
                "frame {:#05x} ({kind}): field `{}`",
                IDS.id(kind),
                spec.name
            );
            assert!(text.starts_with(&head), "{text}");
            if bad.is_finite() {
                assert!(matches!(err, EncodeError::OutOfRange { .. }), "{err:?}");
                assert!(text.contains("outside declared range"), "{text}");
            } else {
                assert!(matches!(err, EncodeError::NotFinite { .. }), "{err:?}");
            }
            tested += 1;
        }
        // Exactly at the limits is fine.
        for ok in [spec.min(), spec.max()] {
            let pick = |s: &SignalSpec| if s.name == spec.name { ok } else { 0.0 };
            let msg = all_messages_at(&pick)
                .into_iter()
                .find(|m| m.kind() == kind)
                .unwrap();
            msg.encode(&IDS, c(0)).unwrap();
        }
    }
    assert_eq!(tested, 9 * 6);
    // heave_velocity_mps too.
    let err = BodySensorFeedback {
        heave_velocity_mps: 3.3,
        ..Default::default()
    }
    .encode(&IDS, c(0))
    .unwrap_err();
    assert_eq!(err.field(), "heave_velocity_mps");
    assert_eq!(
        err.to_string(),
        "frame 0x122 (SensorFeedbackBody): field `heave_velocity_mps` = 3.3 m/s outside \
         declared range [-3.2768, 3.2767] m/s; not encoded"
    );
}

#[test]
fn decode_names_the_field_out_of_range() {
    let kind = FrameKind::ActuatorFeedback(Axle::Front);
    let mut f = ActuatorFeedback::default().encode(&IDS, c(1)).unwrap();
    layout::MEASURED_FORCE_N.insert(&mut f.data, 2_000_001);
    let f = reseal(f, kind);
    let err = ActuatorFeedback::decode(&IDS, &f).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::FieldOutOfRange {
                id: 0x110,
                field: "measured_force_n",
                raw: 2_000_001,
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(err.id(), 0x110);
    assert_eq!(err.kind(), Some(kind));
    assert_eq!(
        err.to_string(),
        "frame 0x110 (ActuatorFeedback[0]): field `measured_force_n` = 20000.01 N \
         (raw 2000001) outside declared range [-20000, 20000] N"
    );

    // Undefined enumeration values.
    let mut f = ActuatorCommand::default().encode(&IDS, c(1)).unwrap();
    layout::ALIVE_COUNTER.insert(&mut f.data, 1);
    f.data[1] = 0x31; // mode 3
    let f = reseal(f, FrameKind::ActuatorCommand(Axle::Front));
    let err = Message::decode(&IDS, &f).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::FieldOutOfRange {
                field: "mode",
                raw: 3,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err
        .to_string()
        .starts_with("frame 0x100 (ActuatorCommand[0]): field `mode`"));

    let kind = FrameKind::Status(Node::Runner);
    let mut f = NodeStatus::default().encode(&IDS, c(2)).unwrap();
    layout::NODE_STATE.insert(&mut f.data, 4);
    let err = NodeStatus::decode(&IDS, &reseal(f, kind)).unwrap_err();
    assert!(matches!(
        err,
        DecodeError::FieldOutOfRange {
            id: 0x170,
            field: "state",
            ..
        }
    ));
}

#[test]
fn decode_wrong_dlc_crc_id_kind() {
    let good = ActuatorFeedback::default().encode(&IDS, c(0)).unwrap();
    let kind = FrameKind::ActuatorFeedback(Axle::Front);

    let mut short = good;
    short.dlc = 6;
    let err = ActuatorFeedback::decode(&IDS, &short).unwrap_err();
    assert_eq!(
        err,
        DecodeError::WrongDlc {
            id: 0x110,
            kind,
            expected: 8,
            got: 6
        }
    );
    assert_eq!(
        err.to_string(),
        "frame 0x110 (ActuatorFeedback[0]): wrong DLC 6, expected 8"
    );

    let mut bad = good;
    bad.data[4] ^= 0x01;
    let err = ActuatorFeedback::decode(&IDS, &bad).unwrap_err();
    let DecodeError::WrongCrc {
        id,
        computed,
        received,
        ..
    } = err
    else {
        panic!("{err:?}")
    };
    assert_eq!((id, received), (0x110, good.data[0]));
    assert_ne!(computed, received);
    assert!(err
        .to_string()
        .starts_with("frame 0x110 (ActuatorFeedback[0]): CRC mismatch"));

    // A frame sent under another kind's ID fails the CRC (different data ID).
    let mut moved = good;
    moved.id = 0x111;
    assert!(matches!(
        ActuatorFeedback::decode(&IDS, &moved),
        Err(DecodeError::WrongCrc { id: 0x111, .. })
    ));

    let mut foreign = good;
    foreign.id = 0x555;
    assert_eq!(
        Message::decode(&IDS, &foreign).unwrap_err(),
        DecodeError::UnknownId { id: 0x555 }
    );
    assert_eq!(DecodeError::UnknownId { id: 0x555 }.kind(), None);

    let err = ActuatorCommand::decode(&IDS, &good).unwrap_err();
    assert!(matches!(err, DecodeError::UnexpectedKind { id: 0x110, .. }));
    assert_eq!(
        err.to_string(),
        "frame 0x110 (ActuatorFeedback[0]): not a frame of type ActuatorCommand"
    );
    assert!(BodySensorFeedback::decode(&IDS, &good).is_err());
    assert!(CornerSensorFeedback::decode(&IDS, &good).is_err());
    assert!(NodeStatus::decode(&IDS, &good).is_err());

    // A different base ID does not accept default-base frames.
    let other = CanIdMap::new(0x300).unwrap();
    assert!(matches!(
        Message::decode(&other, &good),
        Err(DecodeError::UnknownId { id: 0x110 })
    ));
}

#[test]
fn reserved_bits_are_zero_ignored_on_decode_but_crc_protected() {
    let kind = FrameKind::ActuatorCommand(Axle::Front);
    let cmd = ActuatorCommand {
        mode: ActuatorMode::Force,
        force_setpoint_n: 8000.0,
        ..Default::default()
    };
    let f = cmd.encode(&IDS, c(3)).unwrap();
    assert_eq!(&f.data[5..], &[0, 0, 0]);
    let mut r = f;
    r.data[7] = 0xA5;
    assert!(matches!(
        ActuatorCommand::decode(&IDS, &r),
        Err(DecodeError::WrongCrc { .. })
    ));
    let (back, _) = ActuatorCommand::decode(&IDS, &reseal(r, kind)).unwrap();
    assert_eq!(back, cmd);
}

#[test]
fn scalings_meet_requirements() {
    // Force: at least ±8 kN with ≤ 0.5 N resolution.
    for s in [layout::FORCE_SETPOINT_N, layout::MEASURED_FORCE_N] {
        assert!(s.min() <= -8000.0 && s.max() >= 8000.0 && s.factor <= 0.5);
        assert_eq!(s.unit, "N");
    }
    // Velocities: ±~3 m/s at ~0.1 mm/s.
    for s in [
        layout::BODY_VELOCITY_MPS,
        layout::SUSPENSION_VELOCITY_MPS,
        layout::HEAVE_VELOCITY_MPS,
    ] {
        assert!(s.min() <= -3.0 && s.max() >= 3.0 && s.factor <= 1e-4);
    }
    assert!(layout::BODY_ACCEL_MPS2.max() >= 60.0 && layout::BODY_ACCEL_MPS2.min() <= -60.0);
    assert!(layout::PITCH_RATE_RADPS.max() >= 5.0 && layout::PITCH_RATE_RADPS.min() <= -5.0);
}

#[test]
fn can_frame_helpers() {
    let f = CanFrame::from_slice(0x123, &[1, 2, 3]).unwrap();
    assert_eq!(f.dlc, 3);
    assert_eq!(f.payload(), &[1, 2, 3]);
    assert_eq!(f.data, [1, 2, 3, 0, 0, 0, 0, 0]);
    assert!(CanFrame::from_slice(0x800, &[]).is_none());
    assert!(CanFrame::from_slice(0x1, &[0; 9]).is_none());
}

/// no_std / no alloc / no unsafe / no dependency, checked on the sources.
#[test]
fn crate_is_no_std_without_alloc_or_dependencies() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = std::fs::read_to_string(dir.join("src/lib.rs")).unwrap();
    assert!(lib.starts_with("#![no_std]\n"));
    assert!(lib.contains("#![forbid(unsafe_code)]"));
    assert!(lib.contains("#![deny(missing_docs)]"));
    for entry in std::fs::read_dir(dir.join("src")).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        for banned in ["extern crate", "alloc::", "std::"] {
            assert!(!text.contains(banned), "{} uses `{banned}`", path.display());
        }
    }
    let toml = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
    let deps = toml.split("[dependencies]").nth(1).unwrap_or("");
    assert!(
        deps.lines()
            .take_while(|l| !l.starts_with('['))
            .all(|l| l.trim().is_empty()),
        "can-protocol must stay dependency-free"
    );
}

#[test]
fn controller_request_carries_any_force_the_signal_can_hold() {
    // An ECU asking for 50 kN is representable (the runner clips it, it does not
    // drop it), and the echo of the sensor counter survives.
    let req = ControllerRequest {
        axle: Axle::Rear,
        sensor_counter: c(11),
        force_request_n: 50_000.0,
        valid: true,
    };
    let f = req.encode(&IDS, c(4)).unwrap();
    assert_eq!(f.id, 0x131);
    assert_eq!(f.data[1], 0xB4);
    assert_eq!(f.data[5], 1, "valid is bit 40");
    assert_eq!(f.data[0], e2e_crc(0x4831, &f.data));
    assert_eq!(ControllerRequest::decode(&IDS, &f).unwrap(), (req, c(4)));
    // Beyond the 24-bit signal it is an encode error naming the field.
    let err = ControllerRequest {
        force_request_n: -90_000.0,
        ..req
    }
    .encode(&IDS, c(0))
    .unwrap_err();
    assert_eq!(err.field(), "force_request_n");
    // A flipped bit is a CRC error, as for every frame.
    let mut bad = f;
    bad.data[3] ^= 0x10;
    assert!(matches!(
        ControllerRequest::decode(&IDS, &bad),
        Err(DecodeError::WrongCrc { .. })
    ));
}
