//! Runs a resolved trial end to end: sample every cohort's lanes, integrate them on the chosen
//! backend and precision, turn accumulators into lane metrics and cohort statistics.

use crate::engine::{LaneOutcome, Precision, cpu};
use crate::error::{Error, Result};
use crate::metrics::LaneMetrics;
use crate::sampling::{self, LaneSpec};
use crate::stats::CohortStats;
use crate::trial::Trial;
use std::time::Instant;

/// Where the lanes are integrated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// rayon over blocks of lanes on this machine's cores (the reference path).
    Cpu,
}

/// How to run.
#[derive(Clone, Copy, Debug)]
pub struct RunOptions {
    pub backend: Backend,
    pub precision: Precision,
    /// Worker threads; None = rayon's default (one per core, or RAYON_NUM_THREADS).
    pub threads: Option<usize>,
}

/// One cohort's lanes and results, all in lane order.
#[derive(Clone, Debug)]
pub struct CohortResult {
    pub specs: Vec<LaneSpec>,
    pub outcomes: Vec<LaneOutcome>,
    /// None for a diverged lane.
    pub metrics: Vec<Option<LaneMetrics>>,
    pub stats: CohortStats,
}

/// A finished run.
#[derive(Clone, Debug)]
pub struct RunResult {
    pub cohorts: Vec<CohortResult>,
    pub threads: usize,
    pub wall_time_s: f64,
}

/// Runs the trial. The same trial and seed give the same lanes on any thread count.
pub fn run(trial: &Trial, opts: &RunOptions) -> Result<RunResult> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = opts.threads {
        if n == 0 {
            return Err(Error::Usage { option: "--threads".into(), message: "expected at least 1 thread".into() });
        }
        builder = builder.num_threads(n);
    }
    let pool = builder
        .build()
        .map_err(|e| Error::Threads { threads: opts.threads.unwrap_or(0), message: e.to_string() })?;
    let start = Instant::now();
    let cohorts = pool.install(|| {
        trial
            .cohorts
            .iter()
            .map(|c| {
                let specs = sampling::cohort(trial, c);
                let outcomes = match (opts.backend, opts.precision) {
                    (Backend::Cpu, Precision::F64) => cpu::run_cohort::<f64>(trial, c, &specs),
                    (Backend::Cpu, Precision::F32) => cpu::run_cohort::<f32>(trial, c, &specs),
                };
                let metrics: Vec<Option<LaneMetrics>> = outcomes
                    .iter()
                    .map(|o| match o.diverged_at_min {
                        Some(_) => None,
                        None => LaneMetrics::from_acc(&o.acc, c.target_mg_dl),
                    })
                    .collect();
                let stats = CohortStats::of(&metrics);
                CohortResult { specs, outcomes, metrics, stats }
            })
            .collect()
    });
    Ok(RunResult { cohorts, threads: pool.current_num_threads(), wall_time_s: start.elapsed().as_secs_f64() })
}
