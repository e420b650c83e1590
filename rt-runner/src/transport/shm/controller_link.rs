//! [`ShmController`]: the control law runs in another process (`rt-runner controller`).

use controller::{ControllerOutput, SuspensionSensors};

use super::exchange::{Exchange, ExchangeSpec, PeerStats};
use super::service::Role;
use super::watch::PeerHandle;
use super::wire::{
    controller_fingerprint, controller_output, ActuatorCommandSample, SensorFeedbackSample,
    ABI_VERSION, FLAG_BODY_ACC_VALID, FLAG_HELLO, FLAG_PLANT_STATE_VALID,
};
use super::ShmLinkConfig;
use crate::config::ModelSetup;
use crate::rt::monotonic_now_ns;
use crate::transport::{BodySensors, ControllerLink, LinkFault, LinkStats};

/// Counters of the controller exchange (reported at the end, never logged per cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ShmControllerCounters {
    /// Answers with the right `seq` inside the budget.
    pub answers: u64,
    /// Answers that arrived after their cycle's deadline (drained in a later cycle).
    pub late: u64,
    /// Other old answers drained: duplicates, hello echoes, answers older than 64 cycles.
    pub stale: u64,
    /// Cycles without an in-time answer (the bench held the last command).
    pub missed: u64,
    /// Misses reported as `PeerLost` because the controller process was dead or gone.
    pub peer_lost: u64,
    /// Answers with a `seq` from the future (a peer bug).
    pub invalid: u64,
    /// Publish failures.
    pub tx_failed: u64,
    /// Receive failures.
    pub rx_failed: u64,
}

/// The controller over iceoryx2: publish the sensors, notify, busy-poll for the answer
/// with the same `seq` until the deadline.
///
/// Busy-polling is the only wait precise enough here: iceoryx2's timed waits round a
/// 400 µs request up to 1–8 ms, and a blocking wake-up across cores costs 25–30 µs on
/// top of the ~7 µs round trip. The spin is bounded by `[shm] answer_budget_us`.
pub struct ShmController {
    x: Exchange<SensorFeedbackSample, ActuatorCommandSample>,
    budget_ns: u64,
    wheelbase_m: f64,
    /// This cycle's body (CG) acceleration, from [`ControllerLink::observe`].
    body_acc_mps2: f64,
    counters: ShmControllerCounters,
    window: AnswerWindow,
    rtt_ns: hdrhistogram::Histogram<u64>,
}

/// What an answer that is not the current cycle's is (see [`AnswerWindow::classify`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OldAnswer {
    /// The answer of one of the last 64 cycles that missed it: counted once as late.
    Late,
    /// A duplicate, or older than 64 cycles.
    Stale,
    /// A `seq` from the future: a peer bug.
    Invalid,
}

/// The last 64 cycles' missed answers, for telling a late answer from a stale one. Pure
/// and O(1): the decoding logic of `ShmController::update`, fuzzed in `tests/fuzz_wire.rs`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AnswerWindow {
    /// Bit j set: cycle `last_cycle - j` missed its answer.
    miss_mask: u64,
    last_cycle: u64,
}

impl AnswerWindow {
    /// Moves the window to `cycle` (cycles only go forward).
    #[inline]
    pub fn advance(&mut self, cycle: u64) {
        let shift = cycle.wrapping_sub(self.last_cycle);
        self.miss_mask = if shift >= 64 {
            0
        } else {
            self.miss_mask << shift
        };
        self.last_cycle = cycle;
    }

    /// The current cycle got no answer in time.
    #[inline]
    pub fn mark_missed(&mut self) {
        self.miss_mask |= 1;
    }

    /// Classifies an answer with `seq` received during `cycle` (after [`advance`](Self::advance)
    /// to it) that is not this cycle's; a late answer is consumed.
    #[inline]
    pub fn classify(&mut self, cycle: u64, seq: u64) -> OldAnswer {
        if seq > cycle {
            return OldAnswer::Invalid;
        }
        let age = cycle - seq;
        if age < 64 && self.miss_mask & (1 << age) != 0 {
            self.miss_mask &= !(1 << age);
            OldAnswer::Late
        } else {
            OldAnswer::Stale
        }
    }
}

impl ShmController {
    /// Connects to the controller of `link.bench_id` (waiting up to
    /// `link.connect_timeout_ms` for it) and checks it runs the same configuration.
    pub fn connect(
        link: &ShmLinkConfig,
        setup: &ModelSetup,
        peer: PeerHandle,
    ) -> Result<Self, super::exchange::ConnectError> {
        let spec = ExchangeSpec::to_peer(link, Role::Controller, controller_fingerprint(setup));
        let x = Exchange::connect(spec, peer)?;
        Ok(Self {
            x,
            budget_ns: link.budget_us * 1000,
            wheelbase_m: setup.vehicle.cg_to_front_axle_m + setup.vehicle.cg_to_rear_axle_m,
            body_acc_mps2: f64::NAN,
            counters: ShmControllerCounters::default(),
            window: AnswerWindow::default(),
            rtt_ns: hdrhistogram::Histogram::new_with_bounds(1, 1_000_000_000, 3)
                .expect("static histogram bounds"),
        })
    }

    /// Counters so far.
    pub fn counters(&self) -> &ShmControllerCounters {
        &self.counters
    }

    /// Round trips of in-time answers, ns.
    pub fn rtt_histogram(&self) -> &hdrhistogram::Histogram<u64> {
        &self.rtt_ns
    }

    /// Sends the stop sample now instead of on drop.
    pub fn stop(&mut self) {
        self.x.stop();
    }

    #[inline]
    fn classify_old(&mut self, cycle: u64, seq: u64) {
        match self.window.classify(cycle, seq) {
            OldAnswer::Late => self.counters.late += 1,
            OldAnswer::Stale => self.counters.stale += 1,
            OldAnswer::Invalid => self.counters.invalid += 1,
        }
    }
}

impl ControllerLink for ShmController {
    #[inline]
    fn observe(&mut self, body: &BodySensors) {
        self.body_acc_mps2 = body.body_acc_mps2;
    }

    #[inline]
    fn update(
        &mut self,
        cycle: u64,
        sensors: &SuspensionSensors,
        deadline_ns: u64,
    ) -> Result<ControllerOutput, LinkFault> {
        self.window.advance(cycle);
        let v = sensors.body_corner_velocity_mps;
        let t_send = monotonic_now_ns();
        let sample = SensorFeedbackSample {
            abi_version: ABI_VERSION,
            seq: cycle,
            runner_mono_ns: t_send,
            config_fingerprint: self.x.spec.fingerprint,
            body_corner_velocity_mps: v,
            suspension_velocity_mps: sensors.suspension_velocity_mps,
            body_acc_mps2: self.body_acc_mps2,
            // Rigid body: front = ẋc − L1·φ̇, rear = ẋc + L2·φ̇.
            pitch_rate_radps: (v[1] - v[0]) / self.wheelbase_m,
            state: sensors.state,
            actuator_force_n: sensors.actuator_force_n,
            measurements: sensors.measurements,
            flags: FLAG_BODY_ACC_VALID | FLAG_PLANT_STATE_VALID,
        };
        // The loan is iceoryx2's one unavoidable heap allocation per send (docs/shm.md).
        let sent = match self.x.publisher.loan_uninit() {
            Ok(s) => s.write_payload(sample).send().is_ok(),
            Err(_) => false,
        };
        if !sent {
            self.counters.tx_failed += 1;
            self.counters.missed += 1;
            self.window.mark_missed();
            return Err(LinkFault::TxFailed);
        }
        // Cheap when the controller is spinning; wakes it when it fell back to blocking.
        let _ = self.x.notifier.notify();
        let until = deadline_ns.min(t_send + self.budget_ns);
        loop {
            match self.x.subscriber.receive() {
                Ok(Some(a)) => {
                    if a.seq == cycle && a.abi_version == ABI_VERSION {
                        let out = controller_output(&a);
                        drop(a);
                        self.counters.answers += 1;
                        self.x.answer_pending = false;
                        let _ = self
                            .rtt_ns
                            .record(monotonic_now_ns().saturating_sub(t_send).max(1));
                        return Ok(out);
                    }
                    let (seq, flags) = (a.seq, a.flags);
                    drop(a);
                    if flags & FLAG_HELLO != 0 {
                        self.counters.stale += 1;
                    } else {
                        self.classify_old(cycle, seq);
                    }
                    continue;
                }
                Ok(None) => {}
                Err(_) => self.counters.rx_failed += 1,
            }
            if monotonic_now_ns() >= until {
                break;
            }
            core::hint::spin_loop();
        }
        self.counters.missed += 1;
        self.window.mark_missed();
        self.x.answer_pending = true;
        self.x.peer.poke();
        if self.x.peer.is_lost() {
            self.counters.peer_lost += 1;
            return Err(LinkFault::PeerLost);
        }
        Err(LinkFault::NoNewData)
    }

    fn name(&self) -> &'static str {
        "shm"
    }

    fn stats(&self) -> LinkStats {
        let h = &self.rtt_ns;
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        LinkStats::ShmController(ShmControllerStats {
            peer: self.x.peer_stats(),
            answer_budget_us: self.budget_ns / 1000,
            counters: self.counters,
            rtt_us: RttStats {
                n: h.len(),
                p50: us(0.5),
                p99: us(0.99),
                max: h.max() as f64 / 1e3,
            },
            heap_allocations_per_cycle: 1,
        })
    }

    fn shutdown(&mut self) {
        self.x.stop();
    }
}

/// Round-trip times of the answers, µs.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct RttStats {
    /// Answers measured.
    pub n: u64,
    /// Median, µs.
    pub p50: f64,
    /// 99th percentile, µs.
    pub p99: f64,
    /// Maximum, µs.
    pub max: f64,
}

/// End-of-run statistics of [`ShmController`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct ShmControllerStats {
    /// The exchange and its peer.
    #[serde(flatten)]
    pub peer: PeerStats,
    /// How long a cycle waits for the controller's answer, µs.
    pub answer_budget_us: u64,
    /// Every counter of the link (flattened into the summary, as before).
    #[serde(flatten)]
    pub counters: ShmControllerCounters,
    /// Round trips.
    pub rtt_us: RttStats,
    /// iceoryx2's loan per published sample.
    pub heap_allocations_per_cycle: u32,
}
