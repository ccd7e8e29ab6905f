//! summary.json's one schema: [`Summary`] is written by `aptrial run` and read back by
//! `aptrial report` (the plots, the page) as the same typed struct, so a renamed field is a
//! compile error on both sides, and a file that does not match it is rejected by name.

use crate::analysis::contraction::certify::CertificateCheck;
use crate::backend::gpu::{AdapterSummary, GpuStats};
use crate::error::{Error, Result, num};
use crate::metrics::METRIC_NAMES;
use crate::metrics::stats::CohortStats;
use crate::run::{Backend, RunResult};
use crate::sim::Precision;
use crate::trial::Trial;
use crate::trial::limits::{DAY_MIN, MAX_CARBS_G, MAX_COHORTS, MAX_DT_MIN, MAX_MEALS, MAX_PLAN_MEALS, MAX_STEPS};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The document of summary.json.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Summary {
    pub aptrial_version: String,
    /// The backend that ran (cpu or gpu), and why, when `auto` chose it.
    pub backend: Backend,
    pub backend_note: Option<String>,
    pub precision: Precision,
    /// The GPU adapter, when the GPU ran.
    pub adapter: Option<AdapterSummary>,
    pub gpu: Option<GpuStats>,
    pub threads: usize,
    pub setup_time_s: f64,
    pub wall_time_s: f64,
    /// [`Trial::hash`] of the resolved trial: shards of one trial have the same (absent in
    /// summaries written before shards existed).
    #[serde(default)]
    pub trial_hash: String,
    /// The slice this run was, when it was a shard (`--shard`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardRecord>,
    /// How many shards `aptrial merge` merged into this result; its times are their sums.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub merged_shards: Option<usize>,
    /// The lane files written (lanes.csv, lanes.parquet or both; none with `--lanes-format none`).
    #[serde(default = "lanes_csv_only")]
    pub lane_files: Vec<String>,
    /// The resolved trial.
    pub trial: Trial,
    pub cohorts: Vec<CohortSummary>,
}

/// What a run wrote before it could write anything else (and what an in-memory run writes).
fn lanes_csv_only() -> Vec<String> {
    vec![crate::report::output::LANES_CSV.to_string()]
}

/// What a shard's summary records for `aptrial merge`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardRecord {
    pub index: usize,
    pub count: usize,
    /// Per cohort, the lanes [start, end) the shard ran.
    pub lanes: Vec<[usize; 2]>,
    /// Whether it recorded the histograms (histograms.bin) and how many lanes of each cohort
    /// were traced (`--traces`): every shard of a merge must have recorded the same.
    pub bands: bool,
    pub traces: usize,
}

/// One cohort's results.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CohortSummary {
    pub index: usize,
    pub label: String,
    pub subject: Option<u32>,
    #[serde(flatten)]
    pub stats: CohortStats,
    /// (lane, minute) of every diverged lane.
    pub diverged_lanes: Vec<(usize, f64)>,
    /// Whether the recorded certificate holds for the cohort's gains (absent without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certificate_check: Option<CertificateCheck>,
    /// The trial's published numbers next to the cohort means, when it has a `[reference]`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub reference: Vec<Comparison>,
}

impl CohortSummary {
    /// Cohort `c`'s summary from its statistics.
    pub fn new(
        trial: &Trial,
        c: &crate::trial::Cohort,
        stats: CohortStats,
        diverged_lanes: Vec<(usize, f64)>,
        certificate_check: Option<CertificateCheck>,
    ) -> CohortSummary {
        CohortSummary {
            index: c.index,
            label: c.label.clone(),
            subject: c.subject(),
            reference: comparisons(trial, c.index, &stats),
            stats,
            diverged_lanes,
            certificate_check,
        }
    }
}

/// A published cohort mean beside aptrial's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    pub metric: String,
    pub paper: f64,
    pub aptrial: Option<f64>,
    pub difference: Option<f64>,
}

fn comparisons(trial: &Trial, index: usize, stats: &CohortStats) -> Vec<Comparison> {
    let Some(r) = &trial.reference else { return Vec::new() };
    METRIC_NAMES
        .iter()
        .zip(&stats.metrics)
        .filter_map(|(&metric, (_, summary))| {
            let paper = r.value(index, metric)?;
            let aptrial = summary.map(|s| s.mean);
            Some(Comparison { metric: metric.to_string(), paper, aptrial, difference: aptrial.map(|a| a - paper) })
        })
        .collect()
}

/// The largest LBGI or HBGI a glucose in (0, 10 000] mg/dL can give (about 740).
const MAX_RISK: f64 = 1000.0;

impl Summary {
    /// The summary of a finished run of `trial`.
    pub fn of(trial: &Trial, res: &RunResult) -> Summary {
        let cohorts = trial
            .cohorts
            .iter()
            .zip(&res.cohorts)
            .map(|(c, r)| CohortSummary::new(trial, c, r.stats.clone(), r.diverged_lanes(), r.certificate.clone()))
            .collect();
        Summary::with_cohorts(trial, res, cohorts)
    }

    /// The summary of a run of `trial` with `res`'s provenance and times and the cohorts'
    /// summaries `cohorts` (a streamed run's come from its columns, not from `res`).
    pub fn with_cohorts(trial: &Trial, res: &RunResult, cohorts: Vec<CohortSummary>) -> Summary {
        Summary {
            aptrial_version: env!("CARGO_PKG_VERSION").to_string(),
            backend: res.backend,
            backend_note: res.backend_note.clone(),
            precision: res.precision,
            adapter: res.adapter.clone(),
            gpu: res.gpu.clone(),
            threads: res.threads,
            setup_time_s: res.setup_time_s,
            wall_time_s: res.wall_time_s,
            trial_hash: trial.hash(),
            shard: res.shard.map(|sh| ShardRecord {
                index: sh.index,
                count: sh.count,
                lanes: sh.ranges(trial).iter().map(|r| [r.start, r.end]).collect(),
                bands: res.recording.bands,
                traces: res.recording.traces,
            }),
            merged_shards: None,
            lane_files: lanes_csv_only(),
            trial: trial.clone(),
            cohorts,
        }
    }

    /// The document as pretty JSON.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| Error::Write { path: PathBuf::from("summary.json"), source: std::io::Error::other(e) })
    }

    /// Reads `path` (a results folder's summary.json) and checks what the figures draw.
    pub fn read(path: &Path) -> Result<Summary> {
        let s: Summary = crate::report::plots::read_json(path)?;
        s.check().map_err(|message| Error::Results { path: path.to_path_buf(), message })?;
        Ok(s)
    }

    /// The values the plots draw are finite and in range: an edited or damaged file is rejected,
    /// never drawn with an infinite axis.
    fn check(&self) -> std::result::Result<(), String> {
        let t = &self.trial;
        within("trial.duration_min", t.duration_min, f64::MIN_POSITIVE, (MAX_STEPS as f64) * MAX_DT_MIN)?;
        if t.meals.len() > MAX_MEALS {
            return Err(format!("trial.meals: expected at most {MAX_MEALS} meals, found {}", t.meals.len()));
        }
        for (i, m) in t.meals.iter().enumerate() {
            within(&format!("trial.meals[{i}].time_min"), m.time_min, 0.0, t.duration_min)?;
            within(&format!("trial.meals[{i}].carbs_g"), m.carbs_g, 0.0, MAX_CARBS_G)?;
        }
        if t.meal_plan.len() > MAX_PLAN_MEALS {
            return Err(format!(
                "trial.meal_plan: expected at most {MAX_PLAN_MEALS} meals, found {}",
                t.meal_plan.len()
            ));
        }
        for (i, m) in t.meal_plan.iter().enumerate() {
            within(&format!("trial.meal_plan[{i}].time_min"), m.time_min, 0.0, DAY_MIN)?;
            within(&format!("trial.meal_plan[{i}].max_shift_min"), m.max_shift_min, 0.0, DAY_MIN)?;
            within(&format!("trial.meal_plan[{i}].carbs_g"), m.carbs_g, 0.0, MAX_CARBS_G)?;
        }
        if self.cohorts.len() > MAX_COHORTS || self.cohorts.len() != t.cohorts.len() {
            return Err(format!(
                "cohorts: expected one per trial cohort ({}), at most {MAX_COHORTS}, found {}",
                t.cohorts.len(),
                self.cohorts.len()
            ));
        }
        for (i, c) in self.cohorts.iter().enumerate() {
            for name in ["lbgi", "hbgi"] {
                let Some(s) = c.stats.metric(name) else { continue };
                for (what, v) in
                    [("mean", s.mean), ("min", s.min), ("p5", s.p5), ("p50", s.p50), ("p95", s.p95), ("max", s.max)]
                {
                    within(&format!("cohorts[{i}].metrics.{name}.{what}"), v, 0.0, MAX_RISK)?;
                }
            }
        }
        Ok(())
    }
}

/// `v` if it is finite and in [lo, hi]; else a message naming `field`.
pub fn within(field: &str, v: f64, lo: f64, hi: f64) -> std::result::Result<f64, String> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{field}: expected a finite number in [{}, {}], found {}", num(lo), num(hi), num(v)))
    }
}
