//! The daily meal plan's draws (`[[meal_plan]]`): lane k's instance of plan meal j on day d, its
//! step, its grams and the grams it announces, from the lane's counter-based streams
//! (`random::MEAL_TIME`, `random::MEAL_SIZE`, draw q = d × meals + j), so they are the same for
//! any lane count, chunking, thread count and backend. Both engines keep one pending plan meal per
//! lane (slot q), eat it at its step and draw slot q + 1. WGSL twin: shaders/plan.wgsl.

use crate::sim::random::{self, Uniform, draw_at, normal};
use crate::sim::real::{Real, select};
use crate::trial::Trial;
use crate::trial::limits::DAY_MIN;

crate::fields! {
    /// One plan meal in the engines' form: its nominal step within the day, its largest shift
    /// (whole steps), the time's standard deviation (steps), its carbohydrate (g), the size's
    /// relative standard deviation, the probability of skipping it, 1 when it is announced.
    pub struct PlanEntry { step, max_shift, sd_steps, carbs_g, size_cv, skip_probability, announced }
}

crate::fields! {
    /// A lane's instance of a plan meal: its step (a whole number), the grams eaten (0 when
    /// skipped) and the grams announced to the controller.
    pub struct PlanDraw { step, grams, announced }
}

/// A step no meal falls on (past `trial::MAX_STEPS`, exact in f32): a lane's pending meal when
/// its plan is over.
pub const NO_MEAL_STEP: f64 = 33_554_432.0;

/// Lane's instance of plan meal `e` on the day that starts at step `day_step`, from its three
/// uniforms: the time's shift is the normal deviate of `u_time` times sd, rounded to a whole step
/// and clamped to ±max_shift; the size carbs × max(0, 1 + cv × the normal deviate of `u_size`);
/// skipped (0 g) when `u_skip` < the skip probability. The multiply-adds are `fma`s on both
/// sides, so no compiler's contraction moves a rounding. WGSL twin: `plan_meal` in
/// shaders/plan.wgsl.
#[inline(always)]
pub fn plan_meal<T: Real>(e: &PlanEntry<T>, day_step: T, u_time: T, u_skip: T, u_size: T) -> PlanDraw<T> {
    let shift = e.sd_steps.fma(normal(u_time), T::c(0.5)).floor().max(-e.max_shift).min(e.max_shift);
    let size = e.carbs_g * e.size_cv.fma(normal(u_size), T::ONE).max(T::ZERO);
    let grams = select(u_skip < e.skip_probability, T::ZERO, size);
    PlanDraw { step: day_step + e.step + shift, grams, announced: grams * e.announced }
}

/// A trial's meal plan in the engines' form.
#[derive(Clone, Debug)]
pub struct Plan<T: Copy> {
    pub entries: Vec<PlanEntry<T>>,
    pub steps_per_day: u32,
    /// Slots (lane meals) over the trial: days × meals, days = ⌈steps / steps_per_day⌉.
    pub slots: u32,
}

impl Plan<f64> {
    /// The trial's plan; None when it has none.
    pub fn new(trial: &Trial) -> Option<Self> {
        if trial.meal_plan.is_empty() {
            return None;
        }
        let spd = (DAY_MIN / trial.dt_min).round() as u32;
        let entries = trial
            .meal_plan
            .iter()
            .map(|m| PlanEntry {
                step: m.step as f64,
                max_shift: m.max_shift_steps as f64,
                sd_steps: m.jitter_sd_min / trial.dt_min,
                carbs_g: m.carbs_g,
                size_cv: m.size_cv,
                skip_probability: m.skip_probability,
                announced: if m.announced { 1.0 } else { 0.0 },
            })
            .collect::<Vec<_>>();
        let days = trial.steps.div_ceil(spd as usize) as u32;
        Some(Plan { slots: days * entries.len() as u32, entries, steps_per_day: spd })
    }

    pub fn cast<T: Real>(&self) -> Plan<T> {
        Plan {
            entries: self.entries.iter().map(|e| crate::parts::fields::convert(e, T::c)).collect(),
            steps_per_day: self.steps_per_day,
            slots: self.slots,
        }
    }

    /// The first slot whose window ends at or after `step` (a lane's pending meal at a
    /// dispatch's first step is this slot's, or the next one's when its instance fell before).
    pub fn first_slot(&self, step: usize) -> u32 {
        let m = self.entries.len() as u32;
        let end = |q: u32| {
            let e = &self.entries[(q % m) as usize];
            (q / m) as usize * self.steps_per_day as usize + (e.step + e.max_shift) as usize
        };
        // the windows' ends increase with q
        let (mut lo, mut hi) = (0u32, self.slots);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if end(mid) < step { lo = mid + 1 } else { hi = mid }
        }
        lo
    }
}

impl<T: Real + Uniform> Plan<T> {
    /// Lane `lane`'s (its patient's) instance of slot q of cohort `cohort` under `key`; past the
    /// last slot, a meal that never comes ([`NO_MEAL_STEP`]). WGSL twin: `plan_draw`.
    #[inline(always)]
    pub fn draw(&self, key: [u32; 2], cohort: u32, lane: u32, q: u32) -> PlanDraw<T> {
        if q >= self.slots {
            return PlanDraw { step: T::c(NO_MEAL_STEP), grams: T::ZERO, announced: T::ZERO };
        }
        let m = self.entries.len() as u32;
        let w = draw_at(key, cohort, lane, random::MEAL_TIME, q);
        let v = draw_at(key, cohort, lane, random::MEAL_SIZE, q);
        let day_step = T::c(((q / m) * self.steps_per_day) as f64);
        plan_meal(
            &self.entries[(q % m) as usize],
            day_step,
            T::uniform(w[0], w[1]),
            T::uniform(w[2], w[3]),
            T::uniform(v[0], v[1]),
        )
    }
}
