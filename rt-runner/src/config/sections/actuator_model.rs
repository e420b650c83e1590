//! `[actuator.model]`: the actuator as identified on the rig (`rt-runner identify`), or
//! typed in: gain, a first- or second-order valve and a pure delay. The design (the LQR
//! with `actuator_model = true`), the following-error monitor's expected force, the margins
//! and the in-process and offline simulations use it, so that design, supervision and
//! simulation agree; the force and slew limits stay in `[actuator]`. It can live in its
//! own file, `[actuator] model_file = "actuator-identified.toml"`, which is what identify
//! writes (docs/commissioning.md).

use std::path::Path;

use serde::{Deserialize, Serialize};

use controller::{RigDynamics, ValveOrder};
use plant::{ActuatorDesignModel, DesignValve};

use crate::config::{BenchConfig, ConfigError};

/// `[actuator.model]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ActuatorModelSpec {
    /// 1: a first-order lag (`bandwidth_hz`); 2: a second-order valve
    /// (`natural_frequency_hz`, `damping_ratio`).
    pub order: u8,
    /// Produced per commanded force (1 = nominal).
    pub gain: f64,
    /// Order 1: the −3 dB bandwidth, Hz.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bandwidth_hz: Option<f64>,
    /// Order 2: the natural frequency, Hz.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub natural_frequency_hz: Option<f64>,
    /// Order 2: the damping ratio.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub damping_ratio: Option<f64>,
    /// The pure delay from the command to the measured force, ms, as identify measures
    /// it: it includes the zero-order hold's half cycle (the nominal in-process rig
    /// identifies about half a period). The design and the simulations take
    /// round(delay / period − ½) whole cycles of extra delay.
    pub delay_ms: f64,
}

/// An `[actuator.model]` resolved at the loop period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResolvedActuatorModel {
    /// The model the LQR design and the margins use.
    pub design: ActuatorDesignModel,
    /// The same model as a rig, for the following-error monitor and the simulations.
    pub rig: RigDynamics,
}

/// What a model file may hold: `[actuator.model]` and identify's `[identification]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    actuator: ModelFileActuator,
    #[allow(dead_code)] // identify's record of how the model was found: read by people
    identification: Option<toml::Value>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFileActuator {
    model: ActuatorModelSpec,
}

impl ActuatorModelSpec {
    /// Reads `[actuator.model]` from `file` (relative to `base_dir`); errors name
    /// `actuator.model_file`, the file and the key. A file that sets a limit is refused:
    /// the limits belong to the bench config.
    pub fn read(file: &str, base_dir: &Path) -> Result<Self, ConfigError> {
        let path = base_dir.join(file);
        let text = super::super::resolve::read_input_file(
            &path,
            super::super::MAX_TOML_BYTES,
            "actuator model file",
        )
        .map_err(|e| ConfigError::new("actuator.model_file", e.to_string()))?;
        let parsed: ModelFile = toml::from_str(&text).map_err(|e| {
            ConfigError::new(
                "actuator.model_file",
                format!(
                    "{}: {} (expected only [actuator.model] and [identification]; the force and slew limits stay in the bench config)",
                    path.display(),
                    e.message()
                ),
            )
        })?;
        Ok(parsed.actuator.model)
    }

    /// The model at `period_us`; errors name the key under
    /// `actuator.model`.
    pub fn resolve(&self, period_us: u64) -> Result<ResolvedActuatorModel, ConfigError> {
        let key = |k: &str| format!("actuator.model.{k}");
        let dt_s = period_us as f64 * 1e-6;
        let (valve, design_valve) = match self.order {
            1 => {
                for (k, v) in [
                    ("natural_frequency_hz", self.natural_frequency_hz),
                    ("damping_ratio", self.damping_ratio),
                ] {
                    if v.is_some() {
                        return Err(ConfigError::new(
                            key(k),
                            "is a key of a second-order valve: set `order = 2`, or remove it",
                        ));
                    }
                }
                let bw = self.bandwidth_hz.ok_or_else(|| {
                    ConfigError::new(key("bandwidth_hz"), "is missing: `order = 1` needs it")
                })?;
                (
                    ValveOrder::First { bandwidth_hz: bw },
                    DesignValve::First { bandwidth_hz: bw },
                )
            }
            2 => {
                if self.bandwidth_hz.is_some() {
                    return Err(ConfigError::new(
                        key("bandwidth_hz"),
                        "is the first-order bandwidth: `order = 2` takes `natural_frequency_hz` and `damping_ratio`",
                    ));
                }
                let need = |k: &str, v: Option<f64>| {
                    v.ok_or_else(|| {
                        ConfigError::new(
                            key(k),
                            "is missing: `order = 2` needs `natural_frequency_hz` and `damping_ratio`",
                        )
                    })
                };
                let (wn, zeta) = (
                    need("natural_frequency_hz", self.natural_frequency_hz)?,
                    need("damping_ratio", self.damping_ratio)?,
                );
                (
                    ValveOrder::Second {
                        natural_hz: wn,
                        damping_ratio: zeta,
                    },
                    DesignValve::Second {
                        natural_hz: wn,
                        damping_ratio: zeta,
                    },
                )
            }
            other => {
                return Err(ConfigError::new(
                    key("order"),
                    format!(
                        "= {other}: expected 1 (a first-order lag) or 2 (a second-order valve)"
                    ),
                ))
            }
        };
        let period_ms = period_us as f64 * 1e-3;
        let cycles = (self.delay_ms / period_ms - 0.5).round().max(0.0);
        let max = plant::actuator_design::MAX_DESIGN_DELAY_CYCLES;
        if !(self.delay_ms.is_finite() && self.delay_ms >= 0.0) || cycles > f64::from(max) {
            return Err(ConfigError::new(
                key("delay_ms"),
                format!(
                    "= {}: expected a delay from 0 to {} ms ({max} cycles of run.period_us beyond the hold's half cycle)",
                    self.delay_ms,
                    (f64::from(max) + 0.5) * period_ms
                ),
            ));
        }
        let delay_cycles = cycles as u32;
        let rig = RigDynamics {
            gain: self.gain,
            valve,
            deadband_n: 0.0,
            delay_cycles,
        };
        rig.validate(dt_s).map_err(|e| {
            let field = e.field.strip_prefix("virtual_rig.").unwrap_or(e.field);
            ConfigError::new(
                key(field),
                format!("= {}: expected {}", e.value, e.expected),
            )
        })?;
        let design = ActuatorDesignModel {
            gain: self.gain,
            valve: design_valve,
            delay_cycles,
        };
        design
            .validate(dt_s)
            .map_err(|e| ConfigError::new("actuator.model", e))?;
        Ok(ResolvedActuatorModel { design, rig })
    }
}

impl BenchConfig {
    /// `[actuator.model]`: every key in range, and an LQR that is designed with it. An
    /// LQR designed on the plant alone (`actuator_model = false`) would ignore the model
    /// the config gives, so the two together are refused rather than half applied.
    pub(crate) fn validate_actuator_model(&self) -> Result<(), ConfigError> {
        if self.actuator_model()?.is_none() {
            return Ok(());
        }
        let lqr = self.controller.law == crate::config::ControlLawKind::Lqr
            && self.controller.mode == controller::ControllerMode::Active;
        if lqr && !self.controller.lqr.actuator_model {
            return Err(ConfigError::new(
                "controller.lqr.actuator_model",
                "= false with an [actuator.model]: the LQR would be designed without the identified actuator; set it true (or remove the model)",
            ));
        }
        Ok(())
    }
}
