//! `rt-runner example`: prints a complete, commented bench config with every section a
//! run needs (`bench-configs/example.toml`, compiled in), to start a new bench from.

use crate::process::{self, CmdResult, Exit};

/// The config `rt-runner example` prints: `bench-configs/example.toml`.
pub const EXAMPLE_CONFIG: &str = include_str!("../../../bench-configs/example.toml");

/// Options of `rt-runner example` (none).
#[derive(Debug, clap::Args)]
pub struct ExampleArgs {}

/// What replaces the shipped file's `#:schema ./bench-config.schema.json` line in the
/// printed copy: that relative path is right in `bench-configs/`, and wrong wherever the
/// copy is saved (taplo would then report a schema it cannot load).
const SCHEMA_HINT: &str =
    "# Editor completion (taplo): save `rt-runner schema > bench-config.schema.json` \
next to this file\n# and make line 1 a taplo `#:schema` directive naming that file's path.\n";

/// The text `rt-runner example` prints: [`EXAMPLE_CONFIG`] with its schema line replaced by
/// [`SCHEMA_HINT`].
fn printed_example() -> String {
    let body = match EXAMPLE_CONFIG.split_once('\n') {
        Some((first, rest)) if first.starts_with("#:schema") => rest,
        _ => EXAMPLE_CONFIG,
    };
    format!("{SCHEMA_HINT}{body}")
}

/// `rt-runner example`: writes the example config to stdout.
pub fn main(_: &ExampleArgs) -> CmdResult {
    process::emit(&printed_example(), Exit::Completed)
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

    #[test]
    fn the_printed_example_has_no_relative_schema_path_and_still_parses() {
        assert!(
            EXAMPLE_CONFIG.starts_with("#:schema "),
            "the shipped file names its schema"
        );
        let printed = printed_example();
        assert!(!printed.contains("#:schema ./"), "{printed}");
        assert!(printed.contains("rt-runner schema"));
        let mut shipped =
            BenchConfig::from_toml(EXAMPLE_CONFIG, std::path::Path::new("/x")).unwrap();
        let mut copy = BenchConfig::from_toml(&printed, std::path::Path::new("/x")).unwrap();
        // The same config; only the text it came from differs (its first lines).
        shipped.source_text.clear();
        copy.source_text.clear();
        assert_eq!(format!("{shipped:?}"), format!("{copy:?}"));
    }
}
