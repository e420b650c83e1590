//! Issue 23 item 1 and its file-handling LOW items, end to end through the CLI: no output
//! of any command replaces one of its inputs (by name, through a symlink or a hard link),
//! every refusal comes before anything is written, a full disk leaves no truncated file
//! under a final name, an unusable `--out` is a refusal naming the path, `-` reads a
//! config (or a study) from stdin wherever one is read, and every path a `--help` names
//! exists.
//!
//! The disk cases mount a tiny tmpfs and need root (CI runs as root); without root they
//! say so and check nothing.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_rt-runner");

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-out-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel)
        .canonicalize()
        .unwrap()
}

/// `bench-configs/NAME` written to `path` with its vehicle path made absolute.
fn config_at(name: &str, path: &Path) -> PathBuf {
    let vehicle = repo("bench-configs/vehicles/camry-2009.toml");
    let text = std::fs::read_to_string(repo(&format!("bench-configs/{name}")))
        .unwrap()
        .replace("vehicles/camry-2009.toml", vehicle.to_str().unwrap());
    std::fs::write(path, text).unwrap();
    path.to_path_buf()
}

/// Runs `rt-runner ARGS` with `stdin` fed to it (and closed), at most 60 s.
fn rt_in(args: &[&str], stdin: &[u8], cwd: Option<&Path>) -> Output {
    let mut cmd = Command::new(BIN);
    cmd.args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(d) = cwd {
        cmd.current_dir(d);
    }
    let mut child = cmd.spawn().unwrap();
    let mut input = child.stdin.take().unwrap();
    let _ = input.write_all(stdin);
    drop(input);
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("rt-runner {args:?} still running after 60 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}

fn rt(args: &[&str]) -> Output {
    rt_in(args, b"", None)
}

fn err_of(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts `o` is a refusal (exit 2) whose message contains every one of `parts`.
fn refused(o: &Output, parts: &[&str]) -> String {
    let err = err_of(o);
    assert_eq!(o.status.code(), Some(2), "expected exit 2: {err}");
    for p in parts {
        assert!(err.contains(p), "{p:?} not in: {err}");
    }
    err
}

/// A short real run's MCAP log at `path`.
fn make_log(dir: &Path, path: &Path) {
    let cfg = config_at("paper-40kmh.toml", &dir.join("run-config.toml"));
    let o = rt(&[
        "run",
        cfg.to_str().unwrap(),
        "--duration",
        "0.2",
        "--log",
        path.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "run: {}", err_of(&o));
    std::fs::remove_file(cfg).unwrap();
}

fn names(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The figure files a real report writes (from a run, not copied from the code).
fn figure_names(dir: &Path, log: &Path) -> Vec<String> {
    let out = dir.join("reference.report");
    let o = rt(&[
        "report",
        log.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", err_of(&o));
    let all = names(&out);
    assert!(all.contains(&"report.html".to_string()), "{all:?}");
    assert!(
        !all.iter().any(|n| n.starts_with('.')),
        "no temporary left: {all:?}"
    );
    let svgs: Vec<String> = all.into_iter().filter(|n| n.ends_with(".svg")).collect();
    assert!(svgs.len() >= 5, "{svgs:?}");
    std::fs::remove_dir_all(out).unwrap();
    svgs
}

#[test]
fn report_never_writes_over_its_log_or_the_against_log() {
    let dir = workdir("report");
    let log = dir.join("run.mcap");
    make_log(&dir, &log);
    let bytes = std::fs::read(&log).unwrap();
    let figures = figure_names(&dir, &log);
    let d = dir.join("d");
    // The log named like the page or like any figure, with --out its own directory.
    for name in std::iter::once("report.html".to_string()).chain(figures.iter().cloned()) {
        std::fs::create_dir_all(&d).unwrap();
        let input = d.join(&name);
        std::fs::copy(&log, &input).unwrap();
        let o = rt(&[
            "report",
            input.to_str().unwrap(),
            "--out",
            d.to_str().unwrap(),
        ]);
        refused(&o, &["`--out`", "would replace the log", &name]);
        assert_eq!(std::fs::read(&input).unwrap(), bytes, "{name} is untouched");
        assert_eq!(
            names(&d),
            std::slice::from_ref(&name),
            "nothing else was written"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }
    // An --against log where a figure goes.
    std::fs::create_dir_all(&d).unwrap();
    let against = d.join(&figures[0]);
    std::fs::copy(&log, &against).unwrap();
    let o = rt(&[
        "report",
        log.to_str().unwrap(),
        "--against",
        against.to_str().unwrap(),
        "--out",
        d.to_str().unwrap(),
    ]);
    refused(&o, &["would replace the `--against` log", &figures[0]]);
    assert_eq!(std::fs::read(&against).unwrap(), bytes);
    assert_eq!(names(&d), [figures[0].clone()]);
    std::fs::remove_dir_all(&d).unwrap();
    // A symlink and a hard link to the log where the page goes.
    for (kind, link) in [
        (
            "symlink",
            (|a, b| std::os::unix::fs::symlink(a, b)) as fn(&Path, &Path) -> std::io::Result<()>,
        ),
        ("hard link", |a, b| std::fs::hard_link(a, b)),
    ] {
        std::fs::create_dir_all(&d).unwrap();
        link(&log, &d.join("report.html")).unwrap();
        let o = rt(&[
            "report",
            log.to_str().unwrap(),
            "--out",
            d.to_str().unwrap(),
        ]);
        refused(&o, &["would replace the log"]);
        assert_eq!(
            std::fs::read(&log).unwrap(),
            bytes,
            "{kind}: the log is untouched"
        );
        assert_eq!(
            names(&d),
            ["report.html"],
            "{kind}: nothing else was written"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_directory_where_an_output_goes_is_refused_before_anything_is_written() {
    let dir = workdir("dirclash");
    let log = dir.join("run.mcap");
    make_log(&dir, &log);
    let d = dir.join("d");
    std::fs::create_dir_all(d.join("report.html")).unwrap();
    let o = rt(&[
        "report",
        log.to_str().unwrap(),
        "--out",
        d.to_str().unwrap(),
    ]);
    refused(&o, &["report.html", "is a directory"]);
    assert_eq!(names(&d), ["report.html"], "no figure was written");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn study_and_merge_never_write_over_the_study_file_or_a_shard() {
    let dir = workdir("study");
    let base = repo("bench-configs/control/lqr.toml");
    let study_text = std::fs::read_to_string(repo("bench-configs/studies/mass-speed.toml"))
        .unwrap()
        .replace("../control/lqr.toml", base.to_str().unwrap());
    // The study file where its cases.csv goes.
    let study = dir.join("cases.csv");
    std::fs::write(&study, &study_text).unwrap();
    let o = rt(&[
        "study",
        study.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    refused(&o, &["`--out`", "would replace the study file"]);
    assert_eq!(std::fs::read_to_string(&study).unwrap(), study_text);
    assert_eq!(names(&dir), ["cases.csv"]);
    // A merge whose study file is where its summary goes.
    let m = dir.join("m");
    std::fs::create_dir_all(&m).unwrap();
    let shard = m.join("shard-0-of-1.csv");
    std::fs::write(&shard, b"# a shard\n").unwrap();
    let study = m.join("summary.txt");
    std::fs::write(&study, &study_text).unwrap();
    let o = rt(&[
        "study",
        "merge",
        m.to_str().unwrap(),
        "--study",
        study.to_str().unwrap(),
    ]);
    refused(&o, &["would replace the study file", "summary.txt"]);
    assert_eq!(std::fs::read_to_string(&study).unwrap(), study_text);
    // cases.csv a symlink to a shard.
    std::fs::rename(&study, dir.join("study.toml")).unwrap();
    std::os::unix::fs::symlink(&shard, m.join("cases.csv")).unwrap();
    let o = rt(&[
        "study",
        "merge",
        m.to_str().unwrap(),
        "--study",
        dir.join("study.toml").to_str().unwrap(),
    ]);
    refused(&o, &["would replace shard 0/1"]);
    assert_eq!(std::fs::read(&shard).unwrap(), b"# a shard\n");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn matrix_verify_jitter_and_run_never_write_over_their_inputs() {
    let dir = workdir("others");
    // matrix --plots DIR with the config where summary.html goes.
    let cfg = config_at("paper-matrix.toml", &dir.join("summary.html"));
    let before = std::fs::read(&cfg).unwrap();
    let o = rt(&[
        "matrix",
        cfg.to_str().unwrap(),
        "--plots",
        dir.to_str().unwrap(),
    ]);
    refused(&o, &["`--plots`", "would replace the config file"]);
    assert_eq!(std::fs::read(&cfg).unwrap(), before);
    // matrix --csv DIR holding the config's CSV road.
    let road = dir.join("speed-bump.csv");
    std::fs::copy(repo("bench-configs/roads/speed-bump.csv"), &road).unwrap();
    let csv_cfg = config_at("paper-matrix.toml", &dir.join("csv-road.toml"));
    let text: String = std::fs::read_to_string(&csv_cfg)
        .unwrap()
        .lines()
        .filter(|l| {
            !["start_s", "depth_m", "width_m"]
                .iter()
                .any(|k| l.starts_with(k))
        })
        .map(|l| match l {
            "kind = \"pothole\"" => format!("kind = \"csv\"\nfile = \"{}\"\n", road.display()),
            l => format!("{l}\n"),
        })
        .collect();
    assert!(text.contains("speed-bump.csv"), "{text}");
    std::fs::write(&csv_cfg, &text).unwrap();
    let road_before = std::fs::read(&road).unwrap();
    let o = rt(&[
        "matrix",
        csv_cfg.to_str().unwrap(),
        "--csv",
        dir.to_str().unwrap(),
    ]);
    refused(&o, &["`--csv`", "would replace the CSV road"]);
    assert_eq!(std::fs::read(&road).unwrap(), road_before);
    // slew-verify --junit the config itself.
    let can = config_at("can-closed-loop.toml", &dir.join("can.toml"));
    let before = std::fs::read(&can).unwrap();
    let o = rt(&[
        "slew-verify",
        can.to_str().unwrap(),
        "--junit",
        can.to_str().unwrap(),
    ]);
    refused(&o, &["`--junit`", "would replace the config file"]);
    assert_eq!(std::fs::read(&can).unwrap(), before);
    // jitter --svg the cyclictest file.
    let ct = dir.join("ct.txt");
    std::fs::write(&ct, b"# cyclictest histogram\n").unwrap();
    let o = rt(&[
        "jitter",
        "--duration",
        "10ms",
        "--against-cyclictest",
        ct.to_str().unwrap(),
        "--svg",
        ct.to_str().unwrap(),
    ]);
    refused(
        &o,
        &["`--svg`", "would replace the `--against-cyclictest` file"],
    );
    assert_eq!(std::fs::read(&ct).unwrap(), b"# cyclictest histogram\n");
    // run --log a hard link of its config.
    let run_cfg = config_at("paper-40kmh.toml", &dir.join("run.toml"));
    let before = std::fs::read(&run_cfg).unwrap();
    let link = dir.join("run.mcap");
    std::fs::hard_link(&run_cfg, &link).unwrap();
    let o = rt(&[
        "run",
        run_cfg.to_str().unwrap(),
        "--duration",
        "0.1",
        "--log",
        link.to_str().unwrap(),
        "--overwrite",
    ]);
    refused(&o, &["`log.path`", "would replace the config file"]);
    assert_eq!(std::fs::read(&run_cfg).unwrap(), before);
    std::fs::remove_dir_all(&dir).ok();
}

fn is_root() -> bool {
    // SAFETY: geteuid cannot fail.
    unsafe { libc::geteuid() == 0 }
}

/// A tmpfs mounted on a directory, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, opts: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(dir).unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", opts, "tmpfs"])
            .arg(dir)
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_report_on_a_full_disk_leaves_no_truncated_file() {
    if !is_root() {
        eprintln!("not root: cannot mount a tmpfs; the unit tests of rt_runner::output cover it");
        return;
    }
    let dir = workdir("full");
    let log = dir.join("run.mcap");
    make_log(&dir, &log);
    let Some(fs) = Tmpfs::mount(&dir.join("fs"), "size=48k") else {
        eprintln!("mount failed: skipping the disk-full case");
        return;
    };
    let out = fs.0.join("r");
    let o = rt(&[
        "report",
        log.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = err_of(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cannot write") && err.contains("No space left"),
        "{err}"
    );
    let left = names(&out);
    assert!(
        !left.iter().any(|n| n.starts_with('.')),
        "a temporary was left: {left:?}"
    );
    assert!(!left.contains(&"report.html".to_string()), "{left:?}");
    for n in &left {
        let text = std::fs::read_to_string(out.join(n)).unwrap();
        assert!(text.trim_end().ends_with("</svg>"), "{n} is truncated");
    }
    drop(fs);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_unusable_out_directory_is_refused_naming_the_path() {
    let dir = workdir("badout");
    let log = dir.join("run.mcap");
    make_log(&dir, &log);
    let file = dir.join("a-file");
    std::fs::write(&file, b"keep").unwrap();
    let l = log.to_str().unwrap();
    let f = file.to_str().unwrap();
    let o = rt(&["report", l, "--out", f]);
    refused(&o, &["`--out`", f, "is not a directory"]);
    let sub = file.join("sub");
    let o = rt(&["report", l, "--out", sub.to_str().unwrap()]);
    refused(&o, &["`--out`", "is a file, not a directory"]);
    let study = repo("bench-configs/studies/mass-speed.toml");
    let o = rt(&["study", study.to_str().unwrap(), "--out", f]);
    refused(&o, &["`--out`", f, "is not a directory"]);
    assert_eq!(std::fs::read(&file).unwrap(), b"keep");
    // Read-only: refused even for root, who may write anywhere else.
    if is_root() {
        if let Some(fs) = Tmpfs::mount(&dir.join("ro"), "ro,size=16k") {
            let o = rt(&["report", l, "--out", fs.0.to_str().unwrap()]);
            refused(
                &o,
                &["`--out`", "not writable", "write and search permission"],
            );
            let o = rt(&["report", l, "--out", fs.0.join("new").to_str().unwrap()]);
            refused(&o, &["`--out`", "cannot create this directory"]);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A config every validator refuses by one key: its message names the key.
const BAD_CONFIG: &[u8] = b"[actuator]\nmax_force_n = 1e9\n";

#[test]
fn a_config_on_stdin_is_read_by_every_command_that_reads_a_config() {
    for args in [
        &["modes", "-"][..],
        &["matrix", "-"],
        &["tune", "-"],
        &["sweep", "-"],
        &["rig-sim", "-"],
        &["ecu-sim", "-"],
        &["latency", "-"],
        &["slew-verify", "-"],
        &["watchdog-verify", "-"],
        &["shm-bench", "-"],
    ] {
        let o = rt_in(args, BAD_CONFIG, None);
        let err = refused(&o, &["actuator.max_force_n", "(config read from stdin)"]);
        assert!(!err.contains("cannot read config file"), "{args:?}: {err}");
    }
    // A rig-sim child cannot read our stdin: refused rather than emulating another rig
    // (with `--arm`, past the guard of the unclassifiable vcan0, and before any socket).
    let can = std::fs::read(repo("bench-configs/can-closed-loop.toml")).unwrap();
    let o = rt_in(
        &["slew-verify", "-", "--spawn-rig", "--arm"],
        &can,
        Some(&repo("bench-configs")),
    );
    refused(&o, &["--spawn-rig with the config on stdin"]);
    // A good one, its vehicle file relative to the working directory.
    let cfg = std::fs::read(repo("bench-configs/paper-40kmh.toml")).unwrap();
    let o = rt_in(&["modes", "-"], &cfg, Some(&repo("bench-configs")));
    assert_eq!(o.status.code(), Some(0), "{}", err_of(&o));
    assert!(!o.stdout.is_empty());
    // And elsewhere the same relative path is not found: it was the cwd that counted.
    let o = rt_in(&["modes", "-"], &cfg, Some(&repo("bench-configs/studies")));
    refused(&o, &["vehicles/camry-2009.toml"]);
}

#[test]
fn a_study_on_stdin_resolves_its_base_against_the_working_directory() {
    let study = b"base = \"bench-configs/control/lqr.toml\"\ndesign = \"monte_carlo\"\nsamples = 0\n\n[[factor]]\nkey = \"road.speed_kmh\"\nrange = [20.0, 60.0]\n";
    let root = repo("");
    let o = rt_in(
        &["study", "-", "--out", "/nonexistent-never-written"],
        study,
        Some(&root),
    );
    let err = refused(&o, &["study read from stdin", "samples"]);
    assert!(
        !err.contains("base"),
        "the base resolved against the cwd: {err}"
    );
    assert!(!Path::new("/nonexistent-never-written").exists());
}

/// Every subcommand path (`study`, `study merge`, …) from the `Commands:` lists.
fn subcommands(prefix: &[String], out: &mut Vec<Vec<String>>) {
    let mut args = prefix.to_vec();
    args.push("--help".into());
    let o = Command::new(BIN).args(&args).output().unwrap();
    assert!(o.status.success(), "{args:?}");
    let text = String::from_utf8(o.stdout).unwrap();
    out.push(prefix.to_vec());
    let Some((_, rest)) = text.split_once("Commands:\n") else {
        return;
    };
    for line in rest.lines() {
        if !line.starts_with("  ") {
            break;
        }
        let name = line.split_whitespace().next().unwrap_or_default();
        if name.is_empty() || name == "help" {
            continue;
        }
        let mut p = prefix.to_vec();
        p.push(name.to_string());
        subcommands(&p, out);
    }
}

#[test]
fn every_path_a_help_text_names_exists() {
    let mut cmds = Vec::new();
    subcommands(&[], &mut cmds);
    assert!(cmds.len() > 15, "{cmds:?}");
    let root = repo("");
    let top: Vec<String> = names(&root);
    let mut named = 0;
    for c in &cmds {
        let mut args = c.clone();
        args.push("--help".into());
        let text =
            String::from_utf8(Command::new(BIN).args(&args).output().unwrap().stdout).unwrap();
        for word in text.split(|ch: char| ch.is_whitespace() || "`'\"(),;:[]<>=".contains(ch)) {
            let word = word.trim_end_matches('.');
            let first = word.split('/').next().unwrap_or_default();
            if !word.contains('/') || !top.iter().any(|t| t == first) {
                continue;
            }
            named += 1;
            assert!(
                root.join(word).exists(),
                "`rt-runner {} --help` names {word}, which does not exist",
                c.join(" ")
            );
        }
    }
    assert!(named >= 5, "only {named} paths found: is the scan broken?");
}
