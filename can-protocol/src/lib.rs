#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]
//! halfcar-hil CAN protocol: frame layouts, scaling and AUTOSAR-style E2E
//! protection for the link between the real-time runner and the hydraulic
//! rig. `no_std`, no allocation, no dependencies; every type is `Copy`.
//!
//! * Classic CAN, 11-bit IDs, DLC 8, all signals little-endian.
//! * IDs are `base_id + offset` ([`CanIdMap`], default base `0x100`).
//! * Every frame: byte 0 = E2E CRC-8 (SAE J1850) over a per-frame 16-bit data
//!   ID and bytes 1..8; low nibble of byte 1 = 4-bit alive counter
//!   (see [`e2e`] for the checker and state-machine semantics).
//! * Encoding rejects NaN/±inf and out-of-range values ([`EncodeError`]);
//!   decoding verifies ID, DLC, CRC and declared ranges ([`DecodeError`]).
//!
//! # ID map and direction
//!
//! | offset | default ID | DBC name              | Rust type                  | sender → receiver | data ID  |
//! |-------:|-----------:|-----------------------|----------------------------|-------------------|----------|
//! | `0x00` | `0x100`    | `ActuatorCommand0`    | [`ActuatorCommand`] front  | Runner → Rig      | `0x4800` |
//! | `0x01` | `0x101`    | `ActuatorCommand1`    | [`ActuatorCommand`] rear   | Runner → Rig      | `0x4801` |
//! | `0x10` | `0x110`    | `ActuatorFeedback0`   | [`ActuatorFeedback`] front | Rig → Runner      | `0x4810` |
//! | `0x11` | `0x111`    | `ActuatorFeedback1`   | [`ActuatorFeedback`] rear  | Rig → Runner      | `0x4811` |
//! | `0x20` | `0x120`    | `SensorFeedbackFront` | [`CornerSensorFeedback`]   | Runner → Ecu      | `0x4820` |
//! | `0x21` | `0x121`    | `SensorFeedbackRear`  | [`CornerSensorFeedback`]   | Runner → Ecu      | `0x4821` |
//! | `0x22` | `0x122`    | `SensorFeedbackBody`  | [`BodySensorFeedback`]     | Runner → Ecu      | `0x4822` |
//! | `0x30` | `0x130`    | `ControllerRequest0`  | [`ControllerRequest`] front| Ecu → Runner      | `0x4830` |
//! | `0x31` | `0x131`    | `ControllerRequest1`  | [`ControllerRequest`] rear | Ecu → Runner      | `0x4831` |
//! | `0x70` | `0x170`    | `RunnerStatus`        | [`NodeStatus`] runner      | Runner → Rig      | `0x4870` |
//! | `0x71` | `0x171`    | `RigStatus`           | [`NodeStatus`] rig         | Rig → Runner      | `0x4871` |
//!
//! The base ID may be anything up to [`CanIdMap::MAX_BASE_ID`] (`0x78E`).
//! Data IDs (`0x4800 | offset`) do not depend on the base ID. The sensor
//! frames carry what a controller under test (an ECU, [`Node::Ecu`]) needs to
//! compute the skyhook error signals of both corners; it answers each cycle's
//! sensor frames with one [`ControllerRequest`] per axle. The ECU may sit on
//! the rig's bus or on a bus of its own (with its own base ID).
//! [`CanIdMap::rx_ids`] gives the exact receive list of each node for a
//! `CAN_RAW_FILTER`, [`CanIdMap::rx_ids_from`] the list of one peer.
//!
//! # Payload layouts
//!
//! Bit positions are DBC start bits (LSB position in the little-endian 64-bit
//! payload word); `s`/`u` = signed/unsigned; physical = raw × factor. Bits not
//! listed are reserved: written as 0, ignored on decode (but covered by CRC).
//! Every frame starts with `crc` (bits 0..8, u8) and `alive_counter`
//! (bits 8..12, u4).
//!
//! | frame               | signal                    | bits   | type | factor  | range               | unit    |
//! |---------------------|---------------------------|--------|------|---------|---------------------|---------|
//! | `ActuatorCommand*`  | `mode`                    | 12..16 | u4   | 1       | 0..2 ([`ActuatorMode`]) |     |
//! |                     | `force_setpoint_n`        | 16..40 | s24  | 0.01    | −20000 .. 20000     | N       |
//! | `ActuatorFeedback*` | `mode`                    | 12..16 | u4   | 1       | 0..2                |         |
//! |                     | `measured_force_n`        | 16..40 | s24  | 0.01    | −20000 .. 20000     | N       |
//! |                     | `displacement_m`          | 40..56 | s16  | 0.00001 | −0.32768 .. 0.32767 | m       |
//! |                     | `enabled` … `pressure_low`| 56..62 | 6×u1 | 1       | 0..1 ([`ActuatorFlags`]) |    |
//! |                     | `pressure_off`            | 62     | u1   | 1       | 0..1 (with `pressure_low`: [`HydraulicPressure`]) | |
//! | `SensorFeedbackFront/Rear` | `body_velocity_mps` | 16..32 | s16 | 0.0001 | −3.2768 .. 3.2767 | m/s  |
//! |                     | `suspension_velocity_mps` | 32..50 | s18  | 0.0001  | −13.1072 .. 13.1071 | m/s     |
//! |                     | `suspension_deflection_m` | 50..64 | s14  | 0.00005 | −0.4096 .. 0.40955  | m       |
//! | `SensorFeedbackBody`| `body_accel_mps2`         | 16..32 | s16  | 0.002   | −65.536 .. 65.534   | m/s^2   |
//! |                     | `pitch_rate_radps`        | 32..48 | s16  | 0.0002  | −6.5536 .. 6.5534   | rad/s   |
//! |                     | `heave_velocity_mps`      | 48..64 | s16  | 0.0001  | −3.2768 .. 3.2767   | m/s     |
//! | `ControllerRequest*` | `sensor_counter`         | 12..16 | u4   | 1       | 0..15 (the `SensorFeedbackBody` counter answered) | |
//! |                     | `force_request_n`         | 16..40 | s24  | 0.01    | −83886.08 .. 83886.07 (not trusted: clipped by the runner) | N |
//! |                     | `valid`                   | 40     | u1   | 1       | 0..1                |         |
//! | `RunnerStatus`/`RigStatus` | `state`            | 12..15 | u3   | 1       | 0..3 ([`NodeState`]) |        |
//! | `RigStatus` only    | `estop`                   | 15     | u1   | 1       | 0..1 (`RunnerStatus`: reserved) |  |
//! |                     | `fault_code`              | 16..32 | u16  | 1       | 0 .. 65535          |         |
//! |                     | `uptime_ms`               | 32..64 | u32  | 1       | 0 .. 2³²−1          | ms      |
//!
//! The machine-readable version of this table is [`layout::MESSAGES`].
//!
//! `pressure_low`/`pressure_off` = (0, 0) High, (1, 0) Low, (1, 1) Off;
//! (0, 1) is invalid and fails to decode with
//! [`DecodeError::InvalidCombination`] naming the frame and `pressure_off`.
//! `estop` = 1 in `RigStatus` reports an open e-stop chain; the runner must
//! treat it as an immediate Disable, latched for the rest of the run (see
//! `docs/can.md` for what rt-runner implements).
//!
//! # DBC mapping
//!
//! `bench-configs/halfcar.dbc` describes the default base ID (`0x100`). Each
//! [`layout::MessageSpec`] is one `BO_` (name = [`FrameKind::dbc_name`], DLC 8,
//! transmitter = [`FrameKind::sender`], attribute `E2E_DataID` =
//! [`FrameKind::data_id`]); each [`layout::SignalSpec`] is one `SG_` with the
//! same name, start bit, length, `@1` (little-endian), `-`/`+` signedness,
//! `(factor,0)`, `[min|max]` = `raw_min*factor | raw_max*factor`, unit, and
//! `VAL_` tables for `mode` and `state`. The `crc` and `alive_counter`
//! signals are in the DBC too; DBC tools cannot compute this CRC themselves.
//! The test `tests/dbc_cantools.rs` compares this crate against the DBC with
//! Python `cantools` (layout, and values encoded/decoded in both directions).
//! For another base ID add `base_id - 0x100` to every DBC ID.
//!
//! # Receive path
//!
//! ```
//! use can_protocol::*;
//!
//! let ids = CanIdMap::new(0x100)?;
//! // Rig side: encode a feedback frame with a per-ID alive counter.
//! let mut tx_counter = AliveCounter::ZERO;
//! let fb = ActuatorFeedback {
//!     axle: Axle::Front,
//!     mode: ActuatorMode::Force,
//!     measured_force_n: -1234.56,
//!     displacement_m: 0.012,
//!     flags: ActuatorFlags {
//!         enabled: true,
//!         pressure: HydraulicPressure::High,
//!         ..Default::default()
//!     },
//! };
//! let frame = fb.encode(&ids, tx_counter.post_inc())?;
//! assert_eq!(frame.id, 0x110);
//!
//! // Runner side: one checker + state machine per expected ID.
//! let kind = FrameKind::ActuatorFeedback(Axle::Front);
//! let mut checker = E2eChecker::for_kind(kind, 3)?;
//! let mut sm = E2eStateMachine::new(E2eSmConfig { window_size: 4, min_ok_count: 1, max_error_count: 1 })?;
//! assert_eq!(ids.classify(frame.id), Some(kind));
//! let status = checker.check(Some(&frame));
//! assert_eq!(status, E2eStatus::Initial);
//! sm.update(status); // NoData -> Init
//! let frame2 = fb.encode(&ids, tx_counter.post_inc())?;
//! let status = checker.check(Some(&frame2));
//! assert_eq!(status, E2eStatus::Ok);
//! assert_eq!(sm.update(status), E2eSmState::Valid);
//! let (decoded, counter) = ActuatorFeedback::decode(&ids, &frame2)?;
//! assert_eq!(counter.value(), 1);
//! assert_eq!(decoded.measured_force_n, -1234.56);
//! # Ok::<(), Box<dyn core::error::Error>>(())
//! ```

mod crc;
pub mod e2e;
mod error;
mod frame;
mod ids;
pub mod layout;
mod messages;

pub use crc::{crc8_sae_j1850, e2e_crc, CRC8_CHECK, CRC8_INIT, CRC8_POLY, CRC8_XOR_OUT};
pub use e2e::{AliveCounter, E2eChecker, E2eSmConfig, E2eSmState, E2eStateMachine, E2eStatus};
pub use error::{ConfigError, DecodeError, EncodeError};
pub use frame::CanFrame;
pub use ids::{Axle, CanIdMap, FrameKind, IdList, Node, DEFAULT_BASE_ID, MAX_STANDARD_ID};
pub use messages::{
    ActuatorCommand, ActuatorFeedback, ActuatorFlags, ActuatorMode, BodySensorFeedback,
    ControllerRequest, CornerSensorFeedback, HydraulicPressure, Message, NodeState, NodeStatus,
};
