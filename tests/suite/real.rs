//! The kernel's vectorizable ln and exp against the standard library, and its min and max.

use aptrial::sim::real::{Real, powf};

#[test]
fn ln_and_exp_match_std() {
    let mut worst = [0.0f64; 4];
    // log-spaced over the ranges the kernel uses: glucose 1e-3..1e4 and its logs, exp arguments
    for i in 0..20_000 {
        let x = 10f64.powf(-6.0 + 11.0 * i as f64 / 20_000.0);
        let r = (x.ln() - Real::ln(x)).abs() / x.ln().abs().max(1e-300);
        worst[0] = worst[0].max(if (x - 1.0).abs() < 1e-12 { 0.0 } else { r });
        let xf = x as f32;
        let rf = ((xf as f64).ln() - Real::ln(xf) as f64).abs() / (xf as f64).ln().abs().max(1e-3);
        worst[1] = worst[1].max(rf);
        let y = -80.0 + 160.0 * i as f64 / 20_000.0;
        worst[2] = worst[2].max((y.exp() - Real::exp(y)).abs() / y.exp());
        let yf = y as f32;
        worst[3] = worst[3].max(((yf as f64).exp() - Real::exp(yf) as f64).abs() / (yf as f64).exp());
    }
    assert!(worst[0] < 4e-16, "f64 ln rel err {}", worst[0]);
    assert!(worst[1] < 4e-7, "f32 ln err {}", worst[1]);
    assert!(worst[2] < 4e-16, "f64 exp rel err {}", worst[2]);
    assert!(worst[3] < 4e-7, "f32 exp rel err {}", worst[3]);
    assert_eq!(Real::ln(1.0f64), 0.0);
    assert_eq!(Real::exp(0.0f64), 1.0);
    // the clamp keeps exp finite and positive
    assert!(Real::exp(-1e6f64) > 0.0 && Real::exp(1e6f64).is_finite());
    assert!((powf(5.0f64, 1.084) - 5.0f64.powf(1.084)).abs() < 1e-14);
}

#[test]
fn floor_u32_is_the_floor_below_2_pow_23() {
    let mut x = 0.0f64;
    while x < 8_388_607.0 {
        for v in [x, x + 0.25, x + 0.5, x + 0.999, (x + 1.0).next_down()] {
            assert_eq!(Real::floor_u32(v), v.floor() as u32, "f64 {v}");
            let f = v as f32;
            assert_eq!(Real::floor_u32(f), f.floor() as u32, "f32 {f}");
        }
        x = if x < 1000.0 { x + 1.0 } else { (x * 1.01).floor() };
    }
    // the bucket edges the histograms use
    assert_eq!(Real::floor_u32(600.0f32), 600);
    assert_eq!(Real::floor_u32(599.99994f32), 599);
    assert_eq!(Real::floor_u32(0.0f64), 0);
}

/// `Real::min` and `Real::max` are the standard library's (IEEE minNum, maxNum) wherever the
/// bound is a number, a NaN first operand included (it gives the bound); with a NaN bound they
/// give NaN (callers never pass one).
#[test]
fn min_and_max_are_ieee_with_a_numeric_bound() {
    let special = [f64::NAN, -0.0, 0.0, 1.0, -1.0, f64::INFINITY, f64::NEG_INFINITY, 1e-310, 40.0, 400.0, 1e300];
    for &x in &special {
        for &b in special.iter().filter(|b| !b.is_nan()) {
            // equal as numbers (f64::max may return either zero when they tie)
            assert!(Real::max(x, b) == f64::max(x, b), "max({x}, {b})");
            assert!(Real::min(x, b) == f64::min(x, b), "min({x}, {b})");
            let (xf, bf) = (x as f32, b as f32);
            assert!(Real::max(xf, bf) == f32::max(xf, bf), "f32 max({x}, {b})");
            assert!(Real::min(xf, bf) == f32::min(xf, bf), "f32 min({x}, {b})");
        }
        assert!(Real::max(x, f64::NAN).is_nan() && Real::min(x, f64::NAN).is_nan());
    }
    // the clamp a pump and a sensor do: a NaN command is held at the lower limit
    assert_eq!(Real::min(Real::max(f64::NAN, 0.0), 10.0), 0.0);
    assert_eq!(Real::min(Real::max(25.0f32, 0.0), 10.0), 10.0);
}
