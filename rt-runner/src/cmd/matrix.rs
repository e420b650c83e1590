//! `rt-runner matrix`: the paper's test matrix offline, compared with Table 10. Exit 1 when
//! a case diverged (its plant state became non-finite or left the physical envelope).

use std::path::{Path, PathBuf};

use crate::config::{BenchConfig, MATRIX_SECTIONS};
use crate::offline::{self, CaseResult, CaseTrace};
use crate::paper_figures;
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::progress::Progress;

/// Writes each figure as `DIR/<id>.svg` and `DIR/summary.html`; returns the summary's path
/// and the figure file names. Its errors are faults (exit 1): the matrix has run.
fn write_plots(
    cfg: &BenchConfig,
    results: &[CaseResult],
    traces: &[CaseTrace],
    dir: &Path,
) -> Result<(PathBuf, Vec<String>), CmdError> {
    let fault = CmdError::fault;
    let figs = paper_figures::figures(cfg, results, traces).map_err(|e| fault(e.to_string()))?;
    std::fs::create_dir_all(dir).map_err(|e| {
        fault(format!(
            "cannot create plot directory {}: {e}",
            dir.display()
        ))
    })?;
    let mut names = Vec::with_capacity(figs.len());
    for f in &figs {
        let name = format!("{}.svg", f.chart.id);
        let path = dir.join(&name);
        std::fs::write(&path, f.chart.to_svg())
            .map_err(|e| fault(format!("cannot write {}: {e}", path.display())))?;
        names.push(name);
    }
    let html = dir.join("summary.html");
    std::fs::write(&html, paper_figures::summary_html(cfg, results, &figs))
        .map_err(|e| fault(format!("cannot write {}: {e}", html.display())))?;
    Ok((html, names))
}

/// Options of `rt-runner matrix`.
#[derive(Debug, clap::Args)]
pub struct MatrixArgs {
    /// Matrix config, e.g. bench-configs/paper-matrix.toml.
    pub config: PathBuf,
    /// Print one JSON object to stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write every case's time history as CSV into this directory.
    #[arg(long, value_name = "DIR")]
    pub csv: Option<PathBuf>,
    /// Draw the paper's Figs 14–25 (passive vs active per speed) as SVG into this
    /// directory, with summary.html (Tables 10 and 11 next to the paper's numbers).
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
}

/// `rt-runner matrix`.
pub fn main(args: &MatrixArgs) -> CmdResult {
    let cfg = BenchConfig::load(&args.config).map_err(|e| CmdError::refused(e.to_string()))?;
    cfg.require_sections("matrix", MATRIX_SECTIONS)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let t0 = std::time::Instant::now();
    let progress = Progress::new(0, "matrix", args.json);
    let (results, traces) =
        offline::run_matrix_traced(&cfg, args.csv.as_deref(), args.plots.is_some(), &progress)
            .map_err(|e| match e {
                offline::MatrixError::Interrupted => CmdError::interrupted(e.to_string()),
                _ => CmdError::fault(e.to_string()),
            })?;
    progress.finish();
    if process::stop_requested() {
        return Err(CmdError::interrupted("matrix: stopped by a signal"));
    }
    let plots = match &args.plots {
        Some(dir) => Some(write_plots(&cfg, &results, &traces, dir)?),
        None => None,
    };
    let wall = t0.elapsed();
    let text = if args.json {
        let mut v = offline::matrix_json(&results);
        if let (Some((html, figs)), Some(dir)) = (&plots, &args.plots) {
            v["plots"] = serde_json::json!({
                "dir": dir.display().to_string(),
                "summary": html.display().to_string(),
                "figures": figs,
            });
        }
        format!("{v}\n")
    } else {
        let mut t = format!(
            "{}\n{} cases in {:.1} ms wall time\n",
            offline::matrix_report(&results),
            results.len(),
            wall.as_secs_f64() * 1e3
        );
        if let Some((html, figs)) = &plots {
            t.push_str(&format!(
                "plots: {} figures (paper Figs 14–25) and {}\n",
                figs.len(),
                html.display()
            ));
        }
        t
    };
    let failed = offline::divergence_message(
        "matrix",
        results.len(),
        results.iter().filter_map(|r| {
            let name = format!(
                "{:.0} km/h {} {}",
                r.speed_kmh, r.controller, r.error_signal
            );
            r.divergence.as_ref().map(|d| (name, d))
        }),
    );
    let outcome = process::emit(
        &text,
        if failed.is_some() {
            Exit::Fault
        } else {
            Exit::Completed
        },
    );
    if let Some(msg) = failed {
        process::note(&msg);
    }
    outcome
}
