//! lanes.parquet (`--lanes-format`): every value equal to lanes.csv's (the numbers' shortest text
//! the same, nulls where the CSV is empty), row groups every 2^18 lanes of a cohort, the same
//! bytes whatever the chunks and after a merge of shards, read back by `aptrial report`; damaged
//! or mismatched parquet shards refused; and (with pyarrow) readable outside Rust.

use crate::common::{self, aptrial};
use aptrial::report::lanes_parquet::{LaneStatus, LanesReader, ROW_GROUP_LANES};
use aptrial::report::output::{AUTO_PARQUET_ABOVE_LANES, LanesFormat, lanes_header};
use aptrial::report::plots::PlotData;
use aptrial::report::text::push_f64;
use std::path::Path;
use std::process::{Command, Output};

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    o
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn text(v: f64) -> String {
    let mut b = Vec::new();
    push_f64(&mut b, v);
    String::from_utf8(b).unwrap()
}

/// lanes.csv's rows rebuilt from lanes.parquet: the same text, cell by cell.
fn csv_from_parquet(path: &Path) -> Vec<Vec<String>> {
    let file = LanesReader::open(path).unwrap();
    let mut rows = Vec::new();
    for g in 0..file.row_groups() {
        let r = file.read(g).unwrap();
        let mut ok = 0;
        for (k, st) in r.status.iter().enumerate() {
            let mut row = vec![r.cohort.to_string(), r.subject.clone(), r.lane[k].to_string()];
            row.extend(r.inputs.iter().map(|c| text(c[k])));
            let mut status = Vec::new();
            st.push_text(&mut status);
            if *st == LaneStatus::Ok {
                row.extend(r.metrics.iter().map(|c| text(c[ok])));
                row.push(r.zone[ok].name().to_string());
                ok += 1;
            } else {
                row.extend(std::iter::repeat_n(String::new(), r.metrics.len() + 1));
            }
            row.push(String::from_utf8(status).unwrap());
            rows.push(row);
        }
    }
    rows
}

fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), lanes_header().join(","));
    lines.map(|l| l.split(',').map(String::from).collect()).collect()
}

/// A CGM trial (three cohorts) and lanes that diverge (empty metrics and zones), written both ways.
#[test]
fn lanes_parquet_holds_lanes_csv_values() {
    let dir = tempfile::tempdir().unwrap();
    let runaway = dir.path().join("runaway.toml");
    std::fs::write(&runaway, common::runaway(12)).unwrap();
    let cgm = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/compare/basal_bolus_cgm.toml");
    for (trial, more) in [(cgm.as_path(), ["--lanes", "30"]), (runaway.as_path(), ["--seed", "7"])] {
        let out = dir.path().join("both");
        let mut args =
            vec!["run", s(trial), "--out", s(&out), "--quiet", "--lanes-format", "both", "--precision", "f32"];
        args.extend(more);
        ok(aptrial(&args));
        let want = csv_rows(&out.join("lanes.csv"));
        assert!(want.len() >= 12);
        assert_eq!(csv_from_parquet(&out.join("lanes.parquet")), want, "{}", trial.display());
        let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
        assert!(summary.contains("\"lane_files\": [\n    \"lanes.csv\",\n    \"lanes.parquet\"\n  ]"));
        // aptrial report reads the CVGA's points from either file
        let from_csv = PlotData::load(&out).unwrap();
        std::fs::remove_file(out.join("lanes.csv")).unwrap();
        let edited = summary.replace("\"lanes.csv\",\n    \"lanes.parquet\"", "\"lanes.parquet\"");
        std::fs::write(out.join("summary.json"), edited).unwrap();
        assert!(PlotData::load(&out).unwrap() == from_csv);
        ok(aptrial(&["report", s(&out)]));
        if trial == runaway {
            assert!(want.iter().any(|r| r.last().unwrap().starts_with("diverged@")), "the test needs diverged lanes");
        }
    }
}

/// More lanes than a row group: the groups fall at lanes 0 and 2^18 of each cohort whatever the
/// chunks; three shards (their boundaries not at a group's) merge to the whole run's bytes.
#[test]
fn row_groups_every_2_18_lanes_and_shards_merge_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let trial = dir.path().join("big.toml");
    let lanes = ROW_GROUP_LANES + 3;
    let short = common::BASE
        .replace("duration_min = 1440.0", "duration_min = 30.0")
        .replace("time_min = 10.0", "time_min = 5.0");
    let two = format!("{short}\n{}", &short[short.find("[[cohorts]]").unwrap()..].replace("lanes = 20", "lanes = 4"));
    std::fs::write(&trial, two.replace("lanes = 20", &format!("lanes = {lanes}"))).unwrap();
    let run = |out: &Path, more: &[&str]| {
        let mut args = vec!["run", s(&trial), "--out", s(out), "--quiet", "--no-plots", "--precision", "f32"];
        args.extend_from_slice(more);
        ok(aptrial(&args));
        std::fs::read(out.join("lanes.parquet")).unwrap()
    };
    // auto: more than AUTO_PARQUET_ABOVE_LANES lanes in the trial
    assert!(lanes > AUTO_PARQUET_ABOVE_LANES);
    let whole = run(&dir.path().join("whole"), &[]);
    assert!(!dir.path().join("whole/lanes.csv").exists());
    let f = LanesReader::open(&dir.path().join("whole/lanes.parquet")).unwrap();
    let groups: Vec<(usize, usize, i64)> = (0..f.row_groups())
        .map(|g| {
            let r = f.read(g).unwrap();
            (r.cohort, r.len(), r.lane[0])
        })
        .collect();
    assert_eq!(groups, [(0, ROW_GROUP_LANES, 0), (0, 3, ROW_GROUP_LANES as i64), (1, 4, 0)]);
    assert!(run(&dir.path().join("chunked"), &["--chunk-lanes", "100000"]) == whole, "chunks change the file");
    let shards: Vec<String> = (0..3)
        .map(|i| {
            let d = dir.path().join(format!("shard-{i}"));
            run(&d, &["--shard", &format!("{i}/3")]);
            s(&d).to_string()
        })
        .collect();
    let out = dir.path().join("merged");
    let mut args = vec!["merge", s(&out)];
    args.extend(shards.iter().map(String::as_str));
    ok(aptrial(&args));
    assert!(std::fs::read(out.join("lanes.parquet")).unwrap() == whole, "the merge's lanes.parquet differs");
    assert!(!out.join("lanes.csv").exists());
    let a: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let b: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("whole/summary.json")).unwrap()).unwrap();
    assert_eq!(a["cohorts"], b["cohorts"]);
    assert_eq!(a["lane_files"], serde_json::json!(["lanes.parquet"]));
}

#[test]
fn auto_writes_csv_for_small_trials_and_parquet_for_big_ones() {
    assert_eq!(LanesFormat::Auto.files(AUTO_PARQUET_ABOVE_LANES), ["lanes.csv"]);
    assert_eq!(LanesFormat::Auto.files(AUTO_PARQUET_ABOVE_LANES + 1), ["lanes.parquet"]);
    assert_eq!(LanesFormat::Csv.files(usize::MAX), ["lanes.csv"]);
    assert_eq!(LanesFormat::Both.files(1), ["lanes.csv", "lanes.parquet"]);
    assert!(LanesFormat::None.files(1).is_empty());
}

fn refused(o: Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    for n in needles {
        assert!(err.contains(n), "`{n}` not in: {err}");
    }
}

/// A truncated or foreign lanes.parquet, shards of different lane formats, a shard without a
/// lane file, a report with none: exit 2 naming the file and what is wrong.
#[test]
fn damaged_or_mismatched_parquet_shards_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let trial = dir.path().join("t.toml");
    std::fs::write(&trial, common::BASE.replace("lanes = 20", "lanes = 9")).unwrap();
    let run = |name: &str, more: &[&str]| {
        let d = dir.path().join(name);
        let mut args = vec!["run", s(&trial), "--out", s(&d), "--quiet"];
        args.extend_from_slice(more);
        ok(aptrial(&args));
        d
    };
    let a = run("a", &["--shard", "0/2", "--lanes-format", "parquet"]);
    let b = run("b", &["--shard", "1/2", "--lanes-format", "parquet"]);
    let csv = run("csv", &["--shard", "1/2"]);
    let out = dir.path().join("merged");
    let merge = |shards: &[&Path]| {
        let mut args = vec!["merge", s(&out)];
        args.extend(shards.iter().map(|p| s(p)));
        aptrial(&args)
    };
    refused(merge(&[&a, &csv]), &["lane files", "lanes.parquet", "lanes.csv"]);
    assert!(!out.exists(), "nothing may be written");
    let copy = |name: &str| {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        for e in std::fs::read_dir(&b).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), d.join(e.file_name())).unwrap();
        }
        d
    };
    let cut = copy("cut");
    let bytes = std::fs::read(cut.join("lanes.parquet")).unwrap();
    std::fs::write(cut.join("lanes.parquet"), &bytes[..bytes.len() / 2]).unwrap();
    refused(merge(&[&a, &cut]), &["lanes.parquet", "cut", "not a readable Parquet file"]);
    let gone = copy("gone");
    std::fs::remove_file(gone.join("lanes.parquet")).unwrap();
    refused(merge(&[&a, &gone]), &["lanes.parquet", "gone", "can't read"]);
    // another shard's file: the right format, the wrong lanes
    let other = copy("other");
    std::fs::copy(a.join("lanes.parquet"), other.join("lanes.parquet")).unwrap();
    refused(merge(&[&a, &other]), &["lanes.parquet", "other", "expected cohort 0 lane 4, found cohort 0 lane 0"]);
    // a CSV under the Parquet name
    let foreign = copy("foreign");
    std::fs::copy(csv.join("lanes.csv"), foreign.join("lanes.parquet")).unwrap();
    refused(merge(&[&a, &foreign]), &["lanes.parquet", "foreign", "not a readable Parquet file"]);
    ok(merge(&[&a, &b]));
    assert!(out.join("lanes.parquet").exists());

    let o = aptrial(&["run", s(&trial), "--out", s(&dir.path().join("x")), "--shard", "0/2", "--lanes-format", "none"]);
    refused(o, &["--lanes-format", "merge"]);
    assert!(!dir.path().join("x").exists());
    let none = run("none", &["--lanes-format", "none"]);
    assert!(!none.join("lanes.csv").exists() && !none.join("lanes.parquet").exists() && none.join("cvga.svg").exists());
    refused(aptrial(&["report", s(&none)]), &["no lane file", "--lanes-format none"]);
}

/// pyarrow reads lanes.parquet to the values of lanes.csv, and DuckDB queries it (scripts/
/// check_parquet.py). Skips with a printed reason without python3 and pyarrow, unless
/// APTRIAL_REQUIRE_PYARROW is set (as `.ci/run` does), when it fails.
#[test]
fn pyarrow_and_duckdb_read_lanes_parquet() {
    let have =
        Command::new("python3").args(["-c", "import pyarrow, duckdb"]).output().is_ok_and(|o| o.status.success());
    if !have {
        assert!(
            std::env::var_os("APTRIAL_REQUIRE_PYARROW").is_none(),
            "APTRIAL_REQUIRE_PYARROW is set and python3 can't import pyarrow and duckdb (pip install pyarrow duckdb)"
        );
        eprintln!("skipping: python3 with pyarrow and duckdb is not here");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let runaway = dir.path().join("runaway.toml");
    std::fs::write(&runaway, common::runaway(12)).unwrap();
    ok(aptrial(&["run", s(&runaway), "--out", s(dir.path()), "--quiet", "--lanes-format", "both"]));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_parquet.py");
    let o = ok(Command::new("python3").arg(script).arg(dir.path()).output().unwrap());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("equal: 12 rows"), "{out}");
}
