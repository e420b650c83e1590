//! Logs synthetic cycles at 1 kHz into an MCAP file until killed (or for `--seconds S`, then
//! finishes the file normally), to try crash recovery by hand:
//!
//! ```text
//! cargo run --release -p rt-runner --example mcap_sigkill_demo -- /tmp/demo.mcap &
//! sleep 3; kill -9 %1
//! python3 tests/python/check_mcap.py --truncated /tmp/demo.mcap
//! ```
//!
//! The automated version of this is `rt-runner/tests/mcap_sigkill.rs`.

// Allowed: a standalone example binary prints and exits on its own, outside the CLI (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros, clippy::disallowed_methods)]

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use rt_runner::log::mcap::{LoggerOptions, McapLogger};
use rt_runner::log::record::{FaultRecord, LogMessage, RawCanRecord};
use rt_runner::testing::synthetic_cycle;

fn main() {
    let mut args = std::env::args().skip(1);
    let Some(path) = args.next() else {
        eprintln!("usage: mcap_sigkill_demo PATH [--seconds S]");
        std::process::exit(2);
    };
    let seconds: Option<f64> = match (args.next().as_deref(), args.next()) {
        (Some("--seconds"), Some(s)) => Some(s.parse().expect("--seconds takes a number")),
        (None, _) => None,
        _ => {
            eprintln!("usage: mcap_sigkill_demo PATH [--seconds S]");
            std::process::exit(2);
        }
    };
    let logger = McapLogger::start(LoggerOptions {
        config_toml: "[demo]\nrate_hz = 1000\n".into(),
        ..LoggerOptions::new(&path)
    })
    .unwrap_or_else(|e| {
        eprintln!("mcap_sigkill_demo: {e}");
        std::process::exit(1);
    });
    let cycles = log_at_1khz(&logger, seconds.map(Duration::from_secs_f64));
    let stats = logger
        .finish(
            serde_json::json!({ "demo": true, "cycles": cycles }),
            BTreeMap::from([("tool".to_owned(), "mcap_sigkill_demo".to_owned())]),
        )
        .unwrap_or_else(|e| {
            eprintln!("mcap_sigkill_demo: {e}");
            std::process::exit(1);
        });
    println!("{stats:?}");
}

/// Pushes one cycle per millisecond (absolute deadlines, so no drift), a CAN frame every 10
/// cycles and a fault every 1000, for `duration` or forever. Returns the cycle count.
fn log_at_1khz(logger: &McapLogger, duration: Option<Duration>) -> u64 {
    let sink = logger.sink();
    let start = Instant::now();
    let base_ns = 1_000_000_000;
    let mut cycle = 0u64;
    loop {
        let deadline = start + Duration::from_millis(cycle);
        if duration.is_some_and(|d| deadline - start >= d) {
            return cycle;
        }
        if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let t = base_ns + cycle * 1_000_000;
        sink.push(LogMessage::Cycle(synthetic_cycle(cycle, t)));
        if cycle.is_multiple_of(10) {
            sink.push(LogMessage::CanFrame(RawCanRecord {
                t_mono_ns: t,
                id: 0x101,
                dlc: 8,
                data: cycle.to_le_bytes(),
                tx: true,
            }));
        }
        if cycle % 1000 == 999 {
            sink.push(LogMessage::Fault(FaultRecord::event(
                t,
                cycle,
                "demo_tick",
                (cycle / 1000) as i64,
            )));
        }
        cycle += 1;
    }
}
