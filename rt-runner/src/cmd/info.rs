//! `rt-runner info LOG.mcap [--json]`: what a run log holds, like `mcap info` or
//! `ros2 bag info`: size, duration and times, channels with their message counts, every
//! metadata record (tags included, whatever their keys), attachments, the end reason, the
//! trips and the dropped records. The same reader and refusals as `report` (exit 2 for a
//! file that is not a regular file, not ours, or holds no cycle). A split set (given any
//! member or its base path) is shown as one run, with its members and their cycle ranges.

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;
use serde_json::{json, Value};

use super::report::{
    expected_cycles, load_set, recovery_line, truncation_warning, LoadedRun, RunLog,
};
use crate::process::{self, CmdResult, Exit};

/// `rt-runner info` arguments.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The run's MCAP log (a truncated `.mcap.partial` is read up to its first bad record).
    pub log: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The run's facts as JSON: what `--json` prints and what the text is made from. For a
/// split set, `split` lists its members with their cycle ranges (else it is null) and the
/// figures are the whole run's.
pub fn info_json(path: &std::path::Path, loaded: &LoadedRun) -> Value {
    let log = &loaded.log;
    let run = log.summary.as_ref().map(|s| &s["run"]);
    let (start, end) = log.log_time_ns.unwrap_or((0, 0));
    // Like `mcap info`: first to last message log time (the run's clock, the final ramp
    // included), plus the last cycle's period; the simulated time when there are no
    // message times.
    let duration_s = match log.log_time_ns {
        Some((a, b)) => Some((b - a) as f64 * 1e-9 + log_period_s(log)),
        None => log
            .t
            .first()
            .zip(log.t.last())
            .map(|(a, b)| b - a + log_period_s(log)),
    };
    let channels: Vec<Value> = log
        .channels
        .iter()
        .map(|(topic, schema)| {
            json!({
                "topic": topic,
                "schema": schema,
                "messages": log.counts.get(topic).copied().unwrap_or(0),
            })
        })
        .collect();
    let mut metadata = serde_json::Map::new();
    if log.has_metadata {
        metadata.insert(
            crate::log::mcap::METADATA_NAME.into(),
            json!(log.metadata.clone()),
        );
    }
    for (name, kv) in &log.other_metadata {
        metadata.insert(name.clone(), json!(kv));
    }
    let dropped = log
        .metadata
        .get("dropped")
        .and_then(|d| d.parse::<u64>().ok())
        .or(log.status_dropped);
    json!({
        "path": path.display().to_string(),
        "bytes": log.bytes,
        "complete": log.complete,
        "truncated": truncation_warning(log),
        "recovered": recovery_line(log),
        "library": log.library,
        "profile": log.profile,
        "cycles": log.cycles(),
        "expected_cycles": expected_cycles(log),
        "duration_s": duration_s,
        "start_time_ns": log.log_time_ns.map(|_| start),
        "end_time_ns": log.log_time_ns.map(|_| end),
        "channels": channels,
        "metadata": metadata,
        "attachments": log.attachments.iter().map(|(n, d)| json!({"name": n, "bytes": d.len()})).collect::<Vec<_>>(),
        "end_reason": run.and_then(|r| r.get("end_reason")).cloned(),
        "trips": run.and_then(|r| r.get("trips")).cloned().unwrap_or(json!([])),
        "faults": log.faults.len(),
        "dropped": dropped,
        "split": split_json(loaded),
    })
}

/// `{"count": N, "members": [{path, bytes, cycles, first_cycle, last_cycle}]}` for a split
/// set, null for a single log. Cycle indices count from 0 over the whole run.
fn split_json(run: &LoadedRun) -> Value {
    if !run.is_split() {
        return Value::Null;
    }
    let members: Vec<Value> = run
        .members
        .iter()
        .map(|m| {
            json!({
                "path": m.path.display().to_string(),
                "bytes": m.bytes,
                "cycles": m.cycles,
                "first_cycle": m.first_cycle,
                "last_cycle": (m.first_cycle + m.cycles).checked_sub(1),
            })
        })
        .collect();
    json!({"count": members.len(), "members": members})
}

/// The period from the summary, else the first two cycles' sim times.
fn log_period_s(log: &RunLog) -> f64 {
    log.summary
        .as_ref()
        .and_then(|s| s.pointer("/run/period_ns"))
        .and_then(Value::as_u64)
        .map(|ns| ns as f64 * 1e-9)
        .or_else(|| (log.t.len() > 1).then(|| log.t[1] - log.t[0]))
        .unwrap_or(0.0)
}

/// `ns` since the epoch as UTC `YYYY-MM-DD hh:mm:ss.mmm`, or as seconds when it is too
/// small to be a wall-clock time (a log written before log times were wall-clock).
pub(crate) fn time_text(ns: u64) -> String {
    const YEAR_2000_NS: u64 = 946_684_800_000_000_000;
    if ns < YEAR_2000_NS {
        return format!("{:.3} s (monotonic clock)", ns as f64 * 1e-9);
    }
    let secs = ns / 1_000_000_000;
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02}.{:03} UTC",
        rem / 3600,
        rem / 60 % 60,
        rem % 60,
        ns / 1_000_000 % 1000
    )
}

/// The text `info` prints.
pub fn info_text(v: &Value) -> String {
    let mut s = String::new();
    let show = |v: &Value| match v {
        Value::String(s) => s.clone(),
        Value::Null => "–".into(),
        other => other.to_string(),
    };
    let _ = writeln!(s, "log:        {} ({} bytes)", show(&v["path"]), v["bytes"]);
    let _ = writeln!(s, "writer:     {}", show(&v["library"]));
    let _ = writeln!(s, "file:       {}", show(&v["recovered"]));
    if let Some(members) = v["split"]["members"].as_array() {
        let _ = writeln!(s, "split set:  {} files, read as one run", members.len());
        for m in members {
            let _ = writeln!(
                s,
                "  {}  cycles {}–{} ({} cycles, {} bytes)",
                show(&m["path"]),
                m["first_cycle"],
                show(&m["last_cycle"]),
                m["cycles"],
                m["bytes"]
            );
        }
    }
    let _ = writeln!(
        s,
        "cycles:     {} (configured: {})",
        v["cycles"],
        show(&v["expected_cycles"])
    );
    if let Some(d) = v["duration_s"].as_f64() {
        let _ = writeln!(s, "duration:   {d:.3} s");
    }
    if let (Some(a), Some(b)) = (v["start_time_ns"].as_u64(), v["end_time_ns"].as_u64()) {
        let _ = writeln!(s, "start:      {}", time_text(a));
        let _ = writeln!(s, "end:        {}", time_text(b));
    }
    let _ = writeln!(s, "end reason: {}", show(&v["end_reason"]));
    let trips = v["trips"].as_array().map_or(&[][..], Vec::as_slice);
    if trips.is_empty() {
        let _ = writeln!(s, "trips:      none");
    } else {
        for t in trips {
            let _ = writeln!(s, "trip:       {t}");
        }
    }
    let _ = writeln!(s, "faults:     {} /fault messages", v["faults"]);
    let _ = writeln!(s, "dropped:    {}", show(&v["dropped"]));
    let _ = writeln!(s, "channels:");
    for c in v["channels"].as_array().into_iter().flatten() {
        let _ = writeln!(
            s,
            "  {:<16} {:>10} msgs  {}",
            show(&c["topic"]),
            c["messages"],
            show(&c["schema"])
        );
    }
    let _ = writeln!(s, "attachments:");
    for a in v["attachments"].as_array().into_iter().flatten() {
        let _ = writeln!(s, "  {} ({} bytes)", show(&a["name"]), a["bytes"]);
    }
    for (name, kv) in v["metadata"].as_object().into_iter().flatten() {
        let _ = writeln!(s, "metadata {name}:");
        for (k, val) in kv.as_object().into_iter().flatten() {
            let _ = writeln!(s, "  {k} = {}", show(val));
        }
    }
    s
}

/// `rt-runner info`. Exit codes: 0 printed, 2 refused (not a regular file, larger than
/// the cap, not a halfcar-hil log, no cycle recoverable), 74 stdout unwritable.
pub fn main(args: &InfoArgs) -> CmdResult {
    let run = load_set(&args.log, "run log")?;
    let v = info_json(&args.log, &run);
    let text = if args.json {
        let mut t = serde_json::to_string_pretty(&v).unwrap_or_default();
        t.push('\n');
        t
    } else {
        info_text(&v)
    };
    process::emit(&text, Exit::Completed)
}

#[cfg(test)]
mod tests {
    use super::time_text;

    #[test]
    fn wall_clock_times_show_as_utc_dates_and_monotonic_ones_as_seconds() {
        // 2026-12-23 18:52:34.5 UTC, checked with `date -u -d @1798051954`.
        assert_eq!(
            time_text(1_798_051_954_500_000_000),
            "2026-12-23 18:52:34.500 UTC"
        );
        assert_eq!(time_text(264_000_000_000), "264.000 s (monotonic clock)");
    }
}
