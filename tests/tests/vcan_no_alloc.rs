//! vcan suite: the real-time cycle of a CAN run must not allocate. This is the path
//! `rt-runner run` takes with `actuators = "can"`: `RtLoop::step` on a
//! `Bench<CanActuators, InProcessController>` (supervisor, envelope, E2E-checked
//! feedback, commands on a real SocketCAN socket with rig-sim answering), with the link's
//! raw frames going to the MCAP logger through `set_frame_sink`, as `cmd/run.rs` sets it
//! up. A counting global allocator watches the loop thread during the steady state.
#![cfg(feature = "vcan")]

mod vcan_common;

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use rt_runner::bench::{Bench, BenchPhase, SafetyLimits};
use rt_runner::log::mcap::{LoggerOptions, McapLogger};
use rt_runner::rt::{CyclePacer, WakeMode};
use rt_runner::rt_loop::{LiveStats, RtLoop};
use rt_runner::testing::{counted_sizes, start_counting, stop_counting, CountingAllocator};
use rt_runner::transport::can::CanActuators;
use rt_runner::transport::InProcessController;
use vcan_common::*;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const WARMUP: u64 = 200;
const MEASURED: u64 = 1000;

#[test]
fn can_run_cycle_with_the_frame_sink_does_not_allocate() {
    let mut cfg = config(0x600);
    if guest() {
        // The emulated guest answers in milliseconds (see closed_loop_over_can_matches_
        // in_process): a 5 ms period keeps the answers inside the loop's budget.
        cfg.run.period_us = 5000;
    }
    // The supervisor is not under test here: a late answer must not end the run early.
    cfg.safety.feedback_timeout_cycles = 1000;
    cfg.run.duration_s = 60.0;
    cfg.validate().expect("test config is valid");
    let setup = cfg.model_setup().unwrap();
    let _rig = rig(&cfg, &[]);
    let dir = scratch("no-alloc");
    let logger = McapLogger::start(LoggerOptions::new(dir.join("can-noalloc.mcap"))).unwrap();
    let stop = AtomicBool::new(false);

    struct Seen {
        allocations: u64,
        sizes: Vec<usize>,
        frames_in_window: u64,
        frames_total: u64,
        feedback_missing: u64,
        counter_self_test: u64,
    }
    let seen = std::thread::scope(|s| {
        let (logger, cfg, setup, stop) = (&logger, &cfg, &setup, &stop);
        s.spawn(move || {
            let mut link = CanActuators::open(cfg).unwrap_or_else(|e| panic!("{e}"));
            // As cmd/run.rs: raw frames go straight to the MCAP `/can/frames` channel.
            link.set_frame_sink(Some(logger.sink()));
            // rig-sim runs its own 1 ms model per command while this loop runs at the
            // guest's period, so the nominal following-error model does not describe it:
            // count the following error, do not trip on it (the link is what is measured).
            let mut section = cfg.safety.clone();
            section.following_error_action = controller::TripAction::Indicate;
            let safety = SafetyLimits::from_section(&section, &setup.actuator, setup.dt_s);
            let bench = Bench::new(
                setup,
                link,
                InProcessController(setup.control_law()),
                safety,
            );
            let mut lp = RtLoop::new(
                bench,
                cfg,
                Some(logger.sink()),
                Arc::new(LiveStats::default()),
            );
            let mut pacer = CyclePacer::new(cfg.run.period_us * 1000, WakeMode::AbsoluteSleep);
            let frames = |lp: &RtLoop<CanActuators, InProcessController>| {
                let c = lp.bench.actuator_link().counters();
                c.frames_tx + c.frames_rx
            };
            // Warm-up: first frames, the E2E state machines reaching Valid, a rig status.
            for _ in 0..WARMUP {
                let w = pacer.wait_next();
                assert!(lp.step(&w, stop), "{:?}", lp.bench.safe_reason());
            }
            let before = frames(&lp);
            start_counting();
            for _ in 0..MEASURED {
                let w = pacer.wait_next();
                assert!(lp.step(&w, stop), "{:?}", lp.bench.safe_reason());
            }
            let allocations = stop_counting();
            let sizes = counted_sizes();
            let frames_in_window = frames(&lp) - before;
            // The counter counts, on this thread, with this binary's allocator.
            start_counting();
            drop(std::hint::black_box(Vec::<u8>::with_capacity(64)));
            let counter_self_test = stop_counting();
            assert_eq!(lp.bench.phase(), BenchPhase::Active);
            // Leave the rig at zero (ramped, then disabled) before the link closes.
            lp.bench
                .request_safe_state(rt_runner::bench::SafeReason::Completed);
            for _ in 0..200 {
                let w = pacer.wait_next();
                if !lp.step(&w, stop) {
                    break;
                }
            }
            Seen {
                allocations,
                sizes,
                frames_in_window,
                frames_total: frames(&lp),
                feedback_missing: lp.bench.counters().feedback_missing,
                counter_self_test,
            }
        })
        .join()
        .unwrap()
    });
    let stats = logger
        .finish(serde_json::json!({}), Default::default())
        .unwrap();
    std::fs::remove_dir_all(&dir).ok();

    assert_eq!(
        seen.counter_self_test, 1,
        "the allocation counter does not count"
    );
    assert_eq!(
        seen.allocations, 0,
        "{} allocations in {MEASURED} CAN run cycles (sizes {:?})",
        seen.allocations, seen.sizes
    );
    // Frames went through the socket and the sink in the counted cycles: two commands out
    // and two answers back per cycle, most cycles.
    assert!(
        seen.frames_in_window >= 3 * MEASURED,
        "{} frames in {MEASURED} cycles ({} cycles without feedback)",
        seen.frames_in_window,
        seen.feedback_missing
    );
    // ... and every one of them reached the MCAP file.
    assert_eq!(stats.dropped, 0, "{stats:?}");
    assert_eq!(stats.written_can_frames, seen.frames_total, "{stats:?}");
}
