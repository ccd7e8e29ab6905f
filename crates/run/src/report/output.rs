//! The result files: `summary.json` (resolved trial, provenance, cohort statistics, published
//! numbers), `lanes.csv` (one row per lane), `bands.csv` (percentile bands over time), `traces.csv`
//! (traced lanes) and whatever else a command adds (plots, the report). All are written to
//! temporary names and renamed into place only when all are complete, so a failed run never leaves
//! a partial result.

use crate::error::Result;
use crate::metrics::bands::{BAND_PERCENTILES, CohortBands, insulin_bucket_u_per_h};
use crate::metrics::{LaneMetrics, METRIC_NAMES};
use crate::parts::units::UU_PER_MIN_PER_U_PER_H;
use crate::report::text;
use crate::run::{CohortResult, RunResult};
use crate::sim::LaneOutcome;
use crate::trial::Trial;
use std::io::Write;
use std::path::Path;

/// The fixed leading columns of lanes.csv; the metrics and `status` follow.
pub const LANE_COLUMNS: [&str; 15] =
    ["cohort", "subject", "lane", "p1", "p2", "p3", "p4", "p5", "egp", "p6", "vg_dl", "x1_0", "x2_0", "x3_0", "x4_0"];

/// A lane's status, as lanes.csv's `status` column writes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LaneStatus {
    /// `ok`: the lane has metrics.
    Ok,
    /// `diverged@MINUTE`.
    Diverged(f64),
    /// `no-samples`: too few samples for metrics.
    NoSamples,
}

impl LaneStatus {
    /// A lane's status from its metrics and outcome, and its metrics when it has them.
    pub fn of<'a>(metrics: &'a Option<LaneMetrics>, outcome: &LaneOutcome) -> (LaneStatus, Option<&'a LaneMetrics>) {
        match (metrics, outcome.diverged_at_min) {
            (Some(m), None) => (LaneStatus::Ok, Some(m)),
            (_, Some(t)) => (LaneStatus::Diverged(t), None),
            (None, None) => (LaneStatus::NoSamples, None),
        }
    }

    /// Appends the status's text.
    pub fn push_text(&self, out: &mut Vec<u8>) {
        match self {
            LaneStatus::Ok => out.extend_from_slice(b"ok"),
            LaneStatus::Diverged(t) => {
                out.extend_from_slice(b"diverged@");
                text::push_f64(out, *t);
            }
            LaneStatus::NoSamples => out.extend_from_slice(b"no-samples"),
        }
    }

    /// Reads the status's text.
    pub fn parse(s: &str) -> std::result::Result<LaneStatus, String> {
        match s {
            "ok" => Ok(LaneStatus::Ok),
            "no-samples" => Ok(LaneStatus::NoSamples),
            _ => match s.strip_prefix("diverged@").map(str::parse::<f64>) {
                Some(Ok(t)) if t.is_finite() => Ok(LaneStatus::Diverged(t)),
                Some(_) => Err(format!("status: `{s}`: not a minute after diverged@")),
                None => Err(format!("status: expected ok, diverged@<minute> or no-samples, found `{s}`")),
            },
        }
    }
}

/// The columns of lanes.csv: [`LANE_COLUMNS`], the metrics, `cvga_zone`, `status`.
pub fn lanes_header() -> Vec<&'static str> {
    LANE_COLUMNS.iter().chain(METRIC_NAMES.iter()).copied().chain(["cvga_zone", "status"]).collect()
}

/// The summary.json document (`report::summary::Summary`, the one schema `aptrial report`
/// reads back).
pub fn summary_json(trial: &Trial, res: &RunResult) -> Result<String> {
    crate::report::summary::Summary::of(trial, res).to_json()
}

/// Writes lanes.csv to `w`: the bytes the `csv` crate writes with every number in Rust's `{}`
/// text (no field needs quoting), formatted in parallel on the run's threads
/// (`report::text::write_rows`) and written in lane order.
pub fn write_lanes_csv<W: Write>(trial: &Trial, res: &RunResult, mut w: W) -> std::io::Result<()> {
    text::write_header(&mut w, &lanes_header())?;
    let parts: Vec<(usize, &CohortResult)> = res.cohorts.iter().enumerate().collect();
    write_lane_rows(trial, &parts, res.threads, &mut w)?;
    w.flush()
}

/// Writes the lanes.csv rows of `parts`, each (cohort position, its lanes' results: all of the
/// cohort's, or a chunk of them), in order, formatted in parallel on `threads` threads.
pub fn write_lane_rows<W: Write + ?Sized>(
    trial: &Trial,
    parts: &[(usize, &CohortResult)],
    threads: usize,
    w: &mut W,
) -> std::io::Result<()> {
    let cohorts: Vec<_> = parts.iter().map(|&(j, r)| (&trial.cohorts[j], r)).collect();
    let names: Vec<String> = cohorts.iter().map(|(c, _)| subject_name(c)).collect();
    // the first row of each cohort, and the end
    let mut starts = vec![0usize];
    for (_, r) in &cohorts {
        starts.push(starts[starts.len() - 1] + r.specs.len());
    }
    let rows = starts[starts.len() - 1];
    text::write_rows(w, rows, threads, |i, out| {
        let j = starts.partition_point(|&s| s <= i) - 1;
        let ((c, r), k) = (cohorts[j], i - starts[j]);
        let spec = &r.specs[k];
        text::push_usize(out, c.index);
        out.push(b',');
        out.extend_from_slice(names[j].as_bytes());
        out.push(b',');
        text::push_usize(out, spec.index);
        for v in spec.params.to_array().iter().chain(spec.x0.iter()) {
            out.push(b',');
            text::push_f64(out, *v);
        }
        let (status, with) = LaneStatus::of(&r.metrics[k], &r.outcomes[k]);
        match with {
            Some(m) => {
                for v in m.values.iter() {
                    out.push(b',');
                    text::push_f64(out, *v);
                }
                out.push(b',');
                out.extend_from_slice(m.zone.name().as_bytes());
            }
            None => out.extend(std::iter::repeat_n(b',', METRIC_NAMES.len() + 1)),
        }
        out.push(b',');
        status.push_text(out);
        out.push(b'\n');
    })
}

/// The header of bands.csv: per cohort and time bin, the living-lane sample count and the band
/// percentiles of glucose (mg/dL) and insulin (U/h).
pub fn bands_header() -> Vec<String> {
    let mut h: Vec<String> = ["cohort", "subject", "t_min", "n"].map(String::from).to_vec();
    for (q, unit) in [("glucose", "mg_dl"), ("insulin", "u_per_h")] {
        h.extend(BAND_PERCENTILES.iter().map(|p| format!("{q}_p{p}_{unit}")));
    }
    h
}

/// Writes bands.csv (cohorts without histograms are left out).
pub fn write_bands_csv<W: Write>(trial: &Trial, res: &RunResult, w: W) -> std::io::Result<()> {
    write_bands(trial, &cohort_bands(res), w)
}

/// Each cohort's histograms, when recorded.
pub fn cohort_bands(res: &RunResult) -> Vec<Option<&CohortBands>> {
    res.cohorts.iter().map(|r| r.bands.as_ref()).collect()
}

/// Writes bands.csv from each cohort's histograms (None: left out).
pub fn write_bands<W: Write>(trial: &Trial, bands: &[Option<&CohortBands>], w: W) -> std::io::Result<()> {
    let mut out = csv::Writer::from_writer(w);
    out.write_record(bands_header())?;
    for (c, b) in trial.cohorts.iter().zip(bands) {
        let Some(b) = b else { continue };
        let subject = subject_name(c);
        for row in b.rows(trial.sample_period_min, insulin_bucket_u_per_h(c.u_max_u_per_h)) {
            let mut rec = vec![c.index.to_string(), subject.clone(), row.t_min.to_string(), row.n.to_string()];
            rec.extend(row.glucose_mg_dl.iter().chain(&row.insulin_u_per_h).map(|v| v.to_string()));
            out.write_record(&rec)?;
        }
    }
    out.flush()
}

/// The columns of traces.csv before the controllers' own ([`write_traces_csv`]).
pub const TRACE_COLUMNS: [&str; 5] = ["cohort", "lane", "t_min", "glucose_mg_dl", "insulin_u_per_h"];

/// The columns of traces.csv after [`TRACE_COLUMNS`]: the controllers' (`Controller::TRACE`),
/// in order of first appearance over the cohorts; a cohort whose controller lacks one leaves it
/// empty.
fn trace_extra(res: &RunResult) -> Vec<&str> {
    let mut extra: Vec<&str> = Vec::new();
    for r in &res.cohorts {
        for n in r.trace_names.iter().skip(2) {
            if !extra.contains(&n.as_str()) {
                extra.push(n);
            }
        }
    }
    extra
}

/// The columns of traces.csv.
pub fn traces_header(res: &RunResult) -> Vec<&str> {
    TRACE_COLUMNS.iter().copied().chain(trace_extra(res)).collect()
}

/// Samples of one traced lane that one task of [`write_traces_csv`] formats.
const TRACE_ROWS_PER_TASK: usize = 256;

/// Writes traces.csv: long form, one row per traced lane and sample, up to the lane's divergence;
/// the `csv` crate's text with every number in Rust's `{}` text, formatted in parallel in runs of
/// [`TRACE_ROWS_PER_TASK`] samples of one lane (`report::text::write_rows`), in order.
pub fn write_traces_csv<W: Write>(trial: &Trial, res: &RunResult, mut w: W) -> std::io::Result<()> {
    let extra = trace_extra(res);
    text::write_header(&mut w, &traces_header(res))?;
    let at: Vec<Vec<Option<usize>>> =
        res.cohorts.iter().map(|r| extra.iter().map(|e| r.trace_names.iter().position(|n| n == e)).collect()).collect();
    // (cohort, trace, first sample, end): the samples before the lane's divergence, in runs
    let minute = |k: usize| (k * trial.sample_every) as f64 * trial.dt_min;
    let mut runs: Vec<(usize, usize, usize, usize)> = Vec::new();
    for (j, r) in res.cohorts.iter().enumerate() {
        for (i, tr) in r.traces.iter().enumerate() {
            let died = r.outcomes[tr.lane - r.first_lane].diverged_at_min.unwrap_or(f64::INFINITY);
            let n = tr.samples().count();
            let alive = (0..n).position(|k| minute(k) >= died).unwrap_or(n);
            runs.extend(
                (0..alive).step_by(TRACE_ROWS_PER_TASK).map(|a| (j, i, a, (a + TRACE_ROWS_PER_TASK).min(alive))),
            );
        }
    }
    text::write_rows_per_task(&mut w, runs.len(), res.threads, 1, |i, out| {
        let (j, t, a, b) = runs[i];
        let (c, r) = (&trial.cohorts[j], &res.cohorts[j]);
        let tr = &r.traces[t];
        for (k, v) in tr.samples().enumerate().skip(a).take(b - a) {
            let (g, u) = (v.first().copied().unwrap_or(f64::NAN), v.get(1).copied().unwrap_or(f64::NAN));
            text::push_usize(out, c.index);
            out.push(b',');
            text::push_usize(out, tr.lane);
            for x in [minute(k), g, u / UU_PER_MIN_PER_U_PER_H] {
                out.push(b',');
                text::push_f64(out, x);
            }
            for col in &at[j] {
                out.push(b',');
                if let Some(x) = col.and_then(|col| v.get(col)) {
                    text::push_f64(out, *x);
                }
            }
            out.push(b'\n');
        }
    })?;
    w.flush()
}

pub fn subject_name(c: &crate::trial::Cohort) -> String {
    c.subject().map_or_else(|| "inline".to_string(), |s| s.to_string())
}

pub use crate::files::FileWriter;

/// The lane files' names.
pub const LANES_CSV: &str = "lanes.csv";
pub const LANES_PARQUET: &str = "lanes.parquet";

/// Above this many lanes in a trial (all cohorts; a shard counts its whole trial's, so its
/// shards and the unsharded run write the same files), `--lanes-format auto` writes
/// lanes.parquet instead of lanes.csv: some 38 MB of CSV, which a spreadsheet still opens.
pub const AUTO_PARQUET_ABOVE_LANES: usize = 100_000;

/// Which lane files `aptrial run` writes (`--lanes-format`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LanesFormat {
    /// lanes.csv up to [`AUTO_PARQUET_ABOVE_LANES`] lanes in the trial, lanes.parquet above.
    Auto,
    Csv,
    Parquet,
    Both,
    None,
}

impl LanesFormat {
    /// The lane files a trial of `trial_lanes` lanes (all cohorts) gets, in the order written.
    pub fn files(self, trial_lanes: usize) -> Vec<&'static str> {
        match self {
            LanesFormat::Auto if trial_lanes > AUTO_PARQUET_ABOVE_LANES => vec![LANES_PARQUET],
            LanesFormat::Auto | LanesFormat::Csv => vec![LANES_CSV],
            LanesFormat::Parquet => vec![LANES_PARQUET],
            LanesFormat::Both => vec![LANES_CSV, LANES_PARQUET],
            LanesFormat::None => Vec::new(),
        }
    }
}

/// A file of a result set whose bytes are ready.
pub fn bytes_file<'a>(name: &str, bytes: Vec<u8>) -> (String, FileWriter<'a>) {
    (name.to_string(), Box::new(move |w: &mut dyn Write| w.write_all(&bytes)))
}

/// Every file `aptrial run` may write. A run owns these in its folder: the ones a run does not
/// write this time (traces.csv without `--traces`, the plots with `--no-plots`, report.html
/// without `--report`) are removed with the swap, so no earlier run's file stays beside the new
/// summary. Other files (certificate.json from `aptrial certify`, a user's notes) are left alone.
pub const RUN_FILES: [&str; 17] = [
    "summary.json",
    LANES_CSV,
    LANES_PARQUET,
    "bands.csv",
    "histograms.bin",
    "traces.csv",
    "report.html",
    "cvga.svg",
    "cvga.png",
    "glucose.svg",
    "glucose.png",
    "insulin.svg",
    "insulin.png",
    "risk.svg",
    "risk.png",
    "observer.svg",
    "observer.png",
];

/// Writes every file into `dir` (created if needed) under a temporary name and renames them into
/// place only when all are complete: a failure leaves the folder as it was. Files not in `files`
/// are left alone.
pub fn write_files(dir: &Path, files: Vec<(String, FileWriter)>) -> Result<()> {
    crate::files::write_set(dir, files, &[])
}

/// [`write_files`] for a run's result set: also removes, in the same swap, the [`RUN_FILES`] the
/// set lacks.
pub fn write_run_files(dir: &Path, files: Vec<(String, FileWriter)>) -> Result<()> {
    crate::files::write_set(dir, files, &RUN_FILES)
}

/// [`write_run_files`] with files already written under their temporary names (`staged`).
pub fn write_run_files_staged(
    dir: &Path,
    files: Vec<(String, FileWriter)>,
    staged: Vec<(String, crate::files::Temporary)>,
) -> Result<()> {
    crate::files::write_set_staged(dir, files, staged, &RUN_FILES)
}

/// bands.csv from each cohort's histograms, and for a shard histograms.bin (their counts, for
/// `aptrial merge`); nothing when no cohort has histograms.
pub fn band_files<'a>(
    trial: &'a Trial,
    bands: Vec<Option<&'a CohortBands>>,
    shard: bool,
) -> Vec<(String, FileWriter<'a>)> {
    if bands.iter().all(Option::is_none) {
        return Vec::new();
    }
    let counts = bands.clone();
    let mut files: Vec<(String, FileWriter<'a>)> =
        vec![("bands.csv".to_string(), Box::new(move |w: &mut dyn Write| write_bands(trial, &bands, w)))];
    if shard {
        files.push((
            "histograms.bin".to_string(),
            Box::new(move |w: &mut dyn Write| crate::report::histograms::write(&counts, w)),
        ));
    }
    files
}

/// The result files of a run: summary.json, lanes.csv, bands.csv (when histograms were
/// recorded; a shard also writes their counts, histograms.bin, for `aptrial merge`), traces.csv
/// (when lanes were traced).
pub fn result_files<'a>(trial: &'a Trial, res: &'a RunResult) -> Result<Vec<(String, FileWriter<'a>)>> {
    let json = summary_json(trial, res)?;
    let mut files = vec![
        bytes_file("summary.json", json.into_bytes()),
        ("lanes.csv".to_string(), Box::new(move |w: &mut dyn Write| write_lanes_csv(trial, res, w)) as FileWriter),
    ];
    files.extend(band_files(trial, cohort_bands(res), res.shard.is_some()));
    if res.cohorts.iter().any(|c| !c.traces.is_empty()) {
        files.push(("traces.csv".to_string(), Box::new(move |w: &mut dyn Write| write_traces_csv(trial, res, w))));
    }
    Ok(files)
}

/// Writes the result files into `dir`, all or nothing, replacing an earlier run's.
pub fn write_results(dir: &Path, trial: &Trial, res: &RunResult) -> Result<()> {
    write_run_files(dir, result_files(trial, res)?)
}
