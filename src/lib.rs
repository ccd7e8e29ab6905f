//! aptrial: in-silico trials of an observer-based artificial-pancreas controller on the
//! identifiable virtual patient model, simulated lane by lane in lockstep.
//!
//! Data flow: a trial file is resolved into a [`trial::Trial`]; [`sampling`] draws each lane's
//! parameters; [`engine`] integrates the lanes with the [`kernel`]; [`metrics`] and [`stats`]
//! turn accumulators into clinical statistics; [`output`] and [`report`] write and print them.
//! ARCHITECTURE.md has the whole picture.

pub mod bands;
pub mod bench;
pub mod contraction;
pub mod dual;
pub mod engine;
pub mod error;
pub mod files;
pub mod gpu;
pub mod html;
pub mod interrupt;
pub mod kernel;
pub mod metrics;
pub mod model;
pub mod output;
pub mod parts;
pub mod plots;
pub mod real;
pub mod report;
pub mod run;
pub mod sampling;
pub mod stability;
pub mod stats;
pub mod subjects;
pub mod trial;

pub use error::{Error, GpuError, Result, TrialError};
