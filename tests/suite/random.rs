//! The kernel's counter-based random numbers (`sim::random`): Philox4x32-10 against the
//! published known-answer vectors, the uniforms' range, moments and a chi-square test, and the
//! shader's generator equal to the Rust one (a GPU probe, like tests/suite/twins.rs).

use aptrial::analysis::stability::PaperLoop;
use aptrial::backend::gpu::layout::loop_layout;
use aptrial::backend::gpu::probe::{self, Probe, Ty};
use aptrial::run::Engine;
use aptrial::sim::Precision;
use aptrial::sim::random::{Uniform, key, mulhilo, philox};

#[test]
fn philox_gives_the_published_known_answers() {
    // Random123's kat_vectors for philox4x32_10
    assert_eq!(philox([0; 4], [0; 2]), [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]);
    assert_eq!(philox([u32::MAX; 4], [u32::MAX; 2]), [0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd]);
    assert_eq!(
        philox([0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344], [0xa4093822, 0x299f31d0]),
        [0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1]
    );
}

#[test]
fn mulhilo_is_the_64_bit_product() {
    for (a, b) in [(0u32, 0u32), (1, u32::MAX), (u32::MAX, u32::MAX), (0xD2511F53, 0x12345678), (65535, 65537)] {
        let p = u64::from(a) * u64::from(b);
        assert_eq!(mulhilo(a, b), ((p >> 32) as u32, p as u32), "{a} {b}");
    }
}

/// One lane's stream: the draws of counter (lane, stream, step, 0).
fn draws(seed: u64, lane: u32, n: u32) -> Vec<[u32; 4]> {
    (0..n).map(|step| philox([lane, 7, step, 0], key(seed))).collect()
}

#[test]
fn uniforms_are_in_the_open_interval_with_the_right_moments_and_bins() {
    let n = 250_000;
    let (mut f64s, mut f32s) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for lane in 0..4u32 {
        for w in draws(2026, lane, n as u32 / 8) {
            f64s.push(f64::uniform(w[0], w[1]));
            f64s.push(f64::uniform(w[2], w[3]));
            f32s.push(f64::from(f32::uniform(w[0], w[1])));
            f32s.push(f64::from(f32::uniform(w[2], w[3])));
        }
    }
    check_uniform(&f64s);
    check_uniform(&f32s);
    // lane k's stream does not depend on other lanes: the same counters give the same words
    assert_eq!(draws(2026, 3, 10), draws(2026, 3, 10));
    assert_ne!(draws(2026, 3, 10), draws(2026, 4, 10));
    assert_ne!(draws(2026, 3, 10), draws(2027, 3, 10));
}

/// In (0, 1), the mean and variance of U(0, 1) within 5 standard errors, and a chi-square over
/// 100 bins within (40, 170) (99 degrees of freedom: mean 99, sd 14).
fn check_uniform(u64s: &[f64]) {
    assert!(u64s.iter().all(|&u| u > 0.0 && u < 1.0));
    let m = u64s.len() as f64;
    let mean = u64s.iter().sum::<f64>() / m;
    let var = u64s.iter().map(|u| (u - mean).powi(2)).sum::<f64>() / (m - 1.0);
    // standard errors: 1/sqrt(12 m) for the mean, about 0.075/sqrt(m) for the variance
    assert!((mean - 0.5).abs() < 5.0 / (12.0 * m).sqrt(), "mean {mean}");
    assert!((var - 1.0 / 12.0).abs() < 5.0 * 0.075 / m.sqrt(), "variance {var}");
    // chi-square over 100 bins: 99 degrees of freedom, mean 99, sd 14
    let mut bins = [0usize; 100];
    for u in u64s {
        bins[(u * 100.0) as usize] += 1;
    }
    let e = m / 100.0;
    let chi2: f64 = bins.iter().map(|&o| (o as f64 - e).powi(2) / e).sum();
    assert!((40.0..170.0).contains(&chi2), "chi-square {chi2}");
}

#[test]
fn the_shaders_generator_and_uniforms_equal_the_rust_ones() {
    for p in [Precision::F64, Precision::F32] {
        let Some(engine) = crate::gpu::gpu_engine(p) else { return };
        let Engine::Gpu(ctx) = &engine else { unreachable!() };
        let lay = loop_layout::<PaperLoop>();
        let pr = Probe::new("philox", &[Ty::U32x4, Ty::U32x2], Ty::U32x4);
        let pu = Probe::new("uniform01", &[Ty::U32, Ty::U32], Ty::R);
        let src = probe::source(p, &lay, &[pr.clone(), pu.clone()]);
        // 16-bit words, so that f32 buffers hold them exactly: the counters and keys of the probe
        let words: Vec<u32> = draws(9, 0, 300).iter().flatten().map(|w| w & 0xffff).collect();
        if p == Precision::F64 {
            let input: Vec<f64> = words.chunks_exact(6).flatten().map(|&w| f64::from(w)).collect();
            let got = ctx.probe(&src, &pr, &input).unwrap();
            for (rec, g) in words.chunks_exact(6).zip(got.chunks_exact(4)) {
                let want = philox([rec[0], rec[1], rec[2], rec[3]], [rec[4], rec[5]]);
                assert_eq!(g, want.map(f64::from), "{rec:?}");
            }
            // full 32-bit words for the uniform in f64 (exact there)
            let full: Vec<u32> = draws(9, 1, 300).iter().flatten().copied().collect();
            let input: Vec<f64> = full.iter().map(|&w| f64::from(w)).collect();
            let got = ctx.probe(&src, &pu, &input).unwrap();
            for (rec, g) in full.chunks_exact(2).zip(&got) {
                assert_eq!(g.to_bits(), f64::uniform(rec[0], rec[1]).to_bits(), "{rec:?}");
            }
        } else {
            let input: Vec<f32> = words.iter().map(|&w| (w << 8) as f32).collect();
            let got = ctx.probe(&src, &pu, &input).unwrap();
            for (rec, g) in words.chunks_exact(2).zip(&got) {
                assert_eq!(g.to_bits(), f32::uniform(rec[0] << 8, rec[1] << 8).to_bits(), "{rec:?}");
            }
        }
    }
}
