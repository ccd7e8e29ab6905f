//! A study's numbers: each entry's cohort statistics, the paper's Table 4 (time in ranges) and
//! Table 5 (mean, CoV, HbA1c) in its layout (rows subject × entry, aptrial's cohort mean beside
//! the trial's `[reference]` value and the difference), and the comparisons (`paired`), as
//! study.json's document and CSV tables.

use super::paired::{self, Test};
use super::{Loaded, MAX_COMPARED_LANES, Study};
use crate::error::{Error, Result, num};
use crate::metrics::METRIC_NAMES;
use crate::report::output::{LANE_COLUMNS, LANES_CSV};
use crate::report::summary::Summary;
use serde::Serialize;
use std::fmt::Write;
use std::path::Path;

/// Table 4's columns: (metric, header).
pub const TABLE4: [(&str, &str); 3] =
    [("tir_pct", "Time in 70-180 (%)"), ("tar180_pct", "Time above 180 (%)"), ("tbr70_pct", "Time below 70 (%)")];
/// Table 5's columns (the paper's HbA1c is ADAG's eA1c from the mean: (mean + 46.7) / 28.7).
pub const TABLE5: [(&str, &str); 3] =
    [("mean_mg_dl", "Mean glucose (mg/dL)"), ("cv_pct", "CoV (%)"), ("ea1c_pct", "HbA1c (%)")];

/// aptrial's cohort mean beside the published value.
#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    pub aptrial: Option<f64>,
    pub paper: Option<f64>,
    pub difference: Option<f64>,
}

/// A row of a paper table: one subject (cohort label) in one entry.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub subject: String,
    pub entry: String,
    pub cells: Vec<Cell>,
}

#[derive(Clone, Debug, Serialize)]
pub struct EntryDoc {
    pub label: String,
    pub trial: String,
    pub trial_hash: String,
    pub folder: String,
    /// Run by this study now (false: an earlier result reused, or a results folder).
    pub ran: bool,
    pub backend: String,
    pub precision: String,
    pub reference: Option<String>,
    pub cohorts: Vec<CohortDoc>,
}

#[derive(Clone, Debug, Serialize)]
pub struct CohortDoc {
    pub label: String,
    pub lanes: usize,
    pub evaluated: usize,
    /// Cohort mean of every metric (`METRIC_NAMES` order; null when no lane has metrics).
    pub means: Vec<(String, Option<f64>)>,
}

/// One cohort's comparison.
#[derive(Clone, Debug, Serialize)]
pub struct CohortComparison {
    pub cohort: String,
    pub lanes_a: usize,
    pub lanes_b: usize,
    /// (metric, test); a metric with too few lanes is left out.
    pub tests: Vec<(String, Test)>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ComparisonDoc {
    pub a: String,
    pub b: String,
    /// Lane k of `a` and of `b` are the same virtual patient (same seed, same parameters and
    /// initial state in every lane): the paired t-test; else Welch's unpaired test, as asked.
    pub paired: bool,
    pub cohorts: Vec<CohortComparison>,
}

/// The CSV tables a study writes: time_in_ranges.csv (Table 4), statistics.csv (Table 5),
/// cohorts.csv (every entry's cohort means), comparisons.csv.
pub const CSV_FILES: [&str; 4] = ["time_in_ranges.csv", "statistics.csv", "cohorts.csv", "comparisons.csv"];

/// study.json.
#[derive(Clone, Debug, Serialize)]
pub struct StudyDoc {
    pub aptrial_version: String,
    pub name: String,
    pub description: String,
    pub entries: Vec<EntryDoc>,
    pub table4_columns: Vec<String>,
    pub table4: Vec<Row>,
    pub table5_columns: Vec<String>,
    pub table5: Vec<Row>,
    pub comparisons: Vec<ComparisonDoc>,
}

fn mean_of(s: &Summary, cohort: usize, metric: &str) -> Option<f64> {
    s.cohorts.get(cohort)?.stats.metric(metric).map(|m| m.mean)
}

fn paper_of(s: &Summary, cohort: usize, metric: &str) -> Option<f64> {
    s.trial.reference.as_ref()?.value(cohort, metric)
}

/// The rows of a paper table with `columns`: subjects in order of first appearance, each with
/// the entries that have a cohort of that label, in the study's order.
fn table(study: &Study, loaded: &[Loaded], columns: &[(&str, &str)]) -> Vec<Row> {
    let mut subjects: Vec<String> = Vec::new();
    for (_, l) in study.entries.iter().zip(loaded).filter(|(e, _)| e.tables) {
        for c in &l.summary.cohorts {
            if !subjects.contains(&c.label) {
                subjects.push(c.label.clone());
            }
        }
    }
    let mut rows = Vec::new();
    for s in &subjects {
        for (e, l) in study.entries.iter().zip(loaded).filter(|(e, _)| e.tables) {
            let Some(k) = l.summary.cohorts.iter().position(|c| &c.label == s) else { continue };
            let cells = columns
                .iter()
                .map(|(m, _)| {
                    let (a, p) = (mean_of(&l.summary, k, m), paper_of(&l.summary, k, m));
                    Cell { aptrial: a, paper: p, difference: a.zip(p).map(|(a, p)| a - p) }
                })
                .collect();
            rows.push(Row { subject: s.clone(), entry: e.label.clone(), cells });
        }
    }
    rows
}

/// One cohort's lanes from lanes.csv: lane indices, input columns, the metrics asked (None for a
/// lane without metrics).
struct Lanes {
    lane: Vec<u64>,
    inputs: Vec<Vec<f64>>,
    metrics: Vec<Vec<Option<f64>>>,
}

/// Reads the lanes of every cohort of the results in `dir` (its lanes.csv), metrics `wanted`.
fn read_lanes(dir: &Path, cohorts: usize, wanted: &[usize]) -> Result<Vec<Lanes>> {
    let path = dir.join(LANES_CSV);
    let err = |m: String| Error::Results { path: path.clone(), message: m };
    let mut r = csv::Reader::from_path(&path).map_err(|e| err(format!("a comparison needs lanes.csv: {e}")))?;
    let header = r.headers().map_err(|e| err(e.to_string()))?.clone();
    let col = |name: &str| header.iter().position(|h| h == name).ok_or_else(|| err(format!("no column {name}")));
    let (ci, li, si) = (col("cohort")?, col("lane")?, col("status")?);
    let inputs: Vec<usize> = LANE_COLUMNS[3..].iter().map(|n| col(n)).collect::<Result<_>>()?;
    let metrics: Vec<usize> = wanted.iter().map(|&m| col(METRIC_NAMES[m])).collect::<Result<_>>()?;
    let mut out: Vec<Lanes> =
        (0..cohorts).map(|_| Lanes { lane: Vec::new(), inputs: Vec::new(), metrics: Vec::new() }).collect();
    for (row, rec) in r.records().enumerate() {
        let rec = rec.map_err(|e| err(e.to_string()))?;
        let at = |k: usize| rec.get(k).unwrap_or("");
        let num = |k: usize| -> Result<f64> {
            at(k)
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(format!("row {}: {}: `{}` is not a finite number", row + 2, &header[k], at(k))))
        };
        let c: usize = at(ci).parse().map_err(|_| err(format!("row {}: cohort `{}`", row + 2, at(ci))))?;
        let l = out.get_mut(c).ok_or_else(|| err(format!("row {}: cohort {c} is not in summary.json", row + 2)))?;
        if l.lane.len() >= MAX_COMPARED_LANES {
            return Err(err(format!("a comparison reads at most {MAX_COMPARED_LANES} lanes per cohort")));
        }
        l.lane.push(at(li).parse().map_err(|_| err(format!("row {}: lane `{}`", row + 2, at(li))))?);
        l.inputs.push(inputs.iter().map(|&k| num(k)).collect::<Result<_>>()?);
        let ok = at(si) == "ok";
        l.metrics.push(metrics.iter().map(|&k| if ok { num(k).map(Some) } else { Ok(None) }).collect::<Result<_>>()?);
    }
    Ok(out)
}

/// Why lanes of `a` and `b` are not the same patients, or None when they are.
fn unpaired_because(sa: &Summary, sb: &Summary, la: &[Lanes], lb: &[Lanes]) -> Option<String> {
    if sa.trial.seed != sb.trial.seed {
        return Some(format!("their seeds differ ({} and {})", sa.trial.seed, sb.trial.seed));
    }
    if la.len() != lb.len() {
        return Some(format!("they have {} and {} cohorts", la.len(), lb.len()));
    }
    for (j, (x, y)) in la.iter().zip(lb).enumerate() {
        let (ca, cb) = (&sa.cohorts[j], &sb.cohorts[j]);
        if ca.subject != cb.subject || ca.label != cb.label {
            return Some(format!("cohort {j} is {} in one and {} in the other", ca.label, cb.label));
        }
        let (ma, mb) = (&sa.trial.cohorts[j].parts.model, &sb.trial.cohorts[j].parts.model);
        if ma != mb {
            let how = if ma.kind() == mb.kind() {
                format!("both {}, with different parameters, variability or initial states", ma.kind())
            } else {
                format!("{} and {}", ma.kind(), mb.kind())
            };
            return Some(format!("cohort {j}'s plants differ ({how})"));
        }
        if x.lane != y.lane {
            return Some(format!("cohort {j} has {} and {} lanes", x.lane.len(), y.lane.len()));
        }
        if let Some(k) = (0..x.lane.len()).find(|&k| x.inputs[k] != y.inputs[k]) {
            return Some(format!(
                "cohort {j} lane {}: its parameters or initial state differ (different variability?)",
                x.lane[k]
            ));
        }
    }
    None
}

fn compare(study: &Study, loaded: &[Loaded], i: usize) -> Result<ComparisonDoc> {
    let c = &study.comparisons[i];
    let (ea, eb) = (&study.entries[c.a], &study.entries[c.b]);
    let (sa, sb) = (&loaded[c.a].summary, &loaded[c.b].summary);
    let la = read_lanes(&ea.dir, sa.cohorts.len(), &c.metrics)?;
    let lb = read_lanes(&eb.dir, sb.cohorts.len(), &c.metrics)?;
    let why = unpaired_because(sa, sb, &la, &lb);
    if let Some(why) = &why
        && !c.unpaired
    {
        return Err(Error::Study {
            path: study.path.clone(),
            field: format!("comparisons[{i}]"),
            message: format!(
                "`{}` and `{}` are not the same virtual patients: {why}; set `unpaired = true` for an \
                 unpaired comparison (Welch's test)",
                ea.label, eb.label
            ),
        });
    }
    let paired = why.is_none();
    let mut cohorts = Vec::new();
    for (j, ca) in sa.cohorts.iter().enumerate() {
        // unpaired: cohorts matched by label
        let Some(k) = (if paired { Some(j) } else { sb.cohorts.iter().position(|x| x.label == ca.label) }) else {
            continue;
        };
        let (x, y) = (&la[j], &lb[k]);
        let mut tests = Vec::new();
        for (m, &metric) in c.metrics.iter().enumerate() {
            let test = if paired {
                let (va, vb): (Vec<f64>, Vec<f64>) =
                    x.metrics.iter().zip(&y.metrics).filter_map(|(p, q)| Some((p[m]?, q[m]?))).unzip();
                paired::paired(&va, &vb)
            } else {
                let va: Vec<f64> = x.metrics.iter().filter_map(|p| p[m]).collect();
                let vb: Vec<f64> = y.metrics.iter().filter_map(|p| p[m]).collect();
                paired::welch(&va, &vb)
            };
            if let Some(t) = test {
                tests.push((METRIC_NAMES[metric].to_string(), t));
            }
        }
        cohorts.push(CohortComparison {
            cohort: ca.label.clone(),
            lanes_a: x.lane.len(),
            lanes_b: y.lane.len(),
            tests,
        });
    }
    Ok(ComparisonDoc { a: ea.label.clone(), b: eb.label.clone(), paired, cohorts })
}

impl StudyDoc {
    pub fn of(study: &Study, loaded: &[Loaded]) -> Result<StudyDoc> {
        let entries = study
            .entries
            .iter()
            .zip(loaded)
            .map(|(e, l)| EntryDoc {
                label: e.label.clone(),
                trial: l.summary.trial.name.clone(),
                trial_hash: l.summary.trial_hash.clone(),
                folder: e.dir.display().to_string(),
                ran: l.ran,
                backend: l.summary.backend.name().to_string(),
                precision: l.summary.precision.name().to_string(),
                reference: l.summary.trial.reference.as_ref().map(|r| r.source.clone()),
                cohorts: l
                    .summary
                    .cohorts
                    .iter()
                    .map(|c| CohortDoc {
                        label: c.label.clone(),
                        lanes: c.stats.lanes,
                        evaluated: c.stats.evaluated,
                        means: METRIC_NAMES
                            .iter()
                            .map(|m| (m.to_string(), c.stats.metric(m).map(|s| s.mean)))
                            .collect(),
                    })
                    .collect(),
            })
            .collect();
        let comparisons = (0..study.comparisons.len()).map(|i| compare(study, loaded, i)).collect::<Result<_>>()?;
        Ok(StudyDoc {
            aptrial_version: env!("CARGO_PKG_VERSION").to_string(),
            name: study.name.clone(),
            description: study.description.clone(),
            entries,
            table4_columns: TABLE4.iter().map(|c| c.0.to_string()).collect(),
            table4: table(study, loaded, &TABLE4),
            table5_columns: TABLE5.iter().map(|c| c.0.to_string()).collect(),
            table5: table(study, loaded, &TABLE5),
            comparisons,
        })
    }

    /// (file name, text) of the CSV tables, [`CSV_FILES`] in order.
    pub fn csv_files(&self) -> Vec<(&'static str, String)> {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        let paper_table = |columns: &[String], rows: &[Row]| {
            let mut s = String::from("subject,entry");
            for c in columns {
                let _ = write!(s, ",{c},{c}_paper,{c}_difference");
            }
            s.push('\n');
            for r in rows {
                let _ = write!(s, "{},{}", csv_text(&r.subject), csv_text(&r.entry));
                for c in &r.cells {
                    let _ = write!(s, ",{},{},{}", opt(c.aptrial), opt(c.paper), opt(c.difference));
                }
                s.push('\n');
            }
            s
        };
        let mut cohorts = String::from("entry,cohort,lanes,evaluated");
        for m in METRIC_NAMES {
            let _ = write!(cohorts, ",{m}");
        }
        cohorts.push('\n');
        for e in &self.entries {
            for c in &e.cohorts {
                let _ = write!(cohorts, "{},{},{},{}", csv_text(&e.label), csv_text(&c.label), c.lanes, c.evaluated);
                for (_, v) in &c.means {
                    let _ = write!(cohorts, ",{}", opt(*v));
                }
                cohorts.push('\n');
            }
        }
        let mut cmp = String::from("a,b,paired,cohort,metric,test,n,mean_a,mean_b,difference,ci95_lo,ci95_hi,t,df,p\n");
        for c in &self.comparisons {
            for co in &c.cohorts {
                for (m, t) in &co.tests {
                    let _ = writeln!(
                        cmp,
                        "{},{},{},{},{m},{},{},{},{},{},{},{},{},{},{}",
                        csv_text(&c.a),
                        csv_text(&c.b),
                        c.paired,
                        csv_text(&co.cohort),
                        t.test,
                        t.n,
                        num(t.mean_a),
                        num(t.mean_b),
                        num(t.difference),
                        num(t.ci95[0]),
                        num(t.ci95[1]),
                        num(t.t),
                        num(t.df),
                        num(t.p)
                    );
                }
            }
        }
        let [t4, t5, co, cm] = CSV_FILES;
        vec![
            (t4, paper_table(&self.table4_columns, &self.table4)),
            (t5, paper_table(&self.table5_columns, &self.table5)),
            (co, cohorts),
            (cm, cmp),
        ]
    }
}

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}
