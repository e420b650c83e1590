//! The rig over SocketCAN: the transport ([`CanActuators`]), the rig emulator
//! (`rt-runner rig-sim`), the latency benchmark (`rt-runner latency`) and the rig
//! characterisation (`rt-runner slew-verify`). See `docs/can.md`.
//!
//! | file | what |
//! | --- | --- |
//! | `socket.rs` | raw CAN socket: exact `CAN_RAW_FILTER`, error frames, non-blocking receive against a deadline |
//! | `link.rs` | [`CanActuators`]: commands out, feedback in through E2E checker + state machine, counters, raw-frame ring |
//! | `loopback.rs` | an in-memory rig behind the same trait, for host tests |
//! | `rig_sim.rs` | the rig emulator process, with fault injection |
//! | `spawn.rs` | starting rig-sim as a child process and waiting until it listens |
//! | `latency.rs` | command → feedback round trip against a raw-socket echo baseline |
//! | `slew_verify.rs` | step / ramp / chirp characterisation with PASS/FAIL and JUnit output |

pub mod latency;
pub mod link;
pub mod loopback;
pub mod rig_sim;
pub mod slew_verify;
pub mod socket;
pub mod spawn;

use std::sync::atomic::{AtomicBool, Ordering};

use can_protocol::{CanIdMap, Node};

pub use link::{
    CanActuators, CanCounters, CanLinkConfig, E2eCounts, FrameRing, PeerLostCause,
    FRAME_RING_CAPACITY,
};
pub use socket::{ErrorFrame, FrameIo, RawCanSocket, RecvEvent, SendError, ALL_ERRORS_MASK};

use crate::config::BenchConfig;

/// The CAN ID map of a config, with an error naming `can.base_id`.
pub fn id_map(cfg: &BenchConfig) -> Result<CanIdMap, String> {
    CanIdMap::new(cfg.can.base_id).map_err(|e| format!("config error: `can.base_id`: {e}"))
}

/// Opens the rig link described by `cfg` (`[can] iface, base_id`, `[actuator]` limits as
/// the guard envelope, `run.period_us`). The socket receives exactly the frames the
/// runner expects (`rx_ids(Node::Runner)`) and every error frame.
pub fn open(cfg: &BenchConfig) -> Result<CanActuators, String> {
    let ids = id_map(cfg)?;
    let sock = RawCanSocket::open(
        &cfg.can.iface,
        ids.rx_ids(Node::Runner).as_slice(),
        ALL_ERRORS_MASK,
    )?;
    let a = &cfg.actuator;
    CanActuators::new(
        sock,
        CanLinkConfig::new(ids, a.max_force_n, a.max_slew_n_per_s, cfg.dt_s()),
    )
}

/// Set by SIGINT/SIGTERM in the CAN tools (rig-sim, latency, slew-verify).
static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop(_sig: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// Installs SIGINT/SIGTERM handlers that set [`stop_requested`].
pub fn install_stop_handlers() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_stop as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

/// True once SIGINT or SIGTERM arrived (after [`install_stop_handlers`]).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Parses a CAN ID or base ID given as `0x100` or `256`.
pub fn parse_id(s: &str) -> Result<u16, String> {
    let t = s.trim();
    let r = match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        Some(h) => u16::from_str_radix(h, 16),
        None => t.parse(),
    };
    r.map_err(|e| format!("`{s}`: expected a CAN id like 0x100: {e}"))
}

/// Loads `path` or, without one, the built-in paper configuration.
pub fn load_config(path: Option<&std::path::Path>) -> Result<BenchConfig, String> {
    match path {
        Some(p) => BenchConfig::load(p).map_err(|e| e.to_string()),
        None => Ok(BenchConfig::paper_default()),
    }
}
