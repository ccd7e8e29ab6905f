// ln and exp for R = f32 or f64: the twins of `Real::ln` and `Real::exp` in crates/core/src/sim/real.rs (same
// reduction, same polynomial, same constants: ln_poly, exp_poly, LN2_HI, LN2_LO, LOG2_E, SQRT_2,
// EXP_MIN and EXP_MAX are generated from real.rs by crates/gpu/src/backend/gpu/layout.rs). WGSL's own log/exp are
// not available in f64 and are not correctly rounded in f32, so the kernel uses these on both.
// 2^k is `pow2` (split_f32.wgsl or split_f64.wgsl).

// x = m 2^e, m in [1, 2) (split_f32.wgsl or split_f64.wgsl).
struct Split {
    m: R,
    e: R,
}

// Twin: Real::ln (for positive, normal, finite x).
fn real_ln(x: R) -> R {
    let sp = split_exponent(x);
    let m_raw = sp.m;
    let e_raw = sp.e;
    let big = m_raw > SQRT_2;
    let m = select(m_raw, m_raw * 0.5, big);
    let e = select(e_raw, e_raw + 1.0, big);
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let p = ln_poly(z);
    let two_s = s + s;
    let tail = fma(two_s * z, p, e * LN2_LO);
    return fma(e, LN2_HI, two_s + tail);
}

// Twin: Real::min: x < bound ? x : bound (a NaN x gives the bound; bound is never NaN). The
// builtin `min` is IEEE minNum, three instructions on a CPU's vector unit where this is one.
fn real_min(x: R, bound: R) -> R {
    return select(bound, x, x < bound);
}

// Twin: Real::max: x > bound ? x : bound.
fn real_max(x: R, bound: R) -> R {
    return select(bound, x, x > bound);
}

// Twin: Real::exp (argument clamped to where the result is normal).
fn real_exp(x_in: R) -> R {
    let x = real_min(real_max(x_in, EXP_MIN), EXP_MAX);
    let k = floor(fma(x, LOG2_E, 0.5));
    let r = fma(-k, LN2_LO, fma(-k, LN2_HI, x));
    let p = exp_poly(r);
    let scale = pow2(i32(k));
    return p * scale;
}

// Twin: real::powf (x > 0).
fn powf(x: R, p: R) -> R {
    return real_exp(p * real_ln(x));
}
