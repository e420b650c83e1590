//! Command-line interface.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::config::BenchConfig;
use crate::offline;

/// Exit code for configuration errors (nothing ran).
pub const EXIT_CONFIG: u8 = 2;
/// Exit code for a run that ended in a fault or failed a check.
pub const EXIT_FAULT: u8 = 1;

/// halfcar-hil: real-time HIL bench runner for active half-car suspension.
#[derive(Debug, Parser)]
#[command(name = "rt-runner", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the modal analysis (natural frequencies, mode shapes, damping) next to the paper's Table 5.
    Modes {
        /// Bench config (its vehicle is analysed).
        config: PathBuf,
    },
    /// Run the paper's test matrix offline (as fast as the CPU allows) and compare with Table 10.
    Matrix {
        /// Matrix config, e.g. bench-configs/paper-matrix.toml.
        config: PathBuf,
        /// Print one JSON object to stdout instead of the table.
        #[arg(long)]
        json: bool,
        /// Write every case's time history as CSV into this directory.
        #[arg(long, value_name = "DIR")]
        csv: Option<PathBuf>,
    },
    /// Run the Table 9 sensitivity study (mass, stiffness, damping) on all cores; PASS/FAIL per case.
    Sweep {
        /// Sweep config, e.g. bench-configs/sensitivity.toml.
        config: PathBuf,
        /// Print JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
}

fn load(path: &std::path::Path) -> Result<BenchConfig, ExitCode> {
    BenchConfig::load(path).map_err(|e| {
        eprintln!("rt-runner: {e}");
        ExitCode::from(EXIT_CONFIG)
    })
}

/// Runs the CLI; returns the process exit code.
pub fn main_with(cli: Cli) -> ExitCode {
    match run(cli) {
        Ok(code) | Err(code) => code,
    }
}

fn run(cli: Cli) -> Result<ExitCode, ExitCode> {
    match cli.command {
        Command::Modes { config } => {
            let cfg = load(&config)?;
            let (vehicle, name) = cfg.vehicle().map_err(|e| {
                eprintln!("rt-runner: {e}");
                ExitCode::from(EXIT_CONFIG)
            })?;
            print!("{}", offline::modes_report(&vehicle, &name, cfg.dt_s()));
            Ok(ExitCode::SUCCESS)
        }
        Command::Matrix { config, json, csv } => {
            let cfg = load(&config)?;
            let t0 = std::time::Instant::now();
            let results = offline::run_matrix(&cfg, csv.as_deref()).map_err(|e| {
                eprintln!("rt-runner: {e}");
                ExitCode::from(EXIT_FAULT)
            })?;
            let wall = t0.elapsed();
            if json {
                println!("{}", offline::matrix_json(&results));
            } else {
                print!("{}", offline::matrix_report(&results));
                println!("\n{} cases in {:.1} ms wall time", results.len(), wall.as_secs_f64() * 1e3);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Sweep { config, json } => {
            let cfg = load(&config)?;
            let cases = offline::run_sweep(&cfg).map_err(|e| {
                eprintln!("rt-runner: {e}");
                ExitCode::from(EXIT_CONFIG)
            })?;
            if json {
                println!("{}", serde_json::json!({ "cases": cases }));
            } else {
                print!("{}", offline::sweep_report(&cfg, &cases));
            }
            Ok(if cases.iter().all(|c| c.pass) {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(EXIT_FAULT)
            })
        }
    }
}
