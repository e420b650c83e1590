//! vcan suite, identification: `rt_runner::identify` (the excitation, the drive through
//! the real `Bench` and supervisor, the H1 fit) over the CAN link against `rig-sim` with
//! a 30 Hz actuator behind a 2 ms transport, in lockstep (each cycle waits up to the
//! suite's answer budget, as `vcan_link` does), with every command frame on the bus
//! checked against the envelope. Built only with `--features vcan`, run in the qemu guest
//! by `.ci/vcan-suite.sh`.
#![cfg(feature = "vcan")]

mod vcan_common;

use std::time::Instant;

use can_protocol::CanIdMap;
use plant::ident::OrderChoice;
use rt_runner::bench::SafeReason;
use rt_runner::config::ProfileSpec;
use rt_runner::identify::{analyse, build_excitation, record_on, IdentifyPlan, Pacing, Signal};
use vcan_common::*;

/// This suite's base ID, clear of the other vcan suites' ranges (base..base + 0x72).
const BASE_ID: u16 = 0x780;

/// rig-sim's transport: every answer D µs after its command arrived.
const RIG_DELAY_US: u64 = 2000;

#[test]
fn identify_over_can_recovers_a_30_hz_rig_behind_a_2_ms_transport() {
    let mut cfg = config(BASE_ID);
    // As `rt-runner identify` runs it: the virtual car kept still.
    cfg.road.profile = ProfileSpec::Flat {};
    cfg.validate().expect("test config is valid");
    let delay = RIG_DELAY_US.to_string();
    let _rig = rig(&cfg, &["--bandwidth-hz", "30", "--delay-us", &delay]);
    let cap = Capture::start(&cfg.can.iface);
    // Short: 2–100 Hz at 2 Hz resolution, 4 averages, about 4000 cycles in all.
    let plan = IdentifyPlan {
        dt_s: cfg.dt_s(),
        max_force_n: cfg.actuator.max_force_n,
        max_slew_n_per_s: cfg.actuator.max_slew_n_per_s,
        signal: Signal::Chirp,
        amplitude_share: 0.1,
        f_lo_hz: 2.0,
        f_hi_hz: 100.0,
        segment_s: 0.5,
        averages: 4,
        order: OrderChoice::Auto,
        max_delay_s: 0.02,
    };
    plan.check().expect("plan in range");
    let exc = build_excitation(&plan);
    let link = rt_runner::transport::can::open(&cfg).unwrap_or_else(|e| panic!("{e}"));
    let pacing = Pacing::Lockstep {
        period_ns: cfg.run.period_us * 1000,
        budget_ns: budget_ns(),
    };
    let t0 = Instant::now();
    let rec = record_on(&cfg, &exc, link, pacing, |l| {
        Some(l.counters().summary_line())
    })
    .expect("bench builds");
    let wall_s = t0.elapsed().as_secs_f64();
    let frames = cap.finish();
    assert_eq!(
        rec.end,
        Some(SafeReason::Completed),
        "trips {:?}; {:?}",
        rec.trips,
        rec.link_summary
    );
    // Every command frame inside |F| ≤ 5 kN and |ΔF| ≤ slew · dt, ramped to zero, then
    // Disabled and never Force again; and the excitation really went out.
    let a = &cfg.actuator;
    let check = check_commands(
        &frames,
        &CanIdMap::new(BASE_ID).unwrap(),
        a.max_force_n,
        a.max_slew_n_per_s * cfg.dt_s(),
    );
    assert!(
        check.max_abs_n > 0.9 * exc.amplitude_n,
        "{check:?} vs {} N",
        exc.amplitude_n
    );
    // The transport was there: each cycle waited for its answer (≥ 2 ms a cycle).
    let per_cycle_s = wall_s / rec.cycles as f64;
    assert!(
        per_cycle_s >= RIG_DELAY_US as f64 * 1e-6,
        "{per_cycle_s} s per cycle"
    );
    let axles = analyse(&plan, &exc, &rec).expect("the record is analysed");
    for (i, ax) in axles.iter().enumerate() {
        assert!(exc.clipped_n(&rec, i) < 0.01, "{}: clipped", ax.axle);
        let f = ax
            .fit
            .as_ref()
            .unwrap_or_else(|e| panic!("{}: {e}", ax.axle));
        eprintln!(
            "{}: {f:?}, coherent {:?}; {} cycles in {wall_s:.1} s; {:?}",
            ax.axle, ax.coherent_band_hz, rec.cycles, rec.link_summary
        );
        assert_eq!(f.order, 1, "{}: {f:?}", ax.axle);
        assert!(
            (f.bandwidth_hz - 30.0).abs() <= 0.05 * 30.0,
            "{}: {f:?}",
            ax.axle
        );
        assert!((f.gain - 1.0).abs() <= 0.02, "{}: {f:?}", ax.axle);
        // Lockstep pairs each command with the answer to it, however late it comes (the
        // transport costs wall time, not samples): the sampled response holds the rig's
        // lag and the hold's half cycle, 0.5 ms, and no more.
        assert!((f.delay_s * 1e3 - 0.5).abs() <= 0.5, "{}: {f:?}", ax.axle);
    }
}
