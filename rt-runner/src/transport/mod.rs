//! The I/O boundary of a cycle: small traits that the in-process, SocketCAN and iceoryx2
//! transports implement. Everything behind them is plain structs.
//!
//! | file | what |
//! | --- | --- |
//! | `mod.rs` | [`ActuatorLink`], [`ControllerLink`], [`LinkFault`], [`LinkStats`] |
//! | `in_process.rs` | [`InProcessActuators`], [`InProcessController`]: the default topology |
//! | `can/` | the rig and a controller ECU over SocketCAN: socket, [`can::CanActuators`], [`can::CanController`], the emulated rig and ECU, in-memory loopbacks |
//! | `shm/` | the controller and the rig over iceoryx2: wire types, services, liveness, links |

pub mod can;
mod in_process;
pub mod shm;

use controller::{ActuatorCommand, ControllerOutput, HydraulicPressure, SuspensionSensors};

pub use in_process::{InProcessActuators, InProcessController};

/// Why a transport could not deliver this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkFault {
    /// No new data arrived within the cycle budget.
    NoNewData,
    /// Data arrived but failed E2E protection or decoding.
    Invalid,
    /// The peer is gone (process dead, bus-off, interface down).
    PeerLost,
    /// The transmit path failed (e.g. CAN TX queue full).
    TxFailed,
}

impl LinkFault {
    /// Short machine name, used in fault records.
    pub fn as_str(self) -> &'static str {
        match self {
            LinkFault::NoNewData => "no_new_data",
            LinkFault::Invalid => "invalid",
            LinkFault::PeerLost => "peer_lost",
            LinkFault::TxFailed => "tx_failed",
        }
    }
}

/// Measured actuator state from the rig.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ActuatorFeedback {
    /// Measured force [front, rear], N.
    pub measured_force_n: [f64; 2],
    /// What the rig says about itself: the input of the bench's interlocks.
    pub rig: RigReport,
}

/// The mode an actuator reports it is in (CiA 408: DISABLED, ACTIVE, and the rig's own
/// ramp-down).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum RigMode {
    /// Output stage off.
    #[default]
    Disabled,
    /// Closed-loop force control.
    Force,
    /// Ramping its force to zero on its own.
    SafeRamp,
}

/// The rig controller's own state, from its heartbeat.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum RigState {
    /// No heartbeat received yet.
    #[default]
    Silent,
    /// Starting up, not ready.
    Init,
    /// Ready for, or under, force control.
    Running,
    /// Latched safe state (its watchdog tripped, or we reported a fault).
    SafeState,
    /// Fault latched.
    Fault,
}

impl RigState {
    /// Machine name, for logs.
    pub fn as_str(self) -> &'static str {
        match self {
            RigState::Silent => "silent",
            RigState::Init => "init",
            RigState::Running => "running",
            RigState::SafeState => "safe_state",
            RigState::Fault => "fault",
        }
    }
}

/// The rig's heartbeat as the link last saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RigHeartbeat {
    /// Reported state ([`RigState::Silent`] before the first heartbeat).
    pub state: RigState,
    /// CLOCK_MONOTONIC time the last valid heartbeat arrived, ns (0: never).
    pub received_ns: u64,
    /// The e-stop chain is open.
    pub estop: bool,
    /// The heartbeat's alive counter stopped advancing (repeated frames).
    pub stuck: bool,
}

impl Default for RigHeartbeat {
    fn default() -> Self {
        Self {
            state: RigState::Silent,
            received_ns: 0,
            estop: false,
            stuck: false,
        }
    }
}

/// What the rig reports about itself with each feedback.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigReport {
    /// Mode each actuator reports.
    pub mode: [RigMode; 2],
    /// Output stage enabled, per actuator.
    pub enabled: [bool; 2],
    /// Piston displacement from centre, m.
    pub displacement_m: [f64; 2],
    /// Piston at its travel limit, per actuator.
    pub overtravel: [bool; 2],
    /// Hydraulic supply pressure (the worse of the two actuators).
    pub pressure: HydraulicPressure,
    /// The rig's heartbeat.
    pub heartbeat: RigHeartbeat,
}

impl Default for RigReport {
    /// A rig that has said nothing: no pressure, no heartbeat. Never ready.
    fn default() -> Self {
        Self {
            mode: [RigMode::Disabled; 2],
            enabled: [false; 2],
            displacement_m: [0.0; 2],
            overtravel: [false; 2],
            pressure: HydraulicPressure::Off,
            heartbeat: RigHeartbeat::default(),
        }
    }
}

impl RigReport {
    /// What a rig that follows `command` perfectly reports: the virtual rigs (in
    /// process, shm) are always running at full pressure, with a fresh heartbeat at
    /// `now_ns`.
    pub fn following(command: &ActuatorCommand, now_ns: u64) -> Self {
        Self {
            mode: command
                .enabled
                .map(|e| if e { RigMode::Force } else { RigMode::Disabled }),
            enabled: command.enabled,
            pressure: HydraulicPressure::High,
            heartbeat: RigHeartbeat {
                state: RigState::Running,
                received_ns: now_ns,
                estop: false,
                stuck: false,
            },
            ..Self::default()
        }
    }
}

/// The rig side: where commands go and measured force comes from.
/// An answer found already queued this long after its read began counts as in time, ns
/// per ns of period (a tenth): draining what is queued takes microseconds.
const QUEUED_SLACK_DIV: u64 = 10;

/// The round trip of an answer to a command sent at `sent_ns`, read at `rx_ns` by a read
/// that began at `read_start_ns`, on a loop of `period_ns` (all CLOCK_MONOTONIC). The
/// links stamp an answer when they read it; one already waiting when the read began
/// (read within a tenth of a period of its start) arrived before this cycle, so it was in
/// time: at most one period, whatever its stamp says (it includes the cycle's sleep).
/// One the read waited for is stamped as it arrived.
pub fn measured_round_trip_ns(sent_ns: u64, rx_ns: u64, read_start_ns: u64, period_ns: u64) -> u64 {
    let rtt = rx_ns.saturating_sub(sent_ns);
    if rx_ns <= read_start_ns.saturating_add(period_ns / QUEUED_SLACK_DIV) {
        rtt.min(period_ns)
    } else {
        rtt
    }
}

pub trait ActuatorLink {
    /// Feedback for the previous cycle's command. Must return by `deadline_ns`
    /// (CLOCK_MONOTONIC); `Err(NoNewData)` if nothing arrived.
    fn read_feedback(
        &mut self,
        cycle: u64,
        deadline_ns: u64,
    ) -> Result<ActuatorFeedback, LinkFault>;
    /// Sends this cycle's command (already inside the safety envelope).
    fn write_command(&mut self, cycle: u64, command: &ActuatorCommand) -> Result<(), LinkFault>;
    /// The rig's heartbeat as last seen, when it travels apart from the feedback (CAN):
    /// a cycle without feedback must not make a live heartbeat look stale.
    fn heartbeat(&self) -> Option<RigHeartbeat> {
        None
    }
    /// The round trip of the answer the last [`Self::read_feedback`] returned as fresh:
    /// its command sent → the answer received, ns, on CLOCK_MONOTONIC (both axles: the
    /// later). `None` when that read had no fresh answer, or the link measures none (in
    /// process: nothing travels). Fed to the `delay_margin` detector each cycle.
    fn round_trip_ns(&self) -> Option<u64> {
        None
    }
    /// Human name for reports.
    fn name(&self) -> &'static str;
    /// Transport statistics for the end-of-run summary (not called per cycle).
    fn stats(&self) -> LinkStats {
        LinkStats::None
    }
    /// The bench latched a fault and reached its safe state: from the next write on, the
    /// link tells the rig (CAN: a RunnerStatus `Fault` at once; shm: `FLAG_RUNNER_FAULT`
    /// on every command), so the rig latches its own safe state and needs a re-arm
    /// before it follows Force again. Called once per run, not per cycle.
    fn report_fault(&mut self) {}
    /// Ends the link after the bench reached its safe state: tells a peer process that
    /// the run is over. Called once, after [`Self::stats`]; not called per cycle.
    fn shutdown(&mut self) {}
}

/// What the plant shows besides [`SuspensionSensors`]: the rest of the sensor frames a
/// real controller ECU gets (CAN), handed to [`ControllerLink::observe`] before each
/// update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BodySensors {
    /// Suspension deflection [front, rear], m.
    pub suspension_deflection_m: [f64; 2],
    /// Body (CG) vertical acceleration, m/s².
    pub body_acc_mps2: f64,
    /// Body pitch rate, rad/s.
    pub pitch_rate_radps: f64,
    /// Body (CG) vertical velocity, m/s.
    pub heave_velocity_mps: f64,
}

/// Where the control law runs.
pub trait ControllerLink {
    /// The plant's other sensor signals of this cycle, just before [`Self::update`]. Only
    /// a link that forwards them (CAN: the sensor frames) keeps them; the default
    /// ignores them.
    #[inline]
    fn observe(&mut self, _body: &BodySensors) {}
    /// One controller update for `sensors`, answered by `deadline_ns`.
    fn update(
        &mut self,
        cycle: u64,
        sensors: &SuspensionSensors,
        deadline_ns: u64,
    ) -> Result<ControllerOutput, LinkFault>;
    /// Human name for reports.
    fn name(&self) -> &'static str;
    /// Transport statistics for the end-of-run summary (not called per cycle).
    fn stats(&self) -> LinkStats {
        LinkStats::None
    }
    /// Ends the link after the bench reached its safe state: tells a peer process that
    /// the run is over. Called once, after [`Self::stats`]; not called per cycle.
    fn shutdown(&mut self) {}
    /// `--live-tune`: changes the law's tunable values at a cycle boundary; `false` when
    /// the law runs elsewhere (a peer process or ECU), so nothing changed. Called only on
    /// a cycle with a new accepted change; must not allocate, lock or block.
    fn retune(&mut self, _law: &controller::LawTuning) -> bool {
        false
    }
}

/// Transport statistics of one link, for the end-of-run summary; the report layer
/// serialises them.
#[derive(Debug, Clone, Default, serde::Serialize)]
#[serde(untagged)]
pub enum LinkStats {
    /// The link keeps no statistics (in process).
    #[default]
    None,
    /// The rig over SocketCAN.
    Can(can::CanLinkStats),
    /// A controller ECU over SocketCAN.
    CanController(can::CanControllerStats),
    /// The controller over iceoryx2.
    ShmController(shm::ShmControllerStats),
    /// The rig over iceoryx2.
    ShmActuators(shm::ShmActuatorStats),
}
