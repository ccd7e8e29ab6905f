//! The CPU backend, the reference: rayon over blocks of lanes, one pass per part function
//! (`cpu`). The GPU backend is its own crate, above this one (`aptrial-gpu`).

pub mod cpu;
