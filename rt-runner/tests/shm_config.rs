//! `[shm]` keys: defaults, and errors that name the key and the allowed range.

use std::path::Path;

use rt_runner::config::BenchConfig;

fn parse(text: &str) -> Result<BenchConfig, String> {
    BenchConfig::from_toml(text, Path::new(".")).map_err(|e| e.to_string())
}

#[test]
fn shm_defaults_are_valid() {
    let s = parse("").unwrap().shm;
    assert_eq!(
        (
            s.answer_budget_us,
            s.feedback_budget_us,
            s.connect_timeout_ms,
            s.peer_timeout_ms,
            s.spin_lead_us
        ),
        (400, 200, 30_000, 50, 300)
    );
    for f in ["shm-closed-loop.toml", "shm-rig.toml"] {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../bench-configs")
            .join(f);
        BenchConfig::load(&p).unwrap_or_else(|e| panic!("{f}: {e}"));
    }
}

#[test]
fn shm_errors_name_the_key() {
    for (toml, key, hint) in [
        (
            "[shm]\nfeedback_budget_us = 0",
            "shm.feedback_budget_us",
            "less than the period",
        ),
        (
            "[shm]\nfeedback_budget_us = 1000",
            "shm.feedback_budget_us",
            "less than the period",
        ),
        (
            "[shm]\nconnect_timeout_ms = 0",
            "shm.connect_timeout_ms",
            "1 to 120000 ms",
        ),
        (
            "[shm]\npeer_timeout_ms = 2",
            "shm.peer_timeout_ms",
            "at least 5 periods",
        ),
        (
            "[shm]\nspin_lead_us = 1000",
            "shm.spin_lead_us",
            "less than the period",
        ),
        ("[shm]\nspin_budget = 3", "", "unknown field `spin_budget`"),
    ] {
        // [shm] is validated when the topology uses it (or a command uses it directly).
        let text = format!("[run]\ncontroller = \"shm\"\n{toml}");
        let e = parse(&text).expect_err(toml);
        assert!(e.contains(key) && e.contains(hint), "{toml}: {e}");
        if !key.is_empty() {
            let cfg = parse(toml).unwrap_or_else(|e| panic!("in process, {toml}: {e}"));
            let e = cfg.validate_shm().expect_err(toml).to_string();
            assert!(e.contains(key) && e.contains(hint), "{toml}: {e}");
        }
    }
}
