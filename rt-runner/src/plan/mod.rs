//! Test plans (`rt-runner test PLAN.toml`): a sequence of bench steps, each with
//! acceptance criteria, run unattended to a PASS/FAIL with `plan.json`, JUnit XML and an
//! HTML summary.
//!
//! - `model.rs`: the plan file's serde types and the validated [`Plan`].
//! - `load.rs`: reading and validating a plan whole before anything moves.
//! - `criteria.rs`: the criteria language; `names.rs`: the names each step kind reports.
//! - `execute.rs`: the steps in order, stopping on a failure unless `on_fail = "continue"`.
//! - `outputs.rs`: `plan.json`, `junit.xml`, `index.html`.
//!
//! What runs a step is behind [`PlanHost`] (implemented by `cmd/test_plan.rs` with the
//! `run` and verification commands' internals): this module imports nothing of `cmd`.

pub mod criteria;
pub mod execute;
pub mod load;
pub mod model;
pub mod names;
pub mod outputs;

use std::path::Path;

pub use execute::{execute, CriterionResult, PlanResult, StepResult, StepStatus};
pub use load::{load, LoadOptions};
pub use model::{Plan, Step, StepBody, StepKind};

use crate::config::BenchConfig;

/// What a bench step produced.
#[derive(Debug, Clone)]
pub struct BenchRun {
    /// The step's report: `run --json` and `process.peak_rss_kib`.
    pub report: serde_json::Value,
    /// The run ended in a fault (a trip, a lost peer, an overrun abort): the step fails.
    pub fault: bool,
    /// The HTML report of its log (`rt-runner report`), when it could be written.
    pub html_report: Option<std::path::PathBuf>,
}

/// The side of a plan that touches the rig: the load-time checks that need the commands'
/// own rules, and running each step.
pub trait PlanHost {
    /// Load-time checks of a run or stimulus step's config beyond its validation: the
    /// sections `run` needs, the measured minimum period, the real-rig guard.
    fn check_bench(&self, cfg: &BenchConfig) -> Result<(), String>;
    /// Load-time check of a verification step: its command's flags parse, its config
    /// loads, and the rig guard lets it drive the interface.
    fn check_verify(&self, kind: StepKind, config: &Path, args: &[String]) -> Result<(), String>;
    /// Runs a run or stimulus step in real time, logging to `cfg.log.path`. `Err` is a
    /// step that could not run (refused, or stopped by a signal).
    fn run_bench(&mut self, cfg: &BenchConfig) -> Result<BenchRun, String>;
    /// Runs a verification command; its JSON report has `verdict` (`PASS`/`FAIL`).
    fn run_verify(
        &mut self,
        kind: StepKind,
        config: &Path,
        args: &[String],
    ) -> Result<serde_json::Value, String>;
    /// Waits for the operator: true to go on.
    fn confirm(&mut self, message: &str) -> bool;
}
