//! Resolution: the files a config references (vehicle file, CSV road) and the fully
//! resolved [`ModelSetup`] a run is built from. The only file I/O of `config/`.

use controller::{ActuatorLimits, ControllerMode, ErrorSignal, PidGains};
use plant::{
    Haversine, Iso8608Spec, RoadInput, RoadProfile, SineSweep, TabulatedRoad, VehicleParams,
};

use super::{camry_spec, toml_error, BenchConfig, ConfigError, ProfileSpec, VehicleSpec};

impl ModelSetup {
    /// The skyhook-PID controller this setup configures.
    pub fn skyhook(&self) -> controller::SkyhookPid {
        controller::SkyhookPid::new(
            self.mode,
            self.error_signal,
            self.gains,
            self.dt_s,
            self.actuator.max_force_n,
        )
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

impl BenchConfig {
    /// Reads the vehicle file that `vehicle.file` references, if any (called at load).
    pub(super) fn read_vehicle_file(&self) -> Result<Option<VehicleSpec>, ConfigError> {
        let Some(f) = &self.vehicle.file else {
            return Ok(None);
        };
        let path = self.base_dir.join(f);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            ConfigError::new(
                "vehicle.file",
                format!("cannot read vehicle file {}: {e}", path.display()),
            )
        })?;
        let file: VehicleSpec = toml::from_str(&text).map_err(|e| toml_error(&e).in_file(&path))?;
        if file.file.is_some() {
            return Err(ConfigError::new(
                "file",
                "a vehicle file cannot reference another vehicle file",
            )
            .in_file(&path));
        }
        Ok(Some(file))
    }

    /// The vehicle: inline values over the vehicle file read at load, or the paper's
    /// Camry when nothing is configured. No file I/O.
    pub fn vehicle(&self) -> Result<(VehicleParams, String), ConfigError> {
        let spec = match (&self.vehicle_file, &self.vehicle.file) {
            (Some(file), _) => self.vehicle.overlay(file),
            (None, Some(f)) => {
                return Err(ConfigError::new(
                    "vehicle.file",
                    format!(
                        "`{f}` was not read: load the config with BenchConfig::load or from_toml"
                    ),
                ))
            }
            (None, None) if self.vehicle.is_empty() => camry_spec(),
            (None, None) => self.vehicle.clone(),
        };
        let params = spec.to_params()?;
        Ok((
            params,
            spec.name
                .clone()
                .unwrap_or_else(|| "unnamed vehicle".into()),
        ))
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
}
