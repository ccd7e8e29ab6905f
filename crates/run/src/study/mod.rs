//! `aptrial study`: several trials (or result folders) reported together. A study file lists
//! labelled entries; each entry's trial is run into the study's folder unless a result there
//! already ran the same resolved trial (its `trial_hash`) in the precision asked; then the
//! paper's tables across entries (`tables`), the comparisons of entries on the same virtual
//! patients (`paired`: lane k against lane k), and `study.json`, CSV tables and `study.html`
//! (`page`) in one folder.

pub mod page;
pub mod paired;
pub mod tables;

use crate::error::{Error, Result};
use crate::files::FileWriter;
use crate::metrics::METRIC_NAMES;
use crate::report::output::{self, LANES_CSV};
use crate::report::plots::{self, PlotData};
use crate::report::summary::Summary;
use crate::run::{Engine, RunOptions};
use crate::trial::{Overrides, Trial};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Entries a study may list.
pub const MAX_ENTRIES: usize = 32;
/// Comparisons a study may list.
pub const MAX_COMPARISONS: usize = 32;
/// Characters of a label or a name.
pub const MAX_LABEL: usize = 40;
/// Lanes per cohort a comparison reads (two columns of 8 bytes per compared metric and lane).
pub const MAX_COMPARED_LANES: usize = 2_000_000;
/// The metrics a comparison tests when its `metrics` is not given.
pub const DEFAULT_COMPARED: [&str; 10] =
    ["tir_pct", "tbr70_pct", "tbr54_pct", "tar180_pct", "mean_mg_dl", "cv_pct", "lbgi", "hbgi", "titr_pct", "gri"];

/// The study file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub entries: Vec<EntryFile>,
    #[serde(default)]
    pub comparisons: Vec<ComparisonFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EntryFile {
    pub label: String,
    /// A trial file, relative to the study file's folder: run (or its earlier result reused).
    pub trial: Option<PathBuf>,
    /// A results folder `aptrial run` wrote, relative to the study file's folder: read as is.
    pub results: Option<PathBuf>,
    /// Its cohorts are rows of the paper's tables [default: true].
    pub tables: Option<bool>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComparisonFile {
    /// The entry compared against (the baseline).
    pub a: String,
    /// The entry compared (differences are b − a).
    pub b: String,
    /// Metric names from lanes.csv [default: `DEFAULT_COMPARED`].
    pub metrics: Option<Vec<String>>,
    /// Compare entries whose lanes are not the same patients, by Welch's unpaired test, and say
    /// so [default: false: such a comparison is an error].
    #[serde(default)]
    pub unpaired: bool,
}

/// Where an entry's results come from.
#[derive(Clone, Debug)]
pub enum Source {
    Trial(Box<Trial>),
    Results,
}

/// A checked entry.
#[derive(Clone, Debug)]
pub struct Entry {
    pub label: String,
    /// The folder its results are (or will be) in.
    pub dir: PathBuf,
    pub source: Source,
    /// Rows of the paper's tables.
    pub tables: bool,
}

/// A checked comparison: entry positions and metric positions in `METRIC_NAMES`.
#[derive(Clone, Debug)]
pub struct Comparison {
    pub a: usize,
    pub b: usize,
    pub metrics: Vec<usize>,
    pub unpaired: bool,
}

/// A checked study file.
#[derive(Clone, Debug)]
pub struct Study {
    pub path: PathBuf,
    /// The study's folder (its files; the trials' runs under runs/).
    pub out: PathBuf,
    pub name: String,
    pub description: String,
    pub entries: Vec<Entry>,
    pub comparisons: Vec<Comparison>,
}

fn bad(path: &Path, field: String, message: impl Into<String>) -> Error {
    Error::Study { path: path.to_path_buf(), field, message: message.into() }
}

/// A label's folder name: letters, digits, `-`, `_` and `.` kept, anything else `_`.
pub fn folder_name(label: &str) -> String {
    label.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect()
}

fn check_label(path: &Path, field: String, s: &str) -> Result<()> {
    if s.trim().is_empty() || s.chars().count() > MAX_LABEL || s.chars().any(char::is_control) {
        return Err(bad(path, field, format!("expected 1 to {MAX_LABEL} printable characters, found `{s}`")));
    }
    Ok(())
}

impl Study {
    /// Reads and checks the study file at `path`; entries' folders under `out` (trials; default
    /// `results/<name>/`) or as given (results). Every trial file is loaded and resolved here,
    /// with `ov` (lanes, seed) over each, before anything runs; results entries are as they were
    /// run.
    pub fn load(path: &Path, out: Option<&Path>, ov: &Overrides) -> Result<Study> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| bad(path, "(file)".into(), format!("can't read the study file: {e}")))?;
        let file: StudyFile = toml::from_str(&text).map_err(|e| {
            let at = e.span().map(|s| text[..s.start].lines().count().max(1)).unwrap_or(0);
            bad(path, format!("line {at}"), e.message().to_string())
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        check_label(path, "name".into(), &file.name)?;
        let out = out.map_or_else(|| Path::new("results").join(folder_name(&file.name)), Path::to_path_buf);
        if file.description.len() > 4096 {
            return Err(bad(path, "description".into(), "expected at most 4096 bytes"));
        }
        if !(1..=MAX_ENTRIES).contains(&file.entries.len()) {
            return Err(bad(
                path,
                "entries".into(),
                format!("expected 1 to {MAX_ENTRIES} entries, found {}", file.entries.len()),
            ));
        }
        let mut entries: Vec<Entry> = Vec::new();
        for (i, e) in file.entries.iter().enumerate() {
            let field = |f: &str| format!("entries[{i}].{f}");
            check_label(path, field("label"), &e.label)?;
            if let Some(j) = entries.iter().position(|x| x.label == e.label) {
                return Err(bad(path, field("label"), format!("`{}` is also entries[{j}]'s label", e.label)));
            }
            if let Some(j) = entries.iter().position(|x| folder_name(&x.label) == folder_name(&e.label)) {
                return Err(bad(
                    path,
                    field("label"),
                    format!("`{}` and entries[{j}]'s `{}` name the same folder", e.label, entries[j].label),
                ));
            }
            let (dir, source) = match (&e.trial, &e.results) {
                (Some(t), None) => {
                    let file = base.join(t);
                    if !file.is_file() {
                        return Err(bad(path, field("trial"), format!("{}: no such trial file", file.display())));
                    }
                    let trial = Trial::load(&file, ov)?;
                    (out.join("runs").join(folder_name(&e.label)), Source::Trial(Box::new(trial)))
                }
                (None, Some(r)) => {
                    let dir = base.join(r);
                    if !dir.join("summary.json").is_file() {
                        return Err(bad(
                            path,
                            field("results"),
                            format!("{}: not a results folder (no summary.json)", dir.display()),
                        ));
                    }
                    (dir, Source::Results)
                }
                _ => return Err(bad(path, format!("entries[{i}]"), "expected exactly one of `trial` and `results`")),
            };
            entries.push(Entry { label: e.label.clone(), dir, source, tables: e.tables.unwrap_or(true) });
        }
        if file.comparisons.len() > MAX_COMPARISONS {
            return Err(bad(path, "comparisons".into(), format!("expected at most {MAX_COMPARISONS} comparisons")));
        }
        let mut comparisons = Vec::new();
        for (i, c) in file.comparisons.iter().enumerate() {
            let find = |f: &str, label: &str| {
                entries.iter().position(|e| e.label == label).ok_or_else(|| {
                    bad(path, format!("comparisons[{i}].{f}"), format!("`{label}` is not an entry's label"))
                })
            };
            let (a, b) = (find("a", &c.a)?, find("b", &c.b)?);
            if a == b {
                return Err(bad(path, format!("comparisons[{i}].b"), "expected another entry than `a`"));
            }
            let names: Vec<String> = match &c.metrics {
                Some(m) => m.clone(),
                None => DEFAULT_COMPARED.iter().map(|s| s.to_string()).collect(),
            };
            if names.is_empty() || names.len() > METRIC_NAMES.len() {
                return Err(bad(
                    path,
                    format!("comparisons[{i}].metrics"),
                    format!("expected 1 to {} metrics", METRIC_NAMES.len()),
                ));
            }
            let metrics = names
                .iter()
                .map(|n| {
                    METRIC_NAMES.iter().position(|m| m == n).ok_or_else(|| {
                        bad(
                            path,
                            format!("comparisons[{i}].metrics"),
                            format!("`{n}` is not a metric; expected one of {}", METRIC_NAMES.join(", ")),
                        )
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            comparisons.push(Comparison { a, b, metrics, unpaired: c.unpaired });
        }
        Ok(Study {
            path: path.to_path_buf(),
            out,
            name: file.name,
            description: file.description,
            entries,
            comparisons,
        })
    }
}

/// What one entry contributes: its summary, its figures' data, whether it was run now.
pub struct Loaded {
    pub summary: Summary,
    pub plots: PlotData,
    pub ran: bool,
}

/// Whether `dir` holds a result of `trial` in `opts`' precision with its lanes.csv and bands.csv.
fn reusable(dir: &Path, trial: &Trial, opts: &RunOptions) -> bool {
    let Ok(s) = Summary::read(&dir.join("summary.json")) else { return false };
    s.trial_hash == trial.hash()
        && s.precision == opts.precision
        && s.shard.is_none()
        && s.lane_files.iter().any(|f| f == LANES_CSV)
        && dir.join(LANES_CSV).is_file()
        && dir.join("bands.csv").is_file()
}

/// Runs `trial` into `dir` as `aptrial run --lanes-format csv` would (its files, its
/// `traced_lanes` traced, the plots).
fn run_entry(trial: &Trial, engine: &Engine, opts: &RunOptions, dir: &Path) -> Result<()> {
    let recording = crate::sim::Recording { traces: trial.traced_lanes, ..opts.recording };
    let opts = RunOptions { recording, ..*opts };
    let (res, staged) = crate::stream::run_into(
        trial,
        engine,
        &opts,
        dir,
        crate::stream::CHUNK_LANES,
        output::LanesFormat::Csv,
        &|_| {},
    )?;
    let mut files: Vec<(String, FileWriter<'_>)> = res.files()?;
    let figures = plots::draw_all(&res.plot_data())?;
    files.extend(plots::plot_files(&figures)?.into_iter().map(|(n, b)| output::bytes_file(&n, b)));
    output::write_run_files_staged(dir, files, staged)
}

/// Each entry's results: reused, run now (on `engine`, lazily opened by `open`), or read from
/// its folder; `progress` is told each entry's label and whether it runs.
pub fn gather(
    study: &Study,
    opts: &RunOptions,
    open: &mut dyn FnMut() -> Result<Engine>,
    progress: &mut dyn FnMut(&str, bool),
) -> Result<Vec<Loaded>> {
    let mut engine: Option<Engine> = None;
    let mut out = Vec::with_capacity(study.entries.len());
    for e in &study.entries {
        let mut ran = false;
        if let Source::Trial(t) = &e.source
            && !reusable(&e.dir, t, opts)
        {
            progress(&e.label, true);
            if engine.is_none() {
                engine = Some(open()?);
            }
            if let Some(engine) = &engine {
                run_entry(t, engine, opts, &e.dir)?;
            }
            ran = true;
        } else {
            progress(&e.label, false);
        }
        let summary = Summary::read(&e.dir.join("summary.json"))?;
        let plots = PlotData::load(&e.dir)?;
        out.push(Loaded { summary, plots, ran });
    }
    Ok(out)
}

/// The files a study writes whatever its entries (its figures aside: `page::is_figure_file`).
const STUDY_FILES: [&str; 2] = ["study.json", "study.html"];

/// The study's files, written into its folder all or nothing: study.json, the CSV tables, the
/// figures' SVGs and study.html. Files of an earlier study in the folder that this one does not
/// write (the figures of an entry since renamed or removed) are removed in the same swap; the
/// entries' run folders (`runs/`) and any other file are left alone.
pub fn write(study: &Study, loaded: &[Loaded]) -> Result<tables::StudyDoc> {
    let doc = tables::StudyDoc::of(study, loaded)?;
    let figures = page::figures(study, loaded)?;
    let mut files: Vec<(String, FileWriter<'_>)> = Vec::new();
    let json = serde_json::to_string_pretty(&doc).map_err(|e| Error::Internal { what: format!("study.json: {e}") })?;
    files.push(output::bytes_file(STUDY_FILES[0], json.into_bytes()));
    for (name, text) in doc.csv_files() {
        files.push(output::bytes_file(name, text.into_bytes()));
    }
    for f in &figures {
        files.push(output::bytes_file(&format!("{}.svg", f.name), f.svg.clone().into_bytes()));
    }
    files.push(output::bytes_file(STUDY_FILES[1], page::html(&doc, &figures).into_bytes()));
    let owned = owned_files(&study.out);
    let owned: Vec<&str> = owned.iter().map(String::as_str).collect();
    crate::files::write_set(&study.out, files, &owned)?;
    Ok(doc)
}

/// The files in `dir` that a study writes (an earlier study's among them): its fixed files, its
/// CSV tables and its figures. None when `dir` does not exist yet.
fn owned_files(dir: &Path) -> Vec<String> {
    let Ok(list) = std::fs::read_dir(dir) else { return Vec::new() };
    list.filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| {
            STUDY_FILES.contains(&n.as_str()) || tables::CSV_FILES.contains(&n.as_str()) || page::is_figure_file(n)
        })
        .collect()
}
