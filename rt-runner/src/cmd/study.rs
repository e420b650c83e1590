//! `rt-runner study STUDY.toml [--shard K/N] --out DIR` and `rt-runner study merge DIR`:
//! Monte Carlo and design-of-experiments studies ([`crate::study`]), sharded for a job
//! array and merged back.

use std::path::{Path, PathBuf};

use crate::cmd::args::read_stdin_text;
use crate::config::{read_input_file, MAX_TOML_BYTES};
use crate::output::{self, Inputs};
use crate::process::{self, CmdError, CmdResult, Exit};
use crate::progress::Progress;
use crate::study::{
    read_csv, summary, write_csv, CaseSet, CsvError, Row, Study, MAX_SHARD_ROW_BYTES,
};

/// Options of `rt-runner study`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct StudyArgs {
    /// `merge DIR`: put the shards of DIR together.
    #[command(subcommand)]
    pub merge: Option<StudyCommand>,
    /// Study file, e.g. bench-configs/studies/mass-speed.toml (`-` reads it from stdin;
    /// its `base` then resolves against the working directory).
    pub study: Option<PathBuf>,
    /// Run only shard K of N (K from 0), e.g. `--shard 2/4`; writes DIR/shard-K-of-N.csv.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Output directory (created if missing).
    #[arg(long, default_value = "study-out")]
    pub out: PathBuf,
    /// Worker threads, 1 to 1024 (default: every core).
    #[arg(long, value_parser = parse_threads)]
    pub threads: Option<usize>,
    /// Run a study whose estimate exceeds the caps (4 GiB of memory, 24 core-hours for
    /// this invocation; estimated from cases × 2 runs × horizon/period × 125 ns).
    #[arg(long)]
    pub force: bool,
    /// Run every case in the scalar lean cycle instead of eight to a batch: the
    /// reference the batched rows are checked against, byte for byte.
    #[arg(long)]
    pub scalar: bool,
}

/// `rt-runner study merge`.
#[derive(Debug, clap::Subcommand)]
pub enum StudyCommand {
    /// Check that every shard of DIR is there exactly once, merge them into DIR/cases.csv
    /// and write the summary.
    Merge {
        /// The directory the shards wrote to.
        dir: PathBuf,
        /// The study file the shards ran.
        #[arg(long)]
        study: PathBuf,
    },
}

/// A `--shard` that is not K/N with 0 ≤ K < N.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    /// No `/`.
    #[error("`{0}`: expected K/N, e.g. 0/4")]
    Form(String),
    /// K or N is not a whole number (`which` is `K` or `N`).
    #[error("{which} `{text}`: {source}")]
    Number {
        /// `K` or `N`.
        which: &'static str,
        /// The text given.
        text: String,
        /// Why it does not parse.
        source: std::num::ParseIntError,
    },
    /// K ≥ N, or N = 0.
    #[error("`{0}`: expected 0 ≤ K < N")]
    Range(String),
}

/// Most `--threads`: 1024, far beyond any node's cores (rayon starts every one).
pub const MAX_THREADS: usize = 1024;

fn parse_threads(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if (1..=MAX_THREADS).contains(&n) => Ok(n),
        _ => Err(format!(
            "`{s}`: expected a whole number of worker threads, 1 to {MAX_THREADS}"
        )),
    }
}

fn parse_shard(s: &str) -> Result<(usize, usize), ShardError> {
    let (k, n) = s
        .split_once('/')
        .ok_or_else(|| ShardError::Form(s.to_string()))?;
    let num = |which, text: &str| {
        text.trim().parse().map_err(|source| ShardError::Number {
            which,
            text: text.to_string(),
            source,
        })
    };
    let (k, n): (usize, usize) = (num("K", k)?, num("N", n)?);
    if n == 0 || k >= n {
        return Err(ShardError::Range(s.to_string()));
    }
    Ok((k, n))
}

fn io(path: &Path, e: std::io::Error) -> CmdError {
    CmdError::fault(format!("{}: {e}", path.display()))
}

fn shard_header(study: &Study, k: usize, n: usize, rows: usize) -> String {
    format!(
        "# halfcar-hil study {:016x} shard {k}/{n} cases {rows} of {}",
        study.fingerprint,
        study.cases()
    )
}

/// Writes `path` atomically ([`output::write_with`]): a full disk, a crash or a signal
/// never leaves a truncated result, and the file of an earlier run stays as it was until
/// the new one is complete. The rows are streamed out, not first gathered into one string
/// (31 MB for 10^5 cases).
fn write_whole(
    path: &Path,
    fill: impl FnOnce(&mut dyn std::io::Write) -> std::io::Result<()>,
) -> Result<(), CmdError> {
    Ok(output::write_with(path, fill)?)
}

/// The result files [`write_results`] writes into `dir`.
const RESULT_FILES: [&str; 4] = [
    "cases.csv",
    "summary.txt",
    "summary.json",
    "worst-case.toml",
];

/// Refuses (exit 2) before anything runs or is written: an output of `outputs` (from
/// `flag`, given as `dir`) that is the study file, a file the study reads or one of
/// `more` inputs (a merge's shards), or a `dir` that is not a usable directory.
fn check_outputs(
    study_path: &Path,
    study: &Study,
    more: &[(String, PathBuf)],
    flag: &str,
    dir: &Path,
    outputs: &[PathBuf],
) -> Result<(), CmdError> {
    let mut inputs = Inputs::new();
    inputs.add("the study file", study_path);
    inputs.extend(study.input_files());
    inputs.extend(more.iter().cloned());
    inputs.check_all(flag, dir, outputs)?;
    Ok(output::prepare_dir(flag, dir)?)
}

/// Loads the study file, or with `-` a study read from stdin (its `base` then resolves
/// against the working directory, as `run -` resolves a config's files).
fn load_study(path: &Path) -> Result<Study, CmdError> {
    if path == Path::new("-") {
        let text = read_stdin_text(MAX_TOML_BYTES, "study file")?;
        return Study::from_toml(&text, "the study on stdin", Path::new("."))
            .map_err(|e| CmdError::refused(format!("study read from stdin: {e}")));
    }
    Study::load(path).map_err(|e| CmdError::refused(format!("{}: {e}", path.display())))
}

/// `header`, if any (a shard's `# …` line), then the CSV: its header line and one
/// line per row.
fn write_rows(
    w: &mut dyn std::io::Write,
    header: Option<&str>,
    study: &Study,
    rows: &[Row],
) -> std::io::Result<()> {
    if let Some(h) = header {
        writeln!(w, "{h}")?;
    }
    write_csv(w, &study.columns(), rows)
}

/// Writes cases.csv, summary.txt, summary.json and worst-case.toml for `rows`.
fn write_results(study: &Study, rows: &[Row], dir: &Path) -> Result<String, CmdError> {
    write_whole(&dir.join("cases.csv"), |w| write_rows(w, None, study, rows))?;
    let (text, json, worst) = summary(study, rows);
    write_whole(&dir.join("summary.txt"), |w| w.write_all(text.as_bytes()))?;
    write_whole(&dir.join("summary.json"), |w| writeln!(w, "{json:#}"))?;
    if let Some(w) = worst {
        let toml = study
            .case_toml_standalone(w)
            .map_err(|e| CmdError::fault(e.to_string()))?;
        let p = dir.join("worst-case.toml");
        let note = format!(
            "# The study's worst case (#{w}): re-run it with `rt-runner run {}`.\n",
            p.display()
        );
        write_whole(&p, |w| write!(w, "{note}{toml}"))?;
    }
    Ok(text)
}

/// `rt-runner study`.
pub fn main(args: &StudyArgs) -> CmdResult {
    if let Some(StudyCommand::Merge { dir, study }) = &args.merge {
        return merge(dir, study);
    }
    let Some(path) = &args.study else {
        return Err(CmdError::refused(
            "study: give a study file (rt-runner study STUDY.toml) or `merge DIR --study STUDY.toml`",
        ));
    };
    let mut study = load_study(path)?;
    study.set_batched(!args.scalar);
    let (k, n) = args.shard.unwrap_or((0, 1));
    study
        .check_budget(study.shard_len(k, n), args.force)
        .map_err(|e| CmdError::refused(format!("{}: {e}", path.display())))?;
    let outputs: Vec<PathBuf> = if args.shard.is_some() {
        vec![args.out.join(format!("shard-{k}-of-{n}.csv"))]
    } else {
        RESULT_FILES.iter().map(|f| args.out.join(f)).collect()
    };
    check_outputs(path, &study, &[], "`--out`", &args.out, &outputs)?;
    let t0 = std::time::Instant::now();
    let bar = Progress::new(study.shard_len(k, n) as u64, "study", false);
    let rows = study
        .run_shard(k, n, args.threads, || bar.inc(1))
        .map_err(|e| CmdError::refused(e.to_string()))?;
    bar.finish();
    if process::stop_requested() {
        return Err(CmdError::interrupted(
            "study: stopped by a signal; no rows written",
        ));
    }
    let elapsed = t0.elapsed().as_secs_f64();
    if args.shard.is_some() {
        let p = args.out.join(format!("shard-{k}-of-{n}.csv"));
        let header = shard_header(&study, k, n, rows.len());
        write_whole(&p, |w| write_rows(w, Some(&header), &study, &rows))?;
        return process::emit(
            &format!(
                "study shard {k}/{n}: {} cases in {elapsed:.1} s ({}) → {}\n",
                rows.len(),
                study.cycle_summary(),
                p.display()
            ),
            Exit::Completed,
        );
    }
    let text = write_results(&study, &rows, &args.out)?;
    let failed = rows.iter().filter(|r| r.status != "ok").count();
    // Per thread too: what sizes a Slurm shard (one array task per core).
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let rate = rows.len() as f64 / elapsed.max(1e-9);
    process::emit(
        &format!(
            "{text}{} cases in {elapsed:.1} s ({rate:.0} cases/s, {:.0} per thread on {threads}; {}) → {}\n",
            rows.len(),
            rate / threads as f64,
            study.cycle_summary(),
            args.out.display()
        ),
        if failed == 0 {
            Exit::Completed
        } else {
            Exit::Fault
        },
    )
}

/// `rt-runner study merge DIR --study STUDY.toml`.
fn merge(dir: &Path, study_path: &Path) -> CmdResult {
    let study = load_study(study_path)?;
    let mut shards: Vec<(usize, usize, PathBuf)> = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| io(dir, e))? {
        let p = e.map_err(|e| io(dir, e))?.path();
        let name = p.file_name().and_then(|s| s.to_str()).unwrap_or_default();
        if let Some(rest) = name
            .strip_prefix("shard-")
            .and_then(|s| s.strip_suffix(".csv"))
        {
            let (k, n) = rest
                .split_once("-of-")
                .and_then(|(k, n)| Some((k.parse().ok()?, n.parse().ok()?)))
                .ok_or_else(|| {
                    CmdError::refused(format!("{}: not a shard-K-of-N.csv name", p.display()))
                })?;
            shards.push((k, n, p));
        }
    }
    let Some(&(_, n, _)) = shards.first() else {
        return Err(CmdError::refused(format!(
            "{}: no shard-K-of-N.csv files",
            dir.display()
        )));
    };
    if let Some((_, m, p)) = shards.iter().find(|s| s.1 != n) {
        return Err(CmdError::refused(format!(
            "{}: a shard of {m}, the others are of {n}",
            p.display()
        )));
    }
    let mut missing = Vec::new();
    for k in 0..n {
        match shards.iter().filter(|s| s.0 == k).count() {
            1 => {}
            0 => missing.push(k.to_string()),
            c => {
                return Err(CmdError::refused(format!(
                    "shard {k}/{n} is there {c} times"
                )))
            }
        }
    }
    if !missing.is_empty() {
        return Err(CmdError::refused(format!(
            "{}: shards {} of {n} are missing (re-run them with --shard K/{n})",
            dir.display(),
            missing.join(", ")
        )));
    }
    let shard_inputs: Vec<(String, PathBuf)> = shards
        .iter()
        .map(|(k, n, p)| (format!("shard {k}/{n}"), p.clone()))
        .collect();
    let outputs: Vec<PathBuf> = RESULT_FILES.iter().map(|f| dir.join(f)).collect();
    check_outputs(
        study_path,
        &study,
        &shard_inputs,
        "`merge DIR`",
        dir,
        &outputs,
    )?;
    let columns = study.columns();
    let (f, m) = (study.factor_keys().len(), study.metrics().len());
    let mut rows = Vec::with_capacity(study.cases());
    let mut seen = CaseSet::new(study.cases());
    for (k, _, p) in &shards {
        // A regular file only (not a FIFO, nor a link to /dev/zero), and no larger than
        // its rows can be: the `# …` line, the column header and MAX_SHARD_ROW_BYTES a
        // case.
        let limit = (study.shard_len(*k, n) as u64 + 2).saturating_mul(MAX_SHARD_ROW_BYTES);
        let text = read_input_file(p, limit, "study shard")
            .map_err(|e| CmdError::refused(e.to_string()))?;
        let (first, body) = text.split_once('\n').unwrap_or((&text, ""));
        let expect = format!(
            "# halfcar-hil study {:016x} shard {k}/{n} ",
            study.fingerprint
        );
        if !first.starts_with(&expect) {
            return Err(CmdError::refused(format!(
                "{}: written by another study or shard (`{first}`; expected `{expect}…`)",
                p.display()
            )));
        }
        // By the header: a shard's columns may come in any order (another tool may
        // have rewritten it); one missing is refused by name.
        let before = rows.len();
        rows.extend(read_csv(body, &columns, f, m, 2).map_err(|e| {
            CmdError::refused(match e {
                CsvError::Line { line, source } => format!("{} line {line}: {source}", p.display()),
                e => format!("{}: {e}", p.display()),
            })
        })?);
        // Every case id once, in its shard, with the values the study gives it.
        study
            .check_shard_rows(&p.display().to_string(), *k, n, &rows[before..], &mut seen)
            .map_err(|e| CmdError::refused(e.to_string()))?;
    }
    rows.sort_by_key(|r| r.case);
    let text = write_results(&study, &rows, dir)?;
    process::emit(
        &format!(
            "{text}merged {n} shards, {} cases → {}\n",
            rows.len(),
            dir.join("cases.csv").display()
        ),
        Exit::Completed,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A write that fails half way keeps the earlier file and leaves no partial one; a
    /// whole write replaces it.
    #[test]
    fn a_result_file_is_replaced_whole_or_not_at_all() {
        let dir = std::env::temp_dir().join(format!("study-write-whole-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("cases.csv");
        std::fs::write(&p, "earlier run\n").unwrap();
        let e = write_whole(&p, |w| {
            w.write_all(b"case,status\n0,ok\n")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(
            e.to_string().contains("cases.csv") && e.to_string().contains("disk full"),
            "{e}"
        );
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "earlier run\n");
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left, ["cases.csv"], "no partial file is left");
        write_whole(&p, |w| w.write_all(b"case,status\n0,ok\n")).unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "case,status\n0,ok\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
