//! The CPU backend: lanes in blocks (`CpuReal::BLOCK_LANES`), struct-of-arrays, the time loop outside
//! and a loop over the block's lanes inside, so the kernel's scalar functions vectorize; rayon
//! runs blocks in parallel. Lanes never interact, so results do not depend on the thread count.

use crate::metrics::bands::{CohortBands, GLUCOSE_BUCKETS};
use crate::metrics::days::{self, DAY_TIR_BINS, day_tir_bin};
use crate::parts::fields::Elem;
use crate::parts::registry::{self, WithLoop};
use crate::parts::{Configs, Controller, Fields, Loop, Model, Nominals, Part, Pump, Sensor, fields};
use crate::sim::circadian::{CircadianTable, circadian_factor};
use crate::sim::kernel::{ACC_FIELDS, Acc, accumulate, band_buckets, day_samples, flush_value, new_day};
use crate::sim::plan::{Plan, PlanDraw};
use crate::sim::random::{self, Uniform};
use crate::sim::real::{Real, select};
use crate::sim::sampling::LaneSpec;
use crate::sim::{
    ALIVE, CohortRun, EngineNominal, LaneOutcome, LaneTrace, Progress, Recording, Schedule, TRACE_ENGINE, band_grid,
};
use crate::trial::{Cohort, Trial};
use rayon::prelude::*;
use std::marker::PhantomData;

/// Rows in a block's slab: enough for any loop's per-lane values, states, held values and
/// accumulators ([`Rows::END`] is checked against it when a loop is compiled). Rows a loop does
/// not use are never touched after the block is made.
pub const MAX_ROWS: usize = 96;

/// One block of lanes, struct-of-arrays in one slab: `rows[r][i]` is value r of lane i, the rows
/// laid out by [`Rows`]. Lanes past the real count are copies of the first one and are dropped
/// on output.
#[repr(C, align(64))]
struct Block<T, const N: usize> {
    rows: [[T; N]; MAX_ROWS],
}

type ML<L, T> = <<L as Loop>::M as Part>::Lane<T>;
type SL<L, T> = <<L as Loop>::S as Part>::Lane<T>;
type PL<L, T> = <<L as Loop>::P as Part>::Lane<T>;
type CL<L, T> = <<L as Loop>::C as Part>::Lane<T>;
type MS<L, T> = <<L as Loop>::M as Part>::State<T>;
type SS<L, T> = <<L as Loop>::S as Part>::State<T>;
type PS<L, T> = <<L as Loop>::P as Part>::State<T>;
type CS<L, T> = <<L as Loop>::C as Part>::State<T>;

/// Where loop L's values are in a block: the parts' per-lane values, their states (model,
/// sensor, pump, controller: [`Rows::STATES`] to [`Rows::U`]), the held infusion and measurement,
/// the status, the accumulators.
struct Rows<L>(PhantomData<L>);

impl<L: Loop> Rows<L> {
    const ML: usize = 0;
    const SL: usize = Self::ML + <ML<L, f64> as Fields>::LEN;
    const PL: usize = Self::SL + <SL<L, f64> as Fields>::LEN;
    const CL: usize = Self::PL + <PL<L, f64> as Fields>::LEN;
    const STATES: usize = Self::CL + <CL<L, f64> as Fields>::LEN;
    const MS: usize = Self::STATES;
    const SS: usize = Self::MS + <MS<L, f64> as Fields>::LEN;
    const PS: usize = Self::SS + <SS<L, f64> as Fields>::LEN;
    const CS: usize = Self::PS + <PS<L, f64> as Fields>::LEN;
    /// Infusion (µU/min) and measurement (mg/dL) held since the last control instant.
    const U: usize = Self::CS + <CS<L, f64> as Fields>::LEN;
    const Y: usize = Self::U + 1;
    /// Negative while the lane is alive; else the step at which it was found outside the box.
    const STATUS: usize = Self::Y + 1;
    const ACC: usize = Self::STATUS + 1;
    const END: usize = Self::ACC + ACC_FIELDS;
    const FITS: () = assert!(Self::END <= MAX_ROWS, "a loop's values must fit in a block's MAX_ROWS rows");
}

/// Lane i's values at rows `at..` as `F`.
#[inline(always)]
fn get<T: Real, F: Fields<Elem = T>, const N: usize>(rows: &[[T; N]; MAX_ROWS], at: usize, i: usize) -> F {
    F::from_fn(|k| rows[at + k][i])
}

/// Stores `v` as lane i's values at rows `at..`.
#[inline(always)]
fn put<T: Real, F: Fields<Elem = T>, const N: usize>(rows: &mut [[T; N]; MAX_ROWS], at: usize, i: usize, v: &F) {
    v.for_each(|k, e| rows[at + k][i] = e);
}

/// A cohort's per-lane-constant values: the parts' and the engine's.
struct Noms<T: Elem, L: Loop> {
    parts: Nominals<T, L>,
    engine: EngineNominal<T>,
    /// The sensor's steps between readings (0: it does not read) and readings between draws.
    read_every: usize,
    draw_every: u32,
    /// The random draws' key (the trial's seed) and the cohort's index.
    key: [u32; 2],
    cohort: u32,
    /// The cohort's virtual patients (`Cohort::patient_count`): lane k draws as patient k mod patients.
    patients: u32,
    /// The trial's daily meal plan, when it has one.
    plan: Option<Plan<T>>,
    /// The trial's circadian profile, when it has one.
    circadian: Option<CircadianTable<T>>,
    /// Samples of a day of the metrics over days (`kernel::day_samples`).
    day_samples: usize,
}

impl<T: Real, const N: usize> Block<T, N> {
    fn new<L: Loop>(trial: &Trial, c: &Cohort, cfg: Configs<'_, L>, specs: &[LaneSpec]) -> Box<Self> {
        #[allow(clippy::let_unit_value)]
        let () = Rows::<L>::FITS;
        let mut b = Box::new(Block { rows: [[T::ZERO; N]; MAX_ROWS] });
        let empty = Acc::<T>::empty();
        let t = T::c;
        for i in 0..N {
            let spec = &specs[if i < specs.len() { i } else { 0 }];
            let ms = L::M::initial(trial, c, cfg.model, spec);
            let g0 = L::M::glucose(&ms);
            let r = &mut b.rows;
            put::<T, ML<L, T>, N>(r, Rows::<L>::ML, i, &fields::convert(&L::M::lane(trial, c, cfg.model, spec), t));
            put::<T, SL<L, T>, N>(r, Rows::<L>::SL, i, &fields::convert(&L::S::lane(trial, c, cfg.sensor, spec), t));
            put::<T, PL<L, T>, N>(r, Rows::<L>::PL, i, &fields::convert(&L::P::lane(trial, c, spec), t));
            put::<T, CL<L, T>, N>(
                r,
                Rows::<L>::CL,
                i,
                &fields::convert(&L::C::lane(trial, c, cfg.controller, spec), t),
            );
            put::<T, MS<L, T>, N>(r, Rows::<L>::MS, i, &fields::convert(&ms, t));
            put::<T, SS<L, T>, N>(
                r,
                Rows::<L>::SS,
                i,
                &fields::convert(&L::S::initial(trial, c, cfg.sensor, spec, g0), t),
            );
            put::<T, PS<L, T>, N>(r, Rows::<L>::PS, i, &fields::convert(&L::P::initial(c, spec), t));
            let cs = L::C::initial(c, cfg.controller, spec, g0);
            put::<T, CS<L, T>, N>(r, Rows::<L>::CS, i, &fields::convert(&cs, t));
            r[Rows::<L>::STATUS][i] = T::c(ALIVE);
            for (j, v) in empty.to_array().into_iter().enumerate() {
                r[Rows::<L>::ACC + j][i] = v;
            }
        }
        b
    }

    #[inline(always)]
    fn alive<L: Loop>(&self, i: usize) -> bool {
        self.rows[Rows::<L>::STATUS][i] < T::ZERO
    }

    #[inline(always)]
    fn acc<L: Loop>(&self, i: usize) -> Acc<T> {
        Acc::from_array(std::array::from_fn(|j| self.rows[Rows::<L>::ACC + j][i]))
    }

    #[inline(always)]
    fn set_acc<L: Loop>(&mut self, i: usize, a: &Acc<T>) {
        for (j, v) in a.to_array().into_iter().enumerate() {
            self.rows[Rows::<L>::ACC + j][i] = v;
        }
    }

    /// The first `n` lanes' outcomes, widened to f64.
    fn outcomes<L: Loop>(&self, n: usize, dt_min: f64) -> impl Iterator<Item = LaneOutcome> + '_ {
        (0..n).map(move |i| LaneOutcome::from_lane(&self.acc::<L>(i), self.rows[Rows::<L>::STATUS][i], dt_min))
    }

    /// The first `n` lanes' states (rows STATES..U), widened to f64, lane-major.
    fn final_states<L: Loop>(&self, n: usize, out: &mut Vec<f64>) {
        for i in 0..n {
            out.extend((Rows::<L>::STATES..Rows::<L>::U).map(|r| self.rows[r][i].to_f64()));
        }
    }
}

/// Adds `grams` of carbohydrate to lane i when it is alive (`Model::add_meal`); when the
/// controller gives boluses and `announced` grams of it were announced, the controller's bolus
/// for them (with the sensor's measurement at that instant) through the pump into the model.
/// WGSL twin: `eat` in shaders/lanes.wgsl.
#[inline(always)]
fn eat<T: Real + Uniform, L: Loop, const N: usize>(
    nom: &Noms<T, L>,
    b: &mut Block<T, N>,
    i: usize,
    grams: T,
    announced: T,
) {
    let n = &nom.parts;
    let alive = b.alive::<L>(i);
    let p: ML<L, T> = get(&b.rows, Rows::<L>::ML, i);
    let mut s: MS<L, T> = get(&b.rows, Rows::<L>::MS, i);
    L::M::add_meal(&p, &mut s, grams, alive);
    if L::C::BOLUS && announced > T::ZERO {
        let (sl, ss): (SL<L, T>, SS<L, T>) = (get(&b.rows, Rows::<L>::SL, i), get(&b.rows, Rows::<L>::SS, i));
        let (cl, cs): (CL<L, T>, CS<L, T>) = (get(&b.rows, Rows::<L>::CL, i), get(&b.rows, Rows::<L>::CS, i));
        let y = L::S::measure(&n.sensor, &sl, &ss, L::M::glucose(&s));
        let ask = L::C::bolus(&n.controller, &cl, &cs, y, announced);
        let ps: PS<L, T> = get(&b.rows, Rows::<L>::PS, i);
        let (given, ps) = L::P::bolus(&n.pump, &ps, ask);
        L::M::add_bolus(&p, &mut s, given, alive);
        put(&mut b.rows, Rows::<L>::PS, i, &ps);
    }
    put(&mut b.rows, Rows::<L>::MS, i, &s);
}

/// A meal of the trial's `[[meals]]`, the same for every lane: [`eat`] for each. WGSL twin:
/// `add_meal` in shaders/lanes.wgsl (at the end of a segment of the `lanes_main_*` entry points).
#[inline(always)]
fn add_meal<T: Real + Uniform, L: Loop, const N: usize>(nom: &Noms<T, L>, b: &mut Block<T, N>, grams: T, announced: T) {
    for i in 0..N {
        eat(nom, b, i, grams, announced);
    }
}

/// Each lane's pending meal of the daily plan (`sim::plan`): its slot and that slot's instance.
struct PlanLanes<T, const N: usize> {
    q: [u32; N],
    meal: [PlanDraw<T>; N],
    /// The earliest pending step of the block's lanes.
    next: usize,
}

impl<T: Real + Uniform, const N: usize> PlanLanes<T, N> {
    /// Every lane's first slot (its step is never before 0: resolve keeps the windows in the day).
    fn new<L: Loop>(nom: &Noms<T, L>, plan: &Plan<T>, patient: &[u32; N]) -> Self {
        let meal = patient.map(|lane| plan.draw(nom.key, nom.cohort, lane, 0));
        let mut p = PlanLanes { q: [0; N], meal, next: 0 };
        p.next = p.earliest();
        p
    }

    fn earliest(&self) -> usize {
        self.meal.iter().map(|m| m.step.to_f64()).fold(f64::INFINITY, f64::min) as usize
    }

    /// At step n (the block's earliest pending step): every lane whose meal falls on it eats it
    /// and draws its next slot. WGSL twin: `add_plan_meal` in shaders/lanes.wgsl.
    fn eat_due<L: Loop>(
        &mut self,
        nom: &Noms<T, L>,
        plan: &Plan<T>,
        b: &mut Block<T, N>,
        patient: &[u32; N],
        n: usize,
    ) {
        let now = T::c(n as f64);
        for (i, &lane) in patient.iter().enumerate() {
            if self.meal[i].step <= now {
                eat(nom, b, i, self.meal[i].grams, self.meal[i].announced);
                self.q[i] += 1;
                self.meal[i] = plan.draw(nom.key, nom.cohort, lane, self.q[i]);
            }
        }
        self.next = self.earliest();
    }
}

/// Reading `k` of the sensor of every lane (`Sensor::read`); at a draw instant (every
/// `draw_every` readings) each with its lane's normal deviate of draw k / draw_every of stream
/// `random::SENSOR_NOISE`. WGSL twin: `sensor_read_due` in shaders/lanes.wgsl (at the first step
/// of a body).
#[inline(always)]
fn read<T: Real + Uniform, L: Loop, const N: usize>(nom: &Noms<T, L>, b: &mut Block<T, N>, patient: &[u32; N], k: u32) {
    let mut z = [T::ZERO; N];
    let draw = k.is_multiple_of(nom.draw_every);
    if draw {
        let n = k / nom.draw_every;
        for (i, z) in z.iter_mut().enumerate() {
            *z = random::normal_at(nom.key, nom.cohort, patient[i], random::SENSOR_NOISE, n);
        }
    }
    for (i, &z) in z.iter().enumerate() {
        let sl: SL<L, T> = get(&b.rows, Rows::<L>::SL, i);
        let ss: SS<L, T> = get(&b.rows, Rows::<L>::SS, i);
        put(&mut b.rows, Rows::<L>::SS, i, &L::S::read(&nom.parts.sensor, &sl, &ss, z, draw));
    }
}

/// The glucose the metrics count: plasma glucose `g`, or the sensor's measurement of it
/// (`metrics_on = "sensor"`). WGSL twin: `metric_glucose`.
#[inline(always)]
fn metric_glucose<T: Real + Uniform, L: Loop>(nom: &Noms<T, L>, sl: &SL<L, T>, ss: &SS<L, T>, g: T) -> T {
    if nom.engine.on_sensor { L::S::measure(&nom.parts.sensor, sl, ss, g) } else { g }
}

/// Whether every part's state of lane i is inside its box.
#[inline(always)]
fn in_box<T: Real, L: Loop, const N: usize>(b: &Block<T, N>, i: usize) -> bool {
    let r = &b.rows;
    L::M::in_box::<T>(&get(r, Rows::<L>::MS, i))
        & L::S::in_box::<T>(&get(r, Rows::<L>::SS, i))
        & L::P::in_box::<T>(&get(r, Rows::<L>::PS, i))
        & L::C::in_box::<T>(&get(r, Rows::<L>::CS, i))
}

/// At a sample instant (and at the end of the trial): marks every living lane whose state is
/// outside the box as diverged at step `now`, then flushes its tiny states to 0 (`flush_value`;
/// the states of parts that flush, `Part::FLUSHED`).
/// WGSL twin: `check_box` in shaders/lanes.wgsl.
#[inline(always)]
fn check_box<T: Real, L: Loop, const N: usize>(b: &mut Block<T, N>, now: T) {
    for i in 0..N {
        let out = b.alive::<L>(i) & !in_box::<T, L, N>(b, i);
        let st = &mut b.rows[Rows::<L>::STATUS][i];
        *st = select(out, now, *st);
    }
    // the flush, row by row (one vectorized pass per state) over the parts that flush
    for (rows, flushed) in [
        (Rows::<L>::MS..Rows::<L>::SS, L::M::FLUSHED),
        (Rows::<L>::SS..Rows::<L>::PS, L::S::FLUSHED),
        (Rows::<L>::PS..Rows::<L>::CS, L::P::FLUSHED),
        (Rows::<L>::CS..Rows::<L>::U, L::C::FLUSHED),
    ] {
        if !flushed {
            continue;
        }
        for row in b.rows[rows].iter_mut() {
            for v in row.iter_mut() {
                *v = flush_value(*v, true);
            }
        }
    }
}

/// One time step of every lane of the block: sample; at a control instant measure, command,
/// deliver and hold; every part's step, the model's (with `CIRC`) with its sensitivity times
/// lane i's circadian factor for scale `scale[i]` and the step's profile deviation `dev`.
/// WGSL twin: the steps of `body_U` (src/backend/gpu/bodies.rs: `control_every_step` or
/// `control_held`, the sample stages, `advance`).
// lane i of every row and of `scale`: one index for all of them keeps the loop vectorizable
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn step<T: Real + Uniform, L: Loop, const N: usize, const CONTROL: bool, const SAMPLE: bool, const CIRC: bool>(
    nom: &Noms<T, L>,
    b: &mut Block<T, N>,
    new_day: bool,
    scale: &[T; N],
    dev: T,
) {
    let (n, e) = (&nom.parts, &nom.engine);
    for i in 0..N {
        let r = &b.rows;
        let ml: ML<L, T> = get(r, Rows::<L>::ML, i);
        let sl: SL<L, T> = get(r, Rows::<L>::SL, i);
        let pl: PL<L, T> = get(r, Rows::<L>::PL, i);
        let ms: MS<L, T> = get(r, Rows::<L>::MS, i);
        let ss: SS<L, T> = get(r, Rows::<L>::SS, i);
        let ps: PS<L, T> = get(r, Rows::<L>::PS, i);
        let cl: CL<L, T> = get(r, Rows::<L>::CL, i);
        let cs: CS<L, T> = get(r, Rows::<L>::CS, i);
        let alive = b.alive::<L>(i);
        let g = L::M::glucose(&ms);
        if SAMPLE {
            let mut a = b.acc::<L>(i);
            accumulate(&mut a, metric_glucose(nom, &sl, &ss, g), e.g_shift, e.episode_samples, alive, new_day);
            b.set_acc::<L>(i, &a);
        }
        let (u, y, ps) = if CONTROL {
            let y = L::S::measure(&n.sensor, &sl, &ss, g);
            let command = L::C::command(&n.controller, &cl, &cs, y);
            let u = L::P::deliver(&n.pump, &pl, &ps, command);
            b.rows[Rows::<L>::U][i] = u;
            b.rows[Rows::<L>::Y][i] = y;
            (u, y, L::P::account(&n.pump, &ps, command, u))
        } else {
            (b.rows[Rows::<L>::U][i], b.rows[Rows::<L>::Y][i], ps)
        };
        // A lane that left the box keeps being computed in its vector lane (no branch, no blend);
        // its accumulators no longer change and its results are discarded.
        let gr = &e.grid;
        let ml = if CIRC { L::M::sensitize(&ml, circadian_factor(scale[i], dev)) } else { ml };
        let r = &mut b.rows;
        put(r, Rows::<L>::MS, i, &L::M::step(&n.model, gr, &ml, &ms, u));
        put(r, Rows::<L>::SS, i, &L::S::step(&n.sensor, gr, &sl, &ss, g));
        put(r, Rows::<L>::PS, i, &L::P::step(&n.pump, gr, &pl, &ps, u));
        put(r, Rows::<L>::CS, i, &L::C::step(&n.controller, gr, &cl, &cs, u, y));
    }
}

/// What one block records at its sample instants: the cohort's histograms (shared by the blocks
/// of one rayon fold) and the traces of its first `traces.len()` lanes. WGSL twin:
/// `record_bands` and `record_trace` in shaders/lanes.wgsl, called at a body's sample instant.
struct BlockRecorder<'a, T, const N: usize> {
    bands: Option<&'a mut CohortBands>,
    /// The cohort's daily-TIR histogram (`metrics::days`; shared like the bands).
    days: &'a mut [u64],
    /// Real lanes in the block (the rest are padding).
    lanes: usize,
    /// Per traced lane, its samples' values, sample-major.
    traces: Vec<Vec<T>>,
    /// Glucose (the metrics'), the sensor's measurement, the controller's states and liveness at
    /// the current sample instant (before its step).
    g: [T; N],
    y: [T; N],
    /// The model's and the controller's states at the instant, per traced value.
    m: Vec<[T; N]>,
    c: Vec<[T; N]>,
    alive: [bool; N],
}

impl<'a, T: Real + Uniform, const N: usize> BlockRecorder<'a, T, N> {
    fn new<L: Loop>(
        bands: Option<&'a mut CohortBands>,
        days: &'a mut [u64],
        lanes: usize,
        traced: usize,
        samples: usize,
    ) -> Self {
        let per = TRACE_ENGINE + <MS<L, f64> as Fields>::LEN + <CS<L, f64> as Fields>::LEN;
        BlockRecorder {
            bands,
            days,
            lanes,
            traces: (0..traced).map(|_| Vec::with_capacity(samples * per)).collect(),
            g: [T::ZERO; N],
            y: [T::ZERO; N],
            m: vec![[T::ZERO; N]; if traced > 0 { <MS<L, f64> as Fields>::LEN } else { 0 }],
            c: vec![[T::ZERO; N]; if traced > 0 { <CS<L, f64> as Fields>::LEN } else { 0 }],
            alive: [false; N],
        }
    }

    fn active(&self) -> bool {
        self.bands.is_some() || !self.traces.is_empty()
    }

    /// At a sample that starts a new day (after the box check, before its accumulation): each
    /// living lane's last day, when complete (`day` samples), into the daily-TIR histogram.
    /// WGSL twin: `record_day` in shaders/lanes.wgsl.
    fn fold_days<L: Loop>(&mut self, b: &Block<T, N>, day: u32) {
        if self.days.len() != DAY_TIR_BINS || !days::records(day) {
            return;
        }
        for i in 0..self.lanes {
            let a = b.acc::<L>(i);
            if b.alive::<L>(i) && a.day_n.to_f64() == day as f64 {
                self.days[day_tir_bin(a.day_in.to_f64() as u32, day)] += 1;
            }
        }
    }

    /// Before the sample's step: the state at the instant.
    #[inline(always)]
    fn before<L: Loop>(&mut self, nom: &Noms<T, L>, b: &Block<T, N>) {
        for i in 0..N {
            let g = L::M::glucose::<T>(&get(&b.rows, Rows::<L>::MS, i));
            let (sl, ss): (SL<L, T>, SS<L, T>) = (get(&b.rows, Rows::<L>::SL, i), get(&b.rows, Rows::<L>::SS, i));
            self.y[i] = L::S::measure(&nom.parts.sensor, &sl, &ss, g);
            self.g[i] = metric_glucose(nom, &sl, &ss, g);
            self.alive[i] = b.alive::<L>(i);
        }
        for (j, row) in self.m.iter_mut().enumerate() {
            *row = b.rows[Rows::<L>::MS + j];
        }
        for (j, row) in self.c.iter_mut().enumerate() {
            *row = b.rows[Rows::<L>::CS + j];
        }
    }

    /// After the sample's step: the infusion that step held; records sample `k`. The buckets are
    /// computed for the whole block first (a loop that vectorizes), then counted lane by lane.
    #[inline(always)]
    fn after<L: Loop>(&mut self, e: &EngineNominal<T>, b: &Block<T, N>, k: usize) {
        let u = &b.rows[Rows::<L>::U];
        if let Some(bands) = self.bands.as_deref_mut() {
            let mut gb = [0u32; N];
            let mut ub = [0u32; N];
            for i in 0..N {
                (gb[i], ub[i]) = band_buckets(e.u_bucket_scale, self.g[i], u[i]);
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
            t.push(self.g[i]);
            t.push(u[i]);
            t.push(self.y[i]);
            t.extend(self.m.iter().map(|row| row[i]));
            t.extend(self.c.iter().map(|row| row[i]));
        }
    }
}

/// The whole time grid for one block (docs/MODEL.md order: meals, sample, control, RK4; the box is
/// checked at each sample instant and after the last step), with the circadian profile when
/// `CIRC`. WGSL twin: the `lanes_main_*` entry points of shaders/lanes.wgsl, which run the same
/// steps in segments between meals and in bodies of several steps.
#[inline(always)]
fn run_block_impl<T: Real + Uniform, L: Loop, const N: usize, const CIRC: bool>(
    sched: &Schedule,
    nom: &Noms<T, L>,
    b: &mut Block<T, N>,
    first: u32,
    rec: &mut BlockRecorder<T, N>,
) {
    let recording = rec.active();
    let mut meals = sched.meals.iter().peekable();
    // each lane's virtual patient, the index of its draws (computed once: a vector loop cannot
    // divide, and a draw loop with the modulo in it ran 8 scalar divisions per vector)
    let patient: [u32; N] = std::array::from_fn(|i| (first + i as u32) % nom.patients);
    let mut plan = nom.plan.as_ref().map(|p| (p, PlanLanes::new(nom, p, &patient)));
    // each lane's (its patient's) circadian amplitude scale
    let mut scale = [T::ONE; N];
    if let Some(c) = nom.circadian.as_ref().filter(|_| CIRC) {
        for (i, s) in scale.iter_mut().enumerate() {
            *s = c.lane_scale(nom.key, nom.cohort, patient[i]);
        }
    }
    let spd = nom.circadian.as_ref().map_or(1, |c| c.steps_per_day.max(1) as usize);
    // steps to the next reading, sample and control instant and the index of the next reading
    // and sample, and the step of the day: counted down, not divided (three divisions a step
    // cost as much as a block's scalar work)
    let reads = L::S::READS && nom.read_every > 0;
    let (mut to_read, mut to_sample, mut to_control) = (0usize, 0usize, 0usize);
    let (mut reading, mut k) = (0u32, 0usize);
    let mut day_step = 0usize;
    for n in 0..sched.steps {
        if let Some(&&(step_at, grams, announced)) = meals.peek()
            && step_at == n
        {
            add_meal::<T, L, N>(nom, b, T::c(grams), T::c(announced));
            meals.next();
        }
        if let Some((p, lanes)) = plan.as_mut()
            && lanes.next <= n
        {
            lanes.eat_due(nom, p, b, &patient, n);
        }
        if reads {
            if to_read == 0 {
                read::<T, L, N>(nom, b, &patient, reading);
                reading += 1;
                to_read = nom.read_every;
            }
            to_read -= 1;
        }
        let sample = to_sample == 0;
        if sample {
            check_box::<T, L, N>(b, T::c(n as f64));
            to_sample = sched.sample_every;
        }
        to_sample -= 1;
        if sample && recording {
            rec.before::<L>(nom, b);
        }
        let new_day = sample && new_day(k, nom.day_samples);
        if new_day {
            rec.fold_days::<L>(b, nom.day_samples as u32);
        }
        let dev = match &nom.circadian {
            Some(c) if CIRC => c.dev[day_step],
            _ => T::ZERO,
        };
        day_step = if day_step + 1 == spd { 0 } else { day_step + 1 };
        let control = to_control == 0;
        if control {
            to_control = sched.control_every;
        }
        to_control -= 1;
        match (control, sample) {
            (true, true) => step::<T, L, N, true, true, CIRC>(nom, b, new_day, &scale, dev),
            (true, false) => step::<T, L, N, true, false, CIRC>(nom, b, false, &scale, dev),
            (false, true) => step::<T, L, N, false, true, CIRC>(nom, b, new_day, &scale, dev),
            (false, false) => step::<T, L, N, false, false, CIRC>(nom, b, false, &scale, dev),
        }
        if sample {
            if recording {
                rec.after::<L>(&nom.engine, b, k);
            }
            k += 1;
        }
    }
    check_box::<T, L, N>(b, T::c(sched.steps as f64));
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
fn run_block_avx512<T: Real + Uniform, L: Loop, const N: usize, const CIRC: bool>(
    sched: &Schedule,
    nom: &Noms<T, L>,
    b: &mut Block<T, N>,
    first: u32,
    rec: &mut BlockRecorder<T, N>,
) {
    run_block_impl::<T, L, N, CIRC>(sched, nom, b, first, rec)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_block_avx2<T: Real + Uniform, L: Loop, const N: usize, const CIRC: bool>(
    sched: &Schedule,
    nom: &Noms<T, L>,
    b: &mut Block<T, N>,
    first: u32,
    rec: &mut BlockRecorder<T, N>,
) {
    run_block_impl::<T, L, N, CIRC>(sched, nom, b, first, rec)
}

/// Runs one block (its lane 0 is lane `first` of the cohort) with the widest vector instructions
/// this CPU has, the circadian steps compiled only for a trial that has a profile. Every version
/// computes the same bits: the kernel uses only IEEE operations and fused multiply-adds.
fn run_block<T: Real + Uniform, L: Loop, const N: usize>(
    sched: &Schedule,
    nom: &Noms<T, L>,
    b: &mut Block<T, N>,
    first: u32,
    rec: &mut BlockRecorder<T, N>,
) {
    if nom.circadian.is_some() {
        run_block_on::<T, L, N, true>(sched, nom, b, first, rec)
    } else {
        run_block_on::<T, L, N, false>(sched, nom, b, first, rec)
    }
}

/// [`run_block`] for a trial with (`CIRC`) or without a circadian profile.
fn run_block_on<T: Real + Uniform, L: Loop, const N: usize, const CIRC: bool>(
    sched: &Schedule,
    nom: &Noms<T, L>,
    b: &mut Block<T, N>,
    first: u32,
    rec: &mut BlockRecorder<T, N>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the features the function is compiled for were detected on this CPU.
            return unsafe { run_block_avx512::<T, L, N, CIRC>(sched, nom, b, first, rec) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: as above.
            return unsafe { run_block_avx2::<T, L, N, CIRC>(sched, nom, b, first, rec) };
        }
    }
    run_block_impl::<T, L, N, CIRC>(sched, nom, b, first, rec)
}

/// What one rayon fold of blocks produced, in lane order.
#[derive(Default)]
pub struct Folded {
    outcomes: Vec<LaneOutcome>,
    final_states: Vec<f64>,
    bands: Option<CohortBands>,
    traces: Vec<LaneTrace>,
    day_tir: Vec<u64>,
}

impl Folded {
    /// `self` then `next` (rayon reduces adjacent parts in order).
    fn then(mut self, next: Folded) -> Folded {
        self.outcomes.extend(next.outcomes);
        self.final_states.extend(next.final_states);
        self.traces.extend(next.traces);
        if self.day_tir.is_empty() {
            self.day_tir = next.day_tir;
        } else {
            for (a, b) in self.day_tir.iter_mut().zip(&next.day_tir) {
                *a += b;
            }
        }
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

/// A precision the CPU backend runs, with the lanes of its blocks.
pub trait CpuReal: Real + Uniform {
    /// Lanes advanced together by one inner loop (a block): a multiple of every vector width
    /// (16 f32 lanes in an AVX-512 register), 64 in f32 and 32 in f64, so that a row is 256
    /// bytes and a block's rows stay in a 32 KiB L1 cache (16 KiB for the CGM and quantized
    /// pump's loop, 61 rows; with 64 f64 lanes that block is 31 KiB: callgrind's cache model
    /// counted 7.2 M L1 misses for 3 × 1000 lanes, 0.4 M with 32, though on a core of its own
    /// the wall time was the same, README).
    const BLOCK_LANES: usize;
    /// Every block of `x` in blocks of [`CpuReal::BLOCK_LANES`] lanes.
    fn fold_blocks<L: Loop>(x: &Blocks<'_, Self, L>) -> Folded;
}

impl CpuReal for f32 {
    const BLOCK_LANES: usize = 64;
    fn fold_blocks<L: Loop>(x: &Blocks<'_, Self, L>) -> Folded {
        fold_blocks::<f32, L, { <f32 as CpuReal>::BLOCK_LANES }>(x)
    }
}

impl CpuReal for f64 {
    const BLOCK_LANES: usize = 32;
    fn fold_blocks<L: Loop>(x: &Blocks<'_, Self, L>) -> Folded {
        fold_blocks::<f64, L, { <f64 as CpuReal>::BLOCK_LANES }>(x)
    }
}

/// What running a cohort's blocks needs.
pub struct Blocks<'a, T: Real + Uniform, L: Loop> {
    trial: &'a Trial,
    c: &'a Cohort,
    cfg: Configs<'a, L>,
    specs: &'a [LaneSpec],
    rec: &'a Recording,
    progress: &'a Progress<'a>,
    sched: &'a Schedule,
    nom: &'a Noms<T, L>,
}

/// Every block of a cohort in blocks of N lanes on the current rayon pool, folded in lane order.
fn fold_blocks<T: Real + Uniform, L: Loop, const N: usize>(x: &Blocks<'_, T, L>) -> Folded {
    let Blocks { trial, c, cfg, specs, rec, progress, sched, nom } = *x;
    let grid = band_grid(trial);
    // a run of consecutive lanes (a shard's slice): its first lane's index counts the draws, and
    // the cohort's first rec.traces lanes are traced
    let lane0 = specs.first().map_or(0, |s| s.index);
    let traced = rec.traces.saturating_sub(lane0).min(specs.len());
    let per_trace = TRACE_ENGINE + <MS<L, f64> as Fields>::LEN + <CS<L, f64> as Fields>::LEN;
    specs
        .par_chunks(N)
        .enumerate()
        .fold(Folded::default, |mut part, (bi, chunk)| {
            let first = bi * N;
            if rec.bands && part.bands.is_none() {
                part.bands = Some(CohortBands::new(grid));
            }
            if part.day_tir.is_empty() {
                part.day_tir = vec![0; DAY_TIR_BINS];
            }
            let mut b = Block::<T, N>::new::<L>(trial, c, cfg, chunk);
            let mut r = BlockRecorder::new::<L>(
                part.bands.as_mut(),
                &mut part.day_tir,
                chunk.len(),
                traced.saturating_sub(first).min(chunk.len()),
                grid.samples,
            );
            run_block(sched, nom, &mut b, (lane0 + first) as u32, &mut r);
            part.traces.extend(r.traces.into_iter().enumerate().map(|(i, t)| LaneTrace {
                lane: lane0 + first + i,
                fields: per_trace,
                values: t.into_iter().map(T::to_f64).collect(),
            }));
            part.outcomes.extend(b.outcomes::<L>(chunk.len(), trial.dt_min));
            b.final_states::<L>(chunk.len(), &mut part.final_states);
            progress((chunk.len() * sched.steps) as u64);
            part
        })
        .reduce(Folded::default, Folded::then)
}

/// Runs every lane of cohort `c` (specs in lane order) in precision T on the current rayon pool,
/// with the loop of the cohort's parts, recording what `rec` asks for; `progress` hears of each
/// finished block.
pub fn run_cohort<T: CpuReal>(
    trial: &Trial,
    c: &Cohort,
    specs: &[LaneSpec],
    rec: &Recording,
    progress: &Progress<'_>,
) -> CohortRun {
    registry::dispatch(&c.parts, RunCohort::<T> { trial, c, specs, rec, progress, t: PhantomData })
}

struct RunCohort<'a, T> {
    trial: &'a Trial,
    c: &'a Cohort,
    specs: &'a [LaneSpec],
    rec: &'a Recording,
    progress: &'a Progress<'a>,
    t: PhantomData<T>,
}

impl<T: CpuReal> WithLoop for RunCohort<'_, T> {
    type Out = CohortRun;
    fn call<L: Loop>(self, cfg: Configs<'_, L>) -> CohortRun {
        let RunCohort { trial, c, specs, rec, progress, .. } = self;
        run_loop::<T, L>(trial, c, cfg, specs, rec, progress)
    }
}

/// [`run_cohort`] for loop L.
fn run_loop<T: CpuReal, L: Loop>(
    trial: &Trial,
    c: &Cohort,
    cfg: Configs<'_, L>,
    specs: &[LaneSpec],
    rec: &Recording,
    progress: &Progress<'_>,
) -> CohortRun {
    let sched = Schedule::new(trial);
    let nom = Noms::<T, L> {
        parts: Nominals::new(trial, c, cfg).cast(),
        engine: EngineNominal::new(trial, c).cast(),
        read_every: L::S::read_every(trial, cfg.sensor),
        draw_every: L::S::draw_every(trial, cfg.sensor).max(1) as u32,
        key: random::key(trial.seed),
        cohort: c.index as u32,
        patients: c.patient_count().max(1) as u32,
        plan: Plan::new(trial).map(|p| p.cast()),
        circadian: CircadianTable::new(trial).map(|c| c.cast()),
        day_samples: day_samples(trial.sample_period_min) as usize,
    };
    let part = T::fold_blocks(&Blocks { trial, c, cfg, specs, rec, progress, sched: &sched, nom: &nom });
    let bands = match (rec.bands, part.bands) {
        // a cohort with no lanes still has (empty) histograms
        (true, None) => Some(CohortBands::new(band_grid(trial))),
        (_, b) => b,
    };
    CohortRun {
        outcomes: part.outcomes,
        final_states: part.final_states,
        state_names: crate::sim::state_names::<L>(),
        bands,
        traces: part.traces,
        trace_names: crate::sim::trace_names::<L>(),
        day_tir: if part.day_tir.is_empty() { vec![0; DAY_TIR_BINS] } else { part.day_tir },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parts::controller::pid::Pid;
    use crate::parts::model::ivp::Ivp;
    use crate::parts::pump::quantized::QuantizedPump;
    use crate::parts::sensor::cgm::Cgm;

    /// The box check flushes the states of the parts that say FLUSHED (the model's, PID's) and
    /// leaves those of the parts that do not (the CGM's, the quantized pump's), on every lane.
    #[test]
    fn check_box_flushes_the_flushed_parts_only() {
        type L = (Ivp, Cgm, QuantizedPump, Pid);
        const { assert!(Ivp::FLUSHED && Pid::FLUSHED && !Cgm::FLUSHED && !QuantizedPump::FLUSHED) };
        let mut b = Box::new(Block { rows: [[1e-31f64; <f64 as CpuReal>::BLOCK_LANES]; MAX_ROWS] });
        b.rows[Rows::<L>::STATUS] = [-1.0; <f64 as CpuReal>::BLOCK_LANES];
        check_box::<f64, L, { <f64 as CpuReal>::BLOCK_LANES }>(&mut b, 7.0);
        for (r, row) in b.rows.iter().enumerate().take(Rows::<L>::U).skip(Rows::<L>::STATES) {
            let kept = (Rows::<L>::SS..Rows::<L>::CS).contains(&r);
            let want = if kept { 1e-31 } else { 0.0 };
            assert!(row.iter().all(|&v| v == want), "row {r}: {:e}", row[0]);
        }
        assert_eq!(Rows::<L>::CS - Rows::<L>::SS, 5 + 3);
    }
}
