//! The skyhook-PID controller: one PID per corner on a skyhook error signal.

use crate::pid::{Pid, PidGains, PidTerms};

/// Which velocity the PID regulates to zero.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum ErrorSignal {
    /// Eqs. (15)–(16) as printed: e = −δ̇, the negative relative suspension velocity
    /// (ẋc − ẋ1 − L1·φ̇ front, ẋc − ẋ2 + L2·φ̇ rear). The paper's specification.
    #[default]
    Relative,
    /// The skyhook the paper's text describes: e = −(absolute body velocity at the
    /// corner), ẋc − L1·φ̇ front and ẋc + L2·φ̇ rear.
    Absolute,
}

/// Active or passive operation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum ControllerMode {
    /// u1 = u2 = 0: the passive baseline.
    Passive,
    /// Skyhook-PID.
    #[default]
    Active,
}

/// What the controller measures at each corner [front, rear].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SuspensionSensors {
    /// Absolute vertical body velocity at each suspension mount, m/s.
    pub body_corner_velocity_mps: [f64; 2],
    /// Relative suspension velocity δ̇ at each corner, m/s.
    pub suspension_velocity_mps: [f64; 2],
    /// The full plant state x = [xc, φ, x1, x2, ẋc, φ̇, ẋ1, ẋ2] (what state feedback
    /// needs; available in process, not over the shm controller transport).
    pub state: [f64; 8],
    /// The actuator forces applied to the plant this cycle [front, rear], N (the measured
    /// feedback).
    pub actuator_force_n: [f64; 2],
    /// What a car's sensors read, with their noise: front and rear corner body
    /// accelerations (m/s²), front and rear suspension deflections (m), front and rear
    /// wheel accelerations (m/s²). The LQG law's observer estimates the state from these.
    pub measurements: [f64; 6],
}

/// One controller update: the force requests and the PID internals.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ControllerOutput {
    /// Requested actuator force [front, rear], N (before the safety envelope).
    pub force_request_n: [f64; 2],
    /// PID terms [front, rear] (all zero in passive mode).
    pub terms: [PidTerms; 2],
}

/// Two independent SISO skyhook-PID loops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkyhookPid {
    pub(crate) mode: ControllerMode,
    pub(crate) error_signal: ErrorSignal,
    pub(crate) force_limit_n: f64,
    pub(crate) corners: [Pid; 2],
}

impl SkyhookPid {
    /// A controller at rest. `force_limit_n` is the PID output saturation (the paper's
    /// ±5 kN saturation block, which is also what anti-windup back-calculates against).
    pub fn new(
        mode: ControllerMode,
        error_signal: ErrorSignal,
        gains: PidGains,
        dt_s: f64,
        force_limit_n: f64,
    ) -> Self {
        Self {
            mode,
            error_signal,
            force_limit_n,
            corners: [Pid::new(gains, dt_s), Pid::new(gains, dt_s)],
        }
    }

    /// The configured mode.
    pub fn mode(&self) -> ControllerMode {
        self.mode
    }

    /// The configured error signal.
    pub fn error_signal(&self) -> ErrorSignal {
        self.error_signal
    }

    /// Error signal e [front, rear], m/s, for the given sensors.
    #[inline]
    pub fn errors(&self, s: &SuspensionSensors) -> [f64; 2] {
        let v = match self.error_signal {
            ErrorSignal::Relative => s.suspension_velocity_mps,
            ErrorSignal::Absolute => s.body_corner_velocity_mps,
        };
        [-v[0], -v[1]]
    }

    /// One sample of both loops.
    #[inline]
    pub fn update(&mut self, s: &SuspensionSensors) -> ControllerOutput {
        if self.mode == ControllerMode::Passive {
            return ControllerOutput::default();
        }
        let e = self.errors(s);
        let front = self.corners[0].update(e[0], self.force_limit_n);
        let rear = self.corners[1].update(e[1], self.force_limit_n);
        ControllerOutput {
            force_request_n: [front.output, rear.output],
            terms: [front, rear],
        }
    }

    /// The gains in use (both corners share them).
    pub fn gains(&self) -> &PidGains {
        self.corners[0].gains()
    }

    /// Changes both corners' gains at a cycle boundary, bumplessly as
    /// [`Pid::set_gains`] says.
    ///
    /// # Errors
    /// [`crate::LimitError`] from [`PidGains::validate`]: nothing changes.
    pub fn set_gains(&mut self, gains: PidGains) -> Result<(), crate::LimitError> {
        gains.validate(self.corners[0].dt_s)?;
        for c in &mut self.corners {
            c.set_gains(gains);
        }
        Ok(())
    }

    /// Clears both PIDs' states (e.g. when leaving a safe state).
    pub fn reset(&mut self) {
        for c in &mut self.corners {
            c.reset();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_gains_are_refused_and_change_nothing() {
        let mut law = SkyhookPid::new(
            ControllerMode::Active,
            ErrorSignal::Relative,
            PidGains::PAPER,
            1e-3,
            5_000.0,
        );
        let before = law;
        let err = law
            .set_gains(PidGains {
                kp: -1.0,
                ..PidGains::PAPER
            })
            .unwrap_err();
        assert_eq!(err.field, "kp");
        assert_eq!(law, before);
        law.set_gains(PidGains {
            kp: 2.0,
            ..PidGains::PAPER
        })
        .unwrap();
        assert_eq!(law.gains().kp, 2.0);
        assert_eq!(law.corners[1].gains().kp, 2.0);
    }

    fn sensors() -> SuspensionSensors {
        SuspensionSensors {
            body_corner_velocity_mps: [0.2, -0.1],
            suspension_velocity_mps: [0.05, 0.3],
            ..SuspensionSensors::default()
        }
    }

    #[test]
    fn relative_error_is_minus_suspension_velocity() {
        let c = SkyhookPid::new(
            ControllerMode::Active,
            ErrorSignal::Relative,
            PidGains::PAPER,
            1e-3,
            5000.0,
        );
        assert_eq!(c.errors(&sensors()), [-0.05, -0.3]);
    }

    #[test]
    fn absolute_error_is_minus_body_corner_velocity() {
        let c = SkyhookPid::new(
            ControllerMode::Active,
            ErrorSignal::Absolute,
            PidGains::PAPER,
            1e-3,
            5000.0,
        );
        assert_eq!(c.errors(&sensors()), [-0.2, 0.1]);
    }

    #[test]
    fn body_moving_up_gets_a_downward_force() {
        let mut c = SkyhookPid::new(
            ControllerMode::Active,
            ErrorSignal::Absolute,
            PidGains::PAPER,
            1e-3,
            5000.0,
        );
        let out = c.update(&SuspensionSensors {
            body_corner_velocity_mps: [0.1, 0.1],
            suspension_velocity_mps: [0.0, 0.0],
            ..SuspensionSensors::default()
        });
        assert!(out.force_request_n[0] < 0.0 && out.force_request_n[1] < 0.0);
    }

    #[test]
    fn passive_mode_commands_nothing() {
        let mut c = SkyhookPid::new(
            ControllerMode::Passive,
            ErrorSignal::Relative,
            PidGains::PAPER,
            1e-3,
            5000.0,
        );
        for _ in 0..10 {
            assert_eq!(c.update(&sensors()).force_request_n, [0.0, 0.0]);
        }
    }

    #[test]
    fn output_is_saturated_at_the_force_limit() {
        let mut c = SkyhookPid::new(
            ControllerMode::Active,
            ErrorSignal::Relative,
            PidGains::PAPER,
            1e-3,
            5000.0,
        );
        let out = c.update(&SuspensionSensors {
            body_corner_velocity_mps: [0.0; 2],
            suspension_velocity_mps: [-100.0, 100.0],
            ..SuspensionSensors::default()
        });
        assert_eq!(out.force_request_n, [5000.0, -5000.0]);
    }
}
