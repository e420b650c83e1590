//! `rt-runner report RUN.mcap [--out DIR] [--against OTHER.mcap]`: one self-contained
//! `report.html` (inline SVG, no script, no network) plus each figure as a standalone
//! `.svg`, from a run's MCAP log, complete or truncated.

mod read;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use serde_json::Value;

use crate::config::BenchConfig;
use crate::plot::{esc, histogram, Chart, HLine, Series, VLine};
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::progress::Progress;

pub use read::{read_log, RunLog};

/// `rt-runner report` arguments.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The run's MCAP log (a truncated `.mcap.partial` is read up to its first bad record).
    pub log: PathBuf,
    /// Output directory [default: `<log name>.report/` next to the log].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A second run to overlay on every time history, with a delta table.
    #[arg(long)]
    pub against: Option<PathBuf>,
    /// Open report.html with `xdg-open` when done; when it cannot, says why and prints the
    /// path (the command still succeeds).
    #[arg(long)]
    pub open: bool,
}

/// Why `report.html` or a figure could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct WriteError {
    /// The directory or file that could not be created or written.
    pub path: PathBuf,
    /// What the OS said.
    pub source: std::io::Error,
}

/// Why the report shows no passive baseline.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    /// Without the config there is no road or vehicle to run.
    #[error("the config attachment is missing or did not resolve")]
    NoConfig,
    /// The config resolved but its model did not.
    #[error("{0}")]
    Model(#[source] crate::config::ConfigError),
    /// The run has nothing to compare with its own law.
    #[error("the run is passive itself")]
    PassiveRun,
    /// `ControlSummary` computed no baseline.
    #[error("no baseline for a passive law")]
    NoBaseline,
    /// The baseline's metrics did not convert to JSON.
    #[error("{0}")]
    Json(#[source] serde_json::Error),
}

/// What the report needs from the vehicle and the actuator limits.
#[derive(Debug, Clone)]
pub struct Limits {
    /// CG to front and rear axle, m.
    pub l: [f64; 2],
    /// Tyre stiffness [front, rear], N/m.
    pub kt: [f64; 2],
    /// Static tyre load [front, rear], N.
    pub static_load: [f64; 2],
    /// Force limit, N.
    pub fmax: f64,
    /// Slew limit, N/s.
    pub slew: f64,
    /// Where these came from.
    pub source: String,
    /// The road's events (front and rear tyre reaching the pothole, …) as (label, time s).
    pub events: Vec<(String, f64)>,
    /// The config attachment, parsed, when it resolved.
    pub config: Option<BenchConfig>,
}

/// Parses the config attachment, resolving its vehicle file against the likely places.
fn limits(log: &RunLog, mcap: &Path) -> Limits {
    let fallback = |why: String| {
        let cfg = BenchConfig::paper_default();
        let mut l = limits_of(&cfg).expect("the built-in config resolves");
        l.source = format!("built-in paper car and limits ({why})");
        l
    };
    let Some(text) = &log.config else {
        return fallback("the log has no config attachment".into());
    };
    let dir = mcap.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut last = String::new();
    for base in [
        dir.clone(),
        PathBuf::from("."),
        PathBuf::from("bench-configs"),
        dir.join("../bench-configs"),
    ] {
        match BenchConfig::from_toml(text, &base).and_then(|c| {
            let mut l = limits_of(&c)?;
            l.config = Some(c);
            Ok(l)
        }) {
            Ok(mut l) => {
                l.source = format!(
                    "the config attachment (vehicle files from {})",
                    base.display()
                );
                return l;
            }
            Err(e) => last = e.to_string(),
        }
    }
    fallback(format!("the attached config did not resolve: {last}"))
}

fn limits_of(cfg: &BenchConfig) -> Result<Limits, crate::config::ConfigError> {
    let (p, _) = cfg.vehicle()?;
    // τ = wheelbase / v, as plant::RoadInput delays the rear tyre.
    let speed_mps = cfg.road.speed_kmh / 3.6;
    let tau_s = if speed_mps > 0.0 {
        p.wheelbase_m / speed_mps
    } else {
        0.0
    };
    Ok(Limits {
        l: [p.cg_to_front_axle_m, p.cg_to_rear_axle_m],
        kt: [p.front_tyre_n_per_m, p.rear_tyre_n_per_m],
        static_load: p.static_tyre_load_n(),
        fmax: cfg.actuator.max_force_n,
        slew: cfg.actuator.max_slew_n_per_s,
        source: String::new(),
        events: cfg.road.profile.events(tau_s),
        config: None,
    })
}

/// Derived signals of one run.
struct Signals {
    t: Vec<f64>,
    defl: [Vec<f64>; 2],
    tyre: [Vec<f64>; 2],
    dfdt: [Vec<f64>; 2],
}

fn signals(log: &RunLog, lim: &Limits) -> Signals {
    let n = log.cycles();
    let mut s = Signals {
        t: log.t.clone(),
        defl: [Vec::with_capacity(n), Vec::with_capacity(n)],
        tyre: [Vec::with_capacity(n), Vec::with_capacity(n)],
        dfdt: [Vec::with_capacity(n), Vec::with_capacity(n)],
    };
    let sign = [-1.0, 1.0];
    for i in 0..n {
        for (a, sg) in sign.iter().enumerate() {
            s.defl[a].push(log.xc[i] - log.wheel[a][i] + sg * lim.l[a] * log.pitch[i]);
            s.tyre[a].push(lim.kt[a] * (log.road[a][i] - log.wheel[a][i]));
            let d = if i == 0 {
                f64::NAN
            } else {
                let dt = log.t[i] - log.t[i - 1];
                (log.cmd[a][i] - log.cmd[a][i - 1]) / dt
            };
            s.dfdt[a].push(d);
        }
    }
    s
}

/// Colours: this run, then the `--against` run.
const COLORS: [[&str; 2]; 2] = [["#1f5fa8", "#c0392b"], ["#7fa7d9", "#e59b91"]];
const LIMIT: &str = "#555";

struct Run<'a> {
    name: String,
    log: &'a RunLog,
    sig: Signals,
}

fn series(label: &str, x: &[f64], y: &[f64], color: &'static str, dashed: bool) -> Series {
    Series {
        label: label.into(),
        x: x.to_vec(),
        y: y.to_vec(),
        color,
        dashed,
    }
}

/// The time-history figures, each with every run overlaid.
fn time_figures(runs: &[Run<'_>], lim: &Limits) -> Vec<Chart> {
    let (t0, t1) = runs
        .iter()
        .flat_map(|r| [r.sig.t.first().copied(), r.sig.t.last().copied()])
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let range = (t1 > t0).then_some((t0, t1));
    type Pick = fn(&Run<'_>, usize) -> Vec<f64>;
    let scale = |v: &[f64], k: f64| v.iter().map(|x| x * k).collect::<Vec<f64>>();
    let mut figs = Vec::new();
    let mut fig = |id: &str, title: &str, y_label: &str, axles: &[(&str, usize)], pick: Pick| {
        let mut c = Chart {
            id: id.into(),
            title: title.into(),
            x_label: "simulated time, s".into(),
            y_label: y_label.into(),
            x_range: range,
            ..Default::default()
        };
        for (ri, r) in runs.iter().enumerate() {
            for &(label, a) in axles {
                let name = match (runs.len(), label.is_empty()) {
                    (1, true) => r.name.clone(),
                    (1, false) => label.to_string(),
                    (_, true) => r.name.clone(),
                    (_, false) => format!("{label} ({})", r.name),
                };
                c.series
                    .push(series(&name, &r.sig.t, &pick(r, a), COLORS[ri][a], ri > 0));
            }
        }
        figs.push(c);
        figs.len() - 1
    };
    let one: &[(&str, usize)] = &[("", 0)];
    let both: &[(&str, usize)] = &[("front", 0), ("rear", 1)];
    fig(
        "body-acceleration",
        "Body acceleration",
        "m/s²",
        one,
        |r, _| r.log.acc.clone(),
    );
    fig(
        "body-displacement",
        "Body displacement",
        "mm",
        one,
        |r, _| r.log.xc.iter().map(|v| v * 1e3).collect(),
    );
    fig("pitch", "Pitch (nose-down positive)", "°", one, |r, _| {
        r.log.pitch.iter().map(|v| v.to_degrees()).collect()
    });
    fig("wheel-hop", "Wheel hop", "mm", both, |r, a| {
        r.log.wheel[a].iter().map(|v| v * 1e3).collect()
    });
    fig(
        "suspension-deflection",
        "Suspension deflection",
        "mm",
        both,
        |r, a| r.sig.defl[a].iter().map(|v| v * 1e3).collect(),
    );
    let tyre = fig("tyre-force", "Dynamic tyre force", "N", both, |r, a| {
        r.sig.tyre[a].clone()
    });
    let mut force = Vec::new();
    for (a, name) in ["front", "rear"].into_iter().enumerate() {
        let mut c = Chart {
            id: format!("force-{name}"),
            title: format!("Actuator force, {name}: commanded vs measured"),
            x_label: "simulated time, s".into(),
            y_label: "N".into(),
            x_range: range,
            ..Default::default()
        };
        for (ri, r) in runs.iter().enumerate() {
            let sfx = if runs.len() > 1 {
                format!(" ({})", r.name)
            } else {
                String::new()
            };
            for (k, (what, v)) in [("commanded", &r.log.cmd[a]), ("measured", &r.log.meas[a])]
                .into_iter()
                .enumerate()
            {
                let label = format!("{what}{sfx}");
                c.series
                    .push(series(&label, &r.sig.t, v, COLORS[ri][k], ri > 0));
            }
        }
        for y in [lim.fmax, -lim.fmax] {
            c.hlines.push(HLine {
                label: format!("±Fmax = {:.0} N", lim.fmax),
                y,
                color: LIMIT,
            });
        }
        force.push(c);
    }
    let mut rate = Chart {
        id: "force-rate".into(),
        title: "Commanded force rate dF/dt".into(),
        x_label: "simulated time, s".into(),
        y_label: "kN/s".into(),
        x_range: range,
        ..Default::default()
    };
    for (ri, r) in runs.iter().enumerate() {
        for (a, name) in ["front", "rear"].into_iter().enumerate() {
            let label = if runs.len() > 1 {
                format!("{name} ({})", r.name)
            } else {
                name.into()
            };
            rate.series.push(series(
                &label,
                &r.sig.t,
                &scale(&r.sig.dfdt[a], 1e-3),
                COLORS[ri][a],
                ri > 0,
            ));
        }
    }
    for y in [lim.slew, -lim.slew] {
        rate.hlines.push(HLine {
            label: format!("±slew limit = {:.0} kN/s", lim.slew * 1e-3),
            y: y * 1e-3,
            color: LIMIT,
        });
    }
    // Lift-off threshold and the first lift-off of the main run.
    for (a, name) in ["front", "rear"].into_iter().enumerate() {
        figs[tyre].hlines.push(HLine {
            label: format!("lift-off, {name} (−{:.0} N)", lim.static_load[a]),
            y: -lim.static_load[a],
            color: COLORS[0][a],
        });
        let r = &runs[0];
        if let Some(i) = r.sig.tyre[a].iter().position(|f| *f < -lim.static_load[a]) {
            figs[tyre].vlines.push(VLine {
                label: format!("first lift-off {name} t = {:.3} s", r.sig.t[i]),
                x: r.sig.t[i],
                color: COLORS[0][a],
            });
        }
    }
    figs.extend(force);
    figs.push(rate);
    // The road's events (from the main run's config) on every time axis.
    for (label, t) in &lim.events {
        for c in figs.iter_mut() {
            c.vlines.push(VLine {
                label: label.clone(),
                x: *t,
                color: "#2a8a2a",
            });
        }
    }
    // Faults and trips of the main run on every time axis.
    let r = &runs[0];
    for f in &r.log.faults {
        if let Some(&t) = r.sig.t.get(f.cycle as usize) {
            if f.kind.starts_with("trip") || f.kind.contains("fault") || f.kind.contains("lost") {
                for c in figs.iter_mut() {
                    c.vlines.push(VLine {
                        label: f.kind.clone(),
                        x: t,
                        color: "#a0a",
                    });
                }
            }
        }
    }
    figs
}

/// The value at quantile `q` of sorted `v`.
fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn timing_figures(log: &RunLog, t: &[f64]) -> (Vec<Chart>, String) {
    let mut lat: Vec<f64> = log.latency_ns.iter().map(|&v| v as f64 * 1e-3).collect();
    lat.sort_by(f64::total_cmp);
    let mut exec: Vec<f64> = log.exec_ns.iter().map(|&v| v as f64 * 1e-3).collect();
    exec.sort_by(f64::total_cmp);
    let stats: Vec<(&str, f64)> = vec![
        ("p50", quantile(&lat, 0.5)),
        ("p99", quantile(&lat, 0.99)),
        ("p99.9", quantile(&lat, 0.999)),
        ("max", lat.last().copied().unwrap_or(f64::NAN)),
    ];
    let hist = |id: &str, title: &str, v: &[f64], marks: &[(&str, f64)]| {
        let lo = v.first().copied().unwrap_or(0.0).min(0.0);
        let hi = v.last().copied().unwrap_or(1.0);
        Chart {
            id: id.into(),
            title: title.into(),
            x_label: "µs".into(),
            y_label: "cycles (log)".into(),
            bars: Some(histogram(v, lo, hi, 200)),
            log_y: true,
            vlines: marks
                .iter()
                .map(|(n, x)| VLine {
                    label: format!("{n} {x:.1} µs"),
                    x: *x,
                    color: "#c0392b",
                })
                .collect(),
            ..Default::default()
        }
    };
    let mut figs = vec![
        hist("latency", "Wake-up latency", &lat, &stats),
        hist(
            "exec-time",
            "Execution time",
            &exec,
            &[
                ("p99", quantile(&exec, 0.99)),
                ("max", exec.last().copied().unwrap_or(f64::NAN)),
            ],
        ),
    ];
    let period: Vec<f64> = log
        .period_ns
        .iter()
        .map(|&p| if p == 0 { f64::NAN } else { p as f64 * 1e-3 })
        .collect();
    let (mut ox, mut oy) = (Vec::new(), Vec::new());
    for (i, &o) in log.overrun.iter().enumerate() {
        if o {
            ox.push(t[i]);
            oy.push(period[i]);
        }
    }
    figs.push(Chart {
        id: "period".into(),
        title: format!("Period over time ({} overruns marked)", ox.len()),
        x_label: "simulated time, s".into(),
        y_label: "µs".into(),
        series: vec![series("period", t, &period, "#1f5fa8", false)],
        points: vec![series("overrun", &ox, &oy, "#c0392b", false)],
        ..Default::default()
    });
    let mut table = String::from("<table><tr><th></th><th>p50</th><th>p99</th><th>p99.9</th><th>max</th></tr><tr><th>wake-up latency, µs</th>");
    for (_, v) in &stats {
        let _ = write!(table, "<td>{v:.1}</td>");
    }
    let _ = write!(
        table,
        "</tr><tr><th>execution time, µs</th><td>{:.1}</td><td>{:.1}</td><td>{:.1}</td><td>{:.1}</td></tr></table>",
        quantile(&exec, 0.5),
        quantile(&exec, 0.99),
        quantile(&exec, 0.999),
        exec.last().copied().unwrap_or(f64::NAN)
    );
    (figs, table)
}

/// The passive baseline of the run's road, vehicle and horizon, computed offline from the
/// config attachment exactly as `run` computes the one it prints
/// ([`crate::report::ControlSummary::of`]). The horizon is the run's metric sample count
/// from `/summary` (or, in a truncated log, the recovered cycles) times the period.
fn passive_baseline(log: &RunLog, lim: &Limits) -> Result<Value, BaselineError> {
    let cfg = lim.config.as_ref().ok_or(BaselineError::NoConfig)?;
    let setup = cfg.model_setup().map_err(BaselineError::Model)?;
    if setup.law_name() == "passive" {
        return Err(BaselineError::PassiveRun);
    }
    let samples = log
        .summary
        .as_ref()
        .and_then(|s| s.pointer("/run/metrics/samples"))
        .and_then(Value::as_u64)
        .unwrap_or(log.cycles() as u64);
    let horizon_s = samples as f64 * cfg.dt_s();
    let control = crate::report::ControlSummary::of(&setup, horizon_s, cfg.road.speed_kmh);
    let m = control.passive.ok_or(BaselineError::NoBaseline)?;
    serde_json::to_value(m).map_err(BaselineError::Json)
}

/// The `/summary` metrics as a table, each cell carrying its key and full value, with the
/// passive baseline's value of the same key next to it (`data-baseline-key`).
fn metrics_table(summary: Option<&Value>, baseline: &Result<Value, BaselineError>) -> String {
    let Some(m) = summary
        .and_then(|s| s.get("run"))
        .and_then(|r| r.get("metrics"))
        .and_then(Value::as_object)
    else {
        return "<p>No <code>/summary</code> (the run did not finish writing its log): the metrics are not in the file.</p>".into();
    };
    let mut s = String::new();
    match baseline {
        Ok(_) => s.push_str("<p>Passive baseline: the same road, vehicle and horizon with the actuators off, computed offline from the config attachment (as <code>run</code> prints it).</p>"),
        Err(why) => {
            let _ = write!(s, "<p>No passive baseline: {}.</p>", esc(&why.to_string()));
        }
    }
    s.push_str(
        r#"<table id="metrics"><tr><th>metric</th><th>front / value</th><th>rear</th><th>passive baseline: front / value</th><th>rear</th></tr>"#,
    );
    let cell = |attr: &str, k: &str, v: Option<&Value>| match v.and_then(Value::as_f64) {
        Some(x) => format!(
            r#"<td {attr}="{}" data-value="{x:e}">{}</td>"#,
            esc(k),
            fmt_num(x)
        ),
        None => match v {
            Some(v) if !v.is_null() => format!("<td>{}</td>", esc(&v.to_string())),
            _ => "<td></td>".into(),
        },
    };
    let base = baseline.as_ref().ok();
    let row = |s: &mut String, k: &str, v: &Value, b: Option<&Value>| match v {
        Value::Array(a) if a.len() == 2 => {
            let _ = write!(
                s,
                "<tr><th>{}</th>{}{}{}{}</tr>",
                esc(k),
                cell("data-key", &format!("{k}.0"), Some(&a[0])),
                cell("data-key", &format!("{k}.1"), Some(&a[1])),
                cell(
                    "data-baseline-key",
                    &format!("{k}.0"),
                    b.and_then(|b| b.get(0))
                ),
                cell(
                    "data-baseline-key",
                    &format!("{k}.1"),
                    b.and_then(|b| b.get(1))
                )
            );
        }
        _ => {
            let _ = write!(
                s,
                "<tr><th>{}</th>{}<td></td>{}<td></td></tr>",
                esc(k),
                cell("data-key", k, Some(v)),
                cell("data-baseline-key", k, b)
            );
        }
    };
    for (k, v) in m {
        match v {
            Value::Object(o) => {
                for (k2, v2) in o {
                    let b = base.and_then(|b| b.get(k)).and_then(|b| b.get(k2));
                    row(&mut s, &format!("{k}.{k2}"), v2, b);
                }
            }
            _ => row(&mut s, k, v, base.and_then(|b| b.get(k))),
        }
    }
    s.push_str("</table>");
    s
}

/// Flattens a JSON object into (dotted key, value) rows.
fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(o) => {
            for (k, v) in o {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        Value::String(s) => out.push((prefix.into(), s.clone())),
        other => out.push((prefix.into(), other.to_string())),
    }
}

/// The CAN and shm link statistics of `/summary` (`run.links`: round trips, misses, E2E
/// errors, …; whatever the link kept), one table per side; in-process links keep none.
fn link_table(log: &RunLog) -> String {
    let Some(links) = log.summary.as_ref().and_then(|s| s.pointer("/run/links")) else {
        return "<p>No <code>/summary</code>: the link statistics are not in the file.</p>".into();
    };
    let mut s = String::new();
    let mut any = false;
    for side in ["controller", "actuators"] {
        let v = &links[side];
        if v.is_null() {
            let _ = write!(s, "<p>{side} link: in process, no link statistics.</p>");
            continue;
        }
        any = true;
        let mut rows = Vec::new();
        flatten("", v, &mut rows);
        let _ = write!(
            s,
            r#"<h3>{side} link</h3><table class="link" id="link-{side}"><tr><th>counter</th><th>value</th></tr>"#
        );
        for (k, v) in rows {
            let _ = write!(
                s,
                r#"<tr><th>{}</th><td data-link-key="{side}.{}">{}</td></tr>"#,
                esc(&k),
                esc(&k),
                esc(&v)
            );
        }
        s.push_str("</table>");
    }
    if let Some(n) = log.counts.get(crate::log::mcap::TOPIC_CAN_FRAMES) {
        let _ = write!(s, "<p>/can/frames: {n} messages in the log.</p>");
    } else if any {
        s.push_str("<p>/can/frames: none in the log.</p>");
    }
    s
}

fn fmt_num(x: f64) -> String {
    let a = x.abs();
    if !x.is_finite() {
        "–".into()
    } else if a != 0.0 && !(1e-3..1e6).contains(&a) {
        format!("{x:.4e}")
    } else {
        format!("{x:.4}")
    }
}

fn rms(v: &[f64]) -> f64 {
    let (s, n) = v
        .iter()
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    (s / n.max(1) as f64).sqrt()
}

fn peak(v: &[f64]) -> f64 {
    v.iter()
        .filter(|x| x.is_finite())
        .fold(0.0, |m: f64, x| m.max(x.abs()))
}

fn delta_table(a: &Run<'_>, b: &Run<'_>) -> String {
    type Pick = for<'a, 'b> fn(&'a Run<'b>) -> &'a [f64];
    let rows: [(&str, f64, Pick); 11] = [
        ("body acceleration, m/s²", 1.0, |r| &r.log.acc),
        ("body displacement, mm", 1e3, |r| &r.log.xc),
        ("pitch, °", 180.0 / std::f64::consts::PI, |r| &r.log.pitch),
        ("front wheel hop, mm", 1e3, |r| &r.log.wheel[0]),
        ("rear wheel hop, mm", 1e3, |r| &r.log.wheel[1]),
        ("front suspension deflection, mm", 1e3, |r| &r.sig.defl[0]),
        ("rear suspension deflection, mm", 1e3, |r| &r.sig.defl[1]),
        ("front dynamic tyre force, N", 1.0, |r| &r.sig.tyre[0]),
        ("rear dynamic tyre force, N", 1.0, |r| &r.sig.tyre[1]),
        ("front actuator force, N", 1.0, |r| &r.log.meas[0]),
        ("rear actuator force, N", 1.0, |r| &r.log.meas[1]),
    ];
    let mut s = format!(
        r#"<table id="delta"><tr><th>signal</th><th>RMS {a}</th><th>RMS {b}</th><th>Δ RMS</th><th>peak {a}</th><th>peak {b}</th><th>Δ peak</th></tr>"#,
        a = esc(&a.name),
        b = esc(&b.name)
    );
    let pct = |x: f64, y: f64| {
        if x.abs() > 0.0 {
            format!("{:+.1} %", (y - x) / x * 100.0)
        } else {
            "–".into()
        }
    };
    for (name, k, f) in rows {
        let (va, vb) = (f(a), f(b));
        let (ra, rb, pa, pb) = (rms(va) * k, rms(vb) * k, peak(va) * k, peak(vb) * k);
        let _ = write!(
            s,
            "<tr><th>{name}</th><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            fmt_num(ra),
            fmt_num(rb),
            pct(ra, rb),
            fmt_num(pa),
            fmt_num(pb),
            pct(pa, pb)
        );
    }
    s.push_str("</table>");
    s
}

fn kv_table(rows: &[(String, String)]) -> String {
    let mut s = String::from("<table>");
    for (k, v) in rows {
        let _ = write!(s, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v));
    }
    s.push_str("</table>");
    s
}

/// How much of the file was read, in words.
pub fn recovery_line(log: &RunLog) -> String {
    let written = log
        .summary
        .as_ref()
        .and_then(|s| s["cycles_written"].as_u64());
    match (&log.stopped_at, written) {
        (None, Some(w)) => format!("complete file: {} cycles of {w} written", log.cycles()),
        (None, None) => format!("complete file without /summary: {} cycles", log.cycles()),
        (Some(why), _) => format!(
            "truncated file: recovered {} cycles (read up to the first unreadable record: {why})",
            log.cycles()
        ),
    }
}

fn header(log: &RunLog, path: &Path, lim: &Limits) -> String {
    let run = log.summary.as_ref().map(|s| &s["run"]);
    let get = |k: &str| {
        run.and_then(|r| r.pointer(k))
            .map(|v| match v {
                Value::String(s) => s.clone(),
                other => other.to_string(),
            })
            .unwrap_or_else(|| "–".into())
    };
    let md = |k: &str| log.metadata.get(k).cloned().unwrap_or_else(|| "–".into());
    let dropped = log
        .metadata
        .get("dropped")
        .cloned()
        .or(log.status_dropped.map(|d| d.to_string()))
        .unwrap_or_else(|| "–".into());
    let rows = vec![
        ("log".to_string(), path.display().to_string()),
        ("recovered".into(), recovery_line(log)),
        ("end reason".into(), get("/end_reason")),
        ("cycles (summary)".into(), get("/cycles")),
        ("version".into(), md("version")),
        ("host".into(), md("host")),
        ("kernel".into(), md("kernel")),
        ("policy requested".into(), md("policy_requested")),
        ("policy obtained".into(), md("policy_obtained")),
        ("scheduling".into(), md("scheduling")),
        (
            "topology".into(),
            format!(
                "controller {}, actuators {}",
                get("/topology/controller"),
                get("/topology/actuators")
            ),
        ),
        ("records dropped".into(), dropped),
        (
            "limits".into(),
            format!(
                "Fmax {:.0} N, slew {:.0} kN/s, static tyre loads {:.0} / {:.0} N, from {}",
                lim.fmax,
                lim.slew * 1e-3,
                lim.static_load[0],
                lim.static_load[1],
                lim.source
            ),
        ),
    ];
    let mut s = kv_table(&rows);
    let trips = run.and_then(|r| r.get("trips")).and_then(Value::as_array);
    s.push_str("<h3>Trips and faults</h3>");
    match trips {
        Some(t) if !t.is_empty() => {
            s.push_str("<ul>");
            for t in t {
                let _ = write!(s, "<li>TRIP {}</li>", esc(&t.to_string()));
            }
            s.push_str("</ul>");
        }
        _ => s.push_str("<p>trips: none</p>"),
    }
    if log.faults.is_empty() {
        s.push_str("<p>/fault: no events</p>");
    } else {
        s.push_str("<table><tr><th>cycle</th><th>kind</th><th>detail</th><th>value</th><th>limit</th></tr>");
        for f in &log.faults {
            let _ = write!(
                s,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                f.cycle,
                esc(&f.kind),
                f.detail,
                fmt_num(f.value),
                fmt_num(f.limit)
            );
        }
        s.push_str("</table>");
    }
    s
}

const STYLE: &str = "body{font-family:sans-serif;margin:1.5em;max-width:960px;color:#222}\
table{border-collapse:collapse;margin:.5em 0;font-size:13px}th,td{border:1px solid #ccc;padding:2px 8px;text-align:left}\
td{font-variant-numeric:tabular-nums}svg.figure{display:block;margin:.6em 0;border:1px solid #ddd}\
pre{background:#f6f6f6;padding:.6em;font-size:12px;overflow:auto;max-height:24em}";

/// The report of `main` (and of the `--against` pair), written into `out`. Returns the
/// path of `report.html` and the number of figures.
pub fn write_report(
    main_path: &Path,
    main: &RunLog,
    against: Option<(&Path, &RunLog)>,
    out: &Path,
) -> Result<(PathBuf, usize), WriteError> {
    write_report_with(main_path, main, against, out, &Progress::hidden())
}

/// [`write_report`], advancing `progress` by one per figure written.
pub fn write_report_with(
    main_path: &Path,
    main: &RunLog,
    against: Option<(&Path, &RunLog)>,
    out: &Path,
    progress: &Progress,
) -> Result<(PathBuf, usize), WriteError> {
    let lim = limits(main, main_path);
    let stem = |p: &Path| {
        p.file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let mut runs = vec![Run {
        name: stem(main_path),
        log: main,
        sig: signals(main, &lim),
    }];
    if let Some((p, log)) = against {
        let lim_b = limits(log, p);
        let mut name = stem(p);
        if name == runs[0].name {
            name = format!("{name} (against)");
        }
        runs.push(Run {
            name,
            log,
            sig: signals(log, &lim_b),
        });
    }
    let time = time_figures(&runs, &lim);
    let (timing, timing_table) = timing_figures(main, &runs[0].sig.t);
    let write_err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| WriteError { path, source }
    };
    std::fs::create_dir_all(out).map_err(write_err(out))?;
    let mut html = String::with_capacity(4 << 20);
    let _ = write!(
        html,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>rt-runner report: {t}</title><style>{STYLE}</style></head><body><h1>rt-runner report: {t}</h1>",
        t = esc(&runs[0].name)
    );
    html.push_str("<h2>Run</h2>");
    html.push_str(&header(main, main_path, &lim));
    html.push_str("<h2>Ride metrics (from /summary)</h2>");
    html.push_str(&metrics_table(
        main.summary.as_ref(),
        &passive_baseline(main, &lim),
    ));
    html.push_str("<h2>Links</h2>");
    html.push_str(&link_table(main));
    if runs.len() > 1 {
        let _ = write!(
            html,
            "<h2>Against {}</h2><p>{}</p>",
            esc(&runs[1].name),
            esc(&recovery_line(runs[1].log))
        );
        html.push_str(&delta_table(&runs[0], &runs[1]));
    }
    progress.add_total((time.len() + timing.len()) as u64);
    // Each figure goes inline into the page and out as its own SVG file.
    let emit = |html: &mut String, c: &Chart| -> Result<(), WriteError> {
        let svg = c.to_svg();
        html.push_str(&svg);
        // The error names the directory, as it always has.
        std::fs::write(out.join(format!("{}.svg", c.id)), &svg).map_err(write_err(out))?;
        progress.inc(1);
        Ok(())
    };
    html.push_str("<h2>Time histories</h2>");
    for c in &time {
        emit(&mut html, c)?;
    }
    html.push_str("<h2>Timing</h2>");
    html.push_str(&timing_table);
    for c in &timing {
        emit(&mut html, c)?;
    }
    let count = time.len() + timing.len();
    if let Some(cfg) = &main.config {
        let _ = write!(
            html,
            "<h2>Config (attachment config.toml)</h2><pre>{}</pre>",
            esc(cfg)
        );
    }
    html.push_str("<p>Figures are also in this directory as standalone SVG files (no PNG: SVG only).</p></body></html>\n");
    let path = out.join("report.html");
    std::fs::write(&path, html).map_err(write_err(&path))?;
    Ok((path, count))
}

fn load(path: &Path) -> Result<RunLog, CmdError> {
    let bytes =
        std::fs::read(path).map_err(|e| CmdError::refused(format!("{}: {e}", path.display())))?;
    read_log(&bytes).map_err(|e| CmdError::refused(format!("{}: {e}", path.display())))
}

/// The default output directory: `<log name>.report/` next to the log.
pub fn default_out(log: &Path) -> PathBuf {
    let name = log
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    let name = name
        .strip_suffix(".mcap.partial")
        .or_else(|| name.strip_suffix(".mcap"))
        .unwrap_or(&name)
        .to_string();
    log.with_file_name(format!("{name}.report"))
}

/// How long `--open` waits for `xdg-open` to report a failure before leaving it running.
const OPEN_WAIT: std::time::Duration = std::time::Duration::from_secs(3);

/// Opens `path` with `xdg-open`; the line to print either way. Never an error: a report
/// that was written is the command's result, a browser is a convenience.
fn open_report(path: &Path) -> String {
    let manual = format!("open {} in a browser", path.display());
    let has_display = ["DISPLAY", "WAYLAND_DISPLAY"]
        .iter()
        .any(|k| std::env::var_os(k).is_some_and(|v| !v.is_empty()));
    if !has_display {
        return format!("not opened: no display (DISPLAY and WAYLAND_DISPLAY are unset); {manual}");
    }
    let child = std::process::Command::new("xdg-open")
        .arg(path)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return format!(
                "not opened: xdg-open is not installed (apt-get install xdg-utils); {manual}"
            )
        }
        Err(e) => return format!("not opened: xdg-open could not start ({e}); {manual}"),
    };
    let until = Instant::now() + OPEN_WAIT;
    while Instant::now() < until {
        match child.try_wait() {
            Ok(Some(st)) if st.success() => return format!("opened {} (xdg-open)", path.display()),
            Ok(Some(st)) => return format!("not opened: xdg-open failed ({st}); {manual}"),
            Ok(None) => std::thread::sleep(std::time::Duration::from_millis(50)),
            Err(e) => return format!("not opened: {e}; {manual}"),
        }
    }
    // Still running: some openers stay until the browser exits; the report is on its way.
    format!("opening {} (xdg-open still running)", path.display())
}

/// `rt-runner report`. Exit codes: 0 written, 2 an unreadable log, 1 the report could not
/// be written.
pub fn main(args: &ReportArgs) -> CmdResult {
    let start = Instant::now();
    let logs = 1 + u64::from(args.against.is_some());
    let progress = Progress::new(logs, "report", false);
    let main_log = load(&args.log)?;
    progress.inc(1);
    let other = match &args.against {
        Some(p) => Some((p.as_path(), load(p)?)),
        None => None,
    };
    progress.inc(logs - 1);
    let out = args.out.clone().unwrap_or_else(|| default_out(&args.log));
    let (path, figures) = write_report_with(
        &args.log,
        &main_log,
        other.as_ref().map(|(p, l)| (*p, l)),
        &out,
        &progress,
    )
    .map_err(|e| CmdError::fault(e.to_string()))?;
    progress.finish();
    let mut text = format!(
        "{}\nreport: {} ({figures} figures, also as SVG in {}) in {:.2} s\n",
        recovery_line(&main_log),
        path.display(),
        out.display(),
        start.elapsed().as_secs_f64()
    );
    if args.open {
        text.push_str(&open_report(&path));
        text.push('\n');
    }
    process::emit(&text, Exit::Completed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::mcap::{LoggerOptions, McapLogger};
    use crate::log::record::LogMessage;
    use crate::testing::synthetic_cycle;

    fn write_log(path: &Path, cycles: u64) {
        let logger = McapLogger::start(LoggerOptions {
            config_toml: "[run]\nperiod_us = 1000\n".into(),
            chunk_size: 16 * 1024,
            ..LoggerOptions::new(path)
        })
        .unwrap();
        let sink = logger.sink();
        for i in 0..cycles {
            let c = synthetic_cycle(i, 1_000_000_000 + i * 1_000_000);
            assert!(sink.push_blocking(LogMessage::Cycle(c)));
        }
        let summary = serde_json::json!({ "cycles": cycles, "metrics": { "rms_acc_mps2": 0.25 } });
        logger.finish(summary, Default::default()).unwrap();
    }

    #[test]
    fn the_link_table_shows_every_counter_a_can_run_summarises() {
        use crate::transport::can::{CanCounters, CanLinkStats, E2eCounts};
        use crate::transport::LinkStats;
        let stats = LinkStats::Can(CanLinkStats {
            counters: CanCounters {
                frames_tx: 20_004,
                feedback_rx: 19_990,
                stale_feedback: 7,
                e2e_feedback: E2eCounts {
                    ok: 19_980,
                    wrong_crc: 3,
                    ..Default::default()
                },
                ..Default::default()
            },
            peer_lost: Some("rig heartbeat lost"),
            e2e_state: ["valid".into(), "invalid".into()],
            rig_state: None,
        });
        let mut log = RunLog {
            summary: Some(serde_json::json!({ "run": { "links": {
                "controller": LinkStats::None,
                "actuators": stats,
            } } })),
            ..Default::default()
        };
        log.counts
            .insert(crate::log::mcap::TOPIC_CAN_FRAMES.into(), 40_008);
        let t = link_table(&log);
        for (k, v) in [
            ("counters.frames_tx", "20004"),
            ("counters.feedback_rx", "19990"),
            ("counters.stale_feedback", "7"),
            ("counters.e2e_feedback.wrong_crc", "3"),
            ("counters.e2e_feedback.ok", "19980"),
            ("peer_lost", "rig heartbeat lost"),
        ] {
            let cell = format!(r#"data-link-key="actuators.{k}">{v}</td>"#);
            assert!(t.contains(&cell), "{cell} not in {t}");
        }
        assert!(t.contains("controller link: in process, no link statistics"));
        assert!(t.contains("/can/frames: 40008 messages"));
        let none = link_table(&RunLog::default());
        assert!(none.contains("No <code>/summary</code>"), "{none}");
    }

    #[test]
    fn reads_a_complete_and_a_truncated_log_and_writes_every_figure() {
        let dir = std::env::temp_dir().join(format!("halfcar-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        write_log(&path, 3_000);
        let bytes = std::fs::read(&path).unwrap();
        let log = read_log(&bytes).unwrap();
        assert_eq!(log.cycles(), 3_000);
        assert!(log.complete && log.stopped_at.is_none());
        assert_eq!(log.config.as_deref(), Some("[run]\nperiod_us = 1000\n"));
        assert!(recovery_line(&log).starts_with("complete file: 3000 cycles of 3000"));

        let cut = read_log(&bytes[..bytes.len() * 3 / 5]).unwrap();
        assert!(cut.stopped_at.is_some());
        assert!(
            cut.cycles() > 500 && cut.cycles() < 3_000,
            "{}",
            cut.cycles()
        );
        assert!(recovery_line(&cut).starts_with("truncated file: recovered"));

        let out = dir.join("out");
        let (html, figures) = write_report(&path, &log, Some((&path, &cut)), &out).unwrap();
        assert_eq!(figures, 12);
        let text = std::fs::read_to_string(html).unwrap();
        assert!(text.contains(r#"data-key="rms_acc_mps2""#));
        assert!(text.contains(r#"<table id="delta">"#));
        assert!(!text.contains("<script"));
        assert!(out.join("body-acceleration.svg").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
