//! Wall time of the paper's test matrix (Table 6: 3 speeds × passive/active, 10 s at 1 kHz),
//! through the same `Bench` cycle the real-time loop runs. Target: well under 50 ms for
//! the six paper cases.

use std::hint::black_box;
use std::path::Path;

use controller::ErrorSignal;
use criterion::{criterion_group, criterion_main, Criterion};
use rt_runner::config::BenchConfig;
use rt_runner::offline::run_matrix;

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
}

criterion_group!(matrix, benches);
criterion_main!(matrix);
