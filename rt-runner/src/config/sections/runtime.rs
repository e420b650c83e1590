//! The sections of a run's real-time side: `[scheduling]`, `[log]` and `[safety]`.

use controller::TripAction;
use serde::Deserialize;

/// Scheduling policy name in config and on the CLI.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, clap::ValueEnum, schemars::JsonSchema,
)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum WakeName {
    /// clock_nanosleep(TIMER_ABSTIME) on an absolute grid.
    #[default]
    AbsoluteSleep,
    /// sched_yield at the end of each SCHED_DEADLINE job.
    DeadlineYield,
}

/// What to do on overruns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum OverrunName {
    /// Stay on the grid and count missed cycles.
    #[default]
    Skip,
    /// Stop (safe state) after `abort_after` consecutive overruns.
    Abort,
}

/// `[scheduling]`.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum LogErrorAction {
    /// Go to the safe state (reason `log_failed`, exit 1): no run without its record.
    #[default]
    Stop,
    /// Run on without a log; the report and the exit code (1) still say it failed.
    Continue,
}

/// MCAP chunk compression in config.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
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
    /// `[safety.delay_margin]`: the live loop-delay check against the designed loop's
    /// delay margin (issue 25 item 4).
    pub delay_margin: DelayMarginSection,
}

/// `[safety.delay_margin]`: a measured extra loop delay (over CAN or shm: the answers'
/// round trip beyond what the design assumed, docs/safety.md "Loop delay") beyond
/// `share` × the designed loop's delay margin (`rt-runner margins`), for `persistence_ms`,
/// trips `delay_margin`. Without a margin (passive, "none up to N cycles", or a design
/// the margin scan refuses) and in process (no link, no delay measured) it never trips.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DelayMarginSection {
    /// Share of the delay margin the measured extra loop delay may reach, in (0, 1]
    /// (default 0.5: half the margin).
    pub share: f64,
    /// Persistence, ms (as every `[safety]` detector's `*_ms`; default 0: the first
    /// measured one trips). A loop delay beyond one cycle cannot last over a link that
    /// pairs answers strictly: each late answer delays the next command, until the
    /// answers miss their cycle and the feedback timeout takes over, so a long
    /// persistence would never see it (docs/safety.md, "Loop delay").
    pub persistence_ms: f64,
    /// Action (default `ramp`).
    pub action: TripAction,
}

impl Default for DelayMarginSection {
    fn default() -> Self {
        Self {
            share: 0.5,
            persistence_ms: 0.0,
            action: TripAction::Ramp,
        }
    }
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
            delay_margin: DelayMarginSection::default(),
        }
    }
}

/// Why an interlock tripped: one detector of the supervisor. Defined with the `[safety]`
/// section that configures it, so that validation and the supervisor share one table of
/// what each detector may do ([`TripReason::allowed_actions`]); the supervisor re-exports
/// it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TripReason {
    /// The rig never became ready within `safety.connect_timeout_ms`.
    RigNotReady,
    /// The measured force at enable was above `safety.enable_force_tolerance_n`, or not
    /// a number.
    EnableForce,
    /// We command Force and the rig reports Disabled, SafeRamp, not enabled, or a
    /// SafeState/Fault heartbeat.
    RigState,
    /// We command Disabled and the rig reports Force.
    ModeLie,
    /// Piston stroke beyond `safety.stroke_limit_m`, or the rig's overtravel bit.
    Stroke,
    /// The simulated suspension deflection beyond the bump-stop travel.
    SuspensionTravel,
    /// Measured force outside the following-error band around the expected force.
    FollowingError,
    /// Measured force beyond the force limit plus margin.
    ForceLimit,
    /// Hydraulic pressure not High while force is commanded.
    Pressure,
    /// The rig's e-stop chain opened.
    Estop,
    /// The rig's heartbeat is older than `safety.rig_heartbeat_timeout_ms`, or stuck.
    RigWatchdog,
    /// The plant state is non-finite or outside its physical envelope.
    PlantDiverged,
    /// An operator asked for a stop from the live view (`run --live`, the `/bench/stop`
    /// service): the same safe ramp as SIGINT, recorded with the client's address.
    OperatorStop,
    /// The measured extra loop delay beyond `safety.delay_margin.share` of the designed
    /// loop's delay margin.
    DelayMargin,
}

impl TripReason {
    /// Every detector, in the order of docs/safety.md's table of allowed actions.
    pub const ALL: [TripReason; 14] = [
        TripReason::Stroke,
        TripReason::SuspensionTravel,
        TripReason::FollowingError,
        TripReason::ForceLimit,
        TripReason::Pressure,
        TripReason::RigState,
        TripReason::ModeLie,
        TripReason::Estop,
        TripReason::RigWatchdog,
        TripReason::PlantDiverged,
        TripReason::RigNotReady,
        TripReason::EnableForce,
        TripReason::OperatorStop,
        TripReason::DelayMargin,
    ];

    /// Machine name, for `/fault`, the summary and the exit reason.
    pub fn as_str(self) -> &'static str {
        match self {
            TripReason::RigNotReady => "rig_not_ready",
            TripReason::EnableForce => "enable_force",
            TripReason::RigState => "rig_state",
            TripReason::ModeLie => "rig_mode_lie",
            TripReason::Stroke => "stroke",
            TripReason::SuspensionTravel => "suspension_travel",
            TripReason::FollowingError => "following_error",
            TripReason::ForceLimit => "force_limit",
            TripReason::Pressure => "pressure",
            TripReason::Estop => "estop",
            TripReason::RigWatchdog => "rig_watchdog",
            TripReason::PlantDiverged => "plant_diverged",
            TripReason::OperatorStop => "operator_stop",
            TripReason::DelayMargin => "delay_margin",
        }
    }

    /// The `[safety]` key that sets this detector's action; `None` for the detectors
    /// whose action is fixed.
    pub fn action_key(self) -> Option<&'static str> {
        Some(match self {
            TripReason::Stroke => "safety.stroke_action",
            TripReason::SuspensionTravel => "safety.suspension_travel_action",
            TripReason::FollowingError => "safety.following_error_action",
            TripReason::ForceLimit => "safety.force_limit_action",
            TripReason::Pressure => "safety.pressure_action",
            TripReason::RigState => "safety.rig_state_action",
            TripReason::Estop => "safety.estop_action",
            TripReason::RigWatchdog => "safety.rig_heartbeat_action",
            TripReason::DelayMargin => "safety.delay_margin.action",
            TripReason::ModeLie
            | TripReason::PlantDiverged
            | TripReason::RigNotReady
            | TripReason::EnableForce
            | TripReason::OperatorStop => return None,
        })
    }

    /// The actions this detector may take, mildest first; for a fixed detector its one
    /// action. The one table: config validation refuses anything else, naming the key,
    /// the supervisor refuses to be built with anything else, and docs/safety.md
    /// ("Allowed actions per detector", with the reasons) is checked against it.
    ///
    /// `indicate` is refused wherever the docs promise a latch (the rig left force
    /// control, its e-stop opened, we cannot hear it, it lies about its mode, it has no
    /// pressure); `hold` wherever a frozen force keeps the hazard (the piston past its
    /// stroke, a force beyond the rating, no pressure to hold with, a rig we cannot hear
    /// or that no longer follows us).
    pub fn allowed_actions(self) -> &'static [TripAction] {
        use TripAction::{Disable, Hold, Indicate, Ramp};
        match self {
            // A loop that may go unstable: `hold` freezes the command and so opens the
            // loop, which is safe; `indicate` keeps a commissioning run going.
            TripReason::SuspensionTravel | TripReason::FollowingError | TripReason::DelayMargin => {
                &[Indicate, Hold, Ramp, Disable]
            }
            TripReason::Stroke | TripReason::ForceLimit => &[Indicate, Ramp, Disable],
            TripReason::Pressure | TripReason::RigWatchdog => &[Ramp, Disable],
            TripReason::RigState
            | TripReason::ModeLie
            | TripReason::Estop
            | TripReason::RigNotReady
            | TripReason::EnableForce => &[Disable],
            TripReason::PlantDiverged | TripReason::OperatorStop => &[Ramp],
        }
    }

    /// `Err` with the key and the allowed set when `action` is not allowed for this
    /// detector.
    pub fn check_action(self, action: TripAction) -> Result<(), super::ConfigError> {
        let allowed = self.allowed_actions();
        if allowed.contains(&action) {
            return Ok(());
        }
        let names: Vec<String> = allowed.iter().map(|a| format!("\"{a}\"")).collect();
        Err(super::ConfigError::new(
            self.action_key().unwrap_or(self.as_str()),
            format!(
                "= \"{action}\": not allowed for the {} detector; expected {} \
                 (docs/safety.md, \"Allowed actions per detector\")",
                self.as_str(),
                names.join(" or ")
            ),
        ))
    }
}

impl SafetySection {
    /// Each detector with a configurable action, and the action configured.
    pub fn actions(&self) -> [(TripReason, TripAction); 9] {
        [
            (TripReason::Stroke, self.stroke_action),
            (TripReason::SuspensionTravel, self.suspension_travel_action),
            (TripReason::FollowingError, self.following_error_action),
            (TripReason::ForceLimit, self.force_limit_action),
            (TripReason::Pressure, self.pressure_action),
            (TripReason::RigState, self.rig_state_action),
            (TripReason::Estop, self.estop_action),
            (TripReason::RigWatchdog, self.rig_heartbeat_action),
            (TripReason::DelayMargin, self.delay_margin.action),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BenchConfig;

    const ACTIONS: [TripAction; 4] = [
        TripAction::Indicate,
        TripAction::Hold,
        TripAction::Ramp,
        TripAction::Disable,
    ];

    /// The section with `reason`'s action set to `action`.
    fn with_action(reason: TripReason, action: TripAction) -> SafetySection {
        let mut s = SafetySection::default();
        let field = match reason {
            TripReason::Stroke => &mut s.stroke_action,
            TripReason::SuspensionTravel => &mut s.suspension_travel_action,
            TripReason::FollowingError => &mut s.following_error_action,
            TripReason::ForceLimit => &mut s.force_limit_action,
            TripReason::Pressure => &mut s.pressure_action,
            TripReason::RigState => &mut s.rig_state_action,
            TripReason::Estop => &mut s.estop_action,
            TripReason::RigWatchdog => &mut s.rig_heartbeat_action,
            TripReason::DelayMargin => &mut s.delay_margin.action,
            _ => unreachable!("{reason:?} has no key"),
        };
        *field = action;
        s
    }

    #[test]
    fn the_documented_latches_refuse_indicate_naming_the_key() {
        // Independent of the table: what the issue and docs/safety.md promise.
        for (reason, key) in [
            (TripReason::Estop, "safety.estop_action"),
            (TripReason::RigState, "safety.rig_state_action"),
            (TripReason::RigWatchdog, "safety.rig_heartbeat_action"),
            (TripReason::Pressure, "safety.pressure_action"),
        ] {
            let cfg = BenchConfig {
                safety: with_action(reason, TripAction::Indicate),
                ..BenchConfig::paper_default()
            };
            let e = cfg.validate().expect_err(key);
            assert_eq!(e.key, key);
            assert!(e.message.contains("= \"indicate\""), "{e}");
            assert!(e.message.contains("expected"), "{e}");
        }
        assert_eq!(TripReason::ModeLie.allowed_actions(), [TripAction::Disable]);
    }

    #[test]
    fn every_action_of_every_key_is_accepted_exactly_when_allowed() {
        let mut refused = 0;
        for reason in TripReason::ALL {
            let Some(key) = reason.action_key() else {
                assert_eq!(reason.allowed_actions().len(), 1, "{reason:?} is fixed");
                continue;
            };
            for action in ACTIONS {
                let cfg = BenchConfig {
                    safety: with_action(reason, action),
                    ..BenchConfig::paper_default()
                };
                match cfg.validate() {
                    Ok(()) => assert!(reason.allowed_actions().contains(&action)),
                    Err(e) => {
                        assert!(!reason.allowed_actions().contains(&action), "{e}");
                        assert_eq!(e.key, key);
                        for a in reason.allowed_actions() {
                            assert!(e.message.contains(&format!("\"{a}\"")), "{e}");
                        }
                        refused += 1;
                    }
                }
            }
        }
        // stroke, force_limit: hold; pressure, watchdog: indicate, hold; rig_state,
        // estop: all but disable.
        assert_eq!(refused, 12);
        // The defaults are allowed.
        assert!(BenchConfig::paper_default().validate().is_ok());
    }

    #[test]
    fn the_docs_table_of_allowed_actions_is_the_code() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/safety.md");
        let text = std::fs::read_to_string(path).unwrap();
        let begin = text
            .find("<!-- allowed-actions:begin -->")
            .expect("begin marker");
        let end = text
            .find("<!-- allowed-actions:end -->")
            .expect("end marker");
        let rows: Vec<Vec<String>> = text[begin..end]
            .lines()
            .filter(|l| l.starts_with("| `"))
            .map(|l| {
                l.trim_matches('|')
                    .split(" | ")
                    .map(|c| c.trim().to_string())
                    .collect()
            })
            .collect();
        let tick = |s: &str| format!("`{s}`");
        let expected: Vec<[String; 3]> = TripReason::ALL
            .iter()
            .map(|r| {
                let key = r.action_key().map_or("none (fixed)".to_string(), tick);
                let allowed: Vec<String> = r
                    .allowed_actions()
                    .iter()
                    .map(|a| tick(a.as_str()))
                    .collect();
                [tick(r.as_str()), key, allowed.join(", ")]
            })
            .collect();
        let got: Vec<[String; 3]> = rows
            .iter()
            .map(|r| [r[0].clone(), r[1].clone(), r[2].clone()])
            .collect();
        assert_eq!(
            got, expected,
            "docs/safety.md's table differs from the code"
        );
    }
}
