//! `rt-runner`: see `rt-runner --help`.

use clap::Parser;

fn main() -> std::process::ExitCode {
    rt_runner::cli::main_with(rt_runner::cli::Cli::parse())
}
