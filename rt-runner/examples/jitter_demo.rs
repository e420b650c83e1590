//! Stand-in for `rt-runner jitter` until the CLI exists; same flags and output.
//!
//! `cargo run --release -p rt-runner --example jitter_demo -- --duration 20 --policy fifo --priority 80 --json`

// Allowed: a standalone example binary prints and exits on its own, outside the CLI (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros, clippy::disallowed_methods)]

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use rt_runner::cmd::jitter::{run_jitter, JitterOptions};
use rt_runner::rt::{RtRequest, SchedPolicy, WakeMode, DEFAULT_PREFAULT_STACK_BYTES};

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Policy {
    Fifo,
    Deadline,
    Other,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Mode {
    Sleep,
    Yield,
}

#[derive(Debug, Parser)]
struct Args {
    /// Run time in seconds (`60` or `60s`).
    #[arg(long, default_value = "10", value_parser = parse_seconds)]
    duration: Duration,
    #[arg(long, value_enum, default_value = "fifo")]
    policy: Policy,
    #[arg(long, default_value_t = 80)]
    priority: i32,
    /// Loop period, µs.
    #[arg(long, default_value_t = 1000)]
    period_us: u64,
    /// SCHED_DEADLINE runtime, µs.
    #[arg(long, default_value_t = 200)]
    runtime_us: u64,
    #[arg(long, value_enum, default_value = "sleep")]
    wake: Mode,
    /// CPUs to pin to, e.g. `1` or `0,1`.
    #[arg(long, value_delimiter = ',')]
    cpus: Option<Vec<usize>>,
    /// Exit with an error unless a real-time policy is obtained.
    #[arg(long)]
    require_rt: bool,
    /// Print the JSON report instead of cyclictest-style text.
    #[arg(long)]
    json: bool,
}

fn parse_seconds(s: &str) -> Result<Duration, String> {
    s.trim_end_matches('s')
        .parse::<f64>()
        .map(Duration::from_secs_f64)
        .map_err(|e| e.to_string())
}

fn main() {
    let args = Args::parse();
    let period_ns = args.period_us * 1000;
    let policy = match args.policy {
        Policy::Fifo => SchedPolicy::Fifo {
            priority: args.priority,
        },
        Policy::Deadline => SchedPolicy::Deadline {
            runtime_ns: args.runtime_us * 1000,
            deadline_ns: period_ns,
            period_ns,
        },
        Policy::Other => SchedPolicy::Other,
    };
    let opts = JitterOptions {
        duration: args.duration,
        period_ns,
        rt: RtRequest {
            policy,
            cpu_affinity: args.cpus,
            lock_memory: true,
            require_rt: args.require_rt,
            prefault_stack_bytes: DEFAULT_PREFAULT_STACK_BYTES,
            fallback_fifo_priority: args.priority,
        },
        wake_mode: match args.wake {
            Mode::Sleep => WakeMode::AbsoluteSleep,
            Mode::Yield => WakeMode::DeadlineYield,
        },
        cpu_dma_latency_zero: true,
    };
    match run_jitter(&opts, &AtomicBool::new(false)) {
        Ok(report) if args.json => println!("{}", report.to_json_string()),
        Ok(report) => print!("{}", report.cyclictest_text()),
        Err(e) => {
            eprintln!("jitter: {e}");
            std::process::exit(1);
        }
    }
}
