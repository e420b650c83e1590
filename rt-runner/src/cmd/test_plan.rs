//! `rt-runner test PLAN.toml`: a test plan run unattended (`crate::plan` loads, judges
//! and writes it); this file is its [`PlanHost`]: each step through the internals of
//! `run`, `slew-verify`, `watchdog-verify` and `latency`, in this process.
//!
//! Arming: every step asks the same [`RigGuard`] its own command would (as command
//! `test`), at load for every step before the first moves, so a plan against a real
//! interface needs `--arm` like the commands it runs. Each step is a whole command: it
//! ends in the safe state with the rig disabled, and the next one arms again.

use std::io::{IsTerminal as _, Read as _};
use std::path::{Path, PathBuf};

use clap::Parser as _;
use serde_json::json;

use crate::cmd::arming::{ArmArgs, RigGuard};
use crate::config::BenchConfig;
use crate::plan::{self, BenchRun, LoadOptions, PlanHost, StepKind, StepResult, StepStatus};
use crate::process::{self, CmdError, CmdResult, Exit};

/// `rt-runner test` options.
#[derive(Debug, clap::Args)]
pub struct TestArgs {
    /// The test plan (TOML): `[plan]` and its `[[step]]`s (docs/test-plans.md).
    pub plan: PathBuf,
    /// Output directory: one MCAP (and HTML report) per step, `plan.json`, `junit.xml`,
    /// `index.html` [default: `out/<plan file stem>`].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// `confirm` steps pass without waiting for the operator.
    #[arg(long)]
    pub yes: bool,
    /// Print `plan.json` on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Replace the outputs of an earlier run of the plan in the output directory.
    #[arg(long)]
    pub overwrite: bool,
    /// Only validate the plan (every step's config, criterion, flags, output path and the
    /// rig guard) and list its steps: nothing runs, nothing is written.
    #[arg(long)]
    pub check: bool,
    /// `--arm`: needed for steps that drive a real (non-virtual) CAN interface, and for
    /// configs with `safety.arm = "operator"`.
    #[command(flatten)]
    pub arm: ArmArgs,
}

/// The steps' commands, run in this process.
struct Host {
    arm: ArmArgs,
    /// `--yes`: confirm steps pass without waiting.
    yes: bool,
}

/// Parses a verification step's flags as its command would.
#[derive(Debug, clap::Parser)]
#[command(no_binary_name = true)]
enum VerifyCommand {
    SlewVerify(crate::cmd::slew_verify::SlewVerifyArgs),
    WatchdogVerify(crate::cmd::watchdog_verify::WatchdogVerifyArgs),
    Latency(crate::cmd::latency::LatencyArgs),
}

impl VerifyCommand {
    fn parse(kind: StepKind, config: &Path, args: &[String]) -> Result<Self, String> {
        if let Some(a) = args.iter().find(|a| {
            ["--junit", "--json"]
                .iter()
                .any(|f| a == f || a.starts_with(&format!("{f}=")))
        }) {
            return Err(format!(
                "`args`: `{a}`: the plan writes the step's verdicts into plan.json and junit.xml itself"
            ));
        }
        let mut argv = vec![kind.as_str().to_string(), config.display().to_string()];
        argv.extend(args.iter().cloned());
        Self::try_parse_from(&argv).map_err(|e| {
            let text = e.render().to_string();
            let first = text
                .lines()
                .next()
                .unwrap_or("")
                .trim_start_matches("error: ");
            format!("`args` {args:?}: {first}")
        })
    }

    fn target(&self) -> &crate::cmd::args::CanTargetArgs {
        match self {
            VerifyCommand::SlewVerify(a) => &a.target,
            VerifyCommand::WatchdogVerify(a) => &a.target,
            VerifyCommand::Latency(a) => &a.target,
        }
    }
}

/// The JSON report of a verification step: the command's criteria with the verdict.
pub fn verify_json(
    criteria: &[crate::cmd::verdict::Criterion],
    extra: serde_json::Value,
) -> serde_json::Value {
    let failed = criteria.iter().filter(|c| !c.pass).count();
    let pass = failed == 0;
    json!({
        "pass": pass,
        "verdict": if pass { "PASS" } else { "FAIL" },
        "passed": criteria.len() - failed,
        "failed": failed,
        "criteria": criteria,
        "detail": extra,
    })
}

impl PlanHost for Host {
    fn check_bench(&self, cfg: &BenchConfig) -> Result<(), String> {
        crate::cmd::args::check_run_config(cfg).map_err(|e| e.msg)?;
        crate::cmd::run::check_arming(cfg, &RigGuard::new("test", &self.arm)).map_err(|e| e.msg)
    }

    fn check_verify(&self, kind: StepKind, config: &Path, args: &[String]) -> Result<(), String> {
        let cmd = VerifyCommand::parse(kind, config, args)?;
        let target = cmd.target();
        let cfg = target.resolve().map_err(|e| e.msg)?;
        let mut arm = target.arm.clone();
        arm.arm |= self.arm.arm || self.arm.allow_real_rig;
        RigGuard::new("test", &arm)
            .check_iface(
                cfg.can.rig_iface(),
                &format!("the plan's `{}` step commands the rig", kind.as_str()),
            )
            .map_err(|e| e.msg)
    }

    fn run_bench(&mut self, cfg: &BenchConfig) -> Result<BenchRun, String> {
        // Each step's log says which step of a plan it is: `tag.plan-step = NN-name`.
        let mut tags = std::collections::BTreeMap::new();
        if let Some(stem) = Path::new(&cfg.log.path).file_stem() {
            tags.insert("plan-step".to_string(), stem.to_string_lossy().into_owned());
        }
        let ctx = crate::cmd::run::RunContext {
            progress: false,
            tags,
            ..Default::default()
        };
        let report = crate::cmd::run::run(cfg, &ctx).map_err(|e| e.msg)?;
        if report.run.end_reason == crate::bench::SafeReason::Stopped {
            return Err("stopped by a signal (after the safe state)".into());
        }
        let mut json = report.to_json();
        json["process"] = json!({ "peak_rss_kib": crate::cmd::report::fuzz::peak_rss_kib() });
        let fault = report.run.end_reason.is_fault() || report.log_error.is_some();
        let html_report = report
            .log_path
            .as_deref()
            .filter(|_| report.log_error.is_none())
            .and_then(|p| match write_html_report(p) {
                Ok(h) => Some(h),
                Err(e) => {
                    process::note(&format!("the step's HTML report was not written: {e}"));
                    None
                }
            });
        Ok(BenchRun {
            report: json,
            fault,
            html_report,
        })
    }

    fn run_verify(
        &mut self,
        kind: StepKind,
        config: &Path,
        args: &[String],
    ) -> Result<serde_json::Value, String> {
        let mut cmd = VerifyCommand::parse(kind, config, args)?;
        let arm = self.arm.arm || self.arm.allow_real_rig;
        match &mut cmd {
            VerifyCommand::SlewVerify(a) => {
                a.target.arm.arm |= arm;
                let (criteria, text, _) = crate::cmd::slew_verify::run(a).map_err(|e| e.msg)?;
                Ok(verify_json(&criteria, json!({ "text": text })))
            }
            VerifyCommand::WatchdogVerify(a) => {
                a.target.arm.arm |= arm;
                let (criteria, cases, text, _) =
                    crate::cmd::watchdog_verify::run(a).map_err(|e| e.msg)?;
                Ok(verify_json(
                    &criteria,
                    json!({ "cases": cases, "text": text }),
                ))
            }
            VerifyCommand::Latency(a) => {
                a.target.arm.arm |= arm;
                let r = crate::cmd::latency::run(a).map_err(|e| e.msg)?;
                let mut v = serde_json::to_value(&r).unwrap_or_default();
                v["verdict"] = json!(if r.pass { "PASS" } else { "FAIL" });
                Ok(v)
            }
        }
    }

    fn confirm(&mut self, message: &str) -> bool {
        if self.yes {
            process::note(&format!("{message} (--yes: confirmed)"));
            return true;
        }
        process::note(&format!("{message} [press Enter to go on, Ctrl-C to stop]"));
        wait_for_enter()
    }
}

/// Waits for a line on stdin, polling the stop flag (a signal ends the wait: false).
fn wait_for_enter() -> bool {
    let mut stdin = std::io::stdin();
    loop {
        if process::stop_requested() {
            return false;
        }
        let mut fds = libc::pollfd {
            fd: 0,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, for the duration of the call.
        let n = unsafe { libc::poll(&mut fds, 1, 100) };
        if n > 0 {
            let mut b = [0u8; 1];
            match stdin.read(&mut b) {
                Ok(1) if b[0] == b'\n' => return true,
                Ok(1) => {}
                _ => return false,
            }
        }
    }
}

/// `rt-runner report` of a step's log, into `NN-name.report/` beside it.
fn write_html_report(mcap: &Path) -> Result<PathBuf, String> {
    let run = crate::cmd::report::load_set(mcap, "step log").map_err(|e| e.msg)?;
    let out = report_dir(mcap);
    let mut inputs = crate::output::Inputs::new();
    inputs.add("the step's log", mcap);
    let (html, _) = crate::cmd::report::write_report_with(
        mcap,
        &run.log,
        None,
        &out,
        &inputs,
        &crate::progress::Progress::hidden(),
    )
    .map_err(|e| e.to_string())?;
    Ok(html)
}

/// Where a step's HTML report goes: `NN-name.report/` beside `NN-name.mcap`.
fn report_dir(mcap: &Path) -> PathBuf {
    mcap.with_extension("report")
}

fn step_line(s: &StepResult) -> String {
    let mut line = format!(
        "step {} `{}` ({}): {} ({:.1} s)",
        s.number,
        s.name,
        s.kind.as_str(),
        s.status.as_str().to_uppercase(),
        s.elapsed_s
    );
    if let Some(e) = s.error.as_ref().or(s.fault.as_ref()) {
        line.push_str(&format!(": {e}"));
    }
    for c in s.criteria.iter().filter(|c| !c.pass) {
        line.push_str(&format!("\n  FAIL {}", c.message()));
    }
    line
}

/// `rt-runner test`. Exit codes: 0 every step passed, 1 a criterion failed, a step
/// faulted or could not run, 2 the plan was refused at load (nothing ran, nothing was
/// written), 128 + N stopped by signal N (after the safe state; the outputs are written).
pub fn main(args: &TestArgs) -> CmdResult {
    let opts = LoadOptions {
        out_dir: args.out.clone(),
        overwrite: args.overwrite,
        yes: args.yes,
        arm: args.arm.armed(),
        stdin_tty: std::io::stdin().is_terminal(),
    };
    let mut host = Host {
        arm: args.arm.clone(),
        yes: args.yes,
    };
    let plan = plan::load(&args.plan, &opts, &host).map_err(CmdError::refused)?;
    for step in &plan.steps {
        if let plan::StepBody::Bench { mcap, .. } = &step.body {
            let dir = report_dir(mcap);
            if !args.overwrite && std::fs::symlink_metadata(&dir).is_ok() {
                return Err(CmdError::refused(format!(
                    "`--out` {}: {} already exists (from an earlier run of a plan): pass --overwrite to replace the plan's outputs, or choose another --out",
                    plan.out_dir.display(),
                    dir.display()
                )));
            }
        }
    }
    if args.check {
        let mut text = format!(
            "plan `{}` is valid: {} steps, outputs in {}\n",
            plan.name,
            plan.steps.len(),
            plan.out_dir.display()
        );
        for s in &plan.steps {
            text.push_str(&format!(
                "  {:>2} {:<24} {:<16} {} criteria\n",
                s.number,
                s.name,
                s.kind.as_str(),
                s.criteria.len()
            ));
        }
        return process::emit(&text, Exit::Completed);
    }
    crate::output::prepare_dir("`--out`", &plan.out_dir)?;
    process::note(&format!(
        "plan `{}`: {} steps, outputs in {}",
        plan.name,
        plan.steps.len(),
        plan.out_dir.display()
    ));
    let result = plan::execute(&plan, &mut host, &mut |s| {
        process::note(&step_line(s));
    });
    let exit = if result.interrupted {
        Exit::Interrupted
    } else if result.pass() {
        Exit::Completed
    } else {
        Exit::Fault
    };
    plan::outputs::write_all(&plan, &result, exit.code())?;
    let text = if args.json {
        let v = plan::outputs::plan_json(&plan, &result, exit.code());
        format!("{}\n", serde_json::to_string_pretty(&v).unwrap_or_default())
    } else {
        summary_text(&plan, &result)
    };
    process::emit(&text, exit)
}

fn summary_text(plan: &plan::Plan, r: &plan::PlanResult) -> String {
    let mut text = String::new();
    for s in &r.steps {
        text.push_str(&format!(
            "  {:<7} {:>2} {:<24} {}\n",
            s.status.as_str().to_uppercase(),
            s.number,
            s.name,
            s.kind.as_str()
        ));
    }
    let failed = r
        .steps
        .iter()
        .filter(|s| s.status != StepStatus::Pass)
        .count();
    text.push_str(&format!(
        "{}: plan `{}`, {} of {} steps did not pass, in {:.1} s; {}\n",
        if r.pass() { "PASS" } else { "FAIL" },
        plan.name,
        failed,
        r.steps.len(),
        r.elapsed_s,
        plan.out_dir.join("index.html").display()
    ));
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plan's list of `latency` path figures is the report's own.
    #[test]
    fn latency_names_match_its_report() {
        let v = serde_json::to_value(crate::cmd::latency::LatencyStats::default()).unwrap();
        let mut keys: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        keys.sort();
        let mut want: Vec<String> = plan::names::LATENCY_PATH_FIGURES
            .iter()
            .map(|s| s.to_string())
            .collect();
        want.sort();
        assert_eq!(keys, want);
    }

    /// A verification step's report has every name the plan lets a criterion read.
    #[test]
    fn verify_names_match_its_report() {
        let c = vec![crate::cmd::verdict::Criterion::new(
            "slew_rate",
            "front",
            1.0,
            0.0,
            2.0,
            "kN/s",
            String::new(),
        )];
        let v = verify_json(&c, json!({}));
        for name in plan::names::report_names(StepKind::SlewVerify) {
            assert!(v.get(&name).is_some(), "{name} not in {v}");
        }
        assert_eq!(v["verdict"], "PASS");
    }

    #[test]
    fn verification_flags_are_parsed_as_the_command_parses_them() {
        let cfg = Path::new("c.toml");
        let ok = VerifyCommand::parse(StepKind::SlewVerify, cfg, &["--chirp-s".into(), "2".into()]);
        assert!(ok.is_ok(), "{ok:?}");
        let e = VerifyCommand::parse(StepKind::Latency, cfg, &["--frobnicate".into()]).unwrap_err();
        assert!(e.contains("--frobnicate"), "{e}");
        let e = VerifyCommand::parse(StepKind::WatchdogVerify, cfg, &["--junit=x.xml".into()])
            .unwrap_err();
        assert!(e.contains("plan writes"), "{e}");
    }
}
