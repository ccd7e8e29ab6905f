//! The closed loop linearized at the operating point (plant + observer + unclamped controller,
//! nominal parameters) and the largest dt for which classical RK4 keeps every decaying mode
//! decaying.

use crate::parts::controller::observer_feedback::{ObserverFeedback, ObserverNominal};
use crate::parts::model::ivp::params::{OperatingPoint, Params};
use crate::parts::model::ivp::{Ivp, IvpLane, IvpNominal};
use crate::parts::pump::ideal::{IdealPump, IdealPumpNominal};
use crate::parts::registry::{self, WithLoop};
use crate::parts::sensor::ideal::IdealSensor;
use crate::parts::{Configs, Controller, Empty, Fields, Loop, Model, Nominals, Part, Sensor, fields};
use crate::sim::dual::{self, Dual};
use crate::sim::sampling::LaneSpec;
use crate::trial::{Cohort, Trial};
use nalgebra::{Complex, DMatrix, SMatrix};
use serde::Serialize;
use std::fmt;

/// The paper's loop's ten states: the model's x1..x4, d1, d2, then the observer's h1..h4
/// (`engine::state_names`).
pub type Jacobian = SMatrix<f64, 10, 10>;

/// RK4's stability function R(z) = 1 + z + z²/2 + z³/6 + z⁴/24: one step multiplies a mode
/// e^{λt} by R(dt λ).
pub fn rk4_amplification(z: Complex<f64>) -> f64 {
    let one = Complex::new(1.0, 0.0);
    (one + z * (one + z * (one / 2.0 + z * (one / 6.0 + z / 24.0)))).norm()
}

/// An eigenvalue, 1/min.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Mode {
    pub re: f64,
    pub im: f64,
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        if self.im == 0.0 { write!(f, "{:.4}", self.re) } else { write!(f, "{:.4}{:+.4}i", self.re, self.im) }
    }
}

/// The RK4 stability limit of a cohort's closed loop.
#[derive(Clone, Copy, Debug, Serialize, serde::Deserialize)]
pub struct Rk4Limit {
    /// Largest dt (min) for which |R(dt λ)| <= 1 for every mode with Re λ < 0 (infinite when no
    /// mode limits it).
    #[serde(deserialize_with = "f64_or_infinity")]
    pub max_dt_min: f64,
    /// The mode that sets the limit.
    pub fastest: Mode,
    /// Modes with Re λ >= 0: the linearized loop itself does not decay there (no dt helps).
    pub non_decaying_modes: usize,
}

impl Rk4Limit {
    /// Not computed yet (a cohort between resolving its fields and `trial::resolve`'s check).
    pub fn unchecked() -> Self {
        Rk4Limit { max_dt_min: f64::INFINITY, fastest: Mode { re: 0.0, im: 0.0 }, non_decaying_modes: 0 }
    }
}

/// The data of the linearization.
#[derive(Clone, Copy, Debug)]
pub struct Linearization {
    pub nominal: Params,
    pub op: OperatingPoint,
    pub inv_tmax: f64,
    /// Observer gains l1..l4.
    pub l: [f64; 4],
    /// Controller gains k1..k4.
    pub k: [f64; 4],
}

impl Linearization {
    /// ∂(state')/∂(state) at x = h = x*, d = 0, u = u_b + K (h − x*), y = x1: [`loop_jacobian`]
    /// of the paper's loop, from the parts' right-hand sides.
    pub fn jacobian(&self) -> Jacobian {
        let p = &self.nominal;
        let [g, x2, x3, x4] = self.op.x;
        let nom = Nominals::<f64, PaperLoop> {
            model: IvpNominal { inv_tmax: self.inv_tmax, ..IvpNominal::default() },
            sensor: Empty::new(),
            pump: IdealPumpNominal { u_max: f64::INFINITY },
            controller: ObserverNominal::of(p, self.l, self.k, &self.op),
        };
        let lane = IvpLane { p1: p.p1, p2: p.p2, p3: p.p3, p4: p.p4, p5: p.p5, egp: p.egp, p6: p.p6, meal_gain: 0.0 };
        let z0 = [g, x2, x3, x4, 0.0, 0.0, g, x2, x3, x4];
        let j = loop_jacobian::<PaperLoop>(&nom, &lane, &Empty::new(), &Empty::new(), &Empty::new(), &z0);
        Jacobian::from_fn(|r, c| j[(r, c)])
    }

    /// The eigenvalues of the Jacobian (None if they can't be computed: then nothing is known of
    /// the RK4 limit), scaled by the operating point's state magnitudes ([`modes_of`]; the entries
    /// span twelve orders of magnitude).
    pub fn modes(&self) -> Option<Vec<Mode>> {
        let [g, x2, x3, _] = self.op.x;
        let scale = [g, x2, x3, x3, g, g, g, x2, x3, x3].map(|v| if v.abs() > 0.0 { v.abs() } else { 1.0 });
        let j = self.jacobian();
        modes_of(DMatrix::from_fn(10, 10, |r, c| j[(r, c)]), &scale)
    }

    /// The RK4 stability limit over all modes; None when the modes can't be computed.
    pub fn rk4_limit(&self) -> Option<Rk4Limit> {
        Some(limit_of(&self.modes()?))
    }

    /// A sentence naming the gain that sets the RK4 limit: the one whose removal raises the
    /// limit most.
    pub fn blame(&self) -> String {
        let base = self.rk4_limit().map_or(0.0, |r| r.max_dt_min);
        let mut best: Option<(String, f64, f64)> = None;
        for i in 0..8 {
            let mut lin = *self;
            let (name, value) = if i < 4 {
                lin.l[i] = 0.0;
                (format!("observer_gains[{i}] (l{})", i + 1), self.l[i])
            } else {
                lin.k[i - 4] = 0.0;
                (format!("controller_gains[{}] (k{})", i - 4, i - 3), self.k[i - 4])
            };
            if value == 0.0 {
                continue;
            }
            let Some(limit) = lin.rk4_limit().map(|r| r.max_dt_min) else { continue };
            if limit > base && best.as_ref().is_none_or(|b| limit > b.2) {
                best = Some((name, value, limit));
            }
        }
        match best {
            Some((name, value, limit)) => format!(
                "The gain that causes it is {name} = {value}: with it at 0 the limit would be {}.",
                if limit.is_finite() { format!("{limit:.4} min") } else { "unbounded".into() }
            ),
            None => "No single gain causes it: the plant's own modes set the limit.".into(),
        }
    }
}

/// The RK4 limit of cohort `c`'s loop, whatever its parts: [`loop_jacobian`] at the model's and
/// the controller's operating states, its modes (the matrix scaled by the states' magnitudes, 1
/// where a state is 0 there). `trial::resolve` uses it for a controller other than the paper's
/// (whose [`Linearization`] also names the gain that sets the limit).
pub fn cohort_rk4(trial: &Trial, c: &Cohort) -> Option<Rk4Limit> {
    registry::dispatch(&c.parts, CohortRk4 { trial, c })
}

struct CohortRk4<'a> {
    trial: &'a Trial,
    c: &'a Cohort,
}

impl WithLoop for CohortRk4<'_> {
    type Out = Option<Rk4Limit>;
    fn call<L: Loop>(self, cfg: Configs<'_, L>) -> Option<Rk4Limit> {
        let env = self.trial.env(self.c);
        let d = self.c.parts.draws();
        let params = d.nominal.unwrap_or_else(|| Params::from_array([0.0; 8]));
        let spec = LaneSpec { index: 0, patient: 0, params, x0: d.initial.map(|x| x.nominal()) };
        let ml = L::M::lane(&env, cfg.model, &spec);
        let ms = L::M::operating_state(&env, cfg.model, &ml);
        let ss = L::S::initial(&env, cfg.sensor, &spec, L::M::glucose(&ms));
        let mut z0 = fields::to_vec(&ms);
        z0.extend(fields::to_vec(&L::C::operating_state(&env, cfg.controller)));
        let n = Nominals::<f64, L>::new(&env, cfg);
        let j = loop_jacobian::<L>(
            &n,
            &ml,
            &L::S::lane(&env, cfg.sensor, &spec),
            &ss,
            &L::C::lane(&env, cfg.controller, &spec),
            &z0,
        );
        let scale: Vec<f64> = z0.iter().map(|v| if v.abs() > 0.0 { v.abs() } else { 1.0 }).collect();
        Some(limit_of(&modes_of(j, &scale)?))
    }
}

/// The paper's loop: `ivp`, ideal sensor and pump, `observer_feedback`.
pub type PaperLoop = (Ivp, IdealSensor, IdealPump, ObserverFeedback);

/// Cohort `c`'s nominal values as the paper's loop (None when its controller is another).
pub fn paper_nominals(trial: &Trial, c: &Cohort) -> Option<Nominals<f64, PaperLoop>> {
    let crate::parts::registry::ModelSpec::Ivp(plant) = &c.parts.model else { return None };
    let (none, of) = (crate::parts::NoParams {}, c.parts.observer_feedback()?);
    let cfg = Configs::<PaperLoop> { model: plant, sensor: &none, pump: &none, controller: of };
    Some(Nominals::new(&trial.env(c), cfg))
}

/// The continuous closed loop's Jacobian at `z0` (the model's states, then the controller's),
/// by dual numbers through the parts' one right-hand side each: the model's `rhs` with
/// u = the controller's command, unclamped (the pump's clamp is left out: the linearization is
/// of the loop inside its limits), y = the sensor's measurement of the model's glucose (its
/// state held at `ss`), and the controller's `rhs`.
pub fn loop_jacobian<L: Loop>(
    n: &Nominals<f64, L>,
    model_lane: &<L::M as Part>::Lane<f64>,
    sensor_lane: &<L::S as Part>::Lane<f64>,
    sensor_state: &<L::S as Part>::State<f64>,
    controller_lane: &<L::C as Part>::Lane<f64>,
    z0: &[f64],
) -> DMatrix<f64> {
    let nm = <<L::M as Part>::State<f64> as Fields>::LEN;
    let mn: <L::M as Part>::Nominal<Dual> = dual::constants(&n.model);
    let sn: <L::S as Part>::Nominal<Dual> = dual::constants(&n.sensor);
    let cn: <L::C as Part>::Nominal<Dual> = dual::constants(&n.controller);
    let ml: <L::M as Part>::Lane<Dual> = dual::constants(model_lane);
    let sl: <L::S as Part>::Lane<Dual> = dual::constants(sensor_lane);
    let ss: <L::S as Part>::State<Dual> = dual::constants(sensor_state);
    let cl: <L::C as Part>::Lane<Dual> = dual::constants(controller_lane);
    dual::jacobian(z0, z0.len(), |z| {
        let ms: <L::M as Part>::State<Dual> = dual::slice(z, 0);
        let cs: <L::C as Part>::State<Dual> = dual::slice(z, nm);
        let y = L::S::measure(&sn, &sl, &ss, L::M::glucose(&ms));
        let u = L::C::command(&cn, &cl, &cs, y);
        let mut out = Vec::with_capacity(z.len());
        dual::extend(&mut out, &L::M::rhs(&mn, &ml, &ms, u));
        dual::extend(&mut out, &L::C::rhs(&cn, &cl, &cs, u, y));
        out
    })
}

/// The eigenvalues of `j` (None if the Schur iteration does not converge or gives a non-finite
/// one), the matrix first scaled by the states' magnitudes `scale` (a similarity, so the
/// eigenvalues are unchanged) because its entries span many orders of magnitude.
fn modes_of(mut j: DMatrix<f64>, scale: &[f64]) -> Option<Vec<Mode>> {
    let n = j.nrows();
    for r in 0..n {
        for c in 0..n {
            j[(r, c)] *= scale[c] / scale[r];
        }
    }
    let t = nalgebra::linalg::Schur::try_new(j, 1e-15, 100_000)?.unpack().1;
    let modes = quasi_triangular_eigenvalues(n, |r, c| t[(r, c)]);
    modes.iter().all(|m| m.re.is_finite() && m.im.is_finite()).then_some(modes)
}

/// The RK4 limit over `modes`.
fn limit_of(modes: &[Mode]) -> Rk4Limit {
    let mut out = Rk4Limit::unchecked();
    for &m in modes {
        if m.re >= 0.0 {
            out.non_decaying_modes += usize::from(m.re > 0.0 || m.im != 0.0);
            continue;
        }
        let h = ray_limit(Complex::new(m.re, m.im));
        if h < out.max_dt_min {
            out.max_dt_min = h;
            out.fastest = m;
        }
    }
    out
}

/// The largest h with |R(h λ)| <= 1 on all of (0, h], for Re λ < 0.
fn ray_limit(lambda: Complex<f64>) -> f64 {
    // RK4's region lies within |z| < 3; scan for the first exit, then bisect.
    let h_end = 3.0 / lambda.norm();
    let n = 600;
    let stable = |h: f64| rk4_amplification(lambda * h) <= 1.0 + 1e-12;
    let mut lo = 0.0;
    let mut hi = h_end;
    for i in 1..=n {
        let h = h_end * i as f64 / n as f64;
        if !stable(h) {
            hi = h;
            break;
        }
        lo = h;
    }
    if lo == h_end {
        return f64::INFINITY;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if stable(mid) { lo = mid } else { hi = mid }
    }
    lo
}

/// The eigenvalues of a real Schur form: 1×1 blocks on the diagonal, and 2×2 blocks whose
/// eigenvalues may be real or a complex pair (nalgebra assumes the latter and returns NaN for a
/// real pair it did not split).
fn quasi_triangular_eigenvalues(n: usize, t: impl Fn(usize, usize) -> f64) -> Vec<Mode> {
    let mut out = Vec::with_capacity(n);
    let mut m = 0;
    while m < n {
        if m + 1 == n || t(m + 1, m) == 0.0 {
            out.push(Mode { re: t(m, m), im: 0.0 });
            m += 1;
            continue;
        }
        let (a, b, c, d) = (t(m, m), t(m, m + 1), t(m + 1, m), t(m + 1, m + 1));
        let half_tr = 0.5 * (a + d);
        let half_diff = 0.5 * (a - d);
        let disc = half_diff * half_diff + b * c;
        if disc >= 0.0 {
            let r = disc.sqrt();
            out.push(Mode { re: half_tr + r, im: 0.0 });
            out.push(Mode { re: half_tr - r, im: 0.0 });
        } else {
            let i = (-disc).sqrt();
            out.push(Mode { re: half_tr, im: i });
            out.push(Mode { re: half_tr, im: -i });
        }
        m += 2;
    }
    out
}

/// An f64 that JSON holds as `null` when it is infinite (serde_json writes non-finite numbers
/// as null): the RK4 limit of a loop no mode limits.
pub fn f64_or_infinity<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::INFINITY))
}
