//! Built-in subjects against docs/MODEL.md's table, the operating point, and lane sampling.

use crate::common;

use aptrial::parts::model::ivp::subjects;
use aptrial::parts::{Controller, Empty};
use aptrial::sim::sampling;
use common::{BASE, trial};

#[test]
fn built_in_subjects_match_model_md() {
    let all = subjects::all();
    assert_eq!(all.len(), 10);
    // docs/MODEL.md: subject | p1 | p2 | p3 | p4 | p5 | EGP | p6 | VG
    let table = [
        (1, [2.20e-3, 1.06e-2, 8.60e-6, 0.0213, 0.0204, 1.33, 1.02e-5, 253.0]),
        (3, [3.50e-3, 2.33e-2, 1.079e-5, 0.0143, 0.0141, 1.07, 1.55e-5, 199.0]),
        (5, [4.33e-3, 9.63e-3, 1.974e-6, 0.0217, 0.0217, 0.60, 1.416e-5, 188.0]),
    ];
    for (id, want) in table {
        let got = subjects::get(id).unwrap().params.to_array();
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() <= 0.006 * w, "subject {id}: {g} vs {w}");
        }
    }
}

#[test]
fn operating_point_is_an_equilibrium() {
    for s in subjects::all() {
        let p = s.params;
        let g = 0.9 * p.zero_insulin_equilibrium().min(150.0);
        let op = p.operating_point(g);
        let [x1, x2, x3, x4] = op.x;
        let d = [-p.p1 * x1 - x1 * x2 + p.egp, -p.p2 * x2 + p.p3 * x3, p.p4 * (x4 - x3), -p.p5 * x4 + p.p6 * op.u_b];
        for (j, v) in d.iter().enumerate() {
            let scale = op.x[j].abs().max(1e-12);
            assert!(v.abs() < 1e-12 * scale.max(1.0), "subject {} state {j}: {v}", s.id);
        }
    }
    // docs/MODEL.md: G* = EGP/p1 gives back the paper's literal law, u_b = 0
    let p = subjects::get(1).unwrap().params;
    assert!(p.operating_point(p.zero_insulin_equilibrium()).u_b.abs() < 1e-9);
}

#[test]
fn lanes_sample_within_their_ranges() {
    let text = BASE.replace(
        "[variability]",
        "[initial]\nx1_mg_dl = { uniform = [80.0, 140.0] }\nx3_uU_ml = { uniform = [0.0, 10.0] }\n[variability]",
    );
    let t = trial(&text).clone();
    let c = &t.cohorts[0];
    let lanes = sampling::cohort(&t, c);
    let nominal = crate::common::model(c).nominal.to_array();
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for l in &lanes {
        let p = l.params.to_array();
        for j in 0..5 {
            let f = p[j] / nominal[j];
            assert!((0.7..1.3).contains(&f), "factor {f}");
            lo = lo.min(f);
            hi = hi.max(f);
        }
        assert_eq!(&p[5..], &nominal[5..], "egp, p6, vg do not vary");
        assert!((80.0..140.0).contains(&l.x0[0]) && (0.0..10.0).contains(&l.x0[2]));
        assert_eq!((l.x0[1], l.x0[3]), (0.01, 1.0));
    }
    assert!(lo < 0.8 && hi > 1.2, "the factors should spread over the range: {lo}..{hi}");
    // the observer starts at the nominal initial state: midpoints of the ranges
    let of = aptrial::parts::controller::observer_feedback::ObserverFeedback::initial(
        &t.env(c),
        c.parts.observer_feedback().unwrap(),
        &lanes[0],
        123.0,
    );
    assert_eq!([of.h1, of.h2, of.h3, of.h4], [123.0, 0.01, 5.0, 1.0]);
    // lane k does not depend on how many lanes are drawn
    assert_eq!(sampling::lane(&t, c, 13), lanes[13]);
}

#[test]
fn linearization_matches_finite_differences_of_the_kernel() {
    use aptrial::analysis::stability::Linearization;
    use aptrial::parts::controller::observer_feedback::{ObserverFeedback, ObserverState};
    use aptrial::parts::model::ivp::{Ivp, IvpLane, IvpNominal, IvpState};
    use aptrial::parts::{Controller, Model};
    let text =
        BASE.replace("observer_gains = [-0.02, 0.0001, 0.0, 0.0]", "observer_gains = [-0.02, 0.0001, 0.003, -0.002]");
    let t = trial(&text);
    let c = &t.cohorts[0];
    let of = c.parts.observer_feedback().unwrap();
    let nom = aptrial::analysis::stability::paper_nominals(&t, c).unwrap();
    let p = &crate::common::model(c).nominal;
    let lane = IvpLane::of(p, 0.0);
    let gut = IvpNominal { inv_tmax: 1.0 / t.meal_model.tmax_min, ..nom.model };
    // the continuous closed loop in f64: z = [x1..x4, d1, d2, h1..h4], y = x1, u = the command
    // of h, unclamped
    let field = |z: &[f64; 10]| -> [f64; 10] {
        let x = IvpState { x1: z[0], x2: z[1], x3: z[2], x4: z[3], d1: z[4], d2: z[5] };
        let h = ObserverState { h1: z[6], h2: z[7], h3: z[8], h4: z[9] };
        let u = ObserverFeedback::command(&nom.controller, &Empty::new(), &h, z[0]);
        let dx = Ivp::rhs(&gut, &lane, &x, u);
        let dh = ObserverFeedback::rhs(&nom.controller, &Empty::new(), &h, u, z[0]);
        [dx.x1, dx.x2, dx.x3, dx.x4, dx.d1, dx.d2, dh.h1, dh.h2, dh.h3, dh.h4]
    };
    let x = crate::common::model(c).operating_point.x;
    let z0 = [x[0], x[1], x[2], x[3], 0.0, 0.0, x[0], x[1], x[2], x[3]];
    let lin = Linearization {
        nominal: *p,
        op: crate::common::model(c).operating_point,
        inv_tmax: 1.0 / t.meal_model.tmax_min,
        l: of.observer_gains,
        k: of.controller_gains,
    };
    let j = lin.jacobian();
    for col in 0..10 {
        let h = if z0[col] == 0.0 { 1e-3 } else { 1e-6 * z0[col].abs() };
        let (mut zp, mut zm) = (z0, z0);
        zp[col] += h;
        zm[col] -= h;
        let (fp, fm) = (field(&zp), field(&zm));
        for row in 0..10 {
            let fd = (fp[row] - fm[row]) / (2.0 * h);
            let tol = 1e-6 * j[(row, col)].abs().max(1e-9);
            assert!(
                (fd - j[(row, col)]).abs() <= tol.max(1e-7 * fd.abs()),
                "J[{row},{col}] = {} vs {fd}",
                j[(row, col)]
            );
        }
    }
    // every mode decays for these gains, and the limit is RK4's for the binding mode
    let limit = lin.rk4_limit().unwrap();
    assert_eq!(limit.non_decaying_modes, 0);
    let z = nalgebra::Complex::new(limit.fastest.re, limit.fastest.im) * limit.max_dt_min;
    assert!((aptrial::analysis::stability::rk4_amplification(z) - 1.0).abs() < 1e-6);
}

#[test]
fn the_shipped_subjects_csv_parses_whole_and_a_bad_row_is_named() {
    let all = aptrial::parts::model::ivp::subjects::parse(aptrial::parts::model::ivp::subjects::SHIPPED_CSV).unwrap();
    assert_eq!(all.iter().map(|s| s.id).collect::<Vec<_>>(), (1..=10).collect::<Vec<u32>>());
    assert_eq!(aptrial::parts::model::ivp::subjects::all().len(), 10);
    let mut lines: Vec<String> = aptrial::parts::model::ivp::subjects::SHIPPED_CSV.lines().map(String::from).collect();
    lines[3] = lines[3].replacen(',', ",x", 2);
    let err = aptrial::parts::model::ivp::subjects::parse(&lines.join("\n")).unwrap_err();
    assert!(err.starts_with("row 3"), "{err}");
    let mut lines: Vec<String> = aptrial::parts::model::ivp::subjects::SHIPPED_CSV.lines().map(String::from).collect();
    lines[2] = lines[2].rsplitn(2, ',').last().unwrap().to_string();
    assert!(aptrial::parts::model::ivp::subjects::parse(&lines.join("\n")).unwrap_err().starts_with("row 2"));
}

/// Gains the eigenvalue iteration can't handle give no RK4 limit at all (None), never an empty
/// list of modes that would pass every dt.
#[test]
fn an_rk4_limit_that_cant_be_computed_is_none() {
    let t = trial(BASE);
    let c = &t.cohorts[0];
    let of = c.parts.observer_feedback().unwrap();
    let lin = |k: [f64; 4]| aptrial::analysis::stability::Linearization {
        nominal: crate::common::model(c).nominal,
        op: crate::common::model(c).operating_point,
        inv_tmax: 1.0 / t.meal_model.tmax_min,
        l: of.observer_gains,
        k,
    };
    assert!(lin(of.controller_gains).rk4_limit().is_some());
    assert!(lin([f64::NAN, 0.0, 0.0, 0.0]).rk4_limit().is_none());
}
