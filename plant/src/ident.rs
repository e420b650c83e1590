//! Frequency-response identification of an actuator from a logged stimulus and response
//! (issue 25, commissioning): the H1 estimate by Welch's method with its coherence, and a
//! fit of gain, order (a first-order lag or a second-order valve) and pure delay.
//!
//! H1 = P_uy / P_uu is the estimator that stays unbiased under noise on the *output*
//! (the force or pressure sensor), which is where a rig's noise is; the commanded force,
//! the input, is known exactly. The coherence γ² = |P_uy|² / (P_uu P_yy) says, bin by bin,
//! how much of the output is explained linearly by the input; the fit uses only bins
//! above a coherence floor, so a bin drowned in noise or driven by a nonlinearity (a
//! deadband, a slew limit) cannot pull the model.
//!
//! The fit: for a trial delay T the delay is removed (H' = H·e^{jωT}), and the
//! denominator D(s) = c0 + c1 s (+ c2 s²) of H' ≈ 1/D is found by linear least squares on
//! the relative error 1 − D(jω)·H'(jω) (Levy's method, weighted so that every bin counts
//! by its relative error). T is searched on a grid and refined by golden section. A
//! sampled system held between samples (ZOH) shows half a sample of delay on top of its
//! whole-cycle transport: the fit reports it as part of `delay_s`, which is the delay a
//! loop closed at that rate really sees.
//!
//! Offline numerics: these functions allocate; nothing here runs in the cycle.

use nalgebra::{Complex, Matrix3, Vector3};

/// Why an identification could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentError {
    /// The stimulus and response records differ in length.
    #[error(
        "the stimulus has {input} samples and the response {output}: they must be the same record"
    )]
    LengthMismatch {
        /// Stimulus samples.
        input: usize,
        /// Response samples.
        output: usize,
    },
    /// The Welch segment is not a power of two of at least 16 samples, or longer than the
    /// record.
    #[error("segment_len = {segment_len}: expected a power of two from 16 up to the record's {record} samples")]
    BadSegment {
        /// The requested segment length.
        segment_len: usize,
        /// The record length.
        record: usize,
    },
    /// The overlap is outside [0, 0.9].
    #[error("overlap = {0}: expected a fraction from 0 to 0.9")]
    BadOverlap(f64),
    /// A sample is NaN or infinite.
    #[error("sample {index} of the {which} is not finite ({value})")]
    NotFinite {
        /// "stimulus" or "response".
        which: &'static str,
        /// Sample index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The stimulus has no power (all zero or constant).
    #[error("the stimulus has no power: nothing to identify")]
    NoExcitation,
    /// Too few bins in the fit band pass the coherence floor.
    #[error(
        "{points} bins between {f_lo_hz} and {f_hi_hz} Hz have coherence ≥ {min_coherence} \
         (at least {needed} are needed): excite the band harder, record longer, or lower the floor"
    )]
    TooFewCoherentBins {
        /// Bins that passed.
        points: usize,
        /// Bins needed.
        needed: usize,
        /// Band start, Hz.
        f_lo_hz: f64,
        /// Band end, Hz.
        f_hi_hz: f64,
        /// The coherence floor.
        min_coherence: f64,
    },
    /// The fit found a model that is not a stable, positive-gain lag.
    #[error("the fitted {order}-order model is not a stable lag with positive gain (coefficients {coefficients:?}): the record does not look like an actuator")]
    Unphysical {
        /// The order tried.
        order: u8,
        /// Its denominator coefficients c0, c1, c2.
        coefficients: [f64; 3],
    },
}

/// How the Welch estimate splits the record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WelchOptions {
    /// Samples per segment, a power of two (the frequency resolution is 1/(len·dt)).
    pub segment_len: usize,
    /// Fraction of a segment shared with the next, 0–0.9 (0.5 is usual with a Hann window).
    pub overlap: f64,
}

impl Default for WelchOptions {
    fn default() -> Self {
        WelchOptions {
            segment_len: 1024,
            overlap: 0.5,
        }
    }
}

/// A measured frequency response: H1 and its coherence, bin by bin from DC up to Nyquist.
#[derive(Debug, Clone, PartialEq)]
pub struct FrequencyResponse {
    /// Bin frequencies, Hz.
    pub freq_hz: Vec<f64>,
    /// H1 = P_uy / P_uu per bin (output units per input unit).
    pub h: Vec<Complex<f64>>,
    /// Magnitude-squared coherence per bin, 0–1.
    pub coherence: Vec<f64>,
    /// Segments averaged.
    pub segments: usize,
}

/// Estimates the frequency response from `input` to `output`, both sampled every `dt_s`,
/// by Welch's method (Hann window, mean removed per segment).
pub fn welch_h1(
    input: &[f64],
    output: &[f64],
    dt_s: f64,
    opts: WelchOptions,
) -> Result<FrequencyResponse, IdentError> {
    if input.len() != output.len() {
        return Err(IdentError::LengthMismatch {
            input: input.len(),
            output: output.len(),
        });
    }
    let n = opts.segment_len;
    if n < 16 || !n.is_power_of_two() || n > input.len() {
        return Err(IdentError::BadSegment {
            segment_len: n,
            record: input.len(),
        });
    }
    if !(0.0..=0.9).contains(&opts.overlap) {
        return Err(IdentError::BadOverlap(opts.overlap));
    }
    for (which, x) in [("stimulus", input), ("response", output)] {
        if let Some((index, &value)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(IdentError::NotFinite {
                which,
                index,
                value,
            });
        }
    }
    let hop = ((n as f64) * (1.0 - opts.overlap)).round().max(1.0) as usize;
    let window: Vec<f64> = (0..n)
        .map(|i| 0.5 - 0.5 * (2.0 * core::f64::consts::PI * i as f64 / n as f64).cos())
        .collect();
    let bins = n / 2 + 1;
    let (mut puu, mut pyy) = (vec![0.0; bins], vec![0.0; bins]);
    let mut puy = vec![Complex::new(0.0, 0.0); bins];
    let (mut bu, mut by) = (
        vec![Complex::new(0.0, 0.0); n],
        vec![Complex::new(0.0, 0.0); n],
    );
    let mut segments = 0;
    let mut start = 0;
    while start + n <= input.len() {
        load_segment(&input[start..start + n], &window, &mut bu);
        load_segment(&output[start..start + n], &window, &mut by);
        fft_in_place(&mut bu);
        fft_in_place(&mut by);
        for k in 0..bins {
            puu[k] += bu[k].norm_sqr();
            pyy[k] += by[k].norm_sqr();
            puy[k] += bu[k].conj() * by[k];
        }
        segments += 1;
        start += hop;
    }
    if puu.iter().skip(1).all(|&p| p <= f64::MIN_POSITIVE) {
        return Err(IdentError::NoExcitation);
    }
    let df_hz = 1.0 / (n as f64 * dt_s);
    let mut h = Vec::with_capacity(bins);
    let mut coherence = Vec::with_capacity(bins);
    for k in 0..bins {
        if puu[k] > f64::MIN_POSITIVE {
            h.push(puy[k] / puu[k]);
            let den = puu[k] * pyy[k];
            coherence.push(if den > 0.0 {
                (puy[k].norm_sqr() / den).min(1.0)
            } else {
                0.0
            });
        } else {
            h.push(Complex::new(0.0, 0.0));
            coherence.push(0.0);
        }
    }
    Ok(FrequencyResponse {
        freq_hz: (0..bins).map(|k| k as f64 * df_hz).collect(),
        h,
        coherence,
        segments,
    })
}

/// Copies a segment, mean removed and windowed, into the FFT buffer.
fn load_segment(x: &[f64], window: &[f64], buf: &mut [Complex<f64>]) {
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    for ((b, &v), &w) in buf.iter_mut().zip(x).zip(window) {
        *b = Complex::new((v - mean) * w, 0.0);
    }
}

/// In-place iterative radix-2 FFT (the length is a power of two; checked by the caller).
fn fft_in_place(a: &mut [Complex<f64>]) {
    let n = a.len();
    let mut j = 0;
    for i in 1..n {
        let mut bit = n >> 1;
        while j & bit != 0 {
            j ^= bit;
            bit >>= 1;
        }
        j |= bit;
        if i < j {
            a.swap(i, j);
        }
    }
    let mut len = 2;
    while len <= n {
        let ang = -2.0 * core::f64::consts::PI / len as f64;
        let w_len = Complex::new(ang.cos(), ang.sin());
        for chunk in a.chunks_mut(len) {
            let mut w = Complex::new(1.0, 0.0);
            let (lo, hi) = chunk.split_at_mut(len / 2);
            for (x, y) in lo.iter_mut().zip(hi.iter_mut()) {
                let t = *y * w;
                *y = *x - t;
                *x += t;
                w *= w_len;
            }
        }
        len <<= 1;
    }
}

/// Which model orders the fit may choose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OrderChoice {
    /// A first-order lag plus delay.
    First,
    /// A second-order (valve) lag plus delay.
    Second,
    /// The second order only when it halves the first order's residual (a valve's
    /// resonance is plain in the data); otherwise the first.
    Auto,
}

/// What the fit uses of a [`FrequencyResponse`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// The band fitted, Hz (lowest, highest).
    pub band_hz: (f64, f64),
    /// Bins below this coherence are left out.
    pub min_coherence: f64,
    /// The longest delay searched, s.
    pub max_delay_s: f64,
    /// The orders allowed.
    pub order: OrderChoice,
}

/// A fitted actuator: `gain · e^{−s·delay} / D(s)`, with D a first-order lag
/// (1 + s/ωc) or a second-order one (1 + 2ζ s/ωn + s²/ωn²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorFit {
    /// Static gain (applied force per commanded force).
    pub gain: f64,
    /// 1 or 2.
    pub order: u8,
    /// The −3 dB corner (order 1) or the natural frequency (order 2), Hz.
    pub bandwidth_hz: f64,
    /// The damping ratio (order 2); `None` for order 1.
    pub damping_ratio: Option<f64>,
    /// Pure delay, s.
    pub delay_s: f64,
    /// RMS relative error |1 − H_model⁻¹·H| over the bins used.
    pub residual: f64,
    /// Bins used.
    pub points: usize,
}

impl ActuatorFit {
    /// The model's frequency response at `f_hz`.
    pub fn response(&self, f_hz: f64) -> Complex<f64> {
        let s = Complex::new(0.0, 2.0 * core::f64::consts::PI * f_hz);
        let wn = 2.0 * core::f64::consts::PI * self.bandwidth_hz;
        let den = match self.damping_ratio {
            Some(z) => Complex::new(1.0, 0.0) + s * (2.0 * z / wn) + s * s / (wn * wn),
            None => Complex::new(1.0, 0.0) + s / wn,
        };
        (-s * self.delay_s).exp() * self.gain / den
    }
}

/// A bin the fit uses: angular frequency and the measured response.
#[derive(Clone, Copy)]
struct Bin {
    w: f64,
    h: Complex<f64>,
}

/// Fits gain, order and delay to the coherent bins of `frf` inside the band.
pub fn fit_actuator(frf: &FrequencyResponse, opts: FitOptions) -> Result<ActuatorFit, IdentError> {
    let (f_lo_hz, f_hi_hz) = opts.band_hz;
    let bins: Vec<Bin> = frf
        .freq_hz
        .iter()
        .zip(&frf.h)
        .zip(&frf.coherence)
        .filter(|((&f, _), &c)| f > 0.0 && f >= f_lo_hz && f <= f_hi_hz && c >= opts.min_coherence)
        .map(|((&f, &h), _)| Bin {
            w: 2.0 * core::f64::consts::PI * f,
            h,
        })
        .collect();
    let needed = 6;
    if bins.len() < needed {
        return Err(IdentError::TooFewCoherentBins {
            points: bins.len(),
            needed,
            f_lo_hz,
            f_hi_hz,
            min_coherence: opts.min_coherence,
        });
    }
    let first = || fit_order(&bins, 1, opts.max_delay_s);
    let second = || fit_order(&bins, 2, opts.max_delay_s);
    match opts.order {
        OrderChoice::First => first(),
        OrderChoice::Second => second(),
        OrderChoice::Auto => {
            let one = first();
            match (one, second()) {
                (Ok(a), Ok(b)) if b.residual < 0.5 * a.residual => Ok(b),
                (Ok(a), _) => Ok(a),
                (Err(_), Ok(b)) => Ok(b),
                (Err(e), Err(_)) => Err(e),
            }
        }
    }
}

/// The best delay for one order: a grid, then golden-section refinement around the best
/// grid point.
fn fit_order(bins: &[Bin], order: u8, max_delay_s: f64) -> Result<ActuatorFit, IdentError> {
    let steps = 200;
    let at = |t: f64| levy(bins, order, t).1;
    let mut best_t = 0.0;
    let mut best = f64::INFINITY;
    for i in 0..=steps {
        let t = max_delay_s * i as f64 / steps as f64;
        let r = at(t);
        if r < best {
            best = r;
            best_t = t;
        }
    }
    let h = max_delay_s / steps as f64;
    let (mut a, mut b) = ((best_t - h).max(0.0), (best_t + h).min(max_delay_s));
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..60 {
        let (x1, x2) = (b - g * (b - a), a + g * (b - a));
        if at(x1) < at(x2) {
            b = x2;
        } else {
            a = x1;
        }
    }
    let delay_s = 0.5 * (a + b);
    let (c, residual) = levy(bins, order, delay_s);
    let unphysical = IdentError::Unphysical {
        order,
        coefficients: c,
    };
    if !(c[0] > 0.0 && c[1] > 0.0 && (order == 1 || c[2] > 0.0)) {
        return Err(unphysical);
    }
    let gain = 1.0 / c[0];
    let (bandwidth_hz, damping_ratio) = if order == 1 {
        (c[0] / c[1] / (2.0 * core::f64::consts::PI), None)
    } else {
        let wn = (c[0] / c[2]).sqrt();
        (
            wn / (2.0 * core::f64::consts::PI),
            Some(c[1] * wn / (2.0 * c[0])),
        )
    };
    Ok(ActuatorFit {
        gain,
        order,
        bandwidth_hz,
        damping_ratio,
        delay_s,
        residual,
        points: bins.len(),
    })
}

/// Levy's linear least squares for a fixed delay: the real coefficients c of
/// D(s) = c0 + c1 s + c2 s² minimising Σ |1 − D(jω)·H(jω)·e^{jωT}|². Returns c and the
/// RMS residual.
fn levy(bins: &[Bin], order: u8, delay_s: f64) -> ([f64; 3], f64) {
    let m = usize::from(order) + 1;
    // Rows: the real and imaginary parts of D(jω)·H', linear in c; target 1 + 0j.
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    let row = |b: &Bin| -> [Complex<f64>; 3] {
        let hp = b.h * Complex::new(0.0, b.w * delay_s).exp();
        let s = Complex::new(0.0, b.w);
        [hp, s * hp, s * s * hp]
    };
    for b in bins {
        let r = row(b);
        for (part, target) in [(0usize, 1.0), (1, 0.0)] {
            let v = |z: Complex<f64>| if part == 0 { z.re } else { z.im };
            for i in 0..m {
                for j in 0..m {
                    ata[(i, j)] += v(r[i]) * v(r[j]);
                }
                atb[i] += v(r[i]) * target;
            }
        }
    }
    for i in m..3 {
        ata[(i, i)] = 1.0;
    }
    let x = ata.lu().solve(&atb).unwrap_or_else(Vector3::zeros);
    let c = [x[0], x[1], if m == 3 { x[2] } else { 0.0 }];
    let sum: f64 = bins
        .iter()
        .map(|b| {
            let r = row(b);
            (Complex::new(1.0, 0.0) - (r[0] * c[0] + r[1] * c[1] + r[2] * c[2])).norm_sqr()
        })
        .sum();
    (c, (sum / bins.len() as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT_S: f64 = 1e-3;

    /// A deterministic broadband stimulus (uniform noise from an LCG), ±1.
    fn stimulus(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect()
    }

    /// A first-order lag (exact ZOH discretisation) after `delay` whole samples.
    fn first_order(u: &[f64], gain: f64, bw_hz: f64, delay: usize) -> Vec<f64> {
        let a = (-2.0 * core::f64::consts::PI * bw_hz * DT_S).exp();
        let mut y = vec![0.0; u.len()];
        for k in 1..u.len() {
            let uk = if k > delay { u[k - 1 - delay] } else { 0.0 };
            y[k] = a * y[k - 1] + (1.0 - a) * gain * uk;
        }
        y
    }

    /// A second-order lag (semi-implicit Euler at 10 substeps per sample, input held)
    /// after `delay` whole samples.
    fn second_order(u: &[f64], gain: f64, wn_hz: f64, zeta: f64, delay: usize) -> Vec<f64> {
        let wn = 2.0 * core::f64::consts::PI * wn_hz;
        let (mut x, mut v) = (0.0, 0.0);
        let sub = 10;
        let h = DT_S / sub as f64;
        let mut y = vec![0.0; u.len()];
        for k in 1..u.len() {
            let uk = if k > delay { u[k - 1 - delay] } else { 0.0 };
            for _ in 0..sub {
                v += h * (wn * wn * (gain * uk - x) - 2.0 * zeta * wn * v);
                x += h * v;
            }
            y[k] = x;
        }
        y
    }

    fn opts(order: OrderChoice) -> FitOptions {
        FitOptions {
            band_hz: (1.0, 150.0),
            min_coherence: 0.9,
            max_delay_s: 0.02,
            order,
        }
    }

    fn close(a: f64, b: f64, rel: f64) -> bool {
        ((a - b) / b).abs() <= rel
    }

    #[test]
    fn a_first_order_lag_with_three_cycles_of_delay_is_recovered() {
        let u = stimulus(60_000, 7);
        let y = first_order(&u, 0.9, 30.0, 3);
        let frf = welch_h1(&u, &y, DT_S, WelchOptions::default()).unwrap();
        assert!(frf.segments > 100, "{}", frf.segments);
        let fit = fit_actuator(&frf, opts(OrderChoice::Auto)).unwrap();
        assert_eq!(fit.order, 1, "{fit:?}");
        assert!(close(fit.gain, 0.9, 0.02), "{fit:?}");
        assert!(close(fit.bandwidth_hz, 30.0, 0.05), "{fit:?}");
        // Three whole samples plus the hold's half sample.
        assert!((fit.delay_s - 3.5e-3).abs() < 0.25e-3, "{fit:?}");
        assert!(fit.residual < 0.05, "{fit:?}");
        // Noise-free and linear: the coherence is 1 in the band.
        let k = frf.freq_hz.iter().position(|&f| f >= 20.0).unwrap();
        assert!(frf.coherence[k] > 0.99, "{}", frf.coherence[k]);
    }

    #[test]
    fn a_resonant_valve_is_fitted_as_second_order() {
        let u = stimulus(60_000, 11);
        let y = second_order(&u, 1.1, 40.0, 0.3, 2);
        let frf = welch_h1(&u, &y, DT_S, WelchOptions::default()).unwrap();
        let fit = fit_actuator(&frf, opts(OrderChoice::Auto)).unwrap();
        assert_eq!(fit.order, 2, "{fit:?}");
        assert!(close(fit.gain, 1.1, 0.03), "{fit:?}");
        assert!(close(fit.bandwidth_hz, 40.0, 0.05), "{fit:?}");
        assert!(close(fit.damping_ratio.unwrap(), 0.3, 0.15), "{fit:?}");
        assert!((fit.delay_s - 2.5e-3).abs() < 0.4e-3, "{fit:?}");
        // The first order cannot describe the resonance.
        let one = fit_actuator(&frf, opts(OrderChoice::First)).unwrap();
        assert!(one.residual > 2.0 * fit.residual, "{one:?} vs {fit:?}");
    }

    #[test]
    fn sensor_noise_lowers_the_coherence_but_not_the_h1_estimate() {
        let u = stimulus(120_000, 3);
        let noise = stimulus(120_000, 99);
        let clean = first_order(&u, 1.0, 25.0, 1);
        let y: Vec<f64> = clean.iter().zip(&noise).map(|(a, n)| a + 0.3 * n).collect();
        let frf = welch_h1(&u, &y, DT_S, WelchOptions::default()).unwrap();
        let k = frf.freq_hz.iter().position(|&f| f >= 10.0).unwrap();
        assert!(
            frf.coherence[k] < 0.98 && frf.coherence[k] > 0.5,
            "{}",
            frf.coherence[k]
        );
        let fit = fit_actuator(
            &frf,
            FitOptions {
                min_coherence: 0.5,
                ..opts(OrderChoice::First)
            },
        )
        .unwrap();
        assert!(close(fit.gain, 1.0, 0.05), "{fit:?}");
        assert!(close(fit.bandwidth_hz, 25.0, 0.1), "{fit:?}");
    }

    #[test]
    fn an_output_unrelated_to_the_input_is_refused() {
        let u = stimulus(30_000, 5);
        let y = stimulus(30_000, 6);
        let frf = welch_h1(&u, &y, DT_S, WelchOptions::default()).unwrap();
        let e = fit_actuator(&frf, opts(OrderChoice::Auto)).unwrap_err();
        assert!(matches!(e, IdentError::TooFewCoherentBins { .. }), "{e}");
        assert!(e.to_string().contains("coherence ≥ 0.9"), "{e}");
    }

    #[test]
    fn bad_records_are_refused_naming_what_is_wrong() {
        let u = stimulus(4096, 1);
        let o = WelchOptions::default();
        assert!(matches!(
            welch_h1(&u, &u[..4000], DT_S, o),
            Err(IdentError::LengthMismatch {
                input: 4096,
                output: 4000
            })
        ));
        let seg = WelchOptions {
            segment_len: 1000,
            ..o
        };
        assert!(welch_h1(&u, &u, DT_S, seg)
            .unwrap_err()
            .to_string()
            .contains("segment_len = 1000"));
        let mut bad = u.clone();
        bad[17] = f64::NAN;
        assert!(welch_h1(&u, &bad, DT_S, o)
            .unwrap_err()
            .to_string()
            .contains("sample 17 of the response"));
        let flat = vec![2.0; 4096];
        assert_eq!(welch_h1(&flat, &u, DT_S, o), Err(IdentError::NoExcitation));
        assert!(matches!(
            welch_h1(&u, &u, DT_S, WelchOptions { overlap: 0.95, ..o }),
            Err(IdentError::BadOverlap(_))
        ));
    }

    #[test]
    fn the_fft_matches_a_direct_dft() {
        let x = stimulus(64, 2);
        let mut a: Vec<Complex<f64>> = x.iter().map(|&v| Complex::new(v, 0.0)).collect();
        fft_in_place(&mut a);
        for (k, got) in a.iter().enumerate() {
            let want: Complex<f64> = x
                .iter()
                .enumerate()
                .map(|(n, &v)| {
                    let ang = -2.0 * core::f64::consts::PI * (k * n) as f64 / 64.0;
                    Complex::new(ang.cos(), ang.sin()) * v
                })
                .sum();
            assert!((got - want).norm() < 1e-9, "bin {k}: {got} vs {want}");
        }
    }

    #[test]
    fn the_model_response_matches_its_definition() {
        let fit = ActuatorFit {
            gain: 2.0,
            order: 1,
            bandwidth_hz: 10.0,
            damping_ratio: None,
            delay_s: 0.0,
            residual: 0.0,
            points: 0,
        };
        // At the corner: |H| = gain/√2, phase −45°.
        let h = fit.response(10.0);
        assert!((h.norm() - 2.0 / 2f64.sqrt()).abs() < 1e-12);
        assert!((h.arg() + core::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }
}
