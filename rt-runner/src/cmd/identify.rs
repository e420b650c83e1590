//! `rt-runner identify`: drives each axle of the rig with a broadband force excitation
//! through the bench (armed like `run`, inside the envelope, with every interlock and the
//! safe ramp), estimates H1 and the coherence from commanded to measured force, fits
//! gain, order and delay (`plant::ident`), and writes `actuator-identified.toml`, a Bode
//! report (`identify.svg`, `identify.html`) and the commands it sent
//! (`identify-commands.csv`). The numerics and the drive are `crate::identify`.
//!
//! Exit codes as `slew-verify`'s: 0 every criterion passed (the model is written), 1 a
//! criterion failed or a fault ended the drive (no model written), 2 refused (nothing
//! moved, nothing written), 128 + N stopped by signal N after the safe ramp.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use plant::ident::{ActuatorFit, OrderChoice};
use serde_json::json;

use crate::bench::SafeReason;
use crate::cmd::args::CanTargetArgs;
use crate::cmd::arming::RigGuard;
use crate::cmd::verdict::{self, Criterion, VerifyArgs};
use crate::config::{BenchConfig, Placement, ProfileSpec};
use crate::identify::model_file::{self, IdentificationTable, ModelTable, Provenance};
use crate::identify::{
    analyse, build_excitation, figure, record_on, AxleIdent, Excitation, IdentifyPlan, Pacing,
    Recording, Signal,
};
use crate::output::{self, Inputs};
use crate::process::{self, CmdError, CmdResult};
use crate::transport::InProcessActuators;

/// The model order the fit may choose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OrderArg {
    /// The second order only when it halves the first order's residual.
    Auto,
    /// A first-order lag.
    #[value(name = "1")]
    One,
    /// A second-order valve.
    #[value(name = "2")]
    Two,
}

/// `rt-runner identify` options.
#[derive(Debug, Clone, clap::Args)]
pub struct IdentifyArgs {
    /// The rig: config (its `run.actuators`: in-process, with `[virtual_rig]`, or can),
    /// `--iface` (identify the rig on this CAN interface), `--base-id`, `--spawn-rig`,
    /// `--arm`.
    #[command(flatten)]
    pub target: CanTargetArgs,
    /// `--junit`, `--json`.
    #[command(flatten)]
    pub report: VerifyArgs,
    /// Output directory: actuator-identified.toml, identify.svg, identify.html,
    /// identify-commands.csv.
    #[arg(long, value_name = "DIR", default_value = "out/identify")]
    pub out: PathBuf,
    /// Replace the output files if they exist (without it an existing one is refused).
    #[arg(long)]
    pub overwrite: bool,
    /// Excitation: a log chirp (default: its slew peak is known, A·2π·f_hi, and its crest
    /// factor a sine's, so it puts the most power through the limits) or a multisine.
    #[arg(long, value_enum, default_value_t = Signal::Chirp)]
    pub signal: Signal,
    /// Amplitude as a share of `actuator.max_force_n`, (0, 1]; lowered (and said so) to
    /// keep the slew at the top frequency within 80% of `actuator.max_slew_n_per_s`.
    #[arg(long, default_value_t = 0.1)]
    pub amplitude_share: f64,
    /// Lowest excited frequency, Hz (at least 1/segment).
    #[arg(long, default_value_t = 0.5)]
    pub f_lo: f64,
    /// Highest excited frequency, Hz (below Nyquist, 1/(2·run.period_us)).
    #[arg(long, default_value_t = 100.0)]
    pub f_hi: f64,
    /// Welch segment, s (the frequency resolution is 1/segment; rounded up to a power of
    /// two of samples).
    #[arg(long, default_value_t = 2.0)]
    pub segment_s: f64,
    /// Welch averages (half-overlapping segments) per axle.
    #[arg(long, default_value_t = 8)]
    pub averages: usize,
    /// Model order: auto, 1 or 2.
    #[arg(long, value_enum, default_value_t = OrderArg::Auto)]
    pub order: OrderArg,
    /// Longest delay the fit scans, ms.
    #[arg(long, default_value_t = 20.0)]
    pub max_delay_ms: f64,
    /// Largest accepted fit residual (RMS relative error).
    #[arg(long, default_value_t = 0.1)]
    pub max_residual: f64,
    /// In-process rig only: run the cycles unpaced, as fast as they compute (the
    /// offline studies' way); refused with CAN actuators.
    #[arg(long)]
    pub offline: bool,
}

/// The output files in `--out`.
const OUT_FILES: [&str; 4] = [
    model_file::FILE_NAME,
    "identify.svg",
    "identify.html",
    "identify-commands.csv",
];

/// The config as `identify` runs it: the link from `--iface`/`--spawn-rig`, a flat road,
/// every refusal naming its key or flag.
fn resolve_config(args: &IdentifyArgs) -> Result<BenchConfig, CmdError> {
    let refused = CmdError::refused;
    let mut cfg = args.target.resolve()?;
    if args.target.bus.iface.is_some() || args.target.spawn_rig {
        cfg.run.actuators = Placement::Can;
    }
    if cfg.stimulus.is_some() {
        return Err(refused(
            "`[stimulus]`: identify plays its own excitation; remove the section from the config",
        ));
    }
    if cfg.run.controller != Placement::InProcess {
        return Err(refused(
            "`run.controller`: identify plays its excitation in place of the controller; expected \"in-process\"",
        ));
    }
    if cfg.run.actuators == Placement::Shm {
        return Err(refused(
            "`run.actuators = \"shm\"`: identify drives an in-process or a CAN rig; expected \"in-process\" or \"can\"",
        ));
    }
    if args.offline && cfg.run.actuators != Placement::InProcess {
        return Err(refused(
            "--offline: only an in-process rig can run unpaced; a CAN rig runs in real time",
        ));
    }
    // The car is virtual and plays no part in the actuators' response: keep it still.
    cfg.road.profile = ProfileSpec::Flat {};
    cfg.validate()
        .map_err(|e| CmdError::refused(e.to_string()))?;
    Ok(cfg)
}

fn plan_of(args: &IdentifyArgs, cfg: &BenchConfig) -> Result<IdentifyPlan, CmdError> {
    let plan = IdentifyPlan {
        dt_s: cfg.dt_s(),
        max_force_n: cfg.actuator.max_force_n,
        max_slew_n_per_s: cfg.actuator.max_slew_n_per_s,
        signal: args.signal,
        amplitude_share: args.amplitude_share,
        f_lo_hz: args.f_lo,
        f_hi_hz: args.f_hi,
        segment_s: args.segment_s,
        averages: args.averages,
        order: match args.order {
            OrderArg::Auto => OrderChoice::Auto,
            OrderArg::One => OrderChoice::First,
            OrderArg::Two => OrderChoice::Second,
        },
        max_delay_s: args.max_delay_ms * 1e-3,
    };
    plan.check().map_err(|e| CmdError::refused(e.to_string()))?;
    if !(args.max_residual.is_finite() && args.max_residual > 0.0) {
        return Err(CmdError::refused(format!(
            "--max-residual {}: expected a positive RMS relative error",
            args.max_residual
        )));
    }
    Ok(plan)
}

/// Refuses, before anything moves, an output that is an input or exists (without
/// `--overwrite`), and a directory that cannot be written.
fn check_outputs(args: &IdentifyArgs, cfg: &BenchConfig) -> Result<(), CmdError> {
    args.report.check_outputs(cfg)?;
    let mut inputs = Inputs::new();
    inputs.extend(output::config_files(cfg));
    for name in OUT_FILES {
        let path = args.out.join(name);
        inputs.check("--out", &args.out, &path)?;
        if !args.overwrite && path.exists() {
            return Err(CmdError::refused(format!(
                "--out {}: {} exists; pass --overwrite to replace it, or choose another --out",
                args.out.display(),
                path.display()
            )));
        }
    }
    output::prepare_dir("--out", &args.out)?;
    Ok(())
}

/// Runs the excitation on the configured link, on a thread of its own (real-time
/// scheduling unless `--offline`; a CAN link is opened on it).
fn record(cfg: &BenchConfig, exc: &Excitation, offline: bool) -> Result<Recording, CmdError> {
    let period_ns = cfg.run.period_us * 1000;
    let req = crate::rt::RtRequest::from_scheduling(
        &cfg.scheduling,
        cfg.run.period_us,
        &Default::default(),
    );
    std::thread::scope(|scope| {
        std::thread::Builder::new()
            .name("halfcar-ident".into())
            .stack_size(8 << 20)
            .spawn_scoped(scope, || {
                let pacing = if offline {
                    Pacing::Offline
                } else {
                    let rt = crate::rt::apply_rt(&req)
                        .map_err(|e| CmdError::refused(format!("scheduling: {e}")))?;
                    process::note(&rt.to_string());
                    Pacing::RealTime { period_ns }
                };
                let recorded = match cfg.run.actuators {
                    Placement::Can => {
                        let link = crate::transport::can::open(cfg)
                            .map_err(|e| CmdError::refused(e.to_string()))?;
                        record_on(cfg, exc, link, pacing, |l| {
                            Some(l.counters().summary_line())
                        })
                    }
                    _ => {
                        let setup = cfg
                            .model_setup()
                            .map_err(|e| CmdError::refused(e.to_string()))?;
                        let link =
                            InProcessActuators::with_rig(setup.actuator, setup.rig, setup.dt_s);
                        record_on(cfg, exc, link, pacing, |_| None)
                    }
                };
                recorded.map_err(|e| CmdError::refused(e.to_string()))
            })
            .map_err(|e| CmdError::fault(format!("cannot spawn the identification thread: {e}")))?
            .join()
            .map_err(|_| CmdError::fault("the identification thread panicked"))?
    })
}

/// The PASS/FAIL criteria of one identification.
pub fn criteria(
    plan: &IdentifyPlan,
    exc: &Excitation,
    axles: &[AxleIdent; 2],
    rec: &Recording,
    max_residual: f64,
    real_rig: bool,
) -> Vec<Criterion> {
    let mut out = Vec::new();
    // A rig in continuous time holds a command longer when a grid point is missed; the
    // in-process rig steps once per command, so its record does not depend on the pacing.
    let (missed_max, what) = if real_rig {
        (
            (0.001 * rec.cycles as f64).floor(),
            "a missed one holds a command longer",
        )
    } else {
        (
            f64::INFINITY,
            "informational: the in-process rig steps per command",
        )
    };
    out.push(Criterion::new(
        "timing",
        "both",
        rec.missed_wakes as f64,
        0.0,
        missed_max,
        "cycles",
        format!(
            "real-time grid points missed of {} cycles ({what})",
            rec.cycles
        ),
    ));
    let df = 1.0 / plan.segment_used_s();
    let max_delay_ms = 0.9 * plan.max_delay_s * 1e3;
    for (i, a) in axles.iter().enumerate() {
        out.push(Criterion::new(
            "unclipped",
            a.axle,
            exc.clipped_n(rec, i),
            0.0,
            0.01,
            "N",
            "largest difference of the command written from the excitation over the analysed window (the envelope must not clip it)".into(),
        ));
        let fit = a.fit.as_ref().ok();
        let bw = fit.map_or(f64::NAN, |f| f.bandwidth_hz);
        let need = (2.0 * bw).min(plan.f_hi_hz) - df;
        out.push(Criterion::new(
            "coherence",
            a.axle,
            a.coherent_band_hz.map_or(f64::NAN, |b| b.1),
            need,
            f64::INFINITY,
            "Hz",
            format!(
                "top of the band where coherence ≥ 0.9; needed up to min(2 × the fitted {bw:.1} Hz, f_hi)"
            ),
        ));
        out.push(Criterion::new(
            "residual",
            a.axle,
            fit.map_or(f64::NAN, |f| f.residual),
            0.0,
            max_residual,
            "",
            match &a.fit {
                Ok(f) => format!(
                    "RMS relative error of the order-{} fit over {} bins",
                    f.order, f.points
                ),
                Err(e) => format!("no fit: {e}"),
            },
        ));
        out.push(Criterion::new(
            "delay",
            a.axle,
            fit.map_or(f64::NAN, |f| f.delay_s * 1e3),
            0.0,
            max_delay_ms,
            "ms",
            format!(
                "fitted delay inside 90% of the scanned 0–{:.1} ms (not stuck at its end)",
                plan.max_delay_s * 1e3
            ),
        ));
        out.push(order_criterion(plan, a));
    }
    out
}

/// "Order decided": with `--order auto`, the second order's residual over the first's is
/// clear of the 0.5 threshold (below 0.35 or above 0.65); a forced order is decided. The
/// criterion's value is the ratio's distance from the threshold, accepted from 0.15 up,
/// so that its accepted range reads as one (in the table, the JSON and JUnit alike).
fn order_criterion(plan: &IdentifyPlan, a: &AxleIdent) -> Criterion {
    let ratio = match a.by_order {
        [Some(one), Some(two)] => two.residual / one.residual,
        [Some(_), None] => 1.0,
        [None, Some(_)] => 0.0,
        [None, None] => f64::NAN,
    };
    let mut c = Criterion::new(
        "order_decided",
        a.axle,
        (ratio - 0.5).abs(),
        0.15,
        f64::INFINITY,
        "",
        format!(
            "|R − 0.5|, R = {ratio:.3} the second-order residual over the first-order's; auto picks order 2 below 0.5, and the decision must be clear of it (R ≤ 0.35 or ≥ 0.65)"
        ),
    );
    c.pass = match plan.order {
        OrderChoice::Auto => ratio.is_finite() && !(0.35..0.65).contains(&ratio),
        _ => a.fit.is_ok(),
    };
    if plan.order != OrderChoice::Auto {
        c.detail = format!("order forced by --order; {}", c.detail);
    }
    c
}

/// The model of both axles and its `[identification]`, when both fitted: the mean of
/// fits of one order (the higher, both refitted at it if the axles chose differently).
fn model_tables(
    plan: &IdentifyPlan,
    exc: &Excitation,
    axles: &[AxleIdent; 2],
) -> Option<(ModelTable, IdentificationTable, [ActuatorFit; 2])> {
    let (Ok(f), Ok(r)) = (&axles[0].fit, &axles[1].fit) else {
        return None;
    };
    let order = f.order.max(r.order);
    let pick = |a: &AxleIdent, fit: &ActuatorFit| {
        if fit.order == order {
            Some(*fit)
        } else {
            a.by_order[usize::from(order) - 1]
        }
    };
    let (f, r) = (pick(&axles[0], f)?, pick(&axles[1], r)?);
    let (cf, cr) = (axles[0].coherent_band_hz?, axles[1].coherent_band_hz?);
    let axle = |fit: &ActuatorFit| model_file::AxleTable {
        model: model_file::model_of(fit),
        residual: model_file::round(fit.residual, 4),
    };
    let ident = IdentificationTable {
        band_hz: [plan.f_lo_hz, plan.f_hi_hz],
        coherent_band_hz: [
            model_file::round(cf.0.max(cr.0), 2),
            model_file::round(cf.1.min(cr.1), 2),
        ],
        residual: model_file::round(f.residual.max(r.residual), 4),
        amplitude_n: model_file::round(exc.amplitude_n, 1),
        averages: plan.averages,
        segment_s: plan.segment_used_s(),
        front: axle(&f),
        rear: axle(&r),
    };
    Some((model_file::mean_model(&f, &r), ident, [f, r]))
}

fn link_name(cfg: &BenchConfig) -> String {
    match cfg.run.actuators {
        Placement::Can => format!("can:{}", cfg.can.rig_iface()),
        _ => "in_process".into(),
    }
}

fn fit_json(fit: &Result<ActuatorFit, plant::ident::IdentError>) -> serde_json::Value {
    match fit {
        Ok(f) => json!({
            "order": f.order,
            "gain": f.gain,
            "bandwidth_hz": (f.order == 1).then_some(f.bandwidth_hz),
            "natural_frequency_hz": (f.order == 2).then_some(f.bandwidth_hz),
            "damping_ratio": f.damping_ratio,
            "delay_ms": f.delay_s * 1e3,
            "residual": f.residual,
            "points": f.points,
        }),
        Err(e) => json!({ "error": e.to_string() }),
    }
}

/// The commands the bench wrote, one row per cycle.
fn commands_csv(rec: &Recording) -> String {
    let mut s = String::with_capacity(rec.all_commands_n.len() * 24 + 64);
    s.push_str("cycle,command_front_n,command_rear_n\n");
    for (k, c) in rec.all_commands_n.iter().enumerate() {
        let _ = writeln!(s, "{k},{},{}", c[0], c[1]);
    }
    s
}

/// `rt-runner identify`.
pub fn main(args: &IdentifyArgs) -> CmdResult {
    let cfg = resolve_config(args)?;
    let plan = plan_of(args, &cfg)?;
    crate::cmd::run::check_arming(&cfg, &RigGuard::new("identify", &args.target.arm))?;
    check_outputs(args, &cfg)?;
    let exc = build_excitation(&plan);
    let (peak, slew) = exc.extremes(plan.dt_s);
    if peak > plan.max_force_n || slew > plan.max_slew_n_per_s {
        return Err(CmdError::fault(format!(
            "internal: the excitation ({peak:.1} N, {slew:.0} N/s) leaves the envelope; nothing was sent"
        )));
    }
    let _rig = args.target.spawn_rig(&cfg)?;
    let t0 = Instant::now();
    let rec = record(&cfg, &exc, args.offline)?;
    let elapsed_s = t0.elapsed().as_secs_f64();
    let trips: Vec<String> = rec
        .trips
        .iter()
        .map(|t| format!("{} (cycle {})", t.reason.as_str(), t.cycle))
        .collect();
    match rec.end {
        Some(SafeReason::Completed) => {}
        Some(SafeReason::Stopped) => {
            return Err(CmdError::interrupted(
                "identify stopped by a signal after the safe ramp; nothing written",
            ))
        }
        other => {
            return Err(CmdError::fault(format!(
                "identify ended in the safe state after a fault ({}), trips [{}]; nothing written",
                other.map_or("none", SafeReason::as_str),
                trips.join(", ")
            )))
        }
    }
    let axles = analyse(&plan, &exc, &rec)
        .map_err(|e| CmdError::fault(format!("identify: the record cannot be analysed: {e}")))?;
    finish(args, &cfg, &plan, &exc, &rec, &axles, elapsed_s)
}

/// Judges, writes the outputs and reports.
fn finish(
    args: &IdentifyArgs,
    cfg: &BenchConfig,
    plan: &IdentifyPlan,
    exc: &Excitation,
    rec: &Recording,
    axles: &[AxleIdent; 2],
    elapsed_s: f64,
) -> CmdResult {
    let crit = criteria(
        plan,
        exc,
        axles,
        rec,
        args.max_residual,
        cfg.run.actuators == Placement::Can,
    );
    let pass = crit.iter().all(|c| c.pass);
    let link = link_name(cfg);
    let mut notes: Vec<String> = exc.lowered.iter().cloned().collect();
    let tables = model_tables(plan, exc, axles);
    let warnings = tables.as_ref().map_or_else(Vec::new, |(_, _, [f, r])| {
        model_file::axle_differences(f, r)
    });
    notes.extend(warnings.iter().map(|w| format!("warning: {w}")));
    let config = args
        .target
        .bus
        .config
        .as_ref()
        .map_or("the built-in paper config".into(), |p| {
            p.display().to_string()
        });
    let now_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let from = Provenance {
        version: crate::log::metadata::VERSION_LINE.into(),
        utc: crate::cmd::info::time_text(now_ns),
        config: config.clone(),
        link: link.clone(),
    };
    let model_text = match (&tables, pass) {
        (Some((m, i, _)), true) => model_file::to_toml(m, i, &from)
            .map_err(|e| format!("the model could not be serialised: {e}")),
        (Some(_), false) => Err("a criterion failed (see below): no model is written".into()),
        (None, _) => Err("an axle could not be fitted: no model is written".into()),
    };
    let mut verdicts = String::new();
    verdict::write_table(&mut verdicts, &crit);
    let nominal = figure::nominal_model(cfg.actuator.bandwidth_hz, plan.dt_s);
    let svg = figure::bode_svg(axles, (plan.f_lo_hz, plan.f_hi_hz), &nominal);
    let parts = figure::HtmlParts {
        title: format!("{config}, link {link}"),
        model_toml: model_text.clone(),
        notes: notes.clone(),
        verdicts: verdicts.clone(),
    };
    let out = |name: &str| args.out.join(name);
    output::write_file(&out("identify.svg"), &svg)?;
    output::write_file(
        &out("identify.html"),
        figure::html(axles, &nominal, &svg, &parts),
    )?;
    output::write_file(&out("identify-commands.csv"), commands_csv(rec))?;
    let model_path = out(model_file::FILE_NAME);
    let written = match &model_text {
        Ok(t) => {
            output::write_file(&model_path, t)?;
            true
        }
        Err(_) => false,
    };
    let mut text = report_text(
        &link,
        plan,
        exc,
        axles,
        &notes,
        &verdicts,
        written.then_some(&model_path),
    );
    if let Some(l) = &rec.link_summary {
        let _ = writeln!(text, "{l}");
    }
    let junit = verdict::junit_xml(
        "rt-runner identify",
        &format!("identify.{link}"),
        &crit,
        elapsed_s,
        &text,
    );
    let model_json = tables.as_ref().map(|(m, _, _)| m);
    args.report.finish(&crit, &text, &junit, |pass| {
        json!({
            "pass": pass,
            "link": link,
            "signal": plan.signal.as_str(),
            "band_hz": [plan.f_lo_hz, plan.f_hi_hz],
            "segment_s": plan.segment_used_s(),
            "averages": plan.averages,
            "amplitude_n": exc.amplitude_n,
            "requested_amplitude_n": exc.requested_amplitude_n,
            "amplitude_lowered": exc.lowered,
            "axles": axles.iter().map(|a| (a.axle.to_string(), json!({
                "fit": fit_json(&a.fit),
                "coherent_band_hz": a.coherent_band_hz.map(|b| [b.0, b.1]),
                "residual_by_order": a.by_order.map(|f| f.map(|f| f.residual)),
            }))).collect::<serde_json::Map<_, _>>(),
            "model": model_json,
            "model_written": written,
            "model_file": written.then(|| model_path.display().to_string()),
            "warnings": warnings,
            "criteria": crit,
            "cycles": rec.cycles,
            "missed_wakes": rec.missed_wakes,
            "link_counters": rec.link_summary,
            "elapsed_s": elapsed_s,
        })
    })
}

/// The text report.
fn report_text(
    link: &str,
    plan: &IdentifyPlan,
    exc: &Excitation,
    axles: &[AxleIdent; 2],
    notes: &[String],
    verdicts: &str,
    model: Option<&PathBuf>,
) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "identify on {link}: {} {:.1} N peak, {}–{} Hz, segment {} s × {} averages per axle",
        plan.signal.as_str(),
        exc.amplitude_n,
        plan.f_lo_hz,
        plan.f_hi_hz,
        plan.segment_used_s(),
        plan.averages
    );
    for a in axles {
        let band = a
            .coherent_band_hz
            .map_or("none".into(), |b| format!("{:.2}–{:.2} Hz", b.0, b.1));
        let _ = match &a.fit {
            Ok(f) => {
                let shape = match f.damping_ratio {
                    Some(z) => format!("ωn {:.2} Hz, ζ {z:.3}", f.bandwidth_hz),
                    None => format!("{:.2} Hz", f.bandwidth_hz),
                };
                writeln!(
                    s,
                    "  {}: order {}, gain {:.4}, {shape}, delay {:.3} ms, residual {:.4}; coherence ≥ 0.9 over {band}",
                    a.axle, f.order, f.gain, f.delay_s * 1e3, f.residual
                )
            }
            Err(e) => writeln!(s, "  {}: no fit: {e}", a.axle),
        };
    }
    for n in notes {
        let _ = writeln!(s, "  note: {n}");
    }
    s.push_str(verdicts);
    let _ = match model {
        Some(p) => writeln!(s, "model written: {}", p.display()),
        None => writeln!(s, "no model written"),
    };
    s
}
