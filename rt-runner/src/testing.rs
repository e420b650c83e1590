//! Test support shared by the no-allocation tests, the benches and the demos (feature
//! `testing`): one counting allocator and a synthetic cycle record. Not part of a run.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use crate::config::{BenchConfig, ProfileSpec};
use crate::log::record::{ActuatorRecord, CornerControlRecord, CycleRecord};

/// The paper's bench on a sine-sweep road (0.03 m, 1 → 8 Hz over 5 s) that demands kN
/// forces from the start, so a fault injected anywhere interrupts a real command.
pub fn sine_sweep_config() -> BenchConfig {
    let mut cfg = BenchConfig::paper_default();
    cfg.road.profile = ProfileSpec::SineSweep {
        start_s: 0.0,
        duration_s: 5.0,
        amplitude_m: 0.03,
        start_hz: 1.0,
        end_hz: 8.0,
    };
    cfg
}

/// A global allocator that counts the allocations (and reallocations) of the threads
/// that asked to be watched. Install it in a test binary with
/// `#[global_allocator] static A: CountingAllocator = CountingAllocator;`.
///
/// Counting is per thread, so tests running in parallel, and criterion's own threads,
/// cannot add to each other's counts.
pub struct CountingAllocator;

/// Sizes remembered per watched thread, for tests that allow one known allocation.
pub const REMEMBERED_SIZES: usize = 16;

thread_local! {
    static WATCHED: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
    static SIZES: Cell<[usize; REMEMBERED_SIZES]> = const { Cell::new([0; REMEMBERED_SIZES]) };
}

fn note(size: usize) {
    // try_with: the TLS slots may be gone during thread teardown.
    if WATCHED.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|a| {
            let n = a.get();
            if (n as usize) < REMEMBERED_SIZES {
                let _ = SIZES.try_with(|s| {
                    let mut v = s.get();
                    v[n as usize] = size;
                    s.set(v);
                });
            }
            a.set(n + 1)
        });
    }
}

// SAFETY: forwards to the system allocator unchanged; the counters are thread-local
// `Cell`s with const initialisers, which never allocate.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Starts counting this thread's allocations from zero.
pub fn start_counting() {
    ALLOCATIONS.with(|a| a.set(0));
    SIZES.with(|s| s.set([0; REMEMBERED_SIZES]));
    WATCHED.with(|w| w.set(true));
}

/// Stops counting on this thread and returns the count since [`start_counting`].
pub fn stop_counting() -> u64 {
    WATCHED.with(|w| w.set(false));
    ALLOCATIONS.with(Cell::get)
}

/// The sizes of the first [`REMEMBERED_SIZES`] allocations counted on this thread.
pub fn counted_sizes() -> Vec<usize> {
    let n = (ALLOCATIONS.with(Cell::get) as usize).min(REMEMBERED_SIZES);
    SIZES.with(Cell::get)[..n].to_vec()
}

/// Runs `f` and returns its result with the number of allocations it made on this thread.
pub fn count_allocations<T>(f: impl FnOnce() -> T) -> (T, u64) {
    start_counting();
    let r = f();
    (r, stop_counting())
}

/// A deterministic, plausible [`CycleRecord`] for tests, benchmarks and demos: cycle `cycle` at
/// `t_mono_ns`, 1 kHz simulated time, smooth signals in every field.
pub fn synthetic_cycle(cycle: u64, t_mono_ns: u64) -> CycleRecord {
    use crate::log::record::{PlantStateRecord, RoadRecord, TimingRecord};
    let t = cycle as f64 * 1e-3;
    let w = std::f64::consts::TAU * 1.5;
    let (s, c) = (w * t).sin_cos();
    let corner = |k: f64| CornerControlRecord {
        error_mps: 0.1 * k * s,
        p_n: 120.0 * k * s,
        i_n: 4.0 * k * c,
        d_n: -0.5 * k * c,
        command_n: 123.5 * k * s,
    };
    let actuator = |k: f64| ActuatorRecord {
        commanded_n: 123.5 * k * s,
        measured_n: 121.0 * k * s,
        enabled: true,
    };
    CycleRecord {
        cycle,
        t_mono_ns,
        sim_time_s: t,
        state: PlantStateRecord {
            xc_m: 0.01 * s,
            pitch_rad: 0.002 * c,
            x1_m: 0.005 * s,
            x2_m: 0.004 * c,
            xc_dot_mps: 0.01 * w * c,
            pitch_rate_radps: -0.002 * w * s,
            x1_dot_mps: 0.005 * w * c,
            x2_dot_mps: -0.004 * w * s,
            body_acc_mps2: -0.01 * w * w * s,
        },
        road: RoadRecord {
            y1_m: 0.02 * s,
            y2_m: 0.02 * c,
        },
        controller: [corner(1.0), corner(-0.8)],
        actuator: [actuator(1.0), actuator(-0.8)],
        phase: "active",
        timing: TimingRecord {
            wake_latency_ns: 20_000 + (cycle % 7) as i64 * 1_000,
            exec_ns: 35_000 + (cycle % 13) * 500,
            period_ns: if cycle == 0 { 0 } else { 1_000_000 },
            overrun: false,
        },
    }
}
