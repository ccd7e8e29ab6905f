//! The result files: `summary.json` (resolved trial, provenance, cohort statistics) and
//! `lanes.csv` (one row per lane). Both are written to temporary names and renamed into place
//! only when both are complete, so a failed run never leaves a partial result.

use crate::engine::Precision;
use crate::error::{Error, Result};
use crate::gpu::{AdapterSummary, GpuStats};
use crate::metrics::METRIC_NAMES;
use crate::run::{Backend, RunResult};
use crate::stats::CohortStats;
use crate::trial::Trial;
use serde::Serialize;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The fixed leading columns of lanes.csv; the metrics and `status` follow.
pub const LANE_COLUMNS: [&str; 15] = [
    "cohort", "subject", "lane", "p1", "p2", "p3", "p4", "p5", "egp", "p6", "vg_dl", "x1_0", "x2_0",
    "x3_0", "x4_0",
];

#[derive(Serialize)]
struct Summary<'a> {
    aptrial_version: &'static str,
    /// The backend that ran (cpu or gpu), and why, when `auto` chose it.
    backend: Backend,
    backend_note: Option<&'a str>,
    precision: Precision,
    /// The GPU adapter, when the GPU ran.
    adapter: Option<&'a AdapterSummary>,
    gpu: Option<&'a GpuStats>,
    threads: usize,
    setup_time_s: f64,
    wall_time_s: f64,
    trial: &'a Trial,
    cohorts: Vec<CohortSummary<'a>>,
}

#[derive(Serialize)]
struct CohortSummary<'a> {
    index: usize,
    label: &'a str,
    subject: Option<u32>,
    #[serde(flatten)]
    stats: &'a CohortStats,
    /// (lane, minute) of every diverged lane.
    diverged_lanes: Vec<(usize, f64)>,
}

/// The summary.json document.
pub fn summary_json(trial: &Trial, res: &RunResult) -> Result<String> {
    let doc = Summary {
        aptrial_version: env!("CARGO_PKG_VERSION"),
        backend: res.backend,
        backend_note: res.backend_note.as_deref(),
        precision: res.precision,
        adapter: res.adapter.as_ref(),
        gpu: res.gpu.as_ref(),
        threads: res.threads,
        setup_time_s: res.setup_time_s,
        wall_time_s: res.wall_time_s,
        trial,
        cohorts: trial
            .cohorts
            .iter()
            .zip(&res.cohorts)
            .map(|(c, r)| CohortSummary {
                index: c.index,
                label: &c.label,
                subject: c.subject,
                stats: &r.stats,
                diverged_lanes: r
                    .outcomes
                    .iter()
                    .enumerate()
                    .filter_map(|(k, o)| o.diverged_at_min.map(|t| (k, t)))
                    .collect(),
            })
            .collect(),
    };
    serde_json::to_string_pretty(&doc).map_err(|e| Error::Write {
        path: PathBuf::from("summary.json"),
        source: std::io::Error::other(e),
    })
}

/// Writes lanes.csv to `w`.
pub fn write_lanes_csv<W: Write>(trial: &Trial, res: &RunResult, w: W) -> std::io::Result<()> {
    let mut out = csv::Writer::from_writer(w);
    let header: Vec<&str> =
        LANE_COLUMNS.iter().chain(METRIC_NAMES.iter()).copied().chain(["cvga_zone", "status"]).collect();
    out.write_record(&header)?;
    let mut row: Vec<String> = Vec::with_capacity(header.len());
    for (c, r) in trial.cohorts.iter().zip(&res.cohorts) {
        let subject = c.subject.map_or_else(|| "inline".to_string(), |s| s.to_string());
        for (k, spec) in r.specs.iter().enumerate() {
            row.clear();
            row.push(c.index.to_string());
            row.push(subject.clone());
            row.push(k.to_string());
            row.extend(spec.params.to_array().iter().map(|v| v.to_string()));
            row.extend(spec.x0.iter().map(|v| v.to_string()));
            match (&r.metrics[k], r.outcomes[k].diverged_at_min) {
                (Some(m), None) => {
                    row.extend(m.values.iter().map(|v| v.to_string()));
                    row.push(m.zone.name().to_string());
                    row.push("ok".to_string());
                }
                (_, t) => {
                    row.extend(std::iter::repeat_n(String::new(), METRIC_NAMES.len() + 1));
                    row.push(t.map_or_else(|| "no-samples".to_string(), |t| format!("diverged@{t}")));
                }
            }
            out.write_record(&row)?;
        }
    }
    out.flush()
}

/// Writes summary.json and lanes.csv into `dir` (created if needed), all or nothing.
pub fn write_results(dir: &Path, trial: &Trial, res: &RunResult) -> Result<()> {
    let wrap = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Write { path, source }
    };
    let json = summary_json(trial, res)?;
    std::fs::create_dir_all(dir).map_err(wrap(dir))?;
    let pid = std::process::id();
    let files = [("summary.json", 0), ("lanes.csv", 1)];
    let tmp: Vec<PathBuf> = files.iter().map(|(n, _)| dir.join(format!(".{n}.tmp-{pid}"))).collect();
    let written = (|| -> Result<()> {
        std::fs::write(&tmp[0], json.as_bytes()).map_err(wrap(&tmp[0]))?;
        let f = File::create(&tmp[1]).map_err(wrap(&tmp[1]))?;
        let mut w = BufWriter::with_capacity(1 << 20, f);
        write_lanes_csv(trial, res, &mut w).map_err(wrap(&tmp[1]))?;
        w.into_inner().map_err(|e| Error::Write { path: tmp[1].clone(), source: e.into_error() })?.sync_all().map_err(wrap(&tmp[1]))?;
        for ((name, _), t) in files.iter().zip(&tmp) {
            let dest = dir.join(name);
            std::fs::rename(t, &dest).map_err(wrap(&dest))?;
        }
        Ok(())
    })();
    if written.is_err() {
        for t in &tmp {
            let _ = std::fs::remove_file(t);
        }
    }
    written
}
