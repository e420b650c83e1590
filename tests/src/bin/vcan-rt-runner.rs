//! The `rt-runner` CLI under another name, for the vcan suite (see tests/Cargo.toml).

fn main() -> std::process::ExitCode {
    // Stop handlers first, then the arguments: see `cli::main`.
    rt_runner::cli::main()
}
