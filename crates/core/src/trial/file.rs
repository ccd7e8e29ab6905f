//! The trial file as written: serde structs that mirror the TOML one to one, unknown keys
//! rejected. `resolve` turns them into a validated [`super::Trial`]; `trials/README.md` documents
//! every field.

use serde::de;
use serde::{Deserialize, Deserializer};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub seed: u64,
    pub duration_min: Option<f64>,
    pub dt_min: Option<f64>,
    pub control_period_min: Option<f64>,
    pub sample_period_min: Option<f64>,
    #[serde(default)]
    pub meal_model: MealModelFile,
    #[serde(default)]
    pub meals: Vec<MealFile>,
    /// A daily meal plan, repeated every day with per-lane, per-day randomness.
    #[serde(default)]
    pub meal_plan: Vec<PlanMealFile>,
    /// The daily profile of insulin sensitivity (`trial::circadian`).
    pub circadian: Option<super::circadian::CircadianFile>,
    /// The layout before each model owned its table: `[initial]` and `[variability]` for every
    /// cohort. Read only by `upgrade`, which moves them into the cohorts' tables.
    pub initial: Option<toml::Table>,
    pub variability: Option<toml::Table>,
    pub cohorts: Vec<CohortFile>,
    pub reference: Option<ReferenceFile>,
    /// Lanes of each cohort whose every sample traces.csv records, unless `--traces` says
    /// otherwise [default: 0].
    pub traced_lanes: Option<usize>,
}

/// Published numbers to show next to aptrial's: one table of metric name → value per cohort.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceFile {
    pub source: String,
    pub note: Option<String>,
    pub cohorts: Vec<std::collections::BTreeMap<String, f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MealModelFile {
    pub bioavailability: Option<f64>,
    pub tmax_min: Option<f64>,
    /// The per-lane relative error of counting an announced meal's carbohydrate: a uniform
    /// half-width or a normal standard deviation (`carb_count_distribution`).
    pub carb_count_error: Option<f64>,
    pub carb_count_distribution: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MealFile {
    pub time_min: f64,
    pub carbs_g: f64,
    /// Announced to the controller (a bolus controller doses for it).
    #[serde(default)]
    pub announced: bool,
}

/// One meal of the daily plan (`[[meal_plan]]`): its nominal time of day and size, and how each
/// lane's instance of it on each day varies.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanMealFile {
    /// Minutes after midnight.
    pub time_min: f64,
    pub carbs_g: f64,
    #[serde(default)]
    pub announced: bool,
    /// Standard deviation of the time (normal) [default 0].
    pub jitter_sd_min: Option<f64>,
    /// The time is clamped to ±this around the nominal [default 3 × jitter_sd_min].
    pub max_shift_min: Option<f64>,
    /// Relative standard deviation of the size (normal, the size never below 0) [default 0].
    pub size_cv: Option<f64>,
    /// Probability that a lane skips it on a day [default 0].
    pub skip_probability: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CohortFile {
    pub label: Option<String>,
    pub lanes: i64,
    pub target_mg_dl: f64,
    pub u_max_u_per_h: f64,
    /// `"plasma"` (default) or `"sensor"`: the glucose the metrics count.
    pub metrics_on: Option<String>,
    /// The patient model: `model = "kind"`, or `[cohorts.model]` with `kind = "…"` and that
    /// kind's parameters (`parts::registry`; default the first kind).
    pub model: Option<toml::Value>,
    /// `[cohorts.sensor]`, `[cohorts.pump]`, `[cohorts.controller]`: `kind = "…"` and that kind's
    /// parameters, checked by the part (`parts::registry`).
    pub sensor: Option<toml::Table>,
    pub pump: Option<toml::Table>,
    pub controller: Option<toml::Table>,
    /// The layout before parts and before each model owned its table: the patient (`subject`,
    /// `params`) and the `observer_feedback` controller's parameters in the cohort table itself.
    /// Read only by `upgrade`, which moves them into the model's and controller's tables.
    pub subject: Option<toml::Value>,
    pub params: Option<toml::Value>,
    pub observer_gains: Option<toml::Value>,
    pub controller_gains: Option<toml::Value>,
    pub certificate: Option<toml::Value>,
}

/// The certified rates `aptrial design` records with the gains it writes.
#[derive(Clone, Debug, Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CertificateFile {
    #[serde(deserialize_with = "exact")]
    pub glucose_range_mg_dl: [f64; 2],
    pub observer_rate_per_min: f64,
    pub controller_rate_per_min: f64,
    pub designed_by: String,
}

/// An array of exactly `N` numbers: serde's fixed-size arrays would ignore extra elements.
pub fn exact<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    let v: Vec<f64> = Vec::deserialize(d)?;
    let n = v.len();
    v.try_into().map_err(|_| de::Error::invalid_length(n, &format!("an array of exactly {N} numbers").as_str()))
}

/// [`exact`] for an optional field (with `#[serde(default)]`).
pub fn exact_opt<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<Option<[f64; N]>, D::Error> {
    exact(d).map(Some)
}
