//! `rt-runner shm-rig CONFIG`: the hydraulic rig emulated in its own process over
//! iceoryx2, for benches without CAN. Each command is applied to the
//! [`controller::ActuatorModel`] (lag, saturation, slew from `[actuator]`) and answered
//! with the measured force, exactly as the in-process actuators do.

use std::path::PathBuf;
use std::process::ExitCode;

use controller::ActuatorModel;

use super::controller_proc::report;
use super::peer::{apply_peer_rt, peer_rt_request, serve, PeerSpec, EXIT_REFUSED};
use super::service::{PeerWait, Role, ServiceNames};
use super::wire::{
    rig_fingerprint, ActuatorCommandSample, ActuatorFeedbackSample, FLAG_ENVELOPE_VIOLATION,
};
use crate::config::PolicyName;
use crate::sched::monotonic_now_ns;

/// Options of `rt-runner shm-rig`.
#[derive(Debug, clap::Args)]
pub struct ShmRigArgs {
    /// Bench config (TOML): the same file the runner uses (`-` reads it from stdin).
    pub config: PathBuf,
    /// Bench id, overriding `run.bench_id`.
    #[arg(long)]
    pub bench_id: Option<String>,
    /// Scheduling policy (default: the config's; `deadline` runs as `fifo`).
    #[arg(long, value_enum)]
    pub policy: Option<PolicyName>,
    /// SCHED_FIFO priority (default: one below `scheduling.priority`).
    #[arg(long)]
    pub priority: Option<i32>,
    /// Pin to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Spin in a window around the expected command instead of blocking on the
    /// runner's notification. The answer has a whole period, so blocking is the default.
    #[arg(long)]
    pub spin: bool,
}

/// Runs `rt-runner shm-rig`. Exit codes as `rt-runner controller`.
pub fn main(args: &ShmRigArgs) -> ExitCode {
    let tag = "rt-runner shm-rig";
    let (cfg, setup) = match super::load_peer_config(&args.config, args.bench_id.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{tag}: {e}");
            return ExitCode::from(EXIT_REFUSED);
        }
    };
    let bench_id = cfg.run.bench_id.clone();
    let names = ServiceNames::new(&bench_id);
    let period_ns = cfg.run.period_us * 1000;
    let spec = PeerSpec {
        bench_id: bench_id.clone(),
        role: Role::Rig,
        request_service: names.rig_command,
        answer_service: names.rig_feedback,
        fingerprint: rig_fingerprint(&setup),
        connect_timeout_ns: cfg.shm.connect_timeout_ms * 1_000_000,
        runner_timeout_ns: cfg.shm.peer_timeout_ms * 1_000_000,
        wait: PeerWait::new(
            args.spin,
            period_ns,
            cfg.shm.spin_lead_us * 1000,
            cfg.shm.answer_budget_us * 1000,
        ),
    };
    let limits = setup.actuator;
    let mut models = [
        ActuatorModel::new(limits, setup.dt_s),
        ActuatorModel::new(limits, setup.dt_s),
    ];
    let max_step_n = limits.max_slew_n_per_s * setup.dt_s;
    let mut prev_setpoint_n = [0.0f64; 2];
    let mut violations = 0u64;
    let rt_req = peer_rt_request(&cfg, args.policy, args.priority, args.cpu);
    let fingerprint = spec.fingerprint;
    crate::rt_loop::install_stop_handlers();
    let (end, stats) = serve(
        &spec,
        || {
            let rt = apply_peer_rt(&rt_req)?;
            eprintln!("{tag}: bench '{bench_id}', waiting for the runner; {rt}");
            Ok(())
        },
        crate::rt_loop::stop_flag(),
        |c: &ActuatorCommandSample, _rx_ns| {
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
        },
    );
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
