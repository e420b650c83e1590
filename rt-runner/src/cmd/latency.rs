//! `rt-runner latency`: command → rig → feedback round trip over CAN, next to a raw
//! baseline measured in the same run.
//!
//! The protocol path is the real one: [`CanActuators::write_command`] (encode, E2E,
//! envelope guard, two frames) → rig-sim (decode, E2E check, actuator model, encode) →
//! [`CanActuators::read_feedback`] (E2E checker + state machine, decode). The baseline
//! sends the same two frames' bytes through a plain socket to a raw echo peer
//! (`rig-sim --echo` on its own base ID, or an echo thread) and waits for both to come
//! back: the same kernel path and process hops, without protocol work. The two are
//! interleaved frame by frame, alternating which goes first, so host noise hits both
//! alike. The figure of merit is the p99 ratio protocol / raw (target ≤ 1.3).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use can_protocol::{Axle, CanFrame, CanIdMap, FrameKind};
use controller::{ActuatorCommand, CommandEnvelope};
use hdrhistogram::Histogram;
use serde_json::json;

use crate::cmd::args::{parse_id, spawn_self_rig, CanTargetArgs};
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::rt::monotonic_now_ns;
use crate::rt::sleep_until_ns;
use crate::transport::can::{
    CanActuators, CanCounters, FrameIo, RawCanSocket, RecvEvent, SocketError,
};
use crate::transport::{ActuatorLink, LinkFault};

/// The probe force of the protocol path, as a fraction of `actuator.max_force_n`.
const PROBE_FRACTION: f64 = 0.2;
/// The probe's frequency, Hz.
const PROBE_HZ: f64 = 5.0;

/// `rt-runner latency` options.
#[derive(Debug, Clone, clap::Args)]
pub struct LatencyArgs {
    /// The rig: config, interface, base id, `--spawn-rig` (which here also starts a
    /// `rig-sim --echo` peer; without it a rig must answer on `can.base_id` and the echo
    /// peer runs as a thread).
    #[command(flatten)]
    pub target: CanTargetArgs,
    /// Round trips per path.
    #[arg(long, default_value_t = 2000)]
    pub frames: u64,
    /// Pace the round trips at this period, µs (0: back to back).
    #[arg(long, default_value_t = 1000)]
    pub period_us: u64,
    /// Base ID the raw echo peer listens on (must not overlap the rig's IDs).
    #[arg(long, value_parser = parse_id, default_value = "0x300")]
    pub echo_base_id: u16,
    /// PASS threshold of the p99 ratio protocol / raw.
    #[arg(long, default_value_t = 1.3)]
    pub max_ratio: f64,
    /// Report the ratio verdict but exit 0 on a ratio FAIL (noisy hosts, the qemu guest).
    #[arg(long)]
    pub ratio_informational: bool,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Percentiles of one path, µs.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LatencyStats {
    /// Round trips measured.
    pub count: u64,
    /// Round trips that got no (valid) answer in time.
    pub lost: u64,
    /// Minimum, µs.
    pub min_us: f64,
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
    /// Mean, µs.
    pub mean_us: f64,
}

impl LatencyStats {
    fn from_hist(h: &Histogram<u64>, lost: u64) -> Self {
        let us = |ns: u64| ns as f64 / 1e3;
        if h.is_empty() {
            return Self {
                lost,
                ..Self::default()
            };
        }
        Self {
            count: h.len(),
            lost,
            min_us: us(h.min()),
            p50_us: us(h.value_at_quantile(0.5)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            max_us: us(h.max()),
            mean_us: h.mean() / 1e3,
        }
    }
}

/// A finished measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LatencyReport {
    /// Interface.
    pub iface: String,
    /// Round trips per path.
    pub frames: u64,
    /// Pacing period, µs.
    pub period_us: u64,
    /// Through the protocol and the rig emulator.
    pub protocol: LatencyStats,
    /// Raw echo baseline.
    pub raw: LatencyStats,
    /// protocol.p99 / raw.p99.
    pub ratio_p99: f64,
    /// protocol.p50 / raw.p50.
    pub ratio_p50: f64,
    /// PASS threshold.
    pub max_ratio: f64,
    /// ratio_p99 ≤ max_ratio.
    pub pass: bool,
    /// The verdict does not decide the exit code.
    pub informational: bool,
    /// Running in the qemu test guest (`VCAN_GUEST=1`).
    pub guest: bool,
    /// The CAN link's counters of the protocol path.
    pub can: CanCounters,
    /// Why the protocol round trips that failed did (no_new_data, invalid, …), counts.
    pub protocol_faults: [u64; 4],
}

impl LatencyReport {
    /// The table.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "latency over {}: {} round trips per path, period {} µs{}",
            self.iface,
            self.frames,
            self.period_us,
            if self.guest {
                " (qemu guest: timing is noisy)"
            } else {
                ""
            }
        );
        let _ = writeln!(
            s,
            "{:<14}{:>10}{:>10}{:>10}{:>10}{:>10}{:>8}   (µs)",
            "", "min", "p50", "p99", "p99.9", "max", "lost"
        );
        for (name, st) in [("protocol", &self.protocol), ("raw baseline", &self.raw)] {
            let _ = writeln!(
                s,
                "{name:<14}{:>10.1}{:>10.1}{:>10.1}{:>10.1}{:>10.1}{:>8}",
                st.min_us, st.p50_us, st.p99_us, st.p999_us, st.max_us, st.lost
            );
        }
        let verdict = match (self.pass, self.informational) {
            (true, _) => "PASS",
            (false, false) => "FAIL",
            (false, true) => "FAIL (informational)",
        };
        let _ = writeln!(
            s,
            "p99 ratio protocol/raw = {:.3} (p50 ratio {:.3}), limit {:.2}: {verdict}",
            self.ratio_p99, self.ratio_p50, self.max_ratio
        );
        s
    }
}

/// The raw echo peer as a thread: every frame on the command IDs of `ids` goes back
/// unchanged under the feedback ID.
pub fn spawn_echo_thread(
    iface: &str,
    ids: CanIdMap,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, SocketError> {
    let cmd = Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a)));
    let fb = Axle::ALL.map(|a| ids.id(FrameKind::ActuatorFeedback(a)));
    let mut sock = RawCanSocket::open(iface, &cmd, 0)?;
    Ok(std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            if let RecvEvent::Frame(f, _) = sock.recv_until(monotonic_now_ns() + 20_000_000) {
                if let Some(i) = cmd.iter().position(|&id| id == f.id) {
                    let _ = sock.send(&CanFrame { id: fb[i], ..f });
                }
            }
        }
    }))
}

/// One raw round trip: send both frames, wait for both echoes. Returns the time, ns.
fn raw_round_trip(
    sock: &mut RawCanSocket,
    out: &[CanFrame; 2],
    back_ids: [u16; 2],
    timeout_ns: u64,
) -> Option<u64> {
    // Anything left over from an earlier timed-out round trip is not this answer.
    while let RecvEvent::Frame(..) = sock.recv_until(0) {}
    let t0 = monotonic_now_ns();
    for f in out {
        sock.send(f).ok()?;
    }
    let deadline = t0 + timeout_ns;
    let mut got = [false; 2];
    while !(got[0] && got[1]) {
        match sock.recv_until(deadline) {
            RecvEvent::Frame(f, _) => {
                if let Some(i) = back_ids.iter().position(|&id| id == f.id) {
                    got[i] = true;
                }
            }
            RecvEvent::Timeout | RecvEvent::Down(_) => return None,
            _ => {}
        }
    }
    Some(monotonic_now_ns() - t0)
}

/// Raw results of [`measure`]: histograms in ns and loss counts.
pub struct Measured {
    /// Protocol round trips, ns.
    pub protocol: Histogram<u64>,
    /// Protocol round trips without a valid answer.
    pub protocol_lost: u64,
    /// Raw echo round trips, ns.
    pub raw: Histogram<u64>,
    /// Raw round trips without an echo.
    pub raw_lost: u64,
    /// Protocol failures by kind: no new data, invalid, peer lost, tx failed.
    pub protocol_faults: [u64; 4],
}

/// Why [`measure`] could not run.
#[derive(Debug, thiserror::Error)]
pub enum MeasureError {
    /// The `[actuator]` limits do not make a command envelope.
    #[error("actuator.{}: {}", .0.field, .0.expected)]
    Envelope(controller::LimitError),
    /// A stop signal ended the measurement.
    #[error("stopped by a signal")]
    Interrupted,
}

impl From<MeasureError> for CmdError {
    /// A stop signal is a stop (exit 128 + N, 130 for SIGINT), like every command's; a bad envelope is a
    /// fault (exit 1), as the peers had been started.
    fn from(e: MeasureError) -> Self {
        match e {
            MeasureError::Interrupted => CmdError::interrupted(e.to_string()),
            MeasureError::Envelope(_) => CmdError::fault(e.to_string()),
        }
    }
}

/// Runs the measurement on an open link and raw socket.
pub fn measure(
    link: &mut CanActuators,
    raw: &mut RawCanSocket,
    echo_ids: CanIdMap,
    limits: (f64, f64, f64),
    args: &LatencyArgs,
) -> Result<Measured, MeasureError> {
    let (max_force_n, slew_n_per_s, dt_s) = limits;
    let new_hist =
        || Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds");
    let (mut hp, mut hr) = (new_hist(), new_hist());
    let (mut lost_p, mut lost_r) = (0u64, 0u64);
    let mut faults = [0u64; 4];
    let mut env =
        CommandEnvelope::new(max_force_n, slew_n_per_s, dt_s).map_err(MeasureError::Envelope)?;
    let echo_cmd = Axle::ALL.map(|a| echo_ids.id(FrameKind::ActuatorCommand(a)));
    let echo_fb = Axle::ALL.map(|a| echo_ids.id(FrameKind::ActuatorFeedback(a)));
    let timeout_ns = args.target.timeout_ms * 1_000_000;
    let warmup = 50u64;
    let period_ns = args.period_us * 1000;
    let t_start = monotonic_now_ns();
    for k in 0..warmup + args.frames {
        if process::stop_requested() {
            return Err(MeasureError::Interrupted);
        }
        let measuring = k >= warmup;
        // PROBE_FRACTION of the force limit at PROBE_HZ: well inside the envelope, never zero.
        let req = PROBE_FRACTION
            * max_force_n
            * (2.0 * std::f64::consts::PI * PROBE_HZ * k as f64 * dt_s).sin()
            + 1.0;
        let (force_n, _) = env.apply([req, -req]);
        let cmd = ActuatorCommand {
            force_n,
            enabled: [true; 2],
        };
        let protocol = |link: &mut CanActuators| -> Result<u64, LinkFault> {
            let t0 = monotonic_now_ns();
            link.write_command(k, &cmd)?;
            link.read_feedback(k + 1, t0 + timeout_ns)?;
            Ok(monotonic_now_ns() - t0)
        };
        let mut run_protocol = |link: &mut CanActuators| match protocol(link) {
            Ok(ns) if measuring => {
                let _ = hp.record(ns.max(1));
            }
            Ok(_) => {}
            Err(f) if measuring => {
                lost_p += 1;
                faults[f as usize] += 1;
            }
            Err(_) => {}
        };
        let raw_out = |link: &CanActuators| {
            let f = link.last_command_frames();
            [
                CanFrame {
                    id: echo_cmd[0],
                    ..f[0]
                },
                CanFrame {
                    id: echo_cmd[1],
                    ..f[1]
                },
            ]
        };
        if k % 2 == 0 {
            run_protocol(link);
            let out = raw_out(link);
            match raw_round_trip(raw, &out, echo_fb, timeout_ns) {
                Some(ns) if measuring => {
                    let _ = hr.record(ns.max(1));
                }
                None if measuring => lost_r += 1,
                _ => {}
            }
        } else {
            // Same bytes as the previous protocol command: only the ordering changes.
            let out = raw_out(link);
            match raw_round_trip(raw, &out, echo_fb, timeout_ns) {
                Some(ns) if measuring => {
                    let _ = hr.record(ns.max(1));
                }
                None if measuring => lost_r += 1,
                _ => {}
            }
            run_protocol(link);
        }
        if period_ns > 0 {
            sleep_until_ns(t_start + (k + 1) * period_ns);
        }
    }
    // Leave the rig at zero (ramped inside the envelope), then disabled.
    let mut k = warmup + args.frames;
    while env.last_n() != [0.0; 2] {
        let (force_n, _) = env.apply([0.0; 2]);
        let cmd = ActuatorCommand {
            force_n,
            enabled: [true; 2],
        };
        let _ = link.write_command(k, &cmd);
        let _ = link.read_feedback(k + 1, monotonic_now_ns() + timeout_ns);
        k += 1;
    }
    let _ = link.write_command(k, &ActuatorCommand::default());
    Ok(Measured {
        protocol: hp,
        protocol_lost: lost_p,
        raw: hr,
        raw_lost: lost_r,
        protocol_faults: faults,
    })
}

pub(crate) fn run(args: &LatencyArgs) -> Result<LatencyReport, CmdError> {
    let cfg = args.target.resolve()?;
    if args.frames == 0 {
        return Err(CmdError::refused(
            "--frames 0: expected at least 1 round trip",
        ));
    }
    let ids = crate::transport::can::id_map(&cfg)?;
    let echo_ids = CanIdMap::new(args.echo_base_id)
        .map_err(|e| CmdError::refused(format!("--echo-base-id: {e}")))?;
    let overlap = ids
        .tx_ids(can_protocol::Node::Runner)
        .iter()
        .chain(ids.rx_ids(can_protocol::Node::Runner).iter())
        .any(|id| {
            echo_ids
                .rx_ids(can_protocol::Node::Runner)
                .iter()
                .chain(echo_ids.tx_ids(can_protocol::Node::Runner).iter())
                .any(|e| e == id)
        });
    if overlap {
        return Err(CmdError::refused(format!(
            "--echo-base-id {:#x} overlaps the IDs of can.base_id {:#x}",
            args.echo_base_id, cfg.can.base_id
        )));
    }
    // Before any child, thread or socket: the round trips are enabled Force frames.
    args.target.check_rig(
        "latency",
        &cfg,
        &format!(
            "sends enabled Force frames ({:.0} % of actuator.max_force_n at {} Hz)",
            PROBE_FRACTION * 100.0,
            PROBE_HZ
        ),
    )?;
    let iface = cfg.can.rig_iface().to_string();
    let fault = CmdError::fault;
    let mut children = Vec::new();
    let stop_echo = Arc::new(AtomicBool::new(false));
    let mut echo_thread = None;
    if let Some(rig) = args.target.spawn_rig(&cfg)? {
        children.push(rig);
        children.push(spawn_self_rig(&[
            "--iface".to_string(),
            iface.clone(),
            "--base-id".into(),
            format!("{:#x}", args.echo_base_id),
            "--echo".into(),
            "--quiet".into(),
        ])?);
    } else {
        echo_thread = Some(
            spawn_echo_thread(&iface, echo_ids, stop_echo.clone())
                .map_err(|e| fault(e.to_string()))?,
        );
    }
    let mut link = crate::transport::can::open(&cfg).map_err(|e| fault(e.to_string()))?;
    link.set_frame_capture(false);
    let echo_fb = Axle::ALL.map(|a| echo_ids.id(FrameKind::ActuatorFeedback(a)));
    let mut raw = RawCanSocket::open(&iface, &echo_fb, 0).map_err(|e| fault(e.to_string()))?;
    let a = &cfg.actuator;
    let result = measure(
        &mut link,
        &mut raw,
        echo_ids,
        (a.max_force_n, a.max_slew_n_per_s, cfg.dt_s()),
        args,
    );
    stop_echo.store(true, Ordering::Relaxed);
    if let Some(t) = echo_thread {
        let _ = t.join();
    }
    for mut c in children {
        c.stop();
    }
    let Measured {
        protocol: hp,
        protocol_lost: lost_p,
        raw: hr,
        raw_lost: lost_r,
        protocol_faults,
    } = result?;
    let protocol = LatencyStats::from_hist(&hp, lost_p);
    let raw_stats = LatencyStats::from_hist(&hr, lost_r);
    if protocol.count == 0 || raw_stats.count == 0 {
        return Err(fault(format!(
            "no answers on `{iface}` (protocol answered {}, raw echo answered {}): is a rig (rig-sim) running on base id {:#x}? \
             use --spawn-rig to start one",
            protocol.count, raw_stats.count, cfg.can.base_id
        )));
    }
    let ratio_p99 = protocol.p99_us / raw_stats.p99_us;
    let ratio_p50 = protocol.p50_us / raw_stats.p50_us;
    Ok(LatencyReport {
        iface,
        frames: args.frames,
        period_us: args.period_us,
        protocol,
        raw: raw_stats,
        ratio_p99,
        ratio_p50,
        max_ratio: args.max_ratio,
        pass: ratio_p99 <= args.max_ratio,
        informational: args.ratio_informational,
        guest: std::env::var_os("VCAN_GUEST").is_some(),
        can: *link.counters(),
        protocol_faults,
    })
}

/// `rt-runner latency`.
pub fn main(args: &LatencyArgs) -> CmdResult {
    let r = run(args)?;
    let text = if args.json {
        let mut v = serde_json::to_value(&r).unwrap_or_default();
        v["protocol_faults"] = json!({
            "no_new_data": r.protocol_faults[0],
            "invalid": r.protocol_faults[1],
            "peer_lost": r.protocol_faults[2],
            "tx_failed": r.protocol_faults[3],
        });
        format!("{v}\n")
    } else {
        r.to_text()
    };
    process::emit(
        &text,
        if r.pass || r.informational {
            Exit::Completed
        } else {
            Exit::Fault
        },
    )
}
