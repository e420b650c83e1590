//! A controller that answers too late (forced with `--answer-delay-us`) is detected and
//! counted; late for more than `safety.controller_timeout_cycles` consecutive cycles, it
//! brings the bench to the safe state.

mod shm_common;

use std::time::Duration;

use shm_common::{run_json, Cfg, Proc, WorkDir};

#[test]
fn late_answers_are_counted_and_too_many_in_a_row_stop_the_bench() {
    let dir = WorkDir::new("late");
    let mut cfg = Cfg::new("shm", "in-process", "shmtest-late");
    cfg.controller_timeout_cycles = 5;
    let cfg = cfg.write(&dir, "shm.toml");
    let c = cfg.to_str().unwrap();

    // Every 25th answer 900 µs late (budget 700 µs): counted, the run completes.
    let mut ctrl = Proc::spawn(&[
        "controller",
        c,
        "--answer-delay-us",
        "900",
        "--delay-every",
        "25",
    ]);
    let (st, v, err) = run_json(&cfg, &["--duration", "2", "--no-log"]);
    assert!(st.success(), "{st}\n{err}");
    assert_eq!(v["end_reason"], "completed", "{v}");
    let link = &v["links"]["controller"];
    let late = link["late"].as_u64().unwrap();
    let missed = v["counters"]["controller_missed"].as_u64().unwrap();
    // 2000 cycles: 80 forced; a few more may miss on a loaded machine.
    assert!((80..=200).contains(&missed), "missed {missed}: {link}");
    assert!(
        late >= 70 && late <= missed,
        "late {late}, missed {missed}: {link}"
    );
    let (st, _, err) = ctrl.wait(Duration::from_secs(10));
    assert!(st.success(), "{err}");
    assert!(err.contains("80 answers delayed"), "{err}");

    // Every answer late: after 5 held commands the 6th miss trips the supervisor.
    let mut ctrl = Proc::spawn(&[
        "controller",
        c,
        "--answer-delay-us",
        "900",
        "--delay-every",
        "1",
    ]);
    let (st, v, err) = run_json(&cfg, &["--duration", "2", "--no-log"]);
    assert_eq!(st.code(), Some(1), "{st}\n{err}");
    assert_eq!(v["end_reason"], "controller_lost", "{v}");
    assert_eq!(
        v["counters"]["controller_missed"].as_u64().unwrap(),
        6,
        "{v}"
    );
    assert_eq!(v["links"]["controller"]["answers"].as_u64().unwrap(), 0);
    assert_eq!(
        v["links"]["controller"]["peer_state"], "alive",
        "a slow controller is not a dead one"
    );
    assert!(v["cycles"].as_u64().unwrap() < 100, "{v}");
    let (st, _, err) = ctrl.wait(Duration::from_secs(10));
    assert!(st.success(), "{err}");
}
