//! The runner's end of one request/answer pair of services: ports, the hello handshake
//! and the stop handshake. [`super::ShmController`] and [`super::ShmActuators`] are thin
//! cycle logic on top.

use core::fmt::Debug;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;

use super::service::{
    acquire_publisher, create_node, node_name, open_event, open_pubsub, peer_state,
    publisher_identity, AcquireError, Ipc, PubSub, Role, ServiceError, ServiceNames,
};
use super::watch::PeerHandle;
use super::wire::{
    first_difference, ActuatorCommandSample, ActuatorFeedbackSample, FingerprintField,
    SensorFeedbackSample, ABI_VERSION, COMMAND_TYPE_NAME, FEEDBACK_TYPE_NAME, FLAG_HELLO,
    FLAG_STOP, HELLO_SEQ_BASE, SENSOR_TYPE_NAME, STOP_SEQ,
};
use super::ShmLinkConfig;
use crate::process::{CmdError, Exit};
use crate::rt::monotonic_now_ns;

/// Why a runner could not connect to its shm peer. Nothing was commanded in any case.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConnectError {
    /// iceoryx2 failed (a node, a service, a port).
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// Another live runner holds the request publisher for this bench id.
    #[error("{0}")]
    InUse(String),
    /// A stop signal arrived during the hello wait.
    #[error("stopped by a signal while waiting for the {peer} of bench '{bench_id}'; nothing was commanded")]
    Interrupted {
        /// The peer's role.
        peer: &'static str,
        /// The bench id.
        bench_id: String,
    },
    /// No peer answered the hello within the connect timeout (the message says what
    /// to start).
    #[error("{0}")]
    NoPeer(String),
    /// The peer was built for another wire ABI or runs another configuration.
    #[error("{0}")]
    Mismatch(String),
    /// The peer answered the hello but left before it could be registered.
    #[error("the {peer} of bench '{bench_id}' answered but left")]
    PeerLeft {
        /// The peer's role.
        peer: &'static str,
        /// The bench id.
        bench_id: String,
    },
}

impl ConnectError {
    /// The exit code of a command that could not connect: a stop signal during the wait
    /// (the hello, or a service's retries) is a stop (128 + N); everything else is a
    /// refusal to start (2).
    pub fn exit(&self) -> Exit {
        match self {
            ConnectError::Interrupted { .. }
            | ConnectError::Service(ServiceError::Interrupted(_)) => Exit::Interrupted,
            _ => Exit::Refused,
        }
    }
}

impl From<ConnectError> for CmdError {
    fn from(e: ConnectError) -> Self {
        CmdError {
            exit: e.exit(),
            msg: e.to_string(),
        }
    }
}

/// Access to the header fields every payload has.
pub trait Wire: Copy + Debug + Default + ZeroCopySend + 'static {
    /// The sender's wire ABI version (`wire::ABI_VERSION` from our own processes).
    fn abi_version(&self) -> u32;
    /// The iceoryx2 type name (`wire::*_TYPE_NAME`), for messages.
    fn wire_type_name() -> &'static str;
    /// Sequence number.
    fn seq(&self) -> u64;
    /// `FLAG_*` bits.
    fn flags(&self) -> u32;
    /// Sender's configuration fingerprint.
    fn fingerprint(&self) -> u64;
    /// The runner's publish stamp (echoed by peers), ns.
    fn runner_stamp_ns(&self) -> u64;
    /// A control sample (hello or stop) from the runner with `fingerprint`.
    fn control(seq: u64, flags: u32, fingerprint: u64) -> Self;
    /// Puts `values` into the payload fields a hello has no use for, as many as fit.
    fn put_hello_values(&mut self, values: &[f64]);
    /// What [`put_hello_values`](Self::put_hello_values) stored (every slot).
    fn hello_values(&self) -> Vec<f64>;
    /// A hello sample with `fingerprint` that also carries the fingerprinted values, so a
    /// mismatch can name the key that differs (see `wire::first_difference`).
    fn hello(seq: u64, fingerprint: u64, fields: &[FingerprintField]) -> Self {
        let mut s = Self::control(seq, FLAG_HELLO, fingerprint);
        let values: Vec<f64> = fields.iter().map(|f| f.value).collect();
        s.put_hello_values(&values);
        s
    }
}

/// Hello slots: `$f64` are f64 fields, `$u64` u64 fields a hello does not use otherwise
/// (their bits hold an f64).
macro_rules! hello_slots {
    ($t:ty, [$($f:ident $([$i:literal])?),*], [$($u:ident),*]) => {
        impl HelloSlots for $t {
            fn put(&mut self, values: &[f64]) {
                let mut it = values.iter().copied();
                $( if let Some(v) = it.next() { self.$f $([$i])? = v; } )*
                $( if let Some(v) = it.next() { self.$u = v.to_bits(); } )*
            }
            fn get(&self) -> Vec<f64> {
                vec![$( self.$f $([$i])? ),* $(, f64::from_bits(self.$u))*]
            }
        }
    };
}

trait HelloSlots {
    fn put(&mut self, values: &[f64]);
    fn get(&self) -> Vec<f64>;
}

hello_slots!(
    SensorFeedbackSample,
    [
        body_corner_velocity_mps[0],
        body_corner_velocity_mps[1],
        suspension_velocity_mps[0],
        suspension_velocity_mps[1],
        body_acc_mps2,
        pitch_rate_radps,
        state[0],
        state[1],
        state[2],
        state[3],
        state[4],
        state[5],
        state[6],
        state[7],
        actuator_force_n[0],
        actuator_force_n[1],
        measurements[0],
        measurements[1],
        measurements[2],
        measurements[3],
        measurements[4],
        measurements[5]
    ],
    [runner_mono_ns]
);
hello_slots!(
    ActuatorCommandSample,
    [
        force_n[0],
        force_n[1],
        error_mps[0],
        error_mps[1],
        p_n[0],
        p_n[1],
        i_n[0],
        i_n[1],
        d_n[0],
        d_n[1],
        unsaturated_n[0],
        unsaturated_n[1]
    ],
    []
);
hello_slots!(
    ActuatorFeedbackSample,
    [measured_force_n[0], measured_force_n[1]],
    [rig_mono_ns, runner_mono_ns]
);

macro_rules! impl_wire {
    ($t:ty, $name:expr) => {
        impl Wire for $t {
            #[inline]
            fn abi_version(&self) -> u32 {
                self.abi_version
            }
            fn wire_type_name() -> &'static str {
                $name
            }
            #[inline]
            fn seq(&self) -> u64 {
                self.seq
            }
            #[inline]
            fn flags(&self) -> u32 {
                self.flags
            }
            #[inline]
            fn fingerprint(&self) -> u64 {
                self.config_fingerprint
            }
            #[inline]
            fn runner_stamp_ns(&self) -> u64 {
                self.runner_mono_ns
            }
            fn control(seq: u64, flags: u32, fingerprint: u64) -> Self {
                Self {
                    seq,
                    runner_mono_ns: monotonic_now_ns(),
                    config_fingerprint: fingerprint,
                    flags,
                    ..Default::default()
                }
            }
            fn put_hello_values(&mut self, values: &[f64]) {
                HelloSlots::put(self, values)
            }
            fn hello_values(&self) -> Vec<f64> {
                HelloSlots::get(self)
            }
        }
    };
}
impl_wire!(SensorFeedbackSample, SENSOR_TYPE_NAME);
impl_wire!(ActuatorCommandSample, COMMAND_TYPE_NAME);
impl_wire!(ActuatorFeedbackSample, FEEDBACK_TYPE_NAME);

/// The refusal of a peer whose hello carries another wire ABI version than ours, from the
/// side that says `here` (e.g. "this runner") about the side that says `there`.
pub fn abi_mismatch(theirs: u32, there: &str, here: &str) -> String {
    format!(
        "{there} speaks shm wire ABI version {theirs}, {here} version {ABI_VERSION} (HALFCAR_SHM_ABI_VERSION in include/halfcar_shm.h); rebuild it against this runner's header"
    )
}

/// Names and limits of one exchange.
#[derive(Debug, Clone)]
pub struct ExchangeSpec {
    /// Bench id.
    pub bench_id: String,
    /// Service the runner publishes requests on (and notifies).
    pub request_service: String,
    /// Service the peer answers on.
    pub answer_service: String,
    /// Who answers.
    pub peer: Role,
    /// Configuration fingerprint both sides must share.
    pub fingerprint: u64,
    /// How long to wait for the peer's hello answer, ns.
    pub connect_timeout_ns: u64,
    /// The command that starts the peer, for the error message.
    pub peer_command: &'static str,
    /// The fingerprinted values, in the order of the `wire::*_fields` lists; the hello
    /// carries them so a mismatch names the differing key (empty: only the hashes).
    pub fields: Vec<FingerprintField>,
    /// The stop flag the hello wait polls ([`crate::process::stop_flag`] in a command): a
    /// stop signal while waiting for the peer ends the wait at once.
    pub stop: &'static AtomicBool,
}

impl ExchangeSpec {
    /// The exchange of a runner link with its `peer` (the controller or the rig).
    pub fn to_peer(link: &ShmLinkConfig, peer: Role, fingerprint: u64) -> Self {
        let names = ServiceNames::new(&link.bench_id);
        let (request_service, answer_service, peer_command) = match peer {
            Role::Rig => (
                names.rig_command,
                names.rig_feedback,
                "rt-runner shm-rig CONFIG",
            ),
            _ => (
                names.controller_sensor,
                names.controller_command,
                "rt-runner controller CONFIG",
            ),
        };
        Self {
            bench_id: link.bench_id.clone(),
            request_service,
            answer_service,
            peer,
            fingerprint,
            connect_timeout_ns: link.connect_timeout_ms * 1_000_000,
            peer_command,
            fields: match peer {
                Role::Rig => link.rig_fields.clone(),
                _ => link.controller_fields.clone(),
            },
            stop: crate::process::stop_flag(),
        }
    }
}

/// Ports of one exchange, created on (and bound to) the calling thread.
pub struct Exchange<Req: Wire, Ans: Wire> {
    /// Request publisher.
    pub publisher: Publisher<Ipc, Req, ()>,
    /// Answer subscriber.
    pub subscriber: Subscriber<Ipc, Ans, ()>,
    /// Wakes a blocked peer.
    pub notifier: Notifier<Ipc>,
    /// The answer service (liveness queries and cleanup).
    pub answer_svc: PubSub<Ans>,
    _event: EventFactory<Ipc>,
    _request_svc: PubSub<Req>,
    _node: Node<Ipc>,
    /// Names and limits.
    pub spec: ExchangeSpec,
    /// Liveness verdicts from the watcher thread.
    pub peer: PeerHandle,
    /// Set by the link while its last request is unanswered.
    pub answer_pending: bool,
    stopped: bool,
}

impl<Req: Wire, Ans: Wire> Exchange<Req, Ans> {
    /// Opens the services, takes the request publisher and runs the hello handshake:
    /// returns once the peer answered with the same configuration fingerprint.
    pub fn connect(spec: ExchangeSpec, peer: PeerHandle) -> Result<Self, ConnectError> {
        let node = create_node(Role::Runner, &spec.bench_id)?;
        let request_svc = open_pubsub::<Req>(&node, &spec.request_service)?;
        let answer_svc = open_pubsub::<Ans>(&node, &spec.answer_service)?;
        let publisher =
            acquire_publisher(&request_svc, Role::Runner, &spec.bench_id).map_err(|e| match e {
                AcquireError::InUse(s) => ConnectError::InUse(s),
                AcquireError::Failed(s) => ConnectError::Service(ServiceError::Failed(s)),
            })?;
        let subscriber = answer_svc
            .subscriber_builder()
            .buffer_size(4)
            .create()
            .map_err(|e| {
                ServiceError::Failed(format!(
                    "cannot subscribe to {}: {e:?}",
                    spec.answer_service
                ))
            })?;
        let event = open_event(&node, &spec.request_service)?;
        let notifier = event.notifier_builder().create().map_err(|e| {
            ServiceError::Failed(format!("cannot notify on {}: {e:?}", spec.request_service))
        })?;
        let mut x = Self {
            publisher,
            subscriber,
            notifier,
            answer_svc,
            _event: event,
            _request_svc: request_svc,
            _node: node,
            spec,
            peer,
            answer_pending: false,
            stopped: false,
        };
        x.hello()?;
        Ok(x)
    }

    fn send_control(&self, seq: u64, flags: u32) -> Result<(), ServiceError> {
        let sample = if flags & FLAG_HELLO != 0 {
            Req::hello(seq, self.spec.fingerprint, &self.spec.fields)
        } else {
            Req::control(seq, flags, self.spec.fingerprint)
        };
        self.publisher.send_copy(sample).map_err(|e| {
            ServiceError::Failed(format!(
                "cannot publish on {}: {e:?}",
                self.spec.request_service
            ))
        })?;
        let _ = self.notifier.notify();
        Ok(())
    }

    fn hello(&mut self) -> Result<(), ConnectError> {
        let s = &self.spec;
        let t0 = monotonic_now_ns();
        let mut n = 0u64;
        let mut last_sent = 0u64;
        let mut told = false;
        loop {
            if s.stop.load(Ordering::Relaxed) {
                return Err(ConnectError::Interrupted {
                    peer: s.peer.as_str(),
                    bench_id: s.bench_id.clone(),
                });
            }
            let now = monotonic_now_ns();
            if !told && now.saturating_sub(t0) > 1_000_000_000 {
                told = true;
                crate::process::stderr_line(format_args!(
                    "rt-runner: shm: waiting for the {} of bench '{}' (start `{}`)",
                    s.peer.as_str(),
                    s.bench_id,
                    s.peer_command
                ));
            }
            if now.saturating_sub(t0) > s.connect_timeout_ns {
                return Err(ConnectError::NoPeer(format!(
                    "no {} answered for bench '{}' within {:.1} s (service {}, payloads {} and {}, wire ABI version {ABI_VERSION}: a peer built for another ABI cannot open them); start `{}` with the same config",
                    s.peer.as_str(),
                    s.bench_id,
                    s.connect_timeout_ns as f64 * 1e-9,
                    s.request_service,
                    Req::wire_type_name(),
                    Ans::wire_type_name(),
                    s.peer_command,
                )));
            }
            // One hello per millisecond: the peer may not be subscribed yet, and with
            // history 0 an early hello is simply lost.
            if now.saturating_sub(last_sent) >= 1_000_000 {
                self.send_control(HELLO_SEQ_BASE + n, FLAG_HELLO)?;
                n += 1;
                last_sent = now;
            }
            while let Ok(Some(a)) = self.subscriber.receive() {
                if a.flags() & FLAG_HELLO == 0 {
                    continue;
                }
                if a.abi_version() != ABI_VERSION {
                    let pid = publisher_identity(&self.answer_svc).map_or(0, |(_, p)| p);
                    return Err(ConnectError::Mismatch(abi_mismatch(
                        a.abi_version(),
                        &format!(
                            "the {} of bench '{}' (pid {pid})",
                            s.peer.as_str(),
                            s.bench_id
                        ),
                        "this runner",
                    )));
                }
                if a.fingerprint() != s.fingerprint {
                    let pid = publisher_identity(&self.answer_svc).map_or(0, |(_, p)| p);
                    let there = format!("in the {}", s.peer.as_str());
                    let what = first_difference(&s.fields, &a.hello_values(), "here", &there)
                        .unwrap_or_else(|| {
                            format!(
                                "fingerprint {:016x} there, {:016x} here",
                                a.fingerprint(),
                                s.fingerprint
                            )
                        });
                    return Err(ConnectError::Mismatch(format!(
                        "the {} of bench '{}' (pid {pid}) runs with a different configuration: {what}; start it with the same config file",
                        s.peer.as_str(),
                        s.bench_id,
                    )));
                }
                let (id, pid) =
                    publisher_identity(&self.answer_svc).ok_or_else(|| ConnectError::PeerLeft {
                        peer: s.peer.as_str(),
                        bench_id: s.bench_id.clone(),
                    })?;
                self.peer.register(id, pid);
                // Let the echoes of the other hellos arrive, then drop them before cycle 0.
                std::thread::sleep(Duration::from_millis(3));
                while let Ok(Some(_)) = self.subscriber.receive() {}
                return Ok(());
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }

    /// Ends the exchange: a stop sample, and up to 200 ms for the peer's ack so it exits
    /// cleanly; a dead peer's stale resources are removed afterwards. Idempotent.
    pub fn stop(&mut self) {
        if self.stopped {
            return;
        }
        self.stopped = true;
        let name = node_name(self.spec.peer, &self.spec.bench_id);
        if !self.peer.is_lost() && self.answer_pending {
            // The run ended while answers were missing (e.g. the miss limit tripped
            // before the watcher's verdict): classify now, off the loop, so the reason
            // is stated.
            self.peer
                .set_lost(peer_state(&self.answer_svc, &name, false));
        }
        self.peer.retire();
        if !self.peer.is_lost() {
            let _ = self.send_control(STOP_SEQ, FLAG_STOP);
            let t0 = monotonic_now_ns();
            'wait: while monotonic_now_ns() - t0 < 200_000_000 {
                while let Ok(Some(a)) = self.subscriber.receive() {
                    if a.flags() & FLAG_STOP != 0 {
                        break 'wait;
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        if self.peer.is_lost() {
            let _ = peer_state(&self.answer_svc, &name, true);
        }
    }
}

/// The exchange and its peer, for a link's end-of-run statistics.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PeerStats {
    /// Always "iceoryx2".
    pub transport: &'static str,
    /// Bench id.
    pub bench_id: String,
    /// Request and answer service names.
    pub services: [String; 2],
    /// The peer process.
    pub peer_pid: u32,
    /// The peer's liveness verdict.
    pub peer_state: &'static str,
    /// Liveness queries made.
    pub liveness_queries: u64,
}

impl<Req: Wire, Ans: Wire> Exchange<Req, Ans> {
    /// The statistics every shm link reports.
    pub fn peer_stats(&self) -> PeerStats {
        PeerStats {
            transport: "iceoryx2",
            bench_id: self.spec.bench_id.clone(),
            services: [
                self.spec.request_service.clone(),
                self.spec.answer_service.clone(),
            ],
            peer_pid: self.peer.pid(),
            peer_state: self.peer.state().as_str(),
            liveness_queries: self.peer.queries(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stop during a wait is a stop (128 + N), whether it ended the hello or a service's
    /// retries; the other failures to connect are refusals (2), with their message.
    #[test]
    fn connect_errors_carry_their_exit_code() {
        let stop = ConnectError::Interrupted {
            peer: "rig",
            bench_id: "b1".into(),
        };
        assert_eq!(stop.exit(), Exit::Interrupted);
        assert_eq!(
            CmdError::from(stop).msg,
            "stopped by a signal while waiting for the rig of bench 'b1'; nothing was commanded"
        );
        let retries = ConnectError::Service(ServiceError::Interrupted("x".into()));
        assert_eq!(CmdError::from(retries).exit, Exit::Interrupted);
        for e in [
            ConnectError::Service(ServiceError::Failed("x".into())),
            ConnectError::InUse("x".into()),
            ConnectError::NoPeer("x".into()),
            ConnectError::Mismatch("x".into()),
            ConnectError::PeerLeft {
                peer: "controller",
                bench_id: "b1".into(),
            },
        ] {
            assert_eq!(CmdError::from(e).exit, Exit::Refused);
        }
    }
}
