//! Argument groups and parsers shared by several commands (`#[command(flatten)]`).

use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::cmd::child::{ChildError, RigProcess};
use crate::config::{BenchConfig, ModelSetup, PolicyName, MAX_TOML_BYTES, RUN_SECTIONS};
use crate::process::{self, CmdError};
use crate::rt::{apply_rt, RtObtained, RtRequest, SchedError, SchedulingOverrides};
use crate::transport::shm::exchange::Wire;
use crate::transport::shm::peer::{serve, PeerSpec, ServeEnd, ServeStats};
use crate::transport::shm::service::{PeerWait, Role};

/// The longest duration any command accepts, s: 1e7 s (116 days), the bound of
/// `run.duration_s`. Longer is a typo (and `1e12` s of cycles would never end).
pub const MAX_DURATION_S: f64 = 1e7;

/// A duration flag's value that is not a duration; the message quotes it. (The flag's
/// name is added by clap, which calls the parsers below.)
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DurationError {
    /// Not a number with a known unit.
    #[error("`{0}`: expected a duration like 60s, 500ms or 2m")]
    Syntax(String),
    /// Zero, negative or not finite.
    #[error("`{0}`: expected a positive duration")]
    NotPositive(String),
    /// Longer than [`MAX_DURATION_S`].
    #[error("`{0}`: expected at most {MAX_DURATION_S:e} s (116 days)")]
    TooLong(String),
}

/// A CAN ID flag's value that is not an 11-bit-sized number; the message quotes it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{text}`: expected a CAN id like 0x100: {source}")]
pub struct IdError {
    /// The value as given.
    pub text: String,
    /// Why it did not parse.
    pub source: std::num::ParseIntError,
}

/// [`parse_duration`] in seconds, for options kept as `f64` (`run --duration`).
pub fn parse_duration_s(s: &str) -> Result<f64, DurationError> {
    parse_duration(s).map(|d| d.as_secs_f64())
}

/// Parses `60s`, `500ms`, `2m`, `1h`, `250us`, `1.5` (seconds): positive and at most
/// [`MAX_DURATION_S`].
pub fn parse_duration(s: &str) -> Result<Duration, DurationError> {
    let s = s.trim();
    let (num, scale) = if let Some(n) = s.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = s.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1.0)
    } else if let Some(n) = s.strip_suffix('m') {
        (n, 60.0)
    } else if let Some(n) = s.strip_suffix('h') {
        (n, 3600.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| DurationError::Syntax(s.to_string()))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(DurationError::NotPositive(s.to_string()));
    }
    let secs = v * scale;
    if secs > MAX_DURATION_S {
        return Err(DurationError::TooLong(s.to_string()));
    }
    Ok(Duration::from_secs_f64(secs))
}

/// Parses a CAN ID or base ID given as `0x100` or `256`.
pub fn parse_id(s: &str) -> Result<u16, IdError> {
    let t = s.trim();
    let r = match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        Some(h) => u16::from_str_radix(h, 16),
        None => t.parse(),
    };
    r.map_err(|source| IdError {
        text: s.to_string(),
        source,
    })
}

/// Loads `path` (a file, or `-` for TOML on stdin, as [`load_config_arg`]) or, without
/// one, the built-in paper configuration.
pub fn load_config(path: Option<&Path>) -> Result<BenchConfig, CmdError> {
    match path {
        Some(p) => Ok(load_config_arg(p, None)?),
        None => Ok(BenchConfig::paper_default()),
    }
}

/// The bus side of every CAN command: the config and where on the bus the rig is.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CanBusArgs {
    /// Bench config: `[can]`, the `[actuator]` limits and `run.period_us` (default: the
    /// built-in paper config; `-` reads it from stdin).
    pub config: Option<PathBuf>,
    /// CAN interface (overrides `can.iface`).
    #[arg(long)]
    pub iface: Option<String>,
    /// Base CAN id, e.g. 0x100 (overrides `can.base_id`).
    #[arg(long, value_parser = parse_id)]
    pub base_id: Option<u16>,
}

impl CanBusArgs {
    /// The config with `--iface` and `--base-id` applied.
    pub fn resolve(&self) -> Result<BenchConfig, CmdError> {
        let mut cfg = load_config(self.config.as_deref())?;
        if let Some(i) = &self.iface {
            cfg.can.iface = i.clone();
            cfg.can.rig_iface = None;
        }
        if let Some(b) = self.base_id {
            cfg.can.base_id = b;
        }
        // Checked here whatever the topology: these commands all use the bus.
        cfg.validate_can().map_err(|e| {
            let e = match &self.config {
                Some(p) => e.in_file(p),
                None => e,
            };
            CmdError::refused(format!("{e} (with --iface/--base-id applied)"))
        })?;
        Ok(cfg)
    }
}

/// Which rig a CAN tool talks to, how to start an emulated one, and the operator's
/// `--arm` (`latency`, `slew-verify`, `watchdog-verify`: each commands the rig).
#[derive(Debug, Clone, clap::Args)]
pub struct CanTargetArgs {
    /// Config, interface and base id.
    #[command(flatten)]
    pub bus: CanBusArgs,
    /// Start `rig-sim` (same config) as a child process.
    #[arg(long)]
    pub spawn_rig: bool,
    /// Extra argument for the spawned rig-sim (repeatable), e.g. `--rig-arg=--noise-n=5`.
    #[arg(long = "rig-arg", allow_hyphen_values = true)]
    pub rig_args: Vec<String>,
    /// Longest wait for one answer, ms.
    #[arg(long, default_value_t = 100)]
    pub timeout_ms: u64,
    /// `--arm`: every command with a CAN target sends frames that move the rig.
    #[command(flatten)]
    pub arm: crate::cmd::arming::ArmArgs,
}

impl CanTargetArgs {
    /// The config with `--iface` and `--base-id` applied.
    pub fn resolve(&self) -> Result<BenchConfig, CmdError> {
        self.bus.resolve()
    }

    /// The real-rig guard of `command` on the rig interface of `cfg`: refuses (exit 2)
    /// a real or unclassifiable interface without `--arm`. `what` says what the
    /// command would do to the rig.
    pub fn check_rig(
        &self,
        command: &'static str,
        cfg: &BenchConfig,
        what: &str,
    ) -> Result<(), CmdError> {
        crate::cmd::arming::RigGuard::new(command, &self.arm).check_iface(cfg.can.rig_iface(), what)
    }

    /// With `--spawn-rig`, starts `rig-sim` on the resolved interface and base id with
    /// the same config and the `--rig-arg`s, and waits until it listens.
    pub fn spawn_rig(&self, cfg: &BenchConfig) -> Result<Option<RigProcess>, CmdError> {
        if !self.spawn_rig {
            return Ok(None);
        }
        if self.bus.config.as_deref() == Some(Path::new("-")) {
            // The child's stdin is not ours: it would read an empty config and emulate a
            // rig with other limits than the ones checked here.
            return Err(CmdError::refused(
                "--spawn-rig with the config on stdin (`-`): the rig-sim child cannot read it; give the config as a file",
            ));
        }
        let mut rig_args: Vec<String> = Vec::new();
        if let Some(c) = &self.bus.config {
            rig_args.push(c.display().to_string());
        }
        rig_args.extend([
            "--iface".into(),
            cfg.can.rig_iface().to_string(),
            "--base-id".into(),
            format!("{:#x}", cfg.can.base_id),
            "--quiet".into(),
        ]);
        rig_args.extend(self.rig_args.iter().cloned());
        spawn_self_rig(&rig_args).map(Some)
    }
}

/// Starts `rt-runner rig-sim ARGS…` from this executable and waits for its ready line.
pub fn spawn_self_rig(args: &[String]) -> Result<RigProcess, CmdError> {
    let exe = std::env::current_exe()
        .map_err(|e| CmdError::fault(format!("cannot find my own executable: {e}")))?;
    RigProcess::spawn(&exe, args, Duration::from_secs(20)).map_err(|e| match e {
        ChildError::Interrupted(_) => CmdError::interrupted(e.to_string()),
        _ => CmdError::fault(e.to_string()),
    })
}

/// The options of a process that answers a runner over iceoryx2 (`controller`,
/// `shm-rig`).
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    /// Bench config (TOML): the same file the runner uses (`-` reads it from stdin).
    pub config: PathBuf,
    /// Bench id, overriding `run.bench_id`.
    #[arg(long)]
    pub bench_id: Option<String>,
    /// Scheduling policy (default: the config's; `deadline` runs as `fifo`).
    #[arg(long, value_enum)]
    pub policy: Option<PolicyName>,
    /// SCHED_FIFO priority (default: one below `scheduling.priority`, so the runner
    /// always wins a CPU).
    #[arg(long)]
    pub priority: Option<i32>,
    /// Pin to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
}

impl PeerArgs {
    /// The config (a file, or `-` for TOML on stdin; relative paths then resolve against
    /// the working directory) with `--bench-id` applied, and its resolved model. Any
    /// error is a refusal to start.
    pub fn load(&self) -> Result<(BenchConfig, ModelSetup), CmdError> {
        let cfg = load_config_arg(&self.config, self.bench_id.as_deref())?;
        // A peer always uses shared memory, whatever the config's topology says.
        cfg.validate_shm()
            .map_err(|e| CmdError::refused(e.to_string()))?;
        let setup = cfg
            .model_setup()
            .map_err(|e| CmdError::refused(e.to_string()))?;
        Ok((cfg, setup))
    }

    /// The scheduling a peer asks for: FIFO one priority below the runner's, so a peer
    /// spinning in its window can never keep the runner off a CPU; SCHED_OTHER when the
    /// runner is configured so. A peer never insists on real time: the runner does.
    pub fn rt_request(&self, cfg: &BenchConfig) -> RtRequest {
        peer_rt_request(cfg, self.policy, self.priority, self.cpu)
    }

    /// What this peer serves for `role`, with the config's timeouts and wait windows.
    pub fn spec(
        &self,
        cfg: &BenchConfig,
        setup: &ModelSetup,
        role: Role,
        services: (String, String),
        fingerprint: u64,
        spin: bool,
    ) -> PeerSpec {
        PeerSpec {
            bench_id: cfg.run.bench_id.clone(),
            role,
            request_service: services.0,
            answer_service: services.1,
            fingerprint,
            fields: match role {
                Role::Rig => crate::transport::shm::wire::rig_fields(cfg),
                _ => crate::transport::shm::wire::controller_fields(setup),
            },
            connect_timeout_ns: cfg.shm.connect_timeout_ms * 1_000_000,
            runner_timeout_ns: cfg.shm.peer_timeout_ms * 1_000_000,
            wait: PeerWait::new(
                spin,
                cfg.run.period_us * 1000,
                cfg.shm.spin_lead_us * 1000,
                cfg.shm.answer_budget_us * 1000,
            ),
        }
    }

    /// Serves `spec` until the runner stops us, dies, or a signal arrives: the
    /// scheduling of this thread, then [`serve`] (the stop handlers are `cli::main`'s).
    pub fn serve<Req: Wire, Ans: Wire>(
        &self,
        tag: &str,
        cfg: &BenchConfig,
        spec: &PeerSpec,
        answer: impl FnMut(&Req, u64) -> Ans,
    ) -> (ServeEnd, ServeStats) {
        let rt_req = self.rt_request(cfg);
        serve(
            spec,
            || -> Result<(), PeerRtError> {
                let rt = apply_peer_rt(&rt_req)?;
                crate::process::stderr_line(format_args!(
                    "{tag}: bench '{}', waiting for the runner; {rt}",
                    spec.bench_id
                ));
                Ok(())
            },
            process::stop_flag(),
            answer,
        )
    }
}

/// Why a config given on the command line could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigArgError {
    /// A stop signal arrived while waiting for the config on stdin: a stop (exit 128 + N, 130 for SIGINT),
    /// not a refusal.
    #[error("stopped by a signal while reading the config from stdin")]
    Interrupted,
    /// The config could not be read or is not valid; the message names the key or file.
    #[error("{0}")]
    Invalid(String),
}

impl From<ConfigArgError> for CmdError {
    fn from(e: ConfigArgError) -> Self {
        match e {
            ConfigArgError::Interrupted => CmdError::interrupted(e.to_string()),
            ConfigArgError::Invalid(m) => CmdError::refused(m),
        }
    }
}

/// Loads a config given on the command line: a file, or `-` for TOML on stdin (relative
/// paths then resolve against the working directory); `bench_id` overrides
/// `run.bench_id`. A FIFO, a device or an oversized file is refused (see
/// [`crate::config::read_input_file`]); stdin is read only when asked for with `-`, at most
/// [`MAX_TOML_BYTES`], and a stop signal while waiting for it ends the wait.
pub fn load_config_arg(path: &Path, bench_id: Option<&str>) -> Result<BenchConfig, ConfigArgError> {
    let invalid = |e: String| ConfigArgError::Invalid(e);
    let mut cfg = if path == Path::new("-") {
        load_config_text(&read_stdin_text(MAX_TOML_BYTES, "config")?)?
    } else {
        BenchConfig::load(path).map_err(|e| invalid(e.to_string()))?
    };
    if let Some(id) = bench_id {
        cfg.run.bench_id = id.to_string();
        cfg.validate().map_err(|e| invalid(e.to_string()))?;
    }
    Ok(cfg)
}

/// A config read from stdin: its relative paths resolve against the working directory,
/// and an error says where the config came from.
pub(crate) fn load_config_text(text: &str) -> Result<BenchConfig, ConfigArgError> {
    BenchConfig::from_toml(text, Path::new("."))
        .map_err(|e| ConfigArgError::Invalid(format!("{e} (config read from stdin)")))
}

/// The config of `rt-runner run` (a file or `-`): loaded as [`load_config_arg`] does, and
/// refused unless it has every section in [`RUN_SECTIONS`]. A stop signal while reading
/// it is exit 128 + N (130 for SIGINT), any other problem a refusal.
pub fn load_run_config(path: &Path) -> Result<BenchConfig, CmdError> {
    let cfg = load_config_arg(path, None)?;
    check_run_config(&cfg)?;
    Ok(cfg)
}

/// What `run` checks of a loaded config beyond its validation: every section in
/// [`RUN_SECTIONS`], and a period no shorter than the measured minimum on this machine
/// (also each step of `rt-runner test`).
pub fn check_run_config(cfg: &BenchConfig) -> Result<(), CmdError> {
    cfg.require_sections("run", RUN_SECTIONS)
        .map_err(|e| CmdError::refused(e.to_string()))?;
    let (min_us, cycle_ns) =
        crate::offline::measured_min_period(cfg).map_err(|e| CmdError::refused(e.to_string()))?;
    if cfg.run.period_us < min_us {
        let e = crate::config::ConfigError::new(
            "run.period_us",
            format!(
                "= {}: below the measured minimum of {min_us} µs on this machine (one in-process cycle takes {:.1} µs here; a period needs {}× that, and at least {} µs for the wake-up)",
                cfg.run.period_us,
                cycle_ns as f64 / 1e3,
                crate::offline::MIN_PERIOD_CYCLE_FACTOR,
                crate::offline::MIN_PERIOD_FLOOR_US
            ),
        );
        let e = match &cfg.source_path {
            Some(p) => e.in_file(p),
            None => e,
        };
        return Err(CmdError::refused(e.to_string()));
    }
    Ok(())
}

/// Reads stdin to its end as UTF-8, at most `limit` bytes, polling the stop flag every
/// 50 ms while nothing arrives (a plain read would block a signalled process forever,
/// since the stop handlers restart interrupted reads). `what` (`config`, `study file`)
/// names the expected TOML in the messages.
pub(crate) fn read_stdin_text(limit: u64, what: &str) -> Result<String, ConfigArgError> {
    let mut bytes = Vec::new();
    let mut chunk = [0u8; 64 * 1024];
    loop {
        if process::stop_requested() {
            return Err(ConfigArgError::Interrupted);
        }
        let mut pfd = libc::pollfd {
            fd: libc::STDIN_FILENO,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd.
        let r = unsafe { libc::poll(&mut pfd, 1, 50) };
        if r < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(ConfigArgError::Invalid(format!(
                "cannot read the {what} from stdin: {e}"
            )));
        }
        if r == 0 {
            continue;
        }
        // Readable or hung up: read() returns data, 0 at the end, or an error.
        let n = match std::io::stdin().lock().read(&mut chunk) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => {
                return Err(ConfigArgError::Invalid(format!(
                    "cannot read the {what} from stdin: {e}"
                )))
            }
        };
        if n == 0 {
            break;
        }
        bytes.extend_from_slice(&chunk[..n]);
        if bytes.len() as u64 > limit {
            return Err(ConfigArgError::Invalid(format!(
                "the {what} on stdin is larger than {limit} bytes ({} MiB): expected a TOML {what}",
                limit >> 20
            )));
        }
    }
    String::from_utf8(bytes).map_err(|e| {
        ConfigArgError::Invalid(format!(
            "the {what} on stdin is not UTF-8 text (invalid byte at offset {})",
            e.utf8_error().valid_up_to()
        ))
    })
}

/// The scheduling of a peer process (see [`PeerArgs::rt_request`]).
pub fn peer_rt_request(
    cfg: &BenchConfig,
    policy: Option<PolicyName>,
    priority: Option<i32>,
    cpu: Option<usize>,
) -> RtRequest {
    let policy = match policy.unwrap_or(cfg.scheduling.policy) {
        // A controller spinning in its window would overrun a SCHED_DEADLINE runtime.
        PolicyName::Deadline => PolicyName::Fifo,
        p => p,
    };
    let section = crate::config::SchedulingSection {
        require_rt: false,
        cpu: None,
        ..cfg.scheduling.clone()
    };
    RtRequest::from_scheduling(
        &section,
        cfg.run.period_us,
        &SchedulingOverrides {
            policy: Some(policy),
            priority: Some(priority.unwrap_or((cfg.scheduling.priority - 1).max(1))),
            cpu,
            require_rt: false,
        },
    )
}

/// A peer's scheduling could not be applied.
#[derive(Debug, thiserror::Error)]
#[error("scheduling: {0}")]
pub struct PeerRtError(#[from] pub SchedError);

/// Applies `req` to the calling thread and sets a 1 ns timer slack, so the spin window
/// opens when planned even under SCHED_OTHER (default slack 50 µs).
pub fn apply_peer_rt(req: &RtRequest) -> Result<RtObtained, PeerRtError> {
    // SAFETY: prctl with an integer argument; no memory involved.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    Ok(apply_rt(req)?)
}

/// `run --live`: the Foxglove live view (see `crate::live` and docs/safety.md).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LiveArgs {
    /// Serve the live view (Foxglove WebSocket) at ADDR while the run goes: loopback
    /// only unless --live-public.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = crate::live::DEFAULT_ADDR)]
    pub live: Option<std::net::SocketAddr>,
    /// Samples per second on each per-cycle live channel (each window's min and max go
    /// on TOPIC/envelope).
    #[arg(long, value_name = "HZ", default_value_t = crate::live::DEFAULT_RATE_HZ,
          requires = "live")]
    pub live_rate_hz: f64,
    /// Allow a non-loopback --live address (needs --live-token-file).
    #[arg(long, requires = "live")]
    pub live_public: bool,
    /// A file holding the token every live client must present (`?token=` in the URL
    /// or `Authorization: Bearer`); clients without it are refused before anything is
    /// advertised.
    #[arg(long, value_name = "FILE", requires = "live")]
    pub live_token_file: Option<PathBuf>,
    /// Serve the live view over TLS (`wss://`, same port) with this PEM certificate chain
    /// (the server's certificate first). Needs --live-tls-key.
    #[arg(long, value_name = "PEM", requires = "live")]
    pub live_tls_cert: Option<PathBuf>,
    /// The PEM private key of --live-tls-cert's certificate (PKCS#8, PKCS#1 or SEC1).
    #[arg(long, value_name = "PEM", requires = "live")]
    pub live_tls_key: Option<PathBuf>,
    /// Make a short whitelist of parameters writable while running (controller.kp/ki/kd,
    /// live.output_scale, and actuator.max_force_n / max_slew_n_per_s, which may only be
    /// lowered); every change is checked by the config validator and written to
    /// `/params`. Needs --live and --live-token-file.
    #[arg(long)]
    pub live_tune: bool,
}

impl LiveArgs {
    /// The live view's options, or `None` without `--live`.
    ///
    /// # Errors
    /// A token file that cannot be read or is empty, naming the flag and the file; one
    /// of `--live-tls-cert`/`--live-tls-key` without the other, or a PEM file that cannot
    /// be read, holds no certificate or key, or a key that is not the certificate's.
    pub fn options(&self) -> Result<Option<crate::live::LiveOptions>, CmdError> {
        if self.live_tune && (self.live.is_none() || self.live_token_file.is_none()) {
            return Err(CmdError::refused(
                "--live-tune needs --live and --live-token-file: parameters are never writable without a token",
            ));
        }
        let Some(addr) = self.live else {
            return Ok(None);
        };
        let token = match &self.live_token_file {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| {
                    CmdError::refused(format!("--live-token-file {}: {e}", p.display()))
                })?;
                let t = text.trim().to_owned();
                if t.len() < 16 || t.chars().any(|c| c.is_whitespace() || c == '&' || c == '#') {
                    return Err(CmdError::refused(format!(
                        "--live-token-file {}: expected one token of at least 16 characters, without spaces, `&` or `#`",
                        p.display()
                    )));
                }
                Some(t)
            }
            None => None,
        };
        let mut gate = crate::live::GateOptions {
            public: self.live_public,
            token,
            ..Default::default()
        };
        // Before anything else is read or claimed: a public address is refused first.
        gate.check(addr)
            .map_err(|e| CmdError::refused(e.to_string()))?;
        // Both TLS files or neither, read and checked now: nothing runs with a bad one.
        gate.tls = match (&self.live_tls_cert, &self.live_tls_key) {
            (Some(cert), Some(key)) => Some(
                crate::live::load_server_config(cert, key)
                    .map_err(|e| CmdError::refused(e.to_string()))?,
            ),
            (None, None) => None,
            (Some(_), None) => {
                return Err(CmdError::refused(
                    "--live-tls-cert needs --live-tls-key: the certificate's private key",
                ))
            }
            (None, Some(_)) => {
                return Err(CmdError::refused(
                    "--live-tls-key needs --live-tls-cert: the certificate it is the key of",
                ))
            }
        };
        Ok(Some(crate::live::LiveOptions {
            addr,
            rate_hz: self.live_rate_hz,
            gate,
            tune: self.live_tune,
        }))
    }
}
