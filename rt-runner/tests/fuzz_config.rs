//! Bounded fuzz / property test of the TOML config loader and validator on stable Rust: a
//! seeded generator (no dependency, no nightly), run as an ordinary test so CI always runs
//! it, in the style of `can-protocol/tests/fuzz_decode.rs`.
//!
//! * `FUZZ_EXECS=N` sets the number of inputs (default [`DEFAULT_EXECS`], about 8 s in the
//!   dev profile on one core of the 2-core dev machine). Long run: `FUZZ_EXECS=10000000
//!   cargo test --release -p rt-runner --test fuzz_config -- --nocapture`.
//! * `FUZZ_SEED=S` changes the seed (decimal or `0x` hex); a failure prints the seed, the
//!   execution number and the input.
//!
//! Inputs: a grammar of every section and key with values of every TOML type (edge
//! numbers, NaN, ±inf, huge, empty and odd strings, arrays, tables), unknown keys and
//! sections, file references to real, missing and non-regular files, byte-level mutations
//! of the shipped configs, and raw text.
//!
//! Properties:
//! * `BenchConfig::from_toml` never panics and returns in bounded time (a device or a FIFO
//!   reference is refused, never read);
//! * every error displays, and an error about a key names it in backquotes;
//! * an accepted config validates again (idempotent), its period is RK4-stable for its
//!   vehicle, its transport sections validate when the topology uses them, and
//!   `model_setup` (for ISO 8608 roads of at most [`MAX_BUILT_ISO_SAMPLES`]) and
//!   `require_sections` never panic.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::fmt::Write as _;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rt_runner::config::{BenchConfig, Placement, RUN_SECTIONS};

/// Inputs without `FUZZ_EXECS`: measured at about 1.3 k/s in the dev profile on the
/// loaded 2-core dev machine (an accepted config costs an RK4 stability analysis and a
/// model set-up, an ISO 8608 road up to 5e7 samples), so about 8 s.
const DEFAULT_EXECS: u64 = 10_000;
const DEFAULT_SEED: u64 = 0xC0F1_6F00_2024_0010;

fn env_u64(name: &str, default: u64) -> u64 {
    match std::env::var(name) {
        Err(_) => default,
        Ok(v) => {
            let t = v.trim().replace('_', "");
            let parsed = match t.strip_prefix("0x") {
                Some(hex) => u64::from_str_radix(hex, 16),
                None => t.parse(),
            };
            parsed.unwrap_or_else(|e| panic!("{name}={v:?}: not a number ({e})"))
        }
    }
}

/// wyrand.
struct Rng(u64);

impl Rng {
    fn u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0xA076_1D64_78BD_642F);
        let t = u128::from(self.0) * u128::from(self.0 ^ 0xE703_7ED1_A0B4_28DB);
        ((t >> 64) as u64) ^ (t as u64)
    }
    fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.u64()) * u128::from(n)) >> 64) as u64
    }
    fn chance(&mut self, num: u64) -> bool {
        self.below(256) < num
    }
    fn pick<'a, T>(&mut self, xs: &'a [T]) -> &'a T {
        &xs[self.below(xs.len() as u64) as usize]
    }
}

/// Every section and its keys (what `sections.rs` accepts), plus nonsense.
const SECTIONS: &[(&str, &[&str])] = &[
    (
        "run",
        &[
            "duration_s",
            "period_us",
            "controller",
            "actuators",
            "bench_id",
        ],
    ),
    (
        "vehicle",
        &[
            "file",
            "name",
            "sprung_mass_kg",
            "pitch_inertia_kgm2",
            "front_unsprung_mass_kg",
            "rear_unsprung_mass_kg",
            "cg_to_front_axle_m",
            "cg_to_rear_axle_m",
            "front_spring_n_per_m",
            "rear_spring_n_per_m",
            "front_tyre_n_per_m",
            "rear_tyre_n_per_m",
            "front_damper_ns_per_m",
            "rear_damper_ns_per_m",
            "wheelbase_m",
        ],
    ),
    ("road", &["speed_kmh"]),
    (
        "road.profile",
        &[
            "kind",
            "start_s",
            "depth_m",
            "width_m",
            "height_m",
            "duration_s",
            "amplitude_m",
            "start_hz",
            "end_hz",
            "class",
            "seed",
            "spacing_m",
            "file",
        ],
    ),
    (
        "controller",
        &[
            "mode",
            "error_signal",
            "kp",
            "ki",
            "kd",
            "derivative_filter_n",
            "anti_windup_kb",
        ],
    ),
    (
        "actuator",
        &["max_force_n", "max_slew_n_per_s", "bandwidth_hz"],
    ),
    (
        "scheduling",
        &[
            "policy",
            "priority",
            "runtime_us",
            "deadline_us",
            "cpu",
            "lock_memory",
            "require_rt",
            "wake",
            "overrun",
            "abort_after",
            "max_overrun_ratio",
            "max_time_slip_ms",
            "on_timing_fault",
        ],
    ),
    (
        "log",
        &[
            "enabled",
            "path",
            "channel_capacity",
            "flush_interval_ms",
            "compression",
            "on_error",
            "overwrite",
        ],
    ),
    (
        "safety",
        &["feedback_timeout_cycles", "controller_timeout_cycles"],
    ),
    ("matrix", &["speeds_kmh", "error_signals", "horizon_s"]),
    (
        "sweep",
        &[
            "speed_kmh",
            "horizon_s",
            "mass_fraction",
            "stiffness_fraction",
            "damping_fraction",
            "min_rms_improvement",
            "error_signals",
        ],
    ),
    ("can", &["iface", "base_id"]),
    (
        "shm",
        &[
            "answer_budget_us",
            "feedback_budget_us",
            "connect_timeout_ms",
            "peer_timeout_ms",
            "spin_lead_us",
        ],
    ),
    ("bogus", &["x"]),
];

/// Plausible string values: every enum name and some that are not.
const WORDS: &[&str] = &[
    "in-process",
    "shm",
    "can",
    "active",
    "passive",
    "relative",
    "absolute",
    "deadline",
    "fifo",
    "other",
    "absolute-sleep",
    "deadline-yield",
    "skip",
    "abort",
    "zstd",
    "lz4",
    "none",
    "stop",
    "continue",
    "report",
    "flat",
    "pothole",
    "bump",
    "step",
    "sine_sweep",
    "iso8608",
    "csv",
    "A",
    "C",
    "H",
    "Z",
    "vcan0",
    "bench0",
    "",
    "x y",
    "ü",
    "\u{0}",
    "out/run.mcap",
    "-",
];

fn files() -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let real = root.join("bench-configs/vehicles/camry-2009.toml");
    vec![
        real.canonicalize().unwrap().display().to_string(),
        "vehicles/camry-2009.toml".into(),
        "no-such-file.toml".into(),
        "/dev/zero".into(),
        "/dev/null".into(),
        "/tmp".into(),
        "roads/speed-bump.csv".into(),
        "../bench-configs/pothole-40kmh.toml".into(),
    ]
}

fn float(r: &mut Rng) -> String {
    match r.below(12) {
        0 => "nan".into(),
        1 => "inf".into(),
        2 => "-inf".into(),
        3 => "0.0".into(),
        4 => "-0.0".into(),
        5 => "1e308".into(),
        6 => "5e-324".into(),
        7 => format!("{:?}", -(r.below(1000) as f64)),
        _ => {
            // Mostly around real values: 10^[-3, 6] with a random mantissa.
            let e = r.below(10) as i32 - 3;
            format!("{:?}", (r.below(10_000) as f64 / 1000.0) * 10f64.powi(e))
        }
    }
}

fn int(r: &mut Rng) -> String {
    match r.below(10) {
        0 => "0".into(),
        1 => "-1".into(),
        2 => i64::MAX.to_string(),
        3 => i64::MIN.to_string(),
        4 => "0x7ff".into(),
        5 => format!("{}", 1u64 << r.below(40)),
        _ => format!("{}", r.below(100_000)),
    }
}

fn string(r: &mut Rng, files: &[String]) -> String {
    let s = match r.below(6) {
        0 => r.pick(files).clone(),
        1 => "a".repeat(r.below(300) as usize),
        _ => r.pick(WORDS).to_string(),
    };
    format!("{s:?}").replace("\\u{0}", "\\u0000")
}

fn value(r: &mut Rng, files: &[String], depth: u32) -> String {
    match r.below(if depth > 1 { 5 } else { 7 }) {
        0 | 1 => float(r),
        2 => int(r),
        3 => string(r, files),
        4 => r.pick(&["true", "false"]).to_string(),
        5 => {
            let n = r.below(5);
            let items: Vec<String> = (0..n).map(|_| value(r, files, depth + 1)).collect();
            format!("[{}]", items.join(", "))
        }
        _ => format!("{{ x = {} }}", value(r, files, depth + 1)),
    }
}

/// A TOML text from the grammar.
fn grammar(r: &mut Rng, files: &[String]) -> String {
    let mut t = String::new();
    if r.chance(40) {
        let _ = writeln!(t, "description = {}", string(r, files));
    }
    for (section, keys) in SECTIONS {
        if !r.chance(110) {
            continue;
        }
        let _ = writeln!(t, "[{section}]");
        for key in *keys {
            if !r.chance(90) {
                continue;
            }
            let v = match *key {
                "file" => string(r, files),
                "kind" => format!(
                    "{:?}",
                    r.pick(&[
                        "pothole",
                        "bump",
                        "step",
                        "flat",
                        "csv",
                        "sine_sweep",
                        "iso8608",
                        "x"
                    ])
                ),
                "controller" | "actuators" => {
                    format!("{:?}", r.pick(&["in-process", "shm", "can", "x"]))
                }
                "period_us" if r.chance(200) => r
                    .pick(&["1000", "2000", "500", "100", "26235", "30000", "1", "0"])
                    .to_string(),
                _ => value(r, files, 0),
            };
            let _ = writeln!(t, "{key} = {v}");
        }
        if r.chance(10) {
            let _ = writeln!(t, "unknown_key = 1");
        }
    }
    t
}

/// A byte-level mutation of a shipped config.
fn mutation(r: &mut Rng, seeds: &[String]) -> String {
    let mut b = r.pick(seeds).clone().into_bytes();
    for _ in 0..1 + r.below(4) {
        if b.is_empty() {
            break;
        }
        let i = r.below(b.len() as u64) as usize;
        match r.below(5) {
            0 => b[i] = r.u64() as u8,
            1 => {
                b.truncate(i);
            }
            2 => {
                let j = (i + r.below(64) as usize).min(b.len());
                b.drain(i..j);
            }
            3 => {
                let j = (i + r.below(64) as usize).min(b.len());
                let dup = b[i..j].to_vec();
                b.splice(i..i, dup);
            }
            _ => b.insert(i, *r.pick(b"=[]\"\n#.0e-")),
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

fn raw(r: &mut Rng) -> String {
    let n = r.below(200) as usize;
    let bytes: Vec<u8> = (0..n)
        .map(|_| *r.pick(b"[]=\"'.#\n abc0123456789{},-_+eE"))
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// ISO 8608 roads longer than this (in samples) are not built by `model_setup` here: each
/// sample costs a few hundred cosines (a 10 s road at 0.05 m is 2 000 samples, the worst
/// accepted one 5e7), and 80% of the target's time went into generating them. Generation is
/// the same loop at any length, and `plant`'s road tests cover it.
const MAX_BUILT_ISO_SAMPLES: f64 = 2_000.0;

/// Samples of the ISO 8608 road `model_setup` would generate (0 for other roads).
fn iso_samples(cfg: &BenchConfig) -> f64 {
    match &cfg.road.profile {
        rt_runner::config::ProfileSpec::Iso8608 { spacing_m, .. } => {
            cfg.road.speed_kmh / 3.6 * cfg.run.duration_s / spacing_m.unwrap_or(0.05)
        }
        _ => 0.0,
    }
}

/// Checks one input; `Ok(true)` if it was accepted.
fn check(text: &str, base: &Path) -> Result<bool, String> {
    let out = catch_unwind(AssertUnwindSafe(|| BenchConfig::from_toml(text, base)))
        .map_err(|_| "from_toml panicked".to_string())?;
    match out {
        Err(e) => {
            let shown = e.to_string();
            if shown.is_empty() {
                return Err("empty error".into());
            }
            if !e.key.is_empty() && !shown.contains(&format!("`{}`", e.key)) {
                return Err(format!("error does not name its key {:?}: {shown}", e.key));
            }
            Ok(false)
        }
        Ok(cfg) => {
            cfg.validate()
                .map_err(|e| format!("accepted, then refused: {e}"))?;
            let (vehicle, _) = cfg.vehicle().map_err(|e| format!("vehicle: {e}"))?;
            plant::check_step(&plant::HalfCarModel::new(&vehicle), cfg.dt_s())
                .map_err(|u| format!("accepted an unstable period: {u}"))?;
            if cfg.run.controller == Placement::Shm || cfg.run.actuators == Placement::Shm {
                cfg.validate_shm().map_err(|e| format!("shm: {e}"))?;
            }
            if cfg.run.actuators == Placement::Can {
                cfg.validate_can().map_err(|e| format!("can: {e}"))?;
            }
            catch_unwind(AssertUnwindSafe(|| {
                if iso_samples(&cfg) <= MAX_BUILT_ISO_SAMPLES {
                    let _ = cfg.model_setup();
                }
                let _ = cfg.require_sections("run", RUN_SECTIONS);
            }))
            .map_err(|_| "model_setup or require_sections panicked".to_string())?;
            Ok(true)
        }
    }
}

#[test]
fn config_loader_and_validator_never_panic_and_accept_only_valid_configs() {
    let execs = env_u64("FUZZ_EXECS", DEFAULT_EXECS);
    let seed = env_u64("FUZZ_SEED", DEFAULT_SEED);
    let base: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs");
    let files = files();
    let seeds: Vec<String> = std::fs::read_dir(&base)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "toml").then(|| std::fs::read_to_string(p).unwrap())
        })
        .collect();
    // A panic is reported as a failure with its input, not with the default hook's noise.
    std::panic::set_hook(Box::new(|_| {}));
    let mut r = Rng(seed);
    let t0 = Instant::now();
    let (mut accepted, mut refused) = (0u64, 0u64);
    for n in 0..execs {
        let text = match r.below(8) {
            0..=4 => grammar(&mut r, &files),
            5 | 6 => mutation(&mut r, &seeds),
            _ => raw(&mut r),
        };
        match check(&text, &base) {
            Ok(true) => accepted += 1,
            Ok(false) => refused += 1,
            Err(why) => {
                let _ = std::panic::take_hook();
                panic!("FUZZ_SEED={seed:#x}, execution {n}: {why}\n--- input ---\n{text}\n---");
            }
        }
    }
    let _ = std::panic::take_hook();
    let secs = t0.elapsed().as_secs_f64();
    eprintln!(
        "fuzz_config: {execs} inputs in {secs:.1} s ({:.0}/s), {accepted} accepted, {refused} refused, seed {seed:#x}",
        execs as f64 / secs
    );
    assert!(
        accepted > 0 && refused > 0,
        "the generator must reach both sides"
    );
}
