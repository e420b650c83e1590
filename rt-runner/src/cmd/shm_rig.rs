//! `rt-runner shm-rig CONFIG`: the hydraulic rig emulated in its own process over
//! iceoryx2, for benches without CAN. Each command is applied to the
//! [`controller::ActuatorModel`] (lag, saturation, slew from `[actuator]`) and answered
//! with the measured force, exactly as the in-process actuators do.

use controller::ActuatorModel;

use crate::cmd::args::PeerArgs;
use crate::cmd::controller::report;
use crate::process::CmdResult;
use crate::rt::monotonic_now_ns;
use crate::transport::shm::service::{Role, ServiceNames};
use crate::transport::shm::wire::{
    rig_fingerprint, ActuatorCommandSample, ActuatorFeedbackSample, FLAG_ENVELOPE_VIOLATION,
};

/// Options of `rt-runner shm-rig`.
#[derive(Debug, clap::Args)]
pub struct ShmRigArgs {
    /// Config, bench id and scheduling.
    #[command(flatten)]
    pub peer: PeerArgs,
    /// Spin in a window around the expected command instead of blocking on the
    /// runner's notification. The answer has a whole period, so blocking is the default.
    #[arg(long)]
    pub spin: bool,
}

/// Runs `rt-runner shm-rig`. Exit codes as `rt-runner controller`.
pub fn main(args: &ShmRigArgs) -> CmdResult {
    let tag = "rt-runner shm-rig";
    let (cfg, setup) = args.peer.load()?;
    let bench_id = cfg.run.bench_id.clone();
    let names = ServiceNames::new(&bench_id);
    let spec = args.peer.spec(
        &cfg,
        Role::Rig,
        (names.rig_command, names.rig_feedback),
        rig_fingerprint(&setup),
        args.spin,
    );
    let limits = setup.actuator;
    let mut models = [
        ActuatorModel::new(limits, setup.dt_s),
        ActuatorModel::new(limits, setup.dt_s),
    ];
    let max_step_n = limits.max_slew_n_per_s * setup.dt_s;
    let mut prev_setpoint_n = [0.0f64; 2];
    let mut violations = 0u64;
    let fingerprint = spec.fingerprint;
    let (end, stats) = args
        .peer
        .serve(tag, &cfg, &spec, |c: &ActuatorCommandSample, _rx_ns| {
            let mut flags = 0;
            let mut measured = [0.0; 2];
            for i in 0..2 {
                let f = c.force_n[i];
                // The runner guarantees the envelope; a rig still checks what it gets.
                let inside = f.is_finite()
                    && f.abs() <= limits.max_force_n
                    && (f - prev_setpoint_n[i]).abs() <= max_step_n * (1.0 + 1e-9);
                if !inside {
                    flags |= FLAG_ENVELOPE_VIOLATION;
                    violations += 1;
                }
                let f = if f.is_finite() { f } else { 0.0 };
                prev_setpoint_n[i] = f;
                // A disabled actuator produces no force command (as in-process).
                let cmd = if c.enabled[i] != 0 { f } else { 0.0 };
                measured[i] = models[i].step(cmd);
            }
            ActuatorFeedbackSample {
                seq: c.seq,
                runner_mono_ns: c.runner_mono_ns,
                rig_mono_ns: monotonic_now_ns(),
                config_fingerprint: fingerprint,
                measured_force_n: measured,
                flags,
                reserved: 0,
            }
        });
    let counts = format!(
        "applied {} commands, {} envelope violations, {} sequence gaps, {} publish failures; final force {:.1} / {:.1} N",
        stats.served,
        violations,
        stats.seq_gaps,
        stats.tx_failed,
        models[0].force_n(),
        models[1].force_n()
    );
    report(tag, &bench_id, &end, &counts)
}
