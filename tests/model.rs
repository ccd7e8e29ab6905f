//! Built-in subjects against MODEL.md's table, the operating point, and lane sampling.

mod common;

use aptrial::sampling;
use aptrial::subjects;
use common::{BASE, trial};

#[test]
fn built_in_subjects_match_model_md() {
    let all = subjects::all();
    assert_eq!(all.len(), 10);
    // MODEL.md: subject | p1 | p2 | p3 | p4 | p5 | EGP | p6 | VG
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
    // MODEL.md: G* = EGP/p1 gives back the paper's literal law, u_b = 0
    let p = subjects::get(1).unwrap().params;
    assert!(p.operating_point(p.zero_insulin_equilibrium()).u_b.abs() < 1e-9);
}

#[test]
fn lanes_sample_within_their_ranges() {
    let text = BASE.replace("[variability]", "[initial]\nx1_mg_dl = { uniform = [80.0, 140.0] }\nx3_uU_ml = { uniform = [0.0, 10.0] }\n[variability]");
    let t = trial(&text).clone();
    let c = &t.cohorts[0];
    let lanes = sampling::cohort(&t, c);
    let nominal = c.nominal.to_array();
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
    assert_eq!(c.observer_initial, [0.01, 5.0, 1.0]);
    // lane k does not depend on how many lanes are drawn
    assert_eq!(sampling::lane(&t, c, 13), lanes[13]);
}
