//! The CPU backend: lanes in blocks of `LANES_PER_BLOCK`, struct-of-arrays, the time loop outside
//! and a loop over the block's lanes inside, so the kernel's scalar functions vectorize; rayon
//! runs blocks in parallel. Lanes never interact, so results do not depend on the thread count.

use super::{
    ALIVE, CohortRun, LaneOutcome, LaneTrace, PLANT_FIELDS, Progress, Recording, Schedule, TRACE_FIELDS, band_grid,
    initial_state, nominal, plant_values,
};
use crate::bands::{CohortBands, GLUCOSE_BUCKETS};
use crate::kernel::{
    ACC_FIELDS, Acc, Nominal, Plant, STATE_FIELDS, State, accumulate, band_buckets, control, flush_value, in_box,
    rk4_step,
};
use crate::real::{Real, select};
use crate::sampling::LaneSpec;
use crate::trial::{Cohort, Trial};
use rayon::prelude::*;

/// Lanes advanced together by one inner loop: a multiple of every vector width (16 f32 lanes in
/// an AVX-512 register), small enough that a block's arrays stay in L1 (17 KiB in f64).
pub const LANES_PER_BLOCK: usize = 64;
const B: usize = LANES_PER_BLOCK;

/// One block of lanes, struct-of-arrays: `x[j][i]` is state j of lane i. Lanes past the real
/// count are copies of the first one and are dropped on output.
#[repr(C, align(64))]
struct Block<T> {
    plant: [[T; B]; PLANT_FIELDS],
    x: [[T; B]; STATE_FIELDS],
    /// Infusion (µU/min) and measurement (mg/dL) held since the last control instant.
    u: [T; B],
    y: [T; B],
    /// Negative while the lane is alive; else the step at which it was found outside the box.
    status: [T; B],
    acc: [[T; B]; ACC_FIELDS],
}

impl<T: Real> Block<T> {
    fn new(trial: &Trial, c: &Cohort, specs: &[LaneSpec]) -> Box<Self> {
        let mut b = Box::new(Block {
            plant: [[T::ZERO; B]; PLANT_FIELDS],
            x: [[T::ZERO; B]; STATE_FIELDS],
            u: [T::ZERO; B],
            y: [T::ZERO; B],
            status: [T::c(ALIVE); B],
            acc: [[T::ZERO; B]; ACC_FIELDS],
        });
        let empty = Acc::<T>::empty();
        for i in 0..B {
            let spec = &specs[if i < specs.len() { i } else { 0 }];
            for (j, v) in plant_values(trial, spec).iter().enumerate() {
                b.plant[j][i] = T::c(*v);
            }
            b.set_state(i, &initial_state(c, spec).map(T::c));
            b.set_acc(i, &empty);
        }
        b
    }

    #[inline(always)]
    fn plant(&self, i: usize) -> Plant<T> {
        let p = &self.plant;
        Plant { p1: p[0][i], p2: p[1][i], p3: p[2][i], p4: p[3][i], p5: p[4][i], egp: p[5][i], p6: p[6][i] }
    }

    #[inline(always)]
    fn state(&self, i: usize) -> State<T> {
        State::from_array(std::array::from_fn(|j| self.x[j][i]))
    }

    #[inline(always)]
    fn set_state(&mut self, i: usize, s: &State<T>) {
        for (j, v) in s.to_array().into_iter().enumerate() {
            self.x[j][i] = v;
        }
    }

    #[inline(always)]
    fn acc(&self, i: usize) -> Acc<T> {
        Acc::from_array(std::array::from_fn(|j| self.acc[j][i]))
    }

    #[inline(always)]
    fn set_acc(&mut self, i: usize, a: &Acc<T>) {
        for (j, v) in a.to_array().into_iter().enumerate() {
            self.acc[j][i] = v;
        }
    }

    /// The first `n` lanes' outcomes, widened to f64.
    fn outcomes(&self, n: usize, dt_min: f64) -> impl Iterator<Item = LaneOutcome> + '_ {
        (0..n).map(move |i| LaneOutcome::from_lane(&self.acc(i), &self.state(i), self.status[i], dt_min))
    }
}

/// Adds `grams` of carbohydrate to d1 of every living lane. WGSL twin: `add_meal` in
/// shaders/lanes.wgsl (at the end of a segment of the `lanes_main_*` entry points).
#[inline(always)]
fn add_meal<T: Real>(b: &mut Block<T>, grams: T) {
    for i in 0..B {
        let alive = b.status[i] < T::ZERO;
        let d1 = b.x[4][i];
        b.x[4][i] = select(alive, grams.fma(b.plant[7][i], d1), d1);
    }
}

/// At a sample instant (and at the end of the trial): marks every living lane whose state is
/// outside the box as diverged at step `now`, then flushes its tiny states to 0 (`flush_tiny`).
/// WGSL twin: `check_box` in shaders/lanes.wgsl.
#[inline(always)]
fn check_box<T: Real>(b: &mut Block<T>, now: T) {
    for i in 0..B {
        let alive = b.status[i] < T::ZERO;
        b.status[i] = select(alive & !in_box(&b.state(i)), now, b.status[i]);
    }
    // flush_tiny, row by row (one vectorized pass per state)
    for row in b.x.iter_mut() {
        for v in row.iter_mut() {
            *v = flush_value(*v, true);
        }
    }
}

/// One time step of every lane of the block: sample, control, RK4. WGSL twin: the steps of
/// `body_U` (src/gpu/bodies.rs: `control_every_step` or `control_held`, the sample stages,
/// `advance`).
#[inline(always)]
fn step<T: Real, const CONTROL: bool, const SAMPLE: bool>(nom: &Nominal<T>, b: &mut Block<T>) {
    for i in 0..B {
        let s = b.state(i);
        let p = b.plant(i);
        let alive = b.status[i] < T::ZERO;
        if SAMPLE {
            let mut a = b.acc(i);
            accumulate(&mut a, s.x1, nom.g_shift, alive);
            b.set_acc(i, &a);
        }
        let (u, y) = if CONTROL {
            let u = control(nom, &s);
            b.u[i] = u;
            b.y[i] = s.x1;
            (u, s.x1)
        } else {
            (b.u[i], b.y[i])
        };
        // A lane that left the box keeps being computed in its vector lane (no branch, no blend);
        // its accumulators no longer change and its results are discarded.
        b.set_state(i, &rk4_step(nom, &p, &s, u, y));
    }
}

/// What one block records at its sample instants: the cohort's histograms (shared by the blocks
/// of one rayon fold) and the traces of its first `traces.len()` lanes. WGSL twin:
/// `record_bands` and `record_trace` in shaders/lanes.wgsl, called at a body's sample instant.
struct BlockRecorder<'a, T> {
    bands: Option<&'a mut CohortBands>,
    /// Real lanes in the block (the rest are padding).
    lanes: usize,
    traces: Vec<Vec<[T; TRACE_FIELDS]>>,
    /// Glucose, observer estimates and liveness at the current sample instant (before its step).
    g: [T; B],
    h: [[T; B]; 4],
    alive: [bool; B],
}

impl<'a, T: Real> BlockRecorder<'a, T> {
    fn new(bands: Option<&'a mut CohortBands>, lanes: usize, traced: usize, samples: usize) -> Self {
        BlockRecorder {
            bands,
            lanes,
            traces: (0..traced).map(|_| Vec::with_capacity(samples)).collect(),
            g: [T::ZERO; B],
            h: [[T::ZERO; B]; 4],
            alive: [false; B],
        }
    }

    fn active(&self) -> bool {
        self.bands.is_some() || !self.traces.is_empty()
    }

    /// Before the sample's step: the state at the instant.
    #[inline(always)]
    fn before(&mut self, b: &Block<T>) {
        for i in 0..B {
            self.g[i] = b.x[0][i];
            self.alive[i] = b.status[i] < T::ZERO;
            for j in 0..4 {
                self.h[j][i] = b.x[6 + j][i];
            }
        }
    }

    /// After the sample's step: the infusion that step held; records sample `k`. The buckets are
    /// computed for the whole block first (a loop that vectorizes), then counted lane by lane.
    #[inline(always)]
    fn after(&mut self, nom: &Nominal<T>, b: &Block<T>, k: usize) {
        if let Some(bands) = self.bands.as_deref_mut() {
            let mut gb = [0u32; B];
            let mut ub = [0u32; B];
            for i in 0..B {
                (gb[i], ub[i]) = band_buckets(nom, self.g[i], b.u[i]);
            }
            let hist = bands.time_bin_mut(k);
            for i in 0..self.lanes {
                if self.alive[i] {
                    hist[gb[i] as usize] += 1;
                    hist[GLUCOSE_BUCKETS + ub[i] as usize] += 1;
                }
            }
        }
        for (i, t) in self.traces.iter_mut().enumerate() {
            t.push([self.g[i], b.u[i], self.h[0][i], self.h[1][i], self.h[2][i], self.h[3][i]]);
        }
    }
}

/// The whole time grid for one block (docs/MODEL.md order: meals, sample, control, RK4; the box is
/// checked at each sample instant and after the last step). WGSL twin: the `lanes_main_*` entry
/// points of shaders/lanes.wgsl, which run the same steps in segments between meals and in
/// bodies of several steps.
#[inline(always)]
fn run_block_impl<T: Real>(sched: &Schedule, nom: &Nominal<T>, b: &mut Block<T>, rec: &mut BlockRecorder<T>) {
    let recording = rec.active();
    let mut meals = sched.meals.iter().peekable();
    for n in 0..sched.steps {
        if let Some(&&(step_at, grams)) = meals.peek()
            && step_at == n
        {
            add_meal(b, T::c(grams));
            meals.next();
        }
        let sample = n % sched.sample_every == 0;
        if sample {
            check_box(b, T::c(n as f64));
        }
        if sample && recording {
            rec.before(b);
        }
        match (n % sched.control_every == 0, sample) {
            (true, true) => step::<T, true, true>(nom, b),
            (true, false) => step::<T, true, false>(nom, b),
            (false, true) => step::<T, false, true>(nom, b),
            (false, false) => step::<T, false, false>(nom, b),
        }
        if sample && recording {
            rec.after(nom, b, n / sched.sample_every);
        }
    }
    check_box(b, T::c(sched.steps as f64));
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
fn run_block_avx512<T: Real>(sched: &Schedule, nom: &Nominal<T>, b: &mut Block<T>, rec: &mut BlockRecorder<T>) {
    run_block_impl(sched, nom, b, rec)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_block_avx2<T: Real>(sched: &Schedule, nom: &Nominal<T>, b: &mut Block<T>, rec: &mut BlockRecorder<T>) {
    run_block_impl(sched, nom, b, rec)
}

/// Runs one block with the widest vector instructions this CPU has. Every version computes the
/// same bits: the kernel uses only IEEE operations and fused multiply-adds.
fn run_block<T: Real>(sched: &Schedule, nom: &Nominal<T>, b: &mut Block<T>, rec: &mut BlockRecorder<T>) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the features the function is compiled for were detected on this CPU.
            return unsafe { run_block_avx512(sched, nom, b, rec) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: as above.
            return unsafe { run_block_avx2(sched, nom, b, rec) };
        }
    }
    run_block_impl(sched, nom, b, rec)
}

/// What one rayon fold of blocks produced, in lane order.
#[derive(Default)]
struct Part {
    outcomes: Vec<LaneOutcome>,
    bands: Option<CohortBands>,
    traces: Vec<LaneTrace>,
}

impl Part {
    /// `self` then `next` (rayon reduces adjacent parts in order).
    fn then(mut self, next: Part) -> Part {
        self.outcomes.extend(next.outcomes);
        self.traces.extend(next.traces);
        self.bands = match (self.bands, next.bands) {
            (Some(mut a), Some(b)) => {
                a.add(&b);
                Some(a)
            }
            (a, b) => a.or(b),
        };
        self
    }
}

/// Runs every lane of cohort `c` (specs in lane order) in precision T on the current rayon pool,
/// recording what `rec` asks for; `progress` hears of each finished block.
pub fn run_cohort<T: Real>(
    trial: &Trial,
    c: &Cohort,
    specs: &[LaneSpec],
    rec: &Recording,
    progress: &Progress<'_>,
) -> CohortRun {
    let sched = Schedule::new(trial);
    let nom = nominal::<T>(trial, c);
    let grid = band_grid(trial);
    let traced = rec.traces.min(specs.len());
    let part = specs
        .par_chunks(B)
        .enumerate()
        .fold(Part::default, |mut part, (bi, chunk)| {
            let first = bi * B;
            if rec.bands && part.bands.is_none() {
                part.bands = Some(CohortBands::new(grid));
            }
            let mut b = Block::<T>::new(trial, c, chunk);
            let mut r = BlockRecorder::new(
                part.bands.as_mut(),
                chunk.len(),
                traced.saturating_sub(first).min(chunk.len()),
                grid.samples,
            );
            run_block(&sched, &nom, &mut b, &mut r);
            part.traces.extend(r.traces.into_iter().enumerate().map(|(i, t)| LaneTrace {
                lane: first + i,
                samples: t.into_iter().map(|v| v.map(T::to_f64)).collect(),
            }));
            part.outcomes.extend(b.outcomes(chunk.len(), trial.dt_min));
            progress((chunk.len() * sched.steps) as u64);
            part
        })
        .reduce(Part::default, Part::then);
    let bands = match (rec.bands, part.bands) {
        // a cohort with no lanes still has (empty) histograms
        (true, None) => Some(CohortBands::new(grid)),
        (_, b) => b,
    };
    CohortRun { outcomes: part.outcomes, bands, traces: part.traces }
}
