//! `rt-runner matrix`: the paper's test matrix offline, compared with Table 10. Exit 1 when
//! a case diverged (its plant state became non-finite or left the physical envelope).

use std::path::PathBuf;

use crate::config::{BenchConfig, MATRIX_SECTIONS};
use crate::offline;
use crate::process::{self, CmdError, CmdResult, Exit};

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
}

/// `rt-runner matrix`.
pub fn main(args: &MatrixArgs) -> CmdResult {
    let cfg = BenchConfig::load(&args.config).map_err(|e| CmdError::refused(e.to_string()))?;
    cfg.require_sections("matrix", MATRIX_SECTIONS)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let t0 = std::time::Instant::now();
    let results = offline::run_matrix(&cfg, args.csv.as_deref())
        .map_err(|e| CmdError::or_interrupted(e, CmdError::fault))?;
    if process::stop_requested() {
        return Err(CmdError::interrupted("matrix: stopped by a signal"));
    }
    let wall = t0.elapsed();
    let text = if args.json {
        format!("{}\n", offline::matrix_json(&results))
    } else {
        format!(
            "{}\n{} cases in {:.1} ms wall time\n",
            offline::matrix_report(&results),
            results.len(),
            wall.as_secs_f64() * 1e3
        )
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
