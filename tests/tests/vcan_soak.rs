//! vcan suite, soak (issue 10): the closed loop over CAN (`rt-runner run` with
//! `actuators = "can"` against `rig-sim`) for [`SOAK_S`] seconds with the MCAP log on,
//! sampling the runner's memory and file descriptors once a second. The guest half of
//! `scripts/soak.sh` (which soaks the in-process loop on the host). Pass: the run
//! completes, 0 log records dropped, RSS flat within 1 MiB after the warm-up, no fd
//! growth, and the MCAP file readable with exactly one message per cycle on every
//! per-cycle channel, the same strictly increasing cycle sequence on all of them.
//! Built only with `--features vcan`, run in the qemu guest by `.ci/vcan-suite.sh`;
//! without a vcan interface it fails.
#![cfg(feature = "vcan")]

mod vcan_common;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use vcan_common::*;

/// Base ID, clear of the other vcan suites' ranges.
const BASE_ID: u16 = 0x600;
/// Length of the soak, s (`HALFCAR_SOAK_S` overrides it).
const SOAK_S: u64 = 45;
/// Samples before this are the warm-up, s.
const WARMUP_S: u64 = 10;
/// Largest RSS spread after the warm-up, KiB.
const RSS_SPREAD_KIB: u64 = 1024;
/// One message per cycle on each of these.
const PER_CYCLE: [&str; 5] = [
    "/plant/state",
    "/road/input",
    "/controller",
    "/actuator",
    "/timing",
];

/// (VmRSS KiB, open fds) of `pid`, or None once it has gone.
fn sample(pid: u32) -> Option<(u64, usize)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count();
    Some((rss, fds))
}

#[test]
fn closed_loop_over_can_soaks_without_leaks_or_drops() {
    let iface = iface();
    let soak_s: u64 = std::env::var("HALFCAR_SOAK_S").ok().map_or(SOAK_S, |s| {
        s.parse().expect("HALFCAR_SOAK_S: whole seconds")
    });
    let dir = scratch("soak");
    let cfg_path = dir.join("soak.toml");
    let log = dir.join("soak.mcap");
    let _ = std::fs::remove_file(&log);
    let base_line = format!("base_id = {BASE_ID:#x}");
    let mut text = include_str!("../../bench-configs/can-closed-loop.toml")
        .replace("iface = \"vcan0\"", &format!("iface = \"{iface}\""))
        .replace("base_id = 0x100", &base_line);
    assert!(text.contains(&base_line) && text.contains("actuators = \"can\""));
    // The log is the point: on (the stock config runs without one).
    assert_eq!(text.matches("enabled = false").count(), 1);
    text = text.replace("enabled = false", "enabled = true");
    let mut rig_args = vec![cfg_path.display().to_string()];
    // The soak judges leaks and the log, not timing: a loaded host may make plant time
    // slip, which is reported, not a fault.
    guest_closed_loop(&mut text, &mut rig_args, "on_timing_fault = \"report\"\n");
    std::fs::write(&cfg_path, &text).unwrap();
    let cfg = rt_runner::config::BenchConfig::load(&cfg_path).unwrap();
    let rig_args: Vec<&str> = rig_args.iter().map(String::as_str).collect();
    let _rig = rig(&cfg, &rig_args);

    let (c, l, d) = (
        cfg_path.display().to_string(),
        log.display().to_string(),
        format!("{soak_s}s"),
    );
    let mut child = CliChild::spawn(&[
        "run",
        &c,
        "--duration",
        &d,
        "--json",
        "--log",
        &l,
        "--overwrite",
    ]);
    let pid = child.id();
    let t0 = Instant::now();
    let mut samples = Vec::new();
    while !child.has_exited() {
        if let Some((rss, fds)) = sample(pid) {
            samples.push((t0.elapsed().as_secs(), rss, fds));
        }
        std::thread::sleep(Duration::from_secs(1));
    }
    let o = child.wait(Duration::from_secs(30));
    assert_eq!(o.code, Some(0), "stderr:\n{}", o.stderr);
    let v = last_json(&o);
    assert_eq!(v["end_reason"], "completed", "{v}");
    assert_eq!(v["log"]["dropped"], 0, "{v}");
    assert!(v["log"]["error"].is_null(), "{v}");
    let cycles = v["cycles"].as_u64().unwrap();

    // Memory and descriptors after the warm-up.
    // A sample taken while the runner is already closing its files and freeing its
    // buffers (it sees fewer descriptors than at warm-up) measures the exit, not the run:
    // once, in the guest, the last sample fell there and read 1.3 MiB *less*.
    let warm_fds = samples.iter().find(|s| s.0 >= WARMUP_S).map(|s| s.2);
    let after: Vec<_> = samples
        .iter()
        .filter(|s| s.0 >= WARMUP_S && warm_fds.is_none_or(|w| s.2 >= w))
        .collect();
    assert!(
        after.len() >= 5,
        "too few samples after warm-up: {samples:?}"
    );
    let rss_min = after.iter().map(|s| s.1).min().unwrap();
    let rss_max = after.iter().map(|s| s.1).max().unwrap();
    let fd_warm = after[0].2;
    let fd_max = after.iter().map(|s| s.2).max().unwrap();
    eprintln!(
        "vcan soak: {soak_s} s, {cycles} cycles, RSS {rss_min}..{rss_max} KiB after warm-up, \
         fds {fd_warm} at warm-up, at most {fd_max}; counters {}",
        v["counters"]
    );
    assert!(
        rss_max - rss_min <= RSS_SPREAD_KIB,
        "RSS spread {} KiB after warm-up (limit {RSS_SPREAD_KIB}): {samples:?}",
        rss_max - rss_min
    );
    assert!(fd_max <= fd_warm, "fd count grew: {samples:?}");

    // The MCAP file: complete (a summary section), one message per cycle per channel.
    let bytes = std::fs::read(&log).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .expect("readable summary")
        .expect("a finished file has a summary section");
    assert!(summary.stats.is_some(), "no statistics record");
    let mut cycles_of: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.expect("every message reads back");
        let topic = msg.channel.topic.clone();
        if PER_CYCLE.contains(&topic.as_str()) {
            let value: serde_json::Value = serde_json::from_slice(&msg.data)
                .unwrap_or_else(|e| panic!("{topic}: not JSON: {e}"));
            let cycle = value["cycle"]
                .as_u64()
                .unwrap_or_else(|| panic!("{topic}: no cycle: {value}"));
            cycles_of.entry(topic).or_default().push(cycle);
        }
    }
    let reference = &cycles_of["/plant/state"];
    for topic in PER_CYCLE {
        let seq = cycles_of
            .get(topic)
            .unwrap_or_else(|| panic!("{topic}: no messages"));
        assert_eq!(seq.len() as u64, cycles, "{topic}: messages vs cycles");
        assert!(seq.windows(2).all(|w| w[1] > w[0]), "{topic}: cycle order");
        assert_eq!(seq, reference, "{topic}: cycle sequence differs");
    }
}
