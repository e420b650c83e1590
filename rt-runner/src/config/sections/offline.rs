//! The sections of the offline commands: `[matrix]`, `[tune]` and `[sweep]`.

use controller::ErrorSignal;
use serde::Deserialize;

/// `[matrix]`: the paper's Table 6 test matrix.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MatrixSection {
    /// Speeds, km/h.
    pub speeds_kmh: Vec<f64>,
    /// Error signals for the active cases.
    pub error_signals: Vec<ErrorSignal>,
    /// Horizon, s.
    pub horizon_s: f64,
}

impl Default for MatrixSection {
    fn default() -> Self {
        Self {
            speeds_kmh: vec![20.0, 40.0, 60.0],
            error_signals: vec![ErrorSignal::Relative, ErrorSignal::Absolute],
            horizon_s: 10.0,
        }
    }
}

/// `[tune]`: the parameter search of `rt-runner tune` (over the `[matrix]` speeds).
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TuneSection {
    /// Nelder–Mead starts: the first from the config's parameters, the others seeded
    /// perturbations of the best so far.
    pub starts: u32,
    /// Nelder–Mead iterations per start.
    pub iterations: u32,
    /// Seed of the restart perturbations (the search is deterministic for a seed).
    pub seed: u64,
    /// Initial simplex step, decades (log10).
    pub step: f64,
    /// Restart perturbation, ± decades.
    pub restart_spread: f64,
    /// Weight of the worst speed's RMS reduction in the score (the average has weight 1).
    pub worst_weight: f64,
    /// RMS reduction every speed must reach (penalised below), fraction.
    pub min_rms_reduction: f64,
    /// Pitch reduction every speed must reach (penalised below), fraction.
    pub min_pitch_reduction: f64,
    /// Largest dynamic tyre-force RMS increase over passive (penalised above), fraction.
    pub max_tyre_force_increase: f64,
    /// What the score's worst and average reductions are of (the `min_rms_reduction`
    /// floor stays on the plain RMS).
    pub objective: TuneObjective,
    /// The smallest delay margin of the designed loop a candidate may have, ms
    /// (penalised below; 0 turns the constraint off). See `rt-runner margins`.
    pub min_delay_margin_ms: f64,
}

/// `tune.objective`: the ride quantity whose reduction against passive the search
/// maximises.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TuneObjective {
    /// RMS body (CG) acceleration.
    #[default]
    Rms,
    /// ISO 2631-1 Wk-weighted RMS body acceleration.
    WkRms,
    /// Vibration dose value of the Wk-weighted body acceleration.
    Vdv,
}

impl TuneObjective {
    /// The name as in config.
    pub fn name(self) -> &'static str {
        match self {
            TuneObjective::Rms => "rms",
            TuneObjective::WkRms => "wk_rms",
            TuneObjective::Vdv => "vdv",
        }
    }
}

impl Default for TuneSection {
    fn default() -> Self {
        Self {
            starts: 3,
            iterations: 150,
            seed: 1,
            step: 1.0,
            restart_spread: 1.0,
            worst_weight: 1.0,
            min_rms_reduction: 0.0,
            min_pitch_reduction: 0.5,
            max_tyre_force_increase: 0.5,
            objective: TuneObjective::Rms,
            min_delay_margin_ms: 0.0,
        }
    }
}

/// `[sweep]`: the paper's Table 9 sensitivity study.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SweepSection {
    /// Speed, km/h.
    pub speed_kmh: f64,
    /// Horizon, s.
    pub horizon_s: f64,
    /// Sprung mass perturbation, fraction (0.10 = ±10%).
    pub mass_fraction: f64,
    /// Spring stiffness perturbation, fraction.
    pub stiffness_fraction: f64,
    /// Damping perturbation, fraction.
    pub damping_fraction: f64,
    /// Minimum RMS improvement over passive for PASS, fraction.
    pub min_rms_improvement: f64,
    /// Error signals to study.
    pub error_signals: Vec<ErrorSignal>,
}

impl Default for SweepSection {
    fn default() -> Self {
        Self {
            speed_kmh: 40.0,
            horizon_s: 10.0,
            mass_fraction: 0.10,
            stiffness_fraction: 0.10,
            damping_fraction: 0.25,
            min_rms_improvement: 0.05,
            error_signals: vec![ErrorSignal::Relative, ErrorSignal::Absolute],
        }
    }
}
