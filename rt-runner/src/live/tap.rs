//! [`LiveTap`]: the logger thread's side of the live view. It sees every record after the
//! logger wrote it, decimates the per-cycle channels to the live rate, keeps each window's
//! minimum and maximum of every field, and publishes `/bench/status` at 10 Hz.
//!
//! # Decimation
//!
//! The cycles are cut into windows of `window_cycles` (cycle rate / `--live-rate-hz`),
//! aligned to the cycle index: a window ends at a cycle `c` with `(c + 1) % window_cycles
//! == 0`. At its end the window's **last** record goes out on the five per-cycle topics,
//! byte for byte what the MCAP log holds for that cycle, so a layout made for the file
//! works live. Next to each topic, `TOPIC/envelope` carries `min` and `max`: the same
//! message shape, each field the window's minimum and maximum (booleans: all and any;
//! `cycle`: the window's first and last), so a one-cycle spike between two published
//! samples is still seen. A NaN anywhere in the window makes that field's min and max
//! `null`. A window cut short (records dropped in the hand-off) is published when the
//! next window's first record arrives.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use foxglove::{PartialMetadata, RawChannel};
use serde_json::{json, Value};

use crate::log::mcap::json::{
    encode_actuator, encode_controller, encode_fault, encode_params, encode_plant_state,
    encode_road, encode_timing, JsonBuf,
};
use crate::log::mcap::{RecordTap, PER_CYCLE_TOPICS};
use crate::log::record::{CycleRecord, LogMessage};
use crate::rt::clock::{monotonic_now_ns, ClockAnchor};
use crate::supervisor::TripReason;

use super::{LiveShared, STATUS_PERIOD_NS};

/// One per-cycle topic's encoder (the log's own).
type Encoder = fn(&mut JsonBuf, &CycleRecord);

/// The encoders of [`PER_CYCLE_TOPICS`], in its order.
const ENCODERS: [Encoder; 5] = [
    encode_plant_state,
    encode_road,
    encode_controller,
    encode_actuator,
    encode_timing,
];

/// The channels a tap publishes on.
pub(super) struct TapChannels {
    /// [`PER_CYCLE_TOPICS`], in order.
    pub(super) per_cycle: [Arc<RawChannel>; 5],
    /// `TOPIC/envelope` of each.
    pub(super) envelope: [Arc<RawChannel>; 5],
    pub(super) fault: Arc<RawChannel>,
    pub(super) status: Arc<RawChannel>,
    /// `/params`: every parameter set request, as the log holds it.
    pub(super) params: Arc<RawChannel>,
}

/// Every float field of a cycle record, for the window's min and max.
fn floats(r: &mut CycleRecord) -> [&mut f64; 26] {
    let [cf, cr] = &mut r.controller;
    let [af, ar] = &mut r.actuator;
    let s = &mut r.state;
    [
        &mut r.sim_time_s,
        &mut s.xc_m,
        &mut s.pitch_rad,
        &mut s.x1_m,
        &mut s.x2_m,
        &mut s.xc_dot_mps,
        &mut s.pitch_rate_radps,
        &mut s.x1_dot_mps,
        &mut s.x2_dot_mps,
        &mut s.body_acc_mps2,
        &mut r.road.y1_m,
        &mut r.road.y2_m,
        &mut cf.error_mps,
        &mut cf.p_n,
        &mut cf.i_n,
        &mut cf.d_n,
        &mut cf.command_n,
        &mut cr.error_mps,
        &mut cr.p_n,
        &mut cr.i_n,
        &mut cr.d_n,
        &mut cr.command_n,
        &mut af.commanded_n,
        &mut af.measured_n,
        &mut ar.commanded_n,
        &mut ar.measured_n,
    ]
}

/// NaN-propagating min and max: a NaN is never hidden behind a number.
fn lower(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.min(b)
    }
}

fn upper(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// A window's minimum and maximum record, and its last one.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Window {
    /// Records folded in; 0 for an empty window.
    pub(super) samples: u64,
    pub(super) min: CycleRecord,
    pub(super) max: CycleRecord,
    pub(super) last: CycleRecord,
}

impl Window {
    /// Adds `c` (the window's records arrive in cycle order).
    pub(super) fn fold(&mut self, c: &CycleRecord) {
        if self.samples == 0 {
            *self = Window {
                samples: 1,
                min: *c,
                max: *c,
                last: *c,
            };
            return;
        }
        self.samples += 1;
        self.last = *c;
        self.max.cycle = c.cycle;
        self.max.t_mono_ns = c.t_mono_ns;
        let mut value = *c;
        let values = floats(&mut value);
        for (v, (lo, hi)) in values
            .into_iter()
            .zip(floats(&mut self.min).into_iter().zip(floats(&mut self.max)))
        {
            *lo = lower(*lo, *v);
            *hi = upper(*hi, *v);
        }
        let (lo, hi) = (&mut self.min.timing, &mut self.max.timing);
        lo.wake_latency_ns = lo.wake_latency_ns.min(c.timing.wake_latency_ns);
        hi.wake_latency_ns = hi.wake_latency_ns.max(c.timing.wake_latency_ns);
        lo.exec_ns = lo.exec_ns.min(c.timing.exec_ns);
        hi.exec_ns = hi.exec_ns.max(c.timing.exec_ns);
        lo.period_ns = lo.period_ns.min(c.timing.period_ns);
        hi.period_ns = hi.period_ns.max(c.timing.period_ns);
        lo.overrun &= c.timing.overrun;
        hi.overrun |= c.timing.overrun;
        for (k, a) in c.actuator.iter().enumerate() {
            self.min.actuator[k].enabled &= a.enabled;
            self.max.actuator[k].enabled |= a.enabled;
        }
        // A phase is not ordered: both sides show the latest one.
        self.min.phase = c.phase;
        self.max.phase = c.phase;
    }
}

/// What `/bench/status` reports, accumulated from the records.
#[derive(Debug, Default)]
struct Status {
    phase: &'static str,
    phases_seen: Vec<&'static str>,
    trips: Vec<&'static str>,
    faults: u64,
    cycles: u64,
    overruns: u64,
    first: Option<(u64, u64)>,
    last_cycle: u64,
    last_t_mono_ns: u64,
    /// Largest |commanded force| since the last status message, N.
    window_force_n: f64,
    /// Largest |commanded force| of the run, N.
    max_force_n: f64,
}

/// The logger thread's live publisher. See the [module docs](self).
pub struct LiveTap {
    channels: TapChannels,
    shared: Arc<LiveShared>,
    window_cycles: u64,
    period_ns: u64,
    force_limit_n: f64,
    window: Window,
    json: JsonBuf,
    status: Status,
    next_status_ns: u64,
    /// The log's clock anchor ([`RecordTap::start`]): live `log_time`s are the file's
    /// epoch times. `None` (no logger started the tap) publishes monotonic times.
    anchor: Option<ClockAnchor>,
}

impl LiveTap {
    pub(super) fn new(
        channels: TapChannels,
        shared: Arc<LiveShared>,
        window_cycles: u64,
        period_ns: u64,
        force_limit_n: f64,
    ) -> Self {
        LiveTap {
            channels,
            shared,
            window_cycles: window_cycles.max(1),
            period_ns,
            force_limit_n,
            window: Window::default(),
            json: JsonBuf::new(),
            status: Status::default(),
            next_status_ns: 0,
            anchor: None,
        }
    }

    /// The `log_time` of the monotonic time `t_mono_ns`: what the MCAP file writes for it.
    fn log_time(&self, t_mono_ns: u64) -> Option<u64> {
        Some(self.anchor.map_or(t_mono_ns, |a| a.wall_of(t_mono_ns)))
    }

    /// Publishes the message just encoded (an event: every record, no decimation) on
    /// `channel`, stamped like the log's.
    fn publish_event(&self, channel: &RawChannel, t_mono_ns: u64) {
        channel.log_with_meta(
            self.json.bytes(),
            PartialMetadata {
                log_time: self.log_time(t_mono_ns),
            },
        );
        self.shared.published.fetch_add(1, Ordering::Relaxed);
    }

    fn cycle(&mut self, c: &CycleRecord) {
        let window_of = |cycle: u64| cycle / self.window_cycles;
        if self.window.samples > 0 && window_of(self.window.last.cycle) != window_of(c.cycle) {
            // The previous window lost its last records in the hand-off: publish what it has.
            self.publish_window();
        }
        self.window.fold(c);
        if (c.cycle + 1).is_multiple_of(self.window_cycles) {
            self.publish_window();
        }
        let s = &mut self.status;
        s.cycles += 1;
        s.overruns += u64::from(c.timing.overrun);
        s.first.get_or_insert((c.cycle, c.t_mono_ns));
        s.last_cycle = c.cycle;
        s.last_t_mono_ns = c.t_mono_ns;
        if s.phase != c.phase {
            s.phase = c.phase;
            s.phases_seen.push(c.phase);
            // A phase change goes out at the next poll, not up to 100 ms later.
            self.next_status_ns = 0;
        }
        for a in &c.actuator {
            s.window_force_n = upper(s.window_force_n, a.commanded_n.abs());
            s.max_force_n = upper(s.max_force_n, a.commanded_n.abs());
        }
        self.shared.cycle.store(c.cycle, Ordering::Relaxed);
    }

    fn publish_window(&mut self) {
        let w = std::mem::take(&mut self.window);
        let meta = PartialMetadata {
            log_time: self.log_time(w.last.t_mono_ns),
        };
        let mut published = 0;
        for (k, encode) in ENCODERS.iter().enumerate() {
            encode(&mut self.json, &w.last);
            self.channels.per_cycle[k].log_with_meta(self.json.bytes(), meta);
            encode(&mut self.json, &w.min);
            let min: Value = serde_json::from_slice(self.json.bytes()).unwrap_or(Value::Null);
            encode(&mut self.json, &w.max);
            let max: Value = serde_json::from_slice(self.json.bytes()).unwrap_or(Value::Null);
            let envelope = json!({ "samples": w.samples, "min": min, "max": max });
            let bytes = serde_json::to_vec(&envelope).unwrap_or_default();
            self.channels.envelope[k].log_with_meta(&bytes, meta);
            published += 2;
        }
        self.shared
            .published
            .fetch_add(published, Ordering::Relaxed);
    }

    /// The `/bench/status` message.
    fn status_json(&self, dropped: u64) -> Value {
        let s = &self.status;
        let share = |f: f64| {
            if self.force_limit_n > 0.0 {
                f / self.force_limit_n
            } else {
                f64::NAN
            }
        };
        // Scheduled wake-ups behind the nominal timeline (cycles the pacer skipped).
        let slip_ns = s.first.map_or(0, |(c0, t0)| {
            let nominal = (s.last_cycle - c0).saturating_mul(self.period_ns);
            s.last_t_mono_ns.saturating_sub(t0) as i64 - nominal as i64
        });
        json!({
            "cycle": s.last_cycle,
            "phase": s.phase,
            "phases_seen": s.phases_seen,
            "trips": s.trips,
            "faults": s.faults,
            "cycles_seen": s.cycles,
            "overruns": s.overruns,
            "force_share": finite(share(s.window_force_n)),
            "force_share_max": finite(share(s.max_force_n)),
            "time_slip_ns": slip_ns,
            "logger_lag_ns": monotonic_now_ns().saturating_sub(s.last_t_mono_ns),
            "log_dropped": dropped,
            "live_clients": self.shared.clients.load(Ordering::Relaxed),
            "live_dropped": self.shared.dropped_total(),
            "operator_stop": self.shared.stop_requested(),
        })
    }
}

/// NaN and ±∞ as `null`, as the log writes them.
fn finite(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

impl RecordTap for LiveTap {
    fn start(&mut self, anchor: &ClockAnchor) {
        self.anchor = Some(*anchor);
    }

    fn record(&mut self, msg: &LogMessage) {
        match msg {
            LogMessage::Cycle(c) => self.cycle(c),
            LogMessage::Fault(f) => {
                self.status.faults += 1;
                if TripReason::ALL.iter().any(|t| t.as_str() == f.kind) {
                    self.status.trips.push(f.kind);
                }
                encode_fault(&mut self.json, f);
                self.publish_event(&self.channels.fault, f.t_mono_ns);
            }
            LogMessage::Param(p) => {
                encode_params(&mut self.json, p);
                self.publish_event(&self.channels.params, p.t_mono_ns);
            }
            // Raw CAN frames are for the file: at several kHz they would crowd out the rest.
            LogMessage::CanFrame(_) => {}
        }
    }

    fn poll(&mut self, dropped: u64) {
        let now = monotonic_now_ns();
        if now < self.next_status_ns || self.status.first.is_none() {
            return;
        }
        self.next_status_ns = now + STATUS_PERIOD_NS;
        self.publish_status(dropped);
    }
}

impl Drop for LiveTap {
    /// The logger thread ends with the run: one last status with the final phase.
    fn drop(&mut self) {
        if self.status.first.is_some() {
            if self.window.samples > 0 {
                self.publish_window();
            }
            self.publish_status(self.shared.log_dropped.load(Ordering::Relaxed));
        }
    }
}

impl LiveTap {
    fn publish_status(&mut self, dropped: u64) {
        self.shared.log_dropped.store(dropped, Ordering::Relaxed);
        let bytes = serde_json::to_vec(&self.status_json(dropped)).unwrap_or_default();
        self.channels.status.log_with_meta(
            &bytes,
            PartialMetadata {
                log_time: self.log_time(self.status.last_t_mono_ns),
            },
        );
        self.status.window_force_n = 0.0;
        self.shared.published.fetch_add(1, Ordering::Relaxed);
    }
}

/// The topics of [`TapChannels::per_cycle`] and their envelopes.
pub(super) fn envelope_topic(topic: &str) -> String {
    format!("{topic}/envelope")
}

/// Sanity: the tap publishes on exactly the log's per-cycle topics.
const _: () = assert!(PER_CYCLE_TOPICS.len() == ENCODERS.len());

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::synthetic_cycle;

    #[test]
    fn a_window_keeps_the_spike_between_two_published_samples() {
        let mut w = Window::default();
        for i in 0..10 {
            let mut c = synthetic_cycle(i, 1_000 + i);
            c.state.body_acc_mps2 = 1.0;
            c.actuator[0].commanded_n = -(i as f64);
            c.timing.exec_ns = 100;
            if i == 4 {
                c.state.body_acc_mps2 = 50.0;
                c.timing.exec_ns = 9_000;
                c.timing.overrun = true;
                c.actuator[1].enabled = false;
            } else {
                c.actuator[1].enabled = true;
            }
            w.fold(&c);
        }
        assert_eq!(w.samples, 10);
        assert_eq!(w.last.cycle, 9);
        assert_eq!(
            w.last.state.body_acc_mps2, 1.0,
            "the last sample hides the spike"
        );
        assert_eq!(w.max.state.body_acc_mps2, 50.0);
        assert_eq!(w.min.state.body_acc_mps2, 1.0);
        assert_eq!(w.min.actuator[0].commanded_n, -9.0);
        assert_eq!(w.max.actuator[0].commanded_n, 0.0);
        assert_eq!((w.min.timing.exec_ns, w.max.timing.exec_ns), (100, 9_000));
        assert!(w.max.timing.overrun && !w.min.timing.overrun);
        assert!(w.max.actuator[1].enabled && !w.min.actuator[1].enabled);
        assert_eq!((w.min.cycle, w.max.cycle), (0, 9));
    }

    #[test]
    fn a_nan_in_the_window_is_never_hidden() {
        let mut w = Window::default();
        for i in 0..3 {
            let mut c = synthetic_cycle(i, i);
            if i == 1 {
                c.road.y1_m = f64::NAN;
            }
            w.fold(&c);
        }
        assert!(w.min.road.y1_m.is_nan() && w.max.road.y1_m.is_nan());
        assert!(!w.last.road.y1_m.is_nan());
        // Also when the NaN is the first sample.
        let mut w = Window::default();
        let mut c = synthetic_cycle(0, 0);
        c.state.xc_m = f64::NAN;
        w.fold(&c);
        w.fold(&synthetic_cycle(1, 1));
        assert!(w.min.state.xc_m.is_nan() && w.max.state.xc_m.is_nan());
    }
}
