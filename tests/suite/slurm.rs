//! The Slurm scripts for real: a private single-node cluster (scripts/slurm/local-cluster.sh:
//! munged, slurmctld, slurmd), a 4-task array of shards and the merge that depends on it
//! (scripts/slurm/submit.sh), and the merged result equal to the unsharded run's. Needs Debian's
//! slurm-wlm and munge: without them the test skips with a printed reason, unless
//! APTRIAL_REQUIRE_SLURM is set (as `.ci/run` does), when it fails.

use crate::common::aptrial;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Stops the cluster however the test ends.
struct Cluster(PathBuf);

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new(script("local-cluster.sh")).arg("stop").arg(&self.0).status();
    }
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm").join(name)
}

fn have(program: &str) -> bool {
    Command::new("sh").args(["-c", &format!("command -v {program}")]).output().is_ok_and(|o| o.status.success())
}

#[test]
fn a_slurm_array_of_shards_and_its_merge_give_the_unsharded_result() {
    let missing: Vec<&str> =
        ["sbatch", "squeue", "slurmctld", "slurmd", "munged"].into_iter().filter(|p| !have(p)).collect();
    if !missing.is_empty() {
        assert!(
            std::env::var_os("APTRIAL_REQUIRE_SLURM").is_none(),
            "APTRIAL_REQUIRE_SLURM is set and {} are missing (apt-get install slurm-wlm munge)",
            missing.join(", ")
        );
        eprintln!("skipping: no Slurm here ({} missing)", missing.join(", "));
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cluster = dir.path().join("cluster");
    let started = Command::new(script("local-cluster.sh")).arg("start").arg(&cluster).output().unwrap();
    let _stop = Cluster(cluster.clone());
    assert!(started.status.success(), "the cluster did not start: {}", String::from_utf8_lossy(&started.stderr));
    let conf = cluster.join("slurm.conf");

    let trial = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/compare/basal_bolus_cgm.toml");
    let opts = ["--lanes", "40", "--traces", "3"];
    let out = dir.path().join("merged");
    let submitted = Command::new(script("submit.sh"))
        .arg(&trial)
        .arg("4")
        .arg(&out)
        .args(opts)
        .env("SLURM_CONF", &conf)
        .env("APTRIAL", env!("CARGO_BIN_EXE_aptrial"))
        .env("APTRIAL_BACKEND", "cpu")
        .output()
        .unwrap();
    assert!(submitted.status.success(), "sbatch failed: {}", String::from_utf8_lossy(&submitted.stderr));
    let jobs = std::fs::read_to_string(out.join("slurm-jobs")).unwrap();

    // the unsharded run meanwhile, on this process's side
    let whole = dir.path().join("whole");
    let mut args = vec!["run", trial.to_str().unwrap(), "--out", whole.to_str().unwrap(), "--quiet"];
    args.extend(opts);
    assert!(aptrial(&args).status.success());

    // wait until neither job is queued or running
    let ids = jobs.split_whitespace().collect::<Vec<_>>().join(",");
    let start = Instant::now();
    loop {
        let q = Command::new("squeue").args(["-h", "-j", &ids]).env("SLURM_CONF", &conf).output().unwrap();
        if q.status.success() && q.stdout.iter().all(u8::is_ascii_whitespace) {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(150), "the jobs did not finish in 150 s: {}", ids);
        std::thread::sleep(Duration::from_millis(500));
    }
    let log = |pattern: &str| -> String {
        let mut text = String::new();
        for d in [out.clone(), out.join("shards")] {
            for e in std::fs::read_dir(d).unwrap().flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with(pattern) {
                    text += &std::fs::read_to_string(e.path()).unwrap_or_default();
                }
            }
        }
        text
    };
    assert!(
        out.join("summary.json").exists(),
        "no merged result; shard logs:\n{}\nmerge log:\n{}",
        log("aptrial-shard"),
        log("aptrial-merge")
    );
    assert!(log("aptrial-merge").contains("merged 4 shards"), "{}", log("aptrial-merge"));
    for i in 0..4 {
        assert!(out.join(format!("shards/shard-{i}-of-4/histograms.bin")).exists());
    }
    crate::shards::same_files(&whole, &out);
}
