//! Lane-steps per second on scenario 2C, subject 1 (one RK4 step of one lane, metric
//! accumulation included), 10^4, 10^5 and 10^6 lanes:
//! - `scenario2c`: the CPU kernel alone (sampling and aggregation excluded), f64 and f32, 1 and 2
//!   threads, without the histograms; `f32-bands/2t` with them;
//! - `whole_run`: a whole run (sampling, integration, upload and readback, metrics and
//!   statistics) on the CPU (2 threads) and on the GPU adapter wgpu picks, in f32 and, where the
//!   adapter has f64 shaders, f64, histograms on as in `aptrial run`; plus `gpu-kernel`, the GPU
//!   part alone (upload, dispatches, readback), with and without (`gpu-kernel-nobands`) the
//!   histograms. Without an adapter the GPU rows are skipped with a message.
//!
//! - `long_trial`: lane-steps/s of one day and of 40 days after the same meal (1000 lanes, f64 and
//!   f32, 2 threads): the gut empties after the meal, and without `kernel::flush_tiny` its
//!   states decayed into subnormal numbers and the 40-day run went 4x slower per step; the two
//!   rates should now be within noise of each other.
//!
//! - `devices`: the paper's loop with the ideal sensor and pump against the CGM sensor and the
//!   quantized pump (trials/compare/observer_feedback_{ideal,cgm}.toml, subject 1, 10^5 lanes):
//!   the CPU kernel (f64 and f32, 2 threads) and the GPU's (upload, dispatches, readback; with
//!   and without the histograms), each pair in the same run so their ratio is the cost of the
//!   realistic devices.
//!
//! - `tune_generation`: one generation of `aptrial tune` simulated (`tune::evaluate`): 64 gain
//!   sets × 100 patients × 1 day of scenario 2C subject 1 as one `observer_feedback_sets` cohort,
//!   sampling and per-set statistics included, on the CPU (2 threads, f64 and f32) and the GPU.
//!
//! `cargo bench --bench engine`; `-- 'whole_run/gpu'` filters. `APTRIAL_BENCH_QUICK=1` runs only
//! 10^4 and 10^5 lanes.

use aptrial::backend::cpu::run_cohort;
use aptrial::backend::gpu::{self, Chunking};
use aptrial::run::{Backend, Engine, RunOptions, run_on};
use aptrial::sim::sampling;
use aptrial::sim::{Precision, Recording};
use aptrial::trial::{Overrides, Trial};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::path::Path;
use std::time::Duration;

const TRIAL: &str = include_str!("../trials/scenario2c.toml");
/// The kernel with its accumulators only, and with the histograms `aptrial run` records.
const BARE: Recording = Recording { bands: false, traces: 0 };
const BANDS: Recording = Recording { bands: true, traces: 0 };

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
                b.iter(|| pool.install(|| run_cohort::<f64>(&trial, cohort, &specs, &BARE, &|_| {})))
            });
            g.bench_with_input(BenchmarkId::new(format!("f32/{threads}t"), lanes), &lanes, |b, _| {
                b.iter(|| pool.install(|| run_cohort::<f32>(&trial, cohort, &specs, &BARE, &|_| {})))
            });
        }
        // the cost of the glucose and insulin histograms
        let pool = match rayon::ThreadPoolBuilder::new().num_threads(2).build() {
            Ok(p) => p,
            Err(e) => panic!("{e}"),
        };
        g.bench_with_input(BenchmarkId::new("f32-bands/2t", lanes), &lanes, |b, _| {
            b.iter(|| pool.install(|| run_cohort::<f32>(&trial, cohort, &specs, &BANDS, &|_| {})))
        });
    }
    g.finish();
}

fn gpu_engine(p: Precision) -> Option<Engine> {
    let instance = gpu::adapter::instance();
    match gpu::adapter::choose_gpu(gpu::adapter::enumerate(&instance), p) {
        Ok((adapter, s)) => match gpu::Context::new(&adapter, p) {
            Ok(ctx) => {
                eprintln!("GPU {p:?}: {}", s.label());
                Some(Engine::Gpu(Box::new(ctx)))
            }
            Err(e) => {
                eprintln!("GPU {p:?} skipped: {e}");
                None
            }
        },
        Err(e) => {
            eprintln!("GPU {p:?} skipped: {e}");
            None
        }
    }
}

fn whole_run(c: &mut Criterion) {
    let quick = std::env::var_os("APTRIAL_BENCH_QUICK").is_some();
    let sizes: &[usize] = if quick { &[10_000, 100_000] } else { &[10_000, 100_000, 1_000_000] };
    let mut g = c.benchmark_group("whole_run");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    let engines: Vec<(Precision, Option<Engine>)> =
        [Precision::F32, Precision::F64].into_iter().map(|p| (p, gpu_engine(p))).collect();
    for &lanes in sizes {
        let ov = Overrides { lanes: Some(lanes), seed: None };
        let mut trial = match Trial::from_toml(Path::new("trials/scenario2c.toml"), TRIAL, &ov) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        trial.cohorts.truncate(1);
        g.throughput(Throughput::Elements((lanes * trial.steps) as u64));
        for (p, engine) in &engines {
            let name = p.name();
            let opts = RunOptions { threads: Some(2), ..RunOptions::new(Backend::Cpu, *p) };
            g.bench_with_input(BenchmarkId::new(format!("cpu/{name}"), lanes), &lanes, |b, _| {
                b.iter(|| run_on(&trial, &Engine::Cpu, &opts).map(|r| r.cohorts.len()))
            });
            let Some(engine) = engine else { continue };
            g.bench_with_input(BenchmarkId::new(format!("gpu/{name}"), lanes), &lanes, |b, _| {
                b.iter(|| run_on(&trial, engine, &opts).map(|r| r.cohorts.len()))
            });
            if let Engine::Gpu(ctx) = engine {
                let specs = sampling::cohort(&trial, &trial.cohorts[0]);
                let input = [(&trial.cohorts[0], specs.as_slice())];
                for (label, rec) in [("gpu-kernel", &BANDS), ("gpu-kernel-nobands", &BARE)] {
                    g.bench_with_input(BenchmarkId::new(format!("{label}/{name}"), lanes), &lanes, |b, _| {
                        b.iter(|| ctx.run(&trial, &input, &Chunking::default(), rec, &|_| {}).map(|r| r.0.len()))
                    });
                }
            }
        }
    }
    g.finish();
}

fn long_trial(c: &mut Criterion) {
    let mut g = c.benchmark_group("long_trial");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
    let one_meal = TRIAL
        .replace("time_min = 360.0\ncarbs_g = 75.0", "time_min = 10.0\ncarbs_g = 0.0")
        .replace("time_min = 720.0\ncarbs_g = 75.0", "time_min = 10.0\ncarbs_g = 0.0");
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(2).build() {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    for days in [1usize, 40] {
        let text = one_meal.replace("duration_min = 1440.0", &format!("duration_min = {}.0", days * 1440));
        let ov = Overrides { lanes: Some(1000), seed: None };
        let trial = match Trial::from_toml(Path::new("long.toml"), &text, &ov) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        let cohort = &trial.cohorts[0];
        let specs = sampling::cohort(&trial, cohort);
        g.throughput(Throughput::Elements((1000 * trial.steps) as u64));
        g.bench_with_input(BenchmarkId::new("f64/2t", format!("{days}d")), &days, |b, _| {
            b.iter(|| pool.install(|| run_cohort::<f64>(&trial, cohort, &specs, &BARE, &|_| {})))
        });
        g.bench_with_input(BenchmarkId::new("f32/2t", format!("{days}d")), &days, |b, _| {
            b.iter(|| pool.install(|| run_cohort::<f32>(&trial, cohort, &specs, &BARE, &|_| {})))
        });
    }
    g.finish();
}

fn devices(c: &mut Criterion) {
    const IDEAL: &str = include_str!("../trials/compare/observer_feedback_ideal.toml");
    const CGM: &str = include_str!("../trials/compare/observer_feedback_cgm.toml");
    let mut g = c.benchmark_group("devices");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    let lanes = 100_000;
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(2).build() {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    let engines: Vec<(Precision, Option<Engine>)> =
        [Precision::F32, Precision::F64].into_iter().map(|p| (p, gpu_engine(p))).collect();
    for (label, text) in [("ideal", IDEAL), ("cgm-quantized", CGM)] {
        let ov = Overrides { lanes: Some(lanes), seed: None };
        let mut trial = match Trial::from_toml(Path::new(label), text, &ov) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        trial.cohorts.truncate(1);
        let cohort = &trial.cohorts[0];
        let specs = sampling::cohort(&trial, cohort);
        g.throughput(Throughput::Elements((lanes * trial.steps) as u64));
        g.bench_with_input(BenchmarkId::new("cpu-f64-2t", label), &lanes, |b, _| {
            b.iter(|| pool.install(|| run_cohort::<f64>(&trial, cohort, &specs, &BARE, &|_| {})))
        });
        g.bench_with_input(BenchmarkId::new("cpu-f32-2t", label), &lanes, |b, _| {
            b.iter(|| pool.install(|| run_cohort::<f32>(&trial, cohort, &specs, &BARE, &|_| {})))
        });
        for (p, engine) in &engines {
            let Some(Engine::Gpu(ctx)) = engine else { continue };
            let input = [(cohort, specs.as_slice())];
            for (what, rec) in [("gpu-kernel", &BANDS), ("gpu-kernel-nobands", &BARE)] {
                g.bench_with_input(BenchmarkId::new(format!("{what}-{}", p.name()), label), &lanes, |b, _| {
                    b.iter(|| ctx.run(&trial, &input, &Chunking::default(), rec, &|_| {}).map(|r| r.0.len()))
                });
            }
        }
    }
    g.finish();
}

fn tune_generation(c: &mut Criterion) {
    use aptrial::parts::controller::observer_feedback_sets::GainSet;
    let mut g = c.benchmark_group("tune_generation");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    let mut trial = match Trial::from_toml(Path::new("scenario2c.toml"), TRIAL, &Overrides::default()) {
        Ok(t) => t,
        Err(e) => panic!("{e}"),
    };
    trial.cohorts.truncate(1);
    let cohort = trial.cohorts[0].clone();
    let Some(of) = cohort.parts.observer_feedback() else { panic!("scenario 2C's controller") };
    let sets: Vec<GainSet> = (0..64)
        .map(|i| GainSet {
            observer_gains: of.observer_gains,
            controller_gains: of.controller_gains.map(|k| k * (0.7 + 0.01 * i as f64)),
        })
        .collect();
    let patients = 100;
    g.throughput(Throughput::Elements((sets.len() * patients * trial.steps) as u64));
    let mut engines: Vec<(String, Engine, Precision)> =
        vec![("cpu-f64-2t".into(), Engine::Cpu, Precision::F64), ("cpu-f32-2t".into(), Engine::Cpu, Precision::F32)];
    for p in [Precision::F32, Precision::F64] {
        if let Some(e) = gpu_engine(p) {
            engines.push((format!("gpu-{}", p.name()), e, p));
        }
    }
    for (label, engine, p) in &engines {
        let run = RunOptions { threads: Some(2), ..RunOptions::new(Backend::Cpu, *p) };
        let o = aptrial::tune::Options::new(run);
        g.bench_function(label.as_str(), |b| {
            b.iter(|| aptrial::tune::evaluate(&trial, &cohort, &sets, patients, 881_001, engine, &o).map(|r| r.len()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench, whole_run, long_trial, devices, tune_generation);
criterion_main!(benches);
