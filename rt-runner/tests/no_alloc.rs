//! The real-time cycle must not allocate: a counting global allocator watches the loop
//! thread while it runs the real cycle (bench, pacer, statistics and MCAP hand-off) through
//! the pothole, the end of the run, the safe-state ramp and the exit from the loop, and
//! fails on any allocation. The log it handed off is then checked: every cycle written,
//! nothing dropped.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use rt_runner::bench::{Bench, BenchPhase, SafeReason, SafetyLimits};
use rt_runner::config::BenchConfig;
use rt_runner::log::mcap::{LoggerOptions, McapLogger};
use rt_runner::rt::{CyclePacer, WakeMode};
use rt_runner::rt_loop::{LiveStats, RtLoop};
use rt_runner::testing::{counted_sizes, start_counting, stop_counting, CountingAllocator};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// What the loop thread saw.
struct Observed {
    allocations: u64,
    sizes: Vec<usize>,
    /// Steps run in all (each logs one cycle record).
    steps: u64,
    /// Steps inside the counted window.
    counted_steps: u64,
    /// A step ran with the bench ramping down.
    ramped: bool,
    /// The loop's last step returned false (the exit), inside the counted window.
    exited: bool,
    reason: Option<SafeReason>,
    lift_off: bool,
    counter_self_test: u64,
}

#[test]
fn real_time_cycle_does_not_allocate_through_the_ramp_and_the_exit() {
    let dir = std::env::temp_dir().join(format!("halfcar-noalloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut cfg = BenchConfig::paper_default();
    // Past the pothole (front at t = 2.1 s, rear 0.25 s later) and its lift-off, then the
    // end of the run: the ramp to zero and the safe state fall inside the counted window.
    cfg.run.duration_s = 3.5;
    let setup = cfg.model_setup().unwrap();
    let logger = McapLogger::start(LoggerOptions::new(dir.join("noalloc.mcap"))).unwrap();
    let sink = logger.sink();
    let stop = AtomicBool::new(false);
    // The run's own cycles, plus a bound for the ramp (5 kN at 200 N per cycle is 25).
    let max_steps = (cfg.run.duration_s / cfg.dt_s()).round() as u64 + 200;

    let o = std::thread::scope(|s| {
        s.spawn(|| {
            let bench = Bench::in_process(&setup, SafetyLimits::default());
            let mut lp = RtLoop::new(bench, &cfg, Some(sink), Arc::new(LiveStats::default()));
            let mut pacer = CyclePacer::new(200_000, WakeMode::AbsoluteSleep);
            let mut steps = 0;
            // Warm-up: the first cycles may fault in lazily initialised state.
            for _ in 0..200 {
                let w = pacer.wait_next();
                assert!(lp.step(&w, &stop), "the bench left Running in the warm-up");
                steps += 1;
            }
            let mut ramped = false;
            let mut exited = false;
            start_counting();
            while steps < max_steps {
                let w = pacer.wait_next();
                let go_on = lp.step(&w, &stop);
                steps += 1;
                ramped |= lp.bench.phase() == BenchPhase::RampingDown;
                if !go_on {
                    exited = true;
                    break;
                }
            }
            let allocations = stop_counting();
            let sizes = counted_sizes();
            // Guards the count against a counter that never counts, on this thread and
            // with this binary's allocator.
            start_counting();
            drop(std::hint::black_box(Vec::<u64>::with_capacity(16)));
            let counter_self_test = stop_counting();
            Observed {
                allocations,
                sizes,
                steps,
                counted_steps: steps - 200,
                ramped,
                exited,
                reason: lp.bench.safe_reason(),
                lift_off: lp.bench.metrics().wheel_lift_off,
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
        o.counter_self_test, 1,
        "the allocation counter does not count"
    );
    assert_eq!(
        o.allocations, 0,
        "the real-time cycle allocated {} times in {} cycles (sizes {:?})",
        o.allocations, o.counted_steps, o.sizes
    );
    // The window covered what it claims.
    assert!(
        o.exited,
        "the loop did not exit within {max_steps} steps: {:?}",
        o.reason
    );
    assert!(o.ramped, "no cycle ramped down before the safe state");
    assert_eq!(o.reason, Some(SafeReason::Completed));
    assert!(
        o.lift_off,
        "no wheel lift-off: the lift-off branch did not run"
    );
    // The MCAP hand-off ran: every cycle the loop stepped is in the file, nothing dropped.
    assert_eq!(stats.dropped, 0, "{stats:?}");
    assert_eq!(stats.written_cycles, o.steps, "{stats:?}");
    // The run's end and the safe state were logged as faults on the way out.
    assert!(stats.written_faults >= 2, "{stats:?}");
}

/// Runs `config`'s state-feedback law (`law_name`) through the pothole (front at t = 2.1 s)
/// and its lift-off on the in-process bench, counting allocations after a warm-up.
fn assert_state_feedback_cycle_does_not_allocate(config: &str, law_name: &str) {
    let cfg = BenchConfig::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../bench-configs")
            .join(config),
    )
    .unwrap();
    let setup = cfg.model_setup_at(40.0, 3.5).unwrap();
    assert_eq!(setup.law_name(), law_name);
    let mut bench = Bench::in_process(&setup, SafetyLimits::default());
    for _ in 0..200 {
        bench.cycle(0, u64::MAX);
    }
    start_counting();
    for _ in 0..3_300 {
        std::hint::black_box(bench.cycle(0, u64::MAX));
    }
    let allocations = stop_counting();
    assert_eq!(allocations, 0, "{law_name}: sizes {:?}", counted_sizes());
    assert_eq!(bench.phase(), BenchPhase::Active);
    assert!(
        bench.metrics().peak_force_n[0] > 1000.0,
        "the {law_name} law commanded force"
    );
}

/// The LQR law (designed with the actuator, u = −K x − K_f f) on the same cycle: the
/// design allocates once at setup, the per-cycle update never.
#[test]
fn lqr_cycle_does_not_allocate() {
    assert_state_feedback_cycle_does_not_allocate("control/lqr.toml", "lqr");
}

/// The comfort law (the LQR designed with the ISO 2631-1 Wk filter, u = −K x − K_f f −
/// K_w w) on the same cycle: the filter state and its update are fixed-size arrays.
#[test]
fn comfort_cycle_does_not_allocate() {
    let cfg = BenchConfig::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../bench-configs/control/comfort.toml"),
    )
    .unwrap();
    let law = cfg.model_setup_at(40.0, 3.5).unwrap().control_law();
    assert!(
        matches!(law, controller::ControlLaw::WeightedStateFeedback(_)),
        "comfort.toml must run the Wk-weighted law: {law:?}"
    );
    assert_state_feedback_cycle_does_not_allocate("control/comfort.toml", "lqr");
}

/// The comfort LQG law (the Wk-weighted gain on the Kalman estimate, the Wk filter on the
/// estimated acceleration): observer, filter and noise all fixed-size.
#[test]
fn comfort_lqg_cycle_does_not_allocate() {
    assert_state_feedback_cycle_does_not_allocate("control/comfort-lqg.toml", "lqg");
}

/// The comfort law designed on an identified actuator with 4 cycles of delay
/// (`identified-30hz-4ms.toml`: the law's past commands in a fixed 16-cycle table) on
/// the mismatched in-process rig and the following-error monitor's rig model.
#[test]
fn compensated_cycle_does_not_allocate() {
    let cfg = BenchConfig::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../bench-configs/identified-30hz-4ms.toml"),
    )
    .unwrap();
    let law = cfg.model_setup_at(40.0, 3.5).unwrap().control_law();
    assert!(
        matches!(law, controller::ControlLaw::Compensated(_)),
        "identified-30hz-4ms.toml must run the compensated law: {law:?}"
    );
    assert_state_feedback_cycle_does_not_allocate("identified-30hz-4ms.toml", "lqr");
}

/// The LQG law (the LQR gain on the Kalman estimate from the noisy sensors) on the same
/// cycle: the observer's update and the seeded noise are fixed-size, heap-free.
#[test]
fn lqg_cycle_does_not_allocate() {
    assert_state_feedback_cycle_does_not_allocate("control/lqg.toml", "lqg");
}

/// The lean offline cycle of `study` (`offline::lean`, with only the kept metrics and
/// with every metric) through the pothole: the case allocates at construction, its cycles
/// never. The LQG preset has the observer and the sensor noise; the paper default the
/// skyhook-PID.
#[test]
fn lean_study_cycle_does_not_allocate() {
    use rt_runner::offline::lean::{KeptMetrics, LeanCase};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
    for cfg in [
        BenchConfig::paper_default(),
        BenchConfig::load(&dir.join("control/lqg.toml")).unwrap(),
    ] {
        let setup = cfg.model_setup_at(40.0, 3.5).unwrap();
        let mut kept = LeanCase::with_metrics(&setup, KeptMetrics::new(setup.dt_s));
        let mut full = LeanCase::new(&setup);
        for _ in 0..200 {
            kept.cycle().unwrap();
            full.cycle().unwrap();
        }
        start_counting();
        for _ in 0..3_300 {
            kept.cycle().unwrap();
            full.cycle().unwrap();
        }
        let allocations = stop_counting();
        let law = setup.law_name();
        assert_eq!(allocations, 0, "{law}: sizes {:?}", counted_sizes());
        assert_eq!(kept.plant_cycles(), 3_500, "{law}");
        assert!(
            kept.sink().value(rt_runner::study::Metric::PeakForce) > 1000.0,
            "the {law} law commanded force"
        );
    }
}

/// The batched lean cycle of `study` (`offline::batch`: eight cases, here the plain LQR
/// on eight different vehicles, half of them passive) through the pothole and the
/// enable ramp: the batch allocates at construction, its cycles never.
#[test]
fn batched_study_cycle_does_not_allocate() {
    use controller::ControllerMode;
    use rt_runner::config::{IntegratorKind, ModelSetup};
    use rt_runner::offline::batch::{batchable, KeptBatch, LANES};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
    let base = BenchConfig::load(&dir.join("control/lqr.toml"))
        .unwrap()
        .model_setup_at(40.0, 3.5)
        .unwrap();
    let setups: [ModelSetup; LANES] = std::array::from_fn(|l| {
        let mut s = ModelSetup {
            integrator: IntegratorKind::Affine,
            mode: if l % 2 == 0 {
                ControllerMode::Active
            } else {
                ControllerMode::Passive
            },
            ..base.clone()
        };
        s.vehicle.sprung_mass_kg *= 0.9 + 0.025 * l as f64;
        s
    });
    let refs: [&ModelSetup; LANES] = std::array::from_fn(|l| &setups[l]);
    assert!(batchable(&refs), "a batch-class set");
    let mut batch = KeptBatch::<LANES>::new(&refs);
    // Only the first cycles: the enable ramp is still running when counting starts.
    batch.cycle();
    start_counting();
    for _ in 1..3_500 {
        batch.cycle();
    }
    let allocations = stop_counting();
    assert_eq!(allocations, 0, "sizes {:?}", counted_sizes());
    assert_eq!(batch.plant_cycles(), 3_500);
    assert_eq!(batch.live_lanes(), LANES, "no lane diverged");
    let outcomes = batch.run(3.5);
    assert!(
        outcomes[0].0.value(rt_runner::study::Metric::PeakForce) > 1000.0,
        "the active lanes commanded force"
    );
    assert_eq!(
        outcomes[1].0.value(rt_runner::study::Metric::PeakForce),
        0.0,
        "passive lanes none"
    );
}

/// `--live-tune`: the loop takes a gain change and a tightened force limit at its cycle
/// boundaries (the seqlock read, the bumpless gain change, the envelope's tightening)
/// without allocating.
#[test]
fn a_live_tune_change_taken_by_the_loop_does_not_allocate() {
    use rt_runner::live::tune::{TuneReader, TuneSlot, Tuning};
    let mut cfg = BenchConfig::paper_default();
    cfg.run.duration_s = 3.0;
    let setup = cfg.model_setup().unwrap();
    let slot = Arc::new(TuneSlot::default());
    let start = Tuning::of(&cfg);
    let gain = Tuning {
        kp: 2000.0,
        ..start
    };
    let tight = Tuning {
        max_force_n: 2000.0,
        ..gain
    };
    let stop = AtomicBool::new(false);
    let (allocations, sizes, applied) = std::thread::scope(|s| {
        s.spawn(|| {
            let bench = Bench::in_process(&setup, SafetyLimits::default());
            let mut lp = RtLoop::new(bench, &cfg, None, Arc::new(LiveStats::default()));
            lp.set_tune(TuneReader::new(Arc::clone(&slot), &cfg));
            let mut pacer = CyclePacer::new(200_000, WakeMode::AbsoluteSleep);
            for _ in 0..200 {
                assert!(lp.step(&pacer.wait_next(), &stop));
            }
            // Room for both reports before the count starts.
            let mut applied = Vec::with_capacity(2);
            start_counting();
            for i in 0..2_500u32 {
                // Published on this thread between two cycles: pending at the next one.
                if i == 500 {
                    slot.publish(&gain);
                }
                if i == 1_500 {
                    slot.publish(&tight);
                }
                lp.step(&pacer.wait_next(), &stop);
                if i == 501 || i == 1_501 {
                    applied.push(slot.applied());
                }
            }
            let allocations = stop_counting();
            (allocations, counted_sizes(), applied)
        })
        .join()
        .unwrap()
    });
    assert_eq!(allocations, 0, "sizes {sizes:?}");
    assert_eq!(applied.len(), 2);
    assert!(
        applied.iter().all(|(seq, _, ok)| *seq > 0 && *ok),
        "{applied:?}"
    );
    assert!(applied[1].0 > applied[0].0, "both taken: {applied:?}");
}
