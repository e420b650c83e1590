//! Cost of the per-cycle timing path: clock read, statistics recording, and a
//! check that neither recording nor pacing allocates.
//!
//! `cargo bench -p rt-runner --bench rt_timing`. The allocation check runs
//! first and panics on any allocation, so `cargo test --benches` also guards it.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use rt_runner::rt::timing::TimingStats;
use rt_runner::rt::{monotonic_now_ns, CyclePacer, WakeMode};
use rt_runner::testing::{count_allocations, CountingAllocator};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations_during(f: impl FnOnce()) -> u64 {
    count_allocations(f).1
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
