//! A mutation fuzzer of trial files, bounded for CI: the shipped trials and the test base trial,
//! mutated (numbers replaced by extreme values, lines dropped, repeated or swapped, strings
//! replaced, bytes inserted, the text cut), each parsed and resolved and, when it resolves, run
//! briefly. No case may panic or hang (the whole loop has a deadline), and a trial that resolves
//! must hold finite values and give finite statistics.

use crate::common;

use aptrial::run::{Backend, RunOptions, run};
use aptrial::sim::Precision;
use aptrial::trial::{Overrides, Trial};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::time::{Duration, Instant};

const CASES: usize = 3000;
const DEADLINE: Duration = Duration::from_secs(240);

const NUMBERS: [&str; 24] = [
    "0",
    "-0.0",
    "-1",
    "1",
    "0.5",
    "3.5",
    "1440.5",
    "1e-5",
    "1e-300",
    "5e-324",
    "1e300",
    "1e20",
    "-1e20",
    "1e12",
    "1e15",
    "nan",
    "inf",
    "-inf",
    "18446744073709551615",
    "9223372036854775807",
    "-9223372036854775808",
    "100000",
    "10000001",
    "57600.0",
];
const STRINGS: [&str; 11] =
    ["", "..", "a/b", "\\u0000", "\\u001b[31m", "steady", "x", "é✓", "ivp", "ideal", "observer_feedback"];

/// One random mutation of `text`.
fn mutate(rng: &mut ChaCha8Rng, text: &str) -> String {
    let lines: Vec<&str> = text.lines().collect();
    if lines.is_empty() {
        return text.to_string();
    }
    match rng.random_range(0..8) {
        // a number replaced by an extreme one
        0..=2 => {
            let starts: Vec<usize> = text
                .char_indices()
                .filter(|&(i, c)| {
                    (c.is_ascii_digit() || c == '-') && (i == 0 || !text.as_bytes()[i - 1].is_ascii_alphanumeric())
                })
                .map(|(i, _)| i)
                .collect();
            if starts.is_empty() {
                return text.to_string();
            }
            let s = starts[rng.random_range(0..starts.len())];
            let e = text[s..]
                .find(|c: char| !(c.is_ascii_alphanumeric() || "+-.".contains(c)))
                .map_or(text.len(), |k| s + k);
            format!("{}{}{}", &text[..s], NUMBERS[rng.random_range(0..NUMBERS.len())], &text[e..])
        }
        // a line dropped, repeated or swapped with another
        3 => {
            let k = rng.random_range(0..lines.len());
            lines.iter().enumerate().filter(|&(i, _)| i != k).map(|(_, l)| *l).collect::<Vec<_>>().join("\n")
        }
        4 => {
            let k = rng.random_range(0..lines.len());
            let mut v = lines.clone();
            v.insert(k, lines[k]);
            v.join("\n")
        }
        5 => {
            let (a, b) = (rng.random_range(0..lines.len()), rng.random_range(0..lines.len()));
            let mut v = lines.clone();
            v.swap(a, b);
            v.join("\n")
        }
        // a string replaced
        6 => {
            let quotes: Vec<usize> = text.match_indices('"').map(|(i, _)| i).collect();
            if quotes.len() < 2 {
                return text.to_string();
            }
            let k = rng.random_range(0..quotes.len() / 2) * 2;
            let (a, b) = (quotes[k], quotes[k + 1]);
            let s = if rng.random_bool(0.2) {
                "n".repeat(300)
            } else {
                STRINGS[rng.random_range(0..STRINGS.len())].to_string()
            };
            format!("{}\"{s}\"{}", &text[..a], &text[b + 1..])
        }
        // a byte inserted, or the text cut
        _ => {
            let mut cut = rng.random_range(0..=text.len());
            while !text.is_char_boundary(cut) {
                cut -= 1;
            }
            if rng.random_bool(0.5) {
                text[..cut].to_string()
            } else {
                let c = ['[', ']', '=', '"', ',', '{', '}', '\n', '#', '.', '\u{0}'][rng.random_range(0..11)];
                format!("{}{c}{}", &text[..cut], &text[cut..])
            }
        }
    }
}

/// The values a resolved trial hands to the engine are finite and positive where they must be.
fn check_resolved(t: &Trial, text: &str) {
    let ok = |v: f64| v.is_finite();
    assert!(t.steps >= 1 && t.samples_per_lane >= 2 && t.dt_min > 0.0 && ok(t.duration_min), "{text}");
    for m in &t.meals {
        assert!(ok(m.time_min) && ok(m.carbs_g) && m.carbs_g >= 0.0, "{text}");
    }
    assert!(t.total_lanes() <= aptrial::trial::limits::MAX_TOTAL_LANES, "{text}");
    for c in &t.cohorts {
        assert!(crate::common::model(c).nominal.to_array().iter().all(|v| ok(*v) && *v > 0.0), "{text}");
        if let Some(of) = c.parts.observer_feedback() {
            assert!(of.observer_gains.iter().chain(&of.controller_gains).all(|v| ok(*v)), "{text}");
        }
        assert!(
            ok(c.u_max_uu_per_min) && c.u_max_uu_per_min > 0.0 && ok(crate::common::model(c).operating_point.u_b),
            "{text}"
        );
        assert!(crate::common::model(c).operating_point.x.iter().all(|v| ok(*v)), "{text}");
        assert!(c.label.chars().all(|ch| !ch.is_control()) && !t.name.contains('/'), "{text}");
    }
}

#[test]
fn mutated_trial_files_never_panic_hang_or_give_non_finite_results() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials");
    // the base trial, once with its controller keys in the cohort table and once with every part
    // in its own table (a certificate included)
    let legacy =
        "observer_gains = [-0.02, 0.0001, 0.0, 0.0]\ncontroller_gains = [400.0, -10000000.0, -3000.0, -3000.0]";
    let parts = common::BASE.replace(legacy, "model = \"ivp\"")
        + "[cohorts.sensor]\nkind = \"ideal\"\n[cohorts.pump]\nkind = \"ideal\"\n[cohorts.controller]\n\
           kind = \"observer_feedback\"\n"
        + legacy
        + "\ncertificate = { glucose_range_mg_dl = [40.0, 400.0], observer_rate_per_min = 0.01, \
           controller_rate_per_min = 0.003, designed_by = \"me\" }\n";
    // the CGM, quantized pump and PID, every parameter written, an announced meal and a carb-count error
    let devices = common::BASE
        .replace(legacy, "metrics_on = \"sensor\"")
        .replace("carbs_g = 75.0", "carbs_g = 75.0\nannounced = true")
        .replace("p5 = 0.3", "p5 = 0.3\ncarb_count_error = 0.2\ncarb_count_distribution = \"normal\"")
        + "[cohorts.sensor]\nkind = \"cgm\"\ntau_min = 10.0\ntau_variability = 0.2\nsample_period_min = 5.0\n\
           noise_period_min = 15.0\npacf = 0.7\nxi_mg_dl = -5.47\nlambda_mg_dl = 15.9574\ndelta = 1.6898\n\
           gamma = -0.5444\nrange_mg_dl = [40.0, 400.0]\n[cohorts.pump]\nkind = \"quantized\"\n\
           increment_u_per_h = 0.05\nbolus_increment_u = 0.05\nmin_u_per_h = 0.0\nmax_u_per_h = 10.0\n\
           [cohorts.controller]\nkind = \"basal_bolus\"\nrate_u_per_h = 1.2\ncr_g_per_u = 10.0\n\
           cf_mg_dl_per_u = 40.0\ncorrection_above_mg_dl = 150.0\nmax_bolus_u = 20.0\n"
        + &format!("[[cohorts]]{}", common::BASE.split("[[cohorts]]").nth(1).unwrap()).replace(legacy, "")
        + "[cohorts.sensor]\nkind = \"cgm\"\n[cohorts.controller]\nkind = \"pid\"\nkp = 300.0\nki = 1.0\n\
           kd = 3000.0\nderivative_filter_min = 10.0\nbasal_u_per_h = 1.3\n";
    let mut seeds: Vec<String> = vec![common::BASE.to_string(), parts, devices];
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .filter(|p| p.file_name().is_some_and(|n| !crate::pinned::STUDIES.iter().any(|s| n == *s)))
        .collect();
    files.sort();
    seeds.extend(files.iter().map(|p| std::fs::read_to_string(p).unwrap()));
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut rng = ChaCha8Rng::seed_from_u64(19);
        let (mut resolved, mut simulated) = (0usize, 0usize);
        let start = Instant::now();
        for case in 0..CASES {
            let mut text = seeds[case % seeds.len()].clone();
            for _ in 0..rng.random_range(1..4) {
                text = mutate(&mut rng, &text);
            }
            let parsed =
                std::panic::catch_unwind(|| Trial::from_toml(Path::new("fuzz.toml"), &text, &Overrides::default()));
            let Ok(parsed) = parsed else {
                let _ = tx.send(Err(format!("case {case}: resolving panicked on:\n{text}")));
                return;
            };
            let Ok(t) = parsed else { continue };
            resolved += 1;
            check_resolved(&t, &text);
            // run what is short enough, on two lanes
            if t.steps * t.cohorts.len() <= 50_000 {
                let t2 =
                    match Trial::from_toml(Path::new("fuzz.toml"), &text, &Overrides { lanes: Some(2), seed: None }) {
                        Ok(t) => t,
                        Err(e) => {
                            let _ = tx
                                .send(Err(format!("case {case}: resolves alone but not with --lanes 2: {e}\n{text}")));
                            return;
                        }
                    };
                let p = if case % 2 == 0 { Precision::F64 } else { Precision::F32 };
                let r = std::panic::catch_unwind(|| {
                    run(&t2, &RunOptions { threads: Some(1), ..RunOptions::new(Backend::Cpu, p) })
                });
                let Ok(Ok(r)) = r else {
                    let _ = tx.send(Err(format!("case {case}: the run failed or panicked:\n{text}")));
                    return;
                };
                simulated += 1;
                for c in &r.cohorts {
                    assert_eq!(c.stats.evaluated + c.stats.diverged, c.stats.lanes, "{text}");
                    for (name, s) in &c.stats.metrics {
                        if let Some(s) = s {
                            assert!(
                                s.mean.is_finite() && s.min.is_finite() && s.max.is_finite(),
                                "case {case}: {name} not finite:\n{text}"
                            );
                        }
                    }
                }
            }
        }
        let _ = tx.send(Ok((resolved, simulated, start.elapsed())));
    });
    match rx.recv_timeout(DEADLINE) {
        Ok(Ok((resolved, simulated, took))) => {
            eprintln!("{CASES} cases in {took:?}: {resolved} resolved, {simulated} simulated");
            // the mutations must exercise both sides
            assert!(resolved > CASES / 10 && resolved < CASES, "{resolved} of {CASES} resolved");
            assert!(simulated > 50, "{simulated} simulated");
        }
        Ok(Err(e)) => panic!("{e}"),
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
            panic!("a check failed in the fuzzer's thread (its message is above)")
        }
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
            panic!("the fuzzer did not finish {CASES} cases within {DEADLINE:?}: a case hangs")
        }
    }
}
