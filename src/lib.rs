//! aptrial: in-silico trials of artificial-pancreas controllers on virtual patients, simulated
//! lane by lane in lockstep, on the CPU or a GPU.
//!
//! This crate is the command line (`cli`) and the facade over the layers, each its own crate so
//! that no layer can import one above it (ARCHITECTURE.md, "Layers"):
//! `aptrial-core` (a trial file is resolved into a [`trial::Trial`]; each cohort's loop is made
//! of [`parts`]; [`sim`] draws each lane and holds the per-lane kernel; the CPU [`backend`];
//! [`metrics`]; [`analysis`] linearizes and certifies a loop), `aptrial-gpu` (the GPU backend),
//! `aptrial-run` ([`driver`] runs a trial into a sink: [`run`] keeps it in memory, [`stream`]
//! writes it; [`report`] writes and prints it, shards, [`merge`], [`study`]) and `aptrial-design` ([`design`], [`tune`], [`identify`]).

pub use aptrial_core::{analysis, error, files, interrupt, metrics, parts, sim, trial};
pub use aptrial_design::{design, identify, tune};
pub use aptrial_run::{driver, merge, report, run, shard, stream, study};

/// Both engines: the CPU's (`aptrial-core`) and the GPU's (`aptrial-gpu`).
pub mod backend {
    pub use aptrial_core::backend::cpu;
    pub use aptrial_gpu::backend::gpu;
}

pub mod bench;
pub mod cli;

pub use error::{Error, GpuError, Result, TrialError};
