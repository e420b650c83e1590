//! `[stimulus]` on the bench: [`StimulusPlayer`] answers the bench's controller step
//! with the stimulus's force (so the envelope, the supervisor, the safe ramp and the log
//! are the same as for a law), and measures what the actuators delivered at a sine's
//! frequency from the applied force (a single-bin DFT over whole periods). The waveform
//! itself is `controller::stimulus`; the section and its checks `config::StimulusSetup`.

use controller::{ControllerOutput, ToneMeter, Waveform};
use serde::Serialize;

use crate::config::StimulusSetup;

/// Plays a stimulus, one cycle per call, from the first cycle of force control.
#[derive(Debug, Clone)]
pub struct StimulusPlayer {
    setup: StimulusSetup,
    /// Cycles played (the stimulus index of the next call).
    k: u64,
    /// A sine's meter, and the body cycles it reads (whole periods).
    meter: Option<(ToneMeter, u64)>,
}

impl StimulusPlayer {
    /// A player at the stimulus's first cycle.
    pub fn new(setup: &StimulusSetup) -> Self {
        let s = setup.stimulus();
        let meter = match s.waveform {
            Waveform::Sine { frequency_hz, .. } => Some((
                ToneMeter::new(frequency_hz, s.dt_s),
                ToneMeter::whole_period_cycles(frequency_hz, s.dt_s, s.body_cycles()),
            )),
            _ => None,
        };
        Self {
            setup: setup.clone(),
            k: 0,
            meter,
        }
    }

    /// This cycle's request, given the force the actuators applied, read at its start
    /// (the answer to the previous command). No allocation.
    #[inline]
    pub fn next(&mut self, applied_n: [f64; 2]) -> ControllerOutput {
        let s = self.setup.stimulus();
        if let Some((meter, n)) = &mut self.meter {
            // Against the reference of this cycle's command: the lag read includes the
            // loop's one cycle from command to measurement.
            let j = self.k.wrapping_sub(s.fade_cycles());
            if j < *n {
                meter.push(j, applied_n);
            }
        }
        let force_request_n = s.force_n(self.k);
        self.k += 1;
        ControllerOutput {
            force_request_n,
            terms: Default::default(),
        }
    }

    /// What was commanded and what was delivered so far.
    pub fn summary(&self) -> StimulusSummary {
        let sec = &self.setup.section;
        let s = self.setup.stimulus();
        let (amplitude_n, frequency_hz) = match s.waveform {
            Waveform::Dwell { force_n, .. } => (force_n, None),
            Waveform::Sine {
                amplitude_n,
                frequency_hz,
                ..
            } => (amplitude_n, Some([frequency_hz, frequency_hz])),
            Waveform::Sweep {
                amplitude_n,
                f_start_hz,
                f_end_hz,
                ..
            } => (amplitude_n, Some([f_start_hz, f_end_hz])),
            Waveform::Drive { .. } => (s.peak_force_n(), None),
        };
        let delivered = self.meter.as_ref().and_then(|(m, n)| {
            let r = m.result()?;
            let per = |f: &dyn Fn(&(f64, f64)) -> f64| {
                [0, 1].map(|i| s.corners.drives(i).then(|| f(&r[i])))
            };
            Some(Delivered {
                amplitude_n: per(&|r| r.0),
                phase_lag_deg: per(&|r| r.1.to_degrees()),
                gain: per(&|r| r.0 / amplitude_n.abs()),
                periods_measured: (m.samples() as f64 * s.dt_s * frequency_hz.map_or(0.0, |f| f[0]))
                    .round() as u64,
                complete: m.samples() == *n,
            })
        });
        StimulusSummary {
            kind: sec.kind(),
            corners: s.corners.as_str(),
            amplitude_n,
            frequency_hz,
            fade_s: sec.fade_s(),
            total_cycles: s.total_cycles(),
            cycles_played: self.k.min(s.total_cycles()),
            delivered,
        }
    }
}

/// The `stimulus` block of a run's `--json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StimulusSummary {
    /// `dwell`, `sine`, `sweep` or `drive`.
    pub kind: &'static str,
    /// `both`, `front` or `rear`.
    pub corners: &'static str,
    /// Commanded amplitude (a dwell's force, a drive's peak), N.
    pub amplitude_n: f64,
    /// Commanded frequency [start, end], Hz (a sine's twice; none for a dwell or drive).
    pub frequency_hz: Option<[f64; 2]>,
    /// Fade in and out, s each.
    pub fade_s: f64,
    /// Cycles of the whole stimulus, fades included.
    pub total_cycles: u64,
    /// Cycles played before the run ended.
    pub cycles_played: u64,
    /// A sine's delivered force at its frequency, from the applied actuator force.
    pub delivered: Option<Delivered>,
}

impl StimulusSummary {
    /// One line for the run's text report: what was commanded (played instead of the
    /// law) and, for a sine, what each driven corner delivered.
    pub fn to_text(&self) -> String {
        let freq = match self.frequency_hz {
            Some([a, b]) if a == b => format!(" at {a} Hz"),
            Some([a, b]) => format!(" from {a} to {b} Hz"),
            None => String::new(),
        };
        let mut s = format!(
            "stimulus (instead of the law): {} {} N{freq} on {}, {} of {} cycles played",
            self.kind, self.amplitude_n, self.corners, self.cycles_played, self.total_cycles
        );
        if let Some(d) = &self.delivered {
            for (i, name) in ["front", "rear"].iter().enumerate() {
                if let (Some(a), Some(g), Some(l)) =
                    (d.amplitude_n[i], d.gain[i], d.phase_lag_deg[i])
                {
                    s.push_str(&format!(
                        "; {name} delivered {a:.1} N (gain {g:.3}, lag {l:.1}°)"
                    ));
                }
            }
        }
        s
    }
}

/// What the actuators delivered at a sine's frequency, [front, rear] (`null` for a
/// corner not driven).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Delivered {
    /// Amplitude of the applied force at the frequency, N.
    pub amplitude_n: [Option<f64>; 2],
    /// Phase lag of the applied force behind the command, degrees (the actuator's lag
    /// plus the loop's cycle from command to measurement).
    pub phase_lag_deg: [Option<f64>; 2],
    /// Delivered over commanded amplitude.
    pub gain: [Option<f64>; 2],
    /// Whole periods the measurement spans.
    pub periods_measured: u64,
    /// Whether every whole period of the body was measured (false: the run ended early).
    pub complete: bool,
}
