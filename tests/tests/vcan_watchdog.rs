//! vcan suite, the rig's own watchdog: rig-sim as a separate process must latch its safe
//! state when the runner is SIGKILLed mid-force, or sends nothing but corrupted commands,
//! and must refuse `Force` until the re-arm sequence. `rt-runner watchdog-verify` must
//! PASS against it and FAIL against a rig whose watchdog any frame feeds. Needs a vcan
//! interface: built only with `--features vcan`, run in the qemu guest by
//! `.ci/vcan-suite.sh`.
#![cfg(feature = "vcan")]

mod vcan_common;

use std::time::Duration;

use can_protocol::{ActuatorMode, Axle, CanIdMap, FrameKind, Node, NodeState, NodeStatus};
use rt_runner::cmd::watchdog_verify::RigDriver;
use rt_runner::rt::{monotonic_now_ns, sleep_until_ns};
use rt_runner::transport::can::{RawCanSocket, ALL_ERRORS_MASK};
use vcan_common::*;

/// Base IDs, one per test.
mod base {
    pub const KILL: u16 = 0x080;
    pub const KILL_ECHO: u16 = 0x100;
    pub const BAD_CRC: u16 = 0x180;
    pub const VERIFY_OK: u16 = 0x200;
    pub const VERIFY_BROKEN: u16 = 0x280;
}

/// The rig's heartbeat in these tests, ms.
const STATUS_MS: u64 = 20;
/// rig-sim's default re-arm sequence.
const REARM: usize = 10;

const MS: u64 = 1_000_000;

/// The rig's watchdog in these tests, ms. The guest gets more: the host deschedules
/// qemu for tens of ms at times, and a test's own command stream must never starve the
/// watchdog before the fault (answers may take up to [`budget_ns`] there).
fn watchdog_ms() -> u64 {
    if guest() {
        250
    } else {
        100
    }
}

/// Scheduling slack on top of watchdog + one status period: the rig's wake-ups and the
/// capture thread's reads are late by up to tens of ms in the emulated guest.
fn slack_ms() -> u64 {
    if guest() {
        100
    } else {
        30
    }
}

fn rig_args() -> Vec<String> {
    vec![
        "--watchdog-ms".into(),
        watchdog_ms().to_string(),
        "--status-period-ms".into(),
        STATUS_MS.to_string(),
    ]
}

fn start_rig(
    base_id: u16,
) -> (
    rt_runner::config::BenchConfig,
    rt_runner::cmd::child::RigProcess,
) {
    let cfg = config(base_id);
    let args = rig_args();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let r = rig(&cfg, &args);
    (cfg, r)
}

fn driver(cfg: &rt_runner::config::BenchConfig) -> RigDriver<RawCanSocket> {
    let ids = CanIdMap::new(cfg.can.base_id).unwrap();
    let sock = RawCanSocket::open(
        &cfg.can.iface,
        ids.rx_ids(Node::Runner).as_slice(),
        ALL_ERRORS_MASK,
    )
    .unwrap();
    RigDriver::new(sock, ids, budget_ns())
}

/// One exchange per ms; the answers of both axles (panics if an axle stays silent).
fn exchange(
    d: &mut RigDriver<RawCanSocket>,
    mode: ActuatorMode,
    f: f64,
) -> [can_protocol::ActuatorFeedback; 2] {
    let fb = d.exchange(mode, [f; 2]).unwrap();
    sleep_until_ns(monotonic_now_ns() + MS);
    fb.map(|m| m.unwrap_or_else(|| panic!("no answer to a valid {mode} command")))
}

fn refused(fb: &[can_protocol::ActuatorFeedback; 2]) -> bool {
    fb.iter().all(|m| {
        m.mode == ActuatorMode::Disabled && !m.flags.enabled && m.measured_force_n.abs() < 0.5
    })
}

/// The newest RigStatus state within `wait`, from the driver's socket.
fn rig_state(d: &mut RigDriver<RawCanSocket>, wait: Duration) -> Option<NodeState> {
    let deadline = monotonic_now_ns() + wait.as_nanos() as u64;
    d.wait_status(deadline, |_| true)
        .unwrap()
        .map(|(s, _)| s.state)
}

/// The rig is latched: Force is refused until `REARM` consecutive valid Disabled
/// commands on each axle; then Force is followed again and RigStatus says Running.
fn assert_latched_until_rearmed(d: &mut RigDriver<RawCanSocket>) {
    // The first command of a new sender may be dropped while the rig's alive-counter
    // check resynchronises to it; after that every valid command is answered.
    let _ = d.exchange(ActuatorMode::Force, [100.0; 2]).unwrap();
    // SafeState may be reported while the rig still ramps down on its own: Force is
    // refused throughout (never enabled), and the force reaches zero.
    let t0 = monotonic_now_ns();
    loop {
        let fb = exchange(d, ActuatorMode::Force, 100.0);
        assert!(
            fb.iter()
                .all(|m| m.mode != ActuatorMode::Force && !m.flags.enabled),
            "Force after the trip was followed: {fb:?}"
        );
        if refused(&fb) {
            break;
        }
        assert!(
            monotonic_now_ns() < t0 + 500 * MS,
            "the latched rig never reached zero force: {fb:?}"
        );
    }
    for k in 0..30 {
        let fb = exchange(d, ActuatorMode::Force, 100.0);
        assert!(
            refused(&fb),
            "Force {k} after the trip was followed: {fb:?}"
        );
    }
    assert_eq!(
        rig_state(d, Duration::from_secs(1)),
        Some(NodeState::SafeState)
    );
    // One short of the sequence, then Force: it starts over.
    for _ in 0..REARM - 2 {
        exchange(d, ActuatorMode::Disabled, 0.0);
    }
    assert!(refused(&exchange(d, ActuatorMode::Force, 100.0)));
    for _ in 0..REARM - 1 {
        exchange(d, ActuatorMode::Disabled, 0.0);
    }
    assert!(refused(&exchange(d, ActuatorMode::Force, 100.0)));
    // The full sequence re-arms.
    for _ in 0..REARM {
        exchange(d, ActuatorMode::Disabled, 0.0);
    }
    let mut fb = exchange(d, ActuatorMode::Force, 100.0);
    for _ in 0..20 {
        fb = exchange(d, ActuatorMode::Force, 100.0);
    }
    assert!(
        fb.iter().all(|m| m.mode == ActuatorMode::Force
            && m.flags.enabled
            && (m.measured_force_n - 100.0).abs() < 1.0),
        "after the re-arm sequence Force is followed again: {fb:?}"
    );
    // The next heartbeat (within a status period) says Running.
    assert_eq!(
        rig_state(d, Duration::from_millis(STATUS_MS + slack_ms())),
        Some(NodeState::Running)
    );
    for _ in 0..3 {
        exchange(d, ActuatorMode::Disabled, 0.0);
    }
}

#[test]
fn rig_latches_its_safe_state_when_the_runner_is_killed_mid_force() {
    let (cfg, _rig) = start_rig(base::KILL);
    let ids = CanIdMap::new(cfg.can.base_id).unwrap();
    let cmd_ids = Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a)));
    let status_id = ids.id(FrameKind::Status(Node::Rig));
    let cap = Capture::start(&cfg.can.iface);
    // A real runner-side process: `rt-runner latency` drives the rig through
    // CanActuators (±1 kN at 5 Hz, Force mode) until it is killed.
    let (b, e) = (
        format!("{:#x}", base::KILL),
        format!("{:#x}", base::KILL_ECHO),
    );
    let mut runner = CliChild::spawn(&[
        "latency",
        "--iface",
        &cfg.can.iface,
        "--base-id",
        &b,
        "--echo-base-id",
        &e,
        "--frames",
        "10000000",
        "--ratio-informational",
    ]);
    // Kill it mid-force: after 300 commands, while it commands more than 300 N.
    let t0 = std::time::Instant::now();
    loop {
        let (n, last_n) = cap.with_frames(|fr| {
            let n = fr.iter().filter(|(f, _)| cmd_ids.contains(&f.id)).count();
            let last = fr
                .iter()
                .rev()
                .find(|(f, _)| cmd_ids.contains(&f.id))
                .map(|(f, _)| can_protocol::ActuatorCommand::decode(&ids, f).unwrap().0);
            (n, last.map_or(0.0, |c| c.force_setpoint_n.abs()))
        });
        if n >= 600 && last_n > 300.0 {
            break;
        }
        assert!(
            !runner.has_exited(),
            "latency exited early: {}",
            runner.wait(Duration::from_secs(1)).stderr
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "latency never commanded 300 N"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    runner.kill();
    let killed = runner.wait(Duration::from_secs(10));
    assert_eq!(killed.code, None, "killed by SIGKILL");
    let bound_ms = watchdog_ms() + STATUS_MS + slack_ms();
    std::thread::sleep(Duration::from_millis(bound_ms + 200));

    let frames = cap.finish_timed();
    let (last_cmd, t_last) = frames
        .iter()
        .rev()
        .find(|(f, _)| cmd_ids.contains(&f.id))
        .map(|(f, t)| {
            (
                can_protocol::ActuatorCommand::decode(&ids, f).unwrap().0,
                *t,
            )
        })
        .unwrap();
    assert_eq!(last_cmd.mode, ActuatorMode::Force, "killed mid-force");
    assert!(last_cmd.force_setpoint_n.abs() > 100.0, "{last_cmd:?}");
    let status = |before: bool| {
        frames
            .iter()
            .filter(|(f, t)| f.id == status_id && (*t <= t_last) == before)
            .map(|(f, t)| (NodeStatus::decode(&ids, f).unwrap().0, *t))
            .collect::<Vec<_>>()
    };
    let before = status(true);
    assert_eq!(
        before.last().map(|(s, _)| s.state),
        Some(NodeState::Running),
        "the rig ran before the kill"
    );
    let (s, t_safe) = status(false)
        .into_iter()
        .find(|(s, _)| s.state == NodeState::SafeState)
        .expect("RigStatus never reported SafeState after the kill");
    assert!(!s.estop);
    let took_ms = (t_safe - t_last) as f64 * 1e-6;
    eprintln!(
        "runner SIGKILLed at {:.0} N: RigStatus SafeState {took_ms:.1} ms after the last command \
         (watchdog {} ms + status period {STATUS_MS} ms)",
        last_cmd.force_setpoint_n,
        watchdog_ms()
    );
    assert!(
        took_ms <= bound_ms as f64,
        "SafeState {took_ms:.1} ms after the last command, limit {bound_ms} ms"
    );
    // It stays latched: the next runner must re-arm it.
    let mut d = driver(&cfg);
    assert_latched_until_rearmed(&mut d);
}

#[test]
fn bad_crc_commands_do_not_feed_the_rig_watchdog() {
    let (cfg, _rig) = start_rig(base::BAD_CRC);
    let mut d = driver(&cfg);
    // Ramp to 500 N inside the envelope (200 N per command) and hold it.
    let _ = d.exchange(ActuatorMode::Force, [0.0; 2]).unwrap();
    for f in [200.0, 400.0] {
        exchange(&mut d, ActuatorMode::Force, f);
    }
    let t_hold = monotonic_now_ns();
    let mut fb = exchange(&mut d, ActuatorMode::Force, 500.0);
    while monotonic_now_ns() < t_hold + 300 * MS {
        fb = exchange(&mut d, ActuatorMode::Force, 500.0);
    }
    assert!(
        fb.iter()
            .all(|m| m.flags.enabled && (m.measured_force_n - 500.0).abs() < 1.0),
        "{fb:?}"
    );
    assert_eq!(
        d.last_status.map(|(s, _)| s.state),
        Some(NodeState::Running)
    );
    // Now only corrupted commands, one pair per ms.
    let t_last = d.last_valid_tx_ns;
    let deadline = t_last + 2_000 * MS;
    let mut safe = None;
    while safe.is_none() && monotonic_now_ns() < deadline {
        d.send_bad_crc([500.0; 2]).unwrap();
        safe = d
            .wait_status(monotonic_now_ns() + MS, |s| s.state == NodeState::SafeState)
            .unwrap();
    }
    let (_, t_safe) = safe.expect("bad-CRC commands kept the rig out of its safe state");
    assert_eq!(
        d.unexpected_answers, 0,
        "the rig answered corrupted commands"
    );
    let took_ms = (t_safe - t_last) as f64 * 1e-6;
    let bound_ms = watchdog_ms() + STATUS_MS + slack_ms();
    eprintln!("bad CRC only: RigStatus SafeState {took_ms:.1} ms after the last valid command");
    let wd = watchdog_ms();
    assert!(
        took_ms >= wd as f64 && took_ms <= bound_ms as f64,
        "SafeState {took_ms:.1} ms after the last valid command, expected {wd}..={bound_ms} ms"
    );
    assert_latched_until_rearmed(&mut d);
}

fn watchdog_verify(base_id: u16, rig_arg: Option<&str>, name: &str) -> (CliOutput, String) {
    let margin = if guest() { "150" } else { "50" };
    // The spawned rig's ready line tells watchdog-verify its watchdog and status period.
    let mut args = vec![
        "--margin-ms".to_string(),
        margin.into(),
        format!("--rig-arg=--watchdog-ms={}", watchdog_ms()),
    ];
    args.extend(rig_arg.map(|a| format!("--rig-arg={a}")));
    verify_tool("watchdog-verify", base_id, &args, name)
}

/// The verdict line of criterion `name` in `case` (`PASS`/`FAIL`).
fn verdict<'a>(stdout: &'a str, name: &str, case: &str) -> &'a str {
    stdout
        .lines()
        .map(str::split_whitespace)
        .filter_map(|mut w| Some((w.next()?, w.next()?, w.next()?)))
        .find(|&(_, n, c)| n == name && c == case)
        .map(|(v, _, _)| v)
        .unwrap_or_else(|| panic!("no {name} {case} line in:\n{stdout}"))
}

#[test]
fn watchdog_verify_passes_against_rig_sim() {
    let (o, xml) = watchdog_verify(base::VERIFY_OK, None, "nominal");
    assert_eq!(
        o.code,
        Some(0),
        "stdout:\n{}\nstderr:\n{}",
        o.stdout,
        o.stderr
    );
    assert!(xml.contains(r#"tests="8" failures="0""#), "{xml}");
    for case in ["silent", "bad-crc"] {
        for name in ["armed", "safe_state_time", "zero_force_time", "latched"] {
            assert_eq!(verdict(&o.stdout, name, case), "PASS");
            assert!(xml.contains(&format!(
                r#"classname="watchdog-verify.{}.{case}" name="{name}""#,
                iface()
            )));
        }
    }
}

#[test]
fn watchdog_verify_fails_against_a_rig_fed_by_any_frame() {
    let (o, xml) = watchdog_verify(
        base::VERIFY_BROKEN,
        Some("--watchdog-feeds-on-any-frame"),
        "any-frame",
    );
    assert_eq!(
        o.code,
        Some(1),
        "stdout:\n{}\nstderr:\n{}",
        o.stdout,
        o.stderr
    );
    assert!(!xml.contains(r#"failures="0""#), "{xml}");
    // Silence still trips it, but nothing is latched; corrupted frames keep it running.
    assert_eq!(verdict(&o.stdout, "safe_state_time", "silent"), "PASS");
    assert_eq!(verdict(&o.stdout, "latched", "silent"), "FAIL");
    assert_eq!(verdict(&o.stdout, "safe_state_time", "bad-crc"), "FAIL");
    assert_eq!(verdict(&o.stdout, "latched", "bad-crc"), "FAIL");
}
