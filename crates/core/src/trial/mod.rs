//! A resolved trial: every default filled in, every value checked, the operating point and RK4
//! limit of each cohort computed. Built only by [`Trial::load`] / [`Trial::from_toml`], so code
//! that holds a `Trial` never re-checks it.

pub mod check;
pub mod circadian;
mod file;
pub mod limits;
mod resolve;
pub mod upgrade;

pub use crate::parts::env::{CarbCount, Dist, Env, InitialValue, MealModel};
pub use file::{CertificateFile, TrialFile};
pub use file::{exact, exact_opt};
pub use limits::MAX_STEPS;

use crate::analysis::stability::Rk4Limit;
use crate::error::TrialError;
use crate::parts::controller::model::ControllerModel;
use serde::Serialize;
use std::path::Path;

/// Command-line overrides applied while resolving (`--lanes`, `--seed`).
#[derive(Clone, Copy, Debug, Default)]
pub struct Overrides {
    pub lanes: Option<usize>,
    pub seed: Option<u64>,
}

#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Trial {
    /// The file it came from, as given.
    pub source: String,
    pub name: String,
    pub description: String,
    pub seed: u64,
    pub duration_min: f64,
    pub dt_min: f64,
    pub control_period_min: f64,
    pub sample_period_min: f64,
    /// duration / dt.
    pub steps: usize,
    /// control_period / dt and sample_period / dt.
    pub control_every: usize,
    pub sample_every: usize,
    /// Glucose samples per lane: ceil(steps / sample_every).
    pub samples_per_lane: usize,
    pub meal_model: MealModel,
    /// Meals in time order.
    pub meals: Vec<Meal>,
    /// The daily meal plan in time order (`crate::sim::plan`; absent when empty, so the hash of a
    /// trial without one is what it was before the field existed).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub meal_plan: Vec<PlanMeal>,
    /// The daily profile of insulin sensitivity (`circadian`; absent when not given, so the hash
    /// of a trial without one is what it was before the field existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub circadian: Option<circadian::Circadian>,
    pub cohorts: Vec<Cohort>,
    /// Published numbers to compare with, when the file gives them.
    pub reference: Option<Reference>,
    /// What is legal but probably not meant (printed by the CLI before the run).
    #[serde(default)]
    pub warnings: Vec<String>,
    /// Lanes of each cohort `aptrial run` traces unless `--traces` is given (absent when 0, so
    /// the hash of a trial without it is what it was before the field existed).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub traced_lanes: usize,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

impl Trial {
    /// The resolved trial's identity: SHA-256 of its JSON without `source` (where the file was
    /// read from) and the warnings (which name it), as `sha256:<hex>`. Two runs with the same hash ran the same lanes with the
    /// same parts, seed and grid; `aptrial merge` takes only shards whose hashes agree.
    pub fn hash(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut t = self.clone();
        t.source.clear();
        t.warnings.clear();
        // serializing a Trial (plain data) does not fail; an empty text would still hash
        let text = serde_json::to_vec(&t).unwrap_or_default();
        let digest = Sha256::digest(&text);
        let mut hex = String::with_capacity(7 + 64);
        hex.push_str("sha256:");
        for b in digest {
            hex.push_str(&format!("{b:02x}"));
        }
        hex
    }
}

/// Published results for the trial (`[reference]`): per cohort, the cohort means of some metrics.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Reference {
    /// Where the numbers come from.
    pub source: String,
    /// Why aptrial's numbers can't equal them.
    pub note: String,
    /// Per cohort, in cohort order: (metric name from `metrics::METRIC_NAMES`, value).
    pub cohorts: Vec<Vec<(String, f64)>>,
}

impl Reference {
    /// The published value of `metric` for cohort `index`.
    pub fn value(&self, index: usize, metric: &str) -> Option<f64> {
        self.cohorts.get(index)?.iter().find(|(m, _)| m == metric).map(|&(_, v)| v)
    }
}

/// The sentence a reference without its own `note` carries: what is true of the trial's gains
/// (`certified`: every cohort records a certificate from `aptrial design`).
pub fn default_reference_note(certified: bool) -> String {
    let gains = if certified {
        "aptrial's are designed and certified by `aptrial design`, not the paper's"
    } else {
        "aptrial's are the trial file's own, and not all of them record a certificate"
    };
    format!(
        "The paper does not give its observer and controller gains ({gains}), and its meal scaling is \
         ambiguous (\"Bio = 71\"; docs/MODEL.md), so these numbers show the size of the gap, not an error of \
         either side."
    )
}

#[derive(Clone, Copy, Debug, Serialize, serde::Deserialize)]
pub struct Meal {
    pub time_min: f64,
    pub carbs_g: f64,
    /// The step at whose start the meal is added to d1.
    pub step: usize,
    /// Announced to the controller (`Controller::bolus`).
    #[serde(default)]
    pub announced: bool,
}

/// One meal of the daily plan, resolved on the step grid: lane k eats it on day d at step
/// d × steps_per_day + `step` + its shift, with its size, or skips it (`crate::sim::plan`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct PlanMeal {
    pub time_min: f64,
    pub carbs_g: f64,
    pub announced: bool,
    pub jitter_sd_min: f64,
    pub max_shift_min: f64,
    pub size_cv: f64,
    pub skip_probability: f64,
    /// The nominal time's step within the day.
    pub step: usize,
    /// The largest shift in whole steps (max_shift_min / dt_min, rounded down).
    pub max_shift_steps: usize,
}

/// The glucose a cohort's metrics count.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MetricsOn {
    /// Plasma glucose, as in-silico trials report.
    #[default]
    Plasma,
    /// The sensor's readings.
    Sensor,
}

#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Cohort {
    pub index: usize,
    pub label: String,
    pub lanes: usize,
    /// Lanes repeat the first `patients` virtual patients (lane k is patient k mod patients, the
    /// same parameters and random draws): a cohort whose controller runs several gain sets on
    /// the same patients (`observer_feedback_sets`). None: every lane is its own patient.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patients: Option<usize>,
    pub target_mg_dl: f64,
    pub u_max_u_per_h: f64,
    pub u_max_uu_per_min: f64,
    /// The glucose the metrics count.
    #[serde(default)]
    pub metrics_on: MetricsOn,
    /// The patient model, sensor, pump and controller, with their parameters.
    pub parts: crate::parts::registry::Parts,
    /// The RK4 stability check of the linearized closed loop at the operating point.
    pub rk4: Rk4Limit,
}

impl Cohort {
    /// The virtual patient of lane `lane` (`patients`).
    pub fn patient(&self, lane: usize) -> usize {
        self.patients.map_or(lane, |p| lane % p.max(1))
    }

    /// How many different virtual patients the cohort's lanes are.
    pub fn patient_count(&self) -> usize {
        self.patients.unwrap_or(self.lanes).min(self.lanes)
    }

    /// The certified rates recorded with the gains (`aptrial design`), if any.
    pub fn certificate(&self) -> Option<&CertificateFile> {
        self.parts.observer_feedback()?.certificate.as_ref()
    }

    /// The built-in subject the cohort's patient is: the plant's when it is the IVP model, else
    /// the controller's model's (None: inline parameters, or neither).
    pub fn subject(&self) -> Option<u32> {
        self.parts.subject()
    }

    /// The basal rate (U/h) that holds the target in the controller's IVP model, with three
    /// decimals ("–" for a controller without one).
    pub fn basal_text(&self) -> String {
        self.controller_model().map_or_else(|| "–".to_string(), |m| format!("{:.3}", m.operating_point.basal_u_per_h()))
    }

    /// The IVP model the controller runs or takes its basal rate from, if it has one.
    pub fn controller_model(&self) -> Option<&ControllerModel> {
        self.parts.controller.model()
    }
}

impl Trial {
    /// Reads, parses and resolves a trial file.
    pub fn load(path: &Path, ov: &Overrides) -> Result<Trial, TrialError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| TrialError::Read { path: path.to_path_buf(), source })?;
        Trial::from_toml(path, &text, ov)
    }

    /// Parses and resolves trial text; `path` names it in errors.
    pub fn from_toml(path: &Path, text: &str, ov: &Overrides) -> Result<Trial, TrialError> {
        let raw: TrialFile = toml::from_str(text).map_err(|e| {
            let start = e.span().map_or(0, |s| s.start);
            let (line, column) = line_col(text, start);
            TrialError::Parse {
                path: path.to_path_buf(),
                line,
                column,
                message: format!(
                    "{}{}",
                    e.message().trim(),
                    key_context(text, start, e.message().starts_with("missing field"))
                ),
            }
        })?;
        resolve::resolve(path, raw, ov)
    }

    /// What the parts of cohort `c` may know of it and of the trial.
    pub fn env(&self, c: &Cohort) -> Env {
        Env {
            seed: self.seed,
            cohort: c.index,
            lanes: c.lanes,
            patients: c.patients,
            dt_min: self.dt_min,
            control_period_min: self.control_period_min,
            target_mg_dl: c.target_mg_dl,
            u_max_u_per_h: c.u_max_u_per_h,
            u_max_uu_per_min: c.u_max_uu_per_min,
            meal_model: self.meal_model,
        }
    }

    pub fn total_lanes(&self) -> usize {
        self.cohorts.iter().map(|c| c.lanes).sum()
    }
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// " (key `k` in [table])" for the key on the line at `offset`, so a type error names its field;
/// for a missing field, the table that lacks it (" in cohorts[1]", " at the top level").
fn key_context(text: &str, offset: usize, missing: bool) -> String {
    let offset = offset.min(text.len());
    let line_start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
    let line = text[line_start..].lines().next().unwrap_or("");
    let key = line.split_once('=').map(|(k, _)| k.trim()).filter(|k| !k.is_empty() && !k.starts_with('['));
    // the table the offset is in: the last header at or before its line
    let upto = &text[..line_start + line.len()];
    let headers: Vec<&str> =
        upto.lines().map(|l| l.split('#').next().unwrap_or(l).trim()).filter(|l| l.starts_with('[')).collect();
    let table = headers.last().map(|&h| match h.strip_prefix("[[").and_then(|r| r.strip_suffix("]]")) {
        Some(name) => {
            let name = name.trim();
            let nth = headers
                .iter()
                .filter(|o| o.strip_prefix("[[").and_then(|r| r.strip_suffix("]]")).map(str::trim) == Some(name))
                .count();
            format!("{name}[{}]", nth.saturating_sub(1))
        }
        None => h.to_string(),
    });
    match (missing, key, table) {
        (true, _, Some(t)) => format!(" in {t}"),
        (true, _, None) => " at the top level of the file".to_string(),
        (false, Some(k), Some(t)) => format!(" (key `{k}` in {t})"),
        (false, Some(k), None) => format!(" (key `{k}`)"),
        (false, None, _) => String::new(),
    }
}
