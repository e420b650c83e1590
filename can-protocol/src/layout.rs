//! Bit layout and scaling of every signal: the single source of truth that the
//! encoders/decoders use and that `bench-configs/halfcar.dbc` must mirror.
//!
//! All signals are little-endian ("Intel", DBC `@1`). `start_bit` is the
//! position of the signal's least significant bit in the 64-bit little-endian
//! integer formed by payload bytes 0..8 (DBC start-bit convention for Intel
//! signals). Physical value = `raw * factor` (all offsets are 0).

use crate::ids::{Axle, FrameKind, Node};

/// Layout and scaling of one signal inside an 8-byte payload.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalSpec {
    /// Signal name, identical to the DBC signal name and the Rust field name.
    pub name: &'static str,
    /// DBC start bit (LSB position, little-endian).
    pub start_bit: u8,
    /// Length in bits (1..=32).
    pub bit_len: u8,
    /// Two's complement signed raw value (DBC `-`) or unsigned (DBC `+`).
    pub signed: bool,
    /// Physical value per raw LSB (DBC factor; the DBC offset is always 0).
    pub factor: f64,
    /// Raw LSBs per physical unit, `1 / factor` (an exact integer for every
    /// signal here, so `raw / per_unit` is the correctly rounded physical
    /// value).
    pub per_unit: f64,
    /// Smallest raw value accepted (declared DBC minimum = `raw_min * factor`).
    pub raw_min: i64,
    /// Largest raw value accepted (declared DBC maximum = `raw_max * factor`).
    pub raw_max: i64,
    /// Physical unit as written in the DBC (`""` for none).
    pub unit: &'static str,
    /// Value table (DBC `VAL_`) for enumerated signals, empty otherwise.
    pub choices: &'static [(i64, &'static str)],
}

impl SignalSpec {
    /// Declared physical minimum (`raw_min * factor`).
    pub fn min(&self) -> f64 {
        self.to_physical(self.raw_min)
    }

    /// Declared physical maximum (`raw_max * factor`).
    pub fn max(&self) -> f64 {
        self.to_physical(self.raw_max)
    }

    /// Physical value of a raw value (`raw / per_unit`, i.e. `raw * factor`).
    pub fn to_physical(&self, raw: i64) -> f64 {
        raw as f64 / self.per_unit
    }

    const fn mask(&self) -> u64 {
        if self.bit_len >= 64 {
            u64::MAX
        } else {
            (1u64 << self.bit_len) - 1
        }
    }

    /// Extracts the raw (sign-extended if signed) value from a payload.
    pub const fn extract(&self, data: &[u8; 8]) -> i64 {
        let word = u64::from_le_bytes(*data);
        let mask = self.mask();
        let u = (word >> self.start_bit) & mask;
        if self.signed && self.bit_len < 64 && (u >> (self.bit_len - 1)) & 1 == 1 {
            (u | !mask) as i64
        } else {
            u as i64
        }
    }

    /// Writes the raw value (two's complement truncated to `bit_len`) into a
    /// payload, leaving all other bits untouched. Range checking is the
    /// caller's job.
    pub const fn insert(&self, data: &mut [u8; 8], raw: i64) {
        let mut word = u64::from_le_bytes(*data);
        let mask = self.mask();
        word &= !(mask << self.start_bit);
        word |= ((raw as u64) & mask) << self.start_bit;
        *data = word.to_le_bytes();
    }
}

/// Layout of one message (one CAN ID).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MessageSpec {
    /// The frame kind this spec describes.
    pub kind: FrameKind,
    /// DBC message name (e.g. `ActuatorCommand0`).
    pub name: &'static str,
    /// CAN ID offset from [`crate::CanIdMap::base_id`].
    pub offset: u16,
    /// 16-bit E2E data ID fed into the CRC (DBC attribute `E2E_DataID`).
    pub data_id: u16,
    /// Transmitting node (DBC message transmitter).
    pub sender: Node,
    /// Receiving node (DBC signal receiver of every signal).
    pub receiver: Node,
    /// All signals, including `crc` and `alive_counter`, ordered by start bit.
    pub signals: &'static [SignalSpec],
}

impl MessageSpec {
    /// The signal called `name`, `None` if this message has none.
    pub fn signal(&self, name: &str) -> Option<&'static SignalSpec> {
        self.signals.iter().find(|s| s.name == name)
    }
}

/// Payload length of every frame (classic CAN, DLC 8).
pub const DLC: u8 = 8;

/// Base of the E2E data IDs: `data_id = DATA_ID_BASE | offset`.
pub const DATA_ID_BASE: u16 = 0x4800;

const fn unsigned(name: &'static str, start_bit: u8, bit_len: u8, raw_max: i64) -> SignalSpec {
    SignalSpec {
        name,
        start_bit,
        bit_len,
        signed: false,
        factor: 1.0,
        per_unit: 1.0,
        raw_min: 0,
        raw_max,
        unit: "",
        choices: &[],
    }
}

const fn flag(name: &'static str, start_bit: u8) -> SignalSpec {
    unsigned(name, start_bit, 1, 1)
}

/// Signed signal using its whole two's complement raw range, factor
/// `1 / per_unit`.
const fn scaled_full(
    name: &'static str,
    start_bit: u8,
    bit_len: u8,
    per_unit: u32,
    unit: &'static str,
) -> SignalSpec {
    let half = 1i64 << (bit_len - 1);
    SignalSpec {
        name,
        start_bit,
        bit_len,
        signed: true,
        factor: 1.0 / per_unit as f64,
        per_unit: per_unit as f64,
        raw_min: -half,
        raw_max: half - 1,
        unit,
        choices: &[],
    }
}

/// E2E CRC byte (byte 0) of every frame.
pub const CRC: SignalSpec = unsigned("crc", 0, 8, 255);
/// E2E 4-bit alive counter (low nibble of byte 1) of every frame.
pub const ALIVE_COUNTER: SignalSpec = unsigned("alive_counter", 8, 4, 15);

/// Actuator mode (high nibble of byte 1) in command and feedback frames.
pub const MODE: SignalSpec = SignalSpec {
    choices: &[(0, "Disabled"), (1, "Force"), (2, "SafeRamp")],
    ..unsigned("mode", 12, 4, 2)
};
/// Commanded actuator force, N (24-bit signed, 0.01 N, ±20 kN declared).
pub const FORCE_SETPOINT_N: SignalSpec = SignalSpec {
    raw_min: -2_000_000,
    raw_max: 2_000_000,
    ..scaled_full("force_setpoint_n", 16, 24, 100, "N")
};
/// Measured actuator force, N (24-bit signed, 0.01 N, ±20 kN declared).
pub const MEASURED_FORCE_N: SignalSpec = SignalSpec {
    name: "measured_force_n",
    ..FORCE_SETPOINT_N
};
/// Piston displacement, m (16-bit signed, 10 µm, ±0.327 m).
pub const DISPLACEMENT_M: SignalSpec = scaled_full("displacement_m", 40, 16, 100_000, "m");
/// Status flag: actuator output stage enabled.
pub const ENABLED: SignalSpec = flag("enabled", 56);
/// Status flag: force demand exceeded the actuator capability (output clipped).
pub const SATURATED: SignalSpec = flag("saturated", 57);
/// Status flag: force demand rate was limited by the slew-rate limiter.
pub const SLEW_LIMITED: SignalSpec = flag("slew_limited", 58);
/// Status flag: actuator fault latched (details in the rig status fault code).
pub const FAULT: SignalSpec = flag("fault", 59);
/// Status flag: piston near or beyond its travel limit.
pub const OVERTRAVEL: SignalSpec = flag("overtravel", 60);
/// Hydraulic pressure bit 1 of 2: supply pressure below its operating
/// threshold (set for both [`crate::HydraulicPressure::Low`] and
/// [`crate::HydraulicPressure::Off`]).
pub const PRESSURE_LOW: SignalSpec = flag("pressure_low", 61);
/// Hydraulic pressure bit 2 of 2: supply off ([`crate::HydraulicPressure::Off`];
/// only valid together with `pressure_low` = 1).
pub const PRESSURE_OFF: SignalSpec = flag("pressure_off", 62);

/// Absolute vertical body velocity at the corner, m/s (16-bit, 0.1 mm/s).
pub const BODY_VELOCITY_MPS: SignalSpec = scaled_full("body_velocity_mps", 16, 16, 10_000, "m/s");
/// Relative suspension velocity (body minus wheel), m/s (18-bit, 0.1 mm/s, ±13.1 m/s:
/// the paper's pothole reaches 6 m/s at the wheel).
pub const SUSPENSION_VELOCITY_MPS: SignalSpec =
    scaled_full("suspension_velocity_mps", 32, 18, 10_000, "m/s");
/// Suspension deflection (body minus wheel, from static), m (14-bit, 50 µm, ±0.41 m).
pub const SUSPENSION_DEFLECTION_M: SignalSpec =
    scaled_full("suspension_deflection_m", 50, 14, 20_000, "m");

/// Vertical body acceleration at the centre of gravity, m/s² (16-bit, 2 mm/s²).
pub const BODY_ACCEL_MPS2: SignalSpec = scaled_full("body_accel_mps2", 16, 16, 500, "m/s^2");
/// Body pitch rate, rad/s (16-bit, 0.2 mrad/s).
pub const PITCH_RATE_RADPS: SignalSpec = scaled_full("pitch_rate_radps", 32, 16, 5_000, "rad/s");
/// Vertical (heave) body velocity at the centre of gravity, m/s (16-bit, 0.1 mm/s).
pub const HEAVE_VELOCITY_MPS: SignalSpec = scaled_full("heave_velocity_mps", 48, 16, 10_000, "m/s");

/// Alive counter of the `SensorFeedbackBody` frame a `ControllerRequest` answers (high
/// nibble of byte 1): the runner uses only the answer to its newest sensor frames.
pub const SENSOR_COUNTER: SignalSpec = unsigned("sensor_counter", 12, 4, 15);
/// Force the ECU requests, N (24-bit signed, 0.01 N, the command frames' scaling). Its
/// declared range is the whole raw range (±83 886 N): an ECU's request is never trusted to
/// be inside the rig's limits, so an absurd one decodes and is clipped by the envelope.
pub const FORCE_REQUEST_N: SignalSpec = scaled_full("force_request_n", 16, 24, 100, "N");
/// The ECU's request is valid (its control law ran on valid sensor frames); a request
/// with `valid = 0` is not used.
pub const REQUEST_VALID: SignalSpec = flag("valid", 40);

/// Node state (bits 12..15 of byte 1) in status frames.
pub const NODE_STATE: SignalSpec = SignalSpec {
    choices: &[(0, "Init"), (1, "Running"), (2, "SafeState"), (3, "Fault")],
    ..unsigned("state", 12, 3, 3)
};
/// Rig e-stop chain open (bit 15, MSB of byte 1), `RigStatus` only; in
/// `RunnerStatus` the bit is reserved.
pub const ESTOP: SignalSpec = flag("estop", 15);
/// Node fault code (0 = none), 16-bit unsigned.
pub const FAULT_CODE: SignalSpec = unsigned("fault_code", 16, 16, 0xFFFF);
/// Node uptime, ms (32-bit unsigned, wraps after ~49.7 days).
pub const UPTIME_MS: SignalSpec = SignalSpec {
    unit: "ms",
    ..unsigned("uptime_ms", 32, 32, 0xFFFF_FFFF)
};

const ACTUATOR_COMMAND_SIGNALS: &[SignalSpec] = &[CRC, ALIVE_COUNTER, MODE, FORCE_SETPOINT_N];
const ACTUATOR_FEEDBACK_SIGNALS: &[SignalSpec] = &[
    CRC,
    ALIVE_COUNTER,
    MODE,
    MEASURED_FORCE_N,
    DISPLACEMENT_M,
    ENABLED,
    SATURATED,
    SLEW_LIMITED,
    FAULT,
    OVERTRAVEL,
    PRESSURE_LOW,
    PRESSURE_OFF,
];
const SENSOR_CORNER_SIGNALS: &[SignalSpec] = &[
    CRC,
    ALIVE_COUNTER,
    BODY_VELOCITY_MPS,
    SUSPENSION_VELOCITY_MPS,
    SUSPENSION_DEFLECTION_M,
];
const SENSOR_BODY_SIGNALS: &[SignalSpec] = &[
    CRC,
    ALIVE_COUNTER,
    BODY_ACCEL_MPS2,
    PITCH_RATE_RADPS,
    HEAVE_VELOCITY_MPS,
];
const CONTROLLER_REQUEST_SIGNALS: &[SignalSpec] = &[
    CRC,
    ALIVE_COUNTER,
    SENSOR_COUNTER,
    FORCE_REQUEST_N,
    REQUEST_VALID,
];
const RUNNER_STATUS_SIGNALS: &[SignalSpec] =
    &[CRC, ALIVE_COUNTER, NODE_STATE, FAULT_CODE, UPTIME_MS];
const RIG_STATUS_SIGNALS: &[SignalSpec] =
    &[CRC, ALIVE_COUNTER, NODE_STATE, ESTOP, FAULT_CODE, UPTIME_MS];

const fn msg(
    kind: FrameKind,
    name: &'static str,
    offset: u16,
    (sender, receiver): (Node, Node),
    signals: &'static [SignalSpec],
) -> MessageSpec {
    MessageSpec {
        kind,
        name,
        offset,
        data_id: DATA_ID_BASE | offset,
        sender,
        receiver,
        signals,
    }
}

const RUNNER_TO_RIG: (Node, Node) = (Node::Runner, Node::Rig);
const RIG_TO_RUNNER: (Node, Node) = (Node::Rig, Node::Runner);
const RUNNER_TO_ECU: (Node, Node) = (Node::Runner, Node::Ecu);
const ECU_TO_RUNNER: (Node, Node) = (Node::Ecu, Node::Runner);

/// Specs of all messages, in the order of [`FrameKind::ALL`].
pub const MESSAGES: [MessageSpec; 11] = [
    msg(
        FrameKind::ActuatorCommand(Axle::Front),
        "ActuatorCommand0",
        0x00,
        RUNNER_TO_RIG,
        ACTUATOR_COMMAND_SIGNALS,
    ),
    msg(
        FrameKind::ActuatorCommand(Axle::Rear),
        "ActuatorCommand1",
        0x01,
        RUNNER_TO_RIG,
        ACTUATOR_COMMAND_SIGNALS,
    ),
    msg(
        FrameKind::ActuatorFeedback(Axle::Front),
        "ActuatorFeedback0",
        0x10,
        RIG_TO_RUNNER,
        ACTUATOR_FEEDBACK_SIGNALS,
    ),
    msg(
        FrameKind::ActuatorFeedback(Axle::Rear),
        "ActuatorFeedback1",
        0x11,
        RIG_TO_RUNNER,
        ACTUATOR_FEEDBACK_SIGNALS,
    ),
    msg(
        FrameKind::SensorFeedbackCorner(Axle::Front),
        "SensorFeedbackFront",
        0x20,
        RUNNER_TO_ECU,
        SENSOR_CORNER_SIGNALS,
    ),
    msg(
        FrameKind::SensorFeedbackCorner(Axle::Rear),
        "SensorFeedbackRear",
        0x21,
        RUNNER_TO_ECU,
        SENSOR_CORNER_SIGNALS,
    ),
    msg(
        FrameKind::SensorFeedbackBody,
        "SensorFeedbackBody",
        0x22,
        RUNNER_TO_ECU,
        SENSOR_BODY_SIGNALS,
    ),
    msg(
        FrameKind::ControllerRequest(Axle::Front),
        "ControllerRequest0",
        0x30,
        ECU_TO_RUNNER,
        CONTROLLER_REQUEST_SIGNALS,
    ),
    msg(
        FrameKind::ControllerRequest(Axle::Rear),
        "ControllerRequest1",
        0x31,
        ECU_TO_RUNNER,
        CONTROLLER_REQUEST_SIGNALS,
    ),
    msg(
        FrameKind::Status(Node::Runner),
        "RunnerStatus",
        0x70,
        RUNNER_TO_RIG,
        RUNNER_STATUS_SIGNALS,
    ),
    msg(
        FrameKind::Status(Node::Rig),
        "RigStatus",
        0x71,
        RIG_TO_RUNNER,
        RIG_STATUS_SIGNALS,
    ),
];

/// Largest offset in [`MESSAGES`].
pub const MAX_OFFSET: u16 = 0x71;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_consistent() {
        let mut max = 0;
        for (i, m) in MESSAGES.iter().enumerate() {
            assert_eq!(m.kind, FrameKind::ALL[i], "{}", m.name);
            assert_eq!(m.kind.index(), i);
            assert!(m.offset > max || i == 0);
            max = m.offset;
            // Signals are sorted, non-overlapping, inside 64 bits, and the
            // declared raw range fits the bit width.
            let mut used = 0u64;
            assert_eq!(m.signals[0], CRC);
            assert_eq!(m.signals[1], ALIVE_COUNTER);
            for s in m.signals {
                assert!(s.bit_len >= 1 && s.bit_len <= 32, "{}", s.name);
                assert!(u32::from(s.start_bit) + u32::from(s.bit_len) <= 64);
                let bits = s.mask() << s.start_bit;
                assert_eq!(used & bits, 0, "{}.{} overlaps", m.name, s.name);
                used |= bits;
                let (lo, hi) = if s.signed {
                    (-(1i64 << (s.bit_len - 1)), (1i64 << (s.bit_len - 1)) - 1)
                } else {
                    (0, (1i64 << s.bit_len) - 1)
                };
                assert!(s.raw_min >= lo && s.raw_max <= hi && s.raw_min < s.raw_max);
                assert!(s.factor > 0.0);
                // per_unit is an exact integer and the reciprocal of factor.
                assert_eq!(s.per_unit, (s.per_unit as i64) as f64, "{}", s.name);
                assert!((s.per_unit * s.factor - 1.0).abs() < 1e-12, "{}", s.name);
            }
        }
        assert_eq!(max, MAX_OFFSET);
        for (i, a) in MESSAGES.iter().enumerate() {
            for b in &MESSAGES[i + 1..] {
                assert_ne!(a.offset, b.offset);
                assert_ne!(a.data_id, b.data_id);
                assert_ne!(a.name, b.name);
            }
        }
    }

    #[test]
    fn extract_insert_roundtrip_and_sign_extension() {
        let mut d = [0u8; 8];
        FORCE_SETPOINT_N.insert(&mut d, -1);
        assert_eq!(d, [0, 0, 0xFF, 0xFF, 0xFF, 0, 0, 0]);
        assert_eq!(FORCE_SETPOINT_N.extract(&d), -1);
        FORCE_SETPOINT_N.insert(&mut d, -2_000_000);
        assert_eq!(FORCE_SETPOINT_N.extract(&d), -2_000_000);
        DISPLACEMENT_M.insert(&mut d, 0x7FFF);
        assert_eq!(DISPLACEMENT_M.extract(&d), 0x7FFF);
        assert_eq!(FORCE_SETPOINT_N.extract(&d), -2_000_000);
        DISPLACEMENT_M.insert(&mut d, -0x8000);
        assert_eq!(DISPLACEMENT_M.extract(&d), -0x8000);
        assert_eq!(FORCE_SETPOINT_N.extract(&d), -2_000_000);
        let mut u = [0u8; 8];
        UPTIME_MS.insert(&mut u, 0xFFFF_FFFF);
        assert_eq!(UPTIME_MS.extract(&u), 0xFFFF_FFFF);
        assert_eq!(u, [0, 0, 0, 0, 0xFF, 0xFF, 0xFF, 0xFF]);
        ALIVE_COUNTER.insert(&mut d, 0xA);
        MODE.insert(&mut d, 0x2);
        assert_eq!(d[1], 0x2A);
        assert_eq!(ALIVE_COUNTER.extract(&d), 0xA);
        // Little-endian byte order.
        let mut d = [0u8; 8];
        BODY_VELOCITY_MPS.insert(&mut d, 0x1234);
        assert_eq!(&d[2..4], &[0x34, 0x12]);
    }
}
