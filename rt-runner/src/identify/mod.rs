//! `rt-runner identify`'s numerics and its drive through the bench (issue 25 item 1): the
//! excitation, the run of it through [`Bench`] as a `[stimulus]` drive table, and the
//! H1 estimate and fit per axle (`plant::ident`).
//!
//! **Through the bench.** The excitation is a two-column drive table played by the
//! bench's stimulus player in place of the controller's update: every command passes the
//! supervisor (arming, every interlock, the safe ramp) and the `CommandEnvelope`, like
//! any `[stimulus]` (docs/stimulus.md). Nothing here writes to a link.
//!
//! **One axle at a time.** The front is excited while the rear is held at zero, then the
//! rear with the front at zero: each H1 then sees one input, so no cross-coupling through
//! the car can bias it, and the record is as long as two single-axle records.
//!
//! **The excitation** is periodic with the Welch segment's period (a power of two of
//! samples), so every segment holds the whole band: a log chirp (the default) or a
//! Schroeder-phased multisine on the segment's bins. Its amplitude is the smaller of
//! `amplitude_share · actuator.max_force_n` and what keeps its slew within
//! [`SLEW_SHARE`] of `actuator.max_slew_n_per_s` (a chirp: A·2π·f_top; a multisine: the
//! steepest step of the sum), so the envelope never clips it (a clipped record biases
//! H1). A raised-cosine fade in and out, as `ForceStimulus` fades.
//!
//! **Which samples pair.** The record of cycle k holds the command written in cycle k
//! and the force read at the start of cycle k, which the rig measured at the end of the
//! previous command's hold. Both are samples at the instant t_k, so the pair (u_k, y_k)
//! is the sampled-data response of the held command: its fitted delay includes the
//! zero-order hold's half cycle and any transport. The nominal in-process rig identifies
//! at about 0.5 ms, `[virtual_rig] extra_delay_ms = 3` at about 3.5 ms. (Pairing u_k with
//! y_{k+1}, the answer to command k, would take that whole cycle off: −0.5 ms nominal.)

pub mod figure;
pub mod model_file;

use std::sync::Arc;

use controller::Corners;
use plant::ident::{
    fit_actuator, welch_h1, ActuatorFit, FitOptions, FrequencyResponse, IdentError, OrderChoice,
    WelchOptions,
};

use crate::bench::{Bench, BenchPhase, SafeReason, SafetyLimits, Trip};
use crate::config::{BenchConfig, ConfigError, StimulusSection, StimulusSetup};
use crate::transport::{ActuatorLink, ControllerLink, InProcessController};

/// The share of `actuator.max_slew_n_per_s` the excitation may use at most: the rest is
/// headroom for the fades and for the envelope, which must never clip the record.
pub const SLEW_SHARE: f64 = 0.8;

/// The coherence floor of the fit and of the coherent band.
pub const MIN_COHERENCE: f64 = 0.9;

/// Fade in and out, s each.
pub const FADE_S: f64 = 0.2;

/// Full-amplitude time after the fade-in before the analysed window, s: the rig's
/// response to the periodic excitation settles (its lag and delay are far shorter).
pub const SETTLE_S: f64 = 0.1;

/// Zero force before the first and after each axle's excitation, s.
pub const GAP_S: f64 = 0.1;

/// The axles, in the order they are excited.
pub const AXLES: [&str; 2] = ["front", "rear"];

/// The excitation waveform.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Signal {
    /// A log chirp from f_lo to f_hi per segment (equal time per octave). Its crest
    /// factor is a sine's (√2) and its steepest slew A·2π·f_hi is known in closed form,
    /// so it puts the most power through the force and slew limits.
    Chirp,
    /// A Schroeder-phased multisine on every segment bin in the band: an exactly flat
    /// spectrum, but a higher crest factor and slew peaks of the sum, so a lower
    /// amplitude for the same limits.
    Multisine,
}

impl Signal {
    /// The name as on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Signal::Chirp => "chirp",
            Signal::Multisine => "multisine",
        }
    }
}

/// Everything the identification needs besides the bench: limits, band, record length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifyPlan {
    /// Loop period, s.
    pub dt_s: f64,
    /// `actuator.max_force_n`.
    pub max_force_n: f64,
    /// `actuator.max_slew_n_per_s`.
    pub max_slew_n_per_s: f64,
    /// Waveform.
    pub signal: Signal,
    /// Requested amplitude as a share of the force limit, (0, 1].
    pub amplitude_share: f64,
    /// Excitation band, Hz.
    pub f_lo_hz: f64,
    /// Excitation band, Hz.
    pub f_hi_hz: f64,
    /// Requested Welch segment length, s (rounded up to a power of two of samples).
    pub segment_s: f64,
    /// Welch averages (segments, 50 % overlap).
    pub averages: usize,
    /// The model orders the fit may choose.
    pub order: OrderChoice,
    /// The longest delay the fit scans, s.
    pub max_delay_s: f64,
}

/// A plan value out of range: the flag and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{flag} {value}: {expected}")]
pub struct PlanError {
    /// The flag (`--f-hi`, …).
    pub flag: &'static str,
    /// The value given, as shown.
    pub value: String,
    /// What was expected.
    pub expected: String,
}

impl IdentifyPlan {
    /// Samples per Welch segment (and per excitation period): `segment_s` rounded up to a
    /// power of two.
    pub fn segment_len(&self) -> usize {
        ((self.segment_s / self.dt_s).round().max(16.0) as usize).next_power_of_two()
    }

    /// The segment length used, s.
    pub fn segment_used_s(&self) -> f64 {
        self.segment_len() as f64 * self.dt_s
    }

    /// Samples of one axle's analysed window: `averages` half-overlapping segments.
    pub fn window_len(&self) -> usize {
        let n = self.segment_len();
        n + (self.averages - 1) * (n / 2)
    }

    /// Every value in range, naming the flag: the band inside (0, Nyquist) and at least
    /// one frequency bin wide, the share in (0, 1], at least 2 averages (one segment's
    /// coherence is 1 whatever the data), a segment of at most 60 s.
    pub fn check(&self) -> Result<(), PlanError> {
        let err = |flag, value: f64, expected: String| PlanError {
            flag,
            value: format!("{value}"),
            expected,
        };
        let nyquist = 0.5 / self.dt_s;
        if !(self.amplitude_share > 0.0 && self.amplitude_share <= 1.0) {
            return Err(err(
                "--amplitude-share",
                self.amplitude_share,
                "expected a share of actuator.max_force_n in (0, 1]".into(),
            ));
        }
        if !(self.segment_s.is_finite() && self.segment_s > 0.0 && self.segment_s <= 60.0) {
            return Err(err(
                "--segment-s",
                self.segment_s,
                "expected a segment length in seconds, above 0 and at most 60".into(),
            ));
        }
        if !(2..=1000).contains(&self.averages) {
            return Err(err(
                "--averages",
                self.averages as f64,
                "expected 2 to 1000 (one segment's coherence is 1 whatever the data)".into(),
            ));
        }
        if !(self.f_hi_hz.is_finite() && self.f_hi_hz > 0.0 && self.f_hi_hz < nyquist) {
            return Err(err(
                "--f-hi",
                self.f_hi_hz,
                format!("expected a frequency below Nyquist, 1/(2·run.period_us) = {nyquist} Hz"),
            ));
        }
        let df = 1.0 / self.segment_used_s();
        if !(self.f_lo_hz.is_finite() && self.f_lo_hz >= df && self.f_lo_hz < self.f_hi_hz) {
            return Err(err(
                "--f-lo",
                self.f_lo_hz,
                format!(
                    "expected a frequency from the resolution 1/segment = {df:.4} Hz (segment {} s) up to below --f-hi {} Hz; lengthen --segment-s for a lower one",
                    self.segment_used_s(),
                    self.f_hi_hz
                ),
            ));
        }
        if !(self.max_delay_s.is_finite() && self.max_delay_s > 0.0 && self.max_delay_s <= 0.2) {
            return Err(err(
                "--max-delay-ms",
                self.max_delay_s * 1e3,
                "expected above 0 and at most 200 ms".into(),
            ));
        }
        Ok(())
    }
}

/// The excitation: the drive table and where each axle's analysed window lies in it.
#[derive(Debug, Clone, PartialEq)]
pub struct Excitation {
    /// `[front, rear]` force per cycle, N (inside the envelope by construction).
    pub table: Vec<[f64; 2]>,
    /// Table indices of the analysed window, per axle.
    pub windows: [std::ops::Range<usize>; 2],
    /// Peak force of the excitation, N.
    pub amplitude_n: f64,
    /// The amplitude asked for (`amplitude_share · max_force_n`), N.
    pub requested_amplitude_n: f64,
    /// The steepest slew of the body, N/s.
    pub peak_slew_n_per_s: f64,
    /// A note when the amplitude was lowered for the slew limit.
    pub lowered: Option<String>,
}

/// One period (`n` samples) of the unit excitation and its steepest slew per unit
/// amplitude, 1/s.
fn unit_period(plan: &IdentifyPlan) -> (Vec<f64>, f64) {
    let n = plan.segment_len();
    let dt = plan.dt_s;
    let period_s = n as f64 * dt;
    let tau = std::f64::consts::TAU;
    match plan.signal {
        Signal::Chirp => {
            // φ(t) = 2π f0 (e^{kt} − 1)/k; scaled by c ≤ 1 so that φ(T) is a whole number
            // of turns: the period ends at zero and the repetition is continuous.
            let (f0, f1) = (plan.f_lo_hz, plan.f_hi_hz);
            let k = (f1 / f0).ln() / period_s;
            let phase = |t: f64| tau * f0 * ((k * t).exp() - 1.0) / k;
            let turns = phase(period_s) / tau;
            let c = turns.floor().max(1.0) / turns;
            let p = (0..n).map(|j| (c * phase(j as f64 * dt)).sin()).collect();
            (p, tau * c * f1)
        }
        Signal::Multisine => {
            let (k0, k1) = (
                (plan.f_lo_hz * period_s).ceil() as usize,
                (plan.f_hi_hz * period_s).floor() as usize,
            );
            let count = (k1 + 1).saturating_sub(k0).max(1) as f64;
            let mut p = vec![0.0; n];
            for (m, k) in (k0..=k1).enumerate() {
                let m = (m + 1) as f64;
                let phi = -std::f64::consts::PI * m * (m - 1.0) / count;
                for (j, v) in p.iter_mut().enumerate() {
                    *v += (tau * (k * j) as f64 / n as f64 + phi).cos();
                }
            }
            let peak = p.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            p.iter_mut().for_each(|v| *v /= peak);
            let step = (0..n)
                .map(|j| (p[(j + 1) % n] - p[j]).abs())
                .fold(0.0, f64::max);
            (p, step / dt)
        }
    }
}

/// Builds the excitation of `plan`: front block, then rear block, each a fade-in, a
/// settle, the analysed window and a fade-out, with zero between.
pub fn build_excitation(plan: &IdentifyPlan) -> Excitation {
    let dt = plan.dt_s;
    let cycles = |s: f64| (s / dt).round().max(1.0) as usize;
    let (unit, unit_slew) = unit_period(plan);
    let n = unit.len();
    let requested = plan.amplitude_share * plan.max_force_n;
    let slew_cap = SLEW_SHARE * plan.max_slew_n_per_s / unit_slew;
    let amplitude_n = requested.min(slew_cap);
    let lowered = (slew_cap < requested).then(|| {
        format!(
            "amplitude lowered from {requested:.1} N ({}% of actuator.max_force_n) to {amplitude_n:.1} N so that the {}'s slew ({:.0} N/s at the top of the band) stays within {:.0}% of actuator.max_slew_n_per_s = {:.0} N/s: a record clipped by the envelope would bias H1",
            plan.amplitude_share * 100.0,
            plan.signal.as_str(),
            amplitude_n * unit_slew,
            SLEW_SHARE * 100.0,
            plan.max_slew_n_per_s
        )
    });
    let (fade, settle, gap) = (cycles(FADE_S), cycles(SETTLE_S), cycles(GAP_S));
    let window = plan.window_len();
    let body = settle + window;
    let mut table: Vec<[f64; 2]> = vec![[0.0; 2]; gap];
    let mut windows = [0..0, 0..0];
    for (axle, w) in windows.iter_mut().enumerate() {
        let start = table.len();
        let len = fade + body + fade;
        for j in 0..len {
            let gain = if j < fade {
                0.5 - 0.5 * (std::f64::consts::PI * j as f64 / fade as f64).cos()
            } else if j >= fade + body {
                let r = (len - j) as f64 / fade as f64;
                0.5 - 0.5 * (std::f64::consts::PI * r).cos()
            } else {
                1.0
            };
            let mut v = [0.0; 2];
            v[axle] = amplitude_n * gain * unit[j % n];
            table.push(v);
        }
        *w = start + fade + settle..start + fade + body;
        table.extend(std::iter::repeat_n([0.0; 2], gap));
    }
    Excitation {
        table,
        windows,
        amplitude_n,
        requested_amplitude_n: requested,
        peak_slew_n_per_s: amplitude_n * unit_slew,
        lowered,
    }
}

impl Excitation {
    /// The largest |force| and the steepest step over dt of the table (both axles, the
    /// zero before the first sample and after the last included), N and N/s.
    pub fn extremes(&self, dt_s: f64) -> (f64, f64) {
        let mut prev = [0.0; 2];
        let (mut peak, mut step) = (0.0f64, 0.0f64);
        for v in self.table.iter().chain(std::iter::once(&[0.0; 2])) {
            for i in 0..2 {
                peak = peak.max(v[i].abs());
                step = step.max((v[i] - prev[i]).abs());
            }
            prev = *v;
        }
        (peak, step / dt_s)
    }

    /// The largest difference between what the bench wrote and the table over an axle's
    /// analysed window, N: zero unless the envelope or the supervisor changed a command
    /// (a clipped record biases H1), or the record lost its alignment with the table.
    pub fn clipped_n(&self, rec: &Recording, axle: usize) -> f64 {
        let w = self.windows[axle].clone();
        if rec.command_n[axle].len() < w.end {
            return f64::INFINITY;
        }
        w.map(|j| (rec.command_n[axle][j] - self.table[j][axle]).abs())
            .fold(0.0, f64::max)
    }

    /// The bench's `[stimulus]` for this table: a drive on both corners without a fade
    /// of its own (the table fades each axle).
    pub fn stimulus(&self, dt_s: f64) -> StimulusSetup {
        StimulusSetup {
            section: StimulusSection::Drive {
                file: "(rt-runner identify's excitation, in memory)".into(),
                corners: Corners::Both,
                fade_s: Some(0.0),
            },
            samples_n: Arc::from(self.table.as_slice()),
            dt_s,
        }
    }
}

/// How the identification's cycles are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// As fast as they compute, with no deadline (an in-process rig only, like the
    /// offline studies).
    Offline,
    /// On the run's real-time grid, each answer waited for up to 80 % of a period (as
    /// `run`).
    RealTime {
        /// Period, ns.
        period_ns: u64,
    },
    /// On the run's grid, each answer waited for up to `budget_ns` (the vcan guest
    /// suite's lockstep: the rig steps per command, so a late answer costs time only).
    Lockstep {
        /// Period, ns.
        period_ns: u64,
        /// Longest wait for one answer, ns.
        budget_ns: u64,
    },
}

/// What one identification run recorded.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// Command written per stimulus sample and axle, N.
    pub command_n: [Vec<f64>; 2],
    /// Force measured at the same instant per stimulus sample and axle, N.
    pub measured_n: [Vec<f64>; 2],
    /// Every command the bench wrote, [front, rear] with the enable flags, every phase.
    pub all_commands_n: Vec<[f64; 2]>,
    /// Why the bench went safe.
    pub end: Option<SafeReason>,
    /// Every interlock trip.
    pub trips: Vec<Trip>,
    /// Cycles run.
    pub cycles: u64,
    /// Grid points the real-time pacer missed (a held command lasted longer).
    pub missed_wakes: u64,
    /// The link's counters after the drive (a CAN link's round trips), if it has any.
    pub link_summary: Option<String>,
}

/// Builds the bench of `cfg` on `link` (the in-process law, never run: the excitation
/// plays in its place), with the excitation as its `[stimulus]`, and [`drive`]s it;
/// `summary` then reads the link (its counters). Call it on the thread the link belongs
/// to.
pub fn record_on<A: ActuatorLink>(
    cfg: &BenchConfig,
    exc: &Excitation,
    link: A,
    pacing: Pacing,
    summary: impl FnOnce(&A) -> Option<String>,
) -> Result<Recording, ConfigError> {
    let mut setup = cfg.model_setup()?;
    setup.stimulus = Some(exc.stimulus(setup.dt_s));
    let safety = SafetyLimits::from_section(&cfg.safety, &setup.actuator, setup.dt_s);
    let controller = InProcessController(setup.control_law());
    let mut bench = Bench::new(&setup, link, controller, safety);
    let mut rec = drive(&mut bench, exc.table.len() as u64, pacing);
    rec.link_summary = summary(bench.actuator_link());
    Ok(rec)
}

/// Cycles [`drive`] allows besides the stimulus's (the connect, the enable, the ramp):
/// past them it asks for the safe state, and the record comes out short (the `unclipped`
/// criterion then fails). 30 s at 1 kHz.
pub const MAX_EXTRA_CYCLES: u64 = 30_000;

/// Plays `total` stimulus samples through `bench` (built with the excitation's
/// [`Excitation::stimulus`]), then asks for the safe state (the ramp at the slew limit,
/// then disabled) and runs until it is reached. A stop signal asks for it at once. The
/// record's storage is reserved before the first cycle: the paced loop does not allocate.
pub fn drive<A: ActuatorLink, C: ControllerLink>(
    bench: &mut Bench<A, C>,
    total: u64,
    pacing: Pacing,
) -> Recording {
    let mut rec = Recording::default();
    let max_cycles = total + MAX_EXTRA_CYCLES;
    for i in 0..2 {
        rec.command_n[i].reserve(total as usize);
        rec.measured_n[i].reserve(total as usize);
    }
    // The ramp and the few Disabled cycles after the safe state come on top.
    rec.all_commands_n.reserve(max_cycles as usize + 1000);
    let mut pacer = match pacing {
        Pacing::Offline => None,
        Pacing::RealTime { period_ns } | Pacing::Lockstep { period_ns, .. } => Some(
            crate::rt::CyclePacer::new(period_ns, crate::rt::WakeMode::AbsoluteSleep),
        ),
    };
    let mut played = 0u64;
    let mut asked = false;
    let mut after_safe = 0;
    loop {
        if !asked && crate::process::stop_requested() {
            bench.request_safe_state(SafeReason::Stopped);
            asked = true;
        }
        let (now, deadline) = match (&mut pacer, pacing) {
            (Some(p), Pacing::RealTime { period_ns }) => {
                let w = p.wait_next();
                rec.missed_wakes += w.missed;
                (w.scheduled_ns, w.scheduled_ns + period_ns * 8 / 10)
            }
            (Some(p), Pacing::Lockstep { budget_ns, .. }) => {
                let w = p.wait_next();
                (w.actual_ns, w.actual_ns + budget_ns)
            }
            _ => (0, u64::MAX),
        };
        let r = bench.cycle(now, deadline);
        rec.all_commands_n
            .push([r.actuator[0].commanded_n, r.actuator[1].commanded_n]);
        let now_played = bench.stimulus().map_or(0, |s| s.summary().cycles_played);
        if now_played > played {
            played = now_played;
            for i in 0..2 {
                rec.command_n[i].push(r.actuator[i].commanded_n);
                rec.measured_n[i].push(r.actuator[i].measured_n);
            }
        }
        if (played >= total || bench.cycles() >= max_cycles) && !asked {
            bench.request_safe_state(SafeReason::Completed);
            asked = true;
        }
        if bench.phase() == BenchPhase::Safe {
            // A few more Disabled commands, as the real loop sends until it exits.
            after_safe += 1;
            if after_safe > 3 {
                break;
            }
        }
    }
    rec.end = bench.safe_reason();
    rec.trips = bench.trips().copied().collect();
    rec.cycles = bench.cycles();
    rec
}

/// One axle's estimate and fits.
#[derive(Debug, Clone)]
pub struct AxleIdent {
    /// `front` or `rear`.
    pub axle: &'static str,
    /// H1 and coherence (every bin, DC to Nyquist).
    pub frf: FrequencyResponse,
    /// The fit of the chosen order.
    pub fit: Result<ActuatorFit, IdentError>,
    /// The first- and second-order fits (for the order decision, and for the mean model
    /// when the axles chose different orders).
    pub by_order: [Option<ActuatorFit>; 2],
    /// The contiguous band from the lowest excited bin up where coherence ≥ 0.9, Hz.
    pub coherent_band_hz: Option<(f64, f64)>,
}

/// Estimates and fits each axle's window of `rec`.
pub fn analyse(
    plan: &IdentifyPlan,
    exc: &Excitation,
    rec: &Recording,
) -> Result<[AxleIdent; 2], IdentError> {
    let opts = WelchOptions {
        segment_len: plan.segment_len(),
        overlap: 0.5,
    };
    let one = |axle: usize| -> Result<AxleIdent, IdentError> {
        let w = exc.windows[axle].clone();
        let end = w.end.min(rec.command_n[axle].len());
        let start = w.start.min(end);
        let frf = welch_h1(
            &rec.command_n[axle][start..end],
            &rec.measured_n[axle][start..end],
            plan.dt_s,
            opts,
        )?;
        let fit_with = |order| {
            fit_actuator(
                &frf,
                FitOptions {
                    band_hz: (plan.f_lo_hz, plan.f_hi_hz),
                    min_coherence: MIN_COHERENCE,
                    max_delay_s: plan.max_delay_s,
                    order,
                },
            )
        };
        let by_order = [OrderChoice::First, OrderChoice::Second].map(|o| fit_with(o).ok());
        let fit = fit_with(plan.order);
        let coherent_band_hz = coherent_band(&frf, plan.f_lo_hz, plan.f_hi_hz);
        Ok(AxleIdent {
            axle: AXLES[axle],
            frf,
            fit,
            by_order,
            coherent_band_hz,
        })
    };
    Ok([one(0)?, one(1)?])
}

/// The contiguous run of bins with coherence ≥ [`MIN_COHERENCE`] from the first excited
/// bin (≥ `f_lo_hz`) up to `f_hi_hz`, Hz.
pub fn coherent_band(frf: &FrequencyResponse, f_lo_hz: f64, f_hi_hz: f64) -> Option<(f64, f64)> {
    let mut band: Option<(f64, f64)> = None;
    for (&f, &c) in frf.freq_hz.iter().zip(&frf.coherence) {
        if f < f_lo_hz - 1e-9 || f > f_hi_hz + 1e-9 {
            continue;
        }
        if c < MIN_COHERENCE {
            if band.is_some() {
                break;
            }
            continue;
        }
        band = Some(band.map_or((f, f), |(lo, _)| (lo, f)));
    }
    band
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(signal: Signal) -> IdentifyPlan {
        IdentifyPlan {
            dt_s: 1e-3,
            max_force_n: 5000.0,
            max_slew_n_per_s: 200_000.0,
            signal,
            amplitude_share: 0.1,
            f_lo_hz: 0.5,
            f_hi_hz: 100.0,
            segment_s: 2.0,
            averages: 8,
            order: OrderChoice::Auto,
            max_delay_s: 0.02,
        }
    }

    #[test]
    fn the_excitation_keeps_the_force_and_a_share_of_the_slew_limit() {
        for signal in [Signal::Chirp, Signal::Multisine] {
            let p = plan(signal);
            let e = build_excitation(&p);
            let (peak, slew) = e.extremes(p.dt_s);
            assert!(peak <= 500.0 + 1e-9, "{signal:?}: peak {peak}");
            // The whole table, fades and the jumps to and from zero included.
            assert!(slew <= 0.81 * 200_000.0, "{signal:?}: slew {slew}");
            assert!(
                e.lowered.is_some(),
                "{signal:?}: 500 N at 100 Hz is 314 kN/s"
            );
            assert_eq!(e.windows[0].len(), 2048 * 9 / 2, "{signal:?}");
            // One axle at a time.
            assert!(e.table[e.windows[0].clone()].iter().all(|v| v[1] == 0.0));
            assert!(e.table[e.windows[1].clone()].iter().all(|v| v[0] == 0.0));
        }
        let chirp = build_excitation(&plan(Signal::Chirp));
        // A·2π·f_top = 0.8 · 200 kN/s, the chirp's top a whole number of turns at most
        // 2 % below f_hi = 100 Hz.
        let at_100_hz = 0.8 * 200_000.0 / (std::f64::consts::TAU * 100.0);
        assert!(
            chirp.amplitude_n >= at_100_hz && chirp.amplitude_n <= at_100_hz / 0.98,
            "{}",
            chirp.amplitude_n
        );
        assert!((chirp.peak_slew_n_per_s - 160_000.0).abs() < 1e-6);
        let mut low = plan(Signal::Chirp);
        low.f_hi_hz = 20.0;
        let e = build_excitation(&low);
        assert!(e.lowered.is_none() && (e.amplitude_n - 500.0).abs() < 1e-9);
    }

    #[test]
    fn out_of_range_values_are_refused_naming_the_flag() {
        let bad = |f: &dyn Fn(&mut IdentifyPlan)| {
            let mut p = plan(Signal::Chirp);
            f(&mut p);
            p.check().unwrap_err().flag
        };
        assert_eq!(bad(&|p| p.f_hi_hz = 500.0), "--f-hi");
        assert_eq!(bad(&|p| p.amplitude_share = 0.0), "--amplitude-share");
        assert_eq!(bad(&|p| p.amplitude_share = 1.01), "--amplitude-share");
        assert_eq!(bad(&|p| p.f_lo_hz = 0.1), "--f-lo");
        assert_eq!(bad(&|p| p.averages = 1), "--averages");
        assert!(plan(Signal::Multisine).check().is_ok());
    }
}
