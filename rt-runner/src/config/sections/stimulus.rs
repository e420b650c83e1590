//! `[stimulus]`: a force waveform `run` plays instead of the control law (dwell, sine,
//! sweep, or a drive file), through the same envelope, supervisor and log. The drive
//! file is read and resampled at load ([`DriveTable::read`]); every limit is checked by
//! [`StimulusSection::validate`] before anything moves. docs/stimulus.md.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use controller::stimulus::{resample_linear, resampled_len, steepest_step};
use controller::{ActuatorLimits, Corners, ForceStimulus, SweepLaw, Waveform};
use serde::Deserialize;

use super::super::validate::{finite_in, shown};
use super::super::{read_input_file, ConfigError, MAX_CSV_BYTES};

/// Default `stimulus.fade_s`, s: a quarter second each way. A 5 kN dwell fades at about
/// 31 kN/s, far inside the rig's 200 kN/s.
pub const DEFAULT_FADE_S: f64 = 0.25;

/// Most samples a drive file may resample to: 10 million (2.8 h at 1 kHz, 160 MB).
pub const MAX_DRIVE_SAMPLES: usize = 10_000_000;

/// `[stimulus]`, selected by `kind`.
#[derive(Debug, Clone, PartialEq, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum StimulusSection {
    /// Hold a force.
    Dwell {
        /// Force held, N.
        force_n: f64,
        /// Length of the hold (between the fades), s.
        duration_s: f64,
        /// Which actuators: `both` (default), `front` or `rear`.
        #[serde(default)]
        corners: Corners,
        /// Fade in and out, s each (default 0.25; 0: none).
        #[serde(default)]
        fade_s: Option<f64>,
    },
    /// offset + A·sin(2π f τ) for a number of periods.
    Sine {
        /// Amplitude A, N.
        amplitude_n: f64,
        /// Frequency, Hz (below Nyquist; above the actuator bandwidth is allowed, and
        /// the delivered amplitude shows the attenuation).
        frequency_hz: f64,
        /// Periods in the body (between the fades).
        cycles: f64,
        /// Offset, N (default 0).
        #[serde(default)]
        offset_n: f64,
        /// Which actuators: `both` (default), `front` or `rear`.
        #[serde(default)]
        corners: Corners,
        /// Fade in and out, s each (default 0.25; 0: none).
        #[serde(default)]
        fade_s: Option<f64>,
    },
    /// A chirp of amplitude A from `f_start_hz` to `f_end_hz`.
    Sweep {
        /// Amplitude A, N.
        amplitude_n: f64,
        /// Start frequency, Hz.
        f_start_hz: f64,
        /// End frequency, Hz.
        f_end_hz: f64,
        /// Length of the sweep (between the fades), s.
        duration_s: f64,
        /// `log` (default: equal time per octave) or `linear`.
        #[serde(default)]
        law: SweepLaw,
        /// Which actuators: `both` (default), `front` or `rear`.
        #[serde(default)]
        corners: Corners,
        /// Fade in and out, s each (default 0.25; 0: none).
        #[serde(default)]
        fade_s: Option<f64>,
    },
    /// Force against time from a CSV file with a header: `time_s,force_n` (both
    /// actuators) or `time_s,force_front_n,force_rear_n`; resampled to `run.period_us`
    /// by linear interpolation, played from its first row.
    Drive {
        /// The CSV file, relative to the config's directory.
        file: String,
        /// Which actuators: `both` (default), `front` or `rear`.
        #[serde(default)]
        corners: Corners,
        /// Fade in and out, s each (default 0.25; 0: none).
        #[serde(default)]
        fade_s: Option<f64>,
    },
}

/// A drive file, read and resampled at load.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveTable {
    /// The file as opened.
    pub path: PathBuf,
    /// One `[front, rear]` sample per loop period, N.
    pub samples_n: Arc<[[f64; 2]]>,
    /// The file line (1-based, the header is line 1) of each data row, and its time.
    rows: Vec<(usize, f64)>,
    /// The first row's time, s.
    t0_s: f64,
}

impl DriveTable {
    /// Reads `file` (relative to `base_dir`) and resamples it at `dt_s`; a drive longer
    /// than `max_s` (the run) is refused before it is resampled. Errors name
    /// `stimulus.file`, the file and the line.
    pub fn read(file: &str, base_dir: &Path, dt_s: f64, max_s: f64) -> Result<Self, ConfigError> {
        let path = base_dir.join(file);
        let err = |msg: String| ConfigError::new("stimulus.file", msg);
        let text =
            read_input_file(&path, MAX_CSV_BYTES, "drive file").map_err(|e| err(e.to_string()))?;
        let at = |line: usize, msg: &str| err(format!("{} line {line}: {msg}", path.display()));
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty());
        let (hl, header) = lines.next().ok_or_else(|| at(1, "empty file: expected a header `time_s,force_n` or `time_s,force_front_n,force_rear_n`"))?;
        let cols: Vec<&str> = header.split(',').map(str::trim).collect();
        let two = match cols.as_slice() {
            ["time_s", "force_n"] => false,
            ["time_s", "force_front_n", "force_rear_n"] => true,
            _ => {
                return Err(at(
                    hl,
                    &format!("header `{header}`: expected `time_s,force_n` or `time_s,force_front_n,force_rear_n`"),
                ))
            }
        };
        let mut parsed: Vec<(f64, [f64; 2])> = Vec::new();
        let mut rows = Vec::new();
        for (line, l) in lines {
            let cells: Vec<&str> = l.split(',').map(str::trim).collect();
            if cells.len() != cols.len() {
                return Err(at(
                    line,
                    &format!("{} cells: expected {} ({header})", cells.len(), cols.len()),
                ));
            }
            let mut v = [0.0; 3];
            for (c, (cell, name)) in cells.iter().zip(&cols).enumerate() {
                v[c] = cell
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        at(
                            line,
                            &format!("{name} = `{cell}`: expected a finite number"),
                        )
                    })?;
            }
            if let Some(&(t_prev, _)) = parsed.last() {
                if v[0] <= t_prev {
                    return Err(at(
                        line,
                        &format!(
                            "time_s = {} after {}: expected strictly increasing times",
                            shown(v[0]),
                            shown(t_prev)
                        ),
                    ));
                }
            }
            parsed.push((v[0], if two { [v[1], v[2]] } else { [v[1], v[1]] }));
            rows.push((line, v[0]));
        }
        let (Some(&(t0_s, _)), Some(&(t1, _))) = (parsed.first(), parsed.last()) else {
            return Err(at(hl, "no data rows after the header"));
        };
        if t1 - t0_s > max_s {
            return Err(err(format!(
                "{}: lasts {} s (line {} at time_s = {}): expected at most run.duration_s = {} s",
                path.display(),
                shown(t1 - t0_s),
                rows.last().map_or(0, |r| r.0),
                shown(t1),
                shown(max_s)
            )));
        }
        let n = resampled_len(&parsed, dt_s);
        if n > MAX_DRIVE_SAMPLES {
            return Err(err(format!(
                "{}: {n} samples at the loop period: expected at most {MAX_DRIVE_SAMPLES}",
                path.display()
            )));
        }
        let mut samples = vec![[0.0; 2]; n];
        resample_linear(&parsed, dt_s, &mut samples);
        Ok(Self {
            path,
            samples_n: samples.into(),
            rows,
            t0_s,
        })
    }

    /// The file line of the data row that ends the segment resampled sample `j` lies in
    /// (the first row at or after its time): a step up to sample j is the segment that
    /// ends at that line.
    fn line_at(&self, j: usize, dt_s: f64) -> usize {
        let t = self.t0_s + j as f64 * dt_s;
        let i = self.rows.partition_point(|&(_, rt)| rt < t - 1e-9 * dt_s);
        self.rows[i.min(self.rows.len() - 1)].0
    }
}

impl StimulusSection {
    /// The name as in config.
    pub fn kind(&self) -> &'static str {
        match self {
            StimulusSection::Dwell { .. } => "dwell",
            StimulusSection::Sine { .. } => "sine",
            StimulusSection::Sweep { .. } => "sweep",
            StimulusSection::Drive { .. } => "drive",
        }
    }

    /// `corners`.
    pub fn corners(&self) -> Corners {
        match self {
            StimulusSection::Dwell { corners, .. }
            | StimulusSection::Sine { corners, .. }
            | StimulusSection::Sweep { corners, .. }
            | StimulusSection::Drive { corners, .. } => *corners,
        }
    }

    /// `fade_s`, or its default.
    pub fn fade_s(&self) -> f64 {
        match self {
            StimulusSection::Dwell { fade_s, .. }
            | StimulusSection::Sine { fade_s, .. }
            | StimulusSection::Sweep { fade_s, .. }
            | StimulusSection::Drive { fade_s, .. } => fade_s.unwrap_or(DEFAULT_FADE_S),
        }
    }

    /// The stimulus at `dt_s`, with a drive's resampled table.
    pub fn stimulus<'a>(&self, samples_n: &'a [[f64; 2]], dt_s: f64) -> ForceStimulus<'a> {
        let waveform = match *self {
            StimulusSection::Dwell {
                force_n,
                duration_s,
                ..
            } => Waveform::Dwell {
                force_n,
                duration_s,
            },
            StimulusSection::Sine {
                amplitude_n,
                frequency_hz,
                cycles,
                offset_n,
                ..
            } => Waveform::Sine {
                amplitude_n,
                frequency_hz,
                cycles,
                offset_n,
            },
            StimulusSection::Sweep {
                amplitude_n,
                f_start_hz,
                f_end_hz,
                duration_s,
                law,
                ..
            } => Waveform::Sweep {
                amplitude_n,
                f_start_hz,
                f_end_hz,
                duration_s,
                law,
            },
            StimulusSection::Drive { .. } => Waveform::Drive { samples_n },
        };
        ForceStimulus {
            waveform,
            corners: self.corners(),
            fade_s: self.fade_s(),
            dt_s,
        }
    }

    /// Every value in range and every limit kept: the peak force within
    /// `actuator.max_force_n`, the body's and the fades' slew within
    /// `actuator.max_slew_n_per_s`, every frequency below Nyquist, and the whole
    /// stimulus (fades included) within `run.duration_s`. Errors name the key (a drive
    /// file's: the file and the line). No file I/O: `drive` was read at load.
    pub fn validate(
        &self,
        a: &ActuatorLimits,
        dt_s: f64,
        run_s: f64,
        drive: Option<&DriveTable>,
    ) -> Result<(), ConfigError> {
        self.validate_values(a, dt_s)?;
        let fade = self.fade_s();
        finite_in(
            "stimulus.fade_s",
            fade,
            0.0,
            60.0,
            "a fade in seconds, 0 to 60",
        )?;
        let table = match (self, drive) {
            (StimulusSection::Drive { .. }, Some(d)) => &d.samples_n[..],
            (StimulusSection::Drive { file, .. }, None) => {
                return Err(ConfigError::new(
                    "stimulus.file",
                    format!(
                    "`{file}` was not read: load the config with BenchConfig::load or from_toml"
                ),
                ))
            }
            _ => &[],
        };
        let s = self.stimulus(table, dt_s);
        let body_key = self.body_key();
        let fmax = a.max_force_n;
        let peak = s.peak_force_n();
        if peak > fmax {
            return Err(match (self, drive) {
                (StimulusSection::Drive { .. }, Some(d)) => {
                    let j = table
                        .iter()
                        .position(|v| (0..2).any(|i| s.corners.drives(i) && v[i].abs() >= peak))
                        .unwrap_or(0);
                    drive_error(
                        d,
                        d.line_at(j, dt_s),
                        &format!(
                            "|force| = {} N exceeds actuator.max_force_n = {} N",
                            shown(peak),
                            shown(fmax)
                        ),
                    )
                }
                _ => ConfigError::new(
                    self.force_key(),
                    format!(
                        "peak force {} N exceeds actuator.max_force_n = {} N",
                        shown(peak),
                        shown(fmax)
                    ),
                ),
            });
        }
        let slew = a.max_slew_n_per_s;
        let body_slew = s.body_slew_n_per_s();
        if body_slew > slew {
            return Err(match (self, drive) {
                (StimulusSection::Drive { .. }, Some(d)) => {
                    let (j, _) = steepest_step(table, s.corners).unwrap_or((0, 0.0));
                    drive_error(d, d.line_at(j + 1, dt_s), &format!(
                        "resampled at {} s the force steps at {} N/s here, exceeding actuator.max_slew_n_per_s = {} N/s",
                        shown(dt_s), shown(body_slew), shown(slew)
                    ))
                }
                _ => ConfigError::new(
                    self.force_key(),
                    format!(
                        "slew 2π·f·A = {} N/s exceeds actuator.max_slew_n_per_s = {} N/s",
                        shown(body_slew),
                        shown(slew)
                    ),
                ),
            });
        }
        let fade_slew = s.fade_slew_n_per_s();
        if fade_slew > slew {
            return Err(ConfigError::new(
                "stimulus.fade_s",
                format!(
                    "= {}: fading {} N in and out slews up to {} N/s, exceeding actuator.max_slew_n_per_s = {} N/s; expected a longer fade",
                    shown(fade), shown(peak), shown(fade_slew), shown(slew)
                ),
            ));
        }
        if s.total_s() > run_s + 1e-9 {
            return Err(ConfigError::new(
                body_key,
                format!(
                    "the stimulus lasts {} s with its fades: expected at most run.duration_s = {} s",
                    shown(s.total_s()),
                    shown(run_s)
                ),
            ));
        }
        if s.body_cycles() == 0 {
            return Err(ConfigError::new(
                body_key,
                "is shorter than one loop period",
            ));
        }
        Ok(())
    }

    /// The per-kind values: finite, positive where they must be, below Nyquist.
    fn validate_values(&self, a: &ActuatorLimits, dt_s: f64) -> Result<(), ConfigError> {
        let nyquist = 0.5 / dt_s;
        let below_nyquist = format!(
            "a frequency in Hz above 0 and below Nyquist, {} Hz at run.period_us (above the actuator's {} Hz bandwidth is allowed)",
            shown(nyquist),
            shown(a.bandwidth_hz)
        );
        let freq = |key: &str, f: f64| {
            if f.is_finite() && f > 0.0 && f < nyquist {
                Ok(())
            } else {
                Err(ConfigError::new(
                    key,
                    format!("= {}: expected {below_nyquist}", shown(f)),
                ))
            }
        };
        let force = |key: &str, v: f64| finite_in(key, v, -1e9, 1e9, "a force in N");
        let long =
            |key: &str, v: f64| finite_in(key, v, 1e-6, 1e7, "a duration in seconds, above 0");
        match *self {
            StimulusSection::Dwell {
                force_n,
                duration_s,
                ..
            } => {
                force("stimulus.force_n", force_n)?;
                long("stimulus.duration_s", duration_s)
            }
            StimulusSection::Sine {
                amplitude_n,
                frequency_hz,
                cycles,
                offset_n,
                ..
            } => {
                force("stimulus.amplitude_n", amplitude_n)?;
                freq("stimulus.frequency_hz", frequency_hz)?;
                finite_in(
                    "stimulus.cycles",
                    cycles,
                    1e-3,
                    1e9,
                    "a number of periods above 0",
                )?;
                force("stimulus.offset_n", offset_n)
            }
            StimulusSection::Sweep {
                amplitude_n,
                f_start_hz,
                f_end_hz,
                duration_s,
                ..
            } => {
                force("stimulus.amplitude_n", amplitude_n)?;
                freq("stimulus.f_start_hz", f_start_hz)?;
                freq("stimulus.f_end_hz", f_end_hz)?;
                long("stimulus.duration_s", duration_s)
            }
            StimulusSection::Drive { .. } => Ok(()),
        }
    }

    /// The key a too-long stimulus is blamed on.
    fn body_key(&self) -> &'static str {
        match self {
            StimulusSection::Sine { .. } => "stimulus.cycles",
            StimulusSection::Drive { .. } => "stimulus.file",
            _ => "stimulus.duration_s",
        }
    }

    /// The key a too-large force or slew is blamed on.
    fn force_key(&self) -> &'static str {
        match self {
            StimulusSection::Dwell { .. } => "stimulus.force_n",
            _ => "stimulus.amplitude_n",
        }
    }
}

fn drive_error(d: &DriveTable, line: usize, msg: &str) -> ConfigError {
    ConfigError::new(
        "stimulus.file",
        format!("{} line {line}: {msg}", d.path.display()),
    )
}

/// A validated stimulus as a run plays it: the section, its drive table and the period.
#[derive(Debug, Clone)]
pub struct StimulusSetup {
    /// The section.
    pub section: StimulusSection,
    /// A drive's resampled table (empty for the other kinds).
    pub samples_n: Arc<[[f64; 2]]>,
    /// Loop period, s.
    pub dt_s: f64,
}

impl StimulusSetup {
    /// The stimulus, borrowing the table (no allocation: built every cycle).
    pub fn stimulus(&self) -> ForceStimulus<'_> {
        self.section.stimulus(&self.samples_n, self.dt_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: ActuatorLimits = ActuatorLimits::PAPER;

    fn sine(a: f64, f: f64) -> StimulusSection {
        StimulusSection::Sine {
            amplitude_n: a,
            frequency_hz: f,
            cycles: 5.0,
            offset_n: 0.0,
            corners: Corners::Both,
            fade_s: None,
        }
    }

    fn key(r: Result<(), ConfigError>) -> String {
        r.unwrap_err().key
    }

    #[test]
    fn limits_are_refused_naming_the_key() {
        assert!(sine(1000.0, 10.0)
            .validate(&PAPER, 1e-3, 10.0, None)
            .is_ok());
        assert_eq!(
            key(sine(6000.0, 1.0).validate(&PAPER, 1e-3, 10.0, None)),
            "stimulus.amplitude_n"
        );
        // 2π·40·1000 = 251 kN/s > 200 kN/s.
        let e = sine(1000.0, 40.0)
            .validate(&PAPER, 1e-3, 10.0, None)
            .unwrap_err();
        assert_eq!(e.key, "stimulus.amplitude_n");
        assert!(e.message.contains("max_slew_n_per_s"), "{e}");
        assert_eq!(
            key(sine(10.0, 500.0).validate(&PAPER, 1e-3, 10.0, None)),
            "stimulus.frequency_hz"
        );
        // 5 periods at 1 Hz + 2 × 0.25 s fades > 5 s.
        assert_eq!(
            key(sine(100.0, 1.0).validate(&PAPER, 1e-3, 5.0, None)),
            "stimulus.cycles"
        );
        let dwell = StimulusSection::Dwell {
            force_n: 4000.0,
            duration_s: 1.0,
            corners: Corners::Front,
            fade_s: Some(0.001),
        };
        assert_eq!(
            key(dwell.validate(&PAPER, 1e-3, 10.0, None)),
            "stimulus.fade_s"
        );
    }

    #[test]
    fn a_drive_file_is_refused_naming_the_file_and_line() {
        let dir = std::env::temp_dir().join(format!("halfcar-drive-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let read = |name: &str, text: &str| {
            std::fs::write(dir.join(name), text).unwrap();
            DriveTable::read(name, &dir, 1e-3, 10.0)
        };
        let msg = |r: Result<DriveTable, ConfigError>| r.unwrap_err().to_string();
        assert!(msg(DriveTable::read("absent.csv", &dir, 1e-3, 10.0)).contains("absent.csv"));
        assert!(msg(read("h.csv", "t,force_n\n0,0\n")).contains("line 1"));
        assert!(msg(read("n.csv", "time_s,force_n\n0,0\n0.1,abc\n")).contains("line 3"));
        assert!(msg(read("t.csv", "time_s,force_n\n0,0\n0.1,1\n0.1,2\n")).contains("line 4"));
        assert!(msg(read("l.csv", "time_s,force_n\n0,0\n11,0\n")).contains("run.duration_s"));
        // 0 → 1 kN in 1 ms at line 4: 1 MN/s.
        let d = read("s.csv", "time_s,force_n\n0,0\n0.5,0\n0.501,1000\n1,0\n").unwrap();
        let e = StimulusSection::Drive {
            file: "s.csv".into(),
            corners: Corners::Both,
            fade_s: None,
        }
        .validate(&PAPER, 1e-3, 10.0, Some(&d))
        .unwrap_err();
        assert_eq!(e.key, "stimulus.file");
        assert!(e.message.contains("s.csv line 4"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
