//! `ivp`: Kanderian's identifiable virtual patient (glucose x1, insulin action x2, subcutaneous
//! and plasma insulin x3, x4) with the two-compartment gut (d1, d2) of docs/MODEL.md. The gut is
//! linear with constant coefficients, so its RK4 stage values are fixed linear combinations of
//! (d1, d2) ([`GutRk4`]): the same RK4 step as on all six states, a third of the work.
//! Its table (the patient, its variability and initial state) is `config`, its parameters
//! `params`, Kanderian 2009's subjects `subjects`. WGSL twin: shaders/parts/model/ivp.wgsl.

pub mod config;
pub mod params;
pub mod subjects;

use crate::error::TrialError;
use crate::parts::env::Env;
use crate::parts::fields::Elem;
use crate::parts::model::Draws;
use crate::parts::units::{GLUCOSE_MAX_MG_DL, INSULIN_NEG_TOL};
use crate::parts::{Grid, Model, Part, PartCx, axpy};
use crate::sim::real::Real;
use crate::sim::sampling::LaneSpec;
use config::{IvpConfig, IvpFile};
use params::Params;

pub struct Ivp;

crate::fields! {
    /// The six states: glucose, insulin action, the two insulin compartments, the gut.
    pub struct IvpState { x1, x2, x3, x4, d1, d2 }
}

crate::fields! {
    /// One lane's perturbed parameters (units as in `model::Params`) and its meal gain (mg/dL
    /// added to d1 per gram).
    pub struct IvpLane { p1, p2, p3, p4, p5, egp, p6, meal_gain }
}

crate::fields! {
    /// The gut's RK4 in closed form ([`GutRk4`], `ra` flattened: stage s is `gut_ra[2s]` d1 +
    /// `gut_ra[2s + 1]` d2) and 1/tmax.
    pub struct IvpNominal { inv_tmax, gut_ra[8], gut_d1, gut_d2[2] }
}

crate::fields! {
    /// The four states RK4 integrates term by term (the gut is in closed form).
    pub struct Core { x1, x2, x3, x4 }
}

impl Part for Ivp {
    const KIND: &'static str = "ivp";
    const ABOUT: &'static str = "Kanderian's identifiable virtual patient with a two-compartment gut";
    const FIELDS: &'static [&'static str] = &["subject", "params", "variability", "initial"];
    const WGSL: &'static str = include_str!("../../../../../../shaders/parts/model/ivp.wgsl");
    type File = IvpFile;
    type Config = IvpConfig;
    type Nominal<T: Elem> = IvpNominal<T>;
    type Lane<T: Elem> = IvpLane<T>;
    type State<T: Elem> = IvpState<T>;

    fn resolve(cx: &PartCx, file: IvpFile) -> Result<IvpConfig, TrialError> {
        config::resolve(cx, file)
    }

    fn wgsl_types() -> String {
        crate::parts::fields::wgsl_struct::<Core<f64>>("IvpCore")
            + &crate::parts::fields::helpers::<Core<f64>>("IvpCore", Self::FLUSHED)
    }
}

/// Classical RK4 applied to the gut d1' = −d1/tmax, d2' = (d1 − d2)/tmax, written in closed
/// form: the gut is linear with constant coefficients, so RK4's stage values are fixed linear
/// combinations of (d1, d2). `ra[s]` gives Ra = d2/tmax at stage s as `ra[s][0] d1 + ra[s][1] d2`;
/// `d1`, `d2` give the state after the step. Equal to RK4 on the six states to rounding.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GutRk4 {
    pub ra: [[f64; 2]; 4],
    pub d1: f64,
    pub d2: [f64; 2],
}

impl GutRk4 {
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
}

impl IvpLane<f64> {
    /// Parameters `p` with meal gain `meal_gain` (mg/dL per g).
    pub fn of(p: &Params, meal_gain: f64) -> Self {
        let (p1, p2, p3, p4, p5, egp, p6) = (p.p1, p.p2, p.p3, p.p4, p.p5, p.egp, p.p6);
        IvpLane { p1, p2, p3, p4, p5, egp, p6, meal_gain }
    }
}

impl IvpNominal<f64> {
    /// The nominal values for step `dt` and time-to-maximum `tmax` (min).
    pub fn new(dt: f64, tmax: f64) -> Self {
        let g = GutRk4::new(dt, tmax);
        IvpNominal {
            inv_tmax: 1.0 / tmax,
            gut_ra: std::array::from_fn(|k| g.ra[k / 2][k % 2]),
            gut_d1: g.d1,
            gut_d2: g.d2,
        }
    }
}

/// The glucose-insulin right-hand side of x1..x4 with the gut's rate of appearance `ra`
/// (mg/dL/min) and infusion `u` (µU/min) given. WGSL twin: `ivp_core_rhs`.
#[inline(always)]
pub fn core_rhs<T: Real>(p: &IvpLane<T>, s: &Core<T>, ra: T, u: T) -> Core<T> {
    Core {
        x1: (-(p.p1 + s.x2)).fma(s.x1, p.egp + ra),
        x2: p.p3.fma(s.x3, -(p.p2 * s.x2)),
        x3: p.p4 * (s.x4 - s.x3),
        x4: p.p6.fma(u, -(p.p5 * s.x4)),
    }
}

impl Model for Ivp {
    const TRACE: &'static [&'static str] = &["x1_mg_dl", "x2_per_min", "x3_uU_ml", "x4_uU_ml", "d1_mg_dl", "d2_mg_dl"];

    fn nominal(env: &Env, _: &IvpConfig) -> IvpNominal<f64> {
        IvpNominal::new(env.dt_min, env.meal_model.tmax_min)
    }

    /// The lane's drawn parameters (`sim::sampling`).
    fn lane(env: &Env, _: &IvpConfig, spec: &LaneSpec) -> IvpLane<f64> {
        IvpLane::of(&spec.params, spec.params.meal_gain(env.meal_model.bioavailability))
    }

    /// The plant at the lane's drawn x0, the gut empty.
    fn initial(_: &Env, _: &IvpConfig, spec: &LaneSpec) -> IvpState<f64> {
        let [x1, x2, x3, x4] = spec.x0;
        IvpState { x1, x2, x3, x4, d1: 0.0, d2: 0.0 }
    }

    /// x = x* of the nominal patient, the gut empty.
    fn operating_state(_: &Env, cfg: &IvpConfig, _: &IvpLane<f64>) -> IvpState<f64> {
        let [x1, x2, x3, x4] = cfg.operating_point.x;
        IvpState { x1, x2, x3, x4, d1: 0.0, d2: 0.0 }
    }

    fn draws(cfg: &IvpConfig) -> Draws {
        Draws { nominal: Some(cfg.nominal), half: cfg.variability.to_array(), initial: cfg.initial }
    }

    #[inline(always)]
    fn glucose<T: Real>(s: &IvpState<T>) -> T {
        s.x1
    }

    /// WGSL twin: `ivp_add_meal`.
    #[inline(always)]
    fn add_meal<T: Real>(p: &IvpLane<T>, s: &mut IvpState<T>, grams: T, alive: bool) {
        s.d1 = crate::sim::real::select(alive, grams.fma(p.meal_gain, s.d1), s.d1);
    }

    /// x4 (the subcutaneous depot, µU/mL) rises by p6 · uu: the infusion's term of x4' integrated
    /// over an impulse. WGSL twin: `model_add_bolus`.
    #[inline(always)]
    fn add_bolus<T: Real>(p: &IvpLane<T>, s: &mut IvpState<T>, uu: T, alive: bool) {
        s.x4 = crate::sim::real::select(alive, uu.fma(p.p6, s.x4), s.x4);
    }

    /// Glucose in (0, 10 000] mg/dL, insulin states not below −INSULIN_NEG_TOL, every state
    /// within ±STATE_BOUND. NaN fails every comparison. WGSL twin: `ivp_in_box`.
    #[inline(always)]
    fn in_box<T: Real>(s: &IvpState<T>) -> bool {
        let b = T::c(crate::sim::kernel::STATE_BOUND);
        let neg = T::c(-INSULIN_NEG_TOL);
        (s.x1 > T::ZERO)
            & (s.x1 <= T::c(GLUCOSE_MAX_MG_DL))
            & (s.x2 >= neg)
            & (s.x2 <= b)
            & (s.x3 >= neg)
            & (s.x3 <= b)
            & (s.x4 >= neg)
            & (s.x4 <= b)
            & (s.d1 >= -b)
            & (s.d1 <= b)
            & (s.d2 >= -b)
            & (s.d2 <= b)
    }

    /// SI = p3/p2: p3 times f. WGSL twin: `model_sensitize`.
    #[inline(always)]
    fn sensitize<T: Real>(p: &IvpLane<T>, f: T) -> IvpLane<T> {
        IvpLane { p3: p.p3 * f, ..*p }
    }

    /// x1..x4 from [`core_rhs`] with Ra = d2/tmax; d1' = −d1/tmax, d2' = (d1 − d2)/tmax.
    fn rhs<T: Real>(n: &IvpNominal<T>, p: &IvpLane<T>, s: &IvpState<T>, u: T) -> IvpState<T> {
        let c = core_rhs(p, &Core { x1: s.x1, x2: s.x2, x3: s.x3, x4: s.x4 }, s.d2 * n.inv_tmax, u);
        IvpState { x1: c.x1, x2: c.x2, x3: c.x3, x4: c.x4, d1: -(s.d1 * n.inv_tmax), d2: (s.d1 - s.d2) * n.inv_tmax }
    }

    /// RK4 of x1..x4 term by term ([`crate::parts::rk4`]'s order), the gut in closed form.
    /// WGSL twin: `ivp_step`.
    #[inline(always)]
    fn step<T: Real>(n: &IvpNominal<T>, g: &Grid<T>, p: &IvpLane<T>, s: &IvpState<T>, u: T) -> IvpState<T> {
        let two = T::c(2.0);
        let c = Core { x1: s.x1, x2: s.x2, x3: s.x3, x4: s.x4 };
        let ra = |k: usize| n.gut_ra[2 * k].fma(s.d1, n.gut_ra[2 * k + 1] * s.d2);
        let k1 = core_rhs(p, &c, s.d2 * n.inv_tmax, u);
        let k2 = core_rhs(p, &axpy(g.half_dt, &k1, &c), ra(1), u);
        let sum = axpy(two, &k2, &k1);
        let k3 = core_rhs(p, &axpy(g.half_dt, &k2, &c), ra(2), u);
        let sum = axpy(two, &k3, &sum);
        let k4 = core_rhs(p, &axpy(g.dt, &k3, &c), ra(3), u);
        let sum = axpy(T::ONE, &k4, &sum);
        let x = axpy(g.dt_6, &sum, &c);
        IvpState {
            x1: x.x1,
            x2: x.x2,
            x3: x.x3,
            x4: x.x4,
            d1: n.gut_d1 * s.d1,
            d2: n.gut_d2[0].fma(s.d1, n.gut_d2[1] * s.d2),
        }
    }
}
