//! `rt-runner study`: a sharded study merges to exactly the unsharded result (the same
//! bytes), whatever the order the shards ran in; an incomplete or foreign set of shards
//! is refused; bad factors are refused by name; the worst case re-runs with `run`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_rt-runner")
}

fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-study-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The main job on the linear tyre, written into `dir` (the vehicle path made absolute).
/// These tests are of the batched cycle and the affine map, which hold the linear tyre
/// only; the main job itself runs the unilateral tyre, one case at a time on RK4.
fn base(dir: &Path) -> PathBuf {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
    let vehicle = configs
        .join("vehicles/camry-2009.toml")
        .canonicalize()
        .unwrap();
    let text = std::fs::read_to_string(configs.join("pothole-40kmh.toml")).unwrap();
    let from = "tyre = \"unilateral\"";
    assert!(text.contains(from), "pothole-40kmh.toml has no {from}");
    let p = dir.join("main-job-linear.toml");
    std::fs::write(
        &p,
        text.replace(from, "tyre = \"linear\"")
            .replace("vehicles/camry-2009.toml", vehicle.to_str().unwrap()),
    )
    .unwrap();
    p
}

fn study_file(dir: &Path, body: &str) -> PathBuf {
    let p = dir.join("study.toml");
    std::fs::write(
        &p,
        format!(
            "base = \"{}\"\nhorizon_s = 0.6\nseed = 11\n{body}",
            base(dir).display()
        ),
    )
    .unwrap();
    p
}

const MC: &str = "design = \"monte_carlo\"\nsamples = 23\n\
[[factor]]\nkey = \"vehicle.sprung_mass_kg\"\ndistribution = \"normal\"\nmean = 740.0\nsd = 40.0\n\
[[factor]]\nkey = \"road.speed_kmh\"\nrange = [20.0, 60.0]\n";

fn rt(args: &[&str]) -> Output {
    Command::new(exe()).args(args).output().unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn four_shards_in_any_order_merge_to_the_unsharded_bytes() {
    let dir = workdir("shards");
    let s = study_file(&dir, MC);
    let s = s.to_str().unwrap();
    let whole = dir.join("whole");
    let o = rt(&["study", s, "--out", whole.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let sharded = dir.join("sharded");
    for k in [3, 1, 0, 2] {
        let o = rt(&[
            "study",
            s,
            "--shard",
            &format!("{k}/4"),
            "--out",
            sharded.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o));
    }
    let o = rt(&["study", "merge", sharded.to_str().unwrap(), "--study", s]);
    assert!(o.status.success(), "{}", text(&o));
    for f in ["cases.csv", "summary.json", "summary.txt"] {
        let a = std::fs::read(whole.join(f)).unwrap();
        let b = std::fs::read(sharded.join(f)).unwrap();
        assert!(a == b, "{f} differs after the merge");
    }
    let csv = std::fs::read_to_string(whole.join("cases.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 23);
    // Every case ran both controllers, and the factors vary.
    assert!(
        rows.iter().all(|r| r.split(',').nth(3) == Some("ok")),
        "{csv}"
    );
    let masses: std::collections::BTreeSet<&str> =
        rows.iter().map(|r| r.split(',').nth(1).unwrap()).collect();
    assert_eq!(masses.len(), 23);

    // A missing shard, a shard of another study: refused, naming what is wrong.
    std::fs::remove_file(sharded.join("shard-2-of-4.csv")).unwrap();
    let o = rt(&["study", "merge", sharded.to_str().unwrap(), "--study", s]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("shards 2 of 4 are missing"),
        "{}",
        text(&o)
    );
    let other = study_file(&dir, &MC.replace("samples = 23", "samples = 22"));
    let o = rt(&[
        "study",
        other.to_str().unwrap(),
        "--shard",
        "2/4",
        "--out",
        sharded.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = rt(&["study", "merge", sharded.to_str().unwrap(), "--study", s]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("another study"), "{}", text(&o));
}

#[test]
fn bad_factors_are_refused_by_name() {
    let dir = workdir("bad");
    for (body, fragment) in [
        (
            "design = \"full_factorial\"\n[[factor]]\nkey = \"vehicle.sprung_mass\"\nvalues = [700.0]\n",
            "vehicle.sprung_mass",
        ),
        (
            "design = \"full_factorial\"\n[[factor]]\nkey = \"road.speed_kmh\"\nrange = [20.0, 60.0]\n",
            "needs `steps`",
        ),
        (
            "design = \"monte_carlo\"\n[[factor]]\nkey = \"road.speed_kmh\"\nrange = [20.0, 60.0]\n",
            "samples",
        ),
        (
            "design = \"monte_carlo\"\nsamples = 3\nbogus = 1\n[[factor]]\nkey = \"road.speed_kmh\"\nrange = [20.0, 60.0]\n",
            "bogus",
        ),
    ] {
        let s = study_file(&dir, body);
        let o = rt(&["study", s.to_str().unwrap(), "--out", dir.join("o").to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{body}: {}", text(&o));
        assert!(text(&o).contains(fragment), "{body}: {}", text(&o));
    }
}

#[test]
fn the_worst_case_reruns_with_run() {
    let dir = workdir("worst");
    let s = study_file(
        &dir,
        "design = \"full_factorial\"\n[[factor]]\nkey = \"vehicle.front_damper_ns_per_m\"\nvalues = [400.0, 1147.0]\n",
    );
    let out = dir.join("o");
    let o = rt(&["study", s.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let worst = out.join("worst-case.toml");
    let body = std::fs::read_to_string(&worst).unwrap();
    assert!(body.contains("front_damper_ns_per_m"), "{body}");
    // The base leaves the integrator unset: the study ran the affine map (linear tyre)
    // and says so, so that `run` re-runs the case on the same integrator.
    assert!(body.contains("integrator = \"affine\""), "{body}");
    // From another directory: its paths are absolute.
    let o = Command::new(exe())
        .current_dir(std::env::temp_dir())
        .args([
            "run",
            worst.to_str().unwrap(),
            "--duration",
            "0.1s",
            "--no-log",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
}

/// The rows do not depend on the number of worker threads: one and two threads (and
/// rayon's work stealing between them) write the same bytes.
#[test]
fn one_and_two_threads_write_the_same_bytes() {
    let dir = workdir("threads");
    let s = study_file(&dir, MC);
    let s = s.to_str().unwrap();
    let out = |n: &str| {
        let d = dir.join(format!("t{n}"));
        let o = rt(&["study", s, "--threads", n, "--out", d.to_str().unwrap()]);
        assert!(o.status.success(), "{}", text(&o));
        d
    };
    let (one, two) = (out("1"), out("2"));
    for f in ["cases.csv", "summary.json", "summary.txt"] {
        let a = std::fs::read(one.join(f)).unwrap();
        let b = std::fs::read(two.join(f)).unwrap();
        assert!(a == b, "{f} differs between 1 and 2 threads");
    }
    // worst-case.toml names its own path in its first line; the config below it is the same.
    let body = |d: &Path| {
        let t = std::fs::read_to_string(d.join("worst-case.toml")).unwrap();
        t.lines().skip(1).collect::<Vec<_>>().join("\n")
    };
    assert_eq!(body(&one), body(&two));
    let rows = std::fs::read_to_string(one.join("cases.csv")).unwrap();
    assert_eq!(rows.lines().count(), 24, "{rows}");
}

/// Every study shipped in `bench-configs/studies` loads (its base, factors and metrics
/// are valid) and its first case runs to an `ok` row: a user's copy starts from a study
/// that works.
#[test]
fn every_shipped_study_loads_and_runs_its_first_case() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/studies");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let study = rt_runner::study::Study::load(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let row = study.run(0).to_csv();
            assert!(row.contains(",ok,"), "{}: case 0: {row}", path.display());
            names.push(path.file_name().unwrap().to_string_lossy().into_owned());
        }
    }
    names.sort();
    for want in ["comfort-mass-speed.toml", "mass-speed.toml", "mc-100k.toml"] {
        assert!(names.iter().any(|n| n == want), "{want} missing: {names:?}");
    }
}

/// The final line says which cycle ran the cases: batched for a law on the true state
/// (the comfort preset), one at a time with the reason for the LQG (its observer reads
/// the noisy sensors) and for the RK4 integrator, and `--scalar` when asked for.
#[test]
fn the_final_line_names_the_cycle_and_why_not_batched() {
    let dir = workdir("cycle");
    let control = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/control");
    let batched = study_file(&dir, MC);
    let lqg = dir.join("lqg.toml");
    std::fs::write(
        &lqg,
        format!(
            "base = \"{}\"\nhorizon_s = 0.6\nseed = 11\n{MC}",
            control.join("lqg.toml").display()
        ),
    )
    .unwrap();
    let rk4_base = dir.join("rk4-base.toml");
    std::fs::write(
        &rk4_base,
        std::fs::read_to_string(control.join("lqr.toml"))
            .unwrap()
            .replace(
                "file = \"../vehicles/",
                &format!("file = \"{}/../vehicles/", control.display()),
            )
            + "\n[plant]\nintegrator = \"rk4\"\n",
    )
    .unwrap();
    let rk4 = dir.join("rk4.toml");
    std::fs::write(
        &rk4,
        format!("base = \"rk4-base.toml\"\nhorizon_s = 0.6\nseed = 11\n{MC}"),
    )
    .unwrap();
    let out = dir.join("out");
    let o = out.display().to_string();
    for (study, extra, want) in [
        (&batched, None, "; batched, 8 cases per vector register) →"),
        (
            &batched,
            Some("--scalar"),
            "; one case at a time (--scalar)) →",
        ),
        (
            &lqg,
            None,
            "; one case at a time: the LQG observer reads the noisy sensors) →",
        ),
        (
            &rk4,
            None,
            "; one case at a time: plant.integrator is not \"affine\") →",
        ),
    ] {
        let s = study.display().to_string();
        let mut args = vec!["study", s.as_str(), "--out", o.as_str()];
        args.extend(extra);
        let r = rt(&args);
        let t = text(&r);
        assert!(r.status.success(), "{t}");
        assert!(t.contains(want), "{s} {extra:?}: want `{want}` in\n{t}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Rewrites the CSV part of a shard (below its `# …` line), each line's fields put
/// through `f` (the rows here need no quoting).
fn rewrite_shard(p: &Path, f: impl Fn(Vec<&str>) -> Vec<&str>) {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let mut out = format!("{}\n", lines.next().unwrap());
    for l in lines {
        out.push_str(&f(l.split(',').collect()).join(","));
        out.push('\n');
    }
    std::fs::write(p, out).unwrap();
}

/// `merge` reads a shard's columns by its header: reordered columns merge to the same
/// bytes; a shard missing a column is refused with exit 2, naming the column.
#[test]
fn merge_reads_columns_by_header() {
    let dir = workdir("columns");
    let s = study_file(&dir, &MC.replace("samples = 23", "samples = 9"));
    let s = s.to_str().unwrap();
    let whole = dir.join("whole");
    let o = rt(&["study", s, "--out", whole.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let sharded = dir.join("sharded");
    for k in 0..2 {
        let shard = format!("{k}/2");
        let o = rt(&[
            "study",
            s,
            "--shard",
            &shard,
            "--out",
            sharded.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o));
    }
    let shard1 = sharded.join("shard-1-of-2.csv");
    rewrite_shard(&shard1, |mut f| {
        f.reverse();
        f
    });
    let header = std::fs::read_to_string(&shard1).unwrap();
    assert!(
        header
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("improvement_pct,"),
        "{header}"
    );
    let o = rt(&["study", "merge", sharded.to_str().unwrap(), "--study", s]);
    assert!(o.status.success(), "{}", text(&o));
    for f in ["cases.csv", "summary.json", "summary.txt"] {
        let a = std::fs::read(whole.join(f)).unwrap();
        let b = std::fs::read(sharded.join(f)).unwrap();
        assert!(a == b, "{f} differs after merging reordered columns");
    }
    // Drop `active_peak_force_n` (its position in the reversed header) from shard 1.
    let at = header
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .position(|c| c == "active_peak_force_n")
        .unwrap();
    rewrite_shard(&shard1, |mut f| {
        f.remove(at);
        f
    });
    let o = rt(&["study", "merge", sharded.to_str().unwrap(), "--study", s]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o)
            .contains("shard-1-of-2.csv: the column header has no `active_peak_force_n` column"),
        "{}",
        text(&o)
    );
}
