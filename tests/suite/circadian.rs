//! Circadian insulin sensitivity (`[circadian]`, `trial::circadian`, `sim::circadian`): the
//! profile's closed forms; a constant profile is the model's sensitivity scaled (bit for bit); a
//! lane's run is an independent RK4 of the IVP model with SI(t) (the factor at each step's middle
//! and its lane's amplitude scale, written out here from docs/MODEL.md); the lanes' scales have
//! the stated spread; lane k is the same patient whatever the lane count, dispatch length and
//! backend; bad profiles are named. The Hovorka model's circadian run against its own
//! independent RK4 is in tests/suite/hovorka.rs.

use crate::common::{rejected, trial};
use aptrial::backend::gpu::Chunking;
use aptrial::parts::units::UU_PER_MIN_PER_U_PER_H;
use aptrial::run::{Backend, RunOptions, RunResult, run};
use aptrial::sim::circadian::CircadianTable;
use aptrial::sim::{Precision, Recording, random};
use aptrial::trial::Trial;
use aptrial::trial::circadian::{Circadian, Profile};

/// Two days of one IVP patient (subject 1, no variability, its insulin states started at fixed
/// values), open loop at 1 U/h, two meals a day.
const HEAD: &str = r#"
name = "circadian"
seed = 5
duration_min = 2880.0
dt_min = 1.0
sample_period_min = 5.0
[[meals]]
time_min = 420.0
carbs_g = 50.0
[[meals]]
time_min = 1140.0
carbs_g = 70.0
[[meals]]
time_min = 1860.0
carbs_g = 50.0
[initial]
x1_mg_dl = 140.0
x2_per_min = 0.01
x3_uU_ml = 10.0
x4_uU_ml = 10.0
"#;

const COHORT: &str = r#"
[[cohorts]]
subject = 1
lanes = LANES
target_mg_dl = 120.0
u_max_u_per_h = 10.0
[cohorts.controller]
kind = "basal"
rate_u_per_h = 1.0
"#;

/// A dawn-phenomenon profile: least sensitive before breakfast, most in the afternoon.
const DAWN: &str = r#"
[circadian]
amplitude_cv = 0.4
points = [
    { time_min = 0.0, factor = 1.0 },
    { time_min = 300.0, factor = 0.6 },
    { time_min = 480.0, factor = 0.75 },
    { time_min = 840.0, factor = 1.3 },
    { time_min = 1200.0, factor = 1.1 },
]
"#;

fn ivp(lanes: usize, extra: &str) -> Trial {
    trial(&format!("{HEAD}{extra}{}", COHORT.replace("LANES", &lanes.to_string())))
}

fn on(t: &Trial, backend: Backend, p: Precision, chunking: Chunking, traces: usize) -> RunResult {
    let opts = RunOptions {
        threads: Some(2),
        chunking,
        recording: Recording { bands: false, traces },
        ..RunOptions::new(backend, p)
    };
    match backend {
        Backend::Gpu => aptrial::run::run_on(t, &crate::gpu::gpu_engine(p).unwrap(), &opts).unwrap(),
        _ => run(t, &opts).unwrap(),
    }
}

fn cpu(t: &Trial, traces: usize) -> RunResult {
    on(t, Backend::Cpu, Precision::F64, Chunking::default(), traces)
}

#[test]
fn the_profiles_closed_forms() {
    let sin = Circadian { profile: Profile::Sinusoid { amplitude: 0.3, peak_time_min: 960.0 }, amplitude_cv: 0.0 };
    for (t, want) in [(960.0, 1.3), (960.0 - 720.0, 0.7), (960.0 + 360.0, 1.0), (960.0 + 1440.0, 1.3), (600.0, 1.0)] {
        assert!((sin.profile_at(t) - want).abs() < 1e-12, "sinusoid at {t}: {}", sin.profile_at(t));
    }
    let pts = vec![(60.0, 0.8), (600.0, 1.2), (1200.0, 1.0)];
    let pw = Circadian { profile: Profile::Points(pts), amplitude_cv: 0.0 };
    for (t, want) in [
        (60.0, 0.8),
        (600.0, 1.2),
        (330.0, 1.0),
        (900.0, 1.1),
        (1200.0, 1.0),
        // across midnight: 1200 → 60 + 1440 is 300 min from 1.0 to 0.8
        (1320.0, 1.0 - 0.2 * 120.0 / 300.0),
        (0.0, 1.0 - 0.2 * 240.0 / 300.0),
        (1440.0 + 330.0, 1.0),
    ] {
        assert!((pw.profile_at(t) - want).abs() < 1e-12, "points at {t}: {} vs {want}", pw.profile_at(t));
    }
    assert_eq!(pw.profile_range(), (0.8, 1.2));
    let one = Circadian { profile: Profile::Points(vec![(300.0, 1.25)]), amplitude_cv: 0.0 };
    assert!([0.0, 299.0, 300.0, 1439.0].iter().all(|&t| one.profile_at(t) == 1.25));
    // the engines' table: p − 1 at each step's middle, a day of steps
    let t = ivp(1, "[circadian]\namplitude = 0.3\npeak_time_min = 960.0\n");
    let table = CircadianTable::new(&t).unwrap();
    assert_eq!((table.dev.len(), table.steps_per_day), (1440, 1440));
    for j in [0usize, 959, 960, 1439] {
        let want = 0.3 * (std::f64::consts::TAU * (j as f64 + 0.5 - 960.0) / 1440.0).cos();
        assert!((table.dev[j] - want).abs() < 1e-15, "step {j}");
    }
    assert!(CircadianTable::new(&ivp(1, "")).is_none());
}

/// Subject 1's parameters written inline, with p3 (SI = p3/p2) times `k`.
fn inline_params(k: f64) -> String {
    let p = aptrial::parts::model::ivp::subjects::get(1).unwrap().params;
    format!(
        "[cohorts.params]\np1 = {:?}\np2 = {:?}\np3 = {:?}\np4 = {:?}\np5 = {:?}\np6 = {:?}\negp_mg_dl_per_min = {:?}\n\
         vg_dl = {:?}\n",
        p.p1,
        p.p2,
        p.p3 * k,
        p.p4,
        p.p5,
        p.p6,
        p.egp,
        p.vg_dl
    )
}

#[test]
fn a_constant_profile_is_the_models_sensitivity_scaled() {
    let cohort = COHORT.replace("LANES", "1").replace("subject = 1\n", "");
    let scaled = trial(&format!("{HEAD}{cohort}{}", inline_params(1.25)));
    let circ = trial(&format!(
        "{HEAD}[circadian]\npoints = [{{ time_min = 0.0, factor = 1.25 }}]\n{cohort}{}",
        inline_params(1.0)
    ));
    let plain = trial(&format!("{HEAD}{cohort}{}", inline_params(1.0)));
    let (a, b, c) = (cpu(&scaled, 0), cpu(&circ, 0), cpu(&plain, 0));
    let (a, b, c) = (&a.cohorts[0], &b.cohorts[0], &c.cohorts[0]);
    assert_eq!(a.outcomes[0].acc.to_array(), b.outcomes[0].acc.to_array());
    assert_eq!(a.final_state(0), b.final_state(0));
    // and it is not the unscaled patient
    assert!(
        c.outcomes[0].acc.s1 > a.outcomes[0].acc.s1 + 100.0,
        "{} vs {}",
        c.outcomes[0].acc.s1,
        a.outcomes[0].acc.s1
    );
}

/// docs/MODEL.md's IVP right-hand side, with SI(t) as p3 · factor.
fn ivp_rhs(p: &aptrial::parts::model::ivp::params::Params, tmax: f64, f: f64, x: &[f64; 6], u: f64) -> [f64; 6] {
    let [x1, x2, x3, x4, d1, d2] = *x;
    [
        -(p.p1 + x2) * x1 + p.egp + d2 / tmax,
        -p.p2 * x2 + p.p3 * f * x3,
        p.p4 * (x4 - x3),
        -p.p5 * x4 + p.p6 * u,
        -d1 / tmax,
        (d1 - d2) / tmax,
    ]
}

/// docs/MODEL.md's dawn profile above, interpolated here on its own.
fn dawn(t: f64) -> f64 {
    let pts = [(0.0, 1.0), (300.0, 0.6), (480.0, 0.75), (840.0, 1.3), (1200.0, 1.1), (1440.0, 1.0)];
    let t = t % 1440.0;
    let j = pts.iter().rposition(|&(a, _)| a <= t).unwrap();
    let ((ta, fa), (tb, fb)) = (pts[j], pts[j + 1]);
    fa + (fb - fa) * (t - ta) / (tb - ta)
}

#[test]
fn a_lanes_run_is_an_independent_rk4_with_its_circadian_sensitivity() {
    let lanes = 4;
    let t = ivp(lanes, DAWN);
    let r = cpu(&t, lanes);
    let c = &r.cohorts[0];
    let j = c.trace_names.iter().position(|n| n == "x1_mg_dl").unwrap();
    let p = aptrial::parts::model::ivp::subjects::get(1).unwrap().params;
    let (tmax, gain) = (t.meal_model.tmax_min, p.meal_gain(t.meal_model.bioavailability));
    let u = UU_PER_MIN_PER_U_PER_H;
    let mut spread = (f64::MAX, 0.0f64);
    for lane in 0..lanes {
        let z = random::normal_f64(t.seed, 0, lane, random::CIRCADIAN, 0);
        let scale = (1.0 + 0.4 * z).max(0.0);
        spread = (spread.0.min(scale), spread.1.max(scale));
        let got: Vec<f64> = c.traces[lane].samples().map(|s| s[j]).collect();
        let mut x = [140.0, 0.01, 10.0, 10.0, 0.0, 0.0];
        let mut want = Vec::new();
        for n in 0..t.steps {
            if let Some(m) = t.meals.iter().find(|m| m.step == n) {
                x[4] += m.carbs_g * gain;
            }
            if n % 5 == 0 {
                want.push(x[0]);
            }
            let f = (1.0 + scale * (dawn(n as f64 + 0.5) - 1.0)).max(0.0);
            let rhs = |y: &[f64; 6]| ivp_rhs(&p, tmax, f, y, u);
            x = crate::common::rk4_step(rhs, &x, 1.0);
        }
        assert_eq!(got.len(), want.len());
        let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs() / b).fold(0.0, f64::max);
        eprintln!("lane {lane}: scale {scale:.3}, worst relative difference {worst:e}");
        assert!(worst <= 1e-10, "lane {lane}: {worst}");
    }
    assert!(spread.1 - spread.0 > 0.2, "the lanes' scales should differ: {spread:?}");
    // the profile moves glucose: the same patient without it ends elsewhere
    let plain = cpu(&ivp(1, ""), 0);
    let (a, b) = (plain.cohorts[0].outcomes[0].acc.s1, c.outcomes[0].acc.s1);
    assert!((a - b).abs() > 100.0, "{a} vs {b}");
}

/// The standard normal's density φ and (by Simpson's rule of φ) its distribution function Φ, for
/// the truncated scale's moments.
fn phi(x: f64) -> f64 {
    (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

fn big_phi(x: f64) -> f64 {
    // Simpson's rule of φ from 0 to x, 2000 panels
    let n = 2000;
    let h = x / n as f64;
    let s: f64 = (0..=n)
        .map(|i| {
            phi(i as f64 * h)
                * if i == 0 || i == n {
                    1.0
                } else if i % 2 == 1 {
                    4.0
                } else {
                    2.0
                }
        })
        .sum();
    0.5 + s * h / 3.0
}

#[test]
fn the_lanes_amplitude_scales_have_the_stated_spread() {
    let cv = 0.8;
    let t = ivp(1, "[circadian]\namplitude = 0.3\namplitude_cv = 0.8\n");
    let table = CircadianTable::new(&t).unwrap();
    let key = random::key(t.seed);
    let n = 40_000;
    let s: Vec<f64> = (0..n).map(|k| table.lane_scale(key, 0, k)).collect();
    // s = max(0, 1 + cv z): with a = 1/cv, E s = Φ(a) + cv φ(a), E s² = (1 + cv²) Φ(a) + cv φ(a),
    // P(s = 0) = 1 − Φ(a)
    let a = 1.0 / cv;
    let mean = big_phi(a) + cv * phi(a);
    let m2 = (1.0 + cv * cv) * big_phi(a) + cv * phi(a);
    let sd = (m2 - mean * mean).sqrt();
    let nf = n as f64;
    let got_mean = s.iter().sum::<f64>() / nf;
    let got_sd = (s.iter().map(|v| (v - got_mean).powi(2)).sum::<f64>() / (nf - 1.0)).sqrt();
    let zero = s.iter().filter(|&&v| v == 0.0).count() as f64 / nf;
    eprintln!("mean {got_mean:.4} ({mean:.4}), sd {got_sd:.4} ({sd:.4}), zero {zero:.4} ({:.4})", 1.0 - big_phi(a));
    assert!((got_mean - mean).abs() <= 4.0 * sd / nf.sqrt());
    assert!((got_sd - sd).abs() <= 0.02 * sd);
    let pz = 1.0 - big_phi(a);
    assert!((zero - pz).abs() <= 4.0 * (pz * (1.0 - pz) / nf).sqrt());
}

/// An IVP cohort (the paper's controller) and a Hovorka population (PID)
/// under the dawn profile, with a jittered meal plan besides.
fn mixed(lanes: usize) -> Trial {
    let text = format!(
        "{}{DAWN}\n\
         [[meal_plan]]\ntime_min = 720.0\ncarbs_g = 40.0\njitter_sd_min = 30.0\n\
         [[cohorts]]\nsubject = 2\nlanes = {lanes}\ntarget_mg_dl = 120.0\nu_max_u_per_h = 10.0\n\
         observer_gains = [-0.02, 0.0001, 0.0, 0.0]\ncontroller_gains = [400.0, -10000000.0, -3000.0, -3000.0]\n\
         [[cohorts]]\nsubject = 1\nlanes = {lanes}\ntarget_mg_dl = 120.0\nu_max_u_per_h = 10.0\n\
         [cohorts.model]\nkind = \"hovorka\"\nparameters = \"population\"\n\
         [cohorts.controller]\nkind = \"pid\"\nkp = 20.0\nki = 0.02\nkd = 300.0\n",
        HEAD.replace("[initial]\nx1_mg_dl = 140.0\nx2_per_min = 0.01\nx3_uU_ml = 10.0\nx4_uU_ml = 10.0\n", "")
    );
    trial(&text)
}

#[test]
fn lane_k_is_one_patient_for_any_lane_count_dispatch_and_backend() {
    let t = mixed(24);
    let all = cpu(&t, 0);
    let few = cpu(&mixed(5), 0);
    crate::common::assert_same_first_lanes(&all, &few, 5);
    if crate::gpu::gpu_engine(Precision::F64).is_none() {
        return;
    }
    crate::common::assert_gpu_equals_cpu(&t, &all, |t: &Trial, b, p, ch| on(t, b, p, ch, 0));
}

#[test]
fn bad_profiles_are_named() {
    let base = format!("{HEAD}{DAWN}{}", COHORT.replace("LANES", "2"));
    let sin = format!("{HEAD}[circadian]\namplitude = 0.3\npeak_time_min = 960.0\n{}", COHORT.replace("LANES", "2"));
    let many: String = (0..97).map(|i| format!("{{ time_min = {}.0, factor = 1.0 }}, ", i * 14)).collect();
    let cases = [
        (base.replace("time_min = 480.0", "time_min = 200.0"), "circadian.points[2].time_min", "increasing"),
        (base.replace("time_min = 1200.0", "time_min = 1440.0"), "circadian.points[4].time_min", "[0, 1440)"),
        (base.replace("factor = 0.6", "factor = 0.0"), "circadian.points[1].factor", "[0.1, 3]"),
        (base.replace("factor = 1.3", "factor = nan"), "circadian.points[3].factor", "[0.1, 3]"),
        (base.replace("amplitude_cv = 0.4", "amplitude_cv = 1.5"), "circadian.amplitude_cv", "[0, 1]"),
        (base.replace("amplitude_cv = 0.4", "amplitude = 0.2"), "circadian", "not both"),
        (base.replace("amplitude_cv = 0.4", "peak_time_min = 60.0"), "circadian.peak_time_min", "amplitude"),
        (format!("{HEAD}[circadian]\namplitude_cv = 0.2\n{}", COHORT.replace("LANES", "2")), "circadian", "a profile"),
        (format!("{HEAD}[circadian]\npoints = []\n{}", COHORT.replace("LANES", "2")), "circadian.points", "1 to 96"),
        (
            format!("{HEAD}[circadian]\npoints = [{many}]\n{}", COHORT.replace("LANES", "2")),
            "circadian.points",
            "1 to 96",
        ),
        (sin.replace("amplitude = 0.3", "amplitude = 0.95"), "circadian.amplitude", "[0, 0.9]"),
        (sin.replace("peak_time_min = 960.0", "peak_time_min = -1.0"), "circadian.peak_time_min", "[0, 1440)"),
        (
            format!(
                "name = \"c\"\nseed = 1\nduration_min = 2877.0\ndt_min = 7.0\nsample_period_min = 14.0\n\
                 [circadian]\namplitude = 0.3\n{}",
                COHORT.replace("LANES", "2")
            ),
            "dt_min",
            "divides a day",
        ),
        (sin.replace("peak_time_min", "peak_min"), "peak_min", "unknown field"),
    ];
    for (text, field, what) in cases {
        let e = rejected(&text);
        assert!(e.contains(field) && e.contains(what), "{field} / {what}: {e}");
        assert!(e.contains("bad.toml"), "{e}");
    }
}
