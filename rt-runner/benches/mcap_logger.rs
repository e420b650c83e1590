//! MCAP logger throughput: paced at 100× the 1 kHz cycle rate, and flat out.
//!
//! `cargo bench -p rt-runner --bench mcap_logger` runs the full measurement (a few seconds per
//! compression); without `--bench` (e.g. `cargo test --benches`) it runs a short smoke version.
//! A plain main rather than criterion: the quantity of interest is a sustained rate with a drop
//! count, not the latency distribution of one call.
//!
//! Environment: `MCAP_BENCH_COMPRESSION=zstd|lz4|none` runs one mode, `MCAP_BENCH_CHUNK_SIZE`
//! overrides the chunk size, `MCAP_BENCH_STRICT=1` exits non-zero if the paced run drops.
//!
//! First, the JSON encoders side by side: the logger's (serde_json) and the former
//! hand-written one (`src/log/mcap/json_baseline.rs`, included below), each timed over the
//! same cycle records, with their allocations counted (the counting allocator only counts
//! inside that window) and their bytes compared. The headroom printed at the end of each
//! compression's line is the 1 ms period over the logger thread's CPU time per cycle record
//! (encoding, compression and the write).

// Allowed: a standalone bench binary prints its own figures and exit status (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros, clippy::disallowed_methods)]

use std::collections::BTreeMap;
use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use rt_runner::log::mcap::{CycleEncoder, LogCompression, LoggerOptions, McapLogger};
#[allow(unused_imports)] // the baseline's `use super::…` takes what it needs
use rt_runner::log::record::{
    ActuatorRecord, CornerControlRecord, CycleRecord, FaultRecord, LogMessage, RawCanRecord,
};
use rt_runner::testing::{start_counting, stop_counting, synthetic_cycle, CountingAllocator};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// The former hand-written encoder, the baseline.
#[path = "../src/log/mcap/json_baseline.rs"]
mod baseline;

/// Records per 1 ms batch: 100 × the 1 kHz cycle rate.
const BATCH: u64 = 100;

struct Paced {
    records: u64,
    written: u64,
    dropped: u64,
    elapsed: Duration,
    late_batches: u64,
    push_ns: Histogram<u64>,
    finish: Duration,
    bytes: u64,
}

fn temp_path(tag: &str) -> PathBuf {
    std::env::temp_dir().join(format!(
        "halfcar-mcap-bench-{}-{tag}.mcap",
        std::process::id()
    ))
}

/// MCAP_BENCH_CHUNK_SIZE=bytes overrides the chunk size, for tuning.
fn options(tag: &str, compression: LogCompression) -> LoggerOptions {
    let defaults = LoggerOptions::new(temp_path(tag));
    LoggerOptions {
        compression,
        config_toml: "[bench]\n".into(),
        chunk_size: std::env::var("MCAP_BENCH_CHUNK_SIZE")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(defaults.chunk_size),
        ..defaults
    }
}

/// Pushes `BATCH` records every millisecond for `duration` with the non-blocking `push`.
fn paced(compression: LogCompression, duration: Duration) -> Paced {
    let opts = options("paced", compression);
    let path = opts.path.clone();
    let logger = McapLogger::start(opts).expect("start logger");
    let sink = logger.sink();
    let mut push_ns = Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).unwrap();
    let ticks = duration.as_millis() as u64;
    let start = Instant::now();
    let mut late_batches = 0;
    let mut cycle = 0;
    for tick in 0..ticks {
        let deadline = start + Duration::from_millis(tick);
        let now = Instant::now();
        if now < deadline {
            std::thread::sleep(deadline - now);
        } else if now - deadline > Duration::from_millis(1) {
            late_batches += 1;
        }
        for _ in 0..BATCH {
            let record = synthetic_cycle(cycle, 1_000_000_000 + cycle * 10_000);
            let t0 = Instant::now();
            sink.push(LogMessage::Cycle(record));
            push_ns.saturating_record(t0.elapsed().as_nanos() as u64);
            cycle += 1;
        }
    }
    let elapsed = start.elapsed();
    let t0 = Instant::now();
    let stats = logger
        .finish(serde_json::Value::Null, BTreeMap::new())
        .expect("finish");
    let finish = t0.elapsed();
    std::fs::remove_file(&path).ok();
    assert_eq!(stats.written_cycles + stats.dropped, cycle);
    Paced {
        records: cycle,
        written: stats.written_cycles,
        dropped: stats.dropped,
        elapsed,
        late_batches,
        push_ns,
        finish,
        bytes: stats.bytes,
    }
}

/// Pushes `n` records as fast as the writer takes them. Returns records/s of wall time
/// (including `finish`), records/s of logger-thread CPU time (the ceiling on an idle core, which
/// a loaded machine does not show), and the file size.
fn flat_out(compression: LogCompression, n: u64) -> (f64, f64, u64) {
    let opts = options("flat", compression);
    let path = opts.path.clone();
    let logger = McapLogger::start(opts).expect("start logger");
    let sink = logger.sink();
    let start = Instant::now();
    for i in 0..n {
        sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, 1_000 + i * 1_000)));
    }
    let stats = logger
        .finish(serde_json::Value::Null, BTreeMap::new())
        .expect("finish");
    let rate = n as f64 / start.elapsed().as_secs_f64();
    std::fs::remove_file(&path).ok();
    assert_eq!(stats.written_cycles, n);
    let cpu_rate = n as f64 / stats.writer_cpu_time.as_secs_f64();
    (rate, cpu_rate, stats.bytes)
}

/// Nanoseconds per cycle record (five messages) of the current and the former encoder, the
/// best of `rounds` alternating passes over `records`, and the allocations of each in all.
fn encoders_side_by_side(records: &[CycleRecord], rounds: usize) -> [(f64, u64); 2] {
    let mut new = CycleEncoder::default();
    let mut old = baseline::JsonBuf::new();
    let mut old_bytes = Vec::new();
    for c in records {
        old_bytes.clear();
        for encode in [
            baseline::encode_plant_state,
            baseline::encode_road,
            baseline::encode_controller,
            baseline::encode_actuator,
            baseline::encode_timing,
        ] {
            encode(&mut old, c);
            old_bytes.extend_from_slice(old.bytes());
        }
        let mut new_bytes = Vec::new();
        new.encode(c, |m| new_bytes.extend_from_slice(m));
        assert_eq!(
            new_bytes, old_bytes,
            "cycle {}: the encoders differ",
            c.cycle
        );
    }
    let mut best = [(f64::INFINITY, 0u64); 2];
    for _ in 0..rounds {
        start_counting();
        let t0 = Instant::now();
        let mut len = 0;
        for c in records {
            new.encode(black_box(c), |m| len += m.len());
        }
        let ns = t0.elapsed().as_nanos() as f64 / records.len() as f64;
        best[0].1 += stop_counting();
        black_box(len);
        best[0].0 = best[0].0.min(ns);

        start_counting();
        let t0 = Instant::now();
        let mut len = 0;
        for c in records {
            let c = black_box(c);
            baseline::encode_plant_state(&mut old, c);
            len += old.bytes().len();
            baseline::encode_road(&mut old, c);
            len += old.bytes().len();
            baseline::encode_controller(&mut old, c);
            len += old.bytes().len();
            baseline::encode_actuator(&mut old, c);
            len += old.bytes().len();
            baseline::encode_timing(&mut old, c);
            len += old.bytes().len();
        }
        let ns = t0.elapsed().as_nanos() as f64 / records.len() as f64;
        best[1].1 += stop_counting();
        black_box(len);
        best[1].0 = best[1].0.min(ns);
    }
    best
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let (duration, n) = if full {
        (Duration::from_secs(3), 1_000_000)
    } else {
        (Duration::from_millis(300), 50_000)
    };
    println!(
        "mcap_logger: {} records/s paced ({BATCH} per 1 ms) for {:.1} s; flat out {n} records",
        BATCH * 1000,
        duration.as_secs_f64()
    );
    let records: Vec<CycleRecord> = (0..if full { 200_000 } else { 20_000 })
        .map(|i| synthetic_cycle(i, 1_000 + i * 1_000))
        .collect();
    let [(new_ns, new_allocs), (old_ns, old_allocs)] =
        encoders_side_by_side(&records, if full { 7 } else { 3 });
    println!(
        "encode, 5 messages per cycle record, best of alternating passes: serde_json {new_ns:.0} \
         ns, former hand-written {old_ns:.0} ns (ratio {:.2}); allocations {new_allocs} and \
         {old_allocs}; the same bytes for all {} records",
        new_ns / old_ns,
        records.len()
    );
    // Deterministic, unlike drops: an allocating encoder fails every run.
    if new_allocs > 0 {
        println!("encode: serde_json ALLOCATED on the logger's per-cycle path");
        std::process::exit(1);
    }
    // MCAP_BENCH_COMPRESSION=zstd|lz4|none restricts the run (e.g. for profiling one mode).
    let only = std::env::var("MCAP_BENCH_COMPRESSION").ok();
    let mut failed = false;
    for compression in [
        LogCompression::Zstd,
        LogCompression::Lz4,
        LogCompression::None,
    ] {
        if only
            .as_ref()
            .is_some_and(|o| !format!("{compression:?}").eq_ignore_ascii_case(o))
        {
            continue;
        }
        let p = paced(compression, duration);
        let (ceiling, cpu_ceiling, flat_bytes) = flat_out(compression, n);
        println!(
            "{compression:?}: paced {} records in {:.2} s ({:.0}/s), dropped {}, late batches {}, \
             push p50/p99/max {}/{}/{} ns, finish {:.1} ms, {:.0} B/record | \
             flat out {:.0} records/s ({:.0} messages/s), {:.0} records per logger CPU-second, \
             {:.0} B/record, headroom {:.0}x",
            p.records,
            p.elapsed.as_secs_f64(),
            p.records as f64 / p.elapsed.as_secs_f64(),
            p.dropped,
            p.late_batches,
            p.push_ns.value_at_quantile(0.5),
            p.push_ns.value_at_quantile(0.99),
            p.push_ns.max(),
            p.finish.as_secs_f64() * 1e3,
            p.bytes as f64 / p.written as f64,
            ceiling,
            ceiling * 5.0,
            cpu_ceiling,
            flat_bytes as f64 / n as f64,
            cpu_ceiling / 1000.0,
        );
        if p.dropped > 0 {
            failed = true;
            println!("{compression:?}: DROPPED records at 100x the cycle rate");
        }
    }
    // Drops depend on how much CPU the machine leaves the logger thread, so they fail the run
    // only on request (MCAP_BENCH_STRICT=1), e.g. on an otherwise idle bench machine.
    if failed && std::env::var_os("MCAP_BENCH_STRICT").is_some() {
        std::process::exit(1);
    }
}
