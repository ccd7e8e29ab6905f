//! `basal`: open loop, the pump commanded at a constant rate: the cohort's basal rate at the
//! operating point u_b (docs/MODEL.md, "The controller"), or `rate_u_per_h`. The baseline every
//! closed loop is compared against. WGSL twin: shaders/parts/controller/basal.wgsl.

use crate::error::TrialError;
use crate::parts::controller::model::ControllerModel;
use crate::parts::fields::Elem;
use crate::parts::{Controller, Empty, Env, Grid, Part, PartCx};
use crate::sim::real::Real;
use crate::sim::sampling::LaneSpec;
use crate::trial::limits::MAX_PUMP_U_PER_H;
use serde::{Deserialize, Serialize};

pub struct Basal;

crate::fields! {
    /// The commanded rate, µU/min.
    pub struct BasalNominal { u }
}

/// `[cohorts.controller]` with `kind = "basal"`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BasalFile {
    /// The rate, U/h [default: the basal rate at the cohort's target].
    pub rate_u_per_h: Option<f64>,
}

/// The checked rate as written (None: the controller's model's at the target) and the rate
/// run, µU/min.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasalConfig {
    pub rate_u_per_h: Option<f64>,
    pub rate_uu_per_min: f64,
    /// The controller's model, when it has one.
    pub model: Option<ControllerModel>,
}

impl Part for Basal {
    const KIND: &'static str = "basal";
    const ABOUT: &'static str = "open loop at the basal rate of the target (or `rate_u_per_h`)";
    const FIELDS: &'static [&'static str] = &["rate_u_per_h"];
    const WGSL: &'static str = include_str!("../../../../../shaders/parts/controller/basal.wgsl");
    type File = BasalFile;
    type Config = BasalConfig;
    type Nominal<T: Elem> = BasalNominal<T>;
    type Lane<T: Elem> = Empty<T>;
    type State<T: Elem> = Empty<T>;

    fn resolve(cx: &PartCx, f: BasalFile) -> Result<BasalConfig, TrialError> {
        if let Some(r) = f.rate_u_per_h {
            cx.within("rate_u_per_h", r, (0.0, MAX_PUMP_U_PER_H), " U/h")?;
        }
        let rate_uu_per_min = cx.basal_uu_per_min("rate_u_per_h", f.rate_u_per_h)?;
        Ok(BasalConfig { rate_u_per_h: f.rate_u_per_h, rate_uu_per_min, model: cx.design.copied() })
    }
}

impl Controller for Basal {
    const TRACE: &'static [&'static str] = &[];

    fn nominal(_: &Env, cfg: &BasalConfig) -> BasalNominal<f64> {
        BasalNominal { u: cfg.rate_uu_per_min }
    }

    fn lane(_: &Env, _: &Self::Config, _: &LaneSpec) -> Empty<f64> {
        Empty::new()
    }

    fn initial(_: &Env, _: &BasalConfig, _: &LaneSpec, _: f64) -> Empty<f64> {
        Empty::new()
    }

    fn operating_state(_: &Env, _: &BasalConfig) -> Empty<f64> {
        Empty::new()
    }

    fn model(cfg: &Self::Config) -> Option<&ControllerModel> {
        cfg.model.as_ref()
    }

    /// The rate, whatever the reading. WGSL twin: `controller_command`.
    #[inline(always)]
    fn command<T: Real>(n: &BasalNominal<T>, _: &Empty<T>, _: &Empty<T>, _: T) -> T {
        n.u
    }

    #[inline(always)]
    fn rhs<T: Real>(_: &BasalNominal<T>, _: &Empty<T>, s: &Empty<T>, _: T, _: T) -> Empty<T> {
        *s
    }

    #[inline(always)]
    fn step<T: Real>(_: &BasalNominal<T>, _: &Grid<T>, _: &Empty<T>, s: &Empty<T>, _: T, _: T) -> Empty<T> {
        *s
    }

    #[inline(always)]
    fn in_box<T: Real>(_: &Empty<T>) -> bool {
        true
    }
}
