//! One lane's closed loop, scalar and generic over precision: the right-hand side of plant and
//! observer, the RK4 step, the control law, the physiological box and the per-sample metric
//! accumulation. The CPU engine calls these inside loops over lanes (so they vectorize); the WGSL
//! kernel (`shaders/lanes.wgsl`) is their twin: the same function names and the same operation order.

use crate::bands::{GLUCOSE_BUCKETS, INSULIN_BUCKETS};
use crate::model::{GLUCOSE_MAX_MG_DL, INSULIN_NEG_TOL};
use crate::real::{Real, select};

/// Everything that is the same for every lane of a cohort: the observer's and controller's
/// nominal parameters, gains, operating point, and the step constants.
#[derive(Clone, Copy, Debug)]
pub struct Nominal<T> {
    pub p1: T,
    pub p2: T,
    pub p3: T,
    pub p4: T,
    pub p5: T,
    pub egp: T,
    pub p6: T,
    /// Observer gains l1..l4.
    pub l: [T; 4],
    /// Controller gains k1..k4 (µU/min per unit of each state).
    pub k: [T; 4],
    /// Operating point x* (mg/dL, 1/min, µU/mL, µU/mL).
    pub xs: [T; 4],
    /// Basal infusion at the operating point, µU/min.
    pub u_b: T,
    /// Pump maximum, µU/min.
    pub u_max: T,
    /// 1/tmax, 1/min.
    pub inv_tmax: T,
    /// RK4 of the linear gut, in closed form.
    pub gut: GutRk4<T>,
    pub dt: T,
    pub half_dt: T,
    pub dt_6: T,
    /// Glucose offset subtracted before summing (the cohort's target): keeps the sum of squares
    /// well conditioned in f32.
    pub g_shift: T,
    /// Insulin histogram buckets per µU/min (`bands::INSULIN_BUCKETS` / u_max).
    pub u_bucket_scale: T,
}

/// The perturbed plant parameters of one lane (the meal gain is applied by the engine).
#[derive(Clone, Copy, Debug)]
pub struct Plant<T> {
    pub p1: T,
    pub p2: T,
    pub p3: T,
    pub p4: T,
    pub p5: T,
    pub egp: T,
    pub p6: T,
}

/// The ten integrated states of one lane, in `model::STATE_NAMES` order.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct State<T> {
    pub x1: T,
    pub x2: T,
    pub x3: T,
    pub x4: T,
    pub d1: T,
    pub d2: T,
    pub h1: T,
    pub h2: T,
    pub h3: T,
    pub h4: T,
}

/// Fixed-size per-lane metric accumulators: counts of samples, shifted sums, risk sums, extremes.
/// `metrics::LaneMetrics::from_acc` turns them into the clinical metrics.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Acc<T> {
    /// Samples taken.
    pub n: T,
    /// Samples below 70, below 54, below 50, above 180, above 250 mg/dL.
    pub below70: T,
    pub below54: T,
    pub below50: T,
    pub above180: T,
    pub above250: T,
    /// Sum of (g − shift) and of (g − shift)².
    pub s1: T,
    pub s2: T,
    /// Sums of the Kovatchev low and high risk r(g).
    pub risk_lo: T,
    pub risk_hi: T,
    pub min: T,
    pub max: T,
}

/// Number of fields of [`Acc`], in declaration order (the engine stores them in that order).
pub const ACC_FIELDS: usize = 12;
/// The fields of [`Acc`] in declaration order: the order of `Acc::to_array` and of the GPU's
/// accumulator buffer.
pub const ACC_NAMES: [&str; ACC_FIELDS] =
    ["n", "below70", "below54", "below50", "above180", "above250", "s1", "s2", "risk_lo", "risk_hi", "min", "max"];
/// Number of fields of [`State`] (named in `model::STATE_NAMES`, the order of `State::to_array`).
pub const STATE_FIELDS: usize = 10;

/// The eight states that RK4 integrates term by term: plant x1..x4 and observer h1..h4.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Core<T> {
    pub x1: T,
    pub x2: T,
    pub x3: T,
    pub x4: T,
    pub h1: T,
    pub h2: T,
    pub h3: T,
    pub h4: T,
}

/// Classical RK4 applied to the gut d1' = −d1/tmax, d2' = (d1 − d2)/tmax, written in closed
/// form: the gut is linear with constant coefficients, so RK4's stage values are fixed linear
/// combinations of (d1, d2). `ra[s]` gives Ra = d2/tmax at stage s as `ra[s][0] d1 + ra[s][1] d2`;
/// `d1`, `d2` give the state after the step. Equal to RK4 on the ten states to rounding.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GutRk4<T> {
    pub ra: [[T; 2]; 4],
    pub d1: T,
    pub d2: [T; 2],
}

impl GutRk4<f64> {
    /// The coefficients for step `dt` and time-to-maximum `tmax` (min).
    pub fn new(dt: f64, tmax: f64) -> Self {
        type M = [[f64; 2]; 2];
        let r = 1.0 / tmax;
        let g: M = [[-r, 0.0], [r, -r]];
        let mul = |a: &M, b: &M| -> M {
            let mut c = [[0.0; 2]; 2];
            for i in 0..2 {
                for j in 0..2 {
                    c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j];
                }
            }
            c
        };
        // stage s state = M_s d: M1 = I, M2 = I + h/2 G M1, M3 = I + h/2 G M2, M4 = I + h G M3
        let next = |m: &M, h: f64| -> M {
            let gm = mul(&g, m);
            [[1.0 + h * gm[0][0], h * gm[0][1]], [h * gm[1][0], 1.0 + h * gm[1][1]]]
        };
        let m1: M = [[1.0, 0.0], [0.0, 1.0]];
        let m2 = next(&m1, 0.5 * dt);
        let m3 = next(&m2, 0.5 * dt);
        let m4 = next(&m3, dt);
        let (k1, k2, k3, k4) = (mul(&g, &m1), mul(&g, &m2), mul(&g, &m3), mul(&g, &m4));
        let step = |i: usize, j: usize| m1[i][j] + dt / 6.0 * (k1[i][j] + 2.0 * k2[i][j] + 2.0 * k3[i][j] + k4[i][j]);
        let ra = [m1, m2, m3, m4].map(|m| [r * m[1][0], r * m[1][1]]);
        GutRk4 { ra, d1: step(0, 0), d2: [step(1, 0), step(1, 1)] }
    }

    pub fn cast<T: Real>(&self) -> GutRk4<T> {
        GutRk4 { ra: self.ra.map(|c| c.map(T::c)), d1: T::c(self.d1), d2: self.d2.map(T::c) }
    }
}

/// The derivative of the eight RK4 states with the gut's rate of appearance `ra` (mg/dL/min),
/// infusion `u` (µU/min) and measurement `y` (mg/dL) given. The plant uses the lane's
/// parameters, the observer the nominal ones and no meal.
/// WGSL twin: `rhs` in shaders/lanes.wgsl.
#[inline(always)]
pub fn rhs<T: Real>(nom: &Nominal<T>, p: &Plant<T>, s: &Core<T>, ra: T, u: T, y: T) -> Core<T> {
    let e = s.h1 - y;
    Core {
        x1: (-(p.p1 + s.x2)).fma(s.x1, p.egp + ra),
        x2: p.p3.fma(s.x3, -(p.p2 * s.x2)),
        x3: p.p4 * (s.x4 - s.x3),
        x4: p.p6.fma(u, -(p.p5 * s.x4)),
        h1: nom.l[0].fma(e, (-nom.p1).fma(s.h1, (-s.h2).fma(y, nom.egp))),
        h2: nom.l[1].fma(e, nom.p3.fma(s.h3, -(nom.p2 * s.h2))),
        h3: nom.l[2].fma(e, nom.p4 * (s.h4 - s.h3)),
        h4: nom.l[3].fma(e, nom.p6.fma(u, -(nom.p5 * s.h4))),
    }
}

/// `s + a k`, state by state.
/// WGSL twin: `axpy` in shaders/lanes.wgsl.
#[inline(always)]
pub fn axpy<T: Real>(a: T, k: &Core<T>, s: &Core<T>) -> Core<T> {
    Core {
        x1: a.fma(k.x1, s.x1),
        x2: a.fma(k.x2, s.x2),
        x3: a.fma(k.x3, s.x3),
        x4: a.fma(k.x4, s.x4),
        h1: a.fma(k.h1, s.h1),
        h2: a.fma(k.h2, s.h2),
        h3: a.fma(k.h3, s.h3),
        h4: a.fma(k.h4, s.h4),
    }
}

/// One classical RK4 step of plant, gut and observer together over [t, t + dt], u and y held:
/// s + dt/6 (k1 + 2 k2 + 2 k3 + k4), the weighted sum built up stage by stage so only the state,
/// the sum and one stage are live at a time; the gut's part in closed form ([`GutRk4`]).
/// WGSL twin: `rk4_step` in shaders/lanes.wgsl.
#[inline(always)]
pub fn rk4_step<T: Real>(nom: &Nominal<T>, p: &Plant<T>, s: &State<T>, u: T, y: T) -> State<T> {
    let g = &nom.gut;
    let two = T::c(2.0);
    let c = Core { x1: s.x1, x2: s.x2, x3: s.x3, x4: s.x4, h1: s.h1, h2: s.h2, h3: s.h3, h4: s.h4 };
    let ra = |k: usize| g.ra[k][0].fma(s.d1, g.ra[k][1] * s.d2);
    let k1 = rhs(nom, p, &c, s.d2 * nom.inv_tmax, u, y);
    let k2 = rhs(nom, p, &axpy(nom.half_dt, &k1, &c), ra(1), u, y);
    let sum = axpy(two, &k2, &k1);
    let k3 = rhs(nom, p, &axpy(nom.half_dt, &k2, &c), ra(2), u, y);
    let sum = axpy(two, &k3, &sum);
    let k4 = rhs(nom, p, &axpy(nom.dt, &k3, &c), ra(3), u, y);
    let sum = axpy(T::ONE, &k4, &sum);
    let n = axpy(nom.dt_6, &sum, &c);
    State {
        x1: n.x1,
        x2: n.x2,
        x3: n.x3,
        x4: n.x4,
        d1: g.d1 * s.d1,
        d2: g.d2[0].fma(s.d1, g.d2[1] * s.d2),
        h1: n.h1,
        h2: n.h2,
        h3: n.h3,
        h4: n.h4,
    }
}

/// The control law u = clamp(u_b + K (x̂ − x*), 0, u_max), µU/min.
/// WGSL twin: `control` in shaders/lanes.wgsl.
#[inline(always)]
pub fn control<T: Real>(nom: &Nominal<T>, s: &State<T>) -> T {
    let d4 = nom.k[3] * (s.h4 - nom.xs[3]);
    let d3 = nom.k[2].fma(s.h3 - nom.xs[2], d4);
    let d2 = nom.k[1].fma(s.h2 - nom.xs[1], d3);
    let du = nom.k[0].fma(s.h1 - nom.xs[0], d2);
    // max then min, not clamp: the WGSL twin's order, and no panic path
    #[allow(clippy::manual_clamp)]
    let u = (nom.u_b + du).max(T::ZERO).min(nom.u_max);
    u
}

/// True when the state is finite and inside the physiological box (glucose in (0, 10 000] mg/dL,
/// insulin states not below −INSULIN_NEG_TOL, every state within ±STATE_BOUND). NaN fails every
/// comparison, so one chain of comparisons tests finiteness too (a GPU compiler may fold
/// `x − x` to 0, so no arithmetic trick is used).
/// WGSL twin: `in_box` (and `bounded`) in shaders/lanes.wgsl.
#[inline(always)]
pub fn in_box<T: Real>(s: &State<T>) -> bool {
    let b = T::c(STATE_BOUND);
    let neg = T::c(-INSULIN_NEG_TOL);
    let bounded = |v: T| (v >= -b) & (v <= b);
    (s.x1 > T::ZERO)
        & (s.x1 <= T::c(GLUCOSE_MAX_MG_DL))
        & (s.x2 >= neg)
        & (s.x2 <= b)
        & (s.x3 >= neg)
        & (s.x3 <= b)
        & (s.x4 >= neg)
        & (s.x4 <= b)
        & bounded(s.d1)
        & bounded(s.d2)
        & bounded(s.h1)
        & bounded(s.h2)
        & bounded(s.h3)
        & bounded(s.h4)
}

/// States smaller than this in magnitude are set to 0 at each sample instant, on both backends:
/// a gut emptying after the last meal would otherwise decay into subnormal numbers, which the CPU
/// computes some hundred times slower (and a GPU flushes to zero on its own). Far below anything
/// physical in any state's unit, and above f32's smallest normal number (1.2e-38).
pub const FLUSH_BELOW: f64 = 1.0e-30;

/// `v`, or 0 where `due` and |v| < FLUSH_BELOW. WGSL twin: each line of `flush_tiny`.
#[inline(always)]
pub fn flush_value<T: Real>(v: T, due: bool) -> T {
    let t = T::c(FLUSH_BELOW);
    select(due & (v > -t) & (v < t), T::ZERO, v)
}

/// The state with every value smaller than FLUSH_BELOW in magnitude set to 0, where `due`
/// (`flush_value` on each state; the CPU engine applies it row by row).
/// WGSL twin: `flush_tiny` in shaders/lanes.wgsl.
#[inline(always)]
pub fn flush_tiny<T: Real>(s: &State<T>, due: bool) -> State<T> {
    let f = |v: T| flush_value(v, due);
    State {
        x1: f(s.x1),
        x2: f(s.x2),
        x3: f(s.x3),
        x4: f(s.x4),
        d1: f(s.d1),
        d2: f(s.d2),
        h1: f(s.h1),
        h2: f(s.h2),
        h3: f(s.h3),
        h4: f(s.h4),
    }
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
    lg.max(T::c(1.0e-30)).ln()
}

/// f from ln ln g: (ln g)^1.084 as exp(1.084 ln ln g), which is `real::powf`. WGSL twin: `risk_of`.
#[inline(always)]
pub fn risk_of<T: Real>(llg: T) -> T {
    T::c(1.509) * ((T::c(1.084) * llg).exp() - T::c(5.381))
}

/// The glucose below which the risk function is evaluated at the floor, mg/dL.
pub const RISK_FLOOR_MG_DL: f64 = 1.0;

/// Adds the sample `g` (mg/dL) to the accumulators when `alive`.
/// WGSL twin: the sample stages of `body_U` (src/gpu/bodies.rs), which end in `accumulate_risk`.
#[inline(always)]
pub fn accumulate<T: Real>(a: &mut Acc<T>, g: T, shift: T, alive: bool) {
    accumulate_risk(a, g, risk_f(g), shift, alive)
}

/// [`accumulate`] with the sample's risk `f = risk_f(g)` already computed.
/// WGSL twin: `accumulate_risk` (and `add_if`) in shaders/lanes.wgsl.
#[inline(always)]
pub fn accumulate_risk<T: Real>(a: &mut Acc<T>, g: T, f: T, shift: T, alive: bool) {
    let one = T::ONE;
    let zero = T::ZERO;
    let r = T::c(10.0) * f * f;
    let dg = g - shift;
    let add = |acc: T, inc: T| select(alive, acc + inc, acc);
    a.n = add(a.n, one);
    a.below70 = add(a.below70, select(g < T::c(70.0), one, zero));
    a.below54 = add(a.below54, select(g < T::c(54.0), one, zero));
    a.below50 = add(a.below50, select(g < T::c(50.0), one, zero));
    a.above180 = add(a.above180, select(g > T::c(180.0), one, zero));
    a.above250 = add(a.above250, select(g > T::c(250.0), one, zero));
    a.s1 = add(a.s1, dg);
    a.s2 = select(alive, dg.fma(dg, a.s2), a.s2);
    a.risk_lo = add(a.risk_lo, select(f < zero, r, zero));
    a.risk_hi = add(a.risk_hi, select(f > zero, r, zero));
    a.min = select(alive, a.min.min(g), a.min);
    a.max = select(alive, a.max.max(g), a.max);
}

/// The glucose and insulin histogram buckets (`crate::bands`) of a sample of glucose `g` (mg/dL)
/// with infusion `u` (µU/min): truncation of the clamped scaled values.
/// WGSL twin: `band_buckets` in shaders/lanes.wgsl.
#[inline(always)]
pub fn band_buckets<T: Real>(nom: &Nominal<T>, g: T, u: T) -> (u32, u32) {
    let gb = g.max(T::ZERO).min(T::c((GLUCOSE_BUCKETS - 1) as f64));
    let ub = (u * nom.u_bucket_scale).max(T::ZERO).min(T::c((INSULIN_BUCKETS - 1) as f64));
    // max returns the non-NaN operand, so both are in [0, 600]
    (gb.floor_u32(), ub.floor_u32())
}

impl<T: Copy> State<T> {
    /// The states in `model::STATE_NAMES` order.
    #[inline(always)]
    pub fn to_array(&self) -> [T; STATE_FIELDS] {
        [self.x1, self.x2, self.x3, self.x4, self.d1, self.d2, self.h1, self.h2, self.h3, self.h4]
    }

    /// The inverse of [`State::to_array`].
    #[inline(always)]
    pub fn from_array(v: [T; STATE_FIELDS]) -> Self {
        let [x1, x2, x3, x4, d1, d2, h1, h2, h3, h4] = v;
        State { x1, x2, x3, x4, d1, d2, h1, h2, h3, h4 }
    }

    /// Applies `f` to every state (precision conversions).
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> State<U> {
        State::from_array(self.to_array().map(f))
    }
}

impl<T: Copy> Acc<T> {
    /// The accumulators in [`ACC_NAMES`] order.
    #[inline(always)]
    pub fn to_array(&self) -> [T; ACC_FIELDS] {
        [
            self.n,
            self.below70,
            self.below54,
            self.below50,
            self.above180,
            self.above250,
            self.s1,
            self.s2,
            self.risk_lo,
            self.risk_hi,
            self.min,
            self.max,
        ]
    }

    /// The inverse of [`Acc::to_array`].
    #[inline(always)]
    pub fn from_array(v: [T; ACC_FIELDS]) -> Self {
        let [n, below70, below54, below50, above180, above250, s1, s2, risk_lo, risk_hi, min, max] = v;
        Acc { n, below70, below54, below50, above180, above250, s1, s2, risk_lo, risk_hi, min, max }
    }

    /// Applies `f` to every accumulator (precision conversions).
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> Acc<U> {
        Acc::from_array(self.to_array().map(f))
    }
}

impl<T: Real> Acc<T> {
    /// Empty accumulators (min at +huge, max at −huge so the first sample sets both).
    pub fn empty() -> Self {
        Acc { min: T::c(3.0e38), max: T::c(-3.0e38), ..Default::default() }
    }
}
