//! aptrial: in-silico trials of artificial-pancreas controllers on virtual patients, simulated
//! lane by lane in lockstep, on the CPU or a GPU.
//!
//! Data flow, one folder per stage: a trial file is resolved into a [`trial::Trial`]; each
//! cohort's loop is made of [`parts`] (model, sensor, pump, controller); [`sim`] draws each
//! lane and holds what the engines share (precision, schedule, outcomes, the per-lane kernel
//! functions); a [`backend`] (cpu or gpu) integrates the lanes; [`metrics`] turns accumulators
//! into clinical statistics; [`report`] writes and prints them. [`analysis`] linearizes and
//! certifies a loop, [`design`] designs the paper's gains; [`run`] drives a run end to end.
//! ARCHITECTURE.md has the whole picture.

// No function over clippy.toml's `too-many-lines-threshold` (120 lines).
#![warn(clippy::too_many_lines)]

pub mod analysis;
pub mod backend;
pub mod bench;
pub mod cli;
pub mod design;
pub mod error;
pub mod identify;
pub mod interrupt;
pub mod merge;
pub mod metrics;
pub mod parts;
pub mod report;
pub mod run;
pub mod shard;
pub mod sim;
pub mod stream;
pub mod study;
pub mod trial;
pub mod tune;

pub use error::{Error, GpuError, Result, TrialError};
