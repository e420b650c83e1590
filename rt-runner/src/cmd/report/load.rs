//! Reading a run log for `report`, `report --against` and `info`: the same bounded read
//! and the same refusals for all three, so that none of them reports on nothing.
//!
//! * Only a regular file is read, at most [`MAX_LOG_BYTES`]
//!   ([`crate::config::read_input_bytes`]): a FIFO would block forever, `/dev/zero` never
//!   ends. The log is read whole into memory because the MCAP linear reader works on a
//!   slice; 4 GiB is about eight hours of a 1 kHz run (≈ 500 MB per hour), and the columns
//!   the report keeps are about as large again, so the cap also bounds the report's memory.
//! * A file that is not a halfcar-hil log (empty, not MCAP, written by another tool) is
//!   refused: "not a halfcar-hil run log: …".
//! * A log of ours in which no whole cycle could be read (cut in its first chunk, a bad
//!   CRC there) is refused: "no cycle could be recovered: …".
//! * A log cut later is read up to its first bad record; [`truncation_warning`] says how
//!   much of it was recovered.

use std::path::Path;

use super::read::{read_log, ReadError, RunLog, OUR_LIBRARY};
use crate::config::{read_input_bytes, BenchConfig};
use crate::process::CmdError;

/// The largest log `report` and `info` read, bytes (see the [module docs](self)).
pub const MAX_LOG_BYTES: u64 = 4 << 30;

/// Why a file is not a run log that can be reported on. The message names the file.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read (missing, not a regular file, larger than the cap).
    #[error("{0}")]
    Input(#[from] crate::config::InputFileError),
    /// Not an MCAP file, or an MCAP file another tool wrote.
    #[error("not a halfcar-hil run log: {}: {why}", path.display())]
    NotOurs {
        /// The file.
        path: std::path::PathBuf,
        /// What it is instead.
        why: String,
    },
    /// Ours, but not one cycle is readable.
    #[error("no cycle could be recovered: {}: {why}", path.display())]
    NoCycles {
        /// The file.
        path: std::path::PathBuf,
        /// Where reading stopped.
        why: String,
    },
}

/// Checks what [`read_log`] made of `bytes` (the contents of `path`), refusing a log that
/// is not ours or holds no cycle.
pub fn classify(path: &Path, bytes: &[u8]) -> Result<RunLog, LoadError> {
    let not_ours = |why: String| LoadError::NotOurs {
        path: path.to_path_buf(),
        why,
    };
    if bytes.is_empty() {
        return Err(not_ours("the file is empty (0 bytes)".into()));
    }
    // read_log fails only when not even the MCAP header is readable.
    let mut log = read_log(bytes).map_err(|e: ReadError| not_ours(e.to_string()))?;
    log.bytes = bytes.len() as u64;
    if log.library.is_none() {
        return Err(not_ours(format!(
            "the file ends or is damaged before its MCAP header ({})",
            log.stopped_at.as_deref().unwrap_or("no records")
        )));
    }
    if !log.is_ours() {
        let by = match log.library.as_deref() {
            Some("") | None => "an MCAP file with no writer named in its header".to_string(),
            Some(l) => format!("an MCAP file written by `{l}`"),
        };
        let topics: Vec<&str> = log.channels.keys().map(String::as_str).collect();
        return Err(not_ours(format!(
            "{by} (a run log's header names `{OUR_LIBRARY} …`); its channels: {}",
            if topics.is_empty() {
                "none".to_string()
            } else {
                topics.join(", ")
            }
        )));
    }
    if log.cycles() == 0 {
        let why = match &log.stopped_at {
            Some(w) => format!("the file is damaged or cut before its first whole cycle ({w})"),
            None => "the log holds no cycle messages".into(),
        };
        return Err(LoadError::NoCycles {
            path: path.to_path_buf(),
            why,
        });
    }
    Ok(log)
}

/// Reads and checks the run log at `path` (`role`: "run log", "--against log").
pub fn load_run_log(path: &Path, role: &str) -> Result<RunLog, LoadError> {
    let bytes = read_input_bytes(path, MAX_LOG_BYTES, role)?;
    classify(path, &bytes)
}

/// [`load_run_log`] as a command's error: every refusal is exit 2.
pub fn load(path: &Path, role: &str) -> Result<RunLog, CmdError> {
    load_run_log(path, role).map_err(|e| CmdError::refused(e.to_string()))
}

/// The cycles the run was configured for (`run.duration_s / run.period_us` of the
/// embedded `resolved.toml`, which has the command line's `--duration`; else of the
/// config attachment), when the attachment parses.
pub fn expected_cycles(log: &RunLog) -> Option<u64> {
    let text = match log
        .attachments
        .get(crate::report::embed::RESOLVED_ATTACHMENT_NAME)
    {
        Some(r) => std::str::from_utf8(r).ok()?,
        None => log.config.as_deref()?,
    };
    let cfg: BenchConfig = toml::from_str(text).ok()?;
    let cycles = cfg.run.duration_s / cfg.dt_s();
    (cycles.is_finite() && cycles >= 0.0).then(|| cycles.round() as u64)
}

/// For a truncated log, "truncated: recovered N of ~M cycles …"; `None` for a complete one.
pub fn truncation_warning(log: &RunLog) -> Option<String> {
    let why = log.stopped_at.as_ref()?;
    let of = match expected_cycles(log) {
        Some(m) => format!(" of ~{m}"),
        None => String::new(),
    };
    Some(format!(
        "truncated: recovered {}{of} cycles (read up to the first unreadable record: {why})",
        log.cycles()
    ))
}
