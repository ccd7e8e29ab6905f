//! Contraction certificates: the measures on matrices with known values, the weighted measures
//! against a hand-computed case, the semidefinite solutions checked independently (every
//! inequality's eigenvalues at every vertex), a certificate honoured in simulation, and designed
//! gains that `certify` confirms on subjects 1, 3 and 5.

use crate::common;

use aptrial::analysis::contraction::certify::{self, metric_rate};
use aptrial::analysis::contraction::{
    M4, j_controller, j_observer, mu_inf, mu1, mu2, spectral_abscissa, vertices, weighted, x2_range,
};
use aptrial::design;
use common::shipped;
use nalgebra::Vector4;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

#[test]
fn measures_of_matrices_with_known_values() {
    // diagonal: every measure is the largest entry
    let d = M4::from_diagonal(&nalgebra::Vector4::new(-1.0, -2.0, -3.0, 0.5));
    for f in [mu1, mu2, mu_inf] {
        assert_eq!(f(&d), 0.5);
    }
    // triangular [[-1, 4], [0, -2]] (padded with -5): columns -1, -2 + 4; rows -1 + 4, -2;
    // mu2 = largest eigenvalue of [[-1, 2], [2, -2]] = (-3 + sqrt(17)) / 2
    let mut t = M4::from_diagonal(&nalgebra::Vector4::new(-1.0, -2.0, -5.0, -5.0));
    t[(0, 1)] = 4.0;
    assert_eq!(mu1(&t), 2.0);
    assert_eq!(mu_inf(&t), 3.0);
    assert!(close(mu2(&t), (-3.0 + 17f64.sqrt()) / 2.0, 1e-14));
    assert!(close(spectral_abscissa(&t), -1.0, 1e-12));
    // a rotation generator plus -a I: mu2 = -a exactly, mu1 = mu_inf = -a + w
    let (a, w) = (0.3, 2.0);
    let mut r = M4::identity() * -a;
    r[(0, 1)] = w;
    r[(1, 0)] = -w;
    r[(2, 3)] = w;
    r[(3, 2)] = -w;
    assert!(close(mu2(&r), -a, 1e-14));
    assert_eq!(mu1(&r), -a + w);
    assert_eq!(mu_inf(&r), -a + w);
}

#[test]
fn weighted_measures_against_a_hand_computed_case() {
    // J = [[-1, 4], [0.25, -2]] (padded): D = diag(1, 4) gives D J D^-1 = [[-1, 1], [1, -2]],
    // whose mu_inf is max(-1 + 1, -2 + 1) = 0, against 3 unweighted
    let mut j = M4::from_diagonal(&nalgebra::Vector4::new(-1.0, -2.0, -5.0, -5.0));
    j[(0, 1)] = 4.0;
    j[(1, 0)] = 0.25;
    let dj = weighted(&j, &[1.0, 4.0, 1.0, 1.0]);
    assert_eq!((dj[(0, 1)], dj[(1, 0)]), (1.0, 1.0));
    assert_eq!(mu_inf(&j), 3.0);
    assert_eq!(mu_inf(&dj), 0.0);
    // the best diagonal weighting of [[-1, 4], [0.25, -2]]: the Metzler matrix's Perron root,
    // (-3 + sqrt(1 + 4)) / 2 = -0.381966; the certificate finds it to its tolerance. The solvers
    // work in the model's scaled coordinates, so the case is posed in model units (a diagonal
    // similarity changes no rate): J_x = S⁻¹ J S
    let sc = aptrial::analysis::contraction::STATE_SCALE;
    let jx = M4::from_fn(|i, k| j[(i, k)] * sc[i] / sc[k]);
    let a = certify::analyse(&[jx]);
    let best = -(-3.0 + 5f64.sqrt()) / 2.0;
    for d in [a.diagonal_1.as_ref().unwrap(), a.diagonal_inf.as_ref().unwrap()] {
        assert!((d.rate_per_min - best).abs() < 1e-5, "{d:?} vs {best}");
        assert!(d.rate_per_min <= best + 1e-12, "no weighting beats the Perron root");
    }
    // a constant metric can do at least as well, and no better than the spectral abscissa
    let m = a.metric.as_ref().unwrap();
    assert!(m.rate_per_min >= best - 1e-5 && m.rate_per_min <= -spectral_abscissa(&jx) + 1e-9, "{m:?}");
    assert_metric_holds(&m.metric, &[jx], m.rate_per_min - 1e-9);
}

/// Every vertex's inequality J_vᵀ M + M J_v + 2 rate M ≼ 0, checked by eigenvalues.
fn assert_metric_holds(m: &[[f64; 4]; 4], js: &[M4], rate: f64) {
    let m = M4::from_fn(|i, j| m[i][j]);
    assert!(m.symmetric_eigen().eigenvalues.min() > 0.0, "M must be positive definite");
    for j in js {
        let lmi = j.transpose() * m + m * j + m * (2.0 * rate);
        let top = lmi.symmetric_eigen().eigenvalues.max();
        assert!(top <= 1e-9 * m.norm(), "vertex LMI eigenvalue {top:e} at rate {rate}");
    }
}

#[test]
fn certificates_hold_at_every_vertex_and_the_paper_inequalities_are_evaluated() {
    let t = common::trial(&shipped("scenario2c.toml"));
    let cert = certify::trial(&t, None).unwrap();
    for (c, cc) in t.cohorts.iter().zip(&cert.cohorts) {
        let x2 = x2_range(&crate::common::model(c).nominal, c.u_max_u_per_h);
        assert_eq!(cc.vertices, vertices((40.0, 400.0), x2));
        let of = c.parts.observer_feedback().unwrap();
        let jo: Vec<M4> = [40.0, 400.0]
            .iter()
            .map(|&x1| j_observer(&crate::common::model(c).nominal, &of.observer_gains, x1))
            .collect();
        let jc: Vec<M4> = cc
            .vertices
            .iter()
            .map(|v| j_controller(&crate::common::model(c).nominal, &of.controller_gains, v, 1.0))
            .collect();
        for (a, js) in [(&cc.observer, &jo), (&cc.controller, &jc)] {
            let m = a.metric.as_ref().unwrap();
            assert_metric_holds(&m.metric, js, m.rate_per_min - 1e-9);
            assert!(close(metric_rate(&M4::from_fn(|i, j| m.metric[i][j]), js).unwrap(), m.rate_per_min, 1e-9));
            for d in [a.diagonal_1.as_ref().unwrap(), a.diagonal_inf.as_ref().unwrap()] {
                assert!(d.weights.iter().all(|w| *w > 0.0));
            }
            assert!(a.measures.mu1 >= -a.diagonal_1.as_ref().unwrap().rate_per_min - 1e-12 || a.measures.mu1 > 0.0);
        }
        // as docs/MODEL.md says: column 2 of J_o gives -p2 + x1 > 0 at any glucose; subject 1 and 3
        // fail -p5 + p4 < 0 outright
        let col2: Vec<_> = cc.paper.iter().filter(|q| q.printed == "-p2 + x1 < 0").collect();
        assert_eq!(col2.len(), 2);
        assert!(
            col2.iter()
                .all(|q| !q.holds && close(q.value, q.x1_mg_dl.unwrap() - crate::common::model(c).nominal.p2, 1e-15))
        );
        let p45 = cc.paper.iter().find(|q| q.printed == "-p5 + p4 < 0").unwrap();
        assert_eq!(
            p45.holds,
            c.subject() == Some(5) && crate::common::model(c).nominal.p4 < crate::common::model(c).nominal.p5,
            "subject {:?}",
            c.subject()
        );
    }
}

/// RK4 of an ODE in R^4.
fn rk4(f: &dyn Fn(f64, &Vector4<f64>) -> Vector4<f64>, t: f64, x: &Vector4<f64>, dt: f64) -> Vector4<f64> {
    let k1 = f(t, x);
    let k2 = f(t + dt / 2.0, &(x + k1 * (dt / 2.0)));
    let k3 = f(t + dt / 2.0, &(x + k2 * (dt / 2.0)));
    let k4 = f(t + dt, &(x + k3 * dt));
    x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0)
}

fn m_norm(m: &M4, d: &Vector4<f64>) -> f64 {
    (d.transpose() * m * d)[0].sqrt()
}

/// Integrates two trajectories of `f` from `a` and `b` for a day (RK4, dt 0.25 min), checking
/// at every step that `inside` holds for both and that their distance in the metric `m` is
/// within e^(−rate t) of the initial one. Returns the final distance over the initial.
fn approach(
    f: &dyn Fn(f64, &Vector4<f64>) -> Vector4<f64>,
    mut a: Vector4<f64>,
    mut b: Vector4<f64>,
    m: &M4,
    rate: f64,
    inside: &dyn Fn(&Vector4<f64>) -> bool,
) -> f64 {
    let d0 = m_norm(m, &(a - b));
    let dt = 0.25;
    for n in 0..(1440.0 / dt) as usize {
        let t = n as f64 * dt;
        a = rk4(f, t, &a, dt);
        b = rk4(f, t, &b, dt);
        for x in [&a, &b] {
            assert!(inside(x), "left the box at t {t}: {x}");
        }
        let d = m_norm(m, &(a - b));
        let bound = d0 * (-rate * (t + dt)).exp();
        assert!(d <= bound * (1.0 + 1e-6), "t {t}: {d} vs bound {bound}");
    }
    m_norm(m, &(a - b)) / d0
}

#[test]
fn two_observer_trajectories_approach_each_other_at_the_certified_rate() {
    // the observer itself (docs/MODEL.md, nominal parameters, no meal knowledge), two initial
    // estimates, the same measured glucose y(t) in 60–390 mg/dL and the same infusion u(t)
    let t = common::trial(&shipped("scenario2c.toml"));
    let c = &t.cohorts[1];
    let of = c.parts.observer_feedback().unwrap();
    let (p, l) = (crate::common::model(c).nominal, of.observer_gains);
    let cert = certify::cohort(c, of, (40.0, 400.0));
    let m = cert.observer.metric.as_ref().unwrap();
    let mm = M4::from_fn(|i, j| m.metric[i][j]);
    let rate = m.rate_per_min;
    assert!(rate > 0.0, "the shipped gains are certified: {rate}");
    let y = |t: f64| 225.0 + 165.0 * (t / 170.0).sin() * (t / 530.0).cos();
    let u = |t: f64| 20_000.0 * (1.0 + (t / 90.0).sin());
    let f = |t: f64, h: &Vector4<f64>| {
        let e = h[0] - y(t);
        Vector4::new(
            -p.p1 * h[0] - h[1] * y(t) + p.egp + l[0] * e,
            -p.p2 * h[1] + p.p3 * h[2] + l[1] * e,
            -p.p4 * h[2] + p.p4 * h[3] + l[2] * e,
            -p.p5 * h[3] + p.p6 * u(t) + l[3] * e,
        )
    };
    // the observer's state has no box of its own: its input y(t) is kept in 60–390 mg/dL
    let left =
        approach(&f, Vector4::new(150.0, 0.01, 5.0, 5.0), Vector4::new(90.0, 0.03, 15.0, 1.0), &mm, rate, &|_| true);
    assert!(left < 1e-4);
}

#[test]
fn two_closed_loop_trajectories_approach_each_other_at_the_certified_rate() {
    // the plant under u = u_b + K (x − x*) (the control law inside its clamp, as certified), two
    // initial states near the operating point; both stay in the certified box
    let t = common::trial(&shipped("scenario2c.toml"));
    let c = &t.cohorts[0];
    let of = c.parts.observer_feedback().unwrap();
    let (p, k, op) = (crate::common::model(c).nominal, of.controller_gains, crate::common::model(c).operating_point);
    let cert = certify::cohort(c, of, (40.0, 400.0));
    let m = cert.controller.metric.as_ref().unwrap();
    let mm = M4::from_fn(|i, j| m.metric[i][j]);
    let rate = m.rate_per_min;
    assert!(rate > 0.0);
    let (x2lo, x2hi) = cert.x2_range_per_min;
    let f = |_t: f64, x: &Vector4<f64>| {
        let du: f64 = (0..4).map(|i| k[i] * (x[i] - op.x[i])).sum();
        let u = op.u_b + du;
        Vector4::new(
            -p.p1 * x[0] - x[0] * x[1] + p.egp,
            -p.p2 * x[1] + p.p3 * x[2],
            -p.p4 * x[2] + p.p4 * x[3],
            -p.p5 * x[3] + p.p6 * u,
        )
    };
    let x0 = Vector4::from(op.x);
    let inside = |x: &Vector4<f64>| (40.0..=400.0).contains(&x[0]) && (x2lo..=x2hi).contains(&x[1]);
    let left = approach(
        &f,
        x0 + Vector4::new(30.0, 0.0, 0.0, 0.0),
        x0 + Vector4::new(-15.0, 0.0, 1.0, -1.0),
        &mm,
        rate,
        &inside,
    );
    assert!(left < 0.05);
}

#[test]
fn designed_gains_are_confirmed_by_certify_on_subjects_1_3_5() {
    let t = common::trial(&shipped("scenario2c.toml"));
    assert_eq!(t.cohorts.iter().map(|c| c.subject()).collect::<Vec<_>>(), [Some(1), Some(3), Some(5)]);
    let designs = design::trial(&t, None, 60, None).unwrap();
    let text = design::rewrite(&shipped("scenario2c.toml"), &designs);
    let designed = common::trial(&text);
    let cert = certify::trial(&designed, None).unwrap();
    for ((d, c), cc) in designs.iter().zip(&designed.cohorts).zip(&cert.cohorts) {
        let w = &d.candidates[d.winner.expect("a safe candidate")];
        assert!(w.safe && w.min_glucose_mg_dl >= 54.0 && w.tbr70_pct < 1.0 && w.diverged == 0);
        let of = c.parts.observer_feedback().unwrap();
        assert_eq!((of.observer_gains, of.controller_gains), (w.observer_gains, w.controller_gains));
        let rec = c.certificate().unwrap();
        assert!(cc.observer.rate_per_min >= rec.observer_rate_per_min - 1e-6, "{} observer", c.label);
        assert!(cc.controller.rate_per_min >= rec.controller_rate_per_min - 1e-6, "{} controller", c.label);
        assert!(cc.cascade_rate_per_min > 0.0 && cc.summary.contains("contracts at least e-fold"), "{}", cc.summary);
    }
}

/// Gains far past anything a trial file accepts (1e15, 1e20) used to keep the rate bisection
/// going for ever: its absolute tolerance could not shrink a bracket that wide. Now it ends (a
/// relative tolerance and a step cap), and the gains are reported as not certified.
#[test]
fn certify_of_huge_gains_ends_and_certifies_nothing() {
    let t = common::trial(&shipped("scenario2c.toml"));
    for gain in [1e15, 1e20] {
        let c = t.cohorts[0].clone();
        let of = aptrial::parts::controller::observer_feedback::ObserverFeedbackConfig {
            observer_gains: [gain, gain, gain, gain],
            controller_gains: [gain, -gain, -gain, -gain],
            certificate: None,
            model: common::model(&c),
        };
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(certify::cohort(&c, &of, (40.0, 400.0)));
        });
        let cert = rx.recv_timeout(std::time::Duration::from_secs(120)).expect("certify did not return within 120 s");
        assert!(cert.cascade_time_constant_min.is_none(), "{gain:e}: {}", cert.summary);
        assert!(cert.summary.contains("not certified"), "{}", cert.summary);
    }
}
