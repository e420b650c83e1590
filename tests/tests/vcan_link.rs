//! vcan suite, link level: the CAN transport with the real supervisor (`Bench`) against
//! `rig-sim` running as a separate process, every injected fault, and the frames on the
//! bus checked from a third socket. Needs a vcan interface: built only with
//! `--features vcan`, run in the qemu guest by `.ci/vcan-suite.sh`.
#![cfg(feature = "vcan")]

mod vcan_common;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use can_protocol::{CanIdMap, FrameKind, Node};
use rt_runner::bench::SafeReason;
use rt_runner::config::BenchConfig;
use rt_runner::transport::can::{ErrorFrame, RawCanSocket, ALL_ERRORS_MASK};
use rt_runner::transport::LinkFault;
use vcan_common::*;

/// Base IDs, one per test (the ranges base..base+0x72 never overlap).
mod base {
    pub const NOMINAL: u16 = 0x080;
    pub const FLOOD: u16 = 0x100;
    pub const DROP_BURST: u16 = 0x180;
    pub const SHORT_BURST: u16 = 0x200;
    pub const STOP: u16 = 0x280;
    pub const CRC: u16 = 0x300;
    pub const REPEAT: u16 = 0x380;
    pub const DELAY: u16 = 0x400;
    pub const RIG_FAULT: u16 = 0x480;
    pub const BUS_OFF: u16 = 0x500;
    pub const ALL: [u16; 10] = [
        NOMINAL,
        FLOOD,
        DROP_BURST,
        SHORT_BURST,
        STOP,
        CRC,
        REPEAT,
        DELAY,
        RIG_FAULT,
        BUS_OFF,
    ];
}

/// Cycle at which the faults start in these tests.
const ONSET: u64 = 300;

fn ids(cfg: &BenchConfig) -> CanIdMap {
    CanIdMap::new(cfg.can.base_id).unwrap()
}

/// When a test's fault starts, in the bench's cycles.
#[derive(Clone, Copy, Debug)]
enum Onset {
    /// At this cycle (rig answers count from the first command).
    Cycle(u64),
    /// The cycle after the rig's last answer, from what the link received: the rig
    /// answers every command, one ActuatorFeedback frame per axle, until it goes silent,
    /// so `feedback_rx / 2` commands (cycles 0, 1, …) were answered and the first read
    /// that finds nothing is the next-but-one cycle. Counts from what rig-sim did, not
    /// from the start of the run or a prediction of it: a connect or an enable that took
    /// longer in a loaded guest cannot move it. It must lie in force control, at least
    /// `min_after_force` cycles after the first enabled command.
    RigSilent {
        /// Force-control cycles the rig must have answered before it went silent.
        min_after_force: u64,
    },
}

/// Runs a bench against a rig with `rig_args`, expects the safe state within
/// `onset..=onset + timeout + slack`, and checks every command frame on the bus.
fn expect_safe_state(base_id: u16, rig_args: &[&str], onset: u64, slack: u64) -> Outcome {
    expect_safe_state_at(base_id, rig_args, Onset::Cycle(onset), slack)
}

fn expect_safe_state_at(base_id: u16, rig_args: &[&str], onset: Onset, slack: u64) -> Outcome {
    let cfg = config(base_id);
    let _rig = rig(&cfg, rig_args);
    let cap = Capture::start(&cfg.can.iface);
    let out = run_bench(&cfg, 3000, |_| {});
    let frames = cap.finish();
    let entered = out.entered.expect("never left Running");
    let onset = match onset {
        Onset::Cycle(k) => k,
        Onset::RigSilent { min_after_force } => {
            let armed = out
                .first_enabled
                .unwrap_or_else(|| panic!("force control never began: {out:#?}"));
            let onset = out.can.feedback_rx / 2 + 1;
            assert!(
                onset > armed + min_after_force,
                "rig {rig_args:?} went silent at cycle {onset}, before {min_after_force} \
                 cycles of force control (from cycle {armed}); {out:#?}"
            );
            onset
        }
    };
    let last_ok = onset + u64::from(TIMEOUT_CYCLES) + slack;
    assert!(
        (onset..=last_ok).contains(&entered),
        "rig {rig_args:?}: safe state requested at cycle {entered}, expected {onset}..={last_ok}; {out:#?}"
    );
    assert!(out.reason.is_some_and(|r| r.is_fault()), "{out:#?}");
    let a = &cfg.actuator;
    let check = check_commands(
        &frames,
        &ids(&cfg),
        a.max_force_n,
        a.max_slew_n_per_s * cfg.dt_s(),
    );
    // The fault interrupted a real command, so the ramp-down was exercised.
    assert!(
        check.max_abs_n > 500.0,
        "commands never exceeded 500 N: {check:?}"
    );
    eprintln!(
        "rig {rig_args:?}: entered safe state at {entered} (fault at {onset}); {check:?}; {}",
        out.can.summary_line()
    );
    out
}

#[test]
fn vcan_interface_exists_and_opens() {
    let iface = iface();
    let s = RawCanSocket::open(&iface, &[0x7FF], ALL_ERRORS_MASK);
    assert!(
        s.is_ok(),
        "{}",
        s.err().map(|e| e.to_string()).unwrap_or_default()
    );
}

#[test]
fn open_error_names_the_missing_interface() {
    let mut cfg = config(base::NOMINAL);
    cfg.can.iface = "nosuchcan9".into();
    let e = rt_runner::transport::can::open(&cfg)
        .err()
        .expect("opening a missing interface fails");
    assert!(
        matches!(
            &e,
            rt_runner::transport::can::CanError::Socket(
                rt_runner::transport::can::SocketError::Open { .. }
            )
        ),
        "{e}"
    );
    let e = e.to_string();
    assert!(
        e.contains("cannot open CAN interface `nosuchcan9`") && e.contains("No such device"),
        "{e}"
    );
}

#[test]
fn nominal_run_completes_inside_the_envelope() {
    let cfg = config(base::NOMINAL);
    let _rig = rig(&cfg, &[]);
    let cap = Capture::start(&cfg.can.iface);
    let out = run_bench(&cfg, 1500, |_| {});
    let frames = cap.finish();
    assert_eq!(out.reason, Some(SafeReason::Completed), "{out:#?}");
    assert_eq!(out.entered, Some(1500));
    let a = &cfg.actuator;
    let check = check_commands(
        &frames,
        &ids(&cfg),
        a.max_force_n,
        a.max_slew_n_per_s * cfg.dt_s(),
    );
    assert!(out.max_measured_n > 1000.0, "{out:#?}");
    // A noisy guest may miss an answer now and then; never an E2E error.
    assert_eq!(out.can.e2e_feedback.errors(), 0, "{out:#?}");
    assert!(
        out.bench.feedback_missing <= if guest() { 15 } else { 0 },
        "{out:#?}"
    );
    assert_eq!(out.can.rx_unexpected, 0);
    assert_eq!(out.can.commands_tx, 2 * out.cycles);
    eprintln!("nominal: {check:?}; {}", out.can.summary_line());
}

#[test]
fn filter_ignores_a_flood_of_foreign_ids() {
    let cfg = config(base::FLOOD);
    let map = ids(&cfg);
    let ours: Vec<u16> = FrameKind::ALL.iter().map(|&k| map.id(k)).collect();
    let mut flood: Vec<u32> = Vec::new();
    // Unused IDs next to ours, inside our own range.
    flood.extend(
        (cfg.can.base_id..cfg.can.base_id + 0x80)
            .filter(|id| !ours.contains(id))
            .map(u32::from),
    );
    // IDs between the ranges of all tests of this binary.
    flood.extend((0u32..0x800).filter(|id| {
        (id & 0x7F) >= 0x72
            && base::ALL
                .iter()
                .all(|&b| *id < u32::from(b) || *id >= u32::from(b) + 0x80)
    }));
    // 29-bit and remote frames that carry our IDs in their low bits.
    for b in base::ALL {
        let m = CanIdMap::new(b).unwrap();
        flood.extend(
            FrameKind::ALL
                .iter()
                .map(|&k| libc::CAN_EFF_FLAG | u32::from(m.id(k))),
        );
    }
    flood.extend(
        map.rx_ids(Node::Runner)
            .iter()
            .map(|id| libc::CAN_RTR_FLAG | u32::from(id)),
    );

    let _rig = rig(&cfg, &[]);
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let flooder = {
        let (stop, sent, iface) = (stop.clone(), sent.clone(), cfg.can.iface.clone());
        std::thread::spawn(move || {
            let s = RawCanSocket::open(&iface, &[], 0).unwrap();
            let mut i = 0usize;
            while !stop.load(Ordering::Relaxed) {
                // Bursts of 50 frames, then 1 ms: ~50 000 frames/s natively.
                for _ in 0..50 {
                    let id = flood[i % flood.len()];
                    if s.send_raw(id, &[0xA5; 8]).is_ok() {
                        sent.fetch_add(1, Ordering::Relaxed);
                    }
                    i += 1;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
        })
    };
    // Let the flood start before the loop.
    while sent.load(Ordering::Relaxed) < 500 {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let out = run_bench(&cfg, 2000, |_| {});
    stop.store(true, Ordering::Relaxed);
    flooder.join().unwrap();
    let flooded = sent.load(Ordering::Relaxed);
    eprintln!(
        "flood: {flooded} foreign frames during {} cycles; {}",
        out.cycles,
        out.can.summary_line()
    );
    assert!(flooded > 2000, "the flood did not flow ({flooded} frames)");
    assert_eq!(out.reason, Some(SafeReason::Completed), "{out:#?}");
    assert_eq!(
        out.can.rx_unexpected, 0,
        "the filter let foreign frames through: {out:#?}"
    );
    assert_eq!(
        out.can.frames_rx,
        out.can.feedback_rx + out.can.rig_status_rx,
        "{out:#?}"
    );
    assert_eq!(out.can.e2e_feedback.errors(), 0, "{out:#?}");
    let missing_ok = if guest() {
        out.cycles / 50
    } else {
        out.cycles / 200
    };
    assert!(out.bench.feedback_missing <= missing_ok, "{out:#?}");
}

#[test]
fn drop_burst_beyond_the_timeout_reaches_the_safe_state() {
    let burst = format!("{ONSET}:40");
    let out = expect_safe_state(base::DROP_BURST, &["--drop-burst", &burst], ONSET, 0);
    assert!(
        matches!(out.reason, Some(SafeReason::FeedbackLost(_))),
        "{out:#?}"
    );
}

#[test]
fn short_drop_burst_is_tolerated() {
    let cfg = config(base::SHORT_BURST);
    let burst = format!("{ONSET}:3");
    let _rig = rig(&cfg, &["--drop-burst", &burst]);
    let out = run_bench(&cfg, 1000, |_| {});
    assert_eq!(out.reason, Some(SafeReason::Completed), "{out:#?}");
    assert!(out.bench.feedback_missing >= 3, "{out:#?}");
    assert!(
        out.can.e2e_feedback.ok_some_lost >= 1 || out.can.e2e_feedback.wrong_sequence >= 1,
        "{out:#?}"
    );
}

#[test]
fn rig_that_stops_answering_reaches_the_safe_state() {
    // rig-sim counts the Force commands it followed (`--stop-after-force`), so its
    // silence starts in force control however long connecting took; the onset is the
    // cycle after its last answer as the link received it (issue 23: a count from the
    // start of the run failed in a slow guest).
    let stop = ONSET.to_string();
    let out = expect_safe_state_at(
        base::STOP,
        &["--stop-after-force", &stop],
        Onset::RigSilent {
            min_after_force: ONSET / 2,
        },
        0,
    );
    assert_eq!(
        out.reason,
        Some(SafeReason::FeedbackLost(LinkFault::NoNewData)),
        "{out:#?}"
    );
}

#[test]
fn corrupt_crc_reaches_the_safe_state() {
    let from = ONSET.to_string();
    let out = expect_safe_state(
        base::CRC,
        &["--corrupt-crc-every", "1", "--inject-from", &from],
        ONSET,
        1,
    );
    assert!(
        out.can.e2e_feedback.wrong_crc >= u64::from(TIMEOUT_CYCLES),
        "{out:#?}"
    );
}

#[test]
fn repeated_alive_counter_reaches_the_safe_state() {
    let from = ONSET.to_string();
    let out = expect_safe_state(
        base::REPEAT,
        &["--repeat-counter-every", "1", "--inject-from", &from],
        ONSET,
        1,
    );
    assert!(
        out.can.e2e_feedback.repeated >= u64::from(TIMEOUT_CYCLES),
        "{out:#?}"
    );
}

#[test]
fn delay_beyond_the_budget_reaches_the_safe_state() {
    let from = ONSET.to_string();
    // Three budgets late: the answers keep coming, one per command, but too late.
    let delay = (3 * budget_ns() / 1000).to_string();
    let out = expect_safe_state(
        base::DELAY,
        &[
            "--delay-us",
            &delay,
            "--inject-from",
            &from,
            "--watchdog-ms",
            "0",
        ],
        ONSET,
        1,
    );
    assert_eq!(
        out.reason,
        Some(SafeReason::FeedbackLost(LinkFault::NoNewData)),
        "{out:#?}"
    );
}

#[test]
fn rig_fault_reaches_the_safe_state_at_once() {
    let after = ONSET.to_string();
    let out = expect_safe_state(base::RIG_FAULT, &["--fault-after", &after], ONSET + 1, 0);
    assert_eq!(out.entered, Some(ONSET + 1), "{out:#?}");
    assert_eq!(
        out.reason,
        Some(SafeReason::FeedbackLost(LinkFault::PeerLost)),
        "{out:#?}"
    );
}

#[test]
fn bus_off_error_frame_is_peer_lost_and_error_passive_is_counted() {
    let cfg = config(base::BUS_OFF);
    let _rig = rig(&cfg, &[]);
    let cap = Capture::start(&cfg.can.iface);
    let injector = RawCanSocket::open(&cfg.can.iface, &[], 0).unwrap();
    let out = run_bench(&cfg, 3000, |k| {
        if k == ONSET - 100 {
            let mut d = [0u8; 8];
            d[1] = libc::CAN_ERR_CRTL_TX_PASSIVE as u8;
            let e = ErrorFrame {
                class: libc::CAN_ERR_CRTL,
                data: d,
            };
            injector
                .send_raw(e.raw_id(), &e.data)
                .expect("send an error frame");
        }
        if k == ONSET {
            let e = ErrorFrame {
                class: libc::CAN_ERR_BUSOFF,
                data: [0; 8],
            };
            injector
                .send_raw(e.raw_id(), &e.data)
                .expect("send an error frame");
        }
    });
    let frames = cap.finish();
    eprintln!("bus-off: {out:#?}");
    assert_eq!(out.can.error_passive, 1, "{out:#?}");
    assert_eq!(out.can.bus_off, 1, "{out:#?}");
    let entered = out.entered.expect("never left Running");
    assert!((ONSET..=ONSET + 2).contains(&entered), "{out:#?}");
    assert_eq!(
        out.reason,
        Some(SafeReason::FeedbackLost(LinkFault::PeerLost))
    );
    let a = &cfg.actuator;
    check_commands(
        &frames,
        &ids(&cfg),
        a.max_force_n,
        a.max_slew_n_per_s * cfg.dt_s(),
    );
}
