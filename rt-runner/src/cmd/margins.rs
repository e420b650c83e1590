//! `rt-runner margins`: the delay and gain margins of a config's designed loop
//! ([`plant::margins`] computes them), for its law or, with `--all-laws`, for the LQR,
//! the LQG and the skyhook-PID on the same car and actuator.

use std::fmt::Write as _;
use std::path::PathBuf;

use plant::margins::{self as pm, MarginOptions, Margins};

use crate::config::BenchConfig;
use crate::margins::{broken_loop, configured_law};
use crate::process::{self, CmdError, CmdResult, Exit};

/// Options of `rt-runner margins`.
#[derive(Debug, clap::Args)]
pub struct MarginsArgs {
    /// Bench config (its vehicle, `[controller]`, `[actuator]` and `run.period_us`).
    pub config: PathBuf,
    /// Also the other laws on the same car and actuator: the LQR of `[controller.lqr]`,
    /// that LQR on the Kalman estimate of `[controller.observer]` (LQG), and the
    /// skyhook-PID of the config's gains.
    #[arg(long)]
    pub all_laws: bool,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Largest extra delay scanned, cycles.
    #[arg(long, default_value_t = pm::DEFAULT_MAX_DELAY_CYCLES, value_parser = clap::value_parser!(u32).range(1..=2000))]
    pub max_delay_cycles: u32,
}

/// One law's margins.
#[derive(Debug, serde::Serialize)]
struct LawMargins {
    /// `lqr`, `lqg` or `skyhook_pid`.
    law: &'static str,
    /// The config's own law (the one `run` runs).
    configured: bool,
    margins: Margins,
}

fn fmt_gain(g: Option<f64>, bound: f64) -> String {
    match g {
        Some(g) => format!("{g:.3}"),
        None => format!("none to {bound}"),
    }
}

/// An identified model in words: `gain 0.9, a 30 Hz first-order lag, 4 cycles of extra delay`.
fn describe(m: &plant::ActuatorDesignModel) -> String {
    let valve = match m.valve {
        plant::DesignValve::First { bandwidth_hz } => {
            format!("a {bandwidth_hz} Hz first-order lag")
        }
        plant::DesignValve::Second {
            natural_hz,
            damping_ratio,
        } => format!("a second-order valve at {natural_hz} Hz, damping {damping_ratio}"),
    };
    format!(
        "gain {}, {valve}, {} cycles of extra delay",
        m.gain, m.delay_cycles
    )
}

fn table(cfg_name: &str, cfg: &BenchConfig, laws: &[LawMargins]) -> String {
    let mut s = String::new();
    let actuator = match cfg.actuator_model() {
        Ok(Some(m)) => format!("the identified [actuator.model]: {}", describe(&m.design)),
        _ => format!(
            "a {} Hz first-order lag, unit gain, one cycle of transport delay",
            cfg.actuator.bandwidth_hz
        ),
    };
    let _ = writeln!(
        s,
        "margins of {cfg_name}: period {:.0} µs, actuator {actuator} (linear, no saturation)",
        cfg.dt_s() * 1e6,
    );
    let _ = writeln!(
        s,
        "{:<14} {:>10}  {:<26} {:<16} {:<16}",
        "law", "ρ nominal", "delay margin (first unstable)", "gain low", "gain high"
    );
    for l in laws {
        let m = &l.margins;
        let name = if l.configured {
            format!("{} (config)", l.law)
        } else {
            l.law.to_string()
        };
        let _ = writeln!(
            s,
            "{name:<14} {:>10.6}  {:<29} {:<16} {:<16}",
            m.nominal_spectral_radius,
            crate::margins::delay_text(m),
            fmt_gain(m.gain_margin_low, 1.0 / m.gain_cap),
            fmt_gain(m.gain_margin_high, m.gain_cap),
        );
    }
    let _ = writeln!(
        s,
        "delay margin: the smallest extra loop delay d at which the loop is unstable (the continuous margin lies in (d − 1, d] cycles); gain margins: the factor on both corners' force at which it first is"
    );
    s
}

/// `rt-runner margins`.
pub fn main(args: &MarginsArgs) -> CmdResult {
    let refused = |e: crate::config::ConfigError| CmdError::refused(e.to_string());
    let cfg = BenchConfig::load(&args.config).map_err(refused)?;
    cfg.require_sections("margins", &["vehicle", "actuator"])
        .map_err(refused)?;
    let own = configured_law(&cfg);
    let laws: Vec<&'static str> = if args.all_laws {
        vec!["lqr", "lqg", "skyhook_pid"]
    } else {
        match own {
            Some(l) => vec![l],
            None => {
                return Err(CmdError::refused(format!(
                    "{}: controller.mode = \"passive\" has no feedback loop to analyse; use --all-laws for the laws this car and actuator could run",
                    args.config.display()
                )))
            }
        }
    };
    let options = MarginOptions {
        max_delay_cycles: args.max_delay_cycles,
        ..MarginOptions::default()
    };
    // The LQG's loop on an identified actuator is not modelled (`margins::broken_loop`):
    // --all-laws says so instead of refusing the laws it can compute.
    let identified = cfg.actuator_model().map_err(refused)?.is_some();
    let (laws, not_computed): (Vec<_>, Vec<_>) = laws
        .into_iter()
        .partition(|&l| !(args.all_laws && identified && l == "lqg" && own != Some("lqg")));
    let mut out = Vec::new();
    // With --all-laws, a law other than the configured one whose loop is already
    // unstable on this car and actuator is a finding of the table, not a refusal.
    let mut unstable = Vec::new();
    for law in laws {
        let l = broken_loop(&cfg, law).map_err(CmdError::refused)?;
        let margins = match pm::margins(&l, &options) {
            Ok(m) => m,
            Err(e) if args.all_laws && own != Some(law) => {
                unstable.push(format!("{law}: {e}"));
                continue;
            }
            Err(e) => {
                return Err(CmdError::refused(format!(
                    "{}: law {law}: {e}",
                    args.config.display()
                )))
            }
        };
        out.push(LawMargins {
            law,
            configured: own == Some(law),
            margins,
        });
    }
    let name = args.config.display().to_string();
    let text = if args.json {
        let v = serde_json::json!({
            "config": name,
            "dt_s": cfg.dt_s(),
            "actuator_bandwidth_hz": cfg.actuator.bandwidth_hz,
            "actuator_model": cfg.actuator.model.or(cfg.actuator_model_file),
            "laws": out,
            "not_computed": not_computed,
            "unstable": unstable,
        });
        format!("{v:#}\n")
    } else {
        let mut t = table(&name, &cfg, &out);
        for u in &unstable {
            t.push_str(&format!("{u}\n"));
        }
        for law in &not_computed {
            t.push_str(&format!(
                "{law}: not computed on an identified [actuator.model] (its observer's loop on that actuator is not modelled)\n"
            ));
        }
        t
    };
    process::emit(&text, Exit::Completed)
}
