//! Runs a resolved trial's sampled lanes through the kernel and returns each lane's accumulators,
//! final state and divergence. `cpu` is the reference backend (rayon over blocks of lanes); the
//! GPU backend (`crate::backend::gpu`) consumes the same `Schedule`, `nominal`, `plant_values` and
//! `initial_state`.

mod acc_decl;
pub mod circadian;
pub mod dual;
pub mod kernel;
pub mod plan;
pub mod random;
pub mod real;
pub mod sampling;

use crate::metrics::bands::{BandGrid, CohortBands, INSULIN_BUCKETS};
use crate::parts::{Grid, Loop, Part, fields};
use crate::sim::kernel::Acc;
use crate::sim::real::Real;
use crate::trial::{Cohort, MetricsOn, Trial};
use serde::Serialize;

/// Floating-point precision of the integration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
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

/// What one lane's run produced (widened to f64 whatever the precision); its final state is in
/// [`CohortRun::final_states`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneOutcome {
    pub acc: Acc<f64>,
    /// The time (min) at which the state was found outside the physiological box (checked at
    /// every sample instant and at the end), if it was.
    pub diverged_at_min: Option<f64>,
}

/// What a run records besides the per-lane accumulators.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Recording {
    /// Glucose and insulin histograms per cohort and time bin (`crate::metrics::bands`).
    pub bands: bool,
    /// Full traces of the first this many lanes of each cohort.
    pub traces: usize,
}

/// Called by a backend with the lane-steps it just finished (from any thread).
pub type Progress<'a> = dyn Fn(u64) + Sync + 'a;

/// One traced lane: every sample's values, [`CohortRun::trace_names`] each (after a divergence,
/// whatever the discarded steps left: cut at `LaneOutcome::diverged_at_min`).
#[derive(Clone, Debug, PartialEq)]
pub struct LaneTrace {
    pub lane: usize,
    /// Values per sample.
    pub fields: usize,
    /// Sample-major.
    pub values: Vec<f64>,
}

impl LaneTrace {
    pub fn samples(&self) -> impl Iterator<Item = &[f64]> {
        self.values.chunks_exact(self.fields.max(1))
    }
}

/// One cohort's run: outcomes in lane order, the final states, the histograms, the traces in
/// lane order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CohortRun {
    pub outcomes: Vec<LaneOutcome>,
    /// Every lane's state at the end of the trial (for a diverged lane, whatever its discarded
    /// steps left), [`Self::state_names`] per lane, lane-major.
    pub final_states: Vec<f64>,
    /// The loop's states: the model's, the sensor's, the pump's, the controller's.
    pub state_names: Vec<String>,
    pub bands: Option<CohortBands>,
    pub traces: Vec<LaneTrace>,
    /// A trace's values: glucose at the sample instant (mg/dL), the infusion held over the step
    /// that starts there (µU/min), then the controller's states at the instant
    /// (`Controller::TRACE` names them).
    pub trace_names: Vec<String>,
    /// The daily-TIR histogram of the days that ended during the run (`metrics::days`:
    /// `DAY_TIR_BINS` bins; the lanes' last days are added from their accumulators after).
    pub day_tir: Vec<u64>,
}

impl CohortRun {
    /// Lane `lane`'s final state, in [`Self::state_names`] order.
    pub fn final_state(&self, lane: usize) -> &[f64] {
        final_state(&self.final_states, &self.state_names, lane)
    }
}

/// Lane `lane`'s final state in lane-major `states` of `names` per lane (empty past the end).
pub fn final_state<'a>(states: &'a [f64], names: &[String], lane: usize) -> &'a [f64] {
    let n = names.len();
    states.get(lane * n..(lane + 1) * n).unwrap_or(&[])
}

/// The final value of state `name` of lane `lane` in lane-major `states`.
pub fn final_value(states: &[f64], names: &[String], lane: usize, name: &str) -> Option<f64> {
    let j = names.iter().position(|s| s == name)?;
    final_state(states, names, lane).get(j).copied()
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
    /// The outcome of a lane from its accumulators and status, widened to f64.
    pub fn from_lane<T: Real>(acc: &Acc<T>, status: T, dt_min: f64) -> Self {
        let status = status.to_f64();
        LaneOutcome { acc: acc.map(T::to_f64), diverged_at_min: (status >= 0.0).then_some(status * dt_min) }
    }
}

/// The step schedule shared by every lane: meals merged per step, control and sample strides.
#[derive(Clone, Debug)]
pub struct Schedule {
    pub steps: usize,
    pub control_every: usize,
    pub sample_every: usize,
    /// (step, grams, announced grams) sorted by step, one entry per step that has meals.
    pub meals: Vec<(usize, f64, f64)>,
}

impl Schedule {
    pub fn new(trial: &Trial) -> Self {
        let mut meals: Vec<(usize, f64, f64)> = Vec::new();
        for m in &trial.meals {
            let announced = if m.announced { m.carbs_g } else { 0.0 };
            match meals.last_mut() {
                Some((s, g, a)) if *s == m.step => {
                    *g += m.carbs_g;
                    *a += announced;
                }
                _ => meals.push((m.step, m.carbs_g, announced)),
            }
        }
        Schedule { steps: trial.steps, control_every: trial.control_every, sample_every: trial.sample_every, meals }
    }
}

/// The names of the loop's states, in the order of the engine's rows and the GPU's lane buffer:
/// the model's, the sensor's, the pump's, the controller's.
pub fn state_names<L: Loop>() -> Vec<String> {
    let mut v = fields::element_names::<<L::M as Part>::State<f64>>();
    v.extend(fields::element_names::<<L::S as Part>::State<f64>>());
    v.extend(fields::element_names::<<L::P as Part>::State<f64>>());
    v.extend(fields::element_names::<<L::C as Part>::State<f64>>());
    v
}

/// The values a trace holds at each sample before the model's and the controller's states:
/// glucose (the metrics': plasma, or the sensor's with `metrics_on = "sensor"`), the infusion, the
/// sensor's measurement.
pub const TRACE_ENGINE: usize = 3;

/// The names of a trace's values (see [`CohortRun::trace_names`]).
pub fn trace_names<L: Loop>() -> Vec<String> {
    let mut v = vec!["glucose_mg_dl".to_string(), "u_uU_per_min".to_string(), "sensor_mg_dl".to_string()];
    v.extend(<L::M as crate::parts::Model>::TRACE.iter().map(|s| s.to_string()));
    v.extend(<L::C as crate::parts::Controller>::TRACE.iter().map(|s| s.to_string()));
    v
}

/// The cohort's per-lane-constant data of the engine (not of a part) in precision T.
#[derive(Clone, Copy, Debug)]
pub struct EngineNominal<T> {
    pub grid: Grid<T>,
    /// Glucose offset subtracted before summing (the cohort's target): keeps the sum of squares
    /// well conditioned in f32.
    pub g_shift: T,
    /// Insulin histogram buckets per µU/min (`bands::INSULIN_BUCKETS` / u_max).
    pub u_bucket_scale: T,
    /// The metrics count the sensor's measurement, not plasma glucose (`metrics_on`).
    pub on_sensor: bool,
    /// Consecutive samples that start or end a consensus episode (`kernel::episode_samples`).
    pub episode_samples: T,
}

impl EngineNominal<f64> {
    pub fn new(trial: &Trial, c: &Cohort) -> Self {
        EngineNominal {
            grid: Grid::new(trial.dt_min),
            g_shift: c.target_mg_dl,
            u_bucket_scale: INSULIN_BUCKETS as f64 / c.u_max_uu_per_min,
            on_sensor: c.metrics_on == MetricsOn::Sensor,
            episode_samples: crate::sim::kernel::episode_samples(trial.sample_period_min),
        }
    }

    pub fn cast<T: Real>(&self) -> EngineNominal<T> {
        EngineNominal {
            grid: self.grid.cast(),
            g_shift: T::c(self.g_shift),
            u_bucket_scale: T::c(self.u_bucket_scale),
            on_sensor: self.on_sensor,
            episode_samples: T::c(self.episode_samples),
        }
    }
}
