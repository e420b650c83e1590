//! `rt-runner ecu-sim`: a separate process that behaves like a suspension controller
//! ECU on a CAN interface, for `run.controller = "can"`.
//!
//! It runs the config's control law (`[controller]`: the skyhook-PID, its mode, error
//! signal and gains, at `run.period_us`) on the CAN sensor frames alone, as a real ECU
//! would, and answers each cycle's set (`SensorFeedbackFront`, `…Rear`, `…Body`) with one
//! `ControllerRequest` per axle. The rules and the fault injection live in
//! [`crate::transport::can::ecu_core`]; this file is the socket loop. Answers count
//! from 1:
//!
//! | flag | effect on answer n |
//! | --- | --- |
//! | `--silent-after N` | nothing sent for n > N |
//! | `--late-us U` | every answer sent U µs after the body frame (from `--inject-from`) |
//! | `--bad-crc-after N` | CRC byte flipped for n > N |
//! | `--stuck-counter-after N` | alive counter frozen for n > N |
//! | `--request-n F` | request F N on both axles (from `--inject-from`), e.g. 50000: the runner must clip it |

use std::io::Write as _;

use can_protocol::{CanIdMap, Node};

use crate::cmd::args::{load_config, parse_id};
use crate::cmd::rig_sim::{DelayQueue, SimError};
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::rt::monotonic_now_ns;
use crate::transport::can::ecu_core::{EcuCore, EcuFaults, EcuStats};
use crate::transport::can::{FrameIo, RawCanSocket, RecvEvent, SendError, ALL_ERRORS_MASK};

/// First line ecu-sim prints on stdout once its socket listens.
pub const READY_PREFIX: &str = "ecu-sim: ready";

/// `rt-runner ecu-sim` options.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct EcuSimArgs {
    /// Bench config: `[controller]`, `run.period_us`, `[can]` (default: the built-in
    /// paper config).
    pub config: Option<std::path::PathBuf>,
    /// CAN interface (overrides `can.controller_iface` / `can.iface`).
    #[arg(long)]
    pub iface: Option<String>,
    /// Base CAN id of the controller bus, e.g. 0x100 (overrides `can.controller_base_id`
    /// / `can.base_id`).
    #[arg(long, value_parser = parse_id)]
    pub base_id: Option<u16>,
    /// Stop answering after N answers.
    #[arg(long, value_name = "N")]
    pub silent_after: Option<u64>,
    /// Send every answer U µs after the sensor set that asked for it (from
    /// `--inject-from`).
    #[arg(long, value_name = "U", default_value_t = 0)]
    pub late_us: u64,
    /// Flip the CRC of every answer after answer N.
    #[arg(long, value_name = "N")]
    pub bad_crc_after: Option<u64>,
    /// Freeze the alive counter after answer N.
    #[arg(long, value_name = "N")]
    pub stuck_counter_after: Option<u64>,
    /// Request this force on both axles (from `--inject-from`), N: an out-of-range
    /// request such as 50000 must be clipped by the runner's envelope.
    #[arg(long, value_name = "F", allow_hyphen_values = true)]
    pub request_n: Option<f64>,
    /// `--late-us` and `--request-n` apply from answer S on.
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub inject_from: u64,
    /// Exit after N answered sensor sets.
    #[arg(long, value_name = "N")]
    pub max_sets: Option<u64>,
    /// Run under SCHED_FIFO at this priority (1–99).
    #[arg(long, value_name = "PRIO")]
    pub rt_priority: Option<i32>,
    /// Pin to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// No summary on stderr at exit.
    #[arg(long)]
    pub quiet: bool,
}

/// Resolved ecu-sim setup.
#[derive(Debug, Clone)]
pub struct EcuSetup {
    /// Interface.
    pub iface: String,
    /// ID map of the controller bus.
    pub ids: CanIdMap,
    /// The ECU (law and faults).
    pub core: EcuCore,
}

/// Resolves config + CLI. Every error is a refusal (exit 2), except a stop signal while
/// the config is read (exit 128 + N, 130 for SIGINT), which keeps its own exit code.
pub fn setup(args: &EcuSimArgs) -> Result<EcuSetup, CmdError> {
    let mut cfg = load_config(args.config.as_deref())?;
    if let Some(i) = &args.iface {
        cfg.can.controller_iface = Some(i.clone());
    }
    if let Some(b) = args.base_id {
        cfg.can.controller_base_id = Some(b);
    }
    cfg.validate_can()
        .map_err(|e| CmdError::refused(format!("{e} (with --iface/--base-id applied)")))?;
    let ids = CanIdMap::new(cfg.can.controller_base_id())
        .map_err(|e| CmdError::refused(format!("--base-id: {e}")))?;
    let law = cfg
        .model_setup()
        .map_err(|e| CmdError::refused(e.to_string()))?
        .skyhook();
    let faults = EcuFaults {
        silent_after: args.silent_after,
        bad_crc_after: args.bad_crc_after,
        stuck_counter_after: args.stuck_counter_after,
        request_n: args.request_n,
        late_ns: args.late_us.saturating_mul(1000),
        inject_from: args.inject_from,
    };
    faults.validate().map_err(|e| CmdError::refused(e.msg))?;
    Ok(EcuSetup {
        iface: cfg.can.controller_iface().to_string(),
        ids,
        core: EcuCore::new(ids, law, faults),
    })
}

/// `rt-runner ecu-sim`.
pub fn main(args: &EcuSimArgs) -> CmdResult {
    let setup = setup(args)?;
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
    let stats = run(args, setup).map_err(|e| CmdError::fault(e.to_string()))?;
    if !args.quiet {
        crate::process::stderr_line(format_args!(
            "ecu-sim: done {}",
            serde_json::to_string(&stats).unwrap_or_default()
        ));
    }
    Ok(Exit::Completed)
}

/// Sends one request frame, retrying a full queue for up to 200 µs; false if it failed.
fn send(sock: &mut RawCanSocket, f: &can_protocol::CanFrame) -> bool {
    let until = monotonic_now_ns() + 200_000;
    loop {
        match sock.send(f) {
            Ok(()) => return true,
            Err(SendError::QueueFull) if monotonic_now_ns() < until => std::hint::spin_loop(),
            Err(_) => return false,
        }
    }
}

fn run(args: &EcuSimArgs, s: EcuSetup) -> Result<EcuStats, SimError> {
    let rx = s.ids.rx_ids_from(Node::Ecu, Node::Runner);
    let mut sock = RawCanSocket::open(&s.iface, rx.as_slice(), ALL_ERRORS_MASK)?;
    let mut core = s.core;
    let faults = *core.faults();
    let mut delayed = DelayQueue::new();
    let mut tx_failed = 0u64;
    {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(
            out,
            "{READY_PREFIX} iface={} base_id={:#05x} silent_after={:?} late_us={} bad_crc_after={:?} \
             stuck_counter_after={:?} request_n={:?} inject_from={}",
            s.iface,
            s.ids.base_id(),
            faults.silent_after,
            args.late_us,
            faults.bad_crc_after,
            faults.stuck_counter_after,
            faults.request_n,
            faults.inject_from,
        );
        let _ = out.flush();
    }
    let mut wake = monotonic_now_ns();
    while !process::stop_requested() {
        match sock.recv_until(wake) {
            RecvEvent::Frame(f, t_ns) => {
                if let Some((n, answers)) = core.on_frame(&f) {
                    for a in answers {
                        if faults.late_for(n) {
                            if !delayed.push(t_ns + faults.late_ns, a) {
                                tx_failed += 1;
                            }
                        } else if !send(&mut sock, &a) {
                            tx_failed += 1;
                        }
                    }
                }
            }
            RecvEvent::Error(_) | RecvEvent::Unexpected | RecvEvent::Timeout => {}
            RecvEvent::Down(e) => {
                return Err(SimError::Down {
                    iface: s.iface,
                    source: std::io::Error::from_raw_os_error(e),
                })
            }
        }
        let now = monotonic_now_ns();
        while let Some(f) = delayed.pop_due(now) {
            if !send(&mut sock, &f) {
                tx_failed += 1;
            }
        }
        if args.max_sets.is_some_and(|m| core.stats().sets >= m) && delayed.next_due().is_none() {
            break;
        }
        // Wake for the next late answer, and at least every 20 ms for the stop flag.
        wake = now + 20_000_000;
        if let Some(d) = delayed.next_due() {
            wake = wake.min(d);
        }
    }
    let mut stats = *core.stats();
    stats.requests_tx = stats.requests_tx.saturating_sub(tx_failed);
    Ok(stats)
}
