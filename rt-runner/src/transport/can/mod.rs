//! The rig over SocketCAN: the raw socket, the link ([`CanActuators`]), the emulated rig
//! ([`rig_core::RigCore`]) and an in-memory loopback for host tests. The commands that
//! exercise it (`rig-sim`, `latency`, `slew-verify`) live in `crate::cmd`. See
//! `docs/can.md`.
//!
//! | file | what |
//! | --- | --- |
//! | `socket.rs` | raw CAN socket: exact `CAN_RAW_FILTER`, error frames, non-blocking receive against a deadline |
//! | `link.rs` | [`CanActuators`]: commands out, feedback in through E2E checker + state machine, counters, raw-frame ring |
//! | `rig_core.rs` | the emulated rig: actuator models, heartbeat, fault injection |
//! | `loopback.rs` | [`rig_core::RigCore`] behind the [`FrameIo`] trait, in memory, for host tests |

pub mod link;
pub mod loopback;
pub mod rig_core;
pub mod socket;

use can_protocol::{CanIdMap, Node};

pub use link::{
    CanActuators, CanCounters, CanLinkConfig, CanLinkStats, E2eCounts, FrameRing, PeerLostCause,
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
