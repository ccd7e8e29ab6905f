//! The figures and the HTML report: the plot data read back from a results folder equals the
//! run's; the CVGA stays small at any lane count and labels the zone shares; `--traces`, `--json`
//! and `aptrial report` work; the page loads in a real headless browser (Debian's chromium) with
//! every figure drawn and a screenshot that is not blank. Without a browser the browser test
//! skips with a printed reason, unless APTRIAL_REQUIRE_BROWSER is set (as `.ci/run` does).

use crate::common;

use aptrial::report::plots::{
    self, CVGA_DOT_LIMIT, FIGURES, MAX_PLAN_WINDOWS, PlanWindow, PlanWindows, PlotCohort, PlotData,
};
use aptrial::run::{Backend, RunOptions, run};
use aptrial::sim::{Precision, Recording};
use common::{shipped, trial_with};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn aptrial(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_aptrial")).args(args).output().unwrap()
}

/// `aptrial run` of a shipped trial with `lanes` per cohort and the extra arguments, into `out`.
fn run_shipped(name: &str, lanes: usize, out: &Path, extra: &[&str]) -> Output {
    let trial = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials").join(name);
    let lanes = lanes.to_string();
    let mut args = vec!["run", trial.to_str().unwrap(), "--lanes", &lanes, "--out", out.to_str().unwrap()];
    args.extend(extra);
    let o = aptrial(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

#[test]
fn plot_data_read_back_from_the_files_equals_the_runs() {
    let dir = tempfile::tempdir().unwrap();
    let t = trial_with(&shipped("scenario2d.toml"), aptrial::trial::Overrides { lanes: Some(80), seed: None });
    let res = run(&t, &RunOptions::new(Backend::Cpu, Precision::F64)).unwrap();
    aptrial::report::output::write_results(dir.path(), &t, &res).unwrap();
    let a = PlotData::from_run(&t, &res);
    let b = PlotData::load(dir.path()).unwrap();
    assert_eq!((&a.title, a.duration_min, &a.meals), (&b.title, b.duration_min, &b.meals));
    for (x, y) in a.cohorts.iter().zip(&b.cohorts) {
        assert_eq!((&x.label, x.zones, x.diverged), (&y.label, y.zones, y.diverged));
        assert_eq!((x.lbgi, x.hbgi), (y.lbgi, y.hbgi));
        assert!(x.extremes == y.extremes, "extremes differ");
        assert!(x.bands == y.bands, "bands differ");
    }
    assert!(a == b, "plot data differs");
    assert_eq!(a.cohorts.len(), 3);
    assert_eq!(a.cohorts[0].bands.len(), 288);
    assert_eq!(a.cohorts[0].extremes.len(), 80);
    assert_eq!(a.meals, vec![(10.0, 75.0), (360.0, 75.0), (720.0, 75.0)]);
}

fn synthetic(lanes: usize) -> PlotData {
    // lanes spread over zones A (min 100, max 150) and Upper B (min 100, max 250), half each
    let extremes: Vec<(f64, f64)> =
        (0..lanes).map(|k| (100.0 + (k % 7) as f64, if k % 2 == 0 { 150.0 } else { 250.0 })).collect();
    let mut zones = [0usize; 9];
    zones[0] = lanes.div_ceil(2);
    zones[3] = lanes / 2;
    PlotData {
        title: "synthetic".into(),
        duration_min: 1440.0,
        meals: vec![(60.0, 50.0)],
        plan: PlanWindows::default(),
        cohorts: vec![PlotCohort {
            label: "cohort one".into(),
            extremes,
            zones,
            lbgi: None,
            hbgi: None,
            bands: Vec::new(),
            diverged: 0,
        }],
        observer: Vec::new(),
    }
}

#[test]
fn the_cvga_labels_zone_shares_and_stays_small_at_a_million_lanes() {
    let small = plots::draw_all(&synthetic(1000)).unwrap();
    let big = plots::draw_all(&synthetic(1_000_000)).unwrap();
    let cvga = |f: &[plots::Figure]| f.iter().find(|f| f.name == "cvga").unwrap().svg.clone();
    let (s, b) = (cvga(&small), cvga(&big));
    assert!(s.contains("cohort one: A 50% B 50% C 0% D 0% E 0% (1000 lanes)"), "legend");
    // a dot per lane below the limit, a density above it
    assert!(1000 < CVGA_DOT_LIMIT && s.matches("<circle").count() >= 1000);
    assert!(b.contains("density") && b.matches("<circle").count() < 10);
    assert!(b.len() < 300_000, "{} bytes", b.len());
    for name in ["Upper B", "Lower C", "Upper D", "Lower B"] {
        assert!(s.contains(name), "zone label {name}");
    }
    // every figure rasterizes
    for f in &big {
        let png = plots::rasterize(f.name, &f.svg).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
    assert_eq!(big.len(), FIGURES.len());
}

/// The meal plan's windows: each day's time ± max_shift_min of each plan meal, within the trial
/// (month/ivp.toml's plan, hand-computed); drawn behind the glucose and insulin bands, labelled on
/// short trials, read back by `aptrial report`; counted and not drawn past the limit; an edited
/// summary.json's plan is checked.
#[test]
fn the_meal_plan_windows_are_drawn_on_the_glucose_and_insulin_figures() {
    let w = |start_min: f64, end_min: f64, carbs_g: f64| PlanWindow { start_min, end_min, carbs_g };
    // breakfast 420 ± 90 (3 × its 30 min sd), lunch 750 ± 90, the snack 960 ± 60, dinner 1140 ± 60
    let day0 = [w(330.0, 510.0, 50.0), w(660.0, 840.0, 70.0), w(900.0, 1020.0, 20.0), w(1080.0, 1200.0, 80.0)];
    let month = PlanWindows::of(&trial_with(&shipped("month/ivp.toml"), Default::default()));
    assert_eq!((month.count, month.windows.len()), (28 * 4, 28 * 4));
    assert_eq!(month.windows[..4], day0);
    assert_eq!(month.windows[4], w(1770.0, 1950.0, 50.0));
    assert_eq!(month.windows[111], w(27.0 * 1440.0 + 1080.0, 27.0 * 1440.0 + 1200.0, 80.0));
    // a day and a half: day 1's breakfast whole, its lunch cut at the end, the rest not eaten
    let text = shipped("month/ivp.toml").replace("duration_min = 40320.0", "duration_min = 2160.0");
    let short = PlanWindows::of(&trial_with(&text, Default::default()));
    let mut want = day0.to_vec();
    want.extend([w(1770.0, 1950.0, 50.0), w(2100.0, 2160.0, 70.0)]);
    assert_eq!((short.count, &short.windows), (6, &want));
    // drawn: a shaded window each, a line for one without width, the grams on a short trial
    let dir = tempfile::tempdir().unwrap();
    let (file, out) = (dir.path().join("plan.toml"), dir.path().join("r"));
    std::fs::write(&file, &text).unwrap();
    let o = aptrial(&["run", file.to_str().unwrap(), "--lanes", "4", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["glucose.svg", "insulin.svg"] {
        let svg = std::fs::read_to_string(out.join(f)).unwrap();
        assert!(svg.contains("shaded: the meal plan") && svg.contains("~70 g") && svg.contains("~80 g"), "{f}");
    }
    let read = PlotData::load(&out).unwrap();
    assert_eq!(read.plan, short);
    let mut data = synthetic(10);
    let rects = |d: &PlotData| plots::draw("glucose", d, "glucose").unwrap().matches("<rect").count();
    let (none, bands) = (rects(&data), read.cohorts[0].bands.clone());
    data.cohorts[0].bands = bands;
    let with_bands = rects(&data);
    data.plan = PlanWindows { windows: vec![w(100.0, 200.0, 30.0), w(300.0, 300.0, 40.0)], count: 2 };
    let svg = plots::draw("glucose", &data, "glucose").unwrap();
    assert_eq!(svg.matches("<rect").count(), with_bands + 1, "one shaded window (none drawn without bands: {none})");
    assert!(svg.contains("~30 g") && svg.contains("~40 g"));
    data.plan = PlanWindows { windows: Vec::new(), count: MAX_PLAN_WINDOWS + 1 };
    let svg = plots::draw("glucose", &data, "glucose").unwrap();
    assert!(svg.contains(&format!("meal plan: {} windows", MAX_PLAN_WINDOWS + 1)));
    // an edited plan in summary.json: bad input naming the field
    let path = out.join("summary.json");
    let json = std::fs::read_to_string(&path).unwrap();
    assert!(json.contains("\"time_min\": 420.0"));
    std::fs::write(&path, json.replacen("\"time_min\": 420.0", "\"time_min\": 1e300", 1)).unwrap();
    let r = aptrial(&["report", out.to_str().unwrap()]);
    assert_eq!(r.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("trial.meal_plan[0].time_min"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
}

#[test]
fn run_writes_plots_traces_and_json_and_report_rebuilds_the_page() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let o = run_shipped("scenario2c.toml", 30, &out, &["--traces", "2", "--report", "--json"]);
    // --json: stdout is summary.json
    let printed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(printed, file);
    assert_eq!(file["cohorts"][0]["reference"][0]["metric"], "tir_pct");
    assert_eq!(file["cohorts"][0]["reference"][0]["paper"], 77.85);
    for (name, _) in FIGURES {
        for ext in ["svg", "png"] {
            assert!(out.join(format!("{name}.{ext}")).metadata().unwrap().len() > 1000, "{name}.{ext}");
        }
    }
    // traces.csv: 2 lanes x 3 cohorts x 288 samples, in U/h
    let traces = std::fs::read_to_string(out.join("traces.csv")).unwrap();
    assert_eq!(traces.lines().count(), 1 + 2 * 3 * 288);
    assert!(traces.starts_with("cohort,lane,t_min,glucose_mg_dl,insulin_u_per_h,"));
    // the page: self-contained, every figure inline; `aptrial report` rebuilds it byte for byte
    let page = std::fs::read_to_string(out.join("report.html")).unwrap();
    // the figures, and the observer's: the traced lanes are of observer_feedback's cohorts
    assert_eq!(page.matches("<figure class=\"plot\"").count(), FIGURES.len() + 1);
    assert!(page.contains("id=\"fig-observer\""));
    for bad in ["<link", "<img", "src=", "url(http", "@import"] {
        assert!(!page.contains(bad), "the page references {bad}");
    }
    assert!(page.contains("77.85") && page.contains("The paper does not give its observer and controller gains"));
    std::fs::rename(out.join("report.html"), out.join("first.html")).unwrap();
    let r = aptrial(&["report", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(std::fs::read_to_string(out.join("report.html")).unwrap(), page);
    assert!(!page.contains("Contraction certificates"));
    // with certificate.json in the folder (aptrial certify), the page shows the certified rates
    let trial = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/scenario2c.toml");
    assert!(aptrial(&["certify", trial.to_str().unwrap(), "--out", out.to_str().unwrap()]).status.success());
    assert!(aptrial(&["report", out.to_str().unwrap()]).status.success());
    let page = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(page.contains("<h2>Contraction certificates</h2>"));
    assert_eq!(page.matches("the cascade contracts at least e-fold").count(), 3);
}

#[test]
fn no_plots_records_no_bands_and_report_of_a_missing_folder_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    run_shipped("scenario2a.toml", 5, &out, &["--no-plots"]);
    assert!(out.join("summary.json").exists() && !out.join("bands.csv").exists() && !out.join("cvga.svg").exists());
    // a report still draws what the files hold
    assert!(aptrial(&["report", out.to_str().unwrap()]).status.success());
    let missing = dir.path().join("nothing-here");
    let r = aptrial(&["report", missing.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("summary.json") && err.contains("aptrial run"), "{err}");
    let both = aptrial(&["run", "trials/scenario2a.toml", "--no-plots", "--report"]);
    assert_eq!(both.status.code(), Some(2));
    // run() records bands by default; --no-plots turns the recorder off
    assert_eq!(RunOptions::new(Backend::Cpu, Precision::F64).recording, Recording { bands: true, traces: 0 });
}

/// Debian's chromium, or None (skip) when there is none.
pub(crate) fn browser() -> Option<PathBuf> {
    let found = ["chromium", "chromium-browser", "google-chrome"].iter().find_map(|b| {
        std::env::var_os("PATH")?.to_str()?.split(':').map(|d| Path::new(d).join(b)).find(|p| p.is_file())
    });
    if found.is_none() {
        assert!(
            std::env::var_os("APTRIAL_REQUIRE_BROWSER").is_none(),
            "APTRIAL_REQUIRE_BROWSER is set and no chromium is on PATH (apt-get install chromium)"
        );
        eprintln!("skipping: no chromium on PATH (apt-get install chromium)");
    }
    found
}

pub(crate) fn headless(chromium: &Path, profile: &Path, args: &[&str]) -> Output {
    Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn the_report_loads_in_a_headless_browser_with_every_figure_drawn() {
    let Some(chromium) = browser() else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    run_shipped("scenario2d.toml", 40, &out, &["--report"]);
    let url = format!("file://{}", out.join("report.html").display());
    // the page's own load check sets data-status on <body>
    let dom = headless(&chromium, &dir.path().join("p1"), &["--dump-dom", &url]);
    let dom = String::from_utf8_lossy(&dom.stdout);
    let body = dom.find("<body").map(|i| &dom[i..dom[i..].find('>').map_or(dom.len(), |j| i + j)]).unwrap_or("");
    assert!(body.contains("data-status=\"ok\""), "body: {body}");
    assert!(body.contains(&format!("data-figures=\"{}\"", FIGURES.len())), "body: {body}");
    assert!(body.contains("data-errors=\"0\""), "body: {body}");
    // a screenshot with something on it
    let shot = dir.path().join("shot.png");
    let o = headless(
        &chromium,
        &dir.path().join("p2"),
        &["--window-size=1200,6000", &format!("--screenshot={}", shot.display()), &url],
    );
    assert!(shot.exists(), "no screenshot: {}", String::from_utf8_lossy(&o.stderr));
    let px = resvg::tiny_skia::Pixmap::load_png(&shot).unwrap();
    let data = px.data();
    let pixels = data.len() / 4;
    let inked = data.chunks_exact(4).filter(|p| p[0] < 200 || p[1] < 200 || p[2] < 200).count();
    let colored = data.chunks_exact(4).filter(|p| p[0].abs_diff(p[2]) > 60).count();
    assert!(inked as f64 > 0.02 * pixels as f64, "{inked} of {pixels} pixels inked");
    assert!(colored > 1000, "{colored} coloured pixels: the tables and figures should show");
}

/// summary.json has one schema (`report::summary::Summary`): what `run` writes reads back as the
/// same document, field for field, and a file whose fields do not match is rejected by name.
#[test]
fn summary_json_reads_back_through_its_one_schema() {
    use aptrial::report::summary::Summary;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    // scenario 2C: a [reference], recorded certificates and their checks
    run_shipped("scenario2c.toml", 30, &out, &["--no-plots"]);
    let path = out.join("summary.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let doc = Summary::read(&path).unwrap();
    assert_eq!(doc.to_json().unwrap(), text, "the typed document writes back the same text");
    assert_eq!(doc.trial.cohorts.len(), 3);
    assert_eq!(doc.cohorts[0].stats.lanes, 30);
    assert!(doc.cohorts.iter().all(|c| c.certificate_check.as_ref().is_some_and(|k| k.holds())));
    assert!(!doc.cohorts[0].reference.is_empty());
    assert_eq!(doc.trial.cohorts[0].parts.key(), "ivp/ideal/ideal/observer_feedback");
    // a renamed field, an unknown one, a value of the wrong type: errors that say which
    for (from, to, says) in [
        ("\"duration_min\"", "\"duration\"", "duration"),
        ("\"wall_time_s\"", "\"wall_s\"", "wall_s"),
        ("\"threads\": 2", "\"threads\": \"two\"", "threads"),
    ] {
        assert!(text.contains(from), "{from}");
        std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
        let err = Summary::read(&path).unwrap_err().to_string();
        assert!(err.contains("summary.json") && err.contains(says), "{err}");
        let r = aptrial(&["report", out.to_str().unwrap()]);
        assert_eq!(r.status.code(), Some(2), "{}", String::from_utf8_lossy(&r.stderr));
    }
}

/// The observer figure: observer.toml traces a lane per cohort by default; observer.svg draws
/// the true x1 and x3 and the observer's estimates, the values traces.csv holds; `aptrial report`
/// reads them back from traces.csv and draws the same figure; `--traces 0` draws none.
#[test]
fn the_observer_figure_draws_the_traced_states_and_estimates() {
    use aptrial::report::plots::observer::{COLUMNS, from_cohorts};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    let o = aptrial(&[
        "run",
        Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/observer.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--report",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let svg = std::fs::read_to_string(out.join("observer.svg")).unwrap();
    assert!(out.join("observer.png").is_file());
    assert!(std::fs::read_to_string(out.join("report.html")).unwrap().contains("id=\"fig-observer\""));
    // the figure's data: the run's traces of the true states and the estimates
    let t = trial_with(&shipped("observer.toml"), Default::default());
    assert_eq!(t.traced_lanes, 1);
    let opts =
        RunOptions { recording: Recording { bands: true, traces: 1 }, ..RunOptions::new(Backend::Cpu, Precision::F64) };
    let res = run(&t, &opts).unwrap();
    let traces = from_cohorts(&t, &res.cohorts);
    assert_eq!(traces.len(), 3);
    for (c, tr) in res.cohorts.iter().zip(&traces) {
        assert_eq!(tr.t_min.len(), t.samples_per_lane);
        let names = &c.trace_names;
        // the model's states after the engine's three values, the controller's after them
        assert_eq!(names.len(), aptrial::sim::TRACE_ENGINE + 6 + 4);
        assert_eq!(&names[3..5], ["x1_mg_dl", "x2_per_min"]);
        for (j, col) in COLUMNS.iter().enumerate() {
            let at = names.iter().position(|n| col.contains(&n.as_str())).unwrap();
            for (k, s) in c.traces[0].samples().enumerate() {
                assert_eq!(tr.series[j][k], s[at]);
            }
        }
        // the true glucose is the plasma glucose the metrics sample, and x1(0) the initial state
        let g = names.iter().position(|n| n == "glucose_mg_dl").unwrap();
        assert!(c.traces[0].samples().all(|s| s[g] == s[3]));
        assert_eq!(tr.series[0][0], 120.0);
    }
    // read back from traces.csv by `aptrial report`: the same figure
    std::fs::remove_file(out.join("observer.svg")).unwrap();
    let o = aptrial(&["report", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let back = PlotData::load(&out).unwrap();
    assert_eq!(back.observer, traces);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains(&svg[svg.find("<svg").unwrap()..]));
    // no traces, no figure
    let none = dir.path().join("n");
    let o = aptrial(&[
        "run",
        Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/observer.toml").to_str().unwrap(),
        "--out",
        none.to_str().unwrap(),
        "--traces",
        "0",
    ]);
    assert!(o.status.success());
    assert!(!none.join("observer.svg").exists() && !none.join("traces.csv").exists());
}
