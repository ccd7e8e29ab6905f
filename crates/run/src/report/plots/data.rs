//! What the plots draw, gathered once: from a finished run in memory, or read back from a
//! results folder (summary.json, lanes.csv, bands.csv), so `aptrial report DIR` draws the same
//! figures `aptrial run` did.

use crate::error::{Error, Result};
use crate::metrics::bands::{BAND_PERCENTILES, BandRow, insulin_bucket_u_per_h};
use crate::metrics::stats::Summary;
use crate::metrics::{CvgaZone, idx};
use crate::parts::units::GLUCOSE_MAX_MG_DL;
use crate::report::lanes_parquet::LanesReader;
use crate::report::output::{LANES_CSV, LANES_PARQUET, bands_header};
use crate::report::plots::observer::{self, ObserverTrace};
use crate::report::summary::{self, within};
use crate::run::RunResult;
use crate::trial::Trial;
use crate::trial::limits::{DAY_MIN, MAX_PUMP_U_PER_H};
use std::path::Path;

/// Everything the figures show.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotData {
    pub title: String,
    pub duration_min: f64,
    /// (time, carbohydrate grams) of each meal.
    pub meals: Vec<(f64, f64)>,
    /// The daily meal plan's windows, each day's of each plan meal ([`PlanWindows::of`]).
    pub plan: PlanWindows,
    pub cohorts: Vec<PlotCohort>,
    /// The first traced lane of each observer's cohort (empty without traces).
    pub observer: Vec<ObserverTrace>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct PlotCohort {
    pub label: String,
    /// (min, max) glucose of every lane with metrics, mg/dL, in lane order.
    pub extremes: Vec<(f64, f64)>,
    /// Lanes per CVGA zone, `CvgaZone::ALL` order.
    pub zones: [usize; 9],
    pub lbgi: Option<Summary>,
    pub hbgi: Option<Summary>,
    /// Percentile bands over time (empty when no histograms were recorded).
    pub bands: Vec<BandRow>,
    pub diverged: usize,
}

impl PlotCohort {
    /// Shares (%) of the five CVGA letters A–E (the B, C and D zones pooled).
    pub fn letter_shares(&self) -> [f64; 5] {
        let n: usize = self.zones.iter().sum();
        let mut letters = [0usize; 5];
        for (z, c) in CvgaZone::ALL.iter().zip(self.zones) {
            letters[letter(*z)] += c;
        }
        letters.map(|c| if n > 0 { 100.0 * c as f64 / n as f64 } else { 0.0 })
    }
}

/// A = 0 … E = 4.
pub fn letter(z: CvgaZone) -> usize {
    use CvgaZone::*;
    match z {
        A => 0,
        LowerB | B | UpperB => 1,
        LowerC | UpperC => 2,
        LowerD | UpperD => 3,
        E => 4,
    }
}

impl PlotData {
    /// From a finished run.
    pub fn from_run(trial: &Trial, res: &RunResult) -> PlotData {
        let extremes = res
            .cohorts
            .iter()
            .map(|r| r.metrics.iter().flatten().map(|m| (m.values[idx::MIN], m.values[idx::MAX])).collect())
            .collect();
        let mut d =
            PlotData::with_bands(summary::Summary::of(trial, res), extremes, &crate::report::output::cohort_bands(res));
        d.observer = observer::from_cohorts(trial, &res.cohorts);
        d
    }

    /// From the files `aptrial run` wrote into `dir` (lanes.csv, or lanes.parquet when the run
    /// wrote no lanes.csv); bands.csv is optional (a run with `--no-plots` records no histograms).
    pub fn load(dir: &Path) -> Result<PlotData> {
        let summary = summary::Summary::read(&dir.join("summary.json"))?;
        let duration = summary.trial.duration_min;
        let n = summary.cohorts.len();
        let mut extremes: Vec<Vec<(f64, f64)>> = vec![Vec::new(); n];
        let has = |f: &str| summary.lane_files.iter().any(|x| x == f);
        if has(LANES_CSV) {
            read_csv(&dir.join(LANES_CSV), &["cohort", "min_mg_dl", "max_mg_dl", "status"], |v| {
                let c: usize = v[0].parse().map_err(|_| format!("cohort `{}` is not an index", v[0]))?;
                if v[3] == "ok" {
                    let e = extremes.get_mut(c).ok_or_else(|| format!("cohort {c} is not in summary.json"))?;
                    e.push((glucose(v[1])?, glucose(v[2])?));
                }
                Ok(())
            })?;
        } else if has(LANES_PARQUET) {
            let path = dir.join(LANES_PARQUET);
            let file = LanesReader::open(&path).map_err(|m| results_err(&path, m))?;
            for g in 0..file.row_groups() {
                let (c, points) = file.extremes(g).map_err(|m| results_err(&path, m))?;
                let e = extremes
                    .get_mut(c)
                    .ok_or_else(|| results_err(&path, format!("cohort {c} is not in summary.json")))?;
                for (lo, hi) in points {
                    let ok = |v: f64| glucose_mg_dl(v).map_err(|m| results_err(&path, format!("row group {g}: {m}")));
                    e.push((ok(lo)?, ok(hi)?));
                }
            }
        } else {
            return Err(results_err(
                &dir.join("summary.json"),
                "the run wrote no lane file (--lanes-format none): the CVGA needs each lane's min and max glucose",
            ));
        }
        let mut bands: Vec<Vec<BandRow>> = vec![Vec::new(); n];
        let bands_path = dir.join("bands.csv");
        if bands_path.exists() {
            let header = bands_header();
            let cols: Vec<&str> = header.iter().map(String::as_str).collect();
            let k = BAND_PERCENTILES.len();
            read_csv(&bands_path, &cols, |v| {
                let c: usize = v[0].parse().map_err(|_| format!("cohort `{}` is not an index", v[0]))?;
                let mut q = [0.0; 10];
                for (j, x) in q.iter_mut().enumerate() {
                    *x = if j < k { glucose(v[4 + j])? } else { in_range(v[4 + j], 0.0, MAX_PUMP_U_PER_H)? };
                }
                let row = BandRow {
                    t_min: in_range(v[2], 0.0, duration)?,
                    n: v[3].parse().map_err(|_| format!("n `{}` is not a count", v[3]))?,
                    glucose_mg_dl: std::array::from_fn(|j| q[j]),
                    insulin_u_per_h: std::array::from_fn(|j| q[k + j]),
                };
                bands.get_mut(c).ok_or_else(|| format!("cohort {c} is not in summary.json"))?.push(row);
                Ok(())
            })?;
        }
        let traces = dir.join("traces.csv");
        let observer = if traces.exists() { read_observer(&traces, &summary)? } else { Vec::new() };
        Ok(PlotData { observer, ..PlotData::of(summary, extremes, bands) })
    }

    /// From a result's summary, per cohort the (min, max) glucose of every lane with metrics,
    /// and its histograms when recorded (a streamed run, a merge).
    pub fn with_bands(
        summary: summary::Summary,
        extremes: Vec<Vec<(f64, f64)>>,
        bands: &[Option<&crate::metrics::bands::CohortBands>],
    ) -> PlotData {
        let trial = &summary.trial;
        let rows = trial
            .cohorts
            .iter()
            .zip(bands)
            .map(|(c, b)| {
                b.as_ref()
                    .map_or_else(Vec::new, |b| b.rows(trial.sample_period_min, insulin_bucket_u_per_h(c.u_max_u_per_h)))
            })
            .collect();
        PlotData::of(summary, extremes, rows)
    }

    /// From a result's summary and, per cohort, the (min, max) glucose of every lane with
    /// metrics and the band rows (`aptrial report`, `aptrial merge`).
    pub fn of(summary: summary::Summary, extremes: Vec<Vec<(f64, f64)>>, bands: Vec<Vec<BandRow>>) -> PlotData {
        let plan = PlanWindows::of(&summary.trial);
        let cohorts = summary
            .cohorts
            .into_iter()
            .zip(extremes.into_iter().zip(bands))
            .map(|(c, (extremes, bands))| {
                let count = |name: &str| c.stats.cvga.iter().find(|(z, _)| z == name).map_or(0, |(_, n)| *n);
                let zones = std::array::from_fn(|i| count(CvgaZone::ALL[i].name()));
                PlotCohort {
                    lbgi: c.stats.metric("lbgi").copied(),
                    hbgi: c.stats.metric("hbgi").copied(),
                    label: c.label,
                    extremes,
                    zones,
                    bands,
                    diverged: c.stats.diverged,
                }
            })
            .collect();
        PlotData {
            title: summary.trial.name,
            duration_min: summary.trial.duration_min,
            meals: summary.trial.meals.iter().map(|m| (m.time_min, m.carbs_g)).collect(),
            plan,
            cohorts,
            observer: Vec::new(),
        }
    }
}

/// A plan meal's window on one day: a lane eats it (or skips it) at a time in [start, end] min,
/// about `carbs_g` grams (`crate::sim::plan`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanWindow {
    pub start_min: f64,
    pub end_min: f64,
    pub carbs_g: f64,
}

/// The most plan windows the figures draw (a year of four meals a day); a longer plan's are
/// counted, not drawn, and the figures say so.
pub const MAX_PLAN_WINDOWS: usize = 1500;

/// The windows of a trial's daily meal plan over its days.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlanWindows {
    /// In time order; empty when there are more than [`MAX_PLAN_WINDOWS`].
    pub windows: Vec<PlanWindow>,
    /// How many there are (drawn or not).
    pub count: usize,
}

impl PlanWindows {
    /// Day d's window of each plan meal: its time d × 1440 + time_min ± max_shift_min (the
    /// shifts a lane's draw is clamped to), within the trial; a window that starts at or after
    /// the trial's end is not eaten and not counted.
    pub fn of(t: &Trial) -> PlanWindows {
        let days = (t.duration_min / DAY_MIN).ceil() as usize;
        let window = |d: usize, m: &crate::trial::PlanMeal| {
            let at = d as f64 * DAY_MIN + m.time_min;
            let (start, end) = ((at - m.max_shift_min).max(0.0), (at + m.max_shift_min).min(t.duration_min));
            (start < t.duration_min).then_some(PlanWindow { start_min: start, end_min: end, carbs_g: m.carbs_g })
        };
        // a window lies inside its day (trial::resolve), so only the last day's may start at or
        // after the end: counted without going through the days
        let count = match days.checked_sub(1) {
            Some(last) => {
                last.saturating_mul(t.meal_plan.len())
                    + t.meal_plan.iter().filter(|m| window(last, m).is_some()).count()
            }
            None => 0,
        };
        if count > MAX_PLAN_WINDOWS {
            return PlanWindows { windows: Vec::new(), count };
        }
        let windows = (0..days).flat_map(|d| t.meal_plan.iter().filter_map(move |m| window(d, m))).collect();
        PlanWindows { windows, count }
    }
}

/// The observer traces from traces.csv: each cohort's first lane in it, when the file has the
/// observer's columns (`observer::COLUMNS`, under any of their names); none otherwise. Rows of
/// cohorts without them are skipped.
pub fn read_observer(path: &Path, summary: &summary::Summary) -> Result<Vec<ObserverTrace>> {
    let header = csv::Reader::from_path(path)
        .and_then(|mut r| r.headers().cloned())
        .map_err(|e| results_err(path, format!("can't read it: {e}")))?;
    // each series' names that the file has (a trial of several models has several): a row's
    // value is the one of them it fills
    let present: Vec<Vec<&str>> = observer::COLUMNS
        .iter()
        .map(|names| names.iter().copied().filter(|n| header.iter().any(|h| h == *n)).collect())
        .collect();
    if present.iter().any(Vec::is_empty) {
        return Ok(Vec::new());
    }
    let mut out: Vec<Option<ObserverTrace>> = vec![None; summary.cohorts.len()];
    let duration = summary.trial.duration_min;
    let mut cols = vec!["cohort", "lane", "t_min"];
    let mut first = Vec::with_capacity(4);
    for names in &present {
        first.push(cols.len());
        cols.extend(names.iter().copied());
    }
    first.push(cols.len());
    read_csv(path, &cols, |v| {
        let c: usize = v[0].parse().map_err(|_| format!("cohort `{}` is not an index", v[0]))?;
        let lane: usize = v[1].parse().map_err(|_| format!("lane `{}` is not an index", v[1]))?;
        let label = &summary.cohorts.get(c).ok_or_else(|| format!("cohort {c} is not in summary.json"))?.label;
        // a row without every series is of a cohort with no observer (or of another model): skipped
        let cells: Option<Vec<&str>> =
            (0..4).map(|j| v[first[j]..first[j + 1]].iter().copied().find(|c| !c.trim().is_empty())).collect();
        let Some(cells) = cells else { return Ok(()) };
        let o = out[c].get_or_insert_with(|| ObserverTrace {
            cohort: c,
            label: label.clone(),
            lane,
            t_min: Vec::new(),
            series: Default::default(),
        });
        if o.lane != lane {
            return Ok(());
        }
        o.t_min.push(in_range(v[2], 0.0, duration)?);
        for (j, cell) in cells.iter().enumerate() {
            // estimates may leave the box before the lane is flagged: finite, not bounded
            let x: f64 = cell.trim().parse().map_err(|_| format!("`{cell}` is not a number"))?;
            o.series[j].push(within("value", x, -1e30, 1e30)?);
        }
        Ok(())
    })?;
    Ok(out.into_iter().flatten().collect())
}

fn results_err(path: &Path, message: impl Into<String>) -> Error {
    Error::Results { path: path.to_path_buf(), message: message.into() }
}

/// Reads and parses a JSON file of a results folder.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| results_err(path, format!("can't read it ({e}); expected the output folder of `aptrial run`")))?;
    let what = if path.file_name().is_some_and(|n| n == "certificate.json") {
        "not a certificate written by `aptrial certify`"
    } else {
        "not a summary written by `aptrial run`"
    };
    serde_json::from_str(&text).map_err(|e| {
        // name the key on the line the error is at (serde_json gives only the position)
        let key = text
            .lines()
            .nth(e.line().saturating_sub(1))
            .and_then(|l| l.trim().strip_prefix('"'))
            .and_then(|l| l.split_once("\":"))
            .map(|(k, _)| format!(" (field `{k}`)"))
            .unwrap_or_default();
        results_err(path, format!("{what}: {e}{key}"))
    })
}

/// A finite number in [lo, hi], from a CSV field.
fn in_range(s: &str, lo: f64, hi: f64) -> std::result::Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|_| format!("`{s}` is not a number"))?;
    within("value", v, lo, hi)
}

/// A glucose in mg/dL: [0, GLUCOSE_MAX_MG_DL].
fn glucose(s: &str) -> std::result::Result<f64, String> {
    in_range(s, 0.0, GLUCOSE_MAX_MG_DL)
}

/// A glucose value read as a number (lanes.parquet's), checked as [`glucose`] checks text.
fn glucose_mg_dl(v: f64) -> std::result::Result<f64, String> {
    within("value", v, 0.0, GLUCOSE_MAX_MG_DL)
}

/// Calls `row` with the named columns of every record of a CSV file.
fn read_csv(
    path: &Path,
    columns: &[&str],
    mut row: impl FnMut(&[&str]) -> std::result::Result<(), String>,
) -> Result<()> {
    let mut r = csv::Reader::from_path(path).map_err(|e| results_err(path, format!("can't read it: {e}")))?;
    let header = r.headers().map_err(|e| results_err(path, e.to_string()))?.clone();
    let at: Vec<usize> = columns
        .iter()
        .map(|c| header.iter().position(|h| h == *c).ok_or_else(|| results_err(path, format!("no column `{c}`"))))
        .collect::<Result<_>>()?;
    let mut rec = csv::StringRecord::new();
    let mut line = 0;
    while r.read_record(&mut rec).map_err(|e| results_err(path, e.to_string()))? {
        line += 1;
        let vals: Vec<&str> = at.iter().map(|&i| rec.get(i).unwrap_or("")).collect();
        row(&vals).map_err(|m| results_err(path, format!("record {line}: {m}")))?;
    }
    Ok(())
}
