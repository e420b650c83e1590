//! Resolution: the files a config references (vehicle file, CSV road) and the fully
//! resolved [`ModelSetup`] a run is built from. The only file I/O of `config/`.

use controller::{
    ActuatorLimits, ControlLaw, ControllerMode, ErrorSignal, PidGains, StateFeedback,
};
use plant::{
    Haversine, Iso8608Spec, RoadInput, RoadProfile, SineSweep, TabulatedRoad, VehicleParams,
};

use std::io::Read as _;
use std::os::unix::fs::{FileTypeExt as _, OpenOptionsExt as _};
use std::path::Path;

use super::{
    camry_spec, toml_error, BenchConfig, ConfigError, ControlLawKind, IntegratorKind, ProfileSpec,
    VehicleSpec, MAX_CSV_BYTES, MAX_TOML_BYTES,
};

/// Why [`read_input_file`] refused a file; the message names the file (`what` and path)
/// and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum InputFileError {
    /// The file cannot be stat'ed, opened or read.
    #[error("cannot read {what} {}: {source}", .path.display())]
    Read {
        /// E.g. "config file".
        what: String,
        /// The file.
        path: std::path::PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not a regular file (a directory, a FIFO, a device …).
    #[error("{what} {} is {kind}: expected a regular file{hint}", .path.display())]
    NotRegular {
        /// E.g. "config file".
        what: String,
        /// The file.
        path: std::path::PathBuf,
        /// What it is instead, e.g. "a FIFO (named pipe)".
        kind: &'static str,
        /// How to do it instead (empty if nothing to add).
        hint: &'static str,
    },
    /// Larger than the limit.
    #[error("{what} {} is {bytes} bytes: expected at most {limit} ({} MiB)", .path.display(), .limit >> 20)]
    TooBig {
        /// E.g. "config file".
        what: String,
        /// The file.
        path: std::path::PathBuf,
        /// Its size (or the bytes read so far), bytes.
        bytes: u64,
        /// The limit, bytes.
        limit: u64,
    },
    /// Not UTF-8.
    #[error("{what} {} is not UTF-8 text (invalid byte at offset {offset})", .path.display())]
    NotUtf8 {
        /// E.g. "config file".
        what: String,
        /// The file.
        path: std::path::PathBuf,
        /// The first invalid byte.
        offset: usize,
    },
}

/// Reads an input file (`what`: "config file", "vehicle file", "CSV road") as UTF-8 text.
///
/// Only a regular file (or a symlink to one) of at most `limit` bytes is read: a FIFO
/// would block the start until a writer appears, a device such as `/dev/zero` never ends,
/// `/dev/null` is an empty config, and a huge file would be read whole into memory. The
/// size is checked before reading and the read stops at `limit + 1` bytes, so a file
/// that grows meanwhile is refused too. The error names the file and what was expected.
pub fn read_input_file(path: &Path, limit: u64, what: &str) -> Result<String, InputFileError> {
    let bytes = read_input_bytes(path, limit, what)?;
    String::from_utf8(bytes).map_err(|e| InputFileError::NotUtf8 {
        what: what.to_string(),
        path: path.to_path_buf(),
        offset: e.utf8_error().valid_up_to(),
    })
}

/// [`read_input_file`] for binary inputs (an MCAP log, a study shard): the same refusals
/// (not a regular file, larger than `limit`, checked before and while reading), the bytes
/// as they are.
pub fn read_input_bytes(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>, InputFileError> {
    let read = |source| InputFileError::Read {
        what: what.to_string(),
        path: path.to_path_buf(),
        source,
    };
    // Opened non-blocking and checked on the open file: a FIFO neither blocks the open
    // nor slips in between a check of the path and the open.
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(read)?;
    let meta = file.metadata().map_err(read)?;
    let ft = meta.file_type();
    if !ft.is_file() {
        let kind = if ft.is_dir() {
            "a directory"
        } else if ft.is_fifo() {
            "a FIFO (named pipe)"
        } else if ft.is_char_device() {
            "a character device"
        } else if ft.is_block_device() {
            "a block device"
        } else if ft.is_socket() {
            "a socket"
        } else {
            "not a regular file"
        };
        let hint = if ft.is_fifo() && what == "config file" {
            "; to read a config from a pipe pass `-` and feed it on stdin"
        } else {
            ""
        };
        return Err(InputFileError::NotRegular {
            what: what.to_string(),
            path: path.to_path_buf(),
            kind,
            hint,
        });
    }
    let too_big = |bytes: u64| InputFileError::TooBig {
        what: what.to_string(),
        path: path.to_path_buf(),
        bytes,
        limit,
    };
    if meta.len() > limit {
        return Err(too_big(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(limit + 1).read_to_end(&mut bytes).map_err(read)?;
    if bytes.len() as u64 > limit {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

impl ModelSetup {
    /// The skyhook-PID controller this setup configures (whatever `law` says).
    pub fn skyhook(&self) -> controller::SkyhookPid {
        controller::SkyhookPid::new(
            self.mode,
            self.error_signal,
            self.gains,
            self.dt_s,
            self.actuator.max_force_n,
        )
    }

    /// The control law this setup runs: passive (zero force), the skyhook-PID, the LQR
    /// state feedback with the designed gain, or that gain on the Kalman estimate (LQG).
    pub fn control_law(&self) -> ControlLaw {
        match (&self.lqr, self.mode) {
            (Some(d), ControllerMode::Active) => {
                let feedback = StateFeedback::new(d.k, d.k_force, self.actuator.max_force_n);
                let filter = |wk: &plant::lqr::WkDesign| controller::WkFilter {
                    a: wk.filter.a,
                    b: wk.filter.b,
                    c_acc: wk.c_acc,
                    d_acc_per_n: wk.d_acc_per_n,
                };
                let wk_state = || {
                    d.wk.as_ref()
                        .map(|wk| controller::WkState::new(filter(wk), wk.k_wk))
                };
                let observer = |o: &plant::ObserverDesign| {
                    controller::KalmanObserver::new(o.a, o.b, o.c, o.d, o.l)
                };
                if let Some(c) = &d.compensation {
                    return controller::CompensatedStateFeedback {
                        feedback,
                        wk: wk_state(),
                        observer: self.observer.as_ref().map(observer),
                        compensator: controller::ActuatorCompensator::new(
                            &c.past_commands,
                            c.k_rate,
                            c.rate_step,
                        )
                        .expect("the design keeps within the compensator's table"),
                    }
                    .into();
                }
                match (&self.observer, &d.wk) {
                    (Some(o), _) => controller::ObservedStateFeedback {
                        feedback,
                        observer: observer(o),
                        wk: wk_state(),
                    }
                    .into(),
                    (None, Some(wk)) => {
                        controller::WeightedStateFeedback::new(feedback, filter(wk), wk.k_wk).into()
                    }
                    (None, None) => feedback.into(),
                }
            }
            _ => self.skyhook().into(),
        }
    }

    /// The sensors' noise source (zero noise without an observer: nothing reads it).
    pub fn sensor_noise(&self) -> plant::SensorNoise {
        match &self.observer {
            Some(o) => plant::SensorNoise::new(o.spec.noise_std(), o.spec.seed),
            None => plant::SensorNoise::new([0.0; 6], 1),
        }
    }

    /// Name of the law as in config (`passive` when the mode is passive).
    pub fn law_name(&self) -> &'static str {
        match (self.mode, &self.lqr) {
            (ControllerMode::Passive, _) => "passive",
            (_, Some(_)) if self.observer.is_some() => "lqg",
            (_, Some(_)) => "lqr",
            _ => "skyhook_pid",
        }
    }
}

/// The offline designs a config's controller needs (LQR gain, Kalman observer), for the
/// configured vehicle at the loop period.
#[derive(Debug, Clone)]
pub(crate) struct Designs {
    /// `Some` when `controller.law = "lqr"`.
    pub(crate) lqr: Option<plant::LqrDesign>,
    /// `Some` when `controller.observer.kind = "kalman"`.
    pub(crate) observer: Option<plant::ObserverDesign>,
}

/// Everything needed to build the plant, road, controller and actuators, resolved.
#[derive(Debug, Clone)]
pub struct ModelSetup {
    /// Vehicle parameters.
    pub vehicle: VehicleParams,
    /// Vehicle display name.
    pub vehicle_name: String,
    /// Tyre model (`vehicle.tyre`).
    pub tyre: plant::TyreModel,
    /// Integrator (`plant.integrator`, RK4 when unset).
    pub integrator: IntegratorKind,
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
    /// The LQR design when `controller.law = "lqr"` (designed on the configured vehicle;
    /// a sweep that perturbs `vehicle` keeps this gain).
    pub lqr: Option<plant::LqrDesign>,
    /// The Kalman observer when `controller.observer.kind = "kalman"` (with `lqr`).
    pub observer: Option<plant::ObserverDesign>,
    /// The in-process rig's true dynamics (`[virtual_rig]`, else the identified
    /// `[actuator.model]`); `None`: the nominal model.
    pub rig: Option<controller::RigDynamics>,
    /// The identified `[actuator.model]` as a rig: the following-error monitor's
    /// expected force; `None`: the nominal model.
    pub actuator_model: Option<controller::RigDynamics>,
    /// `[stimulus]`: played instead of the control law.
    pub stimulus: Option<super::StimulusSetup>,
}

impl BenchConfig {
    /// Reads the vehicle file that `vehicle.file` references, if any (called at load).
    pub(super) fn read_vehicle_file(&self) -> Result<Option<VehicleSpec>, ConfigError> {
        let Some(f) = &self.vehicle.file else {
            return Ok(None);
        };
        let path = self.base_dir.join(f);
        let text = read_input_file(&path, MAX_TOML_BYTES, "vehicle file")
            .map_err(|e| ConfigError::new("vehicle.file", e.to_string()))?;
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

    /// Reads `actuator.model_file`, if any (called at load; errors name the key).
    pub(super) fn read_actuator_model_file(
        &self,
    ) -> Result<Option<super::ActuatorModelSpec>, ConfigError> {
        match (&self.actuator.model_file, &self.actuator.model) {
            (Some(_), Some(_)) => Err(ConfigError::new(
                "actuator.model_file",
                "and an inline [actuator.model] are both given: keep one",
            )),
            (Some(f), None) => super::ActuatorModelSpec::read(f, &self.base_dir).map(Some),
            (None, _) => Ok(None),
        }
    }

    /// The identified actuator model (`[actuator.model]` or `actuator.model_file`) at the
    /// loop period, `None` for the nominal one; errors name the key.
    pub fn actuator_model(&self) -> Result<Option<super::ResolvedActuatorModel>, ConfigError> {
        match (
            &self.actuator.model,
            &self.actuator_model_file,
            &self.actuator.model_file,
        ) {
            (Some(m), _, _) | (None, Some(m), _) => m.resolve(self.run.period_us).map(Some),
            (None, None, Some(f)) => Err(ConfigError::new(
                "actuator.model_file",
                format!("`{f}` was not read: load the config with BenchConfig::load or from_toml"),
            )),
            (None, None, None) => Ok(None),
        }
    }

    /// The actuator the LQR design and the margins assume: the identified one, or the
    /// nominal lag at `actuator.bandwidth_hz`.
    pub fn design_actuator(&self) -> Result<plant::ActuatorDesignModel, ConfigError> {
        Ok(match self.actuator_model()? {
            Some(m) => m.design,
            None => plant::ActuatorDesignModel::nominal(self.actuator.bandwidth_hz),
        })
    }

    /// Reads and resamples the drive file of `[stimulus] kind = "drive"`, if any (called
    /// at load; errors name `stimulus.file`, the file and the line).
    pub(super) fn read_drive_file(&self) -> Result<Option<super::DriveTable>, ConfigError> {
        match &self.stimulus {
            Some(super::StimulusSection::Drive { file, .. }) => {
                super::DriveTable::read(file, &self.base_dir, self.dt_s(), self.run.duration_s)
                    .map(Some)
            }
            _ => Ok(None),
        }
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
            ProfileSpec::Flat {} => RoadProfile::Flat,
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
                let text = read_input_file(&path, MAX_CSV_BYTES, "CSV road")
                    .map_err(|e| ConfigError::new("road.profile.file", e.to_string()))?;
                RoadProfile::Tabulated(TabulatedRoad::from_csv(&text).map_err(|e| {
                    ConfigError::new("road.profile.file", format!("{}: {e}", path.display()))
                })?)
            }
        };
        RoadInput::new(profile, v, wheelbase_m)
            .map_err(|e| ConfigError::new("road.speed_kmh", e.to_string()))
    }

    /// The LQR gain for `vehicle` from `[controller.lqr]` at the loop period; errors name
    /// the weight.
    pub fn lqr_design(&self, vehicle: &VehicleParams) -> Result<plant::LqrDesign, ConfigError> {
        plant::lqr::design_with_actuator(
            &plant::HalfCarModel::new(vehicle),
            &self.controller.lqr,
            self.dt_s(),
            &self.design_actuator()?,
        )
        .map_err(|e| design_error("controller.lqr", e))
    }

    /// The Kalman observer for `vehicle` from `[controller.observer]`, or `None` with
    /// `kind = "none"`; errors name the key.
    pub fn observer_design(
        &self,
        vehicle: &VehicleParams,
    ) -> Result<Option<plant::ObserverDesign>, ConfigError> {
        let spec = &self.controller.observer;
        if spec.kind == plant::ObserverKind::None {
            return Ok(None);
        }
        if self.controller.law != ControlLawKind::Lqr {
            return Err(ConfigError::new(
                "controller.observer.kind",
                format!(
                    "= \"kalman\" with law = \"{}\": the observer feeds the LQR state feedback; use law = \"lqr\" or kind = \"none\"",
                    self.controller.law.name()
                ),
            ));
        }
        plant::kalman::design_observer(&plant::HalfCarModel::new(vehicle), spec, self.dt_s())
            .map(Some)
            .map_err(|e| design_error("controller.observer", e))
    }

    /// Resolves everything for a run at the configured speed.
    pub fn model_setup(&self) -> Result<ModelSetup, ConfigError> {
        self.model_setup_at(self.road.speed_kmh, self.run.duration_s)
    }

    /// The tyre model: `vehicle.tyre` inline, else the vehicle file's, else linear.
    pub fn tyre_model(&self) -> plant::TyreModel {
        self.vehicle
            .tyre
            .or(self.vehicle_file.as_ref().and_then(|f| f.tyre))
            .unwrap_or_default()
    }

    /// Resolves everything for a run at `speed_kmh` over `horizon_s`.
    pub fn model_setup_at(
        &self,
        speed_kmh: f64,
        horizon_s: f64,
    ) -> Result<ModelSetup, ConfigError> {
        let (vehicle, vehicle_name) = self.vehicle()?;
        let road = self.road_for(speed_kmh, vehicle.wheelbase_m, horizon_s)?;
        let designs = self.designs(&vehicle)?;
        Ok(self.assemble_setup(vehicle, vehicle_name, road, designs))
    }

    /// The offline designs for `vehicle`: the LQR when `controller.law = "lqr"`, the
    /// observer when `[controller.observer]` asks for one; errors name the key.
    pub(crate) fn designs(&self, vehicle: &VehicleParams) -> Result<Designs, ConfigError> {
        Ok(Designs {
            lqr: match self.controller.law {
                ControlLawKind::Lqr => Some(self.lqr_design(vehicle)?),
                ControlLawKind::SkyhookPid => None,
            },
            observer: self.observer_design(vehicle)?,
        })
    }

    /// [`Self::model_setup_at`] with the designs this config's validation computed
    /// ([`BenchConfig::from_table_designed`]): the same setup without designing again.
    pub(crate) fn model_setup_designed(
        &self,
        speed_kmh: f64,
        horizon_s: f64,
        designs: Designs,
    ) -> Result<ModelSetup, ConfigError> {
        let (vehicle, vehicle_name) = self.vehicle()?;
        let road = self.road_for(speed_kmh, vehicle.wheelbase_m, horizon_s)?;
        Ok(self.assemble_setup(vehicle, vehicle_name, road, designs))
    }

    fn assemble_setup(
        &self,
        vehicle: VehicleParams,
        vehicle_name: String,
        road: RoadInput,
        designs: Designs,
    ) -> ModelSetup {
        // Validated at load, like the virtual rig below.
        let actuator_model = self.actuator_model().ok().flatten().map(|m| m.rig);
        ModelSetup {
            lqr: designs.lqr,
            observer: designs.observer,
            vehicle,
            vehicle_name,
            tyre: self.tyre_model(),
            integrator: self.plant.integrator.unwrap_or(IntegratorKind::Rk4),
            road,
            mode: self.controller.mode,
            error_signal: self.controller.error_signal,
            gains: self.controller.gains(),
            actuator: self.actuator.limits(),
            dt_s: self.dt_s(),
            // Validated at load; a config built in code that skipped validation gets the
            // nominal rig rather than a half-built one.
            rig: self
                .virtual_rig
                .as_ref()
                .and_then(|v| v.dynamics(&self.actuator.limits(), self.run.period_us).ok())
                .or(actuator_model),
            actuator_model,
            stimulus: self.stimulus.as_ref().map(|s| super::StimulusSetup {
                section: s.clone(),
                samples_n: self
                    .stimulus_drive
                    .as_ref()
                    .map_or_else(|| std::sync::Arc::from([]), |d| d.samples_n.clone()),
                dt_s: self.dt_s(),
            }),
        }
    }
}

/// An offline design's error as a config error naming the key under `section`.
fn design_error(section: &str, e: plant::LqrError) -> ConfigError {
    match e {
        plant::LqrError::BadWeight {
            field,
            value,
            expected,
        } => ConfigError::new(
            format!("{section}.{field}"),
            format!("= {value}: expected {expected}"),
        ),
        other => ConfigError::new(section, other.to_string()),
    }
}
