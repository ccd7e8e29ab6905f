//! The closed loop as parts: the `fields!` declarations, the Jacobians by dual numbers against
//! the hand-derived matrices and finite differences, the trial file's part tables (the same
//! results as the keys they replace, and every rejection naming its field and the kinds).

use crate::common::{BASE, shipped, trial};
use aptrial::analysis::contraction::{Vertex, j_controller, j_observer};
use aptrial::analysis::stability::{Jacobian, Linearization};
use aptrial::parts::fields::{self, Fields, element_names, wgsl_struct};
use aptrial::parts::model::ivp::{IvpNominal, IvpState};
use aptrial::report::output::write_lanes_csv;
use aptrial::run::{Backend, RunOptions, run};
use aptrial::sim::Precision;
use aptrial::sim::dual::Dual;
use aptrial::sim::real::Real;
use aptrial::trial::{Overrides, Trial};
use nalgebra::Matrix4;
use std::path::Path;

#[test]
fn a_fields_declaration_gives_names_layout_and_array_form() {
    assert_eq!(IvpState::<f64>::LAYOUT.len(), 6);
    assert_eq!(<IvpState<f64> as Fields>::LEN, 6);
    assert_eq!(element_names::<IvpState<f64>>(), ["x1", "x2", "x3", "x4", "d1", "d2"]);
    // arrays are flattened in index order
    assert_eq!(<IvpNominal<f64> as Fields>::LEN, 12);
    let names = element_names::<IvpNominal<f64>>();
    assert_eq!(names[..3], ["inv_tmax", "gut_ra[0]", "gut_ra[1]"]);
    assert_eq!(names[9..], ["gut_d1", "gut_d2[0]", "gut_d2[1]"]);
    let n = IvpNominal::<f64>::from_fn(|k| k as f64);
    assert_eq!((n.inv_tmax, n.gut_ra[7], n.gut_d1, n.gut_d2), (0.0, 8.0, 9.0, [10.0, 11.0]));
    assert_eq!(fields::to_vec(&n), (0..12).map(|k| k as f64).collect::<Vec<_>>());
    for k in 0..12 {
        assert_eq!(n.at(k), k as f64);
    }
    assert_eq!(n.at(12), 0.0, "past the end: the default");
    let f: IvpNominal<f32> = fields::convert(&n, |v| v as f32);
    assert_eq!(f.gut_ra[3], 4.0f32);
    // the WGSL struct has the same members, arrays as arrays
    let w = wgsl_struct::<IvpNominal<f64>>("ModelNominal");
    assert_eq!(
        w,
        "struct ModelNominal {\n    inv_tmax: R,\n    gut_ra: array<R, 8>,\n    gut_d1: R,\n    gut_d2: array<R, 2>,\n}\n"
    );
    // a part with no values still declares a WGSL struct (WGSL has no empty ones)
    assert!(wgsl_struct::<aptrial::parts::Empty<f64>>("SensorState").contains("unused: R"));
}

#[test]
fn dual_numbers_differentiate_the_kernels_operations() {
    let x = Dual::variable(1.7);
    let y = Dual::constant(0.3);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-13 * b.abs().max(1.0);
    assert!(close((x * x * y).d, 2.0 * 1.7 * 0.3));
    assert!(close((y / x).d, -0.3 / (1.7 * 1.7)));
    assert!(close(x.fma(x, y).d, 2.0 * 1.7));
    assert!(close(x.ln().d, 1.0 / 1.7));
    assert!(close(x.exp().d, 1.7f64.exp()));
    // the kernel's risk function: f(g) = 1.509 ((ln g)^1.084 - 5.381)
    let g = 150.0;
    let f = aptrial::sim::kernel::risk_f(Dual::variable(g));
    let exact = 1.509 * 1.084 * g.ln().powf(0.084) / g;
    assert!((f.d - exact).abs() <= 1e-9 * exact, "{} vs {exact}", f.d);
    // min/max pass the chosen operand's derivative on
    assert_eq!(Real::max(x, y).d, 1.0);
    assert_eq!(Real::min(x, y).d, 0.0);
}

/// The paper's loop linearized by hand (docs/MODEL.md): the reference the dual-number Jacobian
/// replaced.
fn hand_jacobian(lin: &Linearization) -> Jacobian {
    let p = &lin.nominal;
    let [g, x2, _, _] = lin.op.x;
    let (l, k, it) = (lin.l, lin.k, lin.inv_tmax);
    let mut j = Jacobian::zeros();
    j[(0, 0)] = -(p.p1 + x2);
    j[(0, 1)] = -g;
    j[(0, 5)] = it;
    j[(1, 1)] = -p.p2;
    j[(1, 2)] = p.p3;
    j[(2, 2)] = -p.p4;
    j[(2, 3)] = p.p4;
    j[(3, 3)] = -p.p5;
    j[(4, 4)] = -it;
    j[(5, 4)] = it;
    j[(5, 5)] = -it;
    j[(6, 0)] = -l[0] - x2;
    j[(6, 6)] = l[0] - p.p1;
    j[(6, 7)] = -g;
    for r in 1..4 {
        j[(6 + r, 0)] = -l[r];
        j[(6 + r, 6)] = l[r];
    }
    j[(7, 7)] = -p.p2;
    j[(7, 8)] = p.p3;
    j[(8, 8)] = -p.p4;
    j[(8, 9)] = p.p4;
    j[(9, 9)] = -p.p5;
    for (c, kc) in k.iter().enumerate() {
        j[(3, 6 + c)] += p.p6 * kc;
        j[(9, 6 + c)] += p.p6 * kc;
    }
    j
}

#[test]
fn the_loop_jacobian_by_dual_numbers_is_the_hand_derived_one() {
    for file in ["scenario2c.toml", "scenario2d.toml"] {
        let t = trial(&shipped(file));
        for c in &t.cohorts {
            let of = c.parts.observer_feedback().unwrap();
            for (l, k) in
                [(of.observer_gains, of.controller_gains), ([-0.05, 1e-4, 3e-3, -2e-3], [900.0, -2e6, 5.0, -7e3])]
            {
                let lin = Linearization { nominal: c.nominal, op: c.operating_point, inv_tmax: 1.0 / 43.0, l, k };
                let (a, b) = (lin.jacobian(), hand_jacobian(&lin));
                for r in 0..10 {
                    for col in 0..10 {
                        let tol = 1e-15 * b[(r, col)].abs();
                        assert!(
                            (a[(r, col)] - b[(r, col)]).abs() <= tol,
                            "{file} J[{r},{col}] {} vs {}",
                            a[(r, col)],
                            b[(r, col)]
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn contraction_jacobians_by_dual_numbers_match_the_papers_and_finite_differences() {
    let t = trial(&shipped("scenario2c.toml"));
    let c = &t.cohorts[0];
    let p = &c.nominal;
    let of = c.parts.observer_feedback().unwrap();
    let (l, k) = (of.observer_gains, of.controller_gains);
    for x1 in [40.0, 123.0, 400.0] {
        // docs/MODEL.md J_o
        #[rustfmt::skip]
        let want = Matrix4::new(
            -p.p1 + l[0], -x1, 0.0, 0.0,
            l[1], -p.p2, p.p3, 0.0,
            l[2], 0.0, -p.p4, p.p4,
            l[3], 0.0, 0.0, -p.p5,
        );
        assert_eq!(j_observer(p, &l, x1), want, "J_o at {x1}");
    }
    for (x1, x2, sigma) in [(40.0, 0.0, 1.0), (400.0, 0.05, 1.0), (120.0, 0.01, 0.0)] {
        let v = Vertex { x1_mg_dl: x1, x2_per_min: x2 };
        let s = sigma * p.p6;
        #[rustfmt::skip]
        let want = Matrix4::new(
            -p.p1 - x2, -x1, 0.0, 0.0,
            0.0, -p.p2, p.p3, 0.0,
            0.0, 0.0, -p.p4, p.p4,
            s * k[0], s * k[1], s * k[2], s * k[3] - p.p5,
        );
        let got = j_controller(p, &k, &v, sigma);
        for i in 0..4 {
            for j in 0..4 {
                assert!((got[(i, j)] - want[(i, j)]).abs() <= 1e-15 * want[(i, j)].abs(), "J_c[{i},{j}] at {x1}, {x2}");
            }
        }
        // finite differences of the closed loop x' = f(x, u_b + sigma K (x - x*)) (the rhs is
        // affine in x3, x4 and bilinear in x1, x2: central differences are exact to rounding)
        let f = |x: [f64; 4]| -> [f64; 4] {
            let du: f64 = (0..4).map(|j| k[j] * (x[j] - [x1, x2, 0.0, 0.0][j])).sum();
            let u = sigma * du;
            [(-(p.p1 + x[1])) * x[0] + p.egp, p.p3 * x[2] - p.p2 * x[1], p.p4 * (x[3] - x[2]), p.p6 * u - p.p5 * x[3]]
        };
        let x0 = [x1, x2, 1.0, 1.0];
        for col in 0..4 {
            let h = 1e-6 * x0[col].abs().max(1e-3);
            let (mut a, mut b) = (x0, x0);
            a[col] += h;
            b[col] -= h;
            let (fa, fb) = (f(a), f(b));
            for row in 0..4 {
                let fd = (fa[row] - fb[row]) / (2.0 * h);
                let scale = got[(row, col)].abs().max(1e-12);
                assert!((fd - got[(row, col)]).abs() <= 1e-5 * scale, "J_c[{row},{col}]: {fd} vs {}", got[(row, col)]);
            }
        }
    }
}

fn lanes_csv(text: &str) -> Vec<u8> {
    let t = trial(text);
    let r = run(&t, &RunOptions { threads: Some(2), ..RunOptions::new(Backend::Cpu, Precision::F64) }).unwrap();
    let mut out = Vec::new();
    write_lanes_csv(&t, &r, &mut out).unwrap();
    out
}

const LEGACY: &str =
    "observer_gains = [-0.02, 0.0001, 0.0, 0.0]\ncontroller_gains = [400.0, -10000000.0, -3000.0, -3000.0]";

/// BASE with its controller keys moved into `[cohorts.controller]`, and the other parts named.
fn with_parts() -> String {
    BASE.replace(LEGACY, "model = \"ivp\"")
        + "[cohorts.sensor]\nkind = \"ideal\"\n[cohorts.pump]\nkind = \"ideal\"\n[cohorts.controller]\n\
           kind = \"observer_feedback\"\n"
        + LEGACY
        + "\n"
}

#[test]
fn part_tables_give_the_same_results_as_the_keys_they_replace() {
    let t = trial(&with_parts());
    assert_eq!(t.cohorts[0].parts.key(), "ivp/ideal/ideal/observer_feedback");
    assert_eq!(lanes_csv(&with_parts()), lanes_csv(BASE));
}

fn rejected(text: &str) -> String {
    match Trial::from_toml(Path::new("t.toml"), text, &Overrides::default()) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn part_tables_reject_unknown_kinds_misplaced_and_missing_parameters() {
    let parts = with_parts();
    // an unknown kind names the field and the kinds that exist
    let e = rejected(&parts.replace("kind = \"observer_feedback\"", "kind = \"pid\""));
    assert!(
        e.contains("cohorts[0].controller.kind") && e.contains("\"observer_feedback\"") && e.contains("\"pid\""),
        "{e}"
    );
    let e = rejected(&parts.replace("model = \"ivp\"", "model = \"hovorka\""));
    assert!(e.contains("cohorts[0].model") && e.contains("\"ivp\""), "{e}");
    let e = rejected(&parts.replace("[cohorts.pump]\nkind = \"ideal\"", "[cohorts.pump]\nkind = 3"));
    assert!(e.contains("cohorts[0].pump.kind") && e.contains("as a string"), "{e}");
    let e = rejected(&parts.replace("[cohorts.sensor]\nkind = \"ideal\"", "[cohorts.sensor]\nnoise = 1.0"));
    assert!(e.contains("cohorts[0].sensor.kind") && e.contains("expected `kind = …`"), "{e}");
    // a parameter of another part's kind, or of none
    let e = rejected(&parts.replace(
        "[cohorts.sensor]\nkind = \"ideal\"",
        "[cohorts.sensor]\nkind = \"ideal\"\nobserver_gains = [0.0, 0.0, 0.0, 0.0]",
    ));
    assert!(
        e.contains("cohorts[0].sensor.observer_gains")
            && e.contains("controller kind `observer_feedback`")
            && e.contains("(its parameters: none)"),
        "{e}"
    );
    let e = rejected(&parts.replace("kind = \"observer_feedback\"", "kind = \"observer_feedback\"\ngain = 2.0"));
    assert!(
        e.contains("cohorts[0].controller.gain") && e.contains("observer_gains, controller_gains, certificate"),
        "{e}"
    );
    // a missing required parameter, in the table and in the cohort's own keys
    let e = rejected(&parts.replace("controller_gains = [400.0, -10000000.0, -3000.0, -3000.0]", ""));
    assert!(e.contains("cohorts[0].controller") && e.contains("controller_gains"), "{e}");
    let e = rejected(&BASE.replace("controller_gains = [400.0, -10000000.0, -3000.0, -3000.0]", ""));
    assert!(e.contains("cohorts[0]") && e.contains("controller_gains"), "{e}");
    // the controller's parameters in two places
    let e = rejected(&parts.replace("model = \"ivp\"", "model = \"ivp\"\nobserver_gains = [0.0, 0.0, 0.0, 0.0]"));
    assert!(e.contains("cohorts[0].observer_gains") && e.contains("[cohorts.controller] is given too"), "{e}");
    // the part checks its own values, naming the table they are in
    let e = rejected(&parts.replace("controller_gains = [400.0,", "controller_gains = [1e300,"));
    assert!(e.contains("cohorts[0].controller.controller_gains[0]"), "{e}");
    let e =
        rejected(&parts.replace("observer_gains = [-0.02, 0.0001, 0.0, 0.0]", "observer_gains = [-0.02, 0.0001, 0.0]"));
    assert!(e.contains("cohorts[0].controller") && e.contains("exactly 4"), "{e}");
}

#[test]
fn every_slot_lists_its_kinds_and_the_defaults_reproduce_the_paper() {
    use aptrial::parts::registry::{ControllerSpec, ModelSpec, PumpSpec, SensorSpec};
    assert_eq!(ModelSpec::KINDS[0], "ivp");
    assert_eq!(SensorSpec::KINDS[0], "ideal");
    assert_eq!(PumpSpec::KINDS[0], "ideal");
    assert_eq!(ControllerSpec::KINDS[0], "observer_feedback");
    for t in
        ["observer.toml", "scenario1.toml", "scenario2a.toml", "scenario2b.toml", "scenario2c.toml", "scenario2d.toml"]
    {
        for c in &trial(&shipped(t)).cohorts {
            assert_eq!(c.parts.key(), "ivp/ideal/ideal/observer_feedback", "{t}");
        }
    }
}

#[test]
fn each_loop_has_its_own_kernel_source() {
    use aptrial::analysis::stability::PaperLoop;
    use aptrial::backend::gpu::layout::{loop_layout, shader_source};
    let lay = loop_layout::<PaperLoop>();
    assert_eq!(lay.key, "ivp/ideal/ideal/observer_feedback");
    let src = shader_source(Precision::F32, &lay);
    for f in ["fn model_step(", "fn sensor_measure(", "fn pump_deliver(", "fn controller_command(", "fn IvpCore_axpy("]
    {
        assert_eq!(src.matches(f).count(), 1, "{f}");
    }
    assert_eq!(lay.trace_fields(), 6);
    assert_eq!(lay.traced, ["h1", "h2", "h3", "h4"]);
}

/// The RK4 check of a loop of any parts (`stability::cohort_rk4`, used for controllers other than
/// the paper's) gives the paper's loop the limit its own linearization gives.
#[test]
fn the_generic_rk4_limit_is_the_papers_on_its_loop() {
    for file in ["scenario2c.toml", "scenario2d.toml", "observer.toml"] {
        let t = trial(&shipped(file));
        for c in &t.cohorts {
            let generic = aptrial::analysis::stability::cohort_rk4(&t, c).unwrap();
            let paper = c.rk4;
            let rel = (generic.max_dt_min - paper.max_dt_min).abs() / paper.max_dt_min;
            assert!(rel <= 1e-9, "{file} {}: {} vs {}", c.label, generic.max_dt_min, paper.max_dt_min);
            assert!((generic.fastest.re - paper.fastest.re).abs() <= 1e-9 * paper.fastest.re.abs());
            assert_eq!(generic.non_decaying_modes, paper.non_decaying_modes);
        }
    }
}
