// The f64 form of the first lines of <f64 as Real>::ln: x = m 2^e with m in [1, 2). WGSL can
// read an f64's bits only with 64-bit integers (frexp's f64 result needs them too), which
// adapters need not offer, so this starts from a hardware log2 estimate in f32 (off by at most
// one near powers of two) and corrects it exactly: the same m and e as Rust's bits, for x in
// f32's normal range (about 1.2e-38 to 3.4e38; the kernel takes logarithms of 1e-30 to 1e4).
fn split_exponent(x: R) -> Split {
    var e = i32(floor(log2(f32(x))));
    var m = ldexp(x, -e);
    if m >= 2.0 {
        m = m * 0.5;
        e = e + 1;
    }
    if m < 1.0 {
        m = m * 2.0;
        e = e - 1;
    }
    return Split(m, R(e));
}

// The scale in <f64 as Real>::exp, 2^k: ldexp (an f64's bits need 64-bit integers in WGSL).
fn pow2(k: i32) -> R {
    return ldexp(R(1.0), k);
}
