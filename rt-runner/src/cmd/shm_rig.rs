//! `rt-runner shm-rig CONFIG`: the hydraulic rig emulated in its own process over
//! iceoryx2, for benches without CAN. Each command is applied to the
//! [`controller::ActuatorModel`] (lag, saturation, slew from `[actuator]`) and answered
//! with the measured force, exactly as the in-process actuators do.
//!
//! The rig has the same watchdog rules as `rig-sim` ([`ShmRigCore`]): only a command
//! with the runner's config fingerprint and an advancing `seq` feeds it. After
//! `--watchdog-ms` without one, or on a command flagged `FLAG_RUNNER_FAULT` (the runner
//! latched a fault and finished its ramp-down), it latches its safe state: the force
//! ramps to zero, enable requests are refused, every answer carries
//! `FLAG_RIG_SAFE_STATE`, until `--rearm-frames` consecutive valid commands with both
//! actuators disabled re-arm it. The runner's `FLAG_STOP` (sent after its safe state)
//! ends the process: the stop is acknowledged by the peer loop, not seen here.

use controller::{ActuatorLimits, ActuatorModel};

use crate::cmd::args::PeerArgs;
use crate::cmd::controller::report;
use crate::process::CmdResult;
use crate::rt::monotonic_now_ns;
use crate::transport::can::rig_core::DEFAULT_REARM_FRAMES;
use crate::transport::shm::service::{Role, ServiceNames};
use crate::transport::shm::wire::{
    rig_fingerprint, ActuatorCommandSample, ActuatorFeedbackSample, ABI_VERSION,
    FLAG_ENVELOPE_VIOLATION, FLAG_PRESSURE_LOW, FLAG_RIG_ENABLED_FRONT, FLAG_RIG_ENABLED_REAR,
    FLAG_RIG_SAFE_STATE, FLAG_RUNNER_FAULT,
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
    /// Latch the safe state after this long without a valid command, ms (0: never),
    /// measured on the runner's publish stamps. Armed by the first valid command.
    #[arg(long, default_value_t = 50)]
    pub watchdog_ms: u64,
    /// Consecutive valid commands with both actuators disabled that re-arm a latched rig.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_REARM_FRAMES, value_parser = clap::value_parser!(u64).range(1..))]
    pub rearm_frames: u64,
    /// Report low hydraulic pressure (`FLAG_PRESSURE_LOW`) after N valid commands.
    #[arg(long, value_name = "N")]
    pub pressure_low_after: Option<u64>,
    /// Send the answer to every command with an actuator enabled (force control) this
    /// long after the command arrived, µs: a link that turns slow once the rig moves,
    /// for the `delay_margin` detector. The rig waits, so later commands queue behind.
    #[arg(long, value_name = "US", default_value_t = 0)]
    pub delay_us: u64,
}

/// The shm rig's watchdog and fault settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShmRigConfig {
    /// Longest gap between valid commands (runner publish stamps), ns; 0 disables.
    pub watchdog_ns: u64,
    /// Consecutive valid fully-disabled commands that clear the latch.
    pub rearm_frames: u64,
    /// `FLAG_PRESSURE_LOW` after this many valid commands.
    pub pressure_low_after: Option<u64>,
}

/// What the shm rig did, for its exit line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ShmRigStats {
    /// Valid commands applied.
    pub applied: u64,
    /// Commands ignored: another config fingerprint, or a `seq` that did not advance.
    pub rejected: u64,
    /// Commands outside the rig's own force/slew check.
    pub envelope_violations: u64,
    /// Times the watchdog latched the safe state.
    pub watchdog_trips: u64,
    /// Commands flagged runner fault or stop.
    pub runner_faults: u64,
    /// Times the re-arm sequence cleared the latch.
    pub rearms: u64,
    /// Enable requests refused while latched (per actuator).
    pub enable_refused: u64,
}

/// Most idle steps one watchdog expiry catches up (the ramp from 5 kN takes ~30).
const MAX_IDLE_STEPS: u64 = 10_000;

/// A disabled actuator within this of zero counts as at rest for the re-arm, N.
const REST_N: f64 = 0.5;

/// The shm rig's logic, free of iceoryx2: one command sample in, one feedback sample
/// out. The time base is the runner's publish stamp (`runner_mono_ns`): a gap the runner
/// did not cause (this process descheduled while commands queued up) is no silence.
#[derive(Debug, Clone)]
pub struct ShmRigCore {
    models: [ActuatorModel; 2],
    limits: ActuatorLimits,
    max_step_n: f64,
    dt_ns: u64,
    fingerprint: u64,
    cfg: ShmRigConfig,
    prev_setpoint_n: [f64; 2],
    last_seq: Option<u64>,
    last_valid_stamp_ns: Option<u64>,
    latched: bool,
    rearm_count: u64,
    stats: ShmRigStats,
}

impl ShmRigCore {
    /// A rig at rest with `limits`, stepped every `dt_s`, answering runners whose config
    /// fingerprint is `fingerprint`.
    pub fn new(limits: ActuatorLimits, dt_s: f64, fingerprint: u64, cfg: ShmRigConfig) -> Self {
        Self {
            models: [ActuatorModel::new(limits, dt_s); 2],
            limits,
            max_step_n: limits.max_slew_n_per_s * dt_s,
            dt_ns: ((dt_s * 1e9) as u64).max(1),
            fingerprint,
            cfg,
            prev_setpoint_n: [0.0; 2],
            last_seq: None,
            last_valid_stamp_ns: None,
            latched: false,
            rearm_count: 0,
            stats: ShmRigStats::default(),
        }
    }

    /// Counters.
    pub fn stats(&self) -> &ShmRigStats {
        &self.stats
    }

    /// Force each actuator produces now, N.
    pub fn force_n(&self) -> [f64; 2] {
        [self.models[0].force_n(), self.models[1].force_n()]
    }

    /// True while the safe state is latched.
    #[cfg(test)]
    pub fn is_latched(&self) -> bool {
        self.latched
    }

    /// Latches on a gap of more than the watchdog time before the command stamped
    /// `stamp_ns`, and ramps the force down for the periods the rig spent latched
    /// meanwhile (on its own clock it would have been ramping all along).
    fn check_watchdog(&mut self, stamp_ns: u64) {
        let (Some(last), wd) = (self.last_valid_stamp_ns, self.cfg.watchdog_ns) else {
            return;
        };
        let gap = stamp_ns.saturating_sub(last);
        if wd == 0 || self.latched || gap <= wd {
            return;
        }
        self.latched = true;
        self.rearm_count = 0;
        self.stats.watchdog_trips += 1;
        for _ in 0..((gap - wd) / self.dt_ns).min(MAX_IDLE_STEPS) {
            for m in &mut self.models {
                m.step(0.0);
            }
        }
    }

    /// Applies one command sample (received at `_rx_ns`) and returns the answer.
    pub fn answer(&mut self, c: &ActuatorCommandSample, _rx_ns: u64) -> ActuatorFeedbackSample {
        let valid =
            c.config_fingerprint == self.fingerprint && self.last_seq.is_none_or(|s| c.seq > s);
        let mut flags = 0;
        if valid {
            flags = self.apply(c);
        } else {
            // Not ours or a replay: not applied, and no proof that the runner is alive.
            self.stats.rejected += 1;
        }
        if self.latched {
            flags |= FLAG_RIG_SAFE_STATE;
        }
        if self
            .cfg
            .pressure_low_after
            .is_some_and(|n| self.stats.applied > n)
        {
            flags |= FLAG_PRESSURE_LOW;
        }
        ActuatorFeedbackSample {
            abi_version: ABI_VERSION,
            seq: c.seq,
            runner_mono_ns: c.runner_mono_ns,
            rig_mono_ns: monotonic_now_ns(),
            config_fingerprint: self.fingerprint,
            measured_force_n: self.force_n(),
            flags,
        }
    }

    /// Applies a valid command; returns its envelope and enable flags.
    fn apply(&mut self, c: &ActuatorCommandSample) -> u32 {
        self.check_watchdog(c.runner_mono_ns);
        self.last_seq = Some(c.seq);
        self.last_valid_stamp_ns = Some(c.runner_mono_ns);
        self.stats.applied += 1;
        if c.flags & FLAG_RUNNER_FAULT != 0 {
            self.stats.runner_faults += 1;
            self.latched = true;
            self.rearm_count = 0;
        }
        let mut flags = 0;
        for (i, enable_bit) in [FLAG_RIG_ENABLED_FRONT, FLAG_RIG_ENABLED_REAR]
            .into_iter()
            .enumerate()
        {
            let f = c.force_n[i];
            // The runner guarantees the envelope; a rig still checks what it gets.
            let inside = f.is_finite()
                && f.abs() <= self.limits.max_force_n
                && (f - self.prev_setpoint_n[i]).abs() <= self.max_step_n * (1.0 + 1e-9);
            if !inside {
                flags |= FLAG_ENVELOPE_VIOLATION;
                self.stats.envelope_violations += 1;
            }
            let f = if f.is_finite() { f } else { 0.0 };
            self.prev_setpoint_n[i] = f;
            let follow = c.enabled[i] != 0 && !self.latched;
            if c.enabled[i] != 0 && self.latched {
                self.stats.enable_refused += 1;
            }
            // A disabled actuator produces no force command (as in-process).
            self.models[i].step(if follow { f } else { 0.0 });
            if follow {
                flags |= enable_bit;
            }
        }
        if self.latched && c.flags & FLAG_RUNNER_FAULT == 0 {
            self.rearm_count = if c.enabled == [0, 0] {
                self.rearm_count + 1
            } else {
                0
            };
            let at_rest = self.models.iter().all(|m| m.force_n().abs() < REST_N);
            if at_rest && self.rearm_count >= self.cfg.rearm_frames {
                self.latched = false;
                self.rearm_count = 0;
                self.stats.rearms += 1;
            }
        }
        flags
    }
}

/// Runs `rt-runner shm-rig`. Exit codes as `rt-runner controller`.
pub fn main(args: &ShmRigArgs) -> CmdResult {
    let tag = "rt-runner shm-rig";
    let (cfg, setup) = args.peer.load()?;
    let bench_id = cfg.run.bench_id.clone();
    let names = ServiceNames::new(&bench_id);
    let spec = args.peer.spec(
        &cfg,
        &setup,
        Role::Rig,
        (names.rig_command, names.rig_feedback),
        rig_fingerprint(&setup),
        args.spin,
    );
    let mut core = ShmRigCore::new(
        setup.actuator,
        setup.dt_s,
        spec.fingerprint,
        ShmRigConfig {
            watchdog_ns: args.watchdog_ms * 1_000_000,
            rearm_frames: args.rearm_frames,
            pressure_low_after: args.pressure_low_after,
        },
    );
    let (end, stats) = args
        .peer
        .serve(tag, &cfg, &spec, |c: &ActuatorCommandSample, rx_ns| {
            let answer = core.answer(c, rx_ns);
            let forcing = c.enabled.iter().any(|&e| e != 0);
            let delay_ns = if forcing { args.delay_us * 1000 } else { 0 };
            let due_ns = rx_ns.saturating_add(delay_ns);
            // Sleeping, not spinning: a test rig must not eat a shared CPU.
            let now = monotonic_now_ns();
            if due_ns > now {
                std::thread::sleep(std::time::Duration::from_nanos(due_ns - now));
            }
            answer
        });
    let st = core.stats();
    let [front, rear] = core.force_n();
    let counts = format!(
        "applied {} commands, {} rejected, {} envelope violations, {} watchdog trips, {} runner faults, {} re-arms, \
         {} sequence gaps, {} publish failures; final force {front:.1} / {rear:.1} N",
        st.applied,
        st.rejected,
        st.envelope_violations,
        st.watchdog_trips,
        st.runner_faults,
        st.rearms,
        stats.seq_gaps,
        stats.tx_failed,
    );
    report(tag, &bench_id, &end, &counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const FP: u64 = 0xF00D;

    struct Runner {
        rig: ShmRigCore,
        seq: u64,
        now_ns: u64,
    }

    impl Runner {
        fn new(watchdog_ms: u64) -> Self {
            Self {
                rig: ShmRigCore::new(
                    ActuatorLimits::PAPER,
                    1e-3,
                    FP,
                    ShmRigConfig {
                        watchdog_ns: watchdog_ms * MS,
                        rearm_frames: 10,
                        pressure_low_after: None,
                    },
                ),
                seq: 0,
                now_ns: 5_000 * MS,
            }
        }

        /// One command 1 ms after the previous one.
        fn send(&mut self, force_n: f64, enabled: u8) -> ActuatorFeedbackSample {
            self.send_with(force_n, enabled, FP, 0)
        }

        fn send_with(&mut self, f: f64, en: u8, fp: u64, flags: u32) -> ActuatorFeedbackSample {
            self.now_ns += MS;
            self.seq += 1;
            let c = ActuatorCommandSample {
                seq: self.seq,
                runner_mono_ns: self.now_ns,
                config_fingerprint: fp,
                force_n: [f, f],
                enabled: [en; 2],
                flags,
                ..Default::default()
            };
            self.rig.answer(&c, self.now_ns)
        }

        /// Ramps both actuators to `f` within the envelope and holds it.
        fn hold(&mut self, f: f64) -> ActuatorFeedbackSample {
            let mut u = 0.0;
            let mut fb = self.send(0.0, 1);
            for _ in 0..200 {
                u += (f - u).clamp(-200.0, 200.0);
                fb = self.send(u, 1);
            }
            fb
        }
    }

    const BOTH: u32 = FLAG_RIG_ENABLED_FRONT | FLAG_RIG_ENABLED_REAR;

    #[test]
    fn nominal_commands_are_followed_and_flagged_enabled() {
        let mut r = Runner::new(50);
        let fb = r.hold(1000.0);
        assert_eq!(fb.flags, BOTH);
        assert!((fb.measured_force_n[0] - 1000.0).abs() < 1e-6);
        // Same numbers as the in-process actuator model.
        let mut m = ActuatorModel::new(ActuatorLimits::PAPER, 1e-3);
        let mut r = Runner::new(50);
        for k in 0..50 {
            let u = 20.0 * k as f64;
            assert_eq!(r.send(u, 1).measured_force_n[1], m.step(u));
        }
    }

    #[test]
    fn watchdog_latches_ramps_down_and_needs_the_rearm_sequence() {
        let mut r = Runner::new(50);
        r.hold(1000.0);
        // 40 ms of silence is fine.
        r.now_ns += 40 * MS;
        assert_eq!(r.send(1000.0, 1).flags, BOTH);
        // 60 ms is not: latched, and the force ramped down meanwhile (≈10 periods).
        r.now_ns += 60 * MS;
        let fb = r.send(1000.0, 1);
        assert_eq!(fb.flags, FLAG_RIG_SAFE_STATE);
        assert!(fb.measured_force_n[0] < 100.0, "{fb:?}");
        for _ in 0..40 {
            let fb = r.send(1000.0, 1);
            assert_eq!(fb.flags & (FLAG_RIG_SAFE_STATE | BOTH), FLAG_RIG_SAFE_STATE);
        }
        assert!(r.rig.force_n()[0].abs() < REST_N);
        // Nine disabled commands, then an enable request: the sequence starts over.
        for _ in 0..9 {
            r.send(0.0, 0);
        }
        assert_eq!(r.send(0.0, 1).flags, FLAG_RIG_SAFE_STATE);
        for _ in 0..9 {
            assert_eq!(r.send(0.0, 0).flags, FLAG_RIG_SAFE_STATE);
        }
        // The tenth consecutive one re-arms.
        assert_eq!(r.send(0.0, 0).flags, 0);
        assert_eq!(r.send(100.0, 1).flags, BOTH);
        let st = *r.rig.stats();
        assert_eq!((st.watchdog_trips, st.rearms), (1, 1));
        assert_eq!(st.enable_refused, 2 * 42);
    }

    #[test]
    fn foreign_or_replayed_commands_do_not_feed_the_watchdog() {
        for replay in [false, true] {
            let mut r = Runner::new(50);
            r.hold(500.0);
            for _ in 0..60 {
                if replay {
                    // Same seq again: a stale sample.
                    r.seq -= 1;
                    r.send(500.0, 1);
                } else {
                    r.send_with(500.0, 1, FP ^ 1, 0);
                }
            }
            assert!(!r.rig.is_latched());
            assert_eq!(r.rig.stats().rejected, 60);
            let fb = r.send(500.0, 1);
            assert_eq!(
                fb.flags & FLAG_RIG_SAFE_STATE,
                FLAG_RIG_SAFE_STATE,
                "{replay}"
            );
        }
    }

    #[test]
    fn runner_fault_latches_and_pressure_low_is_reported() {
        let mut r = Runner::new(0);
        r.rig.cfg.pressure_low_after = Some(300);
        r.hold(2000.0);
        let fb = r.send_with(2000.0, 1, FP, FLAG_RUNNER_FAULT);
        assert_eq!(fb.flags & (FLAG_RIG_SAFE_STATE | BOTH), FLAG_RIG_SAFE_STATE);
        // Ramps down at the slew limit while commands keep coming.
        assert!((fb.measured_force_n[0] - 1800.0).abs() < 1e-6, "{fb:?}");
        for _ in 0..98 {
            r.send(0.0, 0);
        }
        assert_eq!(r.send(0.0, 0).flags, FLAG_PRESSURE_LOW);
        assert_eq!(r.rig.stats().runner_faults, 1);
    }
}
