//! Certificates for one cohort's gains over a glucose range: the standard measures at the
//! vertices, the best diagonally weighted 1- and ∞-measures (a linear program per rate, bisected),
//! the best constant metric (a semidefinite program per rate, bisected), and the cascade's rate.
//! Every rate reported is recomputed from the weights or metric found, not taken from the solver.

use super::lmi::{self, Lmi, affine};
use super::{
    DEFAULT_GLUCOSE_RANGE, Inequality, M4, STATE_SCALE, Vertex, a_controller, dynamic as dm, j_controller, j_observer,
    mu_inf, mu1, mu2, paper_inequalities, scaled, spectral_abscissa, unscale_metric, vertices, weighted, x2_range,
};
use crate::error::TrialError;
use crate::parts::controller::observer_feedback::ObserverFeedbackConfig;
use crate::trial::{Cohort, Trial};
use nalgebra::{DMatrix, SymmetricEigen};
use serde::Serialize;

/// Bound on the metric's condition (in the scaled coordinates), so the problems are bounded.
pub const METRIC_CONDITION_MAX: f64 = 1.0e4;
/// Bisection tolerance on rates, 1/min.
pub const RATE_TOL: f64 = 1.0e-6;

/// The standard measures, each maximized over the vertices (1/min; negative = contracting).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Measures {
    pub mu1: f64,
    pub mu2: f64,
    pub mu_inf: f64,
}

/// A diagonal weighting D: μ(D J D⁻¹) ≤ −rate at every vertex.
#[derive(Clone, Debug, Serialize)]
pub struct Diagonal {
    pub rate_per_min: f64,
    /// D's diagonal in the model's units (largest 1).
    pub weights: [f64; 4],
}

/// A constant metric M: Jᵀ M + M J ≼ −2 rate M at every vertex.
#[derive(Clone, Debug, Serialize)]
pub struct Metric {
    pub rate_per_min: f64,
    /// M in the model's units (δxᵀ M δx), scaled so its largest eigenvalue is 1.
    pub metric: [[f64; 4]; 4],
}

/// Everything certified for one differential dynamics over the vertices.
#[derive(Clone, Debug, Serialize)]
pub struct Analysis {
    pub measures: Measures,
    pub diagonal_1: Option<Diagonal>,
    pub diagonal_inf: Option<Diagonal>,
    pub metric: Option<Metric>,
    /// The best of the three certified rates (negative: not contracting in any of them).
    pub rate_per_min: f64,
}

/// One cohort's certificate.
#[derive(Clone, Debug, Serialize)]
pub struct CohortCertificate {
    pub index: usize,
    pub label: String,
    pub glucose_range_mg_dl: (f64, f64),
    pub x2_range_per_min: (f64, f64),
    pub x2_range_note: String,
    pub vertices: Vec<Vertex>,
    pub observer_gains: [f64; 4],
    pub controller_gains: [f64; 4],
    /// Theorems 1 and 2 as printed.
    pub paper: Vec<Inequality>,
    /// J_o over the glucose range.
    pub observer: Analysis,
    /// J_c over the glucose × x2 box, the control law inside its clamp (slope 1).
    pub controller: Analysis,
    /// J_c's best constant metric when the clamp's slope 0 (pump at 0 or at its maximum) is
    /// included: then only the plant's own decay remains.
    pub controller_with_clamp: Option<Metric>,
    pub cascade_rate_per_min: f64,
    pub cascade_time_constant_min: Option<f64>,
    pub summary: String,
}

/// The certificate of every cohort of a trial.
#[derive(Clone, Debug, Serialize)]
pub struct TrialCertificate {
    pub trial: String,
    pub cohorts: Vec<CohortCertificate>,
}

/// Max over the matrices of a measure.
fn worst(js: &[M4], f: fn(&M4) -> f64) -> f64 {
    js.iter().map(f).fold(f64::MIN, f64::max)
}

/// The Metzler part: the diagonal kept, off-diagonal entries in absolute value.
fn metzler(a: &M4) -> M4 {
    M4::from_fn(|i, j| if i == j { a[(i, j)] } else { a[(i, j)].abs() })
}

/// The best diagonal weighting for the ∞-measure (`rows`) or the 1-measure, in the scaled
/// coordinates: w > 0 with Metzler(J) w ≤ −λ w (rows; D = 1/w) or Metzler(J)ᵀ d ≤ −λ d.
fn diagonal(js_scaled: &[M4], rows: bool) -> Option<Diagonal> {
    let ms: Vec<M4> = js_scaled.iter().map(|j| if rows { metzler(j) } else { metzler(j).transpose() }).collect();
    let lo = -worst(js_scaled, if rows { mu_inf } else { mu1 });
    let hi = js_scaled.iter().map(|j| (0..4).map(|i| -j[(i, i)]).fold(f64::MAX, f64::min)).fold(f64::MAX, f64::min);
    let point = |lambda: f64| -> Option<Vec<f64>> {
        let mut lmis: Vec<Lmi> = Vec::new();
        for m in &ms {
            for i in 0..4 {
                lmis.push(affine(4, 1, |w| {
                    DMatrix::from_element(1, 1, -((0..4).map(|j| m[(i, j)] * w[j]).sum::<f64>() + lambda * w[i]))
                }));
            }
        }
        for i in 0..4 {
            lmis.push(affine(4, 1, |w| DMatrix::from_element(1, 1, w[i] - 1.0)));
            lmis.push(affine(4, 1, |w| DMatrix::from_element(1, 1, METRIC_CONDITION_MAX - w[i])));
        }
        lmi::feasible(&lmis, &[2.0; 4])
    };
    let (_, w) = lmi::bisect(lo - RATE_TOL, hi, RATE_TOL, point)?;
    // back to the model's units: D_x = D_z S
    let dz: [f64; 4] = std::array::from_fn(|i| if rows { 1.0 / w[i] } else { w[i] });
    let dx: [f64; 4] = std::array::from_fn(|i| dz[i] / STATE_SCALE[i]);
    let top = dx.iter().fold(0.0f64, |m, v| m.max(*v));
    let weights = dx.map(|v| v / top);
    Some(Diagonal { rate_per_min: 0.0, weights })
}

/// The rate a metric certifies for matrices (same coordinates): min over them of
/// −λmax(R⁻¹ (JᵀM + MJ) R⁻ᵀ)/2 with M = R Rᵀ.
pub fn metric_rate(m: &M4, js: &[M4]) -> Option<f64> {
    let r = m.cholesky()?.l();
    let ri = r.try_inverse()?;
    Some(
        js.iter()
            .map(|j| {
                let s = ri * (j.transpose() * m + m * j) * ri.transpose();
                -0.5 * SymmetricEigen::new((s + s.transpose()) * 0.5).eigenvalues.max()
            })
            .fold(f64::MAX, f64::min),
    )
}

/// Symmetric 4×4 from its 10 upper-triangle entries.
pub fn sym(x: &[f64]) -> M4 {
    let mut m = M4::zeros();
    let mut k = 0;
    for i in 0..4 {
        for j in i..4 {
            m[(i, j)] = x[k];
            m[(j, i)] = x[k];
            k += 1;
        }
    }
    m
}

/// The 10 upper-triangle entries of 2·I.
pub fn two_identity() -> Vec<f64> {
    let mut x = vec![0.0; 10];
    let mut k = 0;
    for i in 0..4 {
        for j in i..4 {
            if i == j {
                x[k] = 2.0;
            }
            k += 1;
        }
    }
    x
}

/// The constraints I ≺ M ≺ κ I on the first 10 variables of `n`.
pub fn metric_bounds(n: usize) -> Vec<Lmi> {
    vec![
        affine(n, 4, |x| dm(&(sym(&x[..10]) - M4::identity()))),
        affine(n, 4, |x| dm(&(M4::identity() * METRIC_CONDITION_MAX - sym(&x[..10])))),
    ]
}

/// A constant metric (its 10 upper-triangle entries, scaled coordinates) with
/// Jᵀ M + M J ≺ −2 λ M for every matrix, I ≺ M ≺ κ I, if the solver finds one.
fn metric_at(js_scaled: &[M4], lambda: f64) -> Option<Vec<f64>> {
    let mut lmis = metric_bounds(10);
    for j in js_scaled {
        lmis.push(affine(10, 4, |x| {
            let m = sym(x);
            dm(&(-(j.transpose() * m + m * j + m * (2.0 * lambda))))
        }));
    }
    lmi::feasible(&lmis, &two_identity())
}

/// The best constant metric for matrices in the scaled coordinates.
fn metric(js_scaled: &[M4]) -> Option<Metric> {
    let lo = -worst(js_scaled, mu2);
    let hi = js_scaled.iter().map(|j| -spectral_abscissa(j)).fold(f64::MAX, f64::min);
    let (_, x) = lmi::bisect(lo - RATE_TOL, hi, RATE_TOL, |lambda| metric_at(js_scaled, lambda))?;
    Some(to_model_units(&sym(&x)))
}

/// Whether a recorded certificate holds for the gains that run: one semidefinite feasibility
/// problem per part at the recorded rate, the rate recomputed from the metric found.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct CertificateCheck {
    /// A constant metric certifies the recorded observer rate for the cohort's observer gains.
    pub observer_holds: bool,
    /// ... and the recorded controller rate (pump inside its limits) for its controller gains.
    pub controller_holds: bool,
    /// The rates the metrics found certify, 1/min (None where none was found).
    pub observer_rate_per_min: Option<f64>,
    pub controller_rate_per_min: Option<f64>,
    /// "holds for these gains", or "does not hold for these gains: …".
    pub status: String,
}

impl CertificateCheck {
    pub fn holds(&self) -> bool {
        self.observer_holds && self.controller_holds
    }
}

/// Slack of the check: a recorded rate holds when a metric certifies at least this fraction of
/// it (less the bisection tolerance), since `design` records its rates to its own tolerance.
const CHECK_SLACK: f64 = 1e-3;

/// Checks cohort `c`'s recorded certificate (None when it has none) for the gains in the trial.
pub fn check(c: &Cohort) -> Option<CertificateCheck> {
    let of = c.parts.observer_feedback()?;
    let cert = of.certificate.as_ref()?;
    let g = (cert.glucose_range_mg_dl[0], cert.glucose_range_mg_dl[1]);
    let p = &of.model.nominal;
    let jo: Vec<M4> = [g.0, g.1].iter().map(|&x1| j_observer(p, &of.observer_gains, x1)).collect();
    let verts = vertices(g, x2_range(p, c.u_max_u_per_h));
    let jc: Vec<M4> = verts.iter().map(|v| j_controller(p, &of.controller_gains, v, 1.0)).collect();
    let certified = |js: &[M4], rate: f64| -> Option<f64> {
        let want = rate - CHECK_SLACK * rate.abs() - RATE_TOL;
        let zs: Vec<M4> = js.iter().map(scaled).collect();
        let m = to_model_units(&sym(&metric_at(&zs, want)?));
        metric_rate(&M4::from_fn(|i, j| m.metric[i][j]), js)
    };
    let o = certified(&jo, cert.observer_rate_per_min);
    let k = certified(&jc, cert.controller_rate_per_min);
    let ok = |r: Option<f64>, want: f64| r.is_some_and(|r| r >= want - CHECK_SLACK * want.abs() - 2.0 * RATE_TOL);
    let (observer_holds, controller_holds) = (ok(o, cert.observer_rate_per_min), ok(k, cert.controller_rate_per_min));
    let failed: Vec<&str> = [(observer_holds, "the observer rate"), (controller_holds, "the controller rate")]
        .into_iter()
        .filter_map(|(holds, what)| (!holds).then_some(what))
        .collect();
    let status = if failed.is_empty() {
        "holds for these gains".to_string()
    } else {
        format!(
            "does not hold for these gains: no constant metric certifies {} recorded over {}–{} mg/dL (the gains were changed after it was recorded; run aptrial certify or design again)",
            failed.join(" or "),
            g.0,
            g.1
        )
    };
    Some(CertificateCheck {
        observer_holds,
        controller_holds,
        observer_rate_per_min: o,
        controller_rate_per_min: k,
        status,
    })
}

/// A metric found in the scaled coordinates, in the model's units (M_x = S M_z S), normalized.
fn to_model_units(mz: &M4) -> Metric {
    let mx = unscale_metric(mz);
    let top = SymmetricEigen::new(mx).eigenvalues.max().max(f64::MIN_POSITIVE);
    let m = mx / top;
    Metric { rate_per_min: 0.0, metric: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])) }
}

/// Everything for the matrices `js` (model units).
pub fn analyse(js: &[M4]) -> Analysis {
    let zs: Vec<M4> = js.iter().map(scaled).collect();
    let measures = Measures { mu1: worst(js, mu1), mu2: worst(js, mu2), mu_inf: worst(js, mu_inf) };
    let mut d1 = diagonal(&zs, false);
    let mut dinf = diagonal(&zs, true);
    // the rates, recomputed in the model's units from the weights found
    for (d, f) in [(&mut d1, mu1 as fn(&M4) -> f64), (&mut dinf, mu_inf)] {
        if let Some(d) = d.as_mut() {
            d.rate_per_min = -js.iter().map(|j| f(&weighted(j, &d.weights))).fold(f64::MIN, f64::max);
        }
    }
    let mut m = metric(&zs);
    if let Some(m) = m.as_mut() {
        let mat = M4::from_fn(|i, j| m.metric[i][j]);
        m.rate_per_min = metric_rate(&mat, js).unwrap_or(f64::NEG_INFINITY);
    }
    let rate = [
        d1.as_ref().map(|d| d.rate_per_min),
        dinf.as_ref().map(|d| d.rate_per_min),
        m.as_ref().map(|m| m.rate_per_min),
    ]
    .into_iter()
    .flatten()
    .fold(-measures.mu1.min(measures.mu2).min(measures.mu_inf), f64::max);
    Analysis { measures, diagonal_1: d1, diagonal_inf: dinf, metric: m, rate_per_min: rate }
}

/// The certificate of cohort `c` with gains `of` over `glucose` (mg/dL).
pub fn cohort(c: &Cohort, of: &ObserverFeedbackConfig, glucose: (f64, f64)) -> CohortCertificate {
    let p = &of.model.nominal;
    let x2 = x2_range(p, c.u_max_u_per_h);
    let verts = vertices(glucose, x2);
    let l = of.observer_gains;
    let k = of.controller_gains;
    let jo: Vec<M4> = [glucose.0, glucose.1].iter().map(|&x1| j_observer(p, &l, x1)).collect();
    let jc: Vec<M4> = verts.iter().map(|v| j_controller(p, &k, v, 1.0)).collect();
    let mut clamp: Vec<M4> = jc.clone();
    clamp.extend(verts.iter().map(|v| a_controller(p, v)));
    let observer = analyse(&jo);
    let controller = analyse(&jc);
    let controller_with_clamp = metric(&clamp.iter().map(scaled).collect::<Vec<_>>()).map(|mut m| {
        m.rate_per_min = metric_rate(&M4::from_fn(|i, j| m.metric[i][j]), &clamp).unwrap_or(f64::NEG_INFINITY);
        m
    });
    let cascade = observer.rate_per_min.min(controller.rate_per_min);
    let tc = (cascade > 0.0).then(|| 1.0 / cascade);
    let (lo, hi) = glucose;
    let words = |r: f64, what: &str| {
        if r > 0.0 {
            format!("{what} shrinks at least e-fold every {:.0} min", 1.0 / r)
        } else {
            format!("{what} is not certified to shrink (best rate {r:.3e}/min)")
        }
    };
    let summary = format!(
        "{}: {}, {}, over {lo}–{hi} mg/dL; the cascade {}.",
        c.label,
        words(observer.rate_per_min, "estimation error"),
        words(controller.rate_per_min, "regulation error (pump inside its limits)"),
        match tc {
            Some(t) => format!("contracts at least e-fold every {t:.0} min"),
            None => "is not certified".to_string(),
        }
    );
    CohortCertificate {
        index: c.index,
        label: c.label.clone(),
        glucose_range_mg_dl: glucose,
        x2_range_per_min: x2,
        x2_range_note: "x2 from 0 to the steady effect of the pump's maximum, p3 p6 u_max / (p2 p5): with u in [0, u_max] the insulin chain x4 -> x3 -> x2 stays in [0, its value at u_max]".into(),
        vertices: verts.clone(),
        observer_gains: l,
        controller_gains: k,
        paper: paper_inequalities(p, &l, &k, &verts),
        observer,
        controller,
        controller_with_clamp,
        cascade_rate_per_min: cascade,
        cascade_time_constant_min: tc,
        summary,
    }
}

/// Every cohort of `trial` over `glucose` [default 40–400 mg/dL].
/// (A cohort with another controller than `observer_feedback` is an error naming it.)
pub fn trial(trial: &Trial, glucose: Option<(f64, f64)>) -> Result<TrialCertificate, TrialError> {
    let g = glucose.unwrap_or(DEFAULT_GLUCOSE_RANGE);
    let cohorts = trial.cohorts.iter().map(|c| Ok(cohort(c, super::gains(trial, c)?, g))).collect::<Result<_, _>>()?;
    Ok(TrialCertificate { trial: trial.name.clone(), cohorts })
}

/// The certificate as text for the terminal.
pub fn text(t: &TrialCertificate) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let rate = |r: Option<f64>| r.map_or_else(|| "-".to_string(), |r| format!("{r:+.4e}"));
    for c in &t.cohorts {
        let _ = writeln!(
            s,
            "{} (cohort {}): glucose {}–{} mg/dL, x2 {:.3e}–{:.3e} /min",
            c.label,
            c.index,
            c.glucose_range_mg_dl.0,
            c.glucose_range_mg_dl.1,
            c.x2_range_per_min.0,
            c.x2_range_per_min.1
        );
        let _ = writeln!(s, "  the paper's inequalities as printed:");
        for q in &c.paper {
            let at = match (q.x1_mg_dl, q.x2_per_min) {
                (Some(x1), _) => format!(" at x1 = {x1}"),
                (_, Some(x2)) => format!(" at x2 = {x2:.3e}"),
                _ => String::new(),
            };
            let _ = writeln!(
                s,
                "    Theorem {}: {:<34}{:<20} {:>12.4e}  {}",
                q.theorem,
                q.printed,
                at,
                q.value,
                if q.holds { "holds" } else { "FAILS" }
            );
        }
        for (name, a) in [("observer J_o", &c.observer), ("controller J_c", &c.controller)] {
            let m = &a.measures;
            let _ = writeln!(
                s,
                "  {name}: max over vertices mu1 {:+.4e}, mu2 {:+.4e}, mu_inf {:+.4e}; certified rates (1/min): diagonal-1 {}, diagonal-inf {}, metric {}",
                m.mu1,
                m.mu2,
                m.mu_inf,
                rate(a.diagonal_1.as_ref().map(|d| d.rate_per_min)),
                rate(a.diagonal_inf.as_ref().map(|d| d.rate_per_min)),
                rate(a.metric.as_ref().map(|d| d.rate_per_min)),
            );
        }
        let _ = writeln!(
            s,
            "  controller with the pump clamp: metric rate {}",
            rate(c.controller_with_clamp.as_ref().map(|m| m.rate_per_min))
        );
        let _ = writeln!(s, "  {}\n", c.summary);
    }
    s
}

/// J_c of the controller gains `k` at the vertices of the glucose × x2 box (model units).
pub fn controller_jacobians(
    p: &crate::parts::model::ivp::params::Params,
    u_max_u_per_h: f64,
    glucose: (f64, f64),
    k: &[f64; 4],
) -> Vec<M4> {
    vertices(glucose, x2_range(p, u_max_u_per_h)).iter().map(|v| j_controller(p, k, v, 1.0)).collect()
}

/// The best constant metric for matrices `js` (model units; the semidefinite program bisected, as
/// `aptrial certify` does) and the rate it certifies, recomputed from it.
pub fn best_metric(js: &[M4]) -> Option<(M4, f64)> {
    let m = metric(&js.iter().map(scaled).collect::<Vec<_>>())?;
    let mat = M4::from_fn(|i, j| m.metric[i][j]);
    Some((mat, metric_rate(&mat, js)?))
}

/// [`best_metric`] for the controller gains `k` over the box.
pub fn controller_metric(
    p: &crate::parts::model::ivp::params::Params,
    u_max_u_per_h: f64,
    glucose: (f64, f64),
    k: &[f64; 4],
) -> Option<(M4, f64)> {
    best_metric(&controller_jacobians(p, u_max_u_per_h, glucose, k))
}

/// The best rate any of `metrics` (model units) certifies for the controller gains `k` over the
/// box, with that metric's index: a certificate for k when positive (each check is one
/// eigenvalue problem per vertex, no semidefinite program).
pub fn controller_rate_under(
    p: &crate::parts::model::ivp::params::Params,
    u_max_u_per_h: f64,
    glucose: (f64, f64),
    k: &[f64; 4],
    metrics: &[M4],
) -> Option<(f64, usize)> {
    let js = controller_jacobians(p, u_max_u_per_h, glucose, k);
    metrics
        .iter()
        .enumerate()
        .filter_map(|(i, m)| metric_rate(m, &js).map(|r| (r, i)))
        .max_by(|a, b| a.0.total_cmp(&b.0))
}
