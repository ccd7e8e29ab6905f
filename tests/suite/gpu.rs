//! The GPU backend against the CPU path: the same lanes, the same accumulators, within the
//! tolerances of each precision; chunking invisible; divergence flagged alike. Needs an adapter
//! (lavapipe in CI): without one these tests skip with a printed reason, unless
//! APTRIAL_REQUIRE_GPU is set (as `.ci/run` does), when they fail.

use crate::common;

use aptrial::backend::gpu::{self, Chunking};
use aptrial::metrics::bands::{BAND_PERCENTILES, GLUCOSE_BUCKET_MG_DL, hist_percentile, insulin_bucket_u_per_h};
use aptrial::metrics::idx;
use aptrial::run::{Backend, CohortResult, Engine, RunOptions, RunResult, run_on};
use aptrial::sim::{Precision, Recording};
use aptrial::trial::{Overrides, Trial};
use common::{runaway, shipped, trial, trial_with};

/// The paper's loop's states, in the order of a final state.
fn state_names() -> Vec<String> {
    aptrial::sim::state_names::<aptrial::analysis::stability::PaperLoop>()
}

/// An open GPU engine for `p`, or None (skip) when this machine has no suitable adapter.
pub(crate) fn gpu_engine(p: Precision) -> Option<Engine> {
    let instance = gpu::adapter::instance();
    let found = gpu::adapter::enumerate(&instance);
    match gpu::adapter::choose_gpu(found, p) {
        Ok((adapter, _)) => Some(Engine::Gpu(Box::new(gpu::Context::new(&adapter, p).unwrap()))),
        Err(e) => {
            if std::env::var_os("APTRIAL_REQUIRE_GPU").is_some() {
                panic!("APTRIAL_REQUIRE_GPU is set and no GPU adapter is usable: {e}");
            }
            eprintln!("skipping: no GPU adapter for {p:?}: {e}");
            None
        }
    }
}

fn cpu(t: &Trial, p: Precision) -> RunResult {
    run_on(t, &Engine::Cpu, &RunOptions::new(Backend::Cpu, p)).unwrap()
}

fn on(t: &Trial, e: &Engine, chunking: Chunking) -> RunResult {
    let p = match e {
        Engine::Gpu(c) => c.precision,
        Engine::Cpu => Precision::F64,
    };
    run_on(t, e, &RunOptions { chunking, ..RunOptions::new(Backend::Gpu, p) }).unwrap()
}

/// Scenario 2D with about 10 000 lanes over subjects 1, 3 and 5.
fn scenario_2d() -> Trial {
    trial_with(&shipped("scenario2d.toml"), Overrides { lanes: Some(3334), seed: None })
}

/// Per state, the largest magnitude over the lanes: the scale below which a state's
/// difference is measured absolutely (d1 and d2 decay to ~1e-8 of their peak by the day's end).
fn state_scales(c: &CohortResult) -> [f64; 10] {
    let mut s = [0.0f64; 10];
    for i in 0..c.outcomes.len() {
        for (j, v) in c.final_state(i).iter().enumerate() {
            s[j] = s[j].max(v.abs());
        }
    }
    s
}

fn rel(a: f64, b: f64, floor: f64) -> f64 {
    (a - b).abs() / b.abs().max(floor)
}

/// The worst differences between two runs of the same lanes.
#[derive(Debug, Default)]
struct Diff {
    /// max |a − b| / (1e-5 |b| + 1e-4 scale) over lanes and states: a weighted error norm (≤ 1).
    state: f64,
    /// The state with the largest weighted difference: name, value, reference, scale.
    worst_state: (String, f64, f64, f64),
    /// Per state, max |a − b| / scale.
    state_abs: [f64; 10],
    /// Glucose (x1) and its estimate (h1): max relative difference.
    glucose: f64,
    mean: f64,
    risk: f64,
    count_max: f64,
    lanes_with_count_diff: usize,
    lanes: usize,
    tir_points: f64,
    /// The most any lane's episode trackers differ (samples inside, state).
    episode_samples_max: f64,
}

fn diff(a: &RunResult, b: &RunResult) -> Diff {
    let mut d = Diff::default();
    for (ca, cb) in a.cohorts.iter().zip(&b.cohorts) {
        let scales = state_scales(cb);
        for (i, (oa, ob)) in ca.outcomes.iter().zip(&cb.outcomes).enumerate() {
            assert_eq!(oa.diverged_at_min, ob.diverged_at_min);
            d.lanes += 1;
            for (j, ((x, &y), s)) in ca.final_state(i).iter().zip(cb.final_state(i)).zip(scales).enumerate() {
                let e = (x - y).abs() / (1e-5 * y.abs() + 1e-4 * s);
                if e > d.state {
                    d.state = e;
                    d.worst_state = (cb.state_names[j].clone(), *x, y, s);
                }
                d.state_abs[j] = d.state_abs[j].max((x - y).abs() / s.max(f64::MIN_POSITIVE));
                if j == 0 || j == 6 {
                    d.glucose = d.glucose.max(rel(*x, y, 0.0));
                }
            }
            let (xa, xb) = (oa.acc, ob.acc);
            let counts = [
                (xa.n, xb.n),
                (xa.below70, xb.below70),
                (xa.below54, xb.below54),
                (xa.below50, xb.below50),
                (xa.above140, xb.above140),
                (xa.above180, xb.above180),
                (xa.above250, xb.above250),
                (xa.ep[0].count, xb.ep[0].count),
                (xa.ep[1].count, xb.ep[1].count),
                (xa.ep[2].count, xb.ep[2].count),
                (xa.ep[3].count, xb.ep[3].count),
            ];
            let minutes = xa
                .ep
                .iter()
                .zip(&xb.ep)
                .map(|(x, y)| (x.inside - y.inside).abs().max((x.state - y.state).abs()))
                .fold(0.0, f64::max);
            d.episode_samples_max = d.episode_samples_max.max(minutes);
            let worst = counts.iter().map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
            d.count_max = d.count_max.max(worst);
            d.lanes_with_count_diff += usize::from(worst > 0.0);
        }
        for (ma, mb) in ca.metrics.iter().zip(&cb.metrics) {
            let (Some(ma), Some(mb)) = (ma, mb) else { continue };
            d.mean = d.mean.max(rel(ma.values[idx::MEAN], mb.values[idx::MEAN], 0.0));
            // risk indices below 0.01 are clinically zero: measured absolutely there
            for k in [idx::LBGI, idx::HBGI] {
                d.risk = d.risk.max(rel(ma.values[k], mb.values[k], 0.01));
            }
        }
        let tir = |r: &aptrial::metrics::stats::CohortStats| r.metric("tir_pct").map_or(f64::NAN, |s| s.mean);
        d.tir_points = d.tir_points.max((tir(&ca.stats) - tir(&cb.stats)).abs());
    }
    d
}

/// Scenario 2D on the GPU and on the CPU in precision `p`: (trial, gpu, cpu, their differences).
fn scenario_2d_on_both(p: Precision) -> Option<(Trial, RunResult, RunResult, Diff)> {
    let e = gpu_engine(p)?;
    let t = scenario_2d();
    let g = on(&t, &e, Chunking::default());
    let c = cpu(&t, p);
    let d = diff(&g, &c);
    eprintln!("{p:?} gpu vs cpu: {d:?}");
    Some((t, g, c, d))
}

#[test]
fn f32_shader_matches_the_f32_cpu_path_on_scenario_2d() {
    let Some((t, g, c, d)) = scenario_2d_on_both(Precision::F32) else { return };
    assert!(d.lanes >= 10_000);
    // glucose and its estimate within 1e-5 relative
    assert!(d.glucose <= 1e-5, "glucose {}", d.glucose);
    // every state within 1e-5 relative or 1e-4 of its scale: the insulin states and the observer's
    // insulin estimates end near zero on many lanes, where f32 keeps only absolute accuracy
    assert!(d.state <= 1.0, "final state {d:?}");
    // and no state is further from the CPU's f32 than the CPU's f32 is from the f64 oracle
    let oracle = diff(&c, &cpu(&t, Precision::F64));
    for (j, name) in state_names().iter().enumerate() {
        assert!(d.state_abs[j] <= oracle.state_abs[j] + 1e-7, "{name}: {d:?} vs oracle {oracle:?}");
    }
    assert!(d.mean <= 1e-5, "mean glucose {}", d.mean);
    assert!(d.risk <= 1e-4, "LBGI/HBGI {}", d.risk);
    assert!(d.count_max <= 1.0, "counts {}", d.count_max);
    assert!(d.lanes_with_count_diff as f64 <= 0.005 * d.lanes as f64, "{} lanes", d.lanes_with_count_diff);
    assert!(d.tir_points <= 0.01, "TIR {}", d.tir_points);
    assert_eq!(g.backend, Backend::Gpu);
    assert!(g.adapter.is_some());
}

#[test]
fn f64_shader_matches_the_f64_cpu_path_on_scenario_2d() {
    let Some((_, _, _, d)) = scenario_2d_on_both(Precision::F64) else { return };
    // relative 1e-10, or 1e-10 of the state's scale near zero
    for (j, name) in state_names().iter().enumerate() {
        assert!(d.state_abs[j] <= 1e-10, "{name}: {d:?}");
    }
    assert!(d.glucose <= 1e-10, "glucose {}", d.glucose);
    assert!(d.mean <= 1e-10, "mean glucose {}", d.mean);
    assert!(d.risk <= 1e-10, "LBGI/HBGI {}", d.risk);
    assert_eq!(d.count_max, 0.0);
    assert_eq!(d.episode_samples_max, 0.0);
    assert!(d.tir_points <= 1e-9);
}

#[test]
fn chunking_is_invisible() {
    let Some(e) = gpu_engine(Precision::F32) else { return };
    let t = trial_with(&shipped("scenario2d.toml"), Overrides { lanes: Some(700), seed: None });
    let whole = on(&t, &e, Chunking { target_dispatch_ms: Some(1e6), ..Default::default() });
    let split =
        on(&t, &e, Chunking { max_lanes_per_chunk: Some(300), max_steps_per_dispatch: Some(7), ..Default::default() });
    let (ws, ss) = (whole.gpu.clone().unwrap(), split.gpu.clone().unwrap());
    // a chunk holds one cohort: 3 unsplit, 3 x 3 of at most 256 lanes split
    assert!(ws.chunks == 3 && ss.chunks == 9 && ss.lanes_per_chunk == 256, "{ws:?} {ss:?}");
    assert!(ss.dispatches >= 9 * 1440 / 7, "{ss:?}");
    for (a, b) in whole.cohorts.iter().zip(&split.cohorts) {
        // bit-identical in f32
        assert_eq!(a.outcomes, b.outcomes);
    }
}

#[test]
fn cgm_nodes_are_invisible() {
    // the CGM draws every third reading: the kernel runs written-out nodes of three bodies
    // (bodies::node_readings), which dispatches of 7 and 13 steps cut anywhere in a node, and
    // bodies of one step do not use
    let Some(e) = gpu_engine(Precision::F32) else { return };
    let t = trial_with(&shipped("compare/observer_feedback_cgm.toml"), Overrides { lanes: Some(300), seed: None });
    let whole = on(&t, &e, Chunking { target_dispatch_ms: Some(1e6), ..Default::default() });
    for split in [
        Chunking { max_steps_per_dispatch: Some(7), ..Default::default() },
        Chunking { max_steps_per_dispatch: Some(13), ..Default::default() },
        Chunking { max_body_steps: Some(1), target_dispatch_ms: Some(1e6), ..Default::default() },
    ] {
        let r = on(&t, &e, split);
        for (a, b) in whole.cohorts.iter().zip(&r.cohorts) {
            // bit-identical in f32, the states too but for the quantized pump's running total
            // (40e6 µU, ulp 4), whose 1440 roundings on lavapipe are not the same in every entry
            // point a split runs (seen across shards too: tests/suite/shards.rs)
            assert_eq!(a.outcomes, b.outcomes, "{split:?}");
            let k = a.state_names.len();
            for (i, (x, y)) in a.final_states.iter().zip(&b.final_states).enumerate() {
                let name = &a.state_names[i % k];
                let ulp = if name.ends_with("total_uu") { x.abs() * 1e-5 } else { 0.0 };
                assert!((x - y).abs() <= ulp, "{split:?} lane {} {name}: {x} {y}", i / k);
            }
        }
    }
}

#[test]
fn bands_and_traces_match_the_cpu_across_chunks_and_dispatches() {
    let t = trial_with(&shipped("scenario2d.toml"), Overrides { lanes: Some(700), seed: None });
    let rec = Recording { bands: true, traces: 40 };
    let split = Chunking { max_lanes_per_chunk: Some(256), max_steps_per_dispatch: Some(101), ..Default::default() };
    for (p, tol) in [(Precision::F32, 1e-5), (Precision::F64, 1e-10)] {
        let Some(e) = gpu_engine(p) else { return };
        let g = run_on(&t, &e, &RunOptions { recording: rec, chunking: split, ..RunOptions::new(Backend::Gpu, p) })
            .unwrap();
        let c = run_on(&t, &Engine::Cpu, &RunOptions { recording: rec, ..RunOptions::new(Backend::Cpu, p) }).unwrap();
        assert!(g.gpu.as_ref().unwrap().chunks >= 9);
        for ((a, b), co) in g.cohorts.iter().zip(&c.cohorts).zip(&t.cohorts) {
            // traces: the same lanes, every value within the precision's tolerance of its scale
            assert_eq!(a.traces.len(), 40);
            assert_eq!(a.trace_names, b.trace_names);
            let fields = b.trace_names.len();
            let mut scale = vec![0.0f64; fields];
            for tr in &b.traces {
                for s in tr.samples() {
                    for j in 0..fields {
                        scale[j] = scale[j].max(s[j].abs());
                    }
                }
            }
            for (x, y) in a.traces.iter().zip(&b.traces) {
                assert_eq!((x.lane, x.fields, x.values.len()), (y.lane, y.fields, y.values.len()));
                for (k, (sx, sy)) in x.samples().zip(y.samples()).enumerate() {
                    for j in 0..fields {
                        let err = (sx[j] - sy[j]).abs() / (sy[j].abs() + scale[j]);
                        assert!(err <= tol, "{p:?} lane {} sample {k} field {j}: {} vs {}", x.lane, sx[j], sy[j]);
                    }
                }
            }
            // histograms: the same samples in every bin, percentiles within one bucket
            let (ba, bb) = (a.bands.as_ref().unwrap(), b.bands.as_ref().unwrap());
            assert_eq!(ba.grid, bb.grid);
            let wu = insulin_bucket_u_per_h(co.u_max_u_per_h);
            let (mut moved, mut moved_u, mut zero_u) = (0u64, 0u64, 0u64);
            for tb in 0..ba.grid.times {
                let n = |h: &[u32]| h.iter().map(|&v| v as u64).sum::<u64>();
                assert_eq!(n(ba.glucose(tb)), n(bb.glucose(tb)), "{p:?} bin {tb}");
                assert_eq!(n(ba.insulin(tb)), n(bb.insulin(tb)), "{p:?} bin {tb}");
                moved += ba.glucose(tb).iter().zip(bb.glucose(tb)).map(|(x, y)| x.abs_diff(*y) as u64).sum::<u64>();
                // insulin bucket 0 (a third of the samples, on one counter) included
                moved_u += ba.insulin(tb).iter().zip(bb.insulin(tb)).map(|(x, y)| x.abs_diff(*y) as u64).sum::<u64>();
                zero_u += bb.insulin(tb)[0] as u64;
                for q in BAND_PERCENTILES {
                    let pg = |h| hist_percentile(h, GLUCOSE_BUCKET_MG_DL, q, true).unwrap();
                    let pu = |h| hist_percentile(h, wu, q, false).unwrap();
                    assert!(
                        (pg(ba.glucose(tb)) - pg(bb.glucose(tb))).abs() <= GLUCOSE_BUCKET_MG_DL,
                        "{p:?} bin {tb} p{q}"
                    );
                    assert!((pu(ba.insulin(tb)) - pu(bb.insulin(tb))).abs() <= wu, "{p:?} bin {tb} p{q}");
                }
            }
            // a sample changes bucket only when rounding carries it over a bucket edge
            let total = (ba.grid.times * co.lanes) as u64;
            eprintln!("{p:?} cohort {}: {moved} bucket moves in {total} glucose samples", co.index);
            assert!(moved as f64 <= 1e-3 * total as f64, "{p:?}: {moved} of {total}");
            assert!(moved_u as f64 <= 1e-3 * total as f64, "{p:?}: insulin {moved_u} of {total}");
            assert!(zero_u > 0, "{p:?}: no sample in insulin bucket 0");
        }
        // the context keeps its buffers and pacing for the next run: a second run of the same
        // shape (reusing every buffer, the histograms cleared) and one of another shape after
        // it give the same bits
        let again = run_on(&t, &e, &RunOptions { recording: rec, chunking: split, ..RunOptions::new(Backend::Gpu, p) })
            .unwrap();
        let other = Chunking { max_lanes_per_chunk: Some(128), ..split };
        let third = run_on(&t, &e, &RunOptions { recording: rec, chunking: other, ..RunOptions::new(Backend::Gpu, p) })
            .unwrap();
        for r in [&again, &third] {
            for (a, b) in r.cohorts.iter().zip(&g.cohorts) {
                assert_eq!(a.bands, b.bands, "{p:?}");
                assert_eq!(a.traces, b.traces, "{p:?}");
                assert_eq!(a.outcomes, b.outcomes, "{p:?}");
            }
        }
    }
}

/// 40 days after one meal: both backends flush the emptied gut to exact 0 at the sample instants
/// (a GPU would flush subnormals on its own), so they agree on every lane's final state.
#[test]
fn tiny_states_are_flushed_alike() {
    let t = trial(
        &common::BASE.replace("duration_min = 1440.0", "duration_min = 57600.0").replace("lanes = 20", "lanes = 8"),
    );
    for p in [Precision::F32, Precision::F64] {
        let Some(e) = gpu_engine(p) else { return };
        let (g, c) = (on(&t, &e, Chunking::default()), cpu(&t, p));
        for (i, (a, b)) in g.cohorts[0].outcomes.iter().zip(&c.cohorts[0].outcomes).enumerate() {
            for r in [&g, &c] {
                let s = r.cohorts[0].final_state(i);
                assert_eq!((s[4], s[5]), (0.0, 0.0), "{p:?}");
            }
            assert_eq!(a.diverged_at_min, b.diverged_at_min);
        }
        let d = diff(&g, &c);
        assert!(d.state <= 1.0, "{p:?}: {d:?}");
    }
}

#[test]
fn diverging_lanes_are_flagged_identically() {
    let t = trial(&runaway(200));
    for p in [Precision::F32, Precision::F64] {
        let Some(e) = gpu_engine(p) else { return };
        let g = on(&t, &e, Chunking::default());
        let c = cpu(&t, p);
        let flag = |r: &RunResult| r.cohorts[0].outcomes.iter().map(|o| o.diverged_at_min).collect::<Vec<_>>();
        let (fg, fc) = (flag(&g), flag(&c));
        assert!(fc.iter().filter(|f| f.is_some()).count() >= 10, "expected diverged lanes");
        assert!(fc.iter().any(|f| f.is_none()), "expected surviving lanes");
        assert_eq!(fg, fc, "{p:?}");
        assert_eq!(g.cohorts[0].stats.diverged, c.cohorts[0].stats.diverged);
    }
}

#[test]
fn a_million_lanes_of_a_full_day_run_and_agree_with_the_cpu() {
    let Some(e) = gpu_engine(Precision::F32) else { return };
    let mut big = trial_with(&shipped("scenario2c.toml"), Overrides { lanes: Some(1_000_000), seed: None });
    big.cohorts.truncate(1);
    let g = on(&big, &e, Chunking::default());
    let st = g.gpu.clone().unwrap();
    assert_eq!(big.steps, 1440);
    assert_eq!(g.cohorts[0].outcomes.len(), 1_000_000);
    assert!(st.chunks >= 1 && st.lanes_per_chunk * st.chunks >= 1_000_000, "{st:?}");
    // no binding over the adapter's limit
    let Engine::Gpu(ctx) = &e else { unreachable!() };
    use aptrial::backend::gpu::layout::{LaneBuffer, loop_layout};
    let lay = loop_layout::<aptrial::analysis::stability::PaperLoop>();
    let values = LaneBuffer::ALL.iter().map(|b| b.blocks(&lay) as u64 * 4).max().unwrap();
    assert!(st.lanes_per_chunk as u64 * values * 4 <= ctx.adapter.max_storage_buffer_binding_size);
    assert_eq!(g.cohorts[0].stats.diverged, 0);
    // lane k does not depend on the lane count: the first 5000 lanes equal a 5000-lane CPU run
    let mut small = trial_with(&shipped("scenario2c.toml"), Overrides { lanes: Some(5000), seed: None });
    small.cohorts.truncate(1);
    let c = cpu(&small, Precision::F32);
    for (i, (a, b)) in g.cohorts[0].outcomes.iter().zip(&c.cohorts[0].outcomes).enumerate() {
        assert_eq!(a.acc.n, b.acc.n);
        let x1 = |r: &RunResult| r.cohorts[0].final_value(i, "x1").unwrap();
        assert!(rel(x1(&g), x1(&c), 0.0) <= 1e-5);
    }
    for (a, b) in g.cohorts[0].metrics.iter().zip(&c.cohorts[0].metrics) {
        let (Some(a), Some(b)) = (a, b) else { panic!("no lane diverges here") };
        assert!(rel(a.values[idx::MEAN], b.values[idx::MEAN], 0.0) <= 1e-5);
    }
    let tir = g.cohorts[0].stats.metric("tir_pct").unwrap();
    assert!(tir.mean.is_finite() && tir.mean > 50.0 && tir.mean < 100.0, "{tir:?}");
}

/// Every entry point gives the same lanes: bodies of 5, 4, 3, 2 or 1 steps bit-identical in f32
/// (with dispatches split mid-body, so the single-step head and tail run too), with and without
/// recording, with the control law every step and held over 3 steps; and the held-control
/// variant agrees with the f64 CPU path.
#[test]
fn body_lengths_and_variants_give_the_same_lanes() {
    let Some(e) = gpu_engine(Precision::F32) else { return };
    let rec = Recording { bands: true, traces: 5 };
    for (control, sample, bodies) in [(1.0, 5.0, &[5u32, 1][..]), (3.0, 12.0, &[4, 3, 2, 1][..])] {
        let text = shipped("scenario2d.toml")
            .replace("control_period_min = 1.0", &format!("control_period_min = {control}"))
            .replace("sample_period_min = 5.0", &format!("sample_period_min = {sample}"));
        let t = trial_with(&text, Overrides { lanes: Some(200), seed: None });
        let run = |max_body: u32, rec: Recording| {
            let chunking =
                Chunking { max_steps_per_dispatch: Some(97), max_body_steps: Some(max_body), ..Default::default() };
            run_on(&t, &e, &RunOptions { recording: rec, chunking, ..RunOptions::new(Backend::Gpu, Precision::F32) })
                .unwrap()
        };
        let first = run(bodies[0], Recording { bands: false, traces: 0 });
        for &u in bodies {
            for r in [Recording { bands: false, traces: 0 }, Recording { bands: true, traces: 0 }, rec] {
                let other = run(u, r);
                for (a, b) in first.cohorts.iter().zip(&other.cohorts) {
                    assert_eq!(a.outcomes, b.outcomes, "control {control}, sample {sample}, body {u}, {r:?}");
                }
            }
            let recorded = run(u, rec);
            let reference = run(bodies[0], rec);
            for (a, b) in recorded.cohorts.iter().zip(&reference.cohorts) {
                assert_eq!(a.traces, b.traces);
                assert_eq!(a.bands, b.bands);
            }
        }
    }
    // held control on the f64 shader against the f64 CPU path
    let Some(e64) = gpu_engine(Precision::F64) else { return };
    let text = shipped("scenario2d.toml")
        .replace("control_period_min = 1.0", "control_period_min = 3.0")
        .replace("sample_period_min = 5.0", "sample_period_min = 12.0");
    let t = trial_with(&text, Overrides { lanes: Some(200), seed: None });
    assert_eq!(t.control_every, 3);
    let d = diff(&on(&t, &e64, Chunking::default()), &cpu(&t, Precision::F64));
    for (j, name) in state_names().iter().enumerate() {
        assert!(d.state_abs[j] <= 1e-10, "{name}: {d:?}");
    }
    assert!(d.mean <= 1e-10 && d.risk <= 1e-10 && d.count_max == 0.0, "{d:?}");
}

/// The histograms a run would have if each lane's samples were counted one by one on the host:
/// each traced sample's buckets (`band_buckets` in f32, as the kernel computes them) at every
/// sample instant the lane was alive.
fn counted_from_traces(t: &Trial, r: &CohortResult, c: &aptrial::trial::Cohort) -> Vec<u32> {
    use aptrial::metrics::bands::{BAND_BUCKETS, GLUCOSE_BUCKETS};
    let grid = r.bands.as_ref().unwrap().grid;
    let scale = aptrial::sim::EngineNominal::new(t, c).cast::<f32>().u_bucket_scale;
    let mut counts = vec![0u32; grid.times * BAND_BUCKETS];
    assert_eq!(r.traces.len(), c.lanes, "every lane traced");
    for tr in &r.traces {
        let died = r.outcomes[tr.lane].diverged_at_min.unwrap_or(f64::INFINITY);
        for (k, s) in tr.samples().enumerate() {
            if ((k * t.sample_every) as f64 * t.dt_min) < died {
                let (gb, ub) = aptrial::sim::kernel::band_buckets(scale, s[0] as f32, s[1] as f32);
                let base = (k / grid.band_every) * BAND_BUCKETS;
                counts[base + gb as usize] += 1;
                counts[base + GLUCOSE_BUCKETS + ub as usize] += 1;
            }
        }
    }
    counts
}

/// The bin pass counts exactly what the lanes sampled, both ways of counting (private rows,
/// shared atomics), with a bin workgroup of the default, 64 or 7 lanes (so a chunk's lanes span
/// several, the last one partial), over dispatches of 0 to many samples, in chunks, with lanes
/// that leave the box (their later samples count nowhere) and time bins of two samples.
#[test]
fn the_bin_pass_counts_every_living_sample_once() {
    let Some(e) = gpu_engine(Precision::F32) else { return };
    let long = runaway(150).replace("duration_min = 1440.0", "duration_min = 17280.0");
    for (text, lanes) in [(long, None), (shipped("scenario2d.toml"), Some(300))] {
        let t = trial_with(&text, Overrides { lanes, seed: None });
        let rec = Recording { bands: true, traces: usize::MAX };
        let mut reference: Option<RunResult> = None;
        for binning in gpu::binning::Binning::ALL {
            for bin_lanes in [None, Some(64), Some(7)] {
                let chunking = Chunking {
                    max_lanes_per_chunk: Some(128),
                    max_steps_per_dispatch: Some(13),
                    binning: Some(binning),
                    bin_lanes,
                    ..Default::default()
                };
                let r = run_on(
                    &t,
                    &e,
                    &RunOptions { recording: rec, chunking, ..RunOptions::new(Backend::Gpu, Precision::F32) },
                )
                .unwrap();
                for (co, c) in r.cohorts.iter().zip(&t.cohorts) {
                    let h = co.bands.as_ref().unwrap();
                    assert!(h.counts == counted_from_traces(&t, co, c), "{binning:?} {bin_lanes:?} cohort {}", c.index);
                }
                match &reference {
                    None => reference = Some(r),
                    Some(a) => {
                        for (x, y) in a.cohorts.iter().zip(&r.cohorts) {
                            assert_eq!(x.outcomes, y.outcomes);
                        }
                    }
                }
            }
        }
        let r = reference.unwrap();
        let h = r.cohorts[0].bands.as_ref().unwrap();
        if lanes.is_none() {
            assert_eq!(h.grid.band_every, 2);
            assert!(r.cohorts[0].stats.diverged > 0, "no lane left the box");
        }
    }
}
