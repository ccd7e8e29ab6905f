// Counter-based random numbers: the twin of crates/core/src/sim/random.rs (Philox4x32-10, the uniforms),
// integer operations only. The constants come from the prelude (PHILOX_*).

// Twin: random::mulhilo (high, low 32 bits of a * b).
fn mulhilo(a: u32, b: u32) -> vec2<u32> {
    let a0 = a & 0xffffu;
    let a1 = a >> 16u;
    let b0 = b & 0xffffu;
    let b1 = b >> 16u;
    let p00 = a0 * b0;
    let p01 = a0 * b1;
    let p10 = a1 * b0;
    let p11 = a1 * b1;
    let mid = (p00 >> 16u) + (p01 & 0xffffu) + (p10 & 0xffffu);
    let hi = p11 + (p01 >> 16u) + (p10 >> 16u) + (mid >> 16u);
    return vec2<u32>(hi, a * b);
}

// Twin: random::philox.
fn philox(counter: vec4<u32>, key: vec2<u32>) -> vec4<u32> {
    var c = counter;
    var k = key;
    for (var r = 0u; r < PHILOX_ROUNDS; r++) {
        if r > 0u {
            k = vec2<u32>(k.x + PHILOX_W0, k.y + PHILOX_W1);
        }
        let p0 = mulhilo(PHILOX_M0, c.x);
        let p1 = mulhilo(PHILOX_M1, c.z);
        c = vec4<u32>(p1.x ^ c.y ^ k.x, p1.y, p0.x ^ c.w ^ k.y, p0.y);
    }
    return c;
}

// Twin: random::normal (Acklam's quantile; both regions computed, one selected before the one
// division).
fn normal01(u: R) -> R {
    let q = u - 0.5;
    let r = q * q;
    let low = u < 0.5;
    let t = select(R(1.0) - u, u, low);
    let s = sqrt(R(-2.0) * real_ln(t));
    let c = normal_c(s);
    let tail = t < NORMAL_TAIL;
    let num = select(normal_a(r) * q, select(-c, c, low), tail);
    let den = select(normal_b(r), normal_d(s), tail);
    return num / den;
}
