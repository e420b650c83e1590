//! `rt-runner tune`: a deterministic search of a control law's parameters over the
//! matrix speeds (offline, the same [`crate::bench::Bench`] cycle and actuator chain as
//! every run). Nelder–Mead in log10 parameter space with seeded multi-starts.
//!
//! The score, to maximise, is `tune.worst_weight` × the worst speed's reduction of the
//! `tune.objective` (RMS body acceleration by default, or its Wk-weighted RMS or VDV)
//! plus the average reduction, minus penalties for a worst RMS
//! reduction below `tune.min_rms_reduction`, a pitch reduction below
//! `tune.min_pitch_reduction`, a tyre-force RMS increase above
//! `tune.max_tyre_force_increase`, and a run that did not settle (divergence). With
//! `tune.min_delay_margin_ms`, a candidate whose designed loop has a smaller delay margin
//! ([`crate::margins`]) is penalised too.

use std::fmt::Write as _;

use controller::ControllerMode;

use crate::config::{BenchConfig, ConfigError, ControlLawKind, ModelSetup, TuneObjective};
use crate::offline::{run_case, CaseResult};

/// One speed's comparison.
#[derive(Debug, Clone)]
pub struct SpeedResult {
    /// Speed, km/h.
    pub speed_kmh: f64,
    /// The passive baseline.
    pub passive: CaseResult,
    /// The law.
    pub active: CaseResult,
}

impl SpeedResult {
    /// 1 − active/passive RMS body acceleration.
    pub fn rms_reduction(&self) -> f64 {
        1.0 - self.active.rms_acc_mps2 / self.passive.rms_acc_mps2
    }
    /// 1 − active/passive ISO 2631-1 Wk-weighted RMS body acceleration.
    pub fn wk_rms_reduction(&self) -> f64 {
        1.0 - self.active.metrics.wk_body_acc.rms / self.passive.metrics.wk_body_acc.rms
    }
    /// 1 − active/passive vibration dose value (Wk-weighted).
    pub fn vdv_reduction(&self) -> f64 {
        1.0 - self.active.metrics.wk_body_acc.vdv / self.passive.metrics.wk_body_acc.vdv
    }
    /// active/passive − 1 of the peak wheel hop (the larger wheel).
    pub fn wheel_hop_increase(&self) -> f64 {
        peak_hop_m(&self.active) / peak_hop_m(&self.passive) - 1.0
    }
    /// The reduction of `objective`.
    pub fn objective_reduction(&self, objective: TuneObjective) -> f64 {
        match objective {
            TuneObjective::Rms => self.rms_reduction(),
            TuneObjective::WkRms => self.wk_rms_reduction(),
            TuneObjective::Vdv => self.vdv_reduction(),
        }
    }
    /// 1 − active/passive RMS pitch.
    pub fn pitch_reduction(&self) -> f64 {
        1.0 - self.active.rms_pitch_deg / self.passive.rms_pitch_deg
    }
    /// active/passive − 1 of the dynamic tyre-force RMS (both wheels' RMS combined).
    pub fn tyre_force_increase(&self) -> f64 {
        tyre_rms(&self.active) / tyre_rms(&self.passive) - 1.0
    }
    /// active/passive − 1 of the peak dynamic tyre force (the larger wheel).
    pub fn peak_tyre_force_increase(&self) -> f64 {
        peak_tyre(&self.active) / peak_tyre(&self.passive) - 1.0
    }
}

/// RMS dynamic tyre force of both wheels, N: √(mean of the two squared RMS).
pub fn tyre_rms(r: &CaseResult) -> f64 {
    let [f, b] = r.metrics.rms_dynamic_tyre_force_n;
    (0.5 * (f * f + b * b)).sqrt()
}

/// Peak |dynamic tyre force| over both wheels, N.
pub fn peak_tyre(r: &CaseResult) -> f64 {
    let [f, b] = r.metrics.peak_dynamic_tyre_force_n;
    f.max(b)
}

/// Peak wheel hop over both wheels, m.
pub fn peak_hop_m(r: &CaseResult) -> f64 {
    let [f, b] = r.metrics.peak_wheel_hop_m;
    f.max(b)
}

/// The worst (smallest) of `f` over the speeds; +∞ for none.
fn worst_of(rs: &[SpeedResult], f: impl Fn(&SpeedResult) -> f64) -> f64 {
    rs.iter().map(f).fold(f64::INFINITY, f64::min)
}

/// The mean of `f` over the speeds; 0 for none.
fn average_of(rs: &[SpeedResult], f: impl Fn(&SpeedResult) -> f64) -> f64 {
    rs.iter().map(f).sum::<f64>() / rs.len().max(1) as f64
}

/// Runs the config's law against passive at every matrix speed, the speeds in parallel
/// (rayon). Each case is an independent deterministic simulation and the results are
/// collected in speed order, so the outcome does not depend on the thread count.
pub fn evaluate(cfg: &BenchConfig) -> Result<Vec<SpeedResult>, ConfigError> {
    use rayon::prelude::*;
    cfg.matrix
        .speeds_kmh
        .par_iter()
        .map(|&v| {
            let base = cfg.model_setup_at(v, cfg.matrix.horizon_s)?;
            Ok(evaluate_setup(&base, cfg.matrix.horizon_s, v))
        })
        .collect()
}

/// One speed: `setup` passive and active.
pub fn evaluate_setup(setup: &ModelSetup, horizon_s: f64, speed_kmh: f64) -> SpeedResult {
    let passive = run_case(
        &ModelSetup {
            mode: ControllerMode::Passive,
            ..setup.clone()
        },
        horizon_s,
        speed_kmh,
        |_| {},
    );
    let active = run_case(
        &ModelSetup {
            mode: ControllerMode::Active,
            ..setup.clone()
        },
        horizon_s,
        speed_kmh,
        |_| {},
    );
    SpeedResult {
        speed_kmh,
        passive,
        active,
    }
}

/// The score of a set of results (higher is better).
pub fn score(cfg: &BenchConfig, rs: &[SpeedResult]) -> f64 {
    let t = &cfg.tune;
    let objective = |r: &SpeedResult| r.objective_reduction(t.objective);
    let min_objective = worst_of(rs, objective);
    let avg = average_of(rs, objective);
    let min = worst_of(rs, SpeedResult::rms_reduction);
    let pitch = worst_of(rs, SpeedResult::pitch_reduction);
    let tyre = rs
        .iter()
        .map(SpeedResult::tyre_force_increase)
        .fold(f64::NEG_INFINITY, f64::max);
    let unsettled = rs.iter().any(|r| {
        r.active.settling_s >= cfg.matrix.horizon_s - 0.5 || !r.active.rms_acc_mps2.is_finite()
    });
    let mut s = t.worst_weight * min_objective + avg;
    s -= 4.0 * (t.min_rms_reduction - min).max(0.0);
    s -= 4.0 * (t.min_pitch_reduction - pitch).max(0.0);
    s -= 4.0 * (tyre - t.max_tyre_force_increase).max(0.0);
    if unsettled || !s.is_finite() {
        s = -10.0;
    }
    s
}

/// The penalty of `candidate` under `base`'s `tune.min_delay_margin_ms`: 4 × the relative
/// shortfall of its delay margin (0 when the constraint is off or met; a loop whose
/// margins cannot be computed is penalised as if it had none).
pub fn margin_penalty(base: &BenchConfig, candidate: &BenchConfig) -> f64 {
    let min_ms = base.tune.min_delay_margin_ms;
    if min_ms <= 0.0 {
        return 0.0;
    }
    let margin_ms = match crate::margins::design_margins(candidate) {
        Some(Ok(m)) => m.delay_margin_ms.unwrap_or(f64::INFINITY),
        Some(Err(_)) => 0.0,
        None => f64::INFINITY,
    };
    4.0 * ((min_ms - margin_ms) / min_ms).max(0.0)
}

/// A parameter of the search: its config name, log10 bounds.
struct Param {
    name: &'static str,
    lo: f64,
    hi: f64,
}

fn params(cfg: &BenchConfig) -> Vec<Param> {
    let dt_s = cfg.dt_s();
    match cfg.controller.law {
        ControlLawKind::Lqr => [
            "body_velocity",
            "pitch",
            "pitch_rate",
            "suspension_travel",
            "tyre_deflection",
            "force",
        ]
        .into_iter()
        // A comfort (Wk) start searches its weight too; a plain one stays plain.
        .chain((cfg.controller.lqr.body_acc_wk > 0.0).then_some("body_acc_wk"))
        .map(|name| Param {
            name,
            lo: -8.0,
            hi: 9.0,
        })
        .collect(),
        ControlLawKind::SkyhookPid => vec![
            Param {
                name: "kp",
                lo: 0.0,
                hi: 6.0,
            },
            Param {
                name: "ki",
                lo: -2.0,
                hi: 5.0,
            },
            Param {
                name: "kd",
                lo: -2.0,
                hi: 4.0,
            },
            // N·dt ≤ 0.9: the forward-Euler derivative filter stays well inside its
            // stability limit (N·dt < 2) and does not ring (N·dt < 1).
            Param {
                name: "derivative_filter_n",
                lo: 0.0,
                hi: (0.9 / dt_s).log10(),
            },
        ],
    }
}

fn get(cfg: &BenchConfig, name: &str) -> f64 {
    let c = &cfg.controller;
    let l = &c.lqr;
    match name {
        "body_velocity" => l.body_velocity,
        "pitch" => l.pitch,
        "pitch_rate" => l.pitch_rate,
        "suspension_travel" => l.suspension_travel,
        "tyre_deflection" => l.tyre_deflection,
        "force" => l.force,
        "body_acc_wk" => l.body_acc_wk,
        "kp" => c.kp,
        "ki" => c.ki,
        "kd" => c.kd,
        "derivative_filter_n" => c.derivative_filter_n,
        _ => unreachable!("unknown tune parameter {name}"),
    }
}

fn set(cfg: &mut BenchConfig, name: &str, v: f64) {
    let c = &mut cfg.controller;
    let l = &mut c.lqr;
    let slot = match name {
        "body_velocity" => &mut l.body_velocity,
        "pitch" => &mut l.pitch,
        "pitch_rate" => &mut l.pitch_rate,
        "suspension_travel" => &mut l.suspension_travel,
        "tyre_deflection" => &mut l.tyre_deflection,
        "force" => &mut l.force,
        "body_acc_wk" => &mut l.body_acc_wk,
        "kp" => &mut c.kp,
        "ki" => &mut c.ki,
        "kd" => &mut c.kd,
        "derivative_filter_n" => &mut c.derivative_filter_n,
        _ => unreachable!("unknown tune parameter {name}"),
    };
    *slot = v;
}

/// A weight at the lower bound is zero (the search works in log10).
fn from_log(p: &Param, x: f64) -> f64 {
    if x <= p.lo + 1e-9 && p.lo <= -8.0 {
        0.0
    } else {
        10f64.powf(x.clamp(p.lo, p.hi))
    }
}

fn to_log(p: &Param, v: f64) -> f64 {
    if v > 0.0 {
        v.log10().clamp(p.lo, p.hi)
    } else {
        p.lo
    }
}

/// The outcome of a search.
#[derive(Debug, Clone)]
pub struct TuneOutcome {
    /// The config with the best parameters.
    pub best: BenchConfig,
    /// Its score.
    pub best_score: f64,
    /// The starting config's results.
    pub start: Vec<SpeedResult>,
    /// The best config's results.
    pub results: Vec<SpeedResult>,
    /// Objective evaluations.
    pub evaluations: u32,
}

/// Runs the search. `progress` is called after each start with (start, best score).
pub fn tune(
    cfg: &BenchConfig,
    mut progress: impl FnMut(u32, f64),
) -> Result<TuneOutcome, ConfigError> {
    let ps = params(cfg);
    let n_dt = cfg.controller.derivative_filter_n * cfg.dt_s();
    if cfg.controller.law == ControlLawKind::SkyhookPid && n_dt >= 0.9 + 1e-12 {
        // The search keeps N·dt ≤ 0.9: under forward Euler the derivative filter's pole
        // 1 − N·dt goes negative (ringing) above 1 and unstable above 2.
        return Err(ConfigError::new(
            "controller.derivative_filter_n",
            format!(
                "= {}: N·dt = {n_dt:.3} at run.period_us = {}; tune searches N·dt <= 0.9 (forward Euler rings at N·dt >= 1), start below it",
                cfg.controller.derivative_filter_n, cfg.run.period_us
            ),
        ));
    }
    let x0: Vec<f64> = ps.iter().map(|p| to_log(p, get(cfg, p.name))).collect();
    let mut evaluations = 0u32;
    let mut objective = |x: &[f64]| -> f64 {
        evaluations += 1;
        let mut c = cfg.clone();
        for (p, &xi) in ps.iter().zip(x) {
            set(&mut c, p.name, from_log(p, xi));
        }
        match evaluate(&c) {
            Ok(rs) => -score(cfg, &rs) + margin_penalty(cfg, &c),
            Err(_) => 10.0,
        }
    };
    let mut rng = cfg.tune.seed.max(1);
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut best_x = x0.clone();
    let mut best_f = objective(&x0);
    for s in 0..cfg.tune.starts {
        let start: Vec<f64> = if s == 0 {
            x0.clone()
        } else {
            best_x
                .iter()
                .zip(&ps)
                .map(|(x, p)| {
                    (x + (next() - 0.5) * 2.0 * cfg.tune.restart_spread).clamp(p.lo, p.hi)
                })
                .collect()
        };
        let (x, f) = nelder_mead(
            &mut objective,
            &start,
            &ps,
            cfg.tune.step,
            cfg.tune.iterations,
        );
        if f < best_f {
            best_f = f;
            best_x = x;
        }
        progress(s + 1, -best_f);
        if crate::process::stop_requested() {
            break;
        }
    }
    let mut best = cfg.clone();
    for (p, &xi) in ps.iter().zip(&best_x) {
        set(&mut best, p.name, from_log(p, xi));
    }
    Ok(TuneOutcome {
        start: evaluate(cfg)?,
        results: evaluate(&best)?,
        best,
        best_score: -best_f,
        evaluations,
    })
}

/// Nelder–Mead minimisation inside the box of `ps` (points are clamped into it).
fn nelder_mead(
    f: &mut impl FnMut(&[f64]) -> f64,
    x0: &[f64],
    ps: &[Param],
    step: f64,
    iterations: u32,
) -> (Vec<f64>, f64) {
    let n = x0.len();
    let clamp = |x: Vec<f64>| -> Vec<f64> {
        x.into_iter()
            .zip(ps)
            .map(|(v, p)| v.clamp(p.lo, p.hi))
            .collect()
    };
    let mut simplex: Vec<(Vec<f64>, f64)> = Vec::with_capacity(n + 1);
    simplex.push((x0.to_vec(), f(x0)));
    for i in 0..n {
        let mut x = x0.to_vec();
        x[i] += if x[i] + step <= ps[i].hi { step } else { -step };
        let x = clamp(x);
        let fx = f(&x);
        simplex.push((x, fx));
    }
    for _ in 0..iterations {
        if crate::process::stop_requested() {
            break;
        }
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let spread = simplex[n].1 - simplex[0].1;
        if spread.abs() < 1e-6 {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|j| simplex[..n].iter().map(|(x, _)| x[j]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            clamp(
                centroid
                    .iter()
                    .zip(&simplex[n].0)
                    .map(|(c, w)| c + t * (c - w))
                    .collect(),
            )
        };
        let xr = along(1.0);
        let fr = f(&xr);
        if fr < simplex[0].1 {
            let xe = along(2.0);
            let fe = f(&xe);
            simplex[n] = if fe < fr { (xe, fe) } else { (xr, fr) };
        } else if fr < simplex[n - 1].1 {
            simplex[n] = (xr, fr);
        } else {
            let xc = along(if fr < simplex[n].1 { 0.5 } else { -0.5 });
            let fc = f(&xc);
            if fc < simplex[n].1.min(fr) {
                simplex[n] = (xc, fc);
            } else {
                let best = simplex[0].0.clone();
                for entry in simplex.iter_mut().skip(1) {
                    let x = clamp(
                        best.iter()
                            .zip(&entry.0)
                            .map(|(b, x)| b + 0.5 * (x - b))
                            .collect(),
                    );
                    let fx = f(&x);
                    *entry = (x, fx);
                }
            }
        }
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    simplex.swap_remove(0)
}

/// The best parameters as a TOML snippet to paste into a config.
pub fn snippet(cfg: &BenchConfig) -> String {
    let c = &cfg.controller;
    let mut s = String::new();
    let _ = writeln!(s, "[controller]");
    let _ = writeln!(s, "law = \"{}\"", c.law.name());
    match c.law {
        ControlLawKind::Lqr => {
            let l = &c.lqr;
            let _ = writeln!(s, "\n[controller.lqr]");
            for (k, v) in [
                ("body_acc", l.body_acc),
                ("body_velocity", l.body_velocity),
                ("pitch", l.pitch),
                ("pitch_rate", l.pitch_rate),
                ("suspension_travel", l.suspension_travel),
                ("tyre_deflection", l.tyre_deflection),
                ("force", l.force),
            ] {
                let _ = writeln!(s, "{k} = {}", fmt_g(v));
            }
            if l.body_acc_wk > 0.0 {
                let _ = writeln!(s, "body_acc_wk = {}", fmt_g(l.body_acc_wk));
            }
            let _ = writeln!(s, "actuator_model = {}", l.actuator_model);
        }
        ControlLawKind::SkyhookPid => {
            let _ = writeln!(
                s,
                "error_signal = \"{}\"",
                crate::offline::signal_name(c.error_signal)
            );
            for (k, v) in [
                ("kp", c.kp),
                ("ki", c.ki),
                ("kd", c.kd),
                ("derivative_filter_n", c.derivative_filter_n),
                ("anti_windup_kb", c.anti_windup_kb),
            ] {
                let _ = writeln!(s, "{k} = {}", fmt_g(v));
            }
        }
    }
    s
}

/// Four significant digits, always a TOML float.
pub fn fmt_g(v: f64) -> String {
    if v == 0.0 {
        return "0.0".into();
    }
    let digits = (3 - v.abs().log10().floor() as i32).max(0) as usize;
    let t = format!("{v:.digits$}");
    let r: f64 = t.parse().unwrap_or(v);
    if digits == 0 || !t.contains('.') {
        format!("{r:.1}")
    } else {
        t
    }
}

/// The per-speed table against passive: RMS, pitch, tyre force, wheel hop, limits.
pub fn comparison_table(title: &str, rs: &[SpeedResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{title}");
    let _ = writeln!(
        s,
        "{:>5} | {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7} | {:>7} {:>7} | {:>6} {:>6}",
        "km/h", "RMS a p", "RMS a", "change", "pitch p", "pitch", "change", "Ftyre p", "Ftyre", "change", "pkFt p", "pkFt", "sat %", "slew %"
    );
    for r in rs {
        let cycles = r.active.metrics.samples.max(1) as f64 * 2.0;
        let _ = writeln!(
            s,
            "{:>5.0} | {:>7.4} {:>7.4} {:>+6.1}% | {:>6.3}° {:>6.3}° {:>+6.1}% | {:>7.0} {:>7.0} {:>+6.1}% | {:>7.0} {:>7.0} | {:>6.2} {:>6.2}",
            r.speed_kmh,
            r.passive.rms_acc_mps2,
            r.active.rms_acc_mps2,
            -r.rms_reduction() * 100.0,
            r.passive.rms_pitch_deg,
            r.active.rms_pitch_deg,
            -r.pitch_reduction() * 100.0,
            tyre_rms(&r.passive),
            tyre_rms(&r.active),
            r.tyre_force_increase() * 100.0,
            peak_tyre(&r.passive),
            peak_tyre(&r.active),
            r.active.counters.force_clipped as f64 / cycles * 100.0,
            r.active.counters.slew_limited as f64 / cycles * 100.0,
        );
    }
    let min = worst_of(rs, SpeedResult::rms_reduction);
    let avg = average_of(rs, SpeedResult::rms_reduction);
    let pitch = worst_of(rs, SpeedResult::pitch_reduction);
    let _ = writeln!(
        s,
        "RMS reduction: worst {:.1}%, average {:.1}%; pitch reduction: worst {:.1}%",
        min * 100.0,
        avg * 100.0,
        pitch * 100.0
    );
    s
}

/// The per-speed comfort table against passive: ISO 2631-1 Wk-weighted RMS and VDV of
/// the body acceleration, and the peak wheel hop.
pub fn comfort_table(rs: &[SpeedResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "ISO 2631-1 comfort against passive (Wk-weighted body acceleration; wheel hop: > 0 is the road-holding cost):"
    );
    let _ = writeln!(
        s,
        "{:>5} | {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7}",
        "km/h", "Wk p", "Wk", "change", "VDV p", "VDV", "change", "hop p", "hop", "change"
    );
    for r in rs {
        let (p, a) = (&r.passive.metrics, &r.active.metrics);
        let _ = writeln!(
            s,
            "{:>5.0} | {:>7.4} {:>7.4} {:>+6.1}% | {:>7.4} {:>7.4} {:>+6.1}% | {:>5.1}mm {:>5.1}mm {:>+6.1}%",
            r.speed_kmh,
            p.wk_body_acc.rms,
            a.wk_body_acc.rms,
            -r.wk_rms_reduction() * 100.0,
            p.wk_body_acc.vdv,
            a.wk_body_acc.vdv,
            -r.vdv_reduction() * 100.0,
            peak_hop_m(&r.passive) * 1e3,
            peak_hop_m(&r.active) * 1e3,
            r.wheel_hop_increase() * 100.0,
        );
    }
    let min = worst_of(rs, SpeedResult::wk_rms_reduction);
    let avg = average_of(rs, SpeedResult::wk_rms_reduction);
    let _ = writeln!(
        s,
        "Wk-RMS reduction: worst {:.1}%, average {:.1}%",
        min * 100.0,
        avg * 100.0
    );
    s
}

/// The law on the Table 9 vehicle variants (`[sweep]` fractions) at every matrix speed,
/// the gains kept from the nominal design: the worst-case RMS and pitch reductions.
pub fn robustness_report(cfg: &BenchConfig) -> Result<String, ConfigError> {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Robustness (Table 9 variants, same parameters; an LQR gain stays the one designed on the nominal car):"
    );
    let _ = writeln!(
        s,
        "{:<16} | {}",
        "variant",
        cfg.matrix
            .speeds_kmh
            .iter()
            .map(|v| format!("{v:>3.0} km/h RMS / pitch"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    let (mut worst, mut worst_pitch) = (f64::INFINITY, f64::INFINITY);
    let (mut worst_name, mut worst_pitch_name) = (String::new(), String::new());
    let (mut worst_wk, mut worst_wk_name) = (f64::INFINITY, String::new());
    for (name, f) in crate::offline::perturbations(cfg) {
        let mut row = format!("{name:<16}");
        for &v in &cfg.matrix.speeds_kmh {
            let mut setup = cfg.model_setup_at(v, cfg.matrix.horizon_s)?;
            f(&mut setup.vehicle);
            let r = evaluate_setup(&setup, cfg.matrix.horizon_s, v);
            let (red, pitch) = (r.rms_reduction(), r.pitch_reduction());
            let _ = write!(
                row,
                " | {:>+9.1}% / {:>+6.1}%",
                -red * 100.0,
                -pitch * 100.0
            );
            if red < worst {
                worst = red;
                worst_name = format!("{name} at {v:.0} km/h");
            }
            if pitch < worst_pitch {
                worst_pitch = pitch;
                worst_pitch_name = format!("{name} at {v:.0} km/h");
            }
            if r.wk_rms_reduction() < worst_wk {
                worst_wk = r.wk_rms_reduction();
                worst_wk_name = format!("{name} at {v:.0} km/h");
            }
        }
        let _ = writeln!(s, "{row}");
    }
    let _ = writeln!(
        s,
        "worst RMS reduction {:.1}% ({worst_name}); worst pitch reduction {:.1}% ({worst_pitch_name})",
        worst * 100.0,
        worst_pitch * 100.0
    );
    let _ = writeln!(
        s,
        "worst Wk-RMS reduction {:.1}% ({worst_wk_name})",
        worst_wk * 100.0
    );
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Wk weight is a search parameter of a comfort start only: a plain LQR start stays
    /// a plain design (its `body_acc_wk` is not searched away from 0).
    #[test]
    fn the_wk_weight_is_searched_only_from_a_comfort_start() {
        let mut cfg = BenchConfig::paper_default();
        cfg.controller.law = ControlLawKind::Lqr;
        let names = |c: &BenchConfig| params(c).iter().map(|p| p.name).collect::<Vec<_>>();
        assert!(!names(&cfg).contains(&"body_acc_wk"));
        cfg.controller.lqr.body_acc_wk = 0.3;
        assert_eq!(names(&cfg).last(), Some(&"body_acc_wk"));
        set(&mut cfg, "body_acc_wk", 7.0);
        assert_eq!(get(&cfg, "body_acc_wk"), 7.0);
        assert!(
            snippet(&cfg).contains("body_acc_wk = 7.000"),
            "{}",
            snippet(&cfg)
        );
    }

    /// The delay-margin constraint penalises the paper's skyhook-PID (a 2 ms margin on the
    /// paper's actuator) under a 5 ms floor, in proportion to the shortfall, and not the
    /// shipped LQR (27 ms); it is off at 0.
    #[test]
    fn the_delay_margin_constraint_penalises_only_a_short_margin() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
        let pid = BenchConfig::load(&root.join("paper-40kmh.toml")).unwrap();
        let lqr = BenchConfig::load(&root.join("pothole-40kmh.toml")).unwrap();
        let mut base = pid.clone();
        assert_eq!(margin_penalty(&base, &pid), 0.0, "off by default");
        base.tune.min_delay_margin_ms = 5.0;
        let pid_ms = crate::margins::design_margins(&pid)
            .unwrap()
            .unwrap()
            .delay_margin_ms
            .unwrap();
        let p = margin_penalty(&base, &pid);
        assert!(
            (p - 4.0 * (5.0 - pid_ms) / 5.0).abs() < 1e-12 && p > 0.0,
            "{p} for a {pid_ms} ms margin"
        );
        assert_eq!(margin_penalty(&base, &lqr), 0.0);
    }
}
