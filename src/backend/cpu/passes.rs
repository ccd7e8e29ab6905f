//! One step's work as passes over a block: each pass applies one function of one part (or of
//! the engine) to every lane, compiled once per part, precision and instruction set. The cost of
//! a new part is its own passes, whatever it is combined with. Each pass of a lane does what the
//! fused step did for it, in the same order, so the results are the same bits.

use super::block::{At, Block, get, put};
use crate::parts::{Controller, Fields, Grid, Model, Part, Pump, Sensor};
use crate::sim::EngineNominal;
use crate::sim::circadian::circadian_factor;
use crate::sim::kernel::{accumulate, flush_value};
use crate::sim::random::{self, Uniform};
use crate::sim::real::{Real, select};
use std::marker::PhantomData;
use std::ops::Range;

/// What a pass sees besides the block: its part's per-cohort values (flat, in precision T), its
/// place in the block, and what the whole cohort shares.
pub struct Cx<'a, T> {
    pub nom: &'a [T],
    pub at: At,
    pub shared: &'a Shared<T>,
}

/// The cohort's values every pass may read.
pub struct Shared<T> {
    pub grid: Grid<T>,
    pub engine: EngineNominal<T>,
    /// The random draws' key (the trial's seed) and the cohort's index.
    pub key: [u32; 2],
    pub cohort: u32,
    /// The state rows of the parts that flush (`Part::FLUSHED`), relative to the first state.
    pub flushed: Vec<Range<usize>>,
}

/// One function applied to every lane of a block.
pub trait Pass<T: Real, const N: usize> {
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>);
}

/// The instruction sets a pass is compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Plain,
}

impl Isa {
    /// The widest this CPU has. Every version computes the same bits: the kernel uses only IEEE
    /// operations and fused multiply-adds.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Plain
    }
}

/// A pass compiled for an instruction set this CPU has: only [`PassFn::new`] makes one, from
/// [`Isa::detect`]'s answer, which is what makes [`PassFn::call`] safe.
pub struct PassFn<T, const N: usize>(unsafe fn(&Cx<'_, T>, &mut Block<T, N>));

impl<T: Real, const N: usize> Clone for PassFn<T, N> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T: Real, const N: usize> Copy for PassFn<T, N> {}

impl<T: Real, const N: usize> PassFn<T, N> {
    pub fn new<P: Pass<T, N>>(isa: Isa) -> Self {
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => PassFn(on_avx512::<T, N, P>),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => PassFn(on_avx2::<T, N, P>),
            Isa::Plain => PassFn(on_plain::<T, N, P>),
        }
    }

    #[inline(always)]
    pub fn call(self, cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        // SAFETY: `new` chose the version for the instruction set `Isa::detect` found here.
        unsafe { (self.0)(cx, b) }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
fn on_avx512<T: Real, const N: usize, P: Pass<T, N>>(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
    P::run(cx, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn on_avx2<T: Real, const N: usize, P: Pass<T, N>>(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
    P::run(cx, b)
}

unsafe fn on_plain<T: Real, const N: usize, P: Pass<T, N>>(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
    P::run(cx, b)
}

/// The part's per-cohort values.
#[inline(always)]
fn nominal<F: Fields>(cx: &Cx<'_, F::Elem>) -> F
where
    F::Elem: Real,
{
    F::from_fn(|k| cx.nom.get(k).copied().unwrap_or_default())
}

/// The part's rows of the block, each exactly its values' length (or `None`, never for a block
/// built from the same layout).
macro_rules! part_rows {
    ($b:expr, $cx:expr, $lane:ty, $state:ty) => {{
        let (lane, state) = $b.part($cx.at);
        match (lane.get(..<$lane as Fields>::LEN), state.get_mut(..<$state as Fields>::LEN)) {
            (Some(l), Some(s)) => Some((l, s)),
            _ => None,
        }
    }};
}

macro_rules! pass_type {
    ($(#[$doc:meta])* $name:ident<$p:ident: $bound:ident $(, const $c:ident: bool)?>) => {
        $(#[$doc])*
        pub struct $name<$p $(, const $c: bool)?>(PhantomData<$p>);
    };
}

type Ln<P, T> = <P as Part>::Lane<T>;
type St<P, T> = <P as Part>::State<T>;
type Nm<P, T> = <P as Part>::Nominal<T>;

pass_type!(
    /// `g` = the model's glucose.
    ModelGlucose<M: Model>
);
impl<T: Real, const N: usize, M: Model> Pass<T, N> for ModelGlucose<M> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let Some((_, s)) = part_rows!(b, cx, Ln<M, T>, St<M, T>) else { return };
        let mut g = [T::ZERO; N];
        for (i, g) in g.iter_mut().enumerate() {
            *g = M::glucose::<T>(&get(s, i));
        }
        b.g.0 = g;
    }
}

pass_type!(
    /// One RK4 step with the held infusion, the sensitivity scaled by each lane's circadian factor
    /// when `CIRC`.
    ModelStep<M: Model, const CIRC: bool>
);
impl<T: Real, const N: usize, M: Model, const CIRC: bool> Pass<T, N> for ModelStep<M, CIRC> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<M, T> = nominal(cx);
        let gr = &cx.shared.grid;
        let (u, scale, dev) = (b.u.0, b.scale, b.dev);
        let Some((l, s)) = part_rows!(b, cx, Ln<M, T>, St<M, T>) else { return };
        for i in 0..N {
            let ml: Ln<M, T> = get(l, i);
            let ml = if CIRC { M::sensitize(&ml, circadian_factor(scale[i], dev)) } else { ml };
            let ms: St<M, T> = get(s, i);
            put(s, i, &M::step(&n, gr, &ml, &ms, u[i]));
        }
    }
}

pass_type!(
    /// `grams` of carbohydrate into each masked lane (where alive).
    ModelMeal<M: Model>
);
impl<T: Real, const N: usize, M: Model> Pass<T, N> for ModelMeal<M> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let (mask, grams) = (b.mask, b.grams.0);
        let alive: [bool; N] = std::array::from_fn(|i| b.alive(i));
        let Some((l, s)) = part_rows!(b, cx, Ln<M, T>, St<M, T>) else { return };
        for i in (0..N).filter(|&i| mask[i]) {
            let mut ms: St<M, T> = get(s, i);
            M::add_meal(&get(l, i), &mut ms, grams[i], alive[i]);
            put(s, i, &ms);
        }
    }
}

pass_type!(
    /// The pump's bolus `given` into each masked lane (where alive).
    ModelBolus<M: Model>
);
impl<T: Real, const N: usize, M: Model> Pass<T, N> for ModelBolus<M> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let (mask, given) = (b.mask, b.given.0);
        let alive: [bool; N] = std::array::from_fn(|i| b.alive(i));
        let Some((l, s)) = part_rows!(b, cx, Ln<M, T>, St<M, T>) else { return };
        for i in (0..N).filter(|&i| mask[i]) {
            let mut ms: St<M, T> = get(s, i);
            M::add_bolus(&get(l, i), &mut ms, given[i], alive[i]);
            put(s, i, &ms);
        }
    }
}

macro_rules! in_box_pass {
    ($name:ident, $t:ident) => {
        #[doc = concat!("`ok` &= the ", stringify!($t), "'s state is inside its box.")]
        pub struct $name<P>(PhantomData<P>);
        impl<T: Real, const N: usize, P: $t> Pass<T, N> for $name<P> {
            #[inline(always)]
            fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
                let mut ok = b.ok;
                let Some((_, s)) = part_rows!(b, cx, Ln<P, T>, St<P, T>) else { return };
                for (i, ok) in ok.iter_mut().enumerate() {
                    *ok &= P::in_box::<T>(&get(s, i));
                }
                b.ok = ok;
            }
        }
    };
}
in_box_pass!(ModelBox, Model);
in_box_pass!(SensorBox, Sensor);
in_box_pass!(PumpBox, Pump);
in_box_pass!(ControllerBox, Controller);

pass_type!(
    /// A reading, with the deviate `z` at a draw instant.
    SensorRead<S: Sensor>
);
impl<T: Real, const N: usize, S: Sensor> Pass<T, N> for SensorRead<S> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<S, T> = nominal(cx);
        let (z, draw) = (b.z.0, b.draw);
        let Some((l, s)) = part_rows!(b, cx, Ln<S, T>, St<S, T>) else { return };
        for (i, &z) in z.iter().enumerate() {
            let ss: St<S, T> = get(s, i);
            put(s, i, &S::read(&n, &get(l, i), &ss, z, draw));
        }
    }
}

pass_type!(
    /// `ym` = the measurement of `g`.
    SensorMeasure<S: Sensor>
);
impl<T: Real, const N: usize, S: Sensor> Pass<T, N> for SensorMeasure<S> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<S, T> = nominal(cx);
        let g = b.g.0;
        let mut y = [T::ZERO; N];
        let Some((l, s)) = part_rows!(b, cx, Ln<S, T>, St<S, T>) else { return };
        for (i, y) in y.iter_mut().enumerate() {
            *y = S::measure(&n, &get(l, i), &get(s, i), g[i]);
        }
        b.ym.0 = y;
    }
}

pass_type!(
    /// One step with the glucose `g` at the step's start.
    SensorStep<S: Sensor>
);
impl<T: Real, const N: usize, S: Sensor> Pass<T, N> for SensorStep<S> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<S, T> = nominal(cx);
        let gr = &cx.shared.grid;
        let g = b.g.0;
        let Some((l, s)) = part_rows!(b, cx, Ln<S, T>, St<S, T>) else { return };
        for (i, &g) in g.iter().enumerate() {
            let ss: St<S, T> = get(s, i);
            put(s, i, &S::step(&n, gr, &get(l, i), &ss, g));
        }
    }
}

pass_type!(
    /// `u` = the infusion delivered for `cmd`, held; the pump's account of it.
    PumpDeliver<P: Pump>
);
impl<T: Real, const N: usize, P: Pump> Pass<T, N> for PumpDeliver<P> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<P, T> = nominal(cx);
        let cmd = b.cmd.0;
        let mut u = [T::ZERO; N];
        let Some((l, s)) = part_rows!(b, cx, Ln<P, T>, St<P, T>) else { return };
        for (i, u) in u.iter_mut().enumerate() {
            let ps: St<P, T> = get(s, i);
            *u = P::deliver(&n, &get(l, i), &ps, cmd[i]);
            put(s, i, &P::account(&n, &ps, cmd[i], *u));
        }
        b.u.0 = u;
    }
}

pass_type!(
    /// `given` = the bolus given for the request `cmd`, in each masked lane.
    PumpBolus<P: Pump>
);
impl<T: Real, const N: usize, P: Pump> Pass<T, N> for PumpBolus<P> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<P, T> = nominal(cx);
        let (mask, ask) = (b.mask, b.cmd.0);
        let mut given = b.given.0;
        let Some((_, s)) = part_rows!(b, cx, Ln<P, T>, St<P, T>) else { return };
        for i in (0..N).filter(|&i| mask[i]) {
            let (g, ps) = P::bolus(&n, &get(s, i), ask[i]);
            given[i] = g;
            put(s, i, &ps);
        }
        b.given.0 = given;
    }
}

pass_type!(
    /// One step with the held infusion.
    PumpStep<P: Pump>
);
impl<T: Real, const N: usize, P: Pump> Pass<T, N> for PumpStep<P> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<P, T> = nominal(cx);
        let gr = &cx.shared.grid;
        let u = b.u.0;
        let Some((l, s)) = part_rows!(b, cx, Ln<P, T>, St<P, T>) else { return };
        for (i, &u) in u.iter().enumerate() {
            let ps: St<P, T> = get(s, i);
            put(s, i, &P::step(&n, gr, &get(l, i), &ps, u));
        }
    }
}

pass_type!(
    /// `cmd` = the command for the measurement `ym`.
    ControllerCommand<C: Controller>
);
impl<T: Real, const N: usize, C: Controller> Pass<T, N> for ControllerCommand<C> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<C, T> = nominal(cx);
        let y = b.ym.0;
        let mut cmd = [T::ZERO; N];
        let Some((l, s)) = part_rows!(b, cx, Ln<C, T>, St<C, T>) else { return };
        for (i, c) in cmd.iter_mut().enumerate() {
            *c = C::command(&n, &get(l, i), &get(s, i), y[i]);
        }
        b.cmd.0 = cmd;
    }
}

pass_type!(
    /// `cmd` = the bolus asked for `announced` grams with the measurement `ym`, in each masked lane.
    ControllerBolus<C: Controller>
);
impl<T: Real, const N: usize, C: Controller> Pass<T, N> for ControllerBolus<C> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<C, T> = nominal(cx);
        let (mask, y, grams) = (b.mask, b.ym.0, b.announced.0);
        let mut ask = b.cmd.0;
        let Some((l, s)) = part_rows!(b, cx, Ln<C, T>, St<C, T>) else { return };
        for i in (0..N).filter(|&i| mask[i]) {
            ask[i] = C::bolus(&n, &get(l, i), &get(s, i), y[i], grams[i]);
        }
        b.cmd.0 = ask;
    }
}

pass_type!(
    /// One step with the held infusion and measurement.
    ControllerStep<C: Controller>
);
impl<T: Real, const N: usize, C: Controller> Pass<T, N> for ControllerStep<C> {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let n: Nm<C, T> = nominal(cx);
        let gr = &cx.shared.grid;
        let (u, y) = (b.u.0, b.y.0);
        let Some((l, s)) = part_rows!(b, cx, Ln<C, T>, St<C, T>) else { return };
        for i in 0..N {
            let cs: St<C, T> = get(s, i);
            put(s, i, &C::step(&n, gr, &get(l, i), &cs, u[i], y[i]));
        }
    }
}

/// The sample `mg` into every lane's accumulators (`kernel::accumulate`).
pub struct Accumulate;
impl<T: Real, const N: usize> Pass<T, N> for Accumulate {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let e = &cx.shared.engine;
        let new_day = b.new_day;
        for i in 0..N {
            let mut a = b.lane_acc(i);
            accumulate(&mut a, b.mg.0[i], e.g_shift, e.episode_samples, b.alive(i), new_day);
            b.set_acc(i, &a);
        }
    }
}

/// Every living lane outside the box (`ok` false) marked as diverged at `now`; then the states
/// of the parts that flush taken to 0 below `kernel::FLUSH_BELOW`, row by row (one vectorized
/// pass per state). `ok` starts again from true.
pub struct CheckBox;
impl<T: Real, const N: usize> Pass<T, N> for CheckBox {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let now = b.now;
        for i in 0..N {
            let out = b.alive(i) & !b.ok[i];
            b.status.0[i] = select(out, now, b.status.0[i]);
        }
        b.ok = [true; N];
        let lanes_end = b.lanes_end;
        for rows in &cx.shared.flushed {
            let Some(rows) = b.slab.get_mut(lanes_end + rows.start..lanes_end + rows.end) else { continue };
            for row in rows.iter_mut() {
                for v in row.0.iter_mut() {
                    *v = flush_value(*v, true);
                }
            }
        }
    }
}

/// `z` = each lane's normal deviate of draw `draw_index` of stream `random::SENSOR_NOISE`, by
/// its patient.
pub struct DrawNoise;
impl<T: Real + Uniform, const N: usize> Pass<T, N> for DrawNoise {
    #[inline(always)]
    fn run(cx: &Cx<'_, T>, b: &mut Block<T, N>) {
        let sh = cx.shared;
        let n = b.draw_index;
        let mut z = [T::ZERO; N];
        for (i, z) in z.iter_mut().enumerate() {
            *z = random::normal_at(sh.key, sh.cohort, b.patient[i], random::SENSOR_NOISE, n);
        }
        b.z.0 = z;
    }
}
