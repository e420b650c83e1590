//! A state-feedback law designed on an actuator that is not the nominal one (issue 25:
//! the identified rig): its delay line and, for a second-order valve, its rate are states
//! of the design that no sensor measures. The law knows them anyway: the delay line holds
//! its own past commands, and the rate follows from the measured force and the valve's
//! one-step model. [`ActuatorCompensator`] keeps both (fixed arrays, no heap) and gives
//! their term of the command; [`CompensatedStateFeedback`] is the law that uses it.

use crate::observer::KalmanObserver;
use crate::skyhook::{ControllerOutput, SuspensionSensors};
use crate::state_feedback::{StateFeedback, WkState};
use crate::LimitError;

/// Longest delay line the compensator keeps, cycles (the design's limit too).
pub const MAX_COMPENSATED_DELAY: usize = 16;

/// The actuator states a design assumed beyond the measured forces: the law's past
/// commands and the valve rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorCompensator {
    delay_cycles: usize,
    /// `k_past[j][i][a]`: output i's gain on axle a's command of j + 1 cycles ago, N/N.
    k_past: [[[f64; 2]; 2]; MAX_COMPENSATED_DELAY],
    /// Output i's gain on axle a's force rate, N per N/s (zero: first-order valve).
    k_rate: [[f64; 2]; 2],
    /// ḟ⁺ = c[0]·f + c[1]·ḟ + c[2]·u (zero: first-order valve).
    rate_step: [f64; 3],
    /// `past[j]`: the commands of j + 1 cycles ago.
    past: [[f64; 2]; MAX_COMPENSATED_DELAY],
    rate_n_per_s: [f64; 2],
}

impl ActuatorCompensator {
    /// A compensator for `k_past.len()` cycles of delay (at most
    /// [`MAX_COMPENSATED_DELAY`]), with the rate gain and model of a second-order valve
    /// (zeros for a first-order one).
    ///
    /// # Errors
    /// A delay line that is too long, or a gain that is not finite.
    pub fn new(
        k_past: &[[[f64; 2]; 2]],
        k_rate: [[f64; 2]; 2],
        rate_step: [f64; 3],
    ) -> Result<Self, LimitError> {
        if k_past.len() > MAX_COMPENSATED_DELAY {
            return Err(LimitError {
                field: "delay_cycles",
                value: k_past.len() as f64,
                expected: "at most 16 cycles",
            });
        }
        let finite = k_past.iter().flatten().flatten().all(|v| v.is_finite())
            && k_rate.iter().flatten().all(|v| v.is_finite())
            && rate_step.iter().all(|v| v.is_finite());
        if !finite {
            return Err(LimitError {
                field: "compensation",
                value: f64::NAN,
                expected: "finite gains",
            });
        }
        let mut table = [[[0.0; 2]; 2]; MAX_COMPENSATED_DELAY];
        table[..k_past.len()].copy_from_slice(k_past);
        Ok(Self {
            delay_cycles: k_past.len(),
            k_past: table,
            k_rate,
            rate_step,
            past: [[0.0; 2]; MAX_COMPENSATED_DELAY],
            rate_n_per_s: [0.0; 2],
        })
    }

    /// The compensated delay, cycles.
    pub fn delay_cycles(&self) -> usize {
        self.delay_cycles
    }

    /// The term of this sample's command from the past commands and the rate, N: the
    /// command is u = −K x − K_f f − this.
    #[inline]
    pub fn feedback_n(&self) -> [f64; 2] {
        let mut out = [0.0; 2];
        for (i, o) in out.iter_mut().enumerate() {
            for (k, u) in self.k_past[..self.delay_cycles]
                .iter()
                .zip(&self.past[..self.delay_cycles])
            {
                *o += k[i][0] * u[0] + k[i][1] * u[1];
            }
            *o +=
                self.k_rate[i][0] * self.rate_n_per_s[0] + self.k_rate[i][1] * self.rate_n_per_s[1];
        }
        out
    }

    /// After this sample's command `command_n` went out with the measured forces
    /// `force_n`: the rate steps on the valve's input (the command of `delay_cycles` ago,
    /// or this one), and the delay line shifts. A non-finite input holds the state (the
    /// command was already made safe), as the Wk filter does.
    #[inline]
    pub fn advance(&mut self, force_n: &[f64; 2], command_n: &[f64; 2]) {
        if !(force_n.iter().chain(command_n).all(|v| v.is_finite())) {
            return;
        }
        let d = self.delay_cycles;
        let input = if d == 0 { *command_n } else { self.past[d - 1] };
        let c = self.rate_step;
        for a in 0..2 {
            self.rate_n_per_s[a] =
                c[0] * force_n[a] + c[1] * self.rate_n_per_s[a] + c[2] * input[a];
        }
        if d > 0 {
            self.past.copy_within(0..d - 1, 1);
            self.past[0] = *command_n;
        }
    }

    /// Back to no past commands and a valve at rest.
    pub fn reset(&mut self) {
        self.past = [[0.0; 2]; MAX_COMPENSATED_DELAY];
        self.rate_n_per_s = [0.0; 2];
    }
}

/// The LQR (or, with an observer, LQG) law designed on a non-nominal actuator:
/// u = −K x − K_f f − K_w w − K_d d − K_r ḟ, with d the law's own past commands and ḟ
/// the valve rate ([`ActuatorCompensator`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompensatedStateFeedback {
    /// The gain on the car's state and the measured forces.
    pub feedback: StateFeedback,
    /// The comfort design's Wk filter and gain.
    pub wk: Option<WkState>,
    /// The LQG observer (`None`: the true state).
    pub observer: Option<KalmanObserver>,
    /// The delay line and the rate.
    pub compensator: ActuatorCompensator,
}

impl CompensatedStateFeedback {
    /// One sample.
    #[inline]
    pub fn update(&mut self, s: &SuspensionSensors) -> ControllerOutput {
        let x = match &mut self.observer {
            Some(o) => {
                let xi = o.update(&s.measurements, &s.actuator_force_n);
                core::array::from_fn(|j| xi[j])
            }
            None => s.state,
        };
        let mut extra = self.compensator.feedback_n();
        if let Some(wk) = &self.wk {
            let w = wk.feedback_n();
            extra = [extra[0] + w[0], extra[1] + w[1]];
        }
        let out = self
            .feedback
            .update_state_plus(&x, &s.actuator_force_n, &extra);
        if let Some(wk) = &mut self.wk {
            wk.advance(&x, &s.actuator_force_n);
        }
        self.compensator
            .advance(&s.actuator_force_n, &out.force_request_n);
        out
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        if let Some(o) = &mut self.observer {
            o.reset();
        }
        if let Some(wk) = &mut self.wk {
            wk.reset();
        }
        self.compensator.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_delay_line_holds_the_commands_of_the_last_cycles() {
        // Output 0 sees axle 0's command of 3 cycles ago with gain 1, output 1 axle 1's
        // of 1 cycle ago with gain 2.
        let mut k = [[[0.0; 2]; 2]; 3];
        k[2][0][0] = 1.0;
        k[0][1][1] = 2.0;
        let mut c = ActuatorCompensator::new(&k, [[0.0; 2]; 2], [0.0; 3]).unwrap();
        let mut seen = [[0.0; 2]; 6];
        for (n, s) in seen.iter_mut().enumerate() {
            *s = c.feedback_n();
            c.advance(&[0.0; 2], &[10.0 * (n + 1) as f64, 100.0 * (n + 1) as f64]);
        }
        let out0: [f64; 6] = core::array::from_fn(|n| seen[n][0]);
        let out1: [f64; 6] = core::array::from_fn(|n| seen[n][1]);
        assert_eq!(out0, [0.0, 0.0, 0.0, 10.0, 20.0, 30.0]);
        assert_eq!(out1, [0.0, 200.0, 400.0, 600.0, 800.0, 1000.0]);
        c.reset();
        assert_eq!(c.feedback_n(), [0.0; 2]);
    }

    #[test]
    fn the_rate_follows_its_one_step_model_and_a_nan_holds_it() {
        let mut c =
            ActuatorCompensator::new(&[], [[1.0, 0.0], [0.0, 0.0]], [-1.0, 0.5, 2.0]).unwrap();
        c.advance(&[3.0, 0.0], &[4.0, 0.0]);
        // ḟ = −1·3 + 0.5·0 + 2·4 = 5, fed back with gain 1 on output 0.
        assert_eq!(c.feedback_n(), [5.0, 0.0]);
        c.advance(&[f64::NAN, 0.0], &[4.0, 0.0]);
        assert_eq!(c.feedback_n(), [5.0, 0.0]);
        c.advance(&[0.0, 0.0], &[0.0, 0.0]);
        assert_eq!(c.feedback_n(), [2.5, 0.0]);
    }

    #[test]
    fn a_delay_line_longer_than_the_table_is_refused() {
        let k = [[[0.0; 2]; 2]; MAX_COMPENSATED_DELAY + 1];
        let e = ActuatorCompensator::new(&k, [[0.0; 2]; 2], [0.0; 3]).unwrap_err();
        assert_eq!(e.field, "delay_cycles");
    }
}
