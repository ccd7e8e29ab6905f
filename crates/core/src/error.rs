//! The library's typed errors. Bad input (exit code 2) is kept apart from failures while running
//! or writing results (exit code 1).

use std::path::PathBuf;
use thiserror::Error;

/// A trial file that can't be used, with the file, the field and what was expected.
#[derive(Debug, Error)]
pub enum TrialError {
    #[error("{path}: can't read the trial file: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    /// A TOML syntax error, an unknown or missing key or a wrong type, as toml reports it.
    #[error("{path}:{line}:{column}: {message}")]
    Parse { path: PathBuf, line: usize, column: usize, message: String },
    /// A value that parses but is not allowed.
    #[error("{path}: {field}: {message}")]
    Invalid { path: PathBuf, field: String, message: String },
}

/// A failure of the GPU backend (exit code 1): no adapter, a missing feature, or an error the
/// device reported while running. `adapter` is the adapter's label, `what` the step it failed in.
#[derive(Debug, Error)]
pub enum GpuError {
    #[error("no GPU adapter found: {hint}")]
    NoAdapter { hint: String },
    #[error(
        "{adapter}: the adapter has no 64-bit float shaders (SHADER_F64); use --precision f32 on the GPU, or --backend cpu for f64"
    )]
    NoF64 { adapter: String },
    #[error("{adapter}: can't open the device: {message}")]
    RequestDevice { adapter: String, message: String },
    #[error("{adapter}: out of GPU memory while {what}: {message}")]
    OutOfMemory { adapter: String, what: String, message: String },
    #[error("{adapter}: the device rejected {what}: {message}")]
    Validation { adapter: String, what: String, message: String },
    #[error("{adapter}: device lost while {what}: {message}")]
    DeviceLost { adapter: String, what: String, message: String },
    #[error("{adapter}: {what} failed: {message}")]
    Internal { adapter: String, what: String, message: String },
    #[error("{adapter}: {message}")]
    TooSmall { adapter: String, message: String },
}

/// Anything that can go wrong in the library.
#[derive(Debug, Error)]
pub enum Error {
    #[error(transparent)]
    Trial(#[from] TrialError),
    /// A command-line value that is not allowed (like a bad trial field, exit code 2).
    #[error("{option}: {message}")]
    Usage { option: String, message: String },
    #[error("can't write {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    /// An output folder (`--out`) that exists and is not a folder.
    #[error("{path}: not a folder; expected an output folder (it is created if missing)")]
    NotAFolder { path: PathBuf },
    #[error("can't set up {threads} worker threads: {message}")]
    Threads { threads: usize, message: String },
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// A plot that could not be drawn or rasterized.
    #[error("can't draw {plot}: {message}")]
    Plot { plot: String, message: String },
    /// A checked invariant that failed (a defect, reported instead of writing wrong results).
    #[error("internal error: {what}; nothing was written")]
    Internal { what: String },
    /// `aptrial design` found no certified gains that pass the tuning cohort's safety constraints.
    #[error("{cohort}: {message}")]
    Design { cohort: String, message: String },
    /// `aptrial tune` found no certified candidate that meets the constraints.
    #[error("{cohort}: {message}")]
    Tune { cohort: String, message: String },
    /// A results folder (`aptrial report DIR`) that is missing a file or holds one that can't be
    /// read: bad input, exit code 2.
    #[error("{path}: {message}")]
    Results { path: PathBuf, message: String },
    /// A study file (`aptrial study`) with a bad field or entry: bad input, exit code 2.
    #[error("{path}: {field}: {message}")]
    Study { path: PathBuf, field: String, message: String },
}

impl Error {
    /// The process exit code for this error: 2 for bad input, 1 for a run-time failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Trial(_) | Error::Usage { .. } | Error::Results { .. } | Error::Study { .. } => 2,
            Error::Write { .. }
            | Error::NotAFolder { .. }
            | Error::Internal { .. }
            | Error::Threads { .. }
            | Error::Gpu(_)
            | Error::Plot { .. }
            | Error::Design { .. }
            | Error::Tune { .. } => 1,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// A number for a message: as written for ordinary magnitudes, in exponent form when it is huge
/// or tiny, so 1e300 prints as `1e300`, not as 301 digits.
pub fn num(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-6..1e9).contains(&v.abs()) { format!("{v:e}") } else { format!("{v}") }
}
