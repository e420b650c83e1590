//! `rt-runner modes`: natural frequencies, mode shapes and damping next to Table 5.

use std::path::PathBuf;

use crate::offline;
use crate::process::{self, CmdError, CmdResult, Exit};

/// Options of `rt-runner modes`.
#[derive(Debug, clap::Args)]
pub struct ModesArgs {
    /// Bench config (its vehicle is analysed; `-` reads it from stdin).
    pub config: PathBuf,
}

/// `rt-runner modes`.
pub fn main(args: &ModesArgs) -> CmdResult {
    let refused = |e: crate::config::ConfigError| CmdError::refused(e.to_string());
    let cfg = crate::cmd::args::load_config_arg(&args.config, None)?;
    cfg.require_sections("modes", &["vehicle"])
        .map_err(refused)?;
    let (vehicle, name) = cfg.vehicle().map_err(refused)?;
    process::emit(
        &offline::modes_report(&vehicle, &name, cfg.dt_s()),
        Exit::Completed,
    )
}
