//! The controller and the rig over iceoryx2 shared memory (`run.controller = "shm"`,
//! `run.actuators = "shm"`), and the serving loop of the peer processes. The commands
//! (`controller`, `shm-rig`, `shm-bench`) live in `crate::cmd`. See `docs/shm.md`.
//!
//! | file | what |
//! | --- | --- |
//! | `wire.rs` | the `#[repr(C)]` payloads and configuration fingerprints |
//! | `service.rs` | names, QoS, single-instance locks, liveness queries, waits |
//! | `watch.rs` | the liveness watcher thread behind the links' `PeerLost` |
//! | `session.rs` | what a runner holds for the whole run: sweep, lock, watcher |
//! | `exchange.rs` | the runner's end of a request/answer pair: ports, hello, stop |
//! | `controller_link.rs` | [`ShmController`] |
//! | `actuator_link.rs` | [`ShmActuators`] |
//! | `peer.rs` | the serving loop of the peer processes |

pub(crate) mod actuator_link;
pub(crate) mod controller_link;
pub mod exchange;
pub(crate) mod peer;
pub mod service;
pub(crate) mod session;
pub(crate) mod watch;
pub mod wire;

pub use actuator_link::{ShmActuatorCounters, ShmActuatorStats, ShmActuators};
pub use controller_link::{
    AnswerWindow, OldAnswer, ShmController, ShmControllerCounters, ShmControllerStats,
};
pub use exchange::{ConnectError, PeerStats};
pub use service::{PeerState, Role, ServiceError, ServiceNames};
pub use session::RunnerSession;
pub use watch::{PeerHandle, PeerSlot};

use crate::config::{BenchConfig, ModelSetup};

/// What a runner's shm link needs from the config (its slice of `[run]` and `[shm]`).
#[derive(Debug, Clone, PartialEq)]
pub struct ShmLinkConfig {
    /// Bench id: the service names and the single-instance locks.
    pub bench_id: String,
    /// How long to wait for the peer's hello answer, ms.
    pub connect_timeout_ms: u64,
    /// How long a cycle waits for the peer's answer, µs.
    pub budget_us: u64,
    /// The values of the controller fingerprint ([`wire::controller_fields`]).
    pub controller_fields: Vec<wire::FingerprintField>,
    /// The values of the rig fingerprint ([`wire::rig_fields`]).
    pub rig_fields: Vec<wire::FingerprintField>,
}

impl ShmLinkConfig {
    /// The controller link of `cfg` (budget `shm.answer_budget_us`), for the controller
    /// its `setup` resolves to.
    pub fn controller(cfg: &BenchConfig, setup: &ModelSetup) -> Self {
        Self {
            bench_id: cfg.run.bench_id.clone(),
            connect_timeout_ms: cfg.shm.connect_timeout_ms,
            budget_us: cfg.shm.answer_budget_us,
            controller_fields: wire::controller_fields(setup),
            rig_fields: wire::rig_fields(cfg),
        }
    }

    /// The rig link of `cfg` (budget `shm.feedback_budget_us`).
    pub fn rig(cfg: &BenchConfig, setup: &ModelSetup) -> Self {
        Self {
            budget_us: cfg.shm.feedback_budget_us,
            ..Self::controller(cfg, setup)
        }
    }
}
