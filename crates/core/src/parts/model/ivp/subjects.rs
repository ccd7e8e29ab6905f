//! The built-in virtual patients: Kanderian 2009's ten identified subjects, parsed from the CSV
//! shipped in `data/` (the same file as `shared/data/`).

use super::params::Params;
use serde::Deserialize;

const CSV: &str = include_str!("../../../../../../data/kanderian2009_ivp_subjects.csv");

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

/// Every built-in subject, in id order. The CSV is compiled in and [`parse`] of it is checked by
/// the tests (every row parses, ten subjects), so it can't fail in a built binary; were it to,
/// the list is empty and every `subject = N` is rejected as unknown, never a subject dropped
/// without a word.
pub fn all() -> Vec<Subject> {
    parse(CSV).unwrap_or_default()
}

/// The subjects of a CSV in the shipped file's form; a row that does not parse is an error that
/// names it (1-based, after the header) and says why.
pub fn parse(csv_text: &str) -> Result<Vec<Subject>, String> {
    let mut reader = csv::Reader::from_reader(csv_text.as_bytes());
    let mut out = Vec::new();
    for (i, row) in reader.deserialize::<Row>().enumerate() {
        let r = row.map_err(|e| format!("row {}: {e}", i + 1))?;
        let values = [r.ci, r.tau1, r.tau2, r.vg, r.p2, r.egp, r.gezi, r.si];
        if !values.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(format!("row {} (subject {}): expected positive finite parameters", i + 1, r.subject));
        }
        out.push(Subject {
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
        });
    }
    Ok(out)
}

/// The shipped CSV's text (for the tests of [`parse`]).
pub const SHIPPED_CSV: &str = CSV;

/// The built-in subject with this id.
pub fn get(id: u32) -> Option<Subject> {
    all().into_iter().find(|s| s.id == id)
}
