//! `rt-runner rig-sim`: a separate process that behaves like the hydraulic rig on a CAN
//! interface, with fault injection.
//!
//! Every ActuatorCommand frame steps that axle's [`controller::ActuatorModel`] once (lag →
//! saturation → slew limit, from the config's `[actuator]` section or the CLI) and is
//! answered by one ActuatorFeedback frame. `Disabled`/`SafeRamp` commands ramp the force
//! to zero through the same model. A RigStatus heartbeat goes out every
//! `--status-period-ms`; if commands stop for `--watchdog-ms` the rig ramps down on its
//! own and reports `SafeState`.
//!
//! Fault injection counts answers per axle from 1 (answer n replies to the n-th command
//! of that axle; the runner reads answer n in its cycle n):
//!
//! | flag | effect on answer n |
//! | --- | --- |
//! | `--drop-every N` | not sent if n % N == 0 (lost on the bus: the alive counter still advances) |
//! | `--drop-burst S:L` | not sent for S ≤ n < S+L (counter advances) |
//! | `--corrupt-crc-every N` | CRC byte flipped if n % N == 0 |
//! | `--repeat-counter-every N` | sent with the previous answer's alive counter if n % N == 0 |
//! | `--stop-after N` | nothing sent for n > N (the heartbeat goes on) |
//! | `--fault-after N` | fault flag and RigStatus `Fault` from n > N |
//! | `--delay-us D` | every answer sent D µs after its command arrived |
//! | `--inject-from S` | the `--*-every` faults and `--delay-us` apply only from answer S on |

use std::io::Write as _;

use can_protocol::{Axle, CanFrame, CanIdMap, FrameKind, Node};
use controller::ActuatorLimits;

use crate::cmd::args::CanBusArgs;
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::rt::monotonic_now_ns;
use crate::transport::can::rig_core::{FaultPlan, RigBehaviour, RigCore, RigStats};
use crate::transport::can::{FrameIo, RawCanSocket, RecvEvent, SendError, ALL_ERRORS_MASK};

/// First line rig-sim prints on stdout once its socket listens.
pub const READY_PREFIX: &str = "rig-sim: ready";

/// `rt-runner rig-sim` options.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RigSimArgs {
    /// Config (the rig's `[actuator]` limits), interface and base id.
    #[command(flatten)]
    pub bus: CanBusArgs,
    /// Rig force limit, N (overrides `actuator.max_force_n`).
    #[arg(long)]
    pub max_force_n: Option<f64>,
    /// Rig slew limit, N/s (overrides `actuator.max_slew_n_per_s`; e.g. 400000 for a
    /// deliberately mis-configured rig).
    #[arg(long)]
    pub slew_n_per_s: Option<f64>,
    /// Rig bandwidth, Hz (overrides `actuator.bandwidth_hz`).
    #[arg(long)]
    pub bandwidth_hz: Option<f64>,
    /// Gaussian noise on the measured force, N (standard deviation).
    #[arg(long, default_value_t = 0.0)]
    pub noise_n: f64,
    /// Seed of the noise generator.
    #[arg(long, default_value_t = 1)]
    pub noise_seed: u64,
    /// Valve deadband: commands with |F| ≤ this are 0, larger ones are reduced by it, N.
    #[arg(long, default_value_t = 0.0)]
    pub deadband_n: f64,
    /// Send every answer this long after its command arrived, µs.
    #[arg(long, default_value_t = 0)]
    pub delay_us: u64,
    /// Drop every N-th answer (counter still advances: a frame lost on the bus).
    #[arg(long, value_name = "N")]
    pub drop_every: Option<u64>,
    /// Drop answers START..START+LEN (counter still advances).
    #[arg(long, value_name = "START:LEN", value_parser = parse_burst)]
    pub drop_burst: Option<(u64, u64)>,
    /// Flip the CRC of every N-th answer.
    #[arg(long, value_name = "N")]
    pub corrupt_crc_every: Option<u64>,
    /// Send every N-th answer with the previous answer's alive counter.
    #[arg(long, value_name = "N")]
    pub repeat_counter_every: Option<u64>,
    /// Stop answering after N answers per axle (the heartbeat continues).
    #[arg(long, value_name = "N")]
    pub stop_after: Option<u64>,
    /// The `--*-every` faults and `--delay-us` apply only from answer S on (default 1).
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub inject_from: u64,
    /// Report an actuator fault (feedback flag, RigStatus `Fault`) after N answers.
    #[arg(long, value_name = "N")]
    pub fault_after: Option<u64>,
    /// Exit after N commands per axle.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<u64>,
    /// Raw echo peer for the latency baseline: send every command frame back unchanged
    /// under the feedback ID of the same axle, no protocol, no model.
    #[arg(long)]
    pub echo: bool,
    /// RigStatus period, ms (0: no heartbeat).
    #[arg(long, default_value_t = 100)]
    pub status_period_ms: u64,
    /// Ramp down on the rig's own clock after this long without commands, ms (0: never).
    #[arg(long, default_value_t = 100)]
    pub watchdog_ms: u64,
    /// Run under SCHED_FIFO at this priority (1–99), so the emulator answers promptly.
    #[arg(long, value_name = "PRIO")]
    pub rt_priority: Option<i32>,
    /// Pin to this CPU (e.g. the runner's, so that a command and its answer need no
    /// cross-CPU wake-up).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// No summary on stderr at exit.
    #[arg(long)]
    pub quiet: bool,
}

fn parse_burst(s: &str) -> Result<(u64, u64), String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("`{s}`: expected START:LEN, e.g. 100:20"))?;
    let start = a
        .trim()
        .parse::<u64>()
        .map_err(|e| format!("`{s}`: START: {e}"))?;
    let len = b
        .trim()
        .parse::<u64>()
        .map_err(|e| format!("`{s}`: LEN: {e}"))?;
    if start == 0 || len == 0 {
        return Err(format!(
            "`{s}`: START and LEN must be at least 1 (answers count from 1)"
        ));
    }
    Ok((start, len))
}

/// Answers waiting for `--delay-us`, in arrival order (the delay is the same for all).
struct DelayQueue {
    buf: [(u64, CanFrame); 512],
    head: usize,
    len: usize,
}

impl DelayQueue {
    fn new() -> Self {
        Self {
            buf: [(0, CanFrame::default()); 512],
            head: 0,
            len: 0,
        }
    }

    fn push(&mut self, due_ns: u64, f: CanFrame) -> bool {
        if self.len == self.buf.len() {
            return false;
        }
        let i = (self.head + self.len) % self.buf.len();
        self.buf[i] = (due_ns, f);
        self.len += 1;
        true
    }

    fn next_due(&self) -> Option<u64> {
        (self.len > 0).then(|| self.buf[self.head].0)
    }

    fn pop_due(&mut self, now_ns: u64) -> Option<CanFrame> {
        let (due, f) = self.buf[self.head];
        if self.len == 0 || due > now_ns {
            return None;
        }
        self.head = (self.head + 1) % self.buf.len();
        self.len -= 1;
        Some(f)
    }
}

fn send_with_retry(sock: &mut RawCanSocket, f: &CanFrame, stats: &mut RigStats) {
    let until = monotonic_now_ns() + 200_000;
    loop {
        match sock.send(f) {
            Ok(()) => {
                stats.answers_tx += 1;
                return;
            }
            Err(SendError::QueueFull) if monotonic_now_ns() < until => std::hint::spin_loop(),
            Err(_) => {
                stats.tx_failed += 1;
                return;
            }
        }
    }
}

/// Resolved rig-sim setup.
#[derive(Debug, Clone)]
pub struct RigSetup {
    /// Interface.
    pub iface: String,
    /// ID map.
    pub ids: CanIdMap,
    /// Actuator limits of the emulated rig.
    pub limits: ActuatorLimits,
    /// Step per command, s.
    pub dt_s: f64,
    /// Noise, deadband, faults.
    pub behaviour: RigBehaviour,
}

/// Resolves config + CLI.
pub fn setup(args: &RigSimArgs) -> Result<RigSetup, String> {
    let cfg = args.bus.resolve().map_err(|e| e.msg)?;
    let ids = CanIdMap::new(cfg.can.base_id).map_err(|e| format!("--base-id: {e}"))?;
    let mut limits = cfg.actuator.limits();
    if let Some(v) = args.max_force_n {
        limits.max_force_n = v;
    }
    if let Some(v) = args.slew_n_per_s {
        limits.max_slew_n_per_s = v;
    }
    if let Some(v) = args.bandwidth_hz {
        limits.bandwidth_hz = v;
    }
    limits
        .validate()
        .map_err(|e| format!("rig {}: = {}: expected {}", e.field, e.value, e.expected))?;
    let non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !non_negative(args.noise_n) || !non_negative(args.deadband_n) {
        return Err("--noise-n and --deadband-n: expected finite values ≥ 0".into());
    }
    let faults = FaultPlan {
        drop_every: args.drop_every,
        drop_burst: args.drop_burst,
        corrupt_crc_every: args.corrupt_crc_every,
        repeat_counter_every: args.repeat_counter_every,
        stop_after: args.stop_after,
        fault_after: args.fault_after,
        inject_from: args.inject_from,
    };
    faults.validate()?;
    Ok(RigSetup {
        iface: cfg.can.iface.clone(),
        ids,
        limits,
        dt_s: cfg.dt_s(),
        behaviour: RigBehaviour {
            noise_n: args.noise_n,
            noise_seed: args.noise_seed,
            deadband_n: args.deadband_n,
            faults,
        },
    })
}

/// `rt-runner rig-sim`.
pub fn main(args: &RigSimArgs) -> CmdResult {
    let setup = setup(args).map_err(CmdError::refused)?;
    process::install_stop_handlers();
    if args.rt_priority.is_some() || args.cpu.is_some() {
        let req = crate::rt::RtRequest {
            policy: match args.rt_priority {
                Some(priority) => crate::rt::SchedPolicy::Fifo { priority },
                None => crate::rt::SchedPolicy::Other,
            },
            cpu_affinity: args.cpu.map(|c| vec![c]),
            require_rt: args.rt_priority.is_some(),
            ..crate::rt::RtRequest::default()
        };
        crate::rt::apply_rt(&req).map_err(|e| CmdError::refused(format!("scheduling: {e}")))?;
    }
    let stats = run(args, &setup).map_err(CmdError::fault)?;
    if !args.quiet {
        eprintln!(
            "rig-sim: done {}",
            serde_json::to_string(&stats).unwrap_or_default()
        );
    }
    Ok(Exit::Completed)
}

fn run(args: &RigSimArgs, s: &RigSetup) -> Result<RigStats, String> {
    let ids = s.ids;
    let cmd_ids = Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a)));
    let fb_ids = Axle::ALL.map(|a| ids.id(FrameKind::ActuatorFeedback(a)));
    let rx: Vec<u16> = if args.echo {
        cmd_ids.to_vec()
    } else {
        ids.rx_ids(Node::Rig).as_slice().to_vec()
    };
    let mut sock = RawCanSocket::open(&s.iface, &rx, ALL_ERRORS_MASK)?;
    let mut core = RigCore::new(ids, s.limits, s.dt_s, s.behaviour);
    let mut stats = RigStats::default();
    let mut echoed = [0u64; 2];
    let mut delayed = DelayQueue::new();
    let delay_ns = args.delay_us * 1000;
    let status_ns = args.status_period_ms * 1_000_000;
    let watchdog_ns = args.watchdog_ms * 1_000_000;
    let dt_ns = ((s.dt_s * 1e9) as u64).max(1);
    let start = monotonic_now_ns();
    let mut next_status = start;
    let mut last_cmd_ns = start;
    let mut next_idle_step = u64::MAX;
    let mut safe_state = false;
    {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(
            out,
            "{READY_PREFIX} iface={} base_id={:#05x} mode={} max_force_n={} slew_n_per_s={} bandwidth_hz={} dt_s={}",
            s.iface,
            ids.base_id(),
            if args.echo { "echo" } else { "rig" },
            s.limits.max_force_n,
            s.limits.max_slew_n_per_s,
            s.limits.bandwidth_hz,
            s.dt_s
        );
        let _ = out.flush();
    }
    let done = |core: &RigCore, echoed: &[u64; 2]| {
        args.max_frames.is_some_and(|m| {
            let got = if args.echo {
                *echoed
            } else {
                core.stats().commands_rx
            };
            got.iter().all(|&c| c >= m)
        })
    };
    while !process::stop_requested() {
        let now = monotonic_now_ns();
        while let Some(f) = delayed.pop_due(now) {
            send_with_retry(&mut sock, &f, &mut stats);
        }
        if done(&core, &echoed) && delayed.next_due().is_none() {
            break;
        }
        if !args.echo && status_ns > 0 && now >= next_status {
            let f = core.status_frame(((now - start) / 1_000_000) as u32, safe_state);
            // A heartbeat is not an answer: its failure is only counted.
            if sock.send(&f).is_err() {
                stats.tx_failed += 1;
            }
            next_status = now + status_ns;
        }
        if !args.echo && watchdog_ns > 0 && now.saturating_sub(last_cmd_ns) > watchdog_ns {
            if !safe_state {
                safe_state = true;
                stats.watchdog_trips += 1;
                next_idle_step = now;
            }
            while next_idle_step <= now {
                core.idle_step();
                next_idle_step += dt_ns;
            }
        }
        // Wake for the next due answer, heartbeat or watchdog step, and at least every
        // 20 ms to look at the stop flag.
        let mut wake = now + 20_000_000;
        if let Some(d) = delayed.next_due() {
            wake = wake.min(d);
        }
        if !args.echo && status_ns > 0 {
            wake = wake.min(next_status);
        }
        if safe_state {
            wake = wake.min(next_idle_step);
        } else if !args.echo && watchdog_ns > 0 {
            wake = wake.min(last_cmd_ns + watchdog_ns + 1);
        }
        match sock.recv_until(wake) {
            RecvEvent::Frame(f, t_ns) => {
                if args.echo {
                    if let Some(i) = cmd_ids.iter().position(|&id| id == f.id) {
                        echoed[i] += 1;
                        let back = CanFrame { id: fb_ids[i], ..f };
                        send_with_retry(&mut sock, &back, &mut stats);
                    }
                    continue;
                }
                let is_cmd = cmd_ids.contains(&f.id);
                if let Some((i, answer)) = core.on_frame(&f) {
                    let delayed_from = core.stats().commands_rx[i] >= args.inject_from;
                    if delay_ns == 0 || !delayed_from {
                        send_with_retry(&mut sock, &answer, &mut stats);
                    } else if !delayed.push(t_ns + delay_ns, answer) {
                        stats.tx_failed += 1;
                    }
                }
                if is_cmd {
                    last_cmd_ns = t_ns;
                    safe_state = false;
                }
            }
            RecvEvent::Error(_) => stats.error_frames += 1,
            RecvEvent::Unexpected | RecvEvent::Timeout => {}
            RecvEvent::Down(e) => {
                return Err(format!(
                    "CAN interface `{}` failed: {}",
                    s.iface,
                    std::io::Error::from_raw_os_error(e)
                ))
            }
        }
    }
    let c = core.stats();
    stats.commands_rx = if args.echo { echoed } else { c.commands_rx };
    stats.commands_invalid = c.commands_invalid;
    stats.other_rx = c.other_rx;
    stats.dropped = c.dropped;
    stats.corrupted = c.corrupted;
    stats.repeated = c.repeated;
    stats.silent = c.silent;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn burst_arguments_parse_or_name_the_problem() {
        assert_eq!(parse_burst("100:20"), Ok((100, 20)));
        assert!(parse_burst("0:5").is_err() && parse_burst("7").is_err());
    }
}
