//! TOML bench configuration: parsing (unknown keys are errors), resolution of referenced
//! files, and validation with errors that name the key and the allowed range.
//!
//! | file | what |
//! | --- | --- |
//! | `mod.rs` | [`BenchConfig`], [`ConfigError`], loading |
//! | `sections.rs` (+ `sections/{runtime,offline,links}.rs`) | the serde types of every `[section]` |
//! | `resolve.rs` | the file I/O: the vehicle file, CSV roads, the resolved [`ModelSetup`] |
//! | `validate.rs` | every range check, without file I/O |

mod resolve;
mod sections;
mod validate;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

pub(crate) use resolve::Designs;
pub use resolve::{read_input_bytes, read_input_file, InputFileError, ModelSetup};
pub use sections::*;
pub use validate::shown;

/// Largest TOML input accepted (a config or a vehicle file), bytes: 4 MiB. The commented
/// reference config is 4 KiB; anything near the limit is not a hand-written config (a log,
/// a disk image, a device).
pub const MAX_TOML_BYTES: u64 = 4 << 20;

/// Largest CSV road accepted, bytes: 256 MiB, about 10 million `distance,height` rows
/// (a 1 cm grid over 100 km), which the road table holds in memory.
pub const MAX_CSV_BYTES: u64 = 256 << 20;

/// The sections `rt-runner run` requires in its config file: what to run and for how long,
/// the vehicle, the road and the actuator limits (which are also the command safety
/// envelope). Without them a run would silently use the built-in car and limits.
pub const RUN_SECTIONS: &[&str] = &["run", "vehicle", "road", "actuator"];

/// The sections `rt-runner matrix` requires: the vehicle and the matrix itself.
pub const MATRIX_SECTIONS: &[&str] = &["vehicle", "matrix"];

/// The sections `rt-runner sweep` requires: the vehicle and the study.
pub const SWEEP_SECTIONS: &[&str] = &["vehicle", "sweep"];

/// The sections `rt-runner tune` requires: the vehicle, the speeds and the search.
pub const TUNE_SECTIONS: &[&str] = &["vehicle", "matrix", "tune"];

/// A configuration error: which key, and what was wrong with it. Exit code 2.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// File the error is in (if any).
    pub file: Option<PathBuf>,
    /// Dotted key path, e.g. `controller.kp` (empty for syntax errors).
    pub key: String,
    /// What was expected / what went wrong.
    pub message: String,
}

impl ConfigError {
    /// An error about `key`.
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            file: None,
            key: key.into(),
            message: message.into(),
        }
    }

    pub(crate) fn in_file(mut self, file: &Path) -> Self {
        self.file.get_or_insert_with(|| file.to_path_buf());
        self
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("config error")?;
        if let Some(file) = &self.file {
            write!(f, " in {}", file.display())?;
        }
        if self.key.is_empty() {
            return write!(f, ": {}", self.message);
        }
        // "`key` = value: expected …" reads as one sentence; other messages follow a colon.
        let sep = if self.message.starts_with("= ") || self.message.starts_with("is ") {
            " "
        } else {
            ": "
        };
        write!(f, ": `{}`{sep}{}", self.key, self.message)
    }
}

impl std::error::Error for ConfigError {}

/// The whole bench configuration file. Every section is optional and defaults to the
/// paper's 40 km/h pothole case, in process, real time at 1 kHz.
#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BenchConfig {
    /// Free-form description shown in reports.
    #[serde(default)]
    pub description: Option<String>,
    /// Run length, period, topology.
    #[serde(default)]
    pub run: RunSection,
    /// Vehicle (inline, or `file = "vehicles/….toml"`).
    #[serde(default)]
    pub vehicle: VehicleSpec,
    /// Road and speed.
    #[serde(default)]
    pub road: RoadSection,
    /// Plant integration (`integrator`).
    #[serde(default)]
    pub plant: PlantSection,
    /// Controller mode, error signal and gains.
    #[serde(default)]
    pub controller: ControllerSection,
    /// Actuator limits (also the command envelope).
    #[serde(default)]
    pub actuator: ActuatorSection,
    /// Real-time scheduling.
    #[serde(default)]
    pub scheduling: SchedulingSection,
    /// MCAP logging.
    #[serde(default)]
    pub log: LogSection,
    /// Fault handling.
    #[serde(default)]
    pub safety: SafetySection,
    /// Offline test matrix (`rt-runner matrix`).
    #[serde(default)]
    pub matrix: MatrixSection,
    /// Sensitivity study (`rt-runner sweep`).
    #[serde(default)]
    pub sweep: SweepSection,
    /// Parameter search (`rt-runner tune`).
    #[serde(default)]
    pub tune: TuneSection,
    /// SocketCAN transport.
    #[serde(default)]
    pub can: CanSection,
    /// iceoryx2 shared-memory transport.
    #[serde(default)]
    pub shm: ShmSection,
    /// The in-process actuators' true dynamics, when they differ from `[actuator]`.
    #[serde(default)]
    pub virtual_rig: Option<VirtualRigSection>,
    /// A force stimulus `run` plays instead of the control law (docs/stimulus.md).
    #[serde(default)]
    pub stimulus: Option<StimulusSection>,
    /// Directory of the config file, for resolving relative paths (not a TOML key).
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The config file's text, attached to logs (not a TOML key).
    #[serde(skip)]
    pub source_text: String,
    /// The referenced vehicle file, read at load time so that validation needs no I/O
    /// (not a TOML key).
    #[serde(skip)]
    pub vehicle_file: Option<VehicleSpec>,
    /// The drive file of `[stimulus] kind = "drive"`, read and resampled at load (not a
    /// TOML key).
    #[serde(skip)]
    pub stimulus_drive: Option<DriveTable>,
    /// The `[actuator.model]` of `actuator.model_file`, read at load (not a TOML key).
    #[serde(skip)]
    pub actuator_model_file: Option<ActuatorModelSpec>,
    /// The config file this was loaded from (`None` for stdin or built-in configs; not a
    /// TOML key). One of [`BenchConfig::input_files`].
    #[serde(skip)]
    pub source_path: Option<PathBuf>,
    /// The top-level sections (and keys) the TOML text had, in file order (not a TOML
    /// key); see [`BenchConfig::require_sections`].
    #[serde(skip)]
    pub sections: Vec<String>,
}

impl BenchConfig {
    /// Reads, parses, resolves and validates a config file. The file must be a regular
    /// file of at most [`MAX_TOML_BYTES`] (a FIFO, a device such as `/dev/zero` or a
    /// directory is refused; commands read stdin only when given `-`).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = read_input_file(path, MAX_TOML_BYTES, "config file")
            .map_err(|e| ConfigError::new("", e.to_string()).in_file(path))?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let mut cfg = Self::from_toml(&text, &base).map_err(|e| e.in_file(path))?;
        cfg.source_path = Some(path.to_path_buf());
        Ok(cfg)
    }

    /// Parses TOML text; relative paths resolve against `base_dir`.
    pub fn from_toml(text: &str, base_dir: &Path) -> Result<Self, ConfigError> {
        let mut cfg: BenchConfig = toml::from_str(text).map_err(|e| toml_error(&e))?;
        // Parsed twice: the typed pass gives the errors with spans, this one the keys.
        cfg.sections = text
            .parse::<toml::Table>()
            .map(|t| t.keys().cloned().collect())
            .unwrap_or_default();
        cfg.base_dir = base_dir.to_path_buf();
        cfg.source_text = text.to_string();
        cfg.vehicle_file = cfg.read_vehicle_file()?;
        cfg.stimulus_drive = cfg.read_drive_file()?;
        cfg.actuator_model_file = cfg.read_actuator_model_file()?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// A config from a TOML table already parsed, with `base`'s directory: what a study
    /// does per case (the base config's table with the case's factors set), without
    /// writing the table out and parsing it again. The vehicle file is read again only
    /// when the table names another one than `base`. Unknown keys and every range are
    /// checked exactly as by [`Self::from_toml`]; `source_text` stays empty.
    pub fn from_table(table: toml::Table, base: &BenchConfig) -> Result<Self, ConfigError> {
        Self::from_table_designed(table, base).map(|(cfg, _)| cfg)
    }

    /// [`Self::from_table`], keeping the offline designs its validation computed, for
    /// [`Self::model_setup_designed`].
    pub(crate) fn from_table_designed(
        table: toml::Table,
        base: &BenchConfig,
    ) -> Result<(Self, Designs), ConfigError> {
        let sections = table.keys().cloned().collect();
        let mut cfg: BenchConfig = table.try_into().map_err(|e| toml_error(&e))?;
        cfg.sections = sections;
        cfg.base_dir = base.base_dir.clone();
        cfg.vehicle_file = if cfg.vehicle.file == base.vehicle.file {
            base.vehicle_file.clone()
        } else {
            cfg.read_vehicle_file()?
        };
        cfg.stimulus_drive = cfg.read_drive_file()?;
        cfg.actuator_model_file = if cfg.actuator.model_file == base.actuator.model_file {
            base.actuator_model_file
        } else {
            cfg.read_actuator_model_file()?
        };
        let designs = cfg.validate_designing()?;
        Ok((cfg, designs))
    }

    /// Refuses a config that lacks any of `needed` (e.g. [`RUN_SECTIONS`]), naming every
    /// missing section: an empty file or one without `[vehicle]` must not start `command`
    /// on the built-in defaults.
    pub fn require_sections(&self, command: &str, needed: &[&str]) -> Result<(), ConfigError> {
        let missing: Vec<String> = needed
            .iter()
            .filter(|s| !self.sections.iter().any(|have| have == *s))
            .map(|s| format!("[{s}]"))
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        let all: Vec<String> = needed.iter().map(|s| format!("[{s}]")).collect();
        let e = ConfigError::new(
            "",
            format!(
                "missing {}: `rt-runner {command}` needs {} in its config (it never falls back to the built-in car or limits); `rt-runner example` prints a complete commented config",
                missing.join(", "),
                all.join(", ")
            ),
        );
        Err(match &self.source_path {
            Some(p) => e.in_file(p),
            None => e,
        })
    }

    /// The files this run reads: the config file, the vehicle file and a CSV road, as
    /// given (relative to the working directory). A log must never overwrite one of them.
    pub fn input_files(&self) -> Vec<PathBuf> {
        let mut out: Vec<PathBuf> = self.source_path.iter().cloned().collect();
        if let Some(f) = &self.vehicle.file {
            out.push(self.base_dir.join(f));
        }
        if let ProfileSpec::Csv { file } = &self.road.profile {
            out.push(self.base_dir.join(file));
        }
        if let Some(StimulusSection::Drive { file, .. }) = &self.stimulus {
            out.push(self.base_dir.join(file));
        }
        if let Some(file) = &self.actuator.model_file {
            out.push(self.base_dir.join(file));
        }
        out
    }

    /// The default configuration (paper, 40 km/h pothole, active).
    pub fn paper_default() -> Self {
        Self {
            vehicle: camry_spec(),
            ..Default::default()
        }
    }

    /// Loop period, s.
    pub fn dt_s(&self) -> f64 {
        self.run.period_us as f64 * 1e-6
    }
}

pub(crate) fn toml_error(e: &toml::de::Error) -> ConfigError {
    // toml's message already names the key ("unknown field `kpp`, expected one of …")
    // and the span; keep it whole but on one line for logs.
    ConfigError::new("", e.to_string().trim().replace('\n', " | "))
}
