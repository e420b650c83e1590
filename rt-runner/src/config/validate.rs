//! Validation: every value against its range, naming the key. No file I/O: the
//! referenced files were read at load (`resolve.rs`).

use plant::{HalfCarModel, VehicleParams};

use super::{
    BenchConfig, ConfigError, ControlLawKind, Designs, IntegratorKind, OverrunName, Placement,
    PolicyName, ProfileSpec,
};

/// Longest `run.bench_id`, characters. The id goes into iceoryx2 node and service names
/// (`halfcar-controller-<id>`, `halfcar/<id>/controller/command`) and into the file names
/// iceoryx2 derives from them, which fail from about 150 characters; 64 leaves room.
pub const MAX_BENCH_ID_LEN: usize = 64;

/// Plausible `actuator.max_force_n`, N. The rig is rated ±5 kN; automotive active
/// suspension actuators span about 1–10 kN. Below 10 N no actuator is worth commanding;
/// above 20 kN (4× the rig) the value is almost certainly a unit slip (kN typed as N, an
/// extra zero) and would let the envelope pass commands the rig cannot survive.
pub const MAX_FORCE_RANGE_N: (f64, f64) = (10.0, 20_000.0);

/// Plausible `actuator.max_slew_n_per_s`, N/s. The rig slews 200 kN/s; a servo-hydraulic
/// corner actuator of this size reaches 0.1–1 MN/s. Below 100 N/s a command cannot even
/// follow the 1 Hz body mode at 15 N; above 2 MN/s (10× the rig) the slew envelope no longer
/// protects anything (the full ±5 kN swing in 5 ms) and the value is a unit slip.
pub const MAX_SLEW_RANGE_N_PER_S: (f64, f64) = (100.0, 2_000_000.0);

/// How far `vehicle.wheelbase_m` may be from L1 + L2 (`cg_to_front_axle_m` +
/// `cg_to_rear_axle_m`), as a fraction. The two are kept apart on purpose (the paper's
/// published 2.776 m against 2.78 m), but a car whose road delay and pitch lever arms
/// disagree by more than 5% is a typo in one of them.
pub const WHEELBASE_TOLERANCE: f64 = 0.05;

/// Longest `shm.connect_timeout_ms`: 2 min. Long enough to start the peers by hand; a
/// longer wait is a bench nobody is watching.
pub const MAX_CONNECT_TIMEOUT_MS: u64 = 120_000;

/// `v` for a message, in at most about two dozen characters: Rust's shortest
/// round-trip form (`{}`) as the user typed it, unless that is long (`1e300` would be
/// 301 digits, `1e-300` as many zeros), then scientific (`1e300`).
pub fn shown(v: f64) -> String {
    let plain = format!("{v}");
    if plain.len() > 24 {
        format!("{v:e}")
    } else {
        plain
    }
}

pub(crate) fn finite_in(
    key: &str,
    v: f64,
    lo: f64,
    hi: f64,
    what: &str,
) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            format!("= {}: expected {what}", shown(v)),
        ))
    }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            format!("= {}: expected a finite number > 0", shown(v)),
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
            (
                "safety.delay_margin.persistence_ms",
                s.delay_margin.persistence_ms,
            ),
        ] {
            finite_in(key, ms, 0.0, 1000.0, "a persistence in ms, 0 to 1000")?;
        }
        let share = s.delay_margin.share;
        if !(share.is_finite() && share > 0.0 && share <= 1.0) {
            return Err(ConfigError::new(
                "safety.delay_margin.share",
                format!("= {share}: expected a share of the delay margin in (0, 1], e.g. 0.5"),
            ));
        }
        // A documented latch cannot be configured away (docs/safety.md, "Allowed actions
        // per detector").
        for (reason, action) in s.actions() {
            reason.check_action(action)?;
        }
        Ok(())
    }

    /// Checks every value; the first problem is returned, naming its key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_designing().map(|_| ())
    }

    /// [`Self::validate`], keeping the offline designs it had to compute to check the
    /// weights (for [`Self::model_setup_designed`], so that a study case designs its LQR
    /// once, not twice).
    pub(crate) fn validate_designing(&self) -> Result<Designs, ConfigError> {
        // In this order: the first problem is the one reported.
        self.validate_run()?;
        self.validate_road()?;
        let vehicle = self.validate_model()?;
        self.validate_actuator_model()?;
        let designs = self.designs(&vehicle)?;
        self.validate_scheduling()?;
        self.validate_log()?;
        self.validate_timeouts()?;
        self.validate_safety()?;
        self.validate_offline()?;
        self.validate_topology()?;
        self.validate_virtual_rig()?;
        self.validate_stimulus()?;
        Ok(designs)
    }

    /// `[virtual_rig]`: only for in-process actuators (a CAN or shm rig is real, or
    /// rig-sim with its own flags), and every key in range.
    fn validate_virtual_rig(&self) -> Result<(), ConfigError> {
        let Some(v) = &self.virtual_rig else {
            return Ok(());
        };
        if self.run.actuators != crate::config::Placement::InProcess {
            return Err(ConfigError::new(
                "virtual_rig",
                format!(
                    "applies to run.actuators = \"in-process\" only (this config: {}); the dynamics of rig-sim are its --bandwidth-hz, --delay-us and mismatch flags",
                    serde_json::to_string(&self.run.actuators).unwrap_or_default()
                ),
            ));
        }
        v.dynamics(&self.actuator.limits(), self.run.period_us)
            .map(|_| ())
    }

    /// `[stimulus]`: its limits ([`super::StimulusSection::validate`]), and the law it
    /// replaces in process: a controller over CAN or shm would be left without inputs.
    fn validate_stimulus(&self) -> Result<(), ConfigError> {
        let Some(s) = &self.stimulus else {
            return Ok(());
        };
        if self.run.controller != Placement::InProcess {
            return Err(ConfigError::new(
                "run.controller",
                "with [stimulus]: expected \"in-process\" (the stimulus replaces the control law; the rig may be over CAN or shm)",
            ));
        }
        s.validate(
            &self.actuator.limits(),
            self.dt_s(),
            self.run.duration_s,
            self.stimulus_drive.as_ref(),
        )
    }

    /// `[run]`: duration, period and bench id.
    fn validate_run(&self) -> Result<(), ConfigError> {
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
            || r.bench_id.len() > MAX_BENCH_ID_LEN
            || !r
                .bench_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            let shown = if r.bench_id.chars().count() > 80 {
                format!(
                    "{:?}… ({} characters)",
                    r.bench_id.chars().take(40).collect::<String>(),
                    r.bench_id.chars().count()
                )
            } else {
                format!("{:?}", r.bench_id)
            };
            return Err(ConfigError::new(
                "run.bench_id",
                format!("= {shown}: expected 1 to {MAX_BENCH_ID_LEN} letters, digits, '-' and '_'"),
            ));
        }
        Ok(())
    }

    /// The integrator against the tyre model, and `[road]`.
    fn validate_road(&self) -> Result<(), ConfigError> {
        if self.plant.integrator == Some(IntegratorKind::Affine)
            && self.tyre_model() == plant::TyreModel::Unilateral
        {
            return Err(ConfigError::new(
                "plant.integrator",
                "= \"affine\" needs the linear tyre (vehicle.tyre = \"linear\"): the affine map \
                 is exact only for the linear plant, and the unilateral tyre switches the model \
                 inside a step; use integrator = \"rk4\"",
            ));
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
        Ok(())
    }

    /// The vehicle, the plant at this period, the controller and the actuator; returns
    /// the vehicle for the offline designs.
    fn validate_model(&self) -> Result<VehicleParams, ConfigError> {
        let r = &self.run;
        let (vehicle, _) = self.vehicle()?;
        validate_wheelbase(&vehicle)?;
        // The plant must be able to take the period: RK4 diverges beyond its stability
        // limit, which the wheel-hop modes set (26.2 ms for the paper's car). The quick
        // verdict first; the full analysis (modes, largest stable period) only to explain
        // a refusal.
        let model = HalfCarModel::new(&vehicle);
        if !plant::step_is_stable(&model, self.dt_s()) {
            plant::check_step(&model, self.dt_s()).map_err(|u| {
                let fix = u
                    .max_stable_dt_s
                    .map(|m| format!("; expected `run.period_us` <= {}", (m * 1e6).round() as u64))
                    .unwrap_or_default();
                ConfigError::new(
                    "run.period_us",
                    format!(
                        "= {}: the plant cannot run at this period: {u}{fix}",
                        r.period_us
                    ),
                )
            })?;
        }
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
        self.validate_actuator_plausibility()?;
        // The shm wire (ABI v3) carries the plant state, the measured forces and the six
        // car sensors; the ECU's CAN frames carry only what a car's bus has.
        if c.law == ControlLawKind::Lqr && r.controller == Placement::Can {
            return Err(ConfigError::new(
                "controller.law",
                "= \"lqr\": full-state feedback needs the whole plant state, which an ECU's CAN sensor frames do not carry; run the controller \"in-process\" or over \"shm\" (`run.controller`), or use `law = \"skyhook_pid\"`",
            ));
        }
        Ok(vehicle)
    }

    /// `[scheduling]`.
    fn validate_scheduling(&self) -> Result<(), ConfigError> {
        let r = &self.run;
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
            let runtime = s.runtime_us_for(period);
            if runtime == 0 || runtime > deadline || deadline > period {
                return Err(ConfigError::new(
                    "scheduling.runtime_us",
                    format!(
                        "= {runtime}: SCHED_DEADLINE needs 0 < runtime_us <= deadline_us ({deadline}) <= period ({period} µs)",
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
        finite_in(
            "scheduling.max_overrun_ratio",
            s.max_overrun_ratio,
            1e-3,
            1.0,
            "a fraction of overrun cycles per 1000, 0.001 to 1",
        )?;
        let min_slip_ms = r.period_us as f64 * 1e-3;
        finite_in(
            "scheduling.max_time_slip_ms",
            s.max_time_slip_ms,
            min_slip_ms,
            1e6,
            &format!("at least one period ({min_slip_ms} ms) and at most 1e6 ms"),
        )?;
        if s.overrun == OverrunName::Abort && s.abort_after == 0 {
            return Err(ConfigError::new(
                "scheduling.abort_after",
                "= 0: expected at least 1 consecutive overrun",
            ));
        }
        Ok(())
    }

    /// `[log]`, when the log is on.
    fn validate_log(&self) -> Result<(), ConfigError> {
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
        Ok(())
    }

    /// The safety timeouts in cycles.
    fn validate_timeouts(&self) -> Result<(), ConfigError> {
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
        Ok(())
    }

    /// `[matrix]`, `[sweep]` and `[tune]`.
    fn validate_offline(&self) -> Result<(), ConfigError> {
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
        self.validate_tune()
    }

    /// `[tune]`: the search's sizes and the score's weights and floors. `tune` with a
    /// NaN step or weight would search nothing and print the start as its best, so every
    /// key is checked, for every command (as `[matrix]` and `[sweep]` are).
    fn validate_tune(&self) -> Result<(), ConfigError> {
        let t = &self.tune;
        for (key, v, hi) in [
            ("tune.starts", t.starts, 1000),
            ("tune.iterations", t.iterations, 100_000),
        ] {
            if !(1..=hi).contains(&v) {
                return Err(ConfigError::new(key, format!("= {v}: expected 1 to {hi}")));
            }
        }
        // The search is in log10 of the parameters, over at most 17 decades.
        finite_in(
            "tune.step",
            t.step,
            1e-3,
            10.0,
            "an initial simplex step in decades (log10), 0.001 to 10",
        )?;
        finite_in(
            "tune.restart_spread",
            t.restart_spread,
            0.0,
            10.0,
            "a restart perturbation in decades (log10), 0 to 10",
        )?;
        finite_in(
            "tune.worst_weight",
            t.worst_weight,
            0.0,
            100.0,
            "a weight from 0 to 100 (the average reduction has weight 1)",
        )?;
        for (key, v) in [
            ("tune.min_rms_reduction", t.min_rms_reduction),
            ("tune.min_pitch_reduction", t.min_pitch_reduction),
        ] {
            finite_in(key, v, -1.0, 1.0, "a fraction from -1 to 1 (1 is 100%)")?;
        }
        finite_in(
            "tune.max_tyre_force_increase",
            t.max_tyre_force_increase,
            -1.0,
            10.0,
            "a fraction from -1 to 10 (1 is +100%)",
        )?;
        finite_in(
            "tune.min_delay_margin_ms",
            t.min_delay_margin_ms,
            0.0,
            1000.0,
            "a delay in ms from 0 (off) to 1000",
        )
    }

    /// The transport sections the topology uses.
    fn validate_topology(&self) -> Result<(), ConfigError> {
        let r = &self.run;
        // Only the transport sections the topology uses: an in-process run is never
        // refused over unused [can] or [shm] defaults. The commands that use them
        // regardless of the topology (rig-sim, latency, slew-verify, the shm peers,
        // shm-bench) call `validate_can` / `validate_shm` themselves.
        if r.actuators == Placement::Can || r.controller == Placement::Can {
            self.validate_can()?;
        }
        if r.controller == Placement::Shm || r.actuators == Placement::Shm {
            self.validate_shm()?;
        }
        Ok(())
    }

    /// Checks `[can]`: the interface names and the base ids, and that the rig's and
    /// the ECU's frames cannot be confused where they share an interface.
    pub fn validate_can(&self) -> Result<(), ConfigError> {
        use can_protocol::{CanIdMap, FrameKind, Node};
        let c = &self.can;
        for (key, iface) in [
            ("can.iface", Some(&c.iface)),
            ("can.rig_iface", c.rig_iface.as_ref()),
            ("can.controller_iface", c.controller_iface.as_ref()),
        ] {
            if let Some(iface) = iface.filter(|i| i.is_empty() || i.len() > 15) {
                return Err(ConfigError::new(
                    key,
                    format!("= {iface:?}: expected an interface name of 1 to 15 characters"),
                ));
            }
        }
        for (key, base) in [
            ("can.base_id", Some(c.base_id)),
            ("can.controller_base_id", c.controller_base_id),
        ] {
            if let Some(b) = base.filter(|&b| CanIdMap::new(b).is_err()) {
                return Err(ConfigError::new(
                    key,
                    format!(
                        "= {b:#x}: expected at most {:#x} so every frame id fits in 11 bits",
                        CanIdMap::MAX_BASE_ID
                    ),
                ));
            }
        }
        let both = self.run.actuators == Placement::Can && self.run.controller == Placement::Can;
        if both && c.rig_iface() == c.controller_iface() {
            let (rig, ecu) = (
                CanIdMap::new(c.base_id).expect("checked"),
                CanIdMap::new(c.controller_base_id()).expect("checked"),
            );
            let ecu_frame = |k: &FrameKind| k.sender() == Node::Ecu || k.receiver() == Node::Ecu;
            let rig_ids: Vec<u16> = FrameKind::ALL
                .iter()
                .filter(|k| !ecu_frame(k))
                .map(|&k| rig.id(k))
                .collect();
            let clash = FrameKind::ALL
                .iter()
                .filter(|k| ecu_frame(k))
                .map(|&k| ecu.id(k))
                .find(|id| rig_ids.contains(id));
            if let Some(id) = clash {
                return Err(ConfigError::new(
                    "can.controller_base_id",
                    format!(
                        "= {:#x}: the controller's frame id {id:#x} is also a rig frame id with \
                         can.base_id = {:#x} on the shared interface `{}`; pick a base id whose \
                         ids 0x20..0x22 and 0x30..0x31 above it are free, or put the ECU on its \
                         own `can.controller_iface`",
                        c.controller_base_id(),
                        c.base_id,
                        c.rig_iface()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Checks `[shm]` against the period.
    pub fn validate_shm(&self) -> Result<(), ConfigError> {
        let r = &self.run;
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
        if !(1..=MAX_CONNECT_TIMEOUT_MS).contains(&self.shm.connect_timeout_ms) {
            return Err(ConfigError::new(
                "shm.connect_timeout_ms",
                format!(
                    "= {}: expected 1 to {MAX_CONNECT_TIMEOUT_MS} ms (2 min)",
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

    /// `[actuator]` force and slew limits within [`MAX_FORCE_RANGE_N`] and
    /// [`MAX_SLEW_RANGE_N_PER_S`], and the bandwidth below the Nyquist frequency.
    fn validate_actuator_plausibility(&self) -> Result<(), ConfigError> {
        let a = &self.actuator;
        let (lo, hi) = MAX_FORCE_RANGE_N;
        finite_in(
            "actuator.max_force_n",
            a.max_force_n,
            lo,
            hi,
            &format!("{lo} to {hi} N (the rig is rated ±5 kN; a larger value is a unit slip)"),
        )?;
        let (lo, hi) = MAX_SLEW_RANGE_N_PER_S;
        finite_in(
            "actuator.max_slew_n_per_s",
            a.max_slew_n_per_s,
            lo,
            hi,
            &format!("{lo} to {hi} N/s (the rig slews 200 kN/s; a larger value is a unit slip)"),
        )?;
        let nyquist = 0.5 / self.dt_s();
        if a.bandwidth_hz >= nyquist {
            return Err(ConfigError::new(
                "actuator.bandwidth_hz",
                format!(
                    "= {}: expected below the Nyquist frequency {nyquist} Hz of `run.period_us` = {} (1/(2·period)); the discrete actuator lag cannot represent more",
                    a.bandwidth_hz, self.run.period_us
                ),
            ));
        }
        Ok(())
    }

    fn validate_profile(&self) -> Result<(), ConfigError> {
        let key = |k: &str| format!("road.profile.{k}");
        match &self.road.profile {
            ProfileSpec::Flat {} | ProfileSpec::Csv { .. } => {}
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

/// `vehicle.wheelbase_m` within [`WHEELBASE_TOLERANCE`] of L1 + L2.
fn validate_wheelbase(v: &VehicleParams) -> Result<(), ConfigError> {
    let l = v.geometric_wheelbase_m();
    let (lo, hi) = (
        l * (1.0 - WHEELBASE_TOLERANCE),
        l * (1.0 + WHEELBASE_TOLERANCE),
    );
    if v.wheelbase_m >= lo && v.wheelbase_m <= hi {
        return Ok(());
    }
    Err(ConfigError::new(
        "vehicle.wheelbase_m",
        format!(
            "= {}: expected within {:.0}% of cg_to_front_axle_m + cg_to_rear_axle_m = {} + {} = {l:.4} m ({lo:.4} to {hi:.4} m)",
            v.wheelbase_m,
            WHEELBASE_TOLERANCE * 100.0,
            v.cg_to_front_axle_m,
            v.cg_to_rear_axle_m
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{camry_spec, VehicleSpec};

    /// A study case keeps the designs its validation computed: they are the ones
    /// `model_setup_at` designs for the case's own car (not the base config's), for the
    /// skyhook, the LQR, the comfort LQR and the LQG.
    #[test]
    fn the_designs_validation_keeps_are_the_ones_a_setup_designs() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
        for rel in [
            "paper-40kmh.toml",
            "control/lqr.toml",
            "control/comfort.toml",
            "control/lqg.toml",
        ] {
            let base = BenchConfig::load(&dir.join(rel)).unwrap();
            let mut table: toml::Table = base.source_text.parse().unwrap();
            table
                .entry("vehicle")
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .unwrap()
                .insert("sprung_mass_kg".into(), toml::Value::Float(812.5));
            let (cfg, designs) = BenchConfig::from_table_designed(table, &base).unwrap();
            let kept = cfg.model_setup_designed(40.0, 2.0, designs).unwrap();
            let fresh = cfg.model_setup_at(40.0, 2.0).unwrap();
            assert_eq!(format!("{kept:?}"), format!("{fresh:?}"), "{rel}");
            assert_eq!(kept.vehicle.sprung_mass_kg, 812.5, "{rel}");
            let base_setup = base.model_setup_at(40.0, 2.0).unwrap();
            assert_eq!(kept.lqr.is_some(), rel != "paper-40kmh.toml", "{rel}");
            assert_eq!(kept.observer.is_some(), rel == "control/lqg.toml", "{rel}");
            if let (Some(k), Some(b)) = (&kept.lqr, &base_setup.lqr) {
                assert_ne!(k.k, b.k, "{rel}: designed for the case's car");
            }
        }
    }

    fn key_of(cfg: &BenchConfig) -> String {
        cfg.validate().expect_err("must be refused").key
    }

    /// Values in messages stay short: as typed when short, scientific when not.
    #[test]
    fn values_are_shown_bounded() {
        for (v, want) in [
            (1e300, "1e300"),
            (-1e-300, "-1e-300"),
            (5_000_000.0, "5000000"),
            (0.1, "0.1"),
            (-1.0, "-1"),
            (f64::NAN, "NaN"),
            (f64::INFINITY, "inf"),
        ] {
            assert_eq!(shown(v), want);
        }
        let mut c = BenchConfig::paper_default();
        c.safety.stroke_ms = 1e300;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "safety.stroke_ms");
        assert!(e.message.starts_with("= 1e300: expected"), "{e}");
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
    fn observer_errors_name_the_key() {
        let mut c = BenchConfig::default();
        c.controller.observer.kind = plant::ObserverKind::Kalman;
        // The observer feeds the LQR: with the skyhook-PID it is refused.
        assert_eq!(key_of(&c), "controller.observer.kind");
        c.controller.law = ControlLawKind::Lqr;
        c.controller.observer.wheel_acc_noise_mps2 = 0.0;
        assert_eq!(key_of(&c), "controller.observer.wheel_acc_noise_mps2");
        c.controller.observer.wheel_acc_noise_mps2 = 0.5;
        c.controller.observer.road_correlation_s = f64::NAN;
        assert_eq!(key_of(&c), "controller.observer.road_correlation_s");
    }

    #[test]
    fn lqr_errors_name_the_weight_and_refuse_the_can_controller() {
        let mut c = BenchConfig::paper_default();
        c.controller.law = ControlLawKind::Lqr;
        c.validate().unwrap();
        c.controller.lqr.force = 0.0;
        assert_eq!(key_of(&c), "controller.lqr.force");
        c.controller.lqr.force = 0.01;
        c.controller.lqr.pitch = -1.0;
        assert_eq!(key_of(&c), "controller.lqr.pitch");
        c.controller.lqr.pitch = 0.0;
        // The shm wire carries the state; an ECU's CAN frames do not.
        c.run.controller = Placement::Shm;
        c.validate().unwrap();
        c.run.controller = Placement::Can;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "controller.law");
        assert!(e.message.contains("CAN"), "{e}");
    }

    /// `controller.lqr.body_acc_wk`: finite and >= 0, refused by key otherwise; with the
    /// Kalman observer the filter runs on the estimate.
    #[test]
    fn the_wk_weight_is_checked_and_runs_with_or_without_the_observer() {
        let mut c = BenchConfig::paper_default();
        c.controller.law = ControlLawKind::Lqr;
        c.controller.lqr.body_acc_wk = 1.0;
        c.validate().unwrap();
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            c.controller.lqr.body_acc_wk = bad;
            let e = c.validate().unwrap_err();
            assert_eq!(e.key, "controller.lqr.body_acc_wk");
            assert!(e.message.contains(">= 0"), "{e}");
        }
        c.controller.lqr.body_acc_wk = 1.0;
        c.controller.observer.kind = plant::ObserverKind::Kalman;
        c.validate().unwrap();
        let law = c.model_setup().unwrap().control_law();
        assert!(
            matches!(law, controller::ControlLaw::ObservedStateFeedback(o) if o.wk.is_some()),
            "{law:?}"
        );
        c.controller.lqr.body_acc_wk = 0.0;
        let law = c.model_setup().unwrap().control_law();
        assert!(
            matches!(law, controller::ControlLaw::ObservedStateFeedback(o) if o.wk.is_none()),
            "{law:?}"
        );
        // It comes from TOML under its documented name, and its law is the comfort one.
        let c = BenchConfig::from_toml(
            "[controller]\nlaw = \"lqr\"\n[controller.lqr]\nbody_acc_wk = 2.5\n",
            std::path::Path::new("."),
        )
        .unwrap();
        let law = c.model_setup().unwrap().control_law();
        assert!(
            matches!(law, controller::ControlLaw::WeightedStateFeedback(_)),
            "{law:?}"
        );
    }

    /// The affine map is exact only for the linear plant: with the unilateral tyre it is
    /// refused by key; an unknown integrator is refused by serde naming the choices.
    #[test]
    fn the_affine_integrator_needs_the_linear_tyre() {
        let mut c = BenchConfig::paper_default();
        c.plant.integrator = Some(IntegratorKind::Affine);
        c.validate().unwrap();
        c.vehicle.tyre = Some(plant::TyreModel::Unilateral);
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "plant.integrator");
        assert!(e.message.contains("rk4"), "{e}");
        c.plant.integrator = Some(IntegratorKind::Rk4);
        c.validate().unwrap();
        let e = BenchConfig::from_toml(
            "[plant]\nintegrator = \"euler\"\n",
            std::path::Path::new("."),
        )
        .unwrap_err();
        let shown = e.to_string();
        assert!(
            shown.contains("integrator") && shown.contains("rk4") && shown.contains("affine"),
            "{shown}"
        );
    }

    #[test]
    fn unused_transport_sections_are_not_validated() {
        // Old code refused both over the unused [shm] defaults (answer budget 400 µs,
        // peer timeout at least 5 periods).
        for period_us in [1, 300, 20_000] {
            let mut c = BenchConfig::paper_default();
            c.actuator.bandwidth_hz = 5.0; // below the Nyquist frequency at 20 ms
            c.run.period_us = period_us;
            c.validate()
                .unwrap_or_else(|e| panic!("period {period_us}: {e}"));
            c.run.controller = Placement::Shm;
            assert!(key_of(&c).starts_with("shm."), "period {period_us}");
        }
        let mut c = BenchConfig::paper_default();
        c.can.base_id = 0x7ff;
        c.validate().unwrap();
        c.run.actuators = Placement::Can;
        assert_eq!(key_of(&c), "can.base_id");
    }

    #[test]
    fn periods_beyond_rk4_stability_are_refused_naming_the_mode() {
        let mut c = BenchConfig::paper_default();
        c.actuator.bandwidth_hz = 5.0; // below the Nyquist frequency at these periods
        c.run.period_us = 26_235;
        c.validate().unwrap();
        c.run.period_us = 26_300;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "run.period_us");
        let text = e.to_string();
        assert!(text.contains("wheel hop"), "{text}");
        assert!(text.contains("Hz"), "{text}");
        assert!(text.contains("26.235 ms"), "{text}");
        assert!(text.contains("`run.period_us` <= 26235"), "{text}");
    }

    #[test]
    fn actuator_limits_must_be_plausible() {
        for (edit, key) in [
            ((5e6, 2e5, 50.0), "actuator.max_force_n"),
            ((1.0, 2e5, 50.0), "actuator.max_force_n"),
            ((5e3, 5e7, 50.0), "actuator.max_slew_n_per_s"),
            ((5e3, 10.0, 50.0), "actuator.max_slew_n_per_s"),
            ((5e3, 2e5, 500.0), "actuator.bandwidth_hz"),
        ] {
            let mut c = BenchConfig::paper_default();
            (
                c.actuator.max_force_n,
                c.actuator.max_slew_n_per_s,
                c.actuator.bandwidth_hz,
            ) = edit;
            assert_eq!(key_of(&c), key, "{edit:?}");
        }
        // The rig's own limits and a 400 kN/s mis-configured rig are plausible.
        let mut c = BenchConfig::paper_default();
        c.actuator.max_slew_n_per_s = 4e5;
        c.validate().unwrap();
    }

    #[test]
    fn the_wheelbase_must_match_the_axle_distances() {
        let mut c = BenchConfig::paper_default();
        c.vehicle.wheelbase_m = Some(2.78 * 1.06);
        assert_eq!(key_of(&c), "vehicle.wheelbase_m");
        c.vehicle.wheelbase_m = Some(2.78 * 0.96);
        c.validate().unwrap();
    }

    #[test]
    fn bench_ids_are_bounded() {
        let mut c = BenchConfig::paper_default();
        c.run.bench_id = "a".repeat(MAX_BENCH_ID_LEN);
        c.validate().unwrap();
        c.run.bench_id = "a".repeat(150);
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "run.bench_id");
        assert!(e.to_string().contains("(150 characters)"), "{e}");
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
