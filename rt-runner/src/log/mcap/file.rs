//! [`LogTarget`]: what `rt-runner run` checks and holds on its log path before it starts,
//! so that a log never clobbers anything.
//!
//! * **One writer per path.** An exclusive `flock` on `NAME.lock` (next to the log, holding
//!   the owner's pid) is taken before anything else happens to the log. A second run on the
//!   same path is refused (exit 2) naming the pid that holds it; the lock file is removed
//!   when the holder ends, and the kernel drops the lock if it is killed.
//! * **Never an input.** The log path may not be the config file, the vehicle file or a CSV
//!   road of the run (compared after resolving symlinks and `..`).
//! * **Never an existing file** unless the caller allows it (`run --overwrite`,
//!   `log.overwrite = true`): neither `NAME` nor a left-over `NAME.partial` (the readable
//!   part of a run that was killed or failed) is replaced silently.
//!
//! Only missing directories and the lock file are created here. The log itself
//! (`NAME.partial`, renamed to `NAME` when finalised) is created by
//! [`PendingLog::start`](super::PendingLog::start) once the run is accepted.

use std::fs::File;
use std::io::{Read as _, Seek as _, Write as _};
use std::os::unix::fs::MetadataExt as _;
use std::os::unix::io::AsRawFd as _;
use std::path::{Path, PathBuf};

use super::partial_path;

/// `NAME.lock`: the lock file of a log path.
pub fn lock_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_os_string();
    s.push(".lock");
    PathBuf::from(s)
}

/// Why a log path was refused. Every variant names the path.
#[derive(Debug, thiserror::Error)]
pub enum TargetError {
    /// Another process holds the lock.
    #[error("{} is being written by another process (pid {pid}, lock {}): refusing a second writer", path.display(), lock.display())]
    InUse {
        /// The log path.
        path: PathBuf,
        /// The lock file.
        lock: PathBuf,
        /// The holder's pid as it wrote it (0 if unreadable).
        pid: u32,
    },
    /// The log path is one of the run's input files.
    #[error("{} is an input of this run ({what}): a log must never overwrite it", path.display())]
    IsInput {
        /// The log path.
        path: PathBuf,
        /// Which input.
        what: String,
    },
    /// The file exists and overwriting was not allowed.
    #[error("{} already exists{}: pass `--overwrite` (or set `log.overwrite = true`) to replace it, or choose another path", path.display(), if *partial { " (the unfinished log of an earlier run that was killed or failed; it is readable with check_mcap.py --truncated)" } else { "" })]
    Exists {
        /// The existing file.
        path: PathBuf,
        /// True if it is a left-over `NAME.partial`.
        partial: bool,
    },
    /// The path is a directory or another non-file.
    #[error("{} is not a regular file: expected a file path for the MCAP log", path.display())]
    NotAFile {
        /// The log path.
        path: PathBuf,
    },
    /// A directory or the lock file could not be created.
    #[error("cannot create {}: {source}", path.display())]
    Io {
        /// What could not be created.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// A claimed log path: the lock is held until this is dropped, which also removes the
/// lock file.
#[derive(Debug)]
pub struct LogTarget {
    path: PathBuf,
    lock_path: PathBuf,
    lock: Option<File>,
}

impl LogTarget {
    /// Claims `path` for one run: creates missing directories, takes the lock, and refuses
    /// the path if it is one of `inputs` (`(description, path)`) or exists and `overwrite`
    /// is false. See the [module docs](self).
    pub fn claim(
        path: &Path,
        overwrite: bool,
        inputs: &[(String, PathBuf)],
    ) -> Result<Self, TargetError> {
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |source| TargetError::Io { path: p, source }
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io(dir))?;
        }
        let resolved = resolve(path);
        for (what, input) in inputs {
            if resolve(input) == resolved {
                return Err(TargetError::IsInput {
                    path: path.to_path_buf(),
                    what: format!("{what} {}", input.display()),
                });
            }
        }
        let lock_path = lock_path(path);
        let lock = take_lock(path, &lock_path)?;
        let target = LogTarget {
            path: path.to_path_buf(),
            lock_path,
            lock: Some(lock),
        };
        if let Ok(meta) = std::fs::metadata(path) {
            if !meta.is_file() {
                return Err(TargetError::NotAFile {
                    path: path.to_path_buf(),
                });
            }
            if !overwrite {
                return Err(TargetError::Exists {
                    path: path.to_path_buf(),
                    partial: false,
                });
            }
        }
        let partial = partial_path(path);
        if partial.exists() && !overwrite {
            return Err(TargetError::Exists {
                path: partial,
                partial: true,
            });
        }
        Ok(target)
    }

    /// The claimed log path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for LogTarget {
    fn drop(&mut self) {
        // Unlink while still holding the lock: a waiter that opened the old inode finds
        // it unlinked and retries on a fresh file (see `take_lock`).
        let _ = std::fs::remove_file(&self.lock_path);
        drop(self.lock.take());
    }
}

/// `path` made absolute with symlinks and `..` resolved as far as it exists (a log path
/// usually does not exist yet: its directory is resolved and the name appended).
fn resolve(path: &Path) -> PathBuf {
    if let Ok(p) = path.canonicalize() {
        return p;
    }
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    match (abs.parent(), abs.file_name()) {
        (Some(dir), Some(name)) => dir
            .canonicalize()
            .map(|d| d.join(name))
            .unwrap_or_else(|_| abs.clone()),
        _ => abs,
    }
}

fn take_lock(path: &Path, lock_path: &Path) -> Result<File, TargetError> {
    let io = |source| TargetError::Io {
        path: lock_path.to_path_buf(),
        source,
    };
    // A few rounds: the holder may unlink the lock file between our open and our flock.
    for _ in 0..10 {
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(lock_path)
            .map_err(io)?;
        // SAFETY: flock on a file descriptor we own.
        let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if r != 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(io(e));
            }
            let mut text = String::new();
            let _ = f.read_to_string(&mut text);
            return Err(TargetError::InUse {
                path: path.to_path_buf(),
                lock: lock_path.to_path_buf(),
                pid: text.trim().parse().unwrap_or(0),
            });
        }
        // Locked; is it still the file the path names?
        let same = match (f.metadata(), std::fs::metadata(lock_path)) {
            (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
            _ => false,
        };
        if !same {
            continue;
        }
        f.set_len(0).map_err(io)?;
        f.seek(std::io::SeekFrom::Start(0)).map_err(io)?;
        writeln!(f, "{}", std::process::id()).map_err(io)?;
        return Ok(f);
    }
    Err(io(std::io::Error::other(
        "the lock file kept changing under us",
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("halfcar-target-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_second_claim_is_refused_naming_the_pid_and_the_lock_goes_with_the_first() {
        let d = dir("lock");
        let log = d.join("run.mcap");
        let first = LogTarget::claim(&log, false, &[]).unwrap();
        let lock = lock_path(&log);
        assert_eq!(
            std::fs::read_to_string(&lock).unwrap().trim(),
            std::process::id().to_string()
        );
        // flock locks belong to the open file description: a second open in the same
        // process conflicts exactly as another process would.
        let err = LogTarget::claim(&log, true, &[]).unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, TargetError::InUse { .. }), "{text}");
        assert!(
            text.contains(&format!("pid {}", std::process::id())),
            "{text}"
        );
        drop(first);
        assert!(!lock.exists(), "the lock file is removed with its holder");
        assert!(!log.exists(), "claiming creates no log");
        LogTarget::claim(&log, false, &[]).unwrap();
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn existing_files_and_inputs_are_refused() {
        let d = dir("exists");
        let log = d.join("run.mcap");
        std::fs::write(&log, b"earlier run").unwrap();
        let err = LogTarget::claim(&log, false, &[]).unwrap_err();
        assert!(
            matches!(err, TargetError::Exists { partial: false, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("--overwrite"), "{err}");
        LogTarget::claim(&log, true, &[]).unwrap();
        assert_eq!(
            std::fs::read(&log).unwrap(),
            b"earlier run",
            "claim never truncates"
        );

        let other = d.join("other.mcap");
        std::fs::write(partial_path(&other), b"killed run").unwrap();
        let err = LogTarget::claim(&other, false, &[]).unwrap_err();
        assert!(
            matches!(err, TargetError::Exists { partial: true, .. }),
            "{err}"
        );

        // The config, reached through another spelling of the same path.
        let cfg = d.join("bench.toml");
        std::fs::write(&cfg, b"[run]\n").unwrap();
        let spelled = d.join(".").join("bench.toml");
        let inputs = [("the config file".to_string(), cfg.clone())];
        let err = LogTarget::claim(&spelled, true, &inputs).unwrap_err();
        assert!(matches!(err, TargetError::IsInput { .. }), "{err}");
        assert!(err.to_string().contains("the config file"), "{err}");
        assert_eq!(std::fs::read(&cfg).unwrap(), b"[run]\n");

        let err = LogTarget::claim(&d, true, &[]).unwrap_err();
        assert!(matches!(err, TargetError::NotAFile { .. }), "{err}");
        std::fs::remove_dir_all(&d).ok();
    }
}
