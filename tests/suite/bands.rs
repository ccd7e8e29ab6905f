//! The per-cohort histograms the engine fills during a run: their percentiles agree with the
//! exact percentiles of the stored traces to within one bucket, at every time bin; they count
//! only living lanes; they do not depend on the thread count.

use crate::common;

use aptrial::metrics::bands::{
    BAND_PERCENTILES, BandGrid, GLUCOSE_BUCKET_MG_DL, GLUCOSE_BUCKETS, hist_percentile, insulin_bucket_u_per_h,
};
use aptrial::metrics::stats::percentile;
use aptrial::parts::units::UU_PER_MIN_PER_U_PER_H;
use aptrial::run::{Backend, CohortResult, RunOptions, RunResult, run};
use aptrial::sim::{Precision, Recording};
use aptrial::trial::{Overrides, Trial};
use common::{BASE, runaway, shipped, trial, trial_with};

const GLUCOSE_OPEN_MG_DL: f64 = (GLUCOSE_BUCKETS - 1) as f64 * GLUCOSE_BUCKET_MG_DL;

fn traced_run(t: &Trial, threads: usize) -> RunResult {
    let rec = Recording { bands: true, traces: usize::MAX };
    run(t, &RunOptions { threads: Some(threads), recording: rec, ..RunOptions::new(Backend::Cpu, Precision::F64) })
        .unwrap()
}

/// The exact glucose (clamped at the open bucket) and insulin (U/h) samples of time bin `tb` from the traces of the lanes
/// alive at each sample instant.
fn exact(t: &Trial, r: &CohortResult, grid: &BandGrid, tb: usize) -> (Vec<f64>, Vec<f64>) {
    let (mut g, mut u) = (Vec::new(), Vec::new());
    for tr in &r.traces {
        let died = r.outcomes[tr.lane].diverged_at_min.unwrap_or(f64::INFINITY);
        for k in tb * grid.band_every..((tb + 1) * grid.band_every).min(grid.samples) {
            let t_min = (k * t.sample_every) as f64 * t.dt_min;
            if t_min < died {
                // the last glucose bucket is open: a histogram sees values above it at its edge
                g.push(tr.samples().nth(k).unwrap()[0].min(GLUCOSE_OPEN_MG_DL));
                u.push(tr.samples().nth(k).unwrap()[1] / UU_PER_MIN_PER_U_PER_H);
            }
        }
    }
    g.sort_by(f64::total_cmp);
    u.sort_by(f64::total_cmp);
    (g, u)
}

/// Every time bin of every cohort: the sample count, and each band percentile within one bucket
/// of the exact one. Returns the number of (bin, percentile) pairs checked.
fn check_against_traces(t: &Trial, res: &RunResult) -> usize {
    let mut checked = 0;
    for (c, r) in t.cohorts.iter().zip(&res.cohorts) {
        assert_eq!(r.traces.len(), c.lanes, "every lane traced");
        let bands = r.bands.as_ref().expect("bands recorded");
        let grid = bands.grid;
        let wu = insulin_bucket_u_per_h(c.u_max_u_per_h);
        for tb in 0..grid.times {
            let (g, u) = exact(t, r, &grid, tb);
            let hg = bands.glucose(tb);
            let hu = bands.insulin(tb);
            assert_eq!(hg.iter().map(|&n| n as usize).sum::<usize>(), g.len(), "bin {tb} glucose count");
            assert_eq!(hu.iter().map(|&n| n as usize).sum::<usize>(), u.len(), "bin {tb} insulin count");
            if g.is_empty() {
                continue;
            }
            for q in BAND_PERCENTILES {
                let (eg, eu) = (percentile(&g, q), percentile(&u, q));
                let hg = hist_percentile(hg, GLUCOSE_BUCKET_MG_DL, q, true).unwrap();
                let hu = hist_percentile(hu, wu, q, false).unwrap();
                assert!(
                    (hg - eg).abs() <= GLUCOSE_BUCKET_MG_DL,
                    "cohort {} bin {tb} p{q}: glucose {hg} vs {eg}",
                    c.index
                );
                assert!((hu - eu).abs() <= wu, "cohort {} bin {tb} p{q}: insulin {hu} vs {eu} (bucket {wu})", c.index);
                checked += 1;
            }
        }
    }
    checked
}

#[test]
fn band_percentiles_match_the_traces_within_one_bucket() {
    let t = trial_with(&shipped("scenario2d.toml"), Overrides { lanes: Some(150), seed: None });
    let res = traced_run(&t, 2);
    let grid = res.cohorts[0].bands.as_ref().unwrap().grid;
    assert_eq!(grid, BandGrid { samples: 288, band_every: 1, times: 288 });
    assert_eq!(check_against_traces(&t, &res), 3 * 288 * 5);
    // the rows the plots draw: one per bin, times on the sample grid, n = living lanes
    let rows = res.cohorts[0].bands.as_ref().unwrap().rows(t.sample_period_min, insulin_bucket_u_per_h(10.0));
    assert_eq!(rows.len(), 288);
    assert_eq!((rows[1].t_min, rows[1].n), (5.0, 150));
    for r in &rows {
        assert!(r.glucose_mg_dl.windows(2).all(|w| w[0] <= w[1]), "{r:?}");
        assert!(r.insulin_u_per_h.windows(2).all(|w| w[0] <= w[1]), "{r:?}");
    }
}

#[test]
fn long_trials_pool_samples_into_fewer_time_bins() {
    // 12 days of 5-minute samples: 3456 samples in bins of 2
    let text = BASE.replace("duration_min = 1440.0", "duration_min = 17280.0").replace("lanes = 20", "lanes = 12");
    let t = trial(&text);
    let res = traced_run(&t, 2);
    let grid = res.cohorts[0].bands.as_ref().unwrap().grid;
    assert_eq!(grid, BandGrid { samples: 3456, band_every: 2, times: 1728 });
    assert_eq!(check_against_traces(&t, &res), 1728 * 5);
}

#[test]
fn diverged_lanes_leave_the_bands_when_they_leave_the_box() {
    let t = trial(&runaway(60));
    let res = traced_run(&t, 2);
    let r = &res.cohorts[0];
    assert!(r.stats.diverged > 0 && r.stats.diverged < 60, "{} diverged", r.stats.diverged);
    let b = r.bands.as_ref().unwrap();
    let last: u32 = b.glucose(b.grid.times - 1).iter().sum();
    assert_eq!(last as usize, 60 - r.stats.diverged);
    check_against_traces(&t, &res);
}

#[test]
fn bands_do_not_depend_on_the_thread_count() {
    let t = trial_with(&shipped("scenario2c.toml"), Overrides { lanes: Some(500), seed: None });
    let (a, b) = (traced_run(&t, 1), traced_run(&t, 2));
    for (x, y) in a.cohorts.iter().zip(&b.cohorts) {
        assert_eq!(x.bands, y.bands);
        assert_eq!(x.traces, y.traces);
    }
}

#[test]
fn histogram_percentiles_of_known_counts() {
    // 10 values, one in each of buckets 0..10 of width 2: order statistic k sits at 2k + 1
    let h = [1u32; 10];
    assert_eq!(hist_percentile(&h, 2.0, 0.0, false), Some(1.0));
    assert_eq!(hist_percentile(&h, 2.0, 100.0, false), Some(19.0));
    // rank 4.5: halfway between 9 and 11
    assert_eq!(hist_percentile(&h, 2.0, 50.0, false), Some(10.0));
    // four values in bucket 3 spread at 3.125, 3.375, 3.625, 3.875
    assert_eq!(hist_percentile(&[0, 0, 0, 4], 1.0, 100.0 / 3.0, false), Some(3.375));
    // the open last bucket reports its lower edge
    assert_eq!(hist_percentile(&[1, 0, 3], 1.0, 100.0, true), Some(2.0));
    assert_eq!(hist_percentile(&[0, 0, 0], 1.0, 50.0, false), None);
}
