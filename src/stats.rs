//! Cohort statistics: each metric's distribution over the cohort's non-diverged lanes, the CVGA
//! zone counts and the diverged count.

use crate::metrics::{CvgaZone, LaneMetrics, METRIC_NAMES};
use serde::{Serialize, Serializer};

/// The distribution of one metric over lanes. Percentiles interpolate linearly between order
/// statistics (Hyndman–Fan type 7, numpy's default). `sd` (n − 1) is None for one lane.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Summary {
    pub mean: f64,
    pub sd: Option<f64>,
    pub min: f64,
    pub p5: f64,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

/// Percentile `q` in [0, 100] of sorted values (type 7).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q / 100.0;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

impl Summary {
    /// None for no values.
    pub fn of(values: &mut [f64]) -> Option<Summary> {
        if values.is_empty() {
            return None;
        }
        values.sort_by(f64::total_cmp);
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sd = (values.len() > 1)
            .then(|| (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
        Some(Summary {
            mean,
            sd,
            min: values[0],
            p5: percentile(values, 5.0),
            p50: percentile(values, 50.0),
            p95: percentile(values, 95.0),
            max: values[values.len() - 1],
        })
    }
}

/// One cohort's statistics.
#[derive(Clone, Debug, Serialize)]
pub struct CohortStats {
    pub lanes: usize,
    pub diverged: usize,
    /// Lanes with metrics (not diverged).
    pub evaluated: usize,
    /// One summary per metric, `METRIC_NAMES` order; None when every lane diverged.
    #[serde(serialize_with = "as_map")]
    pub metrics: Vec<(String, Option<Summary>)>,
    /// Lanes per CVGA zone, `CvgaZone::ALL` order.
    #[serde(serialize_with = "as_map")]
    pub cvga: Vec<(String, usize)>,
}

impl CohortStats {
    /// From each lane's metrics (None for a diverged lane).
    pub fn of(lanes: &[Option<LaneMetrics>]) -> CohortStats {
        let ok: Vec<&LaneMetrics> = lanes.iter().flatten().collect();
        let metrics = METRIC_NAMES
            .iter()
            .enumerate()
            .map(|(j, name)| {
                let mut col: Vec<f64> = ok.iter().map(|m| m.values[j]).collect();
                (name.to_string(), Summary::of(&mut col))
            })
            .collect();
        let mut counts = [0usize; 9];
        for m in &ok {
            counts[m.zone.index()] += 1;
        }
        CohortStats {
            lanes: lanes.len(),
            diverged: lanes.len() - ok.len(),
            evaluated: ok.len(),
            metrics,
            cvga: CvgaZone::ALL.iter().map(|z| (z.name().to_string(), counts[z.index()])).collect(),
        }
    }

    pub fn metric(&self, name: &str) -> Option<&Summary> {
        self.metrics.iter().find(|(n, _)| n == name).and_then(|(_, s)| s.as_ref())
    }
}

/// Serializes (name, value) pairs as a JSON object in their order.
fn as_map<S: Serializer, V: Serialize>(pairs: &[(String, V)], s: S) -> Result<S::Ok, S::Error> {
    s.collect_map(pairs.iter().map(|(k, v)| (k, v)))
}
