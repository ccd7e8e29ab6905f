//! Certified gain design. The observer: L maximizing the rate of J_o = A(x1) + L e1ᵀ under a
//! constant metric M (the LMI in M and Y = M L), with |Y| ≤ ρ so |L| ≤ ρ (M ≽ I). The controller:
//! K for J_c = A(x1, x2) + B K at a requested rate (the LMI in Q = M⁻¹ and W = K Q), the smallest
//! |W| that achieves it. Candidates for several ρ and rates are simulated on a tuning cohort of
//! their own seed; the winner has the highest time in range with no glucose below 54 mg/dL and
//! under 1 % of samples below 70.

use crate::analysis::contraction::certify::{RATE_TOL, metric_bounds, metric_rate, sym, two_identity};
use crate::analysis::contraction::lmi::{self, affine};
use crate::analysis::contraction::{
    DEFAULT_GLUCOSE_RANGE, M4, STATE_SCALE, a_controller, a_observer, dynamic as dm, scaled, spectral_abscissa,
    unscale_metric, vertices, x2_range,
};
use crate::analysis::stability;
use crate::error::Result;
use crate::parts::controller::observer_feedback::ObserverFeedbackConfig;
use crate::parts::model::ivp::params::Params;
use crate::parts::registry::ControllerSpec;
use crate::run::{self, Backend, Engine, RunOptions};
use crate::sim::Precision;
use crate::trial::Trial;
use nalgebra::{DMatrix, Vector4};

/// Observer gain bounds ρ tried (scaled coordinates).
pub const OBSERVER_GAIN_BOUNDS: [f64; 3] = [0.02, 0.1, 0.5];
/// Controller rates tried, as fractions of the largest rate any gain certifies.
pub const CONTROLLER_RATE_FRACTIONS: [f64; 5] = [0.5, 0.7, 0.85, 0.95, 0.99];
/// The tuning cohort's seed (never a trial's: the next one is taken if a trial uses it).
pub const TUNING_SEED: u64 = 777_001;
/// Safety constraints on the tuning cohort: no glucose below this (mg/dL) …
pub const MIN_GLUCOSE_MG_DL: f64 = 54.0;
/// … and under this share of samples below 70 mg/dL (%, cohort mean).
pub const MAX_TBR70_PCT: f64 = 1.0;

/// [[ρ I4, v], [vᵀ, ρ]] ≻ 0 ⇔ |v| < ρ.
fn norm_bound(v: &[f64], rho: f64) -> DMatrix<f64> {
    let mut m = DMatrix::identity(5, 5) * rho;
    for i in 0..4 {
        m[(i, 4)] = v[i];
        m[(4, i)] = v[i];
    }
    m
}

/// A designed observer: L (model units) and the rate its metric certifies.
#[derive(Clone, Debug)]
pub struct Designed {
    pub gains: [f64; 4],
    pub rate_per_min: f64,
}

/// The observer gain with the best certified rate over `glucose` for the bound `rho`.
pub fn observer(p: &Params, glucose: (f64, f64), rho: f64) -> Option<Designed> {
    let az: Vec<M4> = [glucose.0, glucose.1].iter().map(|&x1| scaled(&a_observer(p, x1))).collect();
    let e1 = Vector4::new(1.0, 0.0, 0.0, 0.0);
    // variables: M (10), Y (4)
    let n = 14;
    let hi = 1.0;
    let lo = -az.iter().map(crate::analysis::contraction::mu2).fold(f64::MIN, f64::max) - RATE_TOL;
    let point = |lambda: f64| {
        let mut lmis = metric_bounds(n);
        for a in &az {
            lmis.push(affine(n, 4, |x| {
                let m = sym(&x[..10]);
                let y = Vector4::new(x[10], x[11], x[12], x[13]);
                let c = y * e1.transpose();
                dm(&(-(a.transpose() * m + m * a + c + c.transpose() + m * (2.0 * lambda))))
            }));
        }
        lmis.push(affine(n, 5, |x| norm_bound(&x[10..14], rho)));
        let mut x0 = two_identity();
        x0.extend([0.0; 4]);
        lmi::feasible(&lmis, &x0)
    };
    let (_, x) = lmi::bisect(lo, hi, RATE_TOL, point)?;
    let m = sym(&x[..10]);
    let lz = m.cholesky()?.solve(&Vector4::new(x[10], x[11], x[12], x[13]));
    // J_z = S J S⁻¹ and e1ᵀ S⁻¹ = scale_1 e1ᵀ: L_z = scale_1 S L
    let gains: [f64; 4] = std::array::from_fn(|i| lz[i] * STATE_SCALE[i] / STATE_SCALE[0]);
    let js: Vec<M4> =
        [glucose.0, glucose.1].iter().map(|&x1| crate::analysis::contraction::j_observer(p, &gains, x1)).collect();
    let rate = metric_rate(&unscale_metric(&m), &js)?;
    Some(Designed { gains, rate_per_min: rate })
}

/// The controller gain with the smallest bound that certifies `rate` over the glucose × x2 box.
pub fn controller(p: &Params, u_max_u_per_h: f64, glucose: (f64, f64), rate: f64) -> Option<Designed> {
    let verts = vertices(glucose, x2_range(p, u_max_u_per_h));
    let az: Vec<M4> = verts.iter().map(|v| scaled(&a_controller(p, v))).collect();
    if az.iter().any(|a| !spectral_abscissa(a).is_finite()) {
        return None;
    }
    let bz = Vector4::new(0.0, 0.0, 0.0, p.p6 / STATE_SCALE[3]);
    // variables: Q (10), W (4), ρ (1)
    let n = 15;
    let mut lmis = metric_bounds(n);
    for a in &az {
        lmis.push(affine(n, 4, |x| {
            let q = sym(&x[..10]);
            let w = Vector4::new(x[10], x[11], x[12], x[13]);
            let bw = bz * w.transpose();
            dm(&(-(a * q + q * a.transpose() + bw + bw.transpose() + q * (2.0 * rate))))
        }));
    }
    lmis.push(affine(n, 5, |x| norm_bound(&x[10..14], x[14])));
    let mut x0 = two_identity();
    x0.extend([0.0; 4]);
    x0.push(1.0);
    let x = lmi::feasible(&lmis, &x0)?;
    // the smallest gain bound at this rate
    let mut c = vec![0.0; n];
    c[14] = 1.0;
    let x = lmi::minimize(&lmis, &c, x, 1e-6, &|_| false);
    let q = sym(&x[..10]);
    let kz = q.cholesky()?.solve(&Vector4::new(x[10], x[11], x[12], x[13]));
    // K_z = K S⁻¹: K = K_z S
    let gains: [f64; 4] = std::array::from_fn(|i| kz[i] / STATE_SCALE[i]);
    let js: Vec<M4> = verts.iter().map(|v| crate::analysis::contraction::j_controller(p, &gains, v, 1.0)).collect();
    let qi = q.try_inverse()?;
    let certified = metric_rate(&unscale_metric(&qi), &js)?;
    Some(Designed { gains, rate_per_min: certified })
}

/// The largest rate (1/min) a controller gain certifies over the box, to `RATE_TOL`.
pub fn controller_max_rate(p: &Params, u_max_u_per_h: f64, glucose: (f64, f64)) -> Option<f64> {
    lmi::bisect(1e-5, 0.2, 1e-5, |r| controller(p, u_max_u_per_h, glucose, r)).map(|(r, _)| r)
}

/// One candidate gain set and how the tuning cohort fared with it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Candidate {
    pub observer_gain_bound: f64,
    pub requested_controller_rate_per_min: f64,
    pub observer_gains: [f64; 4],
    pub controller_gains: [f64; 4],
    pub observer_rate_per_min: f64,
    pub controller_rate_per_min: f64,
    /// RK4's largest stable dt for the loop with these gains (min), and whether the trial's dt is
    /// within it.
    pub rk4_max_dt_min: f64,
    pub rk4_ok: bool,
    pub tir_pct: f64,
    pub min_glucose_mg_dl: f64,
    pub tbr70_pct: f64,
    pub diverged: usize,
    /// Meets the safety constraints.
    pub safe: bool,
}

/// The search for one cohort: every candidate, and the winner's index.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CohortDesign {
    /// The trial the tuning cohort came from.
    pub trial: String,
    pub index: usize,
    pub label: String,
    pub glucose_range_mg_dl: (f64, f64),
    pub controller_max_rate_per_min: f64,
    pub tuning_lanes: usize,
    pub tuning_seed: u64,
    pub candidates: Vec<Candidate>,
    pub winner: Option<usize>,
}

/// How a tuning cohort fared.
struct Tuning {
    tir_pct: f64,
    min_glucose_mg_dl: f64,
    tbr70_pct: f64,
    diverged: usize,
}

/// RK4's largest stable dt for cohort `ci` with gains (l, k), and the tuning cohort's run with
/// them (None when the trial's dt is beyond that limit).
fn simulate(
    trial: &Trial,
    ci: usize,
    l: [f64; 4],
    k: [f64; 4],
    lanes: usize,
    seed: u64,
) -> Result<(f64, Option<Tuning>)> {
    let mut t = trial.clone();
    let mut c = t.cohorts[ci].clone();
    let of = crate::analysis::contraction::gains(trial, &c)?;
    let (certificate, model) = (of.certificate.clone(), of.model);
    c.parts.controller = ControllerSpec::ObserverFeedback(Box::new(ObserverFeedbackConfig {
        observer_gains: l,
        controller_gains: k,
        certificate,
        model,
    }));
    c.lanes = lanes;
    c.index = 0;
    let lin = stability::Linearization {
        nominal: model.nominal,
        op: model.operating_point,
        inv_tmax: 1.0 / t.meal_model.tmax_min,
        l,
        k,
    };
    // modes that can't be computed: no dt is known to be stable
    let Some(rk4) = lin.rk4_limit() else { return Ok((0.0, None)) };
    c.rk4 = rk4;
    let max_dt = c.rk4.max_dt_min;
    t.cohorts = vec![c];
    t.seed = seed;
    t.reference = None;
    if t.dt_min > max_dt {
        return Ok((max_dt, None));
    }
    let mut opts = RunOptions::new(Backend::Cpu, Precision::F64);
    opts.recording.bands = false;
    let r = run::run_on(&t, &Engine::Cpu, &opts)?;
    let st = &r.cohorts[0].stats;
    let get = |m: &str, f: fn(&crate::metrics::stats::Summary) -> f64| st.metric(m).map_or(f64::NAN, f);
    Ok((
        max_dt,
        Some(Tuning {
            tir_pct: get("tir_pct", |s| s.mean),
            min_glucose_mg_dl: get("min_mg_dl", |s| s.min),
            tbr70_pct: get("tbr70_pct", |s| s.mean),
            diverged: st.diverged,
        }),
    ))
}

/// Designs every cohort of `trial`: candidates from the LMIs, each simulated on a tuning cohort
/// of `tuning_lanes` lanes and seed `TUNING_SEED` (or the next one, if the trial uses it).
/// `min_controller_rate` (1/min), when given, is the lowest controller rate a candidate may have:
/// the candidates are that rate and the fractions of the largest rate above it.
pub fn trial(
    trial: &Trial,
    glucose: Option<(f64, f64)>,
    tuning_lanes: usize,
    min_controller_rate: Option<f64>,
) -> Result<Vec<CohortDesign>> {
    let g = range(glucose);
    let seed = if trial.seed == TUNING_SEED { TUNING_SEED + 1 } else { TUNING_SEED };
    let mut out = Vec::new();
    for (ci, c) in trial.cohorts.iter().enumerate() {
        let p = &crate::analysis::contraction::gains(trial, c)?.model.nominal;
        let observers: Vec<(f64, Designed)> =
            OBSERVER_GAIN_BOUNDS.iter().filter_map(|&rho| observer(p, g, rho).map(|d| (rho, d))).collect();
        let max_rate = controller_max_rate(p, c.u_max_u_per_h, g).unwrap_or(0.0);
        let mut rates: Vec<f64> = CONTROLLER_RATE_FRACTIONS.iter().map(|f| f * max_rate).collect();
        if let Some(min) = min_controller_rate {
            rates.retain(|r| *r >= min);
            if min <= max_rate {
                rates.insert(0, min);
            }
        }
        let controllers: Vec<(f64, Designed)> =
            rates.iter().filter_map(|&r| controller(p, c.u_max_u_per_h, g, r).map(|d| (r, d))).collect();
        let mut candidates = Vec::new();
        for (rho, o) in &observers {
            for (rate, k) in &controllers {
                let (max_dt, run) = simulate(trial, ci, o.gains, k.gains, tuning_lanes, seed)?;
                let rk4_ok = run.is_some();
                let r = run.unwrap_or(Tuning {
                    tir_pct: f64::NAN,
                    min_glucose_mg_dl: f64::NAN,
                    tbr70_pct: f64::NAN,
                    diverged: 0,
                });
                let safe = rk4_ok
                    && r.diverged == 0
                    && r.min_glucose_mg_dl >= MIN_GLUCOSE_MG_DL
                    && r.tbr70_pct < MAX_TBR70_PCT;
                candidates.push(Candidate {
                    observer_gain_bound: *rho,
                    requested_controller_rate_per_min: *rate,
                    observer_gains: o.gains,
                    controller_gains: k.gains,
                    observer_rate_per_min: o.rate_per_min,
                    controller_rate_per_min: k.rate_per_min,
                    rk4_max_dt_min: max_dt,
                    rk4_ok,
                    tir_pct: r.tir_pct,
                    min_glucose_mg_dl: r.min_glucose_mg_dl,
                    tbr70_pct: r.tbr70_pct,
                    diverged: r.diverged,
                    safe,
                });
            }
        }
        let winner = candidates
            .iter()
            .enumerate()
            .filter(|(_, c)| c.safe)
            .max_by(|a, b| a.1.tir_pct.total_cmp(&b.1.tir_pct))
            .map(|(i, _)| i);
        out.push(CohortDesign {
            trial: trial.name.clone(),
            index: c.index,
            label: c.label.clone(),
            glucose_range_mg_dl: g,
            controller_max_rate_per_min: max_rate,
            tuning_lanes,
            tuning_seed: seed,
            candidates,
            winner,
        });
    }
    Ok(out)
}

/// New gains for one cohort and the certificate recorded with them.
#[derive(Clone, Debug)]
pub struct NewGains {
    pub observer_gains: [f64; 4],
    pub controller_gains: [f64; 4],
    pub glucose_range_mg_dl: (f64, f64),
    pub observer_rate_per_min: f64,
    pub controller_rate_per_min: f64,
    /// Who found them (`designed_by`).
    pub by: String,
}

/// `text` (a trial file) with each designed cohort's gains replaced and its certificate recorded
/// (`certificate = { … }` in its `[[cohorts]]` table); cohorts without a winner are left as they
/// are. Comments and layout are kept.
pub fn rewrite(text: &str, designs: &[CohortDesign]) -> String {
    let gains: Vec<Option<NewGains>> = designs
        .iter()
        .map(|d| {
            d.winner.map(|w| {
                let c = &d.candidates[w];
                NewGains {
                    observer_gains: c.observer_gains,
                    controller_gains: c.controller_gains,
                    glucose_range_mg_dl: d.glucose_range_mg_dl,
                    observer_rate_per_min: c.observer_rate_per_min,
                    controller_rate_per_min: c.controller_rate_per_min,
                    by: format!(
                        "aptrial design on {} (tuning seed {}, {} lanes)",
                        d.trial, d.tuning_seed, d.tuning_lanes
                    ),
                }
            })
        })
        .collect();
    rewrite_gains(text, &gains)
}

/// `text` (a trial file) with cohort i's gains replaced by `gains[i]` and their certificate
/// recorded (`certificate = { … }` in its `[[cohorts]]` table); cohorts with None are left as
/// they are. Comments and layout are kept.
pub fn rewrite_gains(text: &str, gains: &[Option<NewGains>]) -> String {
    let fmt = |v: &[f64; 4]| format!("[{}]", v.iter().map(|x| format!("{x:e}")).collect::<Vec<_>>().join(", "));
    let mut out = String::with_capacity(text.len() + 512);
    // the last [[cohorts]] table's index, and whether the line is in its gains' table (the
    // cohort's own, or its [cohorts.controller])
    let (mut cohort, mut in_gains): (Option<usize>, bool) = (None, false);
    let mut pending: Option<String> = None;
    let flush = |out: &mut String, pending: &mut Option<String>| {
        if let Some(line) = pending.take() {
            out.push_str(&line);
        }
    };
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with('[') {
            flush(&mut out, &mut pending);
            let header = t.split('#').next().unwrap_or(t).trim();
            if header == "[[cohorts]]" {
                cohort = Some(cohort.map_or(0, |c| c + 1));
            } else if !header.starts_with("[cohorts.") {
                cohort = None;
            }
            in_gains = header == "[[cohorts]]" || header == "[cohorts.controller]";
        }
        if let Some(c) = cohort.filter(|_| in_gains).and_then(|ci| gains.get(ci)).and_then(Option::as_ref) {
            if t.starts_with("observer_gains") {
                out.push_str(&format!("observer_gains = {}\n", fmt(&c.observer_gains)));
                continue;
            }
            if t.starts_with("controller_gains") {
                out.push_str(&format!("controller_gains = {}\n", fmt(&c.controller_gains)));
                pending = Some(format!(
                    "certificate = {{ glucose_range_mg_dl = [{:?}, {:?}], observer_rate_per_min = {:e}, controller_rate_per_min = {:e}, designed_by = {:?} }}\n",
                    c.glucose_range_mg_dl.0,
                    c.glucose_range_mg_dl.1,
                    c.observer_rate_per_min,
                    c.controller_rate_per_min,
                    c.by
                ));
                continue;
            }
            if t.starts_with("certificate") {
                continue;
            }
        }
        out.push_str(line);
        out.push('\n');
    }
    flush(&mut out, &mut pending);
    out
}

/// `DEFAULT_GLUCOSE_RANGE`, or the range given.
pub fn range(glucose: Option<(f64, f64)>) -> (f64, f64) {
    glucose.unwrap_or(DEFAULT_GLUCOSE_RANGE)
}
