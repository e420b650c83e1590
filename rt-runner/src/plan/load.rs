//! Reading a plan and validating it whole before anything moves: every step's config
//! (with its overrides and stimulus), every criterion and every name in it, every
//! verification command's flags, and every output path.

use std::path::{Path, PathBuf};

use super::criteria::Criterion;
use super::model::{Plan, PlanFile, PlanHeader, Step, StepBody, StepCriterion, StepFile, StepKind};
use super::names;
use super::PlanHost;
use crate::config::{read_input_file, BenchConfig, MAX_TOML_BYTES};

/// How the plan is run: what `rt-runner test` was given.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// `--out DIR` (default `out/<plan file stem>`).
    pub out_dir: Option<PathBuf>,
    /// `--overwrite`: replace the outputs of an earlier run of the plan.
    pub overwrite: bool,
    /// `--yes`: `confirm` steps pass without waiting.
    pub yes: bool,
    /// `--arm`: the operator armed a real rig for every step.
    pub arm: bool,
    /// Whether stdin is a terminal (a `confirm` step needs one, or `--yes`).
    pub stdin_tty: bool,
}

/// The files the plan writes besides the steps' logs.
pub const PLAN_OUTPUTS: [&str; 3] = ["plan.json", "junit.xml", "index.html"];

/// Reads and validates the plan at `path`; the error names the file, the step and what
/// is wrong. Nothing is written and nothing is sent.
pub fn load(path: &Path, opts: &LoadOptions, host: &dyn PlanHost) -> Result<Plan, String> {
    let text = read_input_file(path, MAX_TOML_BYTES, "test plan").map_err(|e| e.to_string())?;
    let file = parse(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let out_dir = opts.out_dir.clone().unwrap_or_else(|| {
        let stem = path
            .file_stem()
            .map_or("plan".into(), |s| s.to_string_lossy());
        PathBuf::from("out").join(stem.as_ref())
    });
    if file.plan.name.trim().is_empty() {
        return Err(format!(
            "{}: `plan.name` is empty: expected a short name for the plan",
            path.display()
        ));
    }
    if file.steps.is_empty() {
        return Err(format!(
            "{}: no `[[step]]`: expected at least one step",
            path.display()
        ));
    }
    let mut steps = Vec::new();
    for (i, s) in file.steps.iter().enumerate() {
        let step = load_step(i + 1, s, &dir, &out_dir, opts, host).map_err(|e| {
            format!(
                "{}: step {} `{}` ({}): {e}",
                path.display(),
                i + 1,
                s.name,
                s.kind.as_str()
            )
        })?;
        if steps.iter().any(|p: &Step| p.name == step.name) {
            return Err(format!(
                "{}: step {} `{}`: the name is used by an earlier step: expected unique step names",
                path.display(),
                i + 1,
                s.name
            ));
        }
        steps.push(step);
    }
    let plan = Plan {
        name: file.plan.name,
        description: file.plan.description,
        path: path.to_path_buf(),
        steps,
        out_dir,
    };
    check_outputs(&plan, opts.overwrite)?;
    Ok(plan)
}

/// The plan file, each `[[step]]` read on its own so that an error names its step.
fn parse(text: &str) -> Result<PlanFile, String> {
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| e.to_string())?;
    let header = table
        .remove("plan")
        .ok_or("no `[plan]`: expected `[plan]` with `name` (and `description`)")?;
    let plan: PlanHeader = header
        .try_into()
        .map_err(|e: toml::de::Error| format!("`[plan]`: {}", e.message()))?;
    let steps = match table.remove("step") {
        None => Vec::new(),
        Some(toml::Value::Array(a)) => a,
        Some(_) => return Err("`step`: expected `[[step]]` tables".into()),
    };
    if let Some(k) = table.keys().next() {
        return Err(format!(
            "unknown key `{k}`: a plan has `[plan]` and `[[step]]` only"
        ));
    }
    let steps = steps
        .into_iter()
        .enumerate()
        .map(|(i, v)| {
            let name = v
                .get("name")
                .and_then(|n| n.as_str())
                .unwrap_or("?")
                .to_string();
            v.try_into()
                .map_err(|e: toml::de::Error| format!("step {} `{name}`: {}", i + 1, e.message()))
        })
        .collect::<Result<Vec<StepFile>, String>>()?;
    Ok(PlanFile { plan, steps })
}

fn load_step(
    number: usize,
    s: &StepFile,
    dir: &Path,
    out_dir: &Path,
    opts: &LoadOptions,
    host: &dyn PlanHost,
) -> Result<Step, String> {
    if s.name.is_empty()
        || !s
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(
            "`name`: expected letters, digits, `-` and `_` (it names the step's files)".into(),
        );
    }
    let is_bench = s.kind == StepKind::Run || s.kind.is_stimulus();
    let refuse_key = |set: bool, key: &str, why: &str| -> Result<(), String> {
        if set {
            Err(format!(
                "`{key}` is not a key of a `{}` step: {why}",
                s.kind.as_str()
            ))
        } else {
            Ok(())
        }
    };
    refuse_key(
        s.stimulus.is_some() && !s.kind.is_stimulus(),
        "stimulus",
        "only dwell, sine, sweep and drive steps have one",
    )?;
    refuse_key(
        !s.args.is_empty() && !s.kind.is_verify(),
        "args",
        "only slew-verify, watchdog-verify and latency take command flags",
    )?;
    refuse_key(
        s.message.is_some() && s.kind != StepKind::Confirm,
        "message",
        "only a confirm step shows one",
    )?;
    let stem = format!("{number:02}-{}", s.name);
    let (body, passive_ok) = if is_bench {
        let mcap = out_dir.join(format!("{stem}.mcap"));
        let cfg = bench_config(s, dir, &mcap, opts.overwrite)?;
        host.check_bench(&cfg)?;
        let passive_ok = cfg.controller.mode != controller::ControllerMode::Passive;
        (
            StepBody::Bench {
                cfg: Box::new(cfg),
                mcap,
            },
            passive_ok,
        )
    } else if s.kind.is_verify() {
        refuse_key(
            s.base.is_some() || !s.overrides.is_empty(),
            "base",
            "a verification step takes a `config` file and its command's `args`",
        )?;
        let config = dir.join(s.config.as_deref().ok_or(
            "no `config`: expected the bench config (relative to the plan) whose rig it verifies",
        )?);
        let mut args = s.args.clone();
        if opts.arm {
            args.push("--arm".into());
        }
        host.check_verify(s.kind, &config, &args)?;
        (StepBody::Verify { config, args }, false)
    } else {
        refuse_key(
            s.config.is_some() || s.base.is_some() || !s.overrides.is_empty(),
            "config",
            "a confirm step runs nothing",
        )?;
        if !opts.yes && !opts.stdin_tty {
            return Err("a confirm step waits for a key press, but stdin is not a terminal: pass --yes to let it pass unattended, or run the plan from a terminal".into());
        }
        let message = s
            .message
            .clone()
            .unwrap_or_else(|| format!("step {number} `{}`: continue?", s.name));
        (StepBody::Confirm { message }, false)
    };
    let mut texts = s.criteria.clone();
    if texts.is_empty() && s.kind.is_verify() {
        // A verification's own verdict is its criterion unless the plan says otherwise.
        texts.push("verdict == \"PASS\"".into());
    }
    let criteria = texts
        .iter()
        .map(|t| step_criterion(s.kind, passive_ok, t))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Step {
        number,
        name: s.name.clone(),
        kind: s.kind,
        on_fail: s.on_fail,
        criteria,
        body,
    })
}

fn step_criterion(kind: StepKind, passive_ok: bool, text: &str) -> Result<StepCriterion, String> {
    if kind == StepKind::Confirm {
        return Err(format!(
            "criterion `{text}`: a confirm step has no criteria (it passes when the operator confirms)"
        ));
    }
    let criterion = Criterion::parse(text).map_err(|e| format!("criterion `{text}`: {e}"))?;
    let names = criterion
        .names()
        .into_iter()
        .map(|n| {
            names::resolve(kind, passive_ok, n)
                .map(|r| (n.to_string(), r))
                .map_err(|e| format!("criterion `{text}`: {e}"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(StepCriterion { criterion, names })
}

/// A run or stimulus step's config: `config`, or `base` with `overrides` (study's dotted
/// keys), the stimulus as `[stimulus]`, logging to `mcap`; loaded and validated as
/// `run` loads a config file.
fn bench_config(
    s: &StepFile,
    dir: &Path,
    mcap: &Path,
    overwrite: bool,
) -> Result<BenchConfig, String> {
    let (key, file) = match (&s.config, &s.base) {
        (Some(c), None) if s.overrides.is_empty() => ("config", c),
        (Some(_), None) => {
            return Err("`overrides` with `config`: name the config as `base` to set keys on it".into())
        }
        (None, Some(b)) => ("base", b),
        (Some(_), Some(_)) => return Err("both `config` and `base`: expected one of them".into()),
        (None, None) => {
            return Err("no `config` (or `base` with `overrides`): expected the bench config to run, relative to the plan".into())
        }
    };
    let path = dir.join(file);
    let text = read_input_file(&path, MAX_TOML_BYTES, "config file")
        .map_err(|e| format!("`{key}`: {e}"))?;
    let mut table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| format!("`{key}` {}: {}", path.display(), e.message()))?;
    let mut flat = Vec::new();
    flatten("", &s.overrides, &mut flat);
    for (k, v) in flat {
        crate::study::set_key_with(&mut table, &k, |_| v.clone())
            .map_err(|e| format!("`overrides` key `{k}`: {e}"))?;
    }
    if s.kind.is_stimulus() {
        apply_stimulus(&mut table, s.kind, s.stimulus.as_ref());
    }
    let text = toml::to_string(&table).map_err(|e| format!("`{key}`: {e}"))?;
    let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut cfg = BenchConfig::from_toml(&text, &base_dir).map_err(|e| {
        if s.overrides.is_empty() && s.stimulus.is_none() {
            return e.in_file(&path).to_string();
        }
        // The text was written here from the table: its line numbers and snippet would
        // point into no file, so keep toml's last part (which names the key).
        let what = if e.key.is_empty() {
            e.message
                .rsplit(" | ")
                .next()
                .unwrap_or(&e.message)
                .to_string()
        } else {
            format!("`{}`: {}", e.key, e.message)
        };
        let keys: Vec<String> = {
            let mut flat = Vec::new();
            flatten("", &s.overrides, &mut flat);
            flat.into_iter().map(|(k, _)| format!("`{k}`")).collect()
        };
        format!(
            "config error in {} with the step's `overrides` ({}){}: {what}",
            path.display(),
            keys.join(", "),
            if s.stimulus.is_some() {
                " and `stimulus`"
            } else {
                ""
            }
        )
    })?;
    cfg.source_path = Some(path);
    // Every step logs, to its own file in the plan's directory.
    cfg.log.enabled = true;
    cfg.log.path = mcap.display().to_string();
    cfg.log.overwrite = overwrite;
    Ok(cfg)
}

/// Override keys as written (`"road.speed_kmh" = 60`) or as TOML nests them
/// (`road.speed_kmh = 60` inside the inline table): every leaf as a dotted key.
fn flatten(prefix: &str, t: &toml::Table, out: &mut Vec<(String, toml::Value)>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => flatten(&key, sub, out),
            other => out.push((key, other.clone())),
        }
    }
}

/// A stimulus step's config: its `stimulus` table, with `kind`, as the config's
/// `[stimulus]` section. A plain copy, keys unknown here: the config loader checks them.
pub fn apply_stimulus(table: &mut toml::Table, kind: StepKind, stimulus: Option<&toml::Table>) {
    let mut section = stimulus.cloned().unwrap_or_default();
    section.insert("kind".into(), toml::Value::String(kind.as_str().into()));
    table.insert("stimulus".into(), toml::Value::Table(section));
}

/// Refuses an output that is one of the plan's inputs, and (without `--overwrite`) one
/// that exists already.
fn check_outputs(plan: &Plan, overwrite: bool) -> Result<(), String> {
    let mut inputs = crate::output::Inputs::new();
    inputs.add("the test plan", &plan.path);
    let mut outputs: Vec<PathBuf> = PLAN_OUTPUTS.iter().map(|f| plan.out_dir.join(f)).collect();
    for step in &plan.steps {
        match &step.body {
            StepBody::Bench { cfg, mcap } => {
                inputs.extend(crate::output::config_files(cfg));
                outputs.push(mcap.clone());
            }
            StepBody::Verify { config, .. } => {
                inputs.add("a step's config file", config);
            }
            StepBody::Confirm { .. } => {}
        }
    }
    for out in &outputs {
        inputs
            .check("`--out`", &plan.out_dir, out)
            .map_err(|e| e.to_string())?;
        if !overwrite && std::fs::symlink_metadata(out).is_ok() {
            return Err(format!(
                "`--out` {}: {} already exists (from an earlier run of a plan): pass --overwrite to replace the plan's outputs, or choose another --out",
                plan.out_dir.display(),
                out.display()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stimulus_becomes_the_configs_stimulus_section_with_its_kind() {
        let mut table: toml::Table = "[run]\nduration_s = 1.0\n[stimulus]\nold = 1\n"
            .parse()
            .unwrap();
        let stim: toml::Table = "amplitude_n = 500.0\nfrequency_hz = 2.0\ncycles = 4"
            .parse()
            .unwrap();
        apply_stimulus(&mut table, StepKind::Sine, Some(&stim));
        let s = table["stimulus"].as_table().unwrap();
        assert_eq!(s["kind"].as_str(), Some("sine"));
        assert_eq!(s["amplitude_n"].as_float(), Some(500.0));
        assert_eq!(s["cycles"].as_integer(), Some(4));
        // The step's table replaces a section the config had, key for key.
        assert!(s.get("old").is_none());
        assert_eq!(table["run"]["duration_s"].as_float(), Some(1.0));
    }

    #[test]
    fn overrides_are_flattened_to_dotted_keys() {
        let t: toml::Table = "\"road.speed_kmh\" = 60.0\ncontroller = { mode = \"passive\" }"
            .parse()
            .unwrap();
        let mut flat = Vec::new();
        flatten("", &t, &mut flat);
        let keys: Vec<&str> = flat.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, ["controller.mode", "road.speed_kmh"]);
    }
}
