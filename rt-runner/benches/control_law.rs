//! Cost of one control-law update per law, side by side: the plain LQR, the comfort LQR
//! (the Wk filter's 8×8 update and its 2×8 gain on top), the LQG and the comfort LQG, each
//! built from its committed config as the bench runs it. The real-time cycle has three
//! orders of magnitude of slack; this says what the filter adds.

use std::hint::black_box;
use std::path::Path;

use controller::SuspensionSensors;
use criterion::{criterion_group, criterion_main, Criterion};
use rt_runner::config::BenchConfig;

fn benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("control_law");
    for name in ["lqr", "comfort", "lqg", "comfort-lqg"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("../bench-configs/control/{name}.toml"));
        let cfg = BenchConfig::load(&path).unwrap();
        let mut law = cfg.model_setup().unwrap().control_law();
        // A state that moves every sample, so that nothing is constant-folded.
        let mut s = SuspensionSensors::default();
        let mut k = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                k += 1;
                let t = (k % 1000) as f64 * 1e-3;
                s.state[0] = 0.01 * t;
                s.state[4] = 0.1 - 0.2 * t;
                s.measurements[0] = t;
                s.actuator_force_n = [1000.0 * t, -500.0 * t];
                black_box(law.update(black_box(&s)))
            })
        });
    }
    g.finish();
}

criterion_group!(control_law, benches);
criterion_main!(control_law);
