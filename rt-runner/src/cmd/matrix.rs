//! `rt-runner matrix`: the paper's test matrix offline, compared with Table 10.

use std::path::PathBuf;

use crate::config::BenchConfig;
use crate::offline;
use crate::process::{CmdError, CmdResult, Exit};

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
    let t0 = std::time::Instant::now();
    let results = offline::run_matrix(&cfg, args.csv.as_deref())
        .map_err(|e| CmdError::fault(e.to_string()))?;
    let wall = t0.elapsed();
    if args.json {
        println!("{}", offline::matrix_json(&results));
    } else {
        print!("{}", offline::matrix_report(&results));
        println!(
            "\n{} cases in {:.1} ms wall time",
            results.len(),
            wall.as_secs_f64() * 1e3
        );
    }
    Ok(Exit::Completed)
}
