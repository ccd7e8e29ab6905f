//! The daily meal plan (`[[meal_plan]]`, `sim::plan`): a lane's run with its plan is the run with
//! its drawn meals written out as `[[meals]]` (so the engine eats exactly what the draws say,
//! when they say); a plan without randomness is the same meals every day; the draws' spread is the
//! stated one (the time's rounded and clamped normal against its exact distribution, the size's
//! CV, the skip rate); lane k's meals are the same whatever the lane count, the dispatch length
//! and the backend; bad plans are named.

use crate::common::{rejected, trial};
use aptrial::backend::gpu::Chunking;
use aptrial::run::{Backend, RunOptions, RunResult, run};
use aptrial::sim::Precision;
use aptrial::sim::plan::Plan;
use aptrial::sim::random;
use aptrial::trial::Trial;

/// Three days of two cohorts (the paper's controller; basal-bolus, which doses for the announced
/// meals) under the plan `PLAN`.
const HEAD: &str = r#"
name = "plan"
seed = 11
duration_min = 4320.0
dt_min = 1.0
sample_period_min = 5.0
[variability]
p1 = 0.3
p2 = 0.3
p3 = 0.3
p4 = 0.3
p5 = 0.3
[[cohorts]]
subject = 1
lanes = 24
target_mg_dl = 120.0
u_max_u_per_h = 10.0
observer_gains = [-0.02, 0.0001, 0.0, 0.0]
controller_gains = [400.0, -10000000.0, -3000.0, -3000.0]
[[cohorts]]
subject = 2
lanes = 24
target_mg_dl = 120.0
u_max_u_per_h = 10.0
[cohorts.controller]
kind = "basal_bolus"
cr_g_per_u = 12.0
cf_mg_dl_per_u = 45.0
"#;

const PLAN: &str = r#"
[[meal_plan]]
time_min = 420.0
carbs_g = 50.0
announced = true
jitter_sd_min = 30.0
size_cv = 0.2
skip_probability = 0.1
[[meal_plan]]
time_min = 750.0
carbs_g = 70.0
announced = true
jitter_sd_min = 20.0
size_cv = 0.25
[[meal_plan]]
time_min = 1000.0
carbs_g = 20.0
jitter_sd_min = 15.0
skip_probability = 0.5
[[meal_plan]]
time_min = 1140.0
carbs_g = 80.0
announced = true
jitter_sd_min = 30.0
max_shift_min = 60.0
size_cv = 0.3
"#;

fn with_plan() -> Trial {
    trial(&format!("{HEAD}{PLAN}"))
}

fn on(t: &Trial, backend: Backend, p: Precision, chunking: Chunking) -> RunResult {
    let opts = RunOptions { threads: Some(2), chunking, ..RunOptions::new(backend, p) };
    match backend {
        Backend::Gpu => aptrial::run::run_on(t, &crate::gpu::gpu_engine(p).unwrap(), &opts).unwrap(),
        _ => run(t, &opts).unwrap(),
    }
}

fn cpu(t: &Trial) -> RunResult {
    on(t, Backend::Cpu, Precision::F64, Chunking::default())
}

/// Lane `lane` of cohort `cohort`: its plan meals over the trial, as (step, grams, announced).
fn drawn(t: &Trial, cohort: u32, lane: u32) -> Vec<(f64, f64, f64)> {
    let plan = Plan::new(t).unwrap();
    (0..plan.slots)
        .map(|q| plan.draw(random::key(t.seed), cohort, lane, q))
        .filter(|d| (d.step as usize) < t.steps)
        .map(|d| (d.step, d.grams, d.announced))
        .collect()
}

#[test]
fn a_lanes_plan_is_its_drawn_meals_written_out() {
    let t = with_plan();
    let r = cpu(&t);
    for c in 0..2u32 {
        let meals = drawn(&t, c, 0);
        // three days of four meals, fewer the skipped ones (eaten as 0 g)
        assert_eq!(meals.len(), 12);
        let skipped = meals.iter().filter(|m| m.1 == 0.0).count();
        assert!(meals.iter().all(|m| m.2 == 0.0 || m.2 == m.1));
        let explicit: String = meals
            .iter()
            .filter(|m| m.1 > 0.0)
            .map(|&(s, g, a)| format!("[[meals]]\ntime_min = {s:?}\ncarbs_g = {g:?}\nannounced = {}\n", a > 0.0))
            .collect();
        let one = HEAD.replace("lanes = 24", "lanes = 1");
        let e = cpu(&trial(&format!("{one}{explicit}")));
        let (a, b) = (&r.cohorts[c as usize], &e.cohorts[c as usize]);
        assert_eq!(a.outcomes[0].acc.to_array(), b.outcomes[0].acc.to_array(), "cohort {c} ({skipped} skipped)");
        assert_eq!(a.final_state(0), b.final_state(0), "cohort {c}");
    }
    // the draws differ between lanes, days and cohorts
    assert_ne!(drawn(&t, 0, 0), drawn(&t, 0, 1));
    assert_ne!(drawn(&t, 0, 0), drawn(&t, 1, 0));
    let d = drawn(&t, 0, 3);
    assert_ne!(d[0].0 % 1440.0, d[4].0 % 1440.0);
}

#[test]
fn a_plan_without_randomness_is_the_same_meals_every_day() {
    let plan = "[[meal_plan]]\ntime_min = 420.0\ncarbs_g = 50.0\nannounced = true\n\
                [[meal_plan]]\ntime_min = 1140.0\ncarbs_g = 80.0\n";
    let meals: String = (0..3)
        .flat_map(|d| {
            [
                format!("[[meals]]\ntime_min = {}.0\ncarbs_g = 50.0\nannounced = true\n", 420 + 1440 * d),
                format!("[[meals]]\ntime_min = {}.0\ncarbs_g = 80.0\n", 1140 + 1440 * d),
            ]
        })
        .collect();
    let (a, b) = (cpu(&trial(&format!("{HEAD}{plan}"))), cpu(&trial(&format!("{HEAD}{meals}"))));
    for (ca, cb) in a.cohorts.iter().zip(&b.cohorts) {
        for (k, (x, y)) in ca.outcomes.iter().zip(&cb.outcomes).enumerate() {
            assert_eq!(x.acc.to_array(), y.acc.to_array(), "lane {k}");
        }
        assert_eq!(ca.final_states, cb.final_states);
    }
}

/// P(a ≤ z < b) for a standard normal z, by Simpson's rule on its density.
fn mass(a: f64, b: f64) -> f64 {
    let pdf = |z: f64| (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let n = 400;
    let h = (b - a) / n as f64;
    (0..=n)
        .map(|i| pdf(a + i as f64 * h) * if i == 0 || i == n { 1.0 } else { 2.0 + 2.0 * (i % 2) as f64 })
        .sum::<f64>()
        * h
        / 3.0
}

/// P(round(s z) clamped to ±m = k) for a standard normal z.
fn shift_probabilities(s: f64, m: i64) -> Vec<(i64, f64)> {
    (-m..=m)
        .map(|k| {
            let lo = if k == -m { -12.0 } else { (k as f64 - 0.5) / s };
            let hi = if k == m { 12.0 } else { (k as f64 + 0.5) / s };
            (k, mass(lo, hi))
        })
        .collect()
}

fn moments(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    (mean, (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

#[test]
fn the_draws_spread_as_stated() {
    let t = trial(
        &format!("{HEAD}{PLAN}")
            .replace("dt_min = 1.0", "dt_min = 2.0")
            .replace("sample_period_min = 5.0", "sample_period_min = 10.0"),
    );
    let plan = Plan::new(&t).unwrap();
    assert_eq!((plan.steps_per_day, plan.slots), (720, 12));
    let key = random::key(t.seed);
    let lanes = 40_000u32;
    for (j, m) in t.meal_plan.iter().enumerate() {
        let (mut shift, mut size, mut skipped) = (Vec::new(), Vec::new(), 0usize);
        for lane in 0..lanes {
            // day 1's instance
            let d = plan.draw(key, 1, lane, plan.entries.len() as u32 + j as u32);
            shift.push(d.step - 720.0 - m.step as f64);
            assert_eq!(d.step.fract(), 0.0);
            if d.grams == 0.0 {
                skipped += 1;
            } else {
                size.push(d.grams);
            }
            assert_eq!(d.announced, if m.announced { d.grams } else { 0.0 });
        }
        let n = lanes as f64;
        // the time: the exact distribution of the rounded, clamped normal on the 2-min grid
        let p = shift_probabilities(m.jitter_sd_min / 2.0, m.max_shift_steps as i64);
        let want_mean: f64 = p.iter().map(|&(k, q)| k as f64 * q).sum();
        let want_sd = p.iter().map(|&(k, q)| (k as f64 - want_mean).powi(2) * q).sum::<f64>().sqrt();
        let (mean, sd) = moments(&shift);
        eprintln!("meal {j}: shift mean {mean:.4} sd {sd:.4} steps (exact {want_mean:.4}, {want_sd:.4})");
        assert!((mean - want_mean).abs() <= 4.0 * want_sd / n.sqrt(), "meal {j}: mean shift {mean}");
        assert!((sd - want_sd).abs() <= 4.0 * want_sd / (2.0 * n).sqrt() + 1e-12, "meal {j}: sd {sd} vs {want_sd}");
        let bound = m.max_shift_steps as f64;
        assert!(shift.iter().all(|s| s.abs() <= bound), "meal {j}: a shift past ±{bound}");
        // the clamp's share (the 60-min clamp on a 30-min sd: 4.9 %)
        let edges = shift.iter().filter(|s| s.abs() == bound).count() as f64 / n;
        let want_edges = p[0].1 + p[p.len() - 1].1;
        assert!((edges - want_edges).abs() <= 4.0 * (want_edges / n).sqrt() + 1e-12, "meal {j}: {edges} at the clamp");
        if m.max_shift_min < 3.0 * m.jitter_sd_min {
            assert!(want_edges > 0.04, "{want_edges}");
        }
        // the size: mean carbs, sd carbs × cv (a normal's mass below -1/cv is negligible here)
        let (mean, sd) = moments(&size);
        let k = size.len() as f64;
        let want = m.carbs_g * m.size_cv;
        eprintln!("meal {j}: size mean {mean:.3} sd {sd:.3} g (stated {}, {want})", m.carbs_g);
        assert!((mean - m.carbs_g).abs() <= 4.0 * want / k.sqrt() + 1e-12, "meal {j}: mean size {mean}");
        assert!((sd - want).abs() <= 5.0 * want / (2.0 * k).sqrt() + 1e-12, "meal {j}: size sd {sd} vs {want}");
        // no meal: skipped, or a size drawn below 0 (z < -1/cv), binomial
        let cut = if m.size_cv > 0.0 { mass(-12.0, -1.0 / m.size_cv) } else { 0.0 };
        let q = m.skip_probability + (1.0 - m.skip_probability) * cut;
        let rate = skipped as f64 / n;
        eprintln!("meal {j}: no meal {rate:.6} (exact {q:.6})");
        assert!((rate - q).abs() <= 4.0 * (q * (1.0 - q) / n).sqrt() + 1e-12, "meal {j}: no meal {rate} vs {q}");
    }
    // the windows keep the meals in order: slot q + 1 never before slot q
    for lane in 0..2000 {
        let steps: Vec<f64> = (0..plan.slots).map(|q| plan.draw(key, 0, lane, q).step).collect();
        assert!(steps.windows(2).all(|w| w[0] < w[1]), "lane {lane}: {steps:?}");
    }
}

#[test]
fn lane_ks_meals_are_the_same_for_any_lane_count_dispatch_and_backend() {
    let t = with_plan();
    let all = cpu(&t);
    let few = cpu(&trial(&format!("{HEAD}{PLAN}").replace("lanes = 24", "lanes = 7")));
    crate::common::assert_same_first_lanes(&all, &few, 7);
    if crate::gpu::gpu_engine(Precision::F64).is_none() {
        return;
    }
    crate::common::assert_gpu_equals_cpu(&t, &all, |t: &Trial, b, p, ch| on(t, b, p, ch));
}

#[test]
fn bad_plans_are_named() {
    let base = format!("{HEAD}{PLAN}");
    let many: String = (0..49).map(|i| format!("[[meal_plan]]\ntime_min = {}.0\ncarbs_g = 5.0\n", i * 25)).collect();
    let cases = [
        (base.replace("time_min = 1140.0", "time_min = 1500.0"), "meal_plan[3].time_min", "[0, 1440)"),
        (base.replace("time_min = 420.0", "time_min = -5.0"), "meal_plan[0].time_min", "[0, 1440)"),
        (base.replace("time_min = 1000.0", "time_min = 770.0"), "meal_plan[2].time_min", "overlaps meal_plan[1]"),
        (base.replace("time_min = 420.0", "time_min = 60.0"), "meal_plan[0].max_shift_min", "before midnight"),
        (base.replace("max_shift_min = 60.0", "max_shift_min = 400.0"), "meal_plan[3].max_shift_min", "next day"),
        (
            base.replace(
                "duration_min = 4320.0\ndt_min = 1.0\nsample_period_min = 5.0",
                "duration_min = 4200.0\ndt_min = 7.0\nsample_period_min = 35.0",
            ),
            "dt_min",
            "divides a day",
        ),
        (base.replace("jitter_sd_min = 20.0", "jitter_sd_min = -1.0"), "meal_plan[1].jitter_sd_min", "0"),
        (base.replace("size_cv = 0.25", "size_cv = 1.5"), "meal_plan[1].size_cv", "[0, 1]"),
        (base.replace("skip_probability = 0.5", "skip_probability = nan"), "meal_plan[2].skip_probability", "[0, 1]"),
        (base.replace("carbs_g = 20.0", "carbs_g = 5000.0"), "meal_plan[2].carbs_g", "1000"),
        (base.replace("size_cv = 0.3", "size_sd = 0.3"), "size_sd", "unknown field"),
        (format!("{HEAD}{many}"), "meal_plan", "at most 48"),
    ];
    for (text, field, says) in cases {
        let e = rejected(&text);
        assert!(e.contains("bad.toml") && e.contains(field) && e.contains(says), "{field}: {e}");
    }
    // announced plan meals with no controller that doses for them: a warning
    let t = trial(&format!("{}{PLAN}", HEAD.split("[[cohorts]]\nsubject = 2").next().unwrap()));
    assert!(t.warnings.iter().any(|w| w.contains("announced")), "{:?}", t.warnings);
}
