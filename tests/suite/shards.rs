//! Shards (`aptrial run --shard I/N`) and `aptrial merge`: a trial run whole and as shards merged
//! gives the same files bit for bit (only timing and provenance fields of summary.json differ);
//! shards that are not one trial exactly once, or damaged shard files, are bad input naming the
//! shard, and nothing is written.

use crate::common::{self, aptrial};
use std::path::{Path, PathBuf};
use std::process::Output;

/// summary.json's fields that may differ between a whole run and a merge: timing and provenance.
const PROVENANCE: [&str; 8] =
    ["setup_time_s", "wall_time_s", "threads", "gpu", "adapter", "backend_note", "shard", "merged_shards"];

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    o
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs `trial` whole into `root/whole` (with `whole` options) and as `n` shards into
/// `root/shard-i`, with `extra` options for every run; returns the shard folders.
fn whole_and_shards(trial: &Path, root: &Path, n: usize, extra: &[&str], whole: &[&str]) -> Vec<PathBuf> {
    let run = |out: &Path, more: &[&str]| {
        let mut args = vec!["run", s(trial), "--out", s(out), "--quiet"];
        args.extend_from_slice(extra);
        args.extend_from_slice(more);
        ok(aptrial(&args));
    };
    run(&root.join("whole"), whole);
    (0..n)
        .map(|i| {
            let dir = root.join(format!("shard-{i}"));
            run(&dir, &["--shard", &format!("{i}/{n}")]);
            dir
        })
        .collect()
}

fn summary(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    for k in PROVENANCE {
        v.as_object_mut().unwrap().remove(k);
    }
    v
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// Every file of `a` is in `b` with the same bytes, and `b` has no other; summary.json equal but
/// for [`PROVENANCE`].
fn same_result(a: &Path, b: &Path) {
    assert_eq!(names(a), names(b));
    same_files(a, b);
}

/// Every file of `a` is in `b` with the same bytes (summary.json but for [`PROVENANCE`]).
pub(crate) fn same_files(a: &Path, b: &Path) {
    for n in names(a) {
        if n != "summary.json" {
            assert!(std::fs::read(a.join(&n)).unwrap() == std::fs::read(b.join(&n)).unwrap(), "{n} differs");
        }
    }
    assert_eq!(summary(a), summary(b));
}

fn merge(out: &Path, shards: &[PathBuf]) -> Output {
    let mut args = vec!["merge", s(out)];
    args.extend(shards.iter().map(|p| s(p)));
    aptrial(&args)
}

/// A CGM and a quantized pump (draws keyed by lane: a shard's lanes must count from their cohort
/// index), three cohorts, traces across shard boundaries; and lanes that diverge (rows cut
/// short, empty metrics, traces cut at the divergence), with more shards than some slices have
/// lanes.
#[test]
fn a_trial_run_whole_and_as_shards_merges_to_the_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    let cgm = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/compare/basal_bolus_cgm.toml");
    let root = dir.path().join("cgm");
    let mut shards = whole_and_shards(&cgm, &root, 3, &["--lanes", "11", "--traces", "5"], &["--report"]);
    // a shard leaves the plots to the merge
    assert!(shards[0].join("histograms.bin").exists() && !shards[0].join("cvga.svg").exists());
    // given in any order
    shards.reverse();
    let out = root.join("merged");
    let mut args = vec!["merge", s(&out)];
    args.extend(shards.iter().map(|p| s(p)));
    args.push("--report");
    let o = ok(aptrial(&args));
    assert!(String::from_utf8_lossy(&o.stdout).contains("merged 3 shards"));
    let whole = root.join("whole");
    assert!(!out.join("histograms.bin").exists() && out.join("traces.csv").exists());
    // report.html holds timings and provenance; every other file must be the same
    let page = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(page.contains("<svg"), "the merged report has the plots");
    for d in [&whole, &out] {
        std::fs::remove_file(d.join("report.html")).unwrap();
    }
    same_result(&whole, &out);
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(m["merged_shards"], 3);
    // a shard's own lanes.csv holds its slice only: lane 4 of 11 starts shard 1 of 3 (11·1/3 = 3.67)
    let l1 = std::fs::read_to_string(root.join("shard-1/lanes.csv")).unwrap();
    assert_eq!(l1.lines().nth(1).unwrap().split(',').nth(2), Some("3"));

    let runaway = dir.path().join("runaway.toml");
    // a second cohort of 2 lanes: two of the 4 shards have none of its lanes
    let text = common::runaway(6);
    let cohort = text[text.find("[[cohorts]]").unwrap()..].replace("lanes = 6", "lanes = 2");
    std::fs::write(&runaway, format!("{text}\n{cohort}")).unwrap();
    let root = dir.path().join("runaway");
    let shards = whole_and_shards(&runaway, &root, 4, &["--traces", "6"], &[]);
    let out = root.join("merged");
    ok(merge(&out, &shards));
    let lanes = std::fs::read_to_string(out.join("lanes.csv")).unwrap();
    assert!(lanes.contains("diverged@"), "the test needs diverged lanes");
    same_result(&root.join("whole"), &out);
}

/// Bad `--shard` values exit 2 naming the option, writing nothing.
#[test]
fn a_malformed_shard_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let trial = dir.path().join("t.toml");
    std::fs::write(&trial, common::BASE).unwrap();
    let o = aptrial(&["run", s(&trial), "--shard", "0/2", "--report"]);
    assert_eq!(o.status.code(), Some(2), "--report with --shard: the merge writes the report");
    for bad in ["3/3", "a/b", "0/0", "1", "0/100001"] {
        let out = dir.path().join("out");
        let o = aptrial(&["run", s(&trial), "--out", s(&out), "--shard", bad]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{bad}: {err}");
        assert!(err.contains("--shard") && err.contains("I/N"), "{bad}: {err}");
        assert!(!out.exists());
    }
}

/// Asserts exit 2 with every one of `needles` in the message, and that `out` is untouched.
fn refused(out: &Path, shards: &[PathBuf], needles: &[&str]) {
    let before = out.exists().then(|| names(out));
    let o = merge(out, shards);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{needles:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "message should contain `{n}`: {err}");
    }
    assert_eq!(out.exists().then(|| names(out)), before, "nothing may be written");
}

#[test]
fn shards_of_other_runs_missing_duplicated_or_damaged_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let trial = dir.path().join("t.toml");
    std::fs::write(&trial, common::BASE.replace("lanes = 20", "lanes = 9")).unwrap();
    let root = dir.path();
    let shards = whole_and_shards(&trial, root, 3, &[], &[]);
    let out = root.join("merged");
    let shard = |name: &str, more: &[&str]| {
        let d = root.join(name);
        let mut args = vec!["run", s(&trial), "--out", s(&d), "--quiet"];
        args.extend_from_slice(more);
        ok(aptrial(&args));
        d
    };
    let (a, b, c) = (shards[0].clone(), shards[1].clone(), shards[2].clone());
    refused(&out, &[a.clone(), c.clone()], &["1/3", "missing"]);
    refused(&out, &[a.clone(), b.clone(), b.clone(), c.clone()], &["given twice", "shard-1"]);
    let seed = shard("seed", &["--shard", "1/3", "--seed", "8"]);
    refused(&out, &[a.clone(), seed, c.clone()], &["seed", "trial hash"]);
    let f32 = shard("f32", &["--shard", "1/3", "--precision", "f32"]);
    refused(&out, &[a.clone(), f32, c.clone()], &["f32", "precision"]);
    let plotless = shard("plotless", &["--shard", "1/3", "--no-plots"]);
    refused(&out, &[a.clone(), plotless, c.clone()], &["recorded", "plotless"]);
    let quarter = shard("quarter", &["--shard", "1/4"]);
    refused(&out, &[a.clone(), quarter, c.clone()], &["shard count", "quarter"]);
    refused(&out, &[a.clone(), root.join("whole"), c.clone()], &["not a shard", "whole"]);
    refused(&out, &[a.clone(), root.join("nowhere"), c.clone()], &["nowhere", "not a folder"]);
    // OUT may not be one of the shards
    refused(&a, &[a.clone(), b.clone(), c.clone()], &["one of the shards"]);
    // a report needs the plots, which need histograms
    let plain: Vec<PathBuf> =
        (0..3).map(|i| shard(&format!("plain{i}"), &["--shard", &format!("{i}/3"), "--no-plots"])).collect();
    let o = aptrial(&["merge", s(&out), s(&plain[0]), s(&plain[1]), s(&plain[2]), "--report"]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.exists(), "nothing may be written");
    ok(merge(&out, &plain));
    assert!(out.join("lanes.csv").exists() && !out.join("bands.csv").exists() && !out.join("cvga.svg").exists());
    std::fs::remove_dir_all(&out).unwrap();

    // damaged files: a copy of shard 1 with one file broken
    let broken = |name: &str, damage: &dyn Fn(&Path)| {
        let d = root.join(name);
        std::fs::create_dir_all(&d).unwrap();
        for f in names(&b) {
            std::fs::copy(b.join(&f), d.join(&f)).unwrap();
        }
        damage(&d);
        d
    };
    let cut = |d: &Path, file: &str, keep: usize| {
        let bytes = std::fs::read(d.join(file)).unwrap();
        std::fs::write(d.join(file), &bytes[..keep]).unwrap();
    };
    let lanes_len = std::fs::read(b.join("lanes.csv")).unwrap().len();
    let mid = broken("mid", &|d| cut(d, "lanes.csv", lanes_len - 10));
    refused(&out, &[a.clone(), mid.clone(), c.clone()], &["lanes.csv", "cut short"]);
    let text = std::fs::read_to_string(b.join("lanes.csv")).unwrap();
    let last_row = text.trim_end().rfind('\n').unwrap() + 1;
    let short = broken("short", &|d| cut(d, "lanes.csv", last_row));
    refused(&out, &[a.clone(), short, c.clone()], &["lanes.csv", "rows", "truncated"]);
    let nohist = broken("nohist", &|d| std::fs::remove_file(d.join("histograms.bin")).unwrap());
    refused(&out, &[a.clone(), nohist, c.clone()], &["histograms.bin", "nohist"]);
    let hist_len = std::fs::read(b.join("histograms.bin")).unwrap().len();
    let badhist = broken("badhist", &|d| cut(d, "histograms.bin", hist_len - 1));
    refused(&out, &[a.clone(), badhist, c.clone()], &["histograms.bin", "checksum"]);
    let nan = broken("nan", &|d| {
        let t = std::fs::read_to_string(d.join("lanes.csv")).unwrap();
        let row = t.lines().nth(1).unwrap();
        let mut cells: Vec<&str> = row.split(',').collect();
        cells[15] = "x";
        std::fs::write(d.join("lanes.csv"), t.replace(row, &cells.join(","))).unwrap();
    });
    refused(&out, &[a.clone(), nan, c.clone()], &["lanes.csv", "line 2", "tir_pct"]);

    // a merge that succeeded is left as it was by one that fails
    ok(merge(&out, &[a.clone(), b.clone(), c.clone()]));
    same_result(&root.join("whole"), &out);
    refused(&out, &[a, c], &["missing"]);
    same_result(&root.join("whole"), &out);
}

/// In memory, on the CPU and (when there is an adapter) the GPU: each shard's lanes are the
/// whole run's lanes of its slice exactly (outcomes, final states, traces), its histograms add up
/// to the whole run's; the CGM's draws are keyed by the cohort's lane index, not the slice's.
#[test]
fn each_shard_runs_the_whole_runs_lanes_on_either_backend() {
    use aptrial::run::{Backend, Engine, RunOptions, run_on};
    use aptrial::shard::Shard;
    use aptrial::sim::{Precision, Recording};
    let t = common::trial_with(
        &common::shipped("compare/basal_bolus_cgm.toml"),
        aptrial::trial::Overrides { lanes: Some(300), seed: None },
    );
    let mut engines = vec![(Engine::Cpu, Precision::F64)];
    if let Some(e) = crate::gpu::gpu_engine(Precision::F32) {
        engines.push((e, Precision::F32));
    }
    for (engine, p) in &engines {
        let opts = |shard| RunOptions {
            recording: Recording { bands: true, traces: 150 },
            shard,
            ..RunOptions::new(Backend::Cpu, *p)
        };
        let whole = run_on(&t, engine, &opts(None)).unwrap();
        let n = 3;
        let parts: Vec<_> =
            (0..n).map(|index| run_on(&t, engine, &opts(Some(Shard { index, count: n }))).unwrap()).collect();
        for (j, w) in whole.cohorts.iter().enumerate() {
            let mut counts = vec![0u64; w.bands.as_ref().unwrap().counts.len()];
            let mut traces = Vec::new();
            for (i, part) in parts.iter().enumerate() {
                let r = &part.cohorts[j];
                let range = Shard { index: i, count: n }.range(300);
                assert_eq!(r.first_lane, range.start);
                assert_eq!(r.outcomes[..], w.outcomes[range.clone()], "{p:?} cohort {j} shard {i}");
                // on the CPU the final states too; on the GPU a dispatch split other than the
                // whole run's may round the quantized pump's running total (total_uu, f32) one
                // ulp apart: a state no result reads, while the outcomes above are exact
                let k = w.state_names.len();
                if matches!(engine, Engine::Cpu) {
                    assert_eq!(r.final_states[..], w.final_states[range.start * k..range.end * k], "shard {i}");
                }
                assert_eq!(r.specs[..], w.specs[range.clone()]);
                for (c, v) in counts.iter_mut().zip(&r.bands.as_ref().unwrap().counts) {
                    *c += u64::from(*v);
                }
                traces.extend(r.traces.iter().cloned());
            }
            let want: Vec<u64> = w.bands.as_ref().unwrap().counts.iter().map(|&c| u64::from(c)).collect();
            assert!(counts == want, "{p:?} cohort {j}: histograms");
            assert_eq!(traces, w.traces, "{p:?} cohort {j}: traces");
            assert_eq!(w.traces.len(), 150);
        }
    }
}

/// `--shard 0/1` is a shard too (a Slurm array of one task), merged into the whole run; the
/// trial hash ignores where the file was read from and sees the seed and the lane counts.
#[test]
fn one_shard_of_one_merges_and_the_trial_hash_is_the_trials() {
    let dir = tempfile::tempdir().unwrap();
    let trial = dir.path().join("t.toml");
    std::fs::write(&trial, common::BASE).unwrap();
    let shards = whole_and_shards(&trial, dir.path(), 1, &["--traces", "2"], &[]);
    assert!(shards[0].join("histograms.bin").exists());
    let out = dir.path().join("merged");
    ok(merge(&out, &shards));
    same_result(&dir.path().join("whole"), &out);

    use aptrial::trial::{Overrides, Trial};
    let load = |path: &str, ov: Overrides| Trial::from_toml(Path::new(path), common::BASE, &ov).unwrap().hash();
    let h = load("a.toml", Overrides::default());
    assert!(h.starts_with("sha256:") && h.len() == 7 + 64, "{h}");
    assert_eq!(h, load("elsewhere/b.toml", Overrides::default()));
    assert_ne!(h, load("a.toml", Overrides { seed: Some(8), lanes: None }));
    assert_ne!(h, load("a.toml", Overrides { seed: None, lanes: Some(21) }));
}
