//! The shipped trials' results, pinned: lanes.csv and bands.csv of every trial in `trials/` and
//! `trials/compare/`, f64
//! and f32, on the CPU and on lavapipe, hashed and compared with the values the code gave when
//! they were pinned. A change that moves any number of a shipped trial fails here; update a pin
//! only when an issue says that trial's results should change, and say so in the commit. (The
//! GPU pins are of lavapipe's arithmetic: on another adapter they are skipped.)

use aptrial::report::output::{write_bands_csv, write_lanes_csv};
use aptrial::run::{Backend, Engine, RunOptions, run, run_on};
use aptrial::sim::Precision;
use aptrial::trial::{Overrides, Trial};
use std::path::Path;

/// 64-bit FNV-1a of the bytes.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

/// (trial file, precision, FNV-1a of lanes.csv, of bands.csv).
const PINS: [(&str, &str, u64, u64); 28] = [
    ("observer.toml", "f64", 0x9e21c735bfbf0d6e, 0x63f6e63613b94b2b),
    ("observer.toml", "f32", 0xc2898e0c8020aee0, 0x63f6e63613b94b2b),
    ("scenario1.toml", "f64", 0x676df0bb5cbe15fd, 0x0e4c172d60eb1126),
    ("scenario1.toml", "f32", 0x6712fdf1c0b92dcb, 0x0e4c172d60eb1126),
    ("scenario2a.toml", "f64", 0x20c47754d99f9fe5, 0xb87d6d6e3f9dd88b),
    ("scenario2a.toml", "f32", 0x98d640f502d218ac, 0x831b0f85827842cd),
    ("scenario2b.toml", "f64", 0xc33822745f19fd5b, 0x53084ea115550ebe),
    ("scenario2b.toml", "f32", 0x69533c6342c67a14, 0xf68fb805298e0531),
    ("scenario2c.toml", "f64", 0xe4ae0fff2397d684, 0x7b48405f4b111763),
    ("scenario2c.toml", "f32", 0x74a5830b63bdec1f, 0xc539460ba31d4ac8),
    ("scenario2d.toml", "f64", 0xc36eedf7a278ed97, 0xf256328920c7f6f8),
    ("scenario2d.toml", "f32", 0x6a0ff1e1558770e8, 0x836a0ade5a8e8834),
    ("compare/basal_bolus_cgm.toml", "f64", 0xc0400ffa349e091f, 0x93feb8c5fd61ab23),
    ("compare/basal_bolus_cgm.toml", "f32", 0x77f5203d50612835, 0x04db72e437427168),
    ("compare/basal_bolus_ideal.toml", "f64", 0x5eb2d71c6ee80c66, 0x313ae37cba033835),
    ("compare/basal_bolus_ideal.toml", "f32", 0x4a84b0632ebad32d, 0x313ae37cba033835),
    ("compare/basal_cgm.toml", "f64", 0x0d509df837b502e7, 0xfc369702031142a0),
    ("compare/basal_cgm.toml", "f32", 0x6f1c2dec6ab4d669, 0xc523600b1983ed8c),
    ("compare/basal_ideal.toml", "f64", 0xe6b691d61bef4372, 0x0048b2bb6add3482),
    ("compare/basal_ideal.toml", "f32", 0xff4752547aa5599e, 0x0fd732691e88a0a8),
    ("compare/observer_feedback_cgm.toml", "f64", 0xf46019ee54a01557, 0x91120441f23bbaa6),
    ("compare/observer_feedback_cgm.toml", "f32", 0xc1f939ef60b0024d, 0x89696a824a8a775d),
    ("compare/observer_feedback_ideal.toml", "f64", 0xe4ae0fff2397d684, 0x7b48405f4b111763),
    ("compare/observer_feedback_ideal.toml", "f32", 0x74a5830b63bdec1f, 0xc539460ba31d4ac8),
    ("compare/pid_cgm.toml", "f64", 0x48ceba3e94e13f9a, 0x288bdbe0577b33a5),
    ("compare/pid_cgm.toml", "f32", 0x4ce5ee4a8620d7dd, 0x59bab68753c83d20),
    ("compare/pid_ideal.toml", "f64", 0x7faea3f0d03e60d3, 0x0a3c6d19e848b282),
    ("compare/pid_ideal.toml", "f32", 0x3553c286e7a4107b, 0x127c4bddad5e042e),
];

/// (trial file, precision, FNV-1a of lanes.csv, of bands.csv) on lavapipe, pinned from the code
/// before the loop was made of parts (c56184c); trials/compare/ when it was written.
const GPU_PINS: [(&str, &str, u64, u64); 28] = [
    ("observer.toml", "f64", 0xf758d17b093486b5, 0x63f6e63613b94b2b),
    ("observer.toml", "f32", 0xf408c1719bd5d701, 0x63f6e63613b94b2b),
    ("scenario1.toml", "f64", 0x42ffe7559a721229, 0x0e4c172d60eb1126),
    ("scenario1.toml", "f32", 0x32de87e615f48094, 0x0e4c172d60eb1126),
    ("scenario2a.toml", "f64", 0xf87d827e775e609e, 0xb87d6d6e3f9dd88b),
    ("scenario2a.toml", "f32", 0x05d1a3ca77556fb1, 0x4bbb1214a5550bd3),
    ("scenario2b.toml", "f64", 0x319b38958d090e46, 0x53084ea115550ebe),
    ("scenario2b.toml", "f32", 0x97e974bf191523dc, 0x3909276270357891),
    ("scenario2c.toml", "f64", 0xdee01b39a2ab4f2f, 0x7b48405f4b111763),
    ("scenario2c.toml", "f32", 0x98fb1126640fbc84, 0x170a5819ff76b441),
    ("scenario2d.toml", "f64", 0x956814ef45c64821, 0xf256328920c7f6f8),
    ("scenario2d.toml", "f32", 0x2e0348a7111cd53b, 0x1a60a13646ee97da),
    ("compare/basal_bolus_cgm.toml", "f64", 0x09f12cafa03e2ae3, 0x93feb8c5fd61ab23),
    ("compare/basal_bolus_cgm.toml", "f32", 0xe1e308264dba50a3, 0x04db72e437427168),
    ("compare/basal_bolus_ideal.toml", "f64", 0xaafe7870d2b08e39, 0x313ae37cba033835),
    ("compare/basal_bolus_ideal.toml", "f32", 0xa2b3709a71d41d9f, 0x313ae37cba033835),
    ("compare/basal_cgm.toml", "f64", 0x85cedd30af16e492, 0xfc369702031142a0),
    ("compare/basal_cgm.toml", "f32", 0x6262566280e8a7cb, 0xc523600b1983ed8c),
    ("compare/basal_ideal.toml", "f64", 0x010960e430e3ffdc, 0x0048b2bb6add3482),
    ("compare/basal_ideal.toml", "f32", 0xb6d9d7466ad9fa61, 0x0fd732691e88a0a8),
    ("compare/observer_feedback_cgm.toml", "f64", 0x8d977bfdba0ae5b9, 0x91120441f23bbaa6),
    ("compare/observer_feedback_cgm.toml", "f32", 0x5a7f08ec1dae82f4, 0xc32de4ef8e03c4bf),
    ("compare/observer_feedback_ideal.toml", "f64", 0xdee01b39a2ab4f2f, 0x7b48405f4b111763),
    ("compare/observer_feedback_ideal.toml", "f32", 0x98fb1126640fbc84, 0x170a5819ff76b441),
    ("compare/pid_cgm.toml", "f64", 0x114d8feee424883f, 0x288bdbe0577b33a5),
    ("compare/pid_cgm.toml", "f32", 0x87fdc13150fd053a, 0xf5ab6b4777595daf),
    ("compare/pid_ideal.toml", "f64", 0xe75a22ae2e2fe02f, 0x0a3c6d19e848b282),
    ("compare/pid_ideal.toml", "f32", 0xdc43feaa833d3a0e, 0xcee7697ab7725fec),
];

/// lanes.csv and bands.csv of a run, hashed.
fn hashes(t: &Trial, r: &aptrial::run::RunResult) -> (u64, u64) {
    let (mut lanes, mut bands) = (Vec::new(), Vec::new());
    write_lanes_csv(t, r, &mut lanes).unwrap();
    write_bands_csv(t, r, &mut bands).unwrap();
    (fnv1a(&lanes), fnv1a(&bands))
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
        for (file, precision, _, _) in GPU_PINS.iter().filter(|g| g.1 == p.name()) {
            let t = Trial::load(&dir.join(file), &Overrides::default()).unwrap();
            let r = run_on(&t, &engine, &RunOptions { threads: Some(2), ..RunOptions::new(Backend::Gpu, p) }).unwrap();
            let (l, b) = hashes(&t, &r);
            got.push((*file, *precision, l, b));
        }
        let table: String =
            got.iter().map(|(f, p, l, b)| format!("    (\"{f}\", \"{p}\", {l:#018x}, {b:#018x}),\n")).collect();
        for (g, want) in got.iter().zip(GPU_PINS.iter().filter(|g| g.1 == p.name())) {
            assert_eq!(
                (g.2, g.3),
                (want.2, want.3),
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
    for sub in ["", "compare/"] {
        shipped.extend(
            std::fs::read_dir(dir.join(sub))
                .unwrap()
                .map(|e| format!("{sub}{}", e.unwrap().file_name().to_string_lossy()))
                .filter(|n| n.ends_with(".toml")),
        );
    }
    shipped.sort();
    let mut pinned: Vec<&str> = PINS.iter().map(|p| p.0).collect();
    pinned.sort();
    pinned.dedup();
    assert_eq!(shipped, pinned, "every shipped trial must be pinned");
    let mut got = Vec::new();
    for (file, precision, _, _) in PINS {
        let t = Trial::load(&dir.join(file), &Overrides::default()).unwrap();
        let p = if precision == "f64" { Precision::F64 } else { Precision::F32 };
        let r = run(&t, &RunOptions { threads: Some(2), ..RunOptions::new(Backend::Cpu, p) }).unwrap();
        let (l, b) = hashes(&t, &r);
        got.push((file, precision, l, b));
    }
    let table: String =
        got.iter().map(|(f, p, l, b)| format!("    (\"{f}\", \"{p}\", {l:#018x}, {b:#018x}),\n")).collect();
    for (g, want) in got.iter().zip(PINS) {
        assert_eq!((g.2, g.3), (want.2, want.3), "{} {} changed; the table now would be:\n{table}", g.0, g.1);
    }
}
