//! Each part owns its table: the IVP patient, its variability and initial state in
//! `[cohorts.model]`, the controller's own model in `[cohorts.controller]`. Files in the earlier
//! layout (top-level `[initial]` and `[variability]`, the patient and the paper's gains in the
//! cohort table) resolve to the same trial through one upgrade step, say so, and name moved keys
//! where they were written; the shipped trials are in today's layout.

use crate::common::{self, BASE, aptrial, trial};
use aptrial::parts::registry::{ControllerSpec, ModelSpec};
use aptrial::trial::{Overrides, Trial};
use std::path::Path;

/// BASE in today's layout.
const TODAY: &str = r#"
name = "base"
seed = 7
duration_min = 1440.0
dt_min = 1.0
sample_period_min = 5.0
[[meals]]
time_min = 10.0
carbs_g = 75.0
[[cohorts]]
lanes = 20
target_mg_dl = 120.0
u_max_u_per_h = 10.0
[cohorts.model]
kind = "ivp"
subject = 1
variability = { p1 = 0.3, p2 = 0.3, p3 = 0.3, p4 = 0.3, p5 = 0.3 }
[cohorts.controller]
kind = "observer_feedback"
observer_gains = [-0.02, 0.0001, 0.0, 0.0]
controller_gains = [400.0, -10000000.0, -3000.0, -3000.0]
"#;

fn upgraded(t: &Trial) -> usize {
    t.warnings.iter().filter(|w| w.contains("written in the layout before each part owned its table")).count()
}

fn same(old: &str, today: &str) {
    let (a, b) = (trial(old), trial(today));
    assert_eq!((upgraded(&a), upgraded(&b)), (1, 0), "{:?} / {:?}", a.warnings, b.warnings);
    assert_eq!(serde_json::to_value(&a.cohorts).unwrap(), serde_json::to_value(&b.cohorts).unwrap());
    assert_eq!(a.meal_model, b.meal_model);
    assert_eq!(a.hash(), b.hash(), "the upgraded trial is the same trial");
}

#[test]
fn the_earlier_layout_resolves_to_the_same_trial_and_says_so() {
    same(BASE, TODAY);
    // an initial state, a counting error and the paper's certificate move too
    let old = BASE
        .replace("[variability]", "[initial]\nx1_mg_dl = { uniform = [100.0, 160.0] }\nx2_per_min = \"steady\"\n[variability]\ncarb_count_error = 0.2\ncarb_count_distribution = \"normal\"")
        + "certificate = { glucose_range_mg_dl = [40.0, 400.0], observer_rate_per_min = 0.01, controller_rate_per_min = 0.001, designed_by = \"hand\" }\n";
    let today = TODAY
        .replace(
            "sample_period_min = 5.0",
            "sample_period_min = 5.0\n[meal_model]\ncarb_count_error = 0.2\ncarb_count_distribution = \"normal\"",
        )
        .replace(
            "p5 = 0.3 }",
            "p5 = 0.3 }\ninitial = { x1_mg_dl = { uniform = [100.0, 160.0] }, x2_per_min = \"steady\" }",
        )
        + "certificate = { glucose_range_mg_dl = [40.0, 400.0], observer_rate_per_min = 0.01, controller_rate_per_min = 0.001, designed_by = \"hand\" }\n";
    same(&old, &today);
    let t = trial(&today);
    let ModelSpec::Ivp(ivp) = &t.cohorts[0].parts.model else { panic!("an ivp plant") };
    assert_eq!(ivp.initial[0], aptrial::trial::Dist::Uniform { lo: 100.0, hi: 160.0 });
    // "steady": the operating point's x2 at the target, EGP/G* − p1
    assert_eq!(ivp.initial[1], aptrial::trial::Dist::Fixed(ivp.nominal.egp / 120.0 - ivp.nominal.p1));
    assert_eq!(t.meal_model.carb_count, aptrial::trial::CarbCount::Normal { sd: 0.2 });
}

/// A Hovorka plant's patient is the controller's model, `[initial]`'s glucose its start.
#[test]
fn a_hovorka_cohort_in_the_earlier_layout_moves_its_patient_to_the_controller() {
    let old = "name = \"h\"\nseed = 1\n[initial]\nx1_mg_dl = 140.0\n[[cohorts]]\nsubject = 2\nlanes = 3\n\
               target_mg_dl = 120.0\nu_max_u_per_h = 10.0\nmodel = \"hovorka\"\n[cohorts.controller]\nkind = \"basal\"\n";
    let today = "name = \"h\"\nseed = 1\n[[cohorts]]\nlanes = 3\ntarget_mg_dl = 120.0\nu_max_u_per_h = 10.0\n\
                 [cohorts.model]\nkind = \"hovorka\"\ninitial_glucose_mg_dl = 140.0\n[cohorts.controller]\nkind = \"basal\"\n\
                 model = { subject = 2 }\n";
    same(old, today);
    let t = trial(today);
    let c = &t.cohorts[0];
    assert_eq!((c.subject(), c.label.as_str()), (Some(2), "subject 2"));
    let subject2 = aptrial::parts::model::ivp::subjects::get(2).unwrap().params;
    let ControllerSpec::Basal(b) = &c.parts.controller else { panic!("basal") };
    assert_eq!(b.rate_uu_per_min, subject2.operating_point(120.0).u_b, "the basal of its model at the target");
    // every lane starts at its patient's steady state at 140 mg/dL
    let r =
        aptrial::run::run(&t, &aptrial::run::RunOptions::new(aptrial::run::Backend::Cpu, aptrial::sim::Precision::F64))
            .unwrap();
    assert!(r.cohorts[0].outcomes.iter().all(|o| o.diverged_at_min.is_none()));
}

/// An error in a moved value names the key where the file wrote it.
#[test]
fn errors_in_moved_keys_name_them_where_they_were_written() {
    let rejected = |text: &str| match Trial::from_toml(Path::new("t.toml"), text, &Overrides::default()) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    };
    for (text, field) in [
        (BASE.replace("p1 = 0.3", "p1 = 1.5"), "variability.p1"),
        (BASE.replace("[variability]", "[initial]\nx1_mg_dl = -1.0\n[variability]"), "initial.x1_mg_dl"),
        (BASE.replace("[variability]", "[initial]\nx9 = 1.0\n[variability]"), "initial.x9"),
        (BASE.replace("subject = 1", "subject = 99"), "cohorts[0].subject"),
        (BASE.replace("subject = 1", "params = { p1 = -1.0, p2 = 0.01, p3 = 1e-5, p4 = 0.02, p5 = 0.02, p6 = 1e-5, egp_mg_dl_per_min = 1.3, vg_dl = 250.0 }"), "cohorts[0].params.p1"),
        (BASE.replace("observer_gains = [-0.02, 0.0001, 0.0, 0.0]", "observer_gains = [1.0, 2.0]"), "cohorts[0].observer_gains"),
        (BASE.replace("p1 = 0.3", "carb_count_error = 3.0\np1 = 0.3"), "variability.carb_count_error"),
        (BASE.replace("subject = 1", "subject = 1\nmodel = \"hovorka\""), "variability.p1"),
    ] {
        let e = rejected(&text);
        assert!(e.contains(field), "should name {field}: {e}");
    }
    // today's layout names today's keys
    let e = rejected(&TODAY.replace("p1 = 0.3,", "p1 = 1.5,"));
    assert!(e.contains("cohorts[0].model.variability.p1"), "{e}");
    let e = rejected(&TODAY.replace("subject = 1\n", ""));
    assert!(e.contains("cohorts[0].model.subject"), "{e}");
    // a hovorka plant takes no IVP keys; a controller that needs a model says so
    let hov = "name = \"h\"\nseed = 1\n[[cohorts]]\nlanes = 3\ntarget_mg_dl = 120.0\nu_max_u_per_h = 10.0\n\
               [cohorts.model]\nkind = \"hovorka\"\n[cohorts.controller]\nkind = \"pid\"\nkp = 1.0\nki = 0.0\nkd = 0.0\n";
    let e = rejected(&hov.replace("kind = \"hovorka\"", "kind = \"hovorka\"\nvariability = { p1 = 0.1 }"));
    assert!(e.contains("cohorts[0].model.variability") && e.contains("hovorka"), "{e}");
    let e = rejected(hov);
    assert!(e.contains("cohorts[0].controller.basal_u_per_h") && e.contains("model = {"), "{e}");
    let given = trial(&hov.replace("kd = 0.0", "kd = 0.0\nbasal_u_per_h = 0.5"));
    assert!(given.cohorts[0].controller_model().is_none() && given.cohorts[0].subject().is_none());
}

/// A controller designed on another patient than the plant: its model is its own, and RK4 is
/// checked on the loop as it is (the generic linearization), not as the paper's.
#[test]
fn a_controller_may_run_a_model_other_than_the_plant() {
    let t =
        trial(&TODAY.replace("kind = \"observer_feedback\"", "kind = \"observer_feedback\"\nmodel = { subject = 2 }"));
    let c = &t.cohorts[0];
    let subject = |id| aptrial::parts::model::ivp::subjects::get(id).unwrap().params;
    assert_eq!(common::model(c).nominal, subject(2));
    let ModelSpec::Ivp(ivp) = &c.parts.model else { panic!("an ivp plant") };
    assert_eq!((ivp.nominal, c.subject()), (subject(1), Some(1)), "the plant is subject 1's");
    let generic = aptrial::analysis::stability::cohort_rk4(&t, c).unwrap();
    assert_eq!(c.rk4.max_dt_min, generic.max_dt_min);
    let ControllerSpec::ObserverFeedback(of) = &c.parts.controller else { panic!("the paper's controller") };
    assert_eq!(of.model.operating_point, subject(2).operating_point(120.0));
}

/// The shipped trials are in today's layout: none is read through the upgrade.
#[test]
fn the_shipped_trials_are_in_todays_layout() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials");
    let mut n = 0;
    for sub in ["", "compare/", "tuned/", "hovorka/", "month/", "provisional/"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap() {
            let name = format!("{sub}{}", e.unwrap().file_name().to_string_lossy());
            if !name.ends_with(".toml") || crate::pinned::STUDIES.contains(&name.as_str()) {
                continue;
            }
            let t = Trial::load(&dir.join(&name), &Overrides::default()).unwrap();
            assert_eq!(upgraded(&t), 0, "{name}: {:?}", t.warnings);
            n += 1;
        }
    }
    assert!(n >= 27, "{n} trials");
}

/// `aptrial validate` prints the note of an upgraded file on stderr, and runs it.
#[test]
fn validate_says_when_a_file_was_upgraded() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("old.toml");
    std::fs::write(&f, BASE).unwrap();
    let o = aptrial(&["validate", f.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("written in the layout before each part owned its table") && err.contains("[variability]"),
        "{err}"
    );
}
