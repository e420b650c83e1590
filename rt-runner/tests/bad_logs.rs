//! The log readers on bad input (issue 23 items 4–7): the bad-logs corpus
//! (`tests/data/bad-logs/expected.tsv`) against both `report` and `info`, `--against`
//! with runs that do not compare, a report that derives everything from the log (not from
//! files edited since), and the seeded fuzz of the reader (FUZZ_EXECS, FUZZ_SEED).

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use rt_runner::cmd::report::fuzz;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_rt-runner")
}

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-badlogs-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn bench_configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs")
}

/// A private copy of a shipped config and the vehicle and road files it references, so a
/// test can edit them.
fn config_copy(dir: &Path, name: &str) -> PathBuf {
    for sub in ["vehicles", "roads"] {
        let to = dir.join(sub);
        std::fs::create_dir_all(&to).unwrap();
        for e in std::fs::read_dir(bench_configs().join(sub)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
    let cfg = dir.join(name);
    std::fs::copy(bench_configs().join(name), &cfg).unwrap();
    cfg
}

fn run_log(dir: &Path, cfg: &Path, duration: &str, log: &str) -> PathBuf {
    let log = dir.join(log);
    let out = Command::new(bin())
        .args([
            "run",
            cfg.to_str().unwrap(),
            "--duration",
            duration,
            "--log",
        ])
        .arg(&log)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "run: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    log
}

/// One real run log, shared by the tests of this binary.
fn real_log() -> &'static (PathBuf, Vec<u8>) {
    static LOG: OnceLock<(PathBuf, Vec<u8>)> = OnceLock::new();
    LOG.get_or_init(|| {
        let dir = workdir("real");
        let cfg = config_copy(&dir, "paper-40kmh.toml");
        let log = run_log(&dir, &cfg, "0.3", "real.mcap");
        let bytes = std::fs::read(&log).unwrap();
        (log, bytes)
    })
}

fn rt(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(bin()).args(args).output().unwrap()
}

/// The corpus case `name` as a path in `dir` (generated cases are written there).
fn case_path(name: &str, dir: &Path) -> PathBuf {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/bad-logs");
    let Some(gen) = name.strip_prefix('@') else {
        return data.join(name);
    };
    let bytes = &real_log().1;
    let path = dir.join(format!("{gen}.mcap"));
    let first_chunk = || {
        fuzz::record_offsets(bytes)
            .into_iter()
            .find(|(_, op)| *op == 0x06)
            .expect("the log has a chunk")
            .0
    };
    let write = |b: &[u8]| std::fs::write(&path, b).unwrap();
    match gen {
        "cut-half" => write(&bytes[..bytes.len() / 2]),
        "flip-chunk" => {
            let at = first_chunk();
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            let mut b = bytes.clone();
            b[at + 9 + len / 2] ^= 0x5A;
            write(&b);
        }
        "huge-chunk" => {
            let at = first_chunk();
            let mut b = bytes.clone();
            b[at + 25..at + 33].copy_from_slice(&(1u64 << 40).to_le_bytes());
            write(&b);
        }
        "no-crc" => {
            let at = first_chunk();
            let mut b = bytes.clone();
            b[at + 33..at + 37].fill(0);
            write(&b);
        }
        "dev-zero" => std::os::unix::fs::symlink("/dev/zero", &path).unwrap(),
        "fifo" => {
            let c = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
            // SAFETY: mkfifo on a NUL-terminated path.
            assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        }
        "dir" => std::fs::create_dir(&path).unwrap(),
        cut => {
            let n: usize = cut.strip_prefix("cut-").unwrap().parse().unwrap();
            write(&bytes[..n]);
        }
    }
    path
}

#[test]
fn every_bad_log_of_the_corpus_gets_its_exit_code_and_message_from_report_and_info() {
    let dir = workdir("corpus");
    let table = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/bad-logs/expected.tsv"),
    )
    .unwrap();
    let mut cases = 0;
    for line in table
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
    {
        let cols: Vec<&str> = line.split('\t').collect();
        let (name, exit, fragment) = (cols[0], cols[1].parse::<i32>().unwrap(), cols[2]);
        let path = case_path(name, &dir);
        if !name.starts_with('@') {
            let m = std::fs::metadata(&path).unwrap();
            assert!(m.len() < 20 << 10, "{name}: corpus files stay under 20 KB");
        }
        let out_dir = dir.join(format!("{}.out", name.trim_start_matches('@')));
        for (cmd, out) in [
            (
                "report",
                rt(&[
                    "report".as_ref(),
                    path.as_os_str(),
                    "--out".as_ref(),
                    out_dir.as_os_str(),
                ]),
            ),
            ("info", rt(&["info".as_ref(), path.as_os_str()])),
        ] {
            let stderr = String::from_utf8_lossy(&out.stderr);
            let stdout = String::from_utf8_lossy(&out.stdout);
            assert_eq!(
                out.status.code(),
                Some(exit),
                "{cmd} {name}: stdout {stdout} stderr {stderr}"
            );
            assert!(
                stderr.contains(fragment) || stdout.contains(fragment),
                "{cmd} {name}: expected {fragment:?} in stderr {stderr} / stdout {stdout}"
            );
            if exit == 2 {
                assert!(!stdout.contains("report:"), "{cmd} {name}: {stdout}");
                assert!(stdout.is_empty(), "{cmd} {name}: a refusal prints nothing");
            }
        }
        if exit == 2 {
            assert!(
                !out_dir.join("report.html").exists(),
                "{name}: no report of nothing"
            );
        }
        cases += 1;
    }
    assert!(cases >= 13, "{cases} cases");
    // The truncated case names how much it recovered of what was configured.
    let cut = case_path("@cut-half", &dir);
    let out = rt(&["info".as_ref(), cut.as_os_str()]);
    let text = String::from_utf8_lossy(&out.stdout);
    let n: u64 = text
        .split("truncated: recovered ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{text}"));
    assert!(n > 0 && n < 300, "{text}");
    assert!(
        text.contains(&format!("recovered {n} of ~300 cycles")),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn against_lists_the_keys_in_which_the_runs_differ_and_refuses_what_is_not_a_run() {
    let dir = workdir("against");
    let a = real_log().0.clone();
    let cfg = config_copy(&dir, "iso8608-class-c-60kmh.toml");
    let b = run_log(&dir, &cfg, "0.2", "iso.mcap");
    let out_dir = dir.join("out");
    let out = rt(&[
        "report".as_ref(),
        a.as_os_str(),
        "--against".as_ref(),
        b.as_os_str(),
        "--out".as_ref(),
        out_dir.as_os_str(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("road.speed_kmh: 40.0 (this) vs 60.0 (against)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("road.profile.kind: pothole (this) vs iso8608 (against)"),
        "{stdout}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("report.json")).unwrap())
            .unwrap();
    let keys: Vec<&str> = json["mismatch"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["key"].as_str().unwrap())
        .collect();
    assert!(
        keys.contains(&"road.speed_kmh") && keys.contains(&"horizon_s"),
        "{keys:?}"
    );
    let speed = json["mismatch"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["key"] == "road.speed_kmh")
        .unwrap();
    assert_eq!(
        (speed["this"].as_str(), speed["against"].as_str()),
        (Some("40.0"), Some("60.0"))
    );
    let html = std::fs::read_to_string(out_dir.join("report.html")).unwrap();
    let warn = html
        .find(r#"<div id="mismatch""#)
        .expect("the warning is in the HTML");
    assert!(warn < html.find("<h2>Run</h2>").unwrap(), "at the top");

    // The same run against itself: nothing differs, no warning.
    let same = dir.join("same");
    let out = rt(&[
        "report".as_ref(),
        a.as_os_str(),
        "--against".as_ref(),
        a.as_os_str(),
        "--out".as_ref(),
        same.as_os_str(),
    ]);
    assert!(out.status.success());
    assert!(!String::from_utf8_lossy(&out.stdout).contains("warning"));
    let json = std::fs::read_to_string(same.join("report.json")).unwrap();
    assert!(json.contains(r#""mismatch": []"#), "{json}");

    // An empty or foreign --against file is refused, and no −100 % table is written.
    for bad in ["empty.mcap", "foreign.mcap"] {
        let p = case_path(bad, &dir);
        let o = dir.join(format!("{bad}.out"));
        let out = rt(&[
            "report".as_ref(),
            a.as_os_str(),
            "--against".as_ref(),
            p.as_os_str(),
            "--out".as_ref(),
            o.as_os_str(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad}: {stderr}");
        assert!(stderr.contains("not a halfcar-hil run log"), "{stderr}");
        assert!(!o.join("report.html").exists());
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `report LOG --out OUT`, which must succeed; the HTML it wrote.
fn report_html(log: &Path, out_dir: &Path) -> String {
    let out = rt(&[
        "report".as_ref(),
        log.as_os_str(),
        "--out".as_ref(),
        out_dir.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::read_to_string(out_dir.join("report.html")).unwrap()
}

/// The `data-baseline-key` cells and the limits row of a report.
fn derived(html: &str) -> (Vec<String>, String) {
    let cells = html
        .split("<td data-baseline-key=")
        .skip(1)
        .map(|c| c.split("</td>").next().unwrap().to_string())
        .collect();
    let limits = html
        .split("<th>limits</th><td>")
        .nth(1)
        .and_then(|t| t.split("</td>").next())
        .unwrap()
        .to_string();
    (cells, limits)
}

#[test]
fn the_report_derives_the_baseline_and_static_loads_from_the_log_not_from_edited_files() {
    let dir = workdir("embedded");
    let cfg = config_copy(&dir, "paper-40kmh.toml");
    let log = run_log(&dir, &cfg, "2.4", "run.mcap");
    let before = derived(&report_html(&log, &dir.join("before")));
    assert!(before.1.contains("embedded in the log"), "{}", before.1);
    assert!(before.0.len() > 5, "the baseline is shown: {:?}", before.0);
    // The same car, heavier and stiffer, in the file the run read.
    let vehicle = dir.join("vehicles/camry-2009.toml");
    let text = std::fs::read_to_string(&vehicle).unwrap();
    let edited: String = text
        .lines()
        .map(|l| {
            let key = l.split('=').next().unwrap_or("").trim();
            match key {
                "sprung_mass_kg" | "front_spring_n_per_m" | "rear_spring_n_per_m" => {
                    let v: f64 = l
                        .split('=')
                        .nth(1)
                        .unwrap()
                        .split('#')
                        .next()
                        .unwrap()
                        .trim()
                        .parse()
                        .unwrap();
                    format!("{key} = {}", v * 1.5)
                }
                _ => l.to_string(),
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(edited, text, "the edit changed the vehicle file");
    std::fs::write(&vehicle, edited).unwrap();
    let after = derived(&report_html(&log, &dir.join("after")));
    assert_eq!(
        before, after,
        "the passive baseline and static loads are the run's"
    );

    // The edit is visible to a log that predates embedding (its fallback reads the files
    // as they are now, and says so): the test would notice a report that did the same.
    let bytes = std::fs::read(&log).unwrap();
    let old = dir.join("old.mcap");
    std::fs::write(&old, strip_attachment(&bytes, "resolved.toml")).unwrap();
    let old = derived(&report_html(&old, &dir.join("old")));
    assert!(old.1.contains("as they are now"), "{}", old.1);
    assert_ne!(old.1, before.1, "the fallback sees the edited vehicle");
    std::fs::remove_dir_all(&dir).ok();
}

/// `bytes` with the top-level attachment named `name` renamed (so no reader finds it),
/// the way a log written before that attachment existed looks to the report.
fn strip_attachment(bytes: &[u8], name: &str) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for (at, op) in fuzz::record_offsets(bytes) {
        if op != 0x09 {
            continue;
        }
        // Attachment: log_time(8) create_time(8) name(u32 len + bytes) …
        let n = at + 9 + 16;
        let len = u32::from_le_bytes(b[n..n + 4].try_into().unwrap()) as usize;
        if &b[n + 4..n + 4 + len] == name.as_bytes() {
            b[n + 4] = b'X';
            // Its CRC (the record's last 4 bytes) to 0, "not computed", as it no longer holds.
            let rec_len = u64::from_le_bytes(b[at + 1..at + 9].try_into().unwrap()) as usize;
            let end = at + 9 + rec_len;
            b[end - 4..end].fill(0);
        }
    }
    b
}

#[test]
fn the_reader_survives_seeded_mutations_of_a_real_log() {
    let execs = std::env::var("FUZZ_EXECS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(15_000u64);
    let seed = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x2305_2026_u64);
    let base = &real_log().1;
    let started = std::time::Instant::now();
    let stats = fuzz::run(base, execs, seed);
    eprintln!(
        "fuzz: {stats:?} in {:.1} s, VmHWM {:?} KiB",
        started.elapsed().as_secs_f64(),
        fuzz::peak_rss_kib()
    );
    assert_eq!(
        stats.panics, 0,
        "seed {seed}: first panicking input {:?}",
        stats.first_panic
    );
    assert_eq!(stats.execs, execs);
    // Every class of outcome is reached, so the mutator is not stuck on one.
    assert!(
        stats.accepted > 0 && stats.not_ours > 0 && stats.no_cycles > 0,
        "{stats:?}"
    );
}
