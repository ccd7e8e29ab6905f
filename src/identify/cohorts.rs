//! `aptrial identify` over a trial's cohorts: which patient of each cohort is identified, the fit
//! started from the cohort's own IVP parameters, and the trial rewritten with the identified
//! parameters as each cohort's `params` (the controller's nominal model).

use super::{Experiment, Fit, Patient, fit, patient_data, unidentified_at};
use crate::error::{Error, Result};
use crate::parts::registry::ModelSpec;
use crate::sim::sampling;
use crate::trial::Trial;
use serde::Serialize;

/// One cohort's identification.
#[derive(Clone, Debug, Serialize)]
pub struct CohortFit {
    pub index: usize,
    pub label: String,
    /// The plant's model kind and which of its patients was identified.
    pub model: String,
    pub patient: String,
    pub days: usize,
    pub fit: Fit,
}

/// Identifies cohort `index`'s patient (`lane`: that lane's; None: the cohort's median patient,
/// its own nominal parameters for an ivp plant) over `days` of the experiment, starting from the
/// cohort's IVP parameters. An experiment that does not identify every parameter at the start
/// ([`unidentified_at`]) is an error that says which combination it misses.
pub fn cohort(t: &Trial, index: usize, lane: Option<usize>, days: usize) -> Result<CohortFit> {
    let c = &t.cohorts[index];
    let what = |m: String| Error::Usage { option: format!("cohorts[{index}]"), message: m };
    let spec = lane.map(|k| sampling::lane(t, c, k));
    let (patient, which) = match (&c.parts.model, &spec) {
        (ModelSpec::Ivp(_), None) => (Patient::Ivp(c.nominal), "its nominal parameters".to_string()),
        (ModelSpec::Ivp(_), Some(s)) => (Patient::Ivp(s.params), format!("lane {}", s.index)),
        (ModelSpec::Hovorka(cfg), None) => {
            let mut p = cfg.population.median_params();
            if let Some(w) = cfg.weight_kg {
                p.weight_kg = w;
            }
            (Patient::Hovorka(p), "the median patient".to_string())
        }
        (ModelSpec::Hovorka(cfg), Some(s)) => (Patient::Hovorka(cfg.params(t, c, s)), format!("lane {}", s.index)),
    };
    let g0 = c.target_mg_dl;
    let (e, data): (Experiment, Vec<f64>) = patient_data(&patient, g0, days, &t.meal_model)
        .ok_or_else(|| what(format!("the patient has no steady state at the target {g0} mg/dL to start from")))?;
    let dirs = unidentified_at(&e, &t.meal_model, &c.nominal);
    if !dirs.is_empty() {
        return Err(what(format!(
            "expected an experiment that identifies all eight IVP parameters: over {days} day(s) the data do not \
             move along {} at the cohort's parameters; use --days 2",
            dirs.join("; ")
        )));
    }
    let f = fit(&e, &data, &t.meal_model, &c.nominal)
        .ok_or_else(|| what("no finite fit of the IVP model was found from the cohort's parameters".into()))?;
    Ok(CohortFit {
        index,
        label: c.label.clone(),
        model: c.parts.model.kind().to_string(),
        patient: which,
        days,
        fit: f,
    })
}

/// `text` (a trial file) with each fitted cohort's `subject = …` or `params = …` line replaced by
/// the identified `params = { … }`, a comment saying where it came from before it, and the
/// cohort's label written out when it had none (a subject's default label would change). Other
/// lines, comments and layout are kept.
pub fn rewrite(text: &str, fits: &[CohortFit]) -> String {
    let owners = owners(text);
    let key = |line: &str| line.split('=').next().map(|k| k.trim().to_string()).unwrap_or_default();
    let labelled: Vec<usize> = text.lines().zip(&owners).filter_map(|(l, o)| o.filter(|_| key(l) == "label")).collect();
    let mut out = String::with_capacity(text.len() + 512);
    for (line, owner) in text.lines().zip(&owners) {
        let fitted = owner.and_then(|ci| fits.iter().find(|f| f.index == ci));
        if let Some(f) = fitted
            && matches!(key(line).as_str(), "subject" | "params")
        {
            let p = &f.fit.params;
            out.push_str(&format!(
                "# identified by aptrial identify from {} ({}, {} day(s)): glucose RMSE {:.2} mg/dL, plasma insulin RMSE {:.2} µU/mL, condition number {:.2e}\n",
                f.model, f.patient, f.days, f.fit.rmse_glucose_mg_dl, f.fit.rmse_insulin_uu_ml, f.fit.condition_number
            ));
            if !labelled.contains(&f.index) {
                out.push_str(&format!("label = {:?}\n", f.label));
            }
            out.push_str(&format!(
                "params = {{ p1 = {:e}, p2 = {:e}, p3 = {:e}, p4 = {:e}, p5 = {:e}, p6 = {:e}, egp_mg_dl_per_min = {:e}, vg_dl = {:e} }}\n",
                p.p1, p.p2, p.p3, p.p4, p.p5, p.p6, p.egp, p.vg_dl
            ));
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// Per line of a trial file, the cohort whose own `[[cohorts]]` table it is in (not a
/// `[cohorts.model]`-like sub-table, not another table).
fn owners(text: &str) -> Vec<Option<usize>> {
    let mut k: Option<usize> = None;
    let mut own = false;
    text.lines()
        .map(|line| {
            let t = line.trim_start();
            if t.starts_with("[[cohorts]]") {
                k = Some(k.map_or(0, |c| c + 1));
                own = true;
                return None;
            }
            if t.starts_with('[') {
                own = false;
            }
            k.filter(|_| own)
        })
        .collect()
}
