//! `actuator-identified.toml`: the identified `[actuator.model]` (both axles' mean) and
//! the `[identification]` it came from, serialised with `toml` behind the leading
//! comment lines. A bench config includes it with
//! `[actuator] model_file = "actuator-identified.toml"`, or pastes `[actuator.model]`.

use plant::ident::ActuatorFit;
use serde::Serialize;

/// The file name the command writes.
pub const FILE_NAME: &str = "actuator-identified.toml";

/// Largest relative difference of the axles' bandwidth (or natural frequency) before a
/// warning.
pub const AXLE_BANDWIDTH_TOL: f64 = 0.05;
/// Largest relative difference of the axles' gains before a warning.
pub const AXLE_GAIN_TOL: f64 = 0.02;
/// Largest difference of the axles' delays before a warning, s.
pub const AXLE_DELAY_TOL_S: f64 = 0.5e-3;

/// A model of one order: the keys of `[actuator.model]` and of each axle's table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ModelTable {
    /// 1: first-order lag; 2: second-order valve.
    pub order: u8,
    /// Produced over commanded force.
    pub gain: f64,
    /// The −3 dB corner, Hz (order 1 only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bandwidth_hz: Option<f64>,
    /// Natural frequency, Hz (order 2 only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub natural_frequency_hz: Option<f64>,
    /// Damping ratio (order 2 only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub damping_ratio: Option<f64>,
    /// Pure delay from the command to the measured force, incl. the hold's half cycle, ms.
    pub delay_ms: f64,
}

/// One axle's fit in `[identification.front]` / `[identification.rear]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AxleTable {
    /// The model.
    #[serde(flatten)]
    pub model: ModelTable,
    /// RMS relative error of the fit.
    pub residual: f64,
}

/// `[identification]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IdentificationTable {
    /// Excitation band, Hz.
    pub band_hz: [f64; 2],
    /// Where coherence ≥ 0.9 on both axles, Hz.
    pub coherent_band_hz: [f64; 2],
    /// The larger of the axles' residuals.
    pub residual: f64,
    /// Peak force of the excitation, N.
    pub amplitude_n: f64,
    /// Welch averages.
    pub averages: usize,
    /// Welch segment used, s.
    pub segment_s: f64,
    /// Front axle.
    pub front: AxleTable,
    /// Rear axle.
    pub rear: AxleTable,
}

#[derive(Serialize)]
struct ActuatorTable {
    model: ModelTable,
}

#[derive(Serialize)]
struct FileBody<'a> {
    actuator: ActuatorTable,
    identification: &'a IdentificationTable,
}

/// `v` rounded to `decimals` places, as the nearest double of that decimal (so the
/// file shows `0.8973`, not `0.8973000000000001`).
pub fn round(v: f64, decimals: usize) -> f64 {
    format!("{v:.decimals$}").parse().unwrap_or(v)
}

/// A fit as a model table, rounded to what the fit resolves (gain 1e-4, Hz 0.01, ζ 1e-3,
/// ms 1e-3).
pub fn model_of(fit: &ActuatorFit) -> ModelTable {
    let f = round(fit.bandwidth_hz, 2);
    ModelTable {
        order: fit.order,
        gain: round(fit.gain, 4),
        bandwidth_hz: (fit.order == 1).then_some(f),
        natural_frequency_hz: (fit.order == 2).then_some(f),
        damping_ratio: fit.damping_ratio.map(|z| round(z, 3)),
        delay_ms: round(fit.delay_s * 1e3, 3),
    }
}

/// The model of both axles: the parameter-wise mean of two fits of the same order.
pub fn mean_model(a: &ActuatorFit, b: &ActuatorFit) -> ModelTable {
    let mean = ActuatorFit {
        gain: 0.5 * (a.gain + b.gain),
        order: a.order.max(b.order),
        bandwidth_hz: 0.5 * (a.bandwidth_hz + b.bandwidth_hz),
        damping_ratio: match (a.damping_ratio, b.damping_ratio) {
            (Some(x), Some(y)) => Some(0.5 * (x + y)),
            (x, y) => x.or(y),
        },
        delay_s: 0.5 * (a.delay_s + b.delay_s),
        residual: a.residual.max(b.residual),
        points: a.points.min(b.points),
    };
    model_of(&mean)
}

/// Where the axles differ by more than the tolerances: one sentence each.
pub fn axle_differences(a: &ActuatorFit, b: &ActuatorFit) -> Vec<String> {
    let mut out = Vec::new();
    let rel = |x: f64, y: f64| (x - y).abs() / (0.5 * (x + y)).abs().max(f64::MIN_POSITIVE);
    let what = if a.order.max(b.order) == 2 {
        "natural frequency"
    } else {
        "bandwidth"
    };
    if rel(a.bandwidth_hz, b.bandwidth_hz) > AXLE_BANDWIDTH_TOL {
        out.push(format!(
            "the axles' {what} differ by {:.1}% (front {:.2} Hz, rear {:.2} Hz; tolerance {:.0}%)",
            100.0 * rel(a.bandwidth_hz, b.bandwidth_hz),
            a.bandwidth_hz,
            b.bandwidth_hz,
            100.0 * AXLE_BANDWIDTH_TOL
        ));
    }
    if rel(a.gain, b.gain) > AXLE_GAIN_TOL {
        out.push(format!(
            "the axles' gains differ by {:.1}% (front {:.4}, rear {:.4}; tolerance {:.0}%)",
            100.0 * rel(a.gain, b.gain),
            a.gain,
            b.gain,
            100.0 * AXLE_GAIN_TOL
        ));
    }
    if (a.delay_s - b.delay_s).abs() > AXLE_DELAY_TOL_S {
        out.push(format!(
            "the axles' delays differ by {:.2} ms (front {:.2} ms, rear {:.2} ms; tolerance {:.1} ms)",
            1e3 * (a.delay_s - b.delay_s).abs(),
            1e3 * a.delay_s,
            1e3 * b.delay_s,
            1e3 * AXLE_DELAY_TOL_S
        ));
    }
    out
}

/// Where the file came from, for its first comment line.
#[derive(Debug, Clone, PartialEq)]
pub struct Provenance {
    /// `rt-runner --version`'s text.
    pub version: String,
    /// UTC date and time.
    pub utc: String,
    /// The config as given.
    pub config: String,
    /// `in_process` or `can:IFACE`.
    pub link: String,
}

/// The file's text: the comment lines, then `[actuator.model]` and `[identification]`.
pub fn to_toml(
    model: &ModelTable,
    ident: &IdentificationTable,
    from: &Provenance,
) -> Result<String, toml::ser::Error> {
    let body = toml::to_string(&FileBody {
        actuator: ActuatorTable { model: *model },
        identification: ident,
    })?;
    Ok(format!(
        "# Identified by `rt-runner identify` {}, {}, from {}, link {}.\n\
         # Include it in a bench config with:  [actuator] model_file = \"{FILE_NAME}\"\n\
         # (the force and slew limits stay in the bench config).\n\n{body}",
        from.version, from.utc, from.config, from.link
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit(order: u8, bw: f64, gain: f64, delay_ms: f64) -> ActuatorFit {
        ActuatorFit {
            gain,
            order,
            bandwidth_hz: bw,
            damping_ratio: (order == 2).then_some(0.5),
            delay_s: delay_ms * 1e-3,
            residual: 0.01,
            points: 100,
        }
    }

    #[test]
    fn the_mean_model_writes_only_its_orders_keys_and_differences_are_named() {
        let m = mean_model(&fit(1, 30.0, 0.9, 3.5), &fit(1, 31.0, 0.91, 3.6));
        assert_eq!(m.bandwidth_hz, Some(30.5));
        assert!(m.natural_frequency_hz.is_none() && m.damping_ratio.is_none());
        let m2 = mean_model(&fit(2, 60.0, 1.0, 1.0), &fit(2, 62.0, 1.0, 1.0));
        assert_eq!(m2.natural_frequency_hz, Some(61.0));
        assert!(m2.bandwidth_hz.is_none());
        assert!(axle_differences(&fit(1, 30.0, 0.9, 3.5), &fit(1, 31.0, 0.9, 3.6)).is_empty());
        let d = axle_differences(&fit(1, 30.0, 0.9, 3.5), &fit(1, 33.0, 0.95, 4.5));
        assert_eq!(d.len(), 3, "{d:?}");
    }
}
