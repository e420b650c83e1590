//! The rig and a controller ECU over SocketCAN: the raw socket, the links
//! ([`CanActuators`], [`CanController`]), the emulated rig ([`rig_core::RigCore`]) and
//! ECU ([`ecu_core::EcuCore`]), and in-memory loopbacks for host tests. The commands that
//! exercise it (`rig-sim`, `latency`, `slew-verify`) live in `crate::cmd`. See
//! `docs/can.md`.
//!
//! | file | what |
//! | --- | --- |
//! | `socket.rs` | raw CAN socket: exact `CAN_RAW_FILTER`, error frames, non-blocking receive against a deadline |
//! | `link.rs` | [`CanActuators`]: commands out, feedback in through E2E checker + state machine, counters, raw-frame ring |
//! | `controller_link.rs` | [`CanController`]: sensor frames out, one E2E-checked ControllerRequest per axle in (`controller = "can"`) |
//! | `rig_core.rs` | the emulated rig: actuator models, heartbeat, fault injection |
//! | `rig_valve.rs` | one emulated actuator: the nominal model, or true dynamics (gain error, second-order valve) |
//! | `ecu_core.rs` | the emulated controller ECU (`ecu-sim`): the control law on the sensor frames alone, fault injection |
//! | `loopback.rs` | [`rig_core::RigCore`] and [`ecu_core::EcuCore`] behind the [`FrameIo`] trait, in memory, for host tests |

pub(crate) mod controller_link;
pub(crate) mod ecu_core;
pub(crate) mod link;
#[cfg(test)]
pub(crate) mod loopback;
pub(crate) mod rig_core;
pub(crate) mod rig_valve;
pub(crate) mod socket;

use can_protocol::{CanIdMap, Node};

pub use controller_link::{
    CanController, CanControllerConfig, CanControllerStats, EcuCounters, EcuLostCause,
};
pub use link::{
    CanActuators, CanCounters, CanLinkConfig, CanLinkStats, E2eCounts, FrameRing, PeerLostCause,
    FRAME_RING_CAPACITY,
};
pub use socket::{
    ErrorFrame, FrameIo, RawCanSocket, RecvEvent, SendError, SocketError, ALL_ERRORS_MASK,
};

use crate::config::BenchConfig;
use crate::process::{CmdError, Exit};

/// Why a CAN link could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    /// A base id whose frames do not fit in 11 bits (`key` is the config key that set it).
    #[error("config error: `{key}`: {source}")]
    IdMap {
        /// `can.base_id` or `can.controller_base_id`.
        key: &'static str,
        /// Why the map cannot be built.
        source: can_protocol::ConfigError,
    },
    /// The socket could not be opened.
    #[error(transparent)]
    Socket(#[from] SocketError),
    /// An E2E checker or state machine configuration is out of range.
    #[error("{0}")]
    E2e(#[from] can_protocol::ConfigError),
    /// The guard envelope's limits are out of range (the `[actuator]` key).
    #[error("actuator.{}: {}", .0.field, .0.expected)]
    Envelope(controller::LimitError),
}

impl CanError {
    /// The exit code of a command that could not set its link up: a refusal, since
    /// nothing was sent (bad configuration, or an interface that is missing or down).
    pub fn exit(&self) -> Exit {
        Exit::Refused
    }
}

impl From<CanError> for CmdError {
    fn from(e: CanError) -> Self {
        CmdError {
            exit: e.exit(),
            msg: e.to_string(),
        }
    }
}

/// A fault-injection or specimen setting out of range: `flag` is the flag (or field)
/// at fault, the message names it and what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{msg}")]
pub struct FlagError {
    /// The flag, e.g. `--drop-every` (or a field that has none, e.g. `damping_ratio`).
    pub flag: &'static str,
    /// The whole message.
    pub msg: String,
}

impl FlagError {
    /// The error of `flag`, with `msg` naming it.
    pub fn new(flag: &'static str, msg: impl Into<String>) -> Self {
        Self {
            flag,
            msg: msg.into(),
        }
    }
}

/// The CAN ID map of a config, with an error naming `can.base_id`.
pub fn id_map(cfg: &BenchConfig) -> Result<CanIdMap, CanError> {
    CanIdMap::new(cfg.can.base_id).map_err(|source| CanError::IdMap {
        key: "can.base_id",
        source,
    })
}

/// Opens the rig link described by `cfg` (`[can] iface, base_id`, `[actuator]` limits as
/// the guard envelope, `run.period_us`). The socket receives exactly the frames the
/// runner expects from the rig (`rx_ids_from(Node::Runner, Node::Rig)`) and every error
/// frame.
pub fn open(cfg: &BenchConfig) -> Result<CanActuators, CanError> {
    let ids = id_map(cfg)?;
    let sock = RawCanSocket::open(
        cfg.can.rig_iface(),
        ids.rx_ids_from(Node::Runner, Node::Rig).as_slice(),
        ALL_ERRORS_MASK,
    )?;
    let a = &cfg.actuator;
    CanActuators::new(
        sock,
        CanLinkConfig::new(ids, a.max_force_n, a.max_slew_n_per_s, cfg.dt_s()),
    )
}

/// The controller bus's ID map, with an error naming the key that set its base id.
pub fn controller_id_map(cfg: &BenchConfig) -> Result<CanIdMap, CanError> {
    let key = if cfg.can.controller_base_id.is_some() {
        "can.controller_base_id"
    } else {
        "can.base_id"
    };
    CanIdMap::new(cfg.can.controller_base_id()).map_err(|source| CanError::IdMap { key, source })
}

/// Opens the controller ECU link of `cfg` (`run.controller = "can"`): one raw socket on
/// `can.controller_iface` (default `can.iface`) that receives exactly the two
/// ControllerRequest IDs (`rx_ids_from(Node::Runner, Node::Ecu)`) and every error frame.
pub fn open_controller(cfg: &BenchConfig) -> Result<CanController, CanError> {
    let ids = controller_id_map(cfg)?;
    let sock = RawCanSocket::open(
        cfg.can.controller_iface(),
        ids.rx_ids_from(Node::Runner, Node::Ecu).as_slice(),
        ALL_ERRORS_MASK,
    )?;
    CanController::new(
        sock,
        CanControllerConfig::new(ids, cfg.actuator.max_force_n),
    )
}
