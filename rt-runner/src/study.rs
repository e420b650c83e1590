//! Studies: Monte Carlo and design-of-experiments over any numeric config key, run
//! offline on all cores, sharded deterministically so that a Slurm job array (or any
//! other scheduler) can spread them over machines and `study merge` can put them back
//! together bit for bit.
//!
//! A case is the base config with each factor's key set to the case's value, run twice
//! offline in the lean cycle ([`crate::offline::lean`], bit for bit the metrics of
//! [`crate::offline::run_case`]): passive, and with the base config's controller. Case `i`'s values depend only on the study file and `i` (a per-case
//! random stream for Monte Carlo; per-factor permutations from the seed for the Latin
//! hypercube), so rows are the same in any execution order and on any number of shards.
//!
//! Rows are CSV, not Parquet: a study's rows are a few MB even at 10^6 cases, CSV is
//! diffable and read by everything (pandas, polars, a spreadsheet), and the arrow and
//! parquet crates would add minutes of build on every CI run for no gain at this size.
//! Floats are written in Rust's shortest round-trip form, so a merged file re-parses to
//! the same bits and the summary computed from it is identical to the unsharded one.

use controller::ControllerMode;
use rayon::prelude::*;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::config::{read_input_file, BenchConfig, ConfigError, IntegratorKind, MAX_TOML_BYTES};
use crate::offline;

mod check;
mod factor;
mod rows;
pub use check::{
    Budget, CaseSet, CPU_CAP_S, MAX_FACTOR_STEPS, MAX_HORIZON_S, MAX_SHARD_ROW_BYTES,
    MAX_STUDY_CASES, MEMORY_CAP_BYTES, NS_PER_CASE_CYCLE,
};
use factor::factor_levels;
pub use factor::FactorError;
pub use rows::{read_csv, write_csv, CsvError, Row};

/// Why a study could not be loaded or run, or a case could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// The study file cannot be read.
    #[error("{0}")]
    Read(String),
    /// The study file is not valid TOML or has an unknown key.
    #[error("{path}: {msg}")]
    Parse {
        /// The study file.
        path: String,
        /// The TOML error.
        msg: String,
    },
    /// A key of the study file (or the base config it names) is wrong.
    #[error("`{key}`: {msg}")]
    Key {
        /// The key, e.g. `samples`, `base`, `factor[0] (vehicle.sprung_mass_kg)`.
        key: String,
        /// What was wrong and what was expected.
        msg: String,
    },
    /// A case's config is refused (its row's `invalid: …` status).
    #[error(transparent)]
    Case(#[from] ConfigError),
    /// The study is larger than one invocation may take without `--force`
    /// ([`Study::check_budget`]).
    #[error("{0}")]
    Budget(String),
    /// `study merge`: a shard's rows do not prove the study (a case id out of place,
    /// twice or missing, or a factor value the study does not give that case).
    #[error("{0}")]
    Merge(String),
    /// The worker threads could not be started.
    #[error("cannot start {threads} study threads: {source}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// Why not.
        source: rayon::ThreadPoolBuildError,
    },
}

/// `[[factor]]`: one config key varied by the study.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FactorSpec {
    /// Dotted config key, e.g. `vehicle.sprung_mass_kg` or `road.speed_kmh`.
    pub key: String,
    /// Explicit levels (factorial), or the set Monte Carlo and LHS draw from.
    pub values: Option<Vec<f64>>,
    /// `[min, max]`: levels with `steps` (factorial) or a uniform distribution.
    pub range: Option<[f64; 2]>,
    /// Levels over `range` for a factorial design (≥ 2).
    pub steps: Option<usize>,
    /// `"normal"` with `mean` and `sd` (Monte Carlo and LHS only).
    pub distribution: Option<String>,
    /// Normal mean.
    pub mean: Option<f64>,
    /// Normal standard deviation.
    pub sd: Option<f64>,
}

/// The design of a study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Design {
    /// Every combination of every factor's levels.
    FullFactorial,
    /// `samples` cases, each factor stratified into `samples` equal-probability bins.
    LatinHypercube,
    /// `samples` independent draws.
    MonteCarlo,
}

/// A study file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    /// Base bench config, relative to the study file (a `run` config: `[run]`,
    /// `[vehicle]`, `[road]`, `[actuator]`, `[controller]`).
    pub base: String,
    /// Design.
    pub design: Design,
    /// Cases for Latin hypercube and Monte Carlo.
    pub samples: Option<usize>,
    /// Seed of every random draw.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Simulated horizon per case, s (default: the base config's `run.duration_s`).
    pub horizon_s: Option<f64>,
    /// Metrics to keep, by name (default: all of [`Metric::ALL`]).
    pub metrics: Option<Vec<String>>,
    /// Factors.
    #[serde(rename = "factor", default)]
    pub factors: Vec<FactorSpec>,
}

fn default_seed() -> u64 {
    1
}

pub use crate::offline::lean::{Metric, UnknownMetric, METRICS};

/// The value of the kept metric `metric` in `m` ([`Metric::of`]).
pub fn metric_of(m: &plant::RideMetrics, metric: Metric) -> f64 {
    metric.of(m)
}

/// A loaded, checked study.
#[derive(Debug, Clone)]
pub struct Study {
    file: StudyFile,
    /// The base config, parsed once; each case sets its factors on a copy.
    base_table: toml::Table,
    /// The base config loaded (its vehicle file read once for every case).
    base: BenchConfig,
    /// The integrator of every case: the base's `plant.integrator`, else `affine` for
    /// the linear tyre (a study's 10^5 cases are where the 2.5× of the step pays) and
    /// `rk4` for the unilateral one.
    integrator: IntegratorKind,
    base_dir: PathBuf,
    horizon_s: f64,
    metrics: Vec<Metric>,
    /// Levels per factor (factorial) or the LHS permutations (one per factor).
    levels: Vec<Vec<f64>>,
    /// Built on first use, not at load: a study too large to run is refused by
    /// [`Self::check_budget`] before its permutations take any memory.
    lhs_perm: std::sync::OnceLock<Vec<Vec<usize>>>,
    cases: usize,
    /// FNV-1a of the study file and the base config: shards of different studies never
    /// merge.
    pub fingerprint: u64,
    /// [`Self::run_all`] batches the cases ([`offline::batch`]); off for the scalar
    /// reference.
    batched: bool,
}

pub(crate) fn err(key: &str, msg: impl std::fmt::Display) -> StudyError {
    StudyError::Key {
        key: key.to_string(),
        msg: msg.to_string(),
    }
}

/// Sets the dotted `key` of `table` to `value`, creating tables on the way; refuses a
/// path through a value that is not a table.
fn set_key(table: &mut toml::Table, key: &str, value: f64) -> Result<(), StudyError> {
    set_key_with(table, key, |old| match old {
        // Integer keys (e.g. run.period_us) stay integers when the value is whole.
        Some(toml::Value::Integer(_)) if value.fract() == 0.0 => toml::Value::Integer(value as i64),
        _ => toml::Value::Float(value),
    })
}

/// [`set_key`] with the new value made by `value` from the old one (if any): the one
/// walk of a dotted config key, shared with the overrides of a test plan.
pub(crate) fn set_key_with(
    table: &mut toml::Table,
    key: &str,
    value: impl FnOnce(Option<&toml::Value>) -> toml::Value,
) -> Result<(), StudyError> {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().filter(|s| !s.is_empty()).ok_or_else(|| {
        err(
            key,
            "expected a dotted config key such as `vehicle.sprung_mass_kg`",
        )
    })?;
    let mut t = table;
    for p in parts {
        let entry = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry
            .as_table_mut()
            .ok_or_else(|| err(key, format!("`{p}` is a value, not a section")))?;
    }
    let v = value(t.get(last));
    t.insert(last.to_string(), v);
    Ok(())
}

fn fnv1a(bytes: &[u8], mut h: u64) -> u64 {
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// SplitMix64: a small, well-mixed generator; one independent stream per (case, factor).
fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

fn uniform01(seed: u64, a: u64, b: u64) -> f64 {
    let x = splitmix(seed ^ splitmix(a.wrapping_mul(0x2545_f491_4f6c_dd1d) ^ splitmix(b)));
    ((x >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// Inverse normal CDF (Acklam's rational approximation, |error| < 1.2e-9).
fn inverse_normal(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

impl Study {
    /// Reads and checks a study file: the design's needs, every factor's form, and that
    /// every factor key exists in the config (the base config is parsed with each
    /// factor set, so an unknown key is refused by name).
    pub fn load(path: &Path) -> Result<Self, StudyError> {
        let text = read_input_file(path, MAX_TOML_BYTES, "study file")
            .map_err(|e| StudyError::Read(e.to_string()))?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::from_toml(&text, &path.display().to_string(), &dir)
    }

    /// [`Study::load`] of a study file's `text` (named `name` in messages), its `base`
    /// resolved against `dir`: `rt-runner study -` reads it from stdin with `dir` the
    /// working directory.
    pub fn from_toml(text: &str, name: &str, dir: &Path) -> Result<Self, StudyError> {
        let file: StudyFile = toml::from_str(text).map_err(|e| StudyError::Parse {
            path: name.to_string(),
            msg: e.message().to_string(),
        })?;
        check::check_file(&file)?;
        let base_path = dir.join(&file.base);
        let base_text = read_input_file(&base_path, MAX_TOML_BYTES, "study base config")
            .map_err(|e| err("base", e))?;
        let base_dir = base_path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let base = BenchConfig::from_toml(&base_text, &base_dir)
            .map_err(|e| err("base", format!("{}: {e}", base_path.display())))?;
        // The study's lean and batched cycles run the law on the nominal actuator only.
        for (section, present) in [
            ("virtual_rig", base.virtual_rig.is_some()),
            ("stimulus", base.stimulus.is_some()),
        ] {
            if present {
                return Err(err(
                    "base",
                    format!(
                        "{}: `[{section}]` is not modelled by the study's offline cycle (the law on the nominal actuator only); remove it from the base config",
                        base_path.display()
                    ),
                ));
            }
        }
        if file.factors.is_empty() {
            return Err(err("factor", "a study needs at least one [[factor]]"));
        }
        let metrics = match &file.metrics {
            None => Metric::ALL.to_vec(),
            Some(m) => m
                .iter()
                .map(|name| name.parse())
                .collect::<Result<_, UnknownMetric>>()
                .map_err(|e| err("metrics", e))?,
        };
        let samples = check::samples(&file)?;
        let base_table: toml::Table = base_text
            .parse()
            .map_err(|e: toml::de::Error| err("base", e.message()))?;
        let mut levels = Vec::new();
        for (i, f) in file.factors.iter().enumerate() {
            let key = format!("factor[{i}] ({})", f.key);
            levels.push(factor_levels(f, file.design).map_err(|e| err(&key, e))?);
            // The key must exist: set it to its first level and parse.
            let probe = levels[i].first().copied().unwrap_or(f.mean.unwrap_or(0.0));
            let mut t = base_table.clone();
            set_key(&mut t, &f.key, probe)?;
            BenchConfig::from_table(t, &base)
                .map_err(|e| err(&key, format!("not a settable numeric config key: {e}")))?;
        }
        let cases = match file.design {
            Design::FullFactorial => check::factorial_cases(&levels)?,
            _ => samples,
        };
        let horizon_s = check::horizon(&file, &base)?;
        let fingerprint = fnv1a(
            base_text.as_bytes(),
            fnv1a(text.as_bytes(), 0xcbf2_9ce4_8422_2325),
        );
        let integrator = base.plant.integrator.unwrap_or(match base.tyre_model() {
            plant::TyreModel::Linear => IntegratorKind::Affine,
            plant::TyreModel::Unilateral => IntegratorKind::Rk4,
        });
        Ok(Self {
            horizon_s,
            file,
            base_table,
            base,
            integrator,
            base_dir,
            metrics,
            levels,
            lhs_perm: std::sync::OnceLock::new(),
            cases,
            fingerprint,
            batched: true,
        })
    }

    /// Number of cases.
    pub fn cases(&self) -> usize {
        self.cases
    }

    /// Factor keys, in order.
    pub fn factor_keys(&self) -> Vec<&str> {
        self.file.factors.iter().map(|f| f.key.as_str()).collect()
    }

    /// The factor values of case `i`.
    pub fn case_values(&self, i: usize) -> Vec<f64> {
        let seed = self.file.seed;
        let mut rest = i;
        self.file
            .factors
            .iter()
            .enumerate()
            .map(|(j, f)| {
                let u = |stratum: Option<usize>| {
                    let r = uniform01(seed, i as u64, j as u64);
                    match stratum {
                        Some(s) => (s as f64 + r) / self.cases as f64,
                        None => r,
                    }
                };
                match self.file.design {
                    Design::FullFactorial => {
                        let l = &self.levels[j];
                        let v = l[rest % l.len()];
                        rest /= l.len();
                        v
                    }
                    d => {
                        let p = u((d == Design::LatinHypercube).then(|| self.lhs_perm()[j][i]));
                        draw(f, &self.levels[j], p)
                    }
                }
            })
            .collect()
    }

    /// The Latin hypercube's permutations, one per factor (built on first use).
    fn lhs_perm(&self) -> &[Vec<usize>] {
        self.lhs_perm.get_or_init(|| {
            (0..self.file.factors.len())
                .map(|j| permutation(self.cases, self.file.seed, j as u64))
                .collect()
        })
    }

    /// The files the study reads besides the study file itself: its base config and the
    /// base's vehicle file and CSV road. No output may replace one ([`crate::output`]).
    pub fn input_files(&self) -> Vec<(String, PathBuf)> {
        let name = Path::new(&self.file.base).file_name().unwrap_or_default();
        let mut files = vec![(
            "the study's base config".to_string(),
            self.base_dir.join(name),
        )];
        files.extend(
            self.base
                .input_files()
                .into_iter()
                .map(|p| ("an input file of the study's base config".to_string(), p)),
        );
        files
    }

    /// The base config with case `i`'s values, and the study's integrator written out
    /// (so that `worst-case.toml` re-runs with `rt-runner run` on the same integrator).
    fn case_table(&self, i: usize) -> Result<toml::Table, StudyError> {
        let mut t = self.base_table.clone();
        for (f, v) in self.file.factors.iter().zip(self.case_values(i)) {
            set_key(&mut t, &f.key, v)?;
        }
        let plant = t
            .entry("plant")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let Some(p) = plant.as_table_mut() {
            p.insert(
                "integrator".into(),
                toml::Value::String(self.integrator.as_str().into()),
            );
        }
        Ok(t)
    }

    /// The integrator every case runs with.
    pub fn integrator(&self) -> IntegratorKind {
        self.integrator
    }

    /// The base config with case `i`'s values, as TOML.
    pub fn case_toml(&self, i: usize) -> Result<String, StudyError> {
        toml::to_string(&self.case_table(i)?).map_err(|e| err("base", e))
    }

    /// Case `i` as a config that runs from anywhere: [`Self::case_toml`] with
    /// `vehicle.file` made absolute (for `worst-case.toml`).
    pub fn case_toml_standalone(&self, i: usize) -> Result<String, StudyError> {
        let mut t = self.case_table(i)?;
        let dir = std::fs::canonicalize(&self.base_dir).unwrap_or_else(|_| self.base_dir.clone());
        if let Some(toml::Value::Table(v)) = t.get_mut("vehicle") {
            if let Some(toml::Value::String(f)) = v.get_mut("file") {
                if Path::new(f.as_str()).is_relative() {
                    *f = dir.join(&*f).display().to_string();
                }
            }
        }
        toml::to_string(&t).map_err(|e| err("base", e))
    }

    /// Case `i`'s resolved model (its controller as in the base config).
    pub fn case_setup(&self, i: usize) -> Result<crate::config::ModelSetup, StudyError> {
        let table = self.case_table(i)?;
        // From the table, not its text: no TOML written and parsed per case, and the
        // vehicle file is the one read at load.
        let (cfg, designs) = BenchConfig::from_table_designed(table, &self.base)?;
        Ok(cfg.model_setup_designed(cfg.road.speed_kmh, self.horizon_s, designs)?)
    }

    /// Simulated horizon of every case, s.
    pub fn horizon_s(&self) -> f64 {
        self.horizon_s
    }

    /// Runs case `i`: passive and the base config's controller, in the lean offline
    /// cycle ([`offline::lean`]: the `Bench`'s physics and metrics bit for bit, without
    /// the rig supervisor a virtual rig does not need), accumulating only the kept
    /// metrics.
    pub fn run(&self, i: usize) -> Row {
        self.run_cases(&[i], false).pop().expect("one row per case")
    }

    /// Runs `cases` (one row each, in order), the batchable ones
    /// [`offline::batch::LANES`] at a time in the batched lean cycle
    /// ([`offline::batch`]): each row has the same bytes as [`Self::run`] of its case
    /// alone, whatever the batch it ran in.
    pub fn run_batch(&self, cases: &[usize]) -> Vec<Row> {
        self.run_cases(cases, true)
    }

    /// [`Self::run_batch`] when `batched`, else [`Self::run`] case by case.
    fn run_cases(&self, cases: &[usize], batched: bool) -> Vec<Row> {
        let run = |setups: &[crate::config::ModelSetup]| {
            if batched {
                offline::batch::run_kept_cases(setups, self.horizon_s)
            } else {
                setups
                    .iter()
                    .map(|s| offline::lean::run_kept_case(s, self.horizon_s))
                    .collect()
            }
        };
        // The valid setups run; each case keeps only whether it had one, or why not.
        let mut valid: Vec<crate::config::ModelSetup> = Vec::with_capacity(cases.len());
        let setups: Vec<Result<(), StudyError>> = cases
            .iter()
            .map(|&i| self.case_setup(i).map(|s| valid.push(s)))
            .collect();
        let passive: Vec<crate::config::ModelSetup> = valid
            .iter()
            .map(|s| crate::config::ModelSetup {
                mode: ControllerMode::Passive,
                ..s.clone()
            })
            .collect();
        let mut passive = run(&passive).into_iter();
        let mut active = run(&valid).into_iter();
        cases
            .iter()
            .zip(setups)
            .map(|(&i, setup)| {
                let outcome = setup.map(|()| {
                    let p = passive.next().expect("a passive run per valid case");
                    let a = active.next().expect("an active run per valid case");
                    (p, a)
                });
                self.row(i, outcome)
            })
            .collect()
    }

    /// Case `i`'s row from its passive and active runs, or from why it is invalid.
    fn row(
        &self,
        i: usize,
        outcome: Result<(offline::batch::KeptOutcome, offline::batch::KeptOutcome), StudyError>,
    ) -> Row {
        let values = self.case_values(i);
        match outcome {
            Ok(((p, p_div), (a, a_div))) => {
                let status = if p_div.is_some() || a_div.is_some() {
                    "diverged"
                } else {
                    "ok"
                };
                let pick = |m: &offline::lean::KeptMetrics| {
                    self.metrics
                        .iter()
                        .map(|metric| m.value(*metric))
                        .collect::<Vec<_>>()
                };
                Row {
                    case: i,
                    values,
                    status: status.into(),
                    passive: pick(&p),
                    active: pick(&a),
                }
            }
            Err(e) => Row {
                case: i,
                values,
                // The CSV writer would quote a comma or a line break, but the status
                // keeps one line without commas: the bytes of earlier studies, and one
                // line per case for `grep` and `wc -l`.
                status: format!("invalid: {}", e.to_string().replace([',', '\n'], ";")),
                passive: vec![f64::NAN; self.metrics.len()],
                active: vec![f64::NAN; self.metrics.len()],
            },
        }
    }

    /// The CSV columns, in order: `case`, the factor keys, `status`, `passive_` and
    /// `active_` each metric, `improvement_pct`.
    pub fn columns(&self) -> Vec<String> {
        let mut c = vec!["case".to_string()];
        c.extend(self.factor_keys().iter().map(|k| k.to_string()));
        c.push("status".into());
        for side in ["passive", "active"] {
            c.extend(self.metrics.iter().map(|m| format!("{side}_{m}")));
        }
        c.push("improvement_pct".into());
        c
    }

    /// The CSV header line (the [`Self::columns`]; none needs quoting).
    pub fn header(&self) -> String {
        self.columns().join(",")
    }

    /// The cases of shard `k` of `n` (round robin: balanced within one case, and the
    /// same split on every machine).
    pub fn shard_cases(&self, k: usize, n: usize) -> impl Iterator<Item = usize> {
        (k..self.cases).step_by(n.max(1))
    }

    /// How many cases shard `k` of `n` has ([`Self::shard_cases`], counted without
    /// walking them).
    pub fn shard_len(&self, k: usize, n: usize) -> usize {
        let n = n.max(1);
        if k >= self.cases {
            0
        } else {
            (self.cases - k).div_ceil(n)
        }
    }

    /// [`Self::run_all`] of shard `k` of `n`, its case ids generated as they run, never
    /// gathered into a list: the rows (a few hundred bytes a case) are what is kept.
    pub fn run_shard(
        &self,
        k: usize,
        n: usize,
        threads: Option<usize>,
        progress: impl Fn() + Sync,
    ) -> Result<Vec<Row>, StudyError> {
        let n = n.max(1);
        self.run_indexed(self.shard_len(k, n), |j| k + j * n, threads, progress)
    }

    /// Runs `cases` on a rayon pool of `threads` threads (default every core); rows in
    /// case order whatever the scheduling (each row depends only on its case index).
    /// Consecutive cases go [`offline::batch::LANES`] to a task through
    /// [`Self::run_batch`], or one by one through [`Self::run`] after
    /// [`Self::set_batched`]`(false)`: the same rows either way.
    /// `progress` is called once per finished case. A stop signal skips the cases not
    /// yet started, so the rows returned are then fewer than `cases`.
    pub fn run_all(
        &self,
        cases: &[usize],
        threads: Option<usize>,
        progress: impl Fn() + Sync,
    ) -> Result<Vec<Row>, StudyError> {
        self.run_indexed(cases.len(), |j| cases[j], threads, progress)
    }

    /// [`Self::run_all`] of the `count` cases `case_of(0)`, `case_of(1)`, …: batched
    /// [`offline::batch::LANES`] consecutive positions to a task, as `run_all` chunks
    /// its list, so both give the same rows.
    fn run_indexed(
        &self,
        count: usize,
        case_of: impl Fn(usize) -> usize + Sync,
        threads: Option<usize>,
        progress: impl Fn() + Sync,
    ) -> Result<Vec<Row>, StudyError> {
        let threads = threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .max(1);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|k| format!("study-{k}"))
            .build()
            .map_err(|source| StudyError::Threads { threads, source })?;
        // One task per batch of consecutive cases: a row depends only on its case, so
        // neither the grouping nor the scheduling changes a byte.
        let lanes = if self.batched {
            offline::batch::LANES
        } else {
            1
        };
        let rows: Vec<Vec<Row>> = pool.install(|| {
            (0..count.div_ceil(lanes))
                .into_par_iter()
                .map(|c| {
                    if crate::process::stop_requested() {
                        return Vec::new();
                    }
                    let chunk: Vec<usize> = (c * lanes..((c + 1) * lanes).min(count))
                        .map(&case_of)
                        .collect();
                    let rows = self.run_cases(&chunk, self.batched);
                    for _ in &rows {
                        progress();
                    }
                    rows
                })
                .collect()
        });
        Ok(rows.into_iter().flatten().collect())
    }

    /// Whether [`Self::run_all`] runs batchable cases in the batched lean cycle (the
    /// default) or every case in the scalar one (`study --scalar`: the reference, and
    /// its timing). The rows are the same bytes.
    pub fn set_batched(&mut self, on: bool) {
        self.batched = on;
    }

    /// Which cycle [`Self::run_all`] runs the cases in, for the user: batched, or one
    /// case at a time and why (`--scalar`, or what keeps the first valid case out of
    /// the batch class; numeric factors cannot change the class, which the law, the
    /// integrator and the tyre set).
    pub fn cycle_summary(&self) -> String {
        if !self.batched {
            return "one case at a time (--scalar)".into();
        }
        let first_valid = (0..self.cases().min(64)).find_map(|i| self.case_setup(i).ok());
        match first_valid
            .as_ref()
            .map(offline::batch::BatchClass::scalar_reason)
        {
            Some(None) => format!(
                "batched, {} cases per vector register",
                offline::batch::LANES
            ),
            Some(Some(why)) => format!("one case at a time: {why}"),
            None => "no valid case among the first 64".into(),
        }
    }

    /// The metrics kept, in column order.
    pub fn metrics(&self) -> &[Metric] {
        &self.metrics
    }
}

/// A value of factor `f` at probability `p` ∈ (0, 1).
fn draw(f: &FactorSpec, levels: &[f64], p: f64) -> f64 {
    if let (Some(m), Some(s)) = (f.mean, f.sd) {
        return m + s * inverse_normal(p);
    }
    match (&f.values, f.range) {
        (Some(v), _) => v[((p * v.len() as f64) as usize).min(v.len() - 1)],
        (_, Some([lo, hi])) => lo + (hi - lo) * p,
        _ => levels.first().copied().unwrap_or(f64::NAN),
    }
}

/// A seeded Fisher–Yates permutation of 0..n.
fn permutation(n: usize, seed: u64, stream: u64) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let r = uniform01(seed ^ 0x5eed, stream, i as u64);
        let j = ((r * (i + 1) as f64) as usize).min(i);
        p.swap(i, j);
    }
    p
}

/// The study's summary: main effects, the share of cases where active beats passive,
/// and the worst case.
pub fn summary(study: &Study, rows: &[Row]) -> (String, serde_json::Value, Option<usize>) {
    let ok: Vec<&Row> = rows.iter().filter(|r| r.status == "ok").collect();
    let failed = rows.len() - ok.len();
    let beats = ok.iter().filter(|r| r.active[0] < r.passive[0]).count();
    let worst = ok
        .iter()
        .min_by(|a, b| a.improvement_pct().total_cmp(&b.improvement_pct()))
        .map(|r| r.case);
    let idx = |metric: Metric| study.metrics.iter().position(|m| *m == metric);
    let effect_metrics: Vec<(&str, usize)> = [Metric::RmsAcc, Metric::RmsPitch, Metric::PeakForce]
        .into_iter()
        .filter_map(|m| idx(m).map(|i| (m.name(), i)))
        .collect();
    let mut text = String::new();
    let _ = writeln!(
        text,
        "study: {} cases ({} ok, {} failed or diverged); active beats passive (RMS body acceleration) in {} of {} ({:.1}%)",
        rows.len(),
        ok.len(),
        failed,
        beats,
        ok.len(),
        100.0 * beats as f64 / ok.len().max(1) as f64
    );
    let mut effects = serde_json::Map::new();
    let _ = writeln!(
        text,
        "main effects (active run; range of the mean over the factor's levels or quartiles):"
    );
    for (j, key) in study.factor_keys().iter().enumerate() {
        // Bins: the distinct levels (factorial), else quartiles of the drawn values.
        let mut bins: BTreeMap<usize, Vec<&Row>> = BTreeMap::new();
        let mut sorted: Vec<f64> = ok.iter().map(|r| r.values[j]).collect();
        sorted.sort_by(f64::total_cmp);
        sorted.dedup();
        for r in &ok {
            let v = r.values[j];
            let b = if sorted.len() <= 8 {
                sorted.iter().position(|&x| x == v).unwrap_or(0)
            } else {
                let rank = sorted.partition_point(|&x| x < v);
                rank * 4 / sorted.len()
            };
            bins.entry(b).or_default().push(r);
        }
        let mut per = serde_json::Map::new();
        let mut line = format!("  {key:<32}");
        for (name, mi) in &effect_metrics {
            let means: Vec<f64> = bins
                .values()
                .map(|rs| rs.iter().map(|r| r.active[*mi]).sum::<f64>() / rs.len() as f64)
                .collect();
            let (lo, hi) = means
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &m| {
                    (a.min(m), b.max(m))
                });
            let effect = if means.is_empty() { f64::NAN } else { hi - lo };
            let _ = write!(line, " {name} {effect:.4}");
            per.insert((*name).to_string(), serde_json::json!(effect));
        }
        let _ = writeln!(text, "{line}");
        effects.insert((*key).to_string(), serde_json::Value::Object(per));
    }
    if let Some(w) = worst {
        let r = &rows[rows.iter().position(|r| r.case == w).unwrap_or(0)];
        let vals: Vec<String> = study
            .factor_keys()
            .iter()
            .zip(&r.values)
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        let _ = writeln!(
            text,
            "worst case: #{w} ({}), improvement {:.1}% (written to worst-case.toml)",
            vals.join(", "),
            r.improvement_pct()
        );
    }
    let json = serde_json::json!({
        "cases": rows.len(),
        "ok": ok.len(),
        "failed": failed,
        "active_beats_passive": beats,
        "active_beats_passive_share": beats as f64 / ok.len().max(1) as f64,
        "main_effects": effects,
        "worst_case": worst,
        "fingerprint": format!("{:016x}", study.fingerprint),
    });
    (text, json, worst)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn study(design: &str, extra: &str) -> Result<Study, StudyError> {
        // One directory per call: the tests run in parallel and share designs.
        static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!(
            "halfcar-study-unit-{}-{design}-{n}",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let base = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../bench-configs/pothole-40kmh.toml"
        );
        let text = format!("base = \"{base}\"\ndesign = \"{design}\"\nhorizon_s = 0.5\n{extra}\n");
        let p = dir.join("s.toml");
        std::fs::write(&p, text).unwrap();
        Study::load(&p)
    }

    #[test]
    fn an_unknown_factor_key_is_refused_by_name() {
        let e = study(
            "full_factorial",
            "[[factor]]\nkey = \"vehicle.sprung_mass\"\nvalues = [700, 800]\n",
        )
        .unwrap_err();
        assert!(
            matches!(&e, StudyError::Key { key, .. } if key.contains("vehicle.sprung_mass")),
            "{e}"
        );
        assert!(e.to_string().contains("unknown field"), "{e}");
        let e = study(
            "monte_carlo",
            "[[factor]]\nkey = \"vehicle.sprung_mass_kg\"\nrange = [700, 800]\n",
        )
        .unwrap_err();
        assert!(
            matches!(&e, StudyError::Key { key, .. } if key == "samples"),
            "{e}"
        );
    }

    #[test]
    fn designs_cover_their_space_deterministically() {
        let s = study(
            "full_factorial",
            "[[factor]]\nkey = \"vehicle.sprung_mass_kg\"\nvalues = [700, 800]\n[[factor]]\nkey = \"road.speed_kmh\"\nrange = [20, 60]\nsteps = 3\n",
        )
        .unwrap();
        assert_eq!(s.cases(), 6);
        let all: Vec<Vec<f64>> = (0..6).map(|i| s.case_values(i)).collect();
        for m in [700.0, 800.0] {
            for v in [20.0, 40.0, 60.0] {
                assert_eq!(all.iter().filter(|c| **c == vec![m, v]).count(), 1);
            }
        }
        let s = study(
            "latin_hypercube",
            "samples = 10\n[[factor]]\nkey = \"vehicle.sprung_mass_kg\"\nrange = [700, 800]\n",
        )
        .unwrap();
        // One draw in each tenth of the range.
        let mut bins: Vec<usize> = (0..10)
            .map(|i| ((s.case_values(i)[0] - 700.0) / 10.0) as usize)
            .collect();
        bins.sort();
        assert_eq!(bins, (0..10).collect::<Vec<_>>());
        let s = study(
            "monte_carlo",
            "samples = 4000\nseed = 7\n[[factor]]\nkey = \"vehicle.sprung_mass_kg\"\ndistribution = \"normal\"\nmean = 740\nsd = 20\n",
        )
        .unwrap();
        let v: Vec<f64> = (0..4000).map(|i| s.case_values(i)[0]).collect();
        let mean = v.iter().sum::<f64>() / 4000.0;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 3999.0).sqrt();
        assert!(
            (mean - 740.0).abs() < 1.5 && (sd / 20.0 - 1.0).abs() < 0.05,
            "{mean} {sd}"
        );
        // Case i's value does not depend on anything but the file and i.
        assert_eq!(s.case_values(1234), s.case_values(1234));
    }

    #[test]
    fn metrics_parse_by_name_and_refuse_an_unknown_one() {
        for m in Metric::ALL {
            assert_eq!(m.name().parse::<Metric>(), Ok(m));
        }
        assert_eq!(METRICS.len(), Metric::ALL.len());
        let e = "rms_acc".parse::<Metric>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown metric `rms_acc`; expected any of [\"rms_acc_mps2\", \"rms_pitch_rad\", \"peak_acc_mps2\", \"peak_force_n\", \"wk_rms_mps2\", \"rms_tyre_force_n\", \"peak_wheel_hop_m\"]"
        );
        let e = study(
            "full_factorial",
            "metrics = [\"rms_acc_mps2\", \"rms_acc\"]\n[[factor]]\nkey = \"vehicle.sprung_mass_kg\"\nvalues = [700, 800]\n",
        )
        .unwrap_err();
        assert!(
            matches!(&e, StudyError::Key { key, .. } if key == "metrics"),
            "{e}"
        );
        assert!(
            e.to_string()
                .starts_with("`metrics`: unknown metric `rms_acc`"),
            "{e}"
        );
    }

    #[test]
    fn shards_partition_the_cases() {
        let s = study(
            "monte_carlo",
            "samples = 103\n[[factor]]\nkey = \"vehicle.sprung_mass_kg\"\nrange = [700, 800]\n",
        )
        .unwrap();
        let mut all: Vec<usize> = (0..4).flat_map(|k| s.shard_cases(k, 4)).collect();
        let sizes: Vec<usize> = (0..4).map(|k| s.shard_cases(k, 4).count()).collect();
        all.sort();
        assert_eq!(all, (0..103).collect::<Vec<_>>());
        assert!(sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1);
    }
}
