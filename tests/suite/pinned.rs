//! The shipped trials' results, pinned: lanes.csv and bands.csv of every trial in `trials/`,
//! `trials/compare/`, `trials/tuned/` and `trials/hovorka/`, f64 and f32, on the CPU and on lavapipe, hashed and
//! compared with the values the code gave when they were pinned. A change that moves any number of a shipped trial fails here; update a pin
//! only when an issue says that trial's results should change, and say so in the commit. (The
//! GPU pins are of lavapipe's arithmetic: on another adapter they are skipped.)

use aptrial::report::output::{write_bands_csv, write_lanes_csv};
use aptrial::run::{Backend, Engine, RunOptions, run, run_on};
use aptrial::sim::Precision;
use aptrial::trial::{Overrides, Trial};
use std::path::Path;

/// The study files in trials/ (`aptrial study`), not trials.
pub(crate) const STUDIES: [&str; 3] = ["paper.toml", "compare/study.toml", "hovorka/study.toml"];

/// 64-bit FNV-1a of the bytes.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

/// (trial file, precision, FNV-1a of lanes.csv's columns before the consensus metrics (issue 16:
/// they kept their bytes), of bands.csv, of the consensus metrics' columns).
const PINS: [(&str, &str, u64, u64, u64); 38] = [
    ("observer.toml", "f64", 0x9e21c735bfbf0d6e, 0x63f6e63613b94b2b, 0x5b4dcde7bae4ddf2),
    ("observer.toml", "f32", 0xc2898e0c8020aee0, 0x63f6e63613b94b2b, 0xe78e29367f2985c1),
    ("scenario1.toml", "f64", 0x676df0bb5cbe15fd, 0x0e4c172d60eb1126, 0x2fc12c8700dd55f3),
    ("scenario1.toml", "f32", 0x6712fdf1c0b92dcb, 0x0e4c172d60eb1126, 0xc49dce008162b142),
    ("scenario2a.toml", "f64", 0x20c47754d99f9fe5, 0xb87d6d6e3f9dd88b, 0xb1307e4492cfc039),
    ("scenario2a.toml", "f32", 0x98d640f502d218ac, 0x831b0f85827842cd, 0x4018369d17e81b4e),
    ("scenario2b.toml", "f64", 0xc33822745f19fd5b, 0x53084ea115550ebe, 0x11e15eb8f9b06260),
    ("scenario2b.toml", "f32", 0x69533c6342c67a14, 0xf68fb805298e0531, 0x7b85a36c946c03b3),
    ("scenario2c.toml", "f64", 0xe4ae0fff2397d684, 0x7b48405f4b111763, 0x3afb05e935204449),
    ("scenario2c.toml", "f32", 0x74a5830b63bdec1f, 0xc539460ba31d4ac8, 0xd66d93f26566794b),
    ("scenario2d.toml", "f64", 0xc36eedf7a278ed97, 0xf256328920c7f6f8, 0x420b2d27dd679714),
    ("scenario2d.toml", "f32", 0x6a0ff1e1558770e8, 0x836a0ade5a8e8834, 0xfa0e7e9a8aae7ba3),
    ("compare/basal_bolus_cgm.toml", "f64", 0xa5d7352f4c2fb1f8, 0xfaf392f9be37dfd6, 0xe26f997f8d7d1e79),
    ("compare/basal_bolus_cgm.toml", "f32", 0x276d07ac613b22b7, 0x6308c31fb6d01f07, 0x9fdfec237a17929b),
    ("compare/basal_bolus_ideal.toml", "f64", 0x5eb2d71c6ee80c66, 0x313ae37cba033835, 0x37fa84e60effd82e),
    ("compare/basal_bolus_ideal.toml", "f32", 0x4a84b0632ebad32d, 0x313ae37cba033835, 0xab3bd9b8cc9289dd),
    ("compare/basal_cgm.toml", "f64", 0x0d509df837b502e7, 0xfc369702031142a0, 0xffb14b3e1037babf),
    ("compare/basal_cgm.toml", "f32", 0x6f1c2dec6ab4d669, 0xc523600b1983ed8c, 0xb335cb26df66411c),
    ("compare/basal_ideal.toml", "f64", 0xe6b691d61bef4372, 0x0048b2bb6add3482, 0xd1061b74d814e4ab),
    ("compare/basal_ideal.toml", "f32", 0xff4752547aa5599e, 0x0fd732691e88a0a8, 0x62732c8a0ef461bc),
    ("compare/observer_feedback_cgm.toml", "f64", 0xec67fee18f054b99, 0x2b726542af25f726, 0x218c87bb105c3cae),
    ("compare/observer_feedback_cgm.toml", "f32", 0x466c4c76ebcbe1a2, 0x0ddf3b6d57053b32, 0x83360e4dbccee3e1),
    ("compare/observer_feedback_ideal.toml", "f64", 0xe4ae0fff2397d684, 0x7b48405f4b111763, 0x3afb05e935204449),
    ("compare/observer_feedback_ideal.toml", "f32", 0x74a5830b63bdec1f, 0xc539460ba31d4ac8, 0xd66d93f26566794b),
    ("compare/pid_cgm.toml", "f64", 0xa0bc1dcdca670205, 0x0aab7bf96a325f58, 0xbf2ef60497a91e93),
    ("compare/pid_cgm.toml", "f32", 0xb1e21b4685fdf9cf, 0x7fbc9d92e9427913, 0xaa74ab8d6b5941e2),
    ("compare/pid_ideal.toml", "f64", 0x7faea3f0d03e60d3, 0x0a3c6d19e848b282, 0x5a62e95095f44638),
    ("compare/pid_ideal.toml", "f32", 0x3553c286e7a4107b, 0x127c4bddad5e042e, 0x754433a99de0e722),
    ("tuned/scenario2c.toml", "f64", 0x066493e48d0148ad, 0x2383b65d6308156d, 0x4e09bb1e783959de),
    ("tuned/scenario2c.toml", "f32", 0x7a05979bbd37c8e8, 0xe8331e920c999115, 0xe889a88e9a6ae892),
    ("hovorka/basal.toml", "f64", 0xe197bc31e097c73d, 0x5af397888b6eac7d, 0xb1007a4d7185eb27),
    ("hovorka/basal.toml", "f32", 0x3b7f2ed43eff78d0, 0x4df5c27bd8335a43, 0x2a547998cc2fcc3e),
    ("hovorka/basal_bolus.toml", "f64", 0x6e78dd224daad7e4, 0x8ad6c4f6139beeb4, 0x8e4c516394109718),
    ("hovorka/basal_bolus.toml", "f32", 0x52590d1aa6585755, 0xd963a729e6f006ff, 0x8818d46385864812),
    ("hovorka/observer_feedback.toml", "f64", 0x1a1eb76bade0f904, 0xc38384dcee3cc1f6, 0xdf2fc60d834f5b35),
    ("hovorka/observer_feedback.toml", "f32", 0xaf0171d28d56b4b7, 0xd95b504308cd9819, 0x143190a621cfe029),
    ("hovorka/pid.toml", "f64", 0x8c80bfdb9da06b59, 0x524e360b6fcc7fc4, 0x87961051b051aab8),
    ("hovorka/pid.toml", "f32", 0x5d2467edf90721d1, 0x41d585126be925cf, 0xddb5b4de90dd2c5e),
];

/// (trial file, precision, the three FNV-1a as in [`PINS`]) on lavapipe, pinned from the code
/// before the loop was made of parts (c56184c); trials/compare/, trials/tuned/ and trials/hovorka/
/// when each was written.
const GPU_PINS: [(&str, &str, u64, u64, u64); 38] = [
    ("observer.toml", "f64", 0xf758d17b093486b5, 0x63f6e63613b94b2b, 0xbc517b1260f6e4a2),
    ("observer.toml", "f32", 0xf408c1719bd5d701, 0x63f6e63613b94b2b, 0x47b0a28a1c612c68),
    ("scenario1.toml", "f64", 0x42ffe7559a721229, 0x0e4c172d60eb1126, 0x7ea88105005a7a37),
    ("scenario1.toml", "f32", 0x32de87e615f48094, 0x0e4c172d60eb1126, 0x291520bc74a9b570),
    ("scenario2a.toml", "f64", 0xf87d827e775e609e, 0xb87d6d6e3f9dd88b, 0x0403dab223416097),
    ("scenario2a.toml", "f32", 0x05d1a3ca77556fb1, 0x4bbb1214a5550bd3, 0x53a3a3b0932e26b7),
    ("scenario2b.toml", "f64", 0x319b38958d090e46, 0x53084ea115550ebe, 0x14e1cb3b81c6910d),
    ("scenario2b.toml", "f32", 0x97e974bf191523dc, 0x3909276270357891, 0x7c44f40279ddb804),
    ("scenario2c.toml", "f64", 0xdee01b39a2ab4f2f, 0x7b48405f4b111763, 0x917dab31b5e77b88),
    ("scenario2c.toml", "f32", 0x98fb1126640fbc84, 0x170a5819ff76b441, 0xd1d81d413eed62a3),
    ("scenario2d.toml", "f64", 0x956814ef45c64821, 0xf256328920c7f6f8, 0xdd180371618561ad),
    ("scenario2d.toml", "f32", 0x2e0348a7111cd53b, 0x1a60a13646ee97da, 0x0c6f4ca8694dd6e7),
    ("compare/basal_bolus_cgm.toml", "f64", 0xe448aa68a64cd42d, 0xfaf392f9be37dfd6, 0x5f6f8a8060d53dd6),
    ("compare/basal_bolus_cgm.toml", "f32", 0x01ca8ee0e5d55438, 0x6308c31fb6d01f07, 0xbf0feac73ae55e19),
    ("compare/basal_bolus_ideal.toml", "f64", 0xaafe7870d2b08e39, 0x313ae37cba033835, 0x345fb42a7b2d68f7),
    ("compare/basal_bolus_ideal.toml", "f32", 0xa2b3709a71d41d9f, 0x313ae37cba033835, 0xcf1480ce9f07bb2d),
    ("compare/basal_cgm.toml", "f64", 0x85cedd30af16e492, 0xfc369702031142a0, 0x00675b0f4618177a),
    ("compare/basal_cgm.toml", "f32", 0x6262566280e8a7cb, 0xc523600b1983ed8c, 0x894104aa3b476ff3),
    ("compare/basal_ideal.toml", "f64", 0x010960e430e3ffdc, 0x0048b2bb6add3482, 0x24f2bd76a472b9d5),
    ("compare/basal_ideal.toml", "f32", 0xb6d9d7466ad9fa61, 0x0fd732691e88a0a8, 0x47e4f1934b2a74cb),
    ("compare/observer_feedback_cgm.toml", "f64", 0xe7a9658de9a094c6, 0x2b726542af25f726, 0xd5c385e6f494cd32),
    ("compare/observer_feedback_cgm.toml", "f32", 0x63197bad4ce42133, 0x09542dd2f03646ce, 0xab046506194f2efc),
    ("compare/observer_feedback_ideal.toml", "f64", 0xdee01b39a2ab4f2f, 0x7b48405f4b111763, 0x917dab31b5e77b88),
    ("compare/observer_feedback_ideal.toml", "f32", 0x98fb1126640fbc84, 0x170a5819ff76b441, 0xd1d81d413eed62a3),
    ("compare/pid_cgm.toml", "f64", 0xbd4b2a6e65b883dd, 0x0aab7bf96a325f58, 0x63549ac31dba84c6),
    ("compare/pid_cgm.toml", "f32", 0x1a3cb94c74dbd573, 0xfaa781af928811d8, 0x1545854bb2de9a7b),
    ("compare/pid_ideal.toml", "f64", 0xe75a22ae2e2fe02f, 0x0a3c6d19e848b282, 0x51004f16a354c51b),
    ("compare/pid_ideal.toml", "f32", 0xdc43feaa833d3a0e, 0xcee7697ab7725fec, 0x559596f92e59fa22),
    ("tuned/scenario2c.toml", "f64", 0xbfdf9f62a424c3f8, 0x2383b65d6308156d, 0x585ba8a95e1a056e),
    ("tuned/scenario2c.toml", "f32", 0xf4d2bd701567b5a5, 0x55f14dec121a8205, 0x8bf931ec91af68a9),
    ("hovorka/basal.toml", "f64", 0x5d18ebd3f31d856b, 0x5af397888b6eac7d, 0xeb8f614abfd649f1),
    ("hovorka/basal.toml", "f32", 0xbe2ed35e0407c11f, 0x25189794a55bb67a, 0xdf70a38d92b0a96e),
    ("hovorka/basal_bolus.toml", "f64", 0x4244ef48e2b3cdb8, 0x8ad6c4f6139beeb4, 0x5c1cac1c2e939ee7),
    ("hovorka/basal_bolus.toml", "f32", 0xb3edeb8b82c5adb8, 0x60e0881e796b9fea, 0x54a166a15773d317),
    ("hovorka/observer_feedback.toml", "f64", 0xb776c317e49b0e1c, 0xc38384dcee3cc1f6, 0xb3ec1ba1f3ec8478),
    ("hovorka/observer_feedback.toml", "f32", 0x9729a2b8f10b092b, 0xdd5a2d468a1864b0, 0x3eeea9d80e4b097b),
    ("hovorka/pid.toml", "f64", 0xf47781cba499cf4e, 0x524e360b6fcc7fc4, 0xade1b2af1bc6576b),
    ("hovorka/pid.toml", "f32", 0xc8210e7afa882697, 0xe5f03f8f46db86a2, 0x9681a54011844f31),
];

/// The metrics lanes.csv had before the consensus metrics (issue 16), which come after them.
const METRICS_BEFORE_CONSENSUS: usize = 15;

/// lanes.csv's columns `keep` (by position), as CSV text.
fn columns(lanes: &str, keep: &[usize]) -> String {
    lanes
        .lines()
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&k| cells[k]).collect::<Vec<_>>().join(",") + "\n"
        })
        .collect()
}

/// A run's lanes.csv as it was before the consensus metrics, bands.csv, and the consensus
/// metrics' columns of lanes.csv, hashed.
fn hashes(t: &Trial, r: &aptrial::run::RunResult) -> (u64, u64, u64) {
    let (mut lanes, mut bands) = (Vec::new(), Vec::new());
    write_lanes_csv(t, r, &mut lanes).unwrap();
    write_bands_csv(t, r, &mut bands).unwrap();
    let lanes = String::from_utf8(lanes).unwrap();
    let header = aptrial::report::output::lanes_header();
    let first_metric = aptrial::report::output::LANE_COLUMNS.len();
    let consensus = first_metric + METRICS_BEFORE_CONSENSUS..first_metric + aptrial::metrics::METRICS;
    let before: Vec<usize> = (0..header.len()).filter(|k| !consensus.contains(k)).collect();
    let after: Vec<usize> = consensus.collect();
    (fnv1a(columns(&lanes, &before).as_bytes()), fnv1a(&bands), fnv1a(columns(&lanes, &after).as_bytes()))
}

#[test]
fn shipped_trials_give_the_pinned_bytes_on_lavapipe() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials");
    for p in [Precision::F64, Precision::F32] {
        let Some(engine) = crate::gpu::gpu_engine(p) else { return };
        let Engine::Gpu(ctx) = &engine else { unreachable!() };
        if !ctx.adapter.name.contains("llvmpipe") {
            eprintln!("skipping: the GPU pins are lavapipe's, this adapter is {}", ctx.adapter.label());
            return;
        }
        let mut got = Vec::new();
        for (file, precision, _, _, _) in GPU_PINS.iter().filter(|g| g.1 == p.name()) {
            let t = Trial::load(&dir.join(file), &Overrides::default()).unwrap();
            let r = run_on(&t, &engine, &RunOptions { threads: Some(2), ..RunOptions::new(Backend::Gpu, p) }).unwrap();
            let (l, b, m) = hashes(&t, &r);
            got.push((*file, *precision, l, b, m));
        }
        let table: String = got
            .iter()
            .map(|(f, p, l, b, m)| format!("    (\"{f}\", \"{p}\", {l:#018x}, {b:#018x}, {m:#018x}),\n"))
            .collect();
        for (g, want) in got.iter().zip(GPU_PINS.iter().filter(|g| g.1 == p.name())) {
            assert_eq!(
                (g.2, g.3, g.4),
                (want.2, want.3, want.4),
                "{} {} changed on lavapipe; the rows now would be:\n{table}",
                g.0,
                g.1
            );
        }
    }
}

#[test]
fn shipped_trials_give_the_pinned_bytes() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials");
    let mut shipped: Vec<String> = Vec::new();
    for sub in ["", "compare/", "tuned/", "hovorka/"] {
        shipped.extend(
            std::fs::read_dir(dir.join(sub))
                .unwrap()
                .map(|e| format!("{sub}{}", e.unwrap().file_name().to_string_lossy()))
                .filter(|n| n.ends_with(".toml") && !STUDIES.contains(&n.as_str())),
        );
    }
    shipped.sort();
    let mut pinned: Vec<&str> = PINS.iter().map(|p| p.0).collect();
    pinned.sort();
    pinned.dedup();
    assert_eq!(shipped, pinned, "every shipped trial must be pinned");
    let mut got = Vec::new();
    for (file, precision, _, _, _) in PINS {
        let t = Trial::load(&dir.join(file), &Overrides::default()).unwrap();
        let p = if precision == "f64" { Precision::F64 } else { Precision::F32 };
        let r = run(&t, &RunOptions { threads: Some(2), ..RunOptions::new(Backend::Cpu, p) }).unwrap();
        let (l, b, m) = hashes(&t, &r);
        got.push((file, precision, l, b, m));
    }
    let table: String = got
        .iter()
        .map(|(f, p, l, b, m)| format!("    (\"{f}\", \"{p}\", {l:#018x}, {b:#018x}, {m:#018x}),\n"))
        .collect();
    for (g, want) in got.iter().zip(PINS) {
        assert_eq!(
            (g.2, g.3, g.4),
            (want.2, want.3, want.4),
            "{} {} changed; the table now would be:\n{table}",
            g.0,
            g.1
        );
    }
}
