//! `rt-runner example`: prints a complete, commented bench config with every section a
//! run needs (`bench-configs/example.toml`, compiled in), to start a new bench from.

use crate::process::{self, CmdResult, Exit};

/// The config `rt-runner example` prints: `bench-configs/example.toml`.
pub const EXAMPLE_CONFIG: &str = include_str!("../../../bench-configs/example.toml");

/// Options of `rt-runner example` (none).
#[derive(Debug, clap::Args)]
pub struct ExampleArgs {}

/// `rt-runner example`: writes [`EXAMPLE_CONFIG`] to stdout.
pub fn main(_: &ExampleArgs) -> CmdResult {
    process::emit(EXAMPLE_CONFIG, Exit::Completed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{BenchConfig, RUN_SECTIONS};

    #[test]
    fn the_example_is_a_complete_valid_run_config() {
        let cfg = BenchConfig::from_toml(EXAMPLE_CONFIG, std::path::Path::new("/nonexistent"))
            .unwrap_or_else(|e| panic!("{e}"));
        cfg.require_sections("run", RUN_SECTIONS)
            .unwrap_or_else(|e| panic!("{e}"));
        // Self-contained: no file reference, so it works wherever it is saved.
        assert!(cfg.vehicle.file.is_none());
        assert!(EXAMPLE_CONFIG.contains("[safety]") && EXAMPLE_CONFIG.contains("[log]"));
    }
}
