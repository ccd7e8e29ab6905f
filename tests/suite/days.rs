//! The metrics over days against each lane's trace: the cohort's daily-TIR histogram (each
//! complete day's TIR, in 0.1 % bins) and its percentiles, counted from the traced samples
//! here; ADRR from the trace's days; the same counts on the GPU for any dispatch length.

use crate::common::trial;
use aptrial::backend::gpu::Chunking;
use aptrial::metrics::days::{DAY_TIR_BINS, DailyTir, day_tir_bin};
use aptrial::metrics::stats::percentile;
use aptrial::metrics::{LaneMetrics, idx};
use aptrial::run::{Backend, RunOptions, RunResult, run, run_on};
use aptrial::sim::{Precision, Recording};

/// Three days and 100 minutes (the last day incomplete) of the paper's controller under a meal
/// plan, every lane traced.
const TRIAL: &str = r#"
name = "days"
seed = 5
duration_min = 4420.0
dt_min = 1.0
sample_period_min = 5.0
traced_lanes = 16
[[meal_plan]]
time_min = 420.0
carbs_g = 60.0
jitter_sd_min = 40.0
size_cv = 0.3
[[meal_plan]]
time_min = 1140.0
carbs_g = 90.0
jitter_sd_min = 30.0
max_shift_min = 90.0
skip_probability = 0.2
[variability]
p1 = 0.3
p2 = 0.3
p3 = 0.3
p4 = 0.3
p5 = 0.3
[[cohorts]]
subject = 1
lanes = 16
target_mg_dl = 120.0
u_max_u_per_h = 10.0
observer_gains = [-0.02, 0.0001, 0.0, 0.0]
controller_gains = [400.0, -10000000.0, -3000.0, -3000.0]
"#;

fn on(backend: Backend, chunking: Chunking) -> RunResult {
    let t = trial(TRIAL);
    let opts = RunOptions {
        threads: Some(2),
        chunking,
        recording: Recording { bands: false, traces: 16 },
        ..RunOptions::new(backend, Precision::F64)
    };
    match backend {
        Backend::Gpu => run_on(&t, &crate::gpu::gpu_engine(Precision::F64).unwrap(), &opts).unwrap(),
        _ => run(&t, &opts).unwrap(),
    }
}

#[test]
fn the_daily_tir_and_adrr_are_the_traces_days() {
    let r = on(Backend::Cpu, Chunking::default());
    let c = &r.cohorts[0];
    let j = c.trace_names.iter().position(|n| n == "glucose_mg_dl").unwrap();
    let mut counts = vec![0u64; DAY_TIR_BINS];
    let mut values = Vec::new();
    for (k, tr) in c.traces.iter().enumerate() {
        let g: Vec<f64> = tr.samples().map(|s| s[j]).collect();
        // 4420 min at 5 min: 884 samples, three complete days of 288 and 20 samples more
        assert_eq!(g.len(), 884);
        for day in g.chunks(288).filter(|d| d.len() == 288) {
            let inside = day.iter().filter(|&&x| (70.0..=180.0).contains(&x)).count() as u32;
            counts[day_tir_bin(inside, 288)] += 1;
            values.push(day_tir_bin(inside, 288) as f64 / 10.0);
        }
        let want = LaneMetrics::from_trace(&g, 5.0).unwrap().values[idx::ADRR];
        let got = c.metrics[k].unwrap().values[idx::ADRR];
        assert!((got - want).abs() <= 1e-9 * want, "lane {k}: ADRR {got} vs {want}");
    }
    let d = c.stats.daily_tir.as_ref().unwrap();
    assert_eq!(d.lane_days, 48);
    assert_eq!(d.histogram(), counts);
    values.sort_by(f64::total_cmp);
    for (q, v) in [(5.0, d.p5_pct), (50.0, d.p50_pct), (95.0, d.p95_pct)] {
        assert_eq!(v, percentile(&values, q), "p{q}");
    }
    // the days differ (jittered, skipped meals): a distribution, not one value
    assert!(d.p95_pct > d.p5_pct + 5.0, "{d:?}");
    // the histogram's percentiles are those of the sorted values, bin by bin
    let mut h = vec![0u64; DAY_TIR_BINS];
    h[0] = 1;
    h[1000] = 3;
    let e = DailyTir::of(&h).unwrap();
    assert_eq!((e.p5_pct, e.p50_pct, e.p95_pct), (15.0, 100.0, 100.0));
    assert!(DailyTir::of(&vec![0; DAY_TIR_BINS]).is_none());
}

#[test]
fn the_gpu_counts_the_same_days() {
    if crate::gpu::gpu_engine(Precision::F64).is_none() {
        return;
    }
    let cpu = on(Backend::Cpu, Chunking::default());
    for steps in [None, Some(131)] {
        let g = on(Backend::Gpu, Chunking { max_steps_per_dispatch: steps, ..Chunking::default() });
        assert_eq!(g.cohorts[0].stats.daily_tir, cpu.cohorts[0].stats.daily_tir, "{steps:?}");
        for (k, (a, b)) in g.cohorts[0].metrics.iter().zip(&cpu.cohorts[0].metrics).enumerate() {
            let (a, b) = (a.unwrap().values[idx::ADRR], b.unwrap().values[idx::ADRR]);
            assert!((a - b).abs() <= 1e-10 * b, "{steps:?} lane {k}: {a} vs {b}");
        }
    }
}
