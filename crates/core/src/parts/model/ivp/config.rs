//! The IVP model's table (`[cohorts.model] kind = "ivp"`): the patient (a built-in subject or
//! inline parameters), the relative variability of its parameters and its initial state, checked
//! against the cohort's target. The same patient syntax names a controller's own model
//! (`[cohorts.controller] model = { subject = 1 }`, `parts::controller::model`).

use super::params::{DEFAULT_INITIAL, OperatingPoint, PARAM_NAMES, Params, Variability};
use super::subjects;
use crate::error::{TrialError, num};
use crate::parts::PartCx;
use crate::parts::env::{Dist, InitialValue};
use crate::parts::units::GLUCOSE_MAX_MG_DL;
use crate::trial::limits::{
    MAX_EGP_MG_DL_PER_MIN, MAX_INSULIN_UU_ML, MAX_P3, MAX_P6, MAX_RATE_PER_MIN, MAX_X2_PER_MIN, VG_RANGE_DL,
};
use serde::{Deserialize, Serialize};

/// The table as written.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IvpFile {
    /// A built-in subject's id (`aptrial subjects`), or
    pub subject: Option<i64>,
    /// inline parameters.
    pub params: Option<ParamsFile>,
    /// Relative half-widths of the uniform factors each lane's parameters are drawn with.
    #[serde(default)]
    pub variability: VariabilityFile,
    #[serde(default)]
    pub initial: InitialFile,
}

/// Inline parameters (units as in `Params`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamsFile {
    pub p1: f64,
    pub p2: f64,
    pub p3: f64,
    pub p4: f64,
    pub p5: f64,
    pub p6: f64,
    pub egp_mg_dl_per_min: f64,
    pub vg_dl: f64,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariabilityFile {
    pub p1: Option<f64>,
    pub p2: Option<f64>,
    pub p3: Option<f64>,
    pub p4: Option<f64>,
    pub p5: Option<f64>,
    pub egp: Option<f64>,
    pub p6: Option<f64>,
    pub vg: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub struct InitialFile {
    pub x1_mg_dl: Option<InitialValue>,
    pub x2_per_min: Option<InitialValue>,
    pub x3_uU_ml: Option<InitialValue>,
    pub x4_uU_ml: Option<InitialValue>,
}

/// The checked table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IvpConfig {
    /// The built-in subject, or None for inline parameters.
    pub subject: Option<u32>,
    /// The patient's nominal parameters.
    pub nominal: Params,
    pub variability: Variability,
    /// Initial x1..x4 (d1 = d2 = 0).
    pub initial: [Dist; 4],
    /// The nominal patient's steady state at the cohort's target: where the loop is linearized.
    pub operating_point: OperatingPoint,
}

/// The patient `subject` or `params` name, checked (`<table>.subject`, `<table>.params.p1`).
pub fn patient(
    cx: &PartCx,
    subject: Option<i64>,
    params: Option<&ParamsFile>,
) -> Result<(Option<u32>, Params), TrialError> {
    match (subject, params) {
        (Some(_), Some(_)) => Err(cx.err("subject", "expected either `subject` or `params`, not both")),
        (None, None) => Err(cx.err("subject", "expected `subject = <built-in id>` or `params = { p1 = …, … }`")),
        (Some(id), None) => {
            let known: Vec<String> = subjects::all().iter().map(|s| s.id.to_string()).collect();
            let s = u32::try_from(id).ok().and_then(subjects::get).ok_or_else(|| {
                cx.err("subject", format!("expected a built-in subject id ({}), found {id}", known.join(", ")))
            })?;
            Ok((Some(s.id), s.params))
        }
        (None, Some(p)) => {
            let g = |k: &str, v: f64, max: f64, unit: &str| {
                cx.check.positive_max(&cx.field(&format!("params.{k}")), v, max, unit)
            };
            let params = Params {
                p1: g("p1", p.p1, MAX_RATE_PER_MIN, " /min")?,
                p2: g("p2", p.p2, MAX_RATE_PER_MIN, " /min")?,
                p3: g("p3", p.p3, MAX_P3, "")?,
                p4: g("p4", p.p4, MAX_RATE_PER_MIN, " /min")?,
                p5: g("p5", p.p5, MAX_RATE_PER_MIN, " /min")?,
                egp: g("egp_mg_dl_per_min", p.egp_mg_dl_per_min, MAX_EGP_MG_DL_PER_MIN, " mg/dL/min")?,
                p6: g("p6", p.p6, MAX_P6, "")?,
                vg_dl: cx.within("params.vg_dl", p.vg_dl, VG_RANGE_DL, " dL")?,
            };
            Ok((None, params))
        }
    }
}

/// The steady state of `nominal` at the cohort's target, which must be below the patient's
/// zero-insulin equilibrium (at or above it the basal infusion would be <= 0).
pub fn operating_point(cx: &PartCx, nominal: &Params) -> Result<OperatingPoint, TrialError> {
    let target = cx.env.target_mg_dl;
    let g_eq = nominal.zero_insulin_equilibrium();
    if target >= g_eq {
        return Err(cx.cohort_err(
            "target_mg_dl",
            format!(
                "expected a target below the subject's zero-insulin equilibrium EGP/p1 = {g_eq:.1} mg/dL \
                 (at or above it the basal infusion would be <= 0), found {target}"
            ),
        ));
    }
    Ok(nominal.operating_point(target))
}

pub fn resolve(cx: &PartCx, f: IvpFile) -> Result<IvpConfig, TrialError> {
    let (subject, nominal) = patient(cx, f.subject, f.params.as_ref())?;
    let operating_point = operating_point(cx, &nominal)?;
    let v = &f.variability;
    let given = [v.p1, v.p2, v.p3, v.p4, v.p5, v.egp, v.p6, v.vg];
    let mut half = [0.0; 8];
    for ((h, name), g) in half.iter_mut().zip(PARAM_NAMES).zip(given) {
        *h = half_width(cx, &format!("variability.{name}"), g)?;
    }
    let i = &f.initial;
    let written = [
        ("initial.x1_mg_dl", i.x1_mg_dl),
        ("initial.x2_per_min", i.x2_per_min),
        ("initial.x3_uU_ml", i.x3_uU_ml),
        ("initial.x4_uU_ml", i.x4_uU_ml),
    ];
    let mut initial = [Dist::Fixed(0.0); 4];
    for (j, (field, value)) in written.into_iter().enumerate() {
        let limits = if j == 0 { InitialLimits::Glucose } else { InitialLimits::state(j) };
        let value = value.map(|v| check_initial(cx, field, v, limits)).transpose()?;
        initial[j] = value.unwrap_or(InitialValue::Fixed(DEFAULT_INITIAL[j])).resolve(operating_point.x[j]);
    }
    Ok(IvpConfig { subject, nominal, variability: Variability::from_array(half), initial, operating_point })
}

/// A relative half-width in [0, 1) (absent: 0).
pub fn half_width(cx: &PartCx, field: &str, v: Option<f64>) -> Result<f64, TrialError> {
    let v = v.unwrap_or(0.0);
    if v.is_finite() && (0.0..1.0).contains(&v) {
        Ok(v)
    } else {
        Err(cx.err(field, format!("expected a relative half-width in [0, 1), found {}", num(v))))
    }
}

/// What an initial value may be: glucose in (0, 10 000] mg/dL, x2 in [0, 10] /min, x3 and x4 in
/// [0, 10 000] µU/mL.
#[derive(Clone, Copy, Debug)]
pub enum InitialLimits {
    Glucose,
    NonNegative(f64),
}

impl InitialLimits {
    fn state(j: usize) -> Self {
        InitialLimits::NonNegative(if j == 1 { MAX_X2_PER_MIN } else { MAX_INSULIN_UU_ML })
    }
}

/// Range checks of one initial value (`<table>.<field>`).
pub fn check_initial(
    cx: &PartCx,
    field: &str,
    v: InitialValue,
    limits: InitialLimits,
) -> Result<InitialValue, TrialError> {
    let (max, glucose) = match limits {
        InitialLimits::Glucose => (GLUCOSE_MAX_MG_DL, true),
        InitialLimits::NonNegative(max) => (max, false),
    };
    let ok = |x: f64| x.is_finite() && x <= max && if glucose { x > 0.0 } else { x >= 0.0 };
    let expected = if glucose { format!("in (0, {}]", num(max)) } else { format!("in [0, {}]", num(max)) };
    match v {
        InitialValue::Steady => Ok(v),
        InitialValue::Fixed(x) if ok(x) => Ok(v),
        InitialValue::Fixed(x) => Err(cx.err(field, format!("expected a value {expected}, found {}", num(x)))),
        InitialValue::Uniform(lo, hi) if !(ok(lo) && ok(hi)) => {
            Err(cx.err(field, format!("expected uniform bounds {expected}, found [{}, {}]", num(lo), num(hi))))
        }
        InitialValue::Uniform(lo, hi) if lo > hi => {
            Err(cx.err(field, format!("expected uniform = [lo, hi] with lo <= hi, found [{}, {}]", num(lo), num(hi))))
        }
        InitialValue::Uniform(..) => Ok(v),
    }
}
