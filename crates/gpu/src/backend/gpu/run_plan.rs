//! What the chunks and dispatches of one GPU run share: the trial-wide tables of the `meals`
//! buffer, each cohort's trace slots, and the `Dispatch` uniform of each dispatch
//! (`Context::run_typed` in context/mod.rs runs them).

use super::layout::{Dispatch, MEAL_FIELDS};
use crate::metrics::bands::BandGrid;
use crate::sim::circadian::CircadianTable;
use crate::sim::plan::Plan;
use crate::sim::real::Real;
use crate::sim::sampling::LaneSpec;
use crate::sim::{Recording, Schedule};
use crate::trial::{Cohort, MetricsOn, Trial};

/// The `meals` buffer's contents: the trial's meals (step, grams, announced grams), one blank
/// entry (a binding may not be empty; the kernel never reads past `meal_end`), the daily plan's
/// entries from `plan_at` (`load_plan_entry`), the circadian table from `circ_at` (its cv, then
/// the deviations: `circadian_lane_scale`, `advance`).
pub struct Tables<T> {
    pub meals: Vec<T>,
    plan: Option<Plan<f64>>,
    plan_at: u32,
    circ_at: u32,
    /// Steps of a day of the plan or the circadian profile (0 without either).
    steps_per_day: u32,
}

impl<T: Real> Tables<T> {
    pub fn new(trial: &Trial, sched: &Schedule) -> Self {
        let mut meals: Vec<T> = sched.meals.iter().flat_map(|&(s, g, a)| [T::c(s as f64), T::c(g), T::c(a)]).collect();
        meals.extend([T::ZERO; MEAL_FIELDS]);
        let plan = Plan::new(trial);
        let plan_at = meals.len() as u32;
        if let Some(p) = &plan {
            meals.extend(p.entries.iter().flat_map(|e| crate::parts::fields::to_vec(e).into_iter().map(T::c)));
        }
        let circadian = CircadianTable::new(trial);
        let circ_at = meals.len() as u32;
        if let Some(c) = &circadian {
            meals.push(T::c(c.amplitude_cv));
            meals.extend(c.dev.iter().map(|&d| T::c(d)));
        }
        let steps_per_day =
            plan.as_ref().map(|p| p.steps_per_day).or(circadian.as_ref().map(|c| c.steps_per_day)).unwrap_or(0);
        Tables { meals, plan, plan_at, circ_at, steps_per_day }
    }
}

/// Each cohort's traced lanes and where their samples go in the `traces` buffer. A cohort's
/// lanes are a run of consecutive lanes (a shard's slice) whose first lane's index counts the
/// draws; its traced lanes are the first `rec.traces` lanes of the trial among them, and the
/// slots follow trial order.
pub struct TraceSlots {
    /// Each cohort's first lane's index in the trial.
    pub lane0: Vec<usize>,
    /// Each cohort's traced lanes and its first slot.
    pub traced: Vec<usize>,
    pub slot_base: Vec<usize>,
    /// Slots in all, and the values of one sample of a slot (the widest loop's trace fields).
    pub slots: usize,
    pub stride: usize,
}

impl TraceSlots {
    pub fn new(cohorts: &[(&Cohort, &[LaneSpec])], rec: &Recording, stride: usize) -> Self {
        let lane0: Vec<usize> = cohorts.iter().map(|(_, s)| s.first().map_or(0, |l| l.index)).collect();
        let traced: Vec<usize> =
            cohorts.iter().zip(&lane0).map(|((_, s), &l0)| rec.traces.saturating_sub(l0).min(s.len())).collect();
        let slot_base: Vec<usize> = traced.iter().scan(0, |acc, &n| Some(std::mem::replace(acc, *acc + n))).collect();
        let slots = traced.iter().sum();
        TraceSlots { lane0, traced, slot_base, slots, stride }
    }
}

/// What every dispatch's uniform of one run shares.
pub struct DispatchPlan<'a, T> {
    pub sched: &'a Schedule,
    pub grid: BandGrid,
    /// Whether the histograms are recorded.
    pub bands: bool,
    /// Lanes per chunk (the per-lane buffers' stride) and per bin workgroup.
    pub cap: usize,
    pub bin_lanes: u32,
    /// The random draws' key (the trial's seed).
    pub key: [u32; 2],
    pub tables: &'a Tables<T>,
    pub traces: &'a TraceSlots,
    /// Samples of a day of the metrics over days; of the daily-TIR histogram (0: not recorded),
    /// which starts at `day_tir_at` (u32s) in the `bands` buffer.
    pub day_samples: u32,
    pub day_tir_samples: u32,
    pub day_tir_at: u32,
}

impl<T> DispatchPlan<'_, T> {
    /// The uniform of the dispatch of steps `step..end` of lanes `first..first + n` of cohort
    /// `ci` of the run, whose sensor reads every `read_every` steps and draws every `draw_every`
    /// readings.
    #[allow(clippy::too_many_arguments)]
    pub fn dispatch(
        &self,
        ci: usize,
        cohort: &Cohort,
        (read_every, draw_every): (usize, usize),
        first: usize,
        n: usize,
        step: usize,
        end: usize,
    ) -> Dispatch {
        let (sched, t, tr) = (self.sched, self.tables, self.traces);
        let meal_at = |s: usize| sched.meals.partition_point(|&(m, _, _)| m < s) as u32;
        let plan = t.plan.as_ref();
        let mut d = Dispatch {
            lane_count: n as u32,
            stride: self.cap as u32,
            step_begin: step as u32,
            step_end: end as u32,
            meal_begin: meal_at(step),
            meal_end: meal_at(end),
            control_every: sched.control_every as u32,
            sample_every: sched.sample_every as u32,
            samples: self.grid.samples as u32,
            band_every: if self.bands { self.grid.band_every as u32 } else { 0 },
            band_times: self.grid.times as u32,
            cohort: ci as u32,
            bin_lanes: self.bin_lanes,
            final_check: u32::from(end == sched.steps),
            trace_lanes: tr.traced[ci].saturating_sub(first).min(n) as u32,
            trace_slot: (tr.slot_base[ci] + first) as u32,
            trace_stride: tr.stride as u32,
            lane_begin: (tr.lane0[ci] + first) as u32,
            key_lo: self.key[0],
            key_hi: self.key[1],
            rng_cohort: cohort.index as u32,
            rng_patients: cohort.patient_count().max(1) as u32,
            read_every: read_every as u32,
            draw_every: draw_every as u32,
            metrics_on_sensor: u32::from(cohort.metrics_on == MetricsOn::Sensor),
            plan_at: t.plan_at,
            plan_meals: plan.map_or(0, |p| p.entries.len() as u32),
            plan_slots: plan.map_or(0, |p| p.slots),
            plan_first: plan.map_or(0, |p| p.first_slot(step)),
            steps_per_day: t.steps_per_day,
            circ_at: t.circ_at,
            day_samples: self.day_samples,
            day_tir_at: self.day_tir_at,
            day_tir_samples: self.day_tir_samples,
            ..Dispatch::default()
        };
        d.set_clock();
        d
    }
}
