//! Contraction analysis of the paper's observer and controller (Theorems 1 and 2, docs/MODEL.md): the
//! differential dynamics J_o and J_c, the vertices of the state box that certify all of it, the
//! matrix measures, and the paper's literal inequalities. `lmi` is the small semidefinite solver,
//! `certify` the certificates, `design` the certified gain design.

pub mod certify;
pub mod lmi;

use crate::error::TrialError;
use crate::parts::controller::observer_feedback::{
    ObserverFeedback, ObserverFeedbackConfig, ObserverNominal, ObserverState,
};
use crate::parts::model::ivp::params::Params;
use crate::parts::model::ivp::{Ivp, IvpLane, IvpNominal, IvpState};
use crate::parts::units::UU_PER_MIN_PER_U_PER_H;
use crate::parts::{Controller, Empty, Model, Part, fields};
use crate::sim::dual::{self, Dual};
use crate::sim::real::Real;
use crate::trial::{Cohort, Trial};
use nalgebra::{Matrix4, SymmetricEigen};
use serde::Serialize;

pub type M4 = Matrix4<f64>;

/// Scales that make the states O(1) for the solvers: z = S x with S = diag(1/scale)
/// (glucose 100 mg/dL, x2 0.01 /min, x3 and x4 10 µU/mL). Rates do not depend on them.
pub const STATE_SCALE: [f64; 4] = [100.0, 0.01, 10.0, 10.0];

/// The default glucose range of a certificate, mg/dL.
pub const DEFAULT_GLUCOSE_RANGE: (f64, f64) = (40.0, 400.0);

/// Cohort `c`'s observer and controller gains: the analysis here is of the paper's controller
/// (`observer_feedback`), so another controller is an error naming the cohort's.
pub fn gains<'a>(trial: &Trial, c: &'a Cohort) -> Result<&'a ObserverFeedbackConfig, TrialError> {
    c.parts.observer_feedback().ok_or_else(|| TrialError::Invalid {
        path: trial.source.clone().into(),
        field: format!("cohorts[{}].controller", c.index),
        message: format!(
            "expected kind \"{}\": contraction certificates and gain design are of the paper's controller, found \"{}\"",
            ObserverFeedback::KIND,
            c.parts.controller.kind()
        ),
    })
}

/// A corner of the region the differential dynamics is evaluated over.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Vertex {
    pub x1_mg_dl: f64,
    pub x2_per_min: f64,
}

/// The range of x2 the pump allows: with u in [0, u_max] the insulin chain is a positive linear
/// system, so from non-negative states x4 stays in [0, p6 u_max / p5], x3 in [0, x4_max] and x2
/// in [0, p3 x3_max / p2].
pub fn x2_range(p: &Params, u_max_u_per_h: f64) -> (f64, f64) {
    let x4 = p.p6 * u_max_u_per_h * UU_PER_MIN_PER_U_PER_H / p.p5;
    (0.0, p.p3 * x4 / p.p2)
}

/// The observer's nominal values with gains `l` and `k` (the operating point and basal rate do
/// not enter J_o or J_c).
fn observer_nominal(p: &Params, l: &[f64; 4], k: &[f64; 4]) -> ObserverNominal<f64> {
    ObserverNominal::of(p, *l, *k, &crate::parts::model::ivp::params::OperatingPoint { x: [0.0; 4], u_b: 0.0 })
}

/// The observer's differential dynamics ∂ĥ'/∂ĥ at measured glucose x1 (docs/MODEL.md J_o): the
/// Jacobian of `ObserverFeedback::rhs` by dual numbers (it does not depend on ĥ or u).
pub fn j_observer(p: &Params, l: &[f64; 4], x1: f64) -> M4 {
    let n: ObserverNominal<Dual> = dual::constants(&observer_nominal(p, l, &[0.0; 4]));
    let j = dual::jacobian(&[x1, 0.0, 0.0, 0.0], 4, |z| {
        let h: ObserverState<Dual> = dual::slice(z, 0);
        fields::to_vec(&ObserverFeedback::rhs(&n, &Empty::new(), &h, Dual::ZERO, Dual::constant(x1)))
    });
    M4::from_fn(|i, k| j[(i, k)])
}

/// The observer's J_o without the gains (J_o = A + L e1ᵀ).
pub fn a_observer(p: &Params, x1: f64) -> M4 {
    j_observer(p, &[0.0; 4], x1)
}

/// The closed loop's differential dynamics at (x1, x2) with the control law's slope `sigma`
/// (1 where u = u_b + K(x − x*) is inside [0, u_max], 0 where the pump is clamped): docs/MODEL.md J_c,
/// with x1d = x1 − EGP/p1 and x2d = x2. The Jacobian of the model's `rhs` (x1..x4, the gut
/// empty) under the state feedback `ObserverFeedback::command` of the true state, its slope
/// scaled by `sigma`, by dual numbers.
pub fn j_controller(p: &Params, k: &[f64; 4], v: &Vertex, sigma: f64) -> M4 {
    let n: ObserverNominal<Dual> = dual::constants(&observer_nominal(p, &[0.0; 4], k));
    let lane: IvpLane<Dual> = dual::constants(&IvpLane::of(p, 0.0));
    let gut: IvpNominal<Dual> = dual::constants(&IvpNominal::default());
    let j = dual::jacobian(&[v.x1_mg_dl, v.x2_per_min, 0.0, 0.0], 4, |z| {
        let x = IvpState { x1: z[0], x2: z[1], x3: z[2], x4: z[3], d1: Dual::ZERO, d2: Dual::ZERO };
        let c = ObserverFeedback::command(
            &n,
            &Empty::new(),
            &ObserverState { h1: z[0], h2: z[1], h3: z[2], h4: z[3] },
            z[0],
        );
        let u = Dual { v: c.v, d: sigma * c.d };
        fields::to_vec(&Ivp::rhs(&gut, &lane, &x, u))
    });
    M4::from_fn(|i, k| j[(i, k)])
}

/// J_c without the feedback (J_c = A + B K with B = p6 e4).
pub fn a_controller(p: &Params, v: &Vertex) -> M4 {
    j_controller(p, &[0.0; 4], v, 0.0)
}

/// The vertices of the glucose × x2 box. J_o is affine in x1 and J_c in (x1, x2) (and the clamp
/// slope), and every matrix measure is convex, so a bound at the vertices holds on the box.
pub fn vertices(glucose: (f64, f64), x2: (f64, f64)) -> Vec<Vertex> {
    let mut v = Vec::with_capacity(4);
    for x1 in [glucose.0, glucose.1] {
        for x2 in [x2.0, x2.1] {
            v.push(Vertex { x1_mg_dl: x1, x2_per_min: x2 });
        }
    }
    v
}

/// μ1: the largest column sum a_jj + Σ_{i≠j} |a_ij|.
pub fn mu1(a: &M4) -> f64 {
    (0..4)
        .map(|j| a[(j, j)] + (0..4).filter(|&i| i != j).map(|i| a[(i, j)].abs()).sum::<f64>())
        .fold(f64::MIN, f64::max)
}

/// μ∞: the largest row sum a_ii + Σ_{j≠i} |a_ij|.
pub fn mu_inf(a: &M4) -> f64 {
    mu1(&a.transpose())
}

/// μ2: the largest eigenvalue of (A + Aᵀ)/2.
pub fn mu2(a: &M4) -> f64 {
    SymmetricEigen::new((a + a.transpose()) * 0.5).eigenvalues.max()
}

/// The spectral abscissa (largest real part of an eigenvalue): no measure is below it.
pub fn spectral_abscissa(a: &M4) -> f64 {
    a.complex_eigenvalues().iter().map(|z| z.re).fold(f64::MIN, f64::max)
}

/// μ of the similarity transform D A D⁻¹ with D = diag(d).
pub fn weighted(a: &M4, d: &[f64; 4]) -> M4 {
    M4::from_fn(|i, j| d[i] * a[(i, j)] / d[j])
}

/// One of the paper's printed inequalities at one vertex.
#[derive(Clone, Debug, Serialize)]
pub struct Inequality {
    pub theorem: u32,
    pub printed: &'static str,
    pub x1_mg_dl: Option<f64>,
    pub x2_per_min: Option<f64>,
    /// The left-hand side; the inequality asks it to be < 0.
    pub value: f64,
    pub holds: bool,
}

/// Theorem 1's and Theorem 2's inequalities as printed, at every vertex they depend on
/// (Theorem 2 with x1d = x1 − EGP/p1, x2d = x2, the paper's deviation variables).
pub fn paper_inequalities(p: &Params, l: &[f64; 4], k: &[f64; 4], verts: &[Vertex]) -> Vec<Inequality> {
    let mut out = Vec::new();
    let mut push = |theorem, printed, x1: Option<f64>, x2: Option<f64>, value: f64| {
        out.push(Inequality { theorem, printed, x1_mg_dl: x1, x2_per_min: x2, value, holds: value < 0.0 });
    };
    push(1, "-p1 + l1 + l2 + l3 + l4 < 0", None, None, -p.p1 + l.iter().sum::<f64>());
    let mut x1s: Vec<f64> = verts.iter().map(|v| v.x1_mg_dl).collect();
    x1s.dedup();
    for &x1 in &x1s {
        push(1, "-p2 + x1 < 0", Some(x1), None, -p.p2 + x1);
    }
    push(1, "-p4 + p3 < 0", None, None, -p.p4 + p.p3);
    push(1, "-p5 + p4 < 0", None, None, -p.p5 + p.p4);
    let eq = p.egp / p.p1;
    let mut x2s: Vec<f64> = verts.iter().map(|v| v.x2_per_min).collect();
    x2s.sort_by(f64::total_cmp);
    x2s.dedup();
    for &x2 in &x2s {
        push(2, "-p1 - x2d + k1 p6 < 0", None, Some(x2), -p.p1 - x2 + k[0] * p.p6);
    }
    for &x1 in &x1s {
        push(2, "-p2 + k2 p6 + EGP/p1 - x1d < 0", Some(x1), None, -p.p2 + k[1] * p.p6 + eq - (x1 - eq));
    }
    push(2, "-p4 + p3 + k3 p6 < 0", None, None, -p.p4 + p.p3 + k[2] * p.p6);
    push(2, "k4 p6 - p5 + p4 < 0", None, None, k[3] * p.p6 - p.p5 + p.p4);
    out
}

/// The similarity S = diag(1/STATE_SCALE) as a matrix.
pub fn scale_matrix() -> M4 {
    M4::from_diagonal(&nalgebra::Vector4::from(STATE_SCALE.map(|s| 1.0 / s)))
}

/// A metric found in the scaled coordinates, in the model's units: M_x = Sᵀ M_z S.
pub fn unscale_metric(mz: &M4) -> M4 {
    M4::from_fn(|i, j| mz[(i, j)] / (STATE_SCALE[i] * STATE_SCALE[j]))
}

/// A 4×4 as the solver's dynamic matrix.
pub fn dynamic(m: &M4) -> nalgebra::DMatrix<f64> {
    nalgebra::DMatrix::from_fn(4, 4, |i, j| m[(i, j)])
}

/// A in the scaled coordinates z = S x: S A S⁻¹.
pub fn scaled(a: &M4) -> M4 {
    M4::from_fn(|i, j| a[(i, j)] * STATE_SCALE[j] / STATE_SCALE[i])
}
