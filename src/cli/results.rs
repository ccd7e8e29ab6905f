//! `aptrial run`, `merge` and `report`: results written into a folder as one set.

use super::RunArgs;
use super::progress;
use crate::Error;
use crate::error::Result;
use crate::report::output::LanesFormat;
use crate::report::plots::{self, PlotData};
use crate::report::{html, output, terminal as report};
use crate::run::RunOptions;
use crate::shard::Shard;
use crate::sim::Recording;
use crate::trial::{Overrides, Trial, limits};
use std::path::PathBuf;

/// `aptrial run`.
pub(super) fn cmd_run(args: RunArgs) -> Result<()> {
    let RunArgs {
        trial,
        engine,
        out,
        lanes,
        seed,
        no_plots,
        traces,
        report,
        json,
        quiet,
        chunk_lanes,
        lanes_format,
        shard,
        gpu,
    } = args;
    let t = Trial::load(&trial, &Overrides { lanes, seed }).map_err(Error::from)?;
    for w in &t.warnings {
        eprintln!("warning: {w}");
    }
    let chunking = gpu.chunking()?;
    let recording = Recording { bands: !no_plots, traces: traces.unwrap_or(t.traced_lanes) };
    let opts = RunOptions { chunking, recording, shard, ..engine.options() };
    let dir = out.unwrap_or_else(|| {
        let base = PathBuf::from("results").join(&t.name);
        match shard {
            Some(sh) => base.join(format!("shard-{}-of-{}", sh.index, sh.count)),
            None => base,
        }
    });
    // an output path that can't be a folder fails before the simulation, not after it
    if dir.exists() && !dir.is_dir() {
        return Err(Error::NotAFolder { path: dir });
    }
    if !(1..=limits::MAX_RUN_LANES).contains(&chunk_lanes) {
        return Err(Error::Usage {
            option: "--chunk-lanes".into(),
            message: format!("expected 1 to {} lanes, found {chunk_lanes}", limits::MAX_RUN_LANES),
        });
    }
    if shard.is_some() && lanes_format == LanesFormat::None {
        return Err(Error::Usage {
            option: "--lanes-format".into(),
            message: "a shard needs its lane file: `aptrial merge` computes the statistics from every lane's metrics"
                .into(),
        });
    }
    let lanes: usize = shard.unwrap_or(Shard::WHOLE).ranges(&t).iter().map(|r| r.len()).sum();
    let setup = std::time::Instant::now();
    let (engine, note) = crate::run::open(opts.backend, opts.precision)?;
    let setup_time_s = setup.elapsed().as_secs_f64();
    let created = !dir.exists();
    let bar = progress::Bar::new((lanes * t.steps) as u64, quiet);
    let res = crate::stream::run_into(&t, &engine, &opts, &dir, chunk_lanes, lanes_format, &|n| bar.inc(n));
    bar.finish();
    let (mut res, staged) = match res {
        Ok(r) => r,
        Err(e) => {
            // a folder this run created and left empty goes too
            if created {
                let _ = std::fs::remove_dir(&dir);
            }
            return Err(e);
        }
    };
    res.summary.backend_note = note;
    res.summary.setup_time_s = setup_time_s;
    if let Some(note) = &res.summary.backend_note
        && !quiet
    {
        eprintln!("{note}");
    }
    let mut files = res.files()?;
    // a shard records the histograms (histograms.bin) but leaves the plots to `aptrial merge`
    if !no_plots && shard.is_none() {
        add_figures(&mut files, &res.plot_data(), &res.summary, &dir, report)?;
    }
    let names = written(&files, &staged);
    let json_text = res.summary.to_json()?;
    let tables = report::tables_of(&res.summary);
    output::write_run_files_staged(&dir, files, staged)?;
    if json {
        println!("{json_text}");
    } else {
        print!("{tables}");
        println!("\nwrote {} into {}", names.join(", "), dir.display());
    }

    Ok(())
}

/// The names of a result set's files for the "wrote …" line: the first of `files` (summary.json),
/// the staged lane files, the rest.
fn written(files: &[(String, output::FileWriter<'_>)], staged: &[(String, crate::files::Temporary)]) -> Vec<String> {
    let mut names: Vec<String> = files.iter().map(|(n, _)| n.clone()).collect();
    for (k, (n, _)) in staged.iter().enumerate() {
        names.insert((1 + k).min(names.len()), n.clone());
    }
    names
}

/// Adds the plots drawn from `data` to `files`, and report.html (the page of `doc`, with DIR's
/// certificate.json when there is one) when asked.
fn add_figures(
    files: &mut Vec<(String, output::FileWriter<'_>)>,
    data: &PlotData,
    doc: &crate::report::summary::Summary,
    dir: &std::path::Path,
    report: bool,
) -> Result<()> {
    let figures = plots::draw_all(data)?;
    if report {
        let cert = certificate_in(dir)?;
        files.push(output::bytes_file("report.html", html::page(doc, &figures, cert.as_ref()).into_bytes()));
    }
    files.extend(plots::plot_files(&figures)?.into_iter().map(|(n, b)| output::bytes_file(&n, b)));
    Ok(())
}

/// `aptrial merge OUT SHARD_DIR...`.
pub(super) fn cmd_merge(out: PathBuf, shards: Vec<PathBuf>, report: bool, json: bool) -> Result<()> {
    if out.exists() && !out.is_dir() {
        return Err(Error::NotAFolder { path: out });
    }
    // the merged files are copied from the shards' and replace OUT's: OUT can't be a shard
    let same = |a: &std::path::Path, b: &std::path::Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if let Some(s) = shards.iter().find(|s| same(s, &out)) {
        return Err(Error::Usage {
            option: "OUT".into(),
            message: format!("{} is one of the shards; merge into another folder", s.display()),
        });
    }
    // the merge's scratch files (the metric columns) go into OUT; a folder made for them and
    // left empty by a failure goes too
    let created = !out.exists();
    crate::files::ensure_folder(&out)?;
    let done = merge_into(&out, &shards, report, json);
    if done.is_err() && created {
        let _ = std::fs::remove_dir(&out);
    }
    done
}

/// [`cmd_merge`] once OUT exists.
fn merge_into(out: &std::path::Path, shards: &[PathBuf], report: bool, json: bool) -> Result<()> {
    let merged = crate::merge::merge(shards, out)?;
    if report && !merged.has_bands() {
        return Err(Error::Usage {
            option: "--report".into(),
            message: "the shards recorded no histograms (run with --no-plots), so there are no plots for a report"
                .into(),
        });
    }
    let mut files = merged.files()?;
    if merged.has_bands() {
        add_figures(&mut files, &merged.plot_data()?, &merged.summary, out, report)?;
    }
    let staged = merged.staged(out)?;
    let names = written(&files, &staged);
    output::write_run_files_staged(out, files, staged)?;
    if json {
        println!("{}", merged.summary.to_json()?);
    } else {
        print!("{}", report::tables_of(&merged.summary));
        println!("\nmerged {} shards: wrote {} into {}", merged.shard_dirs().len(), names.join(", "), out.display());
    }
    Ok(())
}

/// `aptrial report DIR`.
pub(super) fn cmd_report(dir: PathBuf) -> Result<()> {
    let doc = crate::report::summary::Summary::read(&dir.join("summary.json"))?;
    let figures = plots::draw_all(&PlotData::load(&dir)?)?;
    let cert = certificate_in(&dir)?;
    output::write_files(
        &dir,
        vec![output::bytes_file("report.html", html::page(&doc, &figures, cert.as_ref()).into_bytes())],
    )?;
    println!("wrote {}", dir.join("report.html").display());

    Ok(())
}

/// DIR/certificate.json (`aptrial certify`), when there is one.
fn certificate_in(dir: &std::path::Path) -> Result<Option<serde_json::Value>> {
    let path = dir.join("certificate.json");
    Ok(if path.exists() { Some(plots::read_json(&path)?) } else { None })
}
