//! The closed loop linearized at the operating point (plant + observer + unclamped controller,
//! nominal parameters) and the largest dt for which classical RK4 keeps every decaying mode
//! decaying.

use crate::model::{OperatingPoint, Params};
use nalgebra::{Complex, SMatrix};
use serde::Serialize;
use std::fmt;

/// The ten states in `model::STATE_NAMES` order.
pub type Jacobian = SMatrix<f64, 10, 10>;

/// RK4's stability function R(z) = 1 + z + z²/2 + z³/6 + z⁴/24: one step multiplies a mode
/// e^{λt} by R(dt λ).
pub fn rk4_amplification(z: Complex<f64>) -> f64 {
    let one = Complex::new(1.0, 0.0);
    (one + z * (one + z * (one / 2.0 + z * (one / 6.0 + z / 24.0)))).norm()
}

/// An eigenvalue, 1/min.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Mode {
    pub re: f64,
    pub im: f64,
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        if self.im == 0.0 { write!(f, "{:.4}", self.re) } else { write!(f, "{:.4}{:+.4}i", self.re, self.im) }
    }
}

/// The RK4 stability limit of a cohort's closed loop.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Rk4Limit {
    /// Largest dt (min) for which |R(dt λ)| <= 1 for every mode with Re λ < 0 (infinite when no
    /// mode limits it).
    pub max_dt_min: f64,
    /// The mode that sets the limit.
    pub fastest: Mode,
    /// Modes with Re λ >= 0: the linearized loop itself does not decay there (no dt helps).
    pub non_decaying_modes: usize,
}

/// The data of the linearization.
#[derive(Clone, Copy, Debug)]
pub struct Linearization {
    pub nominal: Params,
    pub op: OperatingPoint,
    pub inv_tmax: f64,
    /// Observer gains l1..l4.
    pub l: [f64; 4],
    /// Controller gains k1..k4.
    pub k: [f64; 4],
}

impl Linearization {
    /// ∂(state')/∂(state) at x = h = x*, d = 0, u = u_b + K (h − x*), y = x1.
    pub fn jacobian(&self) -> Jacobian {
        let p = &self.nominal;
        let [g, x2, _, _] = self.op.x;
        let (l, k, it) = (self.l, self.k, self.inv_tmax);
        let mut j = Jacobian::zeros();
        // plant
        j[(0, 0)] = -(p.p1 + x2);
        j[(0, 1)] = -g;
        j[(0, 5)] = it;
        j[(1, 1)] = -p.p2;
        j[(1, 2)] = p.p3;
        j[(2, 2)] = -p.p4;
        j[(2, 3)] = p.p4;
        j[(3, 3)] = -p.p5;
        j[(4, 4)] = -it;
        j[(5, 4)] = it;
        j[(5, 5)] = -it;
        // observer: e = h1 − x1; h1' also has −h2·y with y = x1
        j[(6, 0)] = -l[0] - x2;
        j[(6, 6)] = l[0] - p.p1;
        j[(6, 7)] = -g;
        j[(7, 0)] = -l[1];
        j[(7, 6)] = l[1];
        j[(7, 7)] = -p.p2;
        j[(7, 8)] = p.p3;
        j[(8, 0)] = -l[2];
        j[(8, 6)] = l[2];
        j[(8, 8)] = -p.p4;
        j[(8, 9)] = p.p4;
        j[(9, 0)] = -l[3];
        j[(9, 6)] = l[3];
        j[(9, 9)] = -p.p5;
        // u = u_b + K (h − x*) enters x4' and h4' through p6
        for (c, kc) in k.iter().enumerate() {
            j[(3, 6 + c)] += p.p6 * kc;
            j[(9, 6 + c)] += p.p6 * kc;
        }
        j
    }

    /// The eigenvalues of the Jacobian (None if the Schur iteration does not converge or gives a
    /// non-finite eigenvalue: then nothing is known of the RK4 limit). The
    /// matrix is first scaled by the operating point's state magnitudes (a similarity, so the
    /// eigenvalues are unchanged) because its entries span twelve orders of magnitude.
    pub fn modes(&self) -> Option<Vec<Mode>> {
        let [g, x2, x3, _] = self.op.x;
        let scale = [g, x2, x3, x3, g, g, g, x2, x3, x3].map(|v| if v.abs() > 0.0 { v.abs() } else { 1.0 });
        let mut j = self.jacobian();
        for r in 0..10 {
            for c in 0..10 {
                j[(r, c)] *= scale[c] / scale[r];
            }
        }
        let modes = quasi_triangular_eigenvalues(&nalgebra::linalg::Schur::try_new(j, 1e-15, 100_000)?.unpack().1);
        modes.iter().all(|m| m.re.is_finite() && m.im.is_finite()).then_some(modes)
    }

    /// The RK4 stability limit over all modes; None when the modes can't be computed.
    pub fn rk4_limit(&self) -> Option<Rk4Limit> {
        let mut out = Rk4Limit { max_dt_min: f64::INFINITY, fastest: Mode { re: 0.0, im: 0.0 }, non_decaying_modes: 0 };
        for m in self.modes()? {
            if m.re >= 0.0 {
                out.non_decaying_modes += usize::from(m.re > 0.0 || m.im != 0.0);
                continue;
            }
            let h = ray_limit(Complex::new(m.re, m.im));
            if h < out.max_dt_min {
                out.max_dt_min = h;
                out.fastest = m;
            }
        }
        Some(out)
    }

    /// A sentence naming the gain that sets the RK4 limit: the one whose removal raises the
    /// limit most.
    pub fn blame(&self) -> String {
        let base = self.rk4_limit().map_or(0.0, |r| r.max_dt_min);
        let mut best: Option<(String, f64, f64)> = None;
        for i in 0..8 {
            let mut lin = *self;
            let (name, value) = if i < 4 {
                lin.l[i] = 0.0;
                (format!("observer_gains[{i}] (l{})", i + 1), self.l[i])
            } else {
                lin.k[i - 4] = 0.0;
                (format!("controller_gains[{}] (k{})", i - 4, i - 3), self.k[i - 4])
            };
            if value == 0.0 {
                continue;
            }
            let Some(limit) = lin.rk4_limit().map(|r| r.max_dt_min) else { continue };
            if limit > base && best.as_ref().is_none_or(|b| limit > b.2) {
                best = Some((name, value, limit));
            }
        }
        match best {
            Some((name, value, limit)) => format!(
                "The gain that causes it is {name} = {value}: with it at 0 the limit would be {}.",
                if limit.is_finite() { format!("{limit:.4} min") } else { "unbounded".into() }
            ),
            None => "No single gain causes it: the plant's own modes set the limit.".into(),
        }
    }
}

/// The largest h with |R(h λ)| <= 1 on all of (0, h], for Re λ < 0.
fn ray_limit(lambda: Complex<f64>) -> f64 {
    // RK4's region lies within |z| < 3; scan for the first exit, then bisect.
    let h_end = 3.0 / lambda.norm();
    let n = 600;
    let stable = |h: f64| rk4_amplification(lambda * h) <= 1.0 + 1e-12;
    let mut lo = 0.0;
    let mut hi = h_end;
    for i in 1..=n {
        let h = h_end * i as f64 / n as f64;
        if !stable(h) {
            hi = h;
            break;
        }
        lo = h;
    }
    if lo == h_end {
        return f64::INFINITY;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if stable(mid) { lo = mid } else { hi = mid }
    }
    lo
}

/// The eigenvalues of a real Schur form: 1×1 blocks on the diagonal, and 2×2 blocks whose
/// eigenvalues may be real or a complex pair (nalgebra assumes the latter and returns NaN for a
/// real pair it did not split).
fn quasi_triangular_eigenvalues(t: &Jacobian) -> Vec<Mode> {
    let n = t.nrows();
    let mut out = Vec::with_capacity(n);
    let mut m = 0;
    while m < n {
        if m + 1 == n || t[(m + 1, m)] == 0.0 {
            out.push(Mode { re: t[(m, m)], im: 0.0 });
            m += 1;
            continue;
        }
        let (a, b, c, d) = (t[(m, m)], t[(m, m + 1)], t[(m + 1, m)], t[(m + 1, m + 1)]);
        let half_tr = 0.5 * (a + d);
        let half_diff = 0.5 * (a - d);
        let disc = half_diff * half_diff + b * c;
        if disc >= 0.0 {
            let r = disc.sqrt();
            out.push(Mode { re: half_tr + r, im: 0.0 });
            out.push(Mode { re: half_tr - r, im: 0.0 });
        } else {
            let i = (-disc).sqrt();
            out.push(Mode { re: half_tr, im: i });
            out.push(Mode { re: half_tr, im: -i });
        }
        m += 2;
    }
    out
}
