//! `observer_feedback_sets`: the paper's observer and state feedback (`observer_feedback`) with
//! one gain set per group of lanes, all on the same virtual patients: with S sets and
//! `lanes` = S × P, lane k runs set k / P on patient k mod P (`Cohort::patients`: the same
//! parameters and random draws for every set). `aptrial tune` runs a generation of candidates as
//! one such cohort; a trial may use it to compare gain sets on the same patients in one run (the
//! cohort's statistics pool every set; lanes.csv's lane k is set k / P). The gains are per-lane
//! values (the lane buffer), the model and operating point per cohort.
//! WGSL twin: shaders/parts/controller/observer_core.wgsl (with observer_feedback_sets.wgsl).

use super::observer_feedback::{ObserverFeedback, ObserverFeedbackConfig, ObserverNominal, ObserverState};
use crate::error::TrialError;
use crate::parts::controller::model::ControllerModel;
use crate::parts::fields::Elem;
use crate::parts::{Controller, Empty, Env, Grid, Part, PartCx};
use crate::sim::real::Real;
use crate::sim::sampling::LaneSpec;
use crate::trial::limits::{MAX_CONTROLLER_GAIN, MAX_GAIN_SETS, MAX_OBSERVER_GAIN};
use serde::{Deserialize, Serialize};

pub struct ObserverFeedbackSets;

crate::fields! {
    /// The nominal parameters (the observer's model), the operating point x* and u_b (µU/min).
    pub struct SetsNominal { p1, p2, p3, p4, p5, egp, p6, xs[4], u_b }
}

crate::fields! {
    /// A lane's gains: l1..l4 (observer) and k1..k4 (controller, µU/min per unit of each state).
    pub struct SetsLane { l1, l2, l3, l4, k1, k2, k3, k4 }
}

/// Four numbers, exactly.
#[derive(Debug, Deserialize)]
pub struct Four(#[serde(deserialize_with = "crate::trial::exact")] pub [f64; 4]);

/// `[cohorts.controller]` with `kind = "observer_feedback_sets"`: the i-th observer gains go
/// with the i-th controller gains.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetsFile {
    pub observer_gains: Vec<Four>,
    pub controller_gains: Vec<Four>,
}

/// One gain set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GainSet {
    pub observer_gains: [f64; 4],
    pub controller_gains: [f64; 4],
}

impl GainSet {
    /// The set as the paper's controller's parameters with model `model` (no certificate).
    pub fn config(&self, model: ControllerModel) -> ObserverFeedbackConfig {
        ObserverFeedbackConfig {
            observer_gains: self.observer_gains,
            controller_gains: self.controller_gains,
            certificate: None,
            model,
        }
    }
}

/// The checked gain sets, in lane-group order, and the observer's model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SetsConfig {
    pub sets: Vec<GainSet>,
    pub model: ControllerModel,
}

impl SetsConfig {
    /// The set lane `lane` of the cohort runs (`Env::patients` lanes per set).
    pub fn set_of(&self, env: &Env, lane: usize) -> &GainSet {
        let per = env.patient_count().max(1);
        &self.sets[(lane / per).min(self.sets.len() - 1)]
    }
}

impl Part for ObserverFeedbackSets {
    const KIND: &'static str = "observer_feedback_sets";
    const ABOUT: &'static str =
        "the paper's observer and state feedback with one gain set per group of lanes, on the same patients";
    const FIELDS: &'static [&'static str] = &["observer_gains", "controller_gains"];
    const WGSL: &'static str = concat!(
        include_str!("../../../../../shaders/parts/controller/observer_core.wgsl"),
        include_str!("../../../../../shaders/parts/controller/observer_feedback_sets.wgsl")
    );
    type File = SetsFile;
    type Config = SetsConfig;
    type Nominal<T: Elem> = SetsNominal<T>;
    type Lane<T: Elem> = SetsLane<T>;
    type State<T: Elem> = ObserverState<T>;

    /// `ObserverCore`, the struct observer_core.wgsl's functions take.
    fn wgsl_types() -> String {
        crate::parts::fields::wgsl_struct::<ObserverNominal<f64>>("ObserverCore")
    }

    fn resolve(cx: &PartCx, f: SetsFile) -> Result<SetsConfig, TrialError> {
        let n = f.observer_gains.len();
        if n == 0 || n > MAX_GAIN_SETS {
            return Err(cx.err("observer_gains", format!("expected 1 to {MAX_GAIN_SETS} gain sets, found {n}")));
        }
        if f.controller_gains.len() != n {
            return Err(cx.err(
                "controller_gains",
                format!(
                    "expected one controller gain set per observer gain set ({n}), found {}",
                    f.controller_gains.len()
                ),
            ));
        }
        let mut sets = Vec::with_capacity(n);
        for (i, (l, k)) in f.observer_gains.iter().zip(&f.controller_gains).enumerate() {
            for (j, v) in l.0.iter().enumerate() {
                cx.finite_abs(&format!("observer_gains[{i}][{j}]"), *v, MAX_OBSERVER_GAIN)?;
            }
            for (j, v) in k.0.iter().enumerate() {
                cx.finite_abs(&format!("controller_gains[{i}][{j}]"), *v, MAX_CONTROLLER_GAIN)?;
            }
            sets.push(GainSet { observer_gains: l.0, controller_gains: k.0 });
        }
        Ok(SetsConfig { sets, model: cx.controller_model()? })
    }
}

/// The paper's controller's nominal values for a lane: the cohort's model and operating point,
/// the lane's gains. (Register moves once inlined.) WGSL twin: `observer_core`.
#[inline(always)]
fn core<T: Real>(n: &SetsNominal<T>, p: &SetsLane<T>) -> ObserverNominal<T> {
    ObserverNominal {
        p1: n.p1,
        p2: n.p2,
        p3: n.p3,
        p4: n.p4,
        p5: n.p5,
        egp: n.egp,
        p6: n.p6,
        l: [p.l1, p.l2, p.l3, p.l4],
        k: [p.k1, p.k2, p.k3, p.k4],
        xs: n.xs,
        u_b: n.u_b,
    }
}

impl Controller for ObserverFeedbackSets {
    const TRACE: &'static [&'static str] = ObserverFeedback::TRACE;

    fn nominal(_: &Env, cfg: &SetsConfig) -> SetsNominal<f64> {
        let (p, op) = (&cfg.model.nominal, &cfg.model.operating_point);
        let (p1, p2, p3, p4, p5, egp, p6) = (p.p1, p.p2, p.p3, p.p4, p.p5, p.egp, p.p6);
        SetsNominal { p1, p2, p3, p4, p5, egp, p6, xs: op.x, u_b: op.u_b }
    }

    fn lane(env: &Env, cfg: &SetsConfig, spec: &LaneSpec) -> SetsLane<f64> {
        let s = cfg.set_of(env, spec.index);
        let ([l1, l2, l3, l4], [k1, k2, k3, k4]) = (s.observer_gains, s.controller_gains);
        SetsLane { l1, l2, l3, l4, k1, k2, k3, k4 }
    }

    fn initial(_: &Env, cfg: &SetsConfig, _: &LaneSpec, y0: f64) -> ObserverState<f64> {
        ObserverState::initial(&cfg.model, y0)
    }

    fn operating_state(_: &Env, cfg: &SetsConfig) -> ObserverState<f64> {
        ObserverState::operating(&cfg.model)
    }

    fn model(cfg: &SetsConfig) -> Option<&ControllerModel> {
        Some(&cfg.model)
    }

    /// `ObserverFeedback::command` with the lane's gains. WGSL twin: `controller_command`.
    #[inline(always)]
    fn command<T: Real>(n: &SetsNominal<T>, p: &SetsLane<T>, s: &ObserverState<T>, y: T) -> T {
        ObserverFeedback::command(&core(n, p), &Empty::new(), s, y)
    }

    /// `ObserverFeedback::rhs` with the lane's gains.
    #[inline(always)]
    fn rhs<T: Real>(n: &SetsNominal<T>, p: &SetsLane<T>, s: &ObserverState<T>, u: T, y: T) -> ObserverState<T> {
        ObserverFeedback::rhs(&core(n, p), &Empty::new(), s, u, y)
    }

    /// `ObserverFeedback::step` with the lane's gains. WGSL twin: `controller_step`.
    #[inline(always)]
    fn step<T: Real>(
        n: &SetsNominal<T>,
        g: &Grid<T>,
        p: &SetsLane<T>,
        s: &ObserverState<T>,
        u: T,
        y: T,
    ) -> ObserverState<T> {
        ObserverFeedback::step(&core(n, p), g, &Empty::new(), s, u, y)
    }

    #[inline(always)]
    fn in_box<T: Real>(s: &ObserverState<T>) -> bool {
        ObserverFeedback::in_box(s)
    }
}
