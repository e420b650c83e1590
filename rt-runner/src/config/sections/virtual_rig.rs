//! `[virtual_rig]`: how the in-process actuators really behave when that is not the
//! nominal `[actuator]` model (issue 25: commissioning without hardware). The design, the
//! envelope and the supervisor keep using `[actuator]`; only the simulated rig changes,
//! so a run shows what a mismatched real rig would do to the designed loop.

use serde::Deserialize;

use controller::{ActuatorLimits, RigDynamics, ValveOrder};

use crate::config::ConfigError;

/// `[virtual_rig]`. Every key is optional; an empty section is the nominal rig.
#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VirtualRigSection {
    /// Static gain, produced per commanded force (default 1).
    pub gain: Option<f64>,
    /// The valve's order: 1 (a first-order lag, the default) or 2 (a servo-valve with a
    /// natural frequency and damping).
    pub order: Option<u8>,
    /// Order 1: the rig's bandwidth, Hz (default `actuator.bandwidth_hz`).
    pub bandwidth_hz: Option<f64>,
    /// Order 2: natural frequency, Hz (required).
    pub natural_frequency_hz: Option<f64>,
    /// Order 2: damping ratio (required).
    pub damping_ratio: Option<f64>,
    /// Commands below this magnitude produce no force, N (default 0).
    pub deadband_n: Option<f64>,
    /// Extra transport delay before the valve, ms: a whole number of `run.period_us`, at
    /// most 64 cycles (default 0).
    pub extra_delay_ms: Option<f64>,
}

impl VirtualRigSection {
    /// The rig's dynamics for `actuator` at `period_us`; errors name the key.
    pub fn dynamics(
        &self,
        actuator: &ActuatorLimits,
        period_us: u64,
    ) -> Result<RigDynamics, ConfigError> {
        let dt_s = period_us as f64 * 1e-6;
        let valve = match self.order.unwrap_or(1) {
            1 => {
                for (key, v) in [
                    ("natural_frequency_hz", self.natural_frequency_hz),
                    ("damping_ratio", self.damping_ratio),
                ] {
                    if v.is_some() {
                        return Err(ConfigError::new(
                            format!("virtual_rig.{key}"),
                            "is a key of a second-order valve: set `virtual_rig.order = 2`, or remove it",
                        ));
                    }
                }
                ValveOrder::First {
                    bandwidth_hz: self.bandwidth_hz.unwrap_or(actuator.bandwidth_hz),
                }
            }
            2 => {
                if self.bandwidth_hz.is_some() {
                    return Err(ConfigError::new(
                        "virtual_rig.bandwidth_hz",
                        "is the first-order bandwidth: a second-order valve takes `natural_frequency_hz` and `damping_ratio`",
                    ));
                }
                let need = |key: &str, v: Option<f64>| {
                    v.ok_or_else(|| {
                        ConfigError::new(
                            format!("virtual_rig.{key}"),
                            "is missing: `virtual_rig.order = 2` needs `natural_frequency_hz` and `damping_ratio`",
                        )
                    })
                };
                ValveOrder::Second {
                    natural_hz: need("natural_frequency_hz", self.natural_frequency_hz)?,
                    damping_ratio: need("damping_ratio", self.damping_ratio)?,
                }
            }
            other => {
                return Err(ConfigError::new(
                    "virtual_rig.order",
                    format!(
                        "= {other}: expected 1 (a first-order lag) or 2 (a second-order valve)"
                    ),
                ))
            }
        };
        let delay_ms = self.extra_delay_ms.unwrap_or(0.0);
        let cycles = delay_ms * 1e3 / period_us as f64;
        if !(delay_ms.is_finite() && delay_ms >= 0.0 && (cycles - cycles.round()).abs() < 1e-9) {
            return Err(ConfigError::new(
                "virtual_rig.extra_delay_ms",
                format!(
                    "= {delay_ms}: expected a delay >= 0 that is a whole number of run.period_us = {period_us} µs"
                ),
            ));
        }
        let dynamics = RigDynamics {
            gain: self.gain.unwrap_or(1.0),
            valve,
            deadband_n: self.deadband_n.unwrap_or(0.0),
            delay_cycles: cycles.round().min(f64::from(u32::MAX)) as u32,
        };
        dynamics.validate(dt_s).map_err(|e| {
            ConfigError::new(e.field, format!("= {}: expected {}", e.value, e.expected))
        })?;
        Ok(dynamics)
    }
}
