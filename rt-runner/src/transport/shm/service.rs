//! Service and node naming, the QoS both sides must agree on, the single-instance locks,
//! liveness queries and the low-level waits. Every process of a bench opens its services
//! through these functions, so `open_or_create` never meets diverging settings.

use core::time::Duration;

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::rt::{monotonic_now_ns, sleep_until_ns};

/// The iceoryx2 service flavour: inter-process, ports bound to their thread.
pub type Ipc = ipc::Service;

/// A publish-subscribe service of payload `T`.
pub type PubSub<T> = PubSubFactory<Ipc, T, ()>;

/// Which endpoint of a bench a process is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// `rt-runner run` (and `shm-bench`).
    Runner,
    /// `rt-runner controller`.
    Controller,
    /// `rt-runner shm-rig`.
    Rig,
    /// The bare ping-pong echo of `rt-runner shm-bench`.
    Echo,
}

impl Role {
    /// Human name for messages.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Runner => "runner",
            Role::Controller => "controller",
            Role::Rig => "shm rig",
            Role::Echo => "shm-bench echo",
        }
    }
}

/// The four data services and the runner lock of one bench id, as iceoryx2 names them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// Runner → controller sensor samples (also the event the controller waits on).
    pub controller_sensor: String,
    /// Controller → runner answers.
    pub controller_command: String,
    /// Runner → rig commands (also the event the rig waits on).
    pub rig_command: String,
    /// Rig → runner measured force.
    pub rig_feedback: String,
    /// Held by the runner for the whole run: the single-instance lock.
    pub runner_lock: String,
    /// `shm-bench` baseline: runner → echo.
    pub bench_ping: String,
    /// `shm-bench` baseline: echo → runner.
    pub bench_pong: String,
}

impl ServiceNames {
    /// The names for `bench_id` (`halfcar/<bench_id>/...`).
    pub fn new(bench_id: &str) -> Self {
        let n = |s: &str| format!("halfcar/{bench_id}/{s}");
        Self {
            controller_sensor: n("controller/sensor"),
            controller_command: n("controller/command"),
            rig_command: n("rig/command"),
            rig_feedback: n("rig/feedback"),
            runner_lock: n("runner"),
            bench_ping: n("bench/ping"),
            bench_pong: n("bench/pong"),
        }
    }
}

/// Node name of a role for a bench: what peers look for in liveness queries.
pub fn node_name(role: Role, bench_id: &str) -> String {
    match role {
        Role::Runner => format!("halfcar-runner-{bench_id}"),
        Role::Controller => format!("halfcar-controller-{bench_id}"),
        Role::Rig => format!("halfcar-rig-{bench_id}"),
        Role::Echo => format!("halfcar-echo-{bench_id}"),
    }
}

/// An iceoryx2 call that failed (a node, a service, a port): the message names it and
/// gives iceoryx2's error, with the access problem in plain words when there is one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ServiceError {
    /// The call failed.
    #[error("{0}")]
    Failed(String),
    /// A stop signal ended the retries of a service that was not yet open.
    #[error("{0}")]
    Interrupted(String),
}

impl ServiceError {
    /// `msg` as the end of a retry loop: [`ServiceError::Interrupted`] when a stop
    /// signal ended it, else [`ServiceError::Failed`].
    fn after_retries(msg: String) -> Self {
        if crate::process::stop_requested() {
            ServiceError::Interrupted(msg)
        } else {
            ServiceError::Failed(msg)
        }
    }
}

fn service_name(name: &str) -> Result<ServiceName, ServiceError> {
    ServiceName::new(name)
        .map_err(|e| ServiceError::Failed(format!("iceoryx2 service name {name:?}: {e:?}")))
}

/// Silences iceoryx2's console logger (its default level prints a config warning on every
/// start). `IOX2_LOG_LEVEL` still overrides. Call before the first iceoryx2 call.
pub fn quiet_iceoryx2() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Creates a node named for `role`. Signal handling stays with rt-runner, which needs
/// SIGINT/SIGTERM to ramp the actuators down instead of iceoryx2 swallowing them.
pub fn create_node(role: Role, bench_id: &str) -> Result<Node<Ipc>, ServiceError> {
    let name = node_name(role, bench_id);
    let node_name = NodeName::new(&name)
        .map_err(|e| ServiceError::Failed(format!("iceoryx2 node name {name:?}: {e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| {
            ServiceError::Failed(explain_access(format!(
                "cannot create the iceoryx2 node {name:?}: {e:?}"
            )))
        })
}

/// `error`, plus the reason in plain words when this user cannot use iceoryx2's
/// directories (`/tmp/iceoryx2` and its `services` and `nodes`): iceoryx2 itself reports
/// only an `InternalError`. The usual cause is a bench process that ran as root first and
/// created them with mode 0750.
pub fn explain_access(error: String) -> String {
    let global = &Config::global_config().global;
    let dirs = [*global.root_path(), global.service_dir(), global.node_dir()];
    for dir in dirs {
        let path = String::from_utf8_lossy(dir.as_bytes_const())
            .trim_end_matches('/')
            .to_string();
        let Ok(c) = std::ffi::CString::new(path.clone()) else {
            continue;
        };
        // SAFETY: a valid NUL-terminated path.
        let ok = unsafe { libc::access(c.as_ptr(), libc::R_OK | libc::W_OK | libc::X_OK) } == 0;
        if ok {
            continue;
        }
        let os = std::io::Error::last_os_error();
        if os.raw_os_error() == Some(libc::ENOENT) {
            continue;
        }
        use std::os::unix::fs::MetadataExt as _;
        let (owner, mode) = std::fs::metadata(&path)
            .map(|m| (m.uid().to_string(), format!("{:04o}", m.mode() & 0o7777)))
            .unwrap_or_else(|_| ("?".into(), "?".into()));
        // SAFETY: getuid cannot fail.
        let uid = unsafe { libc::getuid() };
        return format!(
            "{error}: this user (uid {uid}) may not use iceoryx2's directory {path} (owner uid {owner}, mode {mode}: {os}). Every process of a bench must run as the same user: run this one as uid {owner} (e.g. with sudo), or, with no bench running, remove {} so it is created anew for this user",
            String::from_utf8_lossy(global.root_path().as_bytes_const()).trim_end_matches('/')
        );
    }
    error
}

/// The QoS of every publish-subscribe service of a bench (`HALFCAR_SHM_QOS_*` in
/// `include/halfcar_shm.h`; a foreign peer may open with iceoryx2's defaults, which accept
/// these).
pub mod qos {
    /// One publisher: the single-instance lock of the role that publishes.
    pub const MAX_PUBLISHERS: usize = 1;
    /// Subscribers per service.
    pub const MAX_SUBSCRIBERS: usize = 4;
    /// Nodes per service.
    pub const MAX_NODES: usize = 6;
    /// No history: a late joiner never sees an old cycle.
    pub const HISTORY_SIZE: usize = 0;
    /// Subscriber buffer: a late answer of cycle N-1 is still drained and counted.
    pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 4;
    /// Samples a subscriber may hold at once.
    pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
    /// Safe overflow: a stalled peer never blocks `send`.
    pub const SAFE_OVERFLOW: bool = true;
}

/// Retries of `open_or_create`: it fails transiently while another process is creating or
/// removing the same service.
const OPEN_RETRIES: u32 = 100;

/// Opens (or creates) a publish-subscribe service with the bench QoS.
///
/// One publisher: the single-instance lock of the role that publishes. History 0: a late
/// joiner must never see a previous cycle. Buffer 4 with safe overflow: a late answer of
/// cycle N-1 is still drained and counted, and a stalled peer never blocks `send`.
pub fn open_pubsub<T: core::fmt::Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    name: &str,
) -> Result<PubSub<T>, ServiceError> {
    let sname = service_name(name)?;
    let mut last = None;
    for _ in 0..OPEN_RETRIES {
        match node
            .service_builder(&sname)
            .publish_subscribe::<T>()
            .max_publishers(qos::MAX_PUBLISHERS)
            .max_subscribers(qos::MAX_SUBSCRIBERS)
            .max_nodes(qos::MAX_NODES)
            .history_size(qos::HISTORY_SIZE)
            .subscriber_max_buffer_size(qos::SUBSCRIBER_MAX_BUFFER_SIZE)
            .subscriber_max_borrowed_samples(qos::SUBSCRIBER_MAX_BORROWED_SAMPLES)
            .enable_safe_overflow(qos::SAFE_OVERFLOW)
            .open_or_create()
        {
            Ok(s) => return Ok(s),
            Err(e) => {
                last = Some(e);
                // A stop signal ends the retries (and so the start) at once.
                if crate::process::stop_requested() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    Err(ServiceError::after_retries(explain_access(format!(
        "cannot open the iceoryx2 service {name:?}: {:?}",
        last.expect("at least one attempt")
    ))))
}

/// Opens (or creates) the event service a peer blocks on when it is not spinning.
pub fn open_event(node: &Node<Ipc>, name: &str) -> Result<EventFactory<Ipc>, ServiceError> {
    let sname = service_name(name)?;
    let mut last = None;
    for _ in 0..OPEN_RETRIES {
        match node
            .service_builder(&sname)
            .event()
            .max_notifiers(2)
            .max_listeners(2)
            .max_nodes(6)
            .open_or_create()
        {
            Ok(s) => return Ok(s),
            Err(e) => {
                last = Some(e);
                // A stop signal ends the retries (and so the start) at once.
                if crate::process::stop_requested() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    Err(ServiceError::after_retries(format!(
        "cannot open the iceoryx2 event {name:?}: {:?}",
        last.expect("at least one attempt")
    )))
}

/// Why a process may not take a role.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AcquireError {
    /// Another live process holds it (exit code 2).
    InUse(String),
    /// iceoryx2 failed.
    Failed(String),
}

impl std::fmt::Display for AcquireError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AcquireError::InUse(s) | AcquireError::Failed(s) => f.write_str(s),
        }
    }
}

/// Pid and state of the node that holds `svc`'s publisher, if any.
fn publisher_owner<T: core::fmt::Debug + ZeroCopySend>(
    svc: &PubSub<T>,
) -> Option<(u32, NodeState<Ipc>)> {
    let mut owner = None;
    svc.dynamic_config().list_publishers(|d| {
        if let Ok(Some(state)) = Node::<Ipc>::state_of(Config::global_config(), d.node_id) {
            let pid = match &state {
                NodeState::Alive(v) => v.details().as_ref().map(|d| d.process_id().value()),
                NodeState::Dead(v) => v.details().as_ref().map(|d| d.process_id().value()),
                _ => None,
            };
            owner = Some((pid.unwrap_or(0) as u32, state));
        }
        CallbackProgression::Stop
    });
    owner
}

/// Takes the only publisher slot of `svc`: the single-instance lock of `role` for
/// `bench_id`. A slot held by a dead process (a crashed earlier run) is freed first.
pub fn acquire_publisher<T: core::fmt::Debug + ZeroCopySend>(
    svc: &PubSub<T>,
    role: Role,
    bench_id: &str,
) -> Result<Publisher<Ipc, T, ()>, AcquireError> {
    for attempt in 0..2 {
        match svc.publisher_builder().max_loaned_samples(1).create() {
            Ok(p) => return Ok(p),
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                match publisher_owner(svc) {
                    Some((pid, NodeState::Alive(_))) => {
                        let who = if pid > 0 {
                            format!("pid {pid}")
                        } else {
                            "pid unknown".to_string()
                        };
                        return Err(AcquireError::InUse(format!(
                            "bench '{bench_id}' is already in use: a {role} ({who}) holds it; refusing to start a second {role} with the same bench id",
                            role = role.as_str()
                        )));
                    }
                    Some((_, NodeState::Dead(v))) if attempt == 0 => {
                        let _ = v.try_remove_stale_resources();
                    }
                    _ if attempt == 0 => {
                        // Between the holder's exit and its cleanup: give it a moment.
                        std::thread::sleep(Duration::from_millis(50));
                    }
                    _ => {}
                }
            }
            Err(e) => {
                return Err(AcquireError::Failed(format!(
                    "cannot create the {} publisher of bench '{bench_id}': {e:?}",
                    role.as_str()
                )))
            }
        }
    }
    Err(AcquireError::InUse(format!(
        "bench '{bench_id}' already has a {} (its publisher slot is taken and could not be freed)",
        role.as_str()
    )))
}

/// What a liveness query found about a peer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerState {
    /// Its process is alive.
    Alive,
    /// Its process died without cleaning up.
    Dead,
    /// No node of that name is attached any more (clean exit, or already cleaned up).
    Gone,
    /// The state could not be determined (permissions, inconsistent files).
    Unknown,
}

impl PeerState {
    /// Machine name for reports.
    pub fn as_str(self) -> &'static str {
        match self {
            PeerState::Alive => "alive",
            PeerState::Dead => "dead",
            PeerState::Gone => "gone",
            PeerState::Unknown => "unknown",
        }
    }
}

/// Classifies the node named `peer` among the nodes attached to `svc`; with `cleanup`, a
/// dead peer's stale resources are removed too. Allocates and reads files (50–500 µs,
/// cleanup several ms): never on a real-time path.
pub fn peer_state<P: PortFactory<Service = Ipc>>(svc: &P, peer: &str, cleanup: bool) -> PeerState {
    let mut st = PeerState::Gone;
    let named = |d: &Option<iceoryx2::node::NodeDetails>| {
        d.as_ref()
            .map(|d| d.name().as_str() == peer)
            .unwrap_or(false)
    };
    let r = svc.nodes(|ns| {
        match ns {
            NodeState::Alive(v) if named(v.details()) => {
                st = PeerState::Alive;
                return CallbackProgression::Stop;
            }
            NodeState::Dead(v) if named(v.details()) => {
                st = PeerState::Dead;
                if cleanup {
                    let _ = v.try_remove_stale_resources();
                }
                return CallbackProgression::Stop;
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) if st == PeerState::Gone => {
                st = PeerState::Unknown;
            }
            _ => {}
        }
        CallbackProgression::Continue
    });
    if r.is_err() {
        return PeerState::Unknown;
    }
    st
}

/// Removes the stale resources of every dead node in the iceoryx2 domain (crashed
/// earlier runs of any bench); returns how many were removed. Creating a node does this
/// too, but silently; the explicit sweep lets the caller say what it found.
pub fn sweep_dead_nodes() -> usize {
    let mut cleaned = 0;
    let _ = Node::<Ipc>::list(Config::global_config(), |ns| {
        if let NodeState::Dead(v) = ns {
            if v.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// Pid and node id of the publisher of `svc` (the peer that answers us).
pub fn publisher_identity<T: core::fmt::Debug + ZeroCopySend>(
    svc: &PubSub<T>,
) -> Option<(UniqueNodeId, u32)> {
    let mut id = None;
    svc.dynamic_config().list_publishers(|d| {
        let pid = match Node::<Ipc>::state_of(Config::global_config(), d.node_id) {
            Ok(Some(NodeState::Alive(v))) => {
                v.details().as_ref().map(|d| d.process_id().value() as u32)
            }
            _ => None,
        };
        id = Some((d.node_id, pid.unwrap_or(0)));
        CallbackProgression::Stop
    });
    id
}

/// Blocks until `listener` is notified or `timeout_ns` passed, then consumes the
/// notifications. iceoryx2's own timed waits round to jiffies or milliseconds (1–8 ms for
/// a 300 µs request on this kernel); ppoll takes a nanosecond timeout on an hrtimer.
pub fn wait_notified(listener: &Listener<Ipc>, timeout_ns: u64) {
    // SAFETY: the fd stays owned by the listener, which outlives this call.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask.
    let r = unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
    if r > 0 {
        let _ = listener.try_wait(|_| {});
    }
}

/// How a peer process (controller, rig, echo) waits for the runner's next sample.
#[derive(Debug, Clone, Copy)]
pub struct PeerWait {
    /// Spin in a window around the expected arrival; otherwise always block.
    pub spin: bool,
    /// Runner period, ns.
    pub period_ns: u64,
    /// How long before the expected arrival spinning starts, ns.
    pub lead_ns: u64,
    /// How long after the expected arrival spinning goes on, ns.
    pub late_ns: u64,
    /// Estimated release time of the runner's last sample (0 = none yet).
    sched_ns: u64,
}

/// Longest single block, ns: bounds how often a silent peer re-checks liveness and stop.
pub const BLOCK_SLICE_NS: u64 = 5_000_000;

impl PeerWait {
    /// A wait strategy for a runner with period `period_ns`.
    pub fn new(spin: bool, period_ns: u64, lead_ns: u64, late_ns: u64) -> Self {
        Self {
            spin,
            period_ns,
            lead_ns,
            late_ns,
            sched_ns: 0,
        }
    }

    /// Feeds the runner's publish stamp of a sample that just arrived.
    #[inline]
    pub fn on_sample(&mut self, stamp_ns: u64) {
        // Stamps are release time + wake-up jitter (>= 0), so the minimum over
        // "previous + period" recovers the runner's grid; a big jump is a new phase.
        self.sched_ns =
            if self.sched_ns == 0 || stamp_ns > self.sched_ns + self.period_ns + 2 * self.lead_ns {
                stamp_ns
            } else {
                stamp_ns.min(self.sched_ns + self.period_ns)
            };
    }

    /// Called when nothing is pending: spins, sleeps to the spin window, or blocks on the
    /// runner's notification (which the runner sends with every sample).
    #[inline]
    pub fn idle(&self, listener: &Listener<Ipc>) {
        if !self.spin || self.sched_ns == 0 {
            wait_notified(listener, BLOCK_SLICE_NS);
            return;
        }
        let now = monotonic_now_ns();
        let expected = self.sched_ns + self.period_ns;
        if now > expected + self.late_ns {
            // The runner skipped a cycle (ramp-down, end of run, stall): do not burn a
            // core; its next notify wakes us.
            wait_notified(listener, BLOCK_SLICE_NS);
        } else if now + self.lead_ns < expected {
            sleep_until_ns(expected - self.lead_ns);
        } else {
            core::hint::spin_loop();
        }
    }
}
