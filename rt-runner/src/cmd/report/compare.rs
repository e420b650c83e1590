//! `report --against`: which of the keys that make two runs comparable (road, vehicle,
//! horizon) differ. A delta table between a 60 km/h ISO road and a 40 km/h pothole means
//! nothing, so every differing key is listed at the top of the report, on stdout and in
//! `report.json`.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde_json::{json, Value};

use super::RunLog;
use crate::plot::esc;
use crate::report::embed::RESOLVED_ATTACHMENT_NAME;

/// One key whose value differs between the two runs (`None`: the run does not have it).
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// Dotted key, e.g. `road.speed_kmh`, `vehicle.sprung_mass_kg`, `horizon_s`.
    pub key: String,
    /// This run's value.
    pub this: Option<String>,
    /// The `--against` run's value.
    pub against: Option<String>,
}

/// The keys that decide whether two runs compare: every `road.*` and `vehicle.*` key of
/// the config the run used (the embedded `resolved.toml`, else `config.toml`),
/// `run.period_us`, and the horizon the metrics cover.
fn keys(log: &RunLog) -> BTreeMap<String, String> {
    let text = log
        .attachments
        .get(RESOLVED_ATTACHMENT_NAME)
        .and_then(|r| std::str::from_utf8(r).ok())
        .or(log.config.as_deref())
        .unwrap_or("");
    let table: toml::Table = text.parse().unwrap_or_default();
    let mut out = BTreeMap::new();
    for section in ["road", "vehicle"] {
        if let Some(v) = table.get(section) {
            flatten(section, v, &mut out);
        }
    }
    let period_us = table
        .get("run")
        .and_then(|r| r.get("period_us"))
        .and_then(toml::Value::as_integer)
        .unwrap_or(1000);
    out.insert("run.period_us".into(), period_us.to_string());
    let samples = super::tables::metric_samples(log);
    out.insert(
        "horizon_s".into(),
        format!("{:.3}", samples as f64 * period_us as f64 * 1e-6),
    );
    out
}

fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                flatten(&format!("{prefix}.{k}"), v, out);
            }
        }
        toml::Value::String(s) => {
            out.insert(prefix.into(), s.clone());
        }
        other => {
            out.insert(prefix.into(), other.to_string());
        }
    }
}

/// Every comparability key whose value differs between `this` and `against`.
pub fn mismatches(this: &RunLog, against: &RunLog) -> Vec<Mismatch> {
    let (a, b) = (keys(this), keys(against));
    let mut all: Vec<&String> = a.keys().chain(b.keys()).collect();
    all.sort();
    all.dedup();
    all.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| Mismatch {
            key: k.clone(),
            this: a.get(k).cloned(),
            against: b.get(k).cloned(),
        })
        .collect()
}

/// The mismatches as the report's JSON array.
pub fn mismatch_json(m: &[Mismatch]) -> Value {
    Value::Array(
        m.iter()
            .map(|m| json!({ "key": m.key, "this": m.this, "against": m.against }))
            .collect(),
    )
}

/// The closing line of `report --against`: the table is for the eye, the gate is
/// `rt-runner compare`.
pub const GATE_HINT: &str = "report: --against compares by eye; to gate on tolerances (exit 1 on a regression, JUnit) run `rt-runner compare BASE.mcap NEW.mcap --tol bench-configs/compare-tol.toml`\n";

/// One line per mismatch for stdout, or nothing when the runs compare.
pub fn mismatch_text(m: &[Mismatch]) -> String {
    let mut s = String::new();
    if m.is_empty() {
        return s;
    }
    let _ = writeln!(
        s,
        "warning: --against: the runs differ in {} key(s) that decide whether they compare; the delta table compares unlike runs:",
        m.len()
    );
    for m in m {
        let _ = writeln!(
            s,
            "  {}: {} (this) vs {} (against)",
            m.key,
            m.this.as_deref().unwrap_or("absent"),
            m.against.as_deref().unwrap_or("absent")
        );
    }
    s
}

/// The mismatch warning at the top of the HTML report (nothing when the runs compare).
pub fn mismatch_html(m: &[Mismatch]) -> String {
    if m.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        r#"<div id="mismatch" style="border:2px solid #c00;padding:.4em"><p><b>Warning: the --against run differs in road, vehicle or horizon; its deltas compare unlike runs.</b></p><table><tr><th>key</th><th>this run</th><th>against</th></tr>"#,
    );
    for m in m {
        let _ = write!(
            s,
            r#"<tr><th>{}</th><td data-mismatch-key="{}">{}</td><td>{}</td></tr>"#,
            esc(&m.key),
            esc(&m.key),
            esc(m.this.as_deref().unwrap_or("absent")),
            esc(m.against.as_deref().unwrap_or("absent"))
        );
    }
    s.push_str("</table></div>");
    s
}
