//! The I/O boundary of a cycle: small traits that the in-process, SocketCAN and iceoryx2
//! transports implement. Everything behind them is plain structs.

use controller::{
    ActuatorCommand, ActuatorLimits, ActuatorModel, ControllerOutput, SkyhookPid, SuspensionSensors,
};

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
}

/// The rig side: where commands go and measured force comes from.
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
    /// Human name for reports.
    fn name(&self) -> &'static str;
    /// Transport statistics for the end-of-run summary (not called per cycle).
    fn stats_json(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

/// Where the control law runs.
pub trait ControllerLink {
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
    fn stats_json(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

/// The actuators simulated inside the runner (the default topology).
///
/// A command written in cycle k drives the model over one period and is read back as
/// measured force at the start of cycle k+1: the same one-cycle transport delay a real
/// rig has, so in-process and CAN runs of one config are comparable.
#[derive(Debug, Clone)]
pub struct InProcessActuators {
    models: [ActuatorModel; 2],
    pending: ActuatorCommand,
}

impl InProcessActuators {
    /// Two actuators with `limits`, stepped every `dt_s`.
    pub fn new(limits: ActuatorLimits, dt_s: f64) -> Self {
        Self {
            models: [
                ActuatorModel::new(limits, dt_s),
                ActuatorModel::new(limits, dt_s),
            ],
            pending: ActuatorCommand::default(),
        }
    }
}

impl ActuatorLink for InProcessActuators {
    fn read_feedback(
        &mut self,
        _cycle: u64,
        _deadline_ns: u64,
    ) -> Result<ActuatorFeedback, LinkFault> {
        let mut f = [0.0; 2];
        for (i, m) in self.models.iter_mut().enumerate() {
            // A disabled actuator produces no force command.
            let cmd = if self.pending.enabled[i] {
                self.pending.force_n[i]
            } else {
                0.0
            };
            f[i] = m.step(cmd);
        }
        Ok(ActuatorFeedback {
            measured_force_n: f,
        })
    }

    fn write_command(&mut self, _cycle: u64, command: &ActuatorCommand) -> Result<(), LinkFault> {
        self.pending = *command;
        Ok(())
    }

    fn name(&self) -> &'static str {
        "in-process"
    }
}

/// The controller running inside the runner.
#[derive(Debug, Clone)]
pub struct InProcessController(pub SkyhookPid);

impl ControllerLink for InProcessController {
    #[inline]
    fn update(
        &mut self,
        _cycle: u64,
        sensors: &SuspensionSensors,
        _deadline_ns: u64,
    ) -> Result<ControllerOutput, LinkFault> {
        Ok(self.0.update(sensors))
    }

    fn name(&self) -> &'static str {
        "in-process"
    }
}
