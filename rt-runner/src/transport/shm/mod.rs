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

pub mod actuator_link;
pub mod controller_link;
pub mod exchange;
pub mod peer;
pub mod service;
pub mod session;
pub mod watch;
pub mod wire;

pub use actuator_link::{ShmActuatorCounters, ShmActuatorStats, ShmActuators};
pub use controller_link::{ShmController, ShmControllerCounters, ShmControllerStats};
pub use exchange::PeerStats;
pub use service::{PeerState, Role, ServiceNames};
pub use session::RunnerSession;
pub use watch::{PeerHandle, PeerSlot};
