//! Clinical metrics of one lane (docs/MODEL.md, "Metrics"): from the kernel's fixed-size accumulators,
//! and directly from a stored trace (the independent reference the tests compare against).

pub mod bands;
pub mod columns;
pub mod days;
pub mod stats;

use crate::sim::kernel::{
    ABOVE_140_MG_DL, ABOVE_180_MG_DL, ABOVE_250_MG_DL, Acc, BELOW_50_MG_DL, BELOW_54_MG_DL, BELOW_70_MG_DL,
    EPISODE_KINDS, EPISODES, RISK_EXPONENT, RISK_FLOOR_MG_DL, RISK_OFFSET, RISK_SCALE, day_samples, episode_samples,
};
use serde::Serialize;

/// The per-lane metrics, in output order (lanes.csv columns and summary.json keys).
pub const METRIC_NAMES: [&str; METRICS] = [
    "tir_pct",
    "tbr70_pct",
    "tbr54_pct",
    "tbr50_pct",
    "tar180_pct",
    "tar250_pct",
    "mean_mg_dl",
    "sd_mg_dl",
    "cv_pct",
    "ea1c_pct",
    "gmi_pct",
    "lbgi",
    "hbgi",
    "min_mg_dl",
    "max_mg_dl",
    "titr_pct",
    "tbr54_69_pct",
    "tar181_250_pct",
    "gri",
    "gri_hypo",
    "gri_hyper",
    "j_index",
    "hypo54_episodes",
    "hypo70_episodes",
    "hyper250_episodes",
    "hyper180_episodes",
    "hypo54_episodes_per_day",
    "hypo70_episodes_per_day",
    "hyper250_episodes_per_day",
    "hyper180_episodes_per_day",
    "hypo54_episode_min",
    "hypo70_episode_min",
    "hyper250_episode_min",
    "hyper180_episode_min",
    "adrr",
];

/// Number of per-lane metrics.
pub const METRICS: usize = 35;

/// Index of a metric in `METRIC_NAMES`.
pub mod idx {
    pub const TIR: usize = 0;
    pub const TBR70: usize = 1;
    pub const TBR54: usize = 2;
    pub const TBR50: usize = 3;
    pub const TAR180: usize = 4;
    pub const TAR250: usize = 5;
    pub const MEAN: usize = 6;
    pub const SD: usize = 7;
    pub const CV: usize = 8;
    pub const EA1C: usize = 9;
    pub const GMI: usize = 10;
    pub const LBGI: usize = 11;
    pub const HBGI: usize = 12;
    pub const MIN: usize = 13;
    pub const MAX: usize = 14;
    /// Time in tight range 70-140 mg/dL (inclusive), %.
    pub const TITR: usize = 15;
    /// The consensus's level-1 bands: 54-69 (54 <= g < 70) and 181-250 (180 < g <= 250), %.
    pub const TBR54_69: usize = 16;
    pub const TAR181_250: usize = 17;
    pub const GRI: usize = 18;
    pub const GRI_HYPO: usize = 19;
    pub const GRI_HYPER: usize = 20;
    pub const J_INDEX: usize = 21;
    /// Episodes of each kind (`kernel::EPISODE_KINDS` order): counts, per day, total minutes.
    pub const EPISODES: usize = 22;
    pub const EPISODES_PER_DAY: usize = 26;
    pub const EPISODE_MIN: usize = 30;
    /// Kovatchev's average daily risk range: the mean over days of the day's largest low and high
    /// risk r(g).
    pub const ADRR: usize = 34;
}

/// The glycaemia risk index (Klonoff et al. 2023) from the percentages of time very low (< 54),
/// low (54-69), very high (> 250) and high (181-250): (GRI capped at 100, its hypoglycaemia
/// component VLow + 0.8 Low, its hyperglycaemia component VHigh + 0.5 High).
pub fn gri(vlow: f64, low: f64, vhigh: f64, high: f64) -> (f64, f64, f64) {
    let hypo = vlow + 0.8 * low;
    let hyper = vhigh + 0.5 * high;
    ((3.0 * hypo + 1.6 * hyper).min(100.0), hypo, hyper)
}

/// The GRI's zone (Klonoff et al. 2023, the quintiles of its validation set): A up to 20, B up
/// to 40, C up to 60, D up to 80, E above.
pub fn gri_zone(gri: f64) -> char {
    match gri {
        g if g <= 20.0 => 'A',
        g if g <= 40.0 => 'B',
        g if g <= 60.0 => 'C',
        g if g <= 80.0 => 'D',
        _ => 'E',
    }
}

/// The GRI zones, in order.
pub const GRI_ZONES: [char; 5] = ['A', 'B', 'C', 'D', 'E'];

/// Wojcicki's J-index, 0.001 (mean + SD)² with glucose in mg/dL.
pub fn j_index(mean_mg_dl: f64, sd_mg_dl: f64) -> f64 {
    0.001 * (mean_mg_dl + sd_mg_dl).powi(2)
}

/// eA1c (ADAG, Nathan 2008), %.
pub fn ea1c_pct(mean_mg_dl: f64) -> f64 {
    (mean_mg_dl + 46.7) / 28.7
}

/// Glucose management indicator (Bergenstal 2018), %.
pub fn gmi_pct(mean_mg_dl: f64) -> f64 {
    3.31 + 0.02392 * mean_mg_dl
}

/// Kovatchev's risk r(g) = 10 f(g)², signed by f: negative for the low side. Reference version
/// with the standard library's ln and powf (the kernel's `risk_f` uses its own vectorizable ones).
pub fn risk_signed(g: f64) -> f64 {
    let f = RISK_SCALE * (g.max(RISK_FLOOR_MG_DL).ln().powf(RISK_EXPONENT) - RISK_OFFSET);
    10.0 * f * f * f.signum()
}

/// Magni's control-variability grid zones.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
pub enum CvgaZone {
    A,
    LowerB,
    B,
    UpperB,
    LowerC,
    UpperC,
    LowerD,
    UpperD,
    E,
}

impl CvgaZone {
    pub const ALL: [CvgaZone; 9] = [
        CvgaZone::A,
        CvgaZone::LowerB,
        CvgaZone::B,
        CvgaZone::UpperB,
        CvgaZone::LowerC,
        CvgaZone::UpperC,
        CvgaZone::LowerD,
        CvgaZone::UpperD,
        CvgaZone::E,
    ];

    pub fn name(self) -> &'static str {
        match self {
            CvgaZone::A => "A",
            CvgaZone::LowerB => "LowerB",
            CvgaZone::B => "B",
            CvgaZone::UpperB => "UpperB",
            CvgaZone::LowerC => "LowerC",
            CvgaZone::UpperC => "UpperC",
            CvgaZone::LowerD => "LowerD",
            CvgaZone::UpperD => "UpperD",
            CvgaZone::E => "E",
        }
    }

    /// The zone `name` names ([`CvgaZone::name`]'s text).
    pub fn from_name(name: &str) -> Option<CvgaZone> {
        CvgaZone::ALL.into_iter().find(|z| z.name() == name)
    }

    /// Position in `ALL`.
    pub fn index(self) -> usize {
        CvgaZone::ALL.iter().position(|z| *z == self).unwrap_or(0)
    }

    /// The grid point of a lane: min glucose clamped to [50, 110] (the axis is drawn inverted),
    /// max glucose clamped to [110, 400].
    pub fn point(min_mg_dl: f64, max_mg_dl: f64) -> (f64, f64) {
        (min_mg_dl.clamp(50.0, 110.0), max_mg_dl.clamp(110.0, 400.0))
    }

    /// The zone of a lane with these extremes (of the clamped point).
    pub fn of(min_mg_dl: f64, max_mg_dl: f64) -> CvgaZone {
        let (lo, hi) = CvgaZone::point(min_mg_dl, max_mg_dl);
        // rows: max < 180, 180 <= max < 300, max >= 300; columns: min > 90, 70 < min <= 90, min <= 70
        let row = if hi < 180.0 {
            0
        } else if hi < 300.0 {
            1
        } else {
            2
        };
        let col = if lo > 90.0 {
            0
        } else if lo > 70.0 {
            1
        } else {
            2
        };
        use CvgaZone::*;
        [[A, LowerB, LowerC], [UpperB, B, LowerD], [UpperC, UpperD, E]][row][col]
    }
}

/// One lane's metrics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneMetrics {
    /// In `METRIC_NAMES` order.
    pub values: [f64; METRICS],
    pub zone: CvgaZone,
}

/// The metrics every lane's others follow from: the level-1 bands, the GRI and the J-index from the
/// percentages, the mean and the SD (`v`'s first 15 and its episode counts and minutes set);
/// episodes per day over `days`.
fn derive(v: &mut [f64; METRICS], days: f64) {
    v[idx::TBR54_69] = v[idx::TBR70] - v[idx::TBR54];
    v[idx::TAR181_250] = v[idx::TAR180] - v[idx::TAR250];
    (v[idx::GRI], v[idx::GRI_HYPO], v[idx::GRI_HYPER]) =
        gri(v[idx::TBR54], v[idx::TBR54_69], v[idx::TAR250], v[idx::TAR181_250]);
    v[idx::J_INDEX] = j_index(v[idx::MEAN], v[idx::SD]);
    for e in 0..EPISODES {
        v[idx::EPISODES_PER_DAY + e] = v[idx::EPISODES + e] / days;
    }
}

impl LaneMetrics {
    /// From the accumulators (`shift` is the offset the kernel subtracted before summing; one
    /// sample every `sample_min` minutes). None with fewer than 2 samples (the SD is undefined).
    pub fn from_acc(a: &Acc<f64>, shift: f64, sample_min: f64) -> Option<LaneMetrics> {
        let n = a.n;
        if n < 2.0 {
            return None;
        }
        let pct = |c: f64| 100.0 * c / n;
        let mean_dev = a.s1 / n;
        let var = ((a.s2 - a.s1 * mean_dev) / (n - 1.0)).max(0.0);
        let mean = shift + mean_dev;
        let sd = var.sqrt();
        let mut v = [0.0; METRICS];
        v[idx::TIR] = pct(n - a.below70 - a.above180);
        v[idx::TITR] = pct(n - a.below70 - a.above140);
        v[idx::TBR70] = pct(a.below70);
        v[idx::TBR54] = pct(a.below54);
        v[idx::TBR50] = pct(a.below50);
        v[idx::TAR180] = pct(a.above180);
        v[idx::TAR250] = pct(a.above250);
        v[idx::MEAN] = mean;
        v[idx::SD] = sd;
        v[idx::CV] = 100.0 * sd / mean;
        v[idx::EA1C] = ea1c_pct(mean);
        v[idx::GMI] = gmi_pct(mean);
        v[idx::LBGI] = a.risk_lo / n;
        v[idx::HBGI] = a.risk_hi / n;
        v[idx::MIN] = a.min;
        v[idx::MAX] = a.max;
        let k = episode_samples(sample_min);
        for (e, ep) in a.ep.iter().enumerate() {
            v[idx::EPISODES + e] = ep.count;
            v[idx::EPISODE_MIN + e] = ep.samples(k) * sample_min;
        }
        // the completed days' and the last one's (it has a sample: n ≥ 2)
        v[idx::ADRR] = (a.adrr_sum + (a.day_lr + a.day_hr)) / (a.days + 1.0);
        derive(&mut v, n * sample_min / MIN_PER_DAY);
        Some(LaneMetrics { values: v, zone: CvgaZone::of(a.min, a.max) })
    }

    /// Directly from a glucose trace sampled every `sample_min` minutes, two-pass, with the
    /// standard library's functions; the episodes from the trace's runs ([`episodes_of_runs`]).
    pub fn from_trace(g: &[f64], sample_min: f64) -> Option<LaneMetrics> {
        let n = g.len() as f64;
        if g.len() < 2 {
            return None;
        }
        let frac = |p: &dyn Fn(f64) -> bool| 100.0 * g.iter().filter(|&&x| p(x)).count() as f64 / n;
        let mean = g.iter().sum::<f64>() / n;
        let sd = (g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let lo = g.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = g.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mut v = [0.0; METRICS];
        v[idx::TIR] = frac(&|x| (BELOW_70_MG_DL..=ABOVE_180_MG_DL).contains(&x));
        v[idx::TITR] = frac(&|x| (BELOW_70_MG_DL..=ABOVE_140_MG_DL).contains(&x));
        v[idx::TBR70] = frac(&|x| x < BELOW_70_MG_DL);
        v[idx::TBR54] = frac(&|x| x < BELOW_54_MG_DL);
        v[idx::TBR50] = frac(&|x| x < BELOW_50_MG_DL);
        v[idx::TAR180] = frac(&|x| x > ABOVE_180_MG_DL);
        v[idx::TAR250] = frac(&|x| x > ABOVE_250_MG_DL);
        v[idx::MEAN] = mean;
        v[idx::SD] = sd;
        v[idx::CV] = 100.0 * sd / mean;
        v[idx::EA1C] = ea1c_pct(mean);
        v[idx::GMI] = gmi_pct(mean);
        v[idx::LBGI] = g.iter().map(|&x| (-risk_signed(x)).max(0.0)).sum::<f64>() / n;
        v[idx::HBGI] = g.iter().map(|&x| risk_signed(x).max(0.0)).sum::<f64>() / n;
        v[idx::MIN] = lo;
        v[idx::MAX] = hi;
        let k = episode_samples(sample_min) as usize;
        for (e, &(_, threshold, below)) in EPISODE_KINDS.iter().enumerate() {
            let hits: Vec<bool> = g.iter().map(|&x| if below { x < threshold } else { x > threshold }).collect();
            let (count, samples) = episodes_of_runs(&hits, k);
            v[idx::EPISODES + e] = count as f64;
            v[idx::EPISODE_MIN + e] = samples as f64 * sample_min;
        }
        // ADRR: days of day_samples samples from the first; each day's largest rl and rh
        let day = day_samples(sample_min) as usize;
        let ranges: Vec<f64> = g
            .chunks(day)
            .map(|d| {
                let lr = d.iter().map(|&x| (-risk_signed(x)).max(0.0)).fold(0.0, f64::max);
                let hr = d.iter().map(|&x| risk_signed(x).max(0.0)).fold(0.0, f64::max);
                lr + hr
            })
            .collect();
        v[idx::ADRR] = ranges.iter().sum::<f64>() / ranges.len() as f64;
        derive(&mut v, n * sample_min / MIN_PER_DAY);
        Some(LaneMetrics { values: v, zone: CvgaZone::of(lo, hi) })
    }

    /// The lane's GRI zone.
    pub fn gri_zone(&self) -> char {
        gri_zone(self.values[idx::GRI])
    }
}

/// Minutes in a day (the per-day episode rates, the ADRR's days).
pub const MIN_PER_DAY: f64 = crate::trial::limits::DAY_MIN;

/// The consensus episodes of a series of samples beyond a threshold (`hits`) with `k` consecutive
/// samples to start or end one, from the series' runs (not sample by sample, as the kernel's
/// `episode_step`): (episodes, samples from each one's first sample beyond to its last).
pub fn episodes_of_runs(hits: &[bool], k: usize) -> (usize, usize) {
    let mut runs: Vec<(bool, usize)> = Vec::new();
    for &h in hits {
        match runs.last_mut() {
            Some((v, n)) if *v == h => *n += 1,
            _ => runs.push((h, 1)),
        }
    }
    let (mut count, mut samples, mut inside, mut returned) = (0, 0, false, 0);
    for (hit, len) in runs {
        match (inside, hit) {
            (false, true) if len >= k => {
                count += 1;
                samples += len;
                inside = true;
                returned = 0;
            }
            (true, true) => {
                samples += returned + len;
                returned = 0;
            }
            (true, false) if len >= k => inside = false,
            (true, false) => returned = len,
            _ => {}
        }
    }
    (count, samples)
}
