//! The engine's per-lane functions that are not a part's: the metric accumulation at each
//! sample, the Kovatchev risk, the histogram buckets, the flush of tiny states. Scalar and generic
//! over precision; the CPU engine calls them inside loops over lanes (so they vectorize) and the
//! WGSL kernel (`shaders/lanes.wgsl`) is their twin: the same function names and operation order.
//! The closed loop itself is made of parts (`crate::parts`).

use crate::metrics::bands::{GLUCOSE_BUCKETS, INSULIN_BUCKETS};
use crate::sim::real::{Real, select};
use crate::trial::limits::DAY_MIN;

crate::accumulators! {
    /// Fixed-size per-lane metric accumulators: counts of samples, shifted sums, risk sums,
    /// extremes, episode trackers, the day's values. `metrics::LaneMetrics::from_acc` turns them
    /// into the clinical metrics. Declared once: the struct, [`ACC_NAMES`] (the GPU's accumulator
    /// buffer and WGSL struct), the flat form ([`Acc::to_array`]) and the episode kinds follow.
    scalars {
        /// Samples taken.
        n,
        /// Samples below 70, below 54, below 50, above 140, above 180, above 250 mg/dL.
        below70, below54, below50, above140, above180, above250,
        /// Sum of (g − shift) and of (g − shift)².
        s1, s2,
        /// Sums of the Kovatchev low and high risk r(g).
        risk_lo, risk_hi,
        min, max,
    }
    /// The consensus episodes, in this order: (name in the metrics, threshold mg/dL, a sample
    /// below the threshold is beyond it).
    episodes ep {
        0: "hypo54" (BELOW_54_MG_DL, true),
        1: "hypo70" (BELOW_70_MG_DL, true),
        2: "hyper250" (ABOVE_250_MG_DL, false),
        3: "hyper180" (ABOVE_180_MG_DL, false),
    }
    days {
        /// Over days of [`day_samples`] samples (the first from sample 0): Kovatchev's ADRR (the
        /// current day's largest low and high risk r(g), the sum of the completed days' LR + HR
        /// and their number), the current day's samples in 70-180 mg/dL and its samples (the
        /// daily TIR, `metrics::days`).
        day_lr, day_hr, adrr_sum, days, day_in, day_n,
    }
}

/// One kind of glycaemic episode, tracked at each sample (the international consensus, Battelino
/// et al. 2023, after Danne et al. 2017): an episode begins with at least 15 minutes
/// (`episode_samples`, [`episode_samples`]) of consecutive samples beyond its threshold and ends
/// with at least 15 minutes of consecutive samples back within it. Its duration runs from its
/// first sample beyond the threshold to its last one (the shorter returns in between included, the
/// ending 15 minutes not): the samples after which the tracker is inside an episode are exactly
/// that many for a closed episode (each starts k − 1 samples late and ends k samples late), and an
/// open one's is corrected from its state ([`Episode::samples`]). WGSL twin: the `Episode` struct
/// (generated) and `episode_step`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Episode<T> {
    /// With k = `episode_samples`: below k, outside an episode, the consecutive samples beyond the
    /// threshold so far; from k to 2k − 1, inside one, k plus the consecutive samples back within
    /// it so far.
    pub state: T,
    /// Episodes begun.
    pub count: T,
    /// Samples after which the tracker was inside an episode.
    pub inside: T,
}

impl Episode<f64> {
    /// The samples from each episode's first sample beyond the threshold to its last, `k`
    /// consecutive samples starting and ending one: `inside`, plus, for an episode still open,
    /// its first k − 1 samples less the returns since its last sample beyond (`state` − k).
    pub fn samples(&self, k: f64) -> f64 {
        if self.state >= k { self.inside + (2.0 * k - 1.0 - self.state) } else { self.inside }
    }
}

/// The fields of [`Episode`], in order.
pub const EPISODE_NAMES: [&str; EPISODE_FIELDS] = ["state", "count", "inside"];
/// Number of fields of [`Episode`].
pub const EPISODE_FIELDS: usize = 3;
/// The consensus's minimum duration of an episode's start and of its end, minutes.
pub const EPISODE_MIN: f64 = 15.0;

/// Consecutive samples that make [`EPISODE_MIN`] at a sample period of `sample_min`: each sample
/// stands for `sample_min` minutes (3 at 5 min, 15 at 1 min; at least 1).
pub fn episode_samples(sample_min: f64) -> f64 {
    (EPISODE_MIN / sample_min - 1e-9).ceil().max(1.0)
}

/// `acc + inc` where `m`, else `acc`, as `acc + select(m, inc, 0)`: the accumulators change by
/// increments added unconditionally, so that the CPU engine stores each row back with a plain
/// store, not a masked one (on AVX2 a `vmaskmovpd` for each `select(m, new, old)` written back to
/// its row, which cost a fifth of a run's time there). The same value
/// wherever acc is not −0, which no accumulator ever is. WGSL twin: `add_if` in shaders/lanes.wgsl.
#[inline(always)]
pub fn add_if<T: Real>(m: bool, acc: T, inc: T) -> T {
    acc + select(m, inc, T::ZERO)
}

/// The episode tracker `e` after a sample that is beyond its threshold (`hit`) or not, with `k`
/// consecutive samples starting and ending an episode; unchanged unless `alive`.
/// WGSL twin: `episode_step` in shaders/lanes.wgsl.
#[inline(always)]
pub fn episode_step<T: Real>(e: Episode<T>, hit: bool, k: T, alive: bool) -> Episode<T> {
    let one = T::ONE;
    let zero = T::ZERO;
    let next = e.state + one;
    // beyond: one more outside, the start at k, or back to k (no returns) inside; within: 0
    // outside, one more return inside until the k-th ends the episode
    let kept = (e.state >= k) & (next < k + k);
    let state = select(hit, next.min(k), select(kept, next, zero));
    let start = hit & (next == k);
    // unchanged unless alive, as increments (exact on these small integers)
    Episode {
        state: add_if(alive, e.state, state - e.state),
        count: add_if(alive & start, e.count, one),
        inside: add_if(alive & (state >= k), e.inside, one),
    }
}

/// [`ACC_NAMES`] as a `fields!` layout (every field a scalar): the WGSL `Acc` struct's.
pub const ACC_LAYOUT: [(&str, usize); ACC_FIELDS] = {
    let mut a = [("", 0); ACC_FIELDS];
    let mut i = 0;
    while i < ACC_FIELDS {
        a[i] = (ACC_NAMES[i], 0);
        i += 1;
    }
    a
};

/// States smaller than this in magnitude are set to 0 at each sample instant, on both backends:
/// a gut emptying after the last meal would otherwise decay into subnormal numbers, which the CPU
/// computes some hundred times slower (and a GPU flushes to zero on its own). Far below anything
/// physical in any state's unit, and above f32's smallest normal number (1.2e-38).
pub const FLUSH_BELOW: f64 = 1.0e-30;

/// `v`, or 0 where `due` and |v| < FLUSH_BELOW. WGSL twin: each line of the generated `*_flush`.
#[inline(always)]
pub fn flush_value<T: Real>(v: T, due: bool) -> T {
    let t = T::c(FLUSH_BELOW);
    select(due & (v > -t) & (v < t), T::ZERO, v)
}

/// Any state beyond ±STATE_BOUND counts as diverged (a finite stand-in for "not infinite" that
/// f32 can hold).
pub const STATE_BOUND: f64 = 1.0e30;

/// Kovatchev's symmetrized glucose f(g) = 1.509 ((ln g)^1.084 − 5.381); samples below
/// `RISK_FLOOR_MG_DL` are scored at the floor (ln of a glucose under 1 mg/dL is not defined in
/// the formula). Three stages, so the GPU kernel can spread this long chain of dependent
/// operations over the steps after the sample: [`risk_ln`], [`risk_ln_ln`], [`risk_of`].
/// WGSL twin: `risk_f` in shaders/lanes.wgsl.
#[inline(always)]
pub fn risk_f<T: Real>(g: T) -> T {
    risk_of(risk_ln_ln(risk_ln(g)))
}

/// ln of the glucose (at least the floor). WGSL twin: `risk_ln`.
#[inline(always)]
pub fn risk_ln<T: Real>(g: T) -> T {
    g.max(T::c(RISK_FLOOR_MG_DL)).ln()
}

/// ln ln g (the argument kept positive). WGSL twin: `risk_ln_ln`.
#[inline(always)]
pub fn risk_ln_ln<T: Real>(lg: T) -> T {
    lg.max(T::c(RISK_LN_FLOOR)).ln()
}

/// f from ln ln g: (ln g)^1.084 as exp(1.084 ln ln g), which is `real::powf`. WGSL twin: `risk_of`.
#[inline(always)]
pub fn risk_of<T: Real>(llg: T) -> T {
    T::c(RISK_SCALE) * ((T::c(RISK_EXPONENT) * llg).exp() - T::c(RISK_OFFSET))
}

/// The glucose below which the risk function is evaluated at the floor, mg/dL.
pub const RISK_FLOOR_MG_DL: f64 = 1.0;
/// The floor of ln g before its logarithm (keeps it positive).
pub const RISK_LN_FLOOR: f64 = 1.0e-30;
/// Kovatchev's f(g) = RISK_SCALE ((ln g)^RISK_EXPONENT − RISK_OFFSET) and r(g) = RISK_WEIGHT f²
/// (docs/MODEL.md, "Metrics"); one place for the kernel, its WGSL twin (through the prelude) and
/// the two-pass reference in `metrics`.
pub const RISK_SCALE: f64 = 1.509;
pub const RISK_EXPONENT: f64 = 1.084;
pub const RISK_OFFSET: f64 = 5.381;
pub const RISK_WEIGHT: f64 = 10.0;
/// The glucose thresholds of the counts, mg/dL: below 70, 54, 50; above 180, 250.
pub const BELOW_70_MG_DL: f64 = 70.0;
pub const BELOW_54_MG_DL: f64 = 54.0;
pub const BELOW_50_MG_DL: f64 = 50.0;
pub const ABOVE_180_MG_DL: f64 = 180.0;
/// The top of the consensus's tight range 70-140 mg/dL.
pub const ABOVE_140_MG_DL: f64 = 140.0;
pub const ABOVE_250_MG_DL: f64 = 250.0;

/// Samples of one day of the metrics over days at a sample period of `sample_min`: 1440 /
/// sample_min rounded (exact when the period divides a day, as every usual one does; at least 1).
pub fn day_samples(sample_min: f64) -> f64 {
    (DAY_MIN / sample_min).round().max(1.0)
}

/// Whether sample `k` starts a new day after the first (a multiple of `day` samples, not 0): the
/// last day's risk maxima and its daily TIR are folded before it counts.
pub fn new_day(k: usize, day: usize) -> bool {
    k > 0 && k.is_multiple_of(day.max(1))
}

/// The extremes' start values (`Acc::empty`): min at +this, max at −this, so the first sample sets
/// both; finite and in f32's range, so WGSL can write them.
pub const ACC_EXTREME: f64 = 3.0e38;

/// Adds the sample `g` (mg/dL) to the accumulators when `alive`; `k` is [`episode_samples`],
/// `new_day` whether the sample starts a new day ([`new_day`]). WGSL twin: the sample stages of
/// `body_U` (crates/gpu/src/backend/gpu/bodies.rs), which end in `accumulate_risk`.
#[inline(always)]
pub fn accumulate<T: Real>(a: &mut Acc<T>, g: T, shift: T, k: T, alive: bool, new_day: bool) {
    accumulate_risk(a, g, risk_f(g), shift, k, alive, new_day)
}

/// [`accumulate`] with the sample's risk `f = risk_f(g)` already computed.
/// WGSL twin: `accumulate_risk` (and `add_if`) in shaders/lanes.wgsl.
#[inline(always)]
pub fn accumulate_risk<T: Real>(a: &mut Acc<T>, g: T, f: T, shift: T, k: T, alive: bool, new_day: bool) {
    let one = T::ONE;
    let zero = T::ZERO;
    let r = T::c(RISK_WEIGHT) * f * f;
    let dg = g - shift;
    // a living lane's increments (`add_if`)
    let add = |acc: T, inc: T| add_if(alive, acc, inc);
    a.n = add(a.n, one);
    a.below70 = add(a.below70, select(g < T::c(BELOW_70_MG_DL), one, zero));
    a.below54 = add(a.below54, select(g < T::c(BELOW_54_MG_DL), one, zero));
    a.below50 = add(a.below50, select(g < T::c(BELOW_50_MG_DL), one, zero));
    a.above140 = add(a.above140, select(g > T::c(ABOVE_140_MG_DL), one, zero));
    a.above180 = add(a.above180, select(g > T::c(ABOVE_180_MG_DL), one, zero));
    a.above250 = add(a.above250, select(g > T::c(ABOVE_250_MG_DL), one, zero));
    a.s1 = add(a.s1, dg);
    let dga = select(alive, dg, zero);
    a.s2 = dga.fma(dga, a.s2);
    let (rl, rh) = (select(f < zero, r, zero), select(f > zero, r, zero));
    a.risk_lo = add(a.risk_lo, rl);
    a.risk_hi = add(a.risk_hi, rh);
    // the extremes the same way: a lane that is not alive meets ±ACC_EXTREME, which changes
    // neither (they start there and only move inwards)
    // (the sample first: `Real::min`'s bound is never NaN, so a NaN sample leaves the extreme)
    let big = T::c(ACC_EXTREME);
    a.min = select(alive, g, big).min(a.min);
    a.max = select(alive, g, -big).max(a.max);
    a.ep[0] = episode_step(a.ep[0], g < T::c(BELOW_54_MG_DL), k, alive);
    a.ep[1] = episode_step(a.ep[1], g < T::c(BELOW_70_MG_DL), k, alive);
    a.ep[2] = episode_step(a.ep[2], g > T::c(ABOVE_250_MG_DL), k, alive);
    a.ep[3] = episode_step(a.ep[3], g > T::c(ABOVE_180_MG_DL), k, alive);
    // the day: a new one folds the last one's maxima and starts again from this sample; the
    // risks are never negative, so a lane that is not alive meets 0 in the max
    let fold = alive & new_day;
    a.adrr_sum = add_if(fold, a.adrr_sum, a.day_lr + a.day_hr);
    a.days = add_if(fold, a.days, one);
    a.day_lr = select(fold, rl, select(alive, rl, zero).max(a.day_lr));
    a.day_hr = select(fold, rh, select(alive, rh, zero).max(a.day_hr));
    let inside = select((g < T::c(BELOW_70_MG_DL)) | (g > T::c(ABOVE_180_MG_DL)), zero, one);
    a.day_in = select(fold, inside, add(a.day_in, inside));
    a.day_n = select(fold, one, add(a.day_n, one));
}

/// The glucose and insulin histogram buckets (`crate::metrics::bands`) of a sample of glucose `g` (mg/dL)
/// with infusion `u` (µU/min): truncation of the clamped scaled values.
/// WGSL twin: `band_buckets` in shaders/lanes.wgsl.
#[inline(always)]
pub fn band_buckets<T: Real>(u_bucket_scale: T, g: T, u: T) -> (u32, u32) {
    let gb = g.max(T::ZERO).min(T::c((GLUCOSE_BUCKETS - 1) as f64));
    let ub = (u * u_bucket_scale).max(T::ZERO).min(T::c((INSULIN_BUCKETS - 1) as f64));
    // max returns the non-NaN operand, so both are in [0, 600]
    (gb.floor_u32(), ub.floor_u32())
}

impl<T: Copy> Acc<T> {
    /// Applies `f` to every accumulator (precision conversions).
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> Acc<U> {
        Acc::from_array(self.to_array().map(f))
    }
}

impl<T: Real> Acc<T> {
    /// Empty accumulators (min at +huge, max at −huge so the first sample sets both).
    pub fn empty() -> Self {
        Acc { min: T::c(ACC_EXTREME), max: T::c(-ACC_EXTREME), ..Default::default() }
    }
}
