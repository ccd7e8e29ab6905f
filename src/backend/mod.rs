//! The backends that run a loop's lanes: `cpu` (rayon over blocks of lanes, the reference) and
//! `gpu` (wgpu: the WGSL kernel assembled from the parts, one invocation per lane).

pub mod cpu;
pub mod gpu;
