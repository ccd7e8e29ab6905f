// Twin of the first lines of <f32 as Real>::ln: x = m 2^e with m in [1, 2), read from the bits.
fn split_exponent(x: R) -> Split {
    let bits = bitcast<u32>(x);
    let e = R(i32((bits >> 23u) & 0xffu) - 127);
    let m = bitcast<f32>((bits & 0x007fffffu) | 0x3f800000u);
    return Split(m, e);
}

// Twin of the scale in <f32 as Real>::exp: 2^k from the bits, for k in the normal range (the
// clamped argument keeps k in [-125, 127]); ldexp would be a scalar call per lane on lavapipe.
fn pow2(k: i32) -> R {
    return bitcast<f32>(u32(k + 127) << 23u);
}
