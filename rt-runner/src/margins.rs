//! The delay and gain margins of a config's designed loop: the config's car, law and
//! actuator as a [`plant::margins::BrokenLoop`]. `rt-runner margins` prints them; `run`
//! and `tune` print them with the design, `run` writes them to the log metadata, and
//! `tune.min_delay_margin_ms` makes them a constraint of the search.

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
            BrokenLoop::skyhook_pid(&model, &pid, cfg.dt_s(), bandwidth_hz)
        }
        "lqr" => BrokenLoop::lqr(
            &model,
            &cfg.lqr_design(&vehicle).map_err(refused)?,
            bandwidth_hz,
        ),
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
