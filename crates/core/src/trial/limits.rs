//! The bounds of every size and magnitude a user can type (trial fields and command-line
//! options), in one place: validation checks against these before anything runs, and
//! trials/README.md lists them.

/// Steps of one lane: counts are accumulated in the kernel's precision, and f32 counts exactly up
/// to 2^24.
pub const MAX_STEPS: usize = 1 << 24;
/// Lanes of one trial, all cohorts together (a cohort's lane index is a 32-bit counter of its
/// random draws on both backends). A trial of more than [`MAX_RUN_LANES`] runs as shards.
pub const MAX_TOTAL_LANES: usize = 1_000_000_000;
/// Lanes of one run (a whole trial, or one shard of it), all cohorts together: `aptrial run`
/// streams them (about 600 MB at this bound), but an in-memory run (`run::run_on`) holds about
/// 600 bytes per lane, some 6 GB at this bound.
pub const MAX_RUN_LANES: usize = 10_000_000;
/// Cohorts in one trial: each holds its histograms (up to 8 MB) for the plots.
pub const MAX_COHORTS: usize = 100;
/// Meals in one trial.
pub const MAX_MEALS: usize = 1000;
/// Meals in a daily plan (`[[meal_plan]]`).
pub const MAX_PLAN_MEALS: usize = 48;
/// A plan meal's time jitter (standard deviation and clamp), minutes.
pub const MAX_JITTER_SD_MIN: f64 = 240.0;
pub const MAX_SHIFT_MIN: f64 = 720.0;
/// Minutes in a day: the meal plan's and the daily metrics' period.
pub const DAY_MIN: f64 = 1440.0;
/// Characters of the trial's `name` (a folder name under `results/`) and of a cohort's `label`.
pub const MAX_NAME_CHARS: usize = 100;
/// Characters of free text: the description and the reference's source and note.
pub const MAX_TEXT_CHARS: usize = 10_000;
/// Worker threads (`--threads`).
pub const MAX_THREADS: usize = 1024;
/// Samples kept for traces (`--traces`), all traced lanes together (48 bytes each in memory).
pub const MAX_TRACED_SAMPLES: usize = 20_000_000;
/// Lanes per cohort a trial file may ask to trace (`traced_lanes`; `--traces` is bounded by
/// [`MAX_TRACED_SAMPLES`] alone).
pub const MAX_TRACED_LANES: usize = 1000;
/// Lanes of `aptrial design`'s tuning cohort per candidate (15 candidates per cohort).
pub const MAX_TUNING_LANES: usize = 100_000;
/// Gain sets of one `observer_feedback_sets` cohort (a generation of `aptrial tune`).
pub const MAX_GAIN_SETS: usize = 4096;
/// Shards of one trial (`--shard I/N`, `aptrial merge`): 10^3 shards are the documented scale,
/// and each shard folder is opened once by a merge.
pub const MAX_SHARDS: usize = 100_000;
/// Runs of one configuration in `aptrial bench`.
pub const MAX_BENCH_REPEAT: usize = 100;
/// The largest seed: a TOML integer is a signed 64-bit number, so `--seed` takes what the file can.
pub const MAX_SEED: u64 = i64::MAX as u64;

/// Time step, min: [MIN_DT_MIN, MAX_DT_MIN].
pub const MIN_DT_MIN: f64 = 1e-4;
pub const MAX_DT_MIN: f64 = 60.0;
/// Glucose target, mg/dL.
pub const TARGET_RANGE_MG_DL: (f64, f64) = (40.0, 400.0);
/// Pump maximum, U/h (the fastest bolus of real pumps is about 90 U/h).
pub const MAX_PUMP_U_PER_H: f64 = 1000.0;
/// One meal, g of carbohydrate.
pub const MAX_CARBS_G: f64 = 1000.0;
/// Gut time-to-maximum, min.
pub const MAX_TMAX_MIN: f64 = 1000.0;
/// Insulin states' initial values: x2 in 1/min, x3 and x4 in µU/mL.
pub const MAX_X2_PER_MIN: f64 = 10.0;
pub const MAX_INSULIN_UU_ML: f64 = 10_000.0;
/// Inline parameters: the rates p1, p2, p4, p5 (1/min), p3 (1/min² per µU/mL), p6 ((µU/mL)/µU),
/// EGP (mg/dL/min) and VG (dL).
pub const MAX_RATE_PER_MIN: f64 = 10.0;
pub const MAX_P3: f64 = 1.0;
pub const MAX_P6: f64 = 1.0;
pub const MAX_EGP_MG_DL_PER_MIN: f64 = 100.0;
pub const VG_RANGE_DL: (f64, f64) = (1.0, 10_000.0);
/// Gains, in absolute value: observer (l1 in 1/min, l2..l4 per mg/dL) and controller (µU/min per
/// state unit; the shipped ones reach 1.2e8).
pub const MAX_OBSERVER_GAIN: f64 = 1e6;
pub const MAX_CONTROLLER_GAIN: f64 = 1e12;
/// A recorded certificate's rates, 1/min, in absolute value.
pub const MAX_RATE_ABS_PER_MIN: f64 = 1e3;
/// Published reference values, in absolute value.
pub const MAX_REFERENCE_ABS: f64 = 1e6;
/// `--gpu-dispatch-ms`.
pub const MAX_DISPATCH_MS: f64 = 600_000.0;
/// `--gpu-max-body-steps`: the kernel's unrolled bodies are 1 to 5 steps.
pub const MAX_BODY_STEPS: u32 = 5;
/// The largest bolus a controller may give or a pump step by, U.
pub const MAX_BOLUS_U: f64 = 100.0;
/// `[circadian]`: the sinusoid's relative amplitude, the points' factors, the points, the
/// relative standard deviation of a lane's amplitude.
pub const MAX_CIRCADIAN_AMPLITUDE: f64 = 0.9;
pub const CIRCADIAN_FACTOR_RANGE: (f64, f64) = (0.1, 3.0);
pub const MAX_CIRCADIAN_POINTS: usize = 96;
pub const MAX_CIRCADIAN_AMPLITUDE_CV: f64 = 1.0;
