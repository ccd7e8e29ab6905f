//! The one run driver: every cohort's slice of lanes sampled, integrated on the engine and
//! summarized per lane, a chunk at a time, each chunk handed to a [`Sink`] in lane order. The
//! in-memory run (`run::run_on`) and the streamed one (`stream::run_into`) are this driver
//! with their sinks; the same trial gives the same chunks' values whatever the sink.

use crate::analysis::contraction::certify::{self, CertificateCheck};
use crate::backend::cpu;
use crate::backend::gpu::{AdapterSummary, GpuStats};
use crate::error::{Error, Result};
use crate::metrics::LaneMetrics;
use crate::metrics::bands::CohortBands;
use crate::metrics::days::{DAY_TIR_BINS, add_last_days};
use crate::run::{Backend, CohortResult, Engine, RunOptions};
use crate::shard::Shard;
use crate::sim::kernel::day_samples;
use crate::sim::{CohortRun, LaneOutcome, Precision, Progress, sampling};
use crate::trial::limits::{MAX_RUN_LANES, MAX_THREADS, MAX_TRACED_SAMPLES};
use crate::trial::{Cohort, Trial};
use rayon::prelude::*;
use std::ops::Range;
use std::sync::Arc;
use std::time::Instant;

/// How a run's lanes are cut into chunks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Chunks {
    /// Every cohort's slice at once, in one call of the engine (a run held in memory).
    Whole,
    /// At most this many lanes of one cohort at a time (a run written as it goes).
    Lanes(usize),
}

/// What a run hands its results to, in order: each chunk of cohort 0's lanes, then
/// [`Sink::cohort_done`] for it, then cohort 1's, and so on.
pub trait Sink: Send {
    /// A chunk of cohort `c`'s lanes: their specs, outcomes, metrics, the chunk's histograms and
    /// traces (its `stats` empty), and its daily-TIR counts (`DAY_TIR_BINS`).
    fn chunk(&mut self, c: &Cohort, chunk: CohortResult, days: Vec<u64>) -> Result<()>;
    /// Cohort `c` had its last chunk; `certificate` is its check, when made.
    fn cohort_done(&mut self, c: &Cohort, certificate: Option<CertificateCheck>) -> Result<()>;
    /// Seconds the sink spent writing, which is not the run's time.
    fn writing_s(&self) -> f64 {
        0.0
    }
}

/// What a run was, besides what its sink kept.
#[derive(Clone, Debug)]
pub struct Ran {
    /// The backend that ran (never `Auto`).
    pub backend: Backend,
    pub precision: Precision,
    pub adapter: Option<AdapterSummary>,
    pub gpu: Option<GpuStats>,
    pub threads: usize,
    /// Sampling, integration and per-lane metrics, without the sink's writing, s.
    pub wall_time_s: f64,
    /// Drawing the lanes' parameters, s.
    pub sampling_time_s: f64,
    /// The lanes' metrics and the sink's statistics, s.
    pub aggregation_time_s: f64,
}

/// A run checked and set up, before it samples a lane: the options against the trial, the
/// worker pool, each cohort's certificate check, the slice and the precision that runs.
pub struct Driver<'a> {
    trial: &'a Trial,
    engine: &'a Engine,
    opts: &'a RunOptions,
    pool: Arc<rayon::ThreadPool>,
    checks: Vec<Option<CertificateCheck>>,
    slice: Shard,
    precision: Precision,
}

impl<'a> Driver<'a> {
    /// Checks `opts` against `trial` (nothing is sampled or written before) and sets up the run.
    pub fn new(trial: &'a Trial, engine: &'a Engine, opts: &'a RunOptions) -> Result<Self> {
        let slice = opts.shard.unwrap_or(Shard::WHOLE);
        check_sizes(trial, opts, slice)?;
        let pool = pool(opts.threads)?;
        let mut checks: Vec<Option<CertificateCheck>> = vec![None; trial.cohorts.len()];
        if opts.check_certificates {
            checks = pool.install(|| trial.cohorts.par_iter().map(certify::check).collect());
        }
        let precision = match engine {
            Engine::Cpu => opts.precision,
            Engine::Gpu(ctx) => ctx.precision,
        };
        Ok(Driver { trial, engine, opts, pool: Arc::new(pool), checks, slice, precision })
    }

    /// The run's worker pool (a sink may encode on it).
    pub fn pool(&self) -> &Arc<rayon::ThreadPool> {
        &self.pool
    }

    /// The precision that runs (on the GPU, the context's).
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Runs every cohort's slice in `chunks`, handing each chunk to `sink`.
    pub fn execute(self, chunks: Chunks, sink: &mut dyn Sink, progress: &Progress<'_>) -> Result<Ran> {
        let start = Instant::now();
        let mut t = Timers::default();
        let ranges = self.slice.ranges(self.trial);
        match chunks {
            Chunks::Whole => {
                let input: Vec<(&Cohort, Range<usize>)> = self.trial.cohorts.iter().zip(ranges).collect();
                let done = self.pool.install(|| self.chunk(&input, progress, &mut t))?;
                for ((c, _), (r, days)) in input.iter().zip(done) {
                    self.hand(sink, c, r, days, &mut t)?;
                    self.done(sink, c, &mut t)?;
                }
            }
            Chunks::Lanes(n) => {
                for (c, range) in self.trial.cohorts.iter().zip(ranges) {
                    // a cohort with no lanes in the slice still runs once: its empty histograms
                    let mut at = range.start;
                    loop {
                        let end = (at + n.max(1)).min(range.end);
                        let mut done = self.pool.install(|| self.chunk(&[(c, at..end)], progress, &mut t))?;
                        let (r, days) = done
                            .pop()
                            .ok_or_else(|| Error::Internal { what: "the engine returned no cohort".into() })?;
                        self.hand(sink, c, r, days, &mut t)?;
                        if end >= range.end {
                            break;
                        }
                        at = end;
                    }
                    self.done(sink, c, &mut t)?;
                }
            }
        }
        Ok(self.ran(start, &t, sink))
    }

    /// The lanes `input` names sampled, integrated and summarized per lane, with their days'
    /// counts, in the pool.
    fn chunk(
        &self,
        input: &[(&Cohort, Range<usize>)],
        progress: &Progress<'_>,
        t: &mut Timers,
    ) -> Result<Vec<(CohortResult, Vec<u64>)>> {
        let trial = self.trial;
        let t0 = Instant::now();
        let specs: Vec<Vec<_>> = input.iter().map(|(c, r)| sampling::lanes(trial, c, r.clone())).collect();
        t.sampling += t0.elapsed().as_secs_f64();
        let lanes: Vec<_> = input.iter().zip(&specs).map(|((c, _), s)| (*c, s.as_slice())).collect();
        let runs = self.integrate(&lanes, progress, t)?;
        let t0 = Instant::now();
        let out = input
            .iter()
            .zip(specs)
            .zip(runs)
            .map(|(((c, range), specs), mut run)| {
                let days = day_counts(trial, std::mem::take(&mut run.day_tir), &run.outcomes);
                let metrics = lane_metrics(trial, c, &run.outcomes);
                let r = CohortResult {
                    first_lane: range.start,
                    specs,
                    outcomes: run.outcomes,
                    metrics,
                    stats: crate::metrics::stats::CohortStats::of(&[]),
                    bands: run.bands,
                    traces: run.traces,
                    trace_names: run.trace_names,
                    final_states: run.final_states,
                    state_names: run.state_names,
                    certificate: None,
                };
                (r, days)
            })
            .collect();
        t.aggregation += t0.elapsed().as_secs_f64();
        Ok(out)
    }

    /// Integrates each (cohort, a run of its consecutive lanes) on the engine; the GPU's counts
    /// are added to the run's.
    fn integrate(
        &self,
        input: &[(&Cohort, &[crate::sim::sampling::LaneSpec])],
        progress: &Progress<'_>,
        t: &mut Timers,
    ) -> Result<Vec<CohortRun>> {
        let (trial, rec) = (self.trial, &self.opts.recording);
        match self.engine {
            Engine::Cpu => Ok(input
                .iter()
                .map(|&(c, s)| match self.precision {
                    Precision::F64 => cpu::run_cohort::<f64>(trial, c, s, rec, progress),
                    Precision::F32 => cpu::run_cohort::<f32>(trial, c, s, rec, progress),
                })
                .collect()),
            Engine::Gpu(ctx) => {
                let (o, st) = ctx.run(trial, input, &self.opts.chunking, rec, progress)?;
                t.gpu.get_or_insert_with(GpuStats::default).add(&st);
                Ok(o)
            }
        }
    }

    fn hand(&self, sink: &mut dyn Sink, c: &Cohort, r: CohortResult, days: Vec<u64>, t: &mut Timers) -> Result<()> {
        if r.bands.as_ref().is_some_and(|b| b.inconsistent) {
            return Err(Error::Internal {
                what: format!("cohort {}'s histogram counts overflowed or do not add up", c.index),
            });
        }
        let t0 = Instant::now();
        let r = self.pool.install(|| sink.chunk(c, r, days));
        t.aggregation += t0.elapsed().as_secs_f64();
        r
    }

    fn done(&self, sink: &mut dyn Sink, c: &Cohort, t: &mut Timers) -> Result<()> {
        let t0 = Instant::now();
        let check = self.checks.get(c.index).cloned().flatten();
        let r = self.pool.install(|| sink.cohort_done(c, check));
        t.aggregation += t0.elapsed().as_secs_f64();
        r
    }

    fn ran(&self, start: Instant, t: &Timers, sink: &dyn Sink) -> Ran {
        let (backend, adapter) = match self.engine {
            Engine::Cpu => (Backend::Cpu, None),
            Engine::Gpu(ctx) => (Backend::Gpu, Some(ctx.adapter.clone())),
        };
        let writing = sink.writing_s();
        Ran {
            backend,
            precision: self.precision,
            adapter,
            gpu: t.gpu.clone(),
            threads: self.pool.current_num_threads(),
            wall_time_s: start.elapsed().as_secs_f64() - writing,
            sampling_time_s: t.sampling,
            aggregation_time_s: (t.aggregation - writing).max(0.0),
        }
    }
}

/// Where a run's time goes, and the GPU's counts.
#[derive(Default)]
struct Timers {
    sampling: f64,
    aggregation: f64,
    gpu: Option<GpuStats>,
}

/// The run's worker pool: `threads` of them (None: rayon's default).
fn pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        if !(1..=MAX_THREADS).contains(&n) {
            return Err(Error::Usage {
                option: "--threads".into(),
                message: format!("expected 1 to {MAX_THREADS} threads, found {n}"),
            });
        }
        builder = builder.num_threads(n);
    }
    builder.build().map_err(|e| Error::Threads { threads: threads.unwrap_or(0), message: e.to_string() })
}

/// The lanes one run holds, the traced samples and the histograms' counters, within bounds.
fn check_sizes(trial: &Trial, opts: &RunOptions, slice: Shard) -> Result<()> {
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
    Ok(())
}

/// Each lane's metrics from its accumulators (None for a diverged lane, or one with too few
/// samples), in parallel.
fn lane_metrics(trial: &Trial, c: &Cohort, outcomes: &[LaneOutcome]) -> Vec<Option<LaneMetrics>> {
    outcomes
        .par_iter()
        .map(|o| match o.diverged_at_min {
            Some(_) => None,
            None => LaneMetrics::from_acc(&o.acc, c.target_mg_dl, trial.sample_period_min),
        })
        .collect()
}

/// A chunk's daily-TIR histogram: the engine's (the days that ended during the run) and its
/// lanes' last days.
pub fn day_counts(trial: &Trial, mut counts: Vec<u64>, outcomes: &[LaneOutcome]) -> Vec<u64> {
    counts.resize(DAY_TIR_BINS, 0);
    add_last_days(&mut counts, outcomes, day_samples(trial.sample_period_min) as u32);
    counts
}
