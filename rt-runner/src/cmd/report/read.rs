//! Reads a run's MCAP log record by record (so a truncated `.partial` file gives every
//! cycle up to its first unreadable record) into columns for the report.

use std::collections::BTreeMap;

use mcap::read::parse_record;
use mcap::records::Record;
use mcap::sans_io::LinearReadEvent;
use serde::Deserialize;
use serde_json::Value;

use crate::log::mcap::{
    CONFIG_ATTACHMENT_NAME, METADATA_NAME, TOPIC_ACTUATOR, TOPIC_FAULT, TOPIC_LOGGER_STATUS,
    TOPIC_PLANT_STATE, TOPIC_ROAD_INPUT, TOPIC_SUMMARY, TOPIC_TIMING,
};

/// Why a log could not be read, or where reading it stopped.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// Not even the header is readable.
    #[error("not an MCAP file: {0}")]
    NotMcap(#[source] mcap::McapError),
    /// A message on a channel the report reads does not parse as that channel's JSON.
    #[error("a {topic} message is not valid: {source}")]
    BadMessage {
        /// The message's topic.
        topic: String,
        /// What serde_json found.
        source: serde_json::Error,
    },
    /// A record or chunk is damaged (a truncated tail, a bad CRC).
    #[error("{0}")]
    Damaged(#[source] mcap::McapError),
}

fn nan() -> f64 {
    f64::NAN
}

fn num<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

#[derive(Deserialize)]
struct PlantMsg {
    #[serde(deserialize_with = "num", default = "nan")]
    sim_time_s: f64,
    #[serde(deserialize_with = "num", default = "nan")]
    xc_m: f64,
    #[serde(deserialize_with = "num", default = "nan")]
    pitch_rad: f64,
    #[serde(deserialize_with = "num", default = "nan")]
    x1_m: f64,
    #[serde(deserialize_with = "num", default = "nan")]
    x2_m: f64,
    #[serde(deserialize_with = "num", default = "nan")]
    body_acc_mps2: f64,
}

#[derive(Deserialize)]
struct RoadMsg {
    #[serde(deserialize_with = "num", default = "nan")]
    y1_m: f64,
    #[serde(deserialize_with = "num", default = "nan")]
    y2_m: f64,
}

#[derive(Deserialize)]
struct CornerMsg {
    #[serde(deserialize_with = "num", default = "nan")]
    commanded_n: f64,
    #[serde(deserialize_with = "num", default = "nan")]
    measured_n: f64,
}

#[derive(Deserialize)]
struct ActuatorMsg {
    front: CornerMsg,
    rear: CornerMsg,
}

#[derive(Deserialize)]
struct TimingMsg {
    wake_latency_ns: i64,
    exec_ns: u64,
    period_ns: u64,
    overrun: bool,
}

/// A `/fault` message.
#[derive(Debug, Clone, Deserialize)]
pub struct FaultMsg {
    /// Cycle it was raised at.
    pub cycle: u64,
    /// Kind.
    pub kind: String,
    /// Numeric detail.
    pub detail: i64,
    /// Measured value.
    #[serde(deserialize_with = "num", default = "nan")]
    pub value: f64,
    /// Limit crossed.
    #[serde(deserialize_with = "num", default = "nan")]
    pub limit: f64,
}

/// Everything the report draws, as columns (one entry per cycle).
#[derive(Debug, Default)]
pub struct RunLog {
    /// Simulated time, s.
    pub t: Vec<f64>,
    /// Body bounce, m.
    pub xc: Vec<f64>,
    /// Pitch, rad.
    pub pitch: Vec<f64>,
    /// Wheel hop [front, rear], m.
    pub wheel: [Vec<f64>; 2],
    /// Body acceleration, m/s².
    pub acc: Vec<f64>,
    /// Road input [front, rear], m.
    pub road: [Vec<f64>; 2],
    /// Commanded force [front, rear], N.
    pub cmd: [Vec<f64>; 2],
    /// Measured force [front, rear], N.
    pub meas: [Vec<f64>; 2],
    /// Wake-up latency, ns.
    pub latency_ns: Vec<i64>,
    /// Execution time, ns.
    pub exec_ns: Vec<u64>,
    /// Period, ns.
    pub period_ns: Vec<u64>,
    /// Overrun flags.
    pub overrun: Vec<bool>,
    /// `/fault` messages.
    pub faults: Vec<FaultMsg>,
    /// The last `/logger/status` drop count.
    pub status_dropped: Option<u64>,
    /// The `/summary` message.
    pub summary: Option<Value>,
    /// The `halfcar-hil` metadata record.
    pub metadata: BTreeMap<String, String>,
    /// The config attachment's text.
    pub config: Option<String>,
    /// Messages read, per topic.
    pub counts: BTreeMap<String, u64>,
    /// Why reading stopped before the end (a truncated file), if it did.
    pub stopped_at: Option<String>,
    /// The file ended with its footer and magic.
    pub complete: bool,
    /// The MCAP header's `library` (ours: `halfcar-hil rt-runner VERSION`), if the header
    /// was read.
    pub library: Option<String>,
    /// The MCAP header's `profile`.
    pub profile: Option<String>,
    /// Every channel read: topic → schema name (empty when the channel has none).
    pub channels: BTreeMap<String, String>,
    /// Every attachment read: name → its bytes.
    pub attachments: BTreeMap<String, Vec<u8>>,
    /// The `halfcar-hil` metadata record was read (a finished log of ours has it).
    pub has_metadata: bool,
    /// Other metadata records, by name (e.g. tags written by a later version).
    pub other_metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The first and last message `log_time` read, ns.
    pub log_time_ns: Option<(u64, u64)>,
    /// File size, bytes (set by the caller that read the file).
    pub bytes: u64,
}

impl RunLog {
    /// Cycles with every per-cycle channel read.
    pub fn cycles(&self) -> usize {
        self.t.len()
    }

    /// True when the header says we wrote it, or the `halfcar-hil` metadata is there.
    pub fn is_ours(&self) -> bool {
        self.has_metadata
            || self
                .library
                .as_deref()
                .is_some_and(|l| l.starts_with(OUR_LIBRARY))
    }

    fn message(&mut self, topic: &str, data: &[u8]) -> Result<(), ReadError> {
        let bad = |source| ReadError::BadMessage {
            topic: topic.to_owned(),
            source,
        };
        *self.counts.entry(topic.to_owned()).or_insert(0) += 1;
        match topic {
            TOPIC_PLANT_STATE => {
                let m: PlantMsg = serde_json::from_slice(data).map_err(bad)?;
                self.t.push(m.sim_time_s);
                self.xc.push(m.xc_m);
                self.pitch.push(m.pitch_rad);
                self.wheel[0].push(m.x1_m);
                self.wheel[1].push(m.x2_m);
                self.acc.push(m.body_acc_mps2);
            }
            TOPIC_ROAD_INPUT => {
                let m: RoadMsg = serde_json::from_slice(data).map_err(bad)?;
                self.road[0].push(m.y1_m);
                self.road[1].push(m.y2_m);
            }
            TOPIC_ACTUATOR => {
                let m: ActuatorMsg = serde_json::from_slice(data).map_err(bad)?;
                for (i, c) in [m.front, m.rear].into_iter().enumerate() {
                    self.cmd[i].push(c.commanded_n);
                    self.meas[i].push(c.measured_n);
                }
            }
            TOPIC_TIMING => {
                let m: TimingMsg = serde_json::from_slice(data).map_err(bad)?;
                self.latency_ns.push(m.wake_latency_ns);
                self.exec_ns.push(m.exec_ns);
                self.period_ns.push(m.period_ns);
                self.overrun.push(m.overrun);
            }
            TOPIC_FAULT => self.faults.push(serde_json::from_slice(data).map_err(bad)?),
            TOPIC_LOGGER_STATUS => {
                let v: Value = serde_json::from_slice(data).map_err(bad)?;
                self.status_dropped = v["dropped"].as_u64();
            }
            TOPIC_SUMMARY => self.summary = Some(serde_json::from_slice(data).map_err(bad)?),
            _ => {}
        }
        Ok(())
    }

    /// Per-cycle columns cut to the shortest, so a truncated tail never misaligns them.
    fn align(&mut self) {
        let n = [
            self.t.len(),
            self.road[0].len(),
            self.cmd[0].len(),
            self.latency_ns.len(),
        ]
        .into_iter()
        .min()
        .unwrap_or(0);
        self.t.truncate(n);
        self.xc.truncate(n);
        self.pitch.truncate(n);
        self.acc.truncate(n);
        for i in 0..2 {
            self.wheel[i].truncate(n);
            self.road[i].truncate(n);
            self.cmd[i].truncate(n);
            self.meas[i].truncate(n);
        }
        self.latency_ns.truncate(n);
        self.exec_ns.truncate(n);
        self.period_ns.truncate(n);
        self.overrun.truncate(n);
    }
}

/// The start of the MCAP header's `library` in every log `rt-runner run` writes.
pub const OUR_LIBRARY: &str = "halfcar-hil rt-runner";

/// The largest uncompressed chunk (and record) accepted beyond the file's own size,
/// bytes: 16 times what the logger writes (it closes a chunk at `chunk_size`, 1 MiB for
/// `run`, plus one record). A header claiming more is damaged, and believing it would
/// make the decompressor allocate and zero that much before the CRC check could fail.
pub const MAX_CHUNK_BYTES: u64 = 16 << 20;

/// Reads `bytes` (a whole MCAP file, possibly cut short). Fails only when not even the
/// header is readable; a damaged tail ends the read and is reported in `stopped_at`.
pub fn read_log(bytes: &[u8]) -> Result<RunLog, ReadError> {
    let mut log = RunLog::default();
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut first = true;
    let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
    let mut handle = |log: &mut RunLog, rec: Record<'_>| -> Result<(), ReadError> {
        match rec {
            Record::Header(h) => {
                log.library = Some(h.library);
                log.profile = Some(h.profile);
            }
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                log.channels.insert(c.topic.clone(), schema);
                topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                if let Some(topic) = topics.get(&header.channel_id) {
                    let topic = topic.clone();
                    log.message(&topic, &data)?;
                    let t = header.log_time;
                    log.log_time_ns = Some(match log.log_time_ns {
                        Some((a, b)) => (a.min(t), b.max(t)),
                        None => (t, t),
                    });
                }
            }
            Record::Attachment { header, data, .. } => {
                if header.name == CONFIG_ATTACHMENT_NAME {
                    log.config = Some(String::from_utf8_lossy(&data).into_owned());
                }
                log.attachments.insert(header.name, data.into_owned());
            }
            Record::Metadata(m) if m.name == METADATA_NAME => {
                log.metadata = m.metadata;
                log.has_metadata = true;
            }
            Record::Metadata(m) => {
                log.other_metadata.insert(m.name, m.metadata);
            }
            Record::Footer(_) => log.complete = true,
            _ => {}
        }
        Ok(())
    };
    // The sans-io reader, so the chunks are decompressed by it under one length limit: a
    // record (inside a chunk too) or a chunk is at most the file's size or
    // MAX_CHUNK_BYTES, whatever its header claims, and a chunk's CRC is checked before
    // any of its records is used (a record length inside a damaged chunk is never
    // believed).
    let limit = usize::try_from(MAX_CHUNK_BYTES)
        .unwrap_or(usize::MAX)
        .max(bytes.len());
    let mut reader = mcap::sans_io::LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_emit_chunks(false)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut rest = bytes;
    while let Some(event) = reader.next_event() {
        let rec = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
                continue;
            }
            Ok(LinearReadEvent::Record { data, opcode }) => parse_record(opcode, data),
            Err(e) => Err(e),
        };
        let rec = match rec {
            Ok(r) => r,
            Err(e) if first => return Err(ReadError::NotMcap(e)),
            Err(e) => {
                log.stopped_at = Some(e.to_string());
                break;
            }
        };
        first = false;
        if let Err(e) = handle(&mut log, rec) {
            log.stopped_at = Some(e.to_string());
            break;
        }
    }
    if log.stopped_at.is_none() && !log.complete {
        log.stopped_at = Some("the file ends without a footer".into());
    }
    log.align();
    Ok(log)
}
