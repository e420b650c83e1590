//! vcan suite, rig safety: the bench's lifecycle and interlocks against `rig-sim` with
//! each injected rig fault, the frames on the bus checked from a third socket. Every
//! case asserts: no Force frame before the bench is armed, |F| ≤ Fmax and |ΔF| ≤ slew·dt
//! on every frame, the trip reason, and when it tripped. Built only with
//! `--features vcan`, run in the qemu guest by `.ci/vcan-suite.sh`.
#![cfg(feature = "vcan")]

mod vcan_common;

use can_protocol::{ActuatorCommand as CommandMsg, ActuatorMode, Axle, CanIdMap, FrameKind};
use controller::TripAction;
use rt_runner::bench::{SafeReason, TripReason};
use rt_runner::config::BenchConfig;
use vcan_common::*;

/// Base IDs, one per test, clear of the other vcan suites' ranges.
mod base {
    pub const NEVER_READY: u16 = 0x540;
    pub const NO_HEARTBEAT: u16 = 0x5c0;
    pub const STROKE: u16 = 0x6c0;
    pub const STUCK: u16 = 0x740;
    pub const SCALE: u16 = 0x040;
    pub const PRESSURE: u16 = 0x0c0;
    pub const ESTOP: u16 = 0x140;
    pub const MODE_LIE: u16 = 0x1c0;
    pub const PRELOAD: u16 = 0x640;
}

/// Answer at which the faults start.
const ONSET: u64 = 300;

/// Runs `cfg` against rig-sim with `rig_args`; checks every command frame and returns
/// the outcome with the decoded command frames.
fn run_against(cfg: &BenchConfig, rig_args: &[&str]) -> (Outcome, Vec<CommandMsg>) {
    let _rig = rig(cfg, rig_args);
    let cap = Capture::start(&cfg.can.iface);
    let out = run_bench(cfg, 4000, |_| {});
    let frames = cap.finish();
    let ids = CanIdMap::new(cfg.can.base_id).unwrap();
    let a = &cfg.actuator;
    check_commands(
        &frames,
        &ids,
        a.max_force_n,
        a.max_slew_n_per_s * cfg.dt_s(),
    );
    let front = ids.id(FrameKind::ActuatorCommand(Axle::Front));
    let cmds = frames
        .iter()
        .filter(|f| f.id == front)
        .map(|f| CommandMsg::decode(&ids, f).unwrap().0)
        .collect();
    (out, cmds)
}

/// The first trip with `reason`, and that the run ended because of a trip.
fn trip_of(out: &Outcome, reason: TripReason) -> u64 {
    let t = out
        .trips
        .iter()
        .find(|t| t.reason == reason)
        .unwrap_or_else(|| panic!("no {reason:?} trip: {out:#?}"));
    assert!(out.reason.unwrap().is_fault(), "{out:#?}");
    t.cycle
}

fn never_forced(cmds: &[CommandMsg]) -> bool {
    cmds.iter().all(|c| c.mode == ActuatorMode::Disabled)
}

#[test]
fn a_rig_that_never_gets_ready_only_ever_sees_disabled_frames() {
    for (base_id, flag) in [
        (base::NEVER_READY, "--never-ready"),
        (base::NO_HEARTBEAT, "--no-heartbeat"),
    ] {
        let mut cfg = config(base_id);
        cfg.safety.connect_timeout_ms = 400;
        let (out, cmds) = run_against(&cfg, &[flag]);
        assert_eq!(
            out.reason,
            Some(SafeReason::Tripped(TripReason::RigNotReady)),
            "{flag}: {out:#?}"
        );
        assert!(
            never_forced(&cmds),
            "{flag}: a Force frame reached a rig that was never ready"
        );
        // The timeout counts cycles of the period: 400 ms at 1 kHz, plus the trip cycle
        // and the three Disabled cycles `run_bench` adds after Safe.
        assert!(out.cycles <= 405, "{flag}: {out:#?}");
    }
}

#[test]
fn enable_is_bumpless_from_a_preloaded_rig() {
    let cfg = config(base::PRELOAD);
    let (out, cmds) = run_against(&cfg, &["--preload-n", "800"]);
    assert_eq!(out.reason, Some(SafeReason::Completed), "{out:#?}");
    assert!(out.trips.is_empty(), "{out:#?}");
    let k = cmds
        .iter()
        .position(|c| c.mode == ActuatorMode::Force)
        .expect("force control reached");
    // The Disabled setpoints tracked the measured 800 N, and the first Force frame is it.
    assert!(
        (cmds[k].force_setpoint_n - 800.0).abs() <= 0.011,
        "first Force command {:?}, the Disabled one before it {:?}",
        cmds[k],
        cmds[k - 1]
    );
    // The enable ramp: every step within the enable slew until the setpoint meets the
    // controller's request (then the full envelope applies).
    let step = cfg.actuator.max_slew_n_per_s / 10.0 * cfg.dt_s();
    let ramp_steps = cmds[k..]
        .windows(2)
        .take_while(|w| (w[1].force_setpoint_n - w[0].force_setpoint_n).abs() <= step + 0.011)
        .count();
    assert!(ramp_steps >= 3, "no enable ramp seen after {:?}", cmds[k]);
}

#[test]
fn a_broken_specimen_trips_the_stroke_detector() {
    let mut cfg = config(base::STROKE);
    // The measured force collapses too; isolate the stroke detector.
    cfg.safety.following_error_action = TripAction::Indicate;
    cfg.safety.force_limit_action = TripAction::Indicate;
    let (out, _) = run_against(&cfg, &["--specimen-break-after", &ONSET.to_string()]);
    let k = trip_of(&out, TripReason::Stroke);
    assert!(
        k > ONSET,
        "stroke tripped at {k}, before the break at {ONSET}"
    );
    assert_eq!(out.reason, Some(SafeReason::Tripped(TripReason::Stroke)));
}

#[test]
fn a_stuck_or_scaled_force_trips_the_following_error() {
    let cfg = config(base::STUCK);
    let (out, _) = run_against(&cfg, &["--stuck-after", &ONSET.to_string()]);
    let k = trip_of(&out, TripReason::FollowingError);
    assert!(
        k > ONSET,
        "following error at {k}, before the fault at {ONSET}"
    );

    let cfg = config(base::SCALE);
    let (out, _) = run_against(&cfg, &["--force-scale", "0.5"]);
    trip_of(&out, TripReason::FollowingError);
}

#[test]
fn low_pressure_trips_within_its_persistence() {
    let cfg = config(base::PRESSURE);
    let (out, _) = run_against(&cfg, &["--pressure-low-after", &ONSET.to_string()]);
    let k = trip_of(&out, TripReason::Pressure);
    let p = (cfg.safety.pressure_ms * 1e-3 / cfg.dt_s()).ceil() as u64;
    assert!(
        (ONSET..=ONSET + p + 2).contains(&k),
        "pressure tripped at {k}, onset {ONSET}, persistence {p}"
    );
}

#[test]
fn the_estop_ends_force_control_at_once_and_never_re_enables() {
    let cfg = config(base::ESTOP);
    let (out, cmds) = run_against(
        &cfg,
        &[
            "--estop-after",
            &ONSET.to_string(),
            "--estop-clear-after",
            &(ONSET + 100).to_string(),
        ],
    );
    // The rig drops out at once on its e-stop (Disabled feedback), which the rig-state
    // detector sees on the first such answer (persistence 0, action disable); the e-stop
    // bit itself travels in the 10 Hz heartbeat and may come later. Either trip ends
    // force control for good.
    assert_eq!(cfg.safety.rig_state_ms, 0.0, "the shipped default");
    assert_eq!(cfg.safety.rig_state_action, TripAction::Disable);
    let first = out
        .trips
        .first()
        .unwrap_or_else(|| panic!("no trip: {out:#?}"));
    assert!(
        matches!(first.reason, TripReason::Estop | TripReason::RigState),
        "{out:#?}"
    );
    let k = first.cycle;
    // Answer ONSET is the first Disabled one; it answers command ONSET and is read in
    // cycle ONSET + 1 (one more cycle of slack for a late frame under TCG).
    assert!((ONSET..=ONSET + 2).contains(&k), "tripped at {k}: {out:#?}");
    // From the trip on, no Force frame at all: not a ramp, not after the e-stop cleared
    // at answer 400.
    let after = &cmds[k as usize..];
    assert!(!after.is_empty());
    if let Some(i) = after.iter().position(|c| c.mode != ActuatorMode::Disabled) {
        panic!(
            "a {:?} frame at command {} after the trip at {k}",
            after[i].mode,
            k as usize + i
        );
    }
    assert!(out.reason.unwrap().is_fault());
}

#[test]
fn a_rig_that_reports_disabled_while_it_moves_trips() {
    let cfg = config(base::MODE_LIE);
    let (out, _) = run_against(&cfg, &["--mode-lie"]);
    trip_of(&out, TripReason::RigState);
}
