//! The serving loop shared by the processes that answer a runner (`rt-runner controller`,
//! `rt-runner shm-rig`, the `shm-bench` echo): single-instance lock, hello/stop
//! handshakes, the wait strategy and the dead-runner detection.

use super::exchange::{abi_mismatch, Wire};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;

use super::service::{
    acquire_publisher, create_node, node_name, open_event, open_pubsub, peer_state, quiet_iceoryx2,
    sweep_dead_nodes, AcquireError, Ipc, PeerState, PeerWait, PubSub, Role, ServiceError,
};
use super::wire::{
    first_difference, FingerprintField, ABI_VERSION, FLAG_HELLO, FLAG_STOP, STOP_SEQ,
};
use crate::process::Exit;
use crate::rt::monotonic_now_ns;

/// What a peer serves and how.
#[derive(Debug, Clone)]
pub struct PeerSpec {
    /// Bench id.
    pub bench_id: String,
    /// This process's role.
    pub role: Role,
    /// Service the runner publishes requests on.
    pub request_service: String,
    /// Service this process answers on (its single-instance lock).
    pub answer_service: String,
    /// This process's configuration fingerprint.
    pub fingerprint: u64,
    /// Its values (`wire::controller_fields` or `wire::rig_fields`), carried in the hello
    /// answer so that the runner can name a differing key.
    pub fields: Vec<FingerprintField>,
    /// How long to wait for the runner's first hello, ns.
    pub connect_timeout_ns: u64,
    /// Silence after which the runner's liveness is checked, ns.
    pub runner_timeout_ns: u64,
    /// Wait strategy.
    pub wait: PeerWait,
}

/// How serving ended.
#[derive(Debug, Clone, PartialEq)]
pub enum ServeEnd {
    /// The runner sent its stop sample.
    Stopped,
    /// SIGINT/SIGTERM.
    Interrupted,
    /// The runner died or vanished mid-run.
    RunnerLost(String),
    /// No runner said hello within the connect timeout.
    NoRunner(String),
    /// The runner runs another configuration.
    Mismatch(String),
    /// Another process holds this role for the bench id.
    InUse(String),
    /// iceoryx2 failed.
    Failed(String),
}

impl ServeEnd {
    /// The process exit code for this end.
    pub fn exit(&self) -> Exit {
        match self {
            ServeEnd::Stopped => Exit::Completed,
            ServeEnd::Interrupted => Exit::Interrupted,
            ServeEnd::Mismatch(_) | ServeEnd::InUse(_) => Exit::Refused,
            ServeEnd::RunnerLost(_) | ServeEnd::NoRunner(_) | ServeEnd::Failed(_) => Exit::Fault,
        }
    }
}

/// Counts of a serving run.
#[derive(Debug, Clone, Copy, Default)]
pub struct ServeStats {
    /// Cycle requests answered.
    pub served: u64,
    /// Hello requests answered.
    pub hellos: u64,
    /// Gaps in the request sequence (requests the runner sent that never arrived here).
    pub seq_gaps: u64,
    /// Answers that could not be published.
    pub tx_failed: u64,
    /// Requests received later than the wait's late window after the runner published
    /// them (this process was not running or not looking: our share of missed answers).
    pub late_rx: u64,
    /// Longest delay from the runner's publish to our receive, ns.
    pub max_rx_delay_ns: u64,
}

/// Serves requests until the runner stops us, dies, or a signal arrives. `answer` turns
/// one cycle request (and its receive time) into the answer to publish; `setup_rt` runs
/// once the ports exist, before the first request.
pub fn serve<Req: Wire, Ans: Wire, E: std::fmt::Display>(
    spec: &PeerSpec,
    setup_rt: impl FnOnce() -> Result<(), E>,
    stop: &std::sync::atomic::AtomicBool,
    mut answer: impl FnMut(&Req, u64) -> Ans,
) -> (ServeEnd, ServeStats) {
    let mut stats = ServeStats::default();
    quiet_iceoryx2();
    let swept = sweep_dead_nodes();
    if swept > 0 {
        crate::process::stderr_line(format_args!(
            "rt-runner {}: removed the stale resources of {swept} dead iceoryx2 node(s) left by crashed runs",
            spec.role.as_str()
        ));
    }
    let ports = match open_ports::<Req, Ans>(spec) {
        Ok(p) => p,
        Err(e) => return (e, stats),
    };
    let Ports {
        req_svc,
        publisher,
        subscriber,
        listener,
        ..
    } = &ports;
    if let Err(e) = setup_rt() {
        return (ServeEnd::Failed(e.to_string()), stats);
    }
    let runner = node_name(Role::Runner, &spec.bench_id);
    let mut wait = spec.wait;
    let t_start = monotonic_now_ns();
    let mut connected = false;
    let mut last_rx_ns = t_start;
    let mut next_seq: Option<u64> = None;
    let send = |a: Ans, stats: &mut ServeStats| match publisher.loan_uninit() {
        Ok(s) => {
            if s.write_payload(a).send().is_err() {
                stats.tx_failed += 1;
            }
        }
        Err(_) => stats.tx_failed += 1,
    };
    loop {
        let mut got = false;
        while let Ok(Some(s)) = subscriber.receive() {
            let req = *s;
            drop(s);
            let rx_ns = monotonic_now_ns();
            got = true;
            last_rx_ns = rx_ns;
            let flags = req.flags();
            if flags & FLAG_STOP != 0 {
                send(
                    Ans::control(STOP_SEQ, FLAG_STOP, spec.fingerprint),
                    &mut stats,
                );
                return (ServeEnd::Stopped, stats);
            }
            if flags & FLAG_HELLO != 0 {
                stats.hellos += 1;
                connected = true;
                send(
                    Ans::hello(req.seq(), spec.fingerprint, &spec.fields),
                    &mut stats,
                );
                if let Some(end) = hello_mismatch(spec, &req) {
                    // Stay a moment so the runner reads our answer (and our reason)
                    // before our publisher, and the answer with it, goes away.
                    std::thread::sleep(std::time::Duration::from_millis(200));
                    return (end, stats);
                }
                continue;
            }
            connected = true;
            if let Some(n) = next_seq {
                if req.seq() != n {
                    stats.seq_gaps += 1;
                }
            }
            next_seq = Some(req.seq() + 1);
            let delay = rx_ns.saturating_sub(req.runner_stamp_ns());
            stats.max_rx_delay_ns = stats.max_rx_delay_ns.max(delay);
            if delay > spec.wait.late_ns {
                stats.late_rx += 1;
            }
            wait.on_sample(req.runner_stamp_ns());
            let a = answer(&req, rx_ns);
            send(a, &mut stats);
            stats.served += 1;
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return (ServeEnd::Interrupted, stats);
        }
        if got {
            continue;
        }
        wait.idle(listener);
        let now = monotonic_now_ns();
        if !connected {
            if now - t_start > spec.connect_timeout_ns {
                return (
                    ServeEnd::NoRunner(format!(
                        "no runner for bench '{}' said hello within {:.1} s",
                        spec.bench_id,
                        spec.connect_timeout_ns as f64 * 1e-9
                    )),
                    stats,
                );
            }
            continue;
        }
        if now - last_rx_ns > spec.runner_timeout_ns {
            // Off the hot path: only after a silence (a ramp-down, the end of a run, or a
            // dead runner). Cleanup of a dead runner frees its slots for the next run.
            match peer_state(req_svc, &runner, true) {
                PeerState::Alive | PeerState::Unknown => last_rx_ns = now,
                st => {
                    return (
                        ServeEnd::RunnerLost(format!(
                            "the runner of bench '{}' is {}: no sample for {:.0} ms and its iceoryx2 node is {}; its stale resources were removed",
                            spec.bench_id,
                            if st == PeerState::Dead { "dead" } else { "gone" },
                            (now - last_rx_ns) as f64 * 1e-6,
                            st.as_str()
                        )),
                        stats,
                    );
                }
            }
        }
    }
}

/// The ports of a serving peer, created on (and bound to) the calling thread; the
/// node, the services and the event factory live as long as the ports.
struct Ports<Req: Wire, Ans: Wire> {
    _node: Node<Ipc>,
    req_svc: PubSub<Req>,
    _ans_svc: PubSub<Ans>,
    publisher: Publisher<Ipc, Ans, ()>,
    subscriber: Subscriber<Ipc, Req, ()>,
    _event: EventFactory<Ipc>,
    listener: Listener<Ipc>,
}

/// Creates the node, the services and the ports of `spec`, taking this role's
/// single-instance lock (the answer publisher).
fn open_ports<Req: Wire, Ans: Wire>(spec: &PeerSpec) -> Result<Ports<Req, Ans>, ServeEnd> {
    let failed = |e: ServiceError| match e {
        ServiceError::Interrupted(_) => ServeEnd::Interrupted,
        ServiceError::Failed(s) => ServeEnd::Failed(s),
    };
    let node = create_node(spec.role, &spec.bench_id).map_err(failed)?;
    let req_svc = open_pubsub::<Req>(&node, &spec.request_service).map_err(failed)?;
    let ans_svc = open_pubsub::<Ans>(&node, &spec.answer_service).map_err(failed)?;
    let publisher =
        acquire_publisher(&ans_svc, spec.role, &spec.bench_id).map_err(|e| match e {
            AcquireError::InUse(s) => ServeEnd::InUse(s),
            AcquireError::Failed(s) => ServeEnd::Failed(s),
        })?;
    let subscriber = req_svc
        .subscriber_builder()
        .buffer_size(4)
        .create()
        .map_err(|e| {
            ServeEnd::Failed(format!(
                "cannot subscribe to {}: {e:?}",
                spec.request_service
            ))
        })?;
    let event = open_event(&node, &spec.request_service).map_err(failed)?;
    let listener = event.listener_builder().create().map_err(|e| {
        ServeEnd::Failed(format!("cannot listen on {}: {e:?}", spec.request_service))
    })?;
    Ok(Ports {
        _node: node,
        req_svc,
        _ans_svc: ans_svc,
        publisher,
        subscriber,
        _event: event,
        listener,
    })
}

/// Why the runner's hello `req` cannot be served: another wire ABI, or another
/// configuration (naming the first differing key this side can tell).
fn hello_mismatch<Req: Wire>(spec: &PeerSpec, req: &Req) -> Option<ServeEnd> {
    if req.abi_version() != ABI_VERSION {
        return Some(ServeEnd::Mismatch(abi_mismatch(
            req.abi_version(),
            &format!("the runner of bench '{}'", spec.bench_id),
            &format!("this {}", spec.role.as_str()),
        )));
    }
    if req.fingerprint() == spec.fingerprint {
        return None;
    }
    // The runner's hello may have room for fewer values than there are fields; the
    // runner, which gets all of ours, always names the key.
    let what = first_difference(&spec.fields, &req.hello_values(), "here", "in the runner")
        .unwrap_or_else(|| {
            format!(
                "fingerprint {:016x} in the runner, {:016x} here (the runner's error names the key)",
                req.fingerprint(),
                spec.fingerprint
            )
        });
    Some(ServeEnd::Mismatch(format!(
        "the runner of bench '{}' uses a different configuration: {what}; start both with the same config file",
        spec.bench_id,
    )))
}
