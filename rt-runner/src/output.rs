//! Every file a command writes (other than the MCAP log, which has its own
//! [`LogTarget`](crate::log::mcap::file::LogTarget)) goes through here, so two rules hold
//! for all of them:
//!
//! * **No output replaces an input.** A command records what it reads in [`Inputs`] and
//!   asks [`Inputs::check`] about every output path *before* it writes anything. Both
//!   sides are compared after resolving symlinks and `..` (an output that does not exist
//!   yet is resolved through its nearest existing ancestor), and by device and inode, so a
//!   hard link to an input is caught too. A refusal is exit 2, naming the output, the
//!   flag it came from and the input.
//! * **Nothing is ever half-written under its final name.** [`write_file`] and
//!   [`write_with`] write a hidden temporary file in the same directory, fsync it, rename
//!   it into place and fsync the directory: a full disk, a crash or a signal leaves the
//!   earlier file (or none) and never a truncated one; the temporary file is removed on
//!   failure.
//!
//! [`prepare_dir`] checks an output directory up front (`--out` naming a regular file,
//! a directory that cannot be created or is not writable), so that is a refusal naming the
//! path and what it needs rather than a bare OS error after the work is done.

use std::ffi::CString;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::os::unix::ffi::OsStrExt as _;
use std::os::unix::fs::MetadataExt as _;
use std::path::{Component, Path, PathBuf};

use crate::config::BenchConfig;
use crate::process::CmdError;

/// Why an output was refused or could not be written. Every variant names the path.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The output resolves to (or is a hard link of) one of the command's inputs.
    #[error(
        "{flag} {}: {} would replace {what} {}, an input of this command: an output must never overwrite an input; choose another {flag} (nothing was written)",
        given.display(), output.display(), input.display()
    )]
    IsInput {
        /// The flag or argument the output comes from, e.g. `--out`.
        flag: String,
        /// What the user gave for that flag.
        given: PathBuf,
        /// The output file.
        output: PathBuf,
        /// Which input it is, e.g. `the log` or `--against`.
        what: String,
        /// The input as given.
        input: PathBuf,
    },
    /// An output directory (or a file's directory) is not usable.
    #[error("{flag} {}: {why}", path.display())]
    Dir {
        /// The flag, e.g. `--out`.
        flag: String,
        /// The directory.
        path: PathBuf,
        /// What is wrong and what it needs.
        why: String,
    },
    /// An output file's name is taken by a directory or another non-file.
    #[error("{flag} {}: is {kind}: expected a file name to write (nothing was written)", path.display())]
    NotAFile {
        /// The flag, e.g. `--junit`.
        flag: String,
        /// The output path.
        path: PathBuf,
        /// What is there, e.g. `a directory`.
        kind: &'static str,
    },
    /// Writing, syncing or renaming failed (the temporary file was removed; the final
    /// name is untouched).
    #[error("cannot write {}: {source} (nothing was left under that name)", path.display())]
    Write {
        /// The final output path.
        path: PathBuf,
        /// What the OS said.
        source: io::Error,
    },
}

impl From<OutputError> for CmdError {
    /// A refusal (exit 2) for a path refused before writing, a fault (exit 1) for a
    /// write that failed.
    fn from(e: OutputError) -> Self {
        match e {
            OutputError::Write { .. } => CmdError::fault(e.to_string()),
            e => CmdError::refused(e.to_string()),
        }
    }
}

/// One input file of a command, resolved once.
#[derive(Debug, Clone)]
struct Input {
    what: String,
    path: PathBuf,
    resolved: PathBuf,
    id: Option<(u64, u64)>,
}

/// The files a command reads; see the [module docs](self).
#[derive(Debug, Clone, Default)]
pub struct Inputs {
    files: Vec<Input>,
}

impl Inputs {
    /// No inputs yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `path`, described as `what` (e.g. `the log`, `--against`, `the config`).
    /// `-` (stdin) is no file and is skipped.
    pub fn add(&mut self, what: impl Into<String>, path: &Path) -> &mut Self {
        if path != Path::new("-") {
            self.files.push(Input {
                what: what.into(),
                path: path.to_path_buf(),
                resolved: resolve(path),
                id: file_id(path),
            });
        }
        self
    }

    /// Adds every `(what, path)` of `files`.
    pub fn extend(&mut self, files: impl IntoIterator<Item = (String, PathBuf)>) -> &mut Self {
        for (what, p) in files {
            self.add(what, &p);
        }
        self
    }

    /// Refuses `output` (which came from `flag`, given as `given`) if it is one of the
    /// inputs, after symlinks, or a hard link to one, or if its name is taken by a
    /// directory or another non-file. Writes nothing.
    pub fn check(&self, flag: &str, given: &Path, output: &Path) -> Result<(), OutputError> {
        self.check_not_input(flag, given, output)?;
        match std::fs::metadata(output) {
            Ok(m) if !m.is_file() => Err(OutputError::NotAFile {
                flag: flag.to_string(),
                path: output.to_path_buf(),
                kind: if m.is_dir() {
                    "a directory"
                } else {
                    "not a regular file"
                },
            }),
            _ => Ok(()),
        }
    }

    /// The input half of [`Inputs::check`]: refuses `output` only if it is an input
    /// (after symlinks) or a hard link to one.
    pub fn check_not_input(
        &self,
        flag: &str,
        given: &Path,
        output: &Path,
    ) -> Result<(), OutputError> {
        let resolved = resolve(output);
        let id = file_id(output);
        if let Some(i) = self
            .files
            .iter()
            .find(|i| i.resolved == resolved || (id.is_some() && i.id == id))
        {
            return Err(OutputError::IsInput {
                flag: flag.to_string(),
                given: given.to_path_buf(),
                output: output.to_path_buf(),
                what: i.what.clone(),
                input: i.path.clone(),
            });
        }
        Ok(())
    }

    /// [`Inputs::check`] for every path of `outputs`.
    pub fn check_all<'p>(
        &self,
        flag: &str,
        given: &Path,
        outputs: impl IntoIterator<Item = &'p PathBuf>,
    ) -> Result<(), OutputError> {
        outputs
            .into_iter()
            .try_for_each(|o| self.check(flag, given, o))
    }

    /// Refuses `dir` (from `flag`) when one of the inputs lies directly in it with the
    /// extension `ext` of the files the command writes there under names known only once
    /// it has run (`matrix --csv DIR`): one of them could replace it.
    pub fn check_dir(&self, flag: &str, dir: &Path, ext: &str) -> Result<(), OutputError> {
        let dir_resolved = resolve(dir);
        let hit = self.files.iter().find(|i| {
            i.resolved.parent() == Some(dir_resolved.as_path())
                && i.resolved.extension().is_some_and(|e| e == ext)
        });
        match hit {
            Some(i) => Err(OutputError::IsInput {
                flag: flag.to_string(),
                given: dir.to_path_buf(),
                output: i.resolved.clone(),
                what: i.what.clone(),
                input: i.path.clone(),
            }),
            None => Ok(()),
        }
    }

    /// Checks an output file given directly by `flag` (e.g. `--junit FILE`): not an input,
    /// not a directory, and its directory usable ([`prepare_dir`], which creates it).
    pub fn check_file(&self, flag: &str, path: &Path) -> Result<(), OutputError> {
        self.check(flag, path, path)?;
        match path.parent().filter(|d| !d.as_os_str().is_empty()) {
            Some(dir) => prepare_dir(flag, dir),
            None => prepare_dir(flag, Path::new(".")),
        }
    }
}

/// The files a config reads, described for the messages: the config file itself (unless
/// it came from stdin), its vehicle file and a CSV road.
pub fn config_files(cfg: &BenchConfig) -> Vec<(String, PathBuf)> {
    cfg.input_files()
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            let what = match (i, cfg.source_path.is_some()) {
                (0, true) => "the config file",
                _ if p.extension().is_some_and(|e| e == "csv") => "the CSV road",
                _ => "an input file",
            };
            (what.to_string(), p)
        })
        .collect()
}

/// Makes sure `dir` (from `flag`) is a directory this process can write files into,
/// creating it and its parents if missing. A regular file there, a parent that is a file,
/// a directory that cannot be created or that is not writable is a refusal naming the path
/// and what it needs.
pub fn prepare_dir(flag: &str, dir: &Path) -> Result<(), OutputError> {
    let refuse = |why: String| OutputError::Dir {
        flag: flag.to_string(),
        path: dir.to_path_buf(),
        why,
    };
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => {}
        Ok(_) => {
            return Err(refuse(
                "exists and is not a directory: expected a directory for the output files (it is created if missing)".into(),
            ))
        }
        Err(_) => std::fs::create_dir_all(dir).map_err(|e| {
            refuse(if e.raw_os_error() == Some(libc::ENOTDIR) {
                format!("cannot create this directory: a part of the path is a file, not a directory ({e})")
            } else {
                format!("cannot create this directory ({e}): expected a directory that exists or can be created, with write permission on its parent")
            })
        })?,
    }
    let c = CString::new(dir.as_os_str().as_bytes())
        .map_err(|_| refuse("contains a NUL byte".into()))?;
    // SAFETY: a valid NUL-terminated path; access() only reads it.
    if unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } != 0 {
        let e = io::Error::last_os_error();
        return Err(refuse(format!(
            "the directory is not writable ({e}): it needs write and search permission for this user"
        )));
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically (see the [module docs](self)).
pub fn write_file(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), OutputError> {
    write_with(path, |w| w.write_all(bytes.as_ref()))
}

/// Writes `path` atomically with what `fill` writes (streamed through a 64 KiB buffer,
/// not first gathered into one string): a hidden temporary file beside it, fsync, rename
/// into place, fsync of the directory. On any failure the temporary file is removed and
/// the final name keeps what it had.
pub fn write_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<(), OutputError> {
    write_atomic(path, fill).map_err(|source| OutputError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// [`write_with`] with the plain OS error, for callers with their own error type.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    let tmp = temp_path(path);
    // create_new: never follow or reuse whatever already has the temporary name.
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)?;
    let written = (|| {
        let mut w = BufWriter::with_capacity(1 << 16, file);
        fill(&mut w)?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, path)?;
        // The rename itself must survive a power loss too.
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
        File::open(dir.unwrap_or(Path::new("."))).and_then(|d| d.sync_all())
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// `.NAME.PID.tmp` beside `path`: hidden, and per process so two writers never share it.
fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Device and inode of `path` (following symlinks), if it exists.
fn file_id(path: &Path) -> Option<(u64, u64)> {
    std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
}

/// `path` made absolute with symlinks and `..` resolved as far as it exists: the nearest
/// existing ancestor is canonicalised and the rest appended (`..` in the rest is applied
/// to the text, as nothing there exists to be a symlink).
fn resolve(path: &Path) -> PathBuf {
    if let Ok(p) = path.canonicalize() {
        return p;
    }
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let parts: Vec<Component> = abs.components().collect();
    for k in (1..parts.len()).rev() {
        let Ok(mut p) = parts[..k].iter().collect::<PathBuf>().canonicalize() else {
            continue;
        };
        for part in &parts[k..] {
            match part {
                Component::ParentDir => {
                    p.pop();
                }
                Component::Normal(n) => p.push(n),
                _ => {}
            }
        }
        return p;
    }
    abs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rt-output-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn entries(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_failed_write_leaves_the_earlier_file_and_no_temporary() {
        let d = dir("fail");
        let p = d.join("out.svg");
        std::fs::write(&p, b"earlier").unwrap();
        let e = write_with(&p, |w| {
            w.write_all(&[b'x'; 200_000])?;
            Err(io::Error::from_raw_os_error(libc::ENOSPC))
        })
        .unwrap_err();
        assert!(matches!(e, OutputError::Write { .. }), "{e}");
        assert!(e.to_string().contains("out.svg"), "{e}");
        assert_eq!(std::fs::read(&p).unwrap(), b"earlier");
        assert_eq!(entries(&d), ["out.svg"]);
        // And without an earlier file: nothing at all under the name.
        let q = d.join("new.svg");
        write_with(&q, |_| Err(io::Error::from_raw_os_error(libc::ENOSPC))).unwrap_err();
        assert!(!q.exists());
        assert_eq!(entries(&d), ["out.svg"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_rename_onto_a_directory_fails_and_removes_the_temporary() {
        let d = dir("ontodir");
        let p = d.join("report.html");
        std::fs::create_dir(&p).unwrap();
        write_file(&p, b"<html>").unwrap_err();
        assert!(p.is_dir());
        assert_eq!(entries(&d), ["report.html"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_write_replaces_the_file_whole() {
        let d = dir("ok");
        let p = d.join("a.csv");
        std::fs::write(&p, b"old old old old").unwrap();
        write_file(&p, b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        assert_eq!(entries(&d), ["a.csv"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn outputs_that_are_inputs_are_refused_by_every_route() {
        let d = dir("inputs");
        let input = d.join("run.mcap");
        std::fs::write(&input, b"log").unwrap();
        std::os::unix::fs::symlink(&input, d.join("link.svg")).unwrap();
        std::fs::hard_link(&input, d.join("hard.svg")).unwrap();
        let mut inputs = Inputs::new();
        inputs.add("the log", &input);
        let sub = d.join("sub");
        for out in [
            input.clone(),
            d.join("link.svg"),
            d.join("hard.svg"),
            d.join("./x/../run.mcap"),
            sub.join("../run.mcap"),
        ] {
            let e = inputs.check("--out", &d, &out).unwrap_err();
            assert!(
                matches!(e, OutputError::IsInput { .. }),
                "{}: {e}",
                out.display()
            );
            assert!(e.to_string().contains("the log"), "{e}");
        }
        inputs.check("--out", &d, &d.join("report.html")).unwrap();
        inputs
            .check("--out", &d, &sub.join("deeper/run.mcap"))
            .unwrap();
        let e = inputs.check("--out", &d, &d).unwrap_err();
        assert!(e.to_string().contains("is a directory"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn an_output_directory_that_is_a_file_is_refused_by_name() {
        let d = dir("notdir");
        let f = d.join("file");
        std::fs::write(&f, b"x").unwrap();
        let e = prepare_dir("--out", &f).unwrap_err().to_string();
        assert!(
            e.contains("--out") && e.contains("file") && e.contains("not a directory"),
            "{e}"
        );
        let e = prepare_dir("--out", &f.join("sub"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("is a file, not a directory"), "{e}");
        prepare_dir("--out", &d.join("new/deeper")).unwrap();
        assert!(d.join("new/deeper").is_dir());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
