//! Error types. Every encode/decode error names the CAN ID, the frame and,
//! where applicable, the signal (field).

use core::fmt;

use crate::ids::FrameKind;

/// Invalid configuration of an ID map, E2E checker or E2E state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigError {
    /// `base_id + 0x71` would not fit in 11 bits.
    BaseIdTooLarge {
        /// The rejected base ID.
        base_id: u16,
        /// Largest accepted base ID.
        max_base_id: u16,
    },
    /// `max_delta_counter` must be in `1..=14`.
    MaxDeltaCounter {
        /// The rejected value.
        value: u8,
    },
    /// E2E state machine window/threshold combination is invalid.
    StateMachine {
        /// What is wrong.
        reason: &'static str,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::BaseIdTooLarge {
                base_id,
                max_base_id,
            } => write!(
                f,
                "CAN base id {base_id:#05x} too large: the highest frame would exceed 11 bits \
                 (max base id {max_base_id:#05x})"
            ),
            ConfigError::MaxDeltaCounter { value } => {
                write!(f, "E2E max delta counter {value} outside 1..=14")
            }
            ConfigError::StateMachine { reason } => {
                write!(f, "E2E state machine config invalid: {reason}")
            }
        }
    }
}

impl core::error::Error for ConfigError {}

/// A physical value could not be encoded. Nothing is ever clamped or wrapped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EncodeError {
    /// The value is NaN or infinite.
    NotFinite {
        /// CAN ID of the frame being encoded.
        id: u16,
        /// Frame being encoded.
        kind: FrameKind,
        /// Signal name.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// The value is outside the declared physical range of the signal.
    OutOfRange {
        /// CAN ID of the frame being encoded.
        id: u16,
        /// Frame being encoded.
        kind: FrameKind,
        /// Signal name.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// Declared minimum.
        min: f64,
        /// Declared maximum.
        max: f64,
        /// Unit of value/min/max.
        unit: &'static str,
    },
}

impl EncodeError {
    /// Name of the offending signal.
    pub fn field(&self) -> &'static str {
        match self {
            EncodeError::NotFinite { field, .. } | EncodeError::OutOfRange { field, .. } => field,
        }
    }
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EncodeError::NotFinite {
                id,
                kind,
                field,
                value,
            } => write!(
                f,
                "frame {id:#05x} ({kind}): field `{field}` is not finite ({value}); not encoded"
            ),
            EncodeError::OutOfRange {
                id,
                kind,
                field,
                value,
                min,
                max,
                unit,
            } => write!(
                f,
                "frame {id:#05x} ({kind}): field `{field}` = {value} {unit} outside declared \
                 range [{min}, {max}] {unit}; not encoded"
            ),
        }
    }
}

impl core::error::Error for EncodeError {}

/// A received frame could not be decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DecodeError {
    /// The CAN ID is not part of this protocol (for this base ID).
    UnknownId {
        /// The received CAN ID.
        id: u16,
    },
    /// The CAN ID belongs to a different message type than the one decoded.
    UnexpectedKind {
        /// The received CAN ID.
        id: u16,
        /// What the ID actually is.
        kind: FrameKind,
        /// The message type the caller asked for.
        expected: &'static str,
    },
    /// Data length code is not 8.
    WrongDlc {
        /// The received CAN ID.
        id: u16,
        /// Frame kind of the ID.
        kind: FrameKind,
        /// Required DLC.
        expected: u8,
        /// Received DLC.
        got: u8,
    },
    /// E2E CRC mismatch.
    WrongCrc {
        /// The received CAN ID.
        id: u16,
        /// Frame kind of the ID.
        kind: FrameKind,
        /// CRC computed over data ID and payload.
        computed: u8,
        /// CRC in byte 0 of the payload.
        received: u8,
    },
    /// A raw signal value is outside the declared range (or an undefined
    /// enumeration value).
    FieldOutOfRange {
        /// The received CAN ID.
        id: u16,
        /// Frame kind of the ID.
        kind: FrameKind,
        /// Signal name.
        field: &'static str,
        /// Received raw value.
        raw: i64,
        /// Smallest accepted raw value.
        raw_min: i64,
        /// Largest accepted raw value.
        raw_max: i64,
        /// Physical value of `raw`.
        value: f64,
        /// Declared physical minimum.
        min: f64,
        /// Declared physical maximum.
        max: f64,
        /// Physical unit.
        unit: &'static str,
    },
    /// Each signal is in range, but their combination is undefined (e.g.
    /// `pressure_off` = 1 with `pressure_low` = 0, see
    /// [`crate::HydraulicPressure`]).
    InvalidCombination {
        /// The received CAN ID.
        id: u16,
        /// Frame kind of the ID.
        kind: FrameKind,
        /// Signal whose value is invalid given `other`.
        field: &'static str,
        /// Received raw value of `field`.
        raw: i64,
        /// The signal it conflicts with.
        other: &'static str,
        /// Received raw value of `other`.
        other_raw: i64,
    },
}

impl DecodeError {
    /// The CAN ID of the offending frame.
    pub fn id(&self) -> u16 {
        match self {
            DecodeError::UnknownId { id }
            | DecodeError::UnexpectedKind { id, .. }
            | DecodeError::WrongDlc { id, .. }
            | DecodeError::WrongCrc { id, .. }
            | DecodeError::FieldOutOfRange { id, .. }
            | DecodeError::InvalidCombination { id, .. } => *id,
        }
    }

    /// The frame kind of the offending frame, if the ID is known.
    pub fn kind(&self) -> Option<FrameKind> {
        match self {
            DecodeError::UnknownId { .. } => None,
            DecodeError::UnexpectedKind { kind, .. }
            | DecodeError::WrongDlc { kind, .. }
            | DecodeError::WrongCrc { kind, .. }
            | DecodeError::FieldOutOfRange { kind, .. }
            | DecodeError::InvalidCombination { kind, .. } => Some(*kind),
        }
    }

    /// Name of the offending signal, for errors about one.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            DecodeError::FieldOutOfRange { field, .. }
            | DecodeError::InvalidCombination { field, .. } => Some(field),
            _ => None,
        }
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::UnknownId { id } => {
                write!(
                    f,
                    "frame {id:#05x}: unknown CAN id for this protocol/base id"
                )
            }
            DecodeError::UnexpectedKind { id, kind, expected } => {
                write!(
                    f,
                    "frame {id:#05x} ({kind}): not a frame of type {expected}"
                )
            }
            DecodeError::WrongDlc {
                id,
                kind,
                expected,
                got,
            } => write!(
                f,
                "frame {id:#05x} ({kind}): wrong DLC {got}, expected {expected}"
            ),
            DecodeError::WrongCrc {
                id,
                kind,
                computed,
                received,
            } => write!(
                f,
                "frame {id:#05x} ({kind}): CRC mismatch (received {received:#04x}, \
                 computed {computed:#04x})"
            ),
            DecodeError::FieldOutOfRange {
                id,
                kind,
                field,
                raw,
                value,
                min,
                max,
                unit,
                ..
            } => {
                write!(
                    f,
                    "frame {id:#05x} ({kind}): field `{field}` = {value} {unit} (raw {raw}) \
                     outside declared range [{min}, {max}] {unit}"
                )
            }
            DecodeError::InvalidCombination {
                id,
                kind,
                field,
                raw,
                other,
                other_raw,
            } => write!(
                f,
                "frame {id:#05x} ({kind}): field `{field}` = {raw} is invalid together with \
                 `{other}` = {other_raw}"
            ),
        }
    }
}

impl core::error::Error for DecodeError {}
