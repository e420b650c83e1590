//! Validation: every value against its range, naming the key. No file I/O: the
//! referenced files were read at load (`resolve.rs`).

use super::{BenchConfig, ConfigError, OverrunName, Placement, PolicyName, ProfileSpec};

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
    /// The `[safety]` limits: every one finite and in a range a rig engineer would sign.
    fn validate_safety(&self) -> Result<(), ConfigError> {
        let s = &self.safety;
        let fmax = self.actuator.max_force_n;
        if !(1..=60_000).contains(&s.connect_timeout_ms) {
            return Err(ConfigError::new(
                "safety.connect_timeout_ms",
                format!("= {}: expected 1 to 60000 ms", s.connect_timeout_ms),
            ));
        }
        if !(1..=10_000).contains(&s.ready_cycles) {
            return Err(ConfigError::new(
                "safety.ready_cycles",
                format!("= {}: expected 1 to 10000 cycles", s.ready_cycles),
            ));
        }
        if !(1..=10_000).contains(&s.rig_heartbeat_timeout_ms) {
            return Err(ConfigError::new(
                "safety.rig_heartbeat_timeout_ms",
                format!("= {}: expected 1 to 10000 ms", s.rig_heartbeat_timeout_ms),
            ));
        }
        finite_in(
            "safety.enable_force_tolerance_n",
            s.enable_force_tolerance_n,
            0.0,
            fmax,
            "a force in N from 0 to actuator.max_force_n",
        )?;
        if let Some(v) = s.enable_slew_n_per_s {
            finite_in(
                "safety.enable_slew_n_per_s",
                v,
                1.0,
                self.actuator.max_slew_n_per_s,
                "a slew in N/s from 1 to actuator.max_slew_n_per_s",
            )?;
        }
        finite_in(
            "safety.stroke_limit_m",
            s.stroke_limit_m,
            1e-4,
            1.0,
            "a stroke in m, 0.0001 to 1",
        )?;
        finite_in(
            "safety.suspension_travel_m",
            s.suspension_travel_m,
            1e-3,
            1.0,
            "a travel in m, 0.001 to 1",
        )?;
        finite_in(
            "safety.following_error_n",
            s.following_error_n,
            1.0,
            2.0 * fmax,
            "a band in N from 1 to twice actuator.max_force_n",
        )?;
        finite_in(
            "safety.force_margin_n",
            s.force_margin_n,
            0.0,
            fmax,
            "a margin in N from 0 to actuator.max_force_n",
        )?;
        for (key, ms) in [
            ("safety.stroke_ms", s.stroke_ms),
            ("safety.suspension_travel_ms", s.suspension_travel_ms),
            ("safety.following_error_ms", s.following_error_ms),
            ("safety.force_limit_ms", s.force_limit_ms),
            ("safety.pressure_ms", s.pressure_ms),
            ("safety.rig_state_ms", s.rig_state_ms),
        ] {
            finite_in(key, ms, 0.0, 1000.0, "a persistence in ms, 0 to 1000")?;
        }
        Ok(())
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
        self.validate_safety()?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{camry_spec, VehicleSpec};

    fn key_of(cfg: &BenchConfig) -> String {
        cfg.validate().expect_err("must be refused").key
    }

    #[test]
    fn the_paper_default_is_valid() {
        BenchConfig::paper_default().validate().unwrap();
    }

    #[test]
    fn out_of_range_values_name_their_key() {
        let mut c = BenchConfig::paper_default();
        c.run.period_us = 0;
        assert_eq!(key_of(&c), "run.period_us");

        let mut c = BenchConfig::paper_default();
        c.controller.kp = f64::NAN;
        assert_eq!(key_of(&c), "controller.kp");

        let mut c = BenchConfig::paper_default();
        c.actuator.max_force_n = -1.0;
        assert_eq!(key_of(&c), "actuator.max_force_n");

        let mut c = BenchConfig::paper_default();
        c.run.bench_id = "no spaces allowed".into();
        assert_eq!(key_of(&c), "run.bench_id");
    }

    #[test]
    fn a_missing_vehicle_value_is_named() {
        let mut c = BenchConfig::paper_default();
        c.vehicle.sprung_mass_kg = None;
        assert_eq!(key_of(&c), "vehicle.sprung_mass_kg");
    }

    #[test]
    fn validation_reads_no_file() {
        // The vehicle file was "read at load" (here: given), and the path does not exist:
        // validation must use what was read, never the disk.
        let c = BenchConfig {
            vehicle: VehicleSpec {
                file: Some("/nonexistent/halfcar-vehicle.toml".into()),
                ..VehicleSpec::default()
            },
            vehicle_file: Some(camry_spec()),
            ..BenchConfig::default()
        };
        c.validate().unwrap();
    }
}
