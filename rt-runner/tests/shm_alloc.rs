//! Heap allocations of the real-time cycle with shared-memory links, counted exactly.
//!
//! The in-process cycle allocates nothing (`no_alloc.rs`). iceoryx2 0.10 allocates one
//! 48-byte reference-counted state per loaned sample (`SampleMutUninit::new`), freed when
//! the sample is sent; nothing else in the cycle may allocate. So a cycle with the
//! controller over shm allocates exactly once, and with the rig over shm too exactly
//! twice — also in cycles whose answer was missed or drained late.

mod shm_common;

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use rt_runner::bench::{Bench, SafetyLimits};
use rt_runner::config::BenchConfig;
use rt_runner::log::mcap::{LoggerOptions, McapLogger};
use rt_runner::rt::{CyclePacer, WakeMode};
use rt_runner::rt_loop::{LiveStats, RtLoop};
use rt_runner::testing::{start_counting, stop_counting, CountingAllocator};
use rt_runner::transport::shm::{
    PeerSlot, RunnerSession, ShmActuators, ShmController, ShmLinkConfig,
};
use rt_runner::transport::{ActuatorLink, ControllerLink, InProcessActuators};
use shm_common::{Cfg, Proc, WorkDir};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const WARMUP: u64 = 200;
const MEASURED: u64 = 3000;

/// Runs the real cycle (bench, pacer, statistics, MCAP hand-off) and returns the
/// allocations of the measured cycles and the links' statistics.
fn count<A: ActuatorLink, C: ControllerLink>(
    cfg: &BenchConfig,
    dir: &WorkDir,
    make: impl FnOnce() -> Bench<A, C> + Send,
) -> (u64, serde_json::Value) {
    let logger = McapLogger::start(LoggerOptions::new(dir.join("alloc.mcap"))).unwrap();
    let sink = logger.sink();
    let stop = AtomicBool::new(false);
    let out = std::thread::scope(|s| {
        s.spawn(|| {
            let bench = make();
            let mut lp = RtLoop::new(bench, cfg, Some(sink), Arc::new(LiveStats::default()));
            let mut pacer = CyclePacer::new(1_000_000, WakeMode::AbsoluteSleep);
            for _ in 0..WARMUP {
                let w = pacer.wait_next();
                assert!(lp.step(&w, &stop));
            }
            start_counting();
            // Through the pothole (t ≈ 2.1 s), so the controller works for real.
            for _ in 0..MEASURED {
                let w = pacer.wait_next();
                assert!(
                    lp.step(&w, &stop),
                    "the bench left Running: {:?}",
                    lp.bench.safe_reason()
                );
            }
            let n = stop_counting();
            let links = serde_json::json!({
                "controller": lp.bench.controller_link().stats(),
                "actuators": lp.bench.actuator_link().stats(),
            });
            lp.bench.shutdown_links();
            (n, links)
        })
        .join()
        .unwrap()
    });
    logger
        .finish(serde_json::json!({}), Default::default())
        .unwrap();
    out
}

#[test]
fn shm_cycle_allocates_exactly_once_per_loaned_sample() {
    let dir = WorkDir::new("alloc");

    // Controller and rig over shm: two loans per cycle.
    let path = Cfg::new("shm", "shm", "shmtest-alloc").write(&dir, "both.toml");
    let mut cfg = BenchConfig::load(&path).unwrap();
    cfg.run.duration_s = 60.0;
    let setup = cfg.model_setup().unwrap();
    let session = RunnerSession::open(&cfg).unwrap().unwrap();
    let (pc, pr) = (
        session.peer(PeerSlot::Controller),
        session.peer(PeerSlot::Rig),
    );
    let mut ctrl = Proc::spawn(&["controller", path.to_str().unwrap()]);
    let mut rig = Proc::spawn(&["shm-rig", path.to_str().unwrap()]);
    let (n, links) = count(&cfg, &dir, || {
        let a = ShmActuators::connect(&ShmLinkConfig::rig(&cfg), &setup, pr).unwrap();
        let c = ShmController::connect(&ShmLinkConfig::controller(&cfg), &setup, pc).unwrap();
        Bench::new(
            &setup,
            a,
            c,
            SafetyLimits {
                controller_timeout_cycles: 1000,
                feedback_timeout_cycles: 1000,
                ..SafetyLimits::default()
            },
        )
    });
    for p in [&mut ctrl, &mut rig] {
        let (st, _, err) = p.wait(Duration::from_secs(10));
        assert!(st.success(), "{err}");
    }
    drop(session);
    eprintln!("controller + rig over shm: {n} allocations in {MEASURED} cycles; {links}");
    assert_eq!(
        n,
        2 * MEASURED,
        "expected exactly 2 allocations per cycle (two iceoryx2 loans): {links}"
    );

    // Controller over shm, actuators in process: one loan per cycle.
    let path = Cfg::new("shm", "in-process", "shmtest-alloc").write(&dir, "ctrl.toml");
    let mut cfg = BenchConfig::load(&path).unwrap();
    cfg.run.duration_s = 60.0;
    let setup = cfg.model_setup().unwrap();
    let session = RunnerSession::open(&cfg).unwrap().unwrap();
    let pc = session.peer(PeerSlot::Controller);
    let mut ctrl = Proc::spawn(&["controller", path.to_str().unwrap()]);
    let (n, links) = count(&cfg, &dir, || {
        let c = ShmController::connect(&ShmLinkConfig::controller(&cfg), &setup, pc).unwrap();
        let a = InProcessActuators::new(setup.actuator, setup.dt_s);
        Bench::new(
            &setup,
            a,
            c,
            SafetyLimits {
                controller_timeout_cycles: 1000,
                feedback_timeout_cycles: 1000,
                ..SafetyLimits::default()
            },
        )
    });
    let (st, _, err) = ctrl.wait(Duration::from_secs(10));
    assert!(st.success(), "{err}");
    drop(session);
    eprintln!("controller over shm: {n} allocations in {MEASURED} cycles; {links}");
    assert_eq!(
        n, MEASURED,
        "expected exactly 1 allocation per cycle (one iceoryx2 loan): {links}"
    );
}
