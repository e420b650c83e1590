//! `rt-runner compare BASE NEW --tol TOL.toml [--junit FILE] [--json]`: a regression
//! gate between two results (docs/stimulus.md, "compare").
//!
//! BASE and NEW are each a run's `--json` output, a run's MCAP log (its `/summary`, the
//! same object), a test plan's `plan.json`, or a study's output directory (its
//! `summary.json`); any JSON is read generically: every numeric leaf (a boolean as 0 or 1)
//! becomes a dotted path, array elements by index, or by their `name` when every element
//! of the array is an object with one (a plan's steps: `steps.NAME.…`).
//!
//! TOL.toml gives tolerances per metric path, first match wins, `*` one path segment (or
//! part of one), `**` any number of segments:
//! ```toml
//! [[metric]]
//! path = "metrics.rms_acc_mps2"
//! rel = 0.05            # |Δ| ≤ 5% of BASE …
//! abs = 0.01            # … or ≤ 0.01: within tolerance (the larger bound wins)
//! worse = "higher"      # higher | lower | either (default)
//! [default]             # optional: a tolerance for every metric no rule names
//! rel = 0.10
//! ```
//! A metric without a tolerance is listed when it moved but does not gate; `ignore = true`
//! drops a path from the table. Exit 1 on a regression (a gated metric worse than its
//! tolerance, or missing from NEW), 0 otherwise, 2 on bad input naming the file and key.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::Args;
use serde::Deserialize;
use serde_json::{json, Value};

use super::report::{load, MAX_LOG_BYTES};
use crate::config::{read_input_bytes, read_input_file, MAX_TOML_BYTES};
use crate::output::{self, Inputs};
use crate::process::{self, CmdError, CmdResult, Exit};

/// `rt-runner compare` arguments.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// The baseline: a run's `--json` output, its MCAP log, a plan.json, or a study's
    /// output directory.
    pub base: PathBuf,
    /// The result to check against BASE, of any of the same kinds.
    pub new: PathBuf,
    /// Tolerances per metric path (e.g. bench-configs/compare-tol.toml).
    #[arg(long, value_name = "TOL.toml")]
    pub tol: PathBuf,
    /// Write one JUnit test case per gated metric (a failure per regression).
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Which direction of change is a regression.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Worse {
    /// An increase beyond the tolerance.
    Higher,
    /// A decrease beyond the tolerance.
    Lower,
    /// Any change beyond the tolerance.
    #[default]
    Either,
}

impl Worse {
    fn as_str(self) -> &'static str {
        match self {
            Worse::Higher => "higher",
            Worse::Lower => "lower",
            Worse::Either => "either",
        }
    }
}

/// A tolerance: `[default]`, or one `[[metric]]` with its `path`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rule {
    /// Glob of the metric paths it applies to (not in `[default]`).
    #[serde(default)]
    pub path: String,
    /// Relative tolerance, a fraction of |BASE|.
    pub rel: Option<f64>,
    /// Absolute tolerance, in the metric's unit.
    pub abs: Option<f64>,
    /// Which direction is worse.
    #[serde(default)]
    pub worse: Worse,
    /// Leave the matching metrics out of the table.
    #[serde(default)]
    pub ignore: bool,
}

/// A TOL.toml file.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// The tolerance of every metric no `[[metric]]` matches (none: they do not gate).
    pub default: Option<Rule>,
    /// Per-path rules, first match wins.
    #[serde(default)]
    pub metric: Vec<Rule>,
}

impl Tolerances {
    /// Parses and checks a TOL.toml text; errors name `file` and the key.
    pub fn from_toml(text: &str, file: &Path) -> Result<Self, CmdError> {
        let bad =
            |key: &str, msg: &str| CmdError::refused(format!("{}: `{key}` {msg}", file.display()));
        let t: Tolerances = toml::from_str(text).map_err(|e| {
            CmdError::refused(format!(
                "{}: {}",
                file.display(),
                e.to_string().trim().replace('\n', " | ")
            ))
        })?;
        let named = t
            .metric
            .iter()
            .enumerate()
            .map(|(i, r)| (format!("metric[{i}]"), r));
        for (key, r) in named.chain(t.default.iter().map(|r| ("default".to_string(), r))) {
            for (k, v) in [("rel", r.rel), ("abs", r.abs)] {
                if let Some(v) = v {
                    if !(v.is_finite() && v >= 0.0) {
                        return Err(bad(
                            &format!("{key}.{k}"),
                            &format!("= {v}: expected a finite number ≥ 0"),
                        ));
                    }
                }
            }
            if !r.ignore && r.rel.is_none() && r.abs.is_none() {
                return Err(bad(
                    &key,
                    "has neither `rel` nor `abs`: expected at least one (or `ignore = true`)",
                ));
            }
        }
        for (i, r) in t.metric.iter().enumerate() {
            if r.path.is_empty() {
                return Err(bad(&format!("metric[{i}].path"), "is missing: expected a metric path such as \"metrics.rms_acc_mps2\" (globs: *, **)"));
            }
        }
        if t.default.as_ref().is_some_and(|d| !d.path.is_empty()) {
            return Err(bad(
                "default.path",
                "is not allowed: [default] applies to every metric no [[metric]] names",
            ));
        }
        Ok(t)
    }

    /// The rule for `path`: the first `[[metric]]` whose glob matches, else `[default]`.
    pub fn rule_for(&self, path: &str) -> Option<&Rule> {
        self.metric
            .iter()
            .find(|r| glob_match(&r.path, path))
            .or(self.default.as_ref())
    }
}

/// Whether a dotted `path` matches `pattern`: segments compared one by one, `**` any
/// number of segments, `*` inside a segment any characters.
pub fn glob_match(pattern: &str, path: &str) -> bool {
    fn segs(p: &[&str], s: &[&str]) -> bool {
        match (p.first(), s.first()) {
            (None, None) => true,
            (Some(&"**"), _) => segs(&p[1..], s) || (!s.is_empty() && segs(p, &s[1..])),
            (Some(a), Some(b)) => seg(a.as_bytes(), b.as_bytes()) && segs(&p[1..], &s[1..]),
            _ => false,
        }
    }
    fn seg(p: &[u8], s: &[u8]) -> bool {
        match (p.first(), s.first()) {
            (None, None) => true,
            (Some(b'*'), _) => seg(&p[1..], s) || (!s.is_empty() && seg(p, &s[1..])),
            (Some(a), Some(b)) => a == b && seg(&p[1..], &s[1..]),
            _ => false,
        }
    }
    let p: Vec<&str> = pattern.split('.').collect();
    let s: Vec<&str> = path.split('.').collect();
    segs(&p, &s)
}

/// Every numeric leaf of `v` under `prefix` (see the [module docs](self)).
pub fn flatten(prefix: &str, v: &Value, out: &mut BTreeMap<String, f64>) {
    let join = |k: &str| {
        if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        }
    };
    match v {
        Value::Number(n) => {
            if let Some(x) = n.as_f64() {
                out.insert(prefix.to_string(), x);
            }
        }
        Value::Bool(b) => {
            out.insert(prefix.to_string(), f64::from(u8::from(*b)));
        }
        Value::Object(m) => {
            for (k, v) in m {
                flatten(&join(k), v, out);
            }
        }
        Value::Array(a) => {
            let names: Option<Vec<&str>> = a.iter().map(|e| e.get("name")?.as_str()).collect();
            let unique = names.as_ref().is_some_and(|n| {
                let mut s = n.clone();
                s.sort_unstable();
                s.dedup();
                s.len() == n.len() && !n.is_empty()
            });
            for (i, e) in a.iter().enumerate() {
                let key = match (&names, unique) {
                    (Some(n), true) => n[i].to_string(),
                    _ => i.to_string(),
                };
                flatten(&join(&key), e, out);
            }
        }
        Value::String(_) | Value::Null => {}
    }
}

/// Largest JSON result read, bytes: 256 MiB.
const MAX_JSON_BYTES: u64 = 256 << 20;

/// The metrics of one input (`role` is `BASE` or `NEW`); every refusal names the file.
pub fn read_metrics(path: &Path, role: &str) -> Result<BTreeMap<String, f64>, CmdError> {
    let file = if path.is_dir() {
        let s = path.join("summary.json");
        if !s.is_file() {
            return Err(CmdError::refused(format!(
                "{role} {}: a directory without summary.json: expected a run's --json output, its MCAP log, a plan.json or a study's output directory",
                path.display()
            )));
        }
        s
    } else {
        path.to_path_buf()
    };
    let bytes = read_input_bytes(&file, MAX_LOG_BYTES, role)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let value = if bytes.starts_with(b"\x89MCAP") {
        let log = load(&file, role)?;
        match log.summary.as_ref().map(|s| &s["run"]) {
            Some(v) if v.is_object() => v.clone(),
            _ => {
                return Err(CmdError::refused(format!(
                    "{role} {}: the log has no run summary (the run did not finish it): expected a finished run's log",
                    file.display()
                )))
            }
        }
    } else {
        if bytes.len() as u64 > MAX_JSON_BYTES {
            return Err(CmdError::refused(format!(
                "{role} {}: {} bytes: expected a JSON result of at most {} MiB",
                file.display(),
                bytes.len(),
                MAX_JSON_BYTES >> 20
            )));
        }
        serde_json::from_slice(&bytes).map_err(|e| {
            CmdError::refused(format!(
                "{role} {}: neither an MCAP log nor JSON ({e}): expected a run's --json output, its MCAP log, a plan.json or a study's output directory",
                file.display()
            ))
        })?
    };
    let mut out = BTreeMap::new();
    flatten("", &value, &mut out);
    if out.is_empty() {
        return Err(CmdError::refused(format!(
            "{role} {}: no numeric value in it",
            file.display()
        )));
    }
    Ok(out)
}

/// What happened to one metric.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Status {
    /// Gated, and worse than its tolerance (or missing from NEW).
    Regressed,
    /// Gated, and better than its tolerance.
    Improved,
    /// Gated, moved within its tolerance.
    Within,
    /// Moved, no tolerance.
    Ungated,
    /// Only in NEW.
    Added,
    /// Only in BASE, not gated.
    Removed,
    /// Equal.
    Same,
}

impl Status {
    fn as_str(self) -> &'static str {
        match self {
            Status::Regressed => "REGRESSED",
            Status::Improved => "improved",
            Status::Within => "within",
            Status::Ungated => "ungated",
            Status::Added => "added",
            Status::Removed => "removed",
            Status::Same => "same",
        }
    }
}

/// One metric of the comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Dotted path.
    pub path: String,
    /// BASE's value.
    pub base: Option<f64>,
    /// NEW's value.
    pub new: Option<f64>,
    /// The tolerance (|Δ| allowed) and direction, when gated.
    pub tol: Option<(f64, Worse)>,
    /// The verdict.
    pub status: Status,
}

/// Compares every metric of `base` and `new` under `tol`.
pub fn compare(
    base: &BTreeMap<String, f64>,
    new: &BTreeMap<String, f64>,
    tol: &Tolerances,
) -> Vec<Row> {
    let mut paths: Vec<&String> = base.keys().chain(new.keys()).collect();
    paths.sort();
    paths.dedup();
    let mut rows = Vec::new();
    for path in paths {
        let rule = tol.rule_for(path);
        if rule.is_some_and(|r| r.ignore) {
            continue;
        }
        let (b, n) = (base.get(path).copied(), new.get(path).copied());
        let gate = rule.map(|r| {
            let allowed = r
                .abs
                .unwrap_or(0.0)
                .max(r.rel.unwrap_or(0.0) * b.unwrap_or(0.0).abs());
            (allowed, r.worse)
        });
        let status = match (b, n, gate) {
            (Some(_), None, Some(_)) => Status::Regressed,
            (Some(_), None, None) => Status::Removed,
            (None, _, _) => Status::Added,
            (Some(b), Some(n), _) if b == n || (b.is_nan() && n.is_nan()) => Status::Same,
            (Some(_), Some(_), None) => Status::Ungated,
            (Some(b), Some(n), Some((allowed, worse))) => {
                let d = n - b;
                let (up, down) = (d > allowed, d < -allowed);
                match worse {
                    _ if !d.is_finite() => Status::Regressed,
                    Worse::Higher if up => Status::Regressed,
                    Worse::Lower if down => Status::Regressed,
                    Worse::Either if up || down => Status::Regressed,
                    Worse::Higher if down => Status::Improved,
                    Worse::Lower if up => Status::Improved,
                    _ => Status::Within,
                }
            }
        };
        rows.push(Row {
            path: path.clone(),
            base: b,
            new: n,
            tol: gate,
            status,
        });
    }
    rows
}

fn num(v: Option<f64>) -> String {
    v.map_or("—".into(), |x| format!("{x:.6}"))
}

/// "Δ (Δ%)" of a row, or empty.
fn delta(r: &Row) -> String {
    match (r.base, r.new) {
        (Some(b), Some(n)) if b != 0.0 => {
            format!("{:+.6} ({:+.2}%)", n - b, (n - b) / b.abs() * 100.0)
        }
        (Some(b), Some(n)) => format!("{:+.6}", n - b),
        _ => String::new(),
    }
}

fn tol_text(r: &Row) -> String {
    match r.tol {
        Some((t, w)) => format!("±{t:.6} worse={}", w.as_str()),
        None => "—".into(),
    }
}

/// The table of the metrics that moved (regressions first) and the closing line.
pub fn table(rows: &[Row]) -> String {
    let mut moved: Vec<&Row> = rows.iter().filter(|r| r.status != Status::Same).collect();
    moved.sort_by(|a, b| a.status.cmp(&b.status).then(a.path.cmp(&b.path)));
    let width = moved.iter().map(|r| r.path.len()).max().unwrap_or(6).max(6);
    let mut s = String::new();
    if !moved.is_empty() {
        let _ = writeln!(
            s,
            "{:<9}  {:<width$}  {:>14}  {:>14}  {:<26}  tolerance",
            "status", "metric", "base", "new", "Δ (Δ%)"
        );
    }
    for r in &moved {
        let _ = writeln!(
            s,
            "{:<9}  {:<width$}  {:>14}  {:>14}  {:<26}  {}",
            r.status.as_str(),
            r.path,
            num(r.base),
            num(r.new),
            delta(r),
            tol_text(r)
        );
    }
    let regressed = rows
        .iter()
        .filter(|r| r.status == Status::Regressed)
        .count();
    let gated = rows.iter().filter(|r| r.tol.is_some()).count();
    let _ = writeln!(
        s,
        "compare: {} metrics, {} moved, {gated} gated, {regressed} regressed: {}",
        rows.len(),
        moved.len(),
        if regressed == 0 { "PASS" } else { "FAIL" }
    );
    s
}

/// JUnit XML: one test case per gated metric, a failure per regression naming it.
pub fn junit(rows: &[Row], base: &Path, new: &Path) -> String {
    use super::verdict::xml_escape as esc;
    let gated: Vec<&Row> = rows.iter().filter(|r| r.tol.is_some()).collect();
    let failures = gated
        .iter()
        .filter(|r| r.status == Status::Regressed)
        .count();
    let mut x = String::new();
    let _ = writeln!(x, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        x,
        r#"<testsuites name="rt-runner compare" tests="{}" failures="{failures}" errors="0" time="0">"#,
        gated.len()
    );
    let _ = writeln!(
        x,
        r#"  <testsuite name="compare" tests="{}" failures="{failures}" errors="0" skipped="0" time="0">"#,
        gated.len()
    );
    for r in gated {
        let _ = write!(
            x,
            r#"    <testcase classname="compare" name="{}" time="0">"#,
            esc(&r.path)
        );
        if r.status == Status::Regressed {
            let msg = format!(
                "{}: {} → {} {}, tolerance {}",
                r.path,
                num(r.base),
                num(r.new),
                delta(r),
                tol_text(r)
            );
            let _ = writeln!(x);
            let _ = writeln!(
                x,
                r#"      <failure message="{}" type="Regression">{} against {}</failure>"#,
                esc(&msg),
                esc(&new.display().to_string()),
                esc(&base.display().to_string())
            );
            let _ = writeln!(x, "    </testcase>");
        } else {
            let _ = writeln!(x, "</testcase>");
        }
    }
    let _ = writeln!(x, "  </testsuite>");
    let _ = writeln!(x, "</testsuites>");
    x
}

fn rows_json(rows: &[Row]) -> Value {
    let moved: Vec<Value> = rows
        .iter()
        .filter(|r| r.status != Status::Same)
        .map(|r| {
            json!({
                "metric": r.path,
                "base": r.base,
                "new": r.new,
                "status": r.status.as_str(),
                "tolerance": r.tol.map(|t| t.0),
                "worse": r.tol.map(|t| t.1.as_str()),
            })
        })
        .collect();
    json!(moved)
}

/// `rt-runner compare`.
pub fn main(args: &CompareArgs) -> CmdResult {
    let text = read_input_file(&args.tol, MAX_TOML_BYTES, "tolerance file")
        .map_err(|e| CmdError::refused(format!("--tol: {e}")))?;
    let tol = Tolerances::from_toml(&text, &args.tol)?;
    if let Some(j) = &args.junit {
        let mut inputs = Inputs::new();
        inputs
            .add("BASE", &args.base)
            .add("NEW", &args.new)
            .add("the `--tol` file", &args.tol);
        inputs.check_file("`--junit`", j)?;
    }
    let base = read_metrics(&args.base, "BASE")?;
    let new = read_metrics(&args.new, "NEW")?;
    let rows = compare(&base, &new, &tol);
    let pass = rows.iter().all(|r| r.status != Status::Regressed);
    if let Some(j) = &args.junit {
        output::write_file(j, junit(&rows, &args.base, &args.new))?;
    }
    let out = if args.json {
        format!(
            "{}\n",
            json!({
                "base": args.base.display().to_string(),
                "new": args.new.display().to_string(),
                "tol": args.tol.display().to_string(),
                "pass": pass,
                "metrics": rows.len(),
                "regressed": rows.iter().filter(|r| r.status == Status::Regressed).count(),
                "moved": rows_json(&rows),
            })
        )
    } else {
        table(&rows)
    };
    process::emit(&out, if pass { Exit::Completed } else { Exit::Fault })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tol(text: &str) -> Tolerances {
        Tolerances::from_toml(text, Path::new("t.toml")).unwrap()
    }

    #[test]
    fn globs_match_by_segment() {
        assert!(glob_match("metrics.rms_acc_mps2", "metrics.rms_acc_mps2"));
        assert!(glob_match(
            "steps.*.rms_acc_mps2",
            "steps.pothole.rms_acc_mps2"
        ));
        assert!(!glob_match(
            "steps.*.rms_acc_mps2",
            "steps.a.b.rms_acc_mps2"
        ));
        assert!(glob_match(
            "steps.**.rms_acc_mps2",
            "steps.a.b.rms_acc_mps2"
        ));
        assert!(glob_match("timing.*.p9*_ns", "timing.latency.p99_ns"));
        assert!(!glob_match("timing.*.p9*_ns", "timing.latency.max_ns"));
        assert!(glob_match("**", "a.b"));
    }

    #[test]
    fn plan_steps_flatten_by_name_and_arrays_by_index() {
        let v = json!({"steps": [{"name": "a", "x": 1.0}, {"name": "b", "x": 2, "ok": true}],
                       "m": [3.0, 4.0], "s": "text", "n": null});
        let mut out = BTreeMap::new();
        flatten("", &v, &mut out);
        let keys: Vec<&str> = out.keys().map(String::as_str).collect();
        assert_eq!(keys, ["m.0", "m.1", "steps.a.x", "steps.b.ok", "steps.b.x"]);
        assert_eq!(out["steps.b.ok"], 1.0);
    }

    #[test]
    fn tolerances_gate_in_their_direction() {
        let t = tol(r#"
[[metric]]
path = "a"
rel = 0.1
worse = "higher"
[[metric]]
path = "b"
abs = 1.0
worse = "lower"
[[metric]]
path = "c"
rel = 0.1
[[metric]]
path = "ig*"
ignore = true
"#);
        let m = |v: &[(&str, f64)]| v.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        let base: BTreeMap<String, f64> = m(&[
            ("a", 10.0),
            ("b", 10.0),
            ("c", 10.0),
            ("d", 1.0),
            ("gone", 1.0),
            ("ignored", 1.0),
        ]);
        let cases = [
            (("a", 10.9), Status::Within),
            (("a", 11.1), Status::Regressed),
            (("a", 8.0), Status::Improved),
            (("b", 8.9), Status::Regressed),
            (("b", 12.0), Status::Improved),
            (("c", 8.9), Status::Regressed),
            (("c", 11.1), Status::Regressed),
            (("c", 10.5), Status::Within),
            (("d", 2.0), Status::Ungated),
        ];
        for ((k, v), want) in cases {
            let mut new: BTreeMap<String, f64> = base.clone();
            new.insert(k.into(), v);
            let rows = compare(&base, &new, &t);
            let r = rows.iter().find(|r| r.path == k).unwrap();
            assert_eq!(r.status, want, "{k} = {v}");
            assert!(rows.iter().all(|r| r.path != "ignored"));
        }
        // A gated metric missing from NEW is a regression; an ungated one is listed.
        let mut new = base.clone();
        new.remove("a");
        new.remove("gone");
        let rows = compare(&base, &new, &t);
        assert_eq!(
            rows.iter().find(|r| r.path == "a").unwrap().status,
            Status::Regressed
        );
        assert_eq!(
            rows.iter().find(|r| r.path == "gone").unwrap().status,
            Status::Removed
        );
        // [default] gates the rest.
        let t = tol("[default]\nabs = 0.5\n");
        let mut new = base.clone();
        new.insert("d".into(), 2.0);
        let rows = compare(&base, &new, &t);
        assert_eq!(
            rows.iter().find(|r| r.path == "d").unwrap().status,
            Status::Regressed
        );
        assert!(junit(&rows, Path::new("b.json"), Path::new("n.json"))
            .contains(r#"<testcase classname="compare" name="d" time="0">"#));
    }

    #[test]
    fn bad_tolerance_files_name_the_key() {
        for (text, key) in [
            ("[[metric]]\npath = \"a\"\nrel = -1\n", "metric[0].rel"),
            ("[[metric]]\npath = \"a\"\n", "metric[0]"),
            ("[[metric]]\nrel = 0.1\n", "metric[0].path"),
            (
                "[[metric]]\npath = \"a\"\nrel = 0.1\nworse = \"up\"\n",
                "worse",
            ),
            ("[default]\nrel = 0.1\nnope = 1\n", "nope"),
        ] {
            let e = Tolerances::from_toml(text, Path::new("t.toml")).unwrap_err();
            assert_eq!(e.exit, Exit::Refused);
            assert!(
                e.msg.contains("t.toml") && e.msg.contains(key),
                "{text}: {}",
                e.msg
            );
        }
    }
}
