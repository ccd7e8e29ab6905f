//! The `aptrial` command line: run, merge, report, validate, subjects, adapters, bench. `anyhow` lives only here; the exit code
//! comes from the library's typed error (2 bad input, 1 run-time failure).

use aptrial::Error;
use aptrial::backend::gpu::Chunking;
use aptrial::report::output::LanesFormat;
use aptrial::report::plots::{self, PlotData};
use aptrial::report::{html, output, terminal as report};
use aptrial::run::{Backend, RunOptions};
use aptrial::shard::Shard;
use aptrial::sim::{Precision, Recording};
use aptrial::trial::subjects;
use aptrial::trial::{Overrides, Trial, limits};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "aptrial", version, about = "In-silico trials of artificial pancreas controllers")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// `aptrial run`'s arguments.
#[derive(clap::Args)]
struct RunArgs {
    /// The trial file (TOML; see trials/README.md).
    trial: PathBuf,
    #[arg(long, value_enum, default_value = "cpu")]
    backend: Backend,
    #[arg(long, value_enum, default_value = "f64")]
    precision: Precision,
    /// Output folder [default: results/<trial name>/].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Lanes per cohort, overriding every cohort's `lanes`.
    #[arg(long)]
    lanes: Option<usize>,
    /// Random seed, overriding the file's `seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// Worker threads [default: one per core] (lanes.parquet's writer runs beside them, on a
    /// thread of its own).
    #[arg(long)]
    threads: Option<usize>,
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
    #[arg(long, value_name = "N", default_value_t = aptrial::stream::CHUNK_LANES)]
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
enum Command {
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
        #[arg(long, value_enum, default_value = "cpu")]
        backend: Backend,
        #[arg(long, value_enum, default_value = "f64")]
        precision: Precision,
        /// Worker threads [default: one per core].
        #[arg(long)]
        threads: Option<usize>,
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
struct TuneArgs {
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
    #[arg(long, default_value_t = aptrial::design::MIN_GLUCOSE_MG_DL)]
    min_glucose: f64,
    /// Constraint: the tuning cohort's mean time below 70 mg/dL under this (%).
    #[arg(long, default_value_t = aptrial::design::MAX_TBR70_PCT)]
    max_tbr70: f64,
    /// The glucose range LO,HI (mg/dL) the certificate holds over.
    #[arg(long, value_parser = parse_range, default_value = "40,400")]
    glucose_range: (f64, f64),
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    backend: Backend,
    #[arg(long, value_enum, default_value_t = Precision::F64)]
    precision: Precision,
    /// Worker threads for the CPU backend [default: one per core].
    #[arg(long)]
    threads: Option<usize>,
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

/// How the GPU backend splits work (defaults come from the adapter's limits and timing).
#[derive(clap::Args)]
#[command(next_help_heading = "GPU")]
struct GpuArgs {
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
    gpu_binning: Option<aptrial::backend::gpu::binning::Binning>,
}

impl GpuArgs {
    fn chunking(&self) -> anyhow::Result<Chunking> {
        if let Some(ms) = self.gpu_dispatch_ms
            && !(ms.is_finite() && ms > 0.0 && ms <= limits::MAX_DISPATCH_MS)
        {
            return Err(Error::Usage {
                option: "--gpu-dispatch-ms".into(),
                message: format!(
                    "expected a number of ms in (0, {}], found {}",
                    limits::MAX_DISPATCH_MS,
                    aptrial::error::num(ms)
                ),
            }
            .into());
        }
        for (name, v) in [
            ("--gpu-max-lanes-per-chunk", self.gpu_max_lanes_per_chunk),
            ("--gpu-max-steps-per-dispatch", self.gpu_max_steps_per_dispatch),
            ("--gpu-max-body-steps", self.gpu_max_body_steps.map(|v| v as usize)),
        ] {
            if v == Some(0) {
                return Err(Error::Usage { option: name.into(), message: "expected at least 1".into() }.into());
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

/// DIR/certificate.json (`aptrial certify`), when there is one.
fn certificate_in(dir: &std::path::Path) -> anyhow::Result<Option<serde_json::Value>> {
    let path = dir.join("certificate.json");
    Ok(if path.exists() { Some(plots::read_json(&path)?) } else { None })
}

/// "LO,HI" in mg/dL with 0 < LO < HI.
fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("expected LO,HI in mg/dL, found `{s}`"))?;
    let lo: f64 = a.trim().parse().map_err(|_| format!("`{a}` is not a number"))?;
    let hi: f64 = b.trim().parse().map_err(|_| format!("`{b}` is not a number"))?;
    let max = aptrial::model::GLUCOSE_MAX_MG_DL;
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi && hi <= max) {
        return Err(format!(
            "expected 0 < LO < HI <= {max}, found {},{}",
            aptrial::error::num(lo),
            aptrial::error::num(hi)
        ));
    }
    Ok((lo, hi))
}

mod progress {
    //! The progress bar of `aptrial run`: on stderr when it is a terminal, shown once a run has
    //! taken a second, lane-steps done and per second, and the ETA.
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    use std::io::IsTerminal;
    use std::sync::atomic::{AtomicBool, Ordering};

    pub struct Bar {
        bar: Option<ProgressBar>,
        shown: AtomicBool,
    }

    impl Bar {
        pub fn new(total: u64, quiet: bool) -> Bar {
            let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
                let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::hidden());
                if let Ok(style) = ProgressStyle::with_template(
                    "{bar:40} {percent:>3}%  {human_pos}/{human_len} lane-steps  {rate}  ETA {eta}",
                ) {
                    b.set_style(style.with_key("rate", |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.3e} lane-steps/s", s.per_sec());
                    }));
                }
                b
            });
            Bar { bar, shown: AtomicBool::new(false) }
        }

        /// `n` more lane-steps done (from any thread).
        pub fn inc(&self, n: u64) {
            let Some(b) = &self.bar else { return };
            b.inc(n);
            if b.elapsed().as_secs_f64() > 1.0 && !self.shown.swap(true, Ordering::Relaxed) {
                b.set_draw_target(ProgressDrawTarget::stderr());
            }
        }

        pub fn finish(&self) {
            if let Some(b) = &self.bar {
                b.finish_and_clear();
            }
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    private_runtime_dir();
    aptrial::interrupt::install();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", message(&e));
            let code = e.downcast_ref::<Error>().map_or(1, Error::exit_code);
            ExitCode::from(code as u8)
        }
    }
}

/// Mesa's Vulkan and GL drivers warn on every start, twice, when XDG_RUNTIME_DIR is unset: give
/// them a private one (`$TMPDIR/aptrial-runtime-UID`, mode 0700) when it is.
fn private_runtime_dir() {
    #[cfg(unix)]
    {
        use std::os::unix::fs::{DirBuilderExt, MetadataExt};
        if std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|v| !v.is_empty()) {
            return;
        }
        let Ok(uid) = std::fs::metadata("/proc/self").map(|m| m.uid()) else { return };
        let dir = std::env::temp_dir().join(format!("aptrial-runtime-{uid}"));
        let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
        let ours = std::fs::metadata(&dir).is_ok_and(|m| m.is_dir() && m.uid() == uid && m.mode() & 0o077 == 0);
        if ours {
            // SAFETY: called first thing in main, before any other thread exists.
            unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
        }
    }
}

/// The error and its causes, each cause once: a library error that already prints its source
/// (`can't write X: <os error>`) is not followed by the same text again.
fn message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out
}

/// One function per command.
fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(args) => cmd_run(args),
        Command::Report { dir } => cmd_report(dir),
        Command::Merge { out, shards, report, json } => cmd_merge(out, shards, report, json),
        Command::Certify { trial, glucose_range, out } => cmd_certify(trial, glucose_range, out),
        Command::Design { trial, out, glucose_range, tuning_lanes, min_controller_rate } => {
            cmd_design(trial, out, glucose_range, tuning_lanes, min_controller_rate)
        }
        Command::Tune(args) => cmd_tune(args),
        Command::Identify { trial, out, cohort, lane, days, json } => {
            cmd_identify(trial, out, cohort, lane, days, json)
        }
        Command::Study { study, out, backend, precision, threads, lanes, seed } => {
            cmd_study(study, out, backend, precision, threads, &Overrides { lanes, seed })
        }
        Command::Validate { trial } => cmd_validate(trial),
        Command::Subjects => cmd_subjects(),
        Command::Adapters { json } => adapters(json),
        Command::Bench { backend, precision, lanes, trial, repeat, threads, no_plots, gpu } => {
            cmd_bench(&aptrial::bench::BenchOptions {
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

/// `aptrial run`.
fn cmd_run(args: RunArgs) -> anyhow::Result<()> {
    let RunArgs {
        trial,
        backend,
        precision,
        out,
        lanes,
        seed,
        threads,
        no_plots,
        traces,
        report,
        json,
        quiet,
        chunk_lanes,
        lanes_format,
        shard,
        gpu,
    } = args;
    let t = Trial::load(&trial, &Overrides { lanes, seed }).map_err(Error::from)?;
    for w in &t.warnings {
        eprintln!("warning: {w}");
    }
    let chunking = gpu.chunking()?;
    let recording = Recording { bands: !no_plots, traces: traces.unwrap_or(t.traced_lanes) };
    let opts = RunOptions { threads, chunking, recording, shard, ..RunOptions::new(backend, precision) };
    let dir = out.unwrap_or_else(|| {
        let base = PathBuf::from("results").join(&t.name);
        match shard {
            Some(sh) => base.join(format!("shard-{}-of-{}", sh.index, sh.count)),
            None => base,
        }
    });
    // an output path that can't be a folder fails before the simulation, not after it
    if dir.exists() && !dir.is_dir() {
        return Err(Error::NotAFolder { path: dir }.into());
    }
    if !(1..=limits::MAX_RUN_LANES).contains(&chunk_lanes) {
        return Err(Error::Usage {
            option: "--chunk-lanes".into(),
            message: format!("expected 1 to {} lanes, found {chunk_lanes}", limits::MAX_RUN_LANES),
        }
        .into());
    }
    if shard.is_some() && lanes_format == LanesFormat::None {
        return Err(Error::Usage {
            option: "--lanes-format".into(),
            message: "a shard needs its lane file: `aptrial merge` computes the statistics from every lane's metrics"
                .into(),
        }
        .into());
    }
    let lanes: usize = shard.unwrap_or(Shard::WHOLE).ranges(&t).iter().map(|r| r.len()).sum();
    let setup = std::time::Instant::now();
    let (engine, note) = aptrial::run::open(opts.backend, opts.precision)?;
    let setup_time_s = setup.elapsed().as_secs_f64();
    let created = !dir.exists();
    let bar = progress::Bar::new((lanes * t.steps) as u64, quiet);
    let res = aptrial::stream::run_into(&t, &engine, &opts, &dir, chunk_lanes, lanes_format, &|n| bar.inc(n));
    bar.finish();
    let (mut res, staged) = match res {
        Ok(r) => r,
        Err(e) => {
            // a folder this run created and left empty goes too
            if created {
                let _ = std::fs::remove_dir(&dir);
            }
            return Err(e.into());
        }
    };
    res.summary.backend_note = note;
    res.summary.setup_time_s = setup_time_s;
    if let Some(note) = &res.summary.backend_note
        && !quiet
    {
        eprintln!("{note}");
    }
    let mut files = res.files()?;
    // a shard records the histograms (histograms.bin) but leaves the plots to `aptrial merge`
    if !no_plots && shard.is_none() {
        add_figures(&mut files, &res.plot_data(), &res.summary, &dir, report)?;
    }
    let names = written(&files, &staged);
    let json_text = res.summary.to_json()?;
    let tables = report::tables_of(&res.summary);
    output::write_run_files_staged(&dir, files, staged)?;
    if json {
        println!("{json_text}");
    } else {
        print!("{tables}");
        println!("\nwrote {} into {}", names.join(", "), dir.display());
    }

    Ok(())
}

/// The names of a result set's files for the "wrote …" line: the first of `files` (summary.json),
/// the staged lane files, the rest.
fn written(
    files: &[(String, output::FileWriter<'_>)],
    staged: &[(String, aptrial::report::files::Temporary)],
) -> Vec<String> {
    let mut names: Vec<String> = files.iter().map(|(n, _)| n.clone()).collect();
    for (k, (n, _)) in staged.iter().enumerate() {
        names.insert((1 + k).min(names.len()), n.clone());
    }
    names
}

/// Adds the plots drawn from `data` to `files`, and report.html (the page of `doc`, with DIR's
/// certificate.json when there is one) when asked.
fn add_figures(
    files: &mut Vec<(String, output::FileWriter<'_>)>,
    data: &PlotData,
    doc: &aptrial::report::summary::Summary,
    dir: &std::path::Path,
    report: bool,
) -> anyhow::Result<()> {
    let figures = plots::draw_all(data)?;
    if report {
        let cert = certificate_in(dir)?;
        files.push(output::bytes_file("report.html", html::page(doc, &figures, cert.as_ref()).into_bytes()));
    }
    files.extend(plots::plot_files(&figures)?.into_iter().map(|(n, b)| output::bytes_file(&n, b)));
    Ok(())
}

/// `aptrial merge OUT SHARD_DIR...`.
fn cmd_merge(out: PathBuf, shards: Vec<PathBuf>, report: bool, json: bool) -> anyhow::Result<()> {
    if out.exists() && !out.is_dir() {
        return Err(Error::NotAFolder { path: out }.into());
    }
    // the merged files are copied from the shards' and replace OUT's: OUT can't be a shard
    let same = |a: &std::path::Path, b: &std::path::Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if let Some(s) = shards.iter().find(|s| same(s, &out)) {
        return Err(Error::Usage {
            option: "OUT".into(),
            message: format!("{} is one of the shards; merge into another folder", s.display()),
        }
        .into());
    }
    // the merge's scratch files (the metric columns) go into OUT; a folder made for them and
    // left empty by a failure goes too
    let created = !out.exists();
    aptrial::report::files::ensure_folder(&out)?;
    let done = merge_into(&out, &shards, report, json);
    if done.is_err() && created {
        let _ = std::fs::remove_dir(&out);
    }
    done
}

/// [`cmd_merge`] once OUT exists.
fn merge_into(out: &std::path::Path, shards: &[PathBuf], report: bool, json: bool) -> anyhow::Result<()> {
    let merged = aptrial::merge::merge(shards, out)?;
    if report && !merged.has_bands() {
        return Err(Error::Usage {
            option: "--report".into(),
            message: "the shards recorded no histograms (run with --no-plots), so there are no plots for a report"
                .into(),
        }
        .into());
    }
    let mut files = merged.files()?;
    if merged.has_bands() {
        add_figures(&mut files, &merged.plot_data()?, &merged.summary, out, report)?;
    }
    let staged = merged.staged(out)?;
    let names = written(&files, &staged);
    output::write_run_files_staged(out, files, staged)?;
    if json {
        println!("{}", merged.summary.to_json()?);
    } else {
        print!("{}", report::tables_of(&merged.summary));
        println!("\nmerged {} shards: wrote {} into {}", merged.shard_dirs().len(), names.join(", "), out.display());
    }
    Ok(())
}

/// `aptrial report DIR`.
fn cmd_report(dir: PathBuf) -> anyhow::Result<()> {
    let doc = aptrial::report::summary::Summary::read(&dir.join("summary.json"))?;
    let figures = plots::draw_all(&PlotData::load(&dir)?)?;
    let cert = certificate_in(&dir)?;
    output::write_files(
        &dir,
        vec![output::bytes_file("report.html", html::page(&doc, &figures, cert.as_ref()).into_bytes())],
    )?;
    println!("wrote {}", dir.join("report.html").display());

    Ok(())
}

/// `aptrial certify`.
fn cmd_certify(trial: PathBuf, glucose_range: (f64, f64), out: Option<PathBuf>) -> anyhow::Result<()> {
    let t = Trial::load(&trial, &Overrides::default()).map_err(Error::from)?;
    let cert = aptrial::analysis::contraction::certify::trial(&t, Some(glucose_range)).map_err(Error::from)?;
    let dir = out.unwrap_or_else(|| PathBuf::from("results").join(&t.name));
    let json = serde_json::to_string_pretty(&cert)?;
    output::write_files(&dir, vec![output::bytes_file("certificate.json", json.into_bytes())])?;
    print!("{}", aptrial::analysis::contraction::certify::text(&cert));
    println!("wrote {}", dir.join("certificate.json").display());

    Ok(())
}

/// `aptrial design`.
fn cmd_identify(
    trial: PathBuf,
    out: PathBuf,
    cohort: Option<usize>,
    lane: Option<usize>,
    days: usize,
    json: bool,
) -> anyhow::Result<()> {
    use aptrial::identify::{FIT_NAMES, cohorts};
    let usage = |option: &str, message: String| Error::Usage { option: option.into(), message };
    if !(1..=2).contains(&days) {
        return Err(
            usage("--days", format!("expected 1 or 2 days of the identification experiment, found {days}")).into()
        );
    }
    let text = std::fs::read_to_string(&trial)
        .map_err(|source| Error::Trial(aptrial::error::TrialError::Read { path: trial.clone(), source }))?;
    let t = Trial::from_toml(&trial, &text, &Overrides::default()).map_err(Error::from)?;
    let n = t.cohorts.len();
    let chosen: Vec<usize> = match cohort {
        Some(i) if i < n => vec![i],
        Some(i) => return Err(usage("--cohort", format!("expected a cohort index below {n}, found {i}")).into()),
        None => (0..n).filter(|&i| t.cohorts[i].parts.model.kind() != "ivp").collect(),
    };
    if chosen.is_empty() {
        return Err(
            usage("--cohort", "every cohort's plant is ivp: name one with --cohort to identify it".into()).into()
        );
    }
    if let Some(k) = lane
        && let Some(&i) = chosen.iter().find(|&&i| k >= t.cohorts[i].lanes)
    {
        return Err(
            usage("--lane", format!("expected a lane below cohort {i}'s {}, found {k}", t.cohorts[i].lanes)).into()
        );
    }
    let fits = chosen.iter().map(|&i| cohorts::cohort(&t, i, lane, days)).collect::<Result<Vec<_>, _>>()?;
    let written = cohorts::rewrite(&text, &fits);
    // the written trial must load as it is
    Trial::from_toml(&out, &written, &Overrides::default())
        .map_err(|e| Error::Internal { what: format!("the identified trial does not load ({e})") })?;
    if json {
        println!("{}", serde_json::to_string_pretty(&fits)?);
    } else {
        for f in &fits {
            println!(
                "{} (cohort {}): {} {} over {} day(s), {} samples, {} iterations",
                f.label, f.index, f.model, f.patient, f.days, f.fit.samples, f.fit.iterations
            );
            println!(
                "  RMSE glucose {:.3} mg/dL, plasma insulin {:.3} µU/mL; condition number {:.3e} (identified directions); basal {:.4} U/h (the patient's {:.4})",
                f.fit.rmse_glucose_mg_dl,
                f.fit.rmse_insulin_uu_ml,
                f.fit.condition_number,
                f.fit.basal_u_per_h,
                f.fit.patient_basal_u_per_h
            );
            for (k, name) in FIT_NAMES.iter().enumerate() {
                let ci = f.fit.ci95[k]
                    .map_or("not identified".to_string(), |[lo, hi]| format!("95 % CI [{lo:.4e}, {hi:.4e}]"));
                println!("  {name:>20} {:>12.5e}   {ci}", f.fit.values[k]);
            }
            for d in &f.fit.unidentified {
                println!("  not identified by the experiment: {d}");
            }
        }
    }
    std::fs::write(&out, written).map_err(|source| Error::Write { path: out.clone(), source })?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

fn cmd_design(
    trial: PathBuf,
    out: PathBuf,
    glucose_range: (f64, f64),
    tuning_lanes: u64,
    min_controller_rate: Option<f64>,
) -> anyhow::Result<()> {
    let tuning_lanes = tuning_lanes as usize;
    if let Some(r) = min_controller_rate
        && !(r.is_finite() && r > 0.0 && r <= limits::MAX_RATE_ABS_PER_MIN)
    {
        return Err(Error::Usage {
            option: "--min-controller-rate".into(),
            message: format!("expected a rate > 0 in 1/min, found {r}"),
        }
        .into());
    }
    let text = std::fs::read_to_string(&trial)
        .map_err(|source| Error::Trial(aptrial::error::TrialError::Read { path: trial.clone(), source }))?;
    let t = Trial::from_toml(&trial, &text, &Overrides::default()).map_err(Error::from)?;
    let designs = aptrial::design::trial(&t, Some(glucose_range), tuning_lanes, min_controller_rate)?;
    for d in &designs {
        println!(
            "{} (cohort {}): largest certifiable controller rate {:.4e}/min; {} candidates",
            d.label,
            d.index,
            d.controller_max_rate_per_min,
            d.candidates.len()
        );
        println!(
            "  {:>8} {:>10} {:>10} {:>10} {:>8} {:>9} {:>7} {:>5}",
            "rho_L", "rate_K", "obs rate", "ctl rate", "TIR %", "min mg/dL", "TBR70", "safe"
        );
        for (i, c) in d.candidates.iter().enumerate() {
            println!(
                "  {:>8} {:>10.3e} {:>10.3e} {:>10.3e} {:>8.2} {:>9.1} {:>7.2} {:>5}{}",
                c.observer_gain_bound,
                c.requested_controller_rate_per_min,
                c.observer_rate_per_min,
                c.controller_rate_per_min,
                c.tir_pct,
                c.min_glucose_mg_dl,
                c.tbr70_pct,
                if c.safe { "yes" } else { "no" },
                if d.winner == Some(i) { "  <- winner" } else { "" }
            );
        }
    }
    if let Some(d) = designs.iter().find(|d| d.winner.is_none()) {
        return Err(Error::Design {
            cohort: format!("{}: {} (cohort {})", trial.display(), d.label, d.index),
            message: if d.candidates.is_empty() {
                format!(
                    "no gains certify the requested rates over the range (the largest certifiable controller rate is {:.3e}/min); nothing written",
                    d.controller_max_rate_per_min
                )
            } else {
                format!(
                    "none of the {} certified candidates kept the tuning cohort at or above {} mg/dL with under {} % below 70 and no divergence; nothing written (try a narrower --glucose-range or a lower --min-controller-rate)",
                    d.candidates.len(),
                    aptrial::design::MIN_GLUCOSE_MG_DL,
                    aptrial::design::MAX_TBR70_PCT
                )
            },
        }
        .into());
    }
    let written = aptrial::design::rewrite(&text, &designs);
    // the written file must resolve, with the winners' gains
    let check = Trial::from_toml(&out, &written, &Overrides::default()).map_err(Error::from)?;
    for (c, d) in check.cohorts.iter().zip(&designs) {
        if let Some(w) = d.winner {
            let of = c.parts.observer_feedback();
            anyhow::ensure!(
                of.is_some_and(|of| of.observer_gains == d.candidates[w].observer_gains
                    && of.controller_gains == d.candidates[w].controller_gains),
                "the rewritten file lost cohort {}'s gains",
                c.index
            );
        }
    }
    output::write_files(
        out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new(".")),
        vec![output::bytes_file(
            &out.file_name().map_or_else(|| "designed.toml".into(), |n| n.to_string_lossy().into_owned()),
            written.into_bytes(),
        )],
    )?;
    println!("wrote {}", out.display());

    Ok(())
}

/// `aptrial tune`.
fn cmd_tune(a: TuneArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&a.trial)
        .map_err(|source| Error::Trial(aptrial::error::TrialError::Read { path: a.trial.clone(), source }))?;
    let t = Trial::from_toml(&a.trial, &text, &Overrides::default()).map_err(Error::from)?;
    let run = RunOptions { threads: a.threads, chunking: a.gpu.chunking()?, ..RunOptions::new(a.backend, a.precision) };
    let o = aptrial::tune::Options {
        population: a.population,
        generations: a.generations,
        tuning_lanes: a.tuning_lanes,
        holdout_lanes: a.holdout_lanes,
        bound: a.bound,
        min_glucose_mg_dl: a.min_glucose,
        max_tbr70_pct: a.max_tbr70,
        glucose: a.glucose_range,
        require_certificate: !a.uncertified,
        run,
    };
    aptrial::tune::check_options(&o)?;
    let dir = a.report_dir.unwrap_or_else(|| PathBuf::from("results").join(&t.name));
    if dir.exists() && !dir.is_dir() {
        return Err(Error::NotAFolder { path: dir }.into());
    }
    let (engine, note) = aptrial::run::open(o.run.backend, o.run.precision)?;
    if let Some(n) = note {
        eprintln!("{n}");
    }
    let quiet = a.quiet;
    let tunes = aptrial::tune::trial(&t, &engine, &o, &mut |c, g| {
        if !quiet {
            println!(
                "{} gen {:>3}/{}: best feasible TIR {}, best rank {:.2}, median rank {:.2}, certified {}/{}, feasible {}, sigma {:.3}, {:.2} s",
                c.label,
                g.generation,
                o.generations,
                g.best_tir_pct.map_or_else(|| "none".to_string(), |v| format!("{v:.2} %")),
                g.best_fitness,
                g.median_fitness,
                g.certified,
                g.candidates,
                g.feasible,
                g.sigma,
                g.seconds
            );
        }
    })?;
    for tu in &tunes {
        let best = tu.best.as_ref().map_or([f64::NAN; 4], |b| b.controller_gains);
        println!(
            "{} (cohort {}): controller gains {:?} -> {:?}; certified controller rate {:.3e}/min, observer {:.3e}/min; {:.1} s",
            tu.label,
            tu.index,
            tu.start_controller_gains,
            best,
            tu.controller_rate_per_min,
            tu.observer_rate_per_min,
            tu.seconds
        );
        println!(
            "  {:<9} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>4}",
            "cohort", "lanes", "gains", "TIR %", "TBR70 %", "TBR54 %", "TAR180 %", "mean", "CV %  min", "div"
        );
        for v in &tu.validation {
            for (which, r) in [("start", &v.start), ("tuned", &v.tuned)] {
                println!(
                    "  {:<9} {:>6} {:>8} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.1} {:>5.1} {:>5.1} {:>4}",
                    v.cohort,
                    v.lanes,
                    which,
                    r.tir_pct,
                    r.tbr70_pct,
                    r.tbr54_pct,
                    r.tar180_pct,
                    r.mean_mg_dl,
                    r.cv_pct,
                    r.min_mg_dl,
                    r.diverged
                );
            }
        }
    }
    let gains: Vec<Option<aptrial::design::NewGains>> = tunes
        .iter()
        .map(|tu| {
            tu.best.as_ref().map(|b| aptrial::design::NewGains {
                observer_gains: tu.observer_gains,
                controller_gains: b.controller_gains,
                glucose_range_mg_dl: o.glucose,
                observer_rate_per_min: tu.observer_rate_per_min,
                controller_rate_per_min: tu.controller_rate_per_min,
                by: format!(
                    "aptrial tune on {} (tuning seed {}, {} lanes, {} generations of {})",
                    t.name, tu.tuning_seed, tu.tuning_lanes, o.generations, o.population
                ),
            })
        })
        .collect();
    let json = serde_json::to_vec_pretty(&serde_json::json!({
        "trial": t.name,
        "source": t.source,
        "certified": !a.uncertified,
        "cohorts": tunes
    }))
    .map_err(|e| Error::Internal { what: format!("tune.json: {e}") })?;
    let svg = aptrial::tune::plot::svg(&tunes, &t.name)?;
    let png = aptrial::report::plots::rasterize("tune", &svg)?;
    let report = vec![
        output::bytes_file("tune.json", json),
        output::bytes_file("tune.svg", svg.into_bytes()),
        output::bytes_file("tune.png", png),
    ];
    if a.uncertified {
        output::write_files(&dir, report)?;
        println!(
            "analysis only (--uncertified): wrote {}/tune.json, tune.svg, tune.png; not {}",
            dir.display(),
            a.out.display()
        );
        return Ok(());
    }
    let written = aptrial::design::rewrite_gains(&text, &gains);
    // the written file must resolve, with the tuned gains, and its certificates must hold
    let check = Trial::from_toml(&a.out, &written, &Overrides::default()).map_err(Error::from)?;
    for (c, g) in check.cohorts.iter().zip(&gains) {
        let Some(g) = g else { continue };
        anyhow::ensure!(
            c.parts.observer_feedback().is_some_and(|of| of.controller_gains == g.controller_gains),
            "the rewritten file lost cohort {}'s gains",
            c.index
        );
        let held = aptrial::analysis::contraction::certify::check(c);
        anyhow::ensure!(
            held.as_ref().is_some_and(|h| h.holds()),
            "cohort {}'s recorded certificate does not hold for the tuned gains: {:?}",
            c.index,
            held.map(|h| h.status)
        );
    }
    output::write_files(&dir, report)?;
    output::write_files(
        a.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new(".")),
        vec![output::bytes_file(
            &a.out.file_name().map_or_else(|| "tuned.toml".into(), |n| n.to_string_lossy().into_owned()),
            written.into_bytes(),
        )],
    )?;
    println!("wrote {}, {}/tune.json, tune.svg, tune.png", a.out.display(), dir.display());
    Ok(())
}

/// `aptrial study`.
fn cmd_study(
    path: PathBuf,
    out: Option<PathBuf>,
    backend: Backend,
    precision: Precision,
    threads: Option<usize>,
    ov: &Overrides,
) -> anyhow::Result<()> {
    use aptrial::study::{self, Study};
    let s = Study::load(&path, out.as_deref(), ov)?;
    if s.out.exists() && !s.out.is_dir() {
        return Err(Error::NotAFolder { path: s.out }.into());
    }
    let opts = RunOptions { threads, ..RunOptions::new(backend, precision) };
    let mut open = || aptrial::run::open(backend, precision).map(|(e, _)| e);
    let mut progress = |label: &str, runs: bool| {
        eprintln!("{label}: {}", if runs { "running" } else { "reusing its results" });
    };
    let loaded = study::gather(&s, &opts, &mut open, &mut progress)?;
    let doc = study::write(&s, &loaded)?;
    for c in &doc.comparisons {
        if !c.paired {
            eprintln!("note: {} against {} is an unpaired comparison (not the same virtual patients)", c.b, c.a);
        }
    }
    println!(
        "wrote study.json, {}, the figures and study.html into {}",
        study::tables::CSV_FILES.join(", "),
        s.out.display()
    );
    Ok(())
}

/// `aptrial validate`.
fn cmd_validate(trial: PathBuf) -> anyhow::Result<()> {
    let t = Trial::load(&trial, &Overrides::default()).map_err(Error::from)?;
    println!("{}", serde_json::to_string_pretty(&t)?);
    for c in &t.cohorts {
        eprintln!(
            "{}: cohort {} ({}): basal {:.3} U/h at {} mg/dL; RK4 needs dt <= {:.4} min (mode {} /min){}",
            trial.display(),
            c.index,
            c.label,
            c.operating_point.basal_u_per_h(),
            c.target_mg_dl,
            c.rk4.max_dt_min,
            c.rk4.fastest,
            if c.rk4.non_decaying_modes > 0 {
                format!("; warning: {} mode(s) of the linearized loop do not decay", c.rk4.non_decaying_modes)
            } else {
                String::new()
            }
        );
    }
    eprintln!("{}: ok ({} cohorts, {} lanes)", trial.display(), t.cohorts.len(), t.total_lanes());

    Ok(())
}

/// `aptrial subjects`.
fn cmd_subjects() -> anyhow::Result<()> {
    println!(
        "{:>3} {:>10} {:>10} {:>10} {:>8} {:>8} {:>6} {:>10} {:>6} {:>12} {:>14}",
        "id", "p1", "p2", "p3", "p4", "p5", "EGP", "p6", "VG dL", "basal@120", "EGP/p1 mg/dL"
    );
    for s in subjects::all() {
        let p = &s.params;
        let eq = p.zero_insulin_equilibrium();
        let basal =
            if eq > 120.0 { format!("{:.3} U/h", p.operating_point(120.0).basal_u_per_h()) } else { "n/a".to_string() };
        println!(
            "{:>3} {:>10.3e} {:>10.3e} {:>10.3e} {:>8.4} {:>8.4} {:>6.3} {:>10.3e} {:>6.0} {:>12} {:>14.1}",
            s.id, p.p1, p.p2, p.p3, p.p4, p.p5, p.egp, p.p6, p.vg_dl, basal, eq
        );
    }

    Ok(())
}

/// `aptrial bench`.
fn cmd_bench(o: &aptrial::bench::BenchOptions) -> anyhow::Result<()> {
    let b = aptrial::bench::run(o)?;
    print!("{}", aptrial::bench::table(&b));

    Ok(())
}

fn adapters(json: bool) -> anyhow::Result<()> {
    let instance = aptrial::backend::gpu::adapter::instance();
    let found: Vec<_> = aptrial::backend::gpu::adapter::enumerate(&instance).into_iter().map(|(_, s)| s).collect();
    if json {
        println!("{}", serde_json::to_string_pretty(&found)?);
        return Ok(());
    }
    if found.is_empty() {
        println!("no GPU adapters: {}", aptrial::backend::gpu::adapter::NO_ADAPTER_HINT);
        return Ok(());
    }
    for (i, a) in found.iter().enumerate() {
        println!("{i}: {}", a.name);
        println!("   backend {}, device type {}, driver {} {}", a.backend, a.device_type, a.driver, a.driver_info);
        println!(
            "   f64 shaders: {}; max storage binding {} MiB, max buffer {} MiB, max workgroups per dimension {}",
            if a.shader_f64 { "yes" } else { "no" },
            a.max_storage_buffer_binding_size >> 20,
            a.max_buffer_size >> 20,
            a.max_compute_workgroups_per_dimension
        );
        println!(
            "   used by: --backend gpu{}",
            if a.is_hardware() { ", --backend auto" } else { " (software adapter: auto skips it)" }
        );
    }
    Ok(())
}
