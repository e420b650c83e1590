//! Command-line interface: parse, dispatch to `crate::cmd`, and map the result to the
//! exit code in one place.

use std::io::Write as _;
use std::process::ExitCode;

use clap::{CommandFactory as _, Parser, Subcommand};

use crate::cmd;
use crate::process::CmdResult;

/// halfcar-hil: real-time HIL bench runner for active half-car suspension.
#[derive(Debug, Parser)]
#[command(name = "rt-runner", version = crate::log::metadata::VERSION_LINE, about, long_about = None)]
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
    /// Exit codes: 0 completed, 1 fault (lost feedback/controller, overruns with `overrun = "abort"`,
    /// a failed log with `log.on_error = "stop"`, a trip in any phase), 2 refused (bad config, log path
    /// in use or existing, nothing ran), 128 + N stopped by signal N (130 SIGINT, 143 SIGTERM; SIGHUP,
    /// SIGQUIT, SIGUSR1/2, SIGALRM, SIGXCPU… all ramp to the safe state first), 74 the report could not
    /// be written to stdout (closed pipe, full disk).
    Run(cmd::run::RunArgs),
    /// Write an HTML report (inline SVG, no network) and standalone SVG figures from a
    /// run's MCAP log, complete or truncated; `--against` overlays a second run.
    Report(cmd::report::ReportArgs),
    /// Show what a run's MCAP log holds, like `mcap info`: duration and times, channels with
    /// message counts, metadata and tags, attachments, end reason, trips, dropped records.
    /// Exit codes: 0 shown, 2 refused (not a regular file, not a halfcar-hil log, no cycle).
    Info(cmd::info::InfoArgs),
    /// A regression gate between two results (a run's --json or MCAP log, a plan.json, a
    /// study's output directory): tolerances per metric path from --tol, a table of what
    /// moved, --junit. Exit codes: 0 no regression, 1 a regression, 2 refused (bad input,
    /// naming the file and key).
    Compare(cmd::compare::CompareArgs),
    /// Print a complete, commented bench config (every section `run` needs) to stdout.
    Example(cmd::example::ExampleArgs),
    /// Measure timer wake-up jitter with the loop alone (no plant), comparable with
    /// `cyclictest -m -p PRIO -i PERIOD`.
    Jitter(cmd::jitter::JitterArgs),
    /// Print the modal analysis (natural frequencies, mode shapes, damping) next to the paper's Table 5.
    Modes(cmd::modes::ModesArgs),
    /// Print the delay margin (extra loop delay, cycles and ms) and the gain margins on the
    /// actuator channel of the config's designed loop (`--all-laws`: LQR, LQG and
    /// skyhook-PID on the same car and actuator). Exit codes: 0 done, 2 refused (a bad
    /// config, or a nominal loop that is already unstable).
    Margins(cmd::margins::MarginsArgs),
    /// Run the paper's test matrix offline (as fast as the CPU allows) and compare with Table 10.
    Matrix(cmd::matrix::MatrixArgs),
    /// Run the Table 9 sensitivity study (mass, stiffness, damping) on all cores; PASS/FAIL per case.
    Sweep(cmd::sweep::SweepArgs),
    /// Run a Monte Carlo or design-of-experiments study over any numeric config key on all
    /// cores, or one shard of it (`--shard K/N`); `study merge DIR --study FILE` joins the
    /// shards. Exit codes: 0 every case ran, 1 a case diverged or was invalid, 2 refused.
    Study(cmd::study::StudyArgs),
    /// Search a control law's parameters (LQR weights or skyhook-PID gains) over the matrix
    /// speeds, offline and deterministic; `--evaluate` only measures a config against passive.
    Tune(cmd::tune::TuneArgs),
    /// Emulate the hydraulic rig on a CAN interface (actuator model, fault injection).
    // Boxed: its many fault-injection flags make it several times larger than the
    // other variants.
    RigSim(Box<cmd::rig_sim::RigSimArgs>),
    /// Emulate a controller ECU on a CAN interface for `run.controller = "can"`: the
    /// config's control law on the sensor frames alone, with fault injection.
    EcuSim(cmd::ecu_sim::EcuSimArgs),
    /// Measure command → rig → feedback round trips over CAN against a raw-socket baseline.
    Latency(cmd::latency::LatencyArgs),
    /// Characterise the rig with step, ramp and chirp commands; PASS/FAIL per limit.
    SlewVerify(cmd::slew_verify::SlewVerifyArgs),
    /// Identify the rig's actuators: a chirp or multisine per axle through the bench (armed
    /// like `run`), H1 and coherence, a gain/order/delay fit, `actuator-identified.toml`
    /// and a Bode report. Exit codes: 0 every criterion passed (model written), 1 a
    /// criterion failed or a fault, 2 refused, 128 + N stopped by signal N.
    Identify(cmd::identify::IdentifyArgs),
    /// Check the rig's own watchdog: silent and corrupted-CRC runners must take it to a
    /// latched safe state within a limit; PASS/FAIL per case.
    WatchdogVerify(cmd::watchdog_verify::WatchdogVerifyArgs),
    /// Run the configured control law (skyhook-PID, LQR or LQG) in its own process for
    /// `run.controller = "shm"` (iceoryx2).
    ///
    /// Start it with the runner's config, before or after `rt-runner run`. Exit codes: 0 the
    /// runner finished, 1 the runner died or never came, 2 refused (bench id in use, config
    /// mismatch), 128 + N stopped by signal N (130 SIGINT, 143 SIGTERM).
    Controller(cmd::controller::ControllerArgs),
    /// Emulate the hydraulic rig over iceoryx2 for a runner with `run.actuators = "shm"`.
    ShmRig(cmd::shm_rig::ShmRigArgs),
    /// Measure the runner ↔ controller round trip over iceoryx2 against a bare ping-pong.
    ShmBench(cmd::shm_bench::ShmBenchArgs),
    /// Run a test plan unattended: its steps (runs, stimuli, rig verifications, operator
    /// confirmations) in order, each judged by its acceptance criteria, with one MCAP per
    /// step, `plan.json`, `junit.xml` and `index.html`. Exit codes: 0 every step passed, 1 a
    /// criterion failed or a step faulted, 2 the plan was refused at load (nothing ran),
    /// 128 + N stopped by signal N.
    Test(cmd::test_plan::TestArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell) to stdout.
    Completions(cmd::docs_gen::CompletionsArgs),
    /// Print the manual page (roff) to stdout, or write one page per subcommand with `--out DIR`.
    Manpage(cmd::docs_gen::ManpageArgs),
    /// Print the JSON Schema of a bench config (or of a vehicle file) to stdout: the one shipped
    /// as `bench-configs/bench-config.schema.json`, which editors with taplo use to complete and
    /// check keys.
    Schema(cmd::docs_gen::SchemaArgs),
    /// The echo peer of `shm-bench` (started by it).
    #[command(hide = true)]
    ShmEcho(cmd::shm_bench::ShmEchoArgs),
}

impl Command {
    /// The prefix of this command's error messages on stderr.
    fn tag(&self) -> &'static str {
        match self {
            Command::Run(_)
            | Command::Example(_)
            | Command::Report(_)
            | Command::Info(_)
            | Command::Compare(_)
            | Command::Jitter(_)
            | Command::Modes(_)
            | Command::Margins(_)
            | Command::Matrix(_)
            | Command::Sweep(_)
            | Command::Study(_)
            | Command::Tune(_)
            | Command::Completions(_)
            | Command::Manpage(_)
            | Command::Schema(_) => "rt-runner",
            Command::RigSim(_) => "rt-runner rig-sim",
            Command::EcuSim(_) => "rt-runner ecu-sim",
            Command::Latency(_) => "rt-runner latency",
            Command::SlewVerify(_) => "rt-runner slew-verify",
            Command::Identify(_) => "rt-runner identify",
            Command::WatchdogVerify(_) => "rt-runner watchdog-verify",
            Command::Controller(_) => "rt-runner controller",
            Command::ShmRig(_) => "rt-runner shm-rig",
            Command::ShmBench(_) => "rt-runner shm-bench",
            Command::ShmEcho(_) => "rt-runner shm-echo",
            Command::Test(_) => "rt-runner test",
        }
    }

    fn dispatch(&self) -> CmdResult {
        match self {
            Command::Run(a) => cmd::run::main(a),
            Command::Example(a) => cmd::example::main(a),
            Command::Report(a) => cmd::report::main(a),
            Command::Info(a) => cmd::info::main(a),
            Command::Compare(a) => cmd::compare::main(a),
            Command::Jitter(a) => cmd::jitter::main(a),
            Command::Modes(a) => cmd::modes::main(a),
            Command::Margins(a) => cmd::margins::main(a),
            Command::Matrix(a) => cmd::matrix::main(a),
            Command::Sweep(a) => cmd::sweep::main(a),
            Command::Study(a) => cmd::study::main(a),
            Command::Tune(a) => cmd::tune::main(a),
            Command::RigSim(a) => cmd::rig_sim::main(a),
            Command::EcuSim(a) => cmd::ecu_sim::main(a),
            Command::Latency(a) => cmd::latency::main(a),
            Command::SlewVerify(a) => cmd::slew_verify::main(a),
            Command::Identify(a) => cmd::identify::main(a),
            Command::WatchdogVerify(a) => cmd::watchdog_verify::main(a),
            Command::Controller(a) => cmd::controller::main(a),
            Command::ShmRig(a) => cmd::shm_rig::main(a),
            Command::ShmBench(a) => cmd::shm_bench::main(a),
            Command::ShmEcho(a) => cmd::shm_bench::echo_main(a),
            Command::Test(a) => cmd::test_plan::main(a),
            Command::Completions(a) => cmd::docs_gen::completions(a, Cli::command()),
            Command::Manpage(a) => cmd::docs_gen::manpage(a, Cli::command()),
            Command::Schema(a) => cmd::docs_gen::schema(a),
        }
    }
}

/// The whole program: installs the stop handlers, parses the command line and runs it.
/// The one place the handlers are installed (the `rt-runner` binary and the vcan
/// suite's copy of it both call this).
///
/// The handlers come first, before the arguments are parsed or any config is read: from
/// here on a signal (see [`crate::process::STOP_SIGNALS`]) is a safe stop with exit code
/// 128 + its number, never the default action that kills the process with the actuators enabled.
pub fn main() -> ExitCode {
    crate::process::install_stop_handlers();
    main_with(Cli::parse())
}

/// Runs a parsed command line; returns the process exit code. The only place where a
/// command's result becomes an exit code and its error reaches stderr.
///
/// It does not install the stop handlers: an embedder that calls it instead of [`main`]
/// must call [`crate::process::install_stop_handlers`] first, before parsing, or a stop
/// signal takes its default action (no safe stop).
pub fn main_with(cli: Cli) -> ExitCode {
    match cli.command.dispatch() {
        Ok(exit) => exit.into(),
        Err(e) => {
            // An empty message is a deliberately quiet exit (stdout closed by its reader).
            if !e.msg.is_empty() {
                let _ = writeln!(std::io::stderr(), "{}: {}", cli.command.tag(), e.msg);
            }
            ExitCode::from(e.exit)
        }
    }
}
