//! Running a validated plan: the steps in order, each judged by its criteria; a step
//! that fails (a criterion, a fault, an error) stops the plan unless its
//! `on_fail = "continue"`, and every later step is reported "not run".
//!
//! Between steps the rig is left disabled: every step is a whole command (`run` ends in
//! the safe state: a ramp to zero, then enable off) and the next one arms again.

use std::path::PathBuf;
use std::time::Instant;

use super::criteria::{Judged, Value};
use super::model::{OnFail, Plan, Step, StepBody, StepKind};
use super::names;
use super::PlanHost;

/// How a step came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepStatus {
    /// Ran, no fault, every criterion held.
    Pass,
    /// Ran, and a criterion failed or the run ended in a fault.
    Fail,
    /// Could not run (refused at its start, stopped by a signal).
    Error,
    /// Not run: an earlier step stopped the plan.
    NotRun,
}

impl StepStatus {
    /// As in `plan.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            StepStatus::Pass => "pass",
            StepStatus::Fail => "fail",
            StepStatus::Error => "error",
            StepStatus::NotRun => "not-run",
        }
    }
}

/// One criterion's verdict.
#[derive(Debug, Clone)]
pub struct CriterionResult {
    /// As written in the plan.
    pub text: String,
    /// Every comparison of it held.
    pub pass: bool,
    /// Each comparison, with its measured value and bound.
    pub comparisons: Vec<Judged>,
}

impl CriterionResult {
    /// The JUnit failure message: each failed comparison, its measured value and bound.
    pub fn message(&self) -> String {
        let show = |v: &Result<Value, String>| match v {
            Ok(v) => v.to_string(),
            Err(e) => format!("(not measured: {e})"),
        };
        let parts: Vec<String> = self
            .comparisons
            .iter()
            .filter(|j| !j.pass)
            .map(|j| {
                format!(
                    "`{}`: measured {}, bound {}",
                    j.text,
                    show(&j.measured),
                    show(&j.bound)
                )
            })
            .collect();
        format!("criterion `{}` failed: {}", self.text, parts.join("; "))
    }
}

/// One step's result.
#[derive(Debug, Clone)]
pub struct StepResult {
    /// 1-based position.
    pub number: usize,
    /// `NN-name`.
    pub stem: String,
    /// Name.
    pub name: String,
    /// Kind.
    pub kind: StepKind,
    /// How it came out.
    pub status: StepStatus,
    /// Why it could not run, or why it was not run.
    pub error: Option<String>,
    /// A run that ended in a fault: its end reason and trips.
    pub fault: Option<String>,
    /// The criteria (empty when the step did not run).
    pub criteria: Vec<CriterionResult>,
    /// The criteria as written, for a step that did not run (JUnit lists them skipped).
    pub criteria_text: Vec<String>,
    /// The step's JSON report.
    pub report: Option<serde_json::Value>,
    /// Its MCAP log, when it wrote one.
    pub mcap: Option<PathBuf>,
    /// The HTML report of its log, when one was written.
    pub html_report: Option<PathBuf>,
    /// Wall time, s.
    pub elapsed_s: f64,
}

/// The whole plan's result.
#[derive(Debug, Clone)]
pub struct PlanResult {
    /// One per step, in order.
    pub steps: Vec<StepResult>,
    /// A stop signal ended the plan.
    pub interrupted: bool,
    /// Wall time, s.
    pub elapsed_s: f64,
}

impl PlanResult {
    /// Every step passed.
    pub fn pass(&self) -> bool {
        !self.interrupted && self.steps.iter().all(|s| s.status == StepStatus::Pass)
    }
}

/// Runs `plan` on `host`. `on_step` is told each step's result as it ends (the progress
/// lines on stderr).
pub fn execute(
    plan: &Plan,
    host: &mut dyn PlanHost,
    on_step: &mut dyn FnMut(&StepResult),
) -> PlanResult {
    let t0 = Instant::now();
    let mut steps = Vec::new();
    let mut stopped: Option<String> = None;
    let mut interrupted = false;
    for step in &plan.steps {
        let r = match &stopped {
            Some(why) => not_run(step, why.clone()),
            None => {
                let r = run_step(step, host);
                if crate::process::stop_requested() {
                    interrupted = true;
                    stopped = Some(format!(
                        "a stop signal ended the plan during step {} `{}`",
                        step.number, step.name
                    ));
                } else if r.status != StepStatus::Pass && step.on_fail == OnFail::Stop {
                    stopped = Some(format!(
                        "step {} `{}` {}",
                        step.number,
                        step.name,
                        if r.status == StepStatus::Fail {
                            "failed"
                        } else {
                            "could not run"
                        }
                    ));
                }
                r
            }
        };
        on_step(&r);
        steps.push(r);
    }
    PlanResult {
        steps,
        interrupted,
        elapsed_s: t0.elapsed().as_secs_f64(),
    }
}

fn blank(step: &Step, status: StepStatus) -> StepResult {
    StepResult {
        number: step.number,
        stem: step.stem(),
        name: step.name.clone(),
        kind: step.kind,
        status,
        error: None,
        fault: None,
        criteria: Vec::new(),
        criteria_text: step
            .criteria
            .iter()
            .map(|c| c.criterion.text.clone())
            .collect(),
        report: None,
        mcap: None,
        html_report: None,
        elapsed_s: 0.0,
    }
}

fn not_run(step: &Step, why: String) -> StepResult {
    StepResult {
        error: Some(format!("not run: {why}")),
        ..blank(step, StepStatus::NotRun)
    }
}

fn run_step(step: &Step, host: &mut dyn PlanHost) -> StepResult {
    let t0 = Instant::now();
    let mut r = blank(step, StepStatus::Pass);
    let outcome = match &step.body {
        StepBody::Bench { cfg, mcap } => host.run_bench(cfg).map(|run| {
            r.mcap = Some(mcap.clone());
            r.html_report = run.html_report;
            if run.fault {
                r.fault = Some(fault_text(&run.report));
            }
            run.report
        }),
        StepBody::Verify { config, args } => host.run_verify(step.kind, config, args),
        StepBody::Confirm { message } => {
            if host.confirm(message) {
                Ok(serde_json::json!({ "confirmed": true }))
            } else {
                Err("the operator did not confirm".to_string())
            }
        }
    };
    r.elapsed_s = t0.elapsed().as_secs_f64();
    let report = match outcome {
        Ok(v) => v,
        Err(e) => {
            r.status = StepStatus::Error;
            r.error = Some(e);
            return r;
        }
    };
    r.criteria = step
        .criteria
        .iter()
        .map(|c| {
            let lookup = |n: &str| -> Result<Value, String> {
                let (_, res) = c
                    .names
                    .iter()
                    .find(|(name, _)| name == n)
                    .ok_or_else(|| format!("`{n}` was not resolved at load"))?;
                names::lookup(&report, res)
            };
            let comparisons = c.criterion.judge(&lookup);
            CriterionResult {
                text: c.criterion.text.clone(),
                pass: comparisons.iter().all(|j| j.pass),
                comparisons,
            }
        })
        .collect();
    if r.fault.is_some() || r.criteria.iter().any(|c| !c.pass) {
        r.status = StepStatus::Fail;
    }
    r.report = Some(report);
    r
}

/// A faulted run's end reason and its trips, for the message.
fn fault_text(report: &serde_json::Value) -> String {
    let reason = report["end_reason"].as_str().unwrap_or("fault");
    let trips: Vec<String> = report["trips"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|t| t["reason"].as_str().unwrap_or("?").to_string())
                .collect()
        })
        .unwrap_or_default();
    if trips.is_empty() {
        format!("the run ended in a fault: {reason}")
    } else {
        format!(
            "the run ended in a fault: {reason} (trips: {})",
            trips.join(", ")
        )
    }
}
