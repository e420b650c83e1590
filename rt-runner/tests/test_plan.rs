//! `rt-runner test PLAN.toml`: the shipped paper plan passes in process; a criterion
//! tightened past what the run achieves fails with exit 1 and JUnit names it with its
//! value and bound; a plan with an unknown name or a bad override key is refused at load
//! (exit 2) naming the step and the key, with nothing run and nothing written; every
//! shipped plan loads; the plan's list of names matches a real step report.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("halfcar-plan-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A sysfs in which `vcan0` is a virtual interface (the commissioning plan's rig).
fn fake_sysfs(dir: &Path) -> PathBuf {
    let sys = dir.join("sys");
    std::fs::create_dir_all(sys.join("class/net/vcan0")).unwrap();
    std::fs::create_dir_all(sys.join("devices/virtual/net/vcan0")).unwrap();
    sys
}

fn rt_runner(args: &[&str], sysfs: Option<&Path>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rt-runner"));
    c.args(args).stdin(std::process::Stdio::null());
    if let Some(root) = sysfs {
        c.env("RT_RUNNER_SYSFS_ROOT", root);
    }
    c.output().expect("spawn rt-runner")
}

/// `rt-runner test PLAN --out OUT EXTRA…`.
fn test_plan(plan: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "test",
        plan.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(extra);
    rt_runner(&args, None)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The shipped paper plan with its `base` paths absolute, so it runs from `dir`.
fn paper_plan_in(dir: &Path, edit: impl Fn(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(repo().join("bench-configs/plans/paper.toml")).unwrap();
    let base = repo().join("bench-configs/paper-40kmh.toml");
    let text = text.replace(
        "\"../paper-40kmh.toml\"",
        &format!("{:?}", base.display().to_string()),
    );
    let path = dir.join("plan.toml");
    std::fs::write(&path, edit(text)).unwrap();
    path
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// The plan's names of a run step against a real step report: every name exists, and
/// every leaf of the sections it lists whole (and of the top level it reads) is a name.
fn check_names_against(report: &serde_json::Value) {
    let names = rt_runner::plan::names::run_report_names();
    let mut real = Vec::new();
    rt_runner::plan::names::leaves(report, "", &mut real);
    for n in &names {
        assert!(
            real.contains(n),
            "the plan knows `{n}`, the step report has no such key"
        );
    }
    for leaf in &real {
        let section = leaf.split('.').next().unwrap();
        if rt_runner::plan::names::RUN_WHOLE_SECTIONS.contains(&section) {
            assert!(
                names.contains(leaf),
                "the step report has `{leaf}`, the plan does not list it"
            );
        }
    }
    for top in ["end_reason", "fault", "cycles", "period_ns", "trips"] {
        assert!(names.iter().any(|n| n == top), "{top}");
    }
}

#[test]
fn the_shipped_paper_plan_passes_in_process() {
    let dir = scratch("paper");
    let out = dir.join("out");
    let plan = paper_plan_in(&dir, |t| t);
    let o = test_plan(&plan, &out, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let j = read_json(&out.join("plan.json"));
    assert_eq!(j["status"], "pass", "{j:#}");
    let steps = j["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 3);
    for (s, kmh) in steps.iter().zip([20.0, 40.0, 60.0]) {
        assert_eq!(s["status"], "pass", "{s:#}");
        let mcap = out.join(s["mcap"].as_str().unwrap());
        assert!(mcap.is_file(), "{}", mcap.display());
        assert!(out.join(s["html_report"].as_str().unwrap()).is_file());
        // The override reached the run: its config in the log says the speed.
        let text = std::fs::read(&mcap).unwrap();
        let needle = format!("speed_kmh = {kmh:.1}");
        assert!(
            text.windows(needle.len()).any(|w| w == needle.as_bytes()),
            "{} has no `{needle}`",
            mcap.display()
        );
        // Active beats passive: the criterion's measured value and bound are the report's.
        let r = &s["report"];
        let active = r["metrics"]["rms_acc_mps2"].as_f64().unwrap();
        let passive = r["control"]["passive_baseline"]["rms_acc_mps2"]
            .as_f64()
            .unwrap();
        assert!(active < passive, "{active} {passive}");
        let c = &s["criteria"][0]["comparisons"][0];
        assert_eq!(c["measured"].as_f64(), Some(active));
        assert!((c["bound"].as_f64().unwrap() - 0.97 * passive).abs() < 1e-12);
    }
    check_names_against(&steps[0]["report"]);
    let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
    assert_eq!(junit.matches("<testsuite ").count(), 3, "{junit}");
    assert!(
        junit.contains(r#"failures="0""#) && !junit.contains("<failure"),
        "{junit}"
    );
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("<h1>paper: PASS</h1>"), "{html}");
    assert!(html.contains(r#"href="01-pothole-20kmh.mcap""#), "{html}");
    assert!(
        html.contains(r#"href="03-pothole-60kmh.report/report.html""#),
        "{html}"
    );
    // Run again into the same directory: refused (exit 2) unless --overwrite.
    let o = test_plan(&plan, &out, &["--check"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--overwrite"), "{}", stderr(&o));
    let o = test_plan(&plan, &out, &["--check", "--overwrite"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_criterion_tightened_past_the_run_fails_with_exit_1_and_junit_names_it() {
    let dir = scratch("tight");
    let out = dir.join("out");
    // Only the first step's bound: active must reach half the passive RMS (it reaches 0.92).
    let plan = paper_plan_in(&dir, |t| {
        t.replacen(
            "rms_acc_mps2 <= 0.97 * passive",
            "rms_acc_mps2 <= 0.5 * passive",
            1,
        )
    });
    let o = test_plan(&plan, &out, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let j = read_json(&out.join("plan.json"));
    let steps = j["steps"].as_array().unwrap();
    let statuses: Vec<&str> = steps
        .iter()
        .map(|s| s["status"].as_str().unwrap())
        .collect();
    assert_eq!(statuses, ["fail", "not-run", "not-run"]);
    // Steps 2 and 3 never ran: no log.
    assert!(!out.join("02-pothole-40kmh.mcap").exists());
    let r = &steps[0]["report"];
    let active = r["metrics"]["rms_acc_mps2"].as_f64().unwrap();
    let bound = 0.5
        * r["control"]["passive_baseline"]["rms_acc_mps2"]
            .as_f64()
            .unwrap();
    assert!(active > bound);

    let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
    let case = junit
        .split("<testcase ")
        .find(|c| c.contains(r#"name="rms_acc_mps2 &lt;= 0.5 * passive.rms_acc_mps2""#))
        .unwrap_or_else(|| panic!("no test case for the tightened criterion: {junit}"));
    assert!(case.contains("<failure "), "{case}");
    // The numbers as printed (serde_json's parse of plan.json may be an ulp off).
    let number_after = |key: &str| -> f64 {
        let rest = &case[case
            .find(key)
            .unwrap_or_else(|| panic!("no `{key}`: {case}"))
            + key.len()..];
        let end = rest
            .find(|c: char| !(c.is_ascii_digit() || ".eE+-".contains(c)))
            .unwrap();
        rest[..end].parse().unwrap()
    };
    assert!(
        (number_after("measured ") - active).abs() <= 1e-12 * active,
        "{case}"
    );
    assert!(
        (number_after("bound ") - bound).abs() <= 1e-12 * bound,
        "{case}"
    );
    // The other criteria of step 1 passed; steps 2 and 3 are skipped, case by case.
    assert_eq!(junit.matches("<failure ").count(), 1, "{junit}");
    assert_eq!(junit.matches("<skipped ").count(), 2 * 6, "{junit}");
    assert!(
        junit.contains(
            r#"<testsuite name="02-pothole-40kmh" tests="6" failures="0" errors="0" skipped="6""#
        ),
        "{junit}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A two-step plan whose step 2 is `step2`; step 1 is a valid run.
fn two_step_plan(dir: &Path, step2: &str) -> PathBuf {
    let base = repo().join("bench-configs/paper-40kmh.toml");
    let path = dir.join("plan.toml");
    std::fs::write(
        &path,
        format!(
            "[plan]\nname = \"bad\"\n\n[[step]]\nname = \"fine\"\nkind = \"run\"\nconfig = {:?}\n\n[[step]]\nname = \"broken\"\nkind = \"run\"\nbase = {:?}\n{step2}\n",
            base.display().to_string(),
            base.display().to_string()
        ),
    )
    .unwrap();
    path
}

fn refused_at_load(step2: &str, want: &[&str]) {
    let dir = scratch("refused");
    let out = dir.join("out");
    let plan = two_step_plan(&dir, step2);
    let o = test_plan(&plan, &out, &[]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("step 2 `broken`"), "{err}");
    for w in want {
        assert!(err.contains(w), "no `{w}` in: {err}");
    }
    // Nothing ran and nothing was written: not even the output directory.
    assert!(!out.exists(), "{err}");
    assert!(!err.contains("policy:"), "a step started: {err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unknown_metric_name_is_refused_at_load_naming_the_step_and_close_names() {
    refused_at_load(
        "criteria = [\"trips == []\", \"counters.overruns == 0\"]",
        &[
            "criterion `counters.overruns == 0`",
            "unknown name `counters.overruns`",
            "`timing.overruns`",
        ],
    );
    refused_at_load(
        "criteria = [\"rms_acc <= passive.rms_acc_mps2\"]",
        &["unknown name `rms_acc`", "`rms_acc_mps2`"],
    );
}

#[test]
fn a_bad_override_key_is_refused_at_load_naming_the_step_and_the_key() {
    refused_at_load(
        "overrides = { \"road.speed_kmhh\" = 60.0 }",
        &["speed_kmhh", "overrides"],
    );
    refused_at_load(
        "overrides = { \"road.speed_kmh\" = -5.0 }",
        &["road.speed_kmh"],
    );
    refused_at_load(
        "overrides = { \"road.profile.depth_m.x\" = 1.0 }",
        &["`overrides` key `road.profile.depth_m.x`", "not a section"],
    );
}

#[test]
fn a_malformed_criterion_or_step_is_refused_at_load() {
    refused_at_load("criteria = [\"rms_acc_mps2 <=\"]", &["ends early"]);
    refused_at_load("kind2 = \"x\"", &["unknown field `kind2`"]);
    refused_at_load(
        "stimulus = { force_n = 100.0 }",
        &["`stimulus` is not a key of a `run` step"],
    );
}

#[test]
fn a_confirm_step_needs_a_terminal_or_yes() {
    let dir = scratch("confirm");
    let plan = dir.join("plan.toml");
    std::fs::write(
        &plan,
        "[plan]\nname = \"c\"\n[[step]]\nname = \"ok\"\nkind = \"confirm\"\n",
    )
    .unwrap();
    let out = dir.join("out");
    let o = test_plan(&plan, &out, &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("stdin is not a terminal") && stderr(&o).contains("--yes"));
    assert!(!out.exists());
    let o = test_plan(&plan, &out, &["--yes"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let j = read_json(&out.join("plan.json"));
    assert_eq!(j["steps"][0]["status"], "pass");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_shipped_plan_loads() {
    let dir = scratch("shipped");
    let sys = fake_sysfs(&dir);
    let plans = repo().join("bench-configs/plans");
    let mut n = 0;
    for e in std::fs::read_dir(&plans).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "toml") {
            continue;
        }
        let out = dir.join(p.file_stem().unwrap());
        let o = rt_runner(
            &[
                "test",
                p.to_str().unwrap(),
                "--check",
                "--yes",
                "--out",
                out.to_str().unwrap(),
            ],
            Some(&sys),
        );
        assert_eq!(o.status.code(), Some(0), "{}: {}", p.display(), stderr(&o));
        assert!(!out.exists(), "--check wrote {}", out.display());
        n += 1;
    }
    assert!(n >= 3, "{n} plans");
    // Against an interface that is not virtual, the CAN plan needs --arm at load.
    let o = rt_runner(
        &[
            "test",
            plans.join("commissioning.toml").to_str().unwrap(),
            "--check",
            "--yes",
        ],
        Some(&dir.join("empty-sys")),
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--arm") && stderr(&o).contains("`vcan0`"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stop_signal_ends_the_plan_after_the_safe_state_with_its_outputs_written() {
    let dir = scratch("signal");
    let out = dir.join("out");
    let plan = paper_plan_in(&dir, |t| t);
    let child = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args([
            "test",
            plan.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Into the first step's run (its log is being written), then SIGINT.
    let partial = out.join("01-pothole-20kmh.mcap.partial");
    let t0 = std::time::Instant::now();
    while !partial.exists() && t0.elapsed().as_secs() < 20 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(partial.exists(), "the first step never started");
    std::thread::sleep(std::time::Duration::from_millis(500));
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    let j = read_json(&out.join("plan.json"));
    let statuses: Vec<&str> = j["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["status"].as_str().unwrap())
        .collect();
    assert_eq!(statuses, ["error", "not-run", "not-run"], "{j:#}");
    assert_eq!(j["status"], "interrupted");
    assert!(j["steps"][0]["error"].as_str().unwrap().contains("signal"));
    // The stopped step's log was finalised (the run ramped down and closed it).
    assert!(out.join("01-pothole-20kmh.mcap").is_file());
    assert!(!out.join("02-pothole-40kmh.mcap").exists());
    let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
    assert_eq!(junit.matches("<skipped ").count(), 2 * 6, "{junit}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A stimulus step: the sine of `bench-configs/stimulus-sine.toml` (1 kN at 10 Hz through
/// the nominal 50 Hz first-order actuator, whose gain there is 1/√(1 + (10/50)²) = 0.981)
/// passes a delivered-gain criterion of 0.97 and fails one of 0.99 with exit 1; a drive
/// step whose file breaks the slew limit is refused at load, naming the step and the
/// file's line, before step 1 runs.
#[test]
fn stimulus_steps_are_judged_on_what_was_delivered_and_a_steep_drive_file_is_refused_at_load() {
    let dir = scratch("stimulus");
    let base = repo().join("bench-configs/stimulus-sine.toml");
    let plan = |criterion: &str, extra: &str| {
        let p = dir.join("plan.toml");
        std::fs::write(
            &p,
            format!(
                "[plan]\nname = \"stim\"\n\n[[step]]\nname = \"sine\"\nkind = \"sine\"\nbase = {:?}\nstimulus = {{ amplitude_n = 1000.0, frequency_hz = 10.0, cycles = 20 }}\ncriteria = [\"trips == []\", {criterion:?}]\n{extra}",
                base.display().to_string()
            ),
        )
        .unwrap();
        p
    };
    let expected_gain = 1.0 / (1.0f64 + (10.0f64 / 50.0).powi(2)).sqrt();
    let out = dir.join("pass");
    let o = test_plan(&plan("stimulus.delivered.gain.0 >= 0.97", ""), &out, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let report = read_json(&out.join("plan.json"));
    let measured = report.to_string();
    let gain = report["steps"][0]["report"]["stimulus"]["delivered"]["gain"][0]
        .as_f64()
        .unwrap_or_else(|| panic!("no delivered gain in {measured}"));
    assert!(
        (gain - expected_gain).abs() < 0.005,
        "{gain} vs {expected_gain}"
    );

    let out = dir.join("fail");
    let o = test_plan(&plan("stimulus.delivered.gain.0 >= 0.99", ""), &out, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
    assert!(
        junit.contains("stimulus.delivered.gain.0 &gt;= 0.99"),
        "{junit}"
    );

    std::fs::write(
        dir.join("steep.csv"),
        "time_s,force_n\n0,0\n0.5,0\n0.501,3000\n1.0,3000\n1.5,0\n",
    )
    .unwrap();
    let out = dir.join("refused");
    let steep = format!(
        "\n[[step]]\nname = \"steep\"\nkind = \"drive\"\nbase = {:?}\nstimulus = {{ file = {:?} }}\n",
        base.display().to_string(),
        dir.join("steep.csv").display().to_string()
    );
    let o = test_plan(&plan("trips == []", &steep), &out, &[]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("step 2 `steep`") && err.contains("steep.csv line 4"),
        "{err}"
    );
    assert!(err.contains("max_slew_n_per_s"), "{err}");
    assert!(
        !out.exists() && !err.contains("policy:"),
        "a step ran: {err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
