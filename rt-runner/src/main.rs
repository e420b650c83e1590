//! `rt-runner`: see `rt-runner --help`.

fn main() -> std::process::ExitCode {
    // Stop handlers first, then the arguments: see `cli::main`.
    rt_runner::cli::main()
}
