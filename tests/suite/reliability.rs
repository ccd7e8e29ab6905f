//! Inputs that used to crash, hang, truncate or mix results, each pinned by a regression test:
//! bounds on every size and magnitude, exact-length arrays, folder names, result sets replaced
//! whole, interrupted runs, result files with non-finite values, messages that name the right
//! field once.

use crate::common;

use common::{BASE, aptrial};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs `aptrial args`, killing it after `secs` (a hang fails the test instead of the suite).
fn aptrial_within(args: &[&str], secs: u64) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_aptrial"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(secs) {
            let _ = child.kill();
            panic!("aptrial {args:?} did not finish within {secs} s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn set(from: &str, to: &str) -> String {
    assert!(BASE.contains(from), "{from}");
    BASE.replacen(from, to, 1)
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `validate` and `run` of `text` both exit 2 naming `field` (once) and write nothing; returns
/// the message.
fn rejected(text: &str, extra: &[&str], field: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let trial = write(dir.path(), "trial.toml", text);
    let out = dir.path().join("out");
    let mut args = vec!["run", trial.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"];
    args.extend_from_slice(extra);
    let o = aptrial_within(&args, 60);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{field}: {err}");
    assert!(err.contains(field), "should name {field}: {err}");
    assert!(!out.exists(), "nothing may be written: {err}");
    err
}

#[test]
fn sizes_and_magnitudes_are_bounded_before_anything_runs() {
    // lanes: a count that can't be held, from the file and from the command line
    rejected(&set("lanes = 20", "lanes = 1000000000000"), &[], "cohorts[0].lanes");
    rejected(BASE, &["--lanes", "18446744073709551615"], "--lanes");
    rejected(BASE, &["--lanes", "1000000001"], "--lanes");
    // more lanes than one run holds: a trial of them runs as shards
    let err = rejected(BASE, &["--lanes", "10000001"], "--shard");
    assert!(err.contains("at most 10000000") && err.contains("N >= 2") && err.contains("aptrial merge"), "{err}");
    // two cohorts of 6e6 pass one by one but not together in one run; and 6e8 each not in a trial
    let two = |n: &str| {
        format!(
            "{}\n{}",
            set("lanes = 20", &format!("lanes = {n}")),
            &BASE[BASE.find("[[cohorts]]").unwrap()..].replace("lanes = 20", &format!("lanes = {n}"))
        )
    };
    rejected(&two("6000000"), &[], "12000000 lanes");
    rejected(&two("600000000"), &[], "lanes in all");
    let err = rejected(&two("600000000"), &["--shard", "0/2"], "lanes in all");
    assert!(err.contains("cohorts[*].lanes"), "{err}");
    // threads, traces, seed
    rejected(BASE, &["--threads", "40000"], "--threads");
    rejected(BASE, &["--lanes", "100000", "--traces", "100000"], "--traces");
    rejected(BASE, &["--seed", "18446744073709551615"], "--seed");
    // physical magnitudes
    rejected(&set("u_max_u_per_h = 10.0", "u_max_u_per_h = 1e308"), &[], "cohorts[0].u_max_u_per_h");
    rejected(&set("[variability]", "[initial]\nx3_uU_ml = 1e300\n[variability]"), &[], "initial.x3_uU_ml");
    rejected(&set("[variability]", "[initial]\nx2_per_min = 50.0\n[variability]"), &[], "initial.x2_per_min");
    rejected(&set("carbs_g = 75.0", "carbs_g = 1e9"), &[], "meals[0].carbs_g");
    rejected(&set("target_mg_dl = 120.0", "target_mg_dl = 1e6"), &[], "cohorts[0].target_mg_dl");
    rejected(&set("dt_min = 1.0", "dt_min = 1e-300"), &[], "dt_min");
    rejected(&set("[variability]", "[meal_model]\ntmax_min = 1e200\n[variability]"), &[], "meal_model.tmax_min");
    // gains of 1e100 name the controller gain, in exponent form
    let err =
        rejected(&set("controller_gains = [400.0", "controller_gains = [1e100"), &[], "cohorts[0].controller_gains[0]");
    assert!(err.contains("1e100") && !err.contains("00000000000"), "{err}");
    let err =
        rejected(&set("observer_gains = [-0.02", "observer_gains = [-1e300"), &[], "cohorts[0].observer_gains[0]");
    assert!(err.len() < 300, "{err}");
    // a 0-step grid names duration_min, not control_period_min
    let err = rejected(&set("duration_min = 1440.0", "duration_min = 1e-300"), &[], "duration_min");
    assert!(!err.contains("control_period_min"), "{err}");
    // what the outputs need: labels, names, meals
    rejected(&set("subject = 1", "subject = 1\nlabel = \"a\\u0007b\""), &[], "cohorts[0].label");
    rejected(&set("name = \"base\"", &format!("name = \"{}\"", "n".repeat(300))), &[], "name");
    let meals: String = (0..10_000).map(|i| format!("[[meals]]\ntime_min = {}.0\ncarbs_g = 1.0\n", i % 1440)).collect();
    rejected(&set("[variability]", &format!("{meals}[variability]")), &[], "meals");
    // command-line options with a stated range
    rejected(BASE, &["--backend", "gpu", "--gpu-max-body-steps", "7"], "--gpu-max-body-steps");
    rejected(BASE, &["--gpu-dispatch-ms", "1e300"], "--gpu-dispatch-ms");
}

#[test]
fn a_missing_field_names_its_table() {
    let err = rejected(&set("lanes = 20\n", ""), &[], "cohorts[0]");
    assert!(err.contains("missing field `lanes`"), "{err}");
    let err = rejected(&set("name = \"base\"\n", ""), &[], "missing field `name`");
    assert!(err.contains("top level") && !err.contains("key `"), "{err}");
}

#[test]
fn options_outside_their_range_are_refused() {
    for args in [
        vec!["bench", "--repeat", "0"],
        vec!["design", "x.toml", "--out", "y.toml", "--tuning-lanes", "1000000000000"],
        vec!["certify", "x.toml", "--glucose-range", "40,1e300"],
    ] {
        let o = aptrial(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
    }
}

#[test]
fn arrays_have_exactly_their_length() {
    rejected(&set("controller_gains = [400.0", "controller_gains = [1.0, 400.0"), &[], "controller_gains");
    rejected(
        &set("observer_gains = [-0.02, 0.0001, 0.0, 0.0]", "observer_gains = [-0.02, 0.0001, 0.0]"),
        &[],
        "observer_gains",
    );
    let err = rejected(
        &set("[variability]", "[initial]\nx1_mg_dl = { uniform = [80, 140, 1000] }\n[variability]"),
        &[],
        "x1_mg_dl",
    );
    assert!(err.contains("exactly 2"), "{err}");
}

#[test]
fn a_trial_name_is_one_folder_name() {
    for bad in ["..", "/tmp/x", "../../x", "a/b", "a\\\\b", ".hidden", " padded "] {
        rejected(&set("name = \"base\"", &format!("name = \"{bad}\"")), &[], "name");
    }
    // and a good one still lands under results/
    let dir = tempfile::tempdir().unwrap();
    let trial = write(dir.path(), "t.toml", &set("name = \"base\"", "name = \"base 2-a_b.c\""));
    let o = Command::new(env!("CARGO_BIN_EXE_aptrial"))
        .current_dir(dir.path())
        .args(["run", trial.to_str().unwrap(), "-q", "--no-plots"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(dir.path().join("results/base 2-a_b.c/summary.json").exists());
}

#[test]
fn os_errors_are_printed_once_and_a_file_is_not_a_folder() {
    let dir = tempfile::tempdir().unwrap();
    let trial = write(dir.path(), "t.toml", BASE);
    let file = write(dir.path(), "afile", "x");
    let o = aptrial(&["run", trial.to_str().unwrap(), "--out", file.to_str().unwrap(), "-q"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("not a folder"), "{err}");
    let o = aptrial(&["validate", dir.path().join("missing.toml").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(err.matches("os error").count(), 1, "{err}");
    let o = aptrial(&["run", trial.to_str().unwrap(), "--out", file.join("sub").to_str().unwrap(), "-q"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.matches("os error").count() <= 1, "{err}");
}

/// Lists a folder's file names, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

#[test]
fn a_run_replaces_every_result_file_of_the_last_run_and_only_those() {
    let dir = tempfile::tempdir().unwrap();
    let trial = write(dir.path(), "t.toml", BASE);
    let out = dir.path().join("out");
    let o =
        aptrial(&["run", trial.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q", "--traces", "2", "--report"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["traces.csv", "report.html", "bands.csv", "cvga.png", "summary.json"] {
        assert!(out.join(f).exists(), "{f}");
    }
    write(&out, "certificate.json", "{}");
    write(&out, "notes.txt", "mine");
    let o = aptrial(&["run", trial.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q", "--no-plots"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(names(&out), ["certificate.json", "lanes.csv", "notes.txt", "summary.json"]);
    // every file a run writes is one it owns
    for f in ["summary.json", "lanes.csv", "bands.csv", "traces.csv", "report.html"] {
        assert!(aptrial::report::output::RUN_FILES.contains(&f));
    }
    for (fig, _) in aptrial::report::plots::FIGURES {
        assert!(aptrial::report::output::RUN_FILES.contains(&format!("{fig}.svg").as_str()));
        assert!(aptrial::report::output::RUN_FILES.contains(&format!("{fig}.png").as_str()));
    }
}

#[test]
fn a_failed_swap_leaves_the_earlier_set_whole() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path();
    let one = |name: &str, text: &'static str| aptrial::report::output::bytes_file(name, text.as_bytes().to_vec());
    aptrial::report::output::write_run_files(
        out,
        vec![one("summary.json", "old"), one("lanes.csv", "old"), one("traces.csv", "old")],
    )
    .unwrap();
    // a folder where bands.csv must go: its rename fails after summary.json's backup was made
    std::fs::create_dir(out.join("bands.csv")).unwrap();
    std::fs::write(out.join("bands.csv/x"), "x").unwrap();
    let e = aptrial::report::output::write_run_files(
        out,
        vec![one("summary.json", "new"), one("lanes.csv", "new"), one("bands.csv", "new")],
    );
    assert!(e.is_err());
    assert_eq!(std::fs::read_to_string(out.join("summary.json")).unwrap(), "old");
    assert_eq!(std::fs::read_to_string(out.join("lanes.csv")).unwrap(), "old");
    assert_eq!(std::fs::read_to_string(out.join("traces.csv")).unwrap(), "old");
    assert_eq!(names(out), ["bands.csv", "lanes.csv", "summary.json", "traces.csv"], "no temporaries or backups left");
}

#[test]
fn stale_temporaries_of_dead_processes_are_removed() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path();
    // no process has this id (Linux's pid_max is at most 2^22)
    write(out, ".lanes.csv.tmp-999999999", "stale");
    write(out, ".summary.json.old-999999998", "stale");
    let mine = format!(".lanes.csv.tmp-{}", std::process::id());
    write(out, &mine, "in use");
    aptrial::report::output::write_files(out, vec![aptrial::report::output::bytes_file("x.txt", b"x".to_vec())])
        .unwrap();
    let left = names(out);
    assert!(!left.iter().any(|n| n.contains("99999999")), "{left:?}");
    if Path::new("/proc/self").exists() {
        assert!(left.contains(&mine), "a live process's temporary stays: {left:?}");
    }
}

/// SIGTERM and SIGINT while the result files are being written (lanes.csv or lanes.parquet):
/// exit 143 / 130, and no temporary left behind. The run is big enough (lanes.csv of some 20 MB) that the signal arrives while a
/// temporary exists; the test waits for one to appear.
#[test]
fn an_interrupted_run_leaves_no_temporaries() {
    if !Path::new("/proc/self").exists() {
        return;
    }
    // lanes.csv written on the run's threads, lanes.parquet on a writer thread of its own
    let cases = [("-TERM", 143, "csv"), ("-INT", 130, "csv"), ("-TERM", 143, "parquet"), ("-INT", 130, "parquet")];
    for (sig, code, format) in cases {
        let dir = tempfile::tempdir().unwrap();
        let trial = write(
            dir.path(),
            "t.toml",
            &set("lanes = 20", "lanes = 100000").replace("duration_min = 1440.0", "duration_min = 60.0"),
        );
        let out = dir.path().join("out");
        let mut child = Command::new(env!("CARGO_BIN_EXE_aptrial"))
            .args(["run", trial.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q", "--no-plots"])
            .args(["--lanes-format", format])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let start = Instant::now();
        let mut signalled = false;
        while start.elapsed() < Duration::from_secs(60) {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            let tmp = out.exists() && names(&out).iter().any(|n| n.contains(".tmp-"));
            if tmp {
                Command::new("kill").args([sig, &child.id().to_string()]).status().unwrap();
                signalled = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let o = child.wait_with_output().unwrap();
        if !signalled {
            eprintln!("{sig} ({format}): the run finished before a temporary was seen; nothing to check");
            continue;
        }
        assert_eq!(o.status.code(), Some(code), "{}", String::from_utf8_lossy(&o.stderr));
        let left = names(&out);
        assert!(!left.iter().any(|n| n.starts_with('.')), "{sig} ({format}): {left:?}");
        assert!(!left.contains(&"summary.json".to_string()), "{sig} ({format}): {left:?}");
    }
}

#[test]
fn result_files_with_non_finite_or_out_of_range_values_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let trial = write(dir.path(), "t.toml", BASE);
    let out = dir.path().join("out");
    let o = aptrial(&["run", trial.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"]);
    assert!(o.status.success());
    let bands = std::fs::read_to_string(out.join("bands.csv")).unwrap();
    let lanes = std::fs::read_to_string(out.join("lanes.csv")).unwrap();
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
    // the last field of the first data row of bands.csv (an insulin p95)
    let edit_last = |text: &str, v: &str| {
        let mut rows: Vec<String> = text.lines().map(String::from).collect();
        let (head, _) = rows[1].rsplit_once(',').unwrap();
        rows[1] = format!("{head},{v}");
        rows.join("\n") + "\n"
    };
    let cases: Vec<(&str, String)> = vec![
        ("bands.csv", edit_last(&bands, "inf")),
        ("bands.csv", edit_last(&bands, "NaN")),
        ("bands.csv", edit_last(&bands, "1e300")),
        ("bands.csv", bands.replacen("\n0,1,0,", "\n0,1,-1e300,", 1)),
        ("lanes.csv", {
            // max_mg_dl of the first lane
            let mut rows: Vec<String> = lanes.lines().map(String::from).collect();
            let at = rows[0].split(',').position(|c| c == "max_mg_dl").unwrap();
            let mut f: Vec<&str> = rows[1].split(',').collect();
            f[at] = "inf";
            rows[1] = f.join(",");
            rows.join("\n") + "\n"
        }),
        ("summary.json", summary.replacen("\"duration_min\": 1440.0", "\"duration_min\": 1e300", 1)),
    ];
    for (file, text) in cases {
        let d = tempfile::tempdir().unwrap();
        for f in ["summary.json", "lanes.csv", "bands.csv"] {
            std::fs::copy(out.join(f), d.path().join(f)).unwrap();
        }
        let unchanged = std::fs::read_to_string(d.path().join(file)).unwrap() == text;
        std::fs::write(d.path().join(file), &text).unwrap();
        let o = aptrial_within(&["report", d.path().to_str().unwrap()], 60);
        if unchanged {
            assert!(o.status.success());
            continue;
        }
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{file}: {err}");
        assert!(err.contains(file), "{err}");
        assert!(!d.path().join("report.html").exists());
    }
    // a bad certificate.json is called a certificate
    std::fs::write(out.join("certificate.json"), "{ not json").unwrap();
    let o = aptrial(&["report", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("not a certificate"), "{err}");
}

#[test]
fn a_changed_gain_marks_the_recorded_certificate_as_not_holding() {
    let dir = tempfile::tempdir().unwrap();
    let text = common::shipped("scenario2c.toml");
    let stale = text.replacen("controller_gains = [2.752917344751354e3", "controller_gains = [1.0e3", 1);
    assert_ne!(text, stale);
    for (name, t, holds) in [("ok.toml", &text, true), ("stale.toml", &stale, false)] {
        let trial = write(dir.path(), name, t);
        let out = dir.path().join(name.replace(".toml", ""));
        let o = aptrial(&[
            "run",
            trial.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "-q",
            "--lanes",
            "4",
            "--report",
        ]);
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let first = stdout.lines().find(|l| l.contains("certificate:")).unwrap();
        assert_eq!(first.contains("holds for these gains") && !first.contains("does not hold"), holds, "{first}");
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["cohorts"][0]["certificate_check"]["controller_holds"], holds);
        assert_eq!(summary["cohorts"][1]["certificate_check"]["controller_holds"], true);
        let html = std::fs::read_to_string(out.join("report.html")).unwrap();
        assert_eq!(html.contains("does not hold for these gains"), !holds);
        // the reference note says what is true of these gains
        assert!(stdout.contains("designed and certified") && !stdout.contains("provisional"), "{stdout}");
    }
}

#[test]
fn short_runs_print_their_time_with_significant_digits() {
    assert_eq!(aptrial::report::terminal::seconds(0.00412), "0.00412 s");
    assert_eq!(aptrial::report::terminal::seconds(0.52), "0.52 s");
    assert_eq!(aptrial::report::terminal::seconds(12.314), "12.31 s");
    assert_eq!(aptrial::report::terminal::seconds(0.0), "0.00 s");
}

#[test]
fn gpu_commands_print_no_xdg_runtime_warning() {
    let o = Command::new(env!("CARGO_BIN_EXE_aptrial")).arg("adapters").env_remove("XDG_RUNTIME_DIR").output().unwrap();
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
}

#[test]
fn histograms_that_would_overflow_their_counters_are_refused() {
    use aptrial::metrics::bands::{BandGrid, CohortBands};
    let grid = BandGrid::new(1 << 22);
    assert!(CohortBands::fits(grid, 2000));
    assert!(!CohortBands::fits(grid, 3_000_000));
    let mut a = CohortBands::new(BandGrid::new(10));
    let mut b = CohortBands::new(BandGrid::new(10));
    a.counts[0] = u32::MAX;
    b.counts[0] = 1;
    a.add(&b);
    assert!(a.inconsistent, "an overflow must be flagged, not wrapped");
}

#[test]
fn the_model_document_is_in_the_repository_and_every_reference_points_there() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let doc = std::fs::read_to_string(root.join("docs/MODEL.md")).unwrap();
    for must in ["## Units", "## The time grid", "## Metrics", "18.461365", "Departure", "1e-30", "1e30"] {
        assert!(doc.contains(must), "docs/MODEL.md lacks {must}");
    }
    let mut files = vec![root.join("README.md"), root.join("ARCHITECTURE.md"), root.join("trials/README.md")];
    for dir in ["src", "crates", "trials"] {
        let mut stack = vec![root.join(dir)];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else if p.extension().is_some_and(|x| x == "rs" || x == "toml" || x == "md") {
                    files.push(p);
                }
            }
        }
    }
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        for (i, _) in text.match_indices("MODEL.md") {
            assert!(text[..i].ends_with("docs/"), "{}: a reference to MODEL.md outside docs/", f.display());
        }
    }
}

#[test]
fn an_unknown_binding_is_none_not_a_slot() {
    assert_eq!(aptrial::backend::gpu::layout::binding("no such binding"), None);
    assert!(aptrial::backend::gpu::layout::binding("plant").is_some());
}
