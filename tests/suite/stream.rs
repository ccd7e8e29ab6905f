//! `aptrial run`'s streamed path (`stream::run_into`: chunks of lanes sampled, integrated and
//! written as they go, statistics from the metric columns read back one at a time) against the
//! in-memory run (`run::run_on`): the same lanes.csv, bands.csv and traces.csv bytes, the same
//! statistics and plot data, for any chunk size, on the CPU and the GPU.

use crate::common;
use aptrial::report::output::{self, LanesFormat};
use aptrial::report::plots::PlotData;
use aptrial::report::summary::Summary;
use aptrial::run::{Backend, Engine, RunOptions, run_on};
use aptrial::sim::{Precision, Recording};
use aptrial::stream;
use aptrial::trial::{Overrides, Trial};
use std::io::Write;

fn bytes(f: aptrial::files::FileWriter<'_>) -> Vec<u8> {
    let mut v = Vec::new();
    f(&mut v as &mut dyn Write).unwrap();
    v
}

fn check(t: &Trial, engine: &Engine, p: Precision, chunks: &[usize], what: &str) {
    let opts = RunOptions {
        recording: Recording { bands: true, traces: 9 },
        threads: Some(2),
        ..RunOptions::new(Backend::Cpu, p)
    };
    let mem = run_on(t, engine, &opts).unwrap();
    let mut want_lanes = Vec::new();
    output::write_lanes_csv(t, &mem, &mut want_lanes).unwrap();
    let mut want_bands = Vec::new();
    output::write_bands_csv(t, &mem, &mut want_bands).unwrap();
    let mut want_traces = Vec::new();
    output::write_traces_csv(t, &mem, &mut want_traces).unwrap();
    let want_summary = serde_json::to_value(&Summary::of(t, &mem).cohorts).unwrap();
    let want_plots = PlotData::from_run(t, &mem);
    // lanes.parquet depends on the rows alone: the same bytes for every chunk size
    let mut parquet: Option<Vec<u8>> = None;
    for &chunk in chunks {
        let dir = tempfile::tempdir().unwrap();
        let (s, lanes) = stream::run_into(t, engine, &opts, dir.path(), chunk, LanesFormat::Both, &|_| {}).unwrap();
        let at = format!("{what}, {p:?}, chunks of {chunk}");
        let names: Vec<&str> = lanes.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["lanes.csv", "lanes.parquet"], "{at}");
        assert_eq!(s.summary.lane_files, names, "{at}");
        assert!(std::fs::read(lanes[0].1.path()).unwrap() == want_lanes, "{at}: lanes.csv");
        let pq = std::fs::read(lanes[1].1.path()).unwrap();
        assert!(parquet.get_or_insert_with(|| pq.clone()) == &pq, "{at}: lanes.parquet");
        let files: Vec<(String, Vec<u8>)> = s.files().unwrap().into_iter().map(|(n, f)| (n, bytes(f))).collect();
        let file = |name: &str| files.iter().find(|(n, _)| n == name).map(|(_, b)| b.clone());
        assert!(file("bands.csv") == Some(want_bands.clone()), "{at}: bands.csv");
        assert!(file("traces.csv") == Some(want_traces.clone()), "{at}: traces.csv");
        assert!(file("histograms.bin").is_none());
        assert_eq!(serde_json::to_value(&s.summary.cohorts).unwrap(), want_summary, "{at}: statistics");
        assert!(s.plot_data() == want_plots, "{at}: plot data");
        // the scratch columns are gone once the run has read them back
        drop(lanes);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "{at}: scratch files left");
    }
}

#[test]
fn streamed_runs_write_the_in_memory_runs_files_for_any_chunk_size() {
    // a CGM (draws keyed by lane), lanes that diverge (empty metrics, cut traces), two cohorts
    let cgm =
        common::trial_with(&common::shipped("compare/basal_bolus_cgm.toml"), Overrides { lanes: Some(40), seed: None });
    let text = common::runaway(30);
    let cohort = text[text.find("[[cohorts]]").unwrap()..].replace("lanes = 30", "lanes = 5");
    let runaway = common::trial(&format!("{text}\n{cohort}"));
    for (t, what) in [(&cgm, "cgm"), (&runaway, "runaway")] {
        check(t, &Engine::Cpu, Precision::F64, &[1, 7, 64, 1 << 20], what);
        check(t, &Engine::Cpu, Precision::F32, &[13], what);
    }
    if let Some(e) = crate::gpu::gpu_engine(Precision::F32) {
        check(&cgm, &e, Precision::F32, &[16, 1 << 20], "cgm on the GPU");
    }
}
