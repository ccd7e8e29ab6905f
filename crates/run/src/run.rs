//! Runs a resolved trial end to end: pick the backend, sample every cohort's lanes on the host,
//! integrate them on the CPU or the GPU in the chosen precision, turn accumulators into lane
//! metrics and cohort statistics.

use crate::analysis::contraction::certify::{self, CertificateCheck};
use crate::backend::cpu;
use crate::backend::gpu::{self, AdapterSummary, AutoChoice, Chunking, GpuStats};
use crate::error::{Error, Result};
use crate::metrics::LaneMetrics;
use crate::metrics::bands::CohortBands;
use crate::metrics::days::{DAY_TIR_BINS, DailyTir, add_last_days};
use crate::metrics::stats::CohortStats;
use crate::shard::Shard;
use crate::sim::kernel::day_samples;
use crate::sim::sampling::{self, LaneSpec};
use crate::sim::{CohortRun, LaneOutcome, LaneTrace, Precision, Progress, Recording};
use crate::trial::limits::{MAX_RUN_LANES, MAX_THREADS, MAX_TRACED_SAMPLES};
use crate::trial::{Cohort, Trial};
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// Where the lanes are integrated (`--backend`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// rayon over blocks of lanes on this machine's cores (the reference path).
    Cpu,
    /// The WGSL kernel on a GPU adapter, software adapters (lavapipe) included.
    Gpu,
    /// A hardware GPU when there is one that runs the precision, else the CPU.
    Auto,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
            Backend::Auto => "auto",
        }
    }
}

/// How to run.
#[derive(Clone, Copy, Debug)]
pub struct RunOptions {
    pub backend: Backend,
    pub precision: Precision,
    /// Worker threads for the CPU backend and the host-side sampling and aggregation; None =
    /// rayon's default (one per core, or RAYON_NUM_THREADS). A software GPU adapter has its own
    /// threads (lavapipe: LP_NUM_THREADS).
    pub threads: Option<usize>,
    /// Lane and step splitting on the GPU (default: from the adapter's limits and timing).
    pub chunking: Chunking,
    /// Histograms and traces [default: histograms on, no traces].
    pub recording: Recording,
    /// Check each cohort's recorded certificate against its gains before running [default: on;
    /// `bench` turns it off].
    pub check_certificates: bool,
    /// The slice of every cohort's lanes to run (`--shard`; `0/1` is the whole trial, recorded
    /// as a shard) [default: None, the whole trial].
    pub shard: Option<Shard>,
}

impl RunOptions {
    pub fn new(backend: Backend, precision: Precision) -> Self {
        RunOptions {
            backend,
            precision,
            threads: None,
            chunking: Chunking::default(),
            recording: Recording { bands: true, traces: 0 },
            check_certificates: true,
            shard: None,
        }
    }
}

/// One cohort's lanes and results, all in lane order: the lanes `first_lane..` of the cohort (all
/// of them, unless the run is a shard).
#[derive(Clone, Debug)]
pub struct CohortResult {
    /// The cohort index of the first lane (of `specs[0]`); 0 for a whole run.
    pub first_lane: usize,
    pub specs: Vec<LaneSpec>,
    pub outcomes: Vec<LaneOutcome>,
    /// None for a diverged lane.
    pub metrics: Vec<Option<LaneMetrics>>,
    pub stats: CohortStats,
    /// Glucose and insulin histograms over time, when recorded.
    pub bands: Option<CohortBands>,
    /// Traces of the first lanes, when asked for.
    pub traces: Vec<LaneTrace>,
    /// What a trace holds per sample (`engine::CohortRun::trace_names`).
    pub trace_names: Vec<String>,
    /// Every lane's final state, `state_names` per lane (`engine::CohortRun::final_states`).
    pub final_states: Vec<f64>,
    pub state_names: Vec<String>,
    /// Whether the cohort's recorded certificate holds for its gains (None: no certificate, or
    /// not checked).
    pub certificate: Option<CertificateCheck>,
}

impl CohortResult {
    /// Lane `lane`'s final state, in `state_names` order (`lane` counts from `first_lane`).
    pub fn final_state(&self, lane: usize) -> &[f64] {
        crate::sim::final_state(&self.final_states, &self.state_names, lane)
    }

    /// The final value of state `name` (`x1`, `h4`, …) of lane `lane` (counted from `first_lane`).
    pub fn final_value(&self, lane: usize, name: &str) -> Option<f64> {
        crate::sim::final_value(&self.final_states, &self.state_names, lane, name)
    }

    /// (cohort lane index, minute) of every diverged lane, in lane order.
    pub fn diverged_lanes(&self) -> Vec<(usize, f64)> {
        self.outcomes
            .iter()
            .enumerate()
            .filter_map(|(k, o)| o.diverged_at_min.map(|t| (self.first_lane + k, t)))
            .collect()
    }
}

/// A finished run.
#[derive(Clone, Debug)]
pub struct RunResult {
    pub cohorts: Vec<CohortResult>,
    /// The backend that ran (never `Auto`).
    pub backend: Backend,
    pub precision: Precision,
    /// The slice of the trial that ran, when it was a shard (`--shard`).
    pub shard: Option<Shard>,
    /// What was recorded besides the lanes' metrics.
    pub recording: Recording,
    /// Why `--backend auto` chose what it chose.
    pub backend_note: Option<String>,
    pub adapter: Option<AdapterSummary>,
    pub gpu: Option<GpuStats>,
    pub threads: usize,
    /// Opening the device and compiling the kernel (GPU), s.
    pub setup_time_s: f64,
    /// Sampling, integration and aggregation, s.
    pub wall_time_s: f64,
    /// Drawing the lanes' parameters, s.
    pub sampling_time_s: f64,
    /// The lanes' metrics and the cohort statistics, s.
    pub aggregation_time_s: f64,
}

/// An engine ready to run trials: the CPU, or an open GPU context (reusable across runs).
pub enum Engine {
    Cpu,
    Gpu(Box<gpu::Context>),
}

/// Opens the engine `backend` asks for. Returns it and, for `auto`, a sentence on the choice.
pub fn open(backend: Backend, precision: Precision) -> Result<(Engine, Option<String>)> {
    match backend {
        Backend::Cpu => Ok((Engine::Cpu, None)),
        Backend::Gpu => {
            let instance = gpu::adapter::instance();
            let (adapter, _) = gpu::adapter::choose_gpu(gpu::adapter::enumerate(&instance), precision)?;
            Ok((Engine::Gpu(Box::new(gpu::Context::new(&adapter, precision)?)), None))
        }
        Backend::Auto => {
            let instance = gpu::adapter::instance();
            match gpu::adapter::choose_auto(gpu::adapter::enumerate(&instance), precision) {
                AutoChoice::Gpu(adapter, s) => {
                    let ctx = gpu::Context::new(&adapter, precision)?;
                    Ok((Engine::Gpu(Box::new(ctx)), Some(format!("auto chose the GPU: {}", s.label()))))
                }
                AutoChoice::Cpu(why) => Ok((Engine::Cpu, Some(format!("auto chose the CPU: {why}")))),
            }
        }
    }
}

/// Runs the trial on the backend the options name.
pub fn run(trial: &Trial, opts: &RunOptions) -> Result<RunResult> {
    run_with_progress(trial, opts, &|_| {})
}

/// [`run`], telling `progress` of the lane-steps done as they finish.
pub fn run_with_progress(trial: &Trial, opts: &RunOptions, progress: &Progress<'_>) -> Result<RunResult> {
    let start = Instant::now();
    let (engine, note) = open(opts.backend, opts.precision)?;
    let setup = start.elapsed().as_secs_f64();
    let mut res = run_on_with_progress(trial, &engine, opts, progress)?;
    res.backend_note = note;
    res.setup_time_s = setup;
    Ok(res)
}

/// Runs the trial on an open engine: `opts.backend` is ignored, and on the GPU the precision is
/// the one the context was compiled for. The same trial and seed give the same lanes on any
/// thread count and either backend.
pub fn run_on(trial: &Trial, engine: &Engine, opts: &RunOptions) -> Result<RunResult> {
    run_on_with_progress(trial, engine, opts, &|_| {})
}

/// What a run sets up before it samples a lane: the options checked against the trial, the
/// worker pool, each cohort's certificate check, the slice and the precision that run.
pub(crate) struct Prepared {
    pub pool: rayon::ThreadPool,
    pub checks: Vec<Option<CertificateCheck>>,
    pub slice: Shard,
    pub precision: Precision,
}

/// Checks `opts` against `trial` (nothing is sampled or written before) and sets up the run.
pub(crate) fn prepare(trial: &Trial, engine: &Engine, opts: &RunOptions) -> Result<Prepared> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = opts.threads {
        if !(1..=MAX_THREADS).contains(&n) {
            return Err(Error::Usage {
                option: "--threads".into(),
                message: format!("expected 1 to {MAX_THREADS} threads, found {n}"),
            });
        }
        builder = builder.num_threads(n);
    }
    let slice = opts.shard.unwrap_or(Shard::WHOLE);
    let held: usize = slice.ranges(trial).iter().map(|r| r.len()).sum();
    if held > MAX_RUN_LANES {
        let at_least = trial.total_lanes().div_ceil(MAX_RUN_LANES);
        return Err(Error::Usage {
            option: "--shard".into(),
            message: format!(
                "this run would hold {held} lanes ({} in the trial, from the cohorts' lanes or --lanes); one run holds at most {MAX_RUN_LANES}: run the trial as shards, --shard I/N with N >= {}, and join them with `aptrial merge`",
                trial.total_lanes(),
                at_least.max(slice.count + 1)
            ),
        });
    }
    let traced = opts.recording.traces.min(trial.cohorts.iter().map(|c| c.lanes).max().unwrap_or(0));
    if traced.saturating_mul(trial.cohorts.len()).saturating_mul(trial.samples_per_lane) > MAX_TRACED_SAMPLES {
        return Err(Error::Usage {
            option: "--traces".into(),
            message: format!(
                "expected at most {MAX_TRACED_SAMPLES} traced samples in all ({} per lane, {} cohorts), found --traces {}",
                trial.samples_per_lane,
                trial.cohorts.len(),
                opts.recording.traces
            ),
        });
    }
    let pool =
        builder.build().map_err(|e| Error::Threads { threads: opts.threads.unwrap_or(0), message: e.to_string() })?;
    if opts.recording.bands {
        let grid = crate::sim::band_grid(trial);
        if let Some(c) = trial.cohorts.iter().find(|c| !CohortBands::fits(grid, c.lanes)) {
            return Err(Error::Usage {
                option: "--lanes".into(),
                message: format!(
                    "cohort {} ({} lanes) would overflow the plots' 32-bit histogram counters with {} samples per time bin; use fewer lanes, a shorter trial or --no-plots",
                    c.index, c.lanes, grid.band_every
                ),
            });
        }
    }
    let mut checks: Vec<Option<CertificateCheck>> = vec![None; trial.cohorts.len()];
    if opts.check_certificates {
        checks = pool.install(|| trial.cohorts.par_iter().map(certify::check).collect());
    }
    let precision = match engine {
        Engine::Cpu => opts.precision,
        Engine::Gpu(ctx) => ctx.precision,
    };
    Ok(Prepared { pool, checks, slice, precision })
}

/// Each lane's metrics from its accumulators (None for a diverged lane, or one with too few
/// samples), in parallel.
pub(crate) fn lane_metrics(trial: &Trial, c: &Cohort, outcomes: &[LaneOutcome]) -> Vec<Option<LaneMetrics>> {
    outcomes
        .par_iter()
        .map(|o| match o.diverged_at_min {
            Some(_) => None,
            None => LaneMetrics::from_acc(&o.acc, c.target_mg_dl, trial.sample_period_min),
        })
        .collect()
}

/// Integrates each (cohort, a run of its consecutive lanes) on the engine, in the pool of the
/// caller; the GPU's statistics when it ran.
pub(crate) fn integrate(
    trial: &Trial,
    engine: &Engine,
    precision: Precision,
    input: &[(&Cohort, &[LaneSpec])],
    opts: &RunOptions,
    progress: &Progress<'_>,
) -> Result<(Vec<CohortRun>, Option<GpuStats>)> {
    match engine {
        Engine::Cpu => {
            let o = input
                .iter()
                .map(|&(c, s)| match precision {
                    Precision::F64 => cpu::run_cohort::<f64>(trial, c, s, &opts.recording, progress),
                    Precision::F32 => cpu::run_cohort::<f32>(trial, c, s, &opts.recording, progress),
                })
                .collect::<Vec<_>>();
            Ok((o, None))
        }
        Engine::Gpu(ctx) => {
            let (o, st) = ctx.run(trial, input, &opts.chunking, &opts.recording, progress)?;
            Ok((o, Some(st)))
        }
    }
}

/// A cohort's daily-TIR histogram: the engine's (the days that ended during the run) and its
/// lanes' last days.
pub fn day_counts(trial: &Trial, mut counts: Vec<u64>, outcomes: &[LaneOutcome]) -> Vec<u64> {
    counts.resize(DAY_TIR_BINS, 0);
    add_last_days(&mut counts, outcomes, day_samples(trial.sample_period_min) as u32);
    counts
}

/// [`run_on`] with progress reports.
pub fn run_on_with_progress(
    trial: &Trial,
    engine: &Engine,
    opts: &RunOptions,
    progress: &Progress<'_>,
) -> Result<RunResult> {
    let Prepared { pool, checks, slice, precision } = prepare(trial, engine, opts)?;
    let start = Instant::now();
    let (cohorts, gpu_stats, sampling_time_s, aggregation_time_s) = pool.install(|| -> Result<_> {
        let t_sample = Instant::now();
        let ranges = slice.ranges(trial);
        let specs: Vec<Vec<LaneSpec>> =
            trial.cohorts.iter().zip(&ranges).map(|(c, r)| sampling::lanes(trial, c, r.clone())).collect();
        let sampling_s = t_sample.elapsed().as_secs_f64();
        let input: Vec<_> = trial.cohorts.iter().zip(&specs).map(|(c, s)| (c, s.as_slice())).collect();
        let (outcomes, gpu_stats) = integrate(trial, engine, precision, &input, opts, progress)?;
        let t_aggregate = Instant::now();
        let cohorts: Vec<CohortResult> = trial
            .cohorts
            .iter()
            .zip(specs)
            .zip(outcomes)
            .zip(checks)
            .zip(&ranges)
            .map(|((((c, specs), run), certificate), range)| {
                let metrics = lane_metrics(trial, c, &run.outcomes);
                let mut stats = CohortStats::of(&metrics);
                stats.daily_tir = DailyTir::of(&day_counts(trial, run.day_tir, &run.outcomes));
                CohortResult {
                    first_lane: range.start,
                    specs,
                    outcomes: run.outcomes,
                    metrics,
                    stats,
                    bands: run.bands,
                    traces: run.traces,
                    trace_names: run.trace_names,
                    final_states: run.final_states,
                    state_names: run.state_names,
                    certificate,
                }
            })
            .collect();
        if let Some(i) = cohorts.iter().position(|c| c.bands.as_ref().is_some_and(|b| b.inconsistent)) {
            return Err(Error::Internal { what: format!("cohort {i}'s histogram counts overflowed or do not add up") });
        }
        Ok((cohorts, gpu_stats, sampling_s, t_aggregate.elapsed().as_secs_f64()))
    })?;
    Ok(RunResult {
        cohorts,
        backend: match engine {
            Engine::Cpu => Backend::Cpu,
            Engine::Gpu(_) => Backend::Gpu,
        },
        precision,
        shard: opts.shard,
        recording: opts.recording,
        backend_note: None,
        adapter: match engine {
            Engine::Cpu => None,
            Engine::Gpu(ctx) => Some(ctx.adapter.clone()),
        },
        gpu: gpu_stats,
        threads: pool.current_num_threads(),
        setup_time_s: 0.0,
        wall_time_s: start.elapsed().as_secs_f64(),
        sampling_time_s,
        aggregation_time_s,
    })
}
