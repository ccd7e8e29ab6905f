//! Issue 17: gain sets on the same patients (`observer_feedback_sets`) against the same gains
//! run as cohorts of their own, on the CPU and the GPU; `aptrial tune` end to end (its result
//! certified, its validation numbers reproduced) and its bad input.

use crate::common::{BASE, aptrial, shipped, trial};
use aptrial::run::{Backend, Engine, RunOptions, RunResult, run_on};
use aptrial::sim::Precision;
use aptrial::trial::Trial;

const L: &str = "observer_gains = [-0.02, 0.0001, 0.0, 0.0]";
const K: &str = "controller_gains = [400.0, -10000000.0, -3000.0, -3000.0]";
/// Three gain sets: BASE's, a stronger controller, a slower observer.
const SETS: [([f64; 4], [f64; 4]); 3] = [
    ([-0.02, 0.0001, 0.0, 0.0], [400.0, -1.0e7, -3000.0, -3000.0]),
    ([-0.02, 0.0001, 0.0, 0.0], [520.0, -1.3e7, -3300.0, -2500.0]),
    ([-0.01, 0.00005, 0.0, 0.0], [400.0, -1.0e7, -3000.0, -3000.0]),
];
const PATIENTS: usize = 16;

fn arr(v: &[f64; 4]) -> String {
    format!("[{}]", v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", "))
}

/// BASE with a CGM (its noise must be the patient's) and `controller` for the gains.
fn with_controller(controller: &str, lanes: usize) -> String {
    BASE.replace(&format!("{L}\n{K}\n"), "").replace("lanes = 20", &format!("lanes = {lanes}"))
        + "[cohorts.sensor]\nkind = \"cgm\"\n[cohorts.controller]\n"
        + controller
}

fn sets_trial() -> Trial {
    let ls: Vec<String> = SETS.iter().map(|s| arr(&s.0)).collect();
    let ks: Vec<String> = SETS.iter().map(|s| arr(&s.1)).collect();
    trial(&with_controller(
        &format!(
            "kind = \"observer_feedback_sets\"\nobserver_gains = [{}]\ncontroller_gains = [{}]\n",
            ls.join(", "),
            ks.join(", ")
        ),
        SETS.len() * PATIENTS,
    ))
}

fn one_set(s: usize) -> Trial {
    trial(&with_controller(
        &format!(
            "kind = \"observer_feedback\"\nobserver_gains = {}\ncontroller_gains = {}\n",
            arr(&SETS[s].0),
            arr(&SETS[s].1)
        ),
        PATIENTS,
    ))
}

fn cpu(t: &Trial) -> RunResult {
    let opts = RunOptions { threads: Some(2), ..RunOptions::new(Backend::Cpu, Precision::F64) };
    run_on(t, &Engine::Cpu, &opts).unwrap()
}

/// Lane s·P + k of the sets cohort is lane k of set s run alone: the same patient (parameters,
/// initial state, CGM noise) and the same gains, so the same bits.
#[test]
fn gain_sets_run_together_are_each_set_run_alone() {
    let t = sets_trial();
    assert_eq!(t.cohorts[0].patients, Some(PATIENTS));
    let all = cpu(&t);
    let c = &all.cohorts[0];
    for s in 0..SETS.len() {
        let alone = cpu(&one_set(s));
        let a = &alone.cohorts[0];
        for k in 0..PATIENTS {
            let j = s * PATIENTS + k;
            assert_eq!(c.specs[j].params, a.specs[k].params, "set {s} lane {k}: not the same patient");
            assert_eq!(c.specs[j].x0, a.specs[k].x0);
            let (m, n) = (c.metrics[j].as_ref().unwrap(), a.metrics[k].as_ref().unwrap());
            assert_eq!(m.values, n.values, "set {s} lane {k}");
            assert_eq!(c.final_state(j), a.final_state(k), "set {s} lane {k}");
        }
    }
    // the sets differ (else the check above proves little)
    let tir = |j: usize| c.metrics[j].as_ref().unwrap().values[0];
    assert!((0..PATIENTS).any(|k| tir(k) != tir(PATIENTS + k)));
}

/// The sets cohort on the GPU: f64 within 1e-10 of the CPU, every lane; f32 within 0.05 points of
/// TIR on average.
#[test]
fn gain_sets_give_the_same_lanes_on_the_gpu() {
    let t = sets_trial();
    let want = cpu(&t);
    for p in [Precision::F64, Precision::F32] {
        let Some(e) = crate::gpu::gpu_engine(p) else { return };
        let opts = RunOptions { threads: Some(2), ..RunOptions::new(Backend::Gpu, p) };
        let got = run_on(&t, &e, &opts).unwrap();
        let (g, w) = (&got.cohorts[0], &want.cohorts[0]);
        let mut tir_diff = 0.0;
        for j in 0..w.metrics.len() {
            let (a, b) = (g.metrics[j].as_ref().unwrap(), w.metrics[j].as_ref().unwrap());
            tir_diff += (a.values[0] - b.values[0]).abs() / w.metrics.len() as f64;
            if p == Precision::F64 {
                for (x, y) in a.values.iter().zip(&b.values) {
                    assert!((x - y).abs() <= 1e-10 * y.abs().max(1.0), "lane {j}: {x} vs {y}");
                }
            }
        }
        assert!(tir_diff < 0.05, "{p:?}: mean TIR difference {tir_diff}");
    }
}

#[test]
fn gain_sets_must_fit_the_lanes_and_each_other() {
    let bad = |controller: &str, lanes: usize| {
        let text = with_controller(controller, lanes);
        match Trial::from_toml(std::path::Path::new("sets.toml"), &text, &Default::default()) {
            Ok(_) => panic!("accepted: {controller}"),
            Err(e) => e.to_string(),
        }
    };
    let two =
        "kind = \"observer_feedback_sets\"\nobserver_gains = [[-0.02, 0.0001, 0.0, 0.0], [-0.02, 0.0001, 0.0, 0.0]]\n";
    let k2 = "controller_gains = [[400.0, -1e7, -3000.0, -3000.0], [400.0, -1e7, -3000.0, -3000.0]]\n";
    let e = bad(&format!("{two}{k2}"), 33);
    assert!(e.contains("cohorts[0].lanes") && e.contains("multiple of the controller's 2 gain sets"), "{e}");
    let e = bad(&format!("{two}controller_gains = [[400.0, -1e7, -3000.0, -3000.0]]\n"), 32);
    assert!(e.contains("cohorts[0].controller.controller_gains") && e.contains("one controller gain set per"), "{e}");
    let e = bad("kind = \"observer_feedback_sets\"\nobserver_gains = []\ncontroller_gains = []\n", 32);
    assert!(e.contains("observer_gains") && e.contains("1 to 4096 gain sets"), "{e}");
    let e = bad(&format!("{}{k2}", two.replace("0.0001, 0.0, 0.0]]", "0.0001, 1e9, 0.0]]")), 32);
    assert!(e.contains("observer_gains[1][2]"), "{e}");
    let e = bad(&format!("{two}{}", k2.replace("[400.0, -1e7, -3000.0, -3000.0]]", "[400.0, -1e7, -3000.0]]")), 32);
    assert!(e.contains("controller_gains") && e.contains("exactly 4"), "{e}");
    // a set beyond RK4's limit names its set
    let e = bad(&format!("{}{k2}", two.replace("[-0.02, 0.0001, 0.0, 0.0]]", "[-1e5, 0.0001, 0.0, 0.0]]")), 32);
    assert!(e.contains("gain set 1") && e.contains("dt_min"), "{e}");
}

/// A small tune of scenario 2C: it writes a trial whose certificates hold, its tuned gains are
/// at least as good as the start on the tuning cohort, and its validation on the trial's own
/// cohort reproduces the trial's own run.
#[test]
fn tune_writes_certified_gains_and_validates_them() {
    let dir = tempfile::tempdir().unwrap();
    let (out, rep) = (dir.path().join("tuned.toml"), dir.path().join("rep"));
    let o = aptrial(&[
        "tune",
        "trials/scenario2c.toml",
        "--out",
        out.to_str().unwrap(),
        "--report-dir",
        rep.to_str().unwrap(),
        "--population",
        "8",
        "--generations",
        "2",
        "--tuning-lanes",
        "12",
        "--holdout-lanes",
        "20",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let tuned = trial(&std::fs::read_to_string(&out).unwrap());
    let shipped_trial = trial(&shipped("scenario2c.toml"));
    for c in &tuned.cohorts {
        let held = aptrial::analysis::contraction::certify::check(c).unwrap();
        assert!(held.holds(), "{}: {}", c.label, held.status);
        assert!(c.certificate().unwrap().designed_by.starts_with("aptrial tune on scenario2c"));
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rep.join("tune.json")).unwrap()).unwrap();
    let own = cpu(&shipped_trial);
    for (i, c) in json["cohorts"].as_array().unwrap().iter().enumerate() {
        assert_eq!(c["generations"].as_array().unwrap().len(), 2);
        let v = c["validation"].as_array().unwrap();
        let (tuning, on_trial) = (&v[0], &v[1]);
        let f = |x: &serde_json::Value| x.as_f64().unwrap();
        // the tuning cohort's numbers are the search's own for the winner, and not worse than the start's
        assert_eq!(tuning["tuned"], c["best"]["outcome"], "cohort {i}");
        assert!(f(&tuning["tuned"]["tir_pct"]) >= f(&tuning["start"]["tir_pct"]), "cohort {i}");
        // the start gains on the trial's own cohort are the trial's own run
        let st = &own.cohorts[i].stats;
        let mean = st.metric("tir_pct").unwrap().mean;
        assert!((f(&on_trial["start"]["tir_pct"]) - mean).abs() < 1e-9, "cohort {i}: {} vs {mean}", on_trial["start"]);
        assert_eq!(on_trial["lanes"], serde_json::json!(shipped_trial.cohorts[i].lanes));
    }
    assert!(rep.join("tune.svg").exists() && rep.join("tune.png").exists());
}

#[test]
fn tune_refuses_bad_input_and_writes_nothing_when_it_finds_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.toml");
    let rep = dir.path().join("rep");
    let base = ["--out", out.to_str().unwrap(), "--report-dir", rep.to_str().unwrap()];
    let tune = |trial: &str, extra: &[&str]| {
        let mut args = vec!["tune", trial];
        args.extend(base);
        args.extend(extra);
        aptrial(&args)
    };
    for (trial, extra, want) in [
        ("trials/compare/pid_ideal.toml", &[][..], "cohorts[0].controller"),
        ("trials/scenario2c.toml", &["--population", "0"][..], "--population"),
        ("trials/scenario2c.toml", &["--generations", "0"][..], "--generations"),
        ("trials/scenario2c.toml", &["--bound", "0"][..], "--bound"),
        ("trials/scenario2c.toml", &["--tuning-lanes", "0"][..], "--tuning-lanes"),
        ("trials/scenario2c.toml", &["--max-tbr70=-1"][..], "--max-tbr70"),
        ("no-such.toml", &[][..], "no-such.toml"),
    ] {
        let o = tune(trial, extra);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{trial} {extra:?}: {err}");
        assert!(err.contains(want), "{trial} {extra:?}: {err}");
    }
    // an observer no metric certifies (BASE's); a box around uncertified controller gains (2C's
    // subject 1 with its gains' signs flipped) that holds no certified gain at its corners
    let base = dir.path().join("base.toml");
    std::fs::write(&base, BASE).unwrap();
    let flipped = dir.path().join("flipped.toml");
    let designed =
        "controller_gains = [2.752917344751354e3, -5.746954143706892e7, -1.4462594950011757e4, -5.133390455346053e3]";
    assert!(shipped("scenario2c.toml").contains(designed));
    std::fs::write(
        &flipped,
        shipped("scenario2c.toml").replace(
            designed,
            "controller_gains = [-2.752917344751354e3, 5.746954143706892e7, 1.4462594950011757e4, 5.133390455346053e3]",
        ),
    )
    .unwrap();
    let small = ["--bound", "0.01", "--population", "4", "--generations", "1", "--tuning-lanes", "4"];
    for (trial, extra, want) in [
        (base.to_str().unwrap(), &[][..], "cohorts[0].observer_gains: no constant metric certifies"),
        (flipped.to_str().unwrap(), &small[..], "--bound: no constant metric certifies subject 1's controller gains"),
    ] {
        let o = tune(trial, extra);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{trial}: {err}");
        assert!(err.contains(want), "{trial}: {err}");
    }
    // a constraint no gain meets: a run-time failure, nothing written
    let o = tune(
        "trials/scenario2c.toml",
        &["--population", "4", "--generations", "1", "--tuning-lanes", "4", "--min-glucose", "150"],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no certified candidate met the constraints"), "{err}");
    assert!(!out.exists() && !rep.exists());
}
