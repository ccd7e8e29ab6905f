//! aptrial's GPU engine: the WGSL kernel assembled from the parts' modules, its buffer layout,
//! the run plan and the executor on wgpu. Above `aptrial-core`, below the drivers.

use aptrial_core::{error, metrics, parts, sim, trial};

pub mod backend {
    //! The GPU backend (`gpu`).
    pub mod gpu;
}
