//! The integrator: fourth order on a problem with a closed form, the gut's closed-form RK4 equal
//! to literal RK4, the RK4 stability function.

use aptrial::analysis::stability::rk4_amplification;
use aptrial::parts::Grid;
use aptrial::parts::Model;
use aptrial::parts::model::ivp::{GutRk4, Ivp, IvpLane, IvpNominal, IvpState};
use nalgebra::Complex;

/// Subject 1's insulin chain with constant u: x4' = −p5 x4 + p6 u, x3' = p4 (x4 − x3).
const P4: f64 = 0.0213;
const P5: f64 = 0.0204;
const P6: f64 = 1.02e-5;
const U: f64 = 30_000.0;

fn closed_form(t: f64, x30: f64, x40: f64) -> (f64, f64) {
    let xs = P6 * U / P5;
    let a = P4 * (x40 - xs) / (P4 - P5);
    let b = x30 - xs - a;
    (xs + a * (-P5 * t).exp() + b * (-P4 * t).exp(), xs + (x40 - xs) * (-P5 * t).exp())
}

fn error_at(dt: f64, t_end: f64) -> f64 {
    let nom = IvpNominal::new(dt, 43.0);
    let p = IvpLane { p1: 0.0022, p2: 0.0106, p3: 8.6e-6, p4: P4, p5: P5, egp: 1.33, p6: P6, meal_gain: 0.0 };
    let g = Grid::new(dt);
    let mut s = IvpState { x1: 120.0, x2: 0.01, x3: 1.0, x4: 1.0, d1: 0.0, d2: 0.0 };
    let n = (t_end / dt).round() as usize;
    for _ in 0..n {
        s = Ivp::step(&nom, &g, &p, &s, U);
    }
    let (x3, x4) = closed_form(t_end, 1.0, 1.0);
    (s.x3 - x3).abs().max((s.x4 - x4).abs())
}

#[test]
fn rk4_is_fourth_order_on_the_insulin_chain() {
    for dt in [4.0, 2.0] {
        let ratio = error_at(dt, 240.0) / error_at(dt / 2.0, 240.0);
        assert!((ratio - 16.0).abs() <= 2.0, "dt {dt}: error ratio {ratio}");
    }
}

#[test]
fn gut_closed_form_equals_literal_rk4() {
    let (tmax, dt) = (43.0, 3.0);
    let g = GutRk4::new(dt, tmax);
    let f = |d: [f64; 2]| [-d[0] / tmax, (d[0] - d[1]) / tmax];
    let add = |a: [f64; 2], h: f64, k: [f64; 2]| [a[0] + h * k[0], a[1] + h * k[1]];
    let d = [37.0, 11.0];
    let k1 = f(d);
    let s2 = add(d, dt / 2.0, k1);
    let k2 = f(s2);
    let s3 = add(d, dt / 2.0, k2);
    let k3 = f(s3);
    let s4 = add(d, dt, k3);
    let k4 = f(s4);
    let stages = [d, s2, s3, s4];
    for (s, st) in stages.iter().enumerate() {
        let ra = g.ra[s][0] * d[0] + g.ra[s][1] * d[1];
        assert!((ra - st[1] / tmax).abs() < 1e-14, "stage {s}");
    }
    let new = [0, 1].map(|i| d[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    assert!((g.d1 * d[0] - new[0]).abs() < 1e-13);
    assert!((g.d2[0] * d[0] + g.d2[1] * d[1] - new[1]).abs() < 1e-13);
}

#[test]
fn rk4_stability_boundary_on_the_real_axis() {
    // R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 has |R| = 1 at z = -2.785293563
    let z0 = -2.785_293_563_405_282;
    assert!((rk4_amplification(Complex::new(z0, 0.0)) - 1.0).abs() < 1e-9);
    assert!(rk4_amplification(Complex::new(z0 + 0.01, 0.0)) < 1.0);
    assert!(rk4_amplification(Complex::new(z0 - 0.01, 0.0)) > 1.0);
    // and on the imaginary axis at 2*sqrt(2)
    assert!((rk4_amplification(Complex::new(0.0, 8f64.sqrt())) - 1.0).abs() < 1e-12);
}
