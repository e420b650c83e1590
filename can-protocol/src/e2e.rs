//! AUTOSAR-style end-to-end (E2E) protection: alive counter, receiver-side
//! checker and validity state machine.
//!
//! # Frame protection (sender side)
//!
//! Every frame carries, in the style of AUTOSAR E2E Profile 1/11 with
//! `DataIDMode = BOTH`:
//!
//! * byte 0: CRC-8 SAE J1850 ([`crate::e2e_crc`]) over the frame's 16-bit
//!   data ID (low byte, then high byte) followed by payload bytes 1..8;
//! * bits 8..12 (low nibble of byte 1): a 4-bit [`AliveCounter`] that the
//!   sender increments by one for every transmitted frame of that ID.
//!
//! Deviation from Profile 1: the counter uses all 16 values and wraps
//! 14 → 15 → 0 (Profile 1 reserves 15).
//!
//! # Checker semantics ([`E2eChecker`])
//!
//! One checker per expected frame (CAN ID). Call [`E2eChecker::check`] once
//! per received frame with `Some(frame)`, and once per receive cycle in which
//! no frame of that ID arrived with `None`. Let `delta = (counter - last) mod
//! 16`, where `last` is the counter of the last accepted frame:
//!
//! | condition                                   | status           | `last` updated |
//! |---------------------------------------------|------------------|----------------|
//! | `None` (no frame this cycle)                | `NoNewData`      | no             |
//! | DLC ≠ 8 or CRC mismatch                     | `WrongCrc`       | no             |
//! | first valid frame after `new`/`reset`       | `Initial`        | yes            |
//! | `delta == 0`                                | `Repeated`       | no             |
//! | `delta == 1`                                | `Ok`             | yes            |
//! | `2 <= delta <= max_delta_counter`           | `OkSomeLost`     | yes            |
//! | `delta > max_delta_counter`                 | `WrongSequence`  | yes (resync)   |
//!
//! `max_delta_counter` (1..=14) is the largest accepted counter jump, i.e.
//! `max_delta_counter - 1` consecutive frames may be lost. On
//! `WrongSequence` the checker re-synchronises to the received counter (like
//! AUTOSAR Profiles 4+), so a single glitch costs one error, not a lock-out.
//! Unlike Profile 1 the tolerance is not widened by `NoNewData` cycles.
//!
//! # State machine ([`E2eStateMachine`])
//!
//! Modelled on AUTOSAR `E2E_SM`. Each check status is mapped to
//! OK (`Ok`, `OkSomeLost`, `Initial`), ERROR (`WrongCrc`, `WrongSequence`)
//! or neither (`Repeated`, `NoNewData`); the last `window_size` statuses are
//! kept and `ok_count` / `error_count` counted over that window.
//!
//! | state     | on update (status added to the window first, except in `NoData`) |
//! |-----------|------------------------------------------------------------------|
//! | `NoData`  | → `Init` if the status is neither ERROR nor `NoNewData` (window not updated) |
//! | `Init`    | → `Valid` if `ok_count >= min_ok_count && error_count <= max_error_count`; → `Invalid` if `error_count > max_error_count`; else stay |
//! | `Valid`   | stay if `ok_count >= min_ok_count && error_count <= max_error_count`, else → `Invalid` |
//! | `Invalid` | → `Valid` if `ok_count >= min_ok_count && error_count <= max_error_count`, else stay |
//!
//! Only data received while the state is `Valid` should be used. Deviation
//! from AUTOSAR: `WrongSequence` counts as ERROR (AUTOSAR counts only CRC
//! errors), and one threshold pair is shared by the Init/Valid/Invalid states.
//! Because `NoNewData` is not OK, a silent sender drives `Valid` → `Invalid`
//! once fewer than `min_ok_count` OK statuses remain in the window.

use crate::crc::e2e_crc;
use crate::error::ConfigError;
use crate::frame::CanFrame;
use crate::ids::FrameKind;
use crate::layout::{ALIVE_COUNTER, CRC, DLC};

/// 4-bit E2E alive counter (0..=15, wraps 15 → 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct AliveCounter(u8);

impl AliveCounter {
    /// Counter value 0.
    pub const ZERO: AliveCounter = AliveCounter(0);
    /// Largest counter value (15).
    pub const MAX: u8 = 15;

    /// Counter with the given value, `None` if `value > 15`.
    pub const fn new(value: u8) -> Option<Self> {
        if value <= Self::MAX {
            Some(AliveCounter(value))
        } else {
            None
        }
    }

    /// The low nibble of `value` as a counter.
    pub const fn from_low_nibble(value: u8) -> Self {
        AliveCounter(value & 0x0F)
    }

    /// Counter value (0..=15).
    pub const fn value(self) -> u8 {
        self.0
    }

    /// The next counter value (15 wraps to 0).
    #[must_use]
    pub const fn next(self) -> Self {
        AliveCounter((self.0 + 1) & 0x0F)
    }

    /// Increments in place and returns the value before incrementing
    /// (convenient on the sender side: `frame.encode(&ids, ctr.post_inc())`).
    pub fn post_inc(&mut self) -> Self {
        let old = *self;
        *self = old.next();
        old
    }

    /// `(self - earlier) mod 16`: how many increments lead from `earlier` to
    /// `self`.
    pub const fn delta_from(self, earlier: AliveCounter) -> u8 {
        self.0.wrapping_sub(earlier.0) & 0x0F
    }
}

/// Result of one [`E2eChecker::check`] call (AUTOSAR `E2E_P01CheckStatusType`
/// equivalents).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum E2eStatus {
    /// First valid frame after construction or reset; its counter becomes the
    /// reference. Data may be used.
    Initial,
    /// CRC fine, counter incremented by exactly one. Data may be used.
    Ok,
    /// CRC fine, same counter as the last accepted frame: stale, do not use.
    Repeated,
    /// CRC fine, counter jumped by 2..=`max_delta_counter` (some frames lost).
    /// Data may be used.
    OkSomeLost,
    /// CRC fine, counter jumped by more than `max_delta_counter` (or went
    /// backwards). Checker resynchronised; do not use.
    WrongSequence,
    /// CRC mismatch (or DLC ≠ 8): corrupted or misrouted frame, do not use.
    WrongCrc,
    /// No frame was received in this cycle.
    NoNewData,
}

impl E2eStatus {
    /// `true` for statuses whose frame carries fresh, trustworthy data
    /// (`Initial`, `Ok`, `OkSomeLost`).
    pub const fn is_new_valid_data(self) -> bool {
        matches!(
            self,
            E2eStatus::Initial | E2eStatus::Ok | E2eStatus::OkSomeLost
        )
    }

    /// `true` for statuses that count as errors in the state machine
    /// (`WrongCrc`, `WrongSequence`).
    pub const fn is_error(self) -> bool {
        matches!(self, E2eStatus::WrongCrc | E2eStatus::WrongSequence)
    }
}

/// Receiver-side E2E checker for one expected frame (one CAN ID / data ID).
/// See the [module docs](self) for the exact semantics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct E2eChecker {
    data_id: u16,
    max_delta_counter: u8,
    last: Option<AliveCounter>,
}

impl E2eChecker {
    /// Checker for frames protected with `data_id`, accepting counter jumps
    /// up to `max_delta_counter` (1..=14; 1 = no frame may be lost).
    pub const fn new(data_id: u16, max_delta_counter: u8) -> Result<Self, ConfigError> {
        if max_delta_counter == 0 || max_delta_counter > 14 {
            return Err(ConfigError::MaxDeltaCounter {
                value: max_delta_counter,
            });
        }
        Ok(E2eChecker {
            data_id,
            max_delta_counter,
            last: None,
        })
    }

    /// Checker for a frame kind (uses [`FrameKind::data_id`]).
    pub const fn for_kind(kind: FrameKind, max_delta_counter: u8) -> Result<Self, ConfigError> {
        Self::new(kind.data_id(), max_delta_counter)
    }

    /// The data ID this checker verifies.
    pub const fn data_id(&self) -> u16 {
        self.data_id
    }

    /// The configured max delta counter.
    pub const fn max_delta_counter(&self) -> u8 {
        self.max_delta_counter
    }

    /// Counter of the last accepted frame, `None` before the first one.
    pub const fn last_counter(&self) -> Option<AliveCounter> {
        self.last
    }

    /// Forgets the counter history; the next valid frame yields `Initial`.
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// Checks one receive cycle: `Some(frame)` for a received frame of this
    /// ID, `None` if none arrived. The CAN ID itself is not checked here
    /// (dispatch by [`crate::CanIdMap::classify`] first); the data ID in the
    /// CRC catches frames of another kind.
    pub fn check(&mut self, frame: Option<&CanFrame>) -> E2eStatus {
        let Some(frame) = frame else {
            return E2eStatus::NoNewData;
        };
        if frame.dlc != DLC || e2e_crc(self.data_id, &frame.data) != CRC.extract(&frame.data) as u8
        {
            return E2eStatus::WrongCrc;
        }
        let counter = AliveCounter::from_low_nibble(ALIVE_COUNTER.extract(&frame.data) as u8);
        let Some(last) = self.last else {
            self.last = Some(counter);
            return E2eStatus::Initial;
        };
        let delta = counter.delta_from(last);
        if delta == 0 {
            return E2eStatus::Repeated;
        }
        self.last = Some(counter);
        if delta == 1 {
            E2eStatus::Ok
        } else if delta <= self.max_delta_counter {
            E2eStatus::OkSomeLost
        } else {
            E2eStatus::WrongSequence
        }
    }
}

/// State of an [`E2eStateMachine`] (AUTOSAR `E2E_SMStateType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum E2eSmState {
    /// No frame received yet since start/reset.
    NoData,
    /// Frames arriving, but not yet enough OK checks in the window.
    Init,
    /// Enough OK and few enough erroneous checks: data may be used.
    Valid,
    /// Too few OK or too many erroneous checks: data must not be used.
    Invalid,
}

/// Configuration of an [`E2eStateMachine`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct E2eSmConfig {
    /// Number of most recent check statuses considered (1..=32).
    pub window_size: u8,
    /// Minimum OK statuses in the window to become / stay `Valid` (≥ 1).
    pub min_ok_count: u8,
    /// Maximum ERROR statuses in the window to become / stay `Valid`
    /// (`min_ok_count + max_error_count <= window_size`).
    pub max_error_count: u8,
}

impl E2eSmConfig {
    /// A sensible default for a cyclic 1:1 sender/receiver: window 8,
    /// min 6 OK, max 1 error.
    pub const DEFAULT: E2eSmConfig = E2eSmConfig {
        window_size: 8,
        min_ok_count: 6,
        max_error_count: 1,
    };

    /// Checks the constraints documented on the fields.
    pub const fn validate(&self) -> Result<(), ConfigError> {
        if self.window_size == 0 || self.window_size > 32 {
            return Err(ConfigError::StateMachine {
                reason: "window_size must be in 1..=32",
            });
        }
        if self.min_ok_count == 0 {
            return Err(ConfigError::StateMachine {
                reason: "min_ok_count must be at least 1",
            });
        }
        if self.min_ok_count as u16 + self.max_error_count as u16 > self.window_size as u16 {
            return Err(ConfigError::StateMachine {
                reason: "min_ok_count + max_error_count must not exceed window_size",
            });
        }
        Ok(())
    }
}

impl Default for E2eSmConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Sliding-window E2E validity state machine (AUTOSAR `E2E_SM` style). See
/// the [module docs](self) for transitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct E2eStateMachine {
    config: E2eSmConfig,
    state: E2eSmState,
    /// Bit i set: the i-th most recent status was OK.
    ok_bits: u32,
    /// Bit i set: the i-th most recent status was ERROR.
    error_bits: u32,
}

impl E2eStateMachine {
    /// New state machine in `NoData` with an empty window.
    pub const fn new(config: E2eSmConfig) -> Result<Self, ConfigError> {
        match config.validate() {
            Ok(()) => Ok(E2eStateMachine {
                config,
                state: E2eSmState::NoData,
                ok_bits: 0,
                error_bits: 0,
            }),
            Err(e) => Err(e),
        }
    }

    /// The configuration.
    pub const fn config(&self) -> &E2eSmConfig {
        &self.config
    }

    /// Current state.
    pub const fn state(&self) -> E2eSmState {
        self.state
    }

    /// `true` if the state is `Valid`.
    pub const fn is_valid(&self) -> bool {
        matches!(self.state, E2eSmState::Valid)
    }

    /// OK statuses in the current window.
    pub const fn ok_count(&self) -> u8 {
        self.ok_bits.count_ones() as u8
    }

    /// ERROR statuses in the current window.
    pub const fn error_count(&self) -> u8 {
        self.error_bits.count_ones() as u8
    }

    /// Back to `NoData` with an empty window.
    pub fn reset(&mut self) {
        self.state = E2eSmState::NoData;
        self.ok_bits = 0;
        self.error_bits = 0;
    }

    fn add(&mut self, status: E2eStatus) {
        let mask = if self.config.window_size >= 32 {
            u32::MAX
        } else {
            (1u32 << self.config.window_size) - 1
        };
        self.ok_bits = ((self.ok_bits << 1) | u32::from(status.is_new_valid_data())) & mask;
        self.error_bits = ((self.error_bits << 1) | u32::from(status.is_error())) & mask;
    }

    /// Feeds one check status and returns the new state.
    pub fn update(&mut self, status: E2eStatus) -> E2eSmState {
        if self.state == E2eSmState::NoData {
            if !status.is_error() && status != E2eStatus::NoNewData {
                self.state = E2eSmState::Init;
            }
            return self.state;
        }
        self.add(status);
        let ok = self.ok_count();
        let err = self.error_count();
        let good = ok >= self.config.min_ok_count && err <= self.config.max_error_count;
        self.state = match self.state {
            E2eSmState::Init if good => E2eSmState::Valid,
            E2eSmState::Init if err > self.config.max_error_count => E2eSmState::Invalid,
            E2eSmState::Init => E2eSmState::Init,
            _ if good => E2eSmState::Valid,
            _ => E2eSmState::Invalid,
        };
        self.state
    }
}
