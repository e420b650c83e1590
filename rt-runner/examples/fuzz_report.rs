//! The long run of the run-log reader's fuzz (`rt_runner::cmd::report::fuzz`): N seeded
//! mutations of a real log, 0 panics and a bounded peak RSS required.
//!
//! ```text
//! cargo run --release -p rt-runner --example fuzz_report -- 1000000 [--seed S] [--log RUN.mcap]
//! ```
//!
//! Without `--log` the base is a log written here by the run logger itself (120 synthetic
//! cycles, faults, a summary and metadata, 4 KiB chunks so that chunk headers are many).
//! Exits 1 on a panic (printing the seed and the input's length) or when `VmHWM` exceeds
//! [`PEAK_RSS_CAP_KIB`]: the reader's memory is bounded by its input plus the largest chunk
//! it accepts (`MAX_CHUNK_BYTES`, 16 MiB), whatever the input claims.

// Allowed: a standalone example binary prints and exits on its own, outside the CLI (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros, clippy::disallowed_methods)]

use std::collections::BTreeMap;
use std::time::Instant;

use rt_runner::cmd::report::fuzz;
use rt_runner::log::mcap::{LoggerOptions, McapLogger};
use rt_runner::log::record::{FaultRecord, LogMessage};
use rt_runner::testing::synthetic_cycle;

/// The peak resident set allowed, KiB (128 MiB).
const PEAK_RSS_CAP_KIB: u64 = 128 << 10;

fn base_log() -> Vec<u8> {
    let path = std::env::temp_dir().join(format!("fuzz-report-base-{}.mcap", std::process::id()));
    let config = include_str!("../../bench-configs/paper-40kmh.toml")
        .replace("duration_s = 10.0", "duration_s = 0.12");
    let logger = McapLogger::start(LoggerOptions {
        config_toml: config,
        chunk_size: 4 * 1024,
        ..LoggerOptions::new(&path)
    })
    .expect("the base log can be written");
    let sink = logger.sink();
    for i in 0..120 {
        let c = synthetic_cycle(i, 1_000_000_000 + i * 1_000_000);
        assert!(sink.push_blocking(LogMessage::Cycle(c)));
        if i % 100 == 50 {
            assert!(sink.push_blocking(LogMessage::Fault(FaultRecord::event(
                1_000_000_000 + i * 1_000_000,
                i,
                "feedback_lost",
                3,
            ))));
        }
    }
    // What `run` hands the logger; the logger puts it under `/summary.run`.
    let summary = serde_json::json!({ "end_reason": "completed", "trips": [],
        "metrics": { "rms_acc_mps2": 0.25, "samples": 120 } });
    logger
        .finish(summary, BTreeMap::new())
        .expect("the base log finishes");
    let bytes = std::fs::read(&path).expect("the base log reads back");
    let _ = std::fs::remove_file(&path);
    bytes
}

fn main() {
    let mut execs = 1_000_000u64;
    let mut seed = 0x2305_2026_u64;
    let mut log = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seed" => seed = args.next().and_then(|s| s.parse().ok()).expect("--seed N"),
            "--log" => log = args.next(),
            n => {
                execs = n
                    .replace('_', "")
                    .parse()
                    .expect("usage: fuzz_report [N] [--seed S] [--log RUN.mcap]")
            }
        }
    }
    let base = match log {
        Some(p) => std::fs::read(&p).unwrap_or_else(|e| panic!("{p}: {e}")),
        None => base_log(),
    };
    // The reader's panics are caught and counted; their messages would flood stderr.
    std::panic::set_hook(Box::new(|_| {}));
    let started = Instant::now();
    // Batches of BATCH inputs (batch k with seed + k), each reported on its own line, so
    // a long run shows its progress and its peak RSS as it goes.
    const BATCH: u64 = 50_000;
    let mut stats = fuzz::FuzzStats::default();
    let mut batch = 0;
    while stats.execs < execs {
        let n = BATCH.min(execs - stats.execs);
        let b = fuzz::run(&base, n, seed.wrapping_add(batch));
        stats.execs += b.execs;
        stats.accepted += b.accepted;
        stats.not_ours += b.not_ours;
        stats.no_cycles += b.no_cycles;
        stats.panics += b.panics;
        if stats.first_panic.is_none() {
            stats.first_panic = b.first_panic;
        }
        batch += 1;
        println!(
            "  {} inputs, {} panics, {:.0} s, VmHWM {} KiB",
            stats.execs,
            stats.panics,
            started.elapsed().as_secs_f64(),
            fuzz::peak_rss_kib().unwrap_or(0)
        );
    }
    let secs = started.elapsed().as_secs_f64();
    let hwm = fuzz::peak_rss_kib().unwrap_or(0);
    println!(
        "fuzz_report: {} inputs (base log {} bytes, seed {seed}) in {secs:.1} s ({:.0}/s): {} read, {} not ours, {} no cycle, {} panics; VmHWM {hwm} KiB (cap {PEAK_RSS_CAP_KIB} KiB)",
        stats.execs,
        base.len(),
        stats.execs as f64 / secs,
        stats.accepted,
        stats.not_ours,
        stats.no_cycles,
        stats.panics
    );
    if stats.panics > 0 {
        println!(
            "first panicking input: {} bytes (batches use seed + batch number from --seed {seed})",
            stats.first_panic.map_or(0, |b| b.len())
        );
        std::process::exit(1);
    }
    if hwm > PEAK_RSS_CAP_KIB {
        println!("peak RSS {hwm} KiB is over the cap {PEAK_RSS_CAP_KIB} KiB");
        std::process::exit(1);
    }
}
