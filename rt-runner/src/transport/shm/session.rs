//! What a runner with shared-memory links holds for the whole run, on the main thread:
//! the dead-node sweep, the single-instance lock and the liveness watcher.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;

use super::service::{
    acquire_publisher, create_node, open_pubsub, quiet_iceoryx2, sweep_dead_nodes, AcquireError,
    Ipc, PubSub, Role, ServiceNames,
};
use super::watch::{PeerHandle, PeerSlot, PeerWatch};
use crate::config::{BenchConfig, Placement, PolicyName};

/// Taken before anything else of a run starts (in particular before the MCAP file is
/// created, so a refused second runner cannot clobber the first one's log).
pub struct RunnerSession {
    // Field order is drop order: the lock goes before its node.
    _lock: Publisher<Ipc, u64, ()>,
    _lock_svc: PubSub<u64>,
    _node: Node<Ipc>,
    watch: PeerWatch,
}

impl RunnerSession {
    /// Opens the session if the config places the controller or the actuators on shm;
    /// `Ok(None)` otherwise (in-process and CAN runs never touch shared memory).
    pub fn open(cfg: &BenchConfig) -> Result<Option<Self>, AcquireError> {
        let r = &cfg.run;
        if r.controller != Placement::Shm && r.actuators != Placement::Shm {
            return Ok(None);
        }
        let realtime = cfg.scheduling.policy != PolicyName::Other;
        Self::open_for(&r.bench_id, realtime).map(Some)
    }

    /// Opens a session for `bench_id` regardless of the topology (used by `shm-bench`);
    /// `realtime` raises the liveness watcher above normal processes.
    pub fn open_for(bench_id: &str, realtime: bool) -> Result<Self, AcquireError> {
        quiet_iceoryx2();
        let swept = sweep_dead_nodes();
        if swept > 0 {
            crate::process::stderr_line(format_args!(
                "rt-runner: shm: removed the stale resources of {swept} dead iceoryx2 node(s) left by crashed runs"
            ));
        }
        let failed = |e: super::service::ServiceError| AcquireError::Failed(e.to_string());
        let node = create_node(Role::Runner, bench_id).map_err(failed)?;
        let names = ServiceNames::new(bench_id);
        let lock_svc = open_pubsub::<u64>(&node, &names.runner_lock).map_err(failed)?;
        let lock = acquire_publisher(&lock_svc, Role::Runner, bench_id)?;
        let watch = PeerWatch::start(bench_id, realtime).map_err(failed)?;
        Ok(Self {
            _lock: lock,
            _lock_svc: lock_svc,
            _node: node,
            watch,
        })
    }

    /// The liveness handle a link on the loop thread uses.
    pub fn peer(&self, slot: PeerSlot) -> PeerHandle {
        self.watch.handle(slot)
    }
}
