//! The delay and gain margins of a config's designed loop: the config's car, law and
//! actuator as a [`plant::margins::BrokenLoop`]. `rt-runner margins` prints them; `run`
//! and `tune` print them with the design, `run` writes them to the log metadata, and
//! `tune.min_delay_margin_ms` makes them a constraint of the search. Their one-line text
//! and log metadata keys are here too, so every command words them the same.

use controller::{ControllerMode, ErrorSignal};
use plant::margins::{self as pm, BrokenLoop, MarginOptions, Margins, PidLoop};
use plant::{HalfCarModel, ObserverKind};

use crate::config::{BenchConfig, ControlLawKind};

/// The configured law's name, or `None` in passive mode (no loop).
pub fn configured_law(cfg: &BenchConfig) -> Option<&'static str> {
    match (cfg.controller.mode, cfg.controller.law) {
        (ControllerMode::Passive, _) => None,
        (_, ControlLawKind::SkyhookPid) => Some("skyhook_pid"),
        (_, ControlLawKind::Lqr) if cfg.controller.observer.kind == ObserverKind::Kalman => {
            Some("lqg")
        }
        (_, ControlLawKind::Lqr) => Some("lqr"),
    }
}

/// The loop of `law` (`lqr`, `lqg` or `skyhook_pid`) on the config's car and actuator; errors name the key.
pub fn broken_loop(cfg: &BenchConfig, law: &str) -> Result<BrokenLoop, String> {
    let refused = |e: crate::config::ConfigError| e.to_string();
    let (vehicle, _) = cfg.vehicle().map_err(refused)?;
    let model = HalfCarModel::new(&vehicle);
    let bandwidth_hz = cfg.actuator.bandwidth_hz;
    let actuator = cfg.design_actuator().map_err(refused)?;
    let identified = cfg.actuator_model().map_err(refused)?.is_some();
    Ok(match law {
        "skyhook_pid" => {
            let g = cfg.controller.gains();
            let pid = PidLoop {
                kp: g.kp,
                ki: g.ki,
                kd: g.kd,
                derivative_filter_n: g.derivative_filter_n,
                absolute: cfg.controller.error_signal == ErrorSignal::Absolute,
            };
            BrokenLoop::skyhook_pid_on(&model, &pid, cfg.dt_s(), &actuator)
        }
        "lqr" => BrokenLoop::lqr_on(&model, &cfg.lqr_design(&vehicle).map_err(refused)?, &actuator),
        _ if identified => {
            return Err(
                "the margins of the LQG law on an identified [actuator.model] are not computed (the LQR's and the skyhook-PID's are)"
                    .into(),
            )
        }
        _ => {
            let lqr = cfg.lqr_design(&vehicle).map_err(refused)?;
            let spec = plant::ObserverSpec {
                kind: ObserverKind::Kalman,
                ..cfg.controller.observer
            };
            let obs = plant::kalman::design_observer(&model, &spec, cfg.dt_s())
                .map_err(|e| format!("controller.observer: {e}"))?;
            BrokenLoop::lqg(&lqr, &obs, bandwidth_hz)
        }
    })
}

/// The margins of the config's own law with the default scan (what `run` and `tune`
/// print with the design and `run` writes to the log metadata); `None` in passive mode.
pub fn design_margins(cfg: &BenchConfig) -> Option<Result<Margins, String>> {
    let law = configured_law(cfg)?;
    Some(broken_loop(cfg, law).and_then(|l| {
        pm::margins(&l, &MarginOptions::default()).map_err(|e| format!("law {law}: {e}"))
    }))
}

/// The delay margin as `27 cycles = 27.0 ms`, or `none up to N cycles`.
pub fn delay_text(m: &Margins) -> String {
    match (m.delay_margin_cycles, m.delay_margin_ms) {
        (Some(d), Some(ms)) => format!("{d} cycles = {ms:.1} ms"),
        _ => format!("none up to {} cycles", m.max_delay_cycles),
    }
}

/// The designed loop's margins in one line (`rt-runner margins` has the table).
pub fn summary_line(m: &Margins) -> String {
    let delay = match (m.delay_margin_cycles, m.delay_margin_ms) {
        (Some(_), Some(_)) => format!("{} of extra loop delay", delay_text(m)),
        _ => delay_text(m),
    };
    let low = m.gain_margin_low.map_or_else(
        || format!("none down to ×{}", 1.0 / m.gain_cap),
        |g| format!("×{g:.3}"),
    );
    let high = m.gain_margin_high.map_or_else(
        || format!("none up to ×{}", m.gain_cap),
        |g| format!("×{g:.3}"),
    );
    format!(
        "margins of the designed loop (linear, no saturation): delay {delay}; gain {low} (low), {high} (high)"
    )
}

/// The margins as log metadata keys (`margins.*`); empty without margins.
pub fn metadata(margins: Option<&Result<Margins, String>>) -> Vec<(String, String)> {
    let opt = |v: Option<String>| v.unwrap_or_else(|| "none".to_owned());
    match margins {
        Some(Ok(m)) => vec![
            (
                "margins.delay_cycles".into(),
                opt(m.delay_margin_cycles.map(|d| d.to_string())),
            ),
            (
                "margins.delay_ms".into(),
                opt(m.delay_margin_ms.map(|d| format!("{d}"))),
            ),
            (
                "margins.max_delay_cycles".into(),
                m.max_delay_cycles.to_string(),
            ),
            (
                "margins.gain_low".into(),
                opt(m.gain_margin_low.map(|g| format!("{g}"))),
            ),
            (
                "margins.gain_high".into(),
                opt(m.gain_margin_high.map(|g| format!("{g}"))),
            ),
            (
                "margins.nominal_spectral_radius".into(),
                format!("{}", m.nominal_spectral_radius),
            ),
        ],
        Some(Err(why)) => vec![("margins.error".into(), why.clone())],
        None => Vec::new(),
    }
}
