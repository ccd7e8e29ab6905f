//! The daily time in range across lane-days: a cohort's histogram of each complete day's TIR
//! (70–180 mg/dL, in 0.1 % bins), counted by the engines as each day ends (the last day from the
//! lanes' accumulators at the end), and its 5th, 50th and 95th percentiles (type 7, as from the
//! sorted lane-day values). Fixed memory whatever the duration; shards add their counts.

use crate::sim::LaneOutcome;
use serde::{Deserialize, Serialize};

/// Bins of the daily TIR: 0, 0.1, …, 100 %.
pub const DAY_TIR_BINS: usize = 1001;
/// The most samples a day may have for the histogram (a sample period of at least 1 min): the
/// bin's integer arithmetic stays within 32 bits (1440 · 1000 < 2^32). Shorter periods record
/// no daily TIR.
pub const MAX_DAY_SAMPLES: u32 = 1440;

/// The bin of a day with `inside` of its `day` samples in range: round(1000 · inside / day) in
/// integers (`day` ≤ [`MAX_DAY_SAMPLES`]). WGSL twin: `record_day` in shaders/lanes.wgsl.
pub fn day_tir_bin(inside: u32, day: u32) -> usize {
    ((inside * 1000 + day / 2) / day.max(1)) as usize
}

/// Whether a trial with `day` samples a day records the histogram.
pub fn records(day: u32) -> bool {
    (1..=MAX_DAY_SAMPLES).contains(&day)
}

/// Adds the last day of every lane alive at the end whose last day is complete (`day` samples)
/// to `counts` (the engines count the days that ended during the run).
pub fn add_last_days(counts: &mut [u64], outcomes: &[LaneOutcome], day: u32) {
    if counts.len() != DAY_TIR_BINS || !records(day) {
        return;
    }
    for o in outcomes.iter().filter(|o| o.diverged_at_min.is_none()) {
        if o.acc.day_n == day as f64 {
            counts[day_tir_bin(o.acc.day_in as u32, day)] += 1;
        }
    }
}

/// The distribution of a cohort's daily TIR: lane-days counted, and the percentiles (%).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DailyTir {
    pub lane_days: u64,
    pub p5_pct: f64,
    pub p50_pct: f64,
    pub p95_pct: f64,
    /// The histogram's non-empty bins as (bin, count), bin b standing for b / 10 % (so merged
    /// shards add them up).
    pub counts: Vec<(u16, u64)>,
}

impl DailyTir {
    /// From a histogram of [`DAY_TIR_BINS`] bins; None when it counts no lane-day.
    pub fn of(counts: &[u64]) -> Option<DailyTir> {
        let n: u64 = counts.iter().sum();
        if n == 0 {
            return None;
        }
        // the value of order statistic r (0-based) of the lane-days sorted
        let value = |r: u64| {
            let mut seen = 0;
            for (b, &c) in counts.iter().enumerate() {
                seen += c;
                if seen > r {
                    return b as f64 / 10.0;
                }
            }
            100.0
        };
        let pct = |q: f64| {
            let h = (n - 1) as f64 * q / 100.0;
            let lo = h.floor() as u64;
            let (a, b) = (value(lo), value((lo + 1).min(n - 1)));
            a + (h - lo as f64) * (b - a)
        };
        Some(DailyTir {
            lane_days: n,
            p5_pct: pct(5.0),
            p50_pct: pct(50.0),
            p95_pct: pct(95.0),
            counts: counts.iter().enumerate().filter(|(_, c)| **c > 0).map(|(b, &c)| (b as u16, c)).collect(),
        })
    }

    /// The full histogram back from `counts`.
    pub fn histogram(&self) -> Vec<u64> {
        let mut h = vec![0u64; DAY_TIR_BINS];
        for &(b, c) in &self.counts {
            if let Some(slot) = h.get_mut(b as usize) {
                *slot += c;
            }
        }
        h
    }
}
