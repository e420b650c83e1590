//! The serde types of every `[section]` of a bench config. Unknown keys are errors.

use controller::{ActuatorLimits, ControllerMode, ErrorSignal, PidGains};
use plant::{Iso8608Class, VehicleParams};
use serde::Deserialize;

use super::ConfigError;

/// Where the controller and the actuators run.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize, schemars::JsonSchema,
)]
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
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize, schemars::JsonSchema,
)]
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
#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PlantSection {
    /// `"rk4"` or `"affine"`; unset: `rk4`, except in `rt-runner study`, which uses
    /// `affine` for a linear tyre (see docs: the default keeps every real-time and
    /// reproduction result on the reference integrator).
    pub integrator: Option<IntegratorKind>,
}

/// `[run]`.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ProfileSpec {
    /// Flat road. (A struct variant, so that an unknown key beside `kind = "flat"` is
    /// refused like everywhere else: serde ignores extra keys of a unit variant.)
    Flat {},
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
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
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
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize, schemars::JsonSchema,
)]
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
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorSection {
    /// Force limit, N (saturation and command envelope).
    pub max_force_n: f64,
    /// Slew limit, N/s (actuator and command envelope).
    pub max_slew_n_per_s: f64,
    /// Bandwidth, Hz (the nominal model: a first-order lag, unit gain, no extra delay).
    pub bandwidth_hz: f64,
    /// The actuator as identified (`rt-runner identify`) or typed in, in place of the
    /// nominal model for the design, the following-error monitor, the margins and the
    /// simulations (the limits above still apply).
    pub model: Option<ActuatorModelSpec>,
    /// A file holding `[actuator.model]` (what `rt-runner identify` writes), relative to
    /// this config; instead of an inline `model`.
    pub model_file: Option<String>,
}

impl Default for ActuatorSection {
    fn default() -> Self {
        let l = ActuatorLimits::PAPER;
        Self {
            max_force_n: l.max_force_n,
            max_slew_n_per_s: l.max_slew_n_per_s,
            bandwidth_hz: l.bandwidth_hz,
            model: None,
            model_file: None,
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

// The sections of the real-time side, the offline commands and the links, one file each
// (split to keep each file short); re-exported so that `config::X` names every section.
mod actuator_model;
mod links;
mod offline;
mod runtime;
mod stimulus;
mod virtual_rig;

pub use actuator_model::*;
pub use links::*;
pub use offline::*;
pub use runtime::*;
pub use stimulus::*;
pub use virtual_rig::*;

/// The paper's Camry as an inline spec (used when no vehicle is configured at all).
pub fn camry_spec() -> VehicleSpec {
    let p = VehicleParams::CAMRY_2009;
    macro_rules! spec {
        ($($f:ident),*) => { VehicleSpec { file: None, name: Some("2009 Toyota Camry (paper Table 4)".into()), description: None, tyre: None, $( $f: Some(p.$f), )* } };
    }
    vehicle_fields!(spec)
}
