//! `rt-runner`: see `rt-runner --help`.

use clap::Parser;

fn main() -> std::process::ExitCode {
    // Before anything else, argument parsing included: a SIGINT a few milliseconds after
    // start must still end in a safe stop, never in the default action.
    rt_runner::process::install_stop_handlers();
    rt_runner::cli::main_with(rt_runner::cli::Cli::parse())
}
