//! The files users expect around a command-line tool, generated from the program itself so
//! they cannot drift from it: `rt-runner completions SHELL` (clap_complete), `rt-runner
//! manpage [--out DIR]` (clap_mangen) and `rt-runner schema` (the JSON Schema of the bench
//! config and of a vehicle file, derived from the serde types with schemars).
//!
//! The clap definition of the whole command line is handed in by `cli.rs`, so that nothing
//! here imports `cli` (ARCHITECTURE.md, invariant 6).

use std::path::{Path, PathBuf};

use crate::config::{BenchConfig, VehicleSpec};
use crate::process::{self, CmdError, CmdResult, Exit};

/// The name every generated file uses for the program.
const BIN_NAME: &str = "rt-runner";

/// Options of `rt-runner completions`.
#[derive(Debug, clap::Args)]
pub struct CompletionsArgs {
    /// The shell to complete for. Install, e.g. for bash:
    /// `rt-runner completions bash > ~/.local/share/bash-completion/completions/rt-runner`.
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
}

/// Options of `rt-runner manpage`.
#[derive(Debug, clap::Args)]
pub struct ManpageArgs {
    /// Write `rt-runner.1` and one `rt-runner-SUBCOMMAND.1` per subcommand into DIR
    /// (created if missing) instead of the top-level page to stdout.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Which JSON Schema `rt-runner schema` prints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum SchemaKind {
    /// A bench config (`bench-configs/bench-config.schema.json`).
    #[default]
    Bench,
    /// A vehicle file (`bench-configs/vehicles/vehicle.schema.json`).
    Vehicle,
}

/// Options of `rt-runner schema`.
#[derive(Debug, clap::Args)]
pub struct SchemaArgs {
    /// The file kind.
    #[arg(value_enum, default_value_t = SchemaKind::Bench)]
    pub kind: SchemaKind,
}

/// `rt-runner completions SHELL`: the completion script on stdout.
pub fn completions(args: &CompletionsArgs, mut cli: clap::Command) -> CmdResult {
    let mut script = Vec::new();
    clap_complete::generate(args.shell, &mut cli, BIN_NAME, &mut script);
    let script = String::from_utf8(script)
        .map_err(|e| CmdError::fault(format!("the completion script is not UTF-8: {e}")))?;
    process::emit(&script, Exit::Completed)
}

/// `rt-runner manpage [--out DIR]`: the top-level page on stdout, or every page into DIR.
pub fn manpage(args: &ManpageArgs, cli: clap::Command) -> CmdResult {
    // Built once so that every subcommand knows its full name ("rt-runner run"), which is
    // what its page is titled and named after; `help` is clap's, not a page of ours.
    let mut cli = cli.disable_help_subcommand(true);
    cli.build();
    let Some(dir) = &args.out else {
        let page = render(&cli)?;
        return process::emit(&page, Exit::Completed);
    };
    std::fs::create_dir_all(dir).map_err(|e| {
        CmdError::refused(format!(
            "--out {}: cannot create the directory for the manual pages: {e}",
            dir.display()
        ))
    })?;
    let mut written = Vec::new();
    write_pages(&cli, dir, &mut written)?;
    process::emit(
        &format!(
            "wrote {} manual pages to {}\n",
            written.len(),
            dir.display()
        ),
        Exit::Completed,
    )
}

/// The page of `cmd` and of each of its visible subcommands, recursively.
fn write_pages(
    cmd: &clap::Command,
    dir: &Path,
    written: &mut Vec<PathBuf>,
) -> Result<(), CmdError> {
    let man = clap_mangen::Man::new(cmd.clone());
    let path = dir.join(man.get_filename());
    write_replacing(&path, &render(cmd)?)?;
    written.push(path);
    for sub in cmd.get_subcommands().filter(|s| !s.is_hide_set()) {
        write_pages(sub, dir, written)?;
    }
    Ok(())
}

/// The roff source of `cmd`'s manual page.
fn render(cmd: &clap::Command) -> Result<String, CmdError> {
    let mut page = Vec::new();
    clap_mangen::Man::new(cmd.clone())
        .render(&mut page)
        .map_err(|e| CmdError::fault(format!("cannot render the manual page: {e}")))?;
    String::from_utf8(page)
        .map_err(|e| CmdError::fault(format!("the manual page is not UTF-8: {e}")))
}

/// Writes `text` to a hidden temporary name beside `path` and renames it into place, so
/// that a full disk never leaves a truncated page under the final name.
fn write_replacing(path: &Path, text: &str) -> Result<(), CmdError> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("page");
    let tmp = path.with_file_name(format!(".{name}.partial"));
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            CmdError::fault(format!("cannot write {}: {e}", path.display()))
        })
}

/// `rt-runner schema [bench|vehicle]`: the JSON Schema on stdout.
pub fn schema(args: &SchemaArgs) -> CmdResult {
    process::emit(&json_schema(args.kind), Exit::Completed)
}

/// The JSON Schema (draft-07, which taplo and the other TOML language servers read) of a
/// file of `kind`, pretty-printed with a final newline: the text shipped in
/// `bench-configs/`.
pub fn json_schema(kind: SchemaKind) -> String {
    let generator = schemars::generate::SchemaSettings::draft07().into_generator();
    let (mut schema, title) = match kind {
        SchemaKind::Bench => (
            generator.into_root_schema_for::<BenchConfig>(),
            "halfcar-hil bench config",
        ),
        SchemaKind::Vehicle => (
            generator.into_root_schema_for::<VehicleSpec>(),
            "halfcar-hil vehicle file",
        ),
    };
    schema.insert("title".into(), title.into());
    if kind == SchemaKind::Vehicle {
        // The runner refuses a vehicle file that names another one (`config::resolve`).
        if let Some(props) = schema.get_mut("properties").and_then(|p| p.as_object_mut()) {
            props.remove("file");
        }
    }
    let mut text = serde_json::to_string_pretty(&schema).unwrap_or_default();
    text.push('\n');
    text
}
