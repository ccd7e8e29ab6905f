//! The CPU engine end to end: steady state, determinism, f32 against the f64 oracle, divergence.

use crate::common;

use aptrial::metrics::idx;
use aptrial::report::output::write_lanes_csv;
use aptrial::run::{Backend, RunOptions, RunResult, run};
use aptrial::sim::Precision;
use aptrial::trial::{Overrides, Trial};
use common::{BASE, shipped, trial, trial_with};

fn go(t: &Trial, precision: Precision, threads: usize) -> RunResult {
    run(t, &RunOptions { threads: Some(threads), ..RunOptions::new(Backend::Cpu, precision) }).unwrap()
}

fn csv(t: &Trial, r: &RunResult) -> String {
    let mut buf = Vec::new();
    write_lanes_csv(t, r, &mut buf).unwrap();
    String::from_utf8(buf).unwrap()
}

#[test]
fn nominal_lane_at_the_operating_point_stays_at_target() {
    for subject in [1, 3, 5] {
        let text = format!(
            "name = \"steady\"\nseed = 1\n[initial]\nx1_mg_dl = \"steady\"\nx2_per_min = \"steady\"\n\
             x3_uU_ml = \"steady\"\nx4_uU_ml = \"steady\"\n{}",
            BASE.split("[[cohorts]]").nth(1).map(|c| format!("[[cohorts]]{c}")).unwrap()
        )
        .replace("subject = 1", &format!("subject = {subject}"));
        let t = trial(&text);
        assert!(t.meals.is_empty() && t.cohorts[0].parts.draws().half[0] == 0.0);
        let r = go(&t, Precision::F64, 1);
        let target = t.cohorts[0].target_mg_dl;
        for (i, o) in r.cohorts[0].outcomes.iter().enumerate() {
            assert!(o.diverged_at_min.is_none());
            assert!((o.acc.min - target).abs() < 1e-9 && (o.acc.max - target).abs() < 1e-9, "{:?}", o.acc);
            assert!((r.cohorts[0].final_value(i, "x1").unwrap() - target).abs() < 1e-9);
            assert_eq!(o.acc.n as usize, t.samples_per_lane);
        }
    }
}

#[test]
fn same_lanes_on_any_thread_count_and_lane_count() {
    let t100 = trial_with(BASE, Overrides { lanes: Some(100), seed: None });
    let one = go(&t100, Precision::F64, 1);
    let two = go(&t100, Precision::F64, 2);
    let csv100 = csv(&t100, &one);
    assert_eq!(csv100, csv(&t100, &two));
    // the first 10 lanes of the 100-lane run are the 10-lane run
    let t10 = trial_with(BASE, Overrides { lanes: Some(10), seed: None });
    let csv10 = csv(&t10, &go(&t10, Precision::F64, 2));
    let head: Vec<&str> = csv100.lines().take(11).collect();
    assert_eq!(head, csv10.lines().collect::<Vec<_>>());
    // f32 is deterministic too
    assert_eq!(csv(&t100, &go(&t100, Precision::F32, 1)), csv(&t100, &go(&t100, Precision::F32, 2)));
    // another seed gives other lanes
    let other = trial_with(BASE, Overrides { lanes: Some(10), seed: Some(8) });
    let csv_other = csv(&other, &go(&other, Precision::F64, 2));
    for (a, b) in csv10.lines().skip(1).zip(csv_other.lines().skip(1)) {
        assert_ne!(a, b);
    }
}

#[test]
fn f32_path_tracks_the_f64_oracle_on_scenario_2c() {
    let t = trial(&shipped("scenario2c.toml"));
    let r64 = go(&t, Precision::F64, 2);
    let r32 = go(&t, Precision::F32, 2);
    for (c64, c32) in r64.cohorts.iter().zip(&r32.cohorts) {
        for (a, b) in c64.outcomes.iter().zip(&c32.outcomes) {
            assert!(a.diverged_at_min.is_none() && b.diverged_at_min.is_none());
            let (ma, mb) = (a.acc.s1 / a.acc.n + 120.0, b.acc.s1 / b.acc.n + 120.0);
            assert!((ma - mb).abs() <= 1e-4 * ma, "mean {ma} vs {mb}");
            for (x, y) in [
                (a.acc.n, b.acc.n),
                (a.acc.below70, b.acc.below70),
                (a.acc.below54, b.acc.below54),
                (a.acc.below50, b.acc.below50),
                (a.acc.above180, b.acc.above180),
                (a.acc.above250, b.acc.above250),
            ] {
                assert!((x - y).abs() <= 1.0, "count {x} vs {y}");
            }
        }
        let (a, b) = (&c64.metrics, &c32.metrics);
        for (x, y) in a.iter().zip(b) {
            let (x, y) = (x.unwrap(), y.unwrap());
            assert!((x.values[idx::LBGI] - y.values[idx::LBGI]).abs() <= 1e-3 * x.values[idx::LBGI].max(0.01));
        }
    }
}

#[test]
fn runaway_lanes_are_flagged_and_excluded() {
    let t = trial(&common::runaway(20));
    let r = go(&t, Precision::F64, 2);
    let c = &r.cohorts[0];
    let flagged: Vec<f64> = c.outcomes.iter().filter_map(|o| o.diverged_at_min).collect();
    assert!(!flagged.is_empty(), "expected diverged lanes");
    assert_eq!(c.stats.diverged, flagged.len());
    assert_eq!(c.stats.evaluated + c.stats.diverged, c.stats.lanes);
    for (o, m) in c.outcomes.iter().zip(&c.metrics) {
        assert_eq!(o.diverged_at_min.is_some(), m.is_none());
        if let Some(tm) = o.diverged_at_min {
            // the box is checked at the sample instants and after the last step
            let period = t.sample_every as f64 * t.dt_min;
            assert!(tm > 0.0 && (tm % period == 0.0 || tm == t.steps as f64 * t.dt_min), "{tm}");
            // and the accumulators stopped before that sample: one sample per period until it
            assert_eq!(o.acc.n, (tm / period).ceil(), "{o:?}");
        }
    }
    // the statistics cover only the lanes that did not diverge, and are finite
    for (_, s) in &c.stats.metrics {
        if let Some(s) = s {
            assert!(s.mean.is_finite() && s.max.is_finite());
        }
    }
    // f32 flags the same lanes at the same times
    let r32 = go(&t, Precision::F32, 2);
    let flagged32: Vec<f64> = r32.cohorts[0].outcomes.iter().filter_map(|o| o.diverged_at_min).collect();
    assert_eq!(flagged, flagged32);
}

/// lanes.csv as the `csv` crate writes it with every number in `{}` text: the reference for
/// `write_lanes_csv`'s own formatting (report::text).
fn csv_reference(t: &Trial, r: &RunResult) -> String {
    let mut out = csv::Writer::from_writer(Vec::new());
    let header: Vec<&str> = aptrial::report::output::LANE_COLUMNS
        .iter()
        .chain(aptrial::metrics::METRIC_NAMES.iter())
        .copied()
        .chain(["cvga_zone", "status"])
        .collect();
    out.write_record(&header).unwrap();
    for (c, cr) in t.cohorts.iter().zip(&r.cohorts) {
        for (k, spec) in cr.specs.iter().enumerate() {
            let mut row =
                vec![c.index.to_string(), c.subject().map_or("inline".into(), |s| s.to_string()), k.to_string()];
            row.extend(spec.params.to_array().iter().chain(spec.x0.iter()).map(|v| v.to_string()));
            match (&cr.metrics[k], cr.outcomes[k].diverged_at_min) {
                (Some(m), None) => {
                    row.extend(m.values.iter().map(|v| v.to_string()));
                    row.extend([m.zone.name().to_string(), "ok".to_string()]);
                }
                (_, d) => {
                    row.extend(std::iter::repeat_n(String::new(), aptrial::metrics::METRIC_NAMES.len() + 1));
                    row.push(d.map_or("no-samples".into(), |d| format!("diverged@{d}")));
                }
            }
            out.write_record(&row).unwrap();
        }
    }
    String::from_utf8(out.into_inner().unwrap()).unwrap()
}

#[test]
fn lanes_csv_is_the_csv_crates_text_on_any_thread_count() {
    // diverged lanes (empty metrics, `diverged@t`), f64 and f32 values, two cohorts; the text does
    // not depend on the threads that formatted it
    let text = common::runaway(20).replace("lanes = 20", "lanes = 3000");
    let t = trial(&format!("{text}\n{}", &text[text.find("[[cohorts]]").unwrap()..]));
    for p in [Precision::F64, Precision::F32] {
        let r = go(&t, p, 2);
        assert!(r.cohorts[0].outcomes.iter().any(|o| o.diverged_at_min.is_some()));
        let want = csv_reference(&t, &r);
        for threads in [1, 2, 3] {
            assert_eq!(csv(&t, &RunResult { threads, ..go(&t, p, 2) }), want, "{p:?}, {threads} threads");
        }
    }
}

/// traces.csv as the `csv` crate writes it with every number in `{}` text: the reference for
/// `write_traces_csv`.
fn traces_reference(t: &Trial, r: &RunResult) -> String {
    let mut out = csv::Writer::from_writer(Vec::new());
    let extra: Vec<&str> = r.cohorts[0].trace_names.iter().skip(2).map(|s| s.as_str()).collect();
    out.write_record(aptrial::report::output::TRACE_COLUMNS.iter().copied().chain(extra.iter().copied())).unwrap();
    for (c, cr) in t.cohorts.iter().zip(&r.cohorts) {
        for tr in &cr.traces {
            let died = cr.outcomes[tr.lane].diverged_at_min.unwrap_or(f64::INFINITY);
            for (k, v) in tr.samples().enumerate() {
                let tm = (k * t.sample_every) as f64 * t.dt_min;
                if tm >= died {
                    break;
                }
                let mut rec = vec![c.index.to_string(), tr.lane.to_string(), tm.to_string(), v[0].to_string()];
                rec.push((v[1] / aptrial::parts::units::UU_PER_MIN_PER_U_PER_H).to_string());
                rec.extend(v[2..].iter().map(|x| x.to_string()));
                out.write_record(rec).unwrap();
            }
        }
    }
    String::from_utf8(out.into_inner().unwrap()).unwrap()
}

#[test]
fn traces_csv_is_the_csv_crates_text_on_any_thread_count() {
    // traced lanes that diverge (cut at their divergence) and lanes that do not, two cohorts
    let text = common::runaway(40);
    let t = trial(&format!("{text}\n{}", &text[text.find("[[cohorts]]").unwrap()..]));
    let opts = RunOptions {
        threads: Some(2),
        recording: aptrial::sim::Recording { bands: true, traces: 30 },
        ..RunOptions::new(Backend::Cpu, Precision::F64)
    };
    let r = run(&t, &opts).unwrap();
    let traced_diverged =
        r.cohorts[0].traces.iter().filter(|tr| r.cohorts[0].outcomes[tr.lane].diverged_at_min.is_some());
    assert!(traced_diverged.count() > 0, "expected a traced lane that diverges");
    let want = traces_reference(&t, &r);
    assert!(want.lines().count() > 2 * 30 * 100);
    for threads in [1, 2, 3] {
        let mut buf = Vec::new();
        aptrial::report::output::write_traces_csv(&t, &RunResult { threads, ..run(&t, &opts).unwrap() }, &mut buf)
            .unwrap();
        assert_eq!(String::from_utf8(buf).unwrap(), want, "{threads} threads");
    }
}

#[test]
fn every_shipped_trial_runs() {
    for entry in std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/trials")).unwrap() {
        let path = entry.unwrap().path();
        let study = path.file_name().is_some_and(|n| crate::pinned::STUDIES.iter().any(|s| n == *s));
        if path.extension().and_then(|e| e.to_str()) != Some("toml") || study {
            continue;
        }
        let t = Trial::load(&path, &Overrides::default()).unwrap_or_else(|e| panic!("{e}"));
        let r = go(&t, Precision::F64, 2);
        for c in &r.cohorts {
            assert_eq!(c.stats.diverged, 0, "{}", path.display());
            let tir = c.stats.metric("tir_pct").unwrap();
            assert!(tir.mean > 0.0 && tir.mean <= 100.0);
        }
        if t.name == "scenario2c" {
            for c in &r.cohorts {
                assert!(c.stats.metric("min_mg_dl").unwrap().min >= 54.0, "2C must be free of glucose < 54");
            }
        }
    }
}

/// 40 days after one meal: the gut empties, and its states decay towards 0. Without the flush
/// they would sit in subnormal numbers (100× slower arithmetic, and never reach 0: the smallest
/// subnormal times 0.98 rounds back to itself); with it they are exactly 0 at the end, on f64 and
/// f32, and the results stay finite.
#[test]
fn tiny_states_are_flushed_to_exact_zero() {
    let t = trial(&BASE.replace("duration_min = 1440.0", "duration_min = 57600.0").replace("lanes = 20", "lanes = 4"));
    for p in [Precision::F64, Precision::F32] {
        let r = go(&t, p, 2);
        let c = &r.cohorts[0];
        assert_eq!(c.state_names, ["x1", "x2", "x3", "x4", "d1", "d2", "h1", "h2", "h3", "h4"]);
        for (i, o) in c.outcomes.iter().enumerate() {
            assert_eq!(o.diverged_at_min, None);
            let s = c.final_state(i);
            assert_eq!((s[4], s[5]), (0.0, 0.0), "{p:?}: {s:?}");
            for v in s {
                assert!(*v == 0.0 || v.abs() >= aptrial::sim::kernel::FLUSH_BELOW * 0.5, "{p:?}: {v:e}");
            }
        }
        assert!(r.cohorts[0].stats.metric("mean_mg_dl").unwrap().mean.is_finite());
    }
}

#[test]
fn flush_value_zeroes_only_tiny_values_and_only_when_due() {
    use aptrial::sim::kernel::{FLUSH_BELOW, flush_value};
    let v = [120.0, 1e-31, -1e-31, FLUSH_BELOW, 5e-324, -0.0, 1e-29, -FLUSH_BELOW, 0.5e-30, 3.0];
    let f = v.map(|x| flush_value(x, true));
    assert_eq!(f, [120.0, 0.0, 0.0, FLUSH_BELOW, 0.0, 0.0, 1e-29, -FLUSH_BELOW, 0.0, 3.0]);
    assert_eq!(v.map(|x| flush_value(x, false)).map(f64::to_bits), v.map(f64::to_bits));
}
