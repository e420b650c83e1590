//! Typed messages with range-checked encode / checked decode.

use core::fmt;

use crate::crc::e2e_crc;
use crate::e2e::AliveCounter;
use crate::error::{DecodeError, EncodeError};
use crate::frame::CanFrame;
use crate::ids::{Axle, CanIdMap, FrameKind, Node};
use crate::layout::{self, SignalSpec, DLC};

/// Operating mode of one actuator (signal `mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ActuatorMode {
    /// Output stage off, no force (raw 0).
    #[default]
    Disabled = 0,
    /// Closed-loop force control to `force_setpoint_n` (raw 1).
    Force = 1,
    /// Ramp the actual force to zero at the rig's safe slew rate, then hold
    /// zero; `force_setpoint_n` is ignored (send 0) (raw 2).
    SafeRamp = 2,
}

impl ActuatorMode {
    /// Raw signal value.
    pub const fn raw(self) -> u8 {
        self as u8
    }

    /// Mode for a raw value, `None` if undefined.
    pub const fn from_raw(raw: u8) -> Option<Self> {
        match raw {
            0 => Some(ActuatorMode::Disabled),
            1 => Some(ActuatorMode::Force),
            2 => Some(ActuatorMode::SafeRamp),
            _ => None,
        }
    }
}

/// State of a node, reported in its status/heartbeat frame (signal `state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum NodeState {
    /// Starting up, not ready (raw 0).
    #[default]
    Init = 0,
    /// Operating normally (raw 1).
    Running = 1,
    /// Safe state: actuators ramped down / disabled (raw 2).
    SafeState = 2,
    /// Fault latched; see `fault_code` (raw 3).
    Fault = 3,
}

impl NodeState {
    /// Raw signal value.
    pub const fn raw(self) -> u8 {
        self as u8
    }

    /// State for a raw value, `None` if undefined.
    pub const fn from_raw(raw: u8) -> Option<Self> {
        match raw {
            0 => Some(NodeState::Init),
            1 => Some(NodeState::Running),
            2 => Some(NodeState::SafeState),
            3 => Some(NodeState::Fault),
            _ => None,
        }
    }
}

/// Hydraulic supply pressure of one actuator, carried in `ActuatorFeedback`
/// by the two flag bits `pressure_low` (bit 61) and `pressure_off` (bit 62):
///
/// | state  | `pressure_low` | `pressure_off` | [`raw`](Self::raw) |
/// |--------|:--------------:|:--------------:|:---:|
/// | `High` | 0              | 0              | 0   |
/// | `Low`  | 1              | 0              | 1   |
/// | `Off`  | 1              | 1              | 3   |
/// | —      | 0              | 1              | 2: invalid, decoding fails with [`DecodeError::InvalidCombination`] |
///
/// `raw = pressure_low | pressure_off << 1`. `pressure_low` keeps its old
/// meaning (below the operating threshold), so a receiver that only knows
/// that bit still sees `Off` as "not enough pressure".
///
/// [`Default`] is `Off`, the safe value: `ActuatorFlags::default()` (and so
/// `ActuatorFeedback::default()`) is what an encoder sends for every status
/// bit it does not set explicitly. A rig or emulator that fills in nothing
/// meaningful must therefore claim *no* pressure, never a `High` it has not
/// measured; a receiver must not count on actuator force unless it sees
/// `High`.
///
/// [`DecodeError::InvalidCombination`]: crate::DecodeError::InvalidCombination
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum HydraulicPressure {
    /// Supply off or depressurised (`pressure_low` 1, `pressure_off` 1;
    /// raw 3). The default (see the type docs).
    #[default]
    Off = 3,
    /// Supply on but below its operating threshold (`pressure_low` 1,
    /// `pressure_off` 0; raw 1).
    Low = 1,
    /// Supply at operating pressure (both bits 0; raw 0).
    High = 0,
}

impl HydraulicPressure {
    /// Raw 2-bit value `pressure_low | pressure_off << 1` (0, 1 or 3).
    pub const fn raw(self) -> u8 {
        self as u8
    }

    /// State for a raw 2-bit value, `None` for 2 (`pressure_off` without
    /// `pressure_low`) and anything above 3.
    pub const fn from_raw(raw: u8) -> Option<Self> {
        match raw {
            0 => Some(HydraulicPressure::High),
            1 => Some(HydraulicPressure::Low),
            3 => Some(HydraulicPressure::Off),
            _ => None,
        }
    }

    /// State for the two wire bits, `None` for the invalid
    /// `pressure_low = false, pressure_off = true`.
    pub const fn from_bits(pressure_low: bool, pressure_off: bool) -> Option<Self> {
        Self::from_raw(pressure_low as u8 | (pressure_off as u8) << 1)
    }

    /// Value of the `pressure_low` bit (`true` for `Low` and `Off`).
    pub const fn pressure_low(self) -> bool {
        self.raw() & 1 != 0
    }

    /// Value of the `pressure_off` bit (`true` for `Off` only).
    pub const fn pressure_off(self) -> bool {
        self.raw() & 2 != 0
    }
}

/// Status bits of one actuator (bits 56..63 of `ActuatorFeedback`).
///
/// The [`Default`] has every flag clear and the pressure at
/// [`HydraulicPressure::Off`] (the safe value, see there).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ActuatorFlags {
    /// Output stage enabled (signal `enabled`).
    pub enabled: bool,
    /// Demand exceeded actuator capability, output clipped (`saturated`).
    pub saturated: bool,
    /// Demand rate limited by the slew limiter (`slew_limited`).
    pub slew_limited: bool,
    /// Actuator fault latched (`fault`).
    pub fault: bool,
    /// Piston at/near its travel limit (`overtravel`).
    pub overtravel: bool,
    /// Hydraulic supply pressure (signals `pressure_low` and
    /// `pressure_off`).
    pub pressure: HydraulicPressure,
}

/// Runner → rig force command for one actuator.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActuatorCommand {
    /// Which actuator (selects the CAN ID).
    pub axle: Axle,
    /// Requested mode.
    pub mode: ActuatorMode,
    /// Force setpoint, N, positive pushes body and wheel apart
    /// (±20 000 N, 0.01 N resolution).
    pub force_setpoint_n: f64,
}

/// Rig → runner feedback of one actuator.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActuatorFeedback {
    /// Which actuator (from the CAN ID).
    pub axle: Axle,
    /// Mode the actuator is actually in.
    pub mode: ActuatorMode,
    /// Measured force, N, same sign convention as the setpoint
    /// (±20 000 N, 0.01 N resolution).
    pub measured_force_n: f64,
    /// Piston displacement from centre, m, positive = extension
    /// (±0.32767 m, 10 µm resolution).
    pub displacement_m: f64,
    /// Status bits.
    pub flags: ActuatorFlags,
}

/// Runner → ECU sensor signals of one corner (frames `SensorFeedbackFront`
/// / `SensorFeedbackRear`): what a remote skyhook controller needs per corner.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CornerSensorFeedback {
    /// Which corner (selects the CAN ID).
    pub axle: Axle,
    /// Absolute vertical body velocity at the corner, m/s, positive up
    /// (±3.2767 m/s, 0.1 mm/s resolution).
    pub body_velocity_mps: f64,
    /// Relative suspension velocity `d/dt (z_body - z_wheel)`, m/s, positive
    /// = extension (±13.1071 m/s, 0.1 mm/s resolution).
    pub suspension_velocity_mps: f64,
    /// Suspension deflection `z_body - z_wheel` from static equilibrium, m,
    /// positive = extension (±0.4096 m, 50 µm resolution).
    pub suspension_deflection_m: f64,
}

/// Runner → ECU body sensor signals (frame `SensorFeedbackBody`, sent after the two
/// corner frames: it completes a cycle's sensor set).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodySensorFeedback {
    /// Vertical body acceleration at the centre of gravity, m/s², positive
    /// up (±65.534 m/s², 0.002 m/s² resolution).
    pub body_accel_mps2: f64,
    /// Pitch rate, rad/s, positive = nose down (±6.5534 rad/s, 0.2 mrad/s
    /// resolution).
    pub pitch_rate_radps: f64,
    /// Vertical body velocity at the centre of gravity, m/s, positive up
    /// (±3.2767 m/s, 0.1 mm/s resolution).
    pub heave_velocity_mps: f64,
}

/// ECU → runner force request for one actuator (frames `ControllerRequest0/1`): what
/// a controller under test asks for after the sensor frames of one cycle.
///
/// The runner never trusts it to be inside the rig's limits: the declared range is the
/// signal's whole raw range (±83 886.08 N), and every request passes the runner's
/// `CommandEnvelope` like any other controller's output.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerRequest {
    /// Which actuator (selects the CAN ID).
    pub axle: Axle,
    /// Alive counter of the `SensorFeedbackBody` frame this request answers (so the
    /// runner can tell a late answer from the current one).
    pub sensor_counter: AliveCounter,
    /// Requested force, N, same sign convention as the command setpoint (0.01 N).
    pub force_request_n: f64,
    /// The ECU's control law ran on valid sensor frames; `false`: do not use.
    pub valid: bool,
}

/// Heartbeat / status of a node (frames `RunnerStatus` / `RigStatus`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeStatus {
    /// Sending node (selects the CAN ID).
    pub node: Node,
    /// Node state.
    pub state: NodeState,
    /// Fault code, 0 = none (meaning defined by the node).
    pub fault_code: u16,
    /// Time since node start, ms (wraps).
    pub uptime_ms: u32,
    /// The rig's e-stop chain is open (signal `estop`, `RigStatus` bit 15).
    /// Only the rig reports it: in `RunnerStatus` the bit is reserved, so for
    /// `node == Node::Runner` it is encoded as 0 whatever this field says and
    /// decoded as `false`.
    pub estop: bool,
}

/// Payload under construction.
struct Enc {
    id: u16,
    kind: FrameKind,
    data: [u8; 8],
}

impl Enc {
    fn new(ids: &CanIdMap, kind: FrameKind, counter: AliveCounter) -> Self {
        let mut data = [0u8; 8];
        layout::ALIVE_COUNTER.insert(&mut data, i64::from(counter.value()));
        Enc {
            id: ids.id(kind),
            kind,
            data,
        }
    }

    /// Range-checks and rounds a physical value (never clamps).
    fn phys(&mut self, spec: &SignalSpec, value: f64) -> Result<&mut Self, EncodeError> {
        if !value.is_finite() {
            return Err(EncodeError::NotFinite {
                id: self.id,
                kind: self.kind,
                field: spec.name,
                value,
            });
        }
        let out_of_range = EncodeError::OutOfRange {
            id: self.id,
            kind: self.kind,
            field: spec.name,
            value,
            min: spec.min(),
            max: spec.max(),
            unit: spec.unit,
        };
        if value < spec.min() || value > spec.max() {
            return Err(out_of_range);
        }
        let x = value * spec.per_unit;
        // Round half away from zero (`as` truncates toward zero).
        let raw = if x >= 0.0 { x + 0.5 } else { x - 0.5 } as i64;
        if raw < spec.raw_min || raw > spec.raw_max {
            return Err(out_of_range);
        }
        spec.insert(&mut self.data, raw);
        Ok(self)
    }

    /// Writes an integer known to be in range by construction.
    fn int(&mut self, spec: &SignalSpec, raw: i64) -> &mut Self {
        debug_assert!(raw >= spec.raw_min && raw <= spec.raw_max);
        spec.insert(&mut self.data, raw);
        self
    }

    fn flag(&mut self, spec: &SignalSpec, value: bool) -> &mut Self {
        self.int(spec, i64::from(value))
    }

    /// Writes flag `spec` if this frame has it (the layout table decides);
    /// otherwise the bit stays reserved (0).
    fn flag_if_present(&mut self, spec: &SignalSpec, value: bool) -> &mut Self {
        match self.kind.spec().signal(spec.name) {
            Some(s) => self.flag(s, value),
            None => self,
        }
    }

    fn finish(&mut self) -> CanFrame {
        let crc = e2e_crc(self.kind.data_id(), &self.data);
        layout::CRC.insert(&mut self.data, i64::from(crc));
        CanFrame {
            id: self.id,
            dlc: DLC,
            data: self.data,
        }
    }
}

/// Received payload whose ID, DLC and CRC have been verified.
struct Dec<'a> {
    id: u16,
    kind: FrameKind,
    data: &'a [u8; 8],
}

impl<'a> Dec<'a> {
    fn open(
        ids: &CanIdMap,
        frame: &'a CanFrame,
        expected: &'static str,
        accept: fn(FrameKind) -> bool,
    ) -> Result<(Self, AliveCounter), DecodeError> {
        let id = frame.id;
        let kind = ids.classify(id).ok_or(DecodeError::UnknownId { id })?;
        if !accept(kind) {
            return Err(DecodeError::UnexpectedKind { id, kind, expected });
        }
        if frame.dlc != DLC {
            return Err(DecodeError::WrongDlc {
                id,
                kind,
                expected: DLC,
                got: frame.dlc,
            });
        }
        let computed = e2e_crc(kind.data_id(), &frame.data);
        let received = frame.data[0];
        if computed != received {
            return Err(DecodeError::WrongCrc {
                id,
                kind,
                computed,
                received,
            });
        }
        let counter =
            AliveCounter::from_low_nibble(layout::ALIVE_COUNTER.extract(&frame.data) as u8);
        Ok((
            Dec {
                id,
                kind,
                data: &frame.data,
            },
            counter,
        ))
    }

    fn raw(&self, spec: &SignalSpec) -> Result<i64, DecodeError> {
        let raw = spec.extract(self.data);
        if raw < spec.raw_min || raw > spec.raw_max {
            return Err(DecodeError::FieldOutOfRange {
                id: self.id,
                kind: self.kind,
                field: spec.name,
                raw,
                raw_min: spec.raw_min,
                raw_max: spec.raw_max,
                value: spec.to_physical(raw),
                min: spec.min(),
                max: spec.max(),
                unit: spec.unit,
            });
        }
        Ok(raw)
    }

    fn phys(&self, spec: &SignalSpec) -> Result<f64, DecodeError> {
        Ok(spec.to_physical(self.raw(spec)?))
    }

    fn flag(&self, spec: &SignalSpec) -> Result<bool, DecodeError> {
        Ok(self.raw(spec)? != 0)
    }

    /// Flag `spec` if this frame has it, `false` for a reserved bit.
    fn flag_if_present(&self, spec: &SignalSpec) -> Result<bool, DecodeError> {
        match self.kind.spec().signal(spec.name) {
            Some(s) => self.flag(s),
            None => Ok(false),
        }
    }

    fn pressure(&self) -> Result<HydraulicPressure, DecodeError> {
        let low = self.flag(&layout::PRESSURE_LOW)?;
        let off = self.flag(&layout::PRESSURE_OFF)?;
        HydraulicPressure::from_bits(low, off).ok_or(DecodeError::InvalidCombination {
            id: self.id,
            kind: self.kind,
            field: layout::PRESSURE_OFF.name,
            raw: i64::from(off),
            other: layout::PRESSURE_LOW.name,
            other_raw: i64::from(low),
        })
    }

    fn mode(&self) -> Result<ActuatorMode, DecodeError> {
        // The declared range is exactly the defined values.
        let raw = self.raw(&layout::MODE)?;
        Ok(ActuatorMode::from_raw(raw as u8).unwrap_or_default())
    }
}

impl ActuatorCommand {
    /// Frame kind (`ActuatorCommand(axle)`).
    pub const fn kind(&self) -> FrameKind {
        FrameKind::ActuatorCommand(self.axle)
    }

    /// Encodes with the given alive counter; rejects non-finite or
    /// out-of-range force.
    pub fn encode(&self, ids: &CanIdMap, counter: AliveCounter) -> Result<CanFrame, EncodeError> {
        Ok(Enc::new(ids, self.kind(), counter)
            .int(&layout::MODE, i64::from(self.mode.raw()))
            .phys(&layout::FORCE_SETPOINT_N, self.force_setpoint_n)?
            .finish())
    }

    /// Decodes and verifies ID, DLC, CRC and ranges. Does not check the
    /// counter sequence (use an [`crate::E2eChecker`]).
    pub fn decode(ids: &CanIdMap, frame: &CanFrame) -> Result<(Self, AliveCounter), DecodeError> {
        let (d, counter) = Dec::open(ids, frame, "ActuatorCommand", |k| {
            matches!(k, FrameKind::ActuatorCommand(_))
        })?;
        let FrameKind::ActuatorCommand(axle) = d.kind else {
            unreachable!()
        };
        Ok((
            ActuatorCommand {
                axle,
                mode: d.mode()?,
                force_setpoint_n: d.phys(&layout::FORCE_SETPOINT_N)?,
            },
            counter,
        ))
    }
}

impl ActuatorFeedback {
    /// Frame kind (`ActuatorFeedback(axle)`).
    pub const fn kind(&self) -> FrameKind {
        FrameKind::ActuatorFeedback(self.axle)
    }

    /// Encodes with the given alive counter; rejects non-finite or
    /// out-of-range values.
    pub fn encode(&self, ids: &CanIdMap, counter: AliveCounter) -> Result<CanFrame, EncodeError> {
        let f = &self.flags;
        Ok(Enc::new(ids, self.kind(), counter)
            .int(&layout::MODE, i64::from(self.mode.raw()))
            .phys(&layout::MEASURED_FORCE_N, self.measured_force_n)?
            .phys(&layout::DISPLACEMENT_M, self.displacement_m)?
            .flag(&layout::ENABLED, f.enabled)
            .flag(&layout::SATURATED, f.saturated)
            .flag(&layout::SLEW_LIMITED, f.slew_limited)
            .flag(&layout::FAULT, f.fault)
            .flag(&layout::OVERTRAVEL, f.overtravel)
            .flag(&layout::PRESSURE_LOW, f.pressure.pressure_low())
            .flag(&layout::PRESSURE_OFF, f.pressure.pressure_off())
            .finish())
    }

    /// Decodes and verifies ID, DLC, CRC and ranges (not the counter
    /// sequence).
    pub fn decode(ids: &CanIdMap, frame: &CanFrame) -> Result<(Self, AliveCounter), DecodeError> {
        let (d, counter) = Dec::open(ids, frame, "ActuatorFeedback", |k| {
            matches!(k, FrameKind::ActuatorFeedback(_))
        })?;
        let FrameKind::ActuatorFeedback(axle) = d.kind else {
            unreachable!()
        };
        Ok((
            ActuatorFeedback {
                axle,
                mode: d.mode()?,
                measured_force_n: d.phys(&layout::MEASURED_FORCE_N)?,
                displacement_m: d.phys(&layout::DISPLACEMENT_M)?,
                flags: ActuatorFlags {
                    enabled: d.flag(&layout::ENABLED)?,
                    saturated: d.flag(&layout::SATURATED)?,
                    slew_limited: d.flag(&layout::SLEW_LIMITED)?,
                    fault: d.flag(&layout::FAULT)?,
                    overtravel: d.flag(&layout::OVERTRAVEL)?,
                    pressure: d.pressure()?,
                },
            },
            counter,
        ))
    }
}

impl CornerSensorFeedback {
    /// Frame kind (`SensorFeedbackCorner(axle)`).
    pub const fn kind(&self) -> FrameKind {
        FrameKind::SensorFeedbackCorner(self.axle)
    }

    /// Encodes with the given alive counter; rejects non-finite or
    /// out-of-range values.
    pub fn encode(&self, ids: &CanIdMap, counter: AliveCounter) -> Result<CanFrame, EncodeError> {
        Ok(Enc::new(ids, self.kind(), counter)
            .phys(&layout::BODY_VELOCITY_MPS, self.body_velocity_mps)?
            .phys(
                &layout::SUSPENSION_VELOCITY_MPS,
                self.suspension_velocity_mps,
            )?
            .phys(
                &layout::SUSPENSION_DEFLECTION_M,
                self.suspension_deflection_m,
            )?
            .finish())
    }

    /// Decodes and verifies ID, DLC, CRC and ranges (not the counter
    /// sequence).
    pub fn decode(ids: &CanIdMap, frame: &CanFrame) -> Result<(Self, AliveCounter), DecodeError> {
        let (d, counter) = Dec::open(ids, frame, "SensorFeedbackFront/Rear", |k| {
            matches!(k, FrameKind::SensorFeedbackCorner(_))
        })?;
        let FrameKind::SensorFeedbackCorner(axle) = d.kind else {
            unreachable!()
        };
        Ok((
            CornerSensorFeedback {
                axle,
                body_velocity_mps: d.phys(&layout::BODY_VELOCITY_MPS)?,
                suspension_velocity_mps: d.phys(&layout::SUSPENSION_VELOCITY_MPS)?,
                suspension_deflection_m: d.phys(&layout::SUSPENSION_DEFLECTION_M)?,
            },
            counter,
        ))
    }
}

impl BodySensorFeedback {
    /// Frame kind (`SensorFeedbackBody`).
    pub const fn kind(&self) -> FrameKind {
        FrameKind::SensorFeedbackBody
    }

    /// Encodes with the given alive counter; rejects non-finite or
    /// out-of-range values.
    pub fn encode(&self, ids: &CanIdMap, counter: AliveCounter) -> Result<CanFrame, EncodeError> {
        Ok(Enc::new(ids, self.kind(), counter)
            .phys(&layout::BODY_ACCEL_MPS2, self.body_accel_mps2)?
            .phys(&layout::PITCH_RATE_RADPS, self.pitch_rate_radps)?
            .phys(&layout::HEAVE_VELOCITY_MPS, self.heave_velocity_mps)?
            .finish())
    }

    /// Decodes and verifies ID, DLC, CRC and ranges (not the counter
    /// sequence).
    pub fn decode(ids: &CanIdMap, frame: &CanFrame) -> Result<(Self, AliveCounter), DecodeError> {
        let (d, counter) = Dec::open(ids, frame, "SensorFeedbackBody", |k| {
            k == FrameKind::SensorFeedbackBody
        })?;
        Ok((
            BodySensorFeedback {
                body_accel_mps2: d.phys(&layout::BODY_ACCEL_MPS2)?,
                pitch_rate_radps: d.phys(&layout::PITCH_RATE_RADPS)?,
                heave_velocity_mps: d.phys(&layout::HEAVE_VELOCITY_MPS)?,
            },
            counter,
        ))
    }
}

impl ControllerRequest {
    /// Frame kind (`ControllerRequest(axle)`).
    pub const fn kind(&self) -> FrameKind {
        FrameKind::ControllerRequest(self.axle)
    }

    /// Encodes with the given alive counter; rejects a non-finite force or one beyond
    /// the 24-bit signal (±83 886.08 N).
    pub fn encode(&self, ids: &CanIdMap, counter: AliveCounter) -> Result<CanFrame, EncodeError> {
        Ok(Enc::new(ids, self.kind(), counter)
            .int(
                &layout::SENSOR_COUNTER,
                i64::from(self.sensor_counter.value()),
            )
            .phys(&layout::FORCE_REQUEST_N, self.force_request_n)?
            .flag(&layout::REQUEST_VALID, self.valid)
            .finish())
    }

    /// Decodes and verifies ID, DLC and CRC (not the counter sequence).
    pub fn decode(ids: &CanIdMap, frame: &CanFrame) -> Result<(Self, AliveCounter), DecodeError> {
        let (d, counter) = Dec::open(ids, frame, "ControllerRequest", |k| {
            matches!(k, FrameKind::ControllerRequest(_))
        })?;
        let FrameKind::ControllerRequest(axle) = d.kind else {
            unreachable!()
        };
        Ok((
            ControllerRequest {
                axle,
                sensor_counter: AliveCounter::from_low_nibble(d.raw(&layout::SENSOR_COUNTER)? as u8),
                force_request_n: d.phys(&layout::FORCE_REQUEST_N)?,
                valid: d.flag(&layout::REQUEST_VALID)?,
            },
            counter,
        ))
    }
}

impl NodeStatus {
    /// Frame kind (`Status(node)`).
    pub const fn kind(&self) -> FrameKind {
        FrameKind::Status(self.node)
    }

    /// Encodes with the given alive counter (cannot fail: every field value
    /// is representable; `Result` for API uniformity). `estop` is written
    /// only where the frame has the signal (`RigStatus`).
    pub fn encode(&self, ids: &CanIdMap, counter: AliveCounter) -> Result<CanFrame, EncodeError> {
        Ok(Enc::new(ids, self.kind(), counter)
            .int(&layout::NODE_STATE, i64::from(self.state.raw()))
            .flag_if_present(&layout::ESTOP, self.estop)
            .int(&layout::FAULT_CODE, i64::from(self.fault_code))
            .int(&layout::UPTIME_MS, i64::from(self.uptime_ms))
            .finish())
    }

    /// Decodes and verifies ID, DLC, CRC and ranges (not the counter
    /// sequence).
    pub fn decode(ids: &CanIdMap, frame: &CanFrame) -> Result<(Self, AliveCounter), DecodeError> {
        let (d, counter) = Dec::open(ids, frame, "RunnerStatus/RigStatus", |k| {
            matches!(k, FrameKind::Status(_))
        })?;
        let FrameKind::Status(node) = d.kind else {
            unreachable!()
        };
        let state = d.raw(&layout::NODE_STATE)?;
        Ok((
            NodeStatus {
                node,
                state: NodeState::from_raw(state as u8).unwrap_or_default(),
                fault_code: d.raw(&layout::FAULT_CODE)? as u16,
                uptime_ms: d.raw(&layout::UPTIME_MS)? as u32,
                estop: d.flag_if_present(&layout::ESTOP)?,
            },
            counter,
        ))
    }
}

/// Any protocol message, for dispatch on receive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// `ActuatorCommand0/1`.
    ActuatorCommand(ActuatorCommand),
    /// `ActuatorFeedback0/1`.
    ActuatorFeedback(ActuatorFeedback),
    /// `SensorFeedbackFront/Rear`.
    CornerSensor(CornerSensorFeedback),
    /// `SensorFeedbackBody`.
    BodySensor(BodySensorFeedback),
    /// `ControllerRequest0/1`.
    ControllerRequest(ControllerRequest),
    /// `RunnerStatus` / `RigStatus`.
    Status(NodeStatus),
}

impl Message {
    /// Frame kind of the message.
    pub const fn kind(&self) -> FrameKind {
        match self {
            Message::ActuatorCommand(m) => m.kind(),
            Message::ActuatorFeedback(m) => m.kind(),
            Message::CornerSensor(m) => m.kind(),
            Message::BodySensor(m) => m.kind(),
            Message::ControllerRequest(m) => m.kind(),
            Message::Status(m) => m.kind(),
        }
    }

    /// Encodes the contained message.
    pub fn encode(&self, ids: &CanIdMap, counter: AliveCounter) -> Result<CanFrame, EncodeError> {
        match self {
            Message::ActuatorCommand(m) => m.encode(ids, counter),
            Message::ActuatorFeedback(m) => m.encode(ids, counter),
            Message::CornerSensor(m) => m.encode(ids, counter),
            Message::BodySensor(m) => m.encode(ids, counter),
            Message::ControllerRequest(m) => m.encode(ids, counter),
            Message::Status(m) => m.encode(ids, counter),
        }
    }

    /// Classifies the ID and decodes whichever message it is.
    pub fn decode(ids: &CanIdMap, frame: &CanFrame) -> Result<(Self, AliveCounter), DecodeError> {
        let kind = ids
            .classify(frame.id)
            .ok_or(DecodeError::UnknownId { id: frame.id })?;
        Ok(match kind {
            FrameKind::ActuatorCommand(_) => {
                let (m, c) = ActuatorCommand::decode(ids, frame)?;
                (Message::ActuatorCommand(m), c)
            }
            FrameKind::ActuatorFeedback(_) => {
                let (m, c) = ActuatorFeedback::decode(ids, frame)?;
                (Message::ActuatorFeedback(m), c)
            }
            FrameKind::SensorFeedbackCorner(_) => {
                let (m, c) = CornerSensorFeedback::decode(ids, frame)?;
                (Message::CornerSensor(m), c)
            }
            FrameKind::SensorFeedbackBody => {
                let (m, c) = BodySensorFeedback::decode(ids, frame)?;
                (Message::BodySensor(m), c)
            }
            FrameKind::ControllerRequest(_) => {
                let (m, c) = ControllerRequest::decode(ids, frame)?;
                (Message::ControllerRequest(m), c)
            }
            FrameKind::Status(_) => {
                let (m, c) = NodeStatus::decode(ids, frame)?;
                (Message::Status(m), c)
            }
        })
    }
}

macro_rules! into_message {
    ($($t:ident => $v:ident),*) => {$(
        impl From<$t> for Message {
            fn from(m: $t) -> Self {
                Message::$v(m)
            }
        }
    )*};
}
into_message!(
    ActuatorCommand => ActuatorCommand,
    ActuatorFeedback => ActuatorFeedback,
    CornerSensorFeedback => CornerSensor,
    BodySensorFeedback => BodySensor,
    ControllerRequest => ControllerRequest,
    NodeStatus => Status
);

impl fmt::Display for ActuatorMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ActuatorMode::Disabled => "Disabled",
            ActuatorMode::Force => "Force",
            ActuatorMode::SafeRamp => "SafeRamp",
        })
    }
}

impl fmt::Display for HydraulicPressure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            HydraulicPressure::Off => "Off",
            HydraulicPressure::Low => "Low",
            HydraulicPressure::High => "High",
        })
    }
}

impl fmt::Display for NodeState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NodeState::Init => "Init",
            NodeState::Running => "Running",
            NodeState::SafeState => "SafeState",
            NodeState::Fault => "Fault",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enums_match_value_tables() {
        let mut buf = [0u8; 16];
        for (raw, name) in layout::MODE.choices {
            let m = ActuatorMode::from_raw(*raw as u8).expect("mode");
            assert_eq!(m.raw() as i64, *raw);
            assert_eq!(fmt_to(&mut buf, &m), *name);
        }
        assert_eq!(layout::MODE.choices.len() as i64, layout::MODE.raw_max + 1);
        assert_eq!(ActuatorMode::from_raw(layout::MODE.raw_max as u8 + 1), None);
        for (raw, name) in layout::NODE_STATE.choices {
            let s = NodeState::from_raw(*raw as u8).expect("state");
            assert_eq!(s.raw() as i64, *raw);
            assert_eq!(fmt_to(&mut buf, &s), *name);
        }
        assert_eq!(
            layout::NODE_STATE.choices.len() as i64,
            layout::NODE_STATE.raw_max + 1
        );
        assert_eq!(
            NodeState::from_raw(layout::NODE_STATE.raw_max as u8 + 1),
            None
        );
    }

    #[test]
    fn hydraulic_pressure_bits() {
        use HydraulicPressure::*;
        assert_eq!(HydraulicPressure::default(), Off);
        assert_eq!(ActuatorFlags::default().pressure, Off);
        for (p, low, off, raw) in [
            (High, false, false, 0),
            (Low, true, false, 1),
            (Off, true, true, 3),
        ] {
            assert_eq!(
                (p.pressure_low(), p.pressure_off(), p.raw()),
                (low, off, raw)
            );
            assert_eq!(HydraulicPressure::from_bits(low, off), Some(p));
            assert_eq!(HydraulicPressure::from_raw(raw), Some(p));
        }
        assert_eq!(HydraulicPressure::from_bits(false, true), None);
        for raw in [2, 4, 0xFF] {
            assert_eq!(HydraulicPressure::from_raw(raw), None);
        }
        let mut buf = [0u8; 16];
        assert_eq!(fmt_to(&mut buf, &Low), "Low");
    }

    /// Formats into a stack buffer (no alloc in this no_std crate).
    fn fmt_to<'b>(buf: &'b mut [u8; 16], v: &dyn fmt::Display) -> &'b str {
        struct W<'a>(&'a mut [u8], usize);
        impl fmt::Write for W<'_> {
            fn write_str(&mut self, s: &str) -> fmt::Result {
                let end = self.1 + s.len();
                self.0
                    .get_mut(self.1..end)
                    .ok_or(fmt::Error)?
                    .copy_from_slice(s.as_bytes());
                self.1 = end;
                Ok(())
            }
        }
        let mut w = W(buf, 0);
        fmt::write(&mut w, format_args!("{v}")).expect("fits");
        let n = w.1;
        core::str::from_utf8(&buf[..n]).expect("utf8")
    }
}
