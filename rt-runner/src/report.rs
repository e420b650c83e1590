//! The end-of-run report of `rt-runner run`: the paper's ride metrics next to
//! cyclictest-style timing, as text for a person and as JSON for `--json` and the MCAP
//! `/summary`.

pub mod embed;

use std::path::PathBuf;

use serde_json::json;

use crate::rt_loop::LoopOutcome;

/// What ran as the control law, and the passive baseline of the same road and vehicle.
#[derive(Debug, Clone)]
pub struct ControlSummary {
    /// `passive`, `skyhook_pid` or `lqr`.
    pub law: &'static str,
    /// The skyhook-PID's error signal and gains (`None` for the LQR).
    pub pid: Option<(&'static str, controller::PidGains)>,
    /// The LQR design (weights, K, residual), so the run can be reproduced.
    pub lqr: Option<plant::LqrDesign>,
    /// The Kalman observer of the LQG law (noise, residual, error spectral radius).
    pub observer: Option<plant::ObserverDesign>,
    /// The passive baseline of the same road, vehicle and horizon, computed offline.
    pub passive: Option<plant::RideMetrics>,
    /// The designed loop's delay and gain margins (linear, no saturation), or why they
    /// could not be computed; `None` in passive mode or when not asked for.
    pub margins: Option<Result<plant::margins::Margins, String>>,
}

impl ControlSummary {
    /// The summary of `setup`, with the passive baseline over `horizon_s` (offline,
    /// milliseconds) unless the law is passive itself.
    pub fn of(setup: &crate::config::ModelSetup, horizon_s: f64, speed_kmh: f64) -> Self {
        let law = setup.law_name();
        let passive = (law != "passive").then(|| {
            crate::offline::run_case(
                &crate::config::ModelSetup {
                    mode: controller::ControllerMode::Passive,
                    ..setup.clone()
                },
                horizon_s,
                speed_kmh,
                |_| {},
            )
            .metrics
        });
        Self {
            law,
            pid: (law == "skyhook_pid")
                .then(|| (crate::offline::signal_name(setup.error_signal), setup.gains)),
            lqr: setup.lqr.clone(),
            observer: setup.observer.clone(),
            passive,
            margins: None,
        }
    }

    fn to_json(&self) -> serde_json::Value {
        json!({
            "law": self.law,
            "pid": self.pid.map(|(sig, g)| json!({
                "error_signal": sig, "kp": g.kp, "ki": g.ki, "kd": g.kd,
                "derivative_filter_n": g.derivative_filter_n, "anti_windup_kb": g.anti_windup_kb,
            })),
            "lqr": self.lqr.as_ref().map(lqr_design_json),
            "observer": self.observer.as_ref().map(|o| json!({
                "spec": o.spec,
                "gain": o.l,
                "relative_residual": o.relative_residual,
                "error_spectral_radius": o.spectral_radius,
                "error_std": o.error_std,
            })),
            "passive_baseline": self.passive,
            "margins": match &self.margins {
                Some(Ok(m)) => json!(m),
                Some(Err(why)) => json!({ "error": why }),
                None => serde_json::Value::Null,
            },
        })
    }
}

/// The LQR design as JSON: weights, K, DARE residual, closed-loop spectral radius.
pub fn lqr_design_json(d: &plant::LqrDesign) -> serde_json::Value {
    json!({
        "weights": d.weights,
        "dt_s": d.dt_s,
        "k_front": d.k[0],
        "k_rear": d.k[1],
        "k_force_front": d.k_force[0],
        "k_force_rear": d.k_force[1],
        "state": ["xc_m", "pitch_rad", "x1_m", "x2_m", "xc_dot_mps", "pitch_rate_radps", "x1_dot_mps", "x2_dot_mps"],
        "dare_relative_residual": d.relative_residual,
        "closed_loop_spectral_radius": d.spectral_radius,
        // The comfort design's Wk filter (A_w, B_w, C_w, D_w), its drive a = C_a x + D_a f
        // and K_w: with K and K_f, everything the law runs.
        "wk": d.wk,
        // With an identified actuator that has delay or a second-order valve: the gains
        // on the law's own past commands (N/N, newest first) and on the valve rate.
        "compensation": d.compensation.as_ref().map(|c| json!({
            "delay_cycles": c.model.delay_cycles,
            "gain": c.model.gain,
            "k_past_commands": c.past_commands,
            "k_rate": c.k_rate,
        })),
    })
}

/// The LQG observer's design as text: the sensor noise, the road model and how well the
/// filter Riccati equation is solved.
pub fn observer_design_text(o: &plant::ObserverDesign) -> String {
    let sp = &o.spec;
    format!(
        "Kalman observer (LQG): x estimated from corner body accelerations (noise std {} m/s²), suspension deflections ({} m) and wheel accelerations ({} m/s²), seed {}\n  road model: change per sample std {} m, correlation {} s; filter DARE residual {:.1e}, error spectral radius {:.6}\n  steady-state error std: ẋc {:.2e} m/s, φ̇ {:.2e} rad/s, x1 {:.2e} m, road y1 {:.2e} m\n",
        sp.body_acc_noise_mps2,
        sp.deflection_noise_m,
        sp.wheel_acc_noise_mps2,
        sp.seed,
        sp.road_noise_m,
        sp.road_correlation_s,
        o.relative_residual,
        o.spectral_radius,
        o.error_std[4],
        o.error_std[5],
        o.error_std[2],
        o.error_std[8],
    )
}

/// The LQR design as text: the weights and K, u = −K x.
pub fn lqr_design_text(d: &plant::LqrDesign) -> String {
    use std::fmt::Write as _;
    let w = &d.weights;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "LQR design (dt = {} ms): weights body_acc {:e}, body_velocity {:e}, pitch {:e}, pitch_rate {:e}, suspension_travel {:e}, tyre_deflection {:e}, force {:e} /kN²",
        d.dt_s * 1e3, w.body_acc, w.body_velocity, w.pitch, w.pitch_rate, w.suspension_travel, w.tyre_deflection, w.force
    );
    let _ = writeln!(
        s,
        "  u = -K x, x = [xc m, φ rad, x1 m, x2 m, ẋc m/s, φ̇ rad/s, ẋ1 m/s, ẋ2 m/s]; DARE residual {:.1e}, closed-loop spectral radius {:.6}",
        d.relative_residual, d.spectral_radius
    );
    for (name, row) in ["front", "rear"].iter().zip(&d.k) {
        let cells: Vec<String> = row.iter().map(|v| format!("{v:+.4e}")).collect();
        let _ = writeln!(s, "  K {name:<5} [{}]", cells.join(", "));
    }
    if w.actuator_model {
        let _ = writeln!(
            s,
            "  designed with the actuator lag and delay: u also has -K_f f on the measured forces, K_f front [{:+.4}, {:+.4}], rear [{:+.4}, {:+.4}]",
            d.k_force[0][0], d.k_force[0][1], d.k_force[1][0], d.k_force[1][1]
        );
    }
    if let Some(c) = &d.compensation {
        let (valve, rate) = match c.model.valve {
            plant::DesignValve::First { bandwidth_hz } => (format!("a {bandwidth_hz} Hz lag"), ""),
            plant::DesignValve::Second {
                natural_hz,
                damping_ratio,
            } => (
                format!("a second-order valve at {natural_hz} Hz, damping {damping_ratio}"),
                ", and -K_r on the valve rate it predicts from the measured force",
            ),
        };
        let _ = writeln!(
            s,
            "  designed with the identified [actuator.model]: gain {}, {valve}, {} cycles of extra delay; u also has -K_d d on the law's own last {} commands{rate}",
            c.model.gain, c.model.delay_cycles, c.model.delay_cycles
        );
    }
    if let Some(wk) = &d.wk {
        let _ = writeln!(
            s,
            "  frequency-weighted (comfort): body_acc_wk {:e} on the ISO 2631-1 Wk-weighted body acceleration; u also has -K_w w, w the 8 states of the Wk filter (Annex A, 4 biquads) on a = C_a x + D_a f; the residual and spectral radius above are on the augmented model",
            w.body_acc_wk
        );
        for (name, row) in ["front", "rear"].iter().zip(&wk.k_wk) {
            let cells: Vec<String> = row.iter().map(|v| format!("{v:+.4e}")).collect();
            let _ = writeln!(s, "  K_w {name:<5} [{}]", cells.join(", "));
        }
    }
    s
}

fn tyre_rms(m: &plant::RideMetrics) -> f64 {
    let [f, r] = m.rms_dynamic_tyre_force_n;
    (0.5 * (f * f + r * r)).sqrt()
}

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
    /// The control law and the passive baseline.
    pub control: Option<ControlSummary>,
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
            "control": self.control.as_ref().map(ControlSummary::to_json),
            "stimulus": self.run.stimulus,
        })
    }

    /// Human-readable end-of-run summary: paper metrics next to timing statistics.
    pub fn to_text(&self) -> String {
        let m = &self.run.metrics;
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
        write_ride_metrics(&mut s, m);
        if let Some(st) = &self.run.stimulus {
            let _ = writeln!(s, "{}", st.to_text());
        }
        if let Some(c) = &self.control {
            s.push_str(&c.to_text(m));
        }
        self.write_timing(&mut s);
        self.write_events_and_log(&mut s);
        s
    }

    /// The timing block: the cyclictest-style line, the percentiles and the time base.
    fn write_timing(&self, s: &mut String) {
        use std::fmt::Write as _;
        let t = &self.run.timing;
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
    }

    /// The event counters, the lifecycle, the trips and where the log went.
    fn write_events_and_log(&self, s: &mut String) {
        use std::fmt::Write as _;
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
    }
}

/// The paper's ride metrics (Section III-N) and the ISO 2631-1 ones, one per line.
fn write_ride_metrics(s: &mut String, m: &plant::RideMetrics) {
    use std::fmt::Write as _;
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
}

impl ControlSummary {
    /// The law, its parameters and the comparison with the passive baseline.
    pub fn to_text(&self, m: &plant::RideMetrics) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(s, "\ncontrol law: {}", self.law);
        if let Some((sig, g)) = &self.pid {
            let _ = writeln!(
                s,
                "  skyhook-PID on the {sig} error: kp {} ki {} kd {} N {} rad/s kb {}",
                g.kp, g.ki, g.kd, g.derivative_filter_n, g.anti_windup_kb
            );
        }
        if let Some(d) = &self.lqr {
            for line in lqr_design_text(d).lines() {
                let _ = writeln!(s, "  {line}");
            }
        }
        if let Some(o) = &self.observer {
            for line in observer_design_text(o).lines() {
                let _ = writeln!(s, "  {line}");
            }
        }
        match &self.margins {
            Some(Ok(m)) => {
                let _ = writeln!(s, "  {}", crate::margins::summary_line(m));
            }
            Some(Err(why)) => {
                let _ = writeln!(s, "  margins: not computed: {why}");
            }
            None => {}
        }
        if let Some(p) = &self.passive {
            let pct = |a: f64, b: f64| (a / b - 1.0) * 100.0;
            let _ = writeln!(
                s,
                "against passive (same road and vehicle, computed offline; negative is better except for tyre force):"
            );
            let _ = writeln!(
                s,
                "  {:<24} {:>10} {:>10} {:>8}",
                "", "passive", "this run", "change"
            );
            for (name, a, b, unit) in [
                (
                    "RMS body acceleration",
                    p.rms_acc_mps2,
                    m.rms_acc_mps2,
                    "m/s²",
                ),
                (
                    "peak body acceleration",
                    p.peak_acc_mps2,
                    m.peak_acc_mps2,
                    "m/s²",
                ),
                (
                    "RMS pitch",
                    p.rms_pitch_rad.to_degrees(),
                    m.rms_pitch_rad.to_degrees(),
                    "°",
                ),
                ("RMS dyn. tyre force", tyre_rms(p), tyre_rms(m), "N"),
                (
                    "peak dyn. tyre force",
                    p.peak_dynamic_tyre_force_n[0].max(p.peak_dynamic_tyre_force_n[1]),
                    m.peak_dynamic_tyre_force_n[0].max(m.peak_dynamic_tyre_force_n[1]),
                    "N",
                ),
            ] {
                // A zero baseline (a flat road) has no relative change, not "NaN%".
                let change = if a == 0.0 {
                    "n/a (passive baseline is zero)".to_string()
                } else {
                    format!("{:>+7.1}%", pct(b, a))
                };
                let _ = writeln!(s, "  {name:<24} {a:>10.4} {b:>10.4} {change}  {unit}");
            }
        }
        s
    }
}
