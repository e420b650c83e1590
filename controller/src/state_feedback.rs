//! Full-state feedback u = −K x (the LQR law; the gain is designed offline) and
//! [`ControlLaw`], the one controller type the bench runs.

use crate::observer::ObservedStateFeedback;
use crate::pid::PidTerms;
use crate::skyhook::{ControllerOutput, SkyhookPid, SuspensionSensors};

/// u = −K x on the 8-state half-car x = [xc, φ, x1, x2, ẋc, φ̇, ẋ1, ẋ2], saturated at
/// the force limit. No state, no heap: one 2×8 product per sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateFeedback {
    k: [[f64; 8]; 2],
    k_force: [[f64; 2]; 2],
    force_limit_n: f64,
}

impl StateFeedback {
    /// A state-feedback law with gain `k` (rows [front, rear], N per state unit) and
    /// `k_force` on the measured actuator forces (N/N; zero for a design on the plant
    /// alone): u = −K x − K_f f.
    pub fn new(k: [[f64; 8]; 2], k_force: [[f64; 2]; 2], force_limit_n: f64) -> Self {
        Self {
            k,
            k_force,
            force_limit_n,
        }
    }

    /// The gain.
    pub fn gain(&self) -> &[[f64; 8]; 2] {
        &self.k
    }

    /// One sample on the true plant state.
    #[inline]
    pub fn update(&self, s: &SuspensionSensors) -> ControllerOutput {
        self.update_state(&s.state, &s.actuator_force_n)
    }

    /// One sample on a given state `x` (e.g. an observer's estimate) and measured forces.
    #[inline]
    pub fn update_state(&self, x: &[f64; 8], force_n: &[f64; 2]) -> ControllerOutput {
        let mut out = ControllerOutput::default();
        for (i, row) in self.k.iter().enumerate() {
            let mut u = 0.0;
            for (kij, xj) in row.iter().zip(x.iter()) {
                u -= kij * xj;
            }
            for (kij, fj) in self.k_force[i].iter().zip(force_n.iter()) {
                u -= kij * fj;
            }
            let sat = u.clamp(-self.force_limit_n, self.force_limit_n);
            out.force_request_n[i] = if sat.is_finite() { sat } else { 0.0 };
            out.terms[i] = PidTerms {
                p: u,
                unsaturated: u,
                output: out.force_request_n[i],
                ..PidTerms::default()
            };
        }
        out
    }
}

/// The control law a bench runs: the paper's skyhook-PID or full-state feedback.
// The LQG variant carries its observer's matrices (about 2 KB). Boxing it would need a heap,
// which the ECU build does not have; the law is built once per run and never moved per cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ControlLaw {
    /// Two SISO skyhook-PID loops (also the passive mode).
    SkyhookPid(SkyhookPid),
    /// u = −K x.
    StateFeedback(StateFeedback),
    /// u = −K x̂, x̂ from a steady-state Kalman observer on the car's sensors (LQG).
    ObservedStateFeedback(ObservedStateFeedback),
}

impl ControlLaw {
    /// One sample.
    #[inline]
    pub fn update(&mut self, s: &SuspensionSensors) -> ControllerOutput {
        match self {
            ControlLaw::SkyhookPid(c) => c.update(s),
            ControlLaw::StateFeedback(c) => c.update(s),
            ControlLaw::ObservedStateFeedback(c) => c.update(s),
        }
    }

    /// Clears any internal state.
    pub fn reset(&mut self) {
        match self {
            ControlLaw::SkyhookPid(c) => c.reset(),
            ControlLaw::ObservedStateFeedback(c) => c.observer.reset(),
            ControlLaw::StateFeedback(_) => {}
        }
    }
}

impl From<SkyhookPid> for ControlLaw {
    fn from(c: SkyhookPid) -> Self {
        ControlLaw::SkyhookPid(c)
    }
}

impl From<ObservedStateFeedback> for ControlLaw {
    fn from(c: ObservedStateFeedback) -> Self {
        ControlLaw::ObservedStateFeedback(c)
    }
}

impl From<StateFeedback> for ControlLaw {
    fn from(c: StateFeedback) -> Self {
        ControlLaw::StateFeedback(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_minus_k_x_and_saturates() {
        let mut k = [[0.0; 8]; 2];
        k[0][4] = 1000.0;
        k[1][1] = -2000.0;
        let c = StateFeedback::new(k, [[0.0; 2]; 2], 5000.0);
        let mut s = SuspensionSensors::default();
        s.state[4] = 0.5;
        s.state[1] = 0.1;
        assert_eq!(c.update(&s).force_request_n, [-500.0, 200.0]);
        s.state[4] = 100.0;
        assert_eq!(c.update(&s).force_request_n[0], -5000.0);
        s.state[4] = f64::NAN;
        assert_eq!(c.update(&s).force_request_n[0], 0.0);
    }
}
