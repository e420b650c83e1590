//! `rt-runner sweep`: the Table 9 sensitivity study on all cores, PASS/FAIL per case.

use std::path::PathBuf;

use crate::config::SWEEP_SECTIONS;
use crate::offline;
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::progress::Progress;

/// Options of `rt-runner sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// Sweep config, e.g. bench-configs/sensitivity.toml (`-` reads it from stdin).
    pub config: PathBuf,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `rt-runner sweep`: exit 1 when any case fails the robustness criterion or diverged.
pub fn main(args: &SweepArgs) -> CmdResult {
    let cfg = crate::cmd::args::load_config_arg(&args.config, None)?;
    cfg.require_sections("sweep", SWEEP_SECTIONS)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let progress = Progress::new(0, "sweep", args.json);
    let cases =
        offline::run_sweep_with(&cfg, &progress).map_err(|e| CmdError::refused(e.to_string()))?;
    progress.finish();
    if process::stop_requested() {
        return Err(CmdError::interrupted("sweep: stopped by a signal"));
    }
    let text = if args.json {
        format!("{}\n", serde_json::json!({ "cases": cases }))
    } else {
        offline::sweep_report(&cfg, &cases)
    };
    let outcome = process::emit(
        &text,
        if cases.iter().all(|c| c.pass) {
            Exit::Completed
        } else {
            Exit::Fault
        },
    );
    let failed = offline::divergence_message(
        "sweep",
        cases.len(),
        cases.iter().filter_map(|c| {
            let name = format!("{} {}", c.name, c.error_signal);
            c.divergence.as_ref().map(|d| (name, d))
        }),
    );
    if let Some(msg) = failed {
        process::note(&msg);
    }
    outcome
}
