//! Force stimuli: a waveform played instead of a control law (a dwell, a sine, a chirp,
//! or a time history resampled to the loop period), with a raised-cosine fade in and
//! out so it starts and ends at zero, and [`ToneMeter`], the single-bin DFT that
//! measures what the actuator delivered at the commanded frequency.
//!
//! Time line of a stimulus, in cycles of the loop period: `fade` cycles of fade-in, the
//! `body`, then `fade` cycles of fade-out; zero before and after. The waveform's own
//! time τ is 0 at the start of the body, so a sine's whole cycles (and a drive file's
//! first row) start where the fade-in ends. During the fades the waveform continues its
//! body (a sine keeps its phase, a chirp holds its end frequency, a dwell or a drive
//! holds its first or last value), scaled by w = ½(1 − cos(π·j/fade)).
//!
//! Pure and heap-free: a drive table is a borrowed slice already resampled to dt.

use core::f64::consts::PI;

/// Which actuators a stimulus drives; the other gets zero force.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum Corners {
    /// Front and rear together (the default).
    #[default]
    Both,
    /// The front actuator only.
    Front,
    /// The rear actuator only.
    Rear,
}

impl Corners {
    /// The name as in config.
    pub fn as_str(self) -> &'static str {
        match self {
            Corners::Both => "both",
            Corners::Front => "front",
            Corners::Rear => "rear",
        }
    }

    /// Whether corner `i` (0 front, 1 rear) is driven.
    pub fn drives(self, i: usize) -> bool {
        matches!(
            (self, i),
            (Corners::Both, _) | (Corners::Front, 0) | (Corners::Rear, 1)
        )
    }
}

/// How a sweep's instantaneous frequency moves from start to end.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum SweepLaw {
    /// f(τ) = f0 + (f1 − f0)·τ/T.
    Linear,
    /// f(τ) = f0·(f1/f0)^(τ/T): equal time per octave (the default; what identification
    /// uses).
    #[default]
    Log,
}

/// The waveform of a stimulus body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Waveform<'a> {
    /// Hold `force_n` for `duration_s`.
    Dwell {
        /// Force held, N.
        force_n: f64,
        /// Length of the hold, s.
        duration_s: f64,
    },
    /// offset + A·sin(2π f τ) for `cycles` periods.
    Sine {
        /// A, N.
        amplitude_n: f64,
        /// f, Hz.
        frequency_hz: f64,
        /// Number of periods in the body.
        cycles: f64,
        /// Offset, N.
        offset_n: f64,
    },
    /// A·sin(φ(τ)), a chirp from `f_start_hz` to `f_end_hz` over `duration_s`.
    Sweep {
        /// A, N.
        amplitude_n: f64,
        /// Start frequency, Hz.
        f_start_hz: f64,
        /// End frequency, Hz.
        f_end_hz: f64,
        /// Length, s.
        duration_s: f64,
        /// Linear or logarithmic.
        law: SweepLaw,
    },
    /// A force history, one `[front, rear]` sample per loop cycle.
    Drive {
        /// The resampled table.
        samples_n: &'a [[f64; 2]],
    },
}

/// A stimulus: a waveform, the corners it drives and its fade, at the loop period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForceStimulus<'a> {
    /// The body.
    pub waveform: Waveform<'a>,
    /// Which actuators it drives.
    pub corners: Corners,
    /// Length of the fade-in and of the fade-out, s (0: none).
    pub fade_s: f64,
    /// Loop period, s.
    pub dt_s: f64,
}

/// Cycles in `s` seconds at `dt_s`, rounded (non-finite or negative: 0).
fn cycles_in(s: f64, dt_s: f64) -> u64 {
    let n = libm::round(s / dt_s);
    if n.is_finite() && n > 0.0 {
        n as u64
    } else {
        0
    }
}

impl ForceStimulus<'_> {
    /// Cycles of each fade.
    pub fn fade_cycles(&self) -> u64 {
        cycles_in(self.fade_s, self.dt_s)
    }

    /// Cycles of the body.
    pub fn body_cycles(&self) -> u64 {
        match self.waveform {
            Waveform::Drive { samples_n } => samples_n.len() as u64,
            _ => cycles_in(self.body_s(), self.dt_s),
        }
    }

    /// Cycles from the start of the fade-in to the end of the fade-out; the force is zero
    /// from then on.
    pub fn total_cycles(&self) -> u64 {
        2 * self.fade_cycles() + self.body_cycles()
    }

    /// Length of the body, s.
    pub fn body_s(&self) -> f64 {
        match self.waveform {
            Waveform::Dwell { duration_s, .. } | Waveform::Sweep { duration_s, .. } => duration_s,
            Waveform::Sine {
                frequency_hz,
                cycles,
                ..
            } => cycles / frequency_hz,
            Waveform::Drive { samples_n } => samples_n.len() as f64 * self.dt_s,
        }
    }

    /// From the start of the fade-in to the end of the fade-out, s.
    pub fn total_s(&self) -> f64 {
        self.total_cycles() as f64 * self.dt_s
    }

    /// The force commanded on cycle `k` of the stimulus (k = 0 is the first cycle of the
    /// fade-in), [front, rear], N.
    pub fn force_n(&self, k: u64) -> [f64; 2] {
        let fade = self.fade_cycles();
        let body = self.body_cycles();
        if k >= 2 * fade + body {
            return [0.0; 2];
        }
        let w = if k < fade {
            0.5 * (1.0 - libm::cos(PI * k as f64 / fade as f64))
        } else if k >= fade + body {
            0.5 * (1.0 - libm::cos(PI * (2 * fade + body - k) as f64 / fade as f64))
        } else {
            1.0
        };
        let j = k as i64 - fade as i64;
        let v = self.body_at(j);
        [0, 1].map(|i| {
            if self.corners.drives(i) {
                w * v[i]
            } else {
                0.0
            }
        })
    }

    /// The waveform at body cycle `j` (negative before the body, ≥ body after it).
    fn body_at(&self, j: i64) -> [f64; 2] {
        let tau = j as f64 * self.dt_s;
        let one = |v: f64| [v, v];
        match self.waveform {
            Waveform::Dwell { force_n, .. } => one(force_n),
            Waveform::Sine {
                amplitude_n,
                frequency_hz,
                offset_n,
                ..
            } => one(offset_n + amplitude_n * libm::sin(2.0 * PI * frequency_hz * tau)),
            Waveform::Sweep { amplitude_n, .. } => {
                one(amplitude_n * libm::sin(self.sweep_phase_rad(tau)))
            }
            Waveform::Drive { samples_n } => match samples_n.len() {
                0 => [0.0; 2],
                n => samples_n[(j.max(0) as usize).min(n - 1)],
            },
        }
    }

    /// φ(τ) of a sweep; before the body the start frequency, after it the end frequency.
    fn sweep_phase_rad(&self, tau: f64) -> f64 {
        let Waveform::Sweep {
            f_start_hz: f0,
            f_end_hz: f1,
            duration_s: t,
            law,
            ..
        } = self.waveform
        else {
            return 0.0;
        };
        if tau < 0.0 {
            return 2.0 * PI * f0 * tau;
        }
        let inside = |tau: f64| {
            let ratio = f1 / f0;
            match law {
                SweepLaw::Log if libm::fabs(ratio - 1.0) > 1e-12 => {
                    let ln = libm::log(ratio);
                    2.0 * PI * f0 * t / ln * (libm::pow(ratio, tau / t) - 1.0)
                }
                _ => 2.0 * PI * (f0 * tau + (f1 - f0) * tau * tau / (2.0 * t)),
            }
        };
        if tau <= t {
            inside(tau)
        } else {
            inside(t) + 2.0 * PI * f1 * (tau - t)
        }
    }

    /// The largest |force| of the body, N (a fade only scales it down).
    pub fn peak_force_n(&self) -> f64 {
        match self.waveform {
            Waveform::Dwell { force_n, .. } => libm::fabs(force_n),
            Waveform::Sine {
                amplitude_n,
                offset_n,
                ..
            } => libm::fabs(offset_n) + libm::fabs(amplitude_n),
            Waveform::Sweep { amplitude_n, .. } => libm::fabs(amplitude_n),
            Waveform::Drive { samples_n } => samples_n
                .iter()
                .flat_map(|s| [0, 1].map(|i| if self.corners.drives(i) { s[i] } else { 0.0 }))
                .fold(0.0, |m, v| f64::max(m, libm::fabs(v))),
        }
    }

    /// The highest frequency the body contains, Hz (`None` for a dwell or a drive).
    pub fn max_frequency_hz(&self) -> Option<f64> {
        match self.waveform {
            Waveform::Sine { frequency_hz, .. } => Some(frequency_hz),
            Waveform::Sweep {
                f_start_hz,
                f_end_hz,
                ..
            } => Some(f64::max(f_start_hz, f_end_hz)),
            _ => None,
        }
    }

    /// The body's steepest slew, N/s: 2π·f·A for a sine, 2π·max(f0, f1)·A for a sweep
    /// (both bound every per-cycle step: |Δx| ≤ max|x'|·dt), zero for a dwell, and a
    /// drive table's steepest step over dt.
    pub fn body_slew_n_per_s(&self) -> f64 {
        match self.waveform {
            Waveform::Dwell { .. } => 0.0,
            Waveform::Sine { amplitude_n, .. } | Waveform::Sweep { amplitude_n, .. } => {
                2.0 * PI * self.max_frequency_hz().unwrap_or(0.0) * libm::fabs(amplitude_n)
            }
            Waveform::Drive { samples_n } => {
                steepest_step(samples_n, self.corners).map_or(0.0, |(_, d)| d / self.dt_s)
            }
        }
    }

    /// A bound on the per-cycle step during the fades, as N/s: the window's steepest
    /// step (at most π/(2·fade) per cycle) times the peak force, plus the body's slew.
    /// Without a fade, the jump from zero to the body's first or last value.
    pub fn fade_slew_n_per_s(&self) -> f64 {
        let fade = self.fade_cycles();
        if fade == 0 {
            let body = self.body_cycles() as i64;
            let edge = [self.body_at(0), self.body_at(body - 1)]
                .iter()
                .flat_map(|v| [0, 1].map(|i| if self.corners.drives(i) { v[i] } else { 0.0 }))
                .fold(0.0, |m, v| f64::max(m, libm::fabs(v)));
            return edge / self.dt_s;
        }
        let window_step = libm::sin(PI / (2.0 * fade as f64));
        self.peak_force_n() * window_step / self.dt_s + self.body_slew_n_per_s()
    }
}

/// The steepest step of a drive table over the driven corners: (index j of the step
/// from sample j to j + 1, |Δ| N). `None` for fewer than two samples.
pub fn steepest_step(samples_n: &[[f64; 2]], corners: Corners) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    for (j, w) in samples_n.windows(2).enumerate() {
        for (i, (b, a)) in w[1].iter().zip(&w[0]).enumerate() {
            if !corners.drives(i) {
                continue;
            }
            let d = libm::fabs(b - a);
            if best.is_none_or(|(_, b)| d > b) {
                best = Some((j, d));
            }
        }
    }
    best
}

/// Resamples a force history `(time_s, [front, rear] N)` with strictly increasing times
/// at `dt_s` by linear interpolation, from the first row's time to the last: writes
/// sample j (at t0 + j·dt) to `out[j]` and returns how many it wrote (at most
/// `out.len()`; the caller sizes `out` with [`resampled_len`]).
pub fn resample_linear(rows: &[(f64, [f64; 2])], dt_s: f64, out: &mut [[f64; 2]]) -> usize {
    let Some(&(t0, _)) = rows.first() else {
        return 0;
    };
    let n = resampled_len(rows, dt_s).min(out.len());
    let mut seg = 0;
    for (j, slot) in out.iter_mut().enumerate().take(n) {
        let t = t0 + j as f64 * dt_s;
        while seg + 2 < rows.len() && rows[seg + 1].0 < t {
            seg += 1;
        }
        *slot = if rows.len() == 1 {
            rows[0].1
        } else {
            let (ta, a) = rows[seg];
            let (tb, b) = rows[seg + 1];
            let u = ((t - ta) / (tb - ta)).clamp(0.0, 1.0);
            [0, 1].map(|i| a[i] + u * (b[i] - a[i]))
        };
    }
    n
}

/// How many samples [`resample_linear`] makes of `rows` at `dt_s`: one per whole period
/// from the first time to the last (within 1e-9 of a period), plus one.
pub fn resampled_len(rows: &[(f64, [f64; 2])], dt_s: f64) -> usize {
    match (rows.first(), rows.last()) {
        (Some(&(t0, _)), Some(&(t1, _))) => libm::floor((t1 - t0) / dt_s + 1e-9) as usize + 1,
        _ => 0,
    }
}

/// A single-bin DFT at one frequency over the samples pushed: the amplitude and phase lag
/// of a measured signal against the reference sin(2π f τ). Push exactly whole periods
/// (see [`ToneMeter::whole_period_cycles`]) so that an offset and the other harmonics
/// drop out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToneMeter {
    omega_dt: f64,
    sum_cos: [f64; 2],
    sum_sin: [f64; 2],
    n: u64,
}

impl ToneMeter {
    /// A meter at `frequency_hz`, sampled every `dt_s`.
    pub fn new(frequency_hz: f64, dt_s: f64) -> Self {
        Self {
            omega_dt: 2.0 * PI * frequency_hz * dt_s,
            sum_cos: [0.0; 2],
            sum_sin: [0.0; 2],
            n: 0,
        }
    }

    /// The cycles that hold the most whole periods of `frequency_hz` within `cycles`.
    pub fn whole_period_cycles(frequency_hz: f64, dt_s: f64, cycles: u64) -> u64 {
        let per_period = 1.0 / (frequency_hz * dt_s);
        let periods = libm::floor(cycles as f64 / per_period + 1e-9);
        libm::round(periods * per_period) as u64
    }

    /// Adds the sample measured at body cycle `j` (reference phase 2π f j dt).
    pub fn push(&mut self, j: u64, measured_n: [f64; 2]) {
        let (s, c) = libm::sincos(self.omega_dt * j as f64);
        for (i, y) in measured_n.iter().enumerate() {
            self.sum_cos[i] += y * c;
            self.sum_sin[i] += y * s;
        }
        self.n += 1;
    }

    /// Samples pushed.
    pub fn samples(&self) -> u64 {
        self.n
    }

    /// Per corner: (amplitude N, phase lag rad in (−π, π], positive when the measured
    /// signal lags the reference). `None` before any sample.
    pub fn result(&self) -> Option<[(f64, f64); 2]> {
        if self.n == 0 {
            return None;
        }
        let n = self.n as f64;
        Some([0, 1].map(|i| {
            // y = B sin(ωτ − φ) gives Σ y·cos = −(N/2)·B·sin φ, Σ y·sin = (N/2)·B·cos φ.
            let (c, s) = (self.sum_cos[i], self.sum_sin[i]);
            let amplitude = 2.0 / n * libm::sqrt(c * c + s * s);
            (amplitude, libm::atan2(-c, s))
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    fn sine(a: f64, f: f64, cycles: f64, fade_s: f64) -> ForceStimulus<'static> {
        ForceStimulus {
            waveform: Waveform::Sine {
                amplitude_n: a,
                frequency_hz: f,
                cycles,
                offset_n: 0.0,
            },
            corners: Corners::Both,
            fade_s,
            dt_s: DT,
        }
    }

    /// Max |Δ| per cycle over the whole stimulus and one cycle either side.
    fn max_step(s: &ForceStimulus) -> f64 {
        let mut prev = [0.0; 2];
        let mut m: f64 = 0.0;
        for k in 0..=s.total_cycles() + 1 {
            let f = s.force_n(k);
            for i in 0..2 {
                m = m.max((f[i] - prev[i]).abs());
            }
            prev = f;
        }
        m
    }

    #[test]
    fn a_sine_body_is_the_sine_and_the_fades_start_and_end_at_zero() {
        let s = sine(1000.0, 5.0, 4.0, 0.1);
        assert_eq!(s.fade_cycles(), 100);
        assert_eq!(s.body_cycles(), 800);
        assert_eq!(s.total_cycles(), 1000);
        assert_eq!(s.force_n(0), [0.0, 0.0]);
        // Body cycle 50 = 10 ms = a quarter period at 5 Hz: the crest.
        let crest = s.force_n(100 + 50);
        assert!((crest[0] - 1000.0).abs() < 1e-9, "{crest:?}");
        assert_eq!(crest[0], crest[1]);
        // Halfway through the fade-in the window is ½.
        let half = s.force_n(50);
        let expect = 0.5 * 1000.0 * (2.0 * PI * 5.0 * (-0.05f64)).sin();
        assert!((half[0] - expect).abs() < 1e-9, "{half:?} vs {expect}");
        assert_eq!(s.force_n(1000), [0.0, 0.0]);
        assert_eq!(s.force_n(5000), [0.0, 0.0]);
        assert!(s.force_n(999)[0].abs() < 1000.0 * 1e-3);
    }

    #[test]
    fn the_slew_bounds_hold_on_every_step() {
        for s in [
            sine(2000.0, 10.0, 5.0, 0.05),
            sine(4000.0, 1.0, 2.5, 0.2),
            ForceStimulus {
                waveform: Waveform::Dwell {
                    force_n: -3000.0,
                    duration_s: 0.3,
                },
                corners: Corners::Rear,
                fade_s: 0.02,
                dt_s: DT,
            },
            ForceStimulus {
                waveform: Waveform::Sweep {
                    amplitude_n: 500.0,
                    f_start_hz: 1.0,
                    f_end_hz: 40.0,
                    duration_s: 2.0,
                    law: SweepLaw::Log,
                },
                corners: Corners::Front,
                fade_s: 0.1,
                dt_s: DT,
            },
        ] {
            let step = max_step(&s);
            let bound = s.fade_slew_n_per_s().max(s.body_slew_n_per_s()) * DT;
            assert!(step <= bound + 1e-9, "{s:?}: {step} > {bound}");
            // And the bound is not loose by more than the fade's share.
            assert!(step > 0.5 * s.body_slew_n_per_s() * DT, "{s:?}");
        }
        // The sine's body slew is 2πfA.
        let s = sine(2000.0, 10.0, 5.0, 0.05);
        assert!((s.body_slew_n_per_s() - 2.0 * PI * 10.0 * 2000.0).abs() < 1e-6);
    }

    #[test]
    fn corners_select_the_actuator() {
        let mut s = sine(1000.0, 5.0, 4.0, 0.0);
        s.corners = Corners::Front;
        assert_eq!(s.force_n(50)[1], 0.0);
        assert!(s.force_n(50)[0] > 999.0);
        s.corners = Corners::Rear;
        assert_eq!(s.force_n(50)[0], 0.0);
        assert!(s.force_n(50)[1] > 999.0);
    }

    #[test]
    fn sweeps_move_their_frequency_from_start_to_end() {
        // The instantaneous frequency, from the phase's slope, at the start, middle and
        // end of the body.
        for (law, mid_hz) in [
            (SweepLaw::Linear, 10.5),
            (SweepLaw::Log, (1.0f64 * 20.0).sqrt()),
        ] {
            let s = ForceStimulus {
                waveform: Waveform::Sweep {
                    amplitude_n: 1.0,
                    f_start_hz: 1.0,
                    f_end_hz: 20.0,
                    duration_s: 4.0,
                    law,
                },
                corners: Corners::Both,
                fade_s: 0.0,
                dt_s: DT,
            };
            let f_at = |tau: f64| {
                let h = 1e-6;
                (s.sweep_phase_rad(tau + h) - s.sweep_phase_rad(tau - h)) / (2.0 * h) / (2.0 * PI)
            };
            assert!(
                (f_at(1e-3) - 1.0).abs() < 0.01,
                "{law:?} start {}",
                f_at(1e-3)
            );
            assert!(
                (f_at(2.0) - mid_hz).abs() < 0.01,
                "{law:?} mid {}",
                f_at(2.0)
            );
            assert!(
                (f_at(3.999) - 20.0).abs() < 0.05,
                "{law:?} end {}",
                f_at(3.999)
            );
            // After the body the end frequency holds, continuously.
            assert!((f_at(4.5) - 20.0).abs() < 1e-6);
            assert!((s.sweep_phase_rad(4.0 + 1e-9) - s.sweep_phase_rad(4.0)).abs() < 1e-6);
        }
    }

    #[test]
    fn resampling_interpolates_linearly_and_covers_the_file() {
        let rows = [
            (0.0, [0.0, 0.0]),
            (0.010, [100.0, -50.0]),
            (0.0105, [100.0, 0.0]),
            (0.020, [0.0, 0.0]),
        ];
        let n = resampled_len(&rows, DT);
        assert_eq!(n, 21);
        let mut out = [[f64::NAN; 2]; 32];
        assert_eq!(resample_linear(&rows, DT, &mut out), 21);
        assert!((out[5][0] - 50.0).abs() < 1e-9);
        assert!((out[5][1] + 25.0).abs() < 1e-9);
        assert!((out[10][0] - 100.0).abs() < 1e-9);
        // 11 ms lies in (10.5, 20) ms: 100 → 0 over 9.5 ms.
        assert!(
            (out[11][0] - 100.0 * (1.0 - 0.5 / 9.5)).abs() < 1e-9,
            "{:?}",
            out[11]
        );
        assert_eq!(out[20], [0.0, 0.0]);
        assert!(out[21][0].is_nan(), "nothing written past the end");
        // The steepest step: the rear's −50 → 0 within 0.5 ms, sampled as −50 at 10 ms
        // and 0 at 11 ms; the front's steepest is its fall, 100 N over 9.5 ms.
        let (j, d) = steepest_step(&out[..n], Corners::Both).unwrap();
        assert_eq!(j, 10);
        assert!((d - 50.0).abs() < 1e-9, "{d}");
        let (_, front) = steepest_step(&out[..n], Corners::Front).unwrap();
        assert!((front - 100.0 / 9.5).abs() < 1e-9, "{front}");
        // A short output buffer is never overrun.
        let mut short = [[0.0; 2]; 4];
        assert_eq!(resample_linear(&rows, DT, &mut short), 4);
    }

    #[test]
    fn a_drive_table_plays_one_sample_per_cycle_inside_its_fades() {
        let table = [[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]];
        let s = ForceStimulus {
            waveform: Waveform::Drive { samples_n: &table },
            corners: Corners::Both,
            fade_s: 2e-3,
            dt_s: DT,
        };
        assert_eq!(s.total_cycles(), 7);
        assert_eq!(s.force_n(0), [0.0, 0.0]);
        // Fade-in holds the first sample under the window (½ at k = 1).
        let close =
            |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9;
        assert!(close(s.force_n(1), [5.0, 10.0]), "{:?}", s.force_n(1));
        assert_eq!(s.force_n(2), [10.0, 20.0]);
        assert_eq!(s.force_n(4), [50.0, 60.0]);
        assert!(close(s.force_n(6), [25.0, 30.0]), "{:?}", s.force_n(6));
        assert_eq!(s.force_n(7), [0.0, 0.0]);
        assert_eq!(s.peak_force_n(), 60.0);
    }

    #[test]
    fn the_tone_meter_reads_amplitude_and_lag_over_whole_periods() {
        let (f, a, lag) = (7.0, 321.0, 0.6);
        let n = ToneMeter::whole_period_cycles(f, DT, 1000);
        // 7 periods in 1000 cycles: 7/0.007 = 1000.
        assert_eq!(n, 1000);
        let mut m = ToneMeter::new(f, DT);
        for j in 0..n {
            let tau = j as f64 * DT;
            let y = 150.0 + a * (2.0 * PI * f * tau - lag).sin();
            m.push(j, [y, -y]);
        }
        let [(af, lf), (ar, lr)] = m.result().unwrap();
        assert!((af - a).abs() < 1e-6 && (ar - a).abs() < 1e-6, "{af} {ar}");
        assert!((lf - lag).abs() < 1e-9, "{lf}");
        // The inverted signal lags by π more, wrapped.
        assert!((lr - (lag - PI)).abs() < 1e-9, "{lr}");
        assert!(ToneMeter::new(f, DT).result().is_none());
    }
}
