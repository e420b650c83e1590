//! vcan suite, tools: `rt-runner latency`, `rt-runner slew-verify` and the closed loop
//! `rt-runner run` over CAN, all through the CLI with rig-sim as a child process. Needs a
//! vcan interface: built only with `--features vcan`, run in the qemu guest by
//! `.ci/vcan-suite.sh`.
#![cfg(feature = "vcan")]

mod vcan_common;

use std::time::Duration;

use vcan_common::*;

/// Base IDs, one per test.
mod base {
    pub const LATENCY: u16 = 0x080;
    pub const LATENCY_ECHO: u16 = 0x100;
    pub const SLEW_OK: u16 = 0x180;
    pub const SLEW_BAD: u16 = 0x200;
    pub const CLOSED_LOOP: u16 = 0x280;
}

/// The delay rig-sim adds to every answer in the latency test, µs.
const RIG_DELAY_US: u64 = 5000;

#[test]
fn latency_measures_a_known_rig_delay() {
    let iface = iface();
    let frames = if guest() { "400" } else { "1000" };
    let b = format!("{:#x}", base::LATENCY);
    let e = format!("{:#x}", base::LATENCY_ECHO);
    let delay = format!("--rig-arg=--delay-us={RIG_DELAY_US}");
    // With the rig D late, the protocol path's ratio to the raw echo is large by design.
    let args = vec![
        "latency",
        "--iface",
        &iface,
        "--base-id",
        &b,
        "--echo-base-id",
        &e,
        "--spawn-rig",
        &delay,
        "--frames",
        frames,
        "--ratio-informational",
        "--json",
    ];
    let o = cli(&args, Duration::from_secs(120));
    assert_eq!(
        o.code,
        Some(0),
        "stdout:\n{}\nstderr:\n{}",
        o.stdout,
        o.stderr
    );
    let v: serde_json::Value =
        serde_json::from_str(o.stdout.trim()).unwrap_or_else(|e| panic!("{e}: {}", o.stdout));
    eprintln!("latency: {v}");
    let n: u64 = frames.parse().unwrap();
    for path in ["protocol", "raw"] {
        let p = &v[path];
        let count = p["count"].as_u64().unwrap();
        let lost = p["lost"].as_u64().unwrap();
        assert_eq!(count + lost, n, "{path}: {p}");
        assert!(
            lost <= if guest() { n / 100 } else { 0 },
            "{path} lost {lost}: {p}"
        );
        let (min, p50, p99, max) = (
            p["min_us"].as_f64().unwrap(),
            p["p50_us"].as_f64().unwrap(),
            p["p99_us"].as_f64().unwrap(),
            p["max_us"].as_f64().unwrap(),
        );
        assert!(
            0.0 < min && min <= p50 && p50 <= p99 && p99 <= max,
            "{path}: {p}"
        );
    }
    // The rig holds every answer D after its command arrived, so no protocol round trip
    // can be shorter than D; what it adds on top is a plain round trip and the rig's timer
    // wake-up (about 0.2 ms at the median in the guest). The raw echo is not delayed.
    let d = RIG_DELAY_US as f64;
    // TCG under load adds milliseconds to every process hop; the mutation this guards
    // against (a rig that ignores the delay) answers in about 0.3 ms.
    let bound = if guest() { 10_000.0 } else { 2000.0 };
    let (p_min, p50) = (
        v["protocol"]["min_us"].as_f64().unwrap(),
        v["protocol"]["p50_us"].as_f64().unwrap(),
    );
    assert!(
        p_min >= d,
        "protocol round trip of {p_min} µs with a {d} µs rig delay: {v}"
    );
    assert!(
        p50 >= d,
        "protocol p50 {p50} µs < the rig delay {d} µs: {v}"
    );
    assert!(
        p50 < d + bound,
        "protocol p50 {p50} µs, more than {bound} µs over the rig delay {d} µs: {v}"
    );
    // The raw echo never sees the delay. Under TCG its own hops cost milliseconds too
    // (3.9 to 6.7 ms p50 measured in the guest), so there this says nothing.
    let raw_p50 = v["raw"]["p50_us"].as_f64().unwrap();
    assert!(
        guest() || raw_p50 < d,
        "raw echo p50 {raw_p50} µs: the rig delay leaked into it: {v}"
    );
    assert_eq!(v["can"]["e2e_feedback"]["wrong_crc"].as_u64(), Some(0));
}

fn slew_verify(base_id: u16, rig_args: &[&str], name: &str) -> (CliOutput, String) {
    let mut args: Vec<String> = rig_args.iter().map(|a| format!("--rig-arg={a}")).collect();
    // Round trips take milliseconds in the emulated guest: a shorter chirp keeps the
    // test under half a minute and still resolves the bandwidth to a few percent.
    if guest() {
        args.extend(["--chirp-s".into(), "2".into()]);
    }
    verify_tool("slew-verify", base_id, &args, name)
}

#[test]
fn slew_verify_passes_against_the_nominal_rig() {
    let (o, xml) = slew_verify(base::SLEW_OK, &[], "nominal");
    assert_eq!(
        o.code,
        Some(0),
        "stdout:\n{}\nstderr:\n{}",
        o.stdout,
        o.stderr
    );
    assert!(xml.contains(r#"failures="0""#), "{xml}");
    for name in [
        "slew_rate",
        "peak_force",
        "ramp_tracking",
        "bandwidth",
        "feedback",
    ] {
        assert!(
            xml.contains(&format!(r#"name="{name}""#)),
            "{name} missing: {xml}"
        );
    }
    assert!(!o.stdout.contains("FAIL"), "{}", o.stdout);
}

#[test]
fn slew_verify_fails_against_a_400_kn_per_s_rig() {
    let (o, xml) = slew_verify(base::SLEW_BAD, &["--slew-n-per-s", "400000"], "slew-400k");
    assert_eq!(
        o.code,
        Some(1),
        "stdout:\n{}\nstderr:\n{}",
        o.stdout,
        o.stderr
    );
    assert!(!xml.contains(r#"failures="0""#), "{xml}");
    let slew_lines: Vec<&str> = o
        .stdout
        .lines()
        .filter(|l| l.contains("slew_rate"))
        .collect();
    assert!(
        slew_lines.len() == 2
            && slew_lines
                .iter()
                .all(|l| l.trim_start().starts_with("FAIL")),
        "{}",
        o.stdout
    );
    // Only the slew limiter is wrong: the other criteria are judged, once per axle, and
    // pass.
    for name in ["peak_force", "bandwidth", "ramp_tracking"] {
        let verdicts: Vec<&str> = o
            .stdout
            .lines()
            .filter(|l| l.split_whitespace().nth(1) == Some(name))
            .map(|l| l.split_whitespace().next().unwrap_or(""))
            .collect();
        assert_eq!(verdicts, ["PASS", "PASS"], "{name}:\n{}", o.stdout);
    }
}

/// `rt-runner run CONFIG --json` → `metrics.rms_acc_mps2`.
fn run_rms(config: &std::path::Path) -> (f64, serde_json::Value) {
    run_json(config, Some(0))
}

#[test]
fn closed_loop_over_can_matches_in_process() {
    let iface = iface();
    let text = include_str!("../../bench-configs/can-closed-loop.toml");
    let dir = scratch("closed-loop");
    let can_cfg = dir.join("can.toml");
    let ref_cfg = dir.join("in-process.toml");
    let base_line = format!("base_id = {:#x}", base::CLOSED_LOOP);
    let mut can_text = text
        .replace("iface = \"vcan0\"", &format!("iface = \"{iface}\""))
        .replace("base_id = 0x100", &base_line);
    let mut rig_args = vec![can_cfg.display().to_string()];
    guest_closed_loop(&mut can_text, &mut rig_args, "");
    assert!(can_text.contains(&base_line) && can_text.contains("actuators = \"can\""));
    std::fs::write(&can_cfg, &can_text).unwrap();
    std::fs::write(
        &ref_cfg,
        can_text.replace("actuators = \"can\"", "actuators = \"in-process\""),
    )
    .unwrap();

    let (rms_ref, _) = run_rms(&ref_cfg);
    let cfg = rt_runner::config::BenchConfig::load(&can_cfg).unwrap();
    let rig_args: Vec<&str> = rig_args.iter().map(String::as_str).collect();
    // A late answer makes the plant hold the previous force for a cycle, which can move
    // the RMS by several % at 5 ms. Late answers in the guest come from the host
    // descheduling qemu, not from the code under test. So the guest gets up to three
    // attempts, and the one with the fewest late answers is judged.
    let attempts = if guest() { 3 } else { 1 };
    let mut best: Option<(f64, f64, serde_json::Value)> = None;
    for attempt in 1..=attempts {
        let rig = rig(&cfg, &rig_args);
        let (rms_can, v) = run_rms(&can_cfg);
        drop(rig);
        assert_eq!(v["end_reason"], "completed", "{v}");
        let c = &v["counters"];
        let missed =
            c["feedback_missing"].as_f64().unwrap() + c["feedback_invalid"].as_f64().unwrap();
        eprintln!(
            "closed loop attempt {attempt}: RMS body acceleration {rms_can:.5} m/s² over CAN, {rms_ref:.5} m/s² in \
             process, {missed} of {} cycles without feedback",
            v["cycles"]
        );
        if best.as_ref().is_none_or(|b| missed < b.0) {
            best = Some((missed, rms_can, v));
        }
        if missed == 0.0 {
            break;
        }
    }
    let (missed, rms_can, v) = best.unwrap();
    let cycles = v["cycles"].as_f64().unwrap();
    assert!(
        missed <= 0.01 * cycles,
        "{missed} of {cycles} cycles without feedback: {v}"
    );
    // With every answer on time the CAN run is the in-process run (the host loopback
    // holds 1e-4); only counted late answers, each a stale held force, may move it more.
    let tol = if missed == 0.0 { 1e-4 } else { 0.02 };
    assert!(
        (rms_can / rms_ref - 1.0).abs() <= tol,
        "RMS over CAN {rms_can} vs in-process {rms_ref}: more than {tol} apart ({missed} cycles without feedback): {v}"
    );
}
