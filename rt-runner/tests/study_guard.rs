//! `study` refuses what it cannot compute (issue 23 item 8), and `study merge` proves
//! its shards (items 9 and 5): every refusal is exit 2, before anything runs, naming the
//! key, the shard, the case id or the column. Each command runs under a time limit: a
//! refusal that regressed would otherwise run for ever (a 10^12 s horizon, a FIFO).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-guard-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs rt-runner with `args`, killed after 60 s (the output then says so).
fn rt(args: &[&str]) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(60) {
            child.kill().unwrap();
            let o = child.wait_with_output().unwrap();
            return (None, format!("killed after 60 s: {}", text(&o)));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    (o.status.code(), text(&o))
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A study file on the shipped plain LQR (the factors as `body`).
fn study_file(dir: &Path, name: &str, body: &str) -> PathBuf {
    let base = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../bench-configs/control/lqr.toml")
        .canonicalize()
        .unwrap();
    let p = dir.join(name);
    std::fs::write(&p, format!("base = \"{}\"\n{body}", base.display())).unwrap();
    p
}

const MASS: &str = "[[factor]]\nkey = \"vehicle.sprung_mass_kg\"\nrange = [700.0, 800.0]\n";
const SPEED: &str = "[[factor]]\nkey = \"road.speed_kmh\"\nrange = [20.0, 60.0]\n";

fn mc(samples: &str, horizon: &str) -> String {
    format!("design = \"monte_carlo\"\nsamples = {samples}\nhorizon_s = {horizon}\n{MASS}{SPEED}")
}

#[test]
fn a_study_it_cannot_compute_is_refused_by_key() {
    let dir = workdir("keys");
    let ff = |steps: &str| {
        (1..=4)
            .map(|i| {
                let key = [
                    "vehicle.sprung_mass_kg",
                    "road.speed_kmh",
                    "vehicle.front_damper_ns_per_m",
                    "vehicle.rear_damper_ns_per_m",
                ][i - 1];
                format!("[[factor]]\nkey = \"{key}\"\nrange = [400.0, 900.0]\nsteps = {steps}\n")
            })
            .collect::<String>()
    };
    let cases: Vec<(&str, String, &str)> = vec![
        ("horizon -1", mc("4", "-1.0"), "`horizon_s`: = -1: expected a horizon in seconds"),
        ("horizon nan", mc("4", "nan"), "`horizon_s`: = NaN: expected"),
        ("horizon 1e12", mc("4", "1e12"), "`horizon_s`: = 1000000000000: expected"),
        ("samples 0", mc("0", "0.2"), "`samples`: = 0: expected 1 to 1000000000"),
        ("samples 2e9", mc("2000000000", "0.2"), "`samples`: = 2000000000: expected 1 to"),
        ("samples 1e9", mc("1000000000", "0.2"), "GiB of memory"),
        ("a long horizon", mc("100000", "100000.0"), "core-hours"),
        (
            "a wrapping factorial",
            format!("design = \"full_factorial\"\nhorizon_s = 0.2\n{}", ff("65536")),
            "65536 × 65536 × 65536 × 65536 levels has more than 1000000000 cases",
        ),
        (
            "too many steps",
            format!("design = \"full_factorial\"\nhorizon_s = 0.2\n{}", ff("100000000")),
            "`steps` = 100000000: expected 2 to 1000000 levels",
        ),
        (
            "a duplicated factor key",
            format!("design = \"monte_carlo\"\nsamples = 4\nhorizon_s = 0.2\n{MASS}{MASS}"),
            "`factor[1] (vehicle.sprung_mass_kg)`: the same key as factor[0]",
        ),
        (
            "a NaN range",
            "design = \"monte_carlo\"\nsamples = 4\nhorizon_s = 0.2\n[[factor]]\nkey = \"road.speed_kmh\"\nrange = [nan, 1.0]\n".into(),
            "`range` = [NaN, 1]: expected finite numbers with min < max",
        ),
        (
            "an inverted range",
            "design = \"monte_carlo\"\nsamples = 4\nhorizon_s = 0.2\n[[factor]]\nkey = \"road.speed_kmh\"\nrange = [2.0, 1.0]\n".into(),
            "`range` = [2, 1]: expected finite numbers with min < max",
        ),
        (
            "a NaN level",
            "design = \"full_factorial\"\nhorizon_s = 0.2\n[[factor]]\nkey = \"road.speed_kmh\"\nvalues = [20.0, nan]\n".into(),
            "`values[1]` = NaN: expected a finite number",
        ),
        (
            "no metrics",
            format!("metrics = []\n{}", mc("4", "0.2")),
            "`metrics`: is empty",
        ),
        (
            "a doubled metric",
            format!("metrics = [\"rms_acc_mps2\", \"peak_force_n\", \"peak_force_n\"]\n{}", mc("4", "0.2")),
            "`peak_force_n` is there twice",
        ),
    ];
    let mut failures = Vec::new();
    for (i, (what, body, expect)) in cases.iter().enumerate() {
        let s = study_file(&dir, &format!("s{i}.toml"), body);
        let out = dir.join(format!("out{i}"));
        let (code, shown) = rt(&["study", s.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        if code != Some(2) || !shown.contains(expect) {
            failures.push(format!(
                "{what}: exit {code:?}, expected 2 with {expect:?}:\n  {shown}"
            ));
        } else if out.exists() {
            failures.push(format!(
                "{what}: refused, but {} was created",
                out.display()
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn zero_threads_are_refused_naming_the_flag_and_the_range() {
    let dir = workdir("threads");
    let s = study_file(&dir, "s.toml", &mc("2", "0.1"));
    let out = dir.join("out");
    let (code, shown) = rt(&[
        "study",
        s.to_str().unwrap(),
        "--threads",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(2), "{shown}");
    assert!(shown.contains("--threads"), "{shown}");
    assert!(shown.contains("1 to 1024"), "{shown}");
}

/// A two-shard study of six cases in `dir/sharded`, and its study file.
fn sharded(dir: &Path) -> (PathBuf, PathBuf) {
    let s = study_file(dir, "study.toml", &mc("6", "0.2"));
    let shards = dir.join("sharded");
    for k in 0..2 {
        let (code, shown) = rt(&[
            "study",
            s.to_str().unwrap(),
            "--shard",
            &format!("{k}/2"),
            "--out",
            shards.to_str().unwrap(),
        ]);
        assert_eq!(code, Some(0), "{shown}");
    }
    (s, shards)
}

/// A copy of the shards in a fresh directory, `edit` applied to the shard file `name`'s
/// lines (the `# …` line, the column header, then one row per case).
fn edited(from: &Path, to: &Path, name: &str, edit: impl Fn(&mut Vec<String>)) -> PathBuf {
    std::fs::create_dir_all(to).unwrap();
    for f in ["shard-0-of-2.csv", "shard-1-of-2.csv"] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
    let p = to.join(name);
    let mut lines: Vec<String> = std::fs::read_to_string(&p)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    edit(&mut lines);
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    to.to_path_buf()
}

/// Field `j` of a CSV line set to `v` (no field of these rows is quoted).
fn set_field(line: &str, j: usize, v: &str) -> String {
    let mut f: Vec<&str> = line.split(',').collect();
    f[j] = v;
    f.join(",")
}

#[test]
fn merge_proves_every_case_once_with_its_own_values() {
    let dir = workdir("merge");
    let (s, shards) = sharded(&dir);
    let s = s.to_str().unwrap();
    // The untouched shards merge.
    let (code, shown) = rt(&["study", "merge", shards.to_str().unwrap(), "--study", s]);
    assert_eq!(code, Some(0), "{shown}");
    type Edit = Box<dyn Fn(&mut Vec<String>)>;
    let cases: Vec<(&str, &str, Edit, &str)> = vec![
        (
            "an edited case id",
            "shard-0-of-2.csv",
            // Row 2 (case 2) claims to be case 4.
            Box::new(|l| l[3] = set_field(&l[3], 0, "4")),
            "shard-0-of-2.csv: case 4: column `vehicle.sprung_mass_kg`",
        ),
        (
            "a case id of no shard",
            "shard-1-of-2.csv",
            Box::new(|l| l[2] = set_field(&l[2], 0, "7")),
            "shard-1-of-2.csv: case 7: not a case of the study",
        ),
        (
            "a wrong factor value",
            "shard-1-of-2.csv",
            Box::new(|l| l[3] = set_field(&l[3], 2, "33.5")),
            "shard-1-of-2.csv: case 3: column `road.speed_kmh` = 33.5",
        ),
        (
            "a duplicated case",
            "shard-0-of-2.csv",
            Box::new(|l| {
                let last = l[l.len() - 1].clone();
                l[3] = last;
            }),
            "shard-0-of-2.csv: case 4: is there twice",
        ),
        (
            "a missing case",
            "shard-1-of-2.csv",
            Box::new(|l| {
                l.remove(3);
            }),
            "shard-1-of-2.csv: case 3 is missing",
        ),
    ];
    let mut failures = Vec::new();
    for (i, (what, name, edit, expect)) in cases.into_iter().enumerate() {
        let d = edited(&shards, &dir.join(format!("e{i}")), name, edit);
        let (code, shown) = rt(&["study", "merge", d.to_str().unwrap(), "--study", s]);
        if code != Some(2) || !shown.contains(expect) {
            failures.push(format!(
                "{what}: exit {code:?}, expected 2 with {expect:?}:\n  {shown}"
            ));
        } else if d.join("cases.csv").exists() {
            failures.push(format!("{what}: refused, but cases.csv was written"));
        }
    }
    // Shard 0's rows copied as shard 1's, its `# …` line edited to say shard 1/2.
    let d = dir.join("copied");
    std::fs::create_dir_all(&d).unwrap();
    let zero = std::fs::read_to_string(shards.join("shard-0-of-2.csv")).unwrap();
    std::fs::write(d.join("shard-0-of-2.csv"), &zero).unwrap();
    std::fs::write(
        d.join("shard-1-of-2.csv"),
        zero.replacen(" shard 0/2 ", " shard 1/2 ", 1),
    )
    .unwrap();
    let (code, shown) = rt(&["study", "merge", d.to_str().unwrap(), "--study", s]);
    let expect = "shard-1-of-2.csv: case 0: belongs to shard 0/2, not to this shard 1/2";
    if code != Some(2) || !shown.contains(expect) {
        failures.push(format!(
            "a copied shard: exit {code:?}, expected 2 with {expect:?}:\n  {shown}"
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn merge_refuses_a_shard_that_is_not_a_regular_file() {
    let dir = workdir("special");
    let (s, shards) = sharded(&dir);
    let s = s.to_str().unwrap();
    let one = shards.join("shard-1-of-2.csv");
    std::fs::remove_file(&one).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &one).unwrap();
    let (code, shown) = rt(&["study", "merge", shards.to_str().unwrap(), "--study", s]);
    assert_eq!(code, Some(2), "{shown}");
    assert!(
        shown.contains("shard-1-of-2.csv") && shown.contains("character device"),
        "{shown}"
    );
    std::fs::remove_file(&one).unwrap();
    let made = Command::new("mkfifo").arg(&one).status().unwrap();
    assert!(made.success());
    let (code, shown) = rt(&["study", "merge", shards.to_str().unwrap(), "--study", s]);
    assert_eq!(code, Some(2), "{shown}");
    assert!(
        shown.contains("shard-1-of-2.csv") && shown.contains("FIFO"),
        "{shown}"
    );
    assert!(!shards.join("cases.csv").exists());
}
