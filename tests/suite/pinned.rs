//! The shipped trials' results, pinned: lanes.csv and bands.csv of every trial in `trials/`, f64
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
const PINS: [(&str, &str, u64, u64); 12] = [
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
];

/// (trial file, precision, FNV-1a of lanes.csv, of bands.csv) on lavapipe, pinned from the code
/// before the loop was made of parts (c56184c).
const GPU_PINS: [(&str, &str, u64, u64); 12] = [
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
    let mut shipped: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    shipped.sort();
    let mut pinned: Vec<&str> = PINS.iter().map(|p| p.0).collect();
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
