//! `aptrial study`: the paper's study (trials/paper.toml) end to end — each table cell equals
//! its trial's own run, results are reused when the resolved trial matches and rerun when it
//! does not, the paired comparison equals a t-test computed here from the two lanes.csv files,
//! the page loads in headless Chromium with every figure drawn — and every bad study file is
//! an exit 2 that names its file, field and what was expected.

use crate::common::aptrial;
use aptrial::run::{Backend, RunOptions, run};
use aptrial::sim::Precision;
use aptrial::trial::{Overrides, Trial};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn trials() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("trials")
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// (column, values) of lanes.csv's rows of `cohort` with status ok.
fn lane_column(dir: &Path, cohort: usize, column: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(dir.join("lanes.csv")).unwrap();
    let mut rows = text.lines();
    let head: Vec<&str> = rows.next().unwrap().split(',').collect();
    let at = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (c, k, s) = (at("cohort"), at(column), at("status"));
    rows.map(|r| r.split(',').collect::<Vec<_>>())
        .filter(|f| f[c] == cohort.to_string() && f[s] == "ok")
        .map(|f| f[k].parse().unwrap())
        .collect()
}

#[test]
fn the_paper_study_tables_reuse_and_paired_comparison() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("study");
    let study = trials().join("paper.toml");
    let o = aptrial(&["study", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["study.json", "time_in_ranges.csv", "statistics.csv", "cohorts.csv", "comparisons.csv", "study.html"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    for f in ["risk.svg", "cvga.svg", "glucose-2A.svg", "glucose-2C_tuned.svg", "observer-observer.svg"] {
        assert!(std::fs::read_to_string(out.join(f)).unwrap().contains("<svg"), "{f}");
    }
    let doc = json(&out.join("study.json"));
    let entries = doc["entries"].as_array().unwrap();
    assert_eq!(entries.len(), 7);
    assert!(entries.iter().all(|e| e["ran"] == true));
    table_cells(&doc);
    paired_comparison(&doc, &out);
    let cmp = &doc["comparisons"][0];
    let a = out.join("runs/2C");
    // a second study reuses every result; a changed trial (here: its seed) is run again
    let o = aptrial(&["study", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success());
    assert!(json(&out.join("study.json"))["entries"].as_array().unwrap().iter().all(|e| e["ran"] == false));
    let local = dir.path().join("local");
    std::fs::create_dir(&local).unwrap();
    let text = std::fs::read_to_string(trials().join("scenario2a.toml")).unwrap().replace("seed = 2026", "seed = 9");
    std::fs::write(local.join("s.toml"), text).unwrap();
    std::fs::write(local.join("study.toml"), "name = \"x\"\n[[entries]]\nlabel = \"2A\"\ntrial = \"s.toml\"\n")
        .unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let o = aptrial(&["study", local.join("study.toml").to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(json(&out.join("study.json"))["entries"][0]["ran"], true);
    // the earlier study's figures of entries this one lacks are gone; the runs and other files stay
    for f in ["risk.svg", "cvga.svg", "glucose-2A.svg", "comparisons.csv", "study.html", "notes.txt"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    for f in ["glucose-2B.svg", "glucose-2C_tuned.svg", "observer-observer.svg"] {
        assert!(!out.join(f).exists(), "{f} left from the earlier study");
    }
    assert!(out.join("runs/2C_tuned/summary.json").is_file());
    // --lanes and --seed over every trial entry: the entry runs that trial; bad values name them
    let (study_file, small) = (local.join("study.toml"), dir.path().join("small"));
    let args = |extra: &[&'static str]| {
        let mut a = vec!["study", study_file.to_str().unwrap(), "--out", small.to_str().unwrap()];
        a.extend_from_slice(extra);
        aptrial(&a)
    };
    let o = args(&["--lanes", "7", "--seed", "5"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run = json(&small.join("runs/2A/summary.json"));
    assert_eq!(run["trial"]["seed"], 5);
    let cohorts = run["trial"]["cohorts"].as_array().unwrap();
    assert!(!cohorts.is_empty() && cohorts.iter().all(|c| c["lanes"] == 7));
    assert!(run["cohorts"].as_array().unwrap().iter().all(|c| c["lanes"] == 7));
    let o = args(&["--lanes", "0"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("s.toml") && err.contains("--lanes"), "{err}");
    // a results folder as an entry, compared with a trial on the same patients
    std::fs::write(
        local.join("results.toml"),
        format!(
            "name = \"r\"\n[[entries]]\nlabel = \"designed\"\nresults = \"{}\"\n[[entries]]\nlabel = \"tuned\"\n\
             trial = \"{}\"\n[[comparisons]]\na = \"designed\"\nb = \"tuned\"\nmetrics = [\"tir_pct\"]\n",
            a.display(),
            trials().join("tuned/scenario2c.toml").display()
        ),
    )
    .unwrap();
    let o = aptrial(&[
        "study",
        local.join("results.toml").to_str().unwrap(),
        "--out",
        dir.path().join("r").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&dir.path().join("r/study.json"));
    assert_eq!(r["comparisons"][0]["paired"], true);
    assert_eq!(r["comparisons"][0]["cohorts"][0]["tests"][0][1], cmp["cohorts"][0]["tests"][0][1]);
    // the page, in a real browser
    let Some(chromium) = crate::report::browser() else { return };
    let o = aptrial(&["study", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success());
    let url = format!("file://{}", out.join("study.html").display());
    let dom = crate::report::headless(&chromium, &dir.path().join("p"), &["--dump-dom", &url]);
    let dom = String::from_utf8_lossy(&dom.stdout);
    // risk, cvga and one glucose figure per entry
    // risk, cvga, one glucose figure per entry and the observer entry's observer figure
    assert!(
        dom.contains("data-figures=\"10\" data-drawn=\"10\" data-errors=\"0\" data-status=\"ok\""),
        "{}",
        &dom[..dom.len().min(400)]
    );
    assert!(dom.contains("Table 4") && dom.contains("Table 5") && dom.contains("paired t-test"));
}

/// Every Table 4 and Table 5 cell of the paper study: the trial run here on its own, and its
/// [reference].
fn table_cells(doc: &serde_json::Value) {
    let labels = ["1", "2A", "2B", "2C", "2D", "2C tuned"];
    let files = [
        "scenario1.toml",
        "scenario2a.toml",
        "scenario2b.toml",
        "scenario2c.toml",
        "scenario2d.toml",
        "tuned/scenario2c.toml",
    ];
    let mut cells = 0;
    for (label, file) in labels.iter().zip(files) {
        let t = Trial::load(&trials().join(file), &Overrides::default()).unwrap();
        let r = run(&t, &RunOptions::new(Backend::Cpu, Precision::F64)).unwrap();
        for (table, cols) in
            [("table4", ["tir_pct", "tar180_pct", "tbr70_pct"]), ("table5", ["mean_mg_dl", "cv_pct", "ea1c_pct"])]
        {
            for (j, c) in t.cohorts.iter().enumerate() {
                let row = doc[table]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|row| row["entry"] == *label && row["subject"] == c.label.as_str())
                    .unwrap_or_else(|| panic!("{table}: no row {label} {}", c.label));
                for (k, m) in cols.iter().enumerate() {
                    let cell = &row["cells"][k];
                    let want = r.cohorts[j].stats.metric(m).unwrap().mean;
                    assert_eq!(cell["aptrial"].as_f64().unwrap(), want, "{table} {label} {} {m}", c.label);
                    match t.reference.as_ref().and_then(|x| x.value(j, m)) {
                        Some(p) => {
                            assert_eq!(cell["paper"].as_f64().unwrap(), p);
                            assert!((cell["difference"].as_f64().unwrap() - (want - p)).abs() < 1e-12);
                        }
                        None => assert!(cell["paper"].is_null()),
                    }
                    cells += 1;
                }
            }
        }
    }
    assert_eq!(cells, 6 * 3 * 6);
    // the observer test is an entry for its figure, not a row of the tables
    assert!(doc["table4"].as_array().unwrap().iter().all(|r| r["entry"] != "observer"));
}

/// The paper study's paired comparison: the t statistic of the lanes' differences, computed from
/// the two entries' lanes.csv here; comparisons.csv's p values as study.json has them.
fn paired_comparison(doc: &serde_json::Value, out: &std::path::Path) {
    let cmp = &doc["comparisons"][0];
    assert_eq!(cmp["paired"], true);
    let (a, b) = (out.join("runs/2C"), out.join("runs/2C_tuned"));
    for (j, co) in cmp["cohorts"].as_array().unwrap().iter().enumerate() {
        let tir = co["tests"].as_array().unwrap().iter().find(|t| t[0] == "tir_pct").unwrap();
        let (x, y) = (lane_column(&a, j, "tir_pct"), lane_column(&b, j, "tir_pct"));
        let d: Vec<f64> = x.iter().zip(&y).map(|(p, q)| q - p).collect();
        let n = d.len() as f64;
        let m = d.iter().sum::<f64>() / n;
        let sd = (d.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let t = m / (sd / n.sqrt());
        assert_eq!(tir[1]["n"].as_u64().unwrap() as usize, d.len());
        assert!((tir[1]["difference"].as_f64().unwrap() - m).abs() < 1e-12);
        assert!((tir[1]["t"].as_f64().unwrap() - t).abs() < 1e-9 * t.abs(), "{} vs {t}", tir[1]["t"]);
        // the tuned gains raise every subject's TIR (README): significantly on 100 patients
        assert!(m > 0.0 && tir[1]["p"].as_f64().unwrap() < 1e-3);
    }
    let csv = std::fs::read_to_string(out.join("comparisons.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3 * aptrial::study::DEFAULT_COMPARED.len());
    // each p as study.json has it, tiny ones in exponent form (not hundreds of zeros)
    let tests = cmp["cohorts"].as_array().unwrap().iter().flat_map(|co| co["tests"].as_array().unwrap().iter());
    let mut tiny = 0;
    for (line, t) in csv.lines().skip(1).zip(tests) {
        let p = line.rsplit(',').next().unwrap();
        assert_eq!(p.parse::<f64>().unwrap(), t[1]["p"].as_f64().unwrap(), "{line}");
        assert!(p.len() <= 24, "{line}");
        tiny += usize::from(p.contains('e'));
    }
    assert!(tiny > 0, "no p below 1e-6 in\n{csv}");
}

/// A study file's mistakes: exit 2, the file, the field, what was expected; nothing written.
#[test]
fn bad_study_files_are_rejected_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let trial = trials().join("scenario2a.toml");
    let t = trial.to_str().unwrap();
    std::fs::write(d.join("s7.toml"), std::fs::read_to_string(&trial).unwrap().replace("seed = 2026", "seed = 7"))
        .unwrap();
    std::fs::write(d.join("b.toml"), std::fs::read_to_string(trials().join("scenario2b.toml")).unwrap()).unwrap();
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "unknown field",
            format!("name = \"x\"\nlanes = 3\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\n"),
            "unknown field `lanes`",
        ),
        ("no entries", "name = \"x\"\nentries = []\n".into(), "entries: expected 1 to 32 entries"),
        (
            "missing trial",
            "name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"nope.toml\"\n".into(),
            "entries[0].trial: ",
        ),
        (
            "missing results",
            "name = \"x\"\n[[entries]]\nlabel = \"a\"\nresults = \"nowhere\"\n".into(),
            "entries[0].results: ",
        ),
        (
            "both",
            format!("name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\nresults = \"r\"\n"),
            "entries[0]: expected exactly one of `trial` and `results`",
        ),
        (
            "same label",
            format!(
                "name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\n"
            ),
            "entries[1].label: `a` is also entries[0]'s label",
        ),
        (
            "same folder",
            format!(
                "name = \"x\"\n[[entries]]\nlabel = \"a b\"\ntrial = \"{t}\"\n[[entries]]\nlabel = \"a_b\"\ntrial = \"{t}\"\n"
            ),
            "name the same folder",
        ),
        (
            "empty label",
            format!("name = \"x\"\n[[entries]]\nlabel = \" \"\ntrial = \"{t}\"\n"),
            "entries[0].label: expected 1 to 40",
        ),
        (
            "unknown entry",
            format!(
                "name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\n[[comparisons]]\na = \"a\"\nb = \"z\"\n"
            ),
            "comparisons[0].b: `z` is not an entry's label",
        ),
        (
            "unknown metric",
            format!(
                "name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\n[[entries]]\nlabel = \"b\"\ntrial = \"s7.toml\"\n\
                 [[comparisons]]\na = \"a\"\nb = \"b\"\nmetrics = [\"tir\"]\n"
            ),
            "comparisons[0].metrics: `tir` is not a metric",
        ),
        (
            "different seeds",
            format!(
                "name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\n[[entries]]\nlabel = \"b\"\ntrial = \"s7.toml\"\n\
                 [[comparisons]]\na = \"a\"\nb = \"b\"\n"
            ),
            "comparisons[0]: `a` and `b` are not the same virtual patients: their seeds differ (2026 and 7)",
        ),
        (
            "different variability",
            format!(
                "name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\n[[entries]]\nlabel = \"b\"\ntrial = \"b.toml\"\n\
                 [[comparisons]]\na = \"a\"\nb = \"b\"\n"
            ),
            "cohort 0's plants differ (both ivp, with different parameters, variability or initial states)",
        ),
        ("a bad trial", "name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"bad.toml\"\n".into(), "bad.toml"),
    ];
    std::fs::write(d.join("bad.toml"), "name = \"bad\"\nseed = -1\n").unwrap();
    for (what, text, expect) in cases {
        let f = d.join("study.toml");
        std::fs::write(&f, text).unwrap();
        let out = d.join(format!("out-{}", what.replace(' ', "-")));
        let o = aptrial(&["study", f.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{what}: {err}");
        assert!(err.contains(expect), "{what}: {err}");
        assert!(err.contains("study.toml") || what == "a bad trial", "{what}: {err}");
        assert!(!out.join("study.json").exists(), "{what}");
    }
    // the same comparison, asked unpaired, runs and says so
    let f = d.join("study.toml");
    std::fs::write(
        &f,
        format!(
            "name = \"x\"\n[[entries]]\nlabel = \"a\"\ntrial = \"{t}\"\n[[entries]]\nlabel = \"b\"\ntrial = \"s7.toml\"\n\
             [[comparisons]]\na = \"a\"\nb = \"b\"\nunpaired = true\n"
        ),
    )
    .unwrap();
    let out = d.join("unpaired");
    let o = aptrial(&["study", f.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unpaired comparison"));
    let doc = json(&out.join("study.json"));
    assert_eq!(doc["comparisons"][0]["paired"], false);
    assert_eq!(doc["comparisons"][0]["cohorts"][0]["tests"][0][1]["test"], "Welch t (unpaired)");
    assert!(std::fs::read_to_string(out.join("study.html")).unwrap().contains("UNPAIRED"));
}

/// The shipped controller comparison: eight trials on the same 300 patients, every comparison
/// paired; the paper's controller beats open-loop basal on every subject.
#[test]
fn the_shipped_comparison_study_is_paired_throughout() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c");
    let o = aptrial(&["study", trials().join("compare/study.toml").to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc = json(&out.join("study.json"));
    let cmps = doc["comparisons"].as_array().unwrap();
    assert_eq!(cmps.len(), 6);
    assert!(cmps.iter().all(|c| c["paired"] == true));
    let basal = cmps.iter().find(|c| c["b"] == "basal ideal").unwrap();
    for co in basal["cohorts"].as_array().unwrap() {
        let tir = co["tests"].as_array().unwrap().iter().find(|t| t[0] == "tir_pct").unwrap();
        assert!(tir[1]["difference"].as_f64().unwrap() < -20.0 && tir[1]["p"].as_f64().unwrap() < 1e-10, "{tir}");
    }
}
