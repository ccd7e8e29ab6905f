//! `basal_bolus`: the therapy a person with type 1 diabetes does by hand. The pump runs at the
//! basal rate (the operating point's u_b, or `rate_u_per_h`), and at each announced meal
//! (`announced = true`) the controller gives a bolus of carbs / CR, plus a correction
//! (y − target) / CF when the reading y is above `correction_above_mg_dl`, at most
//! `max_bolus_u`. The carbohydrate counted is the lane's `(1 + e) × carbs`
//! (`[variability] carb_count_error`). CR and CF are given, or come from the total daily dose TDD
//! by the 500 and 1800 rules (CR = 500/TDD g/U, CF = 1800/TDD mg/dL/U); TDD is given, or taken as
//! twice the daily basal (basal about half of the daily dose). The reading is the sensor's at the
//! meal's instant (for a CGM, its last reading). WGSL twin:
//! shaders/parts/controller/basal_bolus.wgsl.

use crate::error::TrialError;
use crate::parts::controller::model::ControllerModel;
use crate::parts::fields::Elem;
use crate::parts::units::UU_PER_MIN_PER_U_PER_H;
use crate::parts::{Controller, Empty, Env, Grid, Part, PartCx};
use crate::sim::real::{Real, select};
use crate::sim::sampling::LaneSpec;
use crate::trial::limits::{MAX_BOLUS_U, MAX_PUMP_U_PER_H};
use serde::{Deserialize, Serialize};

pub struct BasalBolus;

/// µU per U.
const UU_PER_U: f64 = 1.0e6;
/// The 500 and 1800 rules' numerators (g and mg/dL per U of the daily dose).
pub const RULE_500_G: f64 = 500.0;
pub const RULE_1800_MG_DL: f64 = 1800.0;
/// The reading above which a correction is added, by default.
pub const CORRECTION_ABOVE_MG_DL: f64 = 150.0;
pub const MAX_BOLUS_DEFAULT_U: f64 = 25.0;

crate::fields! {
    /// The basal rate (µU/min); µU per g counted and per mg/dL above target; the correction
    /// threshold and the target (mg/dL); the largest bolus (µU).
    pub struct BasalBolusNominal { u, uu_per_g, uu_per_mg_dl, above, setpoint, max_bolus }
}

crate::fields! {
    /// The lane's carbohydrate-counting factor 1 + e.
    pub struct BasalBolusLane { carb_factor }
}

/// `[cohorts.controller]` with `kind = "basal_bolus"`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BasalBolusFile {
    pub rate_u_per_h: Option<f64>,
    pub cr_g_per_u: Option<f64>,
    pub cf_mg_dl_per_u: Option<f64>,
    pub tdd_u: Option<f64>,
    pub correction_above_mg_dl: Option<f64>,
    pub max_bolus_u: Option<f64>,
}

/// The checked parameters (None: derived when the cohort is known, `nominal`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasalBolusConfig {
    pub rate_u_per_h: Option<f64>,
    pub cr_g_per_u: Option<f64>,
    pub cf_mg_dl_per_u: Option<f64>,
    pub tdd_u: Option<f64>,
    pub correction_above_mg_dl: f64,
    pub max_bolus_u: f64,
    /// The basal run, µU/min: `rate_u_per_h`, or the controller's model's basal.
    pub rate_uu_per_min: f64,
    /// The controller's model, when it has one.
    pub model: Option<ControllerModel>,
}

impl BasalBolusConfig {
    /// (basal µU/min, CR g/U, CF mg/dL/U).
    pub fn therapy(&self) -> (f64, f64, f64) {
        let u = self.rate_uu_per_min;
        let tdd = self.tdd_u.unwrap_or(2.0 * 24.0 * u / UU_PER_MIN_PER_U_PER_H);
        let cr = self.cr_g_per_u.unwrap_or(RULE_500_G / tdd);
        let cf = self.cf_mg_dl_per_u.unwrap_or(RULE_1800_MG_DL / tdd);
        (u, cr, cf)
    }
}

impl Part for BasalBolus {
    const KIND: &'static str = "basal_bolus";
    const ABOUT: &'static str = "basal rate plus a meal bolus carbs/CR and a correction at each announced meal";
    const FIELDS: &'static [&'static str] =
        &["rate_u_per_h", "cr_g_per_u", "cf_mg_dl_per_u", "tdd_u", "correction_above_mg_dl", "max_bolus_u"];
    const WGSL: &'static str = include_str!("../../../../../shaders/parts/controller/basal_bolus.wgsl");
    type File = BasalBolusFile;
    type Config = BasalBolusConfig;
    type Nominal<T: Elem> = BasalBolusNominal<T>;
    type Lane<T: Elem> = BasalBolusLane<T>;
    type State<T: Elem> = Empty<T>;

    fn resolve(cx: &PartCx, f: BasalBolusFile) -> Result<BasalBolusConfig, TrialError> {
        let opt = |k: &str, v: Option<f64>, max: f64, unit: &str| {
            v.map(|v| cx.check.positive_max(&cx.field(k), v, max, unit)).transpose()
        };
        if let Some(r) = f.rate_u_per_h {
            cx.within("rate_u_per_h", r, (0.0, MAX_PUMP_U_PER_H), " U/h")?;
        }
        if f.tdd_u.is_some() && f.cr_g_per_u.is_some() && f.cf_mg_dl_per_u.is_some() {
            return Err(cx.err("tdd_u", "expected `tdd_u` only where `cr_g_per_u` or `cf_mg_dl_per_u` is left to it"));
        }
        Ok(BasalBolusConfig {
            rate_uu_per_min: cx.basal_uu_per_min("rate_u_per_h", f.rate_u_per_h)?,
            model: cx.design.copied(),
            rate_u_per_h: f.rate_u_per_h,
            cr_g_per_u: opt("cr_g_per_u", f.cr_g_per_u, 1000.0, " g/U")?,
            cf_mg_dl_per_u: opt("cf_mg_dl_per_u", f.cf_mg_dl_per_u, 1000.0, " mg/dL/U")?,
            tdd_u: opt("tdd_u", f.tdd_u, 1000.0, " U")?,
            correction_above_mg_dl: cx.within(
                "correction_above_mg_dl",
                f.correction_above_mg_dl.unwrap_or(CORRECTION_ABOVE_MG_DL),
                (40.0, 1000.0),
                " mg/dL",
            )?,
            max_bolus_u: cx.check.positive_max(
                &cx.field("max_bolus_u"),
                f.max_bolus_u.unwrap_or(MAX_BOLUS_DEFAULT_U),
                MAX_BOLUS_U,
                " U",
            )?,
        })
    }
}

impl Controller for BasalBolus {
    const TRACE: &'static [&'static str] = &[];
    const BOLUS: bool = true;

    /// The correction threshold is at least the target (a correction never removes insulin).
    fn nominal(env: &Env, cfg: &BasalBolusConfig) -> BasalBolusNominal<f64> {
        let (u, cr, cf) = cfg.therapy();
        BasalBolusNominal {
            u,
            uu_per_g: UU_PER_U / cr,
            uu_per_mg_dl: UU_PER_U / cf,
            above: cfg.correction_above_mg_dl.max(env.target_mg_dl),
            setpoint: env.target_mg_dl,
            max_bolus: cfg.max_bolus_u * UU_PER_U,
        }
    }

    fn lane(env: &Env, _: &Self::Config, spec: &LaneSpec) -> BasalBolusLane<f64> {
        BasalBolusLane { carb_factor: env.meal_model.carb_count.factor(env.seed, env.cohort, spec.patient) }
    }

    fn initial(_: &Env, _: &BasalBolusConfig, _: &LaneSpec, _: f64) -> Empty<f64> {
        Empty::new()
    }

    fn operating_state(_: &Env, _: &BasalBolusConfig) -> Empty<f64> {
        Empty::new()
    }

    fn model(cfg: &Self::Config) -> Option<&ControllerModel> {
        cfg.model.as_ref()
    }

    /// The basal rate. WGSL twin: `controller_command`.
    #[inline(always)]
    fn command<T: Real>(n: &BasalBolusNominal<T>, _: &BasalBolusLane<T>, _: &Empty<T>, _: T) -> T {
        n.u
    }

    /// min(counted carbs / CR + correction, max), µU. WGSL twin: `controller_bolus`.
    #[inline(always)]
    fn bolus<T: Real>(n: &BasalBolusNominal<T>, p: &BasalBolusLane<T>, _: &Empty<T>, y: T, grams: T) -> T {
        let correction = select(y > n.above, (y - n.setpoint) * n.uu_per_mg_dl, T::ZERO);
        (grams * p.carb_factor).fma(n.uu_per_g, correction).min(n.max_bolus)
    }

    #[inline(always)]
    fn rhs<T: Real>(_: &BasalBolusNominal<T>, _: &BasalBolusLane<T>, s: &Empty<T>, _: T, _: T) -> Empty<T> {
        *s
    }

    #[inline(always)]
    fn step<T: Real>(
        _: &BasalBolusNominal<T>,
        _: &Grid<T>,
        _: &BasalBolusLane<T>,
        s: &Empty<T>,
        _: T,
        _: T,
    ) -> Empty<T> {
        *s
    }

    #[inline(always)]
    fn in_box<T: Real>(_: &Empty<T>) -> bool {
        true
    }
}
