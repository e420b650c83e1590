//! The I/O boundary of a cycle: small traits that the in-process, SocketCAN and iceoryx2
//! transports implement. Everything behind them is plain structs.
//!
//! | file | what |
//! | --- | --- |
//! | `mod.rs` | [`ActuatorLink`], [`ControllerLink`], [`LinkFault`], [`LinkStats`] |
//! | `in_process.rs` | [`InProcessActuators`], [`InProcessController`]: the default topology |
//! | `can/` | the rig over SocketCAN: socket, [`can::CanActuators`], an in-memory loopback rig |
//! | `shm/` | the controller and the rig over iceoryx2: wire types, services, liveness, links |

pub mod can;
mod in_process;
pub mod shm;

use controller::{ActuatorCommand, ControllerOutput, SuspensionSensors};

pub use in_process::{InProcessActuators, InProcessController};

/// Why a transport could not deliver this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkFault {
    /// No new data arrived within the cycle budget.
    NoNewData,
    /// Data arrived but failed E2E protection or decoding.
    Invalid,
    /// The peer is gone (process dead, bus-off, interface down).
    PeerLost,
    /// The transmit path failed (e.g. CAN TX queue full).
    TxFailed,
}

impl LinkFault {
    /// Short machine name, used in fault records.
    pub fn as_str(self) -> &'static str {
        match self {
            LinkFault::NoNewData => "no_new_data",
            LinkFault::Invalid => "invalid",
            LinkFault::PeerLost => "peer_lost",
            LinkFault::TxFailed => "tx_failed",
        }
    }
}

/// Measured actuator state from the rig.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ActuatorFeedback {
    /// Measured force [front, rear], N.
    pub measured_force_n: [f64; 2],
}

/// The rig side: where commands go and measured force comes from.
pub trait ActuatorLink {
    /// Feedback for the previous cycle's command. Must return by `deadline_ns`
    /// (CLOCK_MONOTONIC); `Err(NoNewData)` if nothing arrived.
    fn read_feedback(
        &mut self,
        cycle: u64,
        deadline_ns: u64,
    ) -> Result<ActuatorFeedback, LinkFault>;
    /// Sends this cycle's command (already inside the safety envelope).
    fn write_command(&mut self, cycle: u64, command: &ActuatorCommand) -> Result<(), LinkFault>;
    /// Human name for reports.
    fn name(&self) -> &'static str;
    /// Transport statistics for the end-of-run summary (not called per cycle).
    fn stats(&self) -> LinkStats {
        LinkStats::None
    }
    /// Ends the link after the bench reached its safe state: tells a peer process that
    /// the run is over. Called once, after [`Self::stats`]; not called per cycle.
    fn shutdown(&mut self) {}
}

/// Where the control law runs.
pub trait ControllerLink {
    /// One controller update for `sensors`, answered by `deadline_ns`.
    fn update(
        &mut self,
        cycle: u64,
        sensors: &SuspensionSensors,
        deadline_ns: u64,
    ) -> Result<ControllerOutput, LinkFault>;
    /// Human name for reports.
    fn name(&self) -> &'static str;
    /// Transport statistics for the end-of-run summary (not called per cycle).
    fn stats(&self) -> LinkStats {
        LinkStats::None
    }
    /// Ends the link after the bench reached its safe state: tells a peer process that
    /// the run is over. Called once, after [`Self::stats`]; not called per cycle.
    fn shutdown(&mut self) {}
}

/// Transport statistics of one link, for the end-of-run summary; the report layer
/// serialises them.
#[derive(Debug, Clone, Default, serde::Serialize)]
#[serde(untagged)]
pub enum LinkStats {
    /// The link keeps no statistics (in process).
    #[default]
    None,
    /// The rig over SocketCAN.
    Can(can::CanLinkStats),
    /// The controller over iceoryx2.
    ShmController(shm::ShmControllerStats),
    /// The rig over iceoryx2.
    ShmActuators(shm::ShmActuatorStats),
}
