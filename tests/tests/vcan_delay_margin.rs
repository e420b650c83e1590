//! vcan suite, the live `delay_margin` trip (issue 25 item 4): `rig-sim --delay-us`
//! answers every command late from answer ONSET on; the CAN link measures each fresh
//! answer's round trip, and the bench trips `delay_margin` once the extra loop delay
//! (docs/safety.md, "Loop delay": ⌈RTT / P⌉ − 1 cycles) stays beyond
//! `safety.delay_margin.share` × the designed loop's delay margin for its persistence.
//! The ramp follows: every Force frame, read from a third socket, stays inside the
//! envelope, and the actuators end disabled. A delay within the share does not trip.
//!
//! The law is the paper's skyhook-PID at 1 kHz, whose delay margin is a few cycles (2 at
//! the time of writing: `rt-runner margins`), so the default share of 0.5 gives a limit
//! of about one cycle. The test reads the margin from `margins::design_margins` and
//! derives both delays from it, so it holds whatever model the design uses. Lockstep as
//! `vcan_link`'s `run_bench`: each cycle waits up to the generous answer budget, so the
//! delayed answers stay fresh (a paced loop turns a rig that is late every cycle into
//! missed answers within a few cycles, the feedback timeout's business), and the
//! persistence is 20 cycles so that a guest hiccup never trips it alone. Built only with
//! `--features vcan`, run in the qemu guest by `.ci/vcan-suite.sh`.
#![cfg(feature = "vcan")]
// Allowed: diagnostics go to the test harness's captured output (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod vcan_common;

use can_protocol::CanIdMap;
use rt_runner::bench::{Bench, BenchPhase, SafeReason, SafetyLimits};
use rt_runner::config::{BenchConfig, TripReason};
use rt_runner::transport::InProcessController;
use vcan_common::*;

/// This suite's base IDs, clear of each other (a base spans 0x72 ids, at most 0x78e).
const BASE_TRIPS: u16 = 0x780;
const BASE_WITHIN: u16 = 0x700;
/// The first delayed answer: well after force control began (connecting takes the
/// ready cycles and the first heartbeat).
const ONSET: u64 = 400;
/// Cycles run before the final ramp.
const CYCLES: u64 = 900;
/// `safety.delay_margin.persistence_ms` at 1 kHz: 20 cycles.
const PERSISTENCE_MS: f64 = 20.0;

/// The test config on `base_id` (1 kHz, the paper's skyhook-PID), the limit of its
/// delay detector (ms) and the period (ms).
fn setup(base_id: u16) -> (BenchConfig, f64, f64) {
    let mut cfg = config(base_id);
    cfg.safety.delay_margin.persistence_ms = PERSISTENCE_MS;
    cfg.validate().unwrap();
    let margin = rt_runner::margins::design_margins(&cfg)
        .expect("an active law")
        .expect("the design has a margin")
        .delay_margin_ms
        .expect("a delay margin within the scan");
    let period_ms = cfg.run.period_us as f64 * 1e-3;
    let limit = cfg.safety.delay_margin.share * margin;
    eprintln!("delay margin {margin} ms, limit {limit} ms, period {period_ms} ms");
    assert!(
        limit < 4.0 * period_ms,
        "the law's margin is too large for a CAN delay to matter: {margin} ms"
    );
    (cfg, limit, period_ms)
}

/// What a run with the rig delaying answers from ONSET by `delay_us` did.
struct DelayRun {
    reason: Option<SafeReason>,
    trips: Vec<rt_runner::bench::Trip>,
    first_enabled: Option<u64>,
}

/// Runs `cfg` in lockstep against `rig-sim --delay-us delay_us --inject-from ONSET`,
/// checks every command frame on the bus, and returns the outcome.
fn run(cfg: &BenchConfig, delay_us: u64) -> DelayRun {
    let (delay, from) = (delay_us.to_string(), ONSET.to_string());
    let _rig = rig(cfg, &["--delay-us", &delay, "--inject-from", &from]);
    let cap = Capture::start(&cfg.can.iface);
    let setup = cfg.model_setup().unwrap();
    let margin_ms = rt_runner::margins::design_margins(cfg)
        .and_then(Result::ok)
        .and_then(|m| m.delay_margin_ms);
    let safety = SafetyLimits::from_section(&cfg.safety, &setup.actuator, setup.dt_s)
        .with_delay_margin_ms(margin_ms);
    let link = rt_runner::transport::can::open(cfg).unwrap_or_else(|e| panic!("{e}"));
    let controller = InProcessController(setup.control_law());
    let mut bench = Bench::new(&setup, link, controller, safety);
    let mut pacer = lockstep_pacer(cfg);
    let mut first_enabled = None;
    for k in 0..CYCLES + 300 {
        if k == CYCLES {
            bench.request_safe_state(SafeReason::Completed);
        }
        let now = pacer.wait_next().actual_ns;
        let rec = bench.cycle(now, now + budget_ns());
        if first_enabled.is_none() && rec.actuator.iter().any(|a| a.enabled) {
            first_enabled = Some(k);
        }
        if bench.phase() == BenchPhase::Safe {
            for _ in 0..3 {
                let now = pacer.wait_next().actual_ns;
                bench.cycle(now, now + budget_ns());
            }
            break;
        }
    }
    assert_eq!(
        bench.phase(),
        BenchPhase::Safe,
        "the run ended in the safe state"
    );
    let frames = cap.finish();
    let ids = CanIdMap::new(cfg.can.base_id).unwrap();
    let a = &cfg.actuator;
    // Inside the envelope throughout, Disabled at the end, never Force again after it.
    let check = check_commands(
        &frames,
        &ids,
        a.max_force_n,
        a.max_slew_n_per_s * cfg.dt_s(),
    );
    eprintln!("{check:?}, counters {:?}", bench.counters());
    assert!(
        check.forced.iter().all(|&f| f),
        "force control was reached: {check:?}"
    );
    DelayRun {
        reason: bench.safe_reason(),
        trips: bench.trips().copied().collect(),
        first_enabled,
    }
}

#[test]
fn a_rig_delay_beyond_the_share_of_the_margin_trips_delay_margin_and_ramps() {
    let (cfg, limit, period_ms) = setup(BASE_TRIPS);
    // Extra cycles = ⌈RTT / P⌉ − 1: a delay of (⌊limit / P⌋ + 2.5) periods is at least
    // ⌊limit / P⌋ + 2 extra cycles, beyond the limit whatever the guest adds.
    let cycles = (limit / period_ms).floor() + 2.5;
    let out = run(&cfg, (cycles * period_ms * 1e3) as u64);
    assert_eq!(
        out.reason,
        Some(SafeReason::Tripped(TripReason::DelayMargin)),
        "{:?}",
        out.trips
    );
    let t = out
        .trips
        .iter()
        .find(|t| t.reason == TripReason::DelayMargin)
        .expect("the delay_margin trip");
    assert_eq!(t.action.as_str(), "ramp", "{t:?}");
    assert!(t.value > limit && (t.limit - limit).abs() < 1e-9, "{t:?}");
    assert!(
        out.first_enabled.is_some_and(|k| k < ONSET),
        "force control began before the delay: {:?}",
        out.first_enabled
    );
    // Answer n is read in cycle n: the first late one at ONSET, the trip after the
    // persistence (20 cycles) of late answers, give or take a guest hiccup.
    let first = ONSET + (PERSISTENCE_MS / period_ms) as u64 - 1;
    assert!(
        (first..first + 100).contains(&t.cycle),
        "tripped at cycle {} (first possible {first}): {t:?}",
        t.cycle
    );
}

#[test]
fn a_rig_delay_within_the_share_does_not_trip() {
    let (cfg, limit, period_ms) = setup(BASE_WITHIN);
    // A delay one cycle short of the limit ((⌊limit / P⌋ − 1 + 0.2) periods, at least
    // 0.2): within the limit even when the guest's own round trip adds most of a period
    // for the whole persistence. (A delay of exactly the limit, ⌊limit / P⌋ + 0.2
    // periods, tripped once in the TCG guest, whose round trips then exceeded a period
    // for 20 cycles in a row; the boundary itself is the supervisor's unit test.)
    let cycles = ((limit / period_ms).floor() - 1.0).max(0.0) + 0.2;
    let out = run(&cfg, (cycles * period_ms * 1e3) as u64);
    assert_eq!(out.reason, Some(SafeReason::Completed), "{:?}", out.trips);
    assert!(
        out.trips
            .iter()
            .all(|t| t.reason != TripReason::DelayMargin),
        "{:?}",
        out.trips
    );
}
