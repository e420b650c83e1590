//! Wall time of the paper's test matrix (Table 6: 3 speeds × passive/active, 10 s at 1 kHz),
//! through the same `Bench` cycle the real-time loop runs. Target: well under 50 ms for
//! the six paper cases.
//!
//! `offline_10s_active_40kmh/*`: one 10 s case (10 000 cycles) of the paper's pothole at
//! 40 km/h with the skyhook-PID, through the `Bench` with its rig supervisor (what
//! `study` ran before the lean cycle) and through the lean cycle (plant + controller +
//! envelope + actuators + metrics: issue 13's "full cycle", target ≤ 80 ns), side by side
//! so the ratio is measured under one load. `lean_kept` is what `study` ran before the
//! batch.
//!
//! `study_case_{lqr,comfort,skyhook}_40kmh/*`: the same 10 s case with the plain LQR
//! (`control/lqr.toml`, the studies' base), the comfort preset (the main job's
//! Wk-weighted LQR, `control/comfort.toml`) and the paper's skyhook-PID
//! (`paper-40kmh.toml`) on the affine step, the scalar
//! lean cycle against the batched one (`offline::batch`, one case alone and eight cases
//! per run, counted as 8 × 10 000 elements so the per-element time is per case-cycle),
//! side by side.

use std::hint::black_box;
use std::path::Path;

use controller::ErrorSignal;
use criterion::Throughput;
use criterion::{criterion_group, criterion_main, Criterion};
use rt_runner::config::{BenchConfig, IntegratorKind, ModelSetup};
use rt_runner::offline::batch::{KeptBatch, LANES};
use rt_runner::offline::lean::{run_kept_case, run_lean_case};
use rt_runner::offline::{run_case, run_matrix};

fn benches(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/paper-matrix.toml");
    let mut six = BenchConfig::load(&path).unwrap();
    six.matrix.error_signals = vec![ErrorSignal::Relative];
    let nine = BenchConfig::load(&path).unwrap();
    let mut g = c.benchmark_group("matrix");
    g.sample_size(20);
    g.bench_function("paper_six_cases", |b| {
        b.iter(|| black_box(run_matrix(&six, None).unwrap()))
    });
    g.bench_function("nine_cases_both_error_signals", |b| {
        b.iter(|| black_box(run_matrix(&nine, None).unwrap()))
    });
    g.finish();

    let base = nine.model_setup_at(40.0, 10.0).unwrap();
    let mut g = c.benchmark_group("offline_10s_active_40kmh");
    g.throughput(Throughput::Elements(10_000));
    for integrator in [IntegratorKind::Rk4, IntegratorKind::Affine] {
        let setup = ModelSetup {
            integrator,
            ..base.clone()
        };
        let name = integrator.as_str();
        g.bench_function(format!("bench_{name}"), |b| {
            b.iter(|| black_box(run_case(&setup, 10.0, 40.0, |_| {})))
        });
        g.bench_function(format!("lean_{name}"), |b| {
            b.iter(|| black_box(run_lean_case(&setup, 10.0)))
        });
        g.bench_function(format!("lean_kept_{name}"), |b| {
            b.iter(|| black_box(run_kept_case(&setup, 10.0)))
        });
    }
    g.finish();

    for (group, file) in [
        ("study_case_lqr_40kmh", "control/lqr.toml"),
        ("study_case_comfort_40kmh", "control/comfort.toml"),
        ("study_case_skyhook_40kmh", "paper-40kmh.toml"),
    ] {
        let cfg = BenchConfig::load(&path.with_file_name(file)).unwrap();
        let setup = ModelSetup {
            integrator: IntegratorKind::Affine,
            ..cfg.model_setup_at(40.0, 10.0).unwrap()
        };
        // Eight different vehicles, as a study's batch is.
        let lanes: [ModelSetup; LANES] = std::array::from_fn(|l| {
            let mut s = setup.clone();
            s.vehicle.sprung_mass_kg *= 0.92 + 0.02 * l as f64;
            s
        });
        let refs: [&ModelSetup; LANES] = std::array::from_fn(|l| &lanes[l]);
        let mut g = c.benchmark_group(group);
        g.throughput(Throughput::Elements(10_000));
        g.bench_function("lean_kept_affine", |b| {
            b.iter(|| black_box(run_kept_case(&setup, 10.0)))
        });
        // One case alone in a batch of one lane: the scalar case's arithmetic in the lean
        // structure-of-arrays cycle (no nalgebra state, no outputs the kept metrics skip).
        g.bench_function("batch1_kept_affine", |b| {
            b.iter(|| black_box(KeptBatch::<1>::new(&[&setup]).run(10.0)))
        });
        g.throughput(Throughput::Elements(10_000 * LANES as u64));
        g.bench_function("batch8_kept_affine", |b| {
            b.iter(|| black_box(KeptBatch::<LANES>::new(&refs).run(10.0)))
        });
        g.finish();
    }
}

criterion_group!(matrix, benches);
criterion_main!(matrix);
