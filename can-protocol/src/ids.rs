//! Frame kinds, nodes and the CAN ID map.

use core::fmt;

use crate::error::ConfigError;
use crate::layout::{MessageSpec, MAX_OFFSET, MESSAGES};

/// Largest 11-bit (standard) CAN identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// Default base CAN ID (`ActuatorCommand[0]` = `0x100`, `ActuatorFeedback[0]`
/// = `0x110`, ...). The DBC file describes this default.
pub const DEFAULT_BASE_ID: u16 = 0x100;

/// Actuator / corner index: 0 = front, 1 = rear.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub enum Axle {
    /// Front axle (index 0).
    #[default]
    Front = 0,
    /// Rear axle (index 1).
    Rear = 1,
}

impl Axle {
    /// Both axles, front first.
    pub const ALL: [Axle; 2] = [Axle::Front, Axle::Rear];

    /// Actuator index (0 = front, 1 = rear).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Axle for an actuator index, `None` if `index > 1`.
    pub const fn from_index(index: usize) -> Option<Self> {
        match index {
            0 => Some(Axle::Front),
            1 => Some(Axle::Rear),
            _ => None,
        }
    }
}

/// A node on the bench bus (or buses: the ECU may sit on a bus of its own).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub enum Node {
    /// The real-time runner (plant model, controller, logging).
    #[default]
    Runner = 0,
    /// The hydraulic rig (actuators, or the rig emulator).
    Rig = 1,
    /// A controller ECU under test: it gets the sensor frames and answers with a
    /// force request per axle (or the ECU emulator, `rt-runner ecu-sim`).
    Ecu = 2,
}

impl Node {
    /// Every node, in DBC `BU_` order.
    pub const ALL: [Node; 3] = [Node::Runner, Node::Rig, Node::Ecu];

    /// Frame kinds this node transmits.
    pub const fn tx_kinds(self) -> &'static [FrameKind] {
        match self {
            Node::Runner => &RUNNER_TX,
            Node::Rig => &RIG_TX,
            Node::Ecu => &ECU_TX,
        }
    }

    /// Frame kinds this node receives, from any sender.
    pub const fn rx_kinds(self) -> &'static [FrameKind] {
        match self {
            Node::Runner => &RUNNER_RX,
            Node::Rig => &RIG_RX,
            Node::Ecu => &ECU_RX,
        }
    }
}

impl fmt::Display for Node {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Node::Runner => "Runner",
            Node::Rig => "Rig",
            Node::Ecu => "Ecu",
        })
    }
}

const RUNNER_TX: [FrameKind; 6] = [
    FrameKind::ActuatorCommand(Axle::Front),
    FrameKind::ActuatorCommand(Axle::Rear),
    FrameKind::SensorFeedbackCorner(Axle::Front),
    FrameKind::SensorFeedbackCorner(Axle::Rear),
    FrameKind::SensorFeedbackBody,
    FrameKind::Status(Node::Runner),
];
const RIG_TX: [FrameKind; 3] = [
    FrameKind::ActuatorFeedback(Axle::Front),
    FrameKind::ActuatorFeedback(Axle::Rear),
    FrameKind::Status(Node::Rig),
];
const ECU_TX: [FrameKind; 2] = [
    FrameKind::ControllerRequest(Axle::Front),
    FrameKind::ControllerRequest(Axle::Rear),
];
const RUNNER_RX: [FrameKind; 5] = [
    FrameKind::ActuatorFeedback(Axle::Front),
    FrameKind::ActuatorFeedback(Axle::Rear),
    FrameKind::ControllerRequest(Axle::Front),
    FrameKind::ControllerRequest(Axle::Rear),
    FrameKind::Status(Node::Rig),
];
const RIG_RX: [FrameKind; 3] = [
    FrameKind::ActuatorCommand(Axle::Front),
    FrameKind::ActuatorCommand(Axle::Rear),
    FrameKind::Status(Node::Runner),
];
const ECU_RX: [FrameKind; 3] = [
    FrameKind::SensorFeedbackCorner(Axle::Front),
    FrameKind::SensorFeedbackCorner(Axle::Rear),
    FrameKind::SensorFeedbackBody,
];

/// Every frame type on the bus (one CAN ID each).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FrameKind {
    /// Runner → rig force command for one actuator.
    ActuatorCommand(Axle),
    /// Rig → runner measured force / displacement / status of one actuator.
    ActuatorFeedback(Axle),
    /// Runner → ECU corner sensor signals (body and suspension velocity, deflection).
    SensorFeedbackCorner(Axle),
    /// Runner → ECU body sensor signals (acceleration, pitch rate, heave).
    SensorFeedbackBody,
    /// ECU → runner force request for one actuator (the controller under test).
    ControllerRequest(Axle),
    /// Heartbeat / status of the given node (sent by that node).
    Status(Node),
}

impl FrameKind {
    /// All frame kinds, in ascending CAN ID order.
    pub const ALL: [FrameKind; 11] = [
        FrameKind::ActuatorCommand(Axle::Front),
        FrameKind::ActuatorCommand(Axle::Rear),
        FrameKind::ActuatorFeedback(Axle::Front),
        FrameKind::ActuatorFeedback(Axle::Rear),
        FrameKind::SensorFeedbackCorner(Axle::Front),
        FrameKind::SensorFeedbackCorner(Axle::Rear),
        FrameKind::SensorFeedbackBody,
        FrameKind::ControllerRequest(Axle::Front),
        FrameKind::ControllerRequest(Axle::Rear),
        FrameKind::Status(Node::Runner),
        FrameKind::Status(Node::Rig),
    ];

    /// Position in [`FrameKind::ALL`] and [`crate::layout::MESSAGES`].
    pub const fn index(self) -> usize {
        match self {
            FrameKind::ActuatorCommand(a) => a as usize,
            FrameKind::ActuatorFeedback(a) => 2 + a as usize,
            FrameKind::SensorFeedbackCorner(a) => 4 + a as usize,
            FrameKind::SensorFeedbackBody => 6,
            FrameKind::ControllerRequest(a) => 7 + a as usize,
            // Only the runner and the rig send a status frame (an ECU's requests are
            // its heartbeat); `Status(Ecu)` has no ID and maps onto `RigStatus`.
            FrameKind::Status(Node::Runner) => 9,
            FrameKind::Status(_) => 10,
        }
    }

    /// Layout, name, offset and data ID of this frame.
    pub const fn spec(self) -> &'static MessageSpec {
        &MESSAGES[self.index()]
    }

    /// CAN ID offset from the base ID.
    pub const fn offset(self) -> u16 {
        self.spec().offset
    }

    /// 16-bit E2E data ID used in the CRC.
    pub const fn data_id(self) -> u16 {
        self.spec().data_id
    }

    /// DBC message name (e.g. `ActuatorFeedback0`).
    pub const fn dbc_name(self) -> &'static str {
        self.spec().name
    }

    /// Transmitting node.
    pub const fn sender(self) -> Node {
        self.spec().sender
    }

    /// Receiving node.
    pub const fn receiver(self) -> Node {
        self.spec().receiver
    }
}

/// Human-readable name, e.g. `ActuatorFeedback[0]`, `SensorFeedbackRear`,
/// `RigStatus` (used in error messages).
impl fmt::Display for FrameKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameKind::ActuatorCommand(a) => write!(f, "ActuatorCommand[{}]", a.index()),
            FrameKind::ActuatorFeedback(a) => write!(f, "ActuatorFeedback[{}]", a.index()),
            FrameKind::ControllerRequest(a) => write!(f, "ControllerRequest[{}]", a.index()),
            _ => f.write_str(self.dbc_name()),
        }
    }
}

/// Maps frame kinds to 11-bit CAN IDs: `id = base_id + kind.offset()`.
///
/// | offset | frame (DBC name)      | sender |
/// |-------:|-----------------------|--------|
/// | `0x00` | `ActuatorCommand0`    | Runner |
/// | `0x01` | `ActuatorCommand1`    | Runner |
/// | `0x10` | `ActuatorFeedback0`   | Rig    |
/// | `0x11` | `ActuatorFeedback1`   | Rig    |
/// | `0x20` | `SensorFeedbackFront` | Runner |
/// | `0x21` | `SensorFeedbackRear`  | Runner |
/// | `0x22` | `SensorFeedbackBody`  | Runner |
/// | `0x30` | `ControllerRequest0`  | Ecu    |
/// | `0x31` | `ControllerRequest1`  | Ecu    |
/// | `0x70` | `RunnerStatus`        | Runner |
/// | `0x71` | `RigStatus`           | Rig    |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanIdMap {
    base_id: u16,
}

impl Default for CanIdMap {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl CanIdMap {
    /// Map with [`DEFAULT_BASE_ID`] (`0x100`), the one the DBC describes.
    pub const DEFAULT: CanIdMap = CanIdMap {
        base_id: DEFAULT_BASE_ID,
    };

    /// Largest base ID for which every frame still has an 11-bit ID.
    pub const MAX_BASE_ID: u16 = MAX_STANDARD_ID - MAX_OFFSET;

    /// Map with the given base ID; fails if `base_id + 0x71 > 0x7FF`.
    pub const fn new(base_id: u16) -> Result<Self, ConfigError> {
        if base_id > Self::MAX_BASE_ID {
            Err(ConfigError::BaseIdTooLarge {
                base_id,
                max_base_id: Self::MAX_BASE_ID,
            })
        } else {
            Ok(CanIdMap { base_id })
        }
    }

    /// The configured base ID.
    pub const fn base_id(&self) -> u16 {
        self.base_id
    }

    /// CAN ID of a frame kind.
    pub const fn id(&self, kind: FrameKind) -> u16 {
        self.base_id + kind.offset()
    }

    /// Frame kind of a received CAN ID, `None` for foreign IDs.
    pub fn classify(&self, id: u16) -> Option<FrameKind> {
        let offset = id.checked_sub(self.base_id)?;
        FrameKind::ALL
            .iter()
            .copied()
            .find(|k| k.offset() == offset)
    }

    /// CAN IDs that `node` must receive, for an exact `CAN_RAW_FILTER` list
    /// (use mask `0x7FF` plus the standard-frame flag on each).
    pub fn rx_ids(&self, node: Node) -> IdList {
        IdList::from_kinds(self, node.rx_kinds())
    }

    /// CAN IDs that `node` transmits.
    pub fn tx_ids(&self, node: Node) -> IdList {
        IdList::from_kinds(self, node.tx_kinds())
    }

    /// CAN IDs that `receiver` gets from `sender` only: the exact filter of a socket that
    /// talks to one peer (the runner's rig socket gets no ECU frame, and its ECU socket
    /// no rig frame, when both share an interface).
    pub fn rx_ids_from(&self, receiver: Node, sender: Node) -> IdList {
        let mut ids = [0u16; IdList::CAPACITY];
        let mut len = 0;
        for k in receiver.rx_kinds() {
            if k.sender() as u8 == sender as u8 && len < IdList::CAPACITY {
                ids[len] = self.id(*k);
                len += 1;
            }
        }
        IdList { ids, len }
    }
}

/// A short fixed-capacity list of CAN IDs (no allocation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct IdList {
    ids: [u16; IdList::CAPACITY],
    len: usize,
}

impl IdList {
    /// Most IDs a list holds (every frame kind).
    pub const CAPACITY: usize = FrameKind::ALL.len();

    fn from_kinds(map: &CanIdMap, kinds: &[FrameKind]) -> Self {
        let mut ids = [0u16; Self::CAPACITY];
        for (slot, kind) in ids.iter_mut().zip(kinds) {
            *slot = map.id(*kind);
        }
        IdList {
            ids,
            len: kinds.len().min(Self::CAPACITY),
        }
    }

    /// The IDs, ascending.
    pub fn as_slice(&self) -> &[u16] {
        &self.ids[..self.len]
    }

    /// Number of IDs.
    pub fn len(&self) -> usize {
        self.len
    }

    /// `true` if the list holds no ID.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Iterates over the IDs.
    pub fn iter(&self) -> core::iter::Copied<core::slice::Iter<'_, u16>> {
        self.as_slice().iter().copied()
    }
}

impl<'a> IntoIterator for &'a IdList {
    type Item = u16;
    type IntoIter = core::iter::Copied<core::slice::Iter<'a, u16>>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}
