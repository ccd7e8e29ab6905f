//! Running trials and their results: the one run driver (`driver`) and its sinks (`run`, in
//! memory; `stream`, to files as it goes), the outputs (`report`), shards and their merge, and
//! studies. Above the engines
//! (`aptrial-core`'s CPU, `aptrial-gpu`), below the analyses and the command line.

use aptrial_core::{analysis, error, files, metrics, parts, sim, trial};

/// Both engines, under the paths the drivers use.
mod backend {
    pub use aptrial_core::backend::cpu;
    pub use aptrial_gpu::backend::gpu;
}

pub mod driver;
pub mod merge;
pub mod report;
pub mod run;
pub mod shard;
pub mod stream;
pub mod study;
