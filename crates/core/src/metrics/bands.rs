//! Per-cohort distributions of glucose and insulin over time: fixed-size histograms (one per time
//! bin, glucose and insulin buckets side by side) that the backends update during the run, so
//! memory does not grow with lanes; and the percentile bands read off them.

use serde::Serialize;

/// Glucose buckets: 1 mg/dL wide over [0, 600), the last one [600, ∞).
pub const GLUCOSE_BUCKETS: usize = 601;
pub const GLUCOSE_BUCKET_MG_DL: f64 = 1.0;
/// Insulin buckets: [0, u_max] of the cohort in equal parts (the control law clamps u there).
pub const INSULIN_BUCKETS: usize = 400;
/// Buckets of one time bin: glucose first, then insulin.
pub const BAND_BUCKETS: usize = GLUCOSE_BUCKETS + INSULIN_BUCKETS;
/// At most this many time bins; longer trials put several samples in one bin.
pub const MAX_BAND_TIMES: usize = 2048;
/// The percentiles a band row reports.
pub const BAND_PERCENTILES: [f64; 5] = [5.0, 25.0, 50.0, 75.0, 95.0];

/// How samples map to time bins: sample k (at step k·sample_every) goes to bin k / band_every.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct BandGrid {
    /// Samples per lane.
    pub samples: usize,
    /// Samples per time bin.
    pub band_every: usize,
    /// Time bins.
    pub times: usize,
}

impl BandGrid {
    pub fn new(samples: usize) -> Self {
        let band_every = samples.div_ceil(MAX_BAND_TIMES).max(1);
        BandGrid { samples, band_every, times: samples.div_ceil(band_every) }
    }
}

/// One cohort's histograms: `counts[t * BAND_BUCKETS + b]`. Only samples of lanes alive at the
/// sample instant are counted.
#[derive(Clone, Debug, PartialEq)]
pub struct CohortBands {
    pub grid: BandGrid,
    pub counts: Vec<u32>,
    /// A count that would not fit in u32, or counts that do not add up, was met while combining
    /// parts: the run refuses such histograms ([`CohortBands::fits`] keeps it from happening).
    pub inconsistent: bool,
}

impl CohortBands {
    pub fn new(grid: BandGrid) -> Self {
        CohortBands { grid, counts: vec![0; grid.times * BAND_BUCKETS], inconsistent: false }
    }

    /// Whether `lanes` lanes fit the u32 counters: a bucket of a time bin counts at most one
    /// sample per lane and sample of the bin.
    pub fn fits(grid: BandGrid, lanes: usize) -> bool {
        (lanes as u64).saturating_mul(grid.band_every as u64) <= u64::from(u32::MAX)
    }

    /// The buckets of the time bin that sample index `k` falls in: glucose then insulin.
    #[inline]
    pub fn time_bin_mut(&mut self, k: usize) -> &mut [u32] {
        let base = (k / self.grid.band_every) * BAND_BUCKETS;
        &mut self.counts[base..base + BAND_BUCKETS]
    }

    /// Adds another part of the same cohort's histograms.
    pub fn add(&mut self, other: &CohortBands) {
        self.add_counts(&other.counts);
        self.inconsistent |= other.inconsistent || other.grid != self.grid;
    }

    /// Adds another part's counts, laid out as `counts` (an overflow marks the histograms
    /// `inconsistent` instead of wrapping).
    pub fn add_counts(&mut self, counts: &[u32]) {
        let mut overflow = false;
        for (a, b) in self.counts.iter_mut().zip(counts) {
            let (sum, o) = a.overflowing_add(*b);
            *a = sum;
            overflow |= o;
        }
        self.inconsistent |= overflow || counts.len() != self.counts.len();
    }

    pub fn glucose(&self, t: usize) -> &[u32] {
        &self.counts[t * BAND_BUCKETS..t * BAND_BUCKETS + GLUCOSE_BUCKETS]
    }

    pub fn insulin(&self, t: usize) -> &[u32] {
        &self.counts[t * BAND_BUCKETS + GLUCOSE_BUCKETS..(t + 1) * BAND_BUCKETS]
    }

    /// The percentile rows of every time bin; `insulin_bucket_u_per_h` is the cohort's insulin
    /// bucket width.
    pub fn rows(&self, sample_period_min: f64, insulin_bucket_u_per_h: f64) -> Vec<BandRow> {
        (0..self.grid.times)
            .map(|t| {
                let g = self.glucose(t);
                let n: u64 = g.iter().map(|&c| c as u64).sum();
                let pct = |h: &[u32], width: f64, saturate: bool| {
                    BAND_PERCENTILES.map(|q| hist_percentile(h, width, q, saturate).unwrap_or(f64::NAN))
                };
                BandRow {
                    t_min: (t * self.grid.band_every) as f64 * sample_period_min,
                    n,
                    glucose_mg_dl: pct(g, GLUCOSE_BUCKET_MG_DL, true),
                    insulin_u_per_h: pct(self.insulin(t), insulin_bucket_u_per_h, false),
                }
            })
            .filter(|r| r.n > 0)
            .collect()
    }
}

/// The percentile bands ([`BAND_PERCENTILES`]) of one time bin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BandRow {
    /// Start of the time bin, min.
    pub t_min: f64,
    /// Samples in the bin (lanes alive, times samples per bin).
    pub n: u64,
    pub glucose_mg_dl: [f64; 5],
    pub insulin_u_per_h: [f64; 5],
}

/// The position of order statistic `k` (0-based) of histogram `h` with buckets of `width`
/// starting at 0: inside its bucket, spread evenly by rank. With `saturate` the last bucket is
/// open-ended and reports its lower edge.
fn order_stat(h: &[u32], width: f64, k: u64, saturate: bool) -> f64 {
    let mut cum = 0u64;
    for (b, &c) in h.iter().enumerate() {
        let c = c as u64;
        if k < cum + c {
            if saturate && b + 1 == h.len() {
                return b as f64 * width;
            }
            return width * (b as f64 + ((k - cum) as f64 + 0.5) / c as f64);
        }
        cum += c;
    }
    h.len() as f64 * width
}

/// Percentile `q` (0–100) of the values binned in `h`, interpolating between order statistics as
/// `stats::percentile` does (type 7), each order statistic placed within its bucket: the result
/// is within one bucket width of the exact percentile of the values. None for an empty histogram.
pub fn hist_percentile(h: &[u32], width: f64, q: f64, saturate: bool) -> Option<f64> {
    let n: u64 = h.iter().map(|&c| c as u64).sum();
    if n == 0 {
        return None;
    }
    let r = (n - 1) as f64 * q / 100.0;
    let lo = r.floor() as u64;
    let hi = (lo + 1).min(n - 1);
    let a = order_stat(h, width, lo, saturate);
    let b = order_stat(h, width, hi, saturate);
    Some(a + (r - lo as f64) * (b - a))
}

/// The insulin bucket width (U/h) of a cohort with pump maximum `u_max_u_per_h`.
pub fn insulin_bucket_u_per_h(u_max_u_per_h: f64) -> f64 {
    u_max_u_per_h / INSULIN_BUCKETS as f64
}
