//! Offline (unpaced) runs: the paper's test matrix, the sensitivity sweep and modal
//! analysis. They run the same [`Bench`] cycle as the real-time loop. Studies run
//! [`lean`], the same physics without the rig supervisor.

use std::fmt::Write as _;
use std::path::Path;

use controller::{ControllerMode, ErrorSignal};
use plant::{modal, EnvelopeViolation, HalfCarModel, RideMetrics, VehicleParams};
use serde::Serialize;

use crate::bench::{Bench, BenchCounters, BenchPhase, SafetyLimits};
use crate::config::{BenchConfig, ConfigError, ModelSetup};
use crate::log::record::CycleRecord;
use crate::paper;

pub mod batch;
pub mod lean;

/// Where an offline case diverged: its plant state became non-finite or left the
/// plant's physical envelope ([`plant::PhysicalEnvelope`], the check behind the
/// real-time loop's `plant_diverged` trip). The case is then a failure, and its ride
/// figures mean nothing: the tables show none of them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Divergence {
    /// "passive" or "active": the run that diverged.
    pub controller: &'static str,
    /// Plant cycle (step) index from 0 at which the state was first outside.
    pub cycle: u64,
    /// Simulated time of that cycle, s.
    pub time_s: f64,
    /// The quantity, as in `/fault` records (e.g. `front_wheel_displacement_m`).
    pub quantity: &'static str,
    /// Its value (`null` in JSON when non-finite).
    pub value: f64,
    /// The envelope's limit on its magnitude.
    pub limit: f64,
    /// One line for people, e.g. "front wheel displacement x1 = -1.02 m, limit ±0.5 m".
    pub detail: String,
}

impl Divergence {
    fn new(controller: &'static str, cycle: u64, time_s: f64, v: EnvelopeViolation) -> Self {
        Self {
            controller,
            cycle,
            time_s,
            quantity: v.as_str(),
            value: v.value,
            limit: v.limit,
            detail: v.to_string(),
        }
    }

    /// "diverged at cycle N (t = x s): detail".
    pub fn describe(&self) -> String {
        format!(
            "{} run diverged at cycle {} (t = {:.3} s): {}",
            self.controller, self.cycle, self.time_s, self.detail
        )
    }
}

/// One simulated case.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    /// Speed, km/h.
    pub speed_kmh: f64,
    /// "passive" or "active".
    pub controller: &'static str,
    /// Error signal ("relative"/"absolute"; "none" when passive).
    pub error_signal: &'static str,
    /// RMS body acceleration, m/s².
    pub rms_acc_mps2: f64,
    /// Peak |body acceleration|, m/s².
    pub peak_acc_mps2: f64,
    /// Peak |body displacement|, mm.
    pub peak_disp_mm: f64,
    /// RMS pitch, degrees.
    pub rms_pitch_deg: f64,
    /// Peak |pitch|, degrees.
    pub peak_pitch_deg: f64,
    /// Settling time (last |a| > 5% of peak), s.
    pub settling_s: f64,
    /// Peak |actuator force| [front, rear], N.
    pub peak_force_n: [f64; 2],
    /// A tyre's total force went below zero (linear tyre model invalid from then on).
    pub wheel_lift_off: bool,
    /// Every metric.
    pub metrics: RideMetrics,
    /// Envelope and link counters.
    pub counters: BenchCounters,
    /// Set when the plant diverged (the case stopped there and failed; every ride figure
    /// above is then meaningless).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub divergence: Option<Divergence>,
}

impl CaseResult {
    /// The plant diverged: the case failed.
    pub fn diverged(&self) -> bool {
        self.divergence.is_some()
    }
}

fn mode_name(mode: ControllerMode) -> &'static str {
    match mode {
        ControllerMode::Passive => "passive",
        ControllerMode::Active => "active",
    }
}

/// Name of an error signal as in config.
pub fn signal_name(s: ErrorSignal) -> &'static str {
    match s {
        ErrorSignal::Relative => "relative",
        ErrorSignal::Absolute => "absolute",
    }
}

/// Runs one case in process for `horizon_s`, calling `on_cycle` with every record. The
/// case stops at the first cycle whose plant state is non-finite or outside the physical
/// envelope, and is then marked diverged ([`CaseResult::divergence`]).
pub fn run_case(
    setup: &ModelSetup,
    horizon_s: f64,
    speed_kmh: f64,
    mut on_cycle: impl FnMut(&CycleRecord),
) -> CaseResult {
    let limits = SafetyLimits::default();
    let envelope = limits.plant_envelope;
    let mut bench = Bench::in_process(setup, limits);
    let cycles = (horizon_s / setup.dt_s).round() as u64;
    let mut divergence = None;
    // The plant starts with force control, after the (virtual) rig's short connect.
    let mut k: u64 = 0;
    while bench.plant_cycles() < cycles && bench.phase() != BenchPhase::Safe && divergence.is_none()
    {
        // A stop signal cuts a long case short; the command then exits 128 + N (130 for SIGINT).
        if k.is_multiple_of(4096) && crate::process::stop_requested() {
            break;
        }
        k += 1;
        let before = bench.plant_cycles();
        let r = bench.cycle(0, u64::MAX);
        if bench.plant_cycles() > before {
            on_cycle(&r);
            let s = &r.state;
            let z = [
                s.xc_m,
                s.pitch_rad,
                s.x1_m,
                s.x2_m,
                s.xc_dot_mps,
                s.pitch_rate_radps,
                s.x1_dot_mps,
                s.x2_dot_mps,
            ];
            if let Err(v) = envelope.check(&z, s.body_acc_mps2) {
                let cycle = bench.plant_cycles() - 1;
                divergence = Some(Divergence::new(
                    mode_name(setup.mode),
                    cycle,
                    r.sim_time_s,
                    v,
                ));
            }
        }
    }
    let m = bench.metrics();
    CaseResult {
        speed_kmh,
        controller: mode_name(setup.mode),
        error_signal: match setup.law_name() {
            "passive" => "none",
            "lqr" => "lqr",
            _ => signal_name(setup.error_signal),
        },
        rms_acc_mps2: m.rms_acc_mps2,
        peak_acc_mps2: m.peak_acc_mps2,
        peak_disp_mm: m.peak_disp_m * 1e3,
        rms_pitch_deg: m.rms_pitch_rad.to_degrees(),
        peak_pitch_deg: m.peak_pitch_rad.to_degrees(),
        settling_s: m.settling_s,
        peak_force_n: m.peak_force_n,
        wheel_lift_off: m.wheel_lift_off,
        metrics: m,
        counters: *bench.counters(),
        divergence,
    }
}

/// Shortest `run.period_us` any loop is allowed, µs: a `clock_nanosleep` wake-up alone
/// takes 5–50 µs even on a PREEMPT_RT kernel, so a shorter period is all latency.
pub const MIN_PERIOD_FLOOR_US: u64 = 20;

/// How many times one measured cycle a period must be at least: the cycle's own time, the
/// wake-up latency, the log hand-off and a transport's share.
pub const MIN_PERIOD_CYCLE_FACTOR: f64 = 4.0;

/// The shortest period this machine can run `cfg`'s closed loop at, µs, and the measured
/// cost of one in-process cycle (plant, controller, envelope), ns: the median of 2000
/// cycles after 200 of warm-up, on a flat road (no file I/O). The minimum is
/// [`MIN_PERIOD_CYCLE_FACTOR`] × that cost, and at least [`MIN_PERIOD_FLOOR_US`].
pub fn measured_min_period(cfg: &BenchConfig) -> Result<(u64, u64), ConfigError> {
    let mut flat = cfg.clone();
    flat.road.profile = crate::config::ProfileSpec::Flat {};
    let setup = flat.model_setup_at(cfg.road.speed_kmh, 1.0)?;
    let mut bench = Bench::in_process(&setup, SafetyLimits::default());
    for _ in 0..200 {
        bench.cycle(0, u64::MAX);
    }
    // Blocks of 20 cycles: the clock's own cost stays out of the figure.
    let mut per_cycle: Vec<u64> = (0..100)
        .map(|_| {
            let t0 = crate::rt::monotonic_now_ns();
            for _ in 0..20 {
                std::hint::black_box(bench.cycle(0, u64::MAX));
            }
            (crate::rt::monotonic_now_ns() - t0) / 20
        })
        .collect();
    per_cycle.sort_unstable();
    let cycle_ns = per_cycle[per_cycle.len() / 2];
    let min_us = ((cycle_ns as f64 * MIN_PERIOD_CYCLE_FACTOR) / 1e3).ceil() as u64;
    Ok((min_us.max(MIN_PERIOD_FLOOR_US), cycle_ns))
}

/// The cases of the matrix: per speed, passive then active for each error signal.
pub fn matrix_setups(cfg: &BenchConfig) -> Result<Vec<(f64, ModelSetup)>, ConfigError> {
    let mut out = Vec::new();
    for &v in &cfg.matrix.speeds_kmh {
        let base = cfg.model_setup_at(v, cfg.matrix.horizon_s)?;
        out.push((
            v,
            ModelSetup {
                mode: ControllerMode::Passive,
                ..base.clone()
            },
        ));
        if base.lqr.is_some() {
            // Full-state feedback has no error signal: one active case per speed.
            out.push((
                v,
                ModelSetup {
                    mode: ControllerMode::Active,
                    ..base.clone()
                },
            ));
            continue;
        }
        for &s in &cfg.matrix.error_signals {
            out.push((
                v,
                ModelSetup {
                    mode: ControllerMode::Active,
                    error_signal: s,
                    ..base.clone()
                },
            ));
        }
    }
    Ok(out)
}

/// The time history of one matrix case that the paper's Figs 14–25 draw, one entry per
/// plant cycle.
#[derive(Debug, Clone, Default)]
pub struct CaseTrace {
    /// Simulated time, s.
    pub t_s: Vec<f64>,
    /// Body bounce x_c, m.
    pub xc_m: Vec<f64>,
    /// Body acceleration, m/s².
    pub body_acc_mps2: Vec<f64>,
    /// Pitch, rad.
    pub pitch_rad: Vec<f64>,
    /// Actuator force as the rig measured it [front u1, rear u2], N.
    pub force_n: [Vec<f64>; 2],
}

impl CaseTrace {
    fn push(&mut self, rec: &CycleRecord) {
        self.t_s.push(rec.sim_time_s);
        self.xc_m.push(rec.state.xc_m);
        self.body_acc_mps2.push(rec.state.body_acc_mps2);
        self.pitch_rad.push(rec.state.pitch_rad);
        for (a, f) in self.force_n.iter_mut().enumerate() {
            f.push(rec.actuator[a].measured_n);
        }
    }
}

/// Why the test matrix could not be run to its end.
#[derive(Debug, thiserror::Error)]
pub enum MatrixError {
    /// A case's model could not be set up from the config.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The CSV directory could not be created.
    #[error("cannot create CSV directory {}: {source}", .dir.display())]
    CreateDir {
        /// The directory.
        dir: std::path::PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A case's CSV could not be written.
    #[error("cannot write {}: {source}", .path.display())]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A stop signal ended the matrix between two cases.
    #[error("stopped by a signal")]
    Interrupted,
}

/// Runs the matrix; with `csv_dir`, writes every time history there.
pub fn run_matrix(
    cfg: &BenchConfig,
    csv_dir: Option<&Path>,
) -> Result<Vec<CaseResult>, MatrixError> {
    run_matrix_traced(cfg, csv_dir, false, &crate::progress::Progress::hidden())
        .map(|(results, _)| results)
}

/// [`run_matrix`], also returning each case's [`CaseTrace`] when `traces` (in the order of
/// the results; empty otherwise), adding its cases to `progress`'s total and advancing it by one
/// per case.
pub fn run_matrix_traced(
    cfg: &BenchConfig,
    csv_dir: Option<&Path>,
    traces: bool,
    progress: &crate::progress::Progress,
) -> Result<(Vec<CaseResult>, Vec<CaseTrace>), MatrixError> {
    let setups = matrix_setups(cfg)?;
    progress.add_total(setups.len() as u64);
    let mut traced = Vec::new();
    if let Some(dir) = csv_dir {
        std::fs::create_dir_all(dir).map_err(|source| MatrixError::CreateDir {
            dir: dir.to_path_buf(),
            source,
        })?;
    }
    let mut results = Vec::with_capacity(setups.len());
    for (v, setup) in &setups {
        if crate::process::stop_requested() {
            return Err(MatrixError::Interrupted);
        }
        let mut csv = csv_dir.map(|_| String::with_capacity(1 << 20));
        if let Some(buf) = csv.as_mut() {
            buf.push_str("t_s,xc_m,pitch_rad,x1_m,x2_m,xc_dot_mps,pitch_rate_radps,x1_dot_mps,x2_dot_mps,body_acc_mps2,y1_m,y2_m,error_front_mps,error_rear_mps,command_front_n,command_rear_n,force_front_n,force_rear_n\n");
        }
        let mut trace = traces.then(CaseTrace::default);
        let r = run_case(setup, cfg.matrix.horizon_s, *v, |rec| {
            if let Some(tr) = trace.as_mut() {
                tr.push(rec);
            }
            if let Some(buf) = csv.as_mut() {
                let s = &rec.state;
                let _ = writeln!(
                    buf,
                    "{:.3},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e}",
                    rec.sim_time_s, s.xc_m, s.pitch_rad, s.x1_m, s.x2_m, s.xc_dot_mps, s.pitch_rate_radps, s.x1_dot_mps,
                    s.x2_dot_mps, s.body_acc_mps2, rec.road.y1_m, rec.road.y2_m, rec.controller[0].error_mps,
                    rec.controller[1].error_mps, rec.actuator[0].commanded_n, rec.actuator[1].commanded_n,
                    rec.actuator[0].measured_n, rec.actuator[1].measured_n
                );
            }
        });
        if let (Some(dir), Some(buf)) = (csv_dir, csv) {
            let name = format!("{:.0}kmh_{}_{}.csv", v, r.controller, r.error_signal);
            let path = dir.join(name);
            // Atomically: a full disk never leaves a truncated CSV under its name.
            crate::output::write_atomic(&path, |w| w.write_all(buf.as_bytes()))
                .map_err(|source| MatrixError::Write { path, source })?;
        }
        results.push(r);
        traced.extend(trace);
        progress.inc(1);
    }
    Ok((results, traced))
}

fn dev(ours: f64, theirs: f64) -> String {
    format!("{:+.1}%", (ours / theirs - 1.0) * 100.0)
}

/// Table 10/11-style text report: ours next to the paper's.
pub fn matrix_report(results: &[CaseResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Test matrix (paper Table 6/10): 100 mm x 300 mm haversine pothole, 10 s, dt = 1 ms, RK4"
    );
    let _ = writeln!(
        s,
        "{:>5} {:<8} {:<8} | {:>8} {:>8} {:>7} | {:>7} {:>7} {:>7} | {:>7} {:>8} {:>8} {:>6} {:>13} {:>5}",
        "km/h", "ctrl", "signal", "RMS a", "paper", "dev", "peak a", "paper", "dev", "disp mm", "RMSpitch", "pk pitch", "settle", "peak F f/r N", "lift"
    );
    for r in results {
        if let Some(d) = &r.divergence {
            let _ = writeln!(
                s,
                "{:>5.0} {:<8} {:<8} | {:>8} {:>8} {:>7} | {:>7} {:>7} {:>7} | {:>7} {:>8} {:>8} {:>6} {:>13} {:>5}  DIVERGED",
                r.speed_kmh, r.controller, r.error_signal, "—", "", "", "—", "", "", "—", "—", "—", "—", "—", "—"
            );
            let _ = writeln!(s, "      FAILED: {}", d.describe());
            continue;
        }
        let reference = paper::table_10(r.speed_kmh).map(|(rp, ra, pp, pa)| {
            if r.controller == "passive" {
                (rp, pp)
            } else {
                (ra, pa)
            }
        });
        let (rms_ref, rms_dev, pk_ref, pk_dev) = match reference {
            Some((rr, pr)) => (
                format!("{rr:.4}"),
                dev(r.rms_acc_mps2, rr),
                format!("{pr:.2}"),
                dev(r.peak_acc_mps2, pr),
            ),
            None => ("-".into(), "-".into(), "-".into(), "-".into()),
        };
        let _ = writeln!(
            s,
            "{:>5.0} {:<8} {:<8} | {:>8.4} {:>8} {:>7} | {:>7.2} {:>7} {:>7} | {:>7.2} {:>7.3}° {:>7.3}° {:>5.2}s {:>6.0}/{:<6.0} {:>5}",
            r.speed_kmh,
            r.controller,
            r.error_signal,
            r.rms_acc_mps2,
            rms_ref,
            rms_dev,
            r.peak_acc_mps2,
            pk_ref,
            pk_dev,
            r.peak_disp_mm,
            r.rms_pitch_deg,
            r.peak_pitch_deg,
            r.settling_s,
            r.peak_force_n[0],
            r.peak_force_n[1],
            if r.wheel_lift_off { "YES" } else { "no" }
        );
    }
    let _ = writeln!(
        s,
        "\nRMS reduction vs passive (paper Table 10: 21.0 / 17.0 / 17.9 % at 20 / 40 / 60 km/h):"
    );
    for p in results.iter().filter(|r| r.controller == "passive") {
        for a in results
            .iter()
            .filter(|r| r.controller == "active" && r.speed_kmh == p.speed_kmh)
        {
            if p.diverged() || a.diverged() {
                let _ = writeln!(
                    s,
                    "  {:>3.0} km/h {:<8}: — (diverged)",
                    p.speed_kmh, a.error_signal
                );
                continue;
            }
            let _ = writeln!(
                s,
                "  {:>3.0} km/h {:<8}: RMS {:+.1}%, peak {:+.1}%, RMS pitch {:+.1}%",
                p.speed_kmh,
                a.error_signal,
                (1.0 - a.rms_acc_mps2 / p.rms_acc_mps2) * 100.0,
                (1.0 - a.peak_acc_mps2 / p.peak_acc_mps2) * 100.0,
                (1.0 - a.rms_pitch_deg / p.rms_pitch_deg) * 100.0
            );
        }
    }
    let diverged = results.iter().filter(|r| r.diverged()).count();
    if diverged > 0 {
        let _ = writeln!(
            s,
            "\nFAILED: {diverged} of {} cases diverged (the plant state became non-finite or left its physical\n\
             envelope); their figures are not shown.",
            results.len()
        );
    }
    if results.iter().any(|r| r.wheel_lift_off && !r.diverged()) {
        let _ = writeln!(
            s,
            "\nWARNING: wheel lift-off in the cases marked YES: the total tyre force (static load + kt·(y − x)) went below\n\
             zero, i.e. the tyre would leave the road. The linear tyre model pulls the wheel down instead, so those\n\
             responses are outside the model's validity after the lift-off instant."
        );
    }
    s
}

/// `--json` output of the matrix.
pub fn matrix_json(results: &[CaseResult]) -> serde_json::Value {
    let cases: Vec<_> = results
        .iter()
        .map(|r| {
            if let Some(d) = &r.divergence {
                // A failed case: no figure is shown as if it were a result.
                return serde_json::json!({
                    "speed_kmh": r.speed_kmh,
                    "controller": r.controller,
                    "error_signal": r.error_signal,
                    "status": "diverged",
                    "divergence": d,
                    "rms_acc_mps2": null,
                    "peak_acc_mps2": null,
                    "peak_disp_mm": null,
                    "rms_pitch_deg": null,
                    "peak_pitch_deg": null,
                    "settling_s": null,
                    "peak_force_n": null,
                    "wheel_lift_off": null,
                    "metrics": null,
                    "counters": r.counters,
                });
            }
            serde_json::json!({
                "speed_kmh": r.speed_kmh,
                "controller": r.controller,
                "error_signal": r.error_signal,
                "rms_acc_mps2": r.rms_acc_mps2,
                "peak_acc_mps2": r.peak_acc_mps2,
                "peak_disp_mm": r.peak_disp_mm,
                "rms_pitch_deg": r.rms_pitch_deg,
                "peak_pitch_deg": r.peak_pitch_deg,
                "settling_s": r.settling_s,
                "peak_force_n": r.peak_force_n,
                "wheel_lift_off": r.wheel_lift_off,
                "metrics": r.metrics,
                "counters": r.counters,
            })
        })
        .collect();
    serde_json::json!({ "cases": cases })
}

/// The cases that diverged, one line each, for a command's closing message; `None` if
/// none did.
pub fn divergence_message<'a>(
    what: &str,
    total: usize,
    cases: impl Iterator<Item = (String, &'a Divergence)>,
) -> Option<String> {
    let lines: Vec<String> = cases
        .map(|(name, d)| format!("  {name}: {}", d.describe()))
        .collect();
    if lines.is_empty() {
        return None;
    }
    Some(format!(
        "{what}: FAILED: {} of {total} cases diverged (the plant state became non-finite or left its \
         physical envelope); their figures are not shown:\n{}",
        lines.len(),
        lines.join("\n")
    ))
}

/// One sensitivity case result.
#[derive(Debug, Clone, Serialize)]
pub struct SweepCase {
    /// e.g. "mass +10%".
    pub name: String,
    /// Error signal.
    pub error_signal: &'static str,
    /// `Some("diverged")` when the passive or the active run diverged; absent otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub status: Option<&'static str>,
    /// Where the (first) run diverged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub divergence: Option<Divergence>,
    /// Passive RMS, m/s² (`None` when diverged).
    pub rms_passive_mps2: Option<f64>,
    /// Active RMS, m/s² (`None` when diverged).
    pub rms_active_mps2: Option<f64>,
    /// 1 − active/passive (`None` when diverged).
    pub rms_improvement: Option<f64>,
    /// All states stayed finite and bounded.
    pub stable: bool,
    /// improvement > criterion and stable.
    pub pass: bool,
}

/// A named change to the vehicle.
pub(crate) type Perturbation = (String, Box<dyn Fn(&mut VehicleParams) + Send + Sync>);

pub(crate) fn perturbations(cfg: &BenchConfig) -> Vec<Perturbation> {
    let s = &cfg.sweep;
    let (m, k, c) = (s.mass_fraction, s.stiffness_fraction, s.damping_fraction);
    let pct = |f: f64| format!("{:+.0}%", f * 100.0);
    let mut v: Vec<Perturbation> = vec![("nominal".into(), Box::new(|_| {}))];
    for sign in [1.0, -1.0] {
        v.push((
            format!("mass {}", pct(sign * m)),
            Box::new(move |p| p.sprung_mass_kg *= 1.0 + sign * m),
        ));
    }
    for sign in [1.0, -1.0] {
        v.push((
            format!("stiffness {}", pct(sign * k)),
            Box::new(move |p| {
                p.front_spring_n_per_m *= 1.0 + sign * k;
                p.rear_spring_n_per_m *= 1.0 + sign * k;
            }),
        ));
    }
    for sign in [1.0, -1.0] {
        v.push((
            format!("damping {}", pct(sign * c)),
            Box::new(move |p| {
                p.front_damper_ns_per_m *= 1.0 + sign * c;
                p.rear_damper_ns_per_m *= 1.0 + sign * c;
            }),
        ));
    }
    v
}

/// Runs the Table 9 sensitivity study on both cores.
pub fn run_sweep(cfg: &BenchConfig) -> Result<Vec<SweepCase>, ConfigError> {
    run_sweep_with(cfg, &crate::progress::Progress::hidden())
}

/// [`run_sweep`], adding the cases it builds to `progress`'s total and advancing it by
/// one per finished case (from the worker threads).
pub fn run_sweep_with(
    cfg: &BenchConfig,
    progress: &crate::progress::Progress,
) -> Result<Vec<SweepCase>, ConfigError> {
    let sw = &cfg.sweep;
    let base = cfg.model_setup_at(sw.speed_kmh, sw.horizon_s)?;
    let mut jobs = Vec::new();
    for (name, f) in perturbations(cfg) {
        let mut vehicle = base.vehicle;
        f(&mut vehicle);
        vehicle.validate().map_err(|e| {
            ConfigError::new(
                format!("sweep ({name}): vehicle.{}", e.field),
                e.to_string(),
            )
        })?;
        // Full-state feedback has no error signal: one case per variant, the gain kept
        // from the nominal design (a robustness check, not a redesign).
        let signals: &[ErrorSignal] = if base.lqr.is_some() {
            &sw.error_signals[..sw.error_signals.len().min(1)]
        } else {
            &sw.error_signals
        };
        for &sig in signals {
            jobs.push((
                name.clone(),
                sig,
                ModelSetup {
                    vehicle,
                    error_signal: sig,
                    ..base.clone()
                },
            ));
        }
    }
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .clamp(1, 8);
    let next = std::sync::atomic::AtomicUsize::new(0);
    progress.add_total(jobs.len() as u64);
    let mut results: Vec<Option<SweepCase>> = vec![None; jobs.len()];
    let slots = std::sync::Mutex::new(&mut results);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((name, sig, setup)) = jobs.get(i) else {
                    break;
                };
                let passive = run_case(
                    &ModelSetup {
                        mode: ControllerMode::Passive,
                        ..setup.clone()
                    },
                    sw.horizon_s,
                    sw.speed_kmh,
                    |_| {},
                );
                let mut bounded = true;
                let active = run_case(
                    &ModelSetup {
                        mode: ControllerMode::Active,
                        ..setup.clone()
                    },
                    sw.horizon_s,
                    sw.speed_kmh,
                    |r| {
                        let s = &r.state;
                        bounded &= [s.xc_m, s.pitch_rad, s.x1_m, s.x2_m, s.body_acc_mps2]
                            .iter()
                            .all(|v| v.is_finite() && v.abs() < 1e3);
                    },
                );
                let divergence = passive.divergence.or(active.divergence);
                let case = if divergence.is_some() {
                    SweepCase {
                        name: name.clone(),
                        error_signal: if setup.lqr.is_some() {
                            "lqr"
                        } else {
                            signal_name(*sig)
                        },
                        status: Some("diverged"),
                        divergence,
                        rms_passive_mps2: None,
                        rms_active_mps2: None,
                        rms_improvement: None,
                        stable: false,
                        pass: false,
                    }
                } else {
                    // Divergence also shows as a response that has not decayed by the end.
                    let stable = bounded && active.metrics.settling_s < sw.horizon_s - 0.5;
                    let improvement = 1.0 - active.rms_acc_mps2 / passive.rms_acc_mps2;
                    SweepCase {
                        name: name.clone(),
                        error_signal: if setup.lqr.is_some() {
                            "lqr"
                        } else {
                            signal_name(*sig)
                        },
                        status: None,
                        divergence: None,
                        rms_passive_mps2: Some(passive.rms_acc_mps2),
                        rms_active_mps2: Some(active.rms_acc_mps2),
                        rms_improvement: Some(improvement),
                        stable,
                        pass: stable && improvement > sw.min_rms_improvement,
                    }
                };
                slots.lock().unwrap()[i] = Some(case);
                progress.inc(1);
            });
        }
    });
    Ok(results.into_iter().flatten().collect())
}

/// Text report of the sweep.
pub fn sweep_report(cfg: &BenchConfig, cases: &[SweepCase]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Sensitivity (paper Table 9), active at {:.0} km/h; PASS = RMS improvement > {:.0}% and no divergence",
        cfg.sweep.speed_kmh,
        cfg.sweep.min_rms_improvement * 100.0
    );
    let _ = writeln!(
        s,
        "{:<16} {:<9} {:>10} {:>10} {:>9} {:>7} {:>5}",
        "case", "signal", "RMS pass", "RMS act", "improve", "stable", ""
    );
    for c in cases {
        let (Some(passive), Some(active), Some(improvement)) =
            (c.rms_passive_mps2, c.rms_active_mps2, c.rms_improvement)
        else {
            let _ = writeln!(
                s,
                "{:<16} {:<9} {:>10} {:>10} {:>9} {:>7} {:>5}  DIVERGED",
                c.name, c.error_signal, "—", "—", "—", "NO", "FAIL"
            );
            if let Some(d) = &c.divergence {
                let _ = writeln!(s, "      {}", d.describe());
            }
            continue;
        };
        let _ = writeln!(
            s,
            "{:<16} {:<9} {:>10.4} {:>10.4} {:>8.1}% {:>7} {:>5}",
            c.name,
            c.error_signal,
            passive,
            active,
            improvement * 100.0,
            if c.stable { "yes" } else { "NO" },
            if c.pass { "PASS" } else { "FAIL" }
        );
    }
    s
}

/// `rt-runner modes` report: our modal analysis next to Table 5.
pub fn modes_report(vehicle: &VehicleParams, vehicle_name: &str, dt_s: f64) -> String {
    let model = HalfCarModel::new(vehicle);
    let m = modal::analyse(&model);
    let mut s = String::new();
    let _ = writeln!(s, "Modal analysis of {vehicle_name}");
    let _ = writeln!(s, "\nUndamped modes (K φ = ω² M φ) next to paper Table 5:");
    let _ = writeln!(
        s,
        "{:>4} {:>9} {:>9} {:<17} | {:>9} {:>9} {:<20} {:>8} | shape [xc, φ·1m, x1, x2]",
        "mode", "f Hz", "ω rad/s", "dominant", "paper Hz", "paper ω", "paper label", "dev"
    );
    for (i, u) in m.undamped.iter().enumerate() {
        let (_, pf, pw, label) = paper::TABLE_5[i];
        let _ = writeln!(
            s,
            "{:>4} {:>9.3} {:>9.2} {:<17} | {:>9.2} {:>9.1} {:<20} {:>8} | [{:+.3}, {:+.3}, {:+.3}, {:+.3}]",
            i + 1,
            u.freq_hz,
            u.omega_radps,
            u.dominant.describe(),
            pf,
            pw,
            label,
            dev(u.freq_hz, pf),
            u.shape[0],
            u.shape[1],
            u.shape[2],
            u.shape[3]
        );
    }
    let _ = writeln!(s, "\nDamped eigenvalues of A:");
    let _ = writeln!(
        s,
        "{:>4} {:>12} {:>12} {:>10} {:>10}",
        "mode", "Re λ 1/s", "Im λ rad/s", "fn Hz", "ζ"
    );
    for (i, d) in m.damped.iter().enumerate() {
        let _ = writeln!(
            s,
            "{:>4} {:>12.4} {:>12.4} {:>10.3} {:>10.4}",
            i + 1,
            d.real,
            d.imag,
            d.omega_n_radps / (2.0 * std::f64::consts::PI),
            d.damping_ratio
        );
    }
    if !m.overdamped_real.is_empty() {
        let _ = writeln!(s, "overdamped real eigenvalues: {:?}", m.overdamped_real);
    }
    let _ = writeln!(s, "\nTime-domain check (paper Table 8: RK4 free vibration vs eigenvalues, < 0.1%), dt = {} ms:", dt_s * 1e3);
    for (i, u) in modal::analyse(&HalfCarModel::new(&VehicleParams {
        front_damper_ns_per_m: 0.0,
        rear_damper_ns_per_m: 0.0,
        ..*vehicle
    }))
    .undamped
    .iter()
    .enumerate()
    {
        let f_sim = modal::simulated_mode_frequency_hz(&model, i, dt_s, 10.0);
        let rel = (f_sim / u.freq_hz - 1.0) * 100.0;
        let _ = writeln!(
            s,
            "  mode {}: eigen {:.4} Hz, simulated {:.4} Hz, deviation {:+.4}% {}",
            i + 1,
            u.freq_hz,
            f_sim,
            rel,
            if rel.abs() < 0.1 {
                "OK"
            } else {
                "EXCEEDS 0.1%"
            }
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::IntegratorKind;

    /// `plant.integrator = "affine"` reaches the offline engine: the paper's 40 km/h
    /// pothole case gives the RK4 figures to 1e-9 relative, and not the same bits (so
    /// the affine map, not RK4, ran).
    #[test]
    fn the_affine_integrator_runs_offline_and_matches_rk4() {
        let cfg = BenchConfig::paper_default();
        let rk4 = cfg.model_setup_at(40.0, 10.0).unwrap();
        assert_eq!(rk4.integrator, IntegratorKind::Rk4, "the default");
        let affine = ModelSetup {
            integrator: IntegratorKind::Affine,
            ..rk4.clone()
        };
        let (a, b) = (
            run_case(&rk4, 10.0, 40.0, |_| {}),
            run_case(&affine, 10.0, 40.0, |_| {}),
        );
        assert!(!a.diverged() && !b.diverged());
        assert_eq!(a.metrics.samples, 10_000);
        let pairs = [
            (a.rms_acc_mps2, b.rms_acc_mps2),
            (a.peak_acc_mps2, b.peak_acc_mps2),
            (a.rms_pitch_deg, b.rms_pitch_deg),
            (a.peak_force_n[0], b.peak_force_n[0]),
            (a.metrics.wk_body_acc.vdv, b.metrics.wk_body_acc.vdv),
        ];
        for (x, y) in pairs {
            assert!((x - y).abs() <= 1e-9 * x.abs(), "rk4 {x} vs affine {y}");
        }
        assert_ne!(
            a.rms_acc_mps2.to_bits(),
            b.rms_acc_mps2.to_bits(),
            "identical bits: the affine integrator did not run"
        );
    }
}
