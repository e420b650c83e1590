//! [`WriterState`]: everything the logger thread owns, the MCAP writer and its
//! channels, and how a record becomes messages, chunks and the summary.

use std::sync::Mutex;

use super::schema::schema_for;
use super::*;
use crate::log::split::{member_path, SplitOptions};
use crate::log::CycleRecord;

/// Indexes into [`WriterState::channel_ids`] and `sequence`.
#[derive(Clone, Copy)]
pub(super) enum Topic {
    PlantState,
    RoadInput,
    Controller,
    Actuator,
    Timing,
    Fault,
    CanFrames,
    LoggerStatus,
    Summary,
    Params,
}

pub(super) const TOPICS: [(Topic, &str); 10] = [
    (Topic::PlantState, TOPIC_PLANT_STATE),
    (Topic::RoadInput, TOPIC_ROAD_INPUT),
    (Topic::Controller, TOPIC_CONTROLLER),
    (Topic::Actuator, TOPIC_ACTUATOR),
    (Topic::Timing, TOPIC_TIMING),
    (Topic::Fault, TOPIC_FAULT),
    (Topic::CanFrames, TOPIC_CAN_FRAMES),
    (Topic::LoggerStatus, TOPIC_LOGGER_STATUS),
    (Topic::Summary, TOPIC_SUMMARY),
    (Topic::Params, TOPIC_PARAMS),
];

/// The log file, with the optional simulated full disk of
/// [`LoggerOptions::fail_after_bytes`].
pub(super) struct LogFile {
    file: File,
    budget: Option<u64>,
}

impl io::Write for LogFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = match self.budget {
            None => buf.len(),
            Some(0) => return Err(io::Error::from_raw_os_error(libc::ENOSPC)),
            Some(left) => buf.len().min(left as usize),
        };
        let written = self.file.write(&buf[..n])?;
        if let Some(left) = self.budget.as_mut() {
            *left -= written as u64;
        }
        Ok(written)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl io::Seek for LogFile {
    fn seek(&mut self, pos: io::SeekFrom) -> io::Result<u64> {
        self.file.seek(pos)
    }
}

/// The metadata every member of a split set gets when it is closed mid-run (the run's
/// provenance, set by [`McapLogger::set_file_metadata`]); the last member gets the caller's.
pub(super) type SharedMetadata = Arc<Mutex<BTreeMap<String, String>>>;

/// A split run's progress (see [`crate::log::split`]): which member is open, and when it
/// started.
pub(super) struct SplitState {
    /// What every member is opened with; `path` is the set's base path.
    opts: LoggerOptions,
    split: SplitOptions,
    index: usize,
    /// File names of the members so far, the open one included.
    files: Vec<String>,
    /// `sim_time_s` of the run's first cycle: members are cut at whole multiples of
    /// `--split-duration` of plant time after it.
    first_sim_time_s: Option<f64>,
    /// Bytes of the open member on disk, as of its last closed chunk.
    file_bytes: u64,
    pub(super) file_metadata: SharedMetadata,
}

/// Everything the logger thread owns.
pub(super) struct WriterState {
    writer: mcap::Writer<BufWriter<LogFile>>,
    /// The file being written (`final_path` or its `.partial`).
    path: PathBuf,
    /// Its name once finalised.
    final_path: PathBuf,
    pub(super) split: Option<SplitState>,
    compression: LogCompression,
    channel_ids: [u16; TOPICS.len()],
    sequence: [u32; TOPICS.len()],
    json: JsonBuf,
    cycles: u64,
    faults: u64,
    can_frames: u64,
    /// Latest log_time written on any channel; status and summary messages are stamped with it
    /// so they sit on the data's time axis whatever clock the records use.
    max_log_time: u64,
    last_status_time: Option<u64>,
    dropped_in_last_status: u64,
    /// Uncompressed bytes in the open chunk (approximate: JSON plus message header).
    chunk_bytes: u64,
    chunk_size: u64,
    /// The logger thread's CPU time, set when it stops.
    pub(super) cpu_time: Duration,
    /// The one wall-clock reading every `log_time` is derived from.
    anchor: ClockAnchor,
}

/// An unlinked side file next to the log for the writer's chunk indexes (the patched mcap
/// writer's `spill_chunk_indexes`): upstream keeps ~380 B per closed chunk in memory until
/// `finish`, ~13 MiB an hour at a 100 ms flush interval, so a soak's memory would never be
/// flat. It sits on the log's own file system (not a tmpfs in RAM) and vanishes with the
/// process, even after a SIGKILL.
fn chunk_index_spill(log_path: &std::path::Path) -> Result<File, LogError> {
    let mut name = log_path.as_os_str().to_owned();
    name.push(format!(".chunk-index.{}", std::process::id()));
    let spill_path = std::path::PathBuf::from(name);
    let create_err = |source| LogError::Create {
        path: spill_path.clone(),
        source,
    };
    let spill = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(&spill_path)
        .map_err(create_err)?;
    std::fs::remove_file(&spill_path).map_err(create_err)?;
    Ok(spill)
}

impl WriterState {
    pub(super) fn create(opts: &LoggerOptions) -> Result<WriterState, LogError> {
        if !opts.split.enabled() {
            return Self::open(opts, opts.path.clone(), None);
        }
        let mut state = Self::open(opts, member_path(&opts.path, 0), None)?;
        state.split = Some(SplitState {
            opts: opts.clone(),
            split: opts.split,
            index: 0,
            files: vec![file_name(&state.final_path)],
            first_sim_time_s: None,
            file_bytes: 0,
            file_metadata: SharedMetadata::default(),
        });
        Ok(state)
    }

    /// Opens `final_path` (or its `.partial`) and writes the header, schemas, channels and
    /// config; `anchor`: the set's clock anchor, `None` to take one now.
    fn open(
        opts: &LoggerOptions,
        final_path: PathBuf,
        anchor: Option<ClockAnchor>,
    ) -> Result<WriterState, LogError> {
        let path = if opts.write_partial {
            partial_path(&final_path)
        } else {
            final_path.clone()
        };
        let file = File::create(&path).map_err(|source| LogError::Create {
            path: path.clone(),
            source,
        })?;
        let file = LogFile {
            file,
            budget: opts.fail_after_bytes,
        };
        let write_err = |source| LogError::Write {
            path: path.clone(),
            source,
        };
        let compression = match opts.compression {
            LogCompression::None => None,
            LogCompression::Lz4 => Some(mcap::Compression::Lz4),
            LogCompression::Zstd => Some(mcap::Compression::Zstd),
        };
        let mut writer = mcap::WriteOptions::new()
            .library(concat!("halfcar-hil rt-runner ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .compression_level(if opts.compression == LogCompression::Zstd {
                ZSTD_LEVEL
            } else {
                0
            })
            // zstd worker threads would compete with the real-time thread for the same cores.
            .compression_threads(0)
            // We close chunks ourselves, between records, so a chunk never splits a cycle.
            .chunk_size(None)
            .create(BufWriter::with_capacity(64 * 1024, file))
            .map_err(write_err)?;
        writer.spill_chunk_indexes(chunk_index_spill(&path)?);
        let anchor = anchor.unwrap_or_else(|| ClockAnchor::measure(&*opts.wall_clock));

        let mut channel_ids = [0; TOPICS.len()];
        let no_metadata = BTreeMap::new();
        for (topic, name) in TOPICS {
            let schema = schema_for(topic);
            let schema_bytes = serde_json::to_vec_pretty(&schema).expect("schemas are plain JSON");
            let schema_name = schema["title"].as_str().expect("every schema has a title");
            let schema_id = writer
                .add_schema(schema_name, "jsonschema", &schema_bytes)
                .map_err(write_err)?;
            channel_ids[topic as usize] = writer
                .add_channel(schema_id, name, "json", &no_metadata)
                .map_err(write_err)?;
        }
        let config = (
            CONFIG_ATTACHMENT_NAME,
            "application/toml",
            opts.config_toml.as_bytes(),
        );
        let extra = opts
            .extra_attachments
            .iter()
            .map(|a| (a.name.as_str(), a.media_type.as_str(), a.data.as_slice()));
        for (name, media_type, data) in std::iter::once(config).chain(extra) {
            writer
                .attach(&mcap::Attachment {
                    log_time: anchor.wall_ns,
                    create_time: anchor.wall_ns,
                    name: name.into(),
                    media_type: media_type.into(),
                    data: data.into(),
                })
                .map_err(write_err)?;
        }
        // Make the file readable (header, schemas, channels, config) before any data arrives.
        writer.flush().map_err(write_err)?;

        Ok(WriterState {
            writer,
            path,
            final_path,
            split: None,
            compression: opts.compression,
            channel_ids,
            sequence: [0; TOPICS.len()],
            json: JsonBuf::new(),
            cycles: 0,
            faults: 0,
            can_frames: 0,
            // An empty log's status and summary still sit at the real time of the run.
            max_log_time: anchor.wall_ns,
            last_status_time: None,
            dropped_in_last_status: 0,
            chunk_bytes: 0,
            chunk_size: opts.chunk_size,
            cpu_time: Duration::ZERO,
            anchor,
        })
    }

    /// The file being written.
    pub(super) fn path(&self) -> &std::path::Path {
        &self.path
    }

    pub(super) fn write_err(&self, source: mcap::McapError) -> LogError {
        LogError::Write {
            path: self.path.clone(),
            source,
        }
    }

    /// Writes the JSON in `self.json` as the next message on `topic`.
    /// The clock anchor every `log_time` of this log (and of its split set) derives from.
    pub(super) fn anchor(&self) -> ClockAnchor {
        self.anchor
    }

    pub(super) fn emit(&mut self, topic: Topic, log_time: u64) -> Result<(), LogError> {
        let i = topic as usize;
        let header = mcap::records::MessageHeader {
            channel_id: self.channel_ids[i],
            sequence: self.sequence[i],
            log_time,
            publish_time: log_time,
        };
        self.sequence[i] = self.sequence[i].wrapping_add(1);
        let data = self.json.bytes();
        if let Err(e) = self.writer.write_to_known_channel(&header, data) {
            return Err(self.write_err(e));
        }
        // 31 bytes: the message record's opcode, length and header inside the chunk.
        self.chunk_bytes += data.len() as u64 + 31;
        self.max_log_time = self.max_log_time.max(log_time);
        Ok(())
    }

    pub(super) fn write_record(&mut self, msg: &LogMessage) -> Result<(), LogError> {
        match msg {
            LogMessage::Cycle(c) => {
                let t = self.anchor.wall_of(c.t_mono_ns);
                encode_plant_state(&mut self.json, c);
                self.emit(Topic::PlantState, t)?;
                encode_road(&mut self.json, c);
                self.emit(Topic::RoadInput, t)?;
                encode_controller(&mut self.json, c);
                self.emit(Topic::Controller, t)?;
                encode_actuator(&mut self.json, c);
                self.emit(Topic::Actuator, t)?;
                encode_timing(&mut self.json, c);
                self.emit(Topic::Timing, t)?;
                self.cycles += 1;
            }
            LogMessage::Fault(f) => {
                encode_fault(&mut self.json, f);
                self.emit(Topic::Fault, self.anchor.wall_of(f.t_mono_ns))?;
                self.faults += 1;
            }
            LogMessage::CanFrame(frame) => {
                encode_can(&mut self.json, frame);
                self.emit(Topic::CanFrames, self.anchor.wall_of(frame.t_mono_ns))?;
                self.can_frames += 1;
            }
            LogMessage::Param(p) => {
                encode_params(&mut self.json, p);
                self.emit(Topic::Params, self.anchor.wall_of(p.t_mono_ns))?;
            }
        }
        if self.chunk_bytes >= self.chunk_size {
            self.flush()?;
        }
        Ok(())
    }

    pub(super) fn flush(&mut self) -> Result<(), LogError> {
        if let Err(e) = self.writer.flush() {
            return Err(self.write_err(e));
        }
        self.chunk_bytes = 0;
        if let Some(split) = self.split.as_mut().filter(|s| s.split.max_bytes.is_some()) {
            // One stat per closed chunk (at most one per flush interval or chunk size).
            split.file_bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        }
        Ok(())
    }

    /// True when `cycle` starts the next member: its plant time is a whole multiple of
    /// `--split-duration` after the run's first cycle, or the open member reached
    /// `--split-size`. Plant time (`sim_time_s`), not record time, so slipped cycles under
    /// load do not cut a member short: every member but the first (which also holds the
    /// start-up cycles before plant time runs) and the last holds exactly the duration's
    /// cycles. Never once the bench ramps down or is safe: the end of a run
    /// stays in the member where it began, beside the `/summary`, so a 30 s run split
    /// every 10 s is 3 files, not 3 and the final ramp.
    pub(super) fn should_rotate(&mut self, cycle: &CycleRecord) -> bool {
        let Some(split) = self.split.as_mut() else {
            return false;
        };
        let Some(first) = split.first_sim_time_s else {
            split.first_sim_time_s = Some(cycle.sim_time_s);
            return false;
        };
        if matches!(cycle.phase, "ramping_down" | "safe") {
            return false;
        }
        let by_time = split.split.every.is_some_and(|d| {
            // Whole nanoseconds of plant time; 1 µs of slack for the rounding of
            // cycle × period in f64 (a period is at least 20 µs).
            let elapsed_ns = ((cycle.sim_time_s - first) * 1e9).round();
            let due_ns = (split.index as f64 + 1.0) * d.as_nanos() as f64;
            elapsed_ns >= due_ns - 1e3
        });
        let by_size = split.split.max_bytes.is_some_and(|b| split.file_bytes >= b);
        by_time || by_size
    }

    /// Closes the open member (finalised, without `/summary`) and continues in the next one,
    /// with the same clock anchor. The next one is opened first: if it cannot be, the error
    /// takes the log-failure path and the open member stays readable up to its last chunk.
    pub(super) fn rotate(&mut self, dropped: u64) -> Result<(), LogError> {
        let Some(split) = self.split.as_ref() else {
            return Ok(());
        };
        let index = split.index + 1;
        let mut next = Self::open(
            &split.opts,
            member_path(&split.opts.path, index),
            Some(self.anchor),
        )?;
        let mut split = self.split.take().expect("checked above");
        split.index = index;
        split.files.push(file_name(&next.final_path));
        split.file_bytes = 0;
        let metadata = split
            .file_metadata
            .lock()
            .map(|m| m.clone())
            .unwrap_or_default();
        // The closed member says which it was; the set's listing goes in the last one.
        self.split = Some(SplitState {
            index: index - 1,
            files: Vec::new(),
            opts: split.opts.clone(),
            file_metadata: Arc::clone(&split.file_metadata),
            ..split
        });
        next.split = Some(split);
        let closed = std::mem::replace(self, next);
        closed.finish(None, metadata, dropped).map(|_| ())
    }

    /// Writes a `/logger/status` message and closes the chunk, unless nothing happened since
    /// the last one (an idle logger then writes nothing at all).
    pub(super) fn periodic_flush(&mut self, dropped: u64) -> Result<(), LogError> {
        if self.chunk_bytes == 0 && dropped == self.dropped_in_last_status {
            return Ok(());
        }
        let t = match self.last_status_time {
            Some(last) => self.max_log_time.max(last + 1),
            None => self.max_log_time,
        };
        self.encode_counters(dropped, None);
        self.emit(Topic::LoggerStatus, t)?;
        self.last_status_time = Some(t);
        self.dropped_in_last_status = dropped;
        self.flush()
    }

    /// The counter object shared by `/logger/status` and `/summary`.
    pub(super) fn encode_counters(&mut self, dropped: u64, run: Option<&Value>) {
        let counters = Counters {
            cycles_written: self.cycles,
            faults_written: self.faults,
            can_frames_written: self.can_frames,
            dropped,
            run,
        };
        encode_counters(&mut self.json, &counters);
    }

    /// Completes the file: `/summary` (if given: the run's last file), the metadata record,
    /// the summary section, fsync, and the rename from `.partial`.
    pub(super) fn finish(
        mut self,
        summary: Option<Value>,
        mut metadata: BTreeMap<String, String>,
        dropped: u64,
    ) -> Result<LogStats, LogError> {
        if let Some(summary) = &summary {
            self.encode_counters(dropped, Some(summary));
            self.emit(Topic::Summary, self.max_log_time)?;
        }
        if let Some(split) = &self.split {
            metadata.insert("split.index".into(), split.index.to_string());
            if summary.is_some() {
                metadata.insert("split.count".into(), split.files.len().to_string());
                metadata.insert(
                    "split.files".into(),
                    serde_json::to_string(&split.files).expect("strings are JSON"),
                );
            }
        }
        for (key, value) in [
            ("dropped", dropped),
            ("cycles_written", self.cycles),
            ("faults_written", self.faults),
            ("can_frames_written", self.can_frames),
        ] {
            metadata.insert(key.into(), value.to_string());
        }
        metadata.insert("compression".into(), format!("{:?}", self.compression));
        metadata.extend(clock_metadata(&self.anchor));
        let metadata = mcap::records::Metadata {
            name: METADATA_NAME.into(),
            metadata,
        };
        if let Err(e) = self.writer.write_metadata(&metadata) {
            return Err(self.write_err(e));
        }
        let mcap_summary = match self.writer.finish() {
            Ok(s) => s,
            Err(e) => return Err(self.write_err(e)),
        };
        let io_err = |source: io::Error| LogError::Write {
            path: self.path.clone(),
            source: source.into(),
        };
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| io_err(e.into_error()))?
            .file;
        file.sync_all().map_err(io_err)?;
        let bytes = file.metadata().map_err(io_err)?.len();
        drop(file);
        if self.path != self.final_path {
            std::fs::rename(&self.path, &self.final_path).map_err(io_err)?;
            // The rename itself must survive a power loss too.
            if let Some(dir) = self
                .final_path
                .parent()
                .filter(|d| !d.as_os_str().is_empty())
            {
                File::open(dir).and_then(|d| d.sync_all()).map_err(io_err)?;
            }
        }
        let stats = mcap_summary.stats.unwrap_or_default();
        Ok(LogStats {
            path: self.final_path,
            written_cycles: self.cycles,
            written_faults: self.faults,
            written_can_frames: self.can_frames,
            dropped,
            messages: stats.message_count,
            chunks: stats.chunk_count,
            bytes,
            writer_cpu_time: self.cpu_time,
        })
    }
}

/// The file name of `path`, for `split.files`.
fn file_name(path: &std::path::Path) -> String {
    path.file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned()
}

/// The metadata keys that say what `log_time` is and how far to trust it.
fn clock_metadata(a: &ClockAnchor) -> Vec<(String, String)> {
    let sync =
        |f: fn(&crate::rt::ClockSync) -> String| a.sync.as_ref().map_or("unknown".to_owned(), f);
    let error = match a.estimated_error_ns() {
        Some(ns) => ns.to_string(),
        None => "unbounded (the wall clock is not synchronised)".to_owned(),
    };
    [
        ("time_base", "unix_epoch_ns".to_owned()),
        ("clock.source", a.source.to_owned()),
        ("clock.record_clock", "CLOCK_MONOTONIC".to_owned()),
        ("clock.anchor_monotonic_ns", a.mono_ns.to_string()),
        ("clock.anchor_wall_ns", a.wall_ns.to_string()),
        ("clock.anchor_bracket_ns", a.bracket_ns.to_string()),
        ("clock.synchronised", sync(|s| s.synchronised.to_string())),
        ("clock.max_error_us", sync(|s| s.max_error_us.to_string())),
        ("clock.est_error_us", sync(|s| s.est_error_us.to_string())),
        ("clock.estimated_error_ns", error),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect()
}
