//! The `rt-runner` CLI under another name, for the vcan suite (see tests/Cargo.toml).

use clap::Parser as _;

fn main() -> std::process::ExitCode {
    rt_runner::cli::main_with(rt_runner::cli::Cli::parse())
}
