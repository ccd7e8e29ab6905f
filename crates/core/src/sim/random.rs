//! Counter-based random numbers the kernel can draw on both backends: Philox4x32-10 (Salmon et
//! al. 2011, "Parallel random numbers: as easy as 1, 2, 3"), keyed by the trial's seed and
//! counted by (lane, stream, step, 0), so a lane's k-th draw is the same whatever the lane
//! count, chunking, thread count or backend. Integer operations only (the 32 × 32 → 64-bit
//! products in 16-bit halves, as WGSL has no 64-bit integers). WGSL twin: shaders/random.wgsl.
//! [`normal`] turns a uniform into a normal deviate. For the parts that need noise (the
//! CGM's); the lane draws of `sampling` stay ChaCha8.

use crate::sim::real::Real;

/// Philox's multipliers and Weyl increments (the paper's constants).
pub const PHILOX_M0: u32 = 0xD251_1F53;
pub const PHILOX_M1: u32 = 0xCD9E_8D57;
pub const PHILOX_W0: u32 = 0x9E37_79B9;
pub const PHILOX_W1: u32 = 0xBB67_AE85;
/// Rounds of the bijection.
pub const PHILOX_ROUNDS: usize = 10;

/// The high and low 32 bits of a × b, from 16-bit halves (WGSL twin: `mulhilo`).
#[inline(always)]
pub fn mulhilo(a: u32, b: u32) -> (u32, u32) {
    let (a0, a1) = (a & 0xffff, a >> 16);
    let (b0, b1) = (b & 0xffff, b >> 16);
    let p00 = a0 * b0;
    let p01 = a0 * b1;
    let p10 = a1 * b0;
    let p11 = a1 * b1;
    // the middle terms, carried into the high word
    let mid = (p00 >> 16) + (p01 & 0xffff) + (p10 & 0xffff);
    let hi = p11 + (p01 >> 16) + (p10 >> 16) + (mid >> 16);
    let lo = a.wrapping_mul(b);
    (hi, lo)
}

/// The high and low 32 bits of a × b through one 64-bit product: the same bits as [`mulhilo`]
/// (tests/suite/random.rs), and one vector multiply on a CPU, where the 16-bit form takes four.
#[inline(always)]
pub fn mulhilo64(a: u32, b: u32) -> (u32, u32) {
    let p = u64::from(a) * u64::from(b);
    ((p >> 32) as u32, p as u32)
}

/// Philox4x32-10 of `counter` under `key`. WGSL twin: `philox` (which multiplies in 16-bit
/// halves, [`mulhilo`]; the bits are the same).
#[inline(always)]
pub fn philox(counter: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let mut c = counter;
    let mut k = key;
    for r in 0..PHILOX_ROUNDS {
        if r > 0 {
            k = [k[0].wrapping_add(PHILOX_W0), k[1].wrapping_add(PHILOX_W1)];
        }
        let (h0, l0) = mulhilo64(PHILOX_M0, c[0]);
        let (h1, l1) = mulhilo64(PHILOX_M1, c[2]);
        c = [h1 ^ c[1] ^ k[0], l1, h0 ^ c[3] ^ k[1], l0];
    }
    c
}

/// The key of a trial's seed (its low and high 32 bits).
pub fn key(seed: u64) -> [u32; 2] {
    [seed as u32, (seed >> 32) as u32]
}

/// The streams of the parts' draws (the counter's second word), one per use, so no two uses
/// ever share a number.
/// The CGM's noise, one draw per reading (the counter's third word is the reading's index).
pub const SENSOR_NOISE: u32 = 1;
/// A sensor's per-lane draws at t = 0 (its initial noise state, its time constant).
pub const SENSOR_LANE: u32 = 2;
/// The per-lane carbohydrate-counting error of announced meals.
pub const CARB_COUNT: u32 = 3;
/// A patient model's per-lane parameters (the `hovorka` population's).
pub const PATIENT_MODEL: u32 = 4;
/// A daily meal plan's per-lane, per-day draws (`sim::plan`; the counter's third word is the
/// slot): the time's normal and the skip's uniform; the size's normal.
pub const MEAL_TIME: u32 = 5;
pub const MEAL_SIZE: u32 = 6;
/// A lane's circadian amplitude scale (`sim::circadian`: one normal, draw 0).
pub const CIRCADIAN: u32 = 7;

/// Draw `n` of stream `stream` of lane `lane` of cohort `cohort` under `key`: Philox of the
/// counter (lane, stream, n, cohort). WGSL twin: the counter `sensor_read_draw` in
/// shaders/lanes.wgsl builds.
#[inline(always)]
pub fn draw_at(key: [u32; 2], cohort: u32, lane: u32, stream: u32, n: u32) -> [u32; 4] {
    philox([lane, stream, n, cohort], key)
}

/// [`draw_at`] under the key of a trial's seed.
#[inline(always)]
pub fn draw(seed: u64, cohort: usize, lane: usize, stream: u32, n: u32) -> [u32; 4] {
    draw_at(key(seed), cohort as u32, lane as u32, stream, n)
}

/// The standard normal deviate of draw `n` in precision T (its first two words): the engines'
/// per-reading noise.
#[inline(always)]
pub fn normal_at<T: Real + Uniform>(key: [u32; 2], cohort: u32, lane: u32, stream: u32, n: u32) -> T {
    let w = draw_at(key, cohort, lane, stream, n);
    normal(T::uniform(w[0], w[1]))
}

/// [`normal_at`] in f64 for a trial's seed, for values the host computes once per lane.
pub fn normal_f64(seed: u64, cohort: usize, lane: usize, stream: u32, n: u32) -> f64 {
    normal_at(key(seed), cohort as u32, lane as u32, stream, n)
}

/// A uniform number in (0, 1) in f64 from draw `n` (its last two words).
pub fn uniform_f64(seed: u64, cohort: usize, lane: usize, stream: u32, n: u32) -> f64 {
    let w = draw(seed, cohort, lane, stream, n);
    f64::uniform(w[2], w[3])
}

/// 2^26: the weight of a 53-bit uniform's high word.
pub const U53_HI: f64 = 67_108_864.0;
/// 2^-53 and 2^-24: the uniforms' scales.
pub const U53_SCALE: f64 = 1.0 / 9_007_199_254_740_992.0;
pub const U24_SCALE: f64 = 1.0 / 16_777_216.0;

/// A uniform number in (0, 1) of a precision from two 32-bit words of a Philox output, the same
/// on both backends. WGSL twin: the generated `uniform01` (`gpu::layout`).
pub trait Uniform: Sized {
    fn uniform(hi: u32, lo: u32) -> Self;
}

impl Uniform for f64 {
    /// 53 random bits: ((hi >> 5) 2^26 + (lo >> 6) + 1/2) 2^-53, every step exact.
    #[inline(always)]
    fn uniform(hi: u32, lo: u32) -> f64 {
        ((hi >> 5) as f64 * U53_HI + (lo >> 6) as f64 + 0.5) * U53_SCALE
    }
}

impl Uniform for f32 {
    /// 24 random bits of `hi`: ((hi >> 8) + 1/2) 2^-24, exact in f32.
    #[inline(always)]
    fn uniform(hi: u32, _: u32) -> f32 {
        ((hi >> 8) as f32 + 0.5) * U24_SCALE as f32
    }
}

/// Acklam's rational approximation of the standard normal quantile (relative error below
/// 1.15e-9 in f64; about 1e-4 in f32, where the coefficients' alternating signs cancel),
/// highest coefficient first: the central region's numerator `A` and
/// denominator `B` in r = (u − 1/2)², the tails' `C` and `D` in q = sqrt(−2 ln u).
pub const NORMAL_A: [f64; 6] = [
    -3.969_683_028_665_376e1,
    2.209_460_984_245_205e2,
    -2.759_285_104_469_687e2,
    1.383_577_518_672_69e2,
    -3.066_479_806_614_716e1,
    2.506_628_277_459_239,
];
pub const NORMAL_B: [f64; 6] = [
    -5.447_609_879_822_406e1,
    1.615_858_368_580_409e2,
    -1.556_989_798_598_866e2,
    6.680_131_188_771_972e1,
    -1.328_068_155_288_572e1,
    1.0,
];
pub const NORMAL_C: [f64; 6] = [
    -7.784_894_002_430_293e-3,
    -3.223_964_580_411_365e-1,
    -2.400_758_277_161_838,
    -2.549_732_539_343_734,
    4.374_664_141_464_968,
    2.938_163_982_698_783,
];
pub const NORMAL_D: [f64; 5] =
    [7.784_695_709_041_462e-3, 3.224_671_290_700_398e-1, 2.445_134_137_142_996, 3.754_408_661_907_416, 1.0];
/// Below this (and above 1 − it) u is in a tail.
pub const NORMAL_TAIL: f64 = 0.024_25;

#[inline(always)]
fn horner<T: Real>(coef: &[f64], x: T) -> T {
    let mut p = T::c(coef[0]);
    for &c in &coef[1..] {
        p = p.fma(x, T::c(c));
    }
    p
}

/// The standard normal quantile of u in (0, 1) (Acklam): a normal deviate from a uniform. Both
/// regions' numerators and denominators are computed and one pair selected before the one
/// division (no branch, so a loop of them vectorizes; −(c/d) and (−c)/d are the same number).
/// WGSL twin: `normal01` in shaders/random.wgsl.
#[inline(always)]
pub fn normal<T: Real>(u: T) -> T {
    use crate::sim::real::select;
    let half = T::c(0.5);
    let q = u - half;
    let r = q * q;
    // the tail nearer to u: its distance from 0 or 1
    let low = u < half;
    let t = select(low, u, T::ONE - u);
    let s = (T::c(-2.0) * t.ln()).sqrt();
    let c = horner(&NORMAL_C, s);
    let tail = t < T::c(NORMAL_TAIL);
    let num = select(tail, select(low, c, -c), horner(&NORMAL_A, r) * q);
    let den = select(tail, horner(&NORMAL_D, s), horner(&NORMAL_B, r));
    num / den
}
