//! The end-of-run report of `rt-runner run`: the paper's ride metrics next to
//! cyclictest-style timing, as text for a person and as JSON for `--json` and the MCAP
//! `/summary`.

use std::path::PathBuf;

use serde_json::json;

use crate::rt_loop::LoopOutcome;

/// Everything a finished run reports.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// What the loop thread measured and counted.
    pub run: LoopOutcome,
    /// Records the logger dropped.
    pub log_dropped: u64,
    /// MCAP file written, if any (after a log failure: the partial file that holds what
    /// was written).
    pub log_path: Option<PathBuf>,
    /// Why the MCAP log failed (a full disk, an I/O error), if it did.
    pub log_error: Option<String>,
    /// Loop period, ns.
    pub period_ns: u64,
}

impl RunReport {
    /// The end-of-run summary as JSON (also written into the MCAP `/summary`).
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "end_reason": self.run.end_reason.as_str(),
            "fault": self.run.end_reason.is_fault(),
            "cycles": self.run.cycles,
            "period_ns": self.period_ns,
            "topology": { "controller": self.run.topology.0, "actuators": self.run.topology.1 },
            "scheduling": {
                "requested": self.run.rt.requested.to_string(),
                "obtained": self.run.rt.policy.to_string(),
                "realtime": self.run.rt.is_realtime(),
                "fallbacks": self.run.rt.fallbacks,
                "wake_mode": self.run.wake_mode.as_str(),
                "summary": self.run.rt.to_string(),
            },
            "timing": self.run.timing,
            "timing_guard": self.run.timing_guard,
            "metrics": self.run.metrics,
            "counters": self.run.counters,
            "log": { "path": self.log_path, "dropped": self.log_dropped, "error": self.log_error },
            "links": { "controller": self.run.links[0], "actuators": self.run.links[1] },
            "trips": self.run.trips,
        })
    }

    /// Human-readable end-of-run summary: paper metrics next to timing statistics.
    pub fn to_text(&self) -> String {
        let m = &self.run.metrics;
        let t = &self.run.timing;
        let mut s = String::new();
        use std::fmt::Write as _;
        let _ = writeln!(
            s,
            "run ended: {} after {} cycles ({:.3} s)",
            self.run.end_reason.as_str(),
            self.run.cycles,
            self.run.cycles as f64 * self.period_ns as f64 * 1e-9
        );
        let _ = writeln!(
            s,
            "topology: controller {}, actuators {}",
            self.run.topology.0, self.run.topology.1
        );
        let _ = writeln!(
            s,
            "scheduling: {}; wake {}",
            self.run.rt, self.run.wake_mode
        );
        let _ = writeln!(s, "\nride metrics (paper Section III-N):");
        let _ = writeln!(
            s,
            "  RMS body acceleration   {:8.4} m/s²   peak {:7.3} m/s²",
            m.rms_acc_mps2, m.peak_acc_mps2
        );
        let _ = writeln!(
            s,
            "  peak body displacement  {:8.2} mm",
            m.peak_disp_m * 1e3
        );
        let _ = writeln!(
            s,
            "  RMS pitch               {:8.4} °      peak {:7.4} °",
            m.rms_pitch_rad.to_degrees(),
            m.peak_pitch_rad.to_degrees()
        );
        let _ = writeln!(
            s,
            "  peak wheel hop f/r      {:8.2} / {:.2} mm",
            m.peak_wheel_hop_m[0] * 1e3,
            m.peak_wheel_hop_m[1] * 1e3
        );
        let _ = writeln!(s, "  settling (5% of peak)   {:8.3} s", m.settling_s);
        let _ = writeln!(
            s,
            "  peak force f/r          {:8.0} / {:.0} N ({:.0}% / {:.0}% of limit)",
            m.peak_force_n[0],
            m.peak_force_n[1],
            m.force_utilisation[0] * 100.0,
            m.force_utilisation[1] * 100.0
        );
        let _ = writeln!(
            s,
            "  peak susp. deflection   {:8.2} / {:.2} mm",
            m.peak_suspension_deflection_m[0] * 1e3,
            m.peak_suspension_deflection_m[1] * 1e3
        );
        let _ = writeln!(
            s,
            "  peak dyn. tyre force    {:8.0} / {:.0} N",
            m.peak_dynamic_tyre_force_n[0], m.peak_dynamic_tyre_force_n[1]
        );
        let (wk, we) = (&m.wk_body_acc, &m.we_pitch_acc);
        let _ = writeln!(
            s,
            "  ISO 2631-1 Wk body acc. {:8.4} m/s²   VDV {:.3} m/s^1.75, MTVV {:.3} m/s², crest {:.1}",
            wk.rms, wk.vdv, wk.mtvv, wk.crest_factor
        );
        let _ = writeln!(
            s,
            "  ISO 2631-1 We pitch acc.{:8.4} rad/s² VDV {:.3}",
            we.rms, we.vdv
        );
        let _ = writeln!(
            s,
            "  RMS dyn. tyre force     {:8.0} / {:.0} N   unloaded {:.1} / {:.1} ms",
            m.rms_dynamic_tyre_force_n[0],
            m.rms_dynamic_tyre_force_n[1],
            m.unloaded_s[0] * 1e3,
            m.unloaded_s[1] * 1e3
        );
        let _ = writeln!(
            s,
            "  RMS susp. deflection    {:8.2} / {:.2} mm (working space)",
            m.rms_suspension_deflection_m[0] * 1e3,
            m.rms_suspension_deflection_m[1] * 1e3
        );
        if let Some(t_lift) = m.lift_off_t_s {
            let _ = writeln!(s, "  WHEEL LIFT-OFF at t = {t_lift:.3} s: total tyre force < 0; the linear tyre model is not valid after this");
        }
        let _ = writeln!(s, "\ntiming (cyclictest-comparable, µs):");
        let prio = match self.run.rt.policy.priority() {
            p if p > 0 => p,
            _ => 0,
        };
        let _ = writeln!(
            s,
            "{}",
            t.cyclictest_line(0, self.run.rt.tid, prio, self.period_ns)
        );
        s.push_str(&t.percentile_table());
        if !s.ends_with('\n') {
            s.push('\n');
        }
        let g = &self.run.timing_guard;
        let _ = writeln!(
            s,
            "time base: simulated time {:.1} ms behind the wall clock at the end (max {:.1} ms; {} skipped cycles); worst overrun ratio {:.1}% per 1000 cycles{}",
            g.time_slip_ms,
            g.max_time_slip_ms,
            t.missed_cycles,
            g.worst_overrun_ratio * 100.0,
            match (g.fault, g.fault_cycle) {
                (Some(f), Some(c)) => format!("; TIMING COLLAPSE ({}) at cycle {c}", f.as_str()),
                _ => String::new(),
            }
        );
        let c = &self.run.counters;
        let _ = writeln!(
            s,
            "events: feedback missing {} invalid {}, controller missed {}, commands clipped {} slew-limited {}, non-finite {}, tx failed {}",
            c.feedback_missing, c.feedback_invalid, c.controller_missed, c.force_clipped, c.slew_limited, c.non_finite, c.tx_failed
        );
        let _ = writeln!(
            s,
            "lifecycle: {} cycles connecting before force control",
            c.connect_cycles
        );
        if self.run.trips.is_empty() {
            let _ = writeln!(s, "trips: none");
        }
        for t in &self.run.trips {
            let axle = match t.axle {
                0 => "front",
                1 => "rear",
                _ => "-",
            };
            let _ = writeln!(
                s,
                "TRIP {} at cycle {} ({axle}): value {:.4} limit {:.4} -> {}",
                t.reason.as_str(),
                t.cycle,
                t.value,
                t.limit,
                t.action.as_str()
            );
        }
        match (&self.log_path, &self.log_error) {
            (Some(p), Some(e)) => {
                let _ = writeln!(
                    s,
                    "log: FAILED: {e}; what was written is in {} (readable up to its last chunk; {} records dropped)",
                    p.display(),
                    self.log_dropped
                );
            }
            (Some(p), None) => {
                let _ = writeln!(
                    s,
                    "log: {} ({} records dropped)",
                    p.display(),
                    self.log_dropped
                );
            }
            (None, _) => {
                let _ = writeln!(s, "log: disabled");
            }
        }
        s
    }
}
