//! Long runs split into a set of files (`run --split-duration`, `--split-size`), like rosbag2.
//!
//! * **Names.** With splitting on, `--log run.mcap` writes `run_000.mcap`, `run_001.mcap`, …
//!   ([`member_path`]): every member carries its index, the first one too, so a set sorts
//!   by name and a lone `run.mcap` is never a split file. Past 999 the index widens.
//! * **Self-contained.** Each member has its own header, schemas, channels, `config.toml`
//!   attachment, `halfcar-hil` metadata record (with `split.index`) and summary section, and
//!   is finalised (fsync, `.partial` renamed) when it is closed, so a crash later in the run
//!   loses nothing already closed. All members share one clock anchor (`clock.*` keys).
//! * **Whole cycles.** A member is closed only just before a cycle record, on the logger
//!   thread: every cycle is in exactly one file and the 1 kHz thread never waits for it.
//! * **The set.** The last member's metadata also has `split.count` and `split.files` (a
//!   JSON array of the members' file names, in order) and holds the run's `/summary`.
//!   [`set_of`] finds the set from any member.

use std::path::{Path, PathBuf};
use std::time::Duration;

/// Smallest `--split-size`: below it a member would hold a handful of chunks.
pub const MIN_SPLIT_BYTES: u64 = 64 * 1024;
/// Shortest `--split-duration`.
pub const MIN_SPLIT_DURATION: Duration = Duration::from_secs(1);

/// When the logger closes a member and opens the next; `None` fields never split.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SplitOptions {
    /// Record time (monotonic) a member may span.
    pub every: Option<Duration>,
    /// File size after which the member is closed at the next cycle (it may exceed this by
    /// about one chunk and the summary section).
    pub max_bytes: Option<u64>,
}

impl SplitOptions {
    /// True if either limit is set.
    pub fn enabled(&self) -> bool {
        self.every.is_some() || self.max_bytes.is_some()
    }
}

/// Member `index` of the set logged to `base`: `DIR/STEM_NNN.EXT` (`run.mcap`, 0 →
/// `run_000.mcap`; no extension → `run_000`).
pub fn member_path(base: &Path, index: usize) -> PathBuf {
    let stem = base.file_stem().unwrap_or_default().to_string_lossy();
    let name = match base.extension() {
        Some(ext) => format!("{stem}_{index:03}.{}", ext.to_string_lossy()),
        None => format!("{stem}_{index:03}"),
    };
    base.with_file_name(name)
}

/// The index of `name` as a member of `base`'s set (`run_012.mcap` → 12), if it is one.
/// `.partial` suffixes are accepted, so a left-over unfinished member counts too.
pub fn member_index(base: &Path, name: &str) -> Option<usize> {
    let name = name.strip_suffix(".partial").unwrap_or(name);
    let stem = base.file_stem()?.to_str()?;
    let rest = name.strip_prefix(stem)?.strip_prefix('_')?;
    let digits = match base.extension() {
        Some(ext) => rest.strip_suffix(ext.to_str()?)?.strip_suffix('.')?,
        None => rest,
    };
    if digits.len() < 3 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Existing members (finished or `.partial`) of `base`'s set, sorted: what a new split run
/// on `base` would clobber.
pub fn existing_members(base: &Path) -> Vec<PathBuf> {
    let dir = match base.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(d) => d.to_path_buf(),
        None => PathBuf::from("."),
    };
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut found: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_str()
                .is_some_and(|n| member_index(base, n).is_some())
        })
        .map(|e| base.with_file_name(e.file_name()))
        .collect();
    // By index, not by name: `run_1000` sorts before `run_999` as text.
    found.sort_by_key(|p| {
        let name = p.file_name().unwrap_or_default().to_string_lossy();
        (member_index(base, &name), name.ends_with(".partial"))
    });
    found
}

/// Why a split set could not be assembled; every variant names a file.
#[derive(Debug, thiserror::Error)]
pub enum SplitError {
    /// A file could not be read or is not a finished MCAP file.
    #[error("{}: {reason}", path.display())]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A member the last file lists is missing.
    #[error("{}: member {index} of the split set `{}` is missing (listed in the last file's `split.files`)", path.display(), last.display())]
    Missing {
        /// The missing member.
        path: PathBuf,
        /// Its index.
        index: usize,
        /// The file that lists it.
        last: PathBuf,
    },
    /// The listing and the files on disk disagree.
    #[error("{}: {reason}", path.display())]
    Inconsistent {
        /// The file whose metadata disagrees.
        path: PathBuf,
        /// How.
        reason: String,
    },
}

/// The `halfcar-hil` metadata record of a finished MCAP file.
pub fn read_metadata(
    path: &Path,
) -> Result<std::collections::BTreeMap<String, String>, SplitError> {
    let bad = |reason: String| SplitError::Unreadable {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| bad(format!("cannot read: {e}")))?;
    let summary = mcap::Summary::read(&bytes)
        .map_err(|e| bad(format!("not a readable MCAP file: {e}")))?
        .ok_or_else(|| bad("no summary section: the file was not finalised".into()))?;
    for idx in &summary.metadata_indexes {
        if idx.name == crate::log::mcap::METADATA_NAME {
            let md = mcap::read::metadata(&bytes, idx)
                .map_err(|e| bad(format!("unreadable metadata record: {e}")))?;
            return Ok(md.metadata);
        }
    }
    Err(bad(format!(
        "no `{}` metadata record",
        crate::log::mcap::METADATA_NAME
    )))
}

/// The split set `path` belongs to, in order: given any member (or a file that is not
/// split, which is returned alone). The members are found by name next to `path`, and
/// checked against the last member's `split.count` and `split.files`: a missing member is
/// an error naming it.
///
/// # Errors
/// [`SplitError`]: an unreadable or unfinished file, a missing member, a listing that does
/// not match.
pub fn set_of(path: &Path) -> Result<Vec<PathBuf>, SplitError> {
    set_of_with(path, &read_metadata)
}

/// How [`set_of_with`] reads a member's `halfcar-hil` metadata.
pub type MetadataReader<'a> =
    &'a dyn Fn(&Path) -> Result<std::collections::BTreeMap<String, String>, SplitError>;

/// [`set_of`] with the metadata read by `read_md` (e.g. a bounded, regular-file read for
/// `report` and `info`); `read_md` is called for `path` and for the set's last member.
///
/// # Errors
/// As [`set_of`], and whatever `read_md` returns.
pub fn set_of_with(path: &Path, read_md: MetadataReader<'_>) -> Result<Vec<PathBuf>, SplitError> {
    let md = read_md(path)?;
    let Some(own) = md.get("split.index") else {
        return Ok(vec![path.to_path_buf()]);
    };
    let inconsistent = |p: &Path, reason: String| SplitError::Inconsistent {
        path: p.to_path_buf(),
        reason,
    };
    let own: usize = own
        .parse()
        .map_err(|_| inconsistent(path, format!("`split.index` = `{own}` is not an index")))?;
    let name = path.file_name().unwrap_or_default().to_string_lossy();
    let base = base_of(path, &name, own)
        .ok_or_else(|| inconsistent(path, format!("`{name}` is not named as member {own}")))?;
    // The last member is the highest index on disk; its listing is the reference.
    let last = existing_members(&base)
        .into_iter()
        .rev()
        .find(|p| !p.to_string_lossy().ends_with(".partial"))
        .unwrap_or_else(|| path.to_path_buf());
    let last_md = if last == path { md } else { read_md(&last)? };
    let files: Vec<String> = match last_md.get("split.files") {
        Some(f) => serde_json::from_str(f)
            .map_err(|e| inconsistent(&last, format!("`split.files` is not a JSON list: {e}")))?,
        None => {
            return Err(inconsistent(
                &last,
                "no `split.files`: the set's last file is missing or the run did not finish".into(),
            ))
        }
    };
    let count = last_md.get("split.count").and_then(|c| c.parse().ok());
    if count != Some(files.len()) {
        return Err(inconsistent(
            &last,
            format!(
                "`split.count` does not match the {} `split.files`",
                files.len()
            ),
        ));
    }
    let mut set = Vec::with_capacity(files.len());
    for (index, file) in files.iter().enumerate() {
        let member = member_path(&base, index);
        if member.file_name().unwrap_or_default().to_string_lossy() != *file {
            return Err(inconsistent(
                &last,
                format!("`split.files` lists `{file}` as member {index}"),
            ));
        }
        if !member.is_file() {
            return Err(SplitError::Missing {
                path: member,
                index,
                last: last.clone(),
            });
        }
        set.push(member);
    }
    Ok(set)
}

/// The base path of a member named `name` with index `index` (`run_002.mcap`, 2 → `run.mcap`).
fn base_of(path: &Path, name: &str, index: usize) -> Option<PathBuf> {
    let (stem, ext) = match name.rsplit_once('.') {
        Some((s, e)) => (s, Some(e)),
        None => (name, None),
    };
    let (base_stem, digits) = stem.rsplit_once('_')?;
    if digits.parse::<usize>().ok()? != index {
        return None;
    }
    let base_name = match ext {
        Some(e) => format!("{base_stem}.{e}"),
        None => base_stem.to_owned(),
    };
    Some(path.with_file_name(base_name))
}

/// Parses a `--split-size`: `500MB`, `1GiB`, `64KiB`, `2000000` (bytes); decimal (kB, MB,
/// GB) and binary (KiB, MiB, GiB) units, case-insensitive; at least [`MIN_SPLIT_BYTES`].
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let scale: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "kb" | "k" => 1e3,
        "mb" | "m" => 1e6,
        "gb" | "g" => 1e9,
        "kib" => 1024.0,
        "mib" => 1024.0 * 1024.0,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        _ => return Err(format!("`{s}`: expected a size like 500MB, 1GiB or 64KiB")),
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("`{s}`: expected a size like 500MB, 1GiB or 64KiB"))?;
    let bytes = v * scale;
    if !(bytes.is_finite() && bytes >= MIN_SPLIT_BYTES as f64 && bytes < 1e18) {
        return Err(format!(
            "`{s}`: expected at least {MIN_SPLIT_BYTES} bytes (64KiB) and at most 1e18"
        ));
    }
    Ok(bytes as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::mcap::{LoggerOptions, McapLogger};
    use crate::log::LogMessage;
    use crate::testing::synthetic_cycle;

    /// A split log of `cycles` synthetic 1 ms cycles, a member per second, in a fresh dir.
    fn split_log(name: &str, cycles: u64) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("halfcar-split-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let base = dir.join("run.mcap");
        let logger = McapLogger::start(LoggerOptions {
            write_partial: true,
            split: SplitOptions {
                every: Some(Duration::from_secs(1)),
                max_bytes: None,
            },
            ..LoggerOptions::new(&base)
        })
        .unwrap();
        logger.set_file_metadata([("tag.x".to_owned(), "y".to_owned())].into());
        let sink = logger.sink();
        for i in 0..cycles {
            assert!(sink.push_blocking(LogMessage::Cycle(synthetic_cycle(i, 1_000_000 * (i + 1)))));
        }
        let stats = logger
            .finish(serde_json::Value::Null, Default::default())
            .unwrap();
        assert_eq!(stats.path, member_path(&base, (cycles as usize - 1) / 1000));
        base
    }

    #[test]
    fn set_of_any_member_is_the_whole_set_and_a_missing_member_is_named() {
        let base = split_log("set", 2_500);
        let set: Vec<PathBuf> = (0..3).map(|i| member_path(&base, i)).collect();
        for member in &set {
            assert_eq!(set_of(member).unwrap(), set, "from {}", member.display());
        }
        assert!(!partial_path_exists(&set), "every member is finalised");
        let first = read_metadata(&set[0]).unwrap();
        assert_eq!(first["split.index"], "0");
        assert_eq!(first["cycles_written"], "1000");
        assert_eq!(
            first["tag.x"], "y",
            "a member closed mid-run has the run's metadata"
        );
        assert!(!first.contains_key("split.files"));
        let last = read_metadata(&set[2]).unwrap();
        assert_eq!(last["split.count"], "3");
        assert_eq!(
            last["split.files"],
            r#"["run_000.mcap","run_001.mcap","run_002.mcap"]"#
        );
        assert_eq!(last["cycles_written"], "500");

        std::fs::remove_file(&set[1]).unwrap();
        let err = set_of(&set[0]).unwrap_err().to_string();
        assert!(
            err.contains("run_001.mcap") && err.contains("missing"),
            "{err}"
        );
        std::fs::remove_dir_all(base.parent().unwrap()).ok();
    }

    #[test]
    fn an_unsplit_log_is_its_own_set() {
        let dir = std::env::temp_dir().join(format!("halfcar-split-one-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("one.mcap");
        let logger = McapLogger::start(LoggerOptions::new(&path)).unwrap();
        logger
            .finish(serde_json::Value::Null, Default::default())
            .unwrap();
        assert_eq!(set_of(&path).unwrap(), vec![path.clone()]);
        let err = set_of(&dir.join("nope.mcap")).unwrap_err().to_string();
        assert!(err.contains("nope.mcap"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    fn partial_path_exists(set: &[PathBuf]) -> bool {
        set.iter()
            .any(|p| crate::log::mcap::partial_path(p).exists())
    }

    #[test]
    fn members_are_named_with_a_three_digit_index_and_recognised() {
        let base = Path::new("/logs/run.mcap");
        assert_eq!(member_path(base, 0), Path::new("/logs/run_000.mcap"));
        assert_eq!(member_path(base, 1234), Path::new("/logs/run_1234.mcap"));
        assert_eq!(member_path(Path::new("x"), 7), Path::new("x_007"));
        assert_eq!(member_index(base, "run_012.mcap"), Some(12));
        assert_eq!(member_index(base, "run_012.mcap.partial"), Some(12));
        for not in [
            "run.mcap",
            "run_12.mcap",
            "run_01a.mcap",
            "other_000.mcap",
            "run_000.txt",
        ] {
            assert_eq!(member_index(base, not), None, "{not}");
        }
        assert_eq!(
            base_of(Path::new("/l/a_b_003.mcap"), "a_b_003.mcap", 3),
            Some(PathBuf::from("/l/a_b.mcap"))
        );
        assert_eq!(base_of(Path::new("/l/a_003.mcap"), "a_003.mcap", 2), None);
    }

    #[test]
    fn sizes_parse_with_units_and_a_minimum() {
        assert_eq!(parse_size("500MB"), Ok(500_000_000));
        assert_eq!(parse_size("1GiB"), Ok(1 << 30));
        assert_eq!(parse_size("64kib"), Ok(65_536));
        assert_eq!(parse_size(" 100000 "), Ok(100_000));
        for bad in ["1", "65535", "12XB", "", "MB", "-5MB", "1e30"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
    }
}
