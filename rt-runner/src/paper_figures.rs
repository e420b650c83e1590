//! The paper's Section IV figures from the matrix (`rt-runner matrix CONFIG --plots DIR`):
//! for each speed, passive against every active case, body displacement (Figs 14–16),
//! body acceleration with the ISO 2631 band (Figs 17–19), pitch (Figs 20–22) and the front
//! and rear actuator forces with ±Fmax (Figs 23–25 a/b); and `summary.html`, Tables 10 and
//! 11 with the paper's numbers next to ours.
//!
//! Every figure carries in its `<metadata>` a digest of the exact series it draws (count,
//! extremes, RMS and a 100-bin min/max envelope, to 6 significant digits), so that a test
//! can tell a stale committed figure from a current one by its data, not its pixels
//! (`rt-runner/tests/paper_figures.rs`).

use std::fmt::Write as _;

use serde_json::{json, Value};

use crate::config::BenchConfig;
use crate::offline::{CaseResult, CaseTrace};
use crate::paper;
use crate::plot::{esc, Chart, HLine, Series, VLine};

/// ISO 2631's comfort limit the paper draws on Figs 17–19, m/s².
pub const ISO_2631_LIMIT_MPS2: f64 = 1.5;

/// Bins of the envelope in each figure's series digest.
pub const DIGEST_BINS: usize = 100;

/// One figure of the set and the paper figure it stands for.
#[derive(Debug, Clone)]
pub struct PaperFigure {
    /// "Fig. 14" (or "" beyond the paper's three speeds).
    pub paper_fig: String,
    /// The chart; its `id` is the file stem.
    pub chart: Chart,
}

/// Rounds to 6 significant digits, so a digest is stable text and short.
fn sig6(v: f64) -> f64 {
    if !v.is_finite() || v == 0.0 {
        return if v.is_finite() { 0.0 } else { f64::NAN };
    }
    format!("{v:.5e}").parse().unwrap_or(v)
}

fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(sig6(v))
    } else {
        Value::Null
    }
}

/// The digest of one series over `[x0, x1]`: sample count, min, max, RMS and the min/max
/// of each of [`DIGEST_BINS`] equal x bins (`null` for an empty bin).
pub fn series_digest(s: &Series, x0: f64, x1: f64) -> Value {
    let mut env = vec![(f64::INFINITY, f64::NEG_INFINITY); DIGEST_BINS];
    let (mut lo, mut hi, mut sq, mut n) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0usize);
    let w = (x1 - x0) / DIGEST_BINS as f64;
    for (&x, &y) in s.x.iter().zip(&s.y) {
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        lo = lo.min(y);
        hi = hi.max(y);
        sq += y * y;
        n += 1;
        if w > 0.0 {
            let b = (((x - x0) / w) as isize).clamp(0, DIGEST_BINS as isize - 1) as usize;
            env[b].0 = env[b].0.min(y);
            env[b].1 = env[b].1.max(y);
        }
    }
    let env: Vec<Value> = env
        .into_iter()
        .map(|(a, b)| {
            if a <= b {
                json!([num(a), num(b)])
            } else {
                Value::Null
            }
        })
        .collect();
    json!({
        "label": s.label,
        "n": n,
        "min": num(lo),
        "max": num(hi),
        "rms": num((sq / n.max(1) as f64).sqrt()),
        "envelope": env,
    })
}

/// The digest of every series of `c` (the text its `<metadata>` holds).
pub fn chart_digest(c: &Chart) -> Value {
    let (x0, x1) = c.x_range.unwrap_or((0.0, 1.0));
    json!({
        "figure": c.id,
        "x_range": [x0, x1],
        "series": c.series.iter().map(|s| series_digest(s, x0, x1)).collect::<Vec<_>>(),
    })
}

/// Legend text and colour of a case.
fn case_style(r: &CaseResult) -> (String, &'static str, bool) {
    let mut label = match (r.controller, r.error_signal) {
        ("passive", _) => "passive".to_string(),
        (_, "relative") => "active, relative error (eqs. 15–16)".into(),
        (_, "absolute") => "active, absolute error (skyhook)".into(),
        (_, "lqr") => "active LQR".into(),
        (_, other) => format!("active, {other}"),
    };
    if r.diverged() {
        label.push_str(" (DIVERGED)");
    }
    match (r.controller, r.error_signal) {
        ("passive", _) => (label, "#c0392b", false),
        (_, "relative") => (label, "#8e44ad", true),
        _ => (label, "#1f5fa8", false),
    }
}

/// Why the paper figures could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum FiguresError {
    /// `results` and `traces` are not the same matrix.
    #[error("{cases} cases but {traces} time histories")]
    Mismatch {
        /// Case results given.
        cases: usize,
        /// Time histories given.
        traces: usize,
    },
    /// The config's vehicle did not resolve.
    #[error("{0}")]
    Vehicle(#[source] crate::config::ConfigError),
}

/// The figures for every speed of the matrix: `results` and `traces` as
/// [`crate::offline::run_matrix_traced`] returns them (same order).
pub fn figures(
    cfg: &BenchConfig,
    results: &[CaseResult],
    traces: &[CaseTrace],
) -> Result<Vec<PaperFigure>, FiguresError> {
    if results.len() != traces.len() {
        return Err(FiguresError::Mismatch {
            cases: results.len(),
            traces: traces.len(),
        });
    }
    let (vehicle, _) = cfg.vehicle().map_err(FiguresError::Vehicle)?;
    let fmax = cfg.actuator.max_force_n;
    type Pick = fn(&CaseTrace) -> Vec<f64>;
    // (first paper figure, file stem, title, y label, the series of a case)
    let kinds: [(u32, &str, &str, &str, Pick); 5] = [
        (
            14,
            "body-displacement",
            "Body vertical displacement",
            "mm",
            |t| t.xc_m.iter().map(|v| v * 1e3).collect(),
        ),
        (
            17,
            "body-acceleration",
            "Body vertical acceleration",
            "m/s²",
            |t| t.body_acc_mps2.clone(),
        ),
        (20, "pitch", "Body pitch angle", "°", |t| {
            t.pitch_rad.iter().map(|v| v.to_degrees()).collect()
        }),
        (
            23,
            "force-front",
            "Actuator force, (a) front u1",
            "N",
            |t| t.force_n[0].clone(),
        ),
        (23, "force-rear", "Actuator force, (b) rear u2", "N", |t| {
            t.force_n[1].clone()
        }),
    ];
    let mut out = Vec::new();
    for (k, &v) in cfg.matrix.speeds_kmh.iter().enumerate() {
        let cases: Vec<(&CaseResult, &CaseTrace)> = results
            .iter()
            .zip(traces)
            .filter(|(r, _)| r.speed_kmh == v)
            .collect();
        let tau_s = vehicle.wheelbase_m / (v / 3.6);
        let events = cfg.road.profile.events(tau_s);
        for (first, stem, title, y_label, pick) in kinds {
            let (paper_fig, sub) = match (k < 3, stem) {
                (false, _) => (String::new(), ""),
                (true, "force-front") => (format!("Fig. {}", first + k as u32), "a"),
                (true, "force-rear") => (format!("Fig. {}", first + k as u32), "b"),
                (true, _) => (format!("Fig. {}", first + k as u32), ""),
            };
            let id = if paper_fig.is_empty() {
                format!("{stem}-{v:.0}kmh")
            } else {
                format!("fig{}{sub}-{stem}-{v:.0}kmh", first + k as u32)
            };
            let mut c = Chart {
                id,
                title: format!(
                    "{}{title} at {v:.0} km/h: passive vs active",
                    if paper_fig.is_empty() {
                        String::new()
                    } else {
                        format!("{paper_fig}{sub}. ")
                    }
                ),
                x_label: "simulated time, s".into(),
                y_label: y_label.into(),
                x_range: Some((0.0, cfg.matrix.horizon_s)),
                ..Default::default()
            };
            for (r, t) in &cases {
                let (label, color, dashed) = case_style(r);
                c.series.push(Series {
                    label,
                    x: t.t_s.clone(),
                    y: pick(t),
                    color,
                    dashed,
                });
            }
            if stem == "body-acceleration" {
                for y in [ISO_2631_LIMIT_MPS2, -ISO_2631_LIMIT_MPS2] {
                    c.hlines.push(HLine {
                        label: format!("ISO 2631 comfort limit ±{ISO_2631_LIMIT_MPS2} m/s²"),
                        y,
                        color: "#555",
                    });
                }
            }
            if stem.starts_with("force") {
                for y in [fmax, -fmax] {
                    c.hlines.push(HLine {
                        label: format!("±Fmax = {fmax:.0} N"),
                        y,
                        color: "#555",
                    });
                }
            }
            for (label, t) in &events {
                c.vlines.push(VLine {
                    label: label.clone(),
                    x: *t,
                    color: "#2a8a2a",
                });
            }
            c.metadata = Some(chart_digest(&c).to_string());
            out.push(PaperFigure {
                paper_fig,
                chart: c,
            });
        }
    }
    Ok(out)
}

fn cell(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "—".into()
    }
}

fn dev(ours: f64, theirs: f64) -> String {
    if ours.is_finite() && theirs != 0.0 {
        format!("{:+.1}%", (ours / theirs - 1.0) * 100.0)
    } else {
        "—".into()
    }
}

/// `lo – hi` of the finite values, or "—".
fn range(v: impl Iterator<Item = f64>, digits: usize) -> String {
    let (lo, hi) = v
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if lo > hi {
        "—".into()
    } else {
        format!("{lo:.digits$} – {hi:.digits$}")
    }
}

fn active_name(sig: &str) -> String {
    match sig {
        "relative" => "relative (as printed)".into(),
        "absolute" => "absolute (skyhook)".into(),
        other => other.into(),
    }
}

/// A figure of a case, NaN when it diverged (its figures are not results).
fn fig(r: &CaseResult, f: impl Fn(&CaseResult) -> f64) -> f64 {
    if r.diverged() {
        f64::NAN
    } else {
        f(r)
    }
}

const STYLE: &str = "body{font-family:sans-serif;margin:1.5em;max-width:1100px;color:#222}\
table{border-collapse:collapse;margin:.5em 0;font-size:13px}th,td{border:1px solid #ccc;padding:2px 8px;text-align:right}\
th:first-child,td:first-child{text-align:left}td{font-variant-numeric:tabular-nums}td.paper{background:#f3f3f3}\
img{display:block;margin:.6em 0;border:1px solid #ddd;max-width:100%}";

/// `summary.html`: Table 10 and Table 11, the paper's numbers next to ours, and the
/// figures (as `<img>` of the SVG files written next to it).
pub fn summary_html(cfg: &BenchConfig, results: &[CaseResult], figs: &[PaperFigure]) -> String {
    let mut s = String::with_capacity(32 * 1024);
    let _ = write!(
        s,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Paper reproduction: Tables 10 and 11</title><style>{STYLE}</style></head><body>\
         <h1>Paper reproduction: {}</h1><p>{} cases, {:.0} s each, dt = {} µs. Grey cells are the paper's printed numbers; \"dev\" is ours against them. \
         Regenerate with <code>scripts/regen-figures.sh</code>.</p>",
        esc(cfg.description.as_deref().unwrap_or("matrix")),
        results.len(),
        cfg.matrix.horizon_s,
        cfg.run.period_us
    );
    let cases = Cases::of(results);
    table_10(&mut s, &cases);
    table_11(&mut s, cfg, &cases);
    s.push_str("</table><p>Settling time: the last instant |a| exceeds 5% of its peak, from t = 0 (the pothole is entered at the configured start). \
        docs/paper-reproduction.md discusses every disagreement.</p><h2>Figures</h2>");
    for f in figs {
        let _ = write!(
            s,
            "<img src=\"{id}.svg\" alt=\"{}\" id=\"img-{id}\">",
            esc(&f.chart.title),
            id = esc(&f.chart.id)
        );
    }
    s.push_str("</body></html>\n");
    s
}

/// The matrix's cases as the tables read them: the passive case of each speed, and the
/// error signals of the active cases in order of appearance.
struct Cases<'a> {
    results: &'a [CaseResult],
    passive: Vec<&'a CaseResult>,
    signals: Vec<&'static str>,
}

impl<'a> Cases<'a> {
    fn of(results: &'a [CaseResult]) -> Self {
        let passive = results
            .iter()
            .filter(|r| r.controller == "passive")
            .collect();
        let mut signals: Vec<&'static str> = Vec::new();
        for r in results.iter().filter(|r| r.controller != "passive") {
            if !signals.contains(&r.error_signal) {
                signals.push(r.error_signal);
            }
        }
        Cases {
            results,
            passive,
            signals,
        }
    }

    /// The active case at speed `v` on error signal `sig`.
    fn active_of(&self, v: f64, sig: &str) -> Option<&'a CaseResult> {
        self.results
            .iter()
            .find(|r| r.controller != "passive" && r.speed_kmh == v && r.error_signal == sig)
    }
}

/// Table 10: body acceleration, RMS and peak, per speed, against the paper.
fn table_10(s: &mut String, cases: &Cases<'_>) {
    s.push_str("<h2>Table 10: body acceleration</h2><table id=\"table10\"><tr><th>km/h</th><th>RMS passive, paper</th><th>ours</th><th>dev</th><th>RMS active, paper</th>");
    for sig in &cases.signals {
        let _ = write!(s, "<th>ours, {}</th><th>dev</th>", esc(sig));
    }
    s.push_str("<th>peak passive, paper</th><th>ours</th><th>dev</th><th>peak active, paper</th>");
    for sig in &cases.signals {
        let _ = write!(s, "<th>ours, {}</th><th>dev</th>", esc(sig));
    }
    s.push_str("<th>RMS reduction, paper</th>");
    for sig in &cases.signals {
        let _ = write!(s, "<th>ours, {}</th>", esc(sig));
    }
    s.push_str("</tr>");
    for p in &cases.passive {
        let v = p.speed_kmh;
        let t = paper::table_10(v).unwrap_or((f64::NAN, f64::NAN, f64::NAN, f64::NAN));
        let prms = fig(p, |r| r.rms_acc_mps2);
        let ppk = fig(p, |r| r.peak_acc_mps2);
        let _ = write!(
            s,
            "<tr><td>{v:.0}</td><td class=\"paper\">{}</td><td data-key=\"rms_passive_{v:.0}\">{}</td><td>{}</td><td class=\"paper\">{}</td>",
            cell(t.0, 4),
            cell(prms, 4),
            dev(prms, t.0),
            cell(t.1, 4)
        );
        for sig in &cases.signals {
            let a = cases
                .active_of(v, sig)
                .map_or(f64::NAN, |r| fig(r, |r| r.rms_acc_mps2));
            let _ = write!(s, "<td>{}</td><td>{}</td>", cell(a, 4), dev(a, t.1));
        }
        let _ = write!(
            s,
            "<td class=\"paper\">{}</td><td>{}</td><td>{}</td><td class=\"paper\">{}</td>",
            cell(t.2, 2),
            cell(ppk, 2),
            dev(ppk, t.2),
            cell(t.3, 2)
        );
        for sig in &cases.signals {
            let a = cases
                .active_of(v, sig)
                .map_or(f64::NAN, |r| fig(r, |r| r.peak_acc_mps2));
            let _ = write!(s, "<td>{}</td><td>{}</td>", cell(a, 2), dev(a, t.3));
        }
        let _ = write!(
            s,
            "<td class=\"paper\">{}</td>",
            cell((1.0 - t.1 / t.0) * 100.0, 1)
        );
        for sig in &cases.signals {
            let a = cases
                .active_of(v, sig)
                .map_or(f64::NAN, |r| fig(r, |r| r.rms_acc_mps2));
            let _ = write!(s, "<td>{}</td>", cell((1.0 - a / prms) * 100.0, 1));
        }
        s.push_str("</tr>");
    }
    s.push_str("</table>");
}

/// Table 11: ranges over the speeds, against the paper.
fn table_11(s: &mut String, cfg: &BenchConfig, cases: &Cases<'_>) {
    s.push_str("<h2>Table 11: summary over the speeds (ranges lo – hi)</h2><table id=\"table11\"><tr><th>metric</th><th>passive, paper</th><th>ours</th><th>active, paper</th>");
    for sig in &cases.signals {
        let _ = write!(s, "<th>ours, {}</th>", esc(&active_name(sig)));
    }
    s.push_str("<th>improvement, paper</th>");
    for sig in &cases.signals {
        let _ = write!(s, "<th>ours, {}</th>", esc(sig));
    }
    s.push_str("</tr>");
    type Metric = fn(&CaseResult) -> f64;
    let metrics: [(Metric, usize); 5] = [
        (|r| r.rms_acc_mps2, 3),
        (|r| r.peak_disp_mm * 1e-3, 4),
        (|r| r.rms_pitch_deg.to_radians(), 5),
        (|r| r.settling_s, 2),
        (|r| r.peak_force_n[0].max(r.peak_force_n[1]), 0),
    ];
    for (i, ((name, unit, pp, pa, pimp), (m, digits))) in
        paper::TABLE_11.iter().zip(metrics).enumerate()
    {
        let _ = write!(
            s,
            "<tr><td>{}, {}</td><td class=\"paper\">{}</td><td>{}</td><td class=\"paper\">{}</td>",
            esc(name),
            esc(unit),
            pp.map_or("N/A".into(), |(a, b)| format!("{a} – {b}")),
            if i == 4 {
                "0 (no actuator)".into()
            } else {
                range(cases.passive.iter().map(|r| fig(r, m)), digits)
            },
            format_args!("{} – {}", pa.0, pa.1)
        );
        for sig in &cases.signals {
            let _ = write!(
                s,
                "<td>{}</td>",
                range(
                    cases
                        .passive
                        .iter()
                        .filter_map(|p| cases.active_of(p.speed_kmh, sig))
                        .map(|r| fig(r, m)),
                    digits
                )
            );
        }
        let _ = write!(s, "<td class=\"paper\">{}</td>", esc(pimp));
        for sig in &cases.signals {
            let text = if i == 4 {
                let fmax = cfg.actuator.max_force_n;
                let util: Vec<f64> = cases
                    .passive
                    .iter()
                    .filter_map(|p| cases.active_of(p.speed_kmh, sig))
                    .map(|r| fig(r, m) / fmax * 100.0)
                    .collect();
                let mean = util.iter().sum::<f64>() / util.len().max(1) as f64;
                format!("avg. {}% of limit", cell(mean, 0))
            } else {
                format!(
                    "{}%",
                    range(
                        cases.passive.iter().filter_map(|p| {
                            cases
                                .active_of(p.speed_kmh, sig)
                                .map(|a| (1.0 - fig(a, m) / fig(p, m)) * 100.0)
                        }),
                        1
                    )
                )
            };
            let _ = write!(s, "<td>{text}</td>");
        }
        s.push_str("</tr>");
    }
}
