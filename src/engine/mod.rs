//! Runs a resolved trial's sampled lanes through the kernel and returns each lane's accumulators,
//! final state and divergence. `cpu` is the reference backend (rayon over blocks of lanes); the
//! GPU backend (`crate::gpu`) consumes the same `Schedule`, `nominal`, `plant_values` and
//! `initial_state`.

pub mod cpu;

use crate::bands::{BandGrid, CohortBands, INSULIN_BUCKETS};
use crate::kernel::{Acc, GutRk4, Nominal, State};
use crate::real::Real;
use crate::sampling::LaneSpec;
use crate::trial::{Cohort, Trial};
use serde::Serialize;

/// Floating-point precision of the integration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Double precision: the oracle.
    F64,
    /// Single precision, the GPU kernel's operation order.
    F32,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }
}

/// What one lane's run produced (widened to f64 whatever the precision).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneOutcome {
    pub acc: Acc<f64>,
    /// The state at the end of the trial; for a diverged lane, whatever its discarded steps left.
    pub final_state: State<f64>,
    /// The time (min) at which the state was found outside the physiological box (checked at
    /// every sample instant and at the end), if it was.
    pub diverged_at_min: Option<f64>,
}

/// What a run records besides the per-lane accumulators.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Recording {
    /// Glucose and insulin histograms per cohort and time bin (`crate::bands`).
    pub bands: bool,
    /// Full traces of the first this many lanes of each cohort.
    pub traces: usize,
}

/// Called by a backend with the lane-steps it just finished (from any thread).
pub type Progress<'a> = dyn Fn(u64) + Sync + 'a;

/// Values a trace holds per sample, in [`TRACE_NAMES`] order: glucose (mg/dL) at the sample
/// instant, the infusion held over the step that starts there (µU/min), and the observer's
/// estimates h1..h4 at the instant.
pub const TRACE_NAMES: [&str; TRACE_FIELDS] = ["x1", "u", "h1", "h2", "h3", "h4"];
pub const TRACE_FIELDS: usize = 6;

/// One traced lane: every sample's values (after a divergence, whatever the discarded steps
/// left: cut at `LaneOutcome::diverged_at_min`).
#[derive(Clone, Debug, PartialEq)]
pub struct LaneTrace {
    pub lane: usize,
    pub samples: Vec<[f64; TRACE_FIELDS]>,
}

/// One cohort's run: outcomes in lane order, the histograms, the traces in lane order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CohortRun {
    pub outcomes: Vec<LaneOutcome>,
    pub bands: Option<CohortBands>,
    pub traces: Vec<LaneTrace>,
}

/// The band time grid of a trial.
pub fn band_grid(trial: &Trial) -> BandGrid {
    BandGrid::new(trial.samples_per_lane)
}

/// A lane's status while it is alive. The box is checked at every sample instant and after the
/// last step; a lane found outside it gets the step at which it was found as its status (both
/// backends store it in precision T: exact up to the 2^24 step limit).
pub const ALIVE: f64 = -1.0;

impl LaneOutcome {
    /// The outcome of a lane from its accumulators, final state and status, widened to f64.
    pub fn from_lane<T: Real>(acc: &Acc<T>, state: &State<T>, status: T, dt_min: f64) -> Self {
        let status = status.to_f64();
        LaneOutcome {
            acc: acc.map(T::to_f64),
            final_state: state.map(T::to_f64),
            diverged_at_min: (status >= 0.0).then_some(status * dt_min),
        }
    }
}

/// The step schedule shared by every lane: meals merged per step, control and sample strides.
#[derive(Clone, Debug)]
pub struct Schedule {
    pub steps: usize,
    pub control_every: usize,
    pub sample_every: usize,
    /// (step, grams) sorted by step, one entry per step that has meals.
    pub meals: Vec<(usize, f64)>,
}

impl Schedule {
    pub fn new(trial: &Trial) -> Self {
        let mut meals: Vec<(usize, f64)> = Vec::new();
        for m in &trial.meals {
            match meals.last_mut() {
                Some((s, g)) if *s == m.step => *g += m.carbs_g,
                _ => meals.push((m.step, m.carbs_g)),
            }
        }
        Schedule { steps: trial.steps, control_every: trial.control_every, sample_every: trial.sample_every, meals }
    }
}

/// The cohort's per-lane-constant data in precision T.
pub fn nominal<T: Real>(trial: &Trial, c: &Cohort) -> Nominal<T> {
    let p = &c.nominal;
    let dt = trial.dt_min;
    let t = T::c;
    Nominal {
        p1: t(p.p1),
        p2: t(p.p2),
        p3: t(p.p3),
        p4: t(p.p4),
        p5: t(p.p5),
        egp: t(p.egp),
        p6: t(p.p6),
        l: c.observer_gains.map(t),
        k: c.controller_gains.map(t),
        xs: c.operating_point.x.map(t),
        u_b: t(c.operating_point.u_b),
        u_max: t(c.u_max_uu_per_min),
        inv_tmax: t(1.0 / trial.meal_model.tmax_min),
        gut: GutRk4::new(dt, trial.meal_model.tmax_min).cast(),
        dt: t(dt),
        half_dt: t(0.5 * dt),
        dt_6: t(dt / 6.0),
        g_shift: t(c.target_mg_dl),
        u_bucket_scale: t(INSULIN_BUCKETS as f64 / c.u_max_uu_per_min),
    }
}

/// The per-lane plant values both backends store: the lane's parameters p1..p6, EGP and its meal
/// gain (mg/dL per g), in [`PLANT_NAMES`] order.
pub const PLANT_NAMES: [&str; PLANT_FIELDS] = ["p1", "p2", "p3", "p4", "p5", "egp", "p6", "meal_gain"];
pub const PLANT_FIELDS: usize = 8;

/// Lane `spec`'s plant values in [`PLANT_NAMES`] order.
pub fn plant_values(trial: &Trial, spec: &LaneSpec) -> [f64; PLANT_FIELDS] {
    let p = &spec.params;
    [p.p1, p.p2, p.p3, p.p4, p.p5, p.egp, p.p6, p.meal_gain(trial.meal_model.bioavailability)]
}

/// The initial kernel state of a lane: plant at x0, gut empty, observer at [y(0), nominal x2..x4].
pub fn initial_state(c: &Cohort, spec: &LaneSpec) -> State<f64> {
    let [x1, x2, x3, x4] = spec.x0;
    let [h2, h3, h4] = c.observer_initial;
    State { x1, x2, x3, x4, d1: 0.0, d2: 0.0, h1: x1, h2, h3, h4 }
}
