//! The run-time steady-state Kalman observer of the LQG law (no heap, fixed-size arrays;
//! the gain is designed offline by `plant::kalman`) and [`ObservedStateFeedback`], the
//! state feedback on its estimate.

use crate::skyhook::{ControllerOutput, SuspensionSensors};
use crate::state_feedback::{StateFeedback, WkState};

/// Number of measurements the observer reads ([`SuspensionSensors::measurements`]).
pub const MEASUREMENTS: usize = 6;

/// Observer states: the 8 plant states, then the road heights under both tyres.
pub const STATES: usize = 10;

/// ξ̂ = ξ̂⁻ + L (y − C ξ̂⁻ − D f), then ξ̂⁻ ← A ξ̂ + B f: the current-estimate form of a
/// steady-state Kalman filter on the half-car and the road under it (ξ = [z, y1, y2]),
/// with f the applied (measured) actuator force, N.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KalmanObserver {
    a: [[f64; STATES]; STATES],
    b: [[f64; 2]; STATES],
    c: [[f64; STATES]; MEASUREMENTS],
    d: [[f64; 2]; MEASUREMENTS],
    l: [[f64; MEASUREMENTS]; STATES],
    predicted: [f64; STATES],
}

impl KalmanObserver {
    /// An observer of the discrete model (A, B per N), measurements (C, D per N) and gain
    /// L, starting from the static equilibrium on a level road (ξ̂⁻ = 0).
    pub fn new(
        a: [[f64; STATES]; STATES],
        b: [[f64; 2]; STATES],
        c: [[f64; STATES]; MEASUREMENTS],
        d: [[f64; 2]; MEASUREMENTS],
        l: [[f64; MEASUREMENTS]; STATES],
    ) -> Self {
        Self {
            a,
            b,
            c,
            d,
            l,
            predicted: [0.0; STATES],
        }
    }

    /// One sample: the estimate of ξ at this sample from its measurements `y` and the
    /// force `f_n` applied over the coming step.
    #[inline]
    pub fn update(&mut self, y: &[f64; MEASUREMENTS], f_n: &[f64; 2]) -> [f64; STATES] {
        let mut innovation = [0.0; MEASUREMENTS];
        for (i, inn) in innovation.iter_mut().enumerate() {
            let mut p = self.d[i][0] * f_n[0] + self.d[i][1] * f_n[1];
            for (cij, xj) in self.c[i].iter().zip(&self.predicted) {
                p += cij * xj;
            }
            *inn = y[i] - p;
        }
        let mut x = self.predicted;
        for (xi, li) in x.iter_mut().zip(&self.l) {
            for (lij, ej) in li.iter().zip(&innovation) {
                *xi += lij * ej;
            }
        }
        // A non-finite measurement must not poison the estimate for the rest of the run:
        // fall back to the prediction for this sample.
        if !x.iter().all(|v| v.is_finite()) {
            x = self.predicted;
        }
        for (i, pi) in self.predicted.iter_mut().enumerate() {
            let mut v = self.b[i][0] * f_n[0] + self.b[i][1] * f_n[1];
            for (aij, xj) in self.a[i].iter().zip(&x) {
                v += aij * xj;
            }
            *pi = v;
        }
        x
    }

    /// Back to the static equilibrium.
    pub fn reset(&mut self) {
        self.predicted = [0.0; STATES];
    }
}

/// The LQG law: [`StateFeedback`] on the [`KalmanObserver`]'s estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObservedStateFeedback {
    /// The gain (designed on the full state).
    pub feedback: StateFeedback,
    /// The observer.
    pub observer: KalmanObserver,
    /// The comfort design's Wk filter and gain, driven by the estimate (`None`: the plain
    /// LQR gain).
    pub wk: Option<WkState>,
}

impl ObservedStateFeedback {
    /// One sample: estimate, then u = −K x̂ − K_f f (− K_w w, w the Wk filter on the
    /// estimated body acceleration C_a x̂ + D_a f, with the comfort design).
    #[inline]
    pub fn update(&mut self, s: &SuspensionSensors) -> ControllerOutput {
        let xi = self.observer.update(&s.measurements, &s.actuator_force_n);
        let mut x = [0.0; 8];
        x.copy_from_slice(&xi[..8]);
        match &mut self.wk {
            Some(wk) => wk.update(&self.feedback, &x, &s.actuator_force_n),
            None => self.feedback.update_state(&x, &s.actuator_force_n),
        }
    }

    /// Back to the static equilibrium and a filter at rest.
    pub fn reset(&mut self) {
        self.observer.reset();
        if let Some(wk) = &mut self.wk {
            wk.reset();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A decoupled toy: state 0 is a random walk measured directly, state 1 is not seen.
    fn toy(l0: f64) -> KalmanObserver {
        let mut a = [[0.0; STATES]; STATES];
        for (i, r) in a.iter_mut().enumerate() {
            r[i] = 1.0;
        }
        let mut c = [[0.0; STATES]; MEASUREMENTS];
        c[0][0] = 1.0;
        let mut l = [[0.0; MEASUREMENTS]; STATES];
        l[0][0] = l0;
        KalmanObserver::new(a, [[0.0; 2]; STATES], c, [[0.0; 2]; MEASUREMENTS], l)
    }

    #[test]
    fn the_estimate_moves_by_the_gain_times_the_innovation() {
        let mut o = toy(0.25);
        let y = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let x = o.update(&y, &[0.0; 2]);
        assert_eq!(x[0], 0.25);
        let x = o.update(&y, &[0.0; 2]);
        assert_eq!(x[0], 0.25 + 0.25 * 0.75);
        assert_eq!(x[1], 0.0);
    }

    #[test]
    fn the_comfort_lqg_filters_the_estimated_acceleration_and_resets() {
        // The toy observer estimates x₀ = 0.5 from y₀ = 1; the Wk term is a one-state
        // filter w⁺ = w + 2 x̂₀ with K_w = [100, 0], so the second sample commands −100.
        let mut filter = crate::WkFilter {
            a: [[0.0; crate::WK_STATES]; crate::WK_STATES],
            b: [0.0; crate::WK_STATES],
            c_acc: [0.0; 8],
            d_acc_per_n: [0.0; 2],
        };
        filter.a[0][0] = 1.0;
        filter.b[0] = 1.0;
        filter.c_acc[0] = 2.0;
        let mut k_wk = [[0.0; crate::WK_STATES]; 2];
        k_wk[0][0] = 100.0;
        let mut law = ObservedStateFeedback {
            feedback: StateFeedback::new([[0.0; 8]; 2], [[0.0; 2]; 2], 5000.0),
            observer: toy(0.5),
            wk: Some(WkState::new(filter, k_wk)),
        };
        let mut s = SuspensionSensors::default();
        s.measurements[0] = 1.0;
        assert_eq!(law.update(&s).force_request_n, [0.0, 0.0]);
        assert_eq!(law.wk.unwrap().state()[0], 1.0);
        assert_eq!(law.update(&s).force_request_n, [-100.0, 0.0]);
        law.reset();
        assert_eq!(law.wk.unwrap().state()[0], 0.0);
        s.measurements[0] = 0.0;
        assert_eq!(law.update(&s).force_request_n, [0.0, 0.0]);
    }

    #[test]
    fn a_non_finite_measurement_keeps_the_prediction() {
        let mut o = toy(0.5);
        o.update(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0], &[0.0; 2]);
        let x = o.update(&[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], &[0.0; 2]);
        assert_eq!(x[0], 0.5);
        o.reset();
        assert_eq!(o.update(&[0.0; 6], &[0.0; 2])[0], 0.0);
    }
}
