//! The sections of the links to other processes: `[can]` and `[shm]`.

use serde::Deserialize;

/// `[can]`.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CanSection {
    /// Interface (vcan0 in tests, can0 on a rig): the default of both buses.
    pub iface: String,
    /// Base CAN id of the frame map.
    pub base_id: u16,
    /// Interface of the rig bus (`actuators = "can"`); default `iface`.
    pub rig_iface: Option<String>,
    /// Interface of the controller ECU's bus (`controller = "can"`); default `iface`.
    pub controller_iface: Option<String>,
    /// Base CAN id of the frames on the controller bus; default `base_id`.
    pub controller_base_id: Option<u16>,
}

impl Default for CanSection {
    fn default() -> Self {
        Self {
            iface: "vcan0".into(),
            base_id: 0x100,
            rig_iface: None,
            controller_iface: None,
            controller_base_id: None,
        }
    }
}

impl CanSection {
    /// The rig's interface (`rig_iface`, else `iface`).
    pub fn rig_iface(&self) -> &str {
        self.rig_iface.as_deref().unwrap_or(&self.iface)
    }

    /// The controller ECU's interface (`controller_iface`, else `iface`).
    pub fn controller_iface(&self) -> &str {
        self.controller_iface.as_deref().unwrap_or(&self.iface)
    }

    /// The base id on the controller bus (`controller_base_id`, else `base_id`).
    pub fn controller_base_id(&self) -> u16 {
        self.controller_base_id.unwrap_or(self.base_id)
    }
}

/// `[shm]`.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ShmSection {
    /// Budget for the controller's answer within a cycle, µs.
    pub answer_budget_us: u64,
    /// How long `read_feedback` waits for the shm rig's answer to the previous command,
    /// µs (the rig had a whole period, so it is normally there already).
    pub feedback_budget_us: u64,
    /// How long the runner waits for its peers to answer the hello, and a peer for the
    /// runner's first hello, ms.
    pub connect_timeout_ms: u64,
    /// Silence after which a peer process checks whether the runner is still alive, ms.
    pub peer_timeout_ms: u64,
    /// How long before the expected sample the controller starts spinning, µs.
    pub spin_lead_us: u64,
}

impl Default for ShmSection {
    fn default() -> Self {
        Self {
            answer_budget_us: 400,
            feedback_budget_us: 200,
            connect_timeout_ms: 30_000,
            peer_timeout_ms: 50,
            spin_lead_us: 300,
        }
    }
}
