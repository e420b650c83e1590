//! [`ShmActuators`]: the rig over iceoryx2 (`rt-runner shm-rig`), for benches without CAN.

use controller::{ActuatorCommand, HydraulicPressure};

use super::exchange::{Exchange, ExchangeSpec, PeerStats};
use super::service::Role;
use super::watch::PeerHandle;
use super::wire::{
    rig_fingerprint, ActuatorCommandSample, ActuatorFeedbackSample, FLAG_PRESSURE_LOW,
    FLAG_RIG_SAFE_STATE, FLAG_RUNNER_FAULT,
};
use super::ShmLinkConfig;
use crate::config::ModelSetup;
use crate::rt::monotonic_now_ns;
use crate::transport::{
    ActuatorFeedback, ActuatorLink, LinkFault, LinkStats, RigMode, RigReport, RigState,
};

/// Counters of the rig exchange (reported at the end, never logged per cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ShmActuatorCounters {
    /// Commands published.
    pub commands: u64,
    /// Feedback samples for the expected command inside the budget.
    pub feedback: u64,
    /// Feedback samples of older commands drained (arrived after their deadline).
    pub stale: u64,
    /// Cycles without feedback for the previous command.
    pub missed: u64,
    /// Misses reported as `PeerLost` because the rig process was dead or gone.
    pub peer_lost: u64,
    /// Feedback with a `seq` from the future, or non-finite force.
    pub invalid: u64,
    /// Feedback samples the rig flagged: it saw a command outside its envelope.
    pub rig_envelope_violations: u64,
    /// Commands this link's own envelope guard had to change (expected 0: the bench's
    /// envelope already limits them).
    pub guard_adjusted: u64,
    /// Publish failures.
    pub tx_failed: u64,
}

/// The rig over iceoryx2, with the timing of [`crate::transport::InProcessActuators`]:
/// the command written in cycle k is applied by the rig right away and its measured
/// force is what `read_feedback` returns at the start of cycle k+1. So a run with the shm
/// rig computes the same metrics as an in-process run of the same config.
pub struct ShmActuators {
    x: Exchange<ActuatorCommandSample, ActuatorFeedbackSample>,
    budget_ns: u64,
    max_force_n: f64,
    max_step_n: f64,
    last_command_seq: Option<u64>,
    /// When the newest command was published (its `runner_mono_ns`), ns.
    last_sent_ns: u64,
    /// The round trip of the last fresh answer, ns.
    round_trip_ns: Option<u64>,
    /// The loop period, ns.
    period_ns: u64,
    last_force_n: [f64; 2],
    last_enabled: [bool; 2],
    /// The bench latched a fault: every command carries `FLAG_RUNNER_FAULT`.
    runner_fault: bool,
    counters: ShmActuatorCounters,
}

impl ShmActuators {
    /// Connects to the shm rig of `link.bench_id` (waiting up to
    /// `link.connect_timeout_ms`) and checks it models the same actuators.
    pub fn connect(
        link: &ShmLinkConfig,
        setup: &ModelSetup,
        peer: PeerHandle,
    ) -> Result<Self, super::exchange::ConnectError> {
        let spec = ExchangeSpec::to_peer(link, Role::Rig, rig_fingerprint(setup));
        let a = &setup.actuator;
        Ok(Self {
            x: Exchange::connect(spec, peer)?,
            budget_ns: link.budget_us * 1000,
            max_force_n: a.max_force_n,
            max_step_n: a.max_slew_n_per_s * setup.dt_s,
            last_command_seq: None,
            last_sent_ns: 0,
            round_trip_ns: None,
            period_ns: (setup.dt_s * 1e9) as u64,
            last_force_n: [0.0; 2],
            last_enabled: [false; 2],
            runner_fault: false,
            counters: ShmActuatorCounters::default(),
        })
    }

    /// The rig's state from a feedback sample's flags. The shm rig has no heartbeat of
    /// its own: its answer to every command is one, so it counts as fresh.
    fn rig_report(&self, flags: u32) -> RigReport {
        let mut r = RigReport::following(
            &ActuatorCommand {
                force_n: self.last_force_n,
                enabled: self.last_enabled,
            },
            u64::MAX,
        );
        if flags & FLAG_RIG_SAFE_STATE != 0 {
            r.heartbeat.state = RigState::SafeState;
            r.mode = [RigMode::Disabled; 2];
            r.enabled = [false; 2];
        }
        if flags & FLAG_PRESSURE_LOW != 0 {
            r.pressure = HydraulicPressure::Low;
        }
        r
    }

    /// Counters so far.
    pub fn counters(&self) -> &ShmActuatorCounters {
        &self.counters
    }
}

impl ActuatorLink for ShmActuators {
    #[inline]
    fn read_feedback(
        &mut self,
        _cycle: u64,
        deadline_ns: u64,
    ) -> Result<ActuatorFeedback, LinkFault> {
        self.round_trip_ns = None;
        let Some(want) = self.last_command_seq else {
            // Nothing commanded yet: an actuator at rest, exactly what the in-process
            // model returns for its first step.
            return Ok(ActuatorFeedback::default());
        };
        let read_start_ns = monotonic_now_ns();
        let until = deadline_ns.min(read_start_ns + self.budget_ns);
        loop {
            if let Ok(Some(f)) = self.x.subscriber.receive() {
                let (seq, force, flags) = (f.seq, f.measured_force_n, f.flags);
                drop(f);
                if seq == want {
                    if flags & super::wire::FLAG_ENVELOPE_VIOLATION != 0 {
                        self.counters.rig_envelope_violations += 1;
                    }
                    if !(force[0].is_finite() && force[1].is_finite()) {
                        self.counters.invalid += 1;
                        return Err(LinkFault::Invalid);
                    }
                    self.counters.feedback += 1;
                    self.x.answer_pending = false;
                    self.round_trip_ns = Some(crate::transport::measured_round_trip_ns(
                        self.last_sent_ns,
                        monotonic_now_ns(),
                        read_start_ns,
                        self.period_ns,
                    ));
                    return Ok(ActuatorFeedback {
                        measured_force_n: force,
                        rig: self.rig_report(flags),
                    });
                }
                if seq < want || flags & super::wire::FLAG_HELLO != 0 {
                    self.counters.stale += 1;
                } else {
                    self.counters.invalid += 1;
                }
                continue;
            }
            if monotonic_now_ns() >= until {
                break;
            }
            core::hint::spin_loop();
        }
        self.counters.missed += 1;
        self.x.answer_pending = true;
        self.x.peer.poke();
        if self.x.peer.is_lost() {
            self.counters.peer_lost += 1;
            return Err(LinkFault::PeerLost);
        }
        Err(LinkFault::NoNewData)
    }

    #[inline]
    fn write_command(&mut self, cycle: u64, command: &ActuatorCommand) -> Result<(), LinkFault> {
        // Last line of defence: whatever the caller did, nothing outside the force/slew
        // envelope leaves this process. A valid command passes bit for bit, so metrics
        // stay identical to the in-process rig.
        let mut force_n = command.force_n;
        for (f, last) in force_n.iter_mut().zip(self.last_force_n) {
            let inside = f.is_finite()
                && f.abs() <= self.max_force_n
                && (*f - last).abs() <= self.max_step_n * (1.0 + 1e-9);
            if !inside {
                let r = if f.is_finite() { *f } else { 0.0 };
                *f = r
                    .clamp(last - self.max_step_n, last + self.max_step_n)
                    .clamp(-self.max_force_n, self.max_force_n);
                self.counters.guard_adjusted += 1;
            }
        }
        let sent_ns = monotonic_now_ns();
        let sample = ActuatorCommandSample {
            seq: cycle,
            runner_mono_ns: sent_ns,
            config_fingerprint: self.x.spec.fingerprint,
            force_n,
            enabled: command.enabled.map(u8::from),
            flags: if self.runner_fault {
                FLAG_RUNNER_FAULT
            } else {
                0
            },
            ..Default::default()
        };
        let sent = match self.x.publisher.loan_uninit() {
            Ok(s) => s.write_payload(sample).send().is_ok(),
            Err(_) => false,
        };
        if !sent {
            self.counters.tx_failed += 1;
            return Err(LinkFault::TxFailed);
        }
        let _ = self.x.notifier.notify();
        self.counters.commands += 1;
        self.last_command_seq = Some(cycle);
        self.last_sent_ns = sent_ns;
        self.last_force_n = force_n;
        self.last_enabled = command.enabled;
        Ok(())
    }

    fn round_trip_ns(&self) -> Option<u64> {
        self.round_trip_ns
    }

    fn name(&self) -> &'static str {
        "shm"
    }

    fn stats(&self) -> LinkStats {
        LinkStats::ShmActuators(ShmActuatorStats {
            peer: self.x.peer_stats(),
            feedback_budget_us: self.budget_ns / 1000,
            counters: self.counters,
            last_command_n: self.last_force_n,
            heap_allocations_per_cycle: 1,
        })
    }

    fn report_fault(&mut self) {
        self.runner_fault = true;
    }

    fn shutdown(&mut self) {
        self.x.stop();
    }
}

/// End-of-run statistics of [`ShmActuators`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct ShmActuatorStats {
    /// The exchange and its peer.
    #[serde(flatten)]
    pub peer: PeerStats,
    /// How long a cycle waits for the rig's feedback, µs.
    pub feedback_budget_us: u64,
    /// Every counter of the link.
    pub counters: ShmActuatorCounters,
    /// The last force commanded, N.
    pub last_command_n: [f64; 2],
    /// iceoryx2's loan per published sample.
    pub heap_allocations_per_cycle: u32,
}
