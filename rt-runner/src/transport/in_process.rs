//! The default topology: the actuators and the controller inside the runner process.

use controller::{
    ActuatorCommand, ActuatorLimits, ActuatorModel, ControlLaw, ControllerOutput, SuspensionSensors,
};

use super::{ActuatorFeedback, ActuatorLink, ControllerLink, LinkFault, RigReport};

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
            // The command written last cycle is what the virtual rig is now doing. Its
            // heartbeat is as fresh as the call (no clock read: the bench treats a
            // virtual rig's age as zero).
            rig: RigReport::following(&self.pending, u64::MAX),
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
pub struct InProcessController(pub ControlLaw);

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

    fn retune(&mut self, law: &controller::LawTuning) -> bool {
        self.0.retune(law).is_ok()
    }
}
