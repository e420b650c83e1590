//! The logger's former hand-written JSON encoder (zmij/itoa, until serde_json replaced it),
//! kept only as the baseline that its replacement is checked against: the byte-identity
//! tests in `json.rs` and the side-by-side figures of `benches/mcap_logger.rs` both include
//! this file with `#[path]`. The includer brings the record types into scope (`super::`).
#![allow(dead_code)]

use super::{ActuatorRecord, CornerControlRecord, CycleRecord, FaultRecord, RawCanRecord};

/// A reused JSON output buffer with number formatters.
///
/// Keys are `'static` identifiers that need no escaping; only string values are escaped.
pub(super) struct JsonBuf {
    pub(super) buf: Vec<u8>,
    /// A value was written in the current object, so the next key needs a comma.
    comma: bool,
    floats: zmij::Buffer,
    ints: itoa::Buffer,
}

impl JsonBuf {
    pub(super) fn new() -> Self {
        JsonBuf {
            buf: Vec::with_capacity(1024),
            comma: false,
            floats: zmij::Buffer::new(),
            ints: itoa::Buffer::new(),
        }
    }

    #[inline(always)]
    pub(super) fn bytes(&self) -> &[u8] {
        &self.buf
    }

    #[inline(always)]
    pub(super) fn begin(&mut self) {
        self.buf.clear();
        self.open();
    }

    #[inline(always)]
    pub(super) fn end(&mut self) {
        self.close();
    }

    #[inline(always)]
    pub(super) fn open(&mut self) {
        self.buf.push(b'{');
        self.comma = false;
    }

    #[inline(always)]
    pub(super) fn close(&mut self) {
        self.buf.push(b'}');
        self.comma = true;
    }

    #[inline(always)]
    pub(super) fn key(&mut self, key: &str) {
        debug_assert!(key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_'));
        if self.comma {
            self.buf.push(b',');
        }
        self.buf.push(b'"');
        self.buf.extend_from_slice(key.as_bytes());
        self.buf.extend_from_slice(b"\":");
        self.comma = true;
    }

    #[inline(always)]
    pub(super) fn object(&mut self, key: &str) {
        self.key(key);
        self.open();
    }

    /// JSON has no NaN or infinity: those become `null` (the schemas allow it).
    #[inline(always)]
    pub(super) fn f64(&mut self, key: &str, v: f64) {
        self.key(key);
        if v.is_finite() {
            self.buf
                .extend_from_slice(self.floats.format_finite(v).as_bytes());
        } else {
            self.buf.extend_from_slice(b"null");
        }
    }

    #[inline(always)]
    pub(super) fn u64(&mut self, key: &str, v: u64) {
        self.key(key);
        self.buf.extend_from_slice(self.ints.format(v).as_bytes());
    }

    #[inline(always)]
    pub(super) fn i64(&mut self, key: &str, v: i64) {
        self.key(key);
        self.buf.extend_from_slice(self.ints.format(v).as_bytes());
    }

    #[inline(always)]
    pub(super) fn bool(&mut self, key: &str, v: bool) {
        self.key(key);
        self.buf
            .extend_from_slice(if v { b"true" as &[u8] } else { b"false" });
    }

    #[inline(always)]
    pub(super) fn str(&mut self, key: &str, v: &str) {
        self.key(key);
        self.buf.push(b'"');
        for c in v.chars() {
            match c {
                '"' => self.buf.extend_from_slice(b"\\\""),
                '\\' => self.buf.extend_from_slice(b"\\\\"),
                c if (c as u32) < 0x20 => self
                    .buf
                    .extend_from_slice(format!("\\u{:04x}", c as u32).as_bytes()),
                c => {
                    let mut utf8 = [0; 4];
                    self.buf
                        .extend_from_slice(c.encode_utf8(&mut utf8).as_bytes());
                }
            }
        }
        self.buf.push(b'"');
    }

    #[inline(always)]
    pub(super) fn u8_array(&mut self, key: &str, v: &[u8]) {
        self.key(key);
        self.buf.push(b'[');
        for (i, b) in v.iter().enumerate() {
            if i > 0 {
                self.buf.push(b',');
            }
            self.buf.extend_from_slice(self.ints.format(*b).as_bytes());
        }
        self.buf.push(b']');
    }
}

pub(super) fn encode_plant_state(j: &mut JsonBuf, c: &CycleRecord) {
    let s = &c.state;
    j.begin();
    j.u64("cycle", c.cycle);
    j.f64("sim_time_s", c.sim_time_s);
    j.f64("xc_m", s.xc_m);
    j.f64("pitch_rad", s.pitch_rad);
    j.f64("x1_m", s.x1_m);
    j.f64("x2_m", s.x2_m);
    j.f64("xc_dot_mps", s.xc_dot_mps);
    j.f64("pitch_rate_radps", s.pitch_rate_radps);
    j.f64("x1_dot_mps", s.x1_dot_mps);
    j.f64("x2_dot_mps", s.x2_dot_mps);
    j.f64("body_acc_mps2", s.body_acc_mps2);
    j.end();
}

pub(super) fn encode_road(j: &mut JsonBuf, c: &CycleRecord) {
    j.begin();
    j.u64("cycle", c.cycle);
    j.f64("y1_m", c.road.y1_m);
    j.f64("y2_m", c.road.y2_m);
    j.end();
}

pub(super) fn encode_controller(j: &mut JsonBuf, c: &CycleRecord) {
    pub(super) fn corner(j: &mut JsonBuf, key: &str, r: &CornerControlRecord) {
        j.object(key);
        j.f64("error_mps", r.error_mps);
        j.f64("p_n", r.p_n);
        j.f64("i_n", r.i_n);
        j.f64("d_n", r.d_n);
        j.f64("command_n", r.command_n);
        j.close();
    }
    j.begin();
    j.u64("cycle", c.cycle);
    corner(j, "front", &c.controller[0]);
    corner(j, "rear", &c.controller[1]);
    j.end();
}

pub(super) fn encode_actuator(j: &mut JsonBuf, c: &CycleRecord) {
    pub(super) fn corner(j: &mut JsonBuf, key: &str, r: &ActuatorRecord) {
        j.object(key);
        j.f64("commanded_n", r.commanded_n);
        j.f64("measured_n", r.measured_n);
        j.bool("enabled", r.enabled);
        j.close();
    }
    j.begin();
    j.u64("cycle", c.cycle);
    corner(j, "front", &c.actuator[0]);
    corner(j, "rear", &c.actuator[1]);
    j.str("phase", c.phase);
    j.end();
}

pub(super) fn encode_timing(j: &mut JsonBuf, c: &CycleRecord) {
    let t = &c.timing;
    j.begin();
    j.u64("cycle", c.cycle);
    j.u64("t_mono_ns", c.t_mono_ns);
    j.i64("wake_latency_ns", t.wake_latency_ns);
    j.u64("exec_ns", t.exec_ns);
    j.u64("period_ns", t.period_ns);
    j.bool("overrun", t.overrun);
    j.end();
}

pub(super) fn encode_fault(j: &mut JsonBuf, f: &FaultRecord) {
    j.begin();
    j.u64("t_mono_ns", f.t_mono_ns);
    j.u64("cycle", f.cycle);
    j.str("kind", f.kind);
    j.i64("detail", f.detail);
    j.f64("value", f.value);
    j.f64("limit", f.limit);
    j.end();
}

pub(super) fn encode_can(j: &mut JsonBuf, f: &RawCanRecord) {
    j.begin();
    j.u64("t_mono_ns", f.t_mono_ns);
    j.u64("id", u64::from(f.id));
    j.u64("dlc", u64::from(f.dlc));
    j.u8_array("data", &f.data[..usize::from(f.dlc).min(f.data.len())]);
    j.bool("tx", f.tx);
    j.end();
}
