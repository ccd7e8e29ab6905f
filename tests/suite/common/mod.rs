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
