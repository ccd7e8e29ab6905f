//! The `aptrial` command line: run, validate, subjects. `anyhow` lives only here; the exit code
//! comes from the library's typed error (2 bad input, 1 run-time failure).

use aptrial::engine::Precision;
use aptrial::run::{Backend, RunOptions};
use aptrial::trial::{Overrides, Trial};
use aptrial::{Error, output, report, subjects};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "aptrial", version, about = "In-silico trials of artificial pancreas controllers")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a trial: print the per-cohort tables, write summary.json and lanes.csv.
    Run {
        /// The trial file (TOML; see trials/README.md).
        trial: PathBuf,
        #[arg(long, value_enum, default_value = "cpu")]
        backend: Backend,
        #[arg(long, value_enum, default_value = "f64")]
        precision: Precision,
        /// Output folder [default: results/<trial name>/].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Lanes per cohort, overriding every cohort's `lanes`.
        #[arg(long)]
        lanes: Option<usize>,
        /// Random seed, overriding the file's `seed`.
        #[arg(long)]
        seed: Option<u64>,
        /// Worker threads [default: one per core].
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Resolve and check a trial file and print the resolved trial (JSON).
    Validate { trial: PathBuf },
    /// List the built-in subjects with their parameters.
    Subjects,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            let code = e.downcast_ref::<Error>().map_or(1, Error::exit_code);
            ExitCode::from(code as u8)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run { trial, backend, precision, out, lanes, seed, threads } => {
            let t = Trial::load(&trial, &Overrides { lanes, seed }).map_err(Error::from)?;
            let res = aptrial::run::run(&t, &RunOptions { backend, precision, threads })?;
            let dir = out.unwrap_or_else(|| PathBuf::from("results").join(&t.name));
            output::write_results(&dir, &t, &res, backend, precision)?;
            print!("{}", report::tables(&t, &res, backend, precision));
            println!("\nwrote {} and {}", dir.join("summary.json").display(), dir.join("lanes.csv").display());
        }
        Command::Validate { trial } => {
            let t = Trial::load(&trial, &Overrides::default()).map_err(Error::from)?;
            println!("{}", serde_json::to_string_pretty(&t)?);
            for c in &t.cohorts {
                eprintln!(
                    "{}: cohort {} ({}): basal {:.3} U/h at {} mg/dL; RK4 needs dt <= {:.4} min (mode {} /min){}",
                    trial.display(),
                    c.index,
                    c.label,
                    c.operating_point.basal_u_per_h(),
                    c.target_mg_dl,
                    c.rk4.max_dt_min,
                    c.rk4.fastest,
                    if c.rk4.non_decaying_modes > 0 {
                        format!("; warning: {} mode(s) of the linearized loop do not decay", c.rk4.non_decaying_modes)
                    } else {
                        String::new()
                    }
                );
            }
            eprintln!("{}: ok ({} cohorts, {} lanes)", trial.display(), t.cohorts.len(), t.total_lanes());
        }
        Command::Subjects => {
            println!(
                "{:>3} {:>10} {:>10} {:>10} {:>8} {:>8} {:>6} {:>10} {:>6} {:>12} {:>14}",
                "id", "p1", "p2", "p3", "p4", "p5", "EGP", "p6", "VG dL", "basal@120", "EGP/p1 mg/dL"
            );
            for s in subjects::all() {
                let p = &s.params;
                let eq = p.zero_insulin_equilibrium();
                let basal = if eq > 120.0 {
                    format!("{:.3} U/h", p.operating_point(120.0).basal_u_per_h())
                } else {
                    "n/a".to_string()
                };
                println!(
                    "{:>3} {:>10.3e} {:>10.3e} {:>10.3e} {:>8.4} {:>8.4} {:>6.3} {:>10.3e} {:>6.0} {:>12} {:>14.1}",
                    s.id, p.p1, p.p2, p.p3, p.p4, p.p5, p.egp, p.p6, p.vg_dl, basal, eq
                );
            }
        }
    }
    Ok(())
}
