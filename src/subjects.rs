//! The built-in virtual patients: Kanderian 2009's ten identified subjects, parsed from the CSV
//! shipped in `data/` (the same file as `shared/data/`).

use crate::model::Params;
use serde::Deserialize;

const CSV: &str = include_str!("../data/kanderian2009_ivp_subjects.csv");

/// One row of the CSV (units as in Kanderian 2009: ci mL/min, tau1/tau2 min, vg dL, p2 1/min,
/// egp mg/dL/min, gezi 1/min, si mL/µU/min). `tausen` is not Kanderian's and is not used.
#[derive(Debug, Deserialize)]
struct Row {
    subject: u32,
    #[serde(rename = "BW")]
    _bw: f64,
    #[serde(rename = "total_daily_insulin")]
    _tdi: f64,
    ci: f64,
    tau1: f64,
    tau2: f64,
    vg: f64,
    p2: f64,
    egp: f64,
    gezi: f64,
    si: f64,
    #[serde(rename = "tausen")]
    _tausen: f64,
}

/// A built-in subject: its id and its model parameters.
#[derive(Clone, Copy, Debug)]
pub struct Subject {
    pub id: u32,
    pub params: Params,
}

/// Every built-in subject, in id order. The CSV is compiled in and checked by the tests, so a
/// failure here is a build defect, reported as an empty list rather than a panic.
pub fn all() -> Vec<Subject> {
    let mut reader = csv::Reader::from_reader(CSV.as_bytes());
    reader
        .deserialize::<Row>()
        .filter_map(Result::ok)
        .map(|r| Subject {
            id: r.subject,
            params: Params {
                p1: r.gezi,
                p2: r.p2,
                p3: r.p2 * r.si,
                p4: 1.0 / r.tau2,
                p5: 1.0 / r.tau1,
                egp: r.egp,
                p6: 1.0 / (r.tau1 * r.ci),
                vg_dl: r.vg,
            },
        })
        .collect()
}

/// The built-in subject with this id.
pub fn get(id: u32) -> Option<Subject> {
    all().into_iter().find(|s| s.id == id)
}
