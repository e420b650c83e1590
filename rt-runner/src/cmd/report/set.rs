//! A split set (`run --split-duration`, `--split-size`) read as one run for `report` and
//! `info` (issue 24, item 7).
//!
//! * Given any member (`run_001.mcap`) or the set's base path (`run.mcap`, which a split
//!   run never writes), the whole set is found with [`crate::log::split::set_of_with`] and
//!   read in order; a member the last file lists but that is not on disk is refused (exit
//!   2) naming it.
//! * Every member goes through the same bounded, regular-file read and refusals as a
//!   single log ([`load_run_log`]).
//! * The members' cycles are concatenated; the `/summary`, the metadata and the
//!   attachments are the last member's (it holds the run's summary and the set's listing).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::load::{load_run_log, LoadError};
use super::read::RunLog;
use crate::log::split::{existing_members, set_of_with, SplitError};
use crate::process::CmdError;

/// One file of a run as read: its path, size and the cycles it holds (0-based, in the
/// concatenated run).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SetMember {
    /// The file.
    pub path: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Index of its first cycle in the whole run.
    pub first_cycle: usize,
    /// Whole cycles it holds.
    pub cycles: usize,
}

/// A run read from one file or a split set: the concatenated log and its files in order
/// (one for a log that is not split).
#[derive(Debug)]
pub struct LoadedRun {
    /// The whole run.
    pub log: RunLog,
    /// The files it was read from, in order.
    pub members: Vec<SetMember>,
}

impl LoadedRun {
    /// True when the run was logged as a split set (even one of a single file).
    pub fn is_split(&self) -> bool {
        self.log.metadata.contains_key("split.index")
    }
}

/// The file to start from: `path` itself, or, when `path` does not exist but is the base
/// of a split set, the set's first finished member.
fn start_file(path: &Path) -> PathBuf {
    if path.symlink_metadata().is_ok() {
        return path.to_path_buf();
    }
    existing_members(path)
        .into_iter()
        .find(|p| !p.to_string_lossy().ends_with(".partial"))
        .unwrap_or_else(|| path.to_path_buf())
}

/// Reads the run at `path` (a log, a member of a split set, or a set's base path) as one
/// run (`role`: "run log", "--against log"). Every refusal is exit 2 and names the file.
pub fn load_set(path: &Path, role: &str) -> Result<LoadedRun, CmdError> {
    let refused = |e: &dyn std::fmt::Display| CmdError::refused(e.to_string());
    let start = start_file(path);
    let first = load_run_log(&start, role).map_err(|e| refused(&e))?;
    if !first.metadata.contains_key("split.index") {
        let members = vec![member(&start, &first, 0)];
        return Ok(LoadedRun {
            log: first,
            members,
        });
    }
    // The logs read while finding the set are kept, so the last member is read once; a
    // member that is refused keeps its own message (LoadError names the file).
    let read: RefCell<BTreeMap<PathBuf, RunLog>> = RefCell::new(BTreeMap::new());
    let refusal: RefCell<Option<LoadError>> = RefCell::new(None);
    let own_md = first.metadata.clone();
    read.borrow_mut().insert(start.clone(), first);
    let read_md = |p: &Path| -> Result<BTreeMap<String, String>, SplitError> {
        if p == start {
            return Ok(own_md.clone());
        }
        match load_run_log(p, role) {
            Ok(log) => {
                let md = log.metadata.clone();
                read.borrow_mut().insert(p.to_path_buf(), log);
                Ok(md)
            }
            Err(e) => {
                let reason = e.to_string();
                *refusal.borrow_mut() = Some(e);
                Err(SplitError::Unreadable {
                    path: p.to_path_buf(),
                    reason,
                })
            }
        }
    };
    let files = match set_of_with(&start, &read_md) {
        Ok(f) => f,
        Err(e) => {
            return Err(match refusal.into_inner() {
                Some(load) => refused(&load),
                None => refused(&e),
            })
        }
    };
    let mut read = read.into_inner();
    let mut run: Option<RunLog> = None;
    let mut members = Vec::with_capacity(files.len());
    for file in files {
        let log = match read.remove(&file) {
            Some(l) => l,
            None => load_run_log(&file, role).map_err(|e| refused(&e))?,
        };
        let first_cycle = run.as_ref().map_or(0, RunLog::cycles);
        members.push(member(&file, &log, first_cycle));
        run = Some(match run {
            None => log,
            Some(mut whole) => {
                append(&mut whole, log, &file);
                whole
            }
        });
    }
    Ok(LoadedRun {
        log: run.unwrap_or_default(),
        members,
    })
}

fn member(path: &Path, log: &RunLog, first_cycle: usize) -> SetMember {
    SetMember {
        path: path.to_path_buf(),
        bytes: log.bytes,
        first_cycle,
        cycles: log.cycles(),
    }
}

/// Appends the next member `next` (read from `path`) to `whole`: the per-cycle columns,
/// faults and counts concatenate; the summary, metadata and attachments become the later
/// member's; the run is complete only if every member is.
fn append(whole: &mut RunLog, next: RunLog, path: &Path) {
    let RunLog {
        t,
        xc,
        pitch,
        wheel,
        acc,
        road,
        cmd,
        meas,
        latency_ns,
        exec_ns,
        period_ns,
        overrun,
        faults,
        status_dropped,
        summary,
        metadata,
        config,
        counts,
        stopped_at,
        complete,
        library: _,
        profile: _,
        channels,
        attachments,
        has_metadata,
        other_metadata,
        log_time_ns,
        bytes,
    } = next;
    whole.t.extend(t);
    whole.xc.extend(xc);
    whole.pitch.extend(pitch);
    whole.acc.extend(acc);
    for (i, (((w, r), c), m)) in wheel.into_iter().zip(road).zip(cmd).zip(meas).enumerate() {
        whole.wheel[i].extend(w);
        whole.road[i].extend(r);
        whole.cmd[i].extend(c);
        whole.meas[i].extend(m);
    }
    whole.latency_ns.extend(latency_ns);
    whole.exec_ns.extend(exec_ns);
    whole.period_ns.extend(period_ns);
    whole.overrun.extend(overrun);
    whole.faults.extend(faults);
    whole.status_dropped = status_dropped.or(whole.status_dropped);
    whole.summary = summary.or(whole.summary.take());
    whole.metadata = metadata;
    whole.config = config.or(whole.config.take());
    for (topic, n) in counts {
        *whole.counts.entry(topic).or_insert(0) += n;
    }
    // Only the first place reading stopped matters; it names the member.
    if whole.stopped_at.is_none() {
        whole.stopped_at = stopped_at.map(|w| format!("{}: {w}", path.display()));
    }
    whole.complete &= complete;
    whole.channels.extend(channels);
    whole.attachments = attachments;
    whole.has_metadata &= has_metadata;
    whole.other_metadata = other_metadata;
    whole.log_time_ns = match (whole.log_time_ns, log_time_ns) {
        (Some((a, b)), Some((c, d))) => Some((a.min(c), b.max(d))),
        (a, b) => a.or(b),
    };
    whole.bytes += bytes;
}
