//! A shard's files read and checked for `aptrial merge`: lanes.csv (every row of its slice in
//! order, whole lines, each lane's metrics parsed back) or lanes.parquet (the same, row group by
//! row group), traces.csv (every traced sample up to the
//! lane's divergence) and histograms.bin (its checksum and grid), each problem named with the file.

use super::{ShardIn, bad};
use crate::error::{Error, Result};
use crate::metrics::bands::CohortBands;
use crate::metrics::{CvgaZone, LaneMetrics, METRIC_NAMES};
use crate::report::histograms;
use crate::report::lanes_parquet::{LaneStatus, LanesReader};
use crate::report::output::{self, LANE_COLUMNS, LANES_CSV, LANES_PARQUET, TRACE_COLUMNS};
use crate::trial::Trial;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::ops::Range;
use std::path::Path;

/// Per cohort, the byte range of its rows in one shard's file.
pub(super) type ByteRanges = Vec<Range<u64>>;

/// What one shard's lane file holds, per cohort.
pub(super) struct ShardLanes {
    /// The byte range of the cohort's rows in lanes.csv (empty when read from lanes.parquet).
    pub rows: Vec<Range<u64>>,
    /// The cohort's row groups in lanes.parquet (empty when read from lanes.csv).
    pub groups: Vec<Range<usize>>,
    /// Each lane's metrics (None: diverged or too few samples), in lane order (taken into the
    /// columns once read).
    pub metrics: Vec<Vec<Option<LaneMetrics>>>,
    /// (lane, minute) of each diverged lane.
    pub diverged: Vec<Vec<(usize, f64)>>,
}

impl ShardLanes {
    fn new(ranges: &[Range<usize>]) -> ShardLanes {
        let n = ranges.len();
        ShardLanes {
            rows: vec![0..0; n],
            groups: vec![0..0; n],
            metrics: ranges.iter().map(|r| Vec::with_capacity(r.len())).collect(),
            diverged: vec![Vec::new(); n],
        }
    }
}

/// The (cohort, lane) that each next row of a shard's lane file must be: its slice of every
/// cohort in order.
struct Expected<'a> {
    ranges: &'a [Range<usize>],
    at: (usize, usize),
}

impl Expected<'_> {
    fn new(ranges: &[Range<usize>]) -> Expected<'_> {
        let mut e = Expected { ranges, at: (0, ranges.first().map_or(0, |r| r.start)) };
        e.skip_done();
        e
    }

    fn skip_done(&mut self) {
        while self.at.0 < self.ranges.len() && self.at.1 >= self.ranges[self.at.0].end {
            self.at.0 += 1;
            self.at.1 = self.ranges.get(self.at.0).map_or(0, |r| r.start);
        }
    }

    /// The next row's (cohort, lane), or an error when the slice has no more.
    fn peek(&self) -> std::result::Result<(usize, usize), String> {
        if self.at.0 >= self.ranges.len() {
            return Err(format!(
                "more rows than the shard's {} lanes",
                self.ranges.iter().map(|r| r.len()).sum::<usize>()
            ));
        }
        Ok(self.at)
    }

    fn advance(&mut self) {
        self.at.1 += 1;
        self.skip_done();
    }

    fn done(&self) -> bool {
        self.at.0 >= self.ranges.len()
    }
}

/// Calls `row` with each line of `path` after its header (without the newline) and the line's
/// byte range; checks the header is `header` (when given) and returns it, and that the file ends
/// with a whole line.
pub(super) fn scan(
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
pub(super) fn header_line(names: &[&str]) -> Vec<u8> {
    let mut h = names.join(",").into_bytes();
    h.push(b'\n');
    h
}

/// A shard's lanes.csv: every row of its slice, cohort by cohort, in lane order.
pub(super) fn read_lanes(s: &ShardIn) -> Result<ShardLanes> {
    let path = s.dir.join(LANES_CSV);
    let header = header_line(&output::lanes_header());
    let ranges: Vec<Range<usize>> = s.record.lanes.iter().map(|&[a, b]| a..b).collect();
    let mut out = ShardLanes::new(&ranges);
    let mut next = Expected::new(&ranges);
    let metric_at = LANE_COLUMNS.len();
    let fields = output::lanes_header().len();
    scan(&path, Some(&header), |line, bytes| {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != fields {
            return Err(format!("expected {fields} fields, found {}", cells.len()));
        }
        let (j, k) = next.peek()?;
        // the text a shard writes, so the rows copied are the unsharded run's
        if cells[0] != itoa::Buffer::new().format(j) || cells[2] != itoa::Buffer::new().format(k) {
            return Err(format!("expected cohort {j} lane {k}, found cohort `{}` lane `{}`", cells[0], cells[2]));
        }
        let m = match LaneStatus::parse(cells[fields - 1])? {
            LaneStatus::Ok => {
                let mut values = [0.0; METRIC_NAMES.len()];
                for (v, (name, cell)) in values.iter_mut().zip(METRIC_NAMES.iter().zip(&cells[metric_at..])) {
                    *v = cell.parse().map_err(|_| format!("{name}: `{cell}` is not a number"))?;
                }
                let zone_cell = cells[fields - 2];
                let zone =
                    CvgaZone::from_name(zone_cell).ok_or_else(|| format!("cvga_zone: `{zone_cell}` is not a zone"))?;
                Some(LaneMetrics { values, zone })
            }
            LaneStatus::Diverged(t) => {
                out.diverged[j].push((k, t));
                None
            }
            LaneStatus::NoSamples => None,
        };
        out.metrics[j].push(m);
        let r = &mut out.rows[j];
        if r.start == r.end {
            *r = bytes.clone();
        }
        r.end = bytes.end;
        next.advance();
        Ok(())
    })?;
    if !next.done() {
        return Err(short(&path, &out, &ranges, "rows"));
    }
    Ok(out)
}

/// The error for a lane file that ends before the shard's last lane.
fn short(path: &Path, out: &ShardLanes, ranges: &[Range<usize>], what: &str) -> Error {
    let got: usize = out.metrics.iter().map(Vec::len).sum();
    let want: usize = ranges.iter().map(|r| r.len()).sum();
    bad(path, format!("{got} {what}; the shard ran {want} lanes (truncated file?)"))
}

/// A shard's lanes.parquet: every row of its slice, cohort by cohort, in lane order, each row
/// group one cohort's.
pub(super) fn read_lanes_parquet(s: &ShardIn) -> Result<ShardLanes> {
    let path = s.dir.join(LANES_PARQUET);
    let file = LanesReader::open(&path).map_err(|m| bad(&path, m))?;
    let ranges: Vec<Range<usize>> = s.record.lanes.iter().map(|&[a, b]| a..b).collect();
    let mut out = ShardLanes::new(&ranges);
    let mut next = Expected::new(&ranges);
    for g in 0..file.row_groups() {
        let rows = file.read(g).map_err(|m| bad(&path, m))?;
        let j = next.peek().map_err(|m| bad(&path, format!("row group {g}: {m}")))?.0;
        for &lane in &rows.lane {
            let (jj, k) = next.peek().map_err(|m| bad(&path, format!("row group {g}: {m}")))?;
            if rows.cohort != jj || lane != k as i64 {
                return Err(bad(
                    &path,
                    format!("row group {g}: expected cohort {jj} lane {k}, found cohort {} lane {lane}", rows.cohort),
                ));
            }
            next.advance();
        }
        for (k, st) in rows.lane.iter().zip(&rows.status) {
            if let LaneStatus::Diverged(t) = st {
                out.diverged[j].push((*k as usize, *t));
            }
        }
        out.metrics[j].extend(rows.lane_metrics());
        let r = &mut out.groups[j];
        if r.start == r.end {
            *r = g..g;
        }
        r.end = g + 1;
    }
    if !next.done() {
        return Err(short(&path, &out, &ranges, "rows"));
    }
    Ok(out)
}

/// The shards' histograms added up, per cohort.
pub(super) fn add_histograms(shards: &[ShardIn], trial: &Trial) -> Result<Vec<Option<CohortBands>>> {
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
pub(super) fn read_traces(
    shards: &[ShardIn],
    lanes: &[ShardLanes],
    trial: &Trial,
) -> Result<(Option<Vec<u8>>, Vec<ByteRanges>)> {
    let n = trial.cohorts.len();
    let traces = shards[0].record.traces;
    let mut header: Option<Vec<u8>> = None;
    let mut rows = vec![vec![0..0; n]; shards.len()];
    let minute = |k: usize| (k * trial.sample_every) as f64 * trial.dt_min;
    for ((s, l), rows) in shards.iter().zip(lanes).zip(rows.iter_mut()) {
        // the traced lanes of this shard, per cohort, and the rows each must have
        let want: Vec<Vec<(usize, usize)>> = (0..n)
            .map(|j| {
                let [a, b] = s.record.lanes[j];
                (a..b.min(traces).max(a))
                    .map(|k| {
                        // diverged lanes are in lane order
                        let d = &l.diverged[j];
                        let died = d.binary_search_by_key(&k, |x| x.0).map_or(f64::INFINITY, |i| d[i].1);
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
        let expect = header.clone();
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
            if c != itoa::Buffer::new().format(at.0) || k != itoa::Buffer::new().format(lane) {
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
            header = Some(got);
        }
    }
    Ok((header, rows))
}
