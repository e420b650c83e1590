//! [`CanActuators`]: the rig over CAN as an [`ActuatorLink`].
//!
//! Per cycle the bench calls [`ActuatorLink::read_feedback`] (feedback answering the
//! previous command) and then [`ActuatorLink::write_command`]. The rig answers every
//! command frame with one feedback frame of the same axle, so the link knows how many
//! answers it is owed; a feedback frame is *fresh* only if it settles the last one.
//! E2E alive counters tell how many frames the rig sent in between (lost frames count,
//! corrupted ones are covered by the next counter jump), so answers that arrive after
//! their cycle are recognised as stale instead of being mistaken for the newest one.

use can_protocol::{
    ActuatorCommand as CommandMsg, ActuatorFeedback as FeedbackMsg, ActuatorMode, AliveCounter,
    Axle, CanFrame, CanIdMap, E2eChecker, E2eSmConfig, E2eSmState, E2eStateMachine, E2eStatus,
    FrameKind, Node, NodeState, NodeStatus,
};
use controller::{ActuatorCommand, CommandEnvelope, HydraulicPressure};

use crate::log::mcap::LogSink;
use crate::log::record::{LogMessage, RawCanRecord};
use crate::rt::monotonic_now_ns;
use crate::transport::{
    measured_round_trip_ns as round_trip, ActuatorFeedback, ActuatorLink, LinkFault, LinkStats,
    RigHeartbeat, RigMode, RigReport, RigState,
};

use super::socket::{FrameIo, RecvEvent, SendError};

/// E2E check statuses, counted by kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct E2eCounts {
    /// `Initial`.
    pub initial: u64,
    /// `Ok`.
    pub ok: u64,
    /// `OkSomeLost`.
    pub ok_some_lost: u64,
    /// `Repeated`.
    pub repeated: u64,
    /// `WrongSequence`.
    pub wrong_sequence: u64,
    /// `WrongCrc`.
    pub wrong_crc: u64,
    /// `NoNewData`.
    pub no_new_data: u64,
}

impl E2eCounts {
    pub(crate) fn add(&mut self, s: E2eStatus) {
        let c = match s {
            E2eStatus::Initial => &mut self.initial,
            E2eStatus::Ok => &mut self.ok,
            E2eStatus::OkSomeLost => &mut self.ok_some_lost,
            E2eStatus::Repeated => &mut self.repeated,
            E2eStatus::WrongSequence => &mut self.wrong_sequence,
            E2eStatus::WrongCrc => &mut self.wrong_crc,
            E2eStatus::NoNewData => &mut self.no_new_data,
        };
        *c += 1;
    }

    /// Statuses that are E2E errors (`WrongCrc` + `WrongSequence`).
    pub fn errors(&self) -> u64 {
        self.wrong_crc + self.wrong_sequence
    }
}

/// Everything the CAN link counts, for the end-of-run summary (never logged per cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct CanCounters {
    /// Frames sent (commands and status).
    pub frames_tx: u64,
    /// Frames received (any kind, error frames excluded).
    pub frames_rx: u64,
    /// ActuatorCommand frames sent.
    pub commands_tx: u64,
    /// RunnerStatus frames sent.
    pub status_tx: u64,
    /// ActuatorFeedback frames received.
    pub feedback_rx: u64,
    /// RigStatus frames received.
    pub rig_status_rx: u64,
    /// Frames with an ID the filter should have kept out (expected 0).
    pub rx_unexpected: u64,
    /// E2E statuses of the ActuatorFeedback frames (both axles).
    pub e2e_feedback: E2eCounts,
    /// E2E statuses of the RigStatus frames.
    pub e2e_rig_status: E2eCounts,
    /// Valid feedback that answered an older command (arrived after its cycle).
    pub stale_feedback: u64,
    /// Feedback with a good CRC whose signals were out of range.
    pub decode_errors: u64,
    /// Feedback rejected because the E2E state machine was not valid.
    pub sm_not_valid: u64,
    /// Cycles the E2E state machine of an axle entered `Invalid`.
    pub sm_invalid_entries: u64,
    /// Error frames received (all classes).
    pub error_frames: u64,
    /// Bus-off error frames.
    pub bus_off: u64,
    /// Error-passive reports.
    pub error_passive: u64,
    /// Error-warning reports.
    pub error_warning: u64,
    /// Controller-restarted reports.
    pub controller_restarted: u64,
    /// Transmit attempts that found the queue full (`ENOBUFS`/`EAGAIN`).
    pub tx_queue_full: u64,
    /// Frames that could not be sent at all.
    pub tx_failed: u64,
    /// Commands the link's own envelope guard had to change (expected 0: the bench's
    /// envelope already limits them).
    pub guard_adjusted: u64,
    /// Raw-frame records overwritten before anyone drained them.
    pub frame_ring_overflow: u64,
    /// Rig status reported `Fault`.
    pub rig_fault_reports: u64,
    /// Rig status reported `SafeState`.
    pub rig_safe_state_reports: u64,
}

impl CanCounters {
    /// One-line summary for the end-of-run report.
    pub fn summary_line(&self) -> String {
        let e = &self.e2e_feedback;
        format!(
            "can: tx {} rx {} (feedback {}, rig status {}, unexpected {}); e2e ok {} initial {} some-lost {} repeated {} \
             wrong-seq {} wrong-crc {} no-data {}; stale {} decode-err {} sm-not-valid {}; error frames {} (bus-off {} \
             passive {} warning {} restarted {}); tx queue full {} tx failed {}; guard {}",
            self.frames_tx,
            self.frames_rx,
            self.feedback_rx,
            self.rig_status_rx,
            self.rx_unexpected,
            e.ok,
            e.initial,
            e.ok_some_lost,
            e.repeated,
            e.wrong_sequence,
            e.wrong_crc,
            e.no_new_data,
            self.stale_feedback,
            self.decode_errors,
            self.sm_not_valid,
            self.error_frames,
            self.bus_off,
            self.error_passive,
            self.error_warning,
            self.controller_restarted,
            self.tx_queue_full,
            self.tx_failed,
            self.guard_adjusted
        )
    }
}

/// Why the link declared the rig lost (sticky for the rest of the run).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerLostCause {
    /// The CAN controller went bus-off.
    BusOff,
    /// The interface went down or the socket failed (errno).
    InterfaceDown(i32),
    /// The rig reported `Fault` in its status, or the fault flag in its feedback.
    RigFault,
    /// The rig's status frames stopped (after at least one was seen).
    RigHeartbeatLost,
}

impl PeerLostCause {
    /// Machine name, for logs and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            PeerLostCause::BusOff => "bus_off",
            PeerLostCause::InterfaceDown(_) => "interface_down",
            PeerLostCause::RigFault => "rig_fault",
            PeerLostCause::RigHeartbeatLost => "rig_heartbeat_lost",
        }
    }
}

/// Receive events handled per `read_feedback` at most (the rest wait for the next cycle).
const MAX_EVENTS_PER_CYCLE: u32 = 64;

/// Heartbeats in a row with a repeated alive counter before the heartbeat counts as stuck.
const RIG_STATUS_MAX_REPEATS: u32 = 3;

/// The wire's pressure state as the interlocks' type.
fn pressure_of(p: can_protocol::HydraulicPressure) -> HydraulicPressure {
    match p {
        can_protocol::HydraulicPressure::Off => HydraulicPressure::Off,
        can_protocol::HydraulicPressure::Low => HydraulicPressure::Low,
        can_protocol::HydraulicPressure::High => HydraulicPressure::High,
    }
}

/// Capacity of the raw-frame ring ([`CanActuators::drain_frames`]): a few cycles' worth.
pub const FRAME_RING_CAPACITY: usize = 256;

/// Fixed ring of raw frames for the MCAP `/can/frames` channel; overwrites the oldest.
#[derive(Debug, Clone)]
pub struct FrameRing {
    buf: [RawCanRecord; FRAME_RING_CAPACITY],
    head: usize,
    len: usize,
}

impl Default for FrameRing {
    fn default() -> Self {
        Self {
            buf: [RawCanRecord::default(); FRAME_RING_CAPACITY],
            head: 0,
            len: 0,
        }
    }
}

impl FrameRing {
    /// Appends; returns false if the oldest record was overwritten.
    pub fn push(&mut self, r: RawCanRecord) -> bool {
        let idx = (self.head + self.len) % FRAME_RING_CAPACITY;
        self.buf[idx] = r;
        if self.len == FRAME_RING_CAPACITY {
            self.head = (self.head + 1) % FRAME_RING_CAPACITY;
            false
        } else {
            self.len += 1;
            true
        }
    }

    /// Hands every record to `f`, oldest first, and empties the ring.
    pub fn drain(&mut self, mut f: impl FnMut(RawCanRecord)) {
        while self.len > 0 {
            f(self.buf[self.head]);
            self.head = (self.head + 1) % FRAME_RING_CAPACITY;
            self.len -= 1;
        }
    }

    /// Records held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True if empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// RunnerStatus `fault_code` once the bench latched a fault of its own (a trip, a lost
/// controller, …): the reason is in the run's `/fault` log. Codes below it name a lost
/// rig ([`PeerLostCause`] + 1).
pub const RUNNER_FAULT_CODE_TRIPPED: u16 = 0x100;

/// Link parameters (resolved from the bench config by [`super::open`]).
#[derive(Debug, Clone, Copy)]
pub struct CanLinkConfig {
    /// The ID map.
    pub ids: CanIdMap,
    /// Largest accepted alive-counter jump of the feedback (1..=14).
    pub max_delta_counter: u8,
    /// E2E state machine per feedback ID.
    pub sm: E2eSmConfig,
    /// Force limit, N (the guard envelope).
    pub max_force_n: f64,
    /// Slew limit, N/s (the guard envelope).
    pub max_slew_n_per_s: f64,
    /// Cycle period, s.
    pub dt_s: f64,
    /// RunnerStatus period, in cycles.
    pub status_every_cycles: u64,
    /// Rig status silence after which the rig counts as lost, ns (0 disables).
    pub rig_status_timeout_ns: u64,
    /// How long one command transmit may wait for room in the queue, ns.
    pub tx_retry_ns: u64,
}

impl CanLinkConfig {
    /// Defaults for a given map, limits and period: counter jumps up to 3, the protocol
    /// crate's default state machine (window 8, ≥ 6 OK, ≤ 1 error), status every 100 ms,
    /// rig lost after 1 s of status silence.
    pub fn new(ids: CanIdMap, max_force_n: f64, max_slew_n_per_s: f64, dt_s: f64) -> Self {
        Self {
            ids,
            max_delta_counter: 3,
            sm: E2eSmConfig::DEFAULT,
            max_force_n,
            max_slew_n_per_s,
            dt_s,
            status_every_cycles: ((0.1 / dt_s).round() as u64).max(1),
            rig_status_timeout_ns: 1_000_000_000,
            tx_retry_ns: 50_000,
        }
    }
}

/// One axle's receive state.
#[derive(Debug, Clone, Copy)]
struct AxleRx {
    checker: E2eChecker,
    sm: E2eStateMachine,
    /// Commands sent whose answers have not been accounted for.
    owed: u64,
    /// When the newest command went out (CLOCK_MONOTONIC; its answer's round trip), ns.
    sent_ns: u64,
}

/// What one axle produced in the current `read_feedback`.
#[derive(Debug, Clone, Copy, Default)]
struct AxleCycle {
    seen: bool,
    error: bool,
    fresh_force_n: Option<f64>,
    /// When the fresh answer was read, ns.
    received_ns: Option<u64>,
}

/// The hydraulic rig over SocketCAN.
pub struct CanActuators<S: FrameIo = super::socket::RawCanSocket> {
    io: S,
    cfg: CanLinkConfig,
    cmd_ids: [u16; 2],
    fb_ids: [u16; 2],
    rig_status_id: u16,
    cmd_counter: [AliveCounter; 2],
    status_counter: AliveCounter,
    axles: [AxleRx; 2],
    rig_status_checker: E2eChecker,
    rig_status_last_ns: Option<u64>,
    rig_state: Option<NodeState>,
    /// What the rig last said about itself (feedback flags and heartbeat).
    rig_report: RigReport,
    /// Consecutive heartbeats with a repeated alive counter.
    rig_status_repeats: u32,
    /// Pressure per axle; the report carries the worse.
    axle_pressure: [HydraulicPressure; 2],
    guard: CommandEnvelope,
    commands_sent: u64,
    last_enabled: bool,
    /// A Force command has gone out in this session: from then on an answer is paired
    /// with its command strictly (see `on_feedback`).
    force_sent: bool,
    peer_lost: Option<PeerLostCause>,
    /// The bench latched a fault ([`ActuatorLink::report_fault`]).
    runner_fault: bool,
    /// A RunnerStatus goes out with the next command, whatever the cycle.
    status_due: bool,
    counters: CanCounters,
    ring: FrameRing,
    sink: Option<LogSink>,
    capture: bool,
    start_ns: u64,
    last_command_frames: [CanFrame; 2],
    /// The round trip of the fresh answers of the last `read_feedback`, ns.
    round_trip_ns: Option<u64>,
}

impl CanActuators {
    /// Opens the rig link of `cfg` over SocketCAN (same as [`super::open`]).
    pub fn open(cfg: &crate::config::BenchConfig) -> Result<Self, super::CanError> {
        super::open(cfg)
    }
}

impl<S: FrameIo> CanActuators<S> {
    /// A link over `io`.
    pub fn new(io: S, cfg: CanLinkConfig) -> Result<Self, super::CanError> {
        let ids = cfg.ids;
        let checker = |k| E2eChecker::for_kind(k, cfg.max_delta_counter);
        let sm = E2eStateMachine::new(cfg.sm)?;
        let axle = |a| -> Result<AxleRx, super::CanError> {
            Ok(AxleRx {
                checker: checker(FrameKind::ActuatorFeedback(a))?,
                sm,
                owed: 0,
                sent_ns: 0,
            })
        };
        let guard = CommandEnvelope::new(cfg.max_force_n, cfg.max_slew_n_per_s, cfg.dt_s)
            .map_err(super::CanError::Envelope)?;
        Ok(Self {
            io,
            cmd_ids: Axle::ALL.map(|a| ids.id(FrameKind::ActuatorCommand(a))),
            fb_ids: Axle::ALL.map(|a| ids.id(FrameKind::ActuatorFeedback(a))),
            rig_status_id: ids.id(FrameKind::Status(Node::Rig)),
            cmd_counter: [AliveCounter::ZERO; 2],
            status_counter: AliveCounter::ZERO,
            axles: [axle(Axle::Front)?, axle(Axle::Rear)?],
            rig_status_checker: checker(FrameKind::Status(Node::Rig))?,
            rig_status_last_ns: None,
            rig_state: None,
            rig_report: RigReport::default(),
            rig_status_repeats: 0,
            axle_pressure: [HydraulicPressure::Off; 2],
            guard,
            commands_sent: 0,
            last_enabled: false,
            force_sent: false,
            peer_lost: None,
            runner_fault: false,
            status_due: false,
            counters: CanCounters::default(),
            ring: FrameRing::default(),
            sink: None,
            capture: true,
            start_ns: monotonic_now_ns(),
            last_command_frames: [CanFrame::default(); 2],
            round_trip_ns: None,
            cfg,
        })
    }

    /// Counters so far.
    pub fn counters(&self) -> &CanCounters {
        &self.counters
    }

    /// Why the rig counts as lost, if it does.
    pub fn peer_lost(&self) -> Option<PeerLostCause> {
        self.peer_lost
    }

    /// E2E state machine state of each feedback ID.
    pub fn e2e_states(&self) -> [E2eSmState; 2] {
        [self.axles[0].sm.state(), self.axles[1].sm.state()]
    }

    /// The last rig status seen.
    pub fn rig_state(&self) -> Option<NodeState> {
        self.rig_state
    }

    /// The frame transport.
    pub fn io(&self) -> &S {
        &self.io
    }

    /// The frame transport, mutably (tests inject faults through it).
    pub fn io_mut(&mut self) -> &mut S {
        &mut self.io
    }

    /// The two ActuatorCommand frames of the last `write_command` (the latency baseline
    /// sends the same bytes).
    pub fn last_command_frames(&self) -> [CanFrame; 2] {
        self.last_command_frames
    }

    /// Sends every raw frame straight to the MCAP logger instead of the ring.
    pub fn set_frame_sink(&mut self, sink: Option<LogSink>) {
        self.sink = sink;
    }

    /// Whether raw frames are kept at all (ring or sink); on by default. Tools that never
    /// drain the ring turn it off.
    pub fn set_frame_capture(&mut self, on: bool) {
        self.capture = on;
    }

    /// Hands the raw frames collected since the last call to `f` (oldest first). The
    /// ring holds [`FRAME_RING_CAPACITY`] records; drain it every cycle or two.
    pub fn drain_frames(&mut self, f: impl FnMut(RawCanRecord)) {
        self.ring.drain(f);
    }

    fn record(&mut self, frame: &CanFrame, t_ns: u64, tx: bool) {
        if !self.capture {
            return;
        }
        let r = RawCanRecord {
            t_mono_ns: t_ns,
            id: frame.id,
            dlc: frame.dlc,
            data: frame.data,
            tx,
        };
        match &self.sink {
            Some(sink) => {
                sink.push(LogMessage::CanFrame(r));
            }
            None => {
                if !self.ring.push(r) {
                    self.counters.frame_ring_overflow += 1;
                }
            }
        }
    }

    fn lose_peer(&mut self, cause: PeerLostCause) {
        self.peer_lost.get_or_insert(cause);
    }

    fn send_frame(&mut self, frame: &CanFrame, retry: bool) -> Result<(), SendError> {
        let mut result = self.io.send(frame);
        if result == Err(SendError::QueueFull) {
            self.counters.tx_queue_full += 1;
            if retry {
                // ENOBUFS clears as the controller drains its queue; a bounded busy wait
                // (default 50 µs) costs less than losing the command.
                let until = monotonic_now_ns() + self.cfg.tx_retry_ns;
                while result == Err(SendError::QueueFull) && monotonic_now_ns() < until {
                    std::hint::spin_loop();
                    result = self.io.send(frame);
                }
                if result == Err(SendError::QueueFull) {
                    self.counters.tx_queue_full += 1;
                }
            }
        }
        match result {
            Ok(()) => {
                self.counters.frames_tx += 1;
                self.record(frame, monotonic_now_ns(), true);
            }
            Err(SendError::Down(e)) => {
                self.counters.tx_failed += 1;
                self.lose_peer(PeerLostCause::InterfaceDown(e));
            }
            Err(_) => self.counters.tx_failed += 1,
        }
        result
    }

    fn on_feedback(&mut self, i: usize, frame: &CanFrame, t_ns: u64, cyc: &mut [AxleCycle; 2]) {
        self.counters.feedback_rx += 1;
        cyc[i].seen = true;
        let ax = &mut self.axles[i];
        let before = ax.checker.last_counter();
        let status = ax.checker.check(Some(frame));
        self.counters.e2e_feedback.add(status);
        let was_invalid = ax.sm.state() == E2eSmState::Invalid;
        let state = ax.sm.update(status);
        if state == E2eSmState::Invalid && !was_invalid {
            self.counters.sm_invalid_entries += 1;
        }
        // How many rig frames this one accounts for.
        let frames = match status {
            E2eStatus::Initial | E2eStatus::Ok | E2eStatus::Repeated => 1,
            E2eStatus::OkSomeLost => match (before, ax.checker.last_counter()) {
                (Some(b), Some(now)) => u64::from(now.delta_from(b)),
                _ => 1,
            },
            // The counter says nothing usable: resynchronise on this frame as the answer
            // to the newest command (the cycle is reported invalid anyway).
            E2eStatus::WrongSequence => ax.owed,
            // Not counted: the next valid frame's counter jump covers it.
            E2eStatus::WrongCrc | E2eStatus::NoNewData => 0,
        };
        ax.owed = ax.owed.saturating_sub(frames);
        if status.is_error() {
            cyc[i].error = true;
            return;
        }
        if !status.is_new_valid_data() {
            return;
        }
        if ax.owed > 0 {
            // Answers carry no echo of their command: they are paired by count. A rig
            // that drops a command without answering leaves every later answer one
            // behind, and nothing fresh ever arrives. That happens at the start of every
            // session but the rig's first: the new session's alive counter starts again,
            // and the rig's E2E check takes its first command as a sequence error (it
            // resynchronises, and does not act on it). Before any Force command the
            // pairing does not matter (every command is Disabled), so one answer owed
            // is taken as the answer to the newest command. Under force control the
            // pairing stays strict: a late answer is stale, never fresh.
            if ax.owed == 1 && !self.force_sent {
                ax.owed = 0;
            } else {
                self.counters.stale_feedback += 1;
                return;
            }
        }
        let usable =
            ax.sm.is_valid() || (ax.sm.state() == E2eSmState::Init && ax.sm.error_count() == 0);
        let msg = match FeedbackMsg::decode(&self.cfg.ids, frame) {
            Ok((m, _)) => m,
            Err(_) => {
                self.counters.decode_errors += 1;
                cyc[i].error = true;
                return;
            }
        };
        if msg.flags.fault {
            self.lose_peer(PeerLostCause::RigFault);
        }
        if !usable {
            self.counters.sm_not_valid += 1;
            cyc[i].error = true;
            return;
        }
        cyc[i].fresh_force_n = Some(msg.measured_force_n);
        // Strictly paired (above): this answers the newest command.
        cyc[i].received_ns = Some(t_ns);
        let r = &mut self.rig_report;
        r.mode[i] = match msg.mode {
            ActuatorMode::Disabled => RigMode::Disabled,
            ActuatorMode::Force => RigMode::Force,
            ActuatorMode::SafeRamp => RigMode::SafeRamp,
        };
        r.enabled[i] = msg.flags.enabled;
        r.displacement_m[i] = msg.displacement_m;
        r.overtravel[i] = msg.flags.overtravel;
        self.axle_pressure[i] = pressure_of(msg.flags.pressure);
        r.pressure = self.axle_pressure[0].min(self.axle_pressure[1]);
    }

    fn on_rig_status(&mut self, frame: &CanFrame, t_ns: u64) {
        self.counters.rig_status_rx += 1;
        let status = self.rig_status_checker.check(Some(frame));
        self.counters.e2e_rig_status.add(status);
        if status == E2eStatus::Repeated {
            // A rig whose heartbeat counter stops is a rig whose controller stopped.
            self.rig_status_repeats += 1;
            self.rig_report.heartbeat.stuck = self.rig_status_repeats >= RIG_STATUS_MAX_REPEATS;
        }
        if !status.is_new_valid_data() {
            return;
        }
        if let Ok((s, _)) = NodeStatus::decode(&self.cfg.ids, frame) {
            self.rig_status_last_ns = Some(t_ns);
            self.rig_state = Some(s.state);
            self.rig_status_repeats = 0;
            self.rig_report.heartbeat = RigHeartbeat {
                state: match s.state {
                    NodeState::Init => RigState::Init,
                    NodeState::Running => RigState::Running,
                    NodeState::SafeState => RigState::SafeState,
                    NodeState::Fault => RigState::Fault,
                },
                received_ns: t_ns,
                estop: s.estop,
                stuck: false,
            };
            match s.state {
                NodeState::Fault => {
                    self.counters.rig_fault_reports += 1;
                    self.lose_peer(PeerLostCause::RigFault);
                }
                NodeState::SafeState => self.counters.rig_safe_state_reports += 1,
                NodeState::Init | NodeState::Running => {}
            }
        }
    }

    fn on_event(&mut self, ev: RecvEvent, cyc: &mut [AxleCycle; 2]) -> bool {
        match ev {
            RecvEvent::Frame(frame, t_ns) => {
                self.counters.frames_rx += 1;
                self.record(&frame, t_ns, false);
                if frame.id == self.fb_ids[0] {
                    self.on_feedback(0, &frame, t_ns, cyc);
                } else if frame.id == self.fb_ids[1] {
                    self.on_feedback(1, &frame, t_ns, cyc);
                } else if frame.id == self.rig_status_id {
                    self.on_rig_status(&frame, t_ns);
                } else {
                    self.counters.rx_unexpected += 1;
                }
                true
            }
            RecvEvent::Error(e) => {
                self.counters.error_frames += 1;
                if e.is_bus_off() {
                    self.counters.bus_off += 1;
                    self.lose_peer(PeerLostCause::BusOff);
                }
                if e.is_error_passive() {
                    self.counters.error_passive += 1;
                }
                if e.is_error_warning() {
                    self.counters.error_warning += 1;
                }
                if e.is_restarted() {
                    self.counters.controller_restarted += 1;
                }
                true
            }
            RecvEvent::Unexpected => {
                self.counters.rx_unexpected += 1;
                true
            }
            RecvEvent::Timeout => false,
            RecvEvent::Down(e) => {
                self.lose_peer(PeerLostCause::InterfaceDown(e));
                false
            }
        }
    }
}

impl<S: FrameIo> ActuatorLink for CanActuators<S> {
    fn read_feedback(
        &mut self,
        _cycle: u64,
        deadline_ns: u64,
    ) -> Result<ActuatorFeedback, LinkFault> {
        let mut cyc = [AxleCycle::default(); 2];
        self.round_trip_ns = None;
        let read_start_ns = monotonic_now_ns();
        // Before the first command nothing is owed: the actuators rest at zero force.
        // Still look at what is queued (rig status, error frames).
        let waiting = |c: &[AxleCycle; 2], a: &[AxleRx; 2]| {
            (0..2).any(|i| a[i].owed > 0 && c[i].fresh_force_n.is_none())
        };
        let mut events = 0;
        loop {
            // Wait for owed answers; once they are in, only drain what is already queued.
            let until = if waiting(&cyc, &self.axles) {
                deadline_ns
            } else {
                0
            };
            let ev = self.io.recv_until(until);
            if !self.on_event(ev, &mut cyc) {
                break;
            }
            events += 1;
            // A babbling node sending our IDs must not hold the cycle. Only the count
            // bounds it: past the deadline `recv_until` no longer waits, and what is
            // already queued must still be read (a late wake-up finds both answers
            // there; stopping after the first lost the second, found in the guest).
            if events >= MAX_EVENTS_PER_CYCLE {
                break;
            }
        }
        for (ax, c) in self.axles.iter_mut().zip(&cyc) {
            if !c.seen {
                let s = ax.checker.check(None);
                self.counters.e2e_feedback.add(s);
                let was_invalid = ax.sm.state() == E2eSmState::Invalid;
                if ax.sm.update(s) == E2eSmState::Invalid && !was_invalid {
                    self.counters.sm_invalid_entries += 1;
                }
            }
        }
        if self.cfg.rig_status_timeout_ns > 0 {
            if let Some(t) = self.rig_status_last_ns {
                if monotonic_now_ns().saturating_sub(t) > self.cfg.rig_status_timeout_ns {
                    self.lose_peer(PeerLostCause::RigHeartbeatLost);
                }
            }
        }
        if self.peer_lost.is_some() {
            return Err(LinkFault::PeerLost);
        }
        if self.commands_sent == 0 {
            return Ok(ActuatorFeedback::default());
        }
        if cyc.iter().any(|c| c.error) {
            return Err(LinkFault::Invalid);
        }
        let (p, start) = ((self.cfg.dt_s * 1e9) as u64, read_start_ns);
        let rtt =
            |c: &AxleCycle, a: &AxleRx| c.received_ns.map(|rx| round_trip(a.sent_ns, rx, start, p));
        self.round_trip_ns = rtt(&cyc[0], &self.axles[0]).max(rtt(&cyc[1], &self.axles[1]));
        match (cyc[0].fresh_force_n, cyc[1].fresh_force_n) {
            (Some(f), Some(r)) => Ok(ActuatorFeedback {
                measured_force_n: [f, r],
                rig: self.rig_report,
            }),
            _ => Err(LinkFault::NoNewData),
        }
    }

    fn write_command(&mut self, cycle: u64, command: &ActuatorCommand) -> Result<(), LinkFault> {
        let mut result = Ok(());
        // A Disabled frame carries the bench's setpoint too: before force control it
        // tracks the measured force, so the first Force frame equals it (bumpless
        // enable). Zeroing it here would make the guard step from 0 instead.
        let request = command.force_n;
        let (guarded, _) = self.guard.apply(request);
        for i in 0..2 {
            // The bench's envelope has the same limits, so only rounding may differ.
            if (guarded[i] - request[i]).abs() > 1e-6 || !request[i].is_finite() {
                self.counters.guard_adjusted += 1;
            }
            // Disabled means the output stage is off now, whatever the setpoint: the
            // bench ramps (mode Force) when it wants a ramp, and disables when it must.
            // The setpoint of a Disabled frame still moves inside the envelope, so a
            // rig that ignores the mode cannot be stepped.
            let mode = if command.enabled[i] {
                ActuatorMode::Force
            } else {
                ActuatorMode::Disabled
            };
            let msg = CommandMsg {
                axle: Axle::ALL[i],
                mode,
                force_setpoint_n: guarded[i],
            };
            let frame = match msg.encode(&self.cfg.ids, self.cmd_counter[i].post_inc()) {
                Ok(f) => f,
                Err(_) => {
                    self.counters.tx_failed += 1;
                    result = Err(LinkFault::TxFailed);
                    continue;
                }
            };
            debug_assert_eq!(frame.id, self.cmd_ids[i]);
            self.last_command_frames[i] = frame;
            match self.send_frame(&frame, true) {
                Ok(()) => {
                    self.counters.commands_tx += 1;
                    self.axles[i].owed += 1;
                    self.axles[i].sent_ns = monotonic_now_ns();
                }
                Err(_) => result = Err(LinkFault::TxFailed),
            }
        }
        self.commands_sent += 1;
        self.last_enabled = command.enabled.iter().any(|&e| e);
        self.force_sent |= self.last_enabled;
        if cycle.is_multiple_of(self.cfg.status_every_cycles) || self.status_due {
            self.status_due = false;
            let fault_code = match self.peer_lost {
                Some(c) => c.discriminant() + 1,
                None if self.runner_fault => RUNNER_FAULT_CODE_TRIPPED,
                None => 0,
            };
            let status = NodeStatus {
                node: Node::Runner,
                state: if self.peer_lost.is_some() || self.runner_fault {
                    NodeState::Fault
                } else if self.last_enabled {
                    NodeState::Running
                } else {
                    NodeState::SafeState
                },
                fault_code,
                uptime_ms: (monotonic_now_ns().saturating_sub(self.start_ns) / 1_000_000) as u32,
                estop: false,
            };
            if let Ok(frame) = status.encode(&self.cfg.ids, self.status_counter.post_inc()) {
                // A lost heartbeat is not worth a retry: the next one follows.
                if self.send_frame(&frame, false).is_ok() {
                    self.counters.status_tx += 1;
                }
            }
        }
        result
    }

    fn round_trip_ns(&self) -> Option<u64> {
        self.round_trip_ns
    }

    fn name(&self) -> &'static str {
        "socketcan"
    }

    fn heartbeat(&self) -> Option<RigHeartbeat> {
        Some(self.rig_report.heartbeat)
    }

    fn report_fault(&mut self) {
        self.runner_fault = true;
        self.status_due = true;
    }

    fn stats(&self) -> LinkStats {
        let [front, rear] = self.e2e_states();
        LinkStats::Can(CanLinkStats {
            counters: self.counters,
            peer_lost: self.peer_lost.map(PeerLostCause::as_str),
            e2e_state: [format!("{front:?}"), format!("{rear:?}")],
            rig_state: self.rig_state.map(|s| s.to_string()),
        })
    }
}

/// End-of-run statistics of [`CanActuators`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct CanLinkStats {
    /// Every counter of the link.
    pub counters: CanCounters,
    /// Why the rig was declared lost, if it was.
    pub peer_lost: Option<&'static str>,
    /// E2E state machine state per axle at the end.
    pub e2e_state: [String; 2],
    /// The rig's last reported state.
    pub rig_state: Option<String>,
}

impl PeerLostCause {
    fn discriminant(self) -> u16 {
        match self {
            PeerLostCause::BusOff => 0,
            PeerLostCause::InterfaceDown(_) => 1,
            PeerLostCause::RigFault => 2,
            PeerLostCause::RigHeartbeatLost => 3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::{Bench, BenchPhase, InProcessBench, SafeReason, SafetyLimits};
    use crate::config::ModelSetup;
    use crate::transport::can::loopback::{LoopbackHandle, LoopbackRig};
    use crate::transport::can::rig_core::{FaultPlan, RigBehaviour, RigCore, SafeCause};
    use crate::transport::can::socket::ErrorFrame;
    use crate::transport::InProcessController;
    use controller::{ActuatorLimits, SkyhookPid};

    const TIMEOUT: u32 = 10;

    fn setup() -> ModelSetup {
        crate::testing::sine_sweep_config().model_setup().unwrap()
    }

    fn link(faults: FaultPlan) -> (CanActuators<LoopbackRig>, LoopbackHandle) {
        link_with(RigBehaviour {
            faults,
            ..Default::default()
        })
    }

    fn link_with(behaviour: RigBehaviour) -> (CanActuators<LoopbackRig>, LoopbackHandle) {
        let ids = CanIdMap::DEFAULT;
        let rig = LoopbackRig::new(
            RigCore::new(ids, ActuatorLimits::PAPER, 1e-3, behaviour),
            true,
        );
        let h = rig.handle();
        (
            CanActuators::new(rig, CanLinkConfig::new(ids, 5000.0, 200_000.0, 1e-3)).unwrap(),
            h,
        )
    }

    type CanBench = Bench<CanActuators<LoopbackRig>, InProcessController>;

    fn bench((link, h): (CanActuators<LoopbackRig>, LoopbackHandle)) -> (CanBench, LoopbackHandle) {
        let s = setup();
        let c = InProcessController(
            SkyhookPid::new(
                s.mode,
                s.error_signal,
                s.gains,
                s.dt_s,
                s.actuator.max_force_n,
            )
            .into(),
        );
        let safety = SafetyLimits {
            feedback_timeout_cycles: TIMEOUT,
            controller_timeout_cycles: 5,
            ..SafetyLimits::default()
        };
        (Bench::new(&s, link, c, safety), h)
    }

    /// Runs until Safe or `max` cycles; returns the first cycle with a safe-state reason.
    fn run_until_safe(b: &mut CanBench, max: u64, mut each: impl FnMut(u64)) -> Option<u64> {
        let mut entered = None;
        for k in 0..max {
            each(k);
            b.cycle(0, u64::MAX);
            if entered.is_none() && b.safe_reason().is_some() {
                entered = Some(k);
            }
            if b.phase() == BenchPhase::Safe {
                break;
            }
        }
        entered
    }

    /// Every command frame: |F| ≤ max, |ΔF| ≤ slew·dt; Disabled frames first (no Force
    /// before the bench is armed), and once Disabled follows Force, never Force again.
    fn check_commands(sent: &[CanFrame]) -> [usize; 2] {
        let ids = CanIdMap::DEFAULT;
        let mut prev = [0.0f64; 2];
        let mut forced = [false; 2];
        let mut disabled_after_force = [false; 2];
        let mut n = [0usize; 2];
        for f in sent {
            if !ids
                .rx_ids(can_protocol::Node::Rig)
                .as_slice()
                .contains(&f.id)
            {
                continue;
            }
            let Ok((c, _)) = CommandMsg::decode(&ids, f) else {
                if f.id == ids.id(can_protocol::FrameKind::Status(can_protocol::Node::Runner)) {
                    continue;
                }
                panic!("an undecodable frame on a command id: {f:?}");
            };
            let i = c.axle.index();
            assert!(
                forced[i] || n[i] > 0 || c.mode == ActuatorMode::Disabled,
                "the first command must be Disabled: {c:?}"
            );
            n[i] += 1;
            assert!(c.force_setpoint_n.abs() <= 5000.0, "{c:?}");
            assert!(
                (c.force_setpoint_n - prev[i]).abs() <= 200.0 + 0.011,
                "{c:?} after {}",
                prev[i]
            );
            match c.mode {
                ActuatorMode::Disabled => disabled_after_force[i] |= forced[i],
                ActuatorMode::Force => {
                    assert!(!disabled_after_force[i], "Force after Disabled");
                    forced[i] = true;
                }
                ActuatorMode::SafeRamp => panic!("the runner never sends SafeRamp: {c:?}"),
            }
            prev[i] = c.force_setpoint_n;
        }
        assert!(
            disabled_after_force.iter().all(|&d| d),
            "never disabled after force control"
        );
        n
    }

    /// Two sessions in a row against one rig (a test plan's steps, or two `run`s against
    /// one rig-sim): the second must reach force control like the first.
    #[test]
    fn a_second_session_against_the_same_rig_reaches_force_control() {
        let (mut first, h) = bench(link(FaultPlan::default()));
        for _ in 0..300 {
            first.cycle(0, u64::MAX);
        }
        assert_eq!(first.phase(), BenchPhase::Active, "first session");
        drop(first);
        let ids = CanIdMap::DEFAULT;
        let link2 = CanActuators::new(
            h.second_session(),
            CanLinkConfig::new(ids, 5000.0, 200_000.0, 1e-3),
        )
        .unwrap();
        let (mut second, _) = bench((link2, h));
        let mut phases = Vec::new();
        for _ in 0..600 {
            second.cycle(0, u64::MAX);
            if phases.last() != Some(&second.phase()) {
                phases.push(second.phase());
            }
        }
        assert_eq!(
            second.phase(),
            BenchPhase::Active,
            "second session: phases {phases:?}, safe reason {:?}",
            second.safe_reason()
        );
    }

    fn assert_trips(faults: FaultPlan, onset: u64, slack: u64) -> CanBench {
        let (mut b, h) = bench(link(faults));
        let entered = run_until_safe(&mut b, 3000, |_| {}).expect("never left Running");
        assert!(
            entered >= onset,
            "tripped at {entered}, before the fault at {onset}"
        );
        assert!(
            entered <= onset + u64::from(TIMEOUT) + slack,
            "tripped at {entered}, fault at {onset}"
        );
        assert_eq!(b.phase(), BenchPhase::Safe);
        assert!(b.safe_reason().unwrap().is_fault());
        check_commands(&h.sent());
        b
    }

    #[test]
    fn closed_loop_over_the_link_matches_in_process() {
        let s = setup();
        let (mut b, _h) = bench(link(FaultPlan::default()));
        let mut reference = InProcessBench::in_process(&s, SafetyLimits::default());
        // Both connect first (the plant waits for force control), then run 3000 steps.
        while b.plant_cycles() < 3000 {
            b.cycle(0, u64::MAX);
        }
        while reference.plant_cycles() < 3000 {
            reference.cycle(0, u64::MAX);
        }
        assert_eq!(b.phase(), BenchPhase::Active);
        assert!(b.counters().connect_cycles >= 20, "{:?}", b.counters());
        assert_eq!(
            b.counters().feedback_missing + b.counters().feedback_invalid,
            0
        );
        let (a, r) = (b.metrics().rms_acc_mps2, reference.metrics().rms_acc_mps2);
        assert!((a / r - 1.0).abs() < 1e-4, "{a} vs {r}");
        let c = b.actuator_link().counters();
        assert_eq!(
            c.stale_feedback + c.guard_adjusted + c.rx_unexpected,
            0,
            "{c:?}"
        );
        assert_eq!(c.commands_tx, 2 * b.cycles());
        let LinkStats::Can(st) = b.actuator_link().stats() else {
            panic!("the CAN link reports CAN statistics");
        };
        assert_eq!(st.counters.commands_tx, 2 * b.cycles());
        assert_eq!(st.e2e_state[0], "Valid");
        assert!(st.peer_lost.is_none());
        assert!(b.metrics().peak_force_n[0] > 1000.0);
    }

    #[test]
    fn stop_answering_trips_within_the_timeout() {
        let b = assert_trips(
            FaultPlan {
                stop_after: Some(400),
                ..Default::default()
            },
            401,
            0,
        );
        assert_eq!(
            b.safe_reason(),
            Some(SafeReason::FeedbackLost(LinkFault::NoNewData))
        );
    }

    #[test]
    fn long_drop_burst_trips_short_one_does_not() {
        assert_trips(
            FaultPlan {
                drop_burst: Some((300, 40)),
                ..Default::default()
            },
            300,
            0,
        );
        let (mut b, _h) = bench(link(FaultPlan {
            drop_burst: Some((300, 4)),
            drop_every: Some(97),
            ..Default::default()
        }));
        assert_eq!(run_until_safe(&mut b, 1500, |_| {}), None);
        assert!(b.counters().feedback_missing >= 4);
        assert!(b.actuator_link().counters().e2e_feedback.ok_some_lost > 0);
    }

    #[test]
    fn corrupt_crc_trips() {
        for every in [1, 2] {
            assert_trips(
                FaultPlan {
                    corrupt_crc_every: Some(every),
                    inject_from: 500,
                    ..Default::default()
                },
                500,
                3,
            );
        }
    }

    #[test]
    fn repeated_counter_trips() {
        // Every second answer stale: the state machine needs 5 cycles to fall below 6 OK
        // in its window of 8, then the supervisor's timeout runs.
        for (every, slack) in [(1, 0), (2, 5)] {
            assert_trips(
                FaultPlan {
                    repeat_counter_every: Some(every),
                    inject_from: 500,
                    ..Default::default()
                },
                500,
                slack,
            );
        }
    }

    #[test]
    fn delay_beyond_the_budget_trips_even_though_frames_keep_coming() {
        let (mut b, h) = bench(link(FaultPlan::default()));
        let entered = run_until_safe(&mut b, 2000, |k| {
            if k == 600 {
                // Harmless-looking: one answer per cycle still arrives, one cycle late.
                h.set_delay_cycles(1);
            }
        })
        .expect("never tripped");
        assert!(
            (600..=600 + u64::from(TIMEOUT) + 1).contains(&entered),
            "{entered}"
        );
        let c = *b.actuator_link().counters();
        assert!(c.stale_feedback > 0, "{c:?}");
        check_commands(&h.sent());
    }

    #[test]
    fn bus_off_and_rig_fault_trip_at_once() {
        let (mut b, h) = bench(link(FaultPlan::default()));
        let entered = run_until_safe(&mut b, 2000, |k| {
            if k == 700 {
                let mut d = [0u8; 8];
                d[1] = libc::CAN_ERR_CRTL_TX_PASSIVE as u8;
                h.inject_error(ErrorFrame {
                    class: libc::CAN_ERR_CRTL,
                    data: d,
                });
            }
            if k == 800 {
                h.inject_error(ErrorFrame {
                    class: libc::CAN_ERR_BUSOFF,
                    data: [0; 8],
                });
            }
        });
        assert_eq!(entered, Some(800));
        assert_eq!(
            b.safe_reason(),
            Some(SafeReason::FeedbackLost(LinkFault::PeerLost))
        );
        let c = b.actuator_link().counters();
        assert_eq!((c.error_passive, c.bus_off, c.error_frames), (1, 1, 2));
        assert_eq!(b.actuator_link().peer_lost(), Some(PeerLostCause::BusOff));
        check_commands(&h.sent());

        let b = assert_trips(
            FaultPlan {
                fault_after: Some(450),
                ..Default::default()
            },
            451,
            0,
        );
        assert_eq!(b.actuator_link().peer_lost(), Some(PeerLostCause::RigFault));
    }

    #[test]
    fn foreign_and_forged_frames_are_rejected() {
        let (mut b, h) = bench(link(FaultPlan::default()));
        let ids = CanIdMap::DEFAULT;
        let entered = run_until_safe(&mut b, 1000, |k| {
            h.inject_frame(CanFrame::from_slice(0x123, &[1, 2, 3]).unwrap());
            if k % 50 == 7 {
                // A forged feedback frame with a bad CRC: one E2E error, then recovery.
                let mut f = FeedbackMsg::default()
                    .encode(&ids, AliveCounter::ZERO)
                    .unwrap();
                f.data[0] ^= 0xFF;
                h.inject_frame(f);
            }
        });
        assert_eq!(entered, None);
        let c = b.actuator_link().counters();
        assert_eq!(c.rx_unexpected, 1000);
        assert!(c.e2e_feedback.wrong_crc >= 19, "{c:?}");
    }

    #[test]
    fn late_cycle_still_reads_every_queued_answer() {
        // A cycle that starts after its deadline (late wake-up) must still take both
        // answers that are already queued.
        let (mut l, _h) = link(FaultPlan::default());
        for k in 0..20 {
            let cmd = ActuatorCommand {
                force_n: [10.0 * k as f64, -10.0 * k as f64],
                enabled: [true; 2],
            };
            l.write_command(k, &cmd).unwrap();
            let fb = l.read_feedback(k + 1, 0).expect("both answers were queued");
            assert!(fb.measured_force_n[0] >= 0.0 && fb.measured_force_n[1] <= 0.0);
        }
        assert_eq!(l.counters().stale_feedback, 0);
    }

    #[test]
    fn tx_queue_full_is_counted_not_fatal_when_it_clears() {
        let (mut l, h) = link(FaultPlan::default());
        h.set_queue_full_next(1);
        let cmd = ActuatorCommand {
            force_n: [100.0, -100.0],
            enabled: [true; 2],
        };
        assert!(l.write_command(0, &cmd).is_ok());
        assert_eq!(l.counters().tx_queue_full, 1);
        assert!(l.read_feedback(1, u64::MAX).is_ok());
        h.set_queue_full_next(u32::MAX);
        assert_eq!(l.write_command(1, &cmd), Err(LinkFault::TxFailed));
        assert!(l.counters().tx_failed >= 2);
    }

    /// Bumpless enable through the real link and rig model: a specimen preloaded to
    /// 800 N gets 800 N as its first Force command, not a step from zero.
    #[test]
    fn a_preloaded_rig_gets_its_measured_force_as_the_first_force_command() {
        let (mut b, h) = bench(link_with(RigBehaviour {
            preload_n: 800.0,
            ..Default::default()
        }));
        while b.plant_cycles() < 500 {
            b.cycle(0, u64::MAX);
        }
        assert_eq!(b.trip_count(), 0, "{:?}", b.trips().collect::<Vec<_>>());
        let ids = CanIdMap::DEFAULT;
        let cmds: Vec<CommandMsg> = h
            .sent()
            .iter()
            .filter_map(|f| CommandMsg::decode(&ids, f).ok().map(|(c, _)| c))
            .filter(|c| c.axle == Axle::Front)
            .collect();
        let k = cmds
            .iter()
            .position(|c| c.mode == ActuatorMode::Force)
            .expect("force control reached");
        assert!(
            (cmds[k].force_setpoint_n - 800.0).abs() <= 0.011,
            "first Force command {:?}, the Disabled one before it {:?}",
            cmds[k],
            cmds[k - 1]
        );
    }

    /// A fault the rig cannot see itself (its load cell reads half the force: following
    /// error) is reported once the bench is safe, and the rig latches on it; a completed
    /// run reports nothing.
    #[test]
    fn a_runner_trip_is_reported_to_the_rig_which_latches() {
        let (mut b, h) = bench(link_with(RigBehaviour {
            force_scale: 0.5,
            ..Default::default()
        }));
        run_until_safe(&mut b, 3000, |_| {}).expect("the following error trips");
        assert_eq!(b.tripped(), Some(crate::bench::TripReason::FollowingError));
        // The report goes out with the cycle that reached Safe.
        assert_eq!(h.rig_safe_state(), Some(SafeCause::RunnerFault));
        assert_eq!(h.rig_stats().runner_fault_reports, 1);
        for _ in 0..200 {
            b.cycle(0, u64::MAX);
        }
        let ids = CanIdMap::DEFAULT;
        let status_id = ids.id(can_protocol::FrameKind::Status(can_protocol::Node::Runner));
        let last = h.sent().into_iter().rfind(|f| f.id == status_id).unwrap();
        let (st, _) = NodeStatus::decode(&ids, &last).unwrap();
        assert_eq!(st.state, NodeState::Fault);
        assert_eq!(st.fault_code, RUNNER_FAULT_CODE_TRIPPED);

        let (mut b, h) = bench(link(FaultPlan::default()));
        while b.plant_cycles() < 300 {
            b.cycle(0, u64::MAX);
        }
        b.request_safe_state(SafeReason::Completed);
        run_until_safe(&mut b, 300, |_| {});
        for _ in 0..200 {
            b.cycle(0, u64::MAX);
        }
        assert_eq!(h.rig_safe_state(), None);
        assert_eq!(h.rig_stats().runner_fault_reports, 0);
    }

    /// The property test of the bench (`bench::tests`) on the real link and rig model:
    /// seeded random fault plans (one or two of fourteen rig faults, random onsets, a
    /// random preload and answer delay). Whatever happens, every frame is inside the
    /// envelope, the first command of each axle is Disabled, no Force frame follows the
    /// bench's safe state, and the run ends Disabled. `LOOPBACK_PROPERTY_CASES` raises
    /// the count (default 200).
    #[test]
    fn random_rig_faults_over_the_loopback_never_leave_the_envelope_and_end_disabled() {
        let cases: u64 = std::env::var("LOOPBACK_PROPERTY_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(200);
        let mut x: u64 = 0x2545_f491_4f6c_dd1d;
        let mut next = move |n: u64| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x % n
        };
        let ids = CanIdMap::DEFAULT;
        let step = 200.0 + 0.011;
        for case in 0..cases {
            let mut b = RigBehaviour {
                preload_n: [0.0, 400.0, -900.0][next(3) as usize],
                ..Default::default()
            };
            let mut kinds = Vec::new();
            for _ in 0..1 + next(2) {
                let kind = next(14);
                kinds.push(kind);
                let onset = 30 + next(600);
                let f = &mut b.faults;
                match kind {
                    0 => f.drop_burst = Some((onset, 1 + next(30))),
                    1 => f.corrupt_crc_every = Some(2 + next(50)),
                    2 => f.repeat_counter_every = Some(2 + next(50)),
                    3 => f.stop_after = Some(onset),
                    4 => f.fault_after = Some(onset),
                    5 => f.specimen_break_after = Some(onset),
                    6 => f.stuck_after = Some(onset),
                    7 => f.pressure_low_after = Some(onset),
                    8 => {
                        f.estop_after = Some(onset);
                        f.estop_clear_after = Some(onset + 1 + next(200));
                    }
                    9 => f.never_ready = true,
                    10 => f.no_heartbeat = true,
                    11 => f.mode_lie = true,
                    12 => b.force_scale = [0.5, 1.3, -1.0][next(3) as usize],
                    _ => f.drop_every = Some(2 + next(20)),
                }
                if matches!(kind, 1 | 2 | 13) {
                    f.inject_from = onset;
                }
            }
            // A late rig (answers a cycle late) is never ready: one case in eight.
            let delay = u64::from(next(8) == 0);
            let (mut bench, h) = bench(link_with(b));
            h.set_delay_cycles(delay);
            let what = format!("case {case}: kinds {kinds:?}, delay {delay}, {b:?}");
            let mut safe_at = None;
            for k in 0..4000u64 {
                if k == 3000 {
                    bench.request_safe_state(SafeReason::Completed);
                }
                bench.cycle(0, u64::MAX);
                if bench.phase() == BenchPhase::Safe {
                    safe_at.get_or_insert(k);
                    if k >= safe_at.unwrap() + 5 {
                        break;
                    }
                }
            }
            assert_eq!(bench.phase(), BenchPhase::Safe, "{what}");
            if std::env::var_os("LOOPBACK_PROPERTY_VERBOSE").is_some() {
                crate::process::stderr_line(format_args!(
                    "{what}: {:?} after {} cycles",
                    bench.safe_reason(),
                    bench.cycles()
                ));
            }
            let cmds: Vec<CommandMsg> = h
                .sent()
                .iter()
                .filter_map(|f| CommandMsg::decode(&ids, f).ok().map(|(c, _)| c))
                .collect();
            let mut prev = [None::<f64>; 2];
            let mut n = [0usize; 2];
            for c in &cmds {
                let i = c.axle.index();
                assert!(
                    n[i] > 0 || c.mode == ActuatorMode::Disabled,
                    "{what}: first command {c:?}"
                );
                assert!(c.force_setpoint_n.abs() <= 5000.0, "{what}: {c:?}");
                if let Some(p) = prev[i] {
                    assert!(
                        (c.force_setpoint_n - p).abs() <= step,
                        "{what}: {c:?} after {p}"
                    );
                }
                assert_ne!(c.mode, ActuatorMode::SafeRamp, "{what}");
                prev[i] = Some(c.force_setpoint_n);
                n[i] += 1;
            }
            // The bench's own command log: no Force once Safe (cycle k on), none at the end.
            let safe_cycle = safe_at.unwrap() as usize;
            for axle in [Axle::Front, Axle::Rear] {
                let per_axle: Vec<_> = cmds.iter().filter(|c| c.axle == axle).collect();
                assert!(
                    per_axle[safe_cycle..]
                        .iter()
                        .all(|c| c.mode == ActuatorMode::Disabled),
                    "{what}: Force after the safe state at {safe_cycle}"
                );
            }
        }
    }

    #[test]
    fn guard_never_lets_a_command_out_of_the_envelope() {
        let (mut l, h) = link(FaultPlan::default());
        for k in 0..50 {
            let cmd = ActuatorCommand {
                force_n: [if k % 2 == 0 { 9e9 } else { f64::NAN }, -7000.0],
                enabled: [true; 2],
            };
            let _ = l.write_command(k, &cmd);
            let _ = l.read_feedback(k + 1, u64::MAX);
        }
        l.write_command(50, &ActuatorCommand::default()).unwrap();
        assert!(l.counters().guard_adjusted > 0);
        // The disable request above zero went out as Disabled, its setpoint still
        // rate-limited.
        let sent = h.sent();
        let (last, _) = CommandMsg::decode(&CanIdMap::DEFAULT, &sent[sent.len() - 1]).unwrap();
        assert_eq!(last.axle, Axle::Rear);
        assert_eq!(last.mode, ActuatorMode::Disabled);
        assert!(last.force_setpoint_n.abs() > 0.0);
        let mut prev = [0.0f64; 2];
        for f in &sent {
            if let Ok((c, _)) = CommandMsg::decode(&CanIdMap::DEFAULT, f) {
                let i = c.axle.index();
                assert!(
                    c.force_setpoint_n.abs() <= 5000.0
                        && (c.force_setpoint_n - prev[i]).abs() <= 200.011
                );
                prev[i] = c.force_setpoint_n;
            }
        }
    }

    #[test]
    fn interface_down_is_peer_lost() {
        let (mut b, h) = bench(link(FaultPlan::default()));
        let entered = run_until_safe(&mut b, 1000, |k| {
            if k == 200 {
                h.set_down(true);
            }
        });
        assert_eq!(entered, Some(200));
        assert!(matches!(
            b.actuator_link().peer_lost(),
            Some(PeerLostCause::InterfaceDown(_))
        ));
    }

    #[test]
    fn frame_ring_keeps_the_newest() {
        let mut r = FrameRing::default();
        for i in 0..(FRAME_RING_CAPACITY + 10) {
            r.push(RawCanRecord {
                id: i as u16,
                ..Default::default()
            });
        }
        let mut got = Vec::new();
        r.drain(|x| got.push(x.id));
        assert_eq!(got.len(), FRAME_RING_CAPACITY);
        assert_eq!(got[0], 10);
        assert!(r.is_empty());
    }
}
