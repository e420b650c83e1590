//! `rt-runner controller CONFIG`: the configured control law (skyhook-PID, LQR or LQG)
//! in its own process, answering the runner's sensor samples over iceoryx2.

use controller::SuspensionSensors;

use crate::cmd::args::PeerArgs;
use crate::process::CmdResult;
use crate::rt::{monotonic_now_ns, sleep_until_ns};
use crate::transport::shm::peer::ServeEnd;
use crate::transport::shm::service::{Role, ServiceNames};
use crate::transport::shm::wire::{
    controller_fingerprint, ActuatorCommandSample, SensorFeedbackSample, ABI_VERSION,
};

/// Options of `rt-runner controller`.
#[derive(Debug, clap::Args)]
pub struct ControllerArgs {
    /// Config, bench id and scheduling.
    #[command(flatten)]
    pub peer: PeerArgs,
    /// Always block on the runner's notification instead of spinning in a window around
    /// the expected sample (less CPU, ~25 µs slower).
    #[arg(long)]
    pub no_spin: bool,
    /// Test option: delay answers by this many µs (forces late answers).
    #[arg(long, value_name = "US", default_value_t = 0)]
    pub answer_delay_us: u64,
    /// Test option: delay only every M-th answer (1 = all).
    #[arg(long, value_name = "M", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub delay_every: u64,
}

/// Runs `rt-runner controller`. Exit codes: 0 the runner finished, 1 the runner died or
/// never came, 2 refused (bench id in use, configuration mismatch, bad config), 128 + N
/// stopped by signal N (130 SIGINT, 143 SIGTERM).
pub fn main(args: &ControllerArgs) -> CmdResult {
    let tag = "rt-runner controller";
    let (cfg, setup) = args.peer.load()?;
    let bench_id = cfg.run.bench_id.clone();
    let names = ServiceNames::new(&bench_id);
    let spec = args.peer.spec(
        &cfg,
        &setup,
        Role::Controller,
        (names.controller_sensor, names.controller_command),
        controller_fingerprint(&setup),
        !args.no_spin,
    );
    // The same law, built the same way, as the runner would run in process: the sample
    // carries everything any of them reads.
    let mut law = setup.control_law();
    let fingerprint = spec.fingerprint;
    let (delay_ns, every) = (args.answer_delay_us * 1000, args.delay_every);
    let mut delayed = 0u64;
    let (end, stats) = args
        .peer
        .serve(tag, &cfg, &spec, |s: &SensorFeedbackSample, rx_ns| {
            let out = law.update(&SuspensionSensors {
                body_corner_velocity_mps: s.body_corner_velocity_mps,
                suspension_velocity_mps: s.suspension_velocity_mps,
                state: s.state,
                actuator_force_n: s.actuator_force_n,
                measurements: s.measurements,
            });
            if delay_ns > 0 && (s.seq + 1).is_multiple_of(every) {
                // A sleep, not a spin: a forced-late controller must not hog a CPU the
                // runner needs.
                sleep_until_ns(rx_ns + delay_ns);
                delayed += 1;
            }
            let t = &out.terms;
            ActuatorCommandSample {
                abi_version: ABI_VERSION,
                seq: s.seq,
                runner_mono_ns: s.runner_mono_ns,
                peer_rx_mono_ns: rx_ns,
                peer_tx_mono_ns: monotonic_now_ns(),
                config_fingerprint: fingerprint,
                force_n: out.force_request_n,
                enabled: [1, 1],
                reserved: [0; 6],
                flags: 0,
                error_mps: [t[0].error, t[1].error],
                p_n: [t[0].p, t[1].p],
                i_n: [t[0].i, t[1].i],
                d_n: [t[0].d, t[1].d],
                unsaturated_n: [t[0].unsaturated, t[1].unsaturated],
            }
        });
    let counts = format!(
        "served {} cycles, {} answers delayed by --answer-delay-us, {} requests received late (longest {:.0} µs after publish), {} sequence gaps, {} publish failures",
        stats.served,
        delayed,
        stats.late_rx,
        stats.max_rx_delay_ns as f64 / 1e3,
        stats.seq_gaps,
        stats.tx_failed
    );
    report(tag, &bench_id, &end, &counts)
}

/// Prints how a peer process ended and returns its exit code.
pub(crate) fn report(tag: &str, bench_id: &str, end: &ServeEnd, counts: &str) -> CmdResult {
    match end {
        ServeEnd::Stopped => crate::process::stderr_line(format_args!(
            "{tag}: bench '{bench_id}': the runner finished; {counts}"
        )),
        ServeEnd::Interrupted => crate::process::stderr_line(format_args!(
            "{tag}: bench '{bench_id}': stopped by a signal; {counts}"
        )),
        ServeEnd::InUse(m) | ServeEnd::Mismatch(m) => {
            crate::process::stderr_line(format_args!("{tag}: {m}"))
        }
        ServeEnd::RunnerLost(m) | ServeEnd::NoRunner(m) | ServeEnd::Failed(m) => {
            crate::process::stderr_line(format_args!("{tag}: error: {m}; {counts}"))
        }
    }
    Ok(end.exit())
}
