//! `rt-runner report RUN.mcap [--out DIR] [--against OTHER.mcap]`: one self-contained
//! `report.html` (inline SVG, no script, no network) plus each figure as a standalone
//! `.svg` and `report.json` (the recovery line, and with `--against` the keys in which
//! the runs differ), from a run's MCAP log, complete or truncated. A file that is not a
//! run log of ours, or holds no cycle, is refused (`load.rs`).

mod compare;
mod figures;
pub mod fuzz;
mod load;
mod read;
mod set;
mod tables;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;

use crate::config::BenchConfig;
use crate::output::{self, Inputs, OutputError};
use crate::plot::{esc, Chart};
use crate::process::{self, CmdResult, Exit};
use crate::progress::Progress;
use crate::report::embed::{resolved_config, RESOLVED_ATTACHMENT_NAME, ROAD_CSV_ATTACHMENT_NAME};

use self::figures::{time_figures, timing_figures};
use self::tables::{delta_table, header, link_table, metrics_table, passive_baseline};
pub use load::{
    classify, expected_cycles, load, load_run_log, truncation_warning, LoadError, MAX_LOG_BYTES,
};
pub use read::{read_log, RunLog, MAX_CHUNK_BYTES, OUR_LIBRARY};
pub use set::{load_set, LoadedRun, SetMember};
pub use tables::recovery_line;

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
    /// The model set-up of the embedded resolved config (its CSV road read from the log).
    pub setup: Option<crate::config::ModelSetup>,
}

/// The vehicle, road and limits the run used: from the log's `resolved.toml` (and
/// `road.csv`) attachments when it has them, never from files on disk; a log written
/// before runs embedded them falls back to resolving its `config.toml` attachment's
/// vehicle file against the likely places as they are now, and says so.
fn limits(log: &RunLog, mcap: &Path) -> Limits {
    let fallback = |why: String| {
        let cfg = BenchConfig::paper_default();
        let mut l = limits_of(&cfg).expect("the built-in config resolves");
        l.source = format!("built-in paper car and limits ({why})");
        l
    };
    if let Some(resolved) = log.attachments.get(RESOLVED_ATTACHMENT_NAME) {
        let csv = log
            .attachments
            .get(ROAD_CSV_ATTACHMENT_NAME)
            .map(Vec::as_slice);
        return match resolved_config(resolved, csv).and_then(|(c, setup)| {
            let mut l = limits_of(&c)?;
            l.config = Some(c);
            l.setup = Some(setup);
            Ok(l)
        }) {
            Ok(mut l) => {
                l.source = format!(
                    "the vehicle and road the run resolved, embedded in the log ({RESOLVED_ATTACHMENT_NAME})"
                );
                l
            }
            Err(e) => fallback(format!(
                "the embedded {RESOLVED_ATTACHMENT_NAME} did not resolve: {e}"
            )),
        };
    }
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
                    "the config attachment, with the vehicle and road files as they are now in {} (the log predates embedded vehicle and road data)",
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
        setup: None,
    })
}

/// Derived signals of one run.
/// The signals the report derives from a run's columns.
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

/// One run of the report (the main one, or the `--against` one), named for its legends.
struct Run<'a> {
    name: String,
    log: &'a RunLog,
    sig: Signals,
}

const STYLE: &str = "body{font-family:sans-serif;margin:1.5em;max-width:960px;color:#222}\
table{border-collapse:collapse;margin:.5em 0;font-size:13px}th,td{border:1px solid #ccc;padding:2px 8px;text-align:left}\
td{font-variant-numeric:tabular-nums}svg.figure{display:block;margin:.6em 0;border:1px solid #ddd}\
pre{background:#f6f6f6;padding:.6em;font-size:12px;overflow:auto;max-height:24em}";

/// The report of `main` (and of the `--against` pair), written into `out`. Returns the
/// path of `report.html` and the number of figures.
#[cfg(test)]
pub fn write_report(
    main_path: &Path,
    main: &RunLog,
    against: Option<(&Path, &RunLog)>,
    out: &Path,
) -> Result<(PathBuf, usize), OutputError> {
    let mut inputs = Inputs::new();
    inputs.add("the log", main_path);
    write_report_with(main_path, main, against, out, &inputs, &Progress::hidden())
}

/// [`write_report`], advancing `progress` by one per figure written. Every output file is
/// checked against `inputs` and `out` made ready before the first is written; each is
/// written atomically ([`crate::output`]).
pub fn write_report_with(
    main_path: &Path,
    main: &RunLog,
    against: Option<(&Path, &RunLog)>,
    out: &Path,
    inputs: &Inputs,
    progress: &Progress,
) -> Result<(PathBuf, usize), OutputError> {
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
    let mut html = String::with_capacity(4 << 20);
    let _ = write!(
        html,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>rt-runner report: {t}</title><style>{STYLE}</style></head><body><h1>rt-runner report: {t}</h1>",
        t = esc(&runs[0].name)
    );
    let mismatch = match against {
        Some((_, b)) => compare::mismatches(main, b),
        None => Vec::new(),
    };
    html.push_str(&compare::mismatch_html(&mismatch));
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
    progress.add_total((time.len() + timing.len() + 1) as u64);
    // Each figure goes inline into the page and out as its own SVG file, written only
    // once every output path has been checked.
    let mut files: Vec<(PathBuf, String)> = Vec::with_capacity(time.len() + timing.len() + 1);
    let mut emit = |html: &mut String, c: &Chart| {
        let svg = c.to_svg();
        html.push_str(&svg);
        files.push((out.join(format!("{}.svg", c.id)), svg));
    };
    html.push_str("<h2>Time histories</h2>");
    for c in &time {
        emit(&mut html, c);
    }
    html.push_str("<h2>Timing</h2>");
    html.push_str(&timing_table);
    for c in &timing {
        emit(&mut html, c);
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
    files.push((path.clone(), html));
    let facts = serde_json::json!({
        "log": main_path.display().to_string(),
        "recovered": recovery_line(main),
        "against": against.map(|(p, _)| p.display().to_string()),
        "mismatch": compare::mismatch_json(&mismatch),
    });
    files.push((out.join("report.json"), format!("{facts:#}\n")));
    inputs.check_all("`--out`", out, files.iter().map(|(p, _)| p))?;
    output::prepare_dir("`--out`", out)?;
    for (p, text) in &files {
        output::write_file(p, text)?;
        progress.inc(1);
    }
    Ok((path, count))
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

/// The members of a split set as report inputs (none for a single log).
fn member_inputs(what: &str, run: &LoadedRun) -> Vec<(String, PathBuf)> {
    if !run.is_split() {
        return Vec::new();
    }
    run.members
        .iter()
        .map(|m| (format!("{what} (split member)"), m.path.clone()))
        .collect()
}

/// "split set of N files (a … b), read as one run\n" for a split run, else "".
fn set_line(run: &LoadedRun) -> String {
    let (Some(a), Some(b)) = (run.members.first(), run.members.last()) else {
        return String::new();
    };
    if !run.is_split() {
        return String::new();
    }
    format!(
        "split set of {} files ({} … {}), read as one run\n",
        run.members.len(),
        a.path.display(),
        b.path.display()
    )
}

/// `rt-runner report`. Exit codes: 0 written (runs that do not compare are listed, not
/// refused), 2 a log that is not a regular file, not a halfcar-hil run log or holds no
/// cycle, 1 the report could not be written.
pub fn main(args: &ReportArgs) -> CmdResult {
    let start = Instant::now();
    let logs = 1 + u64::from(args.against.is_some());
    let progress = Progress::new(logs, "report", false);
    let main_run = load_set(&args.log, "run log")?;
    progress.inc(1);
    let other_run = match &args.against {
        Some(p) => Some((p.as_path(), load_set(p, "--against log")?)),
        None => None,
    };
    let main_log = &main_run.log;
    let other = other_run.as_ref().map(|(p, r)| (*p, &r.log));
    for (p, log) in std::iter::once((args.log.as_path(), main_log)).chain(other) {
        if let Some(w) = truncation_warning(log) {
            process::note(&format!("warning: {}: {w}", p.display()));
        }
    }
    progress.inc(logs - 1);
    let out = args.out.clone().unwrap_or_else(|| default_out(&args.log));
    // Every member of a split set is an input the report must not overwrite.
    let mut inputs = Inputs::new();
    inputs.add("the log", &args.log);
    inputs.extend(member_inputs("the log", &main_run));
    if let Some((p, r)) = &other_run {
        inputs.add("the `--against` log", p);
        inputs.extend(member_inputs("the `--against` log", r));
    }
    let (path, figures) = write_report_with(&args.log, main_log, other, &out, &inputs, &progress)?;
    progress.finish();
    let mismatch = match other {
        Some((_, b)) => compare::mismatches(main_log, b),
        None => Vec::new(),
    };
    let mut text = format!(
        "{}{}{}\nreport: {} ({figures} figures, also as SVG in {}) in {:.2} s\n",
        compare::mismatch_text(&mismatch),
        set_line(&main_run),
        recovery_line(main_log),
        path.display(),
        out.display(),
        start.elapsed().as_secs_f64()
    );
    if other.is_some() {
        text.push_str(compare::GATE_HINT);
    }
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
        assert!(recovery_line(&cut).starts_with("truncated: recovered"));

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
