//! The steady-state real-time cycle must not allocate: a counting global allocator
//! watches the loop thread while it runs the real cycle (bench, pacer, statistics and
//! MCAP hand-off) and fails on any allocation.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use rt_runner::bench::{Bench, SafetyLimits};
use rt_runner::config::BenchConfig;
use rt_runner::log::mcap::{LoggerOptions, McapLogger};
use rt_runner::rt::{CyclePacer, WakeMode};
use rt_runner::rt_loop::{LiveStats, RtLoop};
use rt_runner::testing::{start_counting, stop_counting, CountingAllocator};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn steady_state_cycle_does_not_allocate() {
    let dir = std::env::temp_dir().join(format!("halfcar-noalloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = BenchConfig::paper_default();
    let setup = cfg.model_setup().unwrap();
    let logger = McapLogger::start(LoggerOptions::new(dir.join("noalloc.mcap"))).unwrap();
    let sink = logger.sink();
    let stop = AtomicBool::new(false);

    let allocations = std::thread::scope(|s| {
        s.spawn(|| {
            let bench = Bench::in_process(&setup, SafetyLimits::default());
            let mut lp = RtLoop::new(bench, &cfg, Some(sink), Arc::new(LiveStats::default()));
            let mut pacer = CyclePacer::new(200_000, WakeMode::AbsoluteSleep);
            // Warm-up: the first cycles may fault in lazily initialised state.
            for _ in 0..200 {
                let w = pacer.wait_next();
                assert!(lp.step(&w, &stop));
            }
            start_counting();
            // Through the pothole (t ≈ 2.1 s is cycle 2100) so the controller, the
            // envelope and the lift-off branch all run.
            for _ in 0..3000 {
                let w = pacer.wait_next();
                assert!(lp.step(&w, &stop));
            }
            stop_counting()
        })
        .join()
        .unwrap()
    });
    logger
        .finish(serde_json::json!({}), Default::default())
        .unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(
        allocations, 0,
        "the real-time cycle allocated {allocations} times in 3000 cycles"
    );
}

#[test]
fn the_allocation_counter_sees_allocations() {
    // Guards the test above against a counter that never counts.
    let counted = std::thread::spawn(move || {
        start_counting();
        let v: Vec<u64> = std::hint::black_box(Vec::with_capacity(16));
        drop(v);
        stop_counting()
    })
    .join()
    .unwrap();
    assert_eq!(counted, 1);
}
