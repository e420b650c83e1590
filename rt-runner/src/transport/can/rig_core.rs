//! [`RigCore`]: the emulated hydraulic rig behind CAN frames, with fault injection. One
//! command frame in, one feedback frame out. `rt-runner rig-sim` puts it on a socket;
//! [`super::loopback::LoopbackRig`] puts it behind the link in host tests.

use can_protocol::{
    ActuatorCommand as CommandMsg, ActuatorFeedback as FeedbackMsg, ActuatorFlags, ActuatorMode,
    AliveCounter, Axle, CanFrame, CanIdMap, E2eChecker, FrameKind, HydraulicPressure, Node,
    NodeState, NodeStatus,
};
use controller::{ActuatorLimits, ActuatorModel};

/// What the rig does with one answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultAction {
    /// Send it normally.
    Answer,
    /// Lose it on the bus (the alive counter advances).
    Drop,
    /// Send it with a wrong CRC.
    CorruptCrc,
    /// Send it with the previous alive counter.
    RepeatCounter,
    /// Do not answer at all.
    Silent,
}

/// The injected faults.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultPlan {
    /// `--drop-every`.
    pub drop_every: Option<u64>,
    /// `--drop-burst` (start, length).
    pub drop_burst: Option<(u64, u64)>,
    /// `--corrupt-crc-every`.
    pub corrupt_crc_every: Option<u64>,
    /// `--repeat-counter-every`.
    pub repeat_counter_every: Option<u64>,
    /// `--stop-after`.
    pub stop_after: Option<u64>,
    /// `--fault-after`.
    pub fault_after: Option<u64>,
    /// `--inject-from` (0 and 1 both mean from the first answer).
    pub inject_from: u64,
}

impl FaultPlan {
    /// Rejects `every` values of 0.
    pub fn validate(&self) -> Result<(), String> {
        for (flag, v) in [
            ("--drop-every", self.drop_every),
            ("--corrupt-crc-every", self.corrupt_crc_every),
            ("--repeat-counter-every", self.repeat_counter_every),
        ] {
            if v == Some(0) {
                return Err(format!("{flag} 0: expected N ≥ 1"));
            }
        }
        Ok(())
    }

    /// The action for answer `n` (from 1). Silence wins over loss, loss over corruption.
    pub fn action(&self, n: u64) -> FaultAction {
        let every = |e: Option<u64>| {
            n >= self.inject_from && e.is_some_and(|e| e > 0 && n.is_multiple_of(e))
        };
        if self.stop_after.is_some_and(|s| n > s) {
            FaultAction::Silent
        } else if every(self.drop_every)
            || self.drop_burst.is_some_and(|(s, l)| n >= s && n < s + l)
        {
            FaultAction::Drop
        } else if every(self.corrupt_crc_every) {
            FaultAction::CorruptCrc
        } else if every(self.repeat_counter_every) {
            FaultAction::RepeatCounter
        } else {
            FaultAction::Answer
        }
    }

    /// True if the rig reports a fault from answer `n` on.
    pub fn faulted(&self, n: u64) -> bool {
        self.fault_after.is_some_and(|f| n > f)
    }
}

/// Rig behaviour besides the actuator limits.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RigBehaviour {
    /// Measured-force noise, N (standard deviation).
    pub noise_n: f64,
    /// Noise seed.
    pub noise_seed: u64,
    /// Deadband, N.
    pub deadband_n: f64,
    /// Faults.
    pub faults: FaultPlan,
}

/// What the rig did, for its exit summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RigStats {
    /// Valid commands received, per axle.
    pub commands_rx: [u64; 2],
    /// Command frames rejected (CRC, range, stale counter).
    pub commands_invalid: u64,
    /// Other frames from the runner (status, sensors).
    pub other_rx: u64,
    /// Answers sent.
    pub answers_tx: u64,
    /// Answers dropped on purpose.
    pub dropped: u64,
    /// Answers sent with a bad CRC.
    pub corrupted: u64,
    /// Answers sent with a repeated counter.
    pub repeated: u64,
    /// Commands not answered (`--stop-after`).
    pub silent: u64,
    /// Error frames seen.
    pub error_frames: u64,
    /// Transmit failures.
    pub tx_failed: u64,
    /// Times the watchdog ramped the rig down.
    pub watchdog_trips: u64,
}

/// The rig's logic, free of I/O: command frame in, feedback frame out.
#[derive(Debug, Clone)]
pub struct RigCore {
    ids: CanIdMap,
    cmd_ids: [u16; 2],
    models: [ActuatorModel; 2],
    max_step_n: f64,
    limits: ActuatorLimits,
    cmd_checkers: [E2eChecker; 2],
    fb_counter: [AliveCounter; 2],
    last_counter: [AliveCounter; 2],
    status_counter: AliveCounter,
    behaviour: RigBehaviour,
    rng: u64,
    stats: RigStats,
    faulted: bool,
}

impl RigCore {
    /// A rig at rest with `limits`, stepped every `dt_s` (one step per command).
    pub fn new(ids: CanIdMap, limits: ActuatorLimits, dt_s: f64, behaviour: RigBehaviour) -> Self {
        let checker = |a| {
            E2eChecker::for_kind(FrameKind::ActuatorCommand(a), 1).expect("1 is a valid max delta")
        };
        Self {
            ids,
            cmd_ids: Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a))),
            models: [
                ActuatorModel::new(limits, dt_s),
                ActuatorModel::new(limits, dt_s),
            ],
            max_step_n: limits.max_slew_n_per_s * dt_s,
            limits,
            cmd_checkers: [checker(Axle::Front), checker(Axle::Rear)],
            fb_counter: [AliveCounter::ZERO; 2],
            last_counter: [AliveCounter::ZERO; 2],
            status_counter: AliveCounter::ZERO,
            behaviour,
            rng: behaviour.noise_seed.max(1),
            stats: RigStats::default(),
            faulted: false,
        }
    }

    /// Counters.
    pub fn stats(&self) -> &RigStats {
        &self.stats
    }

    /// Force each actuator produces now, N.
    pub fn force_n(&self) -> [f64; 2] {
        [self.models[0].force_n(), self.models[1].force_n()]
    }

    /// True once `--fault-after` has fired.
    pub fn is_faulted(&self) -> bool {
        self.faulted
    }

    fn gaussian(&mut self) -> f64 {
        // xorshift64* → two uniforms → Box–Muller; deterministic per seed.
        let mut u = [0.0f64; 2];
        for v in &mut u {
            self.rng ^= self.rng >> 12;
            self.rng ^= self.rng << 25;
            self.rng ^= self.rng >> 27;
            let x = self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D);
            *v = ((x >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        }
        (-2.0 * u[0].ln()).sqrt() * (2.0 * std::f64::consts::PI * u[1]).cos()
    }

    fn deadband(&self, f: f64) -> f64 {
        let d = self.behaviour.deadband_n;
        if f.abs() <= d {
            0.0
        } else {
            f - d * f.signum()
        }
    }

    /// Handles one received frame; returns the answer to send (axle index, frame), if any.
    pub fn on_frame(&mut self, frame: &CanFrame) -> Option<(usize, CanFrame)> {
        let Some(i) = self.cmd_ids.iter().position(|&id| id == frame.id) else {
            self.stats.other_rx += 1;
            return None;
        };
        let status = self.cmd_checkers[i].check(Some(frame));
        let cmd = match CommandMsg::decode(&self.ids, frame) {
            Ok((c, _)) if status.is_new_valid_data() => c,
            _ => {
                // A rig never acts on a corrupted or stale command.
                self.stats.commands_invalid += 1;
                return None;
            }
        };
        self.stats.commands_rx[i] += 1;
        let n = self.stats.commands_rx[i];
        let prev = self.models[i].force_n();
        let target = match cmd.mode {
            ActuatorMode::Force if !self.faulted => self.deadband(cmd.force_setpoint_n),
            _ => 0.0,
        };
        let force = self.models[i].step(target);
        if self.behaviour.faults.faulted(n) {
            self.faulted = true;
        }
        let action = self.behaviour.faults.action(n);
        let counter = match action {
            FaultAction::Silent => {
                self.stats.silent += 1;
                return None;
            }
            FaultAction::RepeatCounter => self.last_counter[i],
            _ => self.fb_counter[i].post_inc(),
        };
        self.last_counter[i] = counter;
        if action == FaultAction::Drop {
            self.stats.dropped += 1;
            return None;
        }
        let mode = match cmd.mode {
            ActuatorMode::Force if !self.faulted => ActuatorMode::Force,
            _ if force.abs() > 0.5 => ActuatorMode::SafeRamp,
            _ => ActuatorMode::Disabled,
        };
        let noise = if self.behaviour.noise_n > 0.0 {
            self.behaviour.noise_n * self.gaussian()
        } else {
            0.0
        };
        let fb = FeedbackMsg {
            axle: Axle::ALL[i],
            mode,
            measured_force_n: (force + noise).clamp(-19_999.0, 19_999.0),
            displacement_m: 0.0,
            flags: ActuatorFlags {
                enabled: mode == ActuatorMode::Force,
                saturated: force.abs() >= self.limits.max_force_n - 1e-6,
                slew_limited: (force - prev).abs() >= self.max_step_n - 1e-6,
                fault: self.faulted,
                pressure: HydraulicPressure::High,
                ..ActuatorFlags::default()
            },
        };
        let mut out = fb.encode(&self.ids, counter).ok()?;
        match action {
            FaultAction::CorruptCrc => {
                out.data[0] ^= 0xA5;
                self.stats.corrupted += 1;
            }
            FaultAction::RepeatCounter => self.stats.repeated += 1,
            _ => {}
        }
        Some((i, out))
    }

    /// One step toward zero on the rig's own clock (watchdog ramp, no answer).
    pub fn idle_step(&mut self) {
        for m in &mut self.models {
            m.step(0.0);
        }
    }

    /// The next RigStatus frame.
    pub fn status_frame(&mut self, uptime_ms: u32, safe_state: bool) -> CanFrame {
        let state = if self.faulted {
            NodeState::Fault
        } else if safe_state {
            NodeState::SafeState
        } else {
            NodeState::Running
        };
        NodeStatus {
            node: Node::Rig,
            state,
            fault_code: u16::from(self.faulted),
            uptime_ms,
            estop: false,
        }
        .encode(&self.ids, self.status_counter.post_inc())
        .expect("status fields are always encodable")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use can_protocol::E2eStatus;

    fn cmd(
        ids: &CanIdMap,
        axle: Axle,
        mode: ActuatorMode,
        f: f64,
        c: &mut AliveCounter,
    ) -> CanFrame {
        CommandMsg {
            axle,
            mode,
            force_setpoint_n: f,
        }
        .encode(ids, c.post_inc())
        .unwrap()
    }

    #[test]
    fn fault_plan_actions() {
        let p = FaultPlan {
            drop_burst: Some((10, 3)),
            corrupt_crc_every: Some(7),
            stop_after: Some(20),
            ..Default::default()
        };
        assert_eq!(p.action(9), FaultAction::Answer);
        assert_eq!(p.action(10), FaultAction::Drop);
        assert_eq!(p.action(12), FaultAction::Drop);
        assert_eq!(p.action(13), FaultAction::Answer);
        assert_eq!(p.action(14), FaultAction::CorruptCrc);
        assert_eq!(p.action(21), FaultAction::Silent);
        assert!(FaultPlan {
            drop_every: Some(0),
            ..Default::default()
        }
        .validate()
        .is_err());
    }

    #[test]
    fn rig_answers_each_command_and_ramps_down_when_disabled() {
        let ids = CanIdMap::DEFAULT;
        let mut rig = RigCore::new(ids, ActuatorLimits::PAPER, 1e-3, RigBehaviour::default());
        let mut c = AliveCounter::ZERO;
        let mut checker =
            E2eChecker::for_kind(FrameKind::ActuatorFeedback(Axle::Front), 1).unwrap();
        let mut last = 0.0;
        for k in 0..40 {
            let (i, fb) = rig
                .on_frame(&cmd(&ids, Axle::Front, ActuatorMode::Force, 5000.0, &mut c))
                .unwrap();
            assert_eq!(i, 0);
            let s = checker.check(Some(&fb));
            assert!(s.is_new_valid_data(), "{k}: {s:?}");
            let (m, _) = FeedbackMsg::decode(&ids, &fb).unwrap();
            assert!((m.measured_force_n - last).abs() <= 200.0 + 0.02);
            last = m.measured_force_n;
        }
        assert!(last > 4900.0, "{last}");
        for _ in 0..200 {
            let (_, fb) = rig
                .on_frame(&cmd(&ids, Axle::Front, ActuatorMode::Disabled, 0.0, &mut c))
                .unwrap();
            let (m, _) = FeedbackMsg::decode(&ids, &fb).unwrap();
            assert!((m.measured_force_n - last).abs() <= 200.0 + 0.02);
            last = m.measured_force_n;
        }
        assert!(last.abs() < 0.5, "{last}");
        // A corrupted command is ignored, not acted on.
        let mut bad = cmd(&ids, Axle::Front, ActuatorMode::Force, 100.0, &mut c);
        bad.data[0] ^= 1;
        assert!(rig.on_frame(&bad).is_none());
        assert_eq!(rig.stats().commands_invalid, 1);
    }

    #[test]
    fn injected_faults_look_right_to_the_checker() {
        let ids = CanIdMap::DEFAULT;
        let behaviour = RigBehaviour {
            faults: FaultPlan {
                corrupt_crc_every: Some(5),
                repeat_counter_every: Some(7),
                drop_every: Some(11),
                ..Default::default()
            },
            ..Default::default()
        };
        let mut rig = RigCore::new(ids, ActuatorLimits::PAPER, 1e-3, behaviour);
        let mut c = AliveCounter::ZERO;
        let mut checker = E2eChecker::for_kind(FrameKind::ActuatorFeedback(Axle::Rear), 3).unwrap();
        // Up to 14 the faults do not overlap (answer 20 corrupt then 21 repeated would be Ok).
        for n in 1..=14u64 {
            let out = rig.on_frame(&cmd(&ids, Axle::Rear, ActuatorMode::Force, 10.0, &mut c));
            let expect = if n % 11 == 0 {
                None
            } else if n % 5 == 0 {
                Some(E2eStatus::WrongCrc)
            } else if n % 7 == 0 {
                Some(E2eStatus::Repeated)
            } else if n == 1 {
                Some(E2eStatus::Initial)
            } else if (n - 1) % 11 == 0 || (n - 1) % 5 == 0 {
                Some(E2eStatus::OkSomeLost)
            } else {
                Some(E2eStatus::Ok)
            };
            let got = out.map(|(_, f)| checker.check(Some(&f)));
            assert_eq!(got, expect, "answer {n}");
        }
    }
}
