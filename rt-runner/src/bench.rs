//! One bench cycle — read feedback → controller update → write commands → plant step →
//! log record — and the safety supervisor that wraps it. Used unchanged by the offline
//! matrix (unpaced) and the real-time loop (paced).

use controller::{ActuatorCommand, CommandEnvelope, ControllerOutput, SuspensionSensors};
use plant::{HalfCarModel, HalfCarPlant, MetricSample, MetricsAccumulator, RideMetrics, RoadInput};

use crate::config::ModelSetup;
use crate::log::record::{
    ActuatorRecord, CornerControlRecord, CycleRecord, PlantStateRecord, RoadRecord,
};
use crate::transport::{
    ActuatorLink, ControllerLink, InProcessActuators, InProcessController, LinkFault,
};

/// Where the bench is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchPhase {
    /// Normal closed-loop operation.
    Running,
    /// Ramping commands to zero at the slew limit (a fault, a stop request or the end).
    RampingDown,
    /// Commands at zero and actuators disabled.
    Safe,
}

/// Why the bench went to the safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafeReason {
    /// The run reached its configured duration.
    Completed,
    /// A stop was requested (SIGINT/SIGTERM).
    Stopped,
    /// Actuator feedback lost or invalid for too many cycles.
    FeedbackLost(LinkFault),
    /// The remote controller missed too many cycles.
    ControllerLost(LinkFault),
    /// Too many consecutive timing overruns (`overrun = "abort"`).
    Overruns,
    /// A transmit failure.
    TxFailed,
    /// The MCAP log could not be written (e.g. a full disk) with `log.on_error = "stop"`.
    LogFailed,
    /// The loop's timing collapsed: too many overruns, or plant time fell too far behind
    /// the wall clock (`[scheduling]` `max_overrun_ratio`, `max_time_slip_ms`).
    TimingCollapse,
}

impl SafeReason {
    /// True for reasons that must end the run with a non-zero exit code.
    pub fn is_fault(self) -> bool {
        !matches!(self, SafeReason::Completed | SafeReason::Stopped)
    }

    /// Machine name, for logs and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            SafeReason::Completed => "completed",
            SafeReason::Stopped => "stopped",
            SafeReason::FeedbackLost(_) => "feedback_lost",
            SafeReason::ControllerLost(_) => "controller_lost",
            SafeReason::Overruns => "overruns",
            SafeReason::TxFailed => "tx_failed",
            SafeReason::LogFailed => "log_failed",
            SafeReason::TimingCollapse => "timing_collapse",
        }
    }
}

/// Counters of everything abnormal, summarised at the end (never logged per cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BenchCounters {
    /// Cycles with no fresh actuator feedback.
    pub feedback_missing: u64,
    /// Cycles with invalid feedback.
    pub feedback_invalid: u64,
    /// Cycles the remote controller did not answer in time (last command held).
    pub controller_missed: u64,
    /// Commands clipped to the force limit.
    pub force_clipped: u64,
    /// Commands rate-limited by the slew envelope.
    pub slew_limited: u64,
    /// Non-finite controller outputs replaced by zero.
    pub non_finite: u64,
    /// Transmit failures.
    pub tx_failed: u64,
}

/// Limits for the safety supervisor.
#[derive(Debug, Clone, Copy)]
pub struct SafetyLimits {
    /// Consecutive bad-feedback cycles before the safe state.
    pub feedback_timeout_cycles: u32,
    /// Consecutive missed controller answers before the safe state.
    pub controller_timeout_cycles: u32,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        Self {
            feedback_timeout_cycles: 10,
            controller_timeout_cycles: 5,
        }
    }
}

/// The closed loop: plant, road, links, envelope, supervisor and live metrics.
pub struct Bench<A: ActuatorLink, C: ControllerLink> {
    plant: HalfCarPlant,
    road: RoadInput,
    actuators: A,
    controller: C,
    envelope: CommandEnvelope,
    metrics: MetricsAccumulator,
    safety: SafetyLimits,
    applied_force_n: [f64; 2],
    last_output: ControllerOutput,
    phase: BenchPhase,
    safe_reason: Option<SafeReason>,
    bad_feedback_run: u32,
    missed_controller_run: u32,
    counters: BenchCounters,
    cycle: u64,
    enabled: [bool; 2],
}

/// The in-process topology.
pub type InProcessBench = Bench<InProcessActuators, InProcessController>;

impl InProcessBench {
    /// An in-process bench for a resolved model.
    pub fn in_process(setup: &ModelSetup, safety: SafetyLimits) -> Self {
        let controller = InProcessController(setup.skyhook());
        Bench::new(
            setup,
            InProcessActuators::new(setup.actuator, setup.dt_s),
            controller,
            safety,
        )
    }
}

impl<A: ActuatorLink, C: ControllerLink> Bench<A, C> {
    /// Builds a bench with the given links. The setup must be validated.
    pub fn new(setup: &ModelSetup, actuators: A, controller: C, safety: SafetyLimits) -> Self {
        let model = HalfCarModel::new(&setup.vehicle);
        let envelope = CommandEnvelope::new(
            setup.actuator.max_force_n,
            setup.actuator.max_slew_n_per_s,
            setup.dt_s,
        )
        .expect("actuator limits validated with the config");
        Self {
            metrics: MetricsAccumulator::new(
                setup.vehicle.static_tyre_load_n(),
                setup.actuator.max_force_n,
            ),
            plant: HalfCarPlant::new(model, setup.dt_s),
            road: setup.road.clone(),
            actuators,
            controller,
            envelope,
            safety,
            applied_force_n: [0.0; 2],
            last_output: ControllerOutput::default(),
            phase: BenchPhase::Running,
            safe_reason: None,
            bad_feedback_run: 0,
            missed_controller_run: 0,
            counters: BenchCounters::default(),
            cycle: 0,
            enabled: [true; 2],
        }
    }

    /// Current phase.
    pub fn phase(&self) -> BenchPhase {
        self.phase
    }

    /// Why the bench left `Running`, if it has.
    pub fn safe_reason(&self) -> Option<SafeReason> {
        self.safe_reason
    }

    /// Abnormal-event counters.
    pub fn counters(&self) -> &BenchCounters {
        &self.counters
    }

    /// Ride metrics so far.
    pub fn metrics(&self) -> RideMetrics {
        self.metrics.finish()
    }

    /// Cycles run.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// The plant.
    pub fn plant(&self) -> &HalfCarPlant {
        &self.plant
    }

    /// The actuator link (for transport statistics).
    pub fn actuator_link(&self) -> &A {
        &self.actuators
    }

    /// The controller link (for transport statistics).
    pub fn controller_link(&self) -> &C {
        &self.controller
    }

    /// Ends both links once the bench is safe (tells peer processes the run is over).
    /// Call once, after reading their statistics.
    pub fn shutdown_links(&mut self) {
        self.actuators.shutdown();
        self.controller.shutdown();
    }

    /// Starts the ramp to zero (idempotent; the first reason is kept).
    pub fn request_safe_state(&mut self, reason: SafeReason) {
        if self.phase == BenchPhase::Running {
            self.phase = BenchPhase::RampingDown;
            self.safe_reason = Some(reason);
        }
    }

    /// Runs one cycle. `deadline_ns` bounds every wait inside it (CLOCK_MONOTONIC; the
    /// offline runs pass `u64::MAX`). Returns the record to log; `record.timing` is left
    /// for the caller.
    #[inline]
    pub fn cycle(&mut self, t_mono_ns: u64, deadline_ns: u64) -> CycleRecord {
        let cycle = self.cycle;

        // 1. Read: measured force of the previous command.
        match self.actuators.read_feedback(cycle, deadline_ns) {
            Ok(fb) => {
                self.applied_force_n = fb.measured_force_n;
                self.bad_feedback_run = 0;
            }
            Err(fault) => {
                match fault {
                    LinkFault::Invalid => self.counters.feedback_invalid += 1,
                    _ => self.counters.feedback_missing += 1,
                }
                self.bad_feedback_run += 1;
                // Holding the last measured force keeps the plant continuous meanwhile.
                if self.bad_feedback_run > self.safety.feedback_timeout_cycles
                    || fault == LinkFault::PeerLost
                {
                    self.request_safe_state(SafeReason::FeedbackLost(fault));
                }
            }
        }

        let out = self.plant.observe(&self.road, self.applied_force_n);
        let sensors = SuspensionSensors {
            body_corner_velocity_mps: out.body_corner_velocity_mps,
            suspension_velocity_mps: out.suspension_velocity_mps,
        };

        // 2. Update: the controller runs only while Running; otherwise ramp down.
        let request = if self.phase == BenchPhase::Running {
            match self.controller.update(cycle, &sensors, deadline_ns) {
                Ok(o) => {
                    self.last_output = o;
                    self.missed_controller_run = 0;
                }
                Err(fault) => {
                    self.counters.controller_missed += 1;
                    self.missed_controller_run += 1;
                    if self.missed_controller_run > self.safety.controller_timeout_cycles
                        || fault == LinkFault::PeerLost
                    {
                        self.request_safe_state(SafeReason::ControllerLost(fault));
                    }
                }
            }
            self.last_output.force_request_n
        } else {
            [0.0; 2]
        };
        let (force_cmd, flags) = self.envelope.apply(request);
        for i in 0..2 {
            self.counters.force_clipped += flags.force_clipped[i] as u64;
            self.counters.slew_limited += flags.slew_limited[i] as u64;
            self.counters.non_finite += flags.non_finite[i] as u64;
        }
        if self.phase == BenchPhase::RampingDown && force_cmd == [0.0; 2] {
            self.phase = BenchPhase::Safe;
        }
        if self.phase == BenchPhase::Safe {
            self.enabled = [false; 2];
        }
        let command = ActuatorCommand {
            force_n: force_cmd,
            enabled: self.enabled,
        };

        // 3. Write.
        if self.actuators.write_command(cycle, &command).is_err() {
            self.counters.tx_failed += 1;
            self.request_safe_state(SafeReason::TxFailed);
        }

        // 4. Metrics at the sample, then the plant step with the measured force held.
        let z = out.state;
        self.metrics.push(&MetricSample {
            t_s: self.plant.time_s(),
            body_acc_mps2: out.body_acc_mps2,
            body_disp_m: z[0],
            pitch_rad: z[1],
            wheel_disp_m: [z[2], z[3]],
            actuator_force_n: self.applied_force_n,
            suspension_deflection_m: out.suspension_deflection_m,
            dynamic_tyre_force_n: out.dynamic_tyre_force_n,
        });
        let sim_time_s = self.plant.time_s();
        self.plant.step(&self.road, self.applied_force_n);
        self.cycle += 1;

        // 5. The log record.
        let t = &self.last_output.terms;
        let corner = |i: usize| CornerControlRecord {
            error_mps: t[i].error,
            p_n: t[i].p,
            i_n: t[i].i,
            d_n: t[i].d,
            command_n: force_cmd[i],
        };
        CycleRecord {
            cycle,
            t_mono_ns,
            sim_time_s,
            state: PlantStateRecord {
                xc_m: z[0],
                pitch_rad: z[1],
                x1_m: z[2],
                x2_m: z[3],
                xc_dot_mps: z[4],
                pitch_rate_radps: z[5],
                x1_dot_mps: z[6],
                x2_dot_mps: z[7],
                body_acc_mps2: out.body_acc_mps2,
            },
            road: RoadRecord {
                y1_m: out.road_m[0],
                y2_m: out.road_m[1],
            },
            controller: [corner(0), corner(1)],
            actuator: [0, 1].map(|i| ActuatorRecord {
                commanded_n: force_cmd[i],
                measured_n: self.applied_force_n[i],
                enabled: command.enabled[i],
            }),
            timing: Default::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BenchConfig;

    struct SilentRig;
    impl ActuatorLink for SilentRig {
        fn read_feedback(
            &mut self,
            _c: u64,
            _d: u64,
        ) -> Result<crate::transport::ActuatorFeedback, LinkFault> {
            Err(LinkFault::NoNewData)
        }
        fn write_command(&mut self, _c: u64, _cmd: &ActuatorCommand) -> Result<(), LinkFault> {
            Ok(())
        }
        fn name(&self) -> &'static str {
            "silent"
        }
    }

    #[test]
    fn lost_feedback_ramps_to_zero_then_disables_within_the_timeout() {
        let cfg = BenchConfig::paper_default();
        let setup = cfg.model_setup().unwrap();
        let controller = InProcessController(setup.skyhook());
        let safety = SafetyLimits {
            feedback_timeout_cycles: 3,
            controller_timeout_cycles: 3,
        };
        let mut bench = Bench::new(&setup, SilentRig, controller, safety);
        let mut entered_at = None;
        let mut prev = [0.0f64; 2];
        for k in 0..100 {
            let r = bench.cycle(0, u64::MAX);
            for (a, p) in r.actuator.iter().zip(prev) {
                assert!((a.commanded_n - p).abs() <= 200.0 + 1e-9);
                assert!(a.commanded_n.abs() <= 5000.0);
            }
            prev = [r.actuator[0].commanded_n, r.actuator[1].commanded_n];
            if entered_at.is_none() && bench.phase() != BenchPhase::Running {
                entered_at = Some(k);
            }
        }
        // Cycles 0..=2 are tolerated; the 4th bad cycle (index 3) trips the supervisor.
        assert_eq!(entered_at, Some(3));
        assert_eq!(bench.phase(), BenchPhase::Safe);
        assert_eq!(
            bench.safe_reason(),
            Some(SafeReason::FeedbackLost(LinkFault::NoNewData))
        );
        assert!(bench.safe_reason().unwrap().is_fault());
    }
}
