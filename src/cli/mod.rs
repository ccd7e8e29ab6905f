//! The command line: each subcommand's options (clap) and what it does, on the library's API;
//! `main.rs` parses, calls [`run`] and maps its error to the exit code (2 bad input, 1 run-time
//! failure).

mod analysis;
mod info;
mod progress;
mod results;

use crate::Error;
use crate::backend::gpu::Chunking;
use crate::error::Result;
use crate::report::output::LanesFormat;
use crate::run::Backend;
use crate::shard::Shard;
use crate::sim::Precision;
use crate::trial::{Overrides, limits};
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "aptrial", version, about = "In-silico trials of artificial pancreas controllers")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// `aptrial run`'s arguments.
#[derive(clap::Args)]
pub struct RunArgs {
    /// The trial file (TOML; see trials/README.md).
    trial: PathBuf,
    #[command(flatten)]
    engine: EngineArgs,
    /// Output folder [default: results/<trial name>/].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Lanes per cohort, overriding every cohort's `lanes`.
    #[arg(long)]
    lanes: Option<usize>,
    /// Random seed, overriding the file's `seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// Don't record the glucose and insulin histograms or draw the plots.
    #[arg(long)]
    no_plots: bool,
    /// Write traces.csv with every sample of the first N lanes of each cohort [default: the
    /// trial's `traced_lanes`, else 0].
    #[arg(long, value_name = "N")]
    traces: Option<usize>,
    /// Also write report.html (as `aptrial report` does).
    #[arg(long, conflicts_with_all = ["no_plots", "shard"])]
    report: bool,
    /// Print summary.json to stdout instead of the tables.
    #[arg(long)]
    json: bool,
    /// No progress bar and no notes on stderr.
    #[arg(long, short)]
    quiet: bool,
    /// Lanes of a cohort sampled, integrated and written at a time (memory grows with this, not
    /// with the lane count; results never depend on it).
    #[arg(long, value_name = "N", default_value_t = crate::stream::CHUNK_LANES)]
    chunk_lanes: usize,
    /// The lane files: lanes.csv, lanes.parquet (typed columns, zstd: for pandas, polars, DuckDB,
    /// R's arrow), both or none; auto writes lanes.csv for trials of up to 100 000 lanes (all
    /// cohorts) and lanes.parquet above.
    #[arg(long, value_enum, value_name = "FORMAT", default_value = "auto")]
    lanes_format: LanesFormat,
    /// Run only slice I of N of every cohort's lanes (I from 0), for `aptrial merge`: the
    /// folder gets the histograms' counts (histograms.bin) instead of the plots, which the merge
    /// draws [default: results/<trial name>/shard-I-of-N/].
    #[arg(long, value_name = "I/N", value_parser = Shard::parse)]
    shard: Option<Shard>,
    #[command(flatten)]
    gpu: GpuArgs,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run a trial: print the per-cohort tables; write summary.json, lanes.csv or lanes.parquet
    /// (--lanes-format), bands.csv and the plots (and traces.csv, report.html when asked).
    Run(RunArgs),
    /// Merge the shards of one trial (`run --shard I/N`, every I once) into OUT: the same
    /// summary.json statistics, lane files, bands.csv, traces.csv and plots as the unsharded run.
    Merge {
        /// The merged result's folder.
        out: PathBuf,
        /// The shard folders, in any order.
        #[arg(required = true, value_name = "SHARD_DIR")]
        shards: Vec<PathBuf>,
        /// Also write report.html.
        #[arg(long)]
        report: bool,
        /// Print summary.json to stdout instead of the tables.
        #[arg(long)]
        json: bool,
    },
    /// Write DIR/report.html from the results `aptrial run` wrote into DIR: one self-contained
    /// page with the settings, the tables beside the paper's numbers, the plots and the provenance.
    Report { dir: PathBuf },
    /// Certify each cohort's gains over a glucose range: the paper's inequalities, the matrix
    /// measures, the best diagonal weights and constant metric, the cascade's rate; writes
    /// certificate.json.
    Certify {
        trial: PathBuf,
        /// Glucose range LO,HI in mg/dL.
        #[arg(long, value_parser = parse_range, default_value = "40,400")]
        glucose_range: (f64, f64),
        /// Output folder [default: results/<trial name>/].
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Design certified observer and controller gains, pick among them by simulating a tuning
    /// cohort, and write the trial with the winners and their certificates.
    Design {
        trial: PathBuf,
        /// The designed trial file to write.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, value_parser = parse_range, default_value = "40,400")]
        glucose_range: (f64, f64),
        /// Lanes of the tuning cohort per candidate (1 to 100000).
        #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..=limits::MAX_TUNING_LANES as u64))]
        tuning_lanes: u64,
        /// The lowest certified controller rate (1/min) a candidate may have [default: 50 % of
        /// the largest certifiable].
        #[arg(long)]
        min_controller_rate: Option<f64>,
    },
    /// Optimize each cohort's controller gains by CMA-ES over a tuning cohort (each generation
    /// one batch, every kept candidate certified), validate them on the trial's own cohort and a
    /// held-out one, and write the trial with the tuned gains and their certificates; tune.json
    /// and tune.svg go to --report-dir.
    Tune(TuneArgs),
    /// Fit Kanderian's IVP model to each cohort's patient (any model) on a simulated two-day
    /// identification experiment by Levenberg-Marquardt, report the fit and the parameters'
    /// identifiability, and write the trial with the identified parameters as each cohort's
    /// `params` (the controller's nominal model).
    Identify {
        trial: PathBuf,
        /// The trial file to write.
        #[arg(long)]
        out: PathBuf,
        /// Only this cohort [default: every cohort whose plant is not ivp].
        #[arg(long)]
        cohort: Option<usize>,
        /// Identify this lane's patient [default: the cohort's median patient].
        #[arg(long)]
        lane: Option<usize>,
        /// Days of the experiment (1 or 2).
        #[arg(long, default_value_t = 2)]
        days: usize,
        /// Print the fits as JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Report several trials together: run each entry of STUDY.toml that has no result of its
    /// resolved trial yet (results reused otherwise), then write study.json, the paper's tables
    /// (CSV), the comparisons (paired across lanes), the figures and study.html into --out.
    Study {
        /// The study file (TOML; see trials/README.md).
        study: PathBuf,
        /// Output folder [default: results/<study name>/]; the entries' runs go to its runs/.
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        engine: EngineArgs,
        /// Lanes per cohort, overriding every trial entry's cohorts' `lanes` (a results entry is
        /// as it was run); the trials' hashes change with it, so their results are run again.
        #[arg(long)]
        lanes: Option<usize>,
        /// Random seed, overriding every trial entry's `seed` (all of them get this one).
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Resolve and check a trial file and print the resolved trial (JSON).
    Validate { trial: PathBuf },
    /// List the built-in subjects with their parameters.
    Subjects,
    /// List the GPU adapters wgpu finds, with the limits that matter to aptrial.
    Adapters {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Measure lane-steps/s and patient-days/s of each available backend and precision.
    Bench {
        /// Only this backend [default: cpu, and gpu when an adapter exists].
        #[arg(long, value_enum)]
        backend: Option<Backend>,
        /// Only this precision [default: both].
        #[arg(long, value_enum)]
        precision: Option<Precision>,
        /// Lanes per cohort.
        #[arg(long, default_value_t = 100_000)]
        lanes: usize,
        /// The trial to run [default: the built-in scenario 2C, three cohorts].
        #[arg(long)]
        trial: Option<PathBuf>,
        /// Runs per configuration (1 to 100); the fastest is reported.
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=limits::MAX_BENCH_REPEAT as u64))]
        repeat: u64,
        /// Worker threads for the CPU backend [default: one per core].
        #[arg(long)]
        threads: Option<usize>,
        /// Measure without the glucose and insulin histograms (as `run --no-plots`).
        #[arg(long)]
        no_plots: bool,
        #[command(flatten)]
        gpu: GpuArgs,
    },
}

/// `aptrial tune`'s arguments.
#[derive(clap::Args)]
pub struct TuneArgs {
    trial: PathBuf,
    /// The tuned trial file to write.
    #[arg(long)]
    out: PathBuf,
    /// Where tune.json and tune.svg go [default: results/<trial name>/].
    #[arg(long)]
    report_dir: Option<PathBuf>,
    /// Candidates per generation (2 to 4096).
    #[arg(long, default_value_t = 64)]
    population: usize,
    /// Generations (1 to 1000).
    #[arg(long, default_value_t = 30)]
    generations: usize,
    /// Patients of the tuning cohort; every candidate runs on all of them.
    #[arg(long, default_value_t = 100)]
    tuning_lanes: usize,
    /// Patients of the held-out validation cohort (1 to 100000).
    #[arg(long, default_value_t = 1000)]
    holdout_lanes: usize,
    /// Search each controller gain k_i within k0_i ± BOUND |k0_i| (k0: the trial's gains).
    #[arg(long, default_value_t = 1.0)]
    bound: f64,
    /// Constraint: no tuning lane below this glucose (mg/dL).
    #[arg(long, default_value_t = crate::design::MIN_GLUCOSE_MG_DL)]
    min_glucose: f64,
    /// Constraint: the tuning cohort's mean time below 70 mg/dL under this (%).
    #[arg(long, default_value_t = crate::design::MAX_TBR70_PCT)]
    max_tbr70: f64,
    /// The glucose range LO,HI (mg/dL) the certificate holds over.
    #[arg(long, value_parser = parse_range, default_value = "40,400")]
    glucose_range: (f64, f64),
    #[command(flatten)]
    engine: EngineArgs,
    /// Analysis only: keep candidates whether or not a metric certifies them, to see what the
    /// certificate costs; writes tune.json, tune.svg and tune.png, never the trial file.
    #[arg(long)]
    uncertified: bool,
    /// Print only the result.
    #[arg(long, short)]
    quiet: bool,
    #[command(flatten)]
    gpu: GpuArgs,
}

/// Which engine runs the trials, in which precision, on how many threads (run, study, tune).
#[derive(clap::Args)]
pub struct EngineArgs {
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    #[arg(long, value_enum, default_value = "f64")]
    pub precision: Precision,
    /// Worker threads of the CPU backend and of the host's sampling and statistics [default: one
    /// per core].
    #[arg(long)]
    pub threads: Option<usize>,
}

impl EngineArgs {
    /// The run options these give, the rest at their defaults.
    pub fn options(&self) -> crate::run::RunOptions {
        crate::run::RunOptions { threads: self.threads, ..crate::run::RunOptions::new(self.backend, self.precision) }
    }
}

/// How the GPU backend splits work (defaults come from the adapter's limits and timing).
#[derive(clap::Args)]
#[command(next_help_heading = "GPU")]
pub struct GpuArgs {
    /// Aim for kernel dispatches of about this many ms [default: 100 on hardware, 4000 software].
    #[arg(long)]
    gpu_dispatch_ms: Option<f64>,
    /// At most this many lanes per chunk of GPU buffers.
    #[arg(long)]
    gpu_max_lanes_per_chunk: Option<usize>,
    /// At most this many steps per dispatch.
    #[arg(long)]
    gpu_max_steps_per_dispatch: Option<usize>,
    /// At most this many steps per unrolled body of the kernel (5, 4, 3, 2 or 1; the longest
    /// that divides the sample period is used).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=i64::from(limits::MAX_BODY_STEPS)))]
    gpu_max_body_steps: Option<u32>,
    /// Who counts the histograms' samples after each dispatch: the bin pass with atomic counters
    /// in workgroup memory (shared), with a row of counters per invocation (private), or the
    /// host from the samples read back (host) [default: shared on a GPU, host on a software
    /// adapter].
    #[arg(long, value_enum)]
    gpu_binning: Option<crate::backend::gpu::binning::Binning>,
}

impl GpuArgs {
    pub fn chunking(&self) -> Result<Chunking> {
        if let Some(ms) = self.gpu_dispatch_ms
            && !(ms.is_finite() && ms > 0.0 && ms <= limits::MAX_DISPATCH_MS)
        {
            return Err(Error::Usage {
                option: "--gpu-dispatch-ms".into(),
                message: format!(
                    "expected a number of ms in (0, {}], found {}",
                    limits::MAX_DISPATCH_MS,
                    crate::error::num(ms)
                ),
            });
        }
        for (name, v) in [
            ("--gpu-max-lanes-per-chunk", self.gpu_max_lanes_per_chunk),
            ("--gpu-max-steps-per-dispatch", self.gpu_max_steps_per_dispatch),
            ("--gpu-max-body-steps", self.gpu_max_body_steps.map(|v| v as usize)),
        ] {
            if v == Some(0) {
                return Err(Error::Usage { option: name.into(), message: "expected at least 1".into() });
            }
        }
        Ok(Chunking {
            max_lanes_per_chunk: self.gpu_max_lanes_per_chunk,
            max_steps_per_dispatch: self.gpu_max_steps_per_dispatch,
            target_dispatch_ms: self.gpu_dispatch_ms,
            max_body_steps: self.gpu_max_body_steps,
            binning: self.gpu_binning,
            bin_lanes: None,
        })
    }
}

/// "LO,HI" in mg/dL with 0 < LO < HI.
pub fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("expected LO,HI in mg/dL, found `{s}`"))?;
    let lo: f64 = a.trim().parse().map_err(|_| format!("`{a}` is not a number"))?;
    let hi: f64 = b.trim().parse().map_err(|_| format!("`{b}` is not a number"))?;
    let max = crate::parts::units::GLUCOSE_MAX_MG_DL;
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi && hi <= max) {
        return Err(format!(
            "expected 0 < LO < HI <= {max}, found {},{}",
            crate::error::num(lo),
            crate::error::num(hi)
        ));
    }
    Ok((lo, hi))
}

/// One function per command.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run(args) => results::cmd_run(args),
        Command::Report { dir } => results::cmd_report(dir),
        Command::Merge { out, shards, report, json } => results::cmd_merge(out, shards, report, json),
        Command::Certify { trial, glucose_range, out } => analysis::cmd_certify(trial, glucose_range, out),
        Command::Design { trial, out, glucose_range, tuning_lanes, min_controller_rate } => {
            analysis::cmd_design(trial, out, glucose_range, tuning_lanes, min_controller_rate)
        }
        Command::Tune(args) => analysis::cmd_tune(args),
        Command::Identify { trial, out, cohort, lane, days, json } => {
            analysis::cmd_identify(trial, out, cohort, lane, days, json)
        }
        Command::Study { study, out, engine, lanes, seed } => {
            info::cmd_study(study, out, &engine, &Overrides { lanes, seed })
        }
        Command::Validate { trial } => info::cmd_validate(trial),
        Command::Subjects => info::cmd_subjects(),
        Command::Adapters { json } => info::adapters(json),
        Command::Bench { backend, precision, lanes, trial, repeat, threads, no_plots, gpu } => {
            info::cmd_bench(&crate::bench::BenchOptions {
                backend,
                precision,
                lanes,
                trial: trial.as_deref(),
                repeat: repeat as usize,
                threads,
                bands: !no_plots,
                chunking: gpu.chunking()?,
            })
        }
    }
}

/// `v` as pretty JSON.
fn json<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string_pretty(v).map_err(|e| Error::Internal { what: format!("writing JSON: {e}") })
}

/// An internal check: `Error::Internal` with `what()` when `ok` is false.
fn ensure(ok: bool, what: impl FnOnce() -> String) -> Result<()> {
    if ok { Ok(()) } else { Err(Error::Internal { what: what() }) }
}
