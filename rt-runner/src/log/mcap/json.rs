//! The JSON of every MCAP channel: derived `Serialize` views of the records, written by
//! `serde_json::to_writer` into one reused buffer. No `Value` is built and, once the buffer
//! has grown to the largest message, encoding a cycle allocates nothing (the logger thread
//! does this, never the real-time one).
//!
//! serde_json writes floats in shortest round-trip form (zmij, the crate the former
//! hand-written encoder used, so the digits are the same) and NaN and ±∞ as `null`, which is
//! why every float property of the schemas has type `["number", "null"]`.

use serde::Serialize;
use serde_json::Value;

use crate::log::record::{
    ActuatorRecord, CornerControlRecord, CycleRecord, FaultRecord, ParamRecord, PlantStateRecord,
    RawCanRecord, RoadRecord, TimingRecord,
};

/// The reused output buffer of the logger thread.
pub(crate) struct JsonBuf {
    buf: Vec<u8>,
}

impl JsonBuf {
    pub(crate) fn new() -> Self {
        JsonBuf {
            buf: Vec::with_capacity(1024),
        }
    }

    /// The last message written.
    #[inline(always)]
    pub(crate) fn bytes(&self) -> &[u8] {
        &self.buf
    }

    /// Replaces the buffer's content with `msg` as JSON.
    #[inline(always)]
    fn write(&mut self, msg: &impl Serialize) {
        self.buf.clear();
        // A Vec's writes cannot fail, the derived impls raise no error of their own and every
        // map key is a string, so serde_json has nothing to report.
        serde_json::to_writer(&mut self.buf, msg).expect("the log's JSON cannot fail to encode");
    }
}

/// `/plant/state`: the cycle, its simulated time and the state's fields at the top level.
#[derive(Serialize)]
struct PlantStateMsg<'a> {
    cycle: u64,
    sim_time_s: f64,
    #[serde(flatten)]
    state: &'a PlantStateRecord,
}

/// `/road/input`.
#[derive(Serialize)]
struct RoadMsg<'a> {
    cycle: u64,
    #[serde(flatten)]
    road: &'a RoadRecord,
}

/// `/controller`: one object per corner.
#[derive(Serialize)]
struct ControllerMsg<'a> {
    cycle: u64,
    front: &'a CornerControlRecord,
    rear: &'a CornerControlRecord,
}

/// `/actuator`: one object per corner, then the bench's phase.
#[derive(Serialize)]
struct ActuatorMsg<'a> {
    cycle: u64,
    front: &'a ActuatorRecord,
    rear: &'a ActuatorRecord,
    phase: &'static str,
}

/// `/timing`: also the cycle's monotonic time, which `log_time` (wall time) does not give.
#[derive(Serialize)]
struct TimingMsg<'a> {
    cycle: u64,
    t_mono_ns: u64,
    #[serde(flatten)]
    timing: &'a TimingRecord,
}

/// `/can/frames`: `data` holds only the first `dlc` bytes.
#[derive(Serialize)]
struct CanMsg<'a> {
    t_mono_ns: u64,
    id: u16,
    dlc: u8,
    data: &'a [u8],
    tx: bool,
}

/// `/logger/status` and `/summary`: the logger's counters, and the run's summary in the latter.
#[derive(Serialize)]
pub(super) struct Counters<'a> {
    pub(super) cycles_written: u64,
    pub(super) faults_written: u64,
    pub(super) can_frames_written: u64,
    pub(super) dropped: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) run: Option<&'a Value>,
}

pub(crate) fn encode_plant_state(j: &mut JsonBuf, c: &CycleRecord) {
    j.write(&PlantStateMsg {
        cycle: c.cycle,
        sim_time_s: c.sim_time_s,
        state: &c.state,
    });
}

pub(crate) fn encode_road(j: &mut JsonBuf, c: &CycleRecord) {
    j.write(&RoadMsg {
        cycle: c.cycle,
        road: &c.road,
    });
}

pub(crate) fn encode_controller(j: &mut JsonBuf, c: &CycleRecord) {
    j.write(&ControllerMsg {
        cycle: c.cycle,
        front: &c.controller[0],
        rear: &c.controller[1],
    });
}

pub(crate) fn encode_actuator(j: &mut JsonBuf, c: &CycleRecord) {
    j.write(&ActuatorMsg {
        cycle: c.cycle,
        front: &c.actuator[0],
        rear: &c.actuator[1],
        phase: c.phase,
    });
}

pub(crate) fn encode_timing(j: &mut JsonBuf, c: &CycleRecord) {
    j.write(&TimingMsg {
        cycle: c.cycle,
        t_mono_ns: c.t_mono_ns,
        timing: &c.timing,
    });
}

pub(crate) fn encode_fault(j: &mut JsonBuf, f: &FaultRecord) {
    j.write(f);
}

/// `/params`: the record as it is (the live view publishes the same bytes).
pub(crate) fn encode_params(j: &mut JsonBuf, p: &ParamRecord) {
    j.write(p);
}

pub(super) fn encode_can(j: &mut JsonBuf, f: &RawCanRecord) {
    j.write(&CanMsg {
        t_mono_ns: f.t_mono_ns,
        id: f.id,
        dlc: f.dlc,
        data: &f.data[..usize::from(f.dlc).min(f.data.len())],
        tx: f.tx,
    });
}

/// The counter object shared by `/logger/status` and `/summary`.
pub(super) fn encode_counters(j: &mut JsonBuf, counters: &Counters) {
    j.write(counters);
}

/// The former encoder, the reference of the byte-identity test.
#[cfg(test)]
#[path = "json_baseline.rs"]
mod baseline;

#[cfg(test)]
mod tests {
    use super::baseline;
    use super::*;
    use crate::bench::BenchPhase;
    use crate::log::mcap::schema::schema_for;
    use crate::log::mcap::writer::Topic;
    use crate::testing::synthetic_cycle;

    /// Floats that stress the formatter: signed zero, subnormals, the extremes, a value
    /// with no short decimal form, and the three that JSON cannot represent.
    const HARD_FLOATS: [f64; 13] = [
        0.0,
        -0.0,
        1.0,
        -1.5e-300,
        1e300,
        f64::MIN_POSITIVE,
        f64::MAX,
        5e-324,
        0.1 + 0.2,
        123_456_789.125,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];

    const PHASES: [BenchPhase; 7] = [
        BenchPhase::Connecting,
        BenchPhase::Ready,
        BenchPhase::Armed,
        BenchPhase::Active,
        BenchPhase::Holding,
        BenchPhase::RampingDown,
        BenchPhase::Safe,
    ];

    /// Cycle records as a run writes them, plus each hard float in every field.
    fn cycles() -> Vec<CycleRecord> {
        let mut out: Vec<CycleRecord> = (0..3_000)
            .map(|i| {
                let mut c = synthetic_cycle(i * 7, 1_000_000_000 + i * 1_000_000);
                c.phase = PHASES[i as usize % PHASES.len()].as_str();
                c.actuator[1].enabled = i % 3 == 0;
                c.timing.wake_latency_ns = (i as i64 - 1_500) * 37;
                c.timing.overrun = i % 11 == 0;
                c
            })
            .collect();
        for (k, &v) in HARD_FLOATS.iter().enumerate() {
            let mut c = synthetic_cycle(k as u64, u64::MAX - k as u64);
            let s = &mut c.state;
            for f in [
                &mut c.sim_time_s,
                &mut s.xc_m,
                &mut s.pitch_rad,
                &mut s.x1_m,
                &mut s.x2_m,
                &mut s.xc_dot_mps,
                &mut s.pitch_rate_radps,
                &mut s.x1_dot_mps,
                &mut s.x2_dot_mps,
                &mut s.body_acc_mps2,
                &mut c.road.y1_m,
                &mut c.road.y2_m,
                &mut c.controller[0].error_mps,
                &mut c.controller[0].p_n,
                &mut c.controller[1].i_n,
                &mut c.controller[1].d_n,
                &mut c.controller[1].command_n,
                &mut c.actuator[0].commanded_n,
                &mut c.actuator[1].measured_n,
            ] {
                *f = v;
            }
            c.timing.wake_latency_ns = i64::MIN + k as i64;
            c.timing.exec_ns = u64::MAX - k as u64;
            out.push(c);
        }
        out
    }

    fn faults() -> Vec<FaultRecord> {
        let mut out = vec![
            FaultRecord::event(1, 2, "feedback_lost", 3),
            FaultRecord::event(u64::MAX, 0, "safe_state_entered", i64::MIN),
        ];
        for (k, &v) in HARD_FLOATS.iter().enumerate() {
            out.push(FaultRecord {
                t_mono_ns: 10 + k as u64,
                cycle: k as u64,
                kind: "deflection_limit",
                detail: -(k as i64),
                value: v,
                limit: -v,
            });
        }
        out
    }

    fn frames() -> Vec<RawCanRecord> {
        // dlc 9..=15 is what a CAN FD-sized dlc would look like: the data is clipped to 8.
        (0..16u8)
            .map(|dlc| RawCanRecord {
                t_mono_ns: u64::from(dlc) * 1_000,
                id: 0x100 + u16::from(dlc) * 0x71,
                dlc,
                data: [0, 1, 0x7f, 0x80, 0xfe, 0xff, dlc, 255 - dlc],
                tx: dlc % 2 == 0,
            })
            .collect()
    }

    fn text(bytes: &[u8]) -> &str {
        std::str::from_utf8(bytes).unwrap()
    }

    #[test]
    fn the_bytes_are_those_of_the_former_encoder() {
        let mut new = JsonBuf::new();
        let mut old = baseline::JsonBuf::new();
        type Pair = (
            fn(&mut JsonBuf, &CycleRecord),
            fn(&mut baseline::JsonBuf, &CycleRecord),
        );
        let per_cycle: [Pair; 5] = [
            (encode_plant_state, baseline::encode_plant_state),
            (encode_road, baseline::encode_road),
            (encode_controller, baseline::encode_controller),
            (encode_actuator, baseline::encode_actuator),
            (encode_timing, baseline::encode_timing),
        ];
        for c in cycles() {
            for (encode_new, encode_old) in per_cycle {
                encode_new(&mut new, &c);
                encode_old(&mut old, &c);
                assert_eq!(text(new.bytes()), text(old.bytes()));
            }
        }
        for f in faults() {
            encode_fault(&mut new, &f);
            baseline::encode_fault(&mut old, &f);
            assert_eq!(text(new.bytes()), text(old.bytes()));
        }
        for f in frames() {
            encode_can(&mut new, &f);
            baseline::encode_can(&mut old, &f);
            assert_eq!(text(new.bytes()), text(old.bytes()));
        }
    }

    #[test]
    fn the_counters_carry_the_run_only_in_the_summary() {
        let mut j = JsonBuf::new();
        let mut counters = Counters {
            cycles_written: 1,
            faults_written: 2,
            can_frames_written: 3,
            dropped: u64::MAX,
            run: None,
        };
        encode_counters(&mut j, &counters);
        assert_eq!(
            text(j.bytes()),
            r#"{"cycles_written":1,"faults_written":2,"can_frames_written":3,"dropped":18446744073709551615}"#
        );
        let run = serde_json::json!({ "result": "pass", "x": f64::NAN });
        counters.run = Some(&run);
        encode_counters(&mut j, &counters);
        assert!(text(j.bytes())
            .ends_with(r#","dropped":18446744073709551615,"run":{"result":"pass","x":null}}"#));
    }

    #[test]
    fn non_finite_floats_become_null_and_numbers_round_trip() {
        let mut j = JsonBuf::new();
        for v in HARD_FLOATS {
            let f = FaultRecord {
                value: v,
                ..FaultRecord::event(0, 0, "x", 0)
            };
            encode_fault(&mut j, &f);
            let text = text(j.bytes());
            let parsed: Value =
                serde_json::from_str(text).unwrap_or_else(|e| panic!("{text}: {e}"));
            if v.is_finite() {
                // serde_json's default float parser may be 1 ULP off; std's is exact.
                let start = text.find("\"value\":").unwrap() + "\"value\":".len();
                let len = text[start..].find(',').unwrap();
                let number = &text[start..start + len];
                assert_eq!(
                    number.parse::<f64>().unwrap().to_bits(),
                    v.to_bits(),
                    "{text}"
                );
            } else {
                assert!(parsed["value"].is_null(), "{text}");
            }
        }
        let mut record = synthetic_cycle(3, 4);
        record.state.xc_m = f64::NAN;
        encode_plant_state(&mut j, &record);
        let parsed: Value = serde_json::from_slice(j.bytes()).unwrap();
        assert!(parsed["xc_m"].is_null());
        let schema = schema_for(Topic::PlantState);
        for key in schema["required"].as_array().unwrap() {
            assert!(parsed.get(key.as_str().unwrap()).is_some(), "{key} missing");
        }
    }

    /// Strings are escaped; serde_json writes `\n` and `\t` where the former encoder wrote
    /// `\u000a` and `\u0009`. No logged string has a control character (kinds and phases
    /// are identifiers), and both forms read back as the same string.
    #[test]
    fn strings_are_escaped_and_read_back_as_written() {
        let kind = "a\"b\\c\u{1}\t\né";
        let f = FaultRecord::event(0, 0, kind, 0);
        let mut j = JsonBuf::new();
        encode_fault(&mut j, &f);
        assert!(
            text(j.bytes()).contains(r#""kind":"a\"b\\c\u0001\t\né""#),
            "{}",
            text(j.bytes())
        );
        let parsed: Value = serde_json::from_slice(j.bytes()).unwrap();
        assert_eq!(parsed["kind"], kind);
        let mut old = baseline::JsonBuf::new();
        baseline::encode_fault(&mut old, &f);
        let parsed_old: Value = serde_json::from_slice(old.bytes()).unwrap();
        assert_eq!(parsed, parsed_old);
    }
}
