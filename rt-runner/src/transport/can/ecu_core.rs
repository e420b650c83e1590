//! The emulated controller ECU: a control law that sees only the CAN sensor frames and
//! answers each cycle's set with one `ControllerRequest` per axle, with fault injection.
//! `rt-runner ecu-sim` puts it on a socket; `loopback::LoopbackEcu` (host tests) in memory.
//!
//! A cycle's sensor set is `SensorFeedbackFront`, `SensorFeedbackRear`, then
//! `SensorFeedbackBody` (the runner sends them in that order). The body frame completes
//! the set: the law steps once on the two corner frames received since the previous set
//! and the answers go out at once. A set whose frames fail the E2E check (CRC, a counter
//! that does not advance) or decoding is answered with `valid = 0` and the law does not
//! step, as an ECU that does not trust its inputs would do.
//!
//! Fault injection counts answers (sets) from 1, as `rig-sim` does:
//!
//! | fault | effect on answer n |
//! | --- | --- |
//! | `silent_after: N` | nothing sent for n > N |
//! | `bad_crc_after: N` | CRC byte flipped for n > N |
//! | `stuck_counter_after: N` | alive counter frozen at answer N's for n > N |
//! | `request_n: F` | force request F on both axles from answer `inject_from` on |
//! | `late_ns: U` (socket / loopback) | answers sent U ns after the body frame, from `inject_from` on |

use can_protocol::{
    AliveCounter, Axle, BodySensorFeedback, CanFrame, CanIdMap, ControllerRequest,
    CornerSensorFeedback, E2eChecker, FrameKind,
};
use controller::{SkyhookPid, SuspensionSensors};

use super::FlagError;

/// What the emulated ECU does wrong, and from when.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EcuFaults {
    /// No answer after answer N.
    pub silent_after: Option<u64>,
    /// Every answer after answer N has a bad CRC.
    pub bad_crc_after: Option<u64>,
    /// The alive counter stops advancing after answer N.
    pub stuck_counter_after: Option<u64>,
    /// Request this force (N) on both axles instead of the law's output.
    pub request_n: Option<f64>,
    /// Answers this late, ns (applied by whoever sends them).
    pub late_ns: u64,
    /// `request_n` and `late_ns` apply from this answer on (1 = from the start).
    pub inject_from: u64,
}

impl EcuFaults {
    /// Checks the plan: `request_n` must fit the signal, counts start at 1.
    pub fn validate(&self) -> Result<(), FlagError> {
        if let Some(f) = self.request_n {
            let s = &can_protocol::layout::FORCE_REQUEST_N;
            if !(f.is_finite() && f >= s.min() && f <= s.max()) {
                return Err(FlagError::new(
                    "--request-n",
                    format!(
                        "--request-n {f}: expected a force the ControllerRequest frame can carry, {} to {} N",
                        s.min(),
                        s.max()
                    ),
                ));
            }
        }
        if self.inject_from == 0 {
            return Err(FlagError::new(
                "--inject-from",
                "--inject-from 0: answers count from 1",
            ));
        }
        Ok(())
    }

    /// True if `late_ns` applies to answer `n`.
    pub fn late_for(&self, n: u64) -> bool {
        self.late_ns > 0 && n >= self.inject_from.max(1)
    }
}

/// What the emulated ECU counted (printed by `ecu-sim` at exit).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct EcuStats {
    /// Sensor frames received (all three kinds).
    pub sensor_rx: u64,
    /// Sensor frames that failed the E2E check or decoding.
    pub sensor_bad: u64,
    /// Sensor sets completed (= answers computed).
    pub sets: u64,
    /// Sets answered with `valid = 0` (a corner missing or bad).
    pub sets_invalid: u64,
    /// Request frames produced (two per answered set).
    pub requests_tx: u64,
    /// Sets not answered (`silent_after`).
    pub silenced: u64,
    /// Frames on IDs that are not sensor frames.
    pub foreign_rx: u64,
}

/// The ECU: the control law and the E2E state of its inputs and outputs.
#[derive(Debug, Clone)]
pub struct EcuCore {
    ids: CanIdMap,
    law: SkyhookPid,
    faults: EcuFaults,
    checkers: [E2eChecker; 3],
    corners: [Option<CornerSensorFeedback>; 2],
    /// A frame of this set failed its check.
    set_bad: bool,
    counters: [AliveCounter; 2],
    /// The alive counter of the last request sent per axle (what a stuck one repeats).
    last_sent: [AliveCounter; 2],
    stats: EcuStats,
}

/// Largest sensor-counter jump the ECU accepts (as the runner does for feedback).
const MAX_DELTA_COUNTER: u8 = 3;

impl EcuCore {
    /// An ECU running `law` on the frames of `ids`.
    pub fn new(ids: CanIdMap, law: SkyhookPid, faults: EcuFaults) -> Self {
        let checker = |k| E2eChecker::for_kind(k, MAX_DELTA_COUNTER).expect("valid max delta");
        Self {
            ids,
            law,
            faults,
            checkers: [
                checker(FrameKind::SensorFeedbackCorner(Axle::Front)),
                checker(FrameKind::SensorFeedbackCorner(Axle::Rear)),
                checker(FrameKind::SensorFeedbackBody),
            ],
            corners: [None; 2],
            set_bad: false,
            counters: [AliveCounter::ZERO; 2],
            last_sent: [AliveCounter::ZERO; 2],
            stats: EcuStats::default(),
        }
    }

    /// The counters so far.
    pub fn stats(&self) -> &EcuStats {
        &self.stats
    }

    /// The fault plan.
    pub fn faults(&self) -> &EcuFaults {
        &self.faults
    }

    /// Handles one received frame. Returns the answer number (from 1) and the two
    /// request frames once a set is complete, unless the ECU is silent by then.
    pub fn on_frame(&mut self, frame: &CanFrame) -> Option<(u64, [CanFrame; 2])> {
        let slot = match self.ids.classify(frame.id) {
            Some(FrameKind::SensorFeedbackCorner(a)) => a.index(),
            Some(FrameKind::SensorFeedbackBody) => 2,
            _ => {
                self.stats.foreign_rx += 1;
                return None;
            }
        };
        self.stats.sensor_rx += 1;
        let fresh = self.checkers[slot].check(Some(frame)).is_new_valid_data();
        if slot < 2 {
            match CornerSensorFeedback::decode(&self.ids, frame) {
                Ok((c, _)) if fresh => self.corners[slot] = Some(c),
                _ => {
                    self.stats.sensor_bad += 1;
                    self.set_bad = true;
                }
            }
            return None;
        }
        let body = match BodySensorFeedback::decode(&self.ids, frame) {
            Ok((_, counter)) if fresh => Some(counter),
            _ => {
                self.stats.sensor_bad += 1;
                None
            }
        };
        let sensor_counter = AliveCounter::from_low_nibble(frame.data[1]);
        let answer = self.answer(body.is_some(), sensor_counter);
        self.corners = [None; 2];
        self.set_bad = false;
        answer
    }

    fn answer(
        &mut self,
        body_ok: bool,
        sensor_counter: AliveCounter,
    ) -> Option<(u64, [CanFrame; 2])> {
        self.stats.sets += 1;
        let n = self.stats.sets;
        let valid = body_ok && !self.set_bad;
        let force = match (valid, self.corners) {
            (true, [Some(f), Some(r)]) => {
                let out = self.law.update(&SuspensionSensors {
                    body_corner_velocity_mps: [f.body_velocity_mps, r.body_velocity_mps],
                    suspension_velocity_mps: [f.suspension_velocity_mps, r.suspension_velocity_mps],
                    ..SuspensionSensors::default()
                });
                Some(out.force_request_n)
            }
            _ => None,
        };
        if force.is_none() {
            self.stats.sets_invalid += 1;
        }
        if self.faults.silent_after.is_some_and(|s| n > s) {
            self.stats.silenced += 1;
            return None;
        }
        let forced = self
            .faults
            .request_n
            .filter(|_| n >= self.faults.inject_from.max(1));
        let stuck = self.faults.stuck_counter_after.is_some_and(|s| n > s);
        let bad_crc = self.faults.bad_crc_after.is_some_and(|s| n > s);
        let mut frames = [CanFrame::default(); 2];
        for (i, slot) in frames.iter_mut().enumerate() {
            let req = ControllerRequest {
                axle: Axle::ALL[i],
                sensor_counter,
                force_request_n: forced.or(force.map(|f| f[i])).unwrap_or(0.0),
                valid: force.is_some() || forced.is_some(),
            };
            let counter = if stuck {
                self.last_sent[i]
            } else {
                self.counters[i].post_inc()
            };
            self.last_sent[i] = counter;
            // The law saturates at the PID limit and `request_n` was validated: this
            // always fits the signal.
            let mut f = req
                .encode(&self.ids, counter)
                .unwrap_or_else(|_| CanFrame::default());
            if bad_crc {
                f.data[0] ^= 0xFF;
            }
            *slot = f;
        }
        self.stats.requests_tx += 2;
        Some((n, frames))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use can_protocol::{DecodeError, E2eStatus};

    fn law() -> SkyhookPid {
        crate::testing::sine_sweep_config()
            .model_setup()
            .unwrap()
            .skyhook()
    }

    fn set(ids: &CanIdMap, k: u8, v: [f64; 2]) -> [CanFrame; 3] {
        let c = AliveCounter::from_low_nibble(k);
        let corner = |a: Axle, v: f64| {
            CornerSensorFeedback {
                axle: a,
                body_velocity_mps: v,
                suspension_velocity_mps: v,
                suspension_deflection_m: 0.0,
            }
            .encode(ids, c)
            .unwrap()
        };
        [
            corner(Axle::Front, v[0]),
            corner(Axle::Rear, v[1]),
            BodySensorFeedback::default().encode(ids, c).unwrap(),
        ]
    }

    fn feed(ecu: &mut EcuCore, frames: &[CanFrame; 3]) -> Option<(u64, [CanFrame; 2])> {
        assert!(ecu.on_frame(&frames[0]).is_none() && ecu.on_frame(&frames[1]).is_none());
        ecu.on_frame(&frames[2])
    }

    #[test]
    fn answers_a_set_with_the_law_and_echoes_the_counter() {
        let ids = CanIdMap::DEFAULT;
        let mut ecu = EcuCore::new(
            ids,
            law(),
            EcuFaults {
                inject_from: 1,
                ..Default::default()
            },
        );
        let mut reference = law();
        for k in 0..40u8 {
            let v = [0.1 * f64::from(k % 7), -0.05 * f64::from(k % 5)];
            let (n, f) = feed(&mut ecu, &set(&ids, k, v)).expect("answered");
            assert_eq!(n, u64::from(k) + 1);
            let want = reference.update(&SuspensionSensors {
                body_corner_velocity_mps: v,
                suspension_velocity_mps: v,
                ..SuspensionSensors::default()
            });
            for (i, frame) in f.iter().enumerate() {
                let (r, c) = ControllerRequest::decode(&ids, frame).unwrap();
                assert_eq!(c.value(), k % 16);
                assert_eq!(r.sensor_counter.value(), k % 16);
                assert!(r.valid);
                assert!(
                    (r.force_request_n - want.force_request_n[i]).abs() <= 0.005 + 1e-9,
                    "{k} {i}: {} vs {}",
                    r.force_request_n,
                    want.force_request_n[i]
                );
            }
        }
        assert_eq!(ecu.stats().sets_invalid, 0);
    }

    #[test]
    fn a_bad_sensor_frame_gives_an_invalid_answer_and_the_law_does_not_step() {
        let ids = CanIdMap::DEFAULT;
        let mut ecu = EcuCore::new(
            ids,
            law(),
            EcuFaults {
                inject_from: 1,
                ..Default::default()
            },
        );
        let mut s = set(&ids, 0, [0.2, 0.2]);
        s[0].data[0] ^= 1;
        let (_, f) = feed(&mut ecu, &s).unwrap();
        let (r, _) = ControllerRequest::decode(&ids, &f[0]).unwrap();
        assert!(!r.valid && r.force_request_n == 0.0);
        assert_eq!(ecu.stats().sets_invalid, 1);
    }

    #[test]
    fn each_fault_starts_after_its_answer() {
        let ids = CanIdMap::DEFAULT;
        let run = |faults: EcuFaults| {
            let mut ecu = EcuCore::new(ids, law(), faults);
            let mut checker =
                E2eChecker::for_kind(FrameKind::ControllerRequest(Axle::Front), 3).unwrap();
            (0..8u8)
                .map(|k| {
                    feed(&mut ecu, &set(&ids, k, [0.1, 0.1])).map(|(_, f)| {
                        (
                            checker.check(Some(&f[0])),
                            ControllerRequest::decode(&ids, &f[0]),
                        )
                    })
                })
                .collect::<Vec<_>>()
        };
        let base = EcuFaults {
            inject_from: 1,
            ..Default::default()
        };
        let silent = run(EcuFaults {
            silent_after: Some(3),
            ..base
        });
        assert!(silent[..3].iter().all(Option::is_some) && silent[3..].iter().all(Option::is_none));
        let crc = run(EcuFaults {
            bad_crc_after: Some(3),
            ..base
        });
        assert_eq!(crc[2].as_ref().unwrap().0, E2eStatus::Ok);
        assert_eq!(crc[3].as_ref().unwrap().0, E2eStatus::WrongCrc);
        assert!(matches!(
            crc[3].as_ref().unwrap().1,
            Err(DecodeError::WrongCrc { .. })
        ));
        let stuck = run(EcuFaults {
            stuck_counter_after: Some(3),
            ..base
        });
        assert_eq!(stuck[3].as_ref().unwrap().0, E2eStatus::Repeated);
        assert_eq!(stuck[6].as_ref().unwrap().0, E2eStatus::Repeated);
        let big = run(EcuFaults {
            request_n: Some(50_000.0),
            inject_from: 4,
            ..base
        });
        let force = |i: usize| {
            big[i]
                .as_ref()
                .unwrap()
                .1
                .as_ref()
                .unwrap()
                .0
                .force_request_n
        };
        assert!(force(2).abs() < 5000.0);
        assert_eq!(force(3), 50_000.0);
        assert!(EcuFaults {
            request_n: Some(1e6),
            ..base
        }
        .validate()
        .is_err());
    }
}
