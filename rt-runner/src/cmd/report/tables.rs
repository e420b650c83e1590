//! The report's HTML tables and text: the run header, the ride metrics with the passive
//! baseline, the link statistics, the delta table of an `--against` pair.

use std::fmt::Write as _;
use std::path::Path;

use serde_json::Value;

use super::{Limits, Run, RunLog};
use crate::plot::esc;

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

/// The passive baseline of the run's road, vehicle and horizon, computed offline from the
/// config attachment exactly as `run` computes the one it prints
/// ([`crate::report::ControlSummary::of`]). The horizon is the run's metric sample count
/// from `/summary` (or, in a truncated log, the recovered cycles) times the period.
pub(super) fn passive_baseline(log: &RunLog, lim: &Limits) -> Result<Value, BaselineError> {
    let cfg = lim.config.as_ref().ok_or(BaselineError::NoConfig)?;
    let setup = match &lim.setup {
        Some(s) => s.clone(),
        None => cfg.model_setup().map_err(BaselineError::Model)?,
    };
    if setup.law_name() == "passive" {
        return Err(BaselineError::PassiveRun);
    }
    let horizon_s = metric_samples(log) as f64 * cfg.dt_s();
    let control = crate::report::ControlSummary::of(&setup, horizon_s, cfg.road.speed_kmh);
    let m = control.passive.ok_or(BaselineError::NoBaseline)?;
    serde_json::to_value(m).map_err(BaselineError::Json)
}

/// The samples the run's metrics cover: `/summary`'s count, or in a truncated log the
/// recovered cycles.
pub(super) fn metric_samples(log: &RunLog) -> u64 {
    log.summary
        .as_ref()
        .and_then(|s| s.pointer("/run/metrics/samples"))
        .and_then(Value::as_u64)
        .unwrap_or(log.cycles() as u64)
}

/// The `/summary` metrics as a table, each cell carrying its key and full value, with the
/// passive baseline's value of the same key next to it (`data-baseline-key`).
pub(super) fn metrics_table(
    summary: Option<&Value>,
    baseline: &Result<Value, BaselineError>,
) -> String {
    let Some(m) = summary
        .and_then(|s| s.get("run"))
        .and_then(|r| r.get("metrics"))
        .and_then(Value::as_object)
    else {
        return "<p>No <code>/summary</code> (the run did not finish writing its log): the metrics are not in the file.</p>".into();
    };
    let mut s = String::new();
    match baseline {
        Ok(_) => s.push_str("<p>Passive baseline: the same road, vehicle and horizon with the actuators off, computed offline from the vehicle and road named in the header's limits row (as <code>run</code> prints it).</p>"),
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
pub(super) fn link_table(log: &RunLog) -> String {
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

pub(super) fn delta_table(a: &Run<'_>, b: &Run<'_>) -> String {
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
        (Some(_), _) => super::load::truncation_warning(log).unwrap_or_default(),
    }
}

pub(super) fn header(log: &RunLog, path: &Path, lim: &Limits) -> String {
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
