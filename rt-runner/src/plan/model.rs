//! A test plan as written (the serde types of the plan file) and as validated (every
//! step's config loaded, every criterion parsed and its names resolved).

use std::path::PathBuf;

use serde::Deserialize;

use super::criteria::Criterion;
use super::names::Resolved;
use crate::config::BenchConfig;

/// The plan file: `[plan]` and the `[[step]]`s. Unknown keys are refused.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanFile {
    /// `[plan]`: its name and description.
    pub plan: PlanHeader,
    /// `[[step]]`, in the order they run.
    #[serde(default, rename = "step")]
    pub steps: Vec<StepFile>,
}

/// `[plan]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanHeader {
    /// Short name (the JUnit `testsuites` name).
    pub name: String,
    /// What the plan is for.
    #[serde(default)]
    pub description: String,
}

/// What a step does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StepKind {
    /// The closed loop on a road profile, as `rt-runner run`.
    Run,
    /// `rt-runner slew-verify` (CAN).
    SlewVerify,
    /// `rt-runner watchdog-verify` (CAN).
    WatchdogVerify,
    /// `rt-runner latency` (CAN).
    Latency,
    /// A held force through the envelope and the supervisor (`[stimulus]`).
    Dwell,
    /// A sine force (`[stimulus]`).
    Sine,
    /// A chirp between two frequencies (`[stimulus]`).
    Sweep,
    /// Force against time from a CSV (`[stimulus]`).
    Drive,
    /// Wait for the operator (a key press, or `--yes`).
    Confirm,
}

impl StepKind {
    /// The kind as written in a plan.
    pub fn as_str(self) -> &'static str {
        match self {
            StepKind::Run => "run",
            StepKind::SlewVerify => "slew-verify",
            StepKind::WatchdogVerify => "watchdog-verify",
            StepKind::Latency => "latency",
            StepKind::Dwell => "dwell",
            StepKind::Sine => "sine",
            StepKind::Sweep => "sweep",
            StepKind::Drive => "drive",
            StepKind::Confirm => "confirm",
        }
    }

    /// A stimulus kind: runs like `run`, its `stimulus` table as the config's `[stimulus]`.
    pub fn is_stimulus(self) -> bool {
        matches!(
            self,
            StepKind::Dwell | StepKind::Sine | StepKind::Sweep | StepKind::Drive
        )
    }

    /// A rig verification command (a CAN tool with its own PASS/FAIL).
    pub fn is_verify(self) -> bool {
        matches!(
            self,
            StepKind::SlewVerify | StepKind::WatchdogVerify | StepKind::Latency
        )
    }
}

/// What a failed step does to the rest of the plan.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OnFail {
    /// The later steps do not run (reported "not run").
    #[default]
    Stop,
    /// Go on with the next step.
    Continue,
}

/// One `[[step]]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepFile {
    /// Step name: letters, digits, `-` and `_` (its files are `NN-name.*`).
    pub name: String,
    /// What it does.
    pub kind: StepKind,
    /// A bench config, relative to the plan file.
    pub config: Option<String>,
    /// A base bench config (relative to the plan file) for `overrides`.
    pub base: Option<String>,
    /// Config keys set on `base`, with study's dotted key syntax.
    #[serde(default)]
    pub overrides: toml::Table,
    /// Acceptance criteria (all must hold).
    #[serde(default)]
    pub criteria: Vec<String>,
    /// `stop` (default) or `continue`.
    #[serde(default)]
    pub on_fail: OnFail,
    /// The stimulus of a dwell/sine/sweep/drive step: the config's `[stimulus]` keys.
    pub stimulus: Option<toml::Table>,
    /// Extra flags of a verification command, e.g. `["--spawn-rig", "--iface", "vcan0"]`.
    #[serde(default)]
    pub args: Vec<String>,
    /// The text a `confirm` step shows the operator.
    pub message: Option<String>,
}

/// One criterion, parsed, with every name it reads resolved for its step.
#[derive(Debug, Clone)]
pub struct StepCriterion {
    /// The parsed criterion.
    pub criterion: Criterion,
    /// Each name it reads and where in the report it is.
    pub names: Vec<(String, Resolved)>,
}

/// What a validated step runs.
#[derive(Debug, Clone)]
pub enum StepBody {
    /// A run or stimulus step: its config, loaded and validated, logging to `mcap`.
    Bench {
        /// The config with the overrides, the stimulus and the step's log path.
        cfg: Box<BenchConfig>,
        /// Where its MCAP goes.
        mcap: PathBuf,
    },
    /// A verification command: its config file and its flags, already parsed once.
    Verify {
        /// The config file.
        config: PathBuf,
        /// The command's flags (the plan's `--arm` appended when given).
        args: Vec<String>,
    },
    /// Wait for the operator.
    Confirm {
        /// What to show.
        message: String,
    },
}

/// A validated step.
#[derive(Debug, Clone)]
pub struct Step {
    /// 1-based position.
    pub number: usize,
    /// Its name.
    pub name: String,
    /// Its kind.
    pub kind: StepKind,
    /// Stop or continue when it fails.
    pub on_fail: OnFail,
    /// Its criteria.
    pub criteria: Vec<StepCriterion>,
    /// What it runs.
    pub body: StepBody,
}

impl Step {
    /// `NN-name`, the stem of its files and its JUnit suite.
    pub fn stem(&self) -> String {
        format!("{:02}-{}", self.number, self.name)
    }
}

/// A plan, validated whole.
#[derive(Debug, Clone)]
pub struct Plan {
    /// `[plan] name`.
    pub name: String,
    /// `[plan] description`.
    pub description: String,
    /// The plan file.
    pub path: PathBuf,
    /// Steps, in order.
    pub steps: Vec<Step>,
    /// The output directory.
    pub out_dir: PathBuf,
}
