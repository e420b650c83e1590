//! The names a criterion may read, per step kind, and how a name finds its value in the
//! step's JSON report.
//!
//! A `run` step (and a stimulus step, which runs like one) reports the JSON of
//! `rt-runner run --json` plus `process.peak_rss_kib`. A name is a dotted path into it
//! (`timing.overruns`, `counters.tx_failed`, `metrics.peak_force_n.0`), with three
//! conveniences: a ride metric may be named bare (`rms_acc_mps2` is
//! `metrics.rms_acc_mps2`, as the issue writes it); `passive.<metric>` is the same
//! figure of the step's passive baseline (`control.passive_baseline`, which `run`
//! computes offline over the same road and horizon); and a `_ns` figure may be read in
//! µs or ms (`timing.latency.p99_us` is `timing.latency.p99_ns / 1000`).
//!
//! The lists are held to a real step's report both ways (`rt-runner/tests/test_plan.rs`,
//! the shipped paper plan), so they cannot drift from what `run` reports.

use super::criteria::Value;
use super::model::StepKind;

/// Ride metrics that are one number (or a boolean, or null).
const METRIC_SCALARS: &[&str] = &[
    "samples",
    "rms_acc_mps2",
    "peak_acc_mps2",
    "peak_disp_m",
    "rms_pitch_rad",
    "peak_pitch_rad",
    "settling_s",
    "wheel_lift_off",
    "lift_off_t_s",
];
/// Ride metrics with one value per axle (`.0` front, `.1` rear).
const METRIC_PAIRS: &[&str] = &[
    "peak_wheel_hop_m",
    "peak_force_n",
    "force_utilisation",
    "peak_suspension_deflection_m",
    "rms_suspension_deflection_m",
    "peak_dynamic_tyre_force_n",
    "min_total_tyre_force_n",
    "rms_dynamic_tyre_force_n",
    "unloaded_s",
];
/// The frequency-weighted metrics (ISO 2631-1) and their figures.
const METRIC_WEIGHTED: &[&str] = &["wk_body_acc", "we_pitch_acc"];
const WEIGHTED_FIGURES: &[&str] = &["rms", "vdv", "mtvv", "crest_factor"];
const COUNTERS: &[&str] = &[
    "connect_cycles",
    "controller_invalid",
    "controller_missed",
    "feedback_invalid",
    "feedback_missing",
    "force_clipped",
    "non_finite",
    "slew_limited",
    "trips_indicated",
    "tx_failed",
];
const TIMING_SCALARS: &[&str] = &[
    "cycles",
    "last_latency_ns",
    "max_consecutive_overruns",
    "missed_cycles",
    "most_negative_latency_ns",
    "negative_latency_count",
    "overruns",
];
const TIMING_HISTOGRAMS: &[&str] = &["exec", "latency", "period"];
const HISTOGRAM_FIGURES: &[&str] = &[
    "count", "min_ns", "mean_ns", "p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns",
];
const TIMING_GUARD: &[&str] = &[
    "fault",
    "fault_cycle",
    "time_slip_ms",
    "max_time_slip_ms",
    "worst_overrun_ratio",
];
/// The top level of a run report the plan reads whole.
const RUN_TOP: &[&str] = &["end_reason", "fault", "cycles", "period_ns", "trips"];
/// Parts of sections the plan does not list whole.
const RUN_PARTIAL: &[&str] = &[
    "log.dropped",
    "scheduling.realtime",
    "scheduling.requested",
    "scheduling.obtained",
    "process.peak_rss_kib",
];
/// The sections of a run report whose every leaf is a known name (the test holds the
/// lists to them both ways); the rest are read only where [`RUN_PARTIAL`] says.
pub const RUN_WHOLE_SECTIONS: &[&str] = &["metrics", "counters", "timing", "timing_guard"];

/// The figures of one `latency` path (`protocol`, `raw`); held to `LatencyStats` by a
/// test in `cmd/test_plan.rs`.
pub const LATENCY_PATH_FIGURES: &[&str] = &[
    "count", "lost", "min_us", "p50_us", "p99_us", "p999_us", "max_us", "mean_us",
];
const LATENCY_TOP: &[&str] = &[
    "ratio_p99",
    "ratio_p50",
    "max_ratio",
    "frames",
    "pass",
    "verdict",
];
/// The `stimulus` block of a stimulus step's report (`rt-runner/src/stimulus`): what was
/// commanded, and for a sine what was delivered per corner (`.0` front, `.1` rear; null
/// for a corner the stimulus does not drive).
const STIMULUS_SCALARS: &[&str] = &[
    "stimulus.kind",
    "stimulus.corners",
    "stimulus.amplitude_n",
    "stimulus.fade_s",
    "stimulus.total_cycles",
    "stimulus.cycles_played",
];
const STIMULUS_PAIRS: &[&str] = &["stimulus.frequency_hz"];
const SINE_DELIVERED_PAIRS: &[&str] = &[
    "stimulus.delivered.amplitude_n",
    "stimulus.delivered.phase_lag_deg",
    "stimulus.delivered.gain",
];
const SINE_DELIVERED_SCALARS: &[&str] = &[
    "stimulus.delivered.periods_measured",
    "stimulus.delivered.complete",
];

/// The names of a stimulus step of `kind`: a run's, plus its `stimulus` block.
fn stimulus_names(kind: StepKind) -> Vec<String> {
    let mut out = run_report_names();
    let pair = |p: &&str| [format!("{p}.0"), format!("{p}.1")];
    out.extend(STIMULUS_SCALARS.iter().map(|s| s.to_string()));
    if matches!(kind, StepKind::Sine | StepKind::Sweep) {
        out.extend(STIMULUS_PAIRS.iter().flat_map(pair));
    }
    if kind == StepKind::Sine {
        out.extend(SINE_DELIVERED_PAIRS.iter().flat_map(pair));
        out.extend(SINE_DELIVERED_SCALARS.iter().map(|s| s.to_string()));
    }
    out
}

/// What every verification step reports besides its own figures.
const VERIFY_TOP: &[&str] = &["pass", "verdict", "passed", "failed"];

/// The ride metric names (bare, as under `metrics.` and `passive.`).
fn metric_names() -> Vec<String> {
    let mut out: Vec<String> = METRIC_SCALARS.iter().map(|s| s.to_string()).collect();
    for p in METRIC_PAIRS {
        out.extend([p.to_string(), format!("{p}.0"), format!("{p}.1")]);
    }
    for w in METRIC_WEIGHTED {
        out.extend(WEIGHTED_FIGURES.iter().map(|f| format!("{w}.{f}")));
    }
    out
}

/// Every name of a run report the plan knows, as dotted paths into the JSON (no bare or
/// `passive.` forms, no unit conversions).
pub fn run_report_names() -> Vec<String> {
    let mut out: Vec<String> = RUN_TOP.iter().map(|s| s.to_string()).collect();
    out.extend(metric_names().into_iter().map(|m| format!("metrics.{m}")));
    out.extend(COUNTERS.iter().map(|c| format!("counters.{c}")));
    out.extend(TIMING_SCALARS.iter().map(|t| format!("timing.{t}")));
    for h in TIMING_HISTOGRAMS {
        out.extend(HISTOGRAM_FIGURES.iter().map(|f| format!("timing.{h}.{f}")));
    }
    out.extend(TIMING_GUARD.iter().map(|g| format!("timing_guard.{g}")));
    out.extend(RUN_PARTIAL.iter().map(|s| s.to_string()));
    out
}

/// The dotted report names a step of `kind` has (before the conveniences).
pub fn report_names(kind: StepKind) -> Vec<String> {
    match kind {
        StepKind::Run => run_report_names(),
        StepKind::Dwell | StepKind::Sine | StepKind::Sweep | StepKind::Drive => {
            stimulus_names(kind)
        }
        StepKind::SlewVerify | StepKind::WatchdogVerify => {
            VERIFY_TOP.iter().map(|s| s.to_string()).collect()
        }
        StepKind::Latency => {
            let mut out: Vec<String> = LATENCY_TOP.iter().map(|s| s.to_string()).collect();
            for p in ["protocol", "raw"] {
                out.extend(LATENCY_PATH_FIGURES.iter().map(|f| format!("{p}.{f}")));
            }
            out
        }
        StepKind::Confirm => Vec::new(),
    }
}

/// How a name of a criterion is read from the report.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    /// The dotted path into the step's report.
    pub path: String,
    /// The report's value is divided by this (1 unless a unit conversion).
    pub divisor: f64,
}

/// Resolves `name` for a step of `kind` (`passive_ok`: the step has a passive baseline,
/// i.e. its law is not passive itself); `Err` lists the close names.
pub fn resolve(kind: StepKind, passive_ok: bool, name: &str) -> Result<Resolved, String> {
    let known = report_names(kind);
    let is_run = !known.is_empty() && known.iter().any(|k| k == "metrics.samples");
    let plain = |p: &str| known.iter().any(|k| k == p);
    let find = |p: &str| -> Option<Resolved> {
        if plain(p) {
            return Some(Resolved {
                path: p.to_string(),
                divisor: 1.0,
            });
        }
        // A `_ns` figure read in µs or ms.
        for (suffix, divisor) in [("_us", 1e3), ("_ms", 1e6)] {
            if let Some(stem) = p.strip_suffix(suffix) {
                let ns = format!("{stem}_ns");
                if plain(&ns) {
                    return Some(Resolved { path: ns, divisor });
                }
            }
        }
        None
    };
    if let Some(r) = find(name) {
        return Ok(r);
    }
    if is_run {
        if let Some(m) = name.strip_prefix("passive.") {
            let m = m.strip_prefix("metrics.").unwrap_or(m);
            if metric_names().iter().any(|k| k == m) {
                if !passive_ok {
                    return Err(format!(
                        "`{name}`: this step runs the passive law itself, so it has no passive baseline (`control.passive_baseline` is null); compare with a number"
                    ));
                }
                return Ok(Resolved {
                    path: format!("control.passive_baseline.{m}"),
                    divisor: 1.0,
                });
            }
        } else if let Some(r) = find(&format!("metrics.{name}")) {
            return Ok(r);
        }
    }
    let mut all = known.clone();
    if is_run {
        all.extend(metric_names());
        if passive_ok {
            all.extend(metric_names().into_iter().map(|m| format!("passive.{m}")));
        }
    }
    Err(unknown(kind, name, &all))
}

fn unknown(kind: StepKind, name: &str, all: &[String]) -> String {
    if all.is_empty() {
        return format!(
            "`{name}`: a `{}` step reports nothing a criterion could read",
            kind.as_str()
        );
    }
    let last = name.rsplit('.').next().unwrap_or(name);
    let mut close: Vec<(usize, &String)> = all
        .iter()
        .map(|k| {
            let k_last = k.rsplit('.').next().unwrap_or(k);
            // The same figure in another section, a prefix of it, or a few typos.
            let d = if k_last == last {
                0
            } else if last.len() >= 3 && k_last.starts_with(last) {
                1
            } else {
                edit_distance(name, k).min(edit_distance(last, k_last) + 2)
            };
            (d, k)
        })
        .filter(|(d, _)| *d <= 3)
        .collect();
    close.sort();
    close.truncate(5);
    let hint = if close.is_empty() {
        format!(
            "the names of a `{}` step are e.g. {}",
            kind.as_str(),
            all.iter()
                .take(6)
                .map(|k| format!("`{k}`"))
                .collect::<Vec<_>>()
                .join(", ")
        )
    } else {
        format!(
            "close names: {}",
            close
                .iter()
                .map(|(_, k)| format!("`{k}`"))
                .collect::<Vec<_>>()
                .join(", ")
        )
    };
    format!(
        "unknown name `{name}` for a `{}` step; {hint} (docs/test-plans.md lists them)",
        kind.as_str()
    )
}

/// Levenshtein distance, by characters.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != *cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

/// The value at `r` in `report`.
pub fn lookup(report: &serde_json::Value, r: &Resolved) -> Result<Value, String> {
    let mut v = report;
    for part in r.path.split('.') {
        v = match v {
            serde_json::Value::Object(m) => m.get(part),
            serde_json::Value::Array(a) => part.parse::<usize>().ok().and_then(|i| a.get(i)),
            _ => None,
        }
        .ok_or_else(|| format!("`{}` is not in the step's report", r.path))?;
    }
    Ok(match v {
        serde_json::Value::Number(n) => Value::Num(n.as_f64().unwrap_or(f64::NAN) / r.divisor),
        serde_json::Value::String(s) => Value::Str(s.clone()),
        serde_json::Value::Bool(b) => Value::Bool(*b),
        serde_json::Value::Array(a) => Value::List(a.len()),
        serde_json::Value::Null => Value::Null,
        serde_json::Value::Object(_) => {
            return Err(format!(
                "`{}` is a section, not a figure: name one of its keys",
                r.path
            ))
        }
    })
}

/// Every leaf of `v` as a dotted path: objects recurse, a list of numbers gives its
/// own name and one per element, any other list (`trips`) its name.
pub fn leaves(v: &serde_json::Value, prefix: &str, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaves(x, &p, out);
            }
        }
        serde_json::Value::Array(a) if !a.is_empty() && a.iter().all(|x| x.is_number()) => {
            out.push(prefix.to_string());
            out.extend((0..a.len()).map(|i| format!("{prefix}.{i}")));
        }
        _ => out.push(prefix.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conveniences_resolve_to_report_paths() {
        let r = |n| resolve(StepKind::Run, true, n);
        assert_eq!(r("rms_acc_mps2").unwrap().path, "metrics.rms_acc_mps2");
        assert_eq!(
            r("passive.rms_acc_mps2").unwrap().path,
            "control.passive_baseline.rms_acc_mps2"
        );
        let us = r("timing.latency.p99_us").unwrap();
        assert_eq!(
            (us.path.as_str(), us.divisor),
            ("timing.latency.p99_ns", 1e3)
        );
        assert_eq!(
            r("metrics.peak_force_n.1").unwrap().path,
            "metrics.peak_force_n.1"
        );
        assert!(resolve(StepKind::Run, false, "passive.rms_acc_mps2")
            .unwrap_err()
            .contains("no passive baseline"));
    }

    #[test]
    fn an_unknown_name_lists_close_ones() {
        let e = resolve(StepKind::Run, true, "counters.overruns").unwrap_err();
        assert!(e.contains("unknown name `counters.overruns`"), "{e}");
        assert!(e.contains("`timing.overruns`"), "{e}");
        let e = resolve(StepKind::Run, true, "rms_acc_mps").unwrap_err();
        assert!(e.contains("`rms_acc_mps2`"), "{e}");
        let e = resolve(StepKind::SlewVerify, true, "verdikt").unwrap_err();
        assert!(e.contains("`verdict`"), "{e}");
        assert!(resolve(StepKind::SlewVerify, true, "rms_acc_mps2").is_err());
    }

    #[test]
    fn lookup_reads_paths_lists_and_units() {
        let report = serde_json::json!({
            "timing": {"latency": {"p99_ns": 45_000}},
            "metrics": {"peak_force_n": [10.0, 20.0]},
            "trips": [],
        });
        let get = |p: &str, d| {
            lookup(
                &report,
                &Resolved {
                    path: p.into(),
                    divisor: d,
                },
            )
        };
        assert_eq!(get("timing.latency.p99_ns", 1e3), Ok(Value::Num(45.0)));
        assert_eq!(get("metrics.peak_force_n.1", 1.0), Ok(Value::Num(20.0)));
        assert_eq!(get("trips", 1.0), Ok(Value::List(0)));
        assert!(get("timing", 1.0).unwrap_err().contains("a section"));
        assert!(get("timing.nope", 1.0).is_err());
    }
}
