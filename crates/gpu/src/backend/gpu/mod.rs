//! The GPU backend: the WGSL kernel (`shaders/`) run through wgpu, one invocation per lane, the
//! host keeping the sampling and the aggregation. `layout` holds what host and shader share,
//! `bodies` generates the kernel's unrolled bodies and entry points, `adapter` finds and picks
//! adapters, `context` owns the device and runs chunks of lanes, `pacing` sizes its dispatches,
//! `run_plan` holds what a run's chunks and dispatches share, `binning` sets up the bin pass that
//! counts the histograms, `probe` runs the kernel's functions
//! one by one for the twin tests.

pub mod adapter;
pub mod binning;
pub mod bodies;
pub mod context;
pub mod layout;
pub mod pacing;
pub mod probe;
mod run_plan;

pub use adapter::{AdapterSummary, AutoChoice};
pub use context::{Chunking, Context, GpuStats};
