//! What a run writes down: the fixed-size records the real-time thread hands off, and
//! the MCAP logger thread that turns them into JSON channels.
//!
//! | file | what |
//! | --- | --- |
//! | `record.rs` | `Copy` records: [`CycleRecord`], [`FaultRecord`], [`RawCanRecord`], [`LogMessage`] |
//! | `mcap/mod.rs` | [`McapLogger`] and [`LogSink`]: the bounded channel and the writer thread |
//! | `mcap/json.rs` | the allocation-free JSON encoder of the per-cycle channels |
//! | `mcap/schema.rs` | the JSON Schema of every channel |
//! | `split.rs` | long runs split into a set of files: names, [`split::set_of`] |
//! | `metadata.rs` | where a log came from: build commit, config hash, host, scheduling, tags |

pub mod mcap;
pub mod metadata;
pub mod record;
pub mod split;

pub use self::mcap::{LogCompression, LogSink, LoggerOptions, McapLogger};
pub use record::{CycleRecord, FaultRecord, LogMessage, ParamRecord, RawCanRecord};
