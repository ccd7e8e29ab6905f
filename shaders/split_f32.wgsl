// Twin of the first lines of <f32 as Real>::ln: x = m 2^e with m in [1, 2), read from the bits.
fn split_exponent(x: R) -> Split {
    let bits = bitcast<u32>(x);
    let e = R(i32((bits >> 23u) & 0xffu) - 127);
    let m = bitcast<f32>((bits & 0x007fffffu) | 0x3f800000u);
    return Split(m, e);
}
