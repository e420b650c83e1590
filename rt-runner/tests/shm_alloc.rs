//! Heap allocations of the real-time cycle with shared-memory links, counted exactly and
//! by size.
//!
//! The in-process cycle allocates nothing (`no_alloc.rs`). iceoryx2 0.10 allocates one
//! 48-byte reference-counted state per loaned sample (`SampleMutUninit::new`), freed when
//! the sample is sent; nothing else in the cycle may allocate. So every cycle with the
//! controller over shm allocates exactly once, and with the rig over shm too exactly
//! twice, each allocation 48 bytes — also in cycles whose answer was missed or drained
//! late. Counting per cycle and by size means an allocation of ours cannot hide behind an
//! iceoryx2 change that saves one of its own.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod shm_common;

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use rt_runner::bench::{Bench, SafetyLimits};
use rt_runner::config::BenchConfig;
use rt_runner::log::mcap::{LoggerOptions, McapLogger};
use rt_runner::rt::{CyclePacer, WakeMode};
use rt_runner::rt_loop::{LiveStats, RtLoop};
use rt_runner::testing::{counted_sizes, start_counting, stop_counting, CountingAllocator};
use rt_runner::transport::shm::{
    PeerSlot, RunnerSession, ShmActuators, ShmController, ShmLinkConfig,
};
use rt_runner::transport::{ActuatorLink, ControllerLink, InProcessActuators};
use shm_common::{Cfg, Proc, WorkDir};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const WARMUP: u64 = 200;
const MEASURED: u64 = 3000;
/// The size of iceoryx2's per-loan state, bytes: the only allocation the cycle may make.
const LOAN_BYTES: usize = 48;

/// The allocations of the measured cycles.
struct Counted {
    /// Allocations in all measured cycles.
    total: u64,
    /// The first few cycles whose allocations were not exactly `loans` of [`LOAN_BYTES`]:
    /// (measured cycle, sizes).
    wrong: Vec<(u64, Vec<usize>)>,
    /// How many cycles were wrong.
    wrong_cycles: u64,
}

/// Runs the real cycle (bench, pacer, statistics, MCAP hand-off), counting the allocations
/// of each measured cycle and their sizes, and returns them with the links' statistics.
fn count<A: ActuatorLink, C: ControllerLink>(
    cfg: &BenchConfig,
    dir: &WorkDir,
    loans: usize,
    make: impl FnOnce() -> Bench<A, C> + Send,
) -> (Counted, serde_json::Value) {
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
            let expected = vec![LOAN_BYTES; loans];
            let mut counted = Counted {
                total: 0,
                wrong: Vec::new(),
                wrong_cycles: 0,
            };
            // Through the pothole (t ≈ 2.1 s), so the controller works for real.
            for k in 0..MEASURED {
                start_counting();
                let w = pacer.wait_next();
                let running = lp.step(&w, &stop);
                let n = stop_counting();
                let sizes = counted_sizes();
                assert!(
                    running,
                    "the bench left Running: {:?}",
                    lp.bench.safe_reason()
                );
                counted.total += n;
                if n != loans as u64 || sizes != expected {
                    counted.wrong_cycles += 1;
                    if counted.wrong.len() < 5 {
                        counted.wrong.push((k, sizes));
                    }
                }
            }
            let links = serde_json::json!({
                "controller": lp.bench.controller_link().stats(),
                "actuators": lp.bench.actuator_link().stats(),
            });
            lp.bench.shutdown_links();
            (counted, links)
        })
        .join()
        .unwrap()
    });
    logger
        .finish(serde_json::json!({}), Default::default())
        .unwrap();
    out
}

/// Every measured cycle allocated exactly `loans` times, each a 48-byte iceoryx2 loan.
fn assert_only_loans(what: &str, c: &Counted, loans: u64, links: &serde_json::Value) {
    assert!(
        c.wrong_cycles == 0,
        "{what}: {} of {MEASURED} cycles did not allocate exactly {loans} × {LOAN_BYTES} bytes \
         (the iceoryx2 loans); first (cycle, sizes): {:?}; {links}",
        c.wrong_cycles,
        c.wrong
    );
    assert_eq!(c.total, loans * MEASURED, "{what}: {links}");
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
    let (n, links) = count(&cfg, &dir, 2, || {
        let a = ShmActuators::connect(&ShmLinkConfig::rig(&cfg, &setup), &setup, pr).unwrap();
        let c =
            ShmController::connect(&ShmLinkConfig::controller(&cfg, &setup), &setup, pc).unwrap();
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
    eprintln!(
        "controller + rig over shm: {} allocations in {MEASURED} cycles; {links}",
        n.total
    );
    assert_only_loans("controller + rig over shm", &n, 2, &links);

    // Controller over shm, actuators in process: one loan per cycle.
    let path = Cfg::new("shm", "in-process", "shmtest-alloc").write(&dir, "ctrl.toml");
    let mut cfg = BenchConfig::load(&path).unwrap();
    cfg.run.duration_s = 60.0;
    let setup = cfg.model_setup().unwrap();
    let session = RunnerSession::open(&cfg).unwrap().unwrap();
    let pc = session.peer(PeerSlot::Controller);
    let mut ctrl = Proc::spawn(&["controller", path.to_str().unwrap()]);
    let (n, links) = count(&cfg, &dir, 1, || {
        let c =
            ShmController::connect(&ShmLinkConfig::controller(&cfg, &setup), &setup, pc).unwrap();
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
    eprintln!(
        "controller over shm: {} allocations in {MEASURED} cycles; {links}",
        n.total
    );
    assert_only_loans("controller over shm", &n, 1, &links);
}
