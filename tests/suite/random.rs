//! The kernel's counter-based random numbers (`sim::random`): Philox4x32-10 against the
//! published known-answer vectors, the uniforms' range, moments and a chi-square test, and the
//! shader's generator equal to the Rust one (a GPU probe, like tests/suite/twins.rs).

use aptrial::analysis::stability::PaperLoop;
use aptrial::backend::gpu::layout::loop_layout;
use aptrial::backend::gpu::probe::{self, Probe, Ty};
use aptrial::run::Engine;
use aptrial::sim::Precision;
use aptrial::sim::random::{Uniform, key, mulhilo, mulhilo64, philox};
use aptrial::sim::real::unfused::Unfused;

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
        assert_eq!(mulhilo64(a, b), mulhilo(a, b));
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

#[test]
fn normals_have_the_normal_quantiles_and_moments() {
    use aptrial::sim::random::normal;
    // Φ⁻¹ at a few probabilities (to 16 digits), each region and both tails; Acklam's relative
    // error is below 1.15e-9
    for (p, z) in [
        (0.5, 0.0),
        (0.975, 1.959_963_984_540_054),
        (0.025, -1.959_963_984_540_054),
        (0.8413447460685429, 1.0),
        (0.001, -3.090_232_306_167_813_5),
        (0.999, 3.090_232_306_167_813_5),
        (1e-6, -4.753_424_308_822_899),
        (0.02, -2.053_748_910_631_823),
    ] {
        let x: f64 = normal(p);
        assert!((x - z).abs() <= 1.2e-9 * z.abs().max(1e-9), "Φ⁻¹({p}) = {x}, expected {z}");
        // f32: the rational's coefficients (up to 276, alternating signs) cancel, leaving about
        // 1e-4 of relative accuracy, ample for sensor noise
        let x32: f32 = normal(p as f32);
        assert!((f64::from(x32) - z).abs() <= 1e-4 * z.abs().max(1.0), "f32 Φ⁻¹({p}) = {x32}");
    }
    // the moments of 200 000 deviates from the Philox uniforms
    let z: Vec<f64> = draws(5, 0, 100_000)
        .iter()
        .flat_map(|w| [normal(f64::uniform(w[0], w[1])), normal(f64::uniform(w[2], w[3]))])
        .collect();
    let n = z.len() as f64;
    let mean = z.iter().sum::<f64>() / n;
    let m = |k: i32| z.iter().map(|x| (x - mean).powi(k)).sum::<f64>() / n;
    let (var, skew, kurt) = (m(2), m(3) / m(2).powf(1.5), m(4) / (m(2) * m(2)));
    // standard errors: 1/sqrt(n), sqrt(2/n), sqrt(6/n), sqrt(24/n)
    assert!(mean.abs() < 5.0 / n.sqrt(), "mean {mean}");
    assert!((var - 1.0).abs() < 5.0 * (2.0 / n).sqrt(), "variance {var}");
    assert!(skew.abs() < 5.0 * (6.0 / n).sqrt(), "skewness {skew}");
    assert!((kurt - 3.0).abs() < 5.0 * (24.0 / n).sqrt(), "kurtosis {kurt}");
}

#[test]
fn the_shaders_normal_equals_the_rust_one() {
    for p in [Precision::F64, Precision::F32] {
        let Some(engine) = crate::gpu::gpu_engine(p) else { return };
        let Engine::Gpu(ctx) = &engine else { unreachable!() };
        let pr = Probe::new("normal01", &[Ty::R], Ty::R);
        let src = probe::source(p, &loop_layout::<PaperLoop>(), std::slice::from_ref(&pr));
        let words = draws(11, 2, 500);
        // the uniforms, the region edges and the extremes
        let mut us: Vec<f64> = words.iter().map(|w| f64::uniform(w[0], w[1])).collect();
        us.extend([0.02425, 0.975_75, 0.5, 1e-9, 1.0 - 1e-9, 0.024_25 * (1.0 + 1e-7)]);
        // the twin with the adapter's fma (lavapipe rounds it twice: tests/suite/twins.rs)
        if p == Precision::F64 {
            let once = crate::twins::fused::<f64>(ctx, p);
            let got = ctx.probe(&src, &pr, &us).unwrap();
            for (u, g) in us.iter().zip(&got) {
                let want =
                    if once { aptrial::sim::random::normal(*u) } else { aptrial::sim::random::normal(Unfused(*u)).0 };
                // ln inside: the ulp the twin tests allow real_ln, carried through the quotient
                assert!((g - want).abs() <= 8.0 * f64::EPSILON * want.abs().max(1e-3), "Φ⁻¹({u}): {g} vs {want}");
            }
        } else {
            let us: Vec<f32> = us.iter().map(|&u| u as f32).filter(|&u| u > 0.0 && u < 1.0).collect();
            let once = crate::twins::fused::<f32>(ctx, p);
            let got = ctx.probe(&src, &pr, &us).unwrap();
            for (u, g) in us.iter().zip(&got) {
                let want =
                    if once { aptrial::sim::random::normal(*u) } else { aptrial::sim::random::normal(Unfused(*u)).0 };
                assert!((g - want).abs() <= 8.0 * f32::EPSILON * want.abs().max(1e-3), "Φ⁻¹({u}): {g} vs {want}");
            }
        }
    }
}
