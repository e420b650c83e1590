//! E2E alive counter, checker and state machine behaviour.

use can_protocol::*;

const KIND: FrameKind = FrameKind::ActuatorFeedback(Axle::Front);

fn frame(counter: u8) -> CanFrame {
    ActuatorFeedback {
        axle: Axle::Front,
        measured_force_n: 100.0,
        ..Default::default()
    }
    .encode(&CanIdMap::DEFAULT, AliveCounter::new(counter).unwrap())
    .unwrap()
}

fn checker(max_delta: u8) -> E2eChecker {
    E2eChecker::for_kind(KIND, max_delta).unwrap()
}

#[test]
fn counter_wraps_14_15_0() {
    let c14 = AliveCounter::new(14).unwrap();
    let c15 = c14.next();
    assert_eq!(c15.value(), 15);
    assert_eq!(c15.next(), AliveCounter::ZERO);
    assert_eq!(AliveCounter::new(16), None);
    assert_eq!(AliveCounter::from_low_nibble(0xF3).value(), 3);
    assert_eq!(AliveCounter::ZERO.delta_from(c15), 1);
    assert_eq!(c14.delta_from(AliveCounter::new(1).unwrap()), 13);
    let mut c = c15;
    assert_eq!(c.post_inc(), c15);
    assert_eq!(c, AliveCounter::ZERO);
    // A full cycle of 16 increments returns to the start.
    let mut c = AliveCounter::new(5).unwrap();
    for _ in 0..16 {
        c = c.next();
    }
    assert_eq!(c.value(), 5);
}

#[test]
fn counter_is_in_the_frame() {
    for v in 0..=15 {
        let f = frame(v);
        assert_eq!(f.data[1] & 0x0F, v);
        let (_, c) = ActuatorFeedback::decode(&CanIdMap::DEFAULT, &f).unwrap();
        assert_eq!(c.value(), v);
    }
}

#[test]
fn checker_initial_ok_and_wrap() {
    let mut ck = checker(1);
    assert_eq!(ck.last_counter(), None);
    assert_eq!(ck.check(Some(&frame(13))), E2eStatus::Initial);
    assert_eq!(ck.check(Some(&frame(14))), E2eStatus::Ok);
    assert_eq!(ck.check(Some(&frame(15))), E2eStatus::Ok);
    assert_eq!(ck.check(Some(&frame(0))), E2eStatus::Ok);
    assert_eq!(ck.check(Some(&frame(1))), E2eStatus::Ok);
    assert_eq!(ck.last_counter(), AliveCounter::new(1));
    ck.reset();
    assert_eq!(ck.check(Some(&frame(9))), E2eStatus::Initial);
}

#[test]
fn checker_repeated() {
    let mut ck = checker(3);
    ck.check(Some(&frame(4)));
    assert_eq!(ck.check(Some(&frame(4))), E2eStatus::Repeated);
    assert_eq!(ck.check(Some(&frame(4))), E2eStatus::Repeated);
    assert_eq!(ck.check(Some(&frame(5))), E2eStatus::Ok);
}

#[test]
fn checker_ok_some_lost_within_max_delta() {
    let mut ck = checker(3);
    ck.check(Some(&frame(14)));
    assert_eq!(ck.check(Some(&frame(0))), E2eStatus::OkSomeLost); // delta 2 across wrap
    assert_eq!(ck.check(Some(&frame(3))), E2eStatus::OkSomeLost); // delta 3 = max
    assert_eq!(ck.check(Some(&frame(4))), E2eStatus::Ok);
}

#[test]
fn checker_wrong_sequence_beyond_max_delta_then_resyncs() {
    let mut ck = checker(3);
    ck.check(Some(&frame(0)));
    assert_eq!(ck.check(Some(&frame(4))), E2eStatus::WrongSequence); // delta 4 > 3
    assert_eq!(ck.last_counter(), AliveCounter::new(4));
    assert_eq!(ck.check(Some(&frame(5))), E2eStatus::Ok);
    // Going backwards by one is delta 15: always wrong sequence.
    assert_eq!(ck.check(Some(&frame(4))), E2eStatus::WrongSequence);
    let mut ck = checker(14);
    ck.check(Some(&frame(2)));
    assert_eq!(ck.check(Some(&frame(1))), E2eStatus::WrongSequence);
    // With max delta 1 any jump is wrong.
    let mut ck = checker(1);
    ck.check(Some(&frame(2)));
    assert_eq!(ck.check(Some(&frame(4))), E2eStatus::WrongSequence);
}

#[test]
fn checker_wrong_crc_keeps_state() {
    let mut ck = checker(2);
    ck.check(Some(&frame(7)));
    let good = frame(8);
    for bit in 0..64 {
        let mut bad = good;
        bad.data[bit / 8] ^= 1 << (bit % 8);
        assert_eq!(ck.check(Some(&bad)), E2eStatus::WrongCrc, "bit {bit}");
    }
    let mut short = good;
    short.dlc = 7;
    assert_eq!(ck.check(Some(&short)), E2eStatus::WrongCrc);
    // A valid frame of another kind (other data ID) is rejected too.
    let other = ActuatorFeedback {
        axle: Axle::Rear,
        ..Default::default()
    }
    .encode(&CanIdMap::DEFAULT, AliveCounter::new(8).unwrap())
    .unwrap();
    assert_eq!(ck.check(Some(&other)), E2eStatus::WrongCrc);
    assert_eq!(ck.last_counter(), AliveCounter::new(7));
    assert_eq!(ck.check(Some(&good)), E2eStatus::Ok);
    // A corrupted first frame does not become the reference.
    let mut ck = checker(2);
    let mut bad = good;
    bad.data[3] ^= 0x10;
    assert_eq!(ck.check(Some(&bad)), E2eStatus::WrongCrc);
    assert_eq!(ck.last_counter(), None);
}

#[test]
fn checker_no_new_data() {
    let mut ck = checker(2);
    assert_eq!(ck.check(None), E2eStatus::NoNewData);
    ck.check(Some(&frame(3)));
    assert_eq!(ck.check(None), E2eStatus::NoNewData);
    assert_eq!(ck.last_counter(), AliveCounter::new(3));
    assert_eq!(ck.check(Some(&frame(4))), E2eStatus::Ok);
}

#[test]
fn checker_config_validation() {
    assert_eq!(
        E2eChecker::new(0x1234, 0),
        Err(ConfigError::MaxDeltaCounter { value: 0 })
    );
    assert_eq!(
        E2eChecker::new(0x1234, 15),
        Err(ConfigError::MaxDeltaCounter { value: 15 })
    );
    let ck = E2eChecker::new(0x1234, 14).unwrap();
    assert_eq!(ck.data_id(), 0x1234);
    assert_eq!(ck.max_delta_counter(), 14);
    assert_eq!(checker(1).data_id(), KIND.data_id());
    assert!(ConfigError::MaxDeltaCounter { value: 15 }
        .to_string()
        .contains("1..=14"));
}

#[test]
fn status_classification() {
    use E2eStatus::*;
    for s in [Initial, Ok, OkSomeLost] {
        assert!(s.is_new_valid_data() && !s.is_error());
    }
    for s in [WrongCrc, WrongSequence] {
        assert!(!s.is_new_valid_data() && s.is_error());
    }
    for s in [Repeated, NoNewData] {
        assert!(!s.is_new_valid_data() && !s.is_error());
    }
}

fn sm(window: u8, min_ok: u8, max_err: u8) -> E2eStateMachine {
    E2eStateMachine::new(E2eSmConfig {
        window_size: window,
        min_ok_count: min_ok,
        max_error_count: max_err,
    })
    .unwrap()
}

#[test]
fn sm_nodata_to_init_to_valid() {
    use E2eSmState::*;
    let mut m = sm(4, 2, 1);
    assert_eq!(m.state(), NoData);
    // NoNewData and errors keep NoData, and do not fill the window.
    assert_eq!(m.update(E2eStatus::NoNewData), NoData);
    assert_eq!(m.update(E2eStatus::WrongCrc), NoData);
    assert_eq!(m.update(E2eStatus::WrongSequence), NoData);
    assert_eq!(m.error_count(), 0);
    // First usable status: Init (window untouched, as in AUTOSAR).
    assert_eq!(m.update(E2eStatus::Initial), Init);
    assert_eq!(m.ok_count(), 0);
    assert_eq!(m.update(E2eStatus::Ok), Init);
    assert_eq!(m.ok_count(), 1);
    assert_eq!(m.update(E2eStatus::OkSomeLost), Valid);
    assert!(m.is_valid());
    assert_eq!(m.ok_count(), 2);
}

#[test]
fn sm_repeated_leaves_nodata() {
    let mut m = sm(4, 1, 0);
    assert_eq!(m.update(E2eStatus::Repeated), E2eSmState::Init);
}

#[test]
fn sm_init_to_invalid_on_errors() {
    use E2eSmState::*;
    let mut m = sm(5, 3, 1);
    m.update(E2eStatus::Initial);
    assert_eq!(m.update(E2eStatus::WrongCrc), Init); // 1 error <= max 1
    assert_eq!(m.update(E2eStatus::WrongSequence), Invalid); // 2 > 1
}

#[test]
fn sm_valid_to_invalid_and_recovery_when_errors_leave_window() {
    use E2eSmState::*;
    let mut m = sm(4, 2, 1);
    m.update(E2eStatus::Initial);
    m.update(E2eStatus::Ok);
    assert_eq!(m.update(E2eStatus::Ok), Valid);
    assert_eq!(m.update(E2eStatus::WrongCrc), Valid); // ok=2, err=1
    assert_eq!(m.update(E2eStatus::WrongCrc), Invalid); // ok=2, err=2
                                                        // Window: [Ok, Ok, E, E] -> needs the errors to be pushed out.
    assert_eq!(m.update(E2eStatus::Ok), Invalid); // [Ok, E, E, Ok]: err=2
    assert_eq!(m.update(E2eStatus::Ok), Invalid); // [E, E, Ok, Ok]: err=2
    assert_eq!(m.update(E2eStatus::Ok), Valid); // [E, Ok, Ok, Ok]: err=1, ok=3
    assert_eq!(m.error_count(), 1);
    assert_eq!(m.ok_count(), 3);
}

#[test]
fn sm_valid_to_invalid_when_sender_goes_silent() {
    use E2eSmState::*;
    let mut m = sm(4, 3, 0);
    m.update(E2eStatus::Initial);
    for _ in 0..4 {
        m.update(E2eStatus::Ok);
    }
    assert_eq!(m.state(), Valid);
    assert_eq!(m.update(E2eStatus::NoNewData), Valid); // ok=3
    assert_eq!(m.update(E2eStatus::NoNewData), Invalid); // ok=2 < 3
    assert_eq!(m.update(E2eStatus::Repeated), Invalid);
    for _ in 0..2 {
        assert_eq!(m.update(E2eStatus::Ok), Invalid);
    }
    assert_eq!(m.update(E2eStatus::Ok), Valid);
    m.reset();
    assert_eq!(m.state(), NoData);
    assert_eq!((m.ok_count(), m.error_count()), (0, 0));
}

#[test]
fn sm_window_32() {
    let mut m = sm(32, 32, 0);
    m.update(E2eStatus::Initial);
    for _ in 0..31 {
        assert_eq!(m.update(E2eStatus::Ok), E2eSmState::Init);
    }
    assert_eq!(m.update(E2eStatus::Ok), E2eSmState::Valid);
    assert_eq!(m.ok_count(), 32);
}

#[test]
fn sm_config_validation() {
    let bad = |w, o, e| {
        E2eStateMachine::new(E2eSmConfig {
            window_size: w,
            min_ok_count: o,
            max_error_count: e,
        })
        .unwrap_err()
    };
    assert!(matches!(bad(0, 1, 0), ConfigError::StateMachine { .. }));
    assert!(matches!(bad(33, 1, 0), ConfigError::StateMachine { .. }));
    assert!(matches!(bad(4, 0, 0), ConfigError::StateMachine { .. }));
    assert!(matches!(bad(4, 3, 2), ConfigError::StateMachine { .. }));
    assert!(bad(4, 3, 2).to_string().contains("window_size"));
    assert!(E2eStateMachine::new(E2eSmConfig::default()).is_ok());
}

/// Checker + state machine on a realistic stream with a lost frame, a
/// corrupted frame and a repeat.
#[test]
fn checker_and_sm_together() {
    let mut ck = checker(2);
    let mut m = E2eStateMachine::new(E2eSmConfig::DEFAULT).unwrap();
    let mut c = AliveCounter::ZERO;
    let mut states = Vec::new();
    for cycle in 0..24 {
        let f = frame(c.post_inc().value());
        let input = match cycle {
            10 => None, // lost
            12 => {
                let mut bad = f;
                bad.data[5] ^= 0x40;
                Some(bad)
            }
            _ => Some(f),
        };
        let status = ck.check(input.as_ref());
        states.push((status, m.update(status)));
    }
    assert_eq!(states[0], (E2eStatus::Initial, E2eSmState::Init));
    assert_eq!(states[5].1, E2eSmState::Init); // 5 OK in window
    assert_eq!(states[6].1, E2eSmState::Valid); // 6 OK in window
    assert_eq!(states[10].0, E2eStatus::NoNewData);
    assert_eq!(states[11].0, E2eStatus::OkSomeLost);
    assert_eq!(states[12].0, E2eStatus::WrongCrc);
    assert_eq!(states[13].0, E2eStatus::OkSomeLost);
    assert!(states[6..].iter().all(|(_, s)| *s == E2eSmState::Valid));
}
