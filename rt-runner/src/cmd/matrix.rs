//! `rt-runner matrix`: the paper's test matrix offline, compared with Table 10. Exit 1 when
//! a case diverged (its plant state became non-finite or left the physical envelope).

use std::path::{Path, PathBuf};

use crate::config::{BenchConfig, MATRIX_SECTIONS};
use crate::offline::{self, CaseResult, CaseTrace};
use crate::output::{self, Inputs};
use crate::paper_figures;
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::progress::Progress;

/// Writes each figure as `DIR/<id>.svg` and `DIR/summary.html`, each atomically and only
/// once none of them is one of `inputs`; returns the summary's path and the figure file
/// names. A write error is a fault (exit 1): the matrix has run.
fn write_plots(
    cfg: &BenchConfig,
    results: &[CaseResult],
    traces: &[CaseTrace],
    dir: &Path,
    inputs: &Inputs,
) -> Result<(PathBuf, Vec<String>), CmdError> {
    let fault = CmdError::fault;
    let figs = paper_figures::figures(cfg, results, traces).map_err(|e| fault(e.to_string()))?;
    let names: Vec<String> = figs.iter().map(|f| format!("{}.svg", f.chart.id)).collect();
    let html = dir.join("summary.html");
    let mut paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    paths.push(html.clone());
    inputs.check_all(PLOTS, dir, &paths)?;
    for (f, path) in figs.iter().zip(&paths) {
        output::write_file(path, f.chart.to_svg())?;
    }
    output::write_file(&html, paper_figures::summary_html(cfg, results, &figs))?;
    Ok((html, names))
}

const PLOTS: &str = "`--plots`";
const CSV: &str = "`--csv`";

/// Refuses (exit 2) before the matrix runs an output directory that holds an input of
/// the kind written there, or that is not a usable directory; creates them.
fn check_outputs(args: &MatrixArgs, inputs: &Inputs) -> Result<(), CmdError> {
    if let Some(d) = &args.csv {
        inputs.check_dir(CSV, d, "csv")?;
        output::prepare_dir(CSV, d)?;
    }
    if let Some(d) = &args.plots {
        inputs.check_dir(PLOTS, d, "svg")?;
        inputs.check(PLOTS, d, &d.join("summary.html"))?;
        output::prepare_dir(PLOTS, d)?;
    }
    Ok(())
}

/// Options of `rt-runner matrix`.
#[derive(Debug, clap::Args)]
pub struct MatrixArgs {
    /// Matrix config, e.g. bench-configs/paper-matrix.toml (`-` reads it from stdin).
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
    let cfg = crate::cmd::args::load_config_arg(&args.config, None)?;
    cfg.require_sections("matrix", MATRIX_SECTIONS)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let mut inputs = Inputs::new();
    inputs.extend(output::config_files(&cfg));
    check_outputs(args, &inputs)?;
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
        Some(dir) => Some(write_plots(&cfg, &results, &traces, dir, &inputs)?),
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
