//! The controller and the rig over iceoryx2 shared memory (`run.controller = "shm"`,
//! `run.actuators = "shm"`), their peer processes (`rt-runner controller`,
//! `rt-runner shm-rig`) and the round-trip benchmark (`rt-runner shm-bench`). See
//! `docs/shm.md`.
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
//! | `controller_proc.rs` | `rt-runner controller` |
//! | `rig_proc.rs` | `rt-runner shm-rig` |
//! | `roundtrip.rs` | `rt-runner shm-bench` and its echo |

pub mod actuator_link;
pub mod controller_link;
pub mod controller_proc;
pub mod exchange;
pub mod peer;
pub mod rig_proc;
pub mod roundtrip;
pub mod service;
pub mod session;
pub mod watch;
pub mod wire;

use std::io::Read as _;
use std::path::Path;

pub use actuator_link::{ShmActuatorCounters, ShmActuators};
pub use controller_link::{ShmController, ShmControllerCounters};
pub use service::{PeerState, Role, ServiceNames};
pub use session::RunnerSession;
pub use watch::{PeerHandle, PeerSlot};

use crate::config::BenchConfig;

/// Loads a peer's config: a file, or `-` for TOML on stdin (relative paths then resolve
/// against the working directory); `bench_id` overrides `run.bench_id`.
pub fn load_config_arg(path: &Path, bench_id: Option<&str>) -> Result<BenchConfig, String> {
    let mut cfg = if path == Path::new("-") {
        let mut text = String::new();
        std::io::stdin()
            .read_to_string(&mut text)
            .map_err(|e| format!("cannot read the config from stdin: {e}"))?;
        BenchConfig::from_toml(&text, Path::new(".")).map_err(|e| e.to_string())?
    } else {
        BenchConfig::load(path).map_err(|e| e.to_string())?
    };
    if let Some(id) = bench_id {
        cfg.run.bench_id = id.to_string();
        cfg.validate().map_err(|e| e.to_string())?;
    }
    Ok(cfg)
}

/// [`load_config_arg`] plus the resolved model, as both peer processes need; any error
/// is a refusal to start.
pub fn load_peer_config(
    path: &Path,
    bench_id: Option<&str>,
) -> Result<(BenchConfig, crate::config::ModelSetup), String> {
    let cfg = load_config_arg(path, bench_id)?;
    let setup = cfg.model_setup().map_err(|e| e.to_string())?;
    Ok((cfg, setup))
}
