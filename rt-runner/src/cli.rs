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
    /// Run the closed loop in real time (the main job): read feedback → controller → write commands →
    /// plant step every period, until the duration ends or Ctrl-C. On the end, a fault or a signal the
    /// commands ramp to zero at the slew limit and the actuators are disabled before the log is finalised.
    ///
    /// Exit codes: 0 completed, 1 fault (lost feedback/controller, overruns with `overrun = "abort"`),
    /// 2 configuration refused (nothing ran), 130 stopped by SIGINT/SIGTERM.
    Run(RunArgs),
    /// Measure timer wake-up jitter with the loop alone (no plant), comparable with
    /// `cyclictest -m -p PRIO -i PERIOD`.
    Jitter(JitterArgs),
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
    /// Emulate the hydraulic rig on a CAN interface (actuator model, fault injection).
    RigSim(crate::can::rig_sim::RigSimArgs),
    /// Measure command → rig → feedback round trips over CAN against a raw-socket baseline.
    Latency(crate::can::latency::LatencyArgs),
    /// Characterise the rig with step, ramp and chirp commands; PASS/FAIL per limit.
    SlewVerify(crate::can::slew_verify::SlewVerifyArgs),
    /// Run the skyhook-PID controller in its own process for `run.controller = "shm"` (iceoryx2).
    ///
    /// Start it with the runner's config, before or after `rt-runner run`. Exit codes: 0 the
    /// runner finished, 1 the runner died or never came, 2 refused (bench id in use, config
    /// mismatch), 130 stopped by SIGINT/SIGTERM.
    Controller(crate::shm::controller_proc::ControllerArgs),
    /// Emulate the hydraulic rig over iceoryx2 for a runner with `run.actuators = "shm"`.
    ShmRig(crate::shm::rig_proc::ShmRigArgs),
    /// Measure the runner ↔ controller round trip over iceoryx2 against a bare ping-pong.
    ShmBench(crate::shm::roundtrip::ShmBenchArgs),
    /// The echo peer of `shm-bench` (started by it).
    #[command(hide = true)]
    ShmEcho(crate::shm::roundtrip::ShmEchoArgs),
}

/// Options of `rt-runner run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Bench config (TOML), e.g. bench-configs/pothole-40kmh.toml.
    pub config: PathBuf,
    /// Scheduling policy, overriding `scheduling.policy`.
    #[arg(long, value_enum)]
    pub policy: Option<crate::config::PolicyName>,
    /// SCHED_FIFO priority 1–99, overriding `scheduling.priority`.
    #[arg(long)]
    pub priority: Option<i32>,
    /// Refuse to run unless a real-time policy (deadline or fifo) is obtained.
    #[arg(long)]
    pub require_rt: bool,
    /// Run length in seconds, overriding `run.duration_s`.
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// MCAP log path, overriding `log.path`.
    #[arg(long, value_name = "FILE")]
    pub log: Option<PathBuf>,
    /// Do not write an MCAP log.
    #[arg(long)]
    pub no_log: bool,
    /// Pin the loop thread to this CPU, overriding `scheduling.cpu`.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Print the end-of-run summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Options of `rt-runner jitter`.
#[derive(Debug, clap::Args)]
pub struct JitterArgs {
    /// How long to measure, e.g. 60s, 500ms, 2m (plain numbers are seconds).
    #[arg(long, default_value = "10s", value_parser = parse_duration)]
    pub duration: std::time::Duration,
    /// Scheduling policy.
    #[arg(long, value_enum, default_value = "fifo")]
    pub policy: crate::config::PolicyName,
    /// SCHED_FIFO priority (also the fallback priority for deadline).
    #[arg(long, default_value_t = 80)]
    pub priority: i32,
    /// Loop period in µs (cyclictest -i).
    #[arg(long, default_value_t = 1000)]
    pub interval_us: u64,
    /// SCHED_DEADLINE runtime in µs.
    #[arg(long, default_value_t = 200)]
    pub runtime_us: u64,
    /// Wait with sched_yield under SCHED_DEADLINE instead of clock_nanosleep.
    #[arg(long)]
    pub deadline_yield: bool,
    /// Pin to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Refuse to run without a real-time policy.
    #[arg(long)]
    pub require_rt: bool,
    /// Print JSON instead of the cyclictest-style text.
    #[arg(long)]
    pub json: bool,
}

/// Parses `60s`, `500ms`, `2m`, `1.5` (seconds).
pub fn parse_duration(s: &str) -> Result<std::time::Duration, String> {
    let s = s.trim();
    let (num, scale) = if let Some(n) = s.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = s.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1.0)
    } else if let Some(n) = s.strip_suffix('m') {
        (n, 60.0)
    } else if let Some(n) = s.strip_suffix('h') {
        (n, 3600.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: expected a duration like 60s, 500ms or 2m"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("`{s}`: expected a positive duration"));
    }
    Ok(std::time::Duration::from_secs_f64(v * scale))
}

/// Exit code when a run was stopped by SIGINT/SIGTERM (after the safe ramp-down).
pub const EXIT_INTERRUPTED: u8 = 130;

fn run_main(args: RunArgs) -> Result<ExitCode, ExitCode> {
    use crate::rt_loop::{self, RunError, RunOverrides};
    let mut cfg = load(&args.config)?;
    let overrides = RunOverrides {
        policy: args.policy,
        priority: args.priority,
        require_rt: args.require_rt,
        duration_s: args.duration,
        log_path: args.log,
        no_log: args.no_log,
        cpu: args.cpu,
    };
    let config_error = |e: RunError| {
        eprintln!("rt-runner: {e}");
        ExitCode::from(match e {
            RunError::Config(_) => EXIT_CONFIG,
            RunError::Runtime(_) => EXIT_FAULT,
        })
    };
    rt_loop::apply_overrides(&mut cfg, &overrides).map_err(config_error)?;
    rt_loop::install_stop_handlers();
    let report = rt_loop::run(&cfg, !args.json).map_err(config_error)?;
    if args.json {
        println!("{}", report.to_json());
    } else {
        print!("{}", report.to_text());
    }
    let reason = report.end_reason;
    if reason.is_fault() {
        eprintln!(
            "rt-runner: run ended in the safe state after a fault: {}",
            reason.as_str()
        );
        return Ok(ExitCode::from(EXIT_FAULT));
    }
    if reason == crate::bench::SafeReason::Stopped {
        return Ok(ExitCode::from(EXIT_INTERRUPTED));
    }
    Ok(ExitCode::SUCCESS)
}

fn jitter_main(a: JitterArgs) -> Result<ExitCode, ExitCode> {
    use crate::config::PolicyName;
    use crate::jitter::{run_jitter, JitterOptions};
    use crate::sched::{RtRequest, SchedPolicy, WakeMode};
    let period_ns = a.interval_us * 1000;
    if a.interval_us == 0
        || !(1..=99).contains(&a.priority)
        || (a.policy == PolicyName::Deadline && (a.runtime_us == 0 || a.runtime_us > a.interval_us))
    {
        eprintln!("rt-runner: jitter: expected --interval-us > 0, --priority 1..=99 and 0 < --runtime-us <= --interval-us");
        return Err(ExitCode::from(EXIT_CONFIG));
    }
    let mut rt = match a.policy {
        PolicyName::Fifo => RtRequest::fifo(a.priority),
        PolicyName::Deadline => RtRequest {
            fallback_fifo_priority: a.priority,
            ..RtRequest::deadline(a.runtime_us * 1000, period_ns)
        },
        PolicyName::Other => RtRequest {
            policy: SchedPolicy::Other,
            ..RtRequest::fifo(a.priority)
        },
    };
    rt.cpu_affinity = a.cpu.map(|c| vec![c]);
    rt.require_rt = a.require_rt;
    let opts = JitterOptions {
        duration: a.duration,
        period_ns,
        rt,
        wake_mode: if a.deadline_yield {
            WakeMode::DeadlineYield
        } else {
            WakeMode::AbsoluteSleep
        },
        cpu_dma_latency_zero: true,
    };
    crate::rt_loop::install_stop_handlers();
    match run_jitter(&opts, crate::rt_loop::stop_flag()) {
        Ok(report) => {
            if a.json {
                println!("{}", report.to_json_string());
            } else {
                print!("{}", report.cyclictest_text());
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("rt-runner: jitter: {e}");
            Err(ExitCode::from(EXIT_FAULT))
        }
    }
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
        Command::Run(args) => run_main(args),
        Command::Jitter(args) => jitter_main(args),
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
                println!(
                    "\n{} cases in {:.1} ms wall time",
                    results.len(),
                    wall.as_secs_f64() * 1e3
                );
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
        Command::RigSim(args) => Ok(crate::can::rig_sim::main(&args)),
        Command::Latency(args) => Ok(crate::can::latency::main(&args)),
        Command::SlewVerify(args) => Ok(crate::can::slew_verify::main(&args)),
        Command::Controller(args) => Ok(crate::shm::controller_proc::main(&args)),
        Command::ShmRig(args) => Ok(crate::shm::rig_proc::main(&args)),
        Command::ShmBench(args) => Ok(crate::shm::roundtrip::main(&args)),
        Command::ShmEcho(args) => Ok(crate::shm::roundtrip::echo_main(&args)),
    }
}
