//! Runs a resolved trial end to end: pick the backend, sample every cohort's lanes on the host,
//! integrate them on the CPU or the GPU in the chosen precision, turn accumulators into lane
//! metrics and cohort statistics.

use crate::analysis::contraction::certify::CertificateCheck;
use crate::backend::gpu::{self, AdapterSummary, AutoChoice, Chunking, GpuStats};
use crate::driver::{Chunks, Driver, Ran, Sink};
use crate::error::{Error, Result};
use crate::metrics::LaneMetrics;
use crate::metrics::bands::CohortBands;
use crate::metrics::days::DailyTir;
use crate::metrics::stats::CohortStats;
use crate::shard::Shard;
use crate::sim::sampling::LaneSpec;
use crate::sim::{LaneOutcome, LaneTrace, Precision, Progress, Recording};
use crate::trial::{Cohort, Trial};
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

/// [`run_on`] with progress reports: the driver with the memory sink.
pub fn run_on_with_progress(
    trial: &Trial,
    engine: &Engine,
    opts: &RunOptions,
    progress: &Progress<'_>,
) -> Result<RunResult> {
    let driver = Driver::new(trial, engine, opts)?;
    let mut memory = Memory { cohorts: Vec::new(), open: None };
    let ran = driver.execute(Chunks::Whole, &mut memory, progress)?;
    Ok(RunResult::of(ran, memory.cohorts, opts))
}

impl RunResult {
    /// The result of a run `ran` whose sink kept `cohorts`.
    pub fn of(ran: Ran, cohorts: Vec<CohortResult>, opts: &RunOptions) -> RunResult {
        RunResult {
            cohorts,
            backend: ran.backend,
            precision: ran.precision,
            shard: opts.shard,
            recording: opts.recording,
            backend_note: None,
            adapter: ran.adapter,
            gpu: ran.gpu,
            threads: ran.threads,
            setup_time_s: 0.0,
            wall_time_s: ran.wall_time_s,
            sampling_time_s: ran.sampling_time_s,
            aggregation_time_s: ran.aggregation_time_s,
        }
    }
}

/// The sink that keeps everything: each cohort's chunks joined, its statistics at its end.
struct Memory {
    cohorts: Vec<CohortResult>,
    /// The cohort being received and its daily-TIR counts.
    open: Option<(CohortResult, Vec<u64>)>,
}

impl Sink for Memory {
    fn chunk(&mut self, _: &Cohort, chunk: CohortResult, days: Vec<u64>) -> Result<()> {
        match &mut self.open {
            None => self.open = Some((chunk, days)),
            Some((r, d)) => {
                r.specs.extend(chunk.specs);
                r.outcomes.extend(chunk.outcomes);
                r.metrics.extend(chunk.metrics);
                r.traces.extend(chunk.traces);
                r.final_states.extend(chunk.final_states);
                if let (Some(b), Some(more)) = (&mut r.bands, &chunk.bands) {
                    b.add(more);
                }
                for (a, b) in d.iter_mut().zip(days) {
                    *a += b;
                }
            }
        }
        Ok(())
    }

    fn cohort_done(&mut self, c: &Cohort, certificate: Option<CertificateCheck>) -> Result<()> {
        let (mut r, days) =
            self.open.take().ok_or_else(|| Error::Internal { what: format!("cohort {} ran no chunk", c.index) })?;
        r.stats = CohortStats::of(&r.metrics);
        r.stats.daily_tir = DailyTir::of(&days);
        r.certificate = certificate;
        self.cohorts.push(r);
        Ok(())
    }
}
