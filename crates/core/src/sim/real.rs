//! The floating-point abstraction the kernel is written against: f64 (the oracle) and f32 (the
//! shader's precision), with branch-free `ln`/`exp` that the compiler can vectorize.
//!
//! The standard library's `ln`/`exp` are calls into libm, which stop the loop vectorizer; these
//! are plain arithmetic and bit manipulation, accurate to about one unit in the last place over
//! the ranges the kernel uses (tested against `std` in `tests/suite/real.rs`). The WGSL twin
//! (`shaders/real.wgsl`) uses the same polynomials and constants: `gpu::layout` generates them from
//! the consts here.

use std::fmt::{Debug, Display};
use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

/// A float the kernel can run in. Every operation the kernel performs goes through this trait so
/// the f32 and f64 paths share one operation order.
pub trait Real:
    Copy
    + Debug
    + Display
    + Default
    + PartialOrd
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + 'static
{
    /// Name used in output ("f32", "f64").
    const NAME: &'static str;
    const ZERO: Self;
    const ONE: Self;
    /// Converts a constant (rounded to nearest for f32).
    fn c(x: f64) -> Self;
    /// Widens to f64 for host-side aggregation.
    fn to_f64(self) -> f64;
    /// ⌊self⌋ as a u32 for 0 ≤ self < 2^23 (WGSL's `u32(x)` there), by the exponent trick, so a
    /// loop of them vectorizes (Rust's saturating float-to-int casts do not); other values give
    /// an unspecified u32.
    fn floor_u32(self) -> u32;
    /// `self * a + b` with one rounding (hardware FMA where the target feature is enabled).
    fn fma(self, a: Self, b: Self) -> Self;
    /// The smaller of `self` and `bound`, `self < bound ? self : bound`: one `minps`/`minpd` on
    /// x86, where Rust's NaN-aware `f64::min` takes three. A NaN `self` gives `bound`, as IEEE
    /// minNum does (the shader's twin `real_min` is the same compare-select); `bound` must not be
    /// NaN (a clamp's limit, a nominal value: the operand that may be NaN goes first).
    fn min(self, bound: Self) -> Self;
    /// The larger of `self` and `bound`, `self > bound ? self : bound` (`maxps`/`maxpd`); a NaN
    /// `self` gives `bound`; `bound` must not be NaN (as [`Real::min`]).
    fn max(self, bound: Self) -> Self;
    fn floor(self) -> Self;
    /// The correctly rounded square root (IEEE; WGSL's `sqrt`).
    fn sqrt(self) -> Self;
    /// Natural logarithm for positive, normal, finite inputs. WGSL twin: `real_ln` in
    /// shaders/real.wgsl (with split_f32.wgsl / split_f64.wgsl for the exponent split).
    fn ln(self) -> Self;
    /// Exponential; the argument is clamped to the range where the result is a normal number.
    /// WGSL twin: `real_exp` in shaders/real.wgsl.
    fn exp(self) -> Self;
}

/// `if cond { a } else { b }`, written so it compiles to a blend, not a branch.
#[inline(always)]
pub fn select<T: Real>(cond: bool, a: T, b: T) -> T {
    if cond { a } else { b }
}

/// `x^p` for x > 0 as `exp(p ln x)`. WGSL twin: `powf` in shaders/real.wgsl.
#[inline(always)]
pub fn powf<T: Real>(x: T, p: T) -> T {
    (p * x.ln()).exp()
}

// ln(x) = e ln2 + ln(m), m in [sqrt(1/2), sqrt(2)); ln(m) = 2 atanh(s), s = (m - 1)/(m + 1),
// 2 atanh(s) = 2 s (1 + z/3 + z^2/5 + ...), z = s^2 <= 0.0295.
// exp(x) = 2^k exp(r), k = floor(x log2(e) + 1/2), |r| <= ln2/2, exp(r) by its Taylor series.

pub const LN2_HI: f64 = 0.693_147_180_369_123_8; // ln 2 rounded to 32 bits of mantissa
pub const LN2_LO: f64 = 1.908_214_929_270_587_7e-10; // ln 2 - LN2_HI
// f32: the high part has few enough bits that k * LN2_HI_F32 is exact for |k| < 256.
pub const LN2_HI_F32: f32 = 0.693_145_75; // 0x3f31_7200
pub const LN2_LO_F32: f32 = 1.428_606_8e-6;
/// 1.5·2^52 and 1.5·2^23: adding one to a small integer-valued float puts the integer in the low
/// mantissa bits.
const EXP_MAGIC_F64: f64 = 6_755_399_441_055_744.0;
const EXP_MAGIC_F32: f32 = 12_582_912.0;
pub const LOG2_E: f64 = std::f64::consts::LOG2_E;
pub const SQRT_2: f64 = std::f64::consts::SQRT_2;

/// Coefficients of the series in z for ln (highest power first): 1/(2j+1), down to 1/3.
pub const LN_POLY_F64: [f64; 10] = [
    1.0 / 21.0,
    1.0 / 19.0,
    1.0 / 17.0,
    1.0 / 15.0,
    1.0 / 13.0,
    1.0 / 11.0,
    1.0 / 9.0,
    1.0 / 7.0,
    1.0 / 5.0,
    1.0 / 3.0,
];
pub const LN_POLY_F32: [f32; 4] = [1.0 / 9.0, 1.0 / 7.0, 1.0 / 5.0, 1.0 / 3.0];
/// Taylor coefficients of exp(r) (highest power first): 1/13!, ..., 1/2, 1, 1.
pub const EXP_POLY_F64: [f64; 14] = [
    1.0 / 6_227_020_800.0,
    1.0 / 479_001_600.0,
    1.0 / 39_916_800.0,
    1.0 / 3_628_800.0,
    1.0 / 362_880.0,
    1.0 / 40_320.0,
    1.0 / 5_040.0,
    1.0 / 720.0,
    1.0 / 120.0,
    1.0 / 24.0,
    1.0 / 6.0,
    0.5,
    1.0,
    1.0,
];
pub const EXP_POLY_F32: [f32; 8] = [1.0 / 5_040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0];
/// The argument range of exp where the result stays a normal number.
pub const EXP_RANGE_F64: (f64, f64) = (-708.0, 709.0);
pub const EXP_RANGE_F32: (f32, f32) = (-87.0, 88.0);

/// Horner's rule, highest coefficient first, one multiply-add `fma` per coefficient.
#[inline(always)]
fn horner<T: Copy>(coef: &[T], x: T, fma: &impl Fn(T, T, T) -> T) -> T {
    let mut p = coef[0];
    for &c in &coef[1..] {
        p = fma(p, x, c);
    }
    p
}

/// f64 `ln` with multiply-add `fma` (fused for [`Real::ln`]; [`unfused`] passes a mul then add).
#[inline(always)]
pub fn ln_f64(x: f64, fma: impl Fn(f64, f64, f64) -> f64) -> f64 {
    let bits = x.to_bits();
    let e_raw = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let m_raw = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    let big = m_raw > SQRT_2;
    let m = select(big, m_raw * 0.5, m_raw);
    let e = select(big, (e_raw + 1) as f64, e_raw as f64);
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let p = horner(&LN_POLY_F64, z, &fma);
    let two_s = s + s;
    let tail = fma(two_s * z, p, e * LN2_LO);
    fma(e, LN2_HI, two_s + tail)
}

/// f64 `exp` with multiply-add `fma`.
#[inline(always)]
pub fn exp_f64(x: f64, fma: impl Fn(f64, f64, f64) -> f64) -> f64 {
    let x = Real::min(Real::max(x, EXP_RANGE_F64.0), EXP_RANGE_F64.1);
    let k = fma(x, LOG2_E, 0.5).floor();
    // k + 1.5·2^52 holds k in its low mantissa bits: 2^k without a float→int conversion
    // (a saturating `as` cast does not vectorize).
    let kbits = (k + EXP_MAGIC_F64).to_bits().wrapping_sub(EXP_MAGIC_F64.to_bits());
    let r = fma(-k, LN2_LO, fma(-k, LN2_HI, x));
    let p = horner(&EXP_POLY_F64, r, &fma);
    let scale = f64::from_bits(kbits.wrapping_add(1023) << 52);
    p * scale
}

/// f32 `ln` with multiply-add `fma`.
#[inline(always)]
pub fn ln_f32(x: f32, fma: impl Fn(f32, f32, f32) -> f32) -> f32 {
    let bits = x.to_bits();
    let e_raw = ((bits >> 23) & 0xff) as i32 - 127;
    let m_raw = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m_raw > SQRT_2 as f32;
    let m = select(big, m_raw * 0.5, m_raw);
    let e = select(big, (e_raw + 1) as f32, e_raw as f32);
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let p = horner(&LN_POLY_F32, z, &fma);
    let two_s = s + s;
    let tail = fma(two_s * z, p, e * LN2_LO_F32);
    fma(e, LN2_HI_F32, two_s + tail)
}

/// f32 `exp` with multiply-add `fma`.
#[inline(always)]
pub fn exp_f32(x: f32, fma: impl Fn(f32, f32, f32) -> f32) -> f32 {
    let x = Real::min(Real::max(x, EXP_RANGE_F32.0), EXP_RANGE_F32.1);
    let k = fma(x, LOG2_E as f32, 0.5).floor();
    let kbits = (k + EXP_MAGIC_F32).to_bits().wrapping_sub(EXP_MAGIC_F32.to_bits());
    let r = fma(-k, LN2_LO_F32, fma(-k, LN2_HI_F32, x));
    let p = horner(&EXP_POLY_F32, r, &fma);
    let scale = f32::from_bits(kbits.wrapping_add(127) << 23);
    p * scale
}

impl Real for f64 {
    const NAME: &'static str = "f64";
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn c(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn floor_u32(self) -> u32 {
        // 2^52 + n has the integer n in its mantissa bits
        (self.floor() + 4_503_599_627_370_496.0).to_bits().wrapping_sub(0x4330_0000_0000_0000) as u32
    }
    #[inline(always)]
    fn fma(self, a: Self, b: Self) -> Self {
        self.mul_add(a, b)
    }
    #[inline(always)]
    fn min(self, bound: Self) -> Self {
        if self < bound { self } else { bound }
    }
    #[inline(always)]
    fn max(self, bound: Self) -> Self {
        if self > bound { self } else { bound }
    }
    #[inline(always)]
    fn floor(self) -> Self {
        f64::floor(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        ln_f64(self, f64::mul_add)
    }
    #[inline(always)]
    fn exp(self) -> Self {
        exp_f64(self, f64::mul_add)
    }
}

impl Real for f32 {
    const NAME: &'static str = "f32";
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn c(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn floor_u32(self) -> u32 {
        // 2^23 + n has the integer n in its mantissa bits
        (self.floor() + 8_388_608.0).to_bits().wrapping_sub(0x4b00_0000)
    }
    #[inline(always)]
    fn fma(self, a: Self, b: Self) -> Self {
        self.mul_add(a, b)
    }
    #[inline(always)]
    fn min(self, bound: Self) -> Self {
        if self < bound { self } else { bound }
    }
    #[inline(always)]
    fn max(self, bound: Self) -> Self {
        if self > bound { self } else { bound }
    }
    #[inline(always)]
    fn floor(self) -> Self {
        f32::floor(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        ln_f32(self, f32::mul_add)
    }
    #[inline(always)]
    fn exp(self) -> Self {
        exp_f32(self, f32::mul_add)
    }
}

pub mod unfused {
    //! The arithmetic of an adapter whose `fma` rounds twice (a multiply, then an add): lavapipe
    //! computes WGSL's `fma` that way, which WGSL allows. [`Unfused`] runs the kernel's Rust
    //! code with it, so the twin tests can compare a shader function bit for bit on either kind
    //! of adapter.

    use super::{Real, exp_f32, exp_f64, ln_f32, ln_f64};
    use std::fmt;
    use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

    /// A float whose `fma` is `a * b + c`, two roundings.
    #[derive(Clone, Copy, Debug, Default, PartialEq, PartialOrd)]
    pub struct Unfused<T>(pub T);

    impl<T: fmt::Display> fmt::Display for Unfused<T> {
        fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
            self.0.fmt(f)
        }
    }

    macro_rules! unfused {
        ($t:ty, $name:literal, $ln:ident, $exp:ident) => {
            impl Add for Unfused<$t> {
                type Output = Self;
                fn add(self, o: Self) -> Self {
                    Unfused(self.0 + o.0)
                }
            }
            impl Sub for Unfused<$t> {
                type Output = Self;
                fn sub(self, o: Self) -> Self {
                    Unfused(self.0 - o.0)
                }
            }
            impl Mul for Unfused<$t> {
                type Output = Self;
                fn mul(self, o: Self) -> Self {
                    Unfused(self.0 * o.0)
                }
            }
            impl Div for Unfused<$t> {
                type Output = Self;
                fn div(self, o: Self) -> Self {
                    Unfused(self.0 / o.0)
                }
            }
            impl Neg for Unfused<$t> {
                type Output = Self;
                fn neg(self) -> Self {
                    Unfused(-self.0)
                }
            }
            impl AddAssign for Unfused<$t> {
                fn add_assign(&mut self, o: Self) {
                    self.0 += o.0;
                }
            }
            impl Real for Unfused<$t> {
                const NAME: &'static str = $name;
                const ZERO: Self = Unfused(0.0);
                const ONE: Self = Unfused(1.0);
                fn c(x: f64) -> Self {
                    Unfused(<$t as Real>::c(x))
                }
                fn to_f64(self) -> f64 {
                    self.0 as f64
                }
                fn floor_u32(self) -> u32 {
                    self.0.floor_u32()
                }
                fn fma(self, a: Self, b: Self) -> Self {
                    Unfused(self.0 * a.0 + b.0)
                }
                fn min(self, o: Self) -> Self {
                    Unfused(Real::min(self.0, o.0))
                }
                fn max(self, o: Self) -> Self {
                    Unfused(Real::max(self.0, o.0))
                }
                fn floor(self) -> Self {
                    Unfused(self.0.floor())
                }
                fn sqrt(self) -> Self {
                    Unfused(self.0.sqrt())
                }
                fn ln(self) -> Self {
                    Unfused($ln(self.0, |a, b, c| a * b + c))
                }
                fn exp(self) -> Self {
                    Unfused($exp(self.0, |a, b, c| a * b + c))
                }
            }
        };
    }
    unfused!(f64, "f64 (unfused)", ln_f64, exp_f64);
    unfused!(f32, "f32 (unfused)", ln_f32, exp_f32);
}
