//! Shared test helpers: a small base trial, resolution from text, the binary.
#![allow(dead_code)]

use aptrial::trial::{Overrides, Trial};
use std::path::Path;
use std::process::{Command, Output};

/// Runs the `aptrial` binary with `args` and waits for it.
pub fn aptrial(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_aptrial")).args(args).output().unwrap()
}

/// A small valid trial: subject 1, scenario-2C variability, one meal.
pub const BASE: &str = r#"
name = "base"
seed = 7
duration_min = 1440.0
dt_min = 1.0
sample_period_min = 5.0
[[meals]]
time_min = 10.0
carbs_g = 75.0
[variability]
p1 = 0.3
p2 = 0.3
p3 = 0.3
p4 = 0.3
p5 = 0.3
[[cohorts]]
subject = 1
lanes = 20
target_mg_dl = 120.0
u_max_u_per_h = 10.0
observer_gains = [-0.02, 0.0001, 0.0, 0.0]
controller_gains = [400.0, -10000000.0, -3000.0, -3000.0]
"#;

/// BASE with `lanes` lanes made to run away: an insulin effect x2(0) drawn up to 6 /min (RK4's
/// step at dt = 1 min is unstable past about 2.8 /min), a huge glucose gain with a 1000 U/h pump
/// and a 150 g meal, so glucose is driven through zero on some lanes.
pub fn runaway(lanes: usize) -> String {
    BASE.replace("controller_gains = [400.0, -10000000.0, -3000.0, -3000.0]", "controller_gains = [1e7, 0.0, 0.0, 0.0]")
        .replace("[variability]", "[initial]\nx2_per_min = { uniform = [0.0, 6.0] }\n[variability]")
        .replace("u_max_u_per_h = 10.0", "u_max_u_per_h = 1000.0")
        .replace("carbs_g = 75.0", "carbs_g = 150.0")
        .replace("lanes = 20", &format!("lanes = {lanes}"))
}

pub fn trial(text: &str) -> Trial {
    trial_with(text, Overrides::default())
}

pub fn trial_with(text: &str, ov: Overrides) -> Trial {
    match Trial::from_toml(Path::new("test.toml"), text, &ov) {
        Ok(t) => t,
        Err(e) => panic!("{e}"),
    }
}

/// The shipped trial file `trials/<name>`.
pub fn shipped(name: &str) -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("trials").join(name)).unwrap()
}

/// The error of a trial text that must be refused (read as `bad.toml`).
pub fn rejected(text: &str) -> String {
    match Trial::from_toml(Path::new("bad.toml"), text, &Overrides::default()) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

/// The first `lanes` lanes of each cohort of `few` (a run of the same trial with fewer lanes)
/// are those of `all` bit for bit: their accumulators and final states.
pub fn assert_same_first_lanes(all: &aptrial::run::RunResult, few: &aptrial::run::RunResult, lanes: usize) {
    for (a, b) in all.cohorts.iter().zip(&few.cohorts) {
        for k in 0..lanes {
            assert_eq!(a.outcomes[k].acc.to_array(), b.outcomes[k].acc.to_array(), "lane {k}");
            assert_eq!(a.final_state(k), b.final_state(k), "lane {k}");
        }
    }
}

/// Every lane of trial `t` on the GPU against the CPU, in whole-trial and 97-step dispatches
/// (meals and days fall across their ends; what a lane carries is found again at each start):
/// in f64 the same divergence and counts, mean glucose and final states to 1e-10; in f32 the mean
/// glucose within 0.5 mg/dL on at least 90 % of the lanes (a draw at a rounding boundary may
/// fall one step from where f64 puts it). `cpu64` is the trial's CPU f64 run; `on` runs it on a
/// backend in a precision with a chunking.
pub fn assert_gpu_equals_cpu(
    t: &Trial,
    cpu64: &aptrial::run::RunResult,
    on: impl Fn(
        &Trial,
        aptrial::run::Backend,
        aptrial::sim::Precision,
        aptrial::backend::gpu::Chunking,
    ) -> aptrial::run::RunResult,
) {
    use aptrial::backend::gpu::Chunking;
    use aptrial::run::Backend;
    use aptrial::sim::Precision;
    let lanes: usize = cpu64.cohorts.iter().map(|c| c.outcomes.len()).sum();
    for steps in [None, Some(97)] {
        let chunking = Chunking { max_steps_per_dispatch: steps, ..Chunking::default() };
        for p in [Precision::F64, Precision::F32] {
            let g = on(t, Backend::Gpu, p, chunking);
            let c = if p == Precision::F64 { cpu64.clone() } else { on(t, Backend::Cpu, p, Chunking::default()) };
            let mut close = 0;
            for (i, (gc, cc)) in g.cohorts.iter().zip(&c.cohorts).enumerate() {
                for (k, (a, b)) in gc.outcomes.iter().zip(&cc.outcomes).enumerate() {
                    let what = format!("{p:?} {steps:?} cohort {i} lane {k}");
                    assert_eq!(a.diverged_at_min, b.diverged_at_min, "{what}");
                    let (ma, mb) = (a.acc.s1 / a.acc.n, b.acc.s1 / b.acc.n);
                    if p == Precision::F64 {
                        assert_eq!([a.acc.n, a.acc.below70, a.acc.above180], [b.acc.n, b.acc.below70, b.acc.above180]);
                        assert!((ma - mb).abs() <= 1e-10 * 120.0, "{what}: {ma} vs {mb}");
                        for (x, y) in gc.final_state(k).iter().zip(cc.final_state(k)) {
                            assert!((x - y).abs() <= 1e-10 * y.abs().max(1e-3), "{what}: {x} vs {y}");
                        }
                    } else {
                        close += usize::from((ma - mb).abs() <= 0.5);
                    }
                }
            }
            if p == Precision::F32 {
                assert!(close * 10 >= 9 * lanes, "{steps:?}: {close} of {lanes} lanes close in f32");
            }
        }
    }
}

/// One classical RK4 step of x' = f(x) over `dt`, written plainly (the independent references'
/// integrator).
pub fn rk4_step<const N: usize>(f: impl Fn(&[f64; N]) -> [f64; N], x: &[f64; N], dt: f64) -> [f64; N] {
    let add = |a: &[f64; N], h: f64, k: &[f64; N]| -> [f64; N] { std::array::from_fn(|m| a[m] + h * k[m]) };
    let k1 = f(x);
    let k2 = f(&add(x, dt / 2.0, &k1));
    let k3 = f(&add(x, dt / 2.0, &k2));
    let k4 = f(&add(x, dt, &k3));
    std::array::from_fn(|m| x[m] + dt / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m]))
}

/// The controller's IVP model of cohort `c` (the tests' cohorts all have one).
pub fn model(c: &aptrial::trial::Cohort) -> aptrial::parts::controller::model::ControllerModel {
    *c.controller_model().expect("the cohort's controller has an IVP model")
}
