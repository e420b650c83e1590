//! The serde types of every `[section]` of a bench config. Unknown keys are errors.

use controller::{ActuatorLimits, ControllerMode, ErrorSignal, PidGains, TripAction};
use plant::{Iso8608Class, VehicleParams};
use serde::Deserialize;

use super::ConfigError;

/// Where the controller and the actuators run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    /// Inside the runner process.
    #[default]
    InProcess,
    /// Over SocketCAN: the rig (`actuators`) or a controller ECU (`controller`).
    Can,
    /// Over iceoryx2 shared memory.
    Shm,
}

/// How the plant is integrated (`plant.integrator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum IntegratorKind {
    /// Fixed-step RK4 on the equations of motion (`plant::HalfCarPlant::step`): works
    /// with either tyre model, and locates the unilateral tyre's contact events.
    Rk4,
    /// The same RK4 step as a precomputed affine map (`plant::AffineStep`): within 1e-12
    /// of `rk4`, about 2.5× faster per step; the linear tyre only, since the map is
    /// exact only for a time-invariant linear plant.
    Affine,
}

impl IntegratorKind {
    /// The name in config.
    pub fn as_str(self) -> &'static str {
        match self {
            IntegratorKind::Rk4 => "rk4",
            IntegratorKind::Affine => "affine",
        }
    }
}

/// `[plant]`: how the plant is simulated.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantSection {
    /// `"rk4"` or `"affine"`; unset: `rk4`, except in `rt-runner study`, which uses
    /// `affine` for a linear tyre (see docs: the default keeps every real-time and
    /// reproduction result on the reference integrator).
    pub integrator: Option<IntegratorKind>,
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
    /// Tyre model: `"linear"` (the paper's, the default) or `"unilateral"` (the wheel
    /// leaves the road when the total tyre force would go negative).
    pub tyre: Option<plant::TyreModel>,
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
    /// True when no vehicle value is given inline.
    pub(crate) fn is_empty(&self) -> bool {
        macro_rules! none {
            ($($f:ident),*) => { true $( && self.$f.is_none() )* };
        }
        vehicle_fields!(none)
    }

    /// Overlays `self`'s inline values on `base`.
    pub(crate) fn overlay(&self, base: &VehicleSpec) -> VehicleSpec {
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
    pub(crate) fn to_params(&self) -> Result<VehicleParams, ConfigError> {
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

impl ProfileSpec {
    /// The times at which each tyre reaches the road's feature (the pothole, bump or step;
    /// a sweep's start and end; a rough section's start), as (label, time s) with the rear
    /// tyre `rear_delay_s` (τ = wheelbase / v) after the front. A flat or CSV road has none.
    pub fn events(&self, rear_delay_s: f64) -> Vec<(String, f64)> {
        let both = |what: &str, t: f64| {
            vec![
                (format!("front {what} t = {t:.3} s"), t),
                (
                    format!("rear {what} t = {:.3} s", t + rear_delay_s),
                    t + rear_delay_s,
                ),
            ]
        };
        match *self {
            ProfileSpec::Pothole { start_s, .. } => both("pothole", start_s),
            ProfileSpec::Bump { start_s, .. } => both("bump", start_s),
            ProfileSpec::Step { start_s, .. } => both("step", start_s),
            ProfileSpec::SineSweep {
                start_s,
                duration_s,
                ..
            } => vec![
                (format!("sweep start t = {start_s:.3} s"), start_s),
                (
                    format!("sweep end t = {:.3} s", start_s + duration_s),
                    start_s + duration_s,
                ),
            ],
            ProfileSpec::Iso8608 {
                start_s: Some(t), ..
            } if t > 0.0 => vec![(format!("rough road from t = {t:.3} s"), t)],
            _ => Vec::new(),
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
    /// The control law: `skyhook_pid` (default, the paper's) or `lqr`.
    pub law: ControlLawKind,
    /// LQR weights (`[controller.lqr]`), used with `law = "lqr"`.
    pub lqr: LqrSection,
    /// `[controller.observer]`: with `kind = "kalman"` the LQR feeds back a steady-state
    /// Kalman estimate from the car's sensors (LQG) instead of the true state.
    pub observer: ObserverSection,
}

/// `[controller.observer]` ([`plant::ObserverSpec`]): `kind` (`none` or `kalman`), the
/// sensor noise stds, the road process noise of the design and the noise seed.
pub type ObserverSection = plant::ObserverSpec;

/// `controller.law`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlLawKind {
    /// Two skyhook-PID loops on `error_signal` with the PID gains (the paper's law).
    #[default]
    SkyhookPid,
    /// Full-state LQR u = −K x, K designed offline from `[controller.lqr]`.
    Lqr,
}

impl ControlLawKind {
    /// The name as in config.
    pub fn name(self) -> &'static str {
        match self {
            ControlLawKind::SkyhookPid => "skyhook_pid",
            ControlLawKind::Lqr => "lqr",
        }
    }
}

/// `[controller.lqr]`: the weights of the LQR cost per sample ([`plant::LqrWeights`]:
/// each multiplies the square of its quantity in SI units; `force` the square of each
/// actuator force in kN). Unknown keys are errors; missing ones take the defaults.
pub type LqrSection = plant::LqrWeights;

impl Default for ControllerSection {
    fn default() -> Self {
        let g = PidGains::PAPER;
        Self {
            law: ControlLawKind::SkyhookPid,
            lqr: LqrSection::default(),
            observer: ObserverSection::default(),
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
    /// SCHED_DEADLINE: the default where the kernel grants it (falls back to FIFO, then
    /// OTHER, saying why).
    #[default]
    Deadline,
    /// SCHED_FIFO.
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
    /// SCHED_DEADLINE runtime, µs (default: see [`SchedulingSection::runtime_us_for`]).
    pub runtime_us: Option<u64>,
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
    /// Largest fraction of overrun cycles in a block of 1000 before the timing counts as
    /// collapsed (`rt::guard`).
    pub max_overrun_ratio: f64,
    /// How far plant time may fall behind the wall clock before the timing counts as
    /// collapsed, ms (under `overrun = "skip"` every skipped cycle adds a period).
    pub max_time_slip_ms: f64,
    /// What a collapsed timing does.
    pub on_timing_fault: TimingFaultAction,
}

/// `scheduling.on_timing_fault`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimingFaultAction {
    /// Go to the safe state (reason `timing_collapse`, exit 1).
    #[default]
    Stop,
    /// Only record it in the summary (`timing_guard.fault`).
    Report,
}

impl SchedulingSection {
    /// Default SCHED_DEADLINE runtime without `runtime_us`: 20% of the period, at most
    /// 200 µs (the measured cycle is a few µs; 200 µs is what the 1 kHz loop has always
    /// asked for), at least 10 µs (the kernel's minimum is about 1 µs).
    pub const DEFAULT_RUNTIME_CAP_US: u64 = 200;

    /// The SCHED_DEADLINE runtime for a loop of `period_us`: `runtime_us`, or the default
    /// of [`DEFAULT_RUNTIME_CAP_US`](Self::DEFAULT_RUNTIME_CAP_US).
    pub fn runtime_us_for(&self, period_us: u64) -> u64 {
        self.runtime_us.unwrap_or_else(|| {
            (period_us / 5)
                .clamp(10, Self::DEFAULT_RUNTIME_CAP_US)
                .min(period_us)
        })
    }
}

impl Default for SchedulingSection {
    fn default() -> Self {
        Self {
            policy: PolicyName::Deadline,
            priority: 80,
            runtime_us: None,
            deadline_us: None,
            cpu: None,
            lock_memory: true,
            require_rt: false,
            wake: WakeName::AbsoluteSleep,
            overrun: OverrunName::Skip,
            abort_after: 10,
            max_overrun_ratio: 0.5,
            max_time_slip_ms: 1000.0,
            on_timing_fault: TimingFaultAction::Stop,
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
    /// Chunk flush interval, ms, 1 to 1000 (default 100): a SIGKILL loses at most this
    /// much of the log, plus a few ms (see `log::mcap`).
    pub flush_interval_ms: u64,
    /// Chunk compression: `zstd` (default, smallest files), `lz4`, or `none` (least logger
    /// CPU: the only one that keeps 100× the 1 kHz rate on a loaded 2-core machine).
    pub compression: CompressionName,
    /// What a failed log write (a full disk) does to the run.
    pub on_error: LogErrorAction,
    /// Replace an existing log file (`run --overwrite` sets it). Default false: an existing
    /// file is refused.
    pub overwrite: bool,
}

/// `log.on_error`: what a failed MCAP write does to a running run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogErrorAction {
    /// Go to the safe state (reason `log_failed`, exit 1): no run without its record.
    #[default]
    Stop,
    /// Run on without a log; the report and the exit code (1) still say it failed.
    Continue,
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
            flush_interval_ms: 100,
            compression: CompressionName::Zstd,
            on_error: LogErrorAction::Stop,
            overwrite: false,
        }
    }
}

/// Who arms the rig.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ArmName {
    /// Virtual rigs (vcan, in process, shm) arm themselves; a real interface needs `--arm`.
    #[default]
    Auto,
    /// Every run needs `--arm`, virtual or not.
    Operator,
}

/// `[safety]`: the supervisor, the rig lifecycle and the interlocks. Every detector is a
/// limit, a persistence and an action (`indicate`, `hold`, `ramp`, `disable`), as on an
/// MTS FlexTest; see docs/safety.md.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySection {
    /// Cycles of lost or invalid feedback tolerated before the safe state.
    pub feedback_timeout_cycles: u32,
    /// Cycles a remote controller may miss (last command held) before the safe state.
    pub controller_timeout_cycles: u32,
    /// Who arms the rig.
    pub arm: ArmName,
    /// How long the bench waits for a ready rig (heartbeat Running, pressure High, valid
    /// feedback), ms.
    pub connect_timeout_ms: u64,
    /// Consecutive ready cycles before the rig counts as ready.
    pub ready_cycles: u32,
    /// Largest measured force at enable, N: the first Force command equals it.
    pub enable_force_tolerance_n: f64,
    /// Slew of the enable ramp from the measured force to the controller's request, N/s
    /// (default: a tenth of `actuator.max_slew_n_per_s`).
    pub enable_slew_n_per_s: Option<f64>,
    /// Rig heartbeat age that trips the run, ms.
    pub rig_heartbeat_timeout_ms: u64,
    /// Watchdog (heartbeat lost or stuck) action.
    pub rig_heartbeat_action: TripAction,
    /// Piston stroke limit |x|, m (the rig's `overtravel` bit trips too).
    pub stroke_limit_m: f64,
    /// Stroke persistence, ms.
    pub stroke_ms: f64,
    /// Stroke action.
    pub stroke_action: TripAction,
    /// Simulated suspension travel to the bump stop |deflection|, m.
    pub suspension_travel_m: f64,
    /// Suspension travel persistence, ms.
    pub suspension_travel_ms: f64,
    /// Suspension travel action (default `indicate`: the model is out of its range,
    /// the rig is not unsafe).
    pub suspension_travel_action: TripAction,
    /// Following-error band |measured − expected|, N ("expected" is the command through
    /// the nominal actuator model).
    pub following_error_n: f64,
    /// Following-error persistence, ms.
    pub following_error_ms: f64,
    /// Following-error action.
    pub following_error_action: TripAction,
    /// Measured-force limit above `actuator.max_force_n`, N.
    pub force_margin_n: f64,
    /// Measured-force persistence, ms.
    pub force_limit_ms: f64,
    /// Measured-force action.
    pub force_limit_action: TripAction,
    /// Persistence of hydraulic pressure below High while force is commanded, ms.
    pub pressure_ms: f64,
    /// Pressure action.
    pub pressure_action: TripAction,
    /// Persistence of a rig that is not in force control while we command it, ms.
    /// Default 0: a rig that left force control (its own e-stop, a drop-out) has already
    /// stopped following us, so there is nothing to wait for.
    pub rig_state_ms: f64,
    /// Rig-state action. Default `disable`: a ramp in Force to a rig that dropped out
    /// would re-enable it if it came back mid-ramp.
    pub rig_state_action: TripAction,
    /// E-stop action (latched for the rest of the run whatever it is).
    pub estop_action: TripAction,
}

impl Default for SafetySection {
    fn default() -> Self {
        Self {
            feedback_timeout_cycles: 10,
            controller_timeout_cycles: 5,
            arm: ArmName::Auto,
            connect_timeout_ms: 2000,
            ready_cycles: 20,
            enable_force_tolerance_n: 1500.0,
            enable_slew_n_per_s: None,
            rig_heartbeat_timeout_ms: 500,
            rig_heartbeat_action: TripAction::Ramp,
            stroke_limit_m: 0.08,
            stroke_ms: 2.0,
            stroke_action: TripAction::Ramp,
            suspension_travel_m: 0.12,
            suspension_travel_ms: 0.0,
            suspension_travel_action: TripAction::Indicate,
            following_error_n: 1000.0,
            following_error_ms: 20.0,
            following_error_action: TripAction::Ramp,
            force_margin_n: 500.0,
            force_limit_ms: 5.0,
            force_limit_action: TripAction::Ramp,
            pressure_ms: 10.0,
            pressure_action: TripAction::Ramp,
            rig_state_ms: 0.0,
            rig_state_action: TripAction::Disable,
            estop_action: TripAction::Disable,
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

/// `[tune]`: the parameter search of `rt-runner tune` (over the `[matrix]` speeds).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TuneSection {
    /// Nelder–Mead starts: the first from the config's parameters, the others seeded
    /// perturbations of the best so far.
    pub starts: u32,
    /// Nelder–Mead iterations per start.
    pub iterations: u32,
    /// Seed of the restart perturbations (the search is deterministic for a seed).
    pub seed: u64,
    /// Initial simplex step, decades (log10).
    pub step: f64,
    /// Restart perturbation, ± decades.
    pub restart_spread: f64,
    /// Weight of the worst speed's RMS reduction in the score (the average has weight 1).
    pub worst_weight: f64,
    /// RMS reduction every speed must reach (penalised below), fraction.
    pub min_rms_reduction: f64,
    /// Pitch reduction every speed must reach (penalised below), fraction.
    pub min_pitch_reduction: f64,
    /// Largest dynamic tyre-force RMS increase over passive (penalised above), fraction.
    pub max_tyre_force_increase: f64,
    /// What the score's worst and average reductions are of (the `min_rms_reduction`
    /// floor stays on the plain RMS).
    pub objective: TuneObjective,
}

/// `tune.objective`: the ride quantity whose reduction against passive the search
/// maximises.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TuneObjective {
    /// RMS body (CG) acceleration.
    #[default]
    Rms,
    /// ISO 2631-1 Wk-weighted RMS body acceleration.
    WkRms,
    /// Vibration dose value of the Wk-weighted body acceleration.
    Vdv,
}

impl TuneObjective {
    /// The name as in config.
    pub fn name(self) -> &'static str {
        match self {
            TuneObjective::Rms => "rms",
            TuneObjective::WkRms => "wk_rms",
            TuneObjective::Vdv => "vdv",
        }
    }
}

impl Default for TuneSection {
    fn default() -> Self {
        Self {
            starts: 3,
            iterations: 150,
            seed: 1,
            step: 1.0,
            restart_spread: 1.0,
            worst_weight: 1.0,
            min_rms_reduction: 0.0,
            min_pitch_reduction: 0.5,
            max_tyre_force_increase: 0.5,
            objective: TuneObjective::Rms,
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
    /// Interface (vcan0 in tests, can0 on a rig): the default of both buses.
    pub iface: String,
    /// Base CAN id of the frame map.
    pub base_id: u16,
    /// Interface of the rig bus (`actuators = "can"`); default `iface`.
    pub rig_iface: Option<String>,
    /// Interface of the controller ECU's bus (`controller = "can"`); default `iface`.
    pub controller_iface: Option<String>,
    /// Base CAN id of the frames on the controller bus; default `base_id`.
    pub controller_base_id: Option<u16>,
}

impl Default for CanSection {
    fn default() -> Self {
        Self {
            iface: "vcan0".into(),
            base_id: 0x100,
            rig_iface: None,
            controller_iface: None,
            controller_base_id: None,
        }
    }
}

impl CanSection {
    /// The rig's interface (`rig_iface`, else `iface`).
    pub fn rig_iface(&self) -> &str {
        self.rig_iface.as_deref().unwrap_or(&self.iface)
    }

    /// The controller ECU's interface (`controller_iface`, else `iface`).
    pub fn controller_iface(&self) -> &str {
        self.controller_iface.as_deref().unwrap_or(&self.iface)
    }

    /// The base id on the controller bus (`controller_base_id`, else `base_id`).
    pub fn controller_base_id(&self) -> u16 {
        self.controller_base_id.unwrap_or(self.base_id)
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

/// The paper's Camry as an inline spec (used when no vehicle is configured at all).
pub fn camry_spec() -> VehicleSpec {
    let p = VehicleParams::CAMRY_2009;
    macro_rules! spec {
        ($($f:ident),*) => { VehicleSpec { file: None, name: Some("2009 Toyota Camry (paper Table 4)".into()), description: None, tyre: None, $( $f: Some(p.$f), )* } };
    }
    vehicle_fields!(spec)
}
