//! `aptrial merge`: the shards of one trial (`aptrial run --shard I/N`) checked to be that trial
//! exactly once (same resolved-trial hash, version, backend and precision; every index 0..N once;
//! complete files), and merged into the files the unsharded run writes, bit for bit: lanes.csv and
//! traces.csv are the shards' rows in lane order, byte for byte; the statistics are computed from
//! the lanes' metrics read back (Rust's shortest round-trip text gives the same f64) in the same
//! order; the histograms are the shards' counts added up.

use crate::error::{Error, Result};
use crate::metrics::bands::CohortBands;
use crate::metrics::columns::Columns;
use crate::metrics::{CvgaZone, LaneMetrics, METRIC_NAMES, idx};
use crate::report::files::FileWriter;
use crate::report::histograms;
use crate::report::output::{self, LANE_COLUMNS, TRACE_COLUMNS};
use crate::report::plots::PlotData;
use crate::report::summary::{CohortSummary, ShardRecord, Summary};
use crate::shard::Shard;
use crate::trial::Trial;
use crate::trial::limits::MAX_SHARDS;
use rayon::prelude::*;
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// One shard folder, read and checked.
struct ShardIn {
    dir: PathBuf,
    summary: Summary,
    record: ShardRecord,
}

/// What one shard's lanes.csv holds, per cohort.
struct ShardLanes {
    /// The byte range of the cohort's rows in the file.
    rows: Vec<Range<u64>>,
    /// Each lane's metrics (None: diverged or too few samples), in lane order (taken into the
    /// columns once read).
    metrics: Vec<Vec<Option<LaneMetrics>>>,
    /// (lane, minute) of each diverged lane.
    diverged: Vec<Vec<(usize, f64)>>,
}

/// The shards of one trial, checked and read: ready to write the merged result.
pub struct Merged {
    /// The merged summary (statistics from every lane; times summed over the shards).
    pub summary: Summary,
    /// Shard folders in index order.
    dirs: Vec<PathBuf>,
    /// Per shard, per cohort: the byte ranges of the cohort's rows in lanes.csv and traces.csv.
    lane_rows: Vec<Vec<Range<u64>>>,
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
        let read: Vec<ShardLanes> = batch.par_iter().map(|s| read_lanes(s, trial)).collect::<Result<_>>()?;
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
        cohorts.push(CohortSummary::new(trial, c, cols.stats()?, diverged, certificate));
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
        trial: trial.clone(),
        cohorts,
    };
    Ok(Merged {
        summary,
        dirs: shards.iter().map(|s| s.dir.clone()).collect(),
        lane_rows: lanes.into_iter().map(|l| l.rows).collect(),
        trace_rows,
        traces_header,
        bands,
        extremes,
    })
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

/// Calls `row` with each line of `path` after its header (without the newline) and the line's
/// byte range; checks the header is `header` (when given) and returns it, and that the file ends
/// with a whole line.
fn scan(
    path: &Path,
    header: Option<&[u8]>,
    mut row: impl FnMut(&str, Range<u64>) -> std::result::Result<(), String>,
) -> Result<Vec<u8>> {
    let f = File::open(path).map_err(|e| bad(path, format!("can't read it: {e}")))?;
    let mut r = BufReader::with_capacity(1 << 20, f);
    let mut line = Vec::new();
    let mut at = 0u64;
    let mut first = Vec::new();
    let mut number = 0usize;
    loop {
        line.clear();
        let n = r.read_until(b'\n', &mut line).map_err(|e| bad(path, format!("can't read it: {e}")))?;
        if n == 0 {
            break;
        }
        number += 1;
        if line.last() != Some(&b'\n') {
            return Err(bad(path, format!("line {number} is cut short (truncated file?)")));
        }
        let range = at..at + n as u64;
        at += n as u64;
        if number == 1 {
            if let Some(h) = header
                && line != h
            {
                return Err(bad(
                    path,
                    format!("its header is not this version's: expected `{}`", String::from_utf8_lossy(h).trim_end()),
                ));
            }
            first = line.clone();
            continue;
        }
        let text = std::str::from_utf8(&line[..n - 1]).map_err(|_| bad(path, format!("line {number}: not UTF-8")))?;
        row(text, range).map_err(|m| bad(path, format!("line {number}: {m}")))?;
    }
    if number == 0 {
        return Err(bad(path, "it is empty (truncated file?)"));
    }
    Ok(first)
}

/// The header line of a CSV file that `names` heads.
fn header_line(names: &[&str]) -> Vec<u8> {
    let mut h = names.join(",").into_bytes();
    h.push(b'\n');
    h
}

/// A shard's lanes.csv: every row of its slice, cohort by cohort, in lane order.
fn read_lanes(s: &ShardIn, trial: &Trial) -> Result<ShardLanes> {
    let path = s.dir.join("lanes.csv");
    let header = header_line(&output::lanes_header());
    let n = trial.cohorts.len();
    let ranges: Vec<Range<usize>> = s.record.lanes.iter().map(|&[a, b]| a..b).collect();
    let mut out = ShardLanes {
        rows: vec![0..0; n],
        metrics: ranges.iter().map(|r| Vec::with_capacity(r.len())).collect(),
        diverged: vec![Vec::new(); n],
    };
    // the next row's (cohort, lane)
    let mut next = (0usize, ranges.first().map_or(0, |r| r.start));
    let skip_done = |next: &mut (usize, usize)| {
        while next.0 < n && next.1 >= ranges[next.0].end {
            next.0 += 1;
            next.1 = ranges.get(next.0).map_or(0, |r| r.start);
        }
    };
    skip_done(&mut next);
    let metric_at = LANE_COLUMNS.len();
    let fields = output::lanes_header().len();
    scan(&path, Some(&header), |line, bytes| {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != fields {
            return Err(format!("expected {fields} fields, found {}", cells.len()));
        }
        let (j, k) = next;
        if j >= n {
            return Err(format!("more rows than the shard's {} lanes", ranges.iter().map(|r| r.len()).sum::<usize>()));
        }
        if cells[0] != j.to_string() || cells[2] != k.to_string() {
            return Err(format!("expected cohort {j} lane {k}, found cohort `{}` lane `{}`", cells[0], cells[2]));
        }
        let status = cells[fields - 1];
        let m = if status == "ok" {
            let mut values = [0.0; METRIC_NAMES.len()];
            for (v, (name, cell)) in values.iter_mut().zip(METRIC_NAMES.iter().zip(&cells[metric_at..])) {
                *v = cell.parse().map_err(|_| format!("{name}: `{cell}` is not a number"))?;
            }
            let zone_cell = cells[fields - 2];
            let zone = CvgaZone::ALL
                .into_iter()
                .find(|z| z.name() == zone_cell)
                .ok_or_else(|| format!("cvga_zone: `{zone_cell}` is not a zone"))?;
            Some(LaneMetrics { values, zone })
        } else if let Some(t) = status.strip_prefix("diverged@") {
            let t: f64 = t.parse().map_err(|_| format!("status: `{status}`: not a minute after diverged@"))?;
            out.diverged[j].push((k, t));
            None
        } else if status == "no-samples" {
            None
        } else {
            return Err(format!("status: expected ok, diverged@<minute> or no-samples, found `{status}`"));
        };
        out.metrics[j].push(m);
        let r = &mut out.rows[j];
        if r.start == r.end {
            *r = bytes.clone();
        }
        r.end = bytes.end;
        next.1 += 1;
        skip_done(&mut next);
        Ok(())
    })?;
    if next.0 < n {
        let got: usize = out.metrics.iter().map(Vec::len).sum();
        let want: usize = ranges.iter().map(|r| r.len()).sum();
        return Err(bad(&path, format!("{got} rows; the shard ran {want} lanes (truncated file?)")));
    }
    Ok(out)
}

/// The shards' histograms added up, per cohort.
fn add_histograms(shards: &[ShardIn], trial: &Trial) -> Result<Vec<Option<CohortBands>>> {
    let grid = crate::sim::band_grid(trial);
    let n = trial.cohorts.len();
    let mut total: Vec<Option<CohortBands>> = vec![None; n];
    for s in shards {
        let path = s.dir.join("histograms.bin");
        let bytes = std::fs::read(&path).map_err(|e| {
            bad(&path, format!("can't read it ({e}): a shard that recorded histograms writes histograms.bin"))
        })?;
        let part = histograms::decode(&bytes, n, grid).map_err(|m| bad(&path, m))?;
        for (t, p) in total.iter_mut().zip(part) {
            match (t.as_mut(), p) {
                (None, p) => *t = p,
                (Some(t), Some(p)) => t.add(&p),
                (Some(_), None) => return Err(bad(&path, "a cohort without histograms that other shards have")),
            }
        }
    }
    if let Some(j) = total.iter().position(|b| b.as_ref().is_some_and(|b| b.inconsistent)) {
        return Err(Error::Usage {
            option: "SHARD_DIR".into(),
            message: format!("cohort {j}'s histograms overflow their 32-bit counters when added up"),
        });
    }
    Ok(total)
}

/// The shards' traces.csv: its header and, per shard and cohort, the byte range of the rows.
/// Each traced lane must have one row per sample up to its divergence.
#[allow(clippy::type_complexity)]
fn read_traces(
    shards: &[ShardIn],
    lanes: &[ShardLanes],
    trial: &Trial,
) -> Result<(Option<Vec<u8>>, Vec<Vec<Range<u64>>>)> {
    let n = trial.cohorts.len();
    let traces = shards[0].record.traces;
    let mut header: Option<(Vec<u8>, PathBuf)> = None;
    let mut rows = vec![vec![0..0; n]; shards.len()];
    let minute = |k: usize| (k * trial.sample_every) as f64 * trial.dt_min;
    for ((s, l), rows) in shards.iter().zip(lanes).zip(rows.iter_mut()) {
        // the traced lanes of this shard, per cohort, and the rows each must have
        let want: Vec<Vec<(usize, usize)>> = (0..n)
            .map(|j| {
                let [a, b] = s.record.lanes[j];
                (a..b.min(traces).max(a))
                    .map(|k| {
                        let died = l.diverged[j].iter().find(|d| d.0 == k).map_or(f64::INFINITY, |d| d.1);
                        (
                            k,
                            (0..trial.samples_per_lane)
                                .position(|i| minute(i) >= died)
                                .unwrap_or(trial.samples_per_lane),
                        )
                    })
                    .collect()
            })
            .collect();
        let path = s.dir.join("traces.csv");
        if want.iter().all(|w| w.iter().all(|&(_, r)| r == 0)) {
            continue;
        }
        let expect = header.as_ref().map(|(h, _)| h.clone());
        // (cohort, position in want[cohort], rows of that lane so far)
        let mut at = (0usize, 0usize, 0usize);
        let skip = |at: &mut (usize, usize, usize)| {
            while at.0 < n && (at.1 >= want[at.0].len() || at.2 >= want[at.0][at.1].1) {
                if at.1 < want[at.0].len() {
                    at.1 += 1;
                    at.2 = 0;
                } else {
                    *at = (at.0 + 1, 0, 0);
                }
            }
        };
        skip(&mut at);
        let got = scan(&path, expect.as_deref(), |line, bytes| {
            let mut cells = line.splitn(3, ',');
            let (c, k) = (cells.next().unwrap_or(""), cells.next().unwrap_or(""));
            if at.0 >= n {
                return Err("more rows than the traced lanes' samples".into());
            }
            let lane = want[at.0][at.1].0;
            if c != at.0.to_string() || k != lane.to_string() {
                return Err(format!("expected cohort {} lane {lane}, found cohort `{c}` lane `{k}`", at.0));
            }
            let r = &mut rows[at.0];
            if r.start == r.end {
                *r = bytes.clone();
            }
            r.end = bytes.end;
            at.2 += 1;
            skip(&mut at);
            Ok(())
        })
        .map_err(|e| match e {
            Error::Results { path, message } if message.starts_with("can't read") => Error::Results {
                path,
                message: format!("{message}: the shard traced lanes (--traces {traces}), so it writes traces.csv"),
            },
            e => e,
        })?;
        if at.0 < n {
            return Err(bad(&path, "fewer rows than the traced lanes' samples (truncated file?)"));
        }
        let prefix = header_line(&TRACE_COLUMNS);
        if !got.starts_with(&prefix[..prefix.len() - 1]) {
            return Err(bad(&path, format!("its header does not start with `{}`", TRACE_COLUMNS.join(","))));
        }
        if header.is_none() {
            header = Some((got, path));
        }
    }
    Ok((header.map(|(h, _)| h), rows))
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
        files.push((
            "lanes.csv".to_string(),
            Box::new(move |w: &mut dyn Write| {
                w.write_all(&header_line(&output::lanes_header()))?;
                self.copy_rows("lanes.csv", &self.lane_rows, w)
            }),
        ));
        if self.bands.iter().any(Option::is_some) {
            let bands: Vec<Option<&CohortBands>> = self.bands.iter().map(Option::as_ref).collect();
            files.push((
                "bands.csv".to_string(),
                Box::new(move |w: &mut dyn Write| output::write_bands(trial, &bands, w)),
            ));
        }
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

    /// What the plots draw.
    pub fn plot_data(&self) -> PlotData {
        PlotData::with_bands(self.summary.clone(), self.extremes.clone(), &self.bands)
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
