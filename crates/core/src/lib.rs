//! aptrial's core: numbers, random streams, declared fields, the loop's parts, the resolved
//! trial, the per-lane kernel the engines share, the CPU engine, the metrics, the RK4 stability
//! check and the contraction certificates. Nothing here knows of the GPU, of files beyond the
//! atomic-write primitives, or of the command line (ARCHITECTURE.md, "Layers").

pub mod analysis;
pub mod backend;
pub mod error;
pub mod files;
pub mod interrupt;
pub mod metrics;
pub mod parts;
pub mod sim;
pub mod trial;

pub use error::{Error, GpuError, Result, TrialError};
