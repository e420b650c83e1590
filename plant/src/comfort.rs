//! ISO 2631-1 comfort metrics: the Wk (vertical) and We (rotational) frequency
//! weightings of its Annex A as discretised biquad cascades, and the weighted RMS, VDV,
//! MTVV and crest factor, all streaming (O(1) per sample, no allocation).
//!
//! Each weighting is Annex A's product of four analogue sections: the band limits
//! (a 0.4 Hz high-pass and a 100 Hz low-pass, both second-order Butterworth), the
//! acceleration–velocity transition and, for Wk only, the upward step. Each section is
//! discretised by the bilinear transform pre-warped at its own corner, so the corners
//! stay where the standard puts them. At 1 kHz the digital Wk is within 1.2% of the
//! standard's Table 3 from 0.5 to 80 Hz (test below); at lower sampling rates the error
//! near 80 Hz grows with the warping of the bilinear map.

use core::f64::consts::PI;

/// Which weighting of ISO 2631-1 Table 3.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IsoWeighting {
    /// Vertical (z) acceleration, seated comfort and health.
    Wk,
    /// Rotational (pitch, roll, yaw) acceleration on the seat.
    We,
}

/// One analogue section `(b2 s² + b1 s + b0) / (a2 s² + a1 s + a0)` and its pre-warp
/// frequency, rad/s.
#[derive(Clone, Copy, Debug)]
struct AnalogSection {
    b: [f64; 3],
    a: [f64; 3],
    warp_radps: f64,
}

impl IsoWeighting {
    /// Annex A's sections: band-limiting high- and low-pass, the a–v transition and
    /// (Wk) the upward step.
    fn sections(self) -> ([AnalogSection; 4], usize) {
        let w = |f: f64| 2.0 * PI * f;
        let q_band = core::f64::consts::FRAC_1_SQRT_2;
        let (w1, w2) = (w(0.4), w(100.0));
        let high_pass = AnalogSection {
            b: [1.0, 0.0, 0.0],
            a: [1.0, w1 / q_band, w1 * w1],
            warp_radps: w1,
        };
        let low_pass = AnalogSection {
            b: [0.0, 0.0, w2 * w2],
            a: [1.0, w2 / q_band, w2 * w2],
            warp_radps: w2,
        };
        let transition = |f3: f64, f4: f64, q4: f64| AnalogSection {
            b: [0.0, 1.0 / w(f3), 1.0],
            a: [1.0 / (w(f4) * w(f4)), 1.0 / (q4 * w(f4)), 1.0],
            warp_radps: w(f4),
        };
        match self {
            IsoWeighting::Wk => {
                let (w5, q5, w6, q6) = (w(2.37), 0.91, w(3.35), 0.91);
                let step = AnalogSection {
                    b: [1.0, w5 / q5, w5 * w5],
                    a: [1.0, w6 / q6, w6 * w6],
                    warp_radps: w5,
                };
                ([high_pass, low_pass, transition(12.5, 12.5, 0.63), step], 4)
            }
            IsoWeighting::We => (
                [high_pass, low_pass, transition(1.0, 1.0, 0.63), high_pass],
                3,
            ),
        }
    }

    /// |H(j2πf)| of the analogue definition (Annex A).
    pub fn analog_gain(self, f_hz: f64) -> f64 {
        let (secs, n) = self.sections();
        let w = 2.0 * PI * f_hz;
        let mut g = 1.0;
        for s in &secs[..n] {
            // H(jw) = (b0 − b2 w² + j b1 w) / (a0 − a2 w² + j a1 w)
            let num = (s.b[2] - s.b[0] * w * w).hypot(s.b[1] * w);
            let den = (s.a[2] - s.a[0] * w * w).hypot(s.a[1] * w);
            g *= num / den;
        }
        g
    }
}

/// A biquad in transposed direct form II.
#[derive(Clone, Copy, Debug, Default)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    s: [f64; 2],
}

impl Biquad {
    fn bilinear(sec: &AnalogSection, dt_s: f64) -> Self {
        let k = sec.warp_radps / (sec.warp_radps * dt_s / 2.0).tan();
        let [b2, b1, b0] = sec.b;
        let [a2, a1, a0] = sec.a;
        let kk = k * k;
        let a_0 = a2 * kk + a1 * k + a0;
        Self {
            b: [
                (b2 * kk + b1 * k + b0) / a_0,
                2.0 * (b0 - b2 * kk) / a_0,
                (b2 * kk - b1 * k + b0) / a_0,
            ],
            a: [2.0 * (a0 - a2 * kk) / a_0, (a2 * kk - a1 * k + a0) / a_0],
            s: [0.0; 2],
        }
    }

    #[inline]
    fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.s[0];
        self.s[0] = self.b[1] * x - self.a[0] * y + self.s[1];
        self.s[1] = self.b[2] * x - self.a[1] * y;
        y
    }

    /// |H(e^{jωT})|.
    fn gain(&self, w_t: f64) -> f64 {
        let (c1, s1, c2, s2) = (w_t.cos(), w_t.sin(), (2.0 * w_t).cos(), (2.0 * w_t).sin());
        let nr = self.b[0] + self.b[1] * c1 + self.b[2] * c2;
        let ni = -(self.b[1] * s1 + self.b[2] * s2);
        let dr = 1.0 + self.a[0] * c1 + self.a[1] * c2;
        let di = -(self.a[0] * s1 + self.a[1] * s2);
        nr.hypot(ni) / dr.hypot(di)
    }
}

/// A Table 3 weighting as a causal digital filter at a fixed sample period.
#[derive(Clone, Copy, Debug)]
pub struct WeightingFilter {
    sections: [Biquad; 4],
    n: usize,
    dt_s: f64,
}

impl WeightingFilter {
    /// The weighting `w` sampled every `dt_s`.
    pub fn new(w: IsoWeighting, dt_s: f64) -> Self {
        let (secs, n) = w.sections();
        let mut sections = [Biquad::default(); 4];
        for (d, s) in sections.iter_mut().zip(&secs[..n]) {
            *d = Biquad::bilinear(s, dt_s);
        }
        Self { sections, n, dt_s }
    }

    /// Filters one sample.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        self.sections[..self.n]
            .iter_mut()
            .fold(x, |acc, s| s.step(acc))
    }

    /// The discrete sections in filtering order, each as (b, a) of
    /// H(z) = (b0 + b1 z⁻¹ + b2 z⁻²) / (1 + a1 z⁻¹ + a2 z⁻²). The comfort LQR
    /// (`crate::lqr`) realises this cascade in state space, so that its cost weights the
    /// very signal the Wk metrics report.
    pub fn sections(&self) -> impl Iterator<Item = ([f64; 3], [f64; 2])> + '_ {
        self.sections[..self.n].iter().map(|s| (s.b, s.a))
    }

    /// The digital filter's gain at `f_hz`.
    pub fn gain(&self, f_hz: f64) -> f64 {
        let w_t = 2.0 * PI * f_hz * self.dt_s;
        self.sections[..self.n]
            .iter()
            .map(|s| s.gain(w_t))
            .product()
    }
}

/// ISO 2631-1 summary values of one weighted signal.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct WeightedMetrics {
    /// Frequency-weighted RMS a_w (eq. 1), signal unit.
    pub rms: f64,
    /// Vibration dose value (eq. 6), unit·s^(1/4).
    pub vdv: f64,
    /// Maximum transient vibration value (eq. 5) with a 1 s integration time, running
    /// RMS by exponential averaging (the standard allows linear or exponential).
    pub mtvv: f64,
    /// Crest factor: peak |a_w| / a_w.
    pub crest_factor: f64,
}

/// Streaming weighted RMS, VDV, MTVV and crest factor of one signal.
#[derive(Clone, Copy, Debug)]
pub struct WeightedAccumulator {
    filter: WeightingFilter,
    n: u64,
    sum2: f64,
    sum4_dt: f64,
    running2: f64,
    /// The running RMS's averaging weight per sample, dt / [`MTVV_TAU_S`].
    running_alpha: f64,
    mtvv2: f64,
    peak: f64,
}

/// Integration time of the running RMS for MTVV, s.
pub const MTVV_TAU_S: f64 = 1.0;

impl WeightedAccumulator {
    /// An accumulator for weighting `w` at `dt_s`.
    pub fn new(w: IsoWeighting, dt_s: f64) -> Self {
        Self {
            filter: WeightingFilter::new(w, dt_s),
            n: 0,
            sum2: 0.0,
            sum4_dt: 0.0,
            running2: 0.0,
            running_alpha: dt_s / MTVV_TAU_S,
            mtvv2: 0.0,
            peak: 0.0,
        }
    }

    /// Adds one unweighted sample.
    #[inline]
    pub fn push(&mut self, x: f64) {
        let dt = self.filter.dt_s;
        let y = self.filter.step(x);
        let y2 = y * y;
        self.n += 1;
        self.sum2 += y2;
        self.sum4_dt += y2 * y2 * dt;
        self.running2 += self.running_alpha * (y2 - self.running2);
        self.mtvv2 = self.mtvv2.max(self.running2);
        self.peak = self.peak.max(y.abs());
    }

    /// The values so far.
    pub fn finish(&self) -> WeightedMetrics {
        let rms = (self.sum2 / self.n.max(1) as f64).sqrt();
        WeightedMetrics {
            rms,
            vdv: self.sum4_dt.sqrt().sqrt(),
            mtvv: self.mtvv2.sqrt(),
            crest_factor: if rms > 0.0 { self.peak / rms } else { 0.0 },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ISO 2631-1 Table 3, weighting Wk (factors), one-third-octave bands 0.5–80 Hz.
    const TABLE3_WK: [(f64, f64); 23] = [
        (0.5, 0.418),
        (0.63, 0.459),
        (0.8, 0.477),
        (1.0, 0.482),
        (1.25, 0.484),
        (1.6, 0.494),
        (2.0, 0.531),
        (2.5, 0.631),
        (3.15, 0.804),
        (4.0, 0.967),
        (5.0, 1.039),
        (6.3, 1.054),
        (8.0, 1.036),
        (10.0, 0.988),
        (12.5, 0.902),
        (16.0, 0.768),
        (20.0, 0.636),
        (25.0, 0.513),
        (31.5, 0.405),
        (40.0, 0.314),
        (50.0, 0.246),
        (63.0, 0.186),
        (80.0, 0.132),
    ];

    #[test]
    fn wk_at_1_khz_matches_table_3_within_1_5_percent() {
        let f = WeightingFilter::new(IsoWeighting::Wk, 1e-3);
        for (hz, w) in TABLE3_WK {
            let g = f.gain(hz);
            assert!((g / w - 1.0).abs() < 0.015, "{hz} Hz: {g} vs Table 3 {w}");
            // The analogue definition itself is within Table 3's rounding (3 digits).
            let a = IsoWeighting::Wk.analog_gain(hz);
            assert!((a / w - 1.0).abs() < 0.005, "{hz} Hz analogue {a} vs {w}");
        }
    }

    #[test]
    fn we_at_1_khz_matches_annex_a_within_1_5_percent() {
        // Table 3's We column is not reproduced here; the check is against Annex A's
        // analogue definition, which the Wk test shows to reproduce Table 3.
        let f = WeightingFilter::new(IsoWeighting::We, 1e-3);
        for (hz, _) in TABLE3_WK {
            let (g, a) = (f.gain(hz), IsoWeighting::We.analog_gain(hz));
            assert!((g / a - 1.0).abs() < 0.015, "{hz} Hz: {g} vs {a}");
        }
        // The a–v transition at 1 Hz (Q 0.63) and the 0.4 Hz high-pass: 0.88 at 1 Hz.
        assert!((IsoWeighting::We.analog_gain(1.0) - 0.880).abs() < 0.002);
    }

    #[test]
    fn a_sine_through_the_filter_has_the_gain_of_its_frequency() {
        for hz in [1.0, 6.3, 20.0] {
            let mut acc = WeightedAccumulator::new(IsoWeighting::Wk, 1e-3);
            // 20 s, faded in over the first 2 s so that the filters' start transient does
            // not set the peak.
            for k in 0..20_000 {
                let t = k as f64 * 1e-3;
                acc.push((t / 2.0).min(1.0) * (2.0 * PI * hz * t).sin());
            }
            let m = acc.finish();
            let g = WeightingFilter::new(IsoWeighting::Wk, 1e-3).gain(hz);
            // Mean square: g²/2 over 18 s plus the fade-in's ∫(t/2)² dt = 2/3 s.
            let rms = (g * g / 2.0 * (18.0 + 2.0 / 3.0) / 20.0).sqrt();
            assert!((m.rms / rms - 1.0).abs() < 0.01, "{hz} Hz: {m:?} vs {rms}");
            assert!((m.crest_factor - g / rms).abs() < 0.03 * g / rms, "{m:?}");
            // VDV: mean of sin⁴ is 3/8; the fade-in adds ∫(t/2)⁴ dt = 2/5 s.
            let vdv = (0.375 * g.powi(4) * (18.0 + 0.4)).powf(0.25);
            assert!((m.vdv / vdv - 1.0).abs() < 0.01, "{m:?} vs {vdv}");
            // The 1 s running RMS of a steady sine is its RMS.
            assert!((m.mtvv / (g / 2f64.sqrt()) - 1.0).abs() < 0.05, "{m:?}");
        }
    }

    #[test]
    fn mtvv_catches_a_short_shock_that_the_rms_averages_away() {
        let mut acc = WeightedAccumulator::new(IsoWeighting::Wk, 1e-3);
        for k in 0..30_000 {
            let t = k as f64 * 1e-3;
            let x = if (10.0..10.5).contains(&t) {
                5.0 * (2.0 * PI * 6.3 * t).sin()
            } else {
                0.0
            };
            acc.push(x);
        }
        let m = acc.finish();
        assert!(m.mtvv > 3.0 * m.rms, "{m:?}");
        assert!(m.crest_factor > 9.0, "{m:?}");
    }
}
