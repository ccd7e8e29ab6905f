//! A run written as it goes (`aptrial run`): each cohort's lanes are sampled, integrated,
//! summarized and appended to the lane files (lanes.csv, lanes.parquet) a chunk at a time, their metrics spilled to one scratch
//! file per metric and read back a column at a time for the exact statistics, so a run's memory
//! does not grow with its lanes (the (min, max) per lane for the CVGA aside: 16 bytes). The files
//! and statistics are those of [`crate::run::run_on`] on the same trial, bit for bit.

use crate::analysis::contraction::certify::CertificateCheck;
use crate::driver::{Chunks, Driver, Ran, Sink};
use crate::error::{Error, Result};
use crate::files::{FileWriter, Temporary, ensure_folder, remove_stale};
use crate::metrics::LaneMetrics;
use crate::metrics::bands::CohortBands;
use crate::metrics::columns::Columns;
use crate::metrics::days::{DAY_TIR_BINS, DailyTir};
use crate::metrics::idx;
use crate::report::lanes_parquet::{LaneRows, LanesWriter};
use crate::report::output::{self, LANES_CSV, LANES_PARQUET, LanesFormat};
use crate::report::plots::PlotData;
use crate::report::summary::{CohortSummary, Summary};
use crate::run::{CohortResult, Engine, RunOptions, RunResult};
use crate::sim::sampling::LaneSpec;
use crate::sim::{LaneOutcome, Progress};
use crate::trial::{Cohort, Trial};
use std::fs::File;
use std::io::BufWriter;
use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Instant;

/// Lanes integrated at once: some 600 bytes each on the host while a chunk is in flight
/// (about 160 MB), and enough for a GPU's chunk of buffers.
pub const CHUNK_LANES: usize = 1 << 18;

/// What a streamed run leaves besides the lane files: everything the other files are made from.
pub struct Streamed {
    pub summary: Summary,
    /// Per cohort, the (min, max) glucose of every lane with metrics.
    pub extremes: Vec<Vec<(f64, f64)>>,
    pub bands: Vec<Option<CohortBands>>,
    /// The traced lanes only (the first `--traces` of each cohort, with their outcomes), for
    /// traces.csv; empty cohorts when none were traced.
    pub traced: RunResult,
}

/// Runs the trial's slice into `dir` chunk by chunk (`chunk_lanes` lanes of a cohort at a time;
/// [`CHUNK_LANES`] by default): the driver with the file sink. The lane files `lanes_format`
/// asks for are written under their temporary names as the chunks finish (returned, with their
/// names, to be staged in the result set's swap), the metric columns go to scratch files removed
/// at the end. Nothing is created before the options are checked; the folder is created if
/// missing.
pub fn run_into(
    trial: &Trial,
    engine: &Engine,
    opts: &RunOptions,
    dir: &Path,
    chunk_lanes: usize,
    lanes_format: LanesFormat,
    progress: &Progress<'_>,
) -> Result<(Streamed, Vec<(String, Temporary)>)> {
    let driver = Driver::new(trial, engine, opts)?;
    ensure_folder(dir)?;
    // a killed run's temporaries (its lane files, its columns) go before this one adds its own
    remove_stale(dir);
    let lane_files = lanes_format.files(trial.cohorts.iter().map(|c| c.lanes).sum());
    let (csv, parquet) = lane_sinks(dir, &lane_files, engine, driver.pool())?;
    let threads = driver.pool().current_num_threads();
    let mut sink = Files { trial, dir, threads, csv, parquet, open: None, done: Vec::new(), writing: 0.0, after: 0.0 };
    let ran = driver.execute(Chunks::Lanes(chunk_lanes), &mut sink, progress)?;
    let staged = sink.finish()?;
    let ran = Ran { wall_time_s: ran.wall_time_s - sink.writing_after(), ..ran };
    let (mut cohorts, mut extremes, mut bands, mut traced) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (j, (summary, c)) in sink.done.into_iter().enumerate() {
        cohorts.push(summary);
        extremes.push(c.extremes);
        bands.push(c.band);
        traced.push(c.traced.ok_or_else(|| Error::Internal { what: format!("cohort {j} ran no chunk") })?);
    }
    let traced = RunResult::of(ran, traced, opts);
    let mut summary = Summary::with_cohorts(trial, &traced, cohorts);
    summary.lane_files = lane_files.iter().map(|n| n.to_string()).collect();
    Ok((Streamed { summary, extremes, bands, traced }, staged))
}

/// The file sink: each chunk's rows appended to the lane files, its metrics to the cohort's
/// scratch columns; the time spent writing kept apart from the run's.
struct Files<'a> {
    trial: &'a Trial,
    dir: &'a Path,
    threads: usize,
    csv: Option<LaneFile>,
    parquet: Option<ParquetSink>,
    /// The cohort being received.
    open: Option<(Columns, CohortOut)>,
    /// Each finished cohort's summary and what the other files are made from.
    done: Vec<(CohortSummary, CohortOut)>,
    writing: f64,
    /// The writing done after the last chunk.
    after: f64,
}

/// One cohort's streamed results.
struct CohortOut {
    days: Vec<u64>,
    diverged: Vec<(usize, f64)>,
    /// The (min, max) glucose of every lane with metrics, for the CVGA.
    extremes: Vec<(f64, f64)>,
    band: Option<CohortBands>,
    /// The traced lanes (the cohort's first), with their outcomes only.
    traced: Option<CohortResult>,
}

impl Sink for Files<'_> {
    fn chunk(&mut self, c: &Cohort, r: CohortResult, days: Vec<u64>) -> Result<()> {
        let t = Instant::now();
        if self.open.is_none() {
            let out = CohortOut {
                days: vec![0u64; DAY_TIR_BINS],
                diverged: Vec::new(),
                extremes: Vec::new(),
                band: None,
                traced: None,
            };
            self.open = Some((Columns::new(self.dir, c.index)?, out));
        }
        if let Some(f) = &mut self.csv {
            let written =
                f.tmp.writer().and_then(|w| output::write_lane_rows(self.trial, &[(c.index, &r)], self.threads, w));
            written.map_err(|e| f.error(e))?;
        }
        let Some((cols, out)) = &mut self.open else { return Ok(()) };
        cols.push(&r.metrics)?;
        for (a, b) in out.days.iter_mut().zip(days) {
            *a += b;
        }
        self.writing += t.elapsed().as_secs_f64();
        let (parquet, writing) = (&mut self.parquet, &mut self.writing);
        absorb(c, r, out, parquet, writing)
    }

    fn cohort_done(&mut self, c: &Cohort, certificate: Option<CertificateCheck>) -> Result<()> {
        let (cols, mut out) =
            self.open.take().ok_or_else(|| Error::Internal { what: format!("cohort {} ran no chunk", c.index) })?;
        let mut stats = cols.stats()?;
        stats.daily_tir = DailyTir::of(&out.days);
        let diverged = std::mem::take(&mut out.diverged);
        self.done.push((CohortSummary::new(self.trial, c, stats, diverged, certificate), out));
        Ok(())
    }

    fn writing_s(&self) -> f64 {
        self.writing
    }
}

/// A chunk's results into its cohort's: extremes, divergences, histograms; its lanes to
/// lanes.parquet's writer; the traced lanes' outcomes and traces kept.
fn absorb(
    c: &Cohort,
    mut r: CohortResult,
    out: &mut CohortOut,
    parquet: &mut Option<ParquetSink>,
    writing: &mut f64,
) -> Result<()> {
    out.extremes.extend(r.metrics.iter().flatten().map(|m| (m.values[idx::MIN], m.values[idx::MAX])));
    out.diverged.extend(r.diverged_lanes());
    match (&mut out.band, r.bands.take()) {
        (Some(b), Some(more)) => b.add(&more),
        (b @ None, more) => *b = more,
        (Some(_), None) => {}
    }
    // the traced lanes are the cohort's first: keep their outcomes only
    let n = r.traces.len();
    r.final_states = Vec::new();
    if let Some(p) = parquet {
        // the writer's thread takes the chunk's lanes and makes their rows
        let t = Instant::now();
        let outcomes = std::mem::take(&mut r.outcomes);
        r.outcomes = outcomes[..n.min(outcomes.len())].to_vec();
        let (specs, metrics) = (std::mem::take(&mut r.specs), std::mem::take(&mut r.metrics));
        p.send(Lanes { cohort: c.index, subject: output::subject_name(c), specs, outcomes, metrics })?;
        *writing += t.elapsed().as_secs_f64();
    }
    if out.traced.is_none() || !r.traces.is_empty() {
        r.outcomes.truncate(n);
        let keep = CohortResult { specs: Vec::new(), metrics: Vec::new(), ..r };
        match &mut out.traced {
            None => out.traced = Some(keep),
            Some(f) => {
                f.outcomes.extend(keep.outcomes);
                f.traces.extend(keep.traces);
            }
        }
    }
    Ok(())
}

impl Files<'_> {
    /// The lane files finished, in `lane_files`' order (lanes.csv, lanes.parquet).
    fn finish(&mut self) -> Result<Vec<(String, Temporary)>> {
        let t = Instant::now();
        let mut staged: Vec<(String, Temporary)> =
            self.csv.take().into_iter().map(|f| (f.name.to_string(), f.tmp)).collect();
        if let Some(p) = self.parquet.take() {
            let f = p.finish()?;
            staged.push((f.name.to_string(), f.tmp));
        }
        for (_, t) in &mut staged {
            t.finish()?;
        }
        self.after = t.elapsed().as_secs_f64();
        Ok(staged)
    }

    /// The writing done after the run's last chunk (finishing the lane files).
    fn writing_after(&self) -> f64 {
        self.after
    }
}

/// The lane files `lane_files` names, created: lanes.csv with its header, lanes.parquet's writer
/// on its own thread.
fn lane_sinks(
    dir: &Path,
    lane_files: &[&'static str],
    engine: &Engine,
    pool: &Arc<rayon::ThreadPool>,
) -> Result<(Option<LaneFile>, Option<ParquetSink>)> {
    let mut csv = LaneFile::create(dir, lane_files, LANES_CSV)?;
    if let Some(f) = &mut csv {
        let written = f.tmp.writer().and_then(|w| crate::report::text::write_header(w, &output::lanes_header()));
        written.map_err(|e| f.error(e))?;
    }
    // on the CPU the writer encodes on its own thread only; with a GPU integrating, the run's
    // threads are free to encode a row group's columns in parallel
    let helpers = matches!(engine, Engine::Gpu(_)).then(|| Arc::clone(pool));
    let parquet =
        LaneFile::create(dir, lane_files, LANES_PARQUET)?.map(|f| ParquetSink::start(f, helpers)).transpose()?;
    Ok((csv, parquet))
}

/// A chunk's lanes handed to the lanes.parquet writer.
struct Lanes {
    cohort: usize,
    subject: String,
    specs: Vec<LaneSpec>,
    outcomes: Vec<LaneOutcome>,
    metrics: Vec<Option<LaneMetrics>>,
}

/// lanes.parquet written on a thread of its own while the next chunks run: a chunk's lanes go
/// to it through a channel of one (a chunk encoded, one waiting: memory stays bounded), and a
/// run waits for it only when it falls behind (that wait is time spent writing, not simulating).
struct ParquetSink {
    file: Option<LaneFile>,
    lanes: Option<SyncSender<Lanes>>,
    thread: Option<JoinHandle<std::io::Result<BufWriter<File>>>>,
}

impl ParquetSink {
    /// The writer's thread; with `helpers` (the run's pool), a row group's columns are encoded
    /// on its threads in parallel, else one after another on the writer's own.
    fn start(mut f: LaneFile, helpers: Option<Arc<rayon::ThreadPool>>) -> Result<ParquetSink> {
        let mut w = LanesWriter::new(f.tmp.take_file()?, helpers.is_some()).map_err(|e| f.error(e))?;
        let (tx, rx) = sync_channel::<Lanes>(1);
        let thread = std::thread::Builder::new()
            .name("lanes.parquet".into())
            .spawn(move || {
                for l in rx {
                    let rows = LaneRows::of_lanes(l.cohort, l.subject, &l.specs, &l.outcomes, &l.metrics);
                    match &helpers {
                        Some(pool) => pool.install(|| w.push(rows))?,
                        None => w.push(rows)?,
                    }
                }
                w.finish()
            })
            .map_err(|e| f.error(e))?;
        Ok(ParquetSink { file: Some(f), lanes: Some(tx), thread: Some(thread) })
    }

    /// Hands a chunk's lanes to the writer (waiting while it is a chunk behind).
    fn send(&mut self, lanes: Lanes) -> Result<()> {
        match &self.lanes {
            Some(tx) if tx.send(lanes).is_err() => {
                // the writer stopped on an error: its result says which
                self.stop().map(|_| ())
            }
            _ => Ok(()),
        }
    }

    /// Waits for the writer to write the rest and the footer.
    fn stop(&mut self) -> Result<Option<BufWriter<File>>> {
        self.lanes = None;
        let Some(thread) = self.thread.take() else { return Ok(None) };
        let f = self.file.as_ref().ok_or_else(|| Error::Internal { what: "lanes.parquet has no file".into() })?;
        match thread.join() {
            Ok(Ok(file)) => Ok(Some(file)),
            Ok(Err(e)) => Err(f.error(e)),
            Err(_) => Err(Error::Internal { what: "the lanes.parquet writer panicked".into() }),
        }
    }

    /// The written file, to be staged.
    fn finish(mut self) -> Result<LaneFile> {
        let file = self.stop()?;
        let mut f = self.file.take().ok_or_else(|| Error::Internal { what: "lanes.parquet has no file".into() })?;
        if let Some(file) = file {
            f.tmp.restore_file(file);
        }
        Ok(f)
    }
}

impl Drop for ParquetSink {
    /// A run that failed stops the writer before its temporary is removed.
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// A lane file being written under its temporary name.
struct LaneFile {
    name: &'static str,
    tmp: Temporary,
}

impl LaneFile {
    /// `name`'s temporary in `dir` when `files` has it.
    fn create(dir: &Path, files: &[&'static str], name: &'static str) -> Result<Option<LaneFile>> {
        files.contains(&name).then(|| Ok(LaneFile { name, tmp: Temporary::create(dir, name)? })).transpose()
    }

    fn error(&self, source: std::io::Error) -> Error {
        Error::Write { path: self.tmp.path().to_path_buf(), source }
    }
}

impl Streamed {
    /// The result files besides the lane files (staged): summary.json, bands.csv, histograms.bin (a
    /// shard's), traces.csv, as [`output::result_files`] writes them for an in-memory run.
    pub fn files(&self) -> Result<Vec<(String, FileWriter<'_>)>> {
        let trial = &self.summary.trial;
        let mut files = vec![output::bytes_file("summary.json", self.summary.to_json()?.into_bytes())];
        let bands: Vec<Option<&CohortBands>> = self.bands.iter().map(Option::as_ref).collect();
        files.extend(output::band_files(trial, bands, self.summary.shard.is_some()));
        if self.traced.cohorts.iter().any(|c| !c.traces.is_empty()) {
            let t = &self.traced;
            files.push((
                "traces.csv".to_string(),
                Box::new(move |w: &mut dyn Write| output::write_traces_csv(trial, t, w)),
            ));
        }
        Ok(files)
    }

    /// What the plots draw.
    pub fn plot_data(&self) -> PlotData {
        let bands: Vec<Option<&CohortBands>> = self.bands.iter().map(Option::as_ref).collect();
        let mut d = PlotData::with_bands(self.summary.clone(), self.extremes.clone(), &bands);
        d.observer = crate::report::plots::observer::from_cohorts(&self.summary.trial, &self.traced.cohorts);
        d
    }
}
