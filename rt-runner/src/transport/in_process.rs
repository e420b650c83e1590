//! The default topology: the actuators and the controller inside the runner process.

use controller::{
    ActuatorCommand, ActuatorLimits, ActuatorModel, ControlLaw, ControllerOutput, RigActuator,
    RigDynamics, SuspensionSensors,
};

use super::{ActuatorFeedback, ActuatorLink, ControllerLink, LinkFault, RigReport};

/// The actuators simulated inside the runner (the default topology).
///
/// A command written in cycle k drives the model over one period and is read back as
/// measured force at the start of cycle k+1: the same one-cycle transport delay a real
/// rig has, so in-process and CAN runs of one config are comparable.
#[derive(Debug, Clone)]
pub struct InProcessActuators {
    models: VirtualRig,
    pending: ActuatorCommand,
}

/// The simulated rig: the nominal model, or `[virtual_rig]`'s true dynamics.
#[derive(Debug, Clone)]
enum VirtualRig {
    Nominal([ActuatorModel; 2]),
    Mismatched(Box<[RigActuator; 2]>),
}

impl InProcessActuators {
    /// Two actuators with `limits`, stepped every `dt_s`.
    pub fn new(limits: ActuatorLimits, dt_s: f64) -> Self {
        Self::with_rig(limits, None, dt_s)
    }

    /// Two actuators with `limits` whose true dynamics are `rig` (`None`: the nominal
    /// model, exactly as [`Self::new`]).
    pub fn with_rig(limits: ActuatorLimits, rig: Option<RigDynamics>, dt_s: f64) -> Self {
        let models = match rig {
            None => VirtualRig::Nominal([ActuatorModel::new(limits, dt_s); 2]),
            Some(d) => VirtualRig::Mismatched(Box::new([RigActuator::new(limits, d, dt_s); 2])),
        };
        Self {
            models,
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
        // A disabled actuator produces no force command.
        let p = &self.pending;
        let cmd = |i: usize| if p.enabled[i] { p.force_n[i] } else { 0.0 };
        match &mut self.models {
            VirtualRig::Nominal(m) => {
                for (i, m) in m.iter_mut().enumerate() {
                    f[i] = m.step(cmd(i));
                }
            }
            VirtualRig::Mismatched(m) => {
                for (i, m) in m.iter_mut().enumerate() {
                    f[i] = m.step(cmd(i));
                }
            }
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
