//! The shipped trials' results, pinned: lanes.csv and bands.csv of every trial in `trials/`,
//! `trials/compare/`, `trials/tuned/`, `trials/hovorka/` and `trials/month/`, f64 and f32, on the CPU and on lavapipe, hashed and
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

/// (trial file, precision, FNV-1a of lanes.csv's columns before the consensus metrics (which
/// kept their bytes when those were added), of bands.csv, of the consensus metrics' columns, of
/// the metrics over days' columns (the ADRR, pinned when it was added).
/// month/hovorka_circadian.toml was pinned when the circadian sensitivity was added.
const PINS: [(&str, &str, u64, u64, u64, u64); 44] = [
    ("observer.toml", "f64", 0x9e21c735bfbf0d6e, 0x63f6e63613b94b2b, 0x5b4dcde7bae4ddf2, 0x5617c142b2964e94),
    ("observer.toml", "f32", 0xc2898e0c8020aee0, 0x63f6e63613b94b2b, 0xe78e29367f2985c1, 0x8fe165904ec31145),
    ("scenario1.toml", "f64", 0x676df0bb5cbe15fd, 0x0e4c172d60eb1126, 0x2fc12c8700dd55f3, 0xbff303e22e7dd2e4),
    ("scenario1.toml", "f32", 0x6712fdf1c0b92dcb, 0x0e4c172d60eb1126, 0xc49dce008162b142, 0xbe2321577230f91a),
    ("scenario2a.toml", "f64", 0x20c47754d99f9fe5, 0xb87d6d6e3f9dd88b, 0xb1307e4492cfc039, 0x80b01d773863bc8b),
    ("scenario2a.toml", "f32", 0x98d640f502d218ac, 0x831b0f85827842cd, 0x4018369d17e81b4e, 0xcec395b2e71b7142),
    ("scenario2b.toml", "f64", 0xc33822745f19fd5b, 0x53084ea115550ebe, 0x11e15eb8f9b06260, 0x1d571d727b77194e),
    ("scenario2b.toml", "f32", 0x69533c6342c67a14, 0xf68fb805298e0531, 0x7b85a36c946c03b3, 0x67c81d36b5aa2d5e),
    ("scenario2c.toml", "f64", 0xe4ae0fff2397d684, 0x7b48405f4b111763, 0x3afb05e935204449, 0xb6e5f446219cb5b7),
    ("scenario2c.toml", "f32", 0x74a5830b63bdec1f, 0xc539460ba31d4ac8, 0xd66d93f26566794b, 0x728c47cac75ce94c),
    ("scenario2d.toml", "f64", 0xc36eedf7a278ed97, 0xf256328920c7f6f8, 0x420b2d27dd679714, 0xcefcc22d6a92c740),
    ("scenario2d.toml", "f32", 0x6a0ff1e1558770e8, 0x836a0ade5a8e8834, 0xfa0e7e9a8aae7ba3, 0xcd4e2654ceacb4b9),
    (
        "compare/basal_bolus_cgm.toml",
        "f64",
        0x7588eeecd92aca53,
        0x71e272e6221e333e,
        0xdc3a1406c9761c32,
        0x5b27c81ff642f772,
    ),
    (
        "compare/basal_bolus_cgm.toml",
        "f32",
        0x276d07ac613b22b7,
        0x6308c31fb6d01f07,
        0x9fdfec237a17929b,
        0xbafc26b5ef939e8a,
    ),
    (
        "compare/basal_bolus_ideal.toml",
        "f64",
        0x5eb2d71c6ee80c66,
        0x313ae37cba033835,
        0x37fa84e60effd82e,
        0xbdd4a7296086926e,
    ),
    (
        "compare/basal_bolus_ideal.toml",
        "f32",
        0x4a84b0632ebad32d,
        0x313ae37cba033835,
        0xab3bd9b8cc9289dd,
        0x3cc1af07fd3416c4,
    ),
    ("compare/basal_cgm.toml", "f64", 0xa77167193b604b53, 0x8c39d0addd837560, 0x300c7bca3f4be98b, 0x2c88085515dde1d8),
    ("compare/basal_cgm.toml", "f32", 0x6f1c2dec6ab4d669, 0xc523600b1983ed8c, 0xb335cb26df66411c, 0x8f61c01c64aafdc3),
    ("compare/basal_ideal.toml", "f64", 0xe6b691d61bef4372, 0x0048b2bb6add3482, 0xd1061b74d814e4ab, 0x836f4ef7891df395),
    ("compare/basal_ideal.toml", "f32", 0xff4752547aa5599e, 0x0fd732691e88a0a8, 0x62732c8a0ef461bc, 0x10a651c04d3b9c1b),
    (
        "compare/observer_feedback_cgm.toml",
        "f64",
        0x78edaebbaadc501c,
        0x05a3a1d2fdfe2386,
        0x19b0c034ef706377,
        0x71ee19d3a8773174,
    ),
    (
        "compare/observer_feedback_cgm.toml",
        "f32",
        0xb2ec4c013d2771a0,
        0xf0be867b81c00058,
        0x2303321b1ee71903,
        0x979d2cea5bcdcc33,
    ),
    (
        "compare/observer_feedback_ideal.toml",
        "f64",
        0xe4ae0fff2397d684,
        0x7b48405f4b111763,
        0x3afb05e935204449,
        0xb6e5f446219cb5b7,
    ),
    (
        "compare/observer_feedback_ideal.toml",
        "f32",
        0x74a5830b63bdec1f,
        0xc539460ba31d4ac8,
        0xd66d93f26566794b,
        0x728c47cac75ce94c,
    ),
    ("compare/pid_cgm.toml", "f64", 0x21f8c15ec6a26cda, 0xe60ac06f6975d12e, 0x3853c32fdc080c50, 0x0f8d70bc8ac80fdc),
    ("compare/pid_cgm.toml", "f32", 0xc1ad8b2ef36a18f8, 0xadc15e3e1945e49d, 0xbd204eb8955286a4, 0x5200e25215e190f5),
    ("compare/pid_ideal.toml", "f64", 0x7faea3f0d03e60d3, 0x0a3c6d19e848b282, 0x5a62e95095f44638, 0x7c8a738e28324284),
    ("compare/pid_ideal.toml", "f32", 0x3553c286e7a4107b, 0x127c4bddad5e042e, 0x754433a99de0e722, 0x6095434d02da2ed6),
    ("tuned/scenario2c.toml", "f64", 0x066493e48d0148ad, 0x2383b65d6308156d, 0x4e09bb1e783959de, 0x5642f60ace688ef2),
    ("tuned/scenario2c.toml", "f32", 0x7a05979bbd37c8e8, 0xe8331e920c999115, 0xe889a88e9a6ae892, 0x1be81d2c3c6fc263),
    ("hovorka/basal.toml", "f64", 0xe197bc31e097c73d, 0x5af397888b6eac7d, 0xb1007a4d7185eb27, 0x10ca80baa39db741),
    ("hovorka/basal.toml", "f32", 0x3b7f2ed43eff78d0, 0x4df5c27bd8335a43, 0x2a547998cc2fcc3e, 0xb9d902fe23b1501c),
    ("hovorka/basal_bolus.toml", "f64", 0x6e78dd224daad7e4, 0x8ad6c4f6139beeb4, 0x8e4c516394109718, 0x185dc2255dab738f),
    ("hovorka/basal_bolus.toml", "f32", 0x52590d1aa6585755, 0xd963a729e6f006ff, 0x8818d46385864812, 0x4daa1f7780e22565),
    (
        "hovorka/observer_feedback.toml",
        "f64",
        0x1a1eb76bade0f904,
        0xc38384dcee3cc1f6,
        0xdf2fc60d834f5b35,
        0x69a0166764641ffe,
    ),
    (
        "hovorka/observer_feedback.toml",
        "f32",
        0xaf0171d28d56b4b7,
        0xd95b504308cd9819,
        0x143190a621cfe029,
        0x5dd882139d411926,
    ),
    ("hovorka/pid.toml", "f64", 0x8c80bfdb9da06b59, 0x524e360b6fcc7fc4, 0x87961051b051aab8, 0xd2e7d1c2357b7d3c),
    ("hovorka/pid.toml", "f32", 0x5d2467edf90721d1, 0x41d585126be925cf, 0xddb5b4de90dd2c5e, 0x30c5604c467b8866),
    ("month/hovorka.toml", "f64", 0x5cd7687fada63ba9, 0xd4d85079ae7eae1f, 0x21347bec7ed65f39, 0x61fe25a48c4a7080),
    ("month/hovorka.toml", "f32", 0x78f3c53ba943cfa6, 0xd47bee640627ab5c, 0x1659b5afdb59b9f0, 0x935072babc990d8c),
    (
        "month/hovorka_circadian.toml",
        "f64",
        0x95bfa47d26fc13d8,
        0x2ab583a250593a36,
        0x0040efc179e07537,
        0xa3ad088990a2605a,
    ),
    (
        "month/hovorka_circadian.toml",
        "f32",
        0x0ad88e6e750bfc07,
        0x3d51be6b80cfb1fd,
        0x7067e2b4332d53cf,
        0x3850bba8e61bbd51,
    ),
    ("month/ivp.toml", "f64", 0x48ddb06737212b21, 0xec3d087c0218102c, 0x4eecbfcb8bb342fa, 0x4b3d40c2d6290233),
    ("month/ivp.toml", "f32", 0xbf47a5a325916bd1, 0x1f3445c16cc85c06, 0x16e0a4beb672ed3d, 0x76bac8be166a9de7),
];

/// (trial file, precision, the four FNV-1a as in [`PINS`]) on lavapipe, pinned from the code
/// before the loop was made of parts (c56184c); trials/compare/, trials/tuned/ and trials/hovorka/
/// when each was written.
const GPU_PINS: [(&str, &str, u64, u64, u64, u64); 38] = [
    ("observer.toml", "f64", 0xf758d17b093486b5, 0x63f6e63613b94b2b, 0xbc517b1260f6e4a2, 0xe8db2bdf1a6b9cfc),
    ("observer.toml", "f32", 0xf408c1719bd5d701, 0x63f6e63613b94b2b, 0x47b0a28a1c612c68, 0xc7fae2f890a5a9fd),
    ("scenario1.toml", "f64", 0x42ffe7559a721229, 0x0e4c172d60eb1126, 0x7ea88105005a7a37, 0x8ae709bdd3f67367),
    ("scenario1.toml", "f32", 0x32de87e615f48094, 0x0e4c172d60eb1126, 0x291520bc74a9b570, 0x3669c7ba46073ca0),
    ("scenario2a.toml", "f64", 0xf87d827e775e609e, 0xb87d6d6e3f9dd88b, 0x0403dab223416097, 0x8e15c96098c77409),
    ("scenario2a.toml", "f32", 0x05d1a3ca77556fb1, 0x4bbb1214a5550bd3, 0x53a3a3b0932e26b7, 0x89e81270a5be8a7d),
    ("scenario2b.toml", "f64", 0x319b38958d090e46, 0x53084ea115550ebe, 0x14e1cb3b81c6910d, 0xfb91e0ddfb170452),
    ("scenario2b.toml", "f32", 0x97e974bf191523dc, 0x3909276270357891, 0x7c44f40279ddb804, 0x80aca7f2026b551d),
    ("scenario2c.toml", "f64", 0xdee01b39a2ab4f2f, 0x7b48405f4b111763, 0x917dab31b5e77b88, 0x510ad0429922d44e),
    ("scenario2c.toml", "f32", 0x98fb1126640fbc84, 0x170a5819ff76b441, 0xd1d81d413eed62a3, 0x7f45bdb7c9809fc7),
    ("scenario2d.toml", "f64", 0x956814ef45c64821, 0xf256328920c7f6f8, 0xdd180371618561ad, 0x7baa5505940e39e6),
    ("scenario2d.toml", "f32", 0x2e0348a7111cd53b, 0x1a60a13646ee97da, 0x0c6f4ca8694dd6e7, 0x547c228d7c12ec58),
    (
        "compare/basal_bolus_cgm.toml",
        "f64",
        0x32eee397c73a26ad,
        0x71e272e6221e333e,
        0xb3b84c7456018fd2,
        0x0bc53d72b693d097,
    ),
    (
        "compare/basal_bolus_cgm.toml",
        "f32",
        0x01ca8ee0e5d55438,
        0x6308c31fb6d01f07,
        0xbf0feac73ae55e19,
        0x00084968db8a4b27,
    ),
    (
        "compare/basal_bolus_ideal.toml",
        "f64",
        0xaafe7870d2b08e39,
        0x313ae37cba033835,
        0x345fb42a7b2d68f7,
        0x42d0717f6d25e853,
    ),
    (
        "compare/basal_bolus_ideal.toml",
        "f32",
        0xa2b3709a71d41d9f,
        0x313ae37cba033835,
        0xcf1480ce9f07bb2d,
        0xce052757b4ee48f7,
    ),
    ("compare/basal_cgm.toml", "f64", 0xe4fea44982883988, 0x8c39d0addd837560, 0xd49593385ea959f2, 0x1e4076a01353e3c9),
    ("compare/basal_cgm.toml", "f32", 0x6262566280e8a7cb, 0xc523600b1983ed8c, 0x894104aa3b476ff3, 0x29b2dc887e8325df),
    ("compare/basal_ideal.toml", "f64", 0x010960e430e3ffdc, 0x0048b2bb6add3482, 0x24f2bd76a472b9d5, 0x7c35da4e8e1f66ab),
    ("compare/basal_ideal.toml", "f32", 0xb6d9d7466ad9fa61, 0x0fd732691e88a0a8, 0x47e4f1934b2a74cb, 0x5aae9b10f4e28b48),
    (
        "compare/observer_feedback_cgm.toml",
        "f64",
        0x89509fcd756fcf80,
        0x05a3a1d2fdfe2386,
        0x9ba50b1fa86d286c,
        0xae8d53897399c7ba,
    ),
    (
        "compare/observer_feedback_cgm.toml",
        "f32",
        0x094d0501e8555c99,
        0xdf7caa7094c53931,
        0x4a61027ca98a3e79,
        0xd6f6882b584714ea,
    ),
    (
        "compare/observer_feedback_ideal.toml",
        "f64",
        0xdee01b39a2ab4f2f,
        0x7b48405f4b111763,
        0x917dab31b5e77b88,
        0x510ad0429922d44e,
    ),
    (
        "compare/observer_feedback_ideal.toml",
        "f32",
        0x98fb1126640fbc84,
        0x170a5819ff76b441,
        0xd1d81d413eed62a3,
        0x7f45bdb7c9809fc7,
    ),
    ("compare/pid_cgm.toml", "f64", 0x901e4c3d0a0d0a86, 0xe60ac06f6975d12e, 0x03ee9581c8ab93a3, 0x1b89bb16991c46ad),
    ("compare/pid_cgm.toml", "f32", 0x82d54a87a385b934, 0xfaa781af928811d8, 0xdee9d811d9857be1, 0x5a4f466d9241a065),
    ("compare/pid_ideal.toml", "f64", 0xe75a22ae2e2fe02f, 0x0a3c6d19e848b282, 0x51004f16a354c51b, 0x8b2e19e47a509982),
    ("compare/pid_ideal.toml", "f32", 0xdc43feaa833d3a0e, 0xcee7697ab7725fec, 0x559596f92e59fa22, 0xf26a258676d0f252),
    ("tuned/scenario2c.toml", "f64", 0xbfdf9f62a424c3f8, 0x2383b65d6308156d, 0x585ba8a95e1a056e, 0x3dde21ac9367f3d1),
    ("tuned/scenario2c.toml", "f32", 0xf4d2bd701567b5a5, 0x55f14dec121a8205, 0x8bf931ec91af68a9, 0x7be79c42ac92a637),
    ("hovorka/basal.toml", "f64", 0x5d18ebd3f31d856b, 0x5af397888b6eac7d, 0xeb8f614abfd649f1, 0x6e25f9b6af4ff89a),
    ("hovorka/basal.toml", "f32", 0xbe2ed35e0407c11f, 0x25189794a55bb67a, 0xdf70a38d92b0a96e, 0xf0a6cb5872345a22),
    ("hovorka/basal_bolus.toml", "f64", 0x4244ef48e2b3cdb8, 0x8ad6c4f6139beeb4, 0x5c1cac1c2e939ee7, 0x837a7d0dc78214e3),
    ("hovorka/basal_bolus.toml", "f32", 0xb3edeb8b82c5adb8, 0x60e0881e796b9fea, 0x54a166a15773d317, 0xfe6d35d64ae6a54b),
    (
        "hovorka/observer_feedback.toml",
        "f64",
        0xb776c317e49b0e1c,
        0xc38384dcee3cc1f6,
        0xb3ec1ba1f3ec8478,
        0x8bffe5a1fb5166f6,
    ),
    (
        "hovorka/observer_feedback.toml",
        "f32",
        0x9729a2b8f10b092b,
        0xdd5a2d468a1864b0,
        0x3eeea9d80e4b097b,
        0x135d384c7075435c,
    ),
    ("hovorka/pid.toml", "f64", 0xf47781cba499cf4e, 0x524e360b6fcc7fc4, 0xade1b2af1bc6576b, 0x6a5c1f0e05c3c5a2),
    ("hovorka/pid.toml", "f32", 0xc8210e7afa882697, 0xe5f03f8f46db86a2, 0x9681a54011844f31, 0x6f76e5785873a5b8),
];

/// The metrics lanes.csv had before the consensus metrics, which come after them, and before the
/// metrics over days (the ADRR), which come after those.
const METRICS_BEFORE_CONSENSUS: usize = 15;
const METRICS_BEFORE_DAYS: usize = 34;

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

/// A run's lanes.csv as it was before the consensus metrics, bands.csv, the consensus metrics'
/// columns of lanes.csv and the columns of the metrics over days, hashed.
fn hashes(t: &Trial, r: &aptrial::run::RunResult) -> (u64, u64, u64, u64) {
    let (mut lanes, mut bands) = (Vec::new(), Vec::new());
    write_lanes_csv(t, r, &mut lanes).unwrap();
    write_bands_csv(t, r, &mut bands).unwrap();
    let lanes = String::from_utf8(lanes).unwrap();
    let header = aptrial::report::output::lanes_header();
    let first_metric = aptrial::report::output::LANE_COLUMNS.len();
    let consensus = first_metric + METRICS_BEFORE_CONSENSUS..first_metric + METRICS_BEFORE_DAYS;
    let days = first_metric + METRICS_BEFORE_DAYS..first_metric + aptrial::metrics::METRICS;
    let before: Vec<usize> = (0..header.len()).filter(|k| !consensus.contains(k) && !days.contains(k)).collect();
    let after: Vec<usize> = consensus.collect();
    let days: Vec<usize> = days.collect();
    let h = |keep: &[usize]| fnv1a(columns(&lanes, keep).as_bytes());
    (h(&before), fnv1a(&bands), h(&after), h(&days))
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
        for (file, precision, _, _, _, _) in GPU_PINS.iter().filter(|g| g.1 == p.name()) {
            let t = Trial::load(&dir.join(file), &Overrides::default()).unwrap();
            let r = run_on(&t, &engine, &RunOptions { threads: Some(2), ..RunOptions::new(Backend::Gpu, p) }).unwrap();
            let (l, b, m, d) = hashes(&t, &r);
            got.push((*file, *precision, l, b, m, d));
        }
        let table: String = got
            .iter()
            .map(|(f, p, l, b, m, d)| format!("    (\"{f}\", \"{p}\", {l:#018x}, {b:#018x}, {m:#018x}, {d:#018x}),\n"))
            .collect();
        for (g, want) in got.iter().zip(GPU_PINS.iter().filter(|g| g.1 == p.name())) {
            assert_eq!(
                (g.2, g.3, g.4, g.5),
                (want.2, want.3, want.4, want.5),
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
    for sub in ["", "compare/", "tuned/", "hovorka/", "month/"] {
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
    for (file, precision, _, _, _, _) in PINS {
        let t = Trial::load(&dir.join(file), &Overrides::default()).unwrap();
        let p = if precision == "f64" { Precision::F64 } else { Precision::F32 };
        let r = run(&t, &RunOptions { threads: Some(2), ..RunOptions::new(Backend::Cpu, p) }).unwrap();
        let (l, b, m, d) = hashes(&t, &r);
        got.push((file, precision, l, b, m, d));
    }
    let table: String = got
        .iter()
        .map(|(f, p, l, b, m, d)| format!("    (\"{f}\", \"{p}\", {l:#018x}, {b:#018x}, {m:#018x}, {d:#018x}),\n"))
        .collect();
    for (g, want) in got.iter().zip(PINS) {
        assert_eq!(
            (g.2, g.3, g.4, g.5),
            (want.2, want.3, want.4, want.5),
            "{} {} changed; the table now would be:\n{table}",
            g.0,
            g.1
        );
    }
}
