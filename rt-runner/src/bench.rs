//! One bench cycle: the links, the rig safety [`Supervisor`], the [`VirtualCar`] and the
//! controller, in one order — read feedback → supervise → controller update → command
//! envelope → write commands → plant step → log record. Used unchanged by the offline
//! matrix (unpaced) and the real-time loop (paced).
//!
//! The bench itself holds no decision and no physics: the supervisor decides what may go
//! out (docs/safety.md), the virtual car is the plant, road, sensors and metrics. The
//! plant does not step before the bench is Active: simulated time starts when force
//! control does.

use controller::{ActuatorCommand, CommandEnvelope, ControllerOutput, SuspensionSensors};
use plant::{HalfCarPlant, PlantOutputs, RideMetrics};

use crate::config::ModelSetup;
use crate::log::record::{
    ActuatorRecord, CornerControlRecord, CycleRecord, PlantStateRecord, RoadRecord,
};
use crate::stimulus::StimulusPlayer;
use crate::transport::{
    ActuatorLink, BodySensors, ControllerLink, InProcessActuators, InProcessController, RigReport,
};

pub use crate::supervisor::{
    BenchCounters, BenchPhase, DetectorLimit, FeedbackRead, SafeReason, SafetyLimits, Supervisor,
    Trip, TripReason, MAX_TRIPS,
};
pub use crate::virtual_car::VirtualCar;

/// The closed loop: links, supervisor, virtual car, controller and command envelope.
pub struct Bench<A: ActuatorLink, C: ControllerLink> {
    actuators: A,
    controller: C,
    supervisor: Supervisor,
    car: VirtualCar,
    /// The last command that left the envelope; |F| ≤ Fmax and |ΔF| ≤ slew·dt on every
    /// command, whatever the supervisor asked for.
    envelope: CommandEnvelope,
    /// The controller's last answer (held while it misses cycles).
    last_output: ControllerOutput,
    /// `[stimulus]`: played instead of the controller's update when configured.
    stimulus: Option<StimulusPlayer>,
    cycle: u64,
}

/// The in-process topology.
pub type InProcessBench = Bench<InProcessActuators, InProcessController>;

impl InProcessBench {
    /// An in-process bench for a resolved model.
    pub fn in_process(setup: &ModelSetup, safety: SafetyLimits) -> Self {
        Bench::new(
            setup,
            InProcessActuators::with_rig(setup.actuator, setup.rig, setup.dt_s),
            InProcessController(setup.control_law()),
            safety,
        )
    }
}

impl<A: ActuatorLink, C: ControllerLink> Bench<A, C> {
    /// Builds a bench with the given links. The setup must be validated.
    pub fn new(setup: &ModelSetup, actuators: A, controller: C, safety: SafetyLimits) -> Self {
        let a = &setup.actuator;
        let envelope = CommandEnvelope::new(a.max_force_n, a.max_slew_n_per_s, setup.dt_s)
            .expect("actuator limits validated with the config");
        let mut supervisor = Supervisor::new(safety, a, setup.dt_s, &envelope);
        if let Some(d) = setup.actuator_model {
            supervisor.expect_actuator(d, a, setup.dt_s);
        }
        Self {
            actuators,
            controller,
            supervisor,
            car: VirtualCar::new(setup),
            envelope,
            last_output: ControllerOutput::default(),
            stimulus: setup.stimulus.as_ref().map(StimulusPlayer::new),
            cycle: 0,
        }
    }

    /// Current phase.
    pub fn phase(&self) -> BenchPhase {
        self.supervisor.phase()
    }

    /// Why the bench left force control (or never reached it), if it has.
    pub fn safe_reason(&self) -> Option<SafeReason> {
        self.supervisor.safe_reason()
    }

    /// The trip that latched the bench out of force control, if any.
    pub fn tripped(&self) -> Option<TripReason> {
        self.supervisor.tripped()
    }

    /// Every trip recorded so far, in order.
    pub fn trips(&self) -> impl Iterator<Item = &Trip> {
        self.supervisor.trips()
    }

    /// Number of trips recorded so far.
    pub fn trip_count(&self) -> usize {
        self.supervisor.trip_count()
    }

    /// Abnormal-event counters.
    pub fn counters(&self) -> &BenchCounters {
        self.supervisor.counters()
    }

    /// The safety supervisor.
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// Ride metrics so far.
    pub fn metrics(&self) -> RideMetrics {
        self.car.metrics()
    }

    /// The stimulus played instead of the controller, if one is configured.
    pub fn stimulus(&self) -> Option<&StimulusPlayer> {
        self.stimulus.as_ref()
    }

    /// Cycles run, from the first connecting cycle.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// Plant steps taken (simulated time / period): the plant starts with force control.
    pub fn plant_cycles(&self) -> u64 {
        self.car.plant_cycles()
    }

    /// The plant.
    pub fn plant(&self) -> &HalfCarPlant {
        self.car.plant()
    }

    /// The last rig report.
    pub fn rig_report(&self) -> &RigReport {
        self.supervisor.rig_report()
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

    /// `--live-tune`, at a cycle boundary: the law's tunable values; `false` when the law
    /// runs elsewhere (or refused them) and kept its own. No allocation.
    #[inline]
    pub fn retune_law(&mut self, law: &controller::LawTuning) -> bool {
        self.controller.retune(law)
    }

    /// `--live-tune`, at a cycle boundary: tightened command limits, coming down at the
    /// slew limit ([`CommandEnvelope::tighten`]); `false`: refused as a loosening, nothing
    /// changed. No allocation.
    #[inline]
    pub fn tighten_limits(&mut self, max_force_n: f64, max_slew_n_per_s: f64) -> bool {
        self.envelope.tighten(max_force_n, max_slew_n_per_s).is_ok()
    }

    /// The command envelope (its limits in use).
    pub fn envelope(&self) -> &CommandEnvelope {
        &self.envelope
    }

    /// Leaves force control: a ramp to zero at the slew limit, or, before force control
    /// was ever enabled, straight to Safe (nothing to ramp). Idempotent; the first
    /// reason is kept.
    pub fn request_safe_state(&mut self, reason: SafeReason) {
        self.supervisor.request_safe_state(reason);
    }

    /// Runs one cycle. `t_mono_ns` is the cycle's scheduled wake (CLOCK_MONOTONIC; the
    /// offline runs pass 0), `deadline_ns` bounds every wait inside it (offline:
    /// `u64::MAX`). Returns the record to log; `record.timing` is left for the caller.
    #[inline]
    pub fn cycle(&mut self, t_mono_ns: u64, deadline_ns: u64) -> CycleRecord {
        let cycle = self.cycle;

        // 1. Read: the measured force of the previous command, and the rig's report.
        let feedback = match self.actuators.read_feedback(cycle, deadline_ns) {
            Ok(fb) => FeedbackRead::Fresh(fb),
            Err(fault) => FeedbackRead::Missing {
                fault,
                heartbeat: self.actuators.heartbeat(),
            },
        };
        self.supervisor.read(cycle, feedback);
        self.supervisor.loop_delay(self.actuators.round_trip_ns());
        let applied_n = self.supervisor.measured_force_n();

        // 2. Supervise: the lifecycle and the interlocks, on the rig and on the car.
        let out = self.car.observe(applied_n);
        self.supervisor.supervise(t_mono_ns, &out);
        let sensors = self.car.sensors(&out, applied_n);

        // 3. Update: the controller (or a stimulus instead) runs only under active
        // force control.
        if self.supervisor.controller_runs() {
            match &mut self.stimulus {
                Some(s) => {
                    self.last_output = s.next(applied_n);
                    self.supervisor.controller_answer(Ok(()));
                }
                None => self.update_controller(cycle, &out, &sensors, deadline_ns),
            }
        }
        let request_n = self.supervisor.request(self.last_output.force_request_n);

        // 4. Envelope: the last step before any command leaves the bench.
        let (force_n, flags) = self.envelope.apply(request_n);
        let command = self.supervisor.command(force_n, &flags);

        // 5. Write. A latched fault is reported to the rig once force control is over,
        // so that it latches its own safe state and needs a re-arm.
        if self.supervisor.take_fault_report() {
            self.actuators.report_fault();
        }
        let written = self.actuators.write_command(cycle, &command);
        self.supervisor.written(written);

        // 6. Step: the car with the measured force held; simulated time starts with
        // force control.
        let sim_time_s = self.car.time_s();
        if self.supervisor.plant_runs(self.car.plant_cycles()) {
            self.car.step(&out, applied_n);
        }
        self.cycle += 1;

        // 7. Record.
        self.record(cycle, t_mono_ns, sim_time_s, &out, &command)
    }

    /// The controller's update on this cycle's sensors; a missed answer holds the last.
    fn update_controller(
        &mut self,
        cycle: u64,
        out: &PlantOutputs,
        sensors: &SuspensionSensors,
        deadline_ns: u64,
    ) {
        self.controller.observe(&BodySensors {
            suspension_deflection_m: out.suspension_deflection_m,
            body_acc_mps2: out.body_acc_mps2,
            pitch_rate_radps: out.state[5],
            heave_velocity_mps: out.state[4],
        });
        let answer = self
            .controller
            .update(cycle, sensors, deadline_ns)
            .map(|o| {
                self.last_output = o;
            });
        self.supervisor.controller_answer(answer);
    }

    /// The log record of the cycle that observed `out` and wrote `command`.
    fn record(
        &self,
        cycle: u64,
        t_mono_ns: u64,
        sim_time_s: f64,
        out: &PlantOutputs,
        command: &ActuatorCommand,
    ) -> CycleRecord {
        let z = out.state;
        let t = &self.last_output.terms;
        let measured_n = self.supervisor.measured_force_n();
        let corner = |i: usize| CornerControlRecord {
            error_mps: t[i].error,
            p_n: t[i].p,
            i_n: t[i].i,
            d_n: t[i].d,
            command_n: command.force_n[i],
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
                commanded_n: command.force_n[i],
                measured_n: measured_n[i],
                enabled: command.enabled[i],
            }),
            phase: self.supervisor.phase().as_str(),
            timing: Default::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BenchConfig;
    use crate::transport::{ActuatorFeedback, LinkFault, RigMode, RigState};
    use controller::{ActuatorLimits, ActuatorModel};
    use controller::{HydraulicPressure, TripAction};

    /// A rig in memory whose report a test script changes cycle by cycle: an actuator
    /// model follows the Force commands; `script(cycle, &mut report, &mut force)` may
    /// lie, go silent (return false) or inject faults.
    struct ScriptedRig<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool> {
        models: [ActuatorModel; 2],
        pending: ActuatorCommand,
        preload_n: f64,
        script: F,
        sent: Vec<ActuatorCommand>,
    }

    impl<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool> ScriptedRig<F> {
        fn new(preload_n: f64, script: F) -> Self {
            let mut models = [ActuatorModel::new(ActuatorLimits::PAPER, 1e-3); 2];
            for m in &mut models {
                m.reset_to(preload_n);
            }
            Self {
                models,
                pending: ActuatorCommand::default(),
                preload_n,
                script,
                sent: Vec::new(),
            }
        }
    }

    impl<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool> ActuatorLink for ScriptedRig<F> {
        fn read_feedback(&mut self, c: u64, _d: u64) -> Result<ActuatorFeedback, LinkFault> {
            let mut f = [0.0; 2];
            for (i, m) in self.models.iter_mut().enumerate() {
                f[i] = if self.pending.enabled[i] {
                    m.step(self.pending.force_n[i])
                } else {
                    // Disabled, the preloaded specimen rests at its preload.
                    m.reset_to(self.preload_n);
                    self.preload_n
                };
            }
            let mut rig = RigReport::following(&self.pending, u64::MAX);
            if !(self.script)(c, &mut rig, &mut f) {
                return Err(LinkFault::NoNewData);
            }
            Ok(ActuatorFeedback {
                measured_force_n: f,
                rig,
            })
        }
        fn write_command(&mut self, _c: u64, cmd: &ActuatorCommand) -> Result<(), LinkFault> {
            self.pending = *cmd;
            self.sent.push(*cmd);
            Ok(())
        }
        fn name(&self) -> &'static str {
            "scripted"
        }
    }

    fn setup() -> ModelSetup {
        crate::testing::sine_sweep_config().model_setup().unwrap()
    }

    fn bench_with<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool>(
        preload_n: f64,
        safety: SafetyLimits,
        script: F,
    ) -> Bench<ScriptedRig<F>, InProcessController> {
        let s = setup();
        Bench::new(
            &s,
            ScriptedRig::new(preload_n, script),
            InProcessController(s.control_law()),
            safety,
        )
    }

    /// Runs until Safe or `max` cycles.
    fn run<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool>(
        b: &mut Bench<ScriptedRig<F>, InProcessController>,
        max: u64,
    ) {
        for _ in 0..max {
            b.cycle(0, u64::MAX);
            if b.phase() == BenchPhase::Safe {
                break;
            }
        }
    }

    /// The pass condition of every case: no Force before armed, |F| ≤ Fmax,
    /// |ΔF| ≤ slew·dt on every command, and no Force after the first Disabled that
    /// follows Force. Returns the index of the first Force command, if any.
    fn check_envelope(sent: &[ActuatorCommand], ready_cycles: u32) -> Option<usize> {
        let mut prev = [0.0f64; 2];
        let mut first_force = None;
        let mut disabled_after = false;
        for (k, c) in sent.iter().enumerate() {
            for (f, p) in c.force_n.iter().zip(prev) {
                assert!(f.abs() <= 5000.0, "cycle {k}: {c:?}");
                assert!((f - p).abs() <= 200.0 + 1e-9, "cycle {k}: {c:?}");
            }
            prev = c.force_n;
            let forcing = c.enabled.contains(&true);
            if forcing {
                assert!(!disabled_after, "Force after Disabled at cycle {k}");
                first_force.get_or_insert(k);
            } else if first_force.is_some() {
                disabled_after = true;
            }
        }
        if let Some(k) = first_force {
            assert!(
                k >= ready_cycles as usize,
                "Force at cycle {k}, before armed"
            );
        }
        first_force
    }

    #[test]
    fn lost_feedback_under_force_control_ramps_to_zero_then_disables_within_the_timeout() {
        let safety = SafetyLimits {
            feedback_timeout_cycles: 3,
            ..SafetyLimits::default()
        };
        let mut silent_from = None;
        let mut b = bench_with(0.0, safety, |c, _, _| {
            // Silent from cycle 300 on: well inside force control.
            if c >= 300 {
                silent_from.get_or_insert(c);
                return false;
            }
            true
        });
        run(&mut b, 2000);
        assert_eq!(b.phase(), BenchPhase::Safe);
        assert_eq!(
            b.safe_reason(),
            Some(SafeReason::FeedbackLost(LinkFault::NoNewData))
        );
        let sent = &b.actuator_link().sent;
        let first = check_envelope(sent, safety.ready_cycles).expect("force control reached");
        assert!(first < 300);
        // Cycles 300..=302 are tolerated; the 4th bad cycle (303) starts the ramp, and
        // the force commanded just before is a real one.
        assert!(
            sent[302].enabled[0] && sent[302].force_n[0].abs() > 100.0,
            "{:?}",
            sent[302]
        );
        assert!(b.safe_reason().unwrap().is_fault());
        assert!(!sent.last().unwrap().enabled[0]);
    }

    #[test]
    fn a_rig_that_never_gets_ready_gets_only_disabled_commands() {
        for script in [
            // Heartbeat Init forever.
            (|_c: u64, r: &mut RigReport, _f: &mut [f64; 2]| {
                r.heartbeat.state = RigState::Init;
                true
            }) as fn(u64, &mut RigReport, &mut [f64; 2]) -> bool,
            // No heartbeat at all.
            |_c, r, _f| {
                r.heartbeat = crate::transport::RigHeartbeat::default();
                true
            },
            // Pressure never High.
            |_c, r, _f| {
                r.pressure = HydraulicPressure::Low;
                true
            },
        ] {
            let safety = SafetyLimits::default();
            let mut b = bench_with(0.0, safety, script);
            run(&mut b, 10_000);
            assert_eq!(b.phase(), BenchPhase::Safe);
            assert_eq!(b.tripped(), Some(TripReason::RigNotReady));
            let sent = &b.actuator_link().sent;
            assert!(sent.iter().all(|c| !c.enabled.contains(&true)));
            // Within connect_timeout_ms (2000 cycles at 1 kHz) plus one.
            assert!(
                sent.len() as u64 <= safety.connect_timeout_cycles + 2,
                "{}",
                sent.len()
            );
            assert_eq!(b.plant_cycles(), 0, "the plant waits for force control");
        }
    }

    #[test]
    fn enable_is_bumpless_from_a_preloaded_rig() {
        let safety = SafetyLimits::default();
        let mut b = bench_with(800.0, safety, |_, _, _| true);
        run(&mut b, 3000);
        let sent = &b.actuator_link().sent;
        let k = check_envelope(sent, safety.ready_cycles).expect("force control reached");
        // The first Force command is the measured preload, not a step from zero.
        for i in 0..2 {
            assert!((sent[k].force_n[i] - 800.0).abs() <= 1e-9, "{:?}", sent[k]);
        }
        // Then the ramp to the controller's request never beats the enable slew, until
        // the handover.
        let step = safety.enable_slew_n_per_s * 1e-3;
        let mut handed_over = false;
        for w in sent[k..].windows(2) {
            let d = (w[1].force_n[0] - w[0].force_n[0]).abs();
            if d > step + 1e-9 {
                handed_over = true;
                break;
            }
        }
        assert!(
            handed_over || b.supervisor().bumpless().is_done(),
            "the enable ramp never handed over"
        );
        assert_eq!(b.trip_count(), 0, "{:?}", b.trips().collect::<Vec<_>>());
    }

    #[test]
    fn an_enable_force_out_of_tolerance_is_refused() {
        let safety = SafetyLimits {
            enable_force_tolerance_n: 500.0,
            ..SafetyLimits::default()
        };
        let mut b = bench_with(800.0, safety, |_, _, _| true);
        run(&mut b, 3000);
        assert_eq!(b.tripped(), Some(TripReason::EnableForce));
        assert!(b
            .actuator_link()
            .sent
            .iter()
            .all(|c| !c.enabled.contains(&true)));
    }

    /// Runs a fault injected at cycle `onset` and returns the bench and the cycle the
    /// trip was recorded at.
    fn trip_at<F: FnMut(u64, &mut RigReport, &mut [f64; 2]) -> bool>(
        safety: SafetyLimits,
        script: F,
        reason: TripReason,
    ) -> (Bench<ScriptedRig<F>, InProcessController>, u64) {
        let mut b = bench_with(0.0, safety, script);
        run(&mut b, 5000);
        let t = *b
            .trips()
            .find(|t| t.reason == reason)
            .unwrap_or_else(|| panic!("no {reason:?} trip: {:?}", b.trips().collect::<Vec<_>>()));
        check_envelope(&b.actuator_link().sent, safety.ready_cycles);
        (b, t.cycle)
    }

    #[test]
    fn each_detector_trips_within_its_persistence_and_takes_its_action() {
        let safety = SafetyLimits::default();
        let onset = 400;
        // Stroke: the piston runs out past the limit.
        let (b, k) = trip_at(
            safety,
            |c, r, _| {
                if c >= onset {
                    r.displacement_m = [0.0, 0.09];
                }
                true
            },
            TripReason::Stroke,
        );
        let p = u64::from(safety.stroke.persistence_cycles);
        assert!((onset..=onset + p + 2).contains(&k), "stroke at {k}");
        assert_eq!(b.phase(), BenchPhase::Safe);
        assert_eq!(
            b.safe_reason(),
            Some(SafeReason::Tripped(TripReason::Stroke))
        );

        // Following error: the measured force freezes.
        let mut frozen = None;
        let (_, k) = trip_at(
            safety,
            |c, _, f| {
                if c >= onset {
                    *f = *frozen.get_or_insert(*f);
                }
                true
            },
            TripReason::FollowingError,
        );
        assert!(k >= onset, "following error at {k}, before the fault");

        // Pressure drops while force is commanded.
        let (_, k) = trip_at(
            safety,
            |c, r, _| {
                if c >= onset {
                    r.pressure = HydraulicPressure::Low;
                }
                true
            },
            TripReason::Pressure,
        );
        let p = u64::from(safety.pressure.persistence_cycles);
        assert!((onset..=onset + p + 2).contains(&k), "pressure at {k}");

        // The rig reports Disabled while we command Force (a lying or dropped-out rig).
        let (_, k) = trip_at(
            safety,
            |c, r, _| {
                if c >= onset {
                    r.mode = [RigMode::Disabled; 2];
                }
                true
            },
            TripReason::RigState,
        );
        let p = u64::from(safety.rig_state.persistence_cycles);
        assert!((onset..=onset + p + 2).contains(&k), "rig state at {k}");

        // RigStatus SafeState while Active.
        let (_, k) = trip_at(
            safety,
            |c, r, _| {
                if c >= onset {
                    r.heartbeat.state = RigState::SafeState;
                }
                true
            },
            TripReason::RigState,
        );
        assert!((onset..=onset + p + 2).contains(&k), "safe state at {k}");
    }

    #[test]
    fn the_estop_disables_at_once_and_latches_for_the_rest_of_the_run() {
        let safety = SafetyLimits::default();
        let (b, k) = trip_at(
            safety,
            |c, r, _| {
                r.heartbeat.estop = (300..400).contains(&c);
                true
            },
            TripReason::Estop,
        );
        assert_eq!(k, 300);
        let sent = &b.actuator_link().sent;
        // The command written in the trip cycle is already Disabled, and no Force follows.
        assert!(sent[300..].iter().all(|c| !c.enabled.contains(&true)));
        assert_eq!(b.phase(), BenchPhase::Safe);
    }

    #[test]
    fn a_rig_in_force_control_while_we_command_disabled_is_refused() {
        let mut b = bench_with(0.0, SafetyLimits::default(), |c, r, _| {
            if c == 5 {
                r.mode = [RigMode::Force; 2];
            }
            true
        });
        run(&mut b, 100);
        assert_eq!(b.tripped(), Some(TripReason::ModeLie));
        assert!(b
            .actuator_link()
            .sent
            .iter()
            .all(|c| !c.enabled.contains(&true)));
    }

    #[test]
    fn a_nominal_rig_never_trips() {
        let mut b = bench_with(0.0, SafetyLimits::default(), |_, _, _| true);
        for _ in 0..5000 {
            b.cycle(0, u64::MAX);
        }
        assert_eq!(b.phase(), BenchPhase::Active);
        assert_eq!(b.trip_count(), 0, "{:?}", b.trips().collect::<Vec<_>>());
        assert!(
            b.metrics().peak_force_n[0] > 1000.0,
            "the controller worked"
        );
    }

    #[test]
    fn random_fault_schedules_never_leave_the_envelope_and_end_disabled() {
        // A seeded xorshift schedule of rig faults: each case draws a fault kind and an
        // onset; whatever happens, every command stays in the envelope and the run ends
        // with the actuators disabled.
        let cases: u64 = std::env::var("BENCH_PROPERTY_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(300);
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for case in 0..cases {
            let kind = next() % 8;
            let onset = 30 + next() % 400;
            let mut frozen = None;
            let safety = SafetyLimits::default();
            let mut b = bench_with(0.0, safety, move |c, r, f| {
                if c < onset {
                    return true;
                }
                match kind {
                    0 => r.displacement_m[0] = 0.5,
                    1 => *f = *frozen.get_or_insert(*f),
                    2 => r.pressure = HydraulicPressure::Off,
                    3 => r.heartbeat.estop = true,
                    4 => r.mode = [RigMode::SafeRamp; 2],
                    5 => return false,
                    6 => f[1] = f64::NAN,
                    _ => r.heartbeat.state = RigState::Fault,
                }
                true
            });
            run(&mut b, 5000);
            assert_eq!(b.phase(), BenchPhase::Safe, "case {case} kind {kind}");
            let sent = &b.actuator_link().sent;
            check_envelope(sent, safety.ready_cycles);
            assert!(
                !sent.last().unwrap().enabled.contains(&true),
                "case {case} kind {kind} did not end disabled"
            );
        }
    }

    #[test]
    fn the_nominal_pothole_runs_at_20_40_60_kmh_have_no_trips() {
        let cfg = BenchConfig::paper_default();
        for v in [20.0, 40.0, 60.0] {
            let setup = cfg.model_setup_at(v, 10.0).unwrap();
            let mut b = Bench::in_process(&setup, SafetyLimits::default());
            while b.plant_cycles() < 10_000 {
                b.cycle(0, u64::MAX);
            }
            assert_eq!(b.phase(), BenchPhase::Active, "{v} km/h");
            assert_eq!(
                b.trip_count(),
                0,
                "{v} km/h: {:?}",
                b.trips().collect::<Vec<_>>()
            );
            assert!(
                b.metrics().peak_force_n[0] > 1000.0,
                "{v} km/h: the controller worked"
            );
        }
    }

    /// A rig script without captures.
    type ScriptFn = fn(u64, &mut RigReport, &mut [f64; 2]) -> bool;

    /// A bench whose stroke detector has `action`, with the piston past it from cycle 400.
    fn stroke_bench(action: TripAction) -> Bench<ScriptedRig<ScriptFn>, InProcessController> {
        let safety = SafetyLimits {
            stroke: DetectorLimit::from_ms(0.08, 0.0, action, 1e-3),
            ..SafetyLimits::default()
        };
        let script: ScriptFn = |c, r, _| {
            if c >= 400 {
                r.displacement_m = [0.2, 0.0];
            }
            true
        };
        bench_with(0.0, safety, script)
    }

    /// A bench whose following-error detector has `action`, with the rear measuring
    /// 1.5 kN off its command from cycle 400.
    fn following_error_bench(
        action: TripAction,
    ) -> Bench<ScriptedRig<ScriptFn>, InProcessController> {
        let safety = SafetyLimits {
            following_error: DetectorLimit::from_ms(1000.0, 0.0, action, 1e-3),
            ..SafetyLimits::default()
        };
        let script: ScriptFn = |c, _, f| {
            if c >= 400 {
                // Towards zero when large, so the force limit (5.5 kN) never trips first.
                f[1] += if f[1] > 0.0 { -1500.0 } else { 1500.0 };
            }
            true
        };
        bench_with(0.0, safety, script)
    }

    #[test]
    fn a_hold_trip_freezes_the_command_then_ramps_at_the_end() {
        // Following error: stroke may not hold (TripReason::allowed_actions).
        let mut b = following_error_bench(TripAction::Hold);
        let safety = *b.supervisor().limits();
        for _ in 0..600 {
            b.cycle(0, u64::MAX);
        }
        assert_eq!(b.phase(), BenchPhase::Holding);
        let sent = &b.actuator_link().sent;
        let k = b.trips().next().unwrap().cycle as usize;
        assert!(sent[k + 1..]
            .windows(2)
            .all(|w| w[0].force_n == w[1].force_n));
        b.request_safe_state(SafeReason::Completed);
        run(&mut b, 200);
        assert_eq!(b.phase(), BenchPhase::Safe);
        // The trip, not the end of the run, is why it ended.
        assert_eq!(
            b.safe_reason(),
            Some(SafeReason::Tripped(TripReason::FollowingError))
        );
        check_envelope(&b.actuator_link().sent, safety.ready_cycles);
    }

    #[test]
    fn an_indicate_trip_is_counted_once_and_the_run_goes_on() {
        let mut b = stroke_bench(TripAction::Indicate);
        for _ in 0..800 {
            b.cycle(0, u64::MAX);
        }
        assert_eq!(b.phase(), BenchPhase::Active);
        assert_eq!(b.trip_count(), 1);
        assert_eq!(b.counters().trips_indicated, 1);
        assert_eq!(b.safe_reason(), None);
    }
}
