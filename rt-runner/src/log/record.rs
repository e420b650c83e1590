//! Fixed-size records the real-time thread hands to the logger thread.
//!
//! Everything here is `Copy` and allocation-free so that building and sending a
//! record on the 1 kHz path costs a memcpy and a `try_send`. The logger thread serialises
//! them (`Serialize`, field names as the MCAP channels carry them: see `log::mcap::json`).

/// Plant state of one cycle, at the start of the cycle (before the plant step).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct PlantStateRecord {
    /// Body bounce xc, m (up positive).
    pub xc_m: f64,
    /// Body pitch φ, rad (nose-down positive).
    pub pitch_rad: f64,
    /// Front wheel hop x1, m.
    pub x1_m: f64,
    /// Rear wheel hop x2, m.
    pub x2_m: f64,
    /// Body bounce velocity, m/s.
    pub xc_dot_mps: f64,
    /// Pitch rate, rad/s.
    pub pitch_rate_radps: f64,
    /// Front wheel velocity, m/s.
    pub x1_dot_mps: f64,
    /// Rear wheel velocity, m/s.
    pub x2_dot_mps: f64,
    /// Body (centre of mass) vertical acceleration, m/s².
    pub body_acc_mps2: f64,
}

/// Road heights under the two tyres.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct RoadRecord {
    /// Front road input y1, m.
    pub y1_m: f64,
    /// Rear road input y2, m.
    pub y2_m: f64,
}

/// One corner's controller internals.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct CornerControlRecord {
    /// Error signal e, m/s.
    pub error_mps: f64,
    /// Proportional term, N.
    pub p_n: f64,
    /// Integral term, N.
    pub i_n: f64,
    /// Filtered derivative term, N.
    pub d_n: f64,
    /// Command after the safety envelope, N (what was written to the actuator).
    pub command_n: f64,
}

/// One actuator's commanded and measured force.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ActuatorRecord {
    /// Force commanded this cycle, N.
    pub commanded_n: f64,
    /// Force measured (fed back) this cycle and applied to the plant, N.
    pub measured_n: f64,
    /// Whether the actuator was enabled.
    pub enabled: bool,
}

/// Timing of one cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct TimingRecord {
    /// Actual minus scheduled wake-up, ns.
    pub wake_latency_ns: i64,
    /// Time from wake-up to the end of the cycle's work, ns.
    pub exec_ns: u64,
    /// Time since the previous wake-up, ns (0 on the first cycle).
    pub period_ns: u64,
    /// The cycle overran (late wake-up past one period, or work longer than the period).
    pub overrun: bool,
}

/// Everything logged once per cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CycleRecord {
    /// Cycle index from 0.
    pub cycle: u64,
    /// CLOCK_MONOTONIC time of the cycle's scheduled wake-up, ns. The logger writes it on
    /// `/timing` and derives the MCAP log_time (wall time) from it.
    pub t_mono_ns: u64,
    /// Simulated time at the start of the cycle, s.
    pub sim_time_s: f64,
    /// Plant state.
    pub state: PlantStateRecord,
    /// Road input.
    pub road: RoadRecord,
    /// Controller internals, [front, rear].
    pub controller: [CornerControlRecord; 2],
    /// Actuator forces, [front, rear].
    pub actuator: [ActuatorRecord; 2],
    /// The bench's lifecycle phase (`connecting` … `safe`).
    pub phase: &'static str,
    /// Cycle timing.
    pub timing: TimingRecord,
}

/// A fault or safety event (rare; not per cycle).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FaultRecord {
    /// CLOCK_MONOTONIC time, ns.
    pub t_mono_ns: u64,
    /// Cycle index at which the event was raised.
    pub cycle: u64,
    /// Machine-readable kind, e.g. "feedback_lost", "safe_state_entered".
    pub kind: &'static str,
    /// Free numeric detail (e.g. the number of consecutive bad cycles, a CAN id, the
    /// axle of a trip).
    pub detail: i64,
    /// The measured value behind the event (a trip's value; NaN when there is none).
    pub value: f64,
    /// The limit it crossed (NaN when there is none).
    pub limit: f64,
}

impl FaultRecord {
    /// An event with a count or id and no measured value.
    pub fn event(t_mono_ns: u64, cycle: u64, kind: &'static str, detail: i64) -> Self {
        Self {
            t_mono_ns,
            cycle,
            kind,
            detail,
            value: f64::NAN,
            limit: f64::NAN,
        }
    }
}

/// A raw CAN frame as seen on the bus.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RawCanRecord {
    /// CLOCK_MONOTONIC time of transmit or receive, ns.
    pub t_mono_ns: u64,
    /// 11-bit identifier.
    pub id: u16,
    /// Data length code.
    pub dlc: u8,
    /// Payload (first `dlc` bytes valid).
    pub data: [u8; 8],
    /// True for a frame the runner transmitted.
    pub tx: bool,
}

/// A short text held inline, so that a record carrying it stays `Copy` and costs no
/// allocation to hand off: at most `N` bytes of UTF-8, cut at a character boundary (and
/// ended with `…`) when longer. Serialised as a JSON string.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct InlineText<const N: usize> {
    len: usize,
    bytes: [u8; N],
}

impl<const N: usize> InlineText<N> {
    /// `s`, cut to fit.
    pub fn new(s: &str) -> Self {
        const ELLIPSIS: &str = "…";
        let mut t = InlineText {
            len: 0,
            bytes: [0; N],
        };
        let (body, tail) = if s.len() <= N {
            (s, "")
        } else {
            let mut end = N.saturating_sub(ELLIPSIS.len());
            while !s.is_char_boundary(end) {
                end -= 1;
            }
            (&s[..end], if N >= ELLIPSIS.len() { ELLIPSIS } else { "" })
        };
        for part in [body, tail] {
            t.bytes[t.len..t.len + part.len()].copy_from_slice(part.as_bytes());
            t.len += part.len();
        }
        t
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        // Only whole characters are ever copied in (see `new`).
        std::str::from_utf8(&self.bytes[..self.len]).unwrap_or("")
    }
}

impl<const N: usize> Default for InlineText<N> {
    fn default() -> Self {
        InlineText::new("")
    }
}

impl<const N: usize> std::fmt::Debug for InlineText<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.as_str().fmt(f)
    }
}

impl<const N: usize> serde::Serialize for InlineText<N> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// One parameter set request from the live view (`--live-tune`), accepted or refused: the
/// `/params` channel. Built off the real-time thread (by the live view's handler); its
/// texts are inline so the hand-off to the logger stays the same `Copy` message.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ParamRecord {
    /// CLOCK_MONOTONIC time of the answer, ns.
    pub t_mono_ns: u64,
    /// The cycle from which the change took effect (accepted), or the last cycle the live
    /// view had seen (refused); `None` if accepted but not yet taken by the loop when the
    /// answer went out (the run was ending).
    pub cycle: Option<u64>,
    /// The parameter's name as the client sent it.
    pub key: InlineText<40>,
    /// The value in use before (`None`: not a writable parameter).
    pub old: Option<f64>,
    /// The value asked for (`None`: not a number).
    pub new: Option<f64>,
    /// The client's address as the gate saw it.
    pub client: Option<std::net::SocketAddr>,
    /// Whether the change was applied.
    pub accepted: bool,
    /// Why it was refused (the validator's message), empty when accepted.
    pub message: InlineText<136>,
}

/// What the real-time thread sends to the logger thread.
///
/// Nearly every message is a `Cycle`, and boxing it would allocate on the real-time
/// path, so the size difference between variants is accepted.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LogMessage {
    /// One per cycle.
    Cycle(CycleRecord),
    /// A fault or safety event.
    Fault(FaultRecord),
    /// A raw CAN frame.
    CanFrame(RawCanRecord),
    /// A live parameter set request (`/params`); never sent by the real-time thread.
    Param(ParamRecord),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inline_text_keeps_short_texts_and_cuts_long_ones_at_a_character() {
        assert_eq!(InlineText::<8>::new("kp").as_str(), "kp");
        assert_eq!(InlineText::<8>::new("12345678").as_str(), "12345678");
        // 9 bytes into 8: five bytes and the three of "…".
        assert_eq!(InlineText::<8>::new("123456789").as_str(), "12345…");
        // "é" is two bytes: the cut falls before it, never inside.
        assert_eq!(InlineText::<8>::new("1234éé789").as_str(), "1234…");
        assert_eq!(
            serde_json::to_string(&InlineText::<8>::new("a\"b")).unwrap(),
            r#""a\"b""#
        );
    }

    #[test]
    fn a_param_record_does_not_grow_the_real_time_hand_off() {
        // The channel's slots are LogMessage-sized; the cycle record sets that size.
        assert!(
            std::mem::size_of::<ParamRecord>() <= std::mem::size_of::<CycleRecord>(),
            "{} > {}",
            std::mem::size_of::<ParamRecord>(),
            std::mem::size_of::<CycleRecord>()
        );
    }
}
