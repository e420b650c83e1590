//! A cycle that plays a `[stimulus]` instead of the law must not allocate either (the
//! invariant of tests/no_alloc.rs): the sine of bench-configs/stimulus-sine.toml and a
//! drive file's table, through the fade-in, the body, the fade-out and the zero after it,
//! under a counting global allocator.

use std::path::Path;

use rt_runner::bench::{Bench, BenchPhase, SafetyLimits};
use rt_runner::config::BenchConfig;
use rt_runner::testing::{counted_sizes, start_counting, stop_counting, CountingAllocator};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn assert_cycles_do_not_allocate(cfg: &BenchConfig, what: &str) {
    let setup = cfg.model_setup().unwrap();
    assert!(setup.stimulus.is_some(), "{what}");
    let mut bench = Bench::in_process(&setup, SafetyLimits::default());
    for _ in 0..100 {
        bench.cycle(0, u64::MAX);
    }
    start_counting();
    for _ in 0..2_900 {
        std::hint::black_box(bench.cycle(0, u64::MAX));
    }
    let allocations = stop_counting();
    assert_eq!(allocations, 0, "{what}: sizes {:?}", counted_sizes());
    assert_eq!(bench.phase(), BenchPhase::Active, "{what}");
    assert!(
        bench.metrics().peak_force_n[0] > 500.0,
        "{what}: the stimulus played"
    );
    let played = bench.stimulus().unwrap().summary().cycles_played;
    assert_eq!(
        played,
        bench.stimulus().unwrap().summary().total_cycles,
        "{what}"
    );
}

#[test]
fn a_sine_and_a_drive_file_play_without_allocating() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
    let cfg = BenchConfig::load(&configs.join("stimulus-sine.toml")).unwrap();
    assert_cycles_do_not_allocate(&cfg, "sine");

    let dir = std::env::temp_dir().join(format!("halfcar-stim-noalloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("drive.csv"),
        "time_s,force_n\n0,0\n0.5,800\n1.0,-800\n2.0,0\n",
    )
    .unwrap();
    let text = std::fs::read_to_string(configs.join("stimulus-sine.toml")).unwrap();
    let start = text.find("[stimulus]").unwrap();
    let end = start + text[start..].find("\n\n").unwrap();
    let vehicle = configs.join("vehicles/camry-2009.toml");
    let drive = format!(
        "{}[stimulus]\nkind = \"drive\"\nfile = \"drive.csv\"\n{}",
        &text[..start],
        &text[end..]
    )
    .replace("vehicles/camry-2009.toml", &vehicle.display().to_string());
    let cfg = BenchConfig::from_toml(&drive, &dir).unwrap();
    assert_cycles_do_not_allocate(&cfg, "drive");
}
