//! MCAP `log_time`s are wall-clock times (ns since the Unix epoch) that line up with the
//! rig's other data, derived from one reading at the start so that a wall-clock step
//! during a run can never reorder the log (issue 24, item 5).

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use rt_runner::log::mcap::{LoggerOptions, McapLogger, METADATA_NAME};
use rt_runner::log::{FaultRecord, LogMessage};
use rt_runner::rt::{monotonic_now_ns, ClockSync, WallClock};
use rt_runner::testing::synthetic_cycle;

const S: u64 = 1_000_000_000;

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-logtime-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn wall_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// One message: topic, log_time, JSON.
type Msg = (String, u64, serde_json::Value);

/// Every message, and the `halfcar-hil` metadata.
fn read_log(path: &Path) -> (Vec<Msg>, BTreeMap<String, String>) {
    let bytes = std::fs::read(path).unwrap();
    let mut msgs = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v = serde_json::from_slice(&m.data).unwrap();
        msgs.push((m.channel.topic.clone(), m.log_time, v));
    }
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let md = summary
        .metadata_indexes
        .iter()
        .map(|i| mcap::read::metadata(&bytes, i).unwrap())
        .find(|m| m.name == METADATA_NAME)
        .expect("the halfcar-hil metadata record");
    (msgs, md.metadata)
}

#[test]
fn a_run_s_log_times_are_the_wall_clock_at_its_start_and_end() {
    let dir = workdir("run");
    let log = dir.join("run.mcap");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/paper-40kmh.toml");
    let started = wall_now_ns();
    let out = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(["run", config.to_str().unwrap(), "--duration", "1", "--json"])
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    let ended = wall_now_ns();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (msgs, md) = read_log(&log);

    let timing: Vec<&Msg> = msgs.iter().filter(|m| m.0 == "/timing").collect();
    assert!(timing.len() > 900, "{} cycles", timing.len());
    let first = timing.first().unwrap().1;
    let last = timing.last().unwrap().1;
    assert!(
        first.abs_diff(started) < S,
        "the first log_time {first} is not within 1 s of the start {started}"
    );
    assert!(
        last.abs_diff(ended) < S,
        "the last log_time {last} is not within 1 s of the end {ended}"
    );
    // Every message, status and summary included, is on the same wall-clock axis.
    for (topic, t, _) in &msgs {
        assert!(
            (started - S..ended + S).contains(t),
            "{topic}: log_time {t} outside the run [{started}, {ended}]"
        );
    }
    // The monotonic time stays in the messages, at one fixed offset from log_time.
    let offset = |m: &Msg| {
        i128::from(m.1) - i128::from(m.2["t_mono_ns"].as_u64().expect("/timing has t_mono_ns"))
    };
    let o = offset(timing[0]);
    assert!(timing.iter().all(|m| offset(m) == o), "the offset moved");
    for w in timing.windows(2) {
        assert!(w[1].1 > w[0].1, "log_time must strictly increase");
    }

    assert_eq!(md["time_base"], "unix_epoch_ns");
    assert_eq!(md["clock.source"], "CLOCK_REALTIME");
    assert_eq!(md["clock.record_clock"], "CLOCK_MONOTONIC");
    let anchor_offset = i128::from(md["clock.anchor_wall_ns"].parse::<u64>().unwrap())
        - i128::from(md["clock.anchor_monotonic_ns"].parse::<u64>().unwrap());
    assert_eq!(
        anchor_offset, o,
        "log_time = t_mono_ns + the anchor's offset"
    );
    let bracket: u64 = md["clock.anchor_bracket_ns"].parse().unwrap();
    assert!(bracket < 10_000_000, "a {bracket} ns bracket");
    let synchronised = md["clock.synchronised"].as_str();
    assert!(["true", "false"].contains(&synchronised), "{synchronised}");
    let err = &md["clock.estimated_error_ns"];
    if synchronised == "true" {
        assert!(err.parse::<u64>().is_ok(), "{err}");
    } else {
        assert!(err.starts_with("unbounded"), "{err}");
    }
    for key in ["clock.max_error_us", "clock.est_error_us"] {
        assert!(md[key].parse::<i64>().is_ok(), "{key} = {}", md[key]);
    }

    // The Python reader's checks pass, including its time-base check.
    let checker = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_mcap.py");
    let out = Command::new("python3")
        .arg(&checker)
        .arg(&log)
        .output()
        .expect("python3 is needed for the MCAP checks");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "check_mcap.py failed:\n{text}");
    assert!(text.contains("time base unix_epoch_ns"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The machine's monotonic clock with a wall clock that the test steps back an hour.
#[derive(Debug)]
struct SteppingClock {
    offset_ns: u64,
    stepped: AtomicBool,
}

impl WallClock for SteppingClock {
    fn monotonic_ns(&self) -> u64 {
        monotonic_now_ns()
    }
    fn realtime_ns(&self) -> u64 {
        let step = if self.stepped.load(Ordering::Relaxed) {
            3_600 * S
        } else {
            0
        };
        monotonic_now_ns() + self.offset_ns - step
    }
    fn sync(&self) -> Option<ClockSync> {
        Some(ClockSync {
            synchronised: true,
            max_error_us: 100,
            est_error_us: 10,
        })
    }
    fn source(&self) -> &'static str {
        "stepping test clock"
    }
}

#[test]
fn a_wall_clock_step_during_a_run_does_not_reorder_the_log() {
    let dir = workdir("step");
    let path = dir.join("step.mcap");
    let offset_ns = 1_800_000_000 * S;
    let clock = Arc::new(SteppingClock {
        offset_ns,
        stepped: AtomicBool::new(false),
    });
    let logger = McapLogger::start(LoggerOptions {
        wall_clock: clock.clone(),
        ..LoggerOptions::new(&path)
    })
    .unwrap();
    let sink = logger.sink();
    let t0 = monotonic_now_ns();
    let at = |i: u64| t0 + i * 1_000_000;
    for i in 0..500 {
        sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, at(i))));
    }
    // The wall clock steps back an hour while the run goes on (as `date -s` or an NTP
    // step would): the records after it must still follow those before it.
    std::thread::sleep(std::time::Duration::from_millis(20));
    clock.stepped.store(true, Ordering::Relaxed);
    assert!(
        clock.realtime_ns() < offset_ns + t0,
        "the fake clock stepped back"
    );
    sink.push_blocking(LogMessage::Fault(FaultRecord::event(
        at(500),
        500,
        "step",
        0,
    )));
    for i in 500..1000 {
        sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, at(i))));
    }
    logger
        .finish(serde_json::Value::Null, BTreeMap::new())
        .unwrap();

    let (msgs, md) = read_log(&path);
    let times: Vec<u64> = msgs
        .iter()
        .filter(|m| m.0 == "/timing")
        .map(|m| m.1)
        .collect();
    assert_eq!(times.len(), 1000);
    for (i, &t) in times.iter().enumerate() {
        // The wall clock read at the start, plus the monotonic time since: the step is
        // nowhere (the anchor's own read costs at most its bracket).
        let expected = at(i as u64) + offset_ns;
        assert!(
            t.abs_diff(expected) < 1_000_000,
            "cycle {i}: log_time {t}, expected {expected}"
        );
        if i > 0 {
            assert_eq!(
                t - times[i - 1],
                1_000_000,
                "cycle {i}: reordered or stretched"
            );
        }
    }
    let fault = msgs.iter().find(|m| m.0 == "/fault").unwrap();
    assert_eq!(
        fault.1,
        times[499] + 1_000_000,
        "the fault sits at its cycle"
    );
    assert_eq!(md["clock.source"], "stepping test clock");
    assert_eq!(md["clock.synchronised"], "true");
    std::fs::remove_dir_all(&dir).ok();
}
