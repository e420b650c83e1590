//! MCAP run log: a logger thread that turns [`LogMessage`]s into JSON messages in an MCAP file.
//!
//! # Threads
//!
//! The real-time thread only ever calls [`LogSink::push`]: a `try_send` of a `Copy` record into a
//! bounded [`crossbeam_channel`]. JSON formatting, chunk compression and file I/O all happen on
//! the logger thread that owns the [`mcap::Writer`]. When the channel is full the record is
//! dropped and counted; the count is written into the file (periodic `/logger/status` messages,
//! the `/summary` message and the `halfcar-hil` metadata record).
//!
//! The logger thread never blocks on the channel: it polls with `try_recv` and sleeps
//! [`POLL_INTERVAL`] when idle. A blocking receiver would register itself in the channel's waker,
//! and every `try_send` from the real-time thread would then take the waker's mutex and issue a
//! futex wake; with a polling receiver `push` is a few atomics and a memcpy.
//!
//! # Channels
//!
//! Every channel has a JSON Schema (schema encoding `jsonschema`, message encoding `json`).
//! The five per-cycle channels ([`PER_CYCLE_TOPICS`]) get exactly one message per
//! [`CycleRecord`], each with a `cycle` field and `log_time = publish_time` = the record's
//! wall time (see *Time* below); `/timing`, `/fault` and `/can/frames` also carry the
//! record's `t_mono_ns`.
//!
//! | topic | content |
//! |---|---|
//! | `/plant/state` | body/wheel positions and velocities, body acceleration, `sim_time_s` |
//! | `/road/input` | `y1_m`, `y2_m` |
//! | `/controller` | `front`/`rear`: `error_mps`, `p_n`, `i_n`, `d_n`, `command_n` |
//! | `/actuator` | `front`/`rear`: `commanded_n`, `measured_n`, `enabled` |
//! | `/timing` | `wake_latency_ns`, `exec_ns`, `period_ns`, `overrun` |
//! | `/fault` | [`FaultRecord`] |
//! | `/can/frames` | [`RawCanRecord`], `data` holds only the first `dlc` bytes |
//! | `/logger/status` | drop and write counters, written just before each periodic flush |
//! | `/summary` | one message at [`McapLogger::finish`] |
//!
//! # Time
//!
//! `log_time` is in ns since the Unix epoch, so Foxglove shows the real date and a log lines
//! up with the rig's own data. Records carry `CLOCK_MONOTONIC` times; the logger reads the
//! wall clock once, at start, between two monotonic reads ([`ClockAnchor::measure`], through
//! [`LoggerOptions::wall_clock`]), and every `log_time` is that anchor's wall time plus the
//! monotonic time elapsed since it. A wall-clock step during the run (NTP, `date -s`) therefore
//! moves nothing and never reorders the log. The metadata record says how good the anchor is:
//! `time_base`, `clock.*` (source, the bracket, `adjtimex`'s synchronisation and error).
//!
//! Floats are written in shortest round-trip form; NaN and ±∞ have no JSON representation and
//! are written as `null`, which is why every float property has type `["number", "null"]`.
//!
//! # Crash safety
//!
//! The logger closes the current chunk (and hands it to the OS) at least once per
//! [`LoggerOptions::flush_interval`] whenever anything was written, and whenever a chunk reaches
//! [`LoggerOptions::chunk_size`]. Chunks are only closed between records, so a chunk always holds
//! whole cycles. After a SIGKILL everything up to the last closed chunk is readable by a
//! streaming reader (the file then lacks the summary section, `/summary` and the metadata
//! record); `tests/python/check_mcap.py --truncated` checks such a file. Data reaches the page
//! cache, not the disk, before [`McapLogger::finish`] (which `fsync`s): a kernel crash or power
//! loss can lose more.
//!
//! **Loss bound after SIGKILL.** A record pushed at time t is in a closed chunk by
//! t + `flush_interval` + [`POLL_INTERVAL`] + the time to encode the records queued before it
//! (about 2 µs per cycle record with serde_json, 1.5 µs with the former encoder), so a
//! SIGKILL loses at most the last `flush_interval` plus a
//! few milliseconds of records: with `log.flush_interval_ms = 100` (the default of `run`),
//! about 100 cycles at 1 kHz. `tests/mcap_sigkill.rs` measures it.
//!
//! # Never clobbered
//!
//! With [`LoggerOptions::write_partial`] (what `rt-runner run` uses) the file is written as
//! `NAME.partial` and renamed to `NAME` only once [`McapLogger::finish`] completed and synced
//! it, so a crashed, killed or failed run never leaves a half-written file under the final
//! name, and never replaces an earlier finished log with one. [`PendingLog`] sets everything
//! up without creating any file, so a run that is refused (no controller, a config mismatch,
//! no real-time policy) creates nothing; [`LogTarget`](file::LogTarget) is the exclusive
//! lock and the checks `run` makes on the path before it starts.
//!
//! # Write failures
//!
//! The logger thread stops at the first failed write (a full disk, an I/O error) and raises
//! [`LogSink::failed`], which the real-time loop reads once per cycle (`log.on_error`); what
//! was written up to the last closed chunk stays readable as a truncated file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TryRecvError, TrySendError};
use serde_json::Value;

pub mod file;
pub(crate) mod json;
mod schema;
mod writer;

use self::json::{
    encode_actuator, encode_can, encode_controller, encode_counters, encode_fault, encode_params,
    encode_plant_state, encode_road, encode_timing, Counters, JsonBuf,
};
use self::writer::WriterState;
use crate::log::record::LogMessage;
use crate::log::split::SplitOptions;
use crate::rt::clock::{clock_ns, ClockAnchor, SystemClock, WallClock};

/// The logger's encoder of the five per-cycle messages, outside the logger thread: test
/// support for `benches/mcap_logger.rs`, which times it against the former encoder.
#[cfg(feature = "testing")]
pub struct CycleEncoder(JsonBuf);

#[cfg(feature = "testing")]
impl Default for CycleEncoder {
    fn default() -> Self {
        CycleEncoder(JsonBuf::new())
    }
}

#[cfg(feature = "testing")]
impl CycleEncoder {
    /// Encodes `c` as the logger does and hands each message's JSON to `out`, in
    /// [`PER_CYCLE_TOPICS`] order.
    pub fn encode(&mut self, c: &crate::log::record::CycleRecord, mut out: impl FnMut(&[u8])) {
        let encoders: [fn(&mut JsonBuf, &crate::log::record::CycleRecord); 5] = [
            encode_plant_state,
            encode_road,
            encode_controller,
            encode_actuator,
            encode_timing,
        ];
        for encode in encoders {
            encode(&mut self.0, c);
            out(self.0.bytes());
        }
    }
}

/// Topic of the per-cycle plant state.
pub const TOPIC_PLANT_STATE: &str = "/plant/state";
/// Topic of the per-cycle road input.
pub const TOPIC_ROAD_INPUT: &str = "/road/input";
/// Topic of the per-cycle controller internals.
pub const TOPIC_CONTROLLER: &str = "/controller";
/// Topic of the per-cycle actuator forces.
pub const TOPIC_ACTUATOR: &str = "/actuator";
/// Topic of the per-cycle timing.
pub const TOPIC_TIMING: &str = "/timing";
/// Topic of fault and safety events.
pub const TOPIC_FAULT: &str = "/fault";
/// Topic of raw CAN frames.
pub const TOPIC_CAN_FRAMES: &str = "/can/frames";
/// Topic of the logger's own periodic counters.
pub const TOPIC_LOGGER_STATUS: &str = "/logger/status";
/// Topic of the single end-of-run summary message.
pub const TOPIC_SUMMARY: &str = "/summary";
/// Topic of the live view's parameter set requests (`--live-tune`), accepted or refused.
pub const TOPIC_PARAMS: &str = "/params";
/// Topics that carry exactly one message per logged cycle.
pub const PER_CYCLE_TOPICS: [&str; 5] = [
    TOPIC_PLANT_STATE,
    TOPIC_ROAD_INPUT,
    TOPIC_CONTROLLER,
    TOPIC_ACTUATOR,
    TOPIC_TIMING,
];
/// Name of the metadata record written by [`McapLogger::finish`].
pub const METADATA_NAME: &str = "halfcar-hil";
/// Name of the attachment holding [`LoggerOptions::config_toml`].
pub const CONFIG_ATTACHMENT_NAME: &str = "config.toml";

/// What the logger thread hands on beside the file: the live view
/// (`crate::live`). It runs on the logger thread, after each record was written, so it
/// never touches the real-time thread; it may allocate, but must not block.
pub trait RecordTap: Send {
    /// Once, before the first record: the clock anchor the file's `log_time`s derive from,
    /// so the tap can stamp what it publishes on the same (epoch) time base.
    fn start(&mut self, _anchor: &crate::rt::clock::ClockAnchor) {}
    /// One record, just written to the file.
    fn record(&mut self, msg: &LogMessage);
    /// Once per pass of the logger's loop (at least every [`POLL_INTERVAL`] while idle),
    /// with the hand-off's drop count so far.
    fn poll(&mut self, dropped: u64);
}

/// The JSON Schema of a channel of the log, by topic (`None` for an unknown topic): the
/// live view advertises the very same schemas.
pub fn schema_of(topic: &str) -> Option<Value> {
    writer::TOPICS
        .iter()
        .find(|(_, name)| *name == topic)
        .map(|(t, _)| schema::schema_for(*t))
}

/// Default [`LoggerOptions::channel_capacity`]: about 5 MB of records, several seconds of
/// 1 kHz cycles plus CAN traffic, so a slow disk write does not drop records.
pub const DEFAULT_CHANNEL_CAPACITY: usize = 16_384;
/// Default and maximum [`LoggerOptions::flush_interval`]: the most data a SIGKILL may lose.
pub const MAX_FLUSH_INTERVAL: Duration = Duration::from_secs(1);
/// Default [`LoggerOptions::chunk_size`] (uncompressed bytes).
pub const DEFAULT_CHUNK_SIZE: u64 = 1024 * 1024;
/// How long the idle logger thread sleeps between polls of the channel.
pub const POLL_INTERVAL: Duration = Duration::from_millis(2);

/// Records drained between two looks at the clock; bounds how late a flush can be under load.
const DRAIN_BATCH: usize = 512;
/// zstd level 1: on this JSON the default level 3 measured ~15 % more logger CPU and no smaller
/// files (`cargo bench --bench mcap_logger`).
const ZSTD_LEVEL: u32 = 1;

/// Chunk compression of the MCAP file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LogCompression {
    /// No compression: largest files, least CPU.
    None,
    /// LZ4: fast, roughly 2–3× larger files than zstd on this data.
    Lz4,
    /// zstd (level 1, single-threaded): the default, and what Foxglove writes.
    #[default]
    Zstd,
}

/// How to open and run an [`McapLogger`].
#[derive(Clone, Debug)]
pub struct LoggerOptions {
    /// File to create; an existing file is truncated.
    pub path: PathBuf,
    /// Capacity of the real-time → logger channel, in records (≥ 1).
    pub channel_capacity: usize,
    /// Run configuration, stored as the `config.toml` attachment.
    pub config_toml: String,
    /// Longest time between chunk flushes while data is arriving; in (0, 1 s].
    pub flush_interval: Duration,
    /// Chunk compression.
    pub compression: LogCompression,
    /// Uncompressed bytes after which a chunk is closed early (> 0).
    pub chunk_size: u64,
    /// Write to `PATH.partial` and rename it to `path` only when [`McapLogger::finish`]
    /// succeeded (see the [module docs](self)); `false` writes `path` directly.
    pub write_partial: bool,
    /// Test hook: fail every write after this many bytes reached the file, with ENOSPC,
    /// as a full disk does. `None` (the default) in real use.
    pub fail_after_bytes: Option<u64>,
    /// The clocks the logger anchors its `log_time` to, once, when it starts
    /// ([`SystemClock`] by default; a test passes a fake one).
    pub wall_clock: Arc<dyn WallClock>,
    /// Split the run into a set of files `STEM_NNN.EXT` ([`crate::log::split`]); off by
    /// default.
    pub split: SplitOptions,
    /// Further attachments written after `config.toml` (e.g. the resolved vehicle and
    /// road, so a report never re-reads files that may have changed).
    pub extra_attachments: Vec<LogAttachment>,
}

/// An attachment written at the start of the log.
#[derive(Clone, Debug, Default)]
pub struct LogAttachment {
    /// Attachment name, e.g. `resolved.toml`.
    pub name: String,
    /// MIME type.
    pub media_type: String,
    /// Contents.
    pub data: Vec<u8>,
}

impl LoggerOptions {
    /// Options with the defaults: [`DEFAULT_CHANNEL_CAPACITY`], a 1 s flush interval, zstd,
    /// [`DEFAULT_CHUNK_SIZE`], an empty `config.toml` and no further attachments.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        LoggerOptions {
            path: path.into(),
            channel_capacity: DEFAULT_CHANNEL_CAPACITY,
            config_toml: String::new(),
            flush_interval: MAX_FLUSH_INTERVAL,
            compression: LogCompression::default(),
            chunk_size: DEFAULT_CHUNK_SIZE,
            write_partial: false,
            fail_after_bytes: None,
            wall_clock: Arc::new(SystemClock),
            split: SplitOptions::default(),
            extra_attachments: Vec::new(),
        }
    }

    /// The file written while the logger runs: `path`, or `PATH.partial` with
    /// [`write_partial`](Self::write_partial).
    pub fn file_path(&self) -> PathBuf {
        if self.write_partial {
            partial_path(&self.path)
        } else {
            self.path.clone()
        }
    }

    fn validate(&self) -> Result<(), LogError> {
        let reason = if self.channel_capacity == 0 {
            // crossbeam's bounded(0) is a rendezvous channel: every try_send would fail.
            "channel_capacity must be at least 1"
        } else if self.flush_interval.is_zero() || self.flush_interval > MAX_FLUSH_INTERVAL {
            "flush_interval must be in (0, 1 s]"
        } else if self.chunk_size == 0 {
            "chunk_size must be positive"
        } else {
            return Ok(());
        };
        Err(LogError::InvalidOptions {
            path: self.path.clone(),
            reason,
        })
    }
}

/// Why the logger could not start, write or finish; always names the file.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be created (missing directory, permissions, read-only file system…).
    #[error("cannot create MCAP log `{}`: {source}", path.display())]
    Create {
        /// The log file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// Writing or finishing the file failed (disk full, I/O error…).
    #[error("cannot write MCAP log `{}`: {}", path.display(), describe(source))]
    Write {
        /// The log file.
        path: PathBuf,
        /// The MCAP or I/O error.
        source: mcap::McapError,
    },
    /// The options are out of range.
    #[error("invalid options for MCAP log `{}`: {reason}", path.display())]
    InvalidOptions {
        /// The log file.
        path: PathBuf,
        /// What is wrong.
        reason: &'static str,
    },
    /// The logger thread could not be spawned.
    #[error("cannot start the logger thread for MCAP log `{}`: {source}", path.display())]
    Spawn {
        /// The log file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// The logger thread panicked; the file is probably truncated.
    #[error("the logger thread for MCAP log `{}` panicked", path.display())]
    WriterPanicked {
        /// The log file.
        path: PathBuf,
    },
}

/// `PATH.partial`: where a log is written until it is finalised.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_os_string();
    s.push(".partial");
    PathBuf::from(s)
}

/// The OS reason when there is one: mcap's own text for I/O errors does not include it.
fn describe(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => io.to_string(),
        other => other.to_string(),
    }
}

/// What [`McapLogger::finish`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogStats {
    /// The log file.
    pub path: PathBuf,
    /// Cycle records written (each one message on every [`PER_CYCLE_TOPICS`] topic).
    pub written_cycles: u64,
    /// Fault records written.
    pub written_faults: u64,
    /// CAN frame records written.
    pub written_can_frames: u64,
    /// Records not logged: channel full, logger thread gone, or pushed after `finish` began.
    pub dropped: u64,
    /// MCAP messages in the file, including `/logger/status` and `/summary`.
    pub messages: u64,
    /// MCAP chunks in the file.
    pub chunks: u32,
    /// File size in bytes.
    pub bytes: u64,
    /// CPU time the logger thread used (formatting, compression, writes), for load reports.
    pub writer_cpu_time: Duration,
}

/// Items on the real-time → logger channel.
// Boxing the record would allocate on the real-time thread; the slots are record-sized anyway.
#[allow(clippy::large_enum_variant)]
enum Item {
    Log(LogMessage),
    /// Sent by `finish`; everything queued before it is written.
    Finish,
}

/// The real-time thread's handle on the logger: cheap to clone, never blocks in [`push`].
///
/// [`push`]: LogSink::push
#[derive(Clone, Debug)]
pub struct LogSink {
    tx: Sender<Item>,
    dropped: Arc<AtomicU64>,
    failed: Arc<AtomicBool>,
}

impl std::fmt::Debug for Item {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Item::Log(m) => m.fmt(f),
            Item::Finish => f.write_str("Finish"),
        }
    }
}

impl LogSink {
    /// Queues a record without blocking or allocating; `false` means it was dropped (channel
    /// full, or the logger has finished or failed) and counted in [`dropped`](Self::dropped).
    #[inline]
    pub fn push(&self, msg: LogMessage) -> bool {
        match self.tx.try_send(Item::Log(msg)) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Queues a record, waiting for room; `false` only if the logger is gone (counted as
    /// dropped). For non-real-time producers such as replays and benchmarks: the wait takes the
    /// channel's internal lock, so never call this on the real-time thread.
    pub fn push_blocking(&self, msg: LogMessage) -> bool {
        if self.tx.send(Item::Log(msg)).is_ok() {
            true
        } else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Records dropped so far, by every clone of this sink.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Records queued and not yet taken by the logger thread.
    pub fn queued(&self) -> usize {
        self.tx.len()
    }

    /// True once the logger thread stopped on a failed write (a full disk, an I/O error):
    /// nothing more reaches the file. One relaxed load, for the real-time loop.
    #[inline]
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::Relaxed)
    }
}

/// A logger with its channel and sink ready but no file and no thread yet: a run hands the
/// sink to its links, and calls [`start`](Self::start) only once it is accepted. Dropping it
/// creates nothing (records pushed meanwhile are discarded).
pub struct PendingLog {
    opts: LoggerOptions,
    sink: LogSink,
    rx: Receiver<Item>,
}

impl std::fmt::Debug for PendingLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PendingLog")
            .field("path", &self.opts.path)
            .finish_non_exhaustive()
    }
}

impl PendingLog {
    /// A sink for producers; what it queues is written once the logger starts.
    pub fn sink(&self) -> LogSink {
        self.sink.clone()
    }

    /// The final log path.
    pub fn path(&self) -> &Path {
        &self.opts.path
    }

    /// Creates the file and starts the logger thread, as [`McapLogger::start`] does.
    ///
    /// # Errors
    /// As [`McapLogger::start`].
    pub fn start(self) -> Result<McapLogger, LogError> {
        McapLogger::spawn(self, None, None)
    }

    /// [`start`](Self::start), with `tap` shown every record after it is written.
    ///
    /// # Errors
    /// As [`McapLogger::start`].
    pub fn start_with_tap(self, tap: Box<dyn RecordTap>) -> Result<McapLogger, LogError> {
        McapLogger::spawn(self, None, Some(tap))
    }
}

/// An MCAP file being written by a background thread. See the [module docs](self).
///
/// Call [`finish`](Self::finish) to complete the file. Dropping the logger instead still
/// completes it, with a `null` run summary and without reporting errors.
pub struct McapLogger {
    path: PathBuf,
    /// The file being written (`path`, or `PATH.partial`).
    file_path: PathBuf,
    sink: LogSink,
    /// Set by `finish` when a further stop signal asks it not to drain the backlog.
    abandon: Arc<AtomicBool>,
    /// A split run's metadata for the members closed mid-run.
    file_metadata: Option<self::writer::SharedMetadata>,
    thread: Option<JoinHandle<Result<WriterState, LogError>>>,
}

impl std::fmt::Debug for McapLogger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapLogger")
            .field("path", &self.path)
            .field("dropped", &self.sink.dropped())
            .finish_non_exhaustive()
    }
}

impl McapLogger {
    /// Creates the file, writes the header, schemas, channels and the `config.toml` attachment,
    /// flushes them, and spawns the logger thread.
    ///
    /// Every error that depends on the path happens here, before the run starts. The thread
    /// inherits the caller's scheduling policy and CPU affinity: start the logger before the
    /// caller makes itself real-time.
    ///
    /// # Errors
    ///
    /// [`LogError::InvalidOptions`], [`LogError::Create`] (the file cannot be created),
    /// [`LogError::Write`] (the first records cannot be written), [`LogError::Spawn`].
    pub fn start(opts: LoggerOptions) -> Result<McapLogger, LogError> {
        Self::prepare(opts)?.start()
    }

    /// Validates `opts` and creates the channel and its sink, without touching the file
    /// system: see [`PendingLog`].
    ///
    /// # Errors
    /// [`LogError::InvalidOptions`].
    pub fn prepare(opts: LoggerOptions) -> Result<PendingLog, LogError> {
        opts.validate()?;
        let (tx, rx) = crossbeam_channel::bounded(opts.channel_capacity);
        let sink = LogSink {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
            failed: Arc::new(AtomicBool::new(false)),
        };
        Ok(PendingLog { opts, sink, rx })
    }

    /// `gate`: if given, the logger thread waits for a message (or disconnection) on it before
    /// draining anything, which lets tests fill the channel deterministically.
    #[cfg(test)]
    fn start_with_gate(
        opts: LoggerOptions,
        gate: Option<Receiver<()>>,
    ) -> Result<McapLogger, LogError> {
        Self::spawn(Self::prepare(opts)?, gate, None)
    }

    fn spawn(
        pending: PendingLog,
        gate: Option<Receiver<()>>,
        mut tap: Option<Box<dyn RecordTap>>,
    ) -> Result<McapLogger, LogError> {
        let PendingLog { opts, sink, rx } = pending;
        let state = WriterState::create(&opts)?;
        let file_metadata = state.split.as_ref().map(|s| Arc::clone(&s.file_metadata));
        let file_path = state.path().to_path_buf();
        if let Some(tap) = tap.as_mut() {
            tap.start(&state.anchor());
        }
        let thread_dropped = Arc::clone(&sink.dropped);
        let thread_failed = Arc::clone(&sink.failed);
        let abandon = Arc::new(AtomicBool::new(false));
        let thread_abandon = Arc::clone(&abandon);
        let interval = opts.flush_interval;
        let thread = thread::Builder::new()
            .name("mcap-logger".into())
            .spawn(move || {
                if let Some(gate) = gate {
                    let _ = gate.recv();
                }
                let r = run_writer(
                    state,
                    &rx,
                    &thread_dropped,
                    interval,
                    &thread_abandon,
                    tap.as_mut(),
                );
                if r.is_err() {
                    thread_failed.store(true, Ordering::Relaxed);
                }
                r
            })
            .map_err(|source| LogError::Spawn {
                path: opts.path.clone(),
                source,
            })?;
        Ok(McapLogger {
            file_path,
            path: opts.path,
            file_metadata,
            sink,
            abandon,
            thread: Some(thread),
        })
    }

    /// The metadata record of every member of a split run closed before the end (the run's
    /// provenance: build, config hash, host, scheduling, tags), once it is known; the last
    /// member gets what [`finish`](Self::finish) is given. No effect without splitting.
    pub fn set_file_metadata(&self, metadata: BTreeMap<String, String>) {
        if let Some(m) = &self.file_metadata {
            if let Ok(mut m) = m.lock() {
                *m = metadata;
            }
        }
    }

    /// A sink for the real-time thread (or any other producer).
    pub fn sink(&self) -> LogSink {
        self.sink.clone()
    }

    /// The log file (its final name).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file being written: [`path`](Self::path), or `PATH.partial` until `finish`
    /// renames it. After a failure this is where what was written stays.
    pub fn file_path(&self) -> &Path {
        &self.file_path
    }

    /// Writes everything queued so far, then the `/summary` message, the `halfcar-hil`
    /// metadata record and the summary section, and `fsync`s the file.
    ///
    /// `summary` goes into the `/summary` message under `"run"`, next to the logger's counters.
    /// `metadata` goes into the metadata record, plus the keys `dropped`, `cycles_written`,
    /// `faults_written`, `can_frames_written`, `compression`, `time_base` and the `clock.*`
    /// keys of the logger's time anchor (see *Time* in the [module docs](self)), which
    /// override caller keys of the same name. Stop the producers first: records pushed after
    /// this is called count as dropped.
    ///
    /// # Errors
    ///
    /// [`LogError::Write`] if any write since [`start`](Self::start) failed (the logger thread
    /// stops at the first failure, and later records count as dropped) or the file cannot be
    /// completed; [`LogError::WriterPanicked`]. With `write_partial` the file then stays at
    /// [`file_path`](Self::file_path), readable up to its last closed chunk.
    ///
    /// While it waits for the backlog to be written, a further stop signal (one arriving
    /// after `finish` was called) makes the logger count what is still queued as dropped
    /// and complete the file at once: a second Ctrl-C never leaves an unfinished file.
    pub fn finish(
        mut self,
        summary: Value,
        metadata: BTreeMap<String, String>,
    ) -> Result<LogStats, LogError> {
        self.finish_inner(summary, metadata)
    }

    fn finish_inner(
        &mut self,
        summary: Value,
        metadata: BTreeMap<String, String>,
    ) -> Result<LogStats, LogError> {
        let Some(thread) = self.thread.take() else {
            unreachable!("finish_inner runs once: from finish() or from drop()")
        };
        // A failed send means the thread already exited; join() reports why.
        let _ = self.sink.tx.send(Item::Finish);
        let signals = crate::process::stop_count();
        while !thread.is_finished() {
            if crate::process::stop_count() > signals {
                self.abandon.store(true, Ordering::Relaxed);
            }
            thread::sleep(POLL_INTERVAL);
        }
        let state = match thread.join() {
            Ok(result) => result?,
            Err(_) => {
                return Err(LogError::WriterPanicked {
                    path: self.path.clone(),
                })
            }
        };
        state.finish(Some(summary), metadata, self.sink.dropped())
    }
}

impl Drop for McapLogger {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.finish_inner(Value::Null, BTreeMap::new());
        }
    }
}

/// The logger thread's loop: drain, write, flush on time, until `Finish` or an error.
fn run_writer(
    mut state: WriterState,
    rx: &Receiver<Item>,
    dropped: &AtomicU64,
    interval: Duration,
    abandon: &AtomicBool,
    tap: Option<&mut Box<dyn RecordTap>>,
) -> Result<WriterState, LogError> {
    let result = drain_until_finish(&mut state, rx, dropped, interval, abandon, tap);
    // Whatever is still queued will never be written: count it, so that every push is either
    // in the file or in the drop count. Bounded, because producers may still be pushing.
    let mut late = 0;
    while late < rx.capacity().unwrap_or(0) as u64 {
        match rx.try_recv() {
            Ok(Item::Log(_)) => late += 1,
            Ok(Item::Finish) => {}
            Err(_) => break,
        }
    }
    dropped.fetch_add(late, Ordering::Relaxed);
    state.cpu_time = Duration::from_nanos(clock_ns(libc::CLOCK_THREAD_CPUTIME_ID));
    result.map(|()| state)
}

fn drain_until_finish(
    state: &mut WriterState,
    rx: &Receiver<Item>,
    dropped: &AtomicU64,
    interval: Duration,
    abandon: &AtomicBool,
    mut tap: Option<&mut Box<dyn RecordTap>>,
) -> Result<(), LogError> {
    let mut next_flush = Instant::now() + interval;
    loop {
        if abandon.load(Ordering::Relaxed) {
            return Ok(());
        }
        let mut drained = 0;
        while drained < DRAIN_BATCH {
            match rx.try_recv() {
                Ok(Item::Log(msg)) => {
                    if let LogMessage::Cycle(c) = &msg {
                        if state.should_rotate(c) {
                            state.rotate(dropped.load(Ordering::Relaxed))?;
                        }
                    }
                    state.write_record(&msg)?;
                    if let Some(tap) = tap.as_deref_mut() {
                        tap.record(&msg);
                    }
                    drained += 1;
                }
                Ok(Item::Finish) | Err(TryRecvError::Disconnected) => return Ok(()),
                Err(TryRecvError::Empty) => break,
            }
        }
        if let Some(tap) = tap.as_deref_mut() {
            tap.poll(dropped.load(Ordering::Relaxed));
        }
        let now = Instant::now();
        if now >= next_flush {
            state.periodic_flush(dropped.load(Ordering::Relaxed))?;
            next_flush = now + interval;
        }
        if drained < DRAIN_BATCH {
            thread::sleep(POLL_INTERVAL.min(next_flush.saturating_duration_since(now)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::record::{FaultRecord, RawCanRecord};
    use crate::testing::synthetic_cycle;
    use serde_json::json;
    use std::collections::HashMap;
    use std::sync::atomic::AtomicUsize;

    fn temp_path(name: &str) -> PathBuf {
        static N: AtomicUsize = AtomicUsize::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        std::env::temp_dir().join(format!(
            "halfcar-mcap-{}-{n}-{name}.mcap",
            std::process::id()
        ))
    }

    /// Clocks at 0 whose anchor maps a monotonic time to itself: the synthetic records'
    /// times are then their log_times.
    #[derive(Debug)]
    struct IdentityClock;

    impl WallClock for IdentityClock {
        fn monotonic_ns(&self) -> u64 {
            0
        }
        fn realtime_ns(&self) -> u64 {
            0
        }
        fn sync(&self) -> Option<crate::rt::ClockSync> {
            None
        }
        fn source(&self) -> &'static str {
            "identity"
        }
    }

    fn options(path: &Path) -> LoggerOptions {
        LoggerOptions {
            config_toml: "[run]\ncycles = 10\n".into(),
            wall_clock: Arc::new(IdentityClock),
            ..LoggerOptions::new(path)
        }
    }

    /// Minimal structural JSON Schema check: the subset of keywords our schemas use.
    fn conforms(schema: &Value, v: &Value) -> Result<(), String> {
        if let Some(ty) = schema.get("type") {
            let types: Vec<&str> = match ty {
                Value::String(s) => vec![s.as_str()],
                Value::Array(a) => a.iter().map(|t| t.as_str().unwrap()).collect(),
                _ => panic!("bad type keyword"),
            };
            let ok = types.iter().any(|t| match *t {
                "number" => v.is_number(),
                "integer" => v.is_i64() || v.is_u64(),
                "boolean" => v.is_boolean(),
                "string" => v.is_string(),
                "null" => v.is_null(),
                "array" => v.is_array(),
                "object" => v.is_object(),
                _ => panic!("unknown type {t}"),
            });
            if !ok {
                return Err(format!("{v} is not {types:?}"));
            }
        }
        if let (Some(props), Some(obj)) = (schema.get("properties"), v.as_object()) {
            for req in schema["required"].as_array().unwrap() {
                if !obj.contains_key(req.as_str().unwrap()) {
                    return Err(format!("missing {req}"));
                }
            }
            for (k, val) in obj {
                match props.get(k) {
                    Some(s) => conforms(s, val).map_err(|e| format!("{k}: {e}"))?,
                    None if schema["additionalProperties"] == json!(false) => {
                        return Err(format!("unexpected property {k}"))
                    }
                    None => {}
                }
            }
        }
        if let (Some(items), Some(arr)) = (schema.get("items"), v.as_array()) {
            for x in arr {
                conforms(items, x)?;
            }
        }
        Ok(())
    }

    struct Readback {
        by_topic: HashMap<String, Vec<(u64, Value)>>,
        summary: mcap::Summary,
        bytes: Vec<u8>,
    }

    fn read_back(path: &Path) -> Readback {
        let bytes = std::fs::read(path).unwrap();
        let mut by_topic: HashMap<String, Vec<(u64, Value)>> = HashMap::new();
        for msg in mcap::MessageStream::new(&bytes).unwrap() {
            let msg = msg.unwrap();
            let schema = msg
                .channel
                .schema
                .as_ref()
                .expect("every channel has a schema");
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(msg.channel.message_encoding, "json");
            assert_eq!(msg.log_time, msg.publish_time);
            let schema: Value = serde_json::from_slice(&schema.data).unwrap();
            let value: Value = serde_json::from_slice(&msg.data)
                .unwrap_or_else(|e| panic!("{}: invalid JSON: {e}", msg.channel.topic));
            conforms(&schema, &value)
                .unwrap_or_else(|e| panic!("{}: {e} in {value}", msg.channel.topic));
            by_topic
                .entry(msg.channel.topic.clone())
                .or_default()
                .push((msg.log_time, value));
        }
        let summary = mcap::Summary::read(&bytes)
            .unwrap()
            .expect("summary section");
        Readback {
            by_topic,
            summary,
            bytes,
        }
    }

    /// The chunk indexes go through the side file (so the writer's memory stays flat over a
    /// long run) and must still all arrive in the summary section, in order, each pointing
    /// at its chunk: an indexed reader (Foxglove, Python's SeekingReader) relies on them.
    #[test]
    fn thousands_of_chunks_are_all_indexed_and_the_side_file_is_gone() {
        const N: u64 = 6_000;
        let path = temp_path("many-chunks");
        let opts = LoggerOptions {
            // About two cycles per chunk: thousands of chunks, as an hour-long run has.
            chunk_size: 2 * 1024,
            ..options(&path)
        };
        let logger = McapLogger::start(opts).unwrap();
        let sink = logger.sink();
        for i in 0..N {
            let t = 1_000_000_000 + i * 1_000_000;
            assert!(sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, t))));
        }
        logger
            .finish(json!({ "cycles": N }), BTreeMap::new())
            .unwrap();

        let rb = read_back(&path);
        let stats = rb.summary.stats.as_ref().unwrap();
        let indexes = &rb.summary.chunk_indexes;
        assert!(indexes.len() > 1_000, "only {} chunks", indexes.len());
        assert_eq!(indexes.len() as u32, stats.chunk_count);
        let mut indexed_messages = 0;
        for (k, index) in indexes.iter().enumerate() {
            if k > 0 {
                assert!(index.chunk_start_offset > indexes[k - 1].chunk_start_offset);
                assert!(index.message_start_time >= indexes[k - 1].message_end_time);
            }
            // 0x06 is the Chunk opcode: the index points at its chunk, not just somewhere.
            assert_eq!(
                rb.bytes[index.chunk_start_offset as usize], 0x06,
                "chunk {k}"
            );
            for msg in rb.summary.stream_chunk(&rb.bytes, index).unwrap() {
                msg.unwrap();
                indexed_messages += 1;
            }
        }
        assert_eq!(
            indexed_messages, stats.message_count,
            "every message is in a chunk found through the index"
        );
        for topic in PER_CYCLE_TOPICS {
            assert_eq!(rb.by_topic[topic].len() as u64, N, "{topic}");
        }
        let dir = path.parent().unwrap();
        let stem = path.file_name().unwrap().to_string_lossy().into_owned();
        let leftovers: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&stem) && n.contains("chunk-index"))
            .collect();
        assert!(leftovers.is_empty(), "side files left: {leftovers:?}");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn writes_and_reads_back_cycles_faults_and_frames() {
        const N: u64 = 2_500;
        let path = temp_path("roundtrip");
        let logger = McapLogger::start(options(&path)).unwrap();
        let sink = logger.sink();
        for i in 0..N {
            let t = 1_000_000_000 + i * 1_000_000;
            assert!(sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, t))));
            if i.is_multiple_of(500) {
                assert!(sink.push_blocking(LogMessage::CanFrame(RawCanRecord {
                    t_mono_ns: t,
                    id: 0x123,
                    dlc: 3,
                    data: [1, 2, 3, 4, 5, 6, 7, 8],
                    tx: true,
                })));
            }
        }
        assert!(sink.push_blocking(LogMessage::Fault(FaultRecord {
            value: 1234.5,
            ..FaultRecord::event(5_000_000_000, N, "feedback_lost \"quoted\"\n", -3)
        })));
        let metadata = BTreeMap::from([("host".to_owned(), "test".to_owned())]);
        let stats = logger
            .finish(json!({ "cycles": N, "result": "pass" }), metadata)
            .unwrap();
        assert_eq!(stats.written_cycles, N);
        assert_eq!(stats.written_faults, 1);
        assert_eq!(stats.written_can_frames, 5);
        assert_eq!(stats.dropped, 0);
        assert_eq!(stats.messages, N * 5 + 1 + 5 + 1);
        assert_eq!(stats.bytes, std::fs::metadata(&path).unwrap().len());

        let rb = read_back(&path);
        for topic in PER_CYCLE_TOPICS {
            let msgs = &rb.by_topic[topic];
            assert_eq!(msgs.len() as u64, N, "{topic}");
            for (i, (t, v)) in msgs.iter().enumerate() {
                assert_eq!(v["cycle"], json!(i), "{topic} out of order");
                assert_eq!(*t, 1_000_000_000 + i as u64 * 1_000_000);
            }
        }
        let state = &rb.by_topic[TOPIC_PLANT_STATE][7].1;
        let expected = synthetic_cycle(7, 0);
        assert_eq!(state["xc_m"].as_f64().unwrap(), expected.state.xc_m);
        let can = &rb.by_topic[TOPIC_CAN_FRAMES][1].1;
        assert_eq!(can["data"], json!([1, 2, 3]));
        assert_eq!(can["id"], json!(0x123));
        let fault = &rb.by_topic[TOPIC_FAULT][0].1;
        assert_eq!(fault["kind"], json!("feedback_lost \"quoted\"\n"));

        let summary = &rb.by_topic[TOPIC_SUMMARY];
        assert_eq!(summary.len(), 1);
        assert_eq!(summary[0].1["cycles_written"], json!(N));
        assert_eq!(summary[0].1["dropped"], json!(0));
        assert_eq!(summary[0].1["run"]["result"], json!("pass"));

        let stats = rb.summary.stats.as_ref().unwrap();
        assert_eq!(stats.message_count, N * 5 + 7);
        assert_eq!(stats.attachment_count, 1);
        assert_eq!(rb.summary.metadata_indexes.len(), 1);
        let md = mcap::read::metadata(&rb.bytes, &rb.summary.metadata_indexes[0]).unwrap();
        assert_eq!(md.name, METADATA_NAME);
        assert_eq!(md.metadata["host"], "test");
        assert_eq!(md.metadata["dropped"], "0");
        assert_eq!(md.metadata["cycles_written"], N.to_string());
        let att = mcap::read::attachment(&rb.bytes, &rb.summary.attachment_indexes[0]).unwrap();
        assert_eq!(att.name, CONFIG_ATTACHMENT_NAME);
        assert_eq!(&*att.data, b"[run]\ncycles = 10\n");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_pending_log_creates_nothing_and_a_partial_log_is_renamed_when_finished() {
        let path = temp_path("partial");
        let partial = partial_path(&path);
        let pending = McapLogger::prepare(LoggerOptions {
            write_partial: true,
            ..options(&path)
        })
        .unwrap();
        let sink = pending.sink();
        assert!(sink.push(LogMessage::Cycle(synthetic_cycle(0, 1))));
        assert!(
            !path.exists() && !partial.exists(),
            "prepare creates no file"
        );
        drop(pending);
        assert!(!path.exists() && !partial.exists(), "nor does dropping it");

        let pending = McapLogger::prepare(LoggerOptions {
            write_partial: true,
            ..options(&path)
        })
        .unwrap();
        let sink = pending.sink();
        // Queued before the start (a link's first frames): written once it starts.
        assert!(sink.push(LogMessage::Cycle(synthetic_cycle(0, 1))));
        let logger = pending.start().unwrap();
        assert_eq!(logger.file_path(), partial.as_path());
        assert!(
            partial.exists() && !path.exists(),
            "written as NAME.partial"
        );
        for i in 1..10 {
            sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, i + 1)));
        }
        let stats = logger.finish(Value::Null, BTreeMap::new()).unwrap();
        assert_eq!(stats.path, path);
        assert_eq!(stats.written_cycles, 10);
        assert!(path.exists() && !partial.exists(), "renamed when finalised");
        assert_eq!(read_back(&path).by_topic[TOPIC_PLANT_STATE].len(), 10);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_write_failure_is_flagged_and_keeps_what_was_written() {
        let path = temp_path("enospc");
        let partial = partial_path(&path);
        let logger = McapLogger::start(LoggerOptions {
            write_partial: true,
            flush_interval: Duration::from_millis(10),
            compression: LogCompression::None,
            fail_after_bytes: Some(200_000),
            chunk_size: 16 * 1024,
            ..options(&path)
        })
        .unwrap();
        let sink = logger.sink();
        let mut i = 0;
        while !sink.failed() && i < 100_000 {
            sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, i + 1)));
            i += 1;
            if i.is_multiple_of(50) {
                thread::sleep(Duration::from_millis(1));
            }
        }
        let t0 = Instant::now();
        while !sink.failed() && t0.elapsed() < Duration::from_secs(5) {
            thread::sleep(Duration::from_millis(1));
        }
        assert!(sink.failed());
        let err = logger.finish(Value::Null, BTreeMap::new()).unwrap_err();
        assert!(err.to_string().contains("No space left on device"), "{err}");
        assert!(!path.exists(), "a failed log never takes the final name");
        let bytes = std::fs::read(&partial).unwrap();
        let mut cycles = 0;
        for msg in mcap::MessageStream::new(&bytes).unwrap() {
            match msg {
                Ok(m) if m.channel.topic == TOPIC_PLANT_STATE => cycles += 1,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        assert!(cycles >= 50, "what was flushed stays readable: {cycles}");
        std::fs::remove_file(&partial).unwrap();
    }

    #[test]
    fn an_abandoned_backlog_still_gives_a_complete_file() {
        let path = temp_path("abandon");
        let (open_gate, gate) = crossbeam_channel::bounded(1);
        let logger = McapLogger::start_with_gate(
            LoggerOptions {
                channel_capacity: 10_000,
                ..options(&path)
            },
            Some(gate),
        )
        .unwrap();
        let sink = logger.sink();
        for i in 0..5_000 {
            assert!(sink.push(LogMessage::Cycle(synthetic_cycle(i, i + 1))));
        }
        // What `finish` does on a further stop signal.
        logger.abandon.store(true, Ordering::Relaxed);
        open_gate.send(()).unwrap();
        let stats = logger.finish(Value::Null, BTreeMap::new()).unwrap();
        assert_eq!(stats.written_cycles, 0);
        assert_eq!(stats.dropped, 5_000);
        let rb = read_back(&path);
        assert_eq!(rb.by_topic[TOPIC_SUMMARY][0].1["dropped"], json!(5_000));
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn small_chunks_hold_whole_cycles() {
        let path = temp_path("chunks");
        let opts = LoggerOptions {
            chunk_size: 4096,
            compression: LogCompression::Lz4,
            ..options(&path)
        };
        let logger = McapLogger::start(opts).unwrap();
        let sink = logger.sink();
        for i in 0..1000 {
            sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, i + 1)));
        }
        let stats = logger.finish(Value::Null, BTreeMap::new()).unwrap();
        assert!(stats.chunks > 50, "{stats:?}");
        let rb = read_back(&path);
        let allowed_alone = [TOPIC_LOGGER_STATUS, TOPIC_SUMMARY];
        let mut checked = 0;
        let mut cycles_seen = 0;
        // The first chunk holds only the schema and channel records.
        for chunk in rb
            .summary
            .chunk_indexes
            .iter()
            .filter(|c| !c.message_index_offsets.is_empty())
        {
            let mut counts: BTreeMap<String, usize> = BTreeMap::new();
            for (channel, entries) in rb.summary.read_message_indexes(&rb.bytes, chunk).unwrap() {
                if !entries.is_empty() {
                    *counts.entry(channel.topic.clone()).or_default() += entries.len();
                }
            }
            let at = chunk.chunk_start_offset;
            let per_cycle: Vec<usize> = PER_CYCLE_TOPICS
                .iter()
                .filter_map(|t| counts.get(*t).copied())
                .collect();
            let others: Vec<&str> = counts
                .keys()
                .map(String::as_str)
                .filter(|t| !PER_CYCLE_TOPICS.contains(t))
                .collect();
            // Besides cycles, a chunk may hold only the status message written just before
            // a periodic flush and the summary written by finish: no other channel here.
            assert!(
                others.iter().all(|t| allowed_alone.contains(t)),
                "chunk at {at}: unexpected channels {counts:?}"
            );
            if per_cycle.is_empty() {
                assert!(!others.is_empty(), "chunk at {at} has no messages");
            } else {
                // Whole cycles: all five per-cycle channels, the same number of messages.
                assert_eq!(
                    per_cycle.len(),
                    PER_CYCLE_TOPICS.len(),
                    "chunk at {at} splits cycles: {counts:?}"
                );
                assert!(
                    per_cycle.iter().all(|&c| c == per_cycle[0]),
                    "chunk at {at} splits cycles: {counts:?}"
                );
                cycles_seen += per_cycle[0];
            }
            checked += 1;
        }
        assert!(
            checked >= 50,
            "only {checked} message chunks checked: {stats:?}"
        );
        assert_eq!(cycles_seen, 1000, "every cycle in exactly one chunk");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn unwritable_path_is_an_error_naming_the_path() {
        // Root ignores permission bits, so use a path whose parent is a regular file.
        let file = temp_path("not-a-dir");
        std::fs::write(&file, b"").unwrap();
        let path = file.join("run.mcap");
        let err = McapLogger::start(LoggerOptions::new(&path)).unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, LogError::Create { .. }), "{err:?}");
        assert!(
            text.starts_with(&format!("cannot create MCAP log `{}`: ", path.display())),
            "{text}"
        );
        assert!(text.to_lowercase().contains("not a directory"), "{text}");
        std::fs::remove_file(&file).unwrap();

        let missing = Path::new("/nonexistent-halfcar-dir/run.mcap");
        let text = McapLogger::start(LoggerOptions::new(missing))
            .unwrap_err()
            .to_string();
        assert!(text.contains("/nonexistent-halfcar-dir/run.mcap"), "{text}");
    }

    #[test]
    fn write_errors_name_the_path_and_the_os_reason() {
        // /dev/full accepts open() and fails every write with ENOSPC.
        let err = McapLogger::start(LoggerOptions::new("/dev/full")).unwrap_err();
        assert!(matches!(err, LogError::Write { .. }), "{err:?}");
        assert_eq!(
            err.to_string(),
            "cannot write MCAP log `/dev/full`: No space left on device (os error 28)"
        );
    }

    #[test]
    fn invalid_options_are_rejected() {
        let path = temp_path("invalid");
        for opts in [
            LoggerOptions {
                channel_capacity: 0,
                ..LoggerOptions::new(&path)
            },
            LoggerOptions {
                flush_interval: Duration::from_secs(2),
                ..LoggerOptions::new(&path)
            },
            LoggerOptions {
                flush_interval: Duration::ZERO,
                ..LoggerOptions::new(&path)
            },
        ] {
            let err = McapLogger::start(opts).unwrap_err();
            assert!(matches!(err, LogError::InvalidOptions { .. }), "{err}");
        }
        assert!(
            !path.exists(),
            "validation happens before the file is created"
        );
    }

    #[test]
    fn full_channel_drops_and_counts() {
        let path = temp_path("drops");
        let (open_gate, gate) = crossbeam_channel::bounded(1);
        let opts = LoggerOptions {
            channel_capacity: 4,
            ..options(&path)
        };
        let logger = McapLogger::start_with_gate(opts, Some(gate)).unwrap();
        let sink = logger.sink();
        let pushed: Vec<bool> = (0..10)
            .map(|i| sink.push(LogMessage::Cycle(synthetic_cycle(i, i + 1))))
            .collect();
        assert_eq!(
            pushed,
            [true, true, true, true, false, false, false, false, false, false]
        );
        assert_eq!(sink.dropped(), 6);
        assert_eq!(logger.sink().dropped(), 6, "clones share the counter");
        open_gate.send(()).unwrap();

        let stats = logger.finish(json!({}), BTreeMap::new()).unwrap();
        assert_eq!(stats.written_cycles, 4);
        assert_eq!(stats.dropped, 6);
        assert!(!sink.push(LogMessage::Cycle(synthetic_cycle(10, 11))));
        assert_eq!(sink.dropped(), 7, "pushes after finish are counted too");

        let rb = read_back(&path);
        assert_eq!(rb.by_topic[TOPIC_SUMMARY][0].1["dropped"], json!(6));
        let md = mcap::read::metadata(&rb.bytes, &rb.summary.metadata_indexes[0]).unwrap();
        assert_eq!(md.metadata["dropped"], "6");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn periodic_flush_makes_data_readable_while_running() {
        let path = temp_path("flush");
        let opts = LoggerOptions {
            flush_interval: Duration::from_millis(50),
            ..options(&path)
        };
        let logger = McapLogger::start(opts).unwrap();
        let sink = logger.sink();
        for i in 0..100 {
            assert!(sink.push(LogMessage::Cycle(synthetic_cycle(i, i + 1))));
        }
        thread::sleep(Duration::from_millis(300));
        // The file is still open: read it as a truncated stream.
        let bytes = std::fs::read(&path).unwrap();
        let mut n = 0;
        for msg in mcap::MessageStream::new(&bytes).unwrap() {
            match msg {
                Ok(m) if m.channel.topic == TOPIC_PLANT_STATE => n += 1,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        assert_eq!(n, 100);
        logger.finish(Value::Null, BTreeMap::new()).unwrap();
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn dropping_the_logger_still_completes_the_file() {
        let path = temp_path("drop");
        {
            let logger = McapLogger::start(options(&path)).unwrap();
            logger
                .sink()
                .push_blocking(LogMessage::Cycle(synthetic_cycle(0, 1)));
        }
        let rb = read_back(&path);
        assert_eq!(rb.by_topic[TOPIC_PLANT_STATE].len(), 1);
        assert_eq!(rb.by_topic[TOPIC_SUMMARY][0].1["run"], Value::Null);
        std::fs::remove_file(&path).unwrap();
    }
}
