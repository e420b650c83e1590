//! [`CanController`]: a controller ECU on CAN as a [`ControllerLink`]
//! (`run.controller = "can"`).
//!
//! Each update sends the cycle's sensor frames (`SensorFeedbackFront`, `…Rear`, then
//! `…Body`, each with its own alive counter and CRC), then waits until the cycle's
//! deadline for one `ControllerRequest` per axle. A request is *fresh* only if it passes
//! the E2E check and state machine, decodes, says `valid`, and echoes the alive counter
//! of the body frame just sent (`sensor_counter`): an answer to an older set is late and
//! never used. The request then goes through the bench's `CommandEnvelope` like any
//! controller's output; it is never trusted to be inside the limits.
//!
//! | what arrived this cycle (per axle) | counted | result |
//! | --- | --- | --- |
//! | a fresh request on both axles | `requests_fresh` | `Ok(force requests)` |
//! | nothing | `requests_missing` | `Err(NoNewData)` |
//! | only answers to older sets | `requests_late` | `Err(NoNewData)` |
//! | bad CRC, counter jump, repeated counter, `valid = 0`, state machine not valid | `e2e`, `requests_not_valid`, `sm_not_valid` | `Err(Invalid)` |
//! | bus-off, interface down | `bus_off` | `Err(PeerLost)` (sticky) |
//!
//! The bench holds the last request for `safety.controller_timeout_cycles` and then
//! ramps to the safe state (`controller_lost`); each missed or invalid cycle is a
//! `/fault` record. Nothing here allocates per cycle.

use can_protocol::{
    AliveCounter, Axle, BodySensorFeedback, CanFrame, CanIdMap, ControllerRequest,
    CornerSensorFeedback, E2eChecker, E2eSmConfig, E2eSmState, E2eStateMachine, E2eStatus,
    FrameKind,
};
use controller::{ControllerOutput, SuspensionSensors};

use crate::rt::monotonic_now_ns;
use crate::transport::{BodySensors, ControllerLink, LinkFault, LinkStats};

use super::link::E2eCounts;
use super::socket::{FrameIo, RecvEvent, SendError};

/// Everything the ECU link counts (never logged per cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct EcuCounters {
    /// Sensor sets sent (three frames each).
    pub sensor_sets_tx: u64,
    /// Frames sent.
    pub frames_tx: u64,
    /// Frames received (error frames excluded).
    pub frames_rx: u64,
    /// ControllerRequest frames received.
    pub requests_rx: u64,
    /// Cycles with a fresh request on both axles.
    pub requests_fresh: u64,
    /// Cycles in which an axle got no request at all.
    pub requests_missing: u64,
    /// Valid requests that answered an older sensor set (arrived after their cycle).
    pub requests_late: u64,
    /// Requests with `valid = 0`.
    pub requests_not_valid: u64,
    /// Requests (per axle) beyond the configured force limit: the envelope clips them.
    pub requests_over_limit: u64,
    /// Requests with a good CRC whose signals failed to decode.
    pub decode_errors: u64,
    /// Requests rejected because the axle's E2E state machine was not valid.
    pub sm_not_valid: u64,
    /// E2E statuses of the requests (both axles).
    pub e2e: E2eCounts,
    /// Sensor values beyond their signal's range, sent saturated.
    pub sensor_saturated: u64,
    /// Frames with an ID the filter should have kept out (expected 0).
    pub rx_unexpected: u64,
    /// Error frames received.
    pub error_frames: u64,
    /// Bus-off error frames.
    pub bus_off: u64,
    /// Transmit attempts that found the queue full.
    pub tx_queue_full: u64,
    /// Frames that could not be sent.
    pub tx_failed: u64,
    /// Worst time from the first sensor frame out to the last fresh request in, ns.
    pub round_trip_max_ns: u64,
    /// Sum of those round trips, ns (mean = sum / `requests_fresh`).
    pub round_trip_sum_ns: u64,
}

impl EcuCounters {
    /// One line for the end-of-run report.
    pub fn summary_line(&self) -> String {
        let e = &self.e2e;
        format!(
            "ecu: sets {} fresh {} missing {} late {} not-valid {} over-limit {} decode-err {} sm-not-valid {}; \
             e2e ok {} some-lost {} repeated {} wrong-seq {} wrong-crc {}; saturated sensors {}; tx failed {}; \
             round trip mean {:.1} µs max {:.1} µs",
            self.sensor_sets_tx,
            self.requests_fresh,
            self.requests_missing,
            self.requests_late,
            self.requests_not_valid,
            self.requests_over_limit,
            self.decode_errors,
            self.sm_not_valid,
            e.ok + e.initial,
            e.ok_some_lost,
            e.repeated,
            e.wrong_sequence,
            e.wrong_crc,
            self.sensor_saturated,
            self.tx_failed,
            self.round_trip_sum_ns as f64 / self.requests_fresh.max(1) as f64 / 1e3,
            self.round_trip_max_ns as f64 / 1e3,
        )
    }
}

/// End-of-run statistics of [`CanController`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct CanControllerStats {
    /// Every counter of the link.
    pub counters: EcuCounters,
    /// Why the ECU was declared lost, if it was.
    pub peer_lost: Option<&'static str>,
    /// E2E state machine state per axle at the end.
    pub e2e_state: [String; 2],
}

/// Link parameters.
#[derive(Debug, Clone, Copy)]
pub struct CanControllerConfig {
    /// The ID map of the controller bus.
    pub ids: CanIdMap,
    /// Largest accepted alive-counter jump of the requests (1..=14).
    pub max_delta_counter: u8,
    /// E2E state machine per request ID.
    pub sm: E2eSmConfig,
    /// The configured force limit, N: requests beyond it are counted.
    pub max_force_n: f64,
    /// How long one sensor frame may wait for room in the transmit queue, ns.
    pub tx_retry_ns: u64,
}

impl CanControllerConfig {
    /// Defaults: counter jumps up to 3, the protocol's default state machine.
    pub fn new(ids: CanIdMap, max_force_n: f64) -> Self {
        Self {
            ids,
            max_delta_counter: 3,
            sm: E2eSmConfig::DEFAULT,
            max_force_n,
            tx_retry_ns: 50_000,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct RequestRx {
    checker: E2eChecker,
    sm: E2eStateMachine,
}

#[derive(Debug, Clone, Copy, Default)]
struct AxleCycle {
    seen: bool,
    bad: bool,
    late: bool,
    fresh_n: Option<f64>,
}

/// Receive events handled per update at most.
const MAX_EVENTS_PER_CYCLE: u32 = 64;

/// Why the ECU counts as lost (sticky).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EcuLostCause {
    /// The controller bus went bus-off.
    BusOff,
    /// The interface went down (errno).
    InterfaceDown(i32),
}

impl EcuLostCause {
    /// Machine name.
    pub fn as_str(self) -> &'static str {
        match self {
            EcuLostCause::BusOff => "bus_off",
            EcuLostCause::InterfaceDown(_) => "interface_down",
        }
    }
}

/// The controller ECU over SocketCAN (or any [`FrameIo`]).
pub struct CanController<S: FrameIo = super::socket::RawCanSocket> {
    io: S,
    cfg: CanControllerConfig,
    req_ids: [u16; 2],
    sensor_counters: [AliveCounter; 3],
    axles: [RequestRx; 2],
    body: BodySensors,
    lost: Option<EcuLostCause>,
    counters: EcuCounters,
}

/// `v` inside `spec`'s range (NaN becomes 0), and whether it had to be changed.
fn saturate(spec: &can_protocol::layout::SignalSpec, v: f64) -> (f64, bool) {
    if v.is_nan() {
        return (0.0, true);
    }
    let c = v.clamp(spec.min(), spec.max());
    (c, c != v)
}

impl<S: FrameIo> CanController<S> {
    /// A link over `io`.
    pub fn new(io: S, cfg: CanControllerConfig) -> Result<Self, super::CanError> {
        let ids = cfg.ids;
        let sm = E2eStateMachine::new(cfg.sm)?;
        let rx = |a| -> Result<RequestRx, super::CanError> {
            Ok(RequestRx {
                checker: E2eChecker::for_kind(
                    FrameKind::ControllerRequest(a),
                    cfg.max_delta_counter,
                )?,
                sm,
            })
        };
        Ok(Self {
            io,
            req_ids: Axle::ALL.map(|a| ids.id(FrameKind::ControllerRequest(a))),
            sensor_counters: [AliveCounter::ZERO; 3],
            axles: [rx(Axle::Front)?, rx(Axle::Rear)?],
            body: BodySensors::default(),
            lost: None,
            counters: EcuCounters::default(),
            cfg,
        })
    }

    /// Counters so far.
    pub fn counters(&self) -> &EcuCounters {
        &self.counters
    }

    /// Why the ECU counts as lost, if it does.
    pub fn lost(&self) -> Option<EcuLostCause> {
        self.lost
    }

    /// E2E state machine state of each request ID.
    pub fn e2e_states(&self) -> [E2eSmState; 2] {
        [self.axles[0].sm.state(), self.axles[1].sm.state()]
    }

    /// The frame transport.
    pub fn io(&self) -> &S {
        &self.io
    }

    fn send(&mut self, frame: &CanFrame) -> bool {
        let mut r = self.io.send(frame);
        if r == Err(SendError::QueueFull) {
            self.counters.tx_queue_full += 1;
            let until = monotonic_now_ns() + self.cfg.tx_retry_ns;
            while r == Err(SendError::QueueFull) && monotonic_now_ns() < until {
                std::hint::spin_loop();
                r = self.io.send(frame);
            }
        }
        match r {
            Ok(()) => {
                self.counters.frames_tx += 1;
                true
            }
            Err(e) => {
                self.counters.tx_failed += 1;
                if let SendError::Down(errno) = e {
                    self.lost.get_or_insert(EcuLostCause::InterfaceDown(errno));
                }
                false
            }
        }
    }

    /// Encodes and sends the three sensor frames; false if any could not go out.
    fn send_sensors(&mut self, s: &SuspensionSensors) -> bool {
        use can_protocol::layout as l;
        let mut sat = 0;
        let mut clip = |spec: &l::SignalSpec, v: f64| {
            let (c, changed) = saturate(spec, v);
            sat += u64::from(changed);
            c
        };
        let ids = self.cfg.ids;
        let b = self.body;
        let corner =
            |a: Axle, clip: &mut dyn FnMut(&l::SignalSpec, f64) -> f64| CornerSensorFeedback {
                axle: a,
                body_velocity_mps: clip(
                    &l::BODY_VELOCITY_MPS,
                    s.body_corner_velocity_mps[a.index()],
                ),
                suspension_velocity_mps: clip(
                    &l::SUSPENSION_VELOCITY_MPS,
                    s.suspension_velocity_mps[a.index()],
                ),
                suspension_deflection_m: clip(
                    &l::SUSPENSION_DEFLECTION_M,
                    b.suspension_deflection_m[a.index()],
                ),
            };
        let front = corner(Axle::Front, &mut clip);
        let rear = corner(Axle::Rear, &mut clip);
        let body = BodySensorFeedback {
            body_accel_mps2: clip(&l::BODY_ACCEL_MPS2, b.body_acc_mps2),
            pitch_rate_radps: clip(&l::PITCH_RATE_RADPS, b.pitch_rate_radps),
            heave_velocity_mps: clip(&l::HEAVE_VELOCITY_MPS, b.heave_velocity_mps),
        };
        self.counters.sensor_saturated += sat;
        let frames = [
            front.encode(&ids, self.sensor_counters[0].post_inc()),
            rear.encode(&ids, self.sensor_counters[1].post_inc()),
            body.encode(&ids, self.sensor_counters[2].post_inc()),
        ];
        let mut ok = true;
        for f in frames {
            // Saturated values always encode; an error here is a bug, counted.
            match f {
                Ok(f) => ok &= self.send(&f),
                Err(_) => {
                    self.counters.tx_failed += 1;
                    ok = false;
                }
            }
        }
        self.counters.sensor_sets_tx += 1;
        ok
    }

    fn on_request(&mut self, i: usize, frame: &CanFrame, want: AliveCounter, cyc: &mut AxleCycle) {
        self.counters.requests_rx += 1;
        cyc.seen = true;
        let ax = &mut self.axles[i];
        let status = ax.checker.check(Some(frame));
        self.counters.e2e.add(status);
        ax.sm.update(status);
        if status.is_error() || status == E2eStatus::Repeated {
            // A corrupted frame or a counter that does not advance: the ECU's output
            // cannot be trusted this cycle.
            cyc.bad = true;
            return;
        }
        if !status.is_new_valid_data() {
            return;
        }
        let req = match ControllerRequest::decode(&self.cfg.ids, frame) {
            Ok((r, _)) => r,
            Err(_) => {
                self.counters.decode_errors += 1;
                cyc.bad = true;
                return;
            }
        };
        if req.sensor_counter != want {
            self.counters.requests_late += 1;
            cyc.late = true;
            return;
        }
        if !req.valid {
            self.counters.requests_not_valid += 1;
            cyc.bad = true;
            return;
        }
        let usable =
            ax.sm.is_valid() || (ax.sm.state() == E2eSmState::Init && ax.sm.error_count() == 0);
        if !usable {
            self.counters.sm_not_valid += 1;
            cyc.bad = true;
            return;
        }
        if req.force_request_n.abs() > self.cfg.max_force_n {
            self.counters.requests_over_limit += 1;
        }
        cyc.fresh_n = Some(req.force_request_n);
    }

    /// Handles one event; false when the wait is over (timeout, socket down).
    fn on_event(&mut self, ev: RecvEvent, want: AliveCounter, cyc: &mut [AxleCycle; 2]) -> bool {
        match ev {
            RecvEvent::Frame(f, _) => {
                self.counters.frames_rx += 1;
                if f.id == self.req_ids[0] {
                    self.on_request(0, &f, want, &mut cyc[0]);
                } else if f.id == self.req_ids[1] {
                    self.on_request(1, &f, want, &mut cyc[1]);
                } else {
                    self.counters.rx_unexpected += 1;
                }
                true
            }
            RecvEvent::Error(e) => {
                self.counters.error_frames += 1;
                if e.is_bus_off() {
                    self.counters.bus_off += 1;
                    self.lost.get_or_insert(EcuLostCause::BusOff);
                }
                true
            }
            RecvEvent::Unexpected => {
                self.counters.rx_unexpected += 1;
                true
            }
            RecvEvent::Timeout => false,
            RecvEvent::Down(e) => {
                self.lost.get_or_insert(EcuLostCause::InterfaceDown(e));
                false
            }
        }
    }
}

impl<S: FrameIo> ControllerLink for CanController<S> {
    fn observe(&mut self, body: &BodySensors) {
        self.body = *body;
    }

    fn update(
        &mut self,
        _cycle: u64,
        sensors: &SuspensionSensors,
        deadline_ns: u64,
    ) -> Result<ControllerOutput, LinkFault> {
        let mut cyc = [AxleCycle::default(); 2];
        let want = self.sensor_counters[2];
        let t0 = monotonic_now_ns();
        let sent = self.send_sensors(sensors);
        let mut events = 0;
        loop {
            let waiting = cyc.iter().any(|c| c.fresh_n.is_none()) && self.lost.is_none();
            let ev = self
                .io
                .recv_until(if waiting && sent { deadline_ns } else { 0 });
            if !self.on_event(ev, want, &mut cyc) {
                break;
            }
            events += 1;
            if events >= MAX_EVENTS_PER_CYCLE {
                break;
            }
        }
        for (ax, c) in self.axles.iter_mut().zip(&cyc) {
            if !c.seen {
                let s = ax.checker.check(None);
                self.counters.e2e.add(s);
                ax.sm.update(s);
                self.counters.requests_missing += 1;
            }
        }
        if self.lost.is_some() {
            return Err(LinkFault::PeerLost);
        }
        if !sent {
            return Err(LinkFault::TxFailed);
        }
        if cyc.iter().any(|c| c.bad) {
            return Err(LinkFault::Invalid);
        }
        match (cyc[0].fresh_n, cyc[1].fresh_n) {
            (Some(f), Some(r)) => {
                let rt = monotonic_now_ns().saturating_sub(t0);
                let c = &mut self.counters;
                c.requests_fresh += 1;
                c.round_trip_sum_ns += rt;
                c.round_trip_max_ns = c.round_trip_max_ns.max(rt);
                Ok(ControllerOutput {
                    force_request_n: [f, r],
                    ..ControllerOutput::default()
                })
            }
            _ => Err(LinkFault::NoNewData),
        }
    }

    fn name(&self) -> &'static str {
        "socketcan-ecu"
    }

    fn stats(&self) -> LinkStats {
        let [front, rear] = self.e2e_states();
        LinkStats::CanController(CanControllerStats {
            counters: self.counters,
            peer_lost: self.lost.map(EcuLostCause::as_str),
            e2e_state: [format!("{front:?}"), format!("{rear:?}")],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::{Bench, BenchPhase, InProcessBench, SafeReason, SafetyLimits};
    use crate::config::ModelSetup;
    use crate::transport::can::ecu_core::{EcuCore, EcuFaults};
    use crate::transport::can::loopback::{LoopbackEcu, LoopbackEcuHandle, LoopbackRig};
    use crate::transport::can::rig_core::{RigBehaviour, RigCore};
    use crate::transport::can::{CanActuators, CanLinkConfig};
    use crate::transport::{ActuatorLink, InProcessActuators};
    use can_protocol::{ActuatorCommand as CommandMsg, ActuatorMode};
    use controller::ActuatorLimits;

    const CONTROLLER_TIMEOUT: u32 = 5;
    /// Cycle at which the injected ECU faults start (answers count from 1).
    const ONSET: u64 = 300;

    fn setup() -> ModelSetup {
        crate::testing::sine_sweep_config().model_setup().unwrap()
    }

    fn safety() -> SafetyLimits {
        SafetyLimits {
            feedback_timeout_cycles: 10,
            controller_timeout_cycles: CONTROLLER_TIMEOUT,
            ..SafetyLimits::default()
        }
    }

    fn ecu(faults: EcuFaults, late_cycles: u64) -> (CanController<LoopbackEcu>, LoopbackEcuHandle) {
        let ids = CanIdMap::DEFAULT;
        let io = LoopbackEcu::new(EcuCore::new(ids, setup().skyhook(), faults), late_cycles);
        let h = io.handle();
        (
            CanController::new(io, CanControllerConfig::new(ids, 5000.0)).unwrap(),
            h,
        )
    }

    fn nominal() -> EcuFaults {
        EcuFaults {
            inject_from: 1,
            ..EcuFaults::default()
        }
    }

    /// Runs until Safe or `max` cycles; the first cycle with a safe-state reason.
    fn run<A: ActuatorLink, C: ControllerLink>(b: &mut Bench<A, C>, max: u64) -> Option<u64> {
        run_from(b, max).1
    }

    /// [`run`], also returning the first cycle with a missed controller answer.
    fn run_from<A: ActuatorLink, C: ControllerLink>(
        b: &mut Bench<A, C>,
        max: u64,
    ) -> (Option<u64>, Option<u64>) {
        let (mut entered, mut missed) = (None, None);
        for k in 0..max {
            b.cycle(0, u64::MAX);
            if missed.is_none() && b.counters().controller_missed > 0 {
                missed = Some(k);
            }
            if entered.is_none() && b.safe_reason().is_some() {
                entered = Some(k);
            }
            if b.phase() == BenchPhase::Safe {
                break;
            }
        }
        (missed, entered)
    }

    fn rms_of<A: ActuatorLink, C: ControllerLink>(b: &mut Bench<A, C>, steps: u64) -> f64 {
        while b.plant_cycles() < steps {
            b.cycle(0, u64::MAX);
            assert!(b.safe_reason().is_none(), "{:?}", b.safe_reason());
        }
        b.metrics().rms_acc_mps2
    }

    /// The ECU loop over the loopback closes the loop like the in-process law. The
    /// only difference is the sensor quantisation (0.1 mm/s on both velocities) and
    /// the 0.01 N request resolution: the PID's D path (Kd·N = 10 kN per m/s of a step)
    /// turns one sensor LSB into at most 1 N, against kN requests.
    #[test]
    fn closed_loop_through_the_ecu_matches_the_in_process_law() {
        let s = setup();
        let steps = 3000;
        let reference = rms_of(&mut InProcessBench::in_process(&s, safety()), steps);
        let (link, h) = ecu(nominal(), 0);
        let mut b = Bench::new(
            &s,
            InProcessActuators::new(s.actuator, s.dt_s),
            link,
            safety(),
        );
        let rms = rms_of(&mut b, steps);
        let rel = (rms / reference - 1.0).abs();
        crate::process::stderr_line(format_args!(
            "ECU over loopback: rms {rms} vs in process {reference}: relative {rel:.2e}"
        ));
        assert!(rel < 1e-3, "{rms} vs {reference} ({rel:.2e})");
        let c = b.controller_link().counters();
        assert_eq!(c.requests_fresh, b.plant_cycles(), "{c:?}");
        assert_eq!(
            c.requests_missing + c.requests_late + c.requests_not_valid + c.e2e.errors(),
            0,
            "{c:?}"
        );
        assert_eq!(c.sensor_saturated, 0, "{c:?}");
        assert_eq!(b.counters().controller_missed, 0);
        assert_eq!(h.stats().sets_invalid, 0);
        assert!(b.metrics().peak_force_n[0] > 1000.0);

        // The rig on CAN too: both links over their loopbacks.
        let ids = CanIdMap::DEFAULT;
        let rig = LoopbackRig::new(
            RigCore::new(ids, ActuatorLimits::PAPER, s.dt_s, RigBehaviour::default()),
            false,
        );
        let actuators =
            CanActuators::new(rig, CanLinkConfig::new(ids, 5000.0, 200_000.0, s.dt_s)).unwrap();
        let (link, _) = ecu(nominal(), 0);
        let mut both = Bench::new(&s, actuators, link, safety());
        let rms2 = rms_of(&mut both, steps);
        assert!(
            (rms2 / reference - 1.0).abs() < 1e-3,
            "{rms2} vs {reference}"
        );
        let LinkStats::CanController(st) = both.controller_link().stats() else {
            panic!("the ECU link reports its statistics");
        };
        assert_eq!(st.e2e_state, ["Valid".to_string(), "Valid".to_string()]);
    }

    /// Every ECU fault: the bench holds the last request for the timeout, then ramps
    /// down with `controller_lost` and the right fault kind, and the link counted it.
    #[test]
    fn every_ecu_fault_reaches_the_safe_state_with_its_reason() {
        let s = setup();
        let cases: [(&str, EcuFaults, u64, LinkFault); 4] = [
            (
                "silent",
                EcuFaults {
                    silent_after: Some(ONSET),
                    ..nominal()
                },
                0,
                LinkFault::NoNewData,
            ),
            (
                "late by one cycle",
                EcuFaults {
                    inject_from: ONSET + 1,
                    ..nominal()
                },
                1,
                LinkFault::NoNewData,
            ),
            (
                "bad crc",
                EcuFaults {
                    bad_crc_after: Some(ONSET),
                    ..nominal()
                },
                0,
                LinkFault::Invalid,
            ),
            (
                "stuck counter",
                EcuFaults {
                    stuck_counter_after: Some(ONSET),
                    ..nominal()
                },
                0,
                LinkFault::Invalid,
            ),
        ];
        for (name, faults, late, want) in cases {
            let (link, _) = ecu(faults, late);
            let mut b = Bench::new(
                &s,
                InProcessActuators::new(s.actuator, s.dt_s),
                link,
                safety(),
            );
            let (missed, entered) = run_from(&mut b, 5000);
            let entered = entered.unwrap_or_else(|| panic!("{name}: never tripped"));
            // The first Active cycle is the first controller update (answer 1).
            let first_bad = b.counters().connect_cycles - 1 + ONSET;
            assert_eq!(missed, Some(first_bad), "{name}");
            assert_eq!(b.phase(), BenchPhase::Safe, "{name}");
            assert_eq!(
                b.safe_reason(),
                Some(SafeReason::ControllerLost(want)),
                "{name}"
            );
            // Held for CONTROLLER_TIMEOUT cycles, lost on the next one.
            assert_eq!(
                entered,
                first_bad + u64::from(CONTROLLER_TIMEOUT),
                "{name}: tripped at {entered}, first bad answer at {first_bad}"
            );
            let bc = b.counters();
            assert_eq!(
                bc.controller_missed,
                u64::from(CONTROLLER_TIMEOUT) + 1,
                "{name}"
            );
            let invalid = if want == LinkFault::Invalid {
                bc.controller_missed
            } else {
                0
            };
            assert_eq!(bc.controller_invalid, invalid, "{name}");
            let c = *b.controller_link().counters();
            match name {
                "silent" => assert!(c.requests_missing >= 2 * bc.controller_missed, "{c:?}"),
                "late by one cycle" => assert!(c.requests_late >= 2 * 5, "{c:?}"),
                "bad crc" => assert!(c.e2e.wrong_crc >= 2 * 5, "{c:?}"),
                _ => assert!(c.e2e.repeated >= 2 * 5, "{c:?}"),
            }
            crate::process::stderr_line(format_args!(
                "{name}: safe at {entered}; {}",
                c.summary_line()
            ));
        }
    }

    /// An ECU asking for 50 kN: every command that reaches the rig stays inside the
    /// envelope (|F| ≤ 5 kN, |ΔF| ≤ 200 N per 1 ms frame), and the runner counts it.
    #[test]
    fn a_50_kn_request_never_leaves_the_envelope() {
        let s = setup();
        let ids = CanIdMap::DEFAULT;
        let rig = LoopbackRig::new(
            RigCore::new(ids, ActuatorLimits::PAPER, s.dt_s, RigBehaviour::default()),
            true,
        );
        let rig_h = rig.handle();
        let actuators =
            CanActuators::new(rig, CanLinkConfig::new(ids, 5000.0, 200_000.0, s.dt_s)).unwrap();
        let (link, _) = ecu(
            EcuFaults {
                request_n: Some(50_000.0),
                inject_from: 200,
                ..nominal()
            },
            0,
        );
        let mut b = Bench::new(&s, actuators, link, safety());
        for _ in 0..1500 {
            b.cycle(0, u64::MAX);
        }
        b.request_safe_state(SafeReason::Completed);
        run(&mut b, 300);
        assert_eq!(b.phase(), BenchPhase::Safe);
        let c = b.controller_link().counters();
        assert!(c.requests_over_limit >= 2 * 1000, "{c:?}");
        assert!(b.counters().force_clipped > 1000, "{:?}", b.counters());
        assert_eq!(b.actuator_link().counters().guard_adjusted, 0);
        let (mut prev, mut max, mut n) = ([0.0f64; 2], 0.0f64, 0);
        for f in rig_h.sent() {
            let Ok((cmd, _)) = CommandMsg::decode(&ids, &f) else {
                continue;
            };
            let i = cmd.axle.index();
            let v = cmd.force_setpoint_n;
            assert!(v.abs() <= 5000.0 + 1e-9, "{cmd:?}");
            assert!(
                (v - prev[i]).abs() <= 200.0 + 0.011,
                "{cmd:?} after {}",
                prev[i]
            );
            assert_ne!(cmd.mode, ActuatorMode::SafeRamp);
            prev[i] = v;
            max = max.max(v.abs());
            n += 1;
        }
        assert!(n > 2000 && max > 4999.0, "{n} frames, max {max}");
    }
}
