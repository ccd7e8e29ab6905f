//! Lane-steps per second of the CPU engine on scenario 2C (one RK4 step of one lane, metric
//! accumulation included; sampling and aggregation excluded), f64 and f32, 1 and 2 threads,
//! 10^4, 10^5 and 10^6 lanes. `cargo bench --bench engine`; `-- 'f32/2t'` filters.
//! `APTRIAL_BENCH_QUICK=1` runs only 10^4 and 10^5 lanes.

use aptrial::engine::cpu::run_cohort;
use aptrial::sampling;
use aptrial::trial::{Overrides, Trial};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::path::Path;
use std::time::Duration;

const TRIAL: &str = include_str!("../trials/scenario2c.toml");

fn bench(c: &mut Criterion) {
    let quick = std::env::var_os("APTRIAL_BENCH_QUICK").is_some();
    let sizes: &[usize] = if quick { &[10_000, 100_000] } else { &[10_000, 100_000, 1_000_000] };
    let mut g = c.benchmark_group("scenario2c");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    for &lanes in sizes {
        let ov = Overrides { lanes: Some(lanes), seed: None };
        let trial = match Trial::from_toml(Path::new("trials/scenario2c.toml"), TRIAL, &ov) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        // one cohort (subject 1) is enough: every cohort runs the same kernel
        let cohort = &trial.cohorts[0];
        let specs = sampling::cohort(&trial, cohort);
        g.throughput(Throughput::Elements((lanes * trial.steps) as u64));
        for threads in [1usize, 2] {
            let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
                Ok(p) => p,
                Err(e) => panic!("{e}"),
            };
            g.bench_with_input(BenchmarkId::new(format!("f64/{threads}t"), lanes), &lanes, |b, _| {
                b.iter(|| pool.install(|| run_cohort::<f64>(&trial, cohort, &specs)))
            });
            g.bench_with_input(BenchmarkId::new(format!("f32/{threads}t"), lanes), &lanes, |b, _| {
                b.iter(|| pool.install(|| run_cohort::<f32>(&trial, cohort, &specs)))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
