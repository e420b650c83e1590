//! Cost of the per-cycle timing path: clock read, statistics recording, and a
//! check that neither recording nor pacing allocates.
//!
//! `cargo bench -p rt-runner --bench rt_timing`. The allocation check runs
//! first and panics on any allocation, so `cargo test --benches` also guards it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use rt_runner::sched::{monotonic_now_ns, CyclePacer, WakeMode};
use rt_runner::timing::TimingStats;

/// Counts allocations per thread so other threads (criterion's) don't interfere.
struct CountingAlloc;

thread_local! {
    // const-initialised: accessing it from inside the allocator never allocates.
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator unchanged; the counter is a plain Cell.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn allocations_during(f: impl FnOnce()) -> u64 {
    let before = ALLOCS.with(Cell::get);
    f();
    ALLOCS.with(Cell::get) - before
}

/// Panics if the loop-side API allocates; includes out-of-range and negative values.
fn assert_hot_path_is_allocation_free() {
    let mut stats = TimingStats::new();
    let n = allocations_during(|| {
        for i in 0..100_000u64 {
            let latency = (i as i64 % 5000) - 100;
            stats.record_cycle(latency, i * 7, 1_000_000 + i, i % 97 == 0);
            stats.record_missed(i % 2);
        }
        stats.record_cycle(i64::MAX, u64::MAX, u64::MAX, true);
    });
    assert_eq!(n, 0, "TimingStats::record_cycle allocated {n} times");

    let mut pacer = CyclePacer::new(100_000, WakeMode::AbsoluteSleep);
    let n = allocations_during(|| {
        for _ in 0..50 {
            black_box(pacer.wait_next());
        }
    });
    assert_eq!(n, 0, "CyclePacer::wait_next allocated {n} times");
}

fn benches(c: &mut Criterion) {
    assert_hot_path_is_allocation_free();

    c.bench_function("monotonic_now_ns", |b| b.iter(monotonic_now_ns));

    let mut stats = TimingStats::new();
    let mut i = 0u64;
    c.bench_function("record_cycle", |b| {
        b.iter(|| {
            i = i.wrapping_add(7919);
            stats.record_cycle(
                black_box((i % 50_000) as i64),
                black_box(i % 3000),
                black_box(1_000_000 - 500 + i % 1000),
                false,
            );
        })
    });

    c.bench_function("summary", |b| b.iter(|| black_box(stats.summary())));
}

criterion_group!(rt_timing, benches);
criterion_main!(rt_timing);
