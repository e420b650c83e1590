//! TOML bench configuration: parsing (unknown keys are errors), resolution of referenced
//! files, and validation with errors that name the key and the allowed range.

use std::fmt;
use std::path::{Path, PathBuf};

use controller::{ActuatorLimits, ControllerMode, ErrorSignal, PidGains};
use plant::{
    Haversine, Iso8608Class, Iso8608Spec, RoadInput, RoadProfile, SineSweep, TabulatedRoad,
    VehicleParams,
};
use serde::Deserialize;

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

    fn in_file(mut self, file: &Path) -> Self {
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
#[derive(Debug, Clone, Default, Deserialize)]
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
    /// SocketCAN transport.
    #[serde(default)]
    pub can: CanSection,
    /// iceoryx2 shared-memory transport.
    #[serde(default)]
    pub shm: ShmSection,
    /// Directory of the config file, for resolving relative paths (not a TOML key).
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The config file's text, attached to logs (not a TOML key).
    #[serde(skip)]
    pub source_text: String,
}

/// Where the controller and the actuators run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    /// Inside the runner process.
    #[default]
    InProcess,
    /// Over SocketCAN (actuators only).
    Can,
    /// Over iceoryx2 shared memory.
    Shm,
}

/// `[run]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Run length, s.
    pub duration_s: f64,
    /// Loop period and plant step, µs.
    pub period_us: u64,
    /// Where the controller runs.
    pub controller: Placement,
    /// Where the actuators (rig) are.
    pub actuators: Placement,
    /// Bench id: namespaces shared-memory services so two benches never cross.
    pub bench_id: String,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            duration_s: 10.0,
            period_us: 1000,
            controller: Placement::InProcess,
            actuators: Placement::InProcess,
            bench_id: "bench0".into(),
        }
    }
}

/// `[vehicle]`: a file reference and/or inline values (inline values override the file).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct VehicleSpec {
    /// Vehicle file, relative to the config file's directory.
    pub file: Option<String>,
    /// Display name.
    pub name: Option<String>,
    /// Free text.
    pub description: Option<String>,
    pub sprung_mass_kg: Option<f64>,
    pub pitch_inertia_kgm2: Option<f64>,
    pub front_unsprung_mass_kg: Option<f64>,
    pub rear_unsprung_mass_kg: Option<f64>,
    pub cg_to_front_axle_m: Option<f64>,
    pub cg_to_rear_axle_m: Option<f64>,
    pub front_spring_n_per_m: Option<f64>,
    pub rear_spring_n_per_m: Option<f64>,
    pub front_tyre_n_per_m: Option<f64>,
    pub rear_tyre_n_per_m: Option<f64>,
    pub front_damper_ns_per_m: Option<f64>,
    pub rear_damper_ns_per_m: Option<f64>,
    pub wheelbase_m: Option<f64>,
}

macro_rules! vehicle_fields {
    ($m:ident) => {
        $m!(
            sprung_mass_kg,
            pitch_inertia_kgm2,
            front_unsprung_mass_kg,
            rear_unsprung_mass_kg,
            cg_to_front_axle_m,
            cg_to_rear_axle_m,
            front_spring_n_per_m,
            rear_spring_n_per_m,
            front_tyre_n_per_m,
            rear_tyre_n_per_m,
            front_damper_ns_per_m,
            rear_damper_ns_per_m,
            wheelbase_m
        )
    };
}

impl VehicleSpec {
    /// Overlays `self`'s inline values on `base`.
    fn overlay(&self, base: &VehicleSpec) -> VehicleSpec {
        let mut out = base.clone();
        macro_rules! take {
            ($($f:ident),*) => { $( if self.$f.is_some() { out.$f = self.$f; } )* };
        }
        vehicle_fields!(take);
        if self.name.is_some() {
            out.name = self.name.clone();
        }
        out
    }

    /// All values present → params; otherwise names the first missing key.
    fn to_params(&self) -> Result<VehicleParams, ConfigError> {
        macro_rules! build {
            ($($f:ident),*) => {
                VehicleParams { $( $f: self.$f.ok_or_else(|| ConfigError::new(
                    concat!("vehicle.", stringify!($f)),
                    "missing: give every vehicle parameter inline or reference a vehicle file with `file = \"vehicles/camry-2009.toml\"`",
                ))?, )* }
            };
        }
        let p = vehicle_fields!(build);
        p.validate().map_err(|e| {
            ConfigError::new(
                format!("vehicle.{}", e.field),
                format!("= {}: expected {}", e.value, e.expected),
            )
        })?;
        Ok(p)
    }
}

/// `[road]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoadSection {
    /// Forward speed, km/h.
    pub speed_kmh: f64,
    /// The profile.
    pub profile: ProfileSpec,
}

impl Default for RoadSection {
    fn default() -> Self {
        Self {
            speed_kmh: 40.0,
            profile: ProfileSpec::default(),
        }
    }
}

/// `[road.profile]`, selected by `kind`.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ProfileSpec {
    /// Flat road.
    Flat,
    /// Haversine pothole (eq. 11).
    Pothole {
        /// Time at which the front tyre reaches the pothole, s.
        start_s: f64,
        /// Depth, m.
        depth_m: f64,
        /// Width along the road, m.
        width_m: f64,
    },
    /// Haversine bump.
    Bump {
        /// Time at which the front tyre reaches the bump, s.
        start_s: f64,
        /// Height, m.
        height_m: f64,
        /// Length along the road, m.
        width_m: f64,
    },
    /// Step (kerb).
    Step {
        /// Time at which the front tyre reaches the step, s.
        start_s: f64,
        /// Step height, m (negative: step down).
        height_m: f64,
    },
    /// Sine sweep, specified in the time domain at the configured speed.
    SineSweep {
        /// Start time, s.
        start_s: f64,
        /// Sweep duration, s.
        duration_s: f64,
        /// Amplitude, m.
        amplitude_m: f64,
        /// Start frequency, Hz.
        start_hz: f64,
        /// End frequency, Hz.
        end_hz: f64,
    },
    /// ISO 8608 random road.
    Iso8608 {
        /// Class A–H.
        class: Iso8608Class,
        /// Seed (same seed → same road).
        seed: u64,
        /// Sample spacing, m (default 0.05).
        #[serde(default)]
        spacing_m: Option<f64>,
        /// Time at which the rough section starts, s (default 0).
        #[serde(default)]
        start_s: Option<f64>,
    },
    /// CSV `distance_m,height_m`, relative to the config's directory.
    Csv {
        /// The CSV file.
        file: String,
    },
}

impl Default for ProfileSpec {
    /// The paper's pothole: 100 mm deep, 300 mm wide, reached at t = 2.1 s.
    fn default() -> Self {
        ProfileSpec::Pothole {
            start_s: PAPER_POTHOLE_START_S,
            depth_m: 0.1,
            width_m: 0.3,
        }
    }
}

/// Time at which the front tyre reaches the pothole in the default cases, s. The paper
/// does not state t0; its Section IV-A puts the front-impact acceleration peak at
/// t ≈ 2.12 s at 20 km/h, which a pothole entered at 2.1 s reproduces (the peak falls
/// mid-traverse). It only shifts the response in time within the 10 s window.
pub const PAPER_POTHOLE_START_S: f64 = 2.1;

/// `[controller]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSection {
    /// `active` or `passive`.
    pub mode: ControllerMode,
    /// `relative` (eqs. 15–16, default) or `absolute`.
    pub error_signal: ErrorSignal,
    /// Kp, N/(m/s).
    pub kp: f64,
    /// Ki, N/m.
    pub ki: f64,
    /// Kd, N·s²/m.
    pub kd: f64,
    /// Derivative filter N, rad/s.
    pub derivative_filter_n: f64,
    /// Anti-windup back-calculation Kb, 1/s.
    pub anti_windup_kb: f64,
}

impl Default for ControllerSection {
    fn default() -> Self {
        let g = PidGains::PAPER;
        Self {
            mode: ControllerMode::Active,
            error_signal: ErrorSignal::Relative,
            kp: g.kp,
            ki: g.ki,
            kd: g.kd,
            derivative_filter_n: g.derivative_filter_n,
            anti_windup_kb: g.anti_windup_kb,
        }
    }
}

impl ControllerSection {
    /// The PID gains.
    pub fn gains(&self) -> PidGains {
        PidGains {
            kp: self.kp,
            ki: self.ki,
            kd: self.kd,
            derivative_filter_n: self.derivative_filter_n,
            anti_windup_kb: self.anti_windup_kb,
        }
    }
}

/// `[actuator]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorSection {
    /// Force limit, N (saturation and command envelope).
    pub max_force_n: f64,
    /// Slew limit, N/s (actuator and command envelope).
    pub max_slew_n_per_s: f64,
    /// Bandwidth, Hz.
    pub bandwidth_hz: f64,
}

impl Default for ActuatorSection {
    fn default() -> Self {
        let l = ActuatorLimits::PAPER;
        Self {
            max_force_n: l.max_force_n,
            max_slew_n_per_s: l.max_slew_n_per_s,
            bandwidth_hz: l.bandwidth_hz,
        }
    }
}

impl ActuatorSection {
    /// As actuator limits.
    pub fn limits(&self) -> ActuatorLimits {
        ActuatorLimits {
            max_force_n: self.max_force_n,
            max_slew_n_per_s: self.max_slew_n_per_s,
            bandwidth_hz: self.bandwidth_hz,
        }
    }
}

/// Scheduling policy name in config and on the CLI.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PolicyName {
    /// SCHED_DEADLINE.
    Deadline,
    /// SCHED_FIFO.
    #[default]
    Fifo,
    /// SCHED_OTHER.
    Other,
}

/// How the loop waits for the next cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WakeName {
    /// clock_nanosleep(TIMER_ABSTIME) on an absolute grid.
    #[default]
    AbsoluteSleep,
    /// sched_yield at the end of each SCHED_DEADLINE job.
    DeadlineYield,
}

/// What to do on overruns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OverrunName {
    /// Stay on the grid and count missed cycles.
    #[default]
    Skip,
    /// Stop (safe state) after `abort_after` consecutive overruns.
    Abort,
}

/// `[scheduling]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SchedulingSection {
    /// Policy to request.
    pub policy: PolicyName,
    /// SCHED_FIFO priority 1–99.
    pub priority: i32,
    /// SCHED_DEADLINE runtime, µs.
    pub runtime_us: u64,
    /// SCHED_DEADLINE relative deadline, µs (default: the period).
    pub deadline_us: Option<u64>,
    /// CPU to pin the loop thread to.
    pub cpu: Option<usize>,
    /// mlockall and pre-fault.
    pub lock_memory: bool,
    /// Fail instead of running without a real-time policy.
    pub require_rt: bool,
    /// Wake-up method.
    pub wake: WakeName,
    /// Overrun policy.
    pub overrun: OverrunName,
    /// Consecutive overruns before `abort` stops the run.
    pub abort_after: u32,
}

impl Default for SchedulingSection {
    fn default() -> Self {
        Self {
            policy: PolicyName::Fifo,
            priority: 80,
            runtime_us: 200,
            deadline_us: None,
            cpu: None,
            lock_memory: true,
            require_rt: false,
            wake: WakeName::AbsoluteSleep,
            overrun: OverrunName::Skip,
            abort_after: 10,
        }
    }
}

/// `[log]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogSection {
    /// Write an MCAP file.
    pub enabled: bool,
    /// MCAP path, relative to the working directory.
    pub path: String,
    /// Logger channel capacity, records.
    pub channel_capacity: usize,
    /// Chunk flush interval, ms (≤ 1000 so a SIGKILL loses at most ~1 s).
    pub flush_interval_ms: u64,
    /// Chunk compression: `zstd` (default, smallest files), `lz4`, or `none` (least logger
    /// CPU: the only one that keeps 100× the 1 kHz rate on a loaded 2-core machine).
    pub compression: CompressionName,
}

/// MCAP chunk compression in config.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CompressionName {
    /// zstd level 1.
    #[default]
    Zstd,
    /// LZ4.
    Lz4,
    /// Uncompressed chunks.
    None,
}

impl Default for LogSection {
    fn default() -> Self {
        Self {
            enabled: true,
            path: "out/run.mcap".into(),
            channel_capacity: 16384,
            flush_interval_ms: 500,
            compression: CompressionName::Zstd,
        }
    }
}

/// `[safety]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySection {
    /// Cycles of lost or invalid feedback tolerated before the safe state.
    pub feedback_timeout_cycles: u32,
    /// Cycles a remote controller may miss (last command held) before the safe state.
    pub controller_timeout_cycles: u32,
}

impl Default for SafetySection {
    fn default() -> Self {
        Self {
            feedback_timeout_cycles: 10,
            controller_timeout_cycles: 5,
        }
    }
}

/// `[matrix]`: the paper's Table 6 test matrix.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatrixSection {
    /// Speeds, km/h.
    pub speeds_kmh: Vec<f64>,
    /// Error signals for the active cases.
    pub error_signals: Vec<ErrorSignal>,
    /// Horizon, s.
    pub horizon_s: f64,
}

impl Default for MatrixSection {
    fn default() -> Self {
        Self {
            speeds_kmh: vec![20.0, 40.0, 60.0],
            error_signals: vec![ErrorSignal::Relative, ErrorSignal::Absolute],
            horizon_s: 10.0,
        }
    }
}

/// `[sweep]`: the paper's Table 9 sensitivity study.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SweepSection {
    /// Speed, km/h.
    pub speed_kmh: f64,
    /// Horizon, s.
    pub horizon_s: f64,
    /// Sprung mass perturbation, fraction (0.10 = ±10%).
    pub mass_fraction: f64,
    /// Spring stiffness perturbation, fraction.
    pub stiffness_fraction: f64,
    /// Damping perturbation, fraction.
    pub damping_fraction: f64,
    /// Minimum RMS improvement over passive for PASS, fraction.
    pub min_rms_improvement: f64,
    /// Error signals to study.
    pub error_signals: Vec<ErrorSignal>,
}

impl Default for SweepSection {
    fn default() -> Self {
        Self {
            speed_kmh: 40.0,
            horizon_s: 10.0,
            mass_fraction: 0.10,
            stiffness_fraction: 0.10,
            damping_fraction: 0.25,
            min_rms_improvement: 0.05,
            error_signals: vec![ErrorSignal::Relative, ErrorSignal::Absolute],
        }
    }
}

/// `[can]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CanSection {
    /// Interface (vcan0 in tests, can0 on a rig).
    pub iface: String,
    /// Base CAN id of the frame map.
    pub base_id: u16,
}

impl Default for CanSection {
    fn default() -> Self {
        Self {
            iface: "vcan0".into(),
            base_id: 0x100,
        }
    }
}

/// `[shm]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShmSection {
    /// Budget for the controller's answer within a cycle, µs.
    pub answer_budget_us: u64,
    /// How long `read_feedback` waits for the shm rig's answer to the previous command,
    /// µs (the rig had a whole period, so it is normally there already).
    pub feedback_budget_us: u64,
    /// How long the runner waits for its peers to answer the hello, and a peer for the
    /// runner's first hello, ms.
    pub connect_timeout_ms: u64,
    /// Silence after which a peer process checks whether the runner is still alive, ms.
    pub peer_timeout_ms: u64,
    /// How long before the expected sample the controller starts spinning, µs.
    pub spin_lead_us: u64,
}

impl Default for ShmSection {
    fn default() -> Self {
        Self {
            answer_budget_us: 400,
            feedback_budget_us: 200,
            connect_timeout_ms: 30_000,
            peer_timeout_ms: 50,
            spin_lead_us: 300,
        }
    }
}

/// Everything needed to build the plant, road, controller and actuators, resolved.
#[derive(Debug, Clone)]
pub struct ModelSetup {
    /// Vehicle parameters.
    pub vehicle: VehicleParams,
    /// Vehicle display name.
    pub vehicle_name: String,
    /// Road as the tyres see it.
    pub road: RoadInput,
    /// Controller mode.
    pub mode: ControllerMode,
    /// Error signal.
    pub error_signal: ErrorSignal,
    /// PID gains.
    pub gains: PidGains,
    /// Actuator limits.
    pub actuator: ActuatorLimits,
    /// Loop period, s.
    pub dt_s: f64,
}

fn finite_in(key: &str, v: f64, lo: f64, hi: f64, what: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(key, format!("= {v}: expected {what}")))
    }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            format!("= {v}: expected a finite number > 0"),
        ))
    }
}

impl BenchConfig {
    /// Reads, parses, resolves and validates a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            ConfigError::new("", format!("cannot read config file: {e}")).in_file(path)
        })?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::from_toml(&text, &base).map_err(|e| e.in_file(path))
    }

    /// Parses TOML text; relative paths resolve against `base_dir`.
    pub fn from_toml(text: &str, base_dir: &Path) -> Result<Self, ConfigError> {
        let mut cfg: BenchConfig = toml::from_str(text).map_err(|e| toml_error(&e))?;
        cfg.base_dir = base_dir.to_path_buf();
        cfg.source_text = text.to_string();
        cfg.validate()?;
        Ok(cfg)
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

    /// Resolves the vehicle (reading its file if referenced).
    pub fn vehicle(&self) -> Result<(VehicleParams, String), ConfigError> {
        let spec = match &self.vehicle.file {
            Some(f) => {
                let path = self.base_dir.join(f);
                let text = std::fs::read_to_string(&path).map_err(|e| {
                    ConfigError::new(
                        "vehicle.file",
                        format!("cannot read vehicle file {}: {e}", path.display()),
                    )
                })?;
                let file: VehicleSpec =
                    toml::from_str(&text).map_err(|e| toml_error(&e).in_file(&path))?;
                if file.file.is_some() {
                    return Err(ConfigError::new(
                        "file",
                        "a vehicle file cannot reference another vehicle file",
                    )
                    .in_file(&path));
                }
                self.vehicle.overlay(&file)
            }
            None if self.vehicle_is_empty() => camry_spec(),
            None => self.vehicle.clone(),
        };
        let params = spec.to_params()?;
        Ok((
            params,
            spec.name
                .clone()
                .unwrap_or_else(|| "unnamed vehicle".into()),
        ))
    }

    fn vehicle_is_empty(&self) -> bool {
        let v = &self.vehicle;
        macro_rules! none {
            ($($f:ident),*) => { true $( && v.$f.is_none() )* };
        }
        vehicle_fields!(none)
    }

    /// Builds the road for `speed_kmh` and `wheelbase_m`, generating or loading data.
    pub fn road_for(
        &self,
        speed_kmh: f64,
        wheelbase_m: f64,
        horizon_s: f64,
    ) -> Result<RoadInput, ConfigError> {
        let v = speed_kmh / 3.6;
        let profile = match &self.road.profile {
            ProfileSpec::Flat => RoadProfile::Flat,
            ProfileSpec::Pothole {
                start_s,
                depth_m,
                width_m,
            } => RoadProfile::Pothole(Haversine {
                start_m: start_s * v,
                depth_m: *depth_m,
                width_m: *width_m,
            }),
            ProfileSpec::Bump {
                start_s,
                height_m,
                width_m,
            } => RoadProfile::Bump(Haversine {
                start_m: start_s * v,
                depth_m: *height_m,
                width_m: *width_m,
            }),
            ProfileSpec::Step { start_s, height_m } => RoadProfile::Step {
                start_m: start_s * v,
                height_m: *height_m,
            },
            ProfileSpec::SineSweep {
                start_s,
                duration_s,
                amplitude_m,
                start_hz,
                end_hz,
            } => RoadProfile::SineSweep(SineSweep {
                start_m: start_s * v,
                length_m: duration_s * v,
                amplitude_m: *amplitude_m,
                start_cycles_per_m: start_hz / v,
                end_cycles_per_m: end_hz / v,
            }),
            ProfileSpec::Iso8608 {
                class,
                seed,
                spacing_m,
                start_s,
            } => RoadProfile::Tabulated(
                Iso8608Spec {
                    class: *class,
                    seed: *seed,
                    length_m: v * horizon_s + wheelbase_m + 1.0,
                    spacing_m: spacing_m.unwrap_or(0.05),
                    start_m: start_s.unwrap_or(0.0) * v,
                }
                .generate()
                .map_err(|e| ConfigError::new("road.profile", e.to_string()))?,
            ),
            ProfileSpec::Csv { file } => {
                let path = self.base_dir.join(file);
                let text = std::fs::read_to_string(&path).map_err(|e| {
                    ConfigError::new(
                        "road.profile.file",
                        format!("cannot read {}: {e}", path.display()),
                    )
                })?;
                RoadProfile::Tabulated(TabulatedRoad::from_csv(&text).map_err(|e| {
                    ConfigError::new("road.profile.file", format!("{}: {e}", path.display()))
                })?)
            }
        };
        RoadInput::new(profile, v, wheelbase_m)
            .map_err(|e| ConfigError::new("road.speed_kmh", e.to_string()))
    }

    /// Resolves everything for a run at the configured speed.
    pub fn model_setup(&self) -> Result<ModelSetup, ConfigError> {
        self.model_setup_at(self.road.speed_kmh, self.run.duration_s)
    }

    /// Resolves everything for a run at `speed_kmh` over `horizon_s`.
    pub fn model_setup_at(
        &self,
        speed_kmh: f64,
        horizon_s: f64,
    ) -> Result<ModelSetup, ConfigError> {
        let (vehicle, vehicle_name) = self.vehicle()?;
        let road = self.road_for(speed_kmh, vehicle.wheelbase_m, horizon_s)?;
        Ok(ModelSetup {
            vehicle,
            vehicle_name,
            road,
            mode: self.controller.mode,
            error_signal: self.controller.error_signal,
            gains: self.controller.gains(),
            actuator: self.actuator.limits(),
            dt_s: self.dt_s(),
        })
    }

    /// Checks every value; the first problem is returned, naming its key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.run;
        finite_in(
            "run.duration_s",
            r.duration_s,
            1e-3,
            1e7,
            "a duration in seconds, 0.001 to 1e7",
        )?;
        if !(1..=1_000_000).contains(&r.period_us) {
            return Err(ConfigError::new(
                "run.period_us",
                format!("= {}: expected 1 to 1000000 µs", r.period_us),
            ));
        }
        if r.bench_id.is_empty()
            || !r
                .bench_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(ConfigError::new(
                "run.bench_id",
                format!(
                    "= {:?}: expected a non-empty name of letters, digits, '-' and '_'",
                    r.bench_id
                ),
            ));
        }
        if r.controller == Placement::Can {
            return Err(ConfigError::new("run.controller", "= \"can\": the controller runs \"in-process\" or over \"shm\"; CAN carries the actuators"));
        }
        positive("road.speed_kmh", self.road.speed_kmh)?;
        finite_in(
            "road.speed_kmh",
            self.road.speed_kmh,
            0.0,
            400.0,
            "a speed in km/h, > 0 and at most 400",
        )?;
        self.validate_profile()?;

        let (vehicle, _) = self.vehicle()?;
        let c = &self.controller;
        c.gains().validate(self.dt_s()).map_err(|e| {
            ConfigError::new(
                format!("controller.{}", e.field),
                format!("= {}: expected {}", e.value, e.expected),
            )
        })?;
        self.actuator.limits().validate().map_err(|e| {
            ConfigError::new(
                format!("actuator.{}", e.field),
                format!("= {}: expected {}", e.value, e.expected),
            )
        })?;
        let _ = vehicle;

        let s = &self.scheduling;
        if !(1..=99).contains(&s.priority) {
            return Err(ConfigError::new(
                "scheduling.priority",
                format!("= {}: expected 1 to 99 (SCHED_FIFO)", s.priority),
            ));
        }
        if s.policy == PolicyName::Deadline {
            let period = r.period_us;
            let deadline = s.deadline_us.unwrap_or(period);
            if s.runtime_us == 0 || s.runtime_us > deadline || deadline > period {
                return Err(ConfigError::new(
                    "scheduling.runtime_us",
                    format!(
                        "= {}: SCHED_DEADLINE needs 0 < runtime_us <= deadline_us ({deadline}) <= period ({period} µs)",
                        s.runtime_us
                    ),
                ));
            }
        }
        if let Some(cpu) = s.cpu {
            let n = std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1);
            if cpu >= n {
                return Err(ConfigError::new(
                    "scheduling.cpu",
                    format!("= {cpu}: expected a CPU index below {n}"),
                ));
            }
        }
        if s.overrun == OverrunName::Abort && s.abort_after == 0 {
            return Err(ConfigError::new(
                "scheduling.abort_after",
                "= 0: expected at least 1 consecutive overrun",
            ));
        }
        if self.log.enabled {
            if self.log.path.is_empty() {
                return Err(ConfigError::new(
                    "log.path",
                    "is empty: expected a file path for the MCAP log",
                ));
            }
            if !(1..=1000).contains(&self.log.flush_interval_ms) {
                return Err(ConfigError::new(
                    "log.flush_interval_ms",
                    format!("= {}: expected 1 to 1000 ms", self.log.flush_interval_ms),
                ));
            }
            if self.log.channel_capacity < 16 {
                return Err(ConfigError::new(
                    "log.channel_capacity",
                    format!(
                        "= {}: expected at least 16 records",
                        self.log.channel_capacity
                    ),
                ));
            }
        }
        if self.safety.feedback_timeout_cycles == 0 {
            return Err(ConfigError::new(
                "safety.feedback_timeout_cycles",
                "= 0: expected at least 1 cycle",
            ));
        }
        if self.safety.controller_timeout_cycles == 0 {
            return Err(ConfigError::new(
                "safety.controller_timeout_cycles",
                "= 0: expected at least 1 cycle",
            ));
        }
        let m = &self.matrix;
        if m.speeds_kmh.is_empty() {
            return Err(ConfigError::new(
                "matrix.speeds_kmh",
                "is empty: expected at least one speed",
            ));
        }
        for (i, v) in m.speeds_kmh.iter().enumerate() {
            finite_in(
                &format!("matrix.speeds_kmh[{i}]"),
                *v,
                1e-3,
                400.0,
                "a speed in km/h, > 0 and at most 400",
            )?;
        }
        finite_in(
            "matrix.horizon_s",
            m.horizon_s,
            1e-3,
            1e5,
            "a horizon in seconds, 0.001 to 1e5",
        )?;
        let sw = &self.sweep;
        finite_in(
            "sweep.speed_kmh",
            sw.speed_kmh,
            1e-3,
            400.0,
            "a speed in km/h, > 0 and at most 400",
        )?;
        finite_in(
            "sweep.horizon_s",
            sw.horizon_s,
            1e-3,
            1e5,
            "a horizon in seconds, 0.001 to 1e5",
        )?;
        for (key, v) in [
            ("sweep.mass_fraction", sw.mass_fraction),
            ("sweep.stiffness_fraction", sw.stiffness_fraction),
            ("sweep.damping_fraction", sw.damping_fraction),
        ] {
            finite_in(key, v, 0.0, 0.9, "a fraction from 0 to 0.9")?;
        }
        finite_in(
            "sweep.min_rms_improvement",
            sw.min_rms_improvement,
            -1.0,
            1.0,
            "a fraction from -1 to 1",
        )?;
        if self.can.iface.is_empty() || self.can.iface.len() > 15 {
            return Err(ConfigError::new(
                "can.iface",
                format!(
                    "= {:?}: expected an interface name of 1 to 15 characters",
                    self.can.iface
                ),
            ));
        }
        if can_protocol::CanIdMap::new(self.can.base_id).is_err() {
            return Err(ConfigError::new(
                "can.base_id",
                format!(
                    "= {:#x}: expected at most {:#x} so every frame id fits in 11 bits",
                    self.can.base_id,
                    can_protocol::CanIdMap::MAX_BASE_ID
                ),
            ));
        }
        if self.shm.answer_budget_us == 0 || self.shm.answer_budget_us >= r.period_us {
            return Err(ConfigError::new(
                "shm.answer_budget_us",
                format!(
                    "= {}: expected 1 to less than the period ({} µs)",
                    self.shm.answer_budget_us, r.period_us
                ),
            ));
        }
        if self.shm.feedback_budget_us == 0 || self.shm.feedback_budget_us >= r.period_us {
            return Err(ConfigError::new(
                "shm.feedback_budget_us",
                format!(
                    "= {}: expected 1 to less than the period ({} µs)",
                    self.shm.feedback_budget_us, r.period_us
                ),
            ));
        }
        if !(1..=3_600_000).contains(&self.shm.connect_timeout_ms) {
            return Err(ConfigError::new(
                "shm.connect_timeout_ms",
                format!(
                    "= {}: expected 1 to 3600000 ms",
                    self.shm.connect_timeout_ms
                ),
            ));
        }
        // Below a few periods a normal ramp-down would look like a dead runner.
        let min_peer_timeout_ms = (r.period_us * 5).div_ceil(1000).max(5);
        if !(min_peer_timeout_ms..=60_000).contains(&self.shm.peer_timeout_ms) {
            return Err(ConfigError::new(
                "shm.peer_timeout_ms",
                format!(
                    "= {}: expected {min_peer_timeout_ms} to 60000 ms (at least 5 periods)",
                    self.shm.peer_timeout_ms
                ),
            ));
        }
        if self.shm.spin_lead_us >= r.period_us {
            return Err(ConfigError::new(
                "shm.spin_lead_us",
                format!(
                    "= {}: expected 0 to less than the period ({} µs)",
                    self.shm.spin_lead_us, r.period_us
                ),
            ));
        }
        Ok(())
    }

    fn validate_profile(&self) -> Result<(), ConfigError> {
        let key = |k: &str| format!("road.profile.{k}");
        match &self.road.profile {
            ProfileSpec::Flat | ProfileSpec::Csv { .. } => {}
            ProfileSpec::Pothole {
                start_s,
                depth_m,
                width_m,
            } => {
                finite_in(
                    &key("start_s"),
                    *start_s,
                    0.0,
                    1e7,
                    "a time in seconds >= 0",
                )?;
                finite_in(
                    &key("depth_m"),
                    *depth_m,
                    1e-6,
                    1.0,
                    "a depth in metres, > 0 and at most 1",
                )?;
                finite_in(
                    &key("width_m"),
                    *width_m,
                    1e-3,
                    100.0,
                    "a width in metres, 0.001 to 100",
                )?;
            }
            ProfileSpec::Bump {
                start_s,
                height_m,
                width_m,
            } => {
                finite_in(
                    &key("start_s"),
                    *start_s,
                    0.0,
                    1e7,
                    "a time in seconds >= 0",
                )?;
                finite_in(
                    &key("height_m"),
                    *height_m,
                    1e-6,
                    1.0,
                    "a height in metres, > 0 and at most 1",
                )?;
                finite_in(
                    &key("width_m"),
                    *width_m,
                    1e-3,
                    100.0,
                    "a width in metres, 0.001 to 100",
                )?;
            }
            ProfileSpec::Step { start_s, height_m } => {
                finite_in(
                    &key("start_s"),
                    *start_s,
                    0.0,
                    1e7,
                    "a time in seconds >= 0",
                )?;
                finite_in(
                    &key("height_m"),
                    *height_m,
                    -1.0,
                    1.0,
                    "a height in metres from -1 to 1",
                )?;
            }
            ProfileSpec::SineSweep {
                start_s,
                duration_s,
                amplitude_m,
                start_hz,
                end_hz,
            } => {
                finite_in(
                    &key("start_s"),
                    *start_s,
                    0.0,
                    1e7,
                    "a time in seconds >= 0",
                )?;
                positive(&key("duration_s"), *duration_s)?;
                finite_in(
                    &key("amplitude_m"),
                    *amplitude_m,
                    0.0,
                    1.0,
                    "an amplitude in metres from 0 to 1",
                )?;
                let nyquist = 0.5 / self.dt_s();
                finite_in(
                    &key("start_hz"),
                    *start_hz,
                    0.0,
                    nyquist,
                    &format!("a frequency from 0 to the Nyquist frequency {nyquist} Hz"),
                )?;
                finite_in(
                    &key("end_hz"),
                    *end_hz,
                    0.0,
                    nyquist,
                    &format!("a frequency from 0 to the Nyquist frequency {nyquist} Hz"),
                )?;
            }
            ProfileSpec::Iso8608 {
                spacing_m, start_s, ..
            } => {
                if let Some(s) = spacing_m {
                    finite_in(
                        &key("spacing_m"),
                        *s,
                        1e-3,
                        10.0,
                        "a spacing in metres, 0.001 to 10",
                    )?;
                }
                if let Some(s) = start_s {
                    finite_in(&key("start_s"), *s, 0.0, 1e7, "a time in seconds >= 0")?;
                }
            }
        }
        Ok(())
    }
}

fn toml_error(e: &toml::de::Error) -> ConfigError {
    // toml's message already names the key ("unknown field `kpp`, expected one of …")
    // and the span; keep it whole but on one line for logs.
    ConfigError::new("", e.to_string().trim().replace('\n', " | "))
}

/// The paper's Camry as an inline spec (used when no vehicle is configured at all).
pub fn camry_spec() -> VehicleSpec {
    let p = VehicleParams::CAMRY_2009;
    macro_rules! spec {
        ($($f:ident),*) => { VehicleSpec { file: None, name: Some("2009 Toyota Camry (paper Table 4)".into()), description: None, $( $f: Some(p.$f), )* } };
    }
    vehicle_fields!(spec)
}
