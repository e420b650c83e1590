//! `rt-runner tune`: searches a control law's parameters over the matrix speeds, or with
//! `--evaluate` only measures the config's law against passive (and the Table 9 variants).

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::config::TUNE_SECTIONS;
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::tune;

/// Options of `rt-runner tune`.
#[derive(Debug, clap::Args)]
pub struct TuneArgs {
    /// Tune config, e.g. bench-configs/tune-lqr.toml: the vehicle, the road, the
    /// `[controller]` starting point (its `law` says what is tuned), `[matrix]` speeds and
    /// `[tune]` (`-` reads it from stdin).
    pub config: PathBuf,
    /// Do not search: measure the config's law against passive at every speed and on the
    /// Table 9 vehicle variants.
    #[arg(long)]
    pub evaluate: bool,
}

/// `rt-runner tune`.
pub fn main(args: &TuneArgs) -> CmdResult {
    let cfg = crate::cmd::args::load_config_arg(&args.config, None)?;
    let needed: &[&str] = if args.evaluate {
        &TUNE_SECTIONS[..2]
    } else {
        TUNE_SECTIONS
    };
    cfg.require_sections("tune", needed)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let t0 = std::time::Instant::now();
    let mut text = String::new();
    let best = if args.evaluate {
        cfg.clone()
    } else {
        let bar = crate::progress::Progress::new(u64::from(cfg.tune.starts), "tune: starts", false);
        let out = tune::tune(&cfg, |start, best| {
            bar.inc(1);
            crate::process::stderr_line(format_args!(
                "tune: start {start}/{} done, best score {best:.4} ({:.1} s)",
                cfg.tune.starts,
                t0.elapsed().as_secs_f64()
            ));
        })
        .map_err(|e| CmdError::refused(e.to_string()))?;
        bar.finish();
        if process::stop_requested() {
            return Err(CmdError::interrupted("tune: stopped by a signal"));
        }
        let _ = writeln!(
            text,
            "Best parameters (score {:.4} = worst_weight x worst + average {} reduction, minus penalties; {} evaluations):\n",
            out.best_score, cfg.tune.objective.name(), out.evaluations
        );
        text.push_str(&tune::snippet(&out.best));
        text.push('\n');
        text.push_str(&tune::comparison_table(
            "Starting point against passive:",
            &out.start,
        ));
        text.push('\n');
        out.best
    };
    if args.evaluate {
        text.push_str(&tune::snippet(&best));
        text.push('\n');
    }
    let rs = tune::evaluate(&best).map_err(|e| CmdError::refused(e.to_string()))?;
    text.push_str(&tune::comparison_table(
        "Against passive (change < 0 is better for RMS a and pitch; tyre force: > 0 is the road-holding cost):",
        &rs,
    ));
    text.push('\n');
    text.push_str(&tune::comfort_table(&rs));
    if let Some(d) = rs.first().and_then(|r| {
        cfg.model_setup_at(r.speed_kmh, cfg.matrix.horizon_s)
            .ok()
            .and(best.model_setup().ok())
            .and_then(|s| s.lqr)
    }) {
        text.push('\n');
        text.push_str(&crate::report::lqr_design_text(&d));
    }
    match crate::margins::design_margins(&best) {
        Some(Ok(m)) => {
            let _ = writeln!(text, "{}", crate::margins::summary_line(&m));
        }
        Some(Err(why)) => {
            let _ = writeln!(text, "margins: not computed: {why}");
        }
        None => {}
    }
    text.push('\n');
    text.push_str(&tune::robustness_report(&best).map_err(|e| CmdError::refused(e.to_string()))?);
    let _ = writeln!(text, "\n{:.1} s wall time", t0.elapsed().as_secs_f64());
    process::emit(&text, Exit::Completed)
}
