//! `aptrial merge`: the shards of one trial (`aptrial run --shard I/N`) checked to be that trial
//! exactly once (same resolved-trial hash, version, backend and precision; every index 0..N once;
//! complete files), and merged into the files the unsharded run writes, bit for bit: lanes.csv and
//! traces.csv are the shards' rows in lane order, byte for byte; lanes.parquet their row groups
//! re-encoded by the run's writer (the file depends on the rows alone); the statistics are computed from
//! the lanes' metrics read back (Rust's shortest round-trip text gives the same f64) in the same
//! order; the histograms (and the daily-TIR histograms in their summaries) are the shards' counts
//! added up.

mod shard_files;

use shard_files::{ShardLanes, add_histograms, header_line, read_lanes, read_lanes_parquet, read_traces};

use crate::error::{Error, Result};
use crate::files::{FileWriter, Temporary};
use crate::metrics::bands::CohortBands;
use crate::metrics::columns::Columns;
use crate::metrics::days::{DAY_TIR_BINS, DailyTir};
use crate::metrics::idx;
use crate::report::lanes_parquet::{LanesReader, LanesWriter};
use crate::report::output::{self, LANES_CSV, LANES_PARQUET};
use crate::report::plots::PlotData;
use crate::report::plots::observer::ObserverTrace;
use crate::report::plots::read_observer;
use crate::report::summary::{CohortSummary, ShardRecord, Summary};
use crate::shard::Shard;
use crate::trial::limits::MAX_SHARDS;
use rayon::prelude::*;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// One shard folder, read and checked.
struct ShardIn {
    dir: PathBuf,
    summary: Summary,
    record: ShardRecord,
}

/// The shards of one trial, checked and read: ready to write the merged result.
pub struct Merged {
    /// The merged summary (statistics from every lane; times summed over the shards).
    pub summary: Summary,
    /// Shard folders in index order.
    dirs: Vec<PathBuf>,
    /// Per shard, per cohort: the byte ranges of the cohort's rows in lanes.csv and traces.csv,
    /// and its row groups in lanes.parquet.
    lane_rows: Vec<Vec<Range<u64>>>,
    lane_groups: Vec<Vec<Range<usize>>>,
    trace_rows: Vec<Vec<Range<u64>>>,
    /// traces.csv's header line (with its newline), when lanes were traced.
    traces_header: Option<Vec<u8>>,
    /// The cohorts' added-up histograms, when recorded.
    pub bands: Vec<Option<CohortBands>>,
    /// Per cohort, the (min, max) glucose of every lane with metrics (the CVGA's points).
    extremes: Vec<Vec<(f64, f64)>>,
}

fn bad(dir: &Path, message: impl Into<String>) -> Error {
    Error::Results { path: dir.to_path_buf(), message: message.into() }
}

/// Reads and checks the shard folders `dirs` (in any order) and everything the merged result
/// needs. Every problem is bad input (exit code 2) naming the shard folder; nothing is written
/// but the metric columns' scratch files in `scratch` (an existing folder: the merged result's),
/// removed before this returns. A few shards' lanes are held at a time, the columns read back
/// one at a time: the merge's memory grows with the shards' size, not their number (the CVGA's
/// 16 bytes a lane aside).
pub fn merge(dirs: &[PathBuf], scratch: &Path) -> Result<Merged> {
    if dirs.is_empty() || dirs.len() > MAX_SHARDS {
        return Err(Error::Usage {
            option: "SHARD_DIR".into(),
            message: format!("expected 1 to {MAX_SHARDS} shard folders, found {}", dirs.len()),
        });
    }
    let shards = dirs.par_iter().map(|d| read_shard(d)).collect::<Result<Vec<_>>>()?;
    let shards = order(shards)?;
    let first = &shards[0];
    let trial = &first.summary.trial;
    let n = trial.cohorts.len();
    let mut columns: Vec<Columns> = (0..n).map(|j| Columns::new(scratch, j)).collect::<Result<_>>()?;
    let mut extremes: Vec<Vec<(f64, f64)>> = vec![Vec::new(); n];
    let mut diverged: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    // as many shards read at once as there are threads, their metrics pushed in shard order
    let mut lanes: Vec<ShardLanes> = Vec::with_capacity(shards.len());
    for batch in shards.chunks(rayon::current_num_threads().max(1)) {
        let read: Vec<ShardLanes> = batch.par_iter().map(read_lane_files).collect::<Result<_>>()?;
        for mut l in read {
            for j in 0..n {
                let m = std::mem::take(&mut l.metrics[j]);
                columns[j].push(&m)?;
                extremes[j].extend(m.iter().flatten().map(|m| (m.values[idx::MIN], m.values[idx::MAX])));
                diverged[j].extend(l.diverged[j].iter().copied());
            }
            lanes.push(l);
        }
    }
    let bands = if first.record.bands { add_histograms(&shards, trial)? } else { vec![None; n] };
    let (traces_header, trace_rows) = read_traces(&shards, &lanes, trial)?;

    let mut cohorts = Vec::with_capacity(n);
    for ((j, c), (cols, diverged)) in trial.cohorts.iter().enumerate().zip(columns.into_iter().zip(diverged)) {
        let certificate = first.summary.cohorts.get(j).and_then(|s| s.certificate_check.clone());
        let mut stats = cols.stats()?;
        // the shards' daily-TIR histograms added up
        let mut days = vec![0u64; DAY_TIR_BINS];
        for s in &shards {
            if let Some(d) = s.summary.cohorts.get(j).and_then(|c| c.stats.daily_tir.as_ref()) {
                for (a, b) in days.iter_mut().zip(d.histogram()) {
                    *a += b;
                }
            }
        }
        stats.daily_tir = DailyTir::of(&days);
        cohorts.push(CohortSummary::new(trial, c, stats, diverged, certificate));
    }
    let sum = |f: fn(&Summary) -> f64| shards.iter().map(|s| f(&s.summary)).sum::<f64>();
    let summary = Summary {
        aptrial_version: first.summary.aptrial_version.clone(),
        backend: first.summary.backend,
        backend_note: first.summary.backend_note.clone(),
        precision: first.summary.precision,
        adapter: first.summary.adapter.clone(),
        gpu: None,
        threads: first.summary.threads,
        setup_time_s: sum(|s| s.setup_time_s),
        wall_time_s: sum(|s| s.wall_time_s),
        trial_hash: first.summary.trial_hash.clone(),
        shard: None,
        merged_shards: Some(shards.len()),
        lane_files: first.summary.lane_files.clone(),
        trial: trial.clone(),
        cohorts,
    };
    Ok(Merged {
        summary,
        dirs: shards.iter().map(|s| s.dir.clone()).collect(),
        lane_groups: lanes.iter().map(|l| l.groups.clone()).collect(),
        lane_rows: lanes.into_iter().map(|l| l.rows).collect(),
        trace_rows,
        traces_header,
        bands,
        extremes,
    })
}

/// A shard's lane files, read and checked: lanes.csv when it has one (its rows are copied),
/// and lanes.parquet (its row groups re-encoded into the merged file).
fn read_lane_files(s: &ShardIn) -> Result<ShardLanes> {
    let files = &s.summary.lane_files;
    let (csv, parquet) = (files.iter().any(|f| f == LANES_CSV), files.iter().any(|f| f == LANES_PARQUET));
    match (csv, parquet) {
        (true, false) => read_lanes(s),
        (false, true) => read_lanes_parquet(s),
        (true, true) => {
            let groups = read_lanes_parquet(s)?.groups;
            Ok(shard_files::ShardLanes { groups, ..read_lanes(s)? })
        }
        (false, false) => Err(bad(
            &s.dir,
            format!("its summary.json lists no lane file ({files:?}): the merge needs lanes.csv or lanes.parquet"),
        )),
    }
}

/// A shard folder's summary and shard record.
fn read_shard(dir: &Path) -> Result<ShardIn> {
    if !dir.is_dir() {
        return Err(bad(dir, "not a folder; expected a shard folder written by `aptrial run --shard I/N`"));
    }
    let summary = Summary::read(&dir.join("summary.json"))?;
    let record = summary.shard.clone().ok_or_else(|| {
        bad(
            dir,
            "its summary.json is not a shard's (no `shard` record): expected the output of `aptrial run --shard I/N`",
        )
    })?;
    if summary.trial_hash.is_empty() {
        return Err(bad(dir, "its summary.json has no trial_hash"));
    }
    Ok(ShardIn { dir: dir.to_path_buf(), summary, record })
}

/// Checks that the shards are one trial's, each index once and none missing; returns them in
/// index order.
fn order(shards: Vec<ShardIn>) -> Result<Vec<ShardIn>> {
    let first = &shards[0];
    let (s0, r0) = (&first.summary, &first.record);
    for s in &shards[1..] {
        let (si, ri) = (&s.summary, &s.record);
        let differs = |what: &str, a: String, b: String| {
            bad(&s.dir, format!("{what} {a} differs from {}'s {b}: not a shard of the same run", first.dir.display()))
        };
        if si.trial_hash != s0.trial_hash {
            return Err(differs(
                "its trial hash (a different trial file, seed or lane count)",
                si.trial_hash.clone(),
                s0.trial_hash.clone(),
            ));
        }
        if si.aptrial_version != s0.aptrial_version {
            return Err(differs("its aptrial version", si.aptrial_version.clone(), s0.aptrial_version.clone()));
        }
        if si.precision != s0.precision {
            return Err(differs("its precision", si.precision.name().into(), s0.precision.name().into()));
        }
        if si.backend != s0.backend {
            return Err(differs(
                "its backend (results of two backends agree only within float tolerance)",
                si.backend.name().into(),
                s0.backend.name().into(),
            ));
        }
        if ri.count != r0.count {
            return Err(differs("its shard count", ri.count.to_string(), r0.count.to_string()));
        }
        if si.lane_files != s0.lane_files {
            return Err(differs("its lane files", format!("{:?}", si.lane_files), format!("{:?}", s0.lane_files)));
        }
        if (ri.bands, ri.traces) != (r0.bands, r0.traces) {
            let rec = |r: &ShardRecord| format!("(histograms {}, --traces {})", r.bands, r.traces);
            return Err(differs("what it recorded", rec(ri), rec(r0)));
        }
    }
    let count = r0.count;
    if count == 0 || count > MAX_SHARDS {
        return Err(bad(&first.dir, format!("its shard count {count} is not in [1, {MAX_SHARDS}]")));
    }
    let mut at: Vec<Option<usize>> = vec![None; count];
    for (i, s) in shards.iter().enumerate() {
        let k = s.record.index;
        if k >= count {
            return Err(bad(&s.dir, format!("shard index {k} is not below its count {count}")));
        }
        if let Some(j) = at[k] {
            return Err(bad(
                &s.dir,
                format!("shard {k}/{count} is given twice: here and in {}", shards[j].dir.display()),
            ));
        }
        at[k] = Some(i);
    }
    let missing: Vec<String> =
        at.iter().enumerate().filter(|(_, a)| a.is_none()).map(|(k, _)| format!("{k}/{count}")).collect();
    if !missing.is_empty() {
        let shown = missing.iter().take(20).cloned().collect::<Vec<_>>().join(", ");
        let more = if missing.len() > 20 { format!(" and {} more", missing.len() - 20) } else { String::new() };
        return Err(Error::Usage {
            option: "SHARD_DIR".into(),
            message: format!(
                "{} of {count} shards missing: {shown}{more} (the shards given are in {} and others)",
                missing.len(),
                first.dir.display()
            ),
        });
    }
    let mut slots: Vec<Option<ShardIn>> = shards.into_iter().map(Some).collect();
    let ordered: Vec<ShardIn> = at.iter().filter_map(|i| i.and_then(|i| slots[i].take())).collect();
    let trial = &ordered[0].summary.trial;
    for s in &ordered {
        let want: Vec<[usize; 2]> =
            Shard { index: s.record.index, count }.ranges(trial).into_iter().map(|r| [r.start, r.end]).collect();
        if s.record.lanes != want {
            return Err(bad(
                &s.dir,
                format!("its lanes {:?} are not shard {}/{count}'s {want:?}", s.record.lanes, s.record.index),
            ));
        }
    }
    Ok(ordered)
}

/// Copies the byte range `r` of `path` to `w`.
fn copy_range(path: &Path, r: &Range<u64>, w: &mut dyn Write) -> std::io::Result<()> {
    if r.start >= r.end {
        return Ok(());
    }
    let mut f = File::open(path)?;
    f.seek(SeekFrom::Start(r.start))?;
    let copied = std::io::copy(&mut (&mut f).take(r.end - r.start), w)?;
    if copied != r.end - r.start {
        return Err(std::io::Error::other(format!("{} changed while being merged", path.display())));
    }
    Ok(())
}

impl Merged {
    /// The merged result files: summary.json, lanes.csv, bands.csv (with histograms), traces.csv
    /// (with traced lanes): what the unsharded run writes.
    pub fn files(&self) -> Result<Vec<(String, FileWriter<'_>)>> {
        let trial = &self.summary.trial;
        let mut files = vec![output::bytes_file("summary.json", self.summary.to_json()?.into_bytes())];
        if self.summary.lane_files.iter().any(|f| f == LANES_CSV) {
            files.push((
                LANES_CSV.to_string(),
                Box::new(move |w: &mut dyn Write| {
                    w.write_all(&header_line(&output::lanes_header()))?;
                    self.copy_rows(LANES_CSV, &self.lane_rows, w)
                }),
            ));
        }
        files.extend(output::band_files(trial, self.bands.iter().map(Option::as_ref).collect(), false));
        if let Some(h) = &self.traces_header {
            files.push((
                "traces.csv".to_string(),
                Box::new(move |w: &mut dyn Write| {
                    w.write_all(h)?;
                    self.copy_rows("traces.csv", &self.trace_rows, w)
                }),
            ));
        }
        Ok(files)
    }

    /// lanes.parquet, when the shards wrote it, under its temporary name in `out` (to be staged
    /// in the swap with [`Merged::files`]): cohort by cohort, each shard's row groups of the
    /// cohort read and pushed through the writer a run uses, so the row groups fall where the
    /// unsharded run's do and the bytes are its bytes.
    pub fn staged(&self, out: &Path) -> Result<Vec<(String, Temporary)>> {
        if !self.summary.lane_files.iter().any(|f| f == LANES_PARQUET) {
            return Ok(Vec::new());
        }
        let mut tmp = Temporary::create(out, LANES_PARQUET)?;
        let wrap = |path: &Path, source| Error::Write { path: path.to_path_buf(), source };
        let mut w = LanesWriter::new(tmp.take_file()?, true).map_err(|e| wrap(tmp.path(), e))?;
        for j in 0..self.summary.trial.cohorts.len() {
            for (dir, groups) in self.dirs.iter().zip(&self.lane_groups) {
                let path = dir.join(LANES_PARQUET);
                let reader = LanesReader::open(&path).map_err(|m| bad(&path, m))?;
                for g in groups[j].clone() {
                    w.push(reader.read(g).map_err(|m| bad(&path, m))?).map_err(|e| wrap(tmp.path(), e))?;
                }
            }
        }
        let file = w.finish().map_err(|e| wrap(tmp.path(), e))?;
        tmp.restore_file(file);
        Ok(vec![(LANES_PARQUET.to_string(), tmp)])
    }

    /// Cohort by cohort, each shard's rows of the cohort.
    fn copy_rows(&self, name: &str, rows: &[Vec<Range<u64>>], w: &mut dyn Write) -> std::io::Result<()> {
        let cohorts = self.summary.trial.cohorts.len();
        for j in 0..cohorts {
            for (dir, r) in self.dirs.iter().zip(rows) {
                copy_range(&dir.join(name), &r[j], w)?;
            }
        }
        Ok(())
    }

    /// What the plots draw (the observer figure's traces: each cohort's lowest traced lane over
    /// the shards' traces.csv, the unsharded run's first).
    pub fn plot_data(&self) -> Result<PlotData> {
        let bands: Vec<Option<&CohortBands>> = self.bands.iter().map(Option::as_ref).collect();
        let mut d = PlotData::with_bands(self.summary.clone(), self.extremes.clone(), &bands);
        if self.traces_header.is_some() {
            let mut first: Vec<Option<ObserverTrace>> = vec![None; self.summary.cohorts.len()];
            // a shard without traced lanes wrote no traces.csv
            for dir in self.dirs.iter().filter(|d| d.join("traces.csv").is_file()) {
                for o in read_observer(&dir.join("traces.csv"), &self.summary)? {
                    let j = o.cohort;
                    if first[j].as_ref().is_none_or(|f| o.lane < f.lane) {
                        first[j] = Some(o);
                    }
                }
            }
            d.observer = first.into_iter().flatten().collect();
        }
        Ok(d)
    }

    /// Whether the shards recorded histograms (the plots need them).
    pub fn has_bands(&self) -> bool {
        self.bands.iter().any(Option::is_some)
    }

    /// The shard folders, in index order.
    pub fn shard_dirs(&self) -> &[PathBuf] {
        &self.dirs
    }
}
