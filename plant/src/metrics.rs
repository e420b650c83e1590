//! Ride and handling metrics of Section III-N, accumulated sample by sample, with the
//! ISO 2631-1 weighted body and pitch accelerations ([`crate::comfort`]) and the validity
//! checks of the model: wheel lift-off (total tyre force below zero, which the linear tyre
//! allows) and the time each tyre is unloaded.
//!
//! The accumulator is O(1) per sample and never allocates, so the real-time loop can
//! compute the paper's metrics live instead of storing every sample.

use crate::comfort::{IsoWeighting, WeightedAccumulator, WeightedMetrics};

/// Fraction of the peak acceleration that defines settling (5%).
pub const SETTLING_FRACTION: f64 = 0.05;

/// One sample of what the metrics need.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MetricSample {
    /// Time, s.
    pub t_s: f64,
    /// Body acceleration, m/s².
    pub body_acc_mps2: f64,
    /// Body bounce displacement, m.
    pub body_disp_m: f64,
    /// Pitch, rad.
    pub pitch_rad: f64,
    /// Wheel displacements [front, rear], m.
    pub wheel_disp_m: [f64; 2],
    /// Actuator forces applied [front, rear], N.
    pub actuator_force_n: [f64; 2],
    /// Suspension deflections [front, rear], m.
    pub suspension_deflection_m: [f64; 2],
    /// Dynamic tyre forces [front, rear], N (compression positive).
    pub dynamic_tyre_force_n: [f64; 2],
    /// Pitch acceleration, rad/s² (ISO 2631-1 We-weighted).
    pub pitch_acc_radps2: f64,
}

/// Streaming metric accumulator.
#[derive(Clone, Copy, Debug)]
pub struct MetricsAccumulator {
    static_tyre_load_n: [f64; 2],
    force_limit_n: f64,
    n: u64,
    sum_acc2: f64,
    sum_pitch2: f64,
    peak_acc: f64,
    peak_acc_t: f64,
    last_exceed_t: f64,
    peak_disp: f64,
    peak_pitch: f64,
    peak_wheel: [f64; 2],
    peak_force: [f64; 2],
    peak_defl: [f64; 2],
    peak_dyn_tyre: [f64; 2],
    min_total_tyre: [f64; 2],
    lift_off_t: Option<f64>,
    wk_body: WeightedAccumulator,
    we_pitch: WeightedAccumulator,
    sum_dyn_tyre2: [f64; 2],
    sum_defl2: [f64; 2],
    unloaded_samples: [u64; 2],
    dt_s: f64,
}

/// Final metrics of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct RideMetrics {
    /// Samples accumulated.
    pub samples: u64,
    /// RMS body acceleration, m/s².
    pub rms_acc_mps2: f64,
    /// Peak |body acceleration|, m/s².
    pub peak_acc_mps2: f64,
    /// Peak |body displacement|, m.
    pub peak_disp_m: f64,
    /// RMS pitch, rad.
    pub rms_pitch_rad: f64,
    /// Peak |pitch|, rad.
    pub peak_pitch_rad: f64,
    /// Peak |wheel hop| [front, rear], m.
    pub peak_wheel_hop_m: [f64; 2],
    /// Last time |a| exceeded 5% of its peak, s (0 if the body never moved).
    pub settling_s: f64,
    /// Peak |actuator force| [front, rear], N.
    pub peak_force_n: [f64; 2],
    /// Peak force over the actuator limit [front, rear] (0..1).
    pub force_utilisation: [f64; 2],
    /// Peak |suspension deflection| [front, rear], m.
    pub peak_suspension_deflection_m: [f64; 2],
    /// Peak |dynamic tyre force| [front, rear], N.
    pub peak_dynamic_tyre_force_n: [f64; 2],
    /// Minimum total tyre force (static + dynamic) [front, rear], N.
    pub min_total_tyre_force_n: [f64; 2],
    /// True if a tyre's total force went below zero: the wheel would leave the road,
    /// which the linear (tension-capable) tyre model does not represent, so results
    /// after that instant are outside the model's validity.
    pub wheel_lift_off: bool,
    /// First time of lift-off, s.
    pub lift_off_t_s: Option<f64>,
    /// ISO 2631-1 Wk-weighted body vertical acceleration (at the centre of gravity), m/s².
    pub wk_body_acc: WeightedMetrics,
    /// ISO 2631-1 We-weighted pitch acceleration, rad/s².
    pub we_pitch_acc: WeightedMetrics,
    /// Road holding: RMS dynamic tyre force kt·(y − x) [front, rear], N.
    pub rms_dynamic_tyre_force_n: [f64; 2],
    /// Road holding: time with the total tyre force ≤ 0 (unloaded) [front, rear], s.
    pub unloaded_s: [f64; 2],
    /// Suspension working space: RMS deflection [front, rear], m (peak above).
    pub rms_suspension_deflection_m: [f64; 2],
}

impl MetricsAccumulator {
    /// A fresh accumulator. `static_tyre_load_n` is from
    /// [`crate::VehicleParams::static_tyre_load_n`]; `force_limit_n` the actuator limit;
    /// `dt_s` the sample period (the ISO 2631 weighting filters are designed for it).
    pub fn new(static_tyre_load_n: [f64; 2], force_limit_n: f64, dt_s: f64) -> Self {
        Self {
            static_tyre_load_n,
            force_limit_n,
            n: 0,
            sum_acc2: 0.0,
            sum_pitch2: 0.0,
            peak_acc: 0.0,
            peak_acc_t: 0.0,
            last_exceed_t: 0.0,
            peak_disp: 0.0,
            peak_pitch: 0.0,
            peak_wheel: [0.0; 2],
            peak_force: [0.0; 2],
            peak_defl: [0.0; 2],
            peak_dyn_tyre: [0.0; 2],
            min_total_tyre: static_tyre_load_n,
            lift_off_t: None,
            wk_body: WeightedAccumulator::new(IsoWeighting::Wk, dt_s),
            we_pitch: WeightedAccumulator::new(IsoWeighting::We, dt_s),
            sum_dyn_tyre2: [0.0; 2],
            sum_defl2: [0.0; 2],
            unloaded_samples: [0; 2],
            dt_s,
        }
    }

    /// Adds one sample.
    #[inline]
    pub fn push(&mut self, s: &MetricSample) {
        self.n += 1;
        let a = s.body_acc_mps2.abs();
        self.sum_acc2 += s.body_acc_mps2 * s.body_acc_mps2;
        self.sum_pitch2 += s.pitch_rad * s.pitch_rad;
        // Settling: only samples after the final peak can be the last exceedance of 5% of
        // it, so resetting at each new peak gives the exact answer in one pass.
        if a > self.peak_acc {
            self.peak_acc = a;
            self.peak_acc_t = s.t_s;
            self.last_exceed_t = s.t_s;
        } else if a > SETTLING_FRACTION * self.peak_acc {
            self.last_exceed_t = s.t_s;
        }
        self.peak_disp = self.peak_disp.max(s.body_disp_m.abs());
        self.peak_pitch = self.peak_pitch.max(s.pitch_rad.abs());
        for i in 0..2 {
            self.peak_wheel[i] = self.peak_wheel[i].max(s.wheel_disp_m[i].abs());
            self.peak_force[i] = self.peak_force[i].max(s.actuator_force_n[i].abs());
            self.peak_defl[i] = self.peak_defl[i].max(s.suspension_deflection_m[i].abs());
            self.peak_dyn_tyre[i] = self.peak_dyn_tyre[i].max(s.dynamic_tyre_force_n[i].abs());
            let total = self.static_tyre_load_n[i] + s.dynamic_tyre_force_n[i];
            if total < self.min_total_tyre[i] {
                self.min_total_tyre[i] = total;
            }
            if total < 0.0 && self.lift_off_t.is_none() {
                self.lift_off_t = Some(s.t_s);
            }
            self.unloaded_samples[i] += u64::from(total <= 0.0);
            self.sum_dyn_tyre2[i] += s.dynamic_tyre_force_n[i] * s.dynamic_tyre_force_n[i];
            self.sum_defl2[i] += s.suspension_deflection_m[i] * s.suspension_deflection_m[i];
        }
        self.wk_body.push(s.body_acc_mps2);
        self.we_pitch.push(s.pitch_acc_radps2);
    }

    /// The metrics so far.
    pub fn finish(&self) -> RideMetrics {
        let n = self.n.max(1) as f64;
        RideMetrics {
            samples: self.n,
            rms_acc_mps2: (self.sum_acc2 / n).sqrt(),
            peak_acc_mps2: self.peak_acc,
            peak_disp_m: self.peak_disp,
            rms_pitch_rad: (self.sum_pitch2 / n).sqrt(),
            peak_pitch_rad: self.peak_pitch,
            peak_wheel_hop_m: self.peak_wheel,
            settling_s: if self.peak_acc > 0.0 {
                self.last_exceed_t
            } else {
                0.0
            },
            peak_force_n: self.peak_force,
            force_utilisation: [
                self.peak_force[0] / self.force_limit_n,
                self.peak_force[1] / self.force_limit_n,
            ],
            peak_suspension_deflection_m: self.peak_defl,
            peak_dynamic_tyre_force_n: self.peak_dyn_tyre,
            min_total_tyre_force_n: self.min_total_tyre,
            wheel_lift_off: self.lift_off_t.is_some(),
            lift_off_t_s: self.lift_off_t,
            wk_body_acc: self.wk_body.finish(),
            we_pitch_acc: self.we_pitch.finish(),
            rms_dynamic_tyre_force_n: self.sum_dyn_tyre2.map(|s| (s / n).sqrt()),
            unloaded_s: self.unloaded_samples.map(|k| k as f64 * self.dt_s),
            rms_suspension_deflection_m: self.sum_defl2.map(|s| (s / n).sqrt()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, a: f64) -> MetricSample {
        MetricSample {
            t_s: t,
            body_acc_mps2: a,
            ..Default::default()
        }
    }

    #[test]
    fn rms_and_peak_of_a_known_signal() {
        let mut m = MetricsAccumulator::new([3000.0, 3000.0], 5000.0, 1e-3);
        for (i, a) in [3.0, -4.0, 0.0, 0.0].into_iter().enumerate() {
            m.push(&sample(i as f64, a));
        }
        let r = m.finish();
        assert_eq!(r.rms_acc_mps2, (25.0f64 / 4.0).sqrt());
        assert_eq!(r.peak_acc_mps2, 4.0);
    }

    #[test]
    fn settling_is_the_last_exceedance_of_five_percent_of_the_final_peak() {
        let mut m = MetricsAccumulator::new([3000.0, 3000.0], 5000.0, 1e-3);
        // A small early bump, then the peak at t=2, a tail above 5% (0.6 > 0.5) at t=4,
        // then values below 5% of 10.
        let data = [
            (0.0, 1.0),
            (1.0, 0.9),
            (2.0, -10.0),
            (3.0, 2.0),
            (4.0, 0.6),
            (5.0, 0.4),
            (6.0, 0.49),
        ];
        for (t, a) in data {
            m.push(&sample(t, a));
        }
        assert_eq!(m.finish().settling_s, 4.0);
    }

    #[test]
    fn lift_off_is_flagged_when_total_tyre_force_goes_negative() {
        let mut m = MetricsAccumulator::new([3000.0, 2500.0], 5000.0, 1e-3);
        let mut s = sample(0.5, 0.0);
        s.dynamic_tyre_force_n = [-2999.0, 0.0];
        m.push(&s);
        assert!(!m.finish().wheel_lift_off);
        s.t_s = 0.6;
        s.dynamic_tyre_force_n = [0.0, -2600.0];
        m.push(&s);
        let r = m.finish();
        assert!(r.wheel_lift_off);
        assert_eq!(r.lift_off_t_s, Some(0.6));
        assert_eq!(r.min_total_tyre_force_n, [1.0, -100.0]);
    }

    #[test]
    fn utilisation_is_peak_over_limit() {
        let mut m = MetricsAccumulator::new([3000.0, 3000.0], 5000.0, 1e-3);
        let mut s = sample(0.0, 0.0);
        s.actuator_force_n = [-2500.0, 4000.0];
        m.push(&s);
        assert_eq!(m.finish().force_utilisation, [0.5, 0.8]);
    }
}
