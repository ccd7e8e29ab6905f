//! The kernel's functions one by one on the GPU against their Rust twins (`gpu::probe`): each
//! WGSL function of the loop's module runs over adversarial arguments (zero, the smallest normal
//! numbers, the flush threshold, the box edges, huge gains, typical physiology) and every result
//! is compared with the Rust twin's on the same arguments, within the units in the last place
//! [`allowed`] states per function: 0 (bit for bit) for every function of straight-line
//! arithmetic. The twin runs with the adapter's `fma`: lavapipe rounds WGSL's `fma` twice (WGSL
//! allows it), so there the twin runs in `real::unfused::Unfused`. Its compiler also contracts
//! some multiply-adds of long chains back into fused ones, which is what the few ulp allowed for
//! the RK4 steps and the logarithms cover. Values below the smallest normal number count as 0 on
//! both sides (a GPU may flush them); NaN matches NaN. Needs an adapter, like tests/suite/gpu.rs.

use aptrial::analysis::stability::PaperLoop;
use aptrial::backend::gpu::layout::loop_layout;
use aptrial::backend::gpu::probe::{self, Probe, Ty};
use aptrial::parts::controller::basal::Basal;
use aptrial::parts::controller::basal_bolus::{BasalBolus, BasalBolusLane, BasalBolusNominal};
use aptrial::parts::controller::observer_feedback::{ObserverFeedback, ObserverNominal, ObserverState};
use aptrial::parts::controller::observer_feedback_sets::{ObserverFeedbackSets, SetsLane, SetsNominal};
use aptrial::parts::controller::pid::{Pid, PidNominal, PidState};
use aptrial::parts::model::hovorka::{Hovorka, HovorkaLane, HovorkaNominal, HovorkaState};
use aptrial::parts::model::ivp::{Core, Ivp, IvpLane, IvpNominal, IvpState, core_rhs};
use aptrial::parts::pump::ideal::{IdealPump, IdealPumpNominal};
use aptrial::parts::pump::quantized::{QuantizedNominal, QuantizedPump, QuantizedState};
use aptrial::parts::sensor::cgm::{Cgm, CgmLane, CgmNominal, CgmState};
use aptrial::parts::sensor::ideal::IdealSensor;
use aptrial::parts::{Controller, Empty, Fields, Grid, Model, Part, Pump, Sensor};
use aptrial::run::Engine;
use aptrial::sim::Precision;
use aptrial::sim::circadian::{circadian_factor, circadian_scale};
use aptrial::sim::kernel::{
    ACC_FIELDS, ACC_LAYOUT, Acc, Episode, accumulate_risk, add_if, band_buckets, episode_step, flush_value, risk_f,
    risk_ln, risk_ln_ln, risk_of,
};
use aptrial::sim::plan::{PlanDraw, PlanEntry, plan_meal};
use aptrial::sim::real::Real;
use aptrial::sim::real::unfused::Unfused;
use rand::{RngExt, SeedableRng};

/// The most a function's results may differ from its Rust twin's, in units in the last place
/// (measured on lavapipe, Mesa 22.3, LLVM 15: the allowances are twice the worst seen).
fn allowed(p: Precision, key: &str, call: &str) -> u64 {
    let f64 = p == Precision::F64;
    match call {
        // ten coupled states: 11 seen in f64, 21 in f32 (lavapipe, LLVM 15)
        "model_step" if key.starts_with("hovorka/") && f64 => 24,
        "model_step" if key.starts_with("hovorka/") => 48,
        // a chain of ln's reduction and polynomial, then exp's
        "risk_f" => 12,
        "real_ln" | "risk_ln" | "risk_ln_ln" => 2,
        // 0 seen; its normal deviates take real_ln's allowance (a rounding that moved a floor
        // would be a whole step and fail)
        "plan_meal" => 2,
        // four right-hand sides and their combination
        "model_step" if f64 => 8,
        "model_step" => 24,
        // 5 seen once the module held the consensus episodes (lavapipe contracts differently)
        "controller_step" if f64 => 10,
        // observer_feedback_sets' records (seeds 300 on) reached 7 in f32 where the stages cancel
        "controller_step" => 16,
        _ => 0,
    }
}

/// Records per probe.
const RECORDS: usize = 600;

const GRID: Ty = Ty::Struct("Grid", &[("dt", 0), ("half_dt", 0), ("dt_6", 0)]);
const EPISODE: Ty = Ty::Struct("Episode", &[("state", 0), ("count", 0), ("inside", 0)]);

fn st<F: Fields>(name: &'static str) -> Ty {
    Ty::Struct(name, F::LAYOUT)
}

/// A float of precision T for the tests: its bits as u64 and its conversions.
pub(crate) trait Float: Real + bytemuck::Pod + std::fmt::LowerExp {
    const MIN_NORMAL: f64;
    /// T with an `fma` that rounds twice.
    type Unfused: Real;
    fn ordered(self) -> i64;
}
impl Float for f64 {
    const MIN_NORMAL: f64 = f64::MIN_POSITIVE;
    type Unfused = Unfused<f64>;
    fn ordered(self) -> i64 {
        let b = self.to_bits() as i64;
        if b < 0 { i64::MIN - b } else { b }
    }
}
impl Float for f32 {
    const MIN_NORMAL: f64 = f32::MIN_POSITIVE as f64;
    type Unfused = Unfused<f32>;
    fn ordered(self) -> i64 {
        let b = self.to_bits() as i32 as i64;
        if b < 0 { i32::MIN as i64 - b } else { b }
    }
}

/// Units in the last place between a and b (values below the smallest normal as 0; NaN = NaN).
fn ulps<T: Float>(a: T, b: T) -> u64 {
    let z = |x: T| if x.to_f64().abs() < T::MIN_NORMAL { T::ZERO } else { x };
    let (a, b) = (z(a), z(b));
    if a.to_f64().is_nan() && b.to_f64().is_nan() {
        return 0;
    }
    if a.to_f64().is_nan() || b.to_f64().is_nan() {
        return u64::MAX;
    }
    a.ordered().abs_diff(b.ordered())
}

/// The adversarial values: zero and signed zero, one, the smallest normal numbers, the flush
/// threshold and its neighbours, the box edges, huge gains, and typical values.
fn pool<T: Float>() -> Vec<f64> {
    let mut v = vec![0.0, -0.0, 1.0, -1.0, 0.5, 2.0];
    v.extend([T::MIN_NORMAL, -T::MIN_NORMAL, T::MIN_NORMAL * 4.0, 1e-37]);
    let f = aptrial::sim::kernel::FLUSH_BELOW;
    v.extend([f, -f, f * (1.0 + 1e-6), f * (1.0 - 1e-6), 1e-29, -0.5e-30]);
    v.extend([10_000.0, 10_000.001, 9_999.999, -1e-6, -1.0000001e-6, 1e30, -1e30, 1.0000001e30]);
    v.extend([1e6, -1e6, 1e12, -1e12, 2.75e3, -1.18e8, -4.0e4]);
    v.extend([120.0, 40.0, 400.0, 54.0, 70.0, 180.0, 250.0, 0.01, 0.0022, 0.0106, 8.6e-6, 0.0213, 1.33, 1.02e-5]);
    v
}

/// `n` records of `len` arguments: each element from the pool or, as often, a typical
/// positive value of a random magnitude.
fn records<T: Float>(len: usize, n: usize, seed: u64) -> Vec<T> {
    let pool = pool::<T>();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n * len)
        .map(|_| {
            let x = if rng.random_bool(0.5) {
                pool[rng.random_range(0..pool.len())]
            } else {
                let m: f64 = rng.random_range(-6.0..4.0);
                let s = if rng.random_bool(0.2) { -1.0 } else { 1.0 };
                s * 10f64.powf(m) * rng.random_range(1.0..10.0)
            };
            T::c(x)
        })
        .collect()
}

/// A struct of T from a record's elements.
fn get<T: Real, F: Fields<Elem = T>>(r: &[T], at: usize) -> F {
    F::from_fn(|k| r[at + k])
}

fn flat<T: Real, F: Fields<Elem = T>>(v: &F) -> Vec<T> {
    aptrial::parts::fields::to_vec(v)
}

/// A bool argument from a record's element, as the probe reads it.
fn bool_of<T: Real>(x: T) -> bool {
    x > T::c(0.5)
}

fn b<T: Real>(v: bool) -> T {
    if v { T::ONE } else { T::ZERO }
}

type Twin<T> = Box<dyn Fn(&[T]) -> Vec<T>>;

/// Every probe with its Rust twin, computed in `T` (the precision, with the adapter's `fma`), in
/// the order their seeds were drawn in.
fn twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let mut all = engine_twins();
    all.extend(ivp_twins());
    all.extend(observer_twins());
    all.extend(later_twins());
    all
}

/// The engine's and the real numbers' functions.
fn engine_twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let r = Ty::R;
    let acc = Ty::Struct("Acc", &ACC_LAYOUT);
    vec![
        (Probe::new("real_ln", &[r], r), Box::new(|x: &[T]| vec![x[0].ln()])),
        (Probe::new("real_exp", &[r], r), Box::new(|x: &[T]| vec![x[0].exp()])),
        (Probe::new("risk_ln", &[r], r), Box::new(|x: &[T]| vec![risk_ln(x[0])])),
        (Probe::new("risk_ln_ln", &[r], r), Box::new(|x: &[T]| vec![risk_ln_ln(x[0])])),
        (Probe::new("risk_of", &[r], r), Box::new(|x: &[T]| vec![risk_of(x[0])])),
        (Probe::new("risk_f", &[r], r), Box::new(|x: &[T]| vec![risk_f(x[0])])),
        (
            Probe::new("band_buckets", &[r, r, r], Ty::U32x2),
            Box::new(|x: &[T]| {
                let (g, u) = band_buckets(x[0], x[1], x[2]);
                vec![T::c(g as f64), T::c(u as f64)]
            }),
        ),
        (
            Probe::new("accumulate_risk", &[acc, r, r, r, r, Ty::Bool, Ty::Bool], acc),
            Box::new(|x: &[T]| {
                let mut a = Acc::from_array(std::array::from_fn(|k| x[k]));
                let at = ACC_FIELDS;
                let (alive, new_day) = (bool_of(x[at + 4]), bool_of(x[at + 5]));
                accumulate_risk(&mut a, x[at], x[at + 1], x[at + 2], x[at + 3], alive, new_day);
                a.to_array().to_vec()
            }),
        ),
        (
            Probe::new("episode_step", &[EPISODE, Ty::Bool, r, Ty::Bool], EPISODE),
            Box::new(|x: &[T]| {
                let e = Episode { state: x[0], count: x[1], inside: x[2] };
                let e = episode_step(e, bool_of(x[3]), x[4], bool_of(x[5]));
                vec![e.state, e.count, e.inside]
            }),
        ),
    ]
}

/// The IVP model's functions.
fn ivp_twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let r = Ty::R;
    let mn = st::<IvpNominal<T>>("ModelNominal");
    let ml = st::<IvpLane<T>>("ModelLane");
    let ms = st::<IvpState<T>>("ModelState");
    let core = st::<Core<T>>("IvpCore");
    let grid = |x: &[T], at: usize| Grid { dt: x[at], half_dt: x[at + 1], dt_6: x[at + 2] };
    let (nm, nl, ns, nc) = (IvpNominal::<T>::LEN, IvpLane::<T>::LEN, IvpState::<T>::LEN, Core::<T>::LEN);
    vec![
        (
            Probe::new("ivp_core_rhs", &[ml, core, r, r], core),
            Box::new(move |x: &[T]| {
                let p: IvpLane<T> = get(x, 0);
                let s: Core<T> = get(x, nl);
                flat(&core_rhs(&p, &s, x[nl + nc], x[nl + nc + 1]))
            }),
        ),
        (
            Probe::new("model_step", &[mn, GRID, ml, ms, r], ms),
            Box::new(move |x: &[T]| {
                let n: IvpNominal<T> = get(x, 0);
                let g = grid(x, nm);
                let p: IvpLane<T> = get(x, nm + 3);
                let s: IvpState<T> = get(x, nm + 3 + nl);
                flat(&Ivp::step(&n, &g, &p, &s, x[nm + 3 + nl + ns]))
            }),
        ),
        (
            Probe::new("model_add_meal", &[ml, ms, r, Ty::Bool], ms),
            Box::new(move |x: &[T]| {
                let p: IvpLane<T> = get(x, 0);
                let mut s: IvpState<T> = get(x, nl);
                Ivp::add_meal(&p, &mut s, x[nl + ns], bool_of(x[nl + ns + 1]));
                flat(&s)
            }),
        ),
        (
            Probe::new("model_in_box", &[ms], Ty::Bool),
            Box::new(|x: &[T]| vec![b(Ivp::in_box(&get::<T, IvpState<T>>(x, 0)))]),
        ),
        (Probe::new("ModelState_flush", &[ms, Ty::Bool], ms), Box::new(move |x: &[T]| flush_twin(x, ns, Ivp::FLUSHED))),
    ]
}

/// The paper's controller's and the ideal pump's functions.
fn observer_twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let r = Ty::R;
    let cn = st::<ObserverNominal<T>>("ControllerNominal");
    let cs = st::<ObserverState<T>>("ControllerState");
    let ocore = st::<ObserverNominal<T>>("ObserverCore");
    let ocl = st::<Empty<T>>("ControllerLane");
    let grid = |x: &[T], at: usize| Grid { dt: x[at], half_dt: x[at + 1], dt_6: x[at + 2] };
    let (ncn, ncs) = (ObserverNominal::<T>::LEN, ObserverState::<T>::LEN);
    vec![
        (
            Probe::new("observer_rhs", &[ocore, cs, r, r], cs),
            Box::new(move |x: &[T]| {
                let n: ObserverNominal<T> = get(x, 0);
                let s: ObserverState<T> = get(x, ncn);
                flat(&ObserverFeedback::rhs(&n, &Empty::new(), &s, x[ncn + ncs], x[ncn + ncs + 1]))
            }),
        ),
        (
            Probe::new("controller_step", &[cn, GRID, ocl, cs, r, r], cs),
            Box::new(move |x: &[T]| {
                let n: ObserverNominal<T> = get(x, 0);
                let g = grid(x, ncn);
                let s: ObserverState<T> = get(x, ncn + 3);
                flat(&ObserverFeedback::step(&n, &g, &Empty::new(), &s, x[ncn + 3 + ncs], x[ncn + 4 + ncs]))
            }),
        ),
        (
            Probe::new("controller_command", &[cn, ocl, cs, r], r),
            Box::new(move |x: &[T]| {
                let n: ObserverNominal<T> = get(x, 0);
                vec![ObserverFeedback::command(&n, &Empty::new(), &get(x, ncn), x[ncn + ncs])]
            }),
        ),
        (
            Probe::new("controller_in_box", &[cs], Ty::Bool),
            Box::new(|x: &[T]| vec![b(ObserverFeedback::in_box(&get::<T, ObserverState<T>>(x, 0)))]),
        ),
        (
            Probe::new(
                "pump_deliver",
                &[st::<IdealPumpNominal<T>>("PumpNominal"), st::<Empty<T>>("PumpLane"), st::<Empty<T>>("PumpState"), r],
                r,
            ),
            Box::new(|x: &[T]| {
                let n = IdealPumpNominal { u_max: x[0] };
                vec![IdealPump::deliver(&n, &Empty::new(), &Empty::new(), x[1])]
            }),
        ),
    ]
}

/// The probes added after the first ones, whose seeds (their positions) the allowances were
/// measured with.
fn later_twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let r = Ty::R;
    let ml = st::<IvpLane<T>>("ModelLane");
    let ms = st::<IvpState<T>>("ModelState");
    let (_, nl, ns, _) = (IvpNominal::<T>::LEN, IvpLane::<T>::LEN, IvpState::<T>::LEN, Core::<T>::LEN);
    vec![
        // after the first probes, whose seeds (their positions) the allowances were measured with
        (
            Probe::new("model_add_bolus", &[ml, ms, r, Ty::Bool], ms),
            Box::new(move |x: &[T]| {
                let p: IvpLane<T> = get(x, 0);
                let mut s: IvpState<T> = get(x, nl);
                Ivp::add_bolus(&p, &mut s, x[nl + ns], bool_of(x[nl + ns + 1]));
                flat(&s)
            }),
        ),
        (
            Probe::new("model_sensitize", &[ml, r], ml),
            Box::new(move |x: &[T]| flat(&Ivp::sensitize(&get::<T, IvpLane<T>>(x, 0), x[nl]))),
        ),
        (Probe::new("circadian_scale", &[r, r], r), Box::new(|x: &[T]| vec![circadian_scale(x[0], x[1])])),
        (Probe::new("circadian_factor", &[r, r], r), Box::new(|x: &[T]| vec![circadian_factor(x[0], x[1])])),
        // last, so that every probe above keeps its records (a probe's seed is its position)
        (Probe::new("add_if", &[Ty::Bool, r, r], r), Box::new(|x: &[T]| vec![add_if(bool_of(x[0]), x[1], x[2])])),
    ]
}

/// Whether the adapter's `fma` rounds once: (1 + e)(1 − e) − 1 is −e² fused and 0 unfused.
pub(crate) fn fused<T: Float>(ctx: &aptrial::backend::gpu::Context, p: Precision) -> bool {
    let pr = Probe::new("fma", &[Ty::R, Ty::R, Ty::R], Ty::R);
    let src = probe::source(p, &loop_layout::<PaperLoop>(), std::slice::from_ref(&pr));
    let e = if p == Precision::F64 { 2f64.powi(-30) } else { 2f64.powi(-13) };
    let got = ctx.probe(&src, &pr, &[T::c(1.0 + e), T::c(1.0 - e), T::c(-1.0)]).unwrap();
    got[0].to_f64() != 0.0
}

/// The CGM sensor's, the quantized pump's and the PID controller's functions (one loop of them).
fn cgm_quantized_pid_twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let r = Ty::R;
    let (pe, npe) = (st::<PlanEntry<T>>("PlanEntry"), PlanEntry::<T>::LEN);
    let sn = st::<CgmNominal<T>>("SensorNominal");
    let sl = st::<CgmLane<T>>("SensorLane");
    let ss = st::<CgmState<T>>("SensorState");
    let pn = st::<QuantizedNominal<T>>("PumpNominal");
    let ps = st::<QuantizedState<T>>("PumpState");
    let cn = st::<PidNominal<T>>("ControllerNominal");
    let cs = st::<PidState<T>>("ControllerState");
    let grid = |x: &[T], at: usize| Grid { dt: x[at], half_dt: x[at + 1], dt_6: x[at + 2] };
    let (nsn, nsl, nss) = (CgmNominal::<T>::LEN, CgmLane::<T>::LEN, CgmState::<T>::LEN);
    let (npn, nps) = (QuantizedNominal::<T>::LEN, QuantizedState::<T>::LEN);
    let (ncn, ncs) = (PidNominal::<T>::LEN, PidState::<T>::LEN);
    vec![
        (
            Probe::new("sensor_read", &[sn, sl, ss, r, Ty::Bool], ss),
            Box::new(move |x: &[T]| {
                let (n, p, s) = (get(x, 0), get(x, nsn), get(x, nsn + nsl));
                flat(&Cgm::read(&n, &p, &s, x[nsn + nsl + nss], bool_of(x[nsn + nsl + nss + 1])))
            }),
        ),
        (
            Probe::new("sensor_step", &[sn, GRID, sl, ss, r], ss),
            Box::new(move |x: &[T]| {
                let (n, g) = (get(x, 0), grid(x, nsn));
                let (p, s) = (get(x, nsn + 3), get(x, nsn + 3 + nsl));
                flat(&Cgm::step(&n, &g, &p, &s, x[nsn + 3 + nsl + nss]))
            }),
        ),
        (
            Probe::new("sensor_measure", &[sn, sl, ss, r], r),
            Box::new(move |x: &[T]| {
                let (n, p, s) = (get(x, 0), get(x, nsn), get(x, nsn + nsl));
                vec![Cgm::measure(&n, &p, &s, x[nsn + nsl + nss])]
            }),
        ),
        (
            Probe::new("sensor_in_box", &[ss], Ty::Bool),
            Box::new(|x: &[T]| vec![b(Cgm::in_box(&get::<T, CgmState<T>>(x, 0)))]),
        ),
        (
            Probe::new("pump_deliver", &[pn, st::<Empty<T>>("PumpLane"), ps, r], r),
            Box::new(move |x: &[T]| {
                vec![QuantizedPump::deliver(&get(x, 0), &Empty::new(), &get(x, npn), x[npn + nps])]
            }),
        ),
        (
            Probe::new("pump_account", &[pn, ps, r, r], ps),
            Box::new(move |x: &[T]| {
                flat(&QuantizedPump::account(&get(x, 0), &get(x, npn), x[npn + nps], x[npn + nps + 1]))
            }),
        ),
        (
            Probe::new("bolus_flat", &[pn, ps, r], BOLUS_FLAT),
            Box::new(move |x: &[T]| {
                let (given, s) = QuantizedPump::bolus(&get(x, 0), &get(x, npn), x[npn + nps]);
                vec![given, s.owed, s.bolus_owed, s.total_uu]
            }),
        ),
        (
            Probe::new("pump_step", &[pn, GRID, st::<Empty<T>>("PumpLane"), ps, r], ps),
            Box::new(move |x: &[T]| {
                let (n, g) = (get(x, 0), grid(x, npn));
                flat(&QuantizedPump::step(&n, &g, &Empty::new(), &get(x, npn + 3), x[npn + 3 + nps]))
            }),
        ),
        (
            Probe::new("controller_command", &[cn, st::<Empty<T>>("ControllerLane"), cs, r], r),
            Box::new(move |x: &[T]| vec![Pid::command(&get(x, 0), &Empty::new(), &get(x, ncn), x[ncn + ncs])]),
        ),
        (
            Probe::new("pid_rhs", &[cn, st::<Empty<T>>("ControllerLane"), cs, r], cs),
            Box::new(move |x: &[T]| flat(&Pid::rhs(&get(x, 0), &Empty::new(), &get(x, ncn), T::ZERO, x[ncn + ncs]))),
        ),
        (
            Probe::new("controller_step", &[cn, GRID, st::<Empty<T>>("ControllerLane"), cs, r, r], cs),
            Box::new(move |x: &[T]| {
                let (n, g) = (get(x, 0), grid(x, ncn));
                flat(&Pid::step(&n, &g, &Empty::new(), &get(x, ncn + 3), x[ncn + 3 + ncs], x[ncn + 4 + ncs]))
            }),
        ),
        (
            Probe::new("controller_in_box", &[cs], Ty::Bool),
            Box::new(|x: &[T]| vec![b(Pid::in_box(&get::<T, PidState<T>>(x, 0)))]),
        ),
        (
            Probe::new("plan_meal", &[pe, r, r, r, r], st::<PlanDraw<T>>("PlanDraw")),
            Box::new(move |x: &[T]| {
                let e: PlanEntry<T> = get(x, 0);
                flat(&plan_meal(&e, x[npe], x[npe + 1], x[npe + 2], x[npe + 3]))
            }),
        ),
        // last, so that every probe above keeps its records (a probe's seed is its position):
        // the flush of each part's states, none for the parts that say FLUSHED = false
        (
            Probe::new("SensorState_flush", &[ss, Ty::Bool], ss),
            Box::new(move |x: &[T]| flush_twin(x, nss, Cgm::FLUSHED)),
        ),
        (
            Probe::new("PumpState_flush", &[ps, Ty::Bool], ps),
            Box::new(move |x: &[T]| flush_twin(x, nps, QuantizedPump::FLUSHED)),
        ),
        (
            Probe::new("ControllerState_flush", &[cs, Ty::Bool], cs),
            Box::new(move |x: &[T]| flush_twin(x, ncs, Pid::FLUSHED)),
        ),
    ]
}

/// Twin of a generated `<Slot>State_flush` on a record of `n` states and `due`: the CPU
/// engine's flush (`check_box`) of a part with `flushed` (its `Part::FLUSHED`).
fn flush_twin<T: Real>(x: &[T], n: usize, flushed: bool) -> Vec<T> {
    let due = bool_of(x[n]);
    (0..n).map(|k| if flushed { flush_value(x[k], due) } else { x[k] }).collect()
}

/// `basal_bolus`'s functions.
fn basal_bolus_twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let r = Ty::R;
    let cn = st::<BasalBolusNominal<T>>("ControllerNominal");
    let cl = st::<BasalBolusLane<T>>("ControllerLane");
    let cs = st::<Empty<T>>("ControllerState");
    let (ncn, ncl) = (BasalBolusNominal::<T>::LEN, BasalBolusLane::<T>::LEN);
    vec![
        (
            Probe::new("controller_command", &[cn, cl, cs, r], r),
            Box::new(move |x: &[T]| vec![BasalBolus::command(&get(x, 0), &get(x, ncn), &Empty::new(), x[ncn + ncl])]),
        ),
        (
            Probe::new("controller_bolus", &[cn, cl, cs, r, r], r),
            Box::new(move |x: &[T]| {
                vec![BasalBolus::bolus(&get(x, 0), &get(x, ncn), &Empty::new(), x[ncn + ncl], x[ncn + ncl + 1])]
            }),
        ),
    ]
}

/// `observer_feedback_sets`'s functions: the paper's controller with the lane's gains.
fn sets_twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let r = Ty::R;
    let cn = st::<SetsNominal<T>>("ControllerNominal");
    let cl = st::<SetsLane<T>>("ControllerLane");
    let cs = st::<ObserverState<T>>("ControllerState");
    let (ncn, ncl, ncs) = (SetsNominal::<T>::LEN, SetsLane::<T>::LEN, ObserverState::<T>::LEN);
    let grid = |x: &[T], at: usize| Grid { dt: x[at], half_dt: x[at + 1], dt_6: x[at + 2] };
    vec![
        (
            Probe::new("controller_command", &[cn, cl, cs, r], r),
            Box::new(move |x: &[T]| {
                vec![ObserverFeedbackSets::command(&get(x, 0), &get(x, ncn), &get(x, ncn + ncl), x[ncn + ncl + ncs])]
            }),
        ),
        (
            Probe::new("controller_step", &[cn, GRID, cl, cs, r, r], cs),
            Box::new(move |x: &[T]| {
                let (n, g, l): (SetsNominal<T>, _, SetsLane<T>) = (get(x, 0), grid(x, ncn), get(x, ncn + 3));
                let s: ObserverState<T> = get(x, ncn + 3 + ncl);
                let at = ncn + 3 + ncl + ncs;
                flat(&ObserverFeedbackSets::step(&n, &g, &l, &s, x[at], x[at + 1]))
            }),
        ),
    ]
}

/// The `hovorka` model's functions.
fn hovorka_twins<T: Real>() -> Vec<(Probe, Twin<T>)> {
    let r = Ty::R;
    let mn = st::<HovorkaNominal<T>>("ModelNominal");
    let ml = st::<HovorkaLane<T>>("ModelLane");
    let ms = st::<HovorkaState<T>>("ModelState");
    let (nm, nl, ns) = (HovorkaNominal::<T>::LEN, HovorkaLane::<T>::LEN, HovorkaState::<T>::LEN);
    let grid = |x: &[T], at: usize| Grid { dt: x[at], half_dt: x[at + 1], dt_6: x[at + 2] };
    vec![
        (
            Probe::new("hovorka_rhs", &[mn, ml, ms, r], ms),
            Box::new(move |x: &[T]| {
                let (n, p, s): (HovorkaNominal<T>, HovorkaLane<T>, HovorkaState<T>) =
                    (get(x, 0), get(x, nm), get(x, nm + nl));
                flat(&Hovorka::rhs(&n, &p, &s, x[nm + nl + ns]))
            }),
        ),
        (
            Probe::new("model_step", &[mn, GRID, ml, ms, r], ms),
            Box::new(move |x: &[T]| {
                let n: HovorkaNominal<T> = get(x, 0);
                let g = grid(x, nm);
                let p: HovorkaLane<T> = get(x, nm + 3);
                let s: HovorkaState<T> = get(x, nm + 3 + nl);
                flat(&Hovorka::step(&n, &g, &p, &s, x[nm + 3 + nl + ns]))
            }),
        ),
        (
            Probe::new("model_add_meal", &[ml, ms, r, Ty::Bool], ms),
            Box::new(move |x: &[T]| {
                let p: HovorkaLane<T> = get(x, 0);
                let mut s: HovorkaState<T> = get(x, nl);
                Hovorka::add_meal(&p, &mut s, x[nl + ns], bool_of(x[nl + ns + 1]));
                flat(&s)
            }),
        ),
        (
            Probe::new("model_add_bolus", &[ml, ms, r, Ty::Bool], ms),
            Box::new(move |x: &[T]| {
                let p: HovorkaLane<T> = get(x, 0);
                let mut s: HovorkaState<T> = get(x, nl);
                Hovorka::add_bolus(&p, &mut s, x[nl + ns], bool_of(x[nl + ns + 1]));
                flat(&s)
            }),
        ),
        (
            Probe::new("model_in_box", &[ms], Ty::Bool),
            Box::new(|x: &[T]| vec![b(Hovorka::in_box(&get::<T, HovorkaState<T>>(x, 0)))]),
        ),
        (
            Probe::new("model_glucose", &[ms], r),
            Box::new(|x: &[T]| vec![Hovorka::glucose(&get::<T, HovorkaState<T>>(x, 0))]),
        ),
        (
            Probe::new("model_sensitize", &[ml, r], ml),
            Box::new(move |x: &[T]| flat(&Hovorka::sensitize(&get::<T, HovorkaLane<T>>(x, 0), x[nl]))),
        ),
    ]
}

/// The quantized pump's bolus and state, flattened (`pump_bolus` returns a nested struct).
const BOLUS_FLAT: Ty = Ty::Struct("BolusFlat", &[("given", 0), ("owed", 0), ("bolus_owed", 0), ("total_uu", 0)]);
const BOLUS_FLAT_WGSL: &str = "struct BolusFlat {\n    given: R,\n    owed: R,\n    bolus_owed: R,\n    total_uu: R,\n}\n\
    fn bolus_flat(n: PumpNominal, s: PumpState, uu: R) -> BolusFlat {\n    let b = pump_bolus(n, s, uu);\n    \
    return BolusFlat(b.given, b.s.owed, b.s.bolus_owed, b.s.total_uu);\n}\n";

fn check<T: Float>(p: Precision) {
    let Some(engine) = crate::gpu::gpu_engine(p) else { return };
    let Engine::Gpu(ctx) = &engine else { unreachable!() };
    if fused::<T>(ctx, p) {
        eprintln!("{}: fma is fused", ctx.adapter.label());
        compare_all::<T, T>(ctx, p);
    } else {
        eprintln!("{}: fma rounds twice; the twins run with real::unfused::Unfused", ctx.adapter.label());
        compare_all::<T, T::Unfused>(ctx, p);
    }
}

/// Every loop's probes against their twins computed in U.
fn compare_all<T: Float, U: Real>(ctx: &aptrial::backend::gpu::Context, p: Precision) {
    let mut report = String::new();
    let mut failed = false;
    compare::<T, U>(ctx, p, &loop_layout::<PaperLoop>(), twins::<U>(), "", 0, &mut report, &mut failed);
    let lay = loop_layout::<(Ivp, Cgm, QuantizedPump, Pid)>();
    compare::<T, U>(ctx, p, &lay, cgm_quantized_pid_twins::<U>(), BOLUS_FLAT_WGSL, 100, &mut report, &mut failed);
    let lay = loop_layout::<(Ivp, Cgm, QuantizedPump, BasalBolus)>();
    compare::<T, U>(ctx, p, &lay, basal_bolus_twins::<U>(), "", 200, &mut report, &mut failed);
    let lay = loop_layout::<(Ivp, IdealSensor, IdealPump, ObserverFeedbackSets)>();
    compare::<T, U>(ctx, p, &lay, sets_twins::<U>(), "", 300, &mut report, &mut failed);
    let lay = loop_layout::<(Hovorka, IdealSensor, IdealPump, Basal)>();
    compare::<T, U>(ctx, p, &lay, hovorka_twins::<U>(), "", 400, &mut report, &mut failed);
    eprintln!("{report}");
    assert!(!failed, "{report}");
}

/// Loop `lay`'s probes (its module with `extra` WGSL appended) against their twins computed in U.
#[allow(clippy::too_many_arguments)]
fn compare<T: Float, U: Real>(
    ctx: &aptrial::backend::gpu::Context,
    p: Precision,
    lay: &aptrial::backend::gpu::layout::LoopLayout,
    all: Vec<(Probe, Twin<U>)>,
    extra: &str,
    seed0: u64,
    report: &mut String,
    failed: &mut bool,
) {
    let probes: Vec<Probe> = all.iter().map(|(p, _)| p.clone()).collect();
    let src = probe::source(p, lay, &probes) + extra;
    for (seed, (pr, twin)) in all.iter().enumerate() {
        let seed = seed as u64 + seed0;
        let n_in = pr.inputs();
        let mut input = records::<T>(n_in, RECORDS, seed);
        if pr.call == "real_ln" {
            // ln's domain in the kernel: 1e-30 (risk_ln_ln's floor) and up; the f64 shader's
            // exponent split holds over f32's normal range (shaders/split_f64.wgsl)
            for x in &mut input {
                *x = T::c(x.to_f64().abs().clamp(1e-30, 1e30));
            }
        }
        if pr.call == "plan_meal" {
            // the three uniforms in (0, 1), the generator's range (the rest stays adversarial)
            for rec in input.chunks_exact_mut(n_in) {
                for x in &mut rec[n_in - 3..] {
                    *x = T::c(x.to_f64().abs().fract().clamp(1e-7, 1.0 - 1e-7));
                }
            }
        }
        let got = ctx.probe(&src, pr, &input).unwrap();
        assert_eq!(got.len(), RECORDS * pr.out.len(), "{}", pr.call);
        let mut worst = (0u64, String::new());
        for (k, rec) in input.chunks_exact(n_in).enumerate() {
            let args: Vec<U> = rec.iter().map(|x| U::c(x.to_f64())).collect();
            let want: Vec<T> = twin(&args).into_iter().map(|u| T::c(u.to_f64())).collect();
            for (j, (&g, &w)) in got[k * want.len()..(k + 1) * want.len()].iter().zip(&want).enumerate() {
                // an RK4 step that overflows may give ±inf on one side and NaN on the other (a
                // compiler that contracts multiply-adds meets inf − inf where the other does
                // not, whichever side that is: it depends on the driver's CPU): both leave the box
                let overflow = pr.call.ends_with("_step") && !w.to_f64().is_finite() && !g.to_f64().is_finite();
                let d = if overflow { 0 } else { ulps(g, w) };
                if d > worst.0 {
                    worst = (d, format!("record {k} output {j}: shader {g:e}, Rust {w:e}, arguments {rec:?}"));
                }
            }
        }
        let allowed = allowed(p, &lay.key, &pr.call);
        *report += &format!("{p:?} {} {}: {} ulp (allowed {allowed}) {}\n", lay.key, pr.call, worst.0, worst.1);
        *failed |= worst.0 > allowed;
    }
}

#[test]
fn f64_shader_functions_equal_their_rust_twins() {
    check::<f64>(Precision::F64);
}

#[test]
fn f32_shader_functions_equal_their_rust_twins() {
    check::<f32>(Precision::F32);
}

/// A second loop's kernel: `basal`'s function against its twin (every loop gets its own module).
#[test]
fn the_basal_controllers_shader_function_equals_its_twin() {
    use aptrial::parts::controller::basal::BasalNominal;
    use aptrial::parts::pump::ideal::IdealPump;
    let Some(engine) = crate::gpu::gpu_engine(Precision::F64) else { return };
    let Engine::Gpu(ctx) = &engine else { unreachable!() };
    let lay = loop_layout::<(Ivp, IdealSensor, IdealPump, Basal)>();
    assert_eq!(lay.key, "ivp/ideal/ideal/basal");
    let pr = Probe::new(
        "controller_command",
        &[
            st::<BasalNominal<f64>>("ControllerNominal"),
            st::<Empty<f64>>("ControllerLane"),
            st::<Empty<f64>>("ControllerState"),
            Ty::R,
        ],
        Ty::R,
    );
    let src = probe::source(Precision::F64, &lay, std::slice::from_ref(&pr));
    let input = records::<f64>(pr.inputs(), RECORDS, 99);
    let got = ctx.probe(&src, &pr, &input).unwrap();
    for (rec, g) in input.chunks_exact(2).zip(&got) {
        let want = Basal::command(&BasalNominal { u: rec[0] }, &Empty::new(), &Empty::new(), rec[1]);
        assert_eq!(ulps(*g, want), 0, "{rec:?}: {g} vs {want}");
    }
}

/// `real_min` and `real_max` against `Real::min` and `Real::max` on NaN, infinities, signed
/// zeros and subnormal-edge values, every pair, bit for bit: both sides are `x < bound ? x :
/// bound` (a NaN x gives the bound), so they agree even where IEEE minNum would not.
#[test]
fn real_min_and_max_equal_their_twins_on_special_values() {
    fn run<T: Float>(p: Precision) {
        let Some(engine) = crate::gpu::gpu_engine(p) else { return };
        let Engine::Gpu(ctx) = &engine else { unreachable!() };
        let special = [f64::NAN, -0.0, 0.0, 1.0, -1.0, f64::INFINITY, f64::NEG_INFINITY, 1e-30, 40.0, 400.0, 1e30];
        let input: Vec<T> =
            special.iter().flat_map(|&x| special.iter().flat_map(move |&b| [T::c(x), T::c(b)])).collect();
        for (call, twin) in [("real_min", Real::min as fn(T, T) -> T), ("real_max", Real::max as fn(T, T) -> T)] {
            let pr = Probe::new(call, &[Ty::R, Ty::R], Ty::R);
            let src = probe::source(p, &loop_layout::<PaperLoop>(), std::slice::from_ref(&pr));
            let got = ctx.probe(&src, &pr, &input).unwrap();
            assert_eq!(got.len(), special.len() * special.len(), "{call}");
            for (rec, &g) in input.chunks_exact(2).zip(&got) {
                let w = twin(rec[0], rec[1]);
                let same = if w.to_f64().is_nan() {
                    g.to_f64().is_nan()
                } else {
                    g.to_f64().to_bits() == w.to_f64().to_bits()
                };
                assert!(same, "{p:?} {call}({:?}, {:?}): shader {g:?}, Rust {w:?}", rec[0], rec[1]);
            }
        }
    }
    run::<f64>(Precision::F64);
    run::<f32>(Precision::F32);
}
