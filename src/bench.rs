//! `aptrial bench`: whole-run throughput (sampling, integration, upload and readback, metrics)
//! of each available backend and precision on this machine, on a built-in or given trial.

use crate::backend::gpu::GpuStats;
use crate::error::Result;
use crate::run::{self, Backend, Engine, RunOptions};
use crate::sim::Precision;
use crate::trial::{Overrides, Trial};
use std::path::Path;
use std::time::Instant;

/// The built-in benchmark trial: scenario 2C (three cohorts, ±30 % on p1..p5, 24 h).
pub const BUILTIN_TRIAL: &str = include_str!("../trials/scenario2c.toml");

/// One measured configuration.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BenchRow {
    pub backend: Backend,
    pub precision: Precision,
    /// "2 threads" or the adapter's label.
    pub device: String,
    pub lanes: usize,
    pub steps: usize,
    /// Opening the device and compiling the kernel, s (0 on the CPU).
    pub setup_s: f64,
    /// The fastest of the repeated runs, s.
    pub best_s: f64,
    pub lane_steps_per_s: f64,
    pub patient_days_per_s: f64,
    /// Where the fastest run's time went, s: sampling, integration (on the GPU: upload, kernel
    /// and readback), metrics and statistics.
    pub sampling_s: f64,
    pub integration_s: f64,
    pub aggregation_s: f64,
    pub gpu: Option<GpuStats>,
}

/// The rows measured and notes on what was skipped and why.
pub struct Bench {
    pub rows: Vec<BenchRow>,
    pub notes: Vec<String>,
}

/// What to measure.
#[derive(Clone, Debug)]
pub struct BenchOptions<'a> {
    /// None = the CPU and, when an adapter exists, the GPU.
    pub backend: Option<Backend>,
    /// None = both.
    pub precision: Option<Precision>,
    pub lanes: usize,
    /// None = [`BUILTIN_TRIAL`].
    pub trial: Option<&'a Path>,
    /// Runs per configuration; the fastest counts.
    pub repeat: usize,
    pub threads: Option<usize>,
    /// Record the glucose and insulin histograms, as `aptrial run` does unless `--no-plots`.
    pub bands: bool,
    /// How the GPU backend splits and counts its work (`aptrial bench --gpu-*`).
    pub chunking: crate::backend::gpu::Chunking,
}

/// Runs the benchmark.
pub fn run(o: &BenchOptions) -> Result<Bench> {
    let BenchOptions { backend, precision, lanes, trial, repeat, threads, bands, chunking } = *o;
    let ov = Overrides { lanes: Some(lanes), seed: None };
    let t = match trial {
        Some(p) => Trial::load(p, &ov)?,
        None => Trial::from_toml(Path::new("<built-in scenario2c.toml>"), BUILTIN_TRIAL, &ov)?,
    };
    let backends = match backend {
        Some(b) => vec![(b, true)],
        None => vec![(Backend::Cpu, true), (Backend::Gpu, false)],
    };
    let precisions = precision.map_or(vec![Precision::F64, Precision::F32], |p| vec![p]);
    let mut out = Bench { rows: Vec::new(), notes: Vec::new() };
    for (b, required) in backends {
        for &p in &precisions {
            let t0 = Instant::now();
            let (engine, note) = match run::open(b, p) {
                Ok(e) => e,
                Err(e) if !required => {
                    out.notes.push(format!("{} {}: skipped: {e}", b.name(), p.name()));
                    continue;
                }
                Err(e) => return Err(e),
            };
            let setup_s = t0.elapsed().as_secs_f64();
            if let Some(n) = note {
                out.notes.push(format!("{} {}: {n}", b.name(), p.name()));
            }
            let mut opts = RunOptions { threads, check_certificates: false, chunking, ..RunOptions::new(b, p) };
            opts.recording.bands = bands;
            let mut fastest: Option<run::RunResult> = None;
            for _ in 0..repeat.max(1) {
                let r = run::run_on(&t, &engine, &opts)?;
                if fastest.as_ref().is_none_or(|f| r.wall_time_s < f.wall_time_s) {
                    fastest = Some(r);
                }
            }
            let Some(r) = fastest else { continue };
            let best = r.wall_time_s;
            let lane_steps = (t.total_lanes() * t.steps) as f64;
            let patient_days = t.total_lanes() as f64 * t.steps as f64 * t.dt_min / 1440.0;
            out.rows.push(BenchRow {
                backend: r.backend,
                precision: p,
                device: match (&engine, &r.adapter) {
                    (Engine::Gpu(_), Some(a)) => a.label(),
                    _ => format!("{} threads", r.threads),
                },
                lanes: t.total_lanes(),
                steps: t.steps,
                setup_s: if matches!(engine, Engine::Gpu(_)) { setup_s } else { 0.0 },
                best_s: best,
                lane_steps_per_s: lane_steps / best,
                patient_days_per_s: patient_days / best,
                sampling_s: r.sampling_time_s,
                integration_s: best - r.sampling_time_s - r.aggregation_time_s,
                aggregation_s: r.aggregation_time_s,
                gpu: r.gpu.clone(),
            });
        }
    }
    Ok(out)
}

/// The rows as an aligned table.
pub fn table(b: &Bench) -> String {
    let mut s = format!(
        "{:<8}{:<10}{:<44}{:>10}{:>7}{:>9}{:>9}{:>15}{:>16}\n",
        "backend", "precision", "device", "lanes", "steps", "setup s", "best s", "lane-steps/s", "patient-days/s"
    );
    for r in &b.rows {
        s.push_str(&format!(
            "{:<8}{:<10}{:<44}{:>10}{:>7}{:>9.3}{:>9.3}{:>15.3e}{:>16.3e}\n",
            r.backend.name(),
            r.precision.name(),
            r.device,
            r.lanes,
            r.steps,
            r.setup_s,
            r.best_s,
            r.lane_steps_per_s,
            r.patient_days_per_s
        ));
    }
    s.push_str(&format!(
        "\nthe fastest run's time (s):\n{:<8}{:<10}{:>10}{:>10}{:>10}{:>10}{:>10}{:>12}{:>12}\n",
        "backend", "precision", "sampling", "upload", "kernel", "readback", "metrics", "dispatches", "chunks"
    ));
    for r in &b.rows {
        let (upload, kernel, readback, dispatches, chunks) = match &r.gpu {
            Some(g) => (
                format!("{:.3}", g.upload_s),
                format!("{:.3}", g.kernel_s),
                format!("{:.3}", g.readback_s),
                g.dispatches.to_string(),
                g.chunks.to_string(),
            ),
            None => ("-".into(), format!("{:.3}", r.integration_s), "-".into(), "-".into(), "-".into()),
        };
        s.push_str(&format!(
            "{:<8}{:<10}{:>10.3}{upload:>10}{kernel:>10}{readback:>10}{:>10.3}{dispatches:>12}{chunks:>12}\n",
            r.backend.name(),
            r.precision.name(),
            r.sampling_s,
            r.aggregation_s
        ));
    }
    for n in &b.notes {
        s.push_str(&format!("note: {n}\n"));
    }
    s
}
