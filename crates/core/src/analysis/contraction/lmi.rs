//! A small dense solver for linear matrix inequalities: find x with every F_i(x) = F_i0 +
//! Σ_k x_k F_ik ≻ 0 (phase I of the barrier method), or minimize cᵀx over that set (the barrier
//! method with damped Newton steps, Boyd & Vandenberghe ch. 11). The certificates' problems have
//! tens of variables and blocks of size ≤ 5; a linear program is the case of 1×1 blocks. Callers
//! check every answer independently (eigenvalues of each inequality at each vertex).

use nalgebra::{DMatrix, DVector};

/// One inequality F(x) = f0 + Σ_k x_k fk[k] ≻ 0, every matrix symmetric and of one size.
#[derive(Clone, Debug)]
pub struct Lmi {
    pub f0: DMatrix<f64>,
    pub fk: Vec<DMatrix<f64>>,
}

impl Lmi {
    /// F(x).
    pub fn eval(&self, x: &[f64]) -> DMatrix<f64> {
        let mut f = self.f0.clone();
        for (xk, fk) in x.iter().zip(&self.fk) {
            if *xk != 0.0 {
                f += fk * *xk;
            }
        }
        f
    }

    /// The smallest eigenvalue of F(x).
    pub fn min_eig(&self, x: &[f64]) -> f64 {
        nalgebra::SymmetricEigen::new(self.eval(x)).eigenvalues.min()
    }
}

/// Builds one inequality of size `size` over `n` variables from a function that gives its value
/// at a point: F is affine, so F0 = F(0) and F_k = F(e_k) − F(0).
pub fn affine(n: usize, size: usize, f: impl Fn(&[f64]) -> DMatrix<f64>) -> Lmi {
    let zero = vec![0.0; n];
    let f0 = f(&zero);
    debug_assert_eq!(f0.nrows(), size);
    let fk = (0..n)
        .map(|k| {
            let mut e = zero.clone();
            e[k] = 1.0;
            let m = f(&e) - &f0;
            (&m + m.transpose()) * 0.5
        })
        .collect();
    Lmi { f0: (&f0 + f0.transpose()) * 0.5, fk }
}

/// τ cᵀx − Σ log det F_i(x), or None outside the domain.
fn barrier(lmis: &[Lmi], c: &[f64], tau: f64, x: &[f64]) -> Option<f64> {
    let mut v = tau * c.iter().zip(x).map(|(a, b)| a * b).sum::<f64>();
    for l in lmis {
        let ch = l.eval(x).cholesky()?;
        v -= 2.0 * ch.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
    }
    v.is_finite().then_some(v)
}

/// Damped Newton on the barrier at weight τ from a strictly feasible x; `stop` ends it early.
fn centre(lmis: &[Lmi], c: &[f64], tau: f64, x: &mut Vec<f64>, stop: &dyn Fn(&[f64]) -> bool) -> bool {
    let n = x.len();
    for _ in 0..100 {
        if stop(x) {
            return true;
        }
        let mut g = DVector::from_iterator(n, c.iter().map(|ci| tau * ci));
        let mut h = DMatrix::<f64>::zeros(n, n);
        for l in lmis {
            let Some(ch) = l.eval(x).cholesky() else { return false };
            let inv = ch.inverse();
            let gk: Vec<DMatrix<f64>> = l.fk.iter().map(|fk| &inv * fk).collect();
            for a in 0..n {
                g[a] -= gk[a].trace();
                for b in a..n {
                    let t = (&gk[a] * &gk[b]).trace();
                    h[(a, b)] += t;
                    if a != b {
                        h[(b, a)] += t;
                    }
                }
            }
        }
        let scale = h.diagonal().iter().fold(0.0f64, |m, d| m.max(d.abs())).max(1e-300);
        for a in 0..n {
            h[(a, a)] += 1e-12 * scale;
        }
        let Some(step) = h.clone().cholesky().map(|ch| ch.solve(&(-&g))) else { return false };
        let decrement = -g.dot(&step);
        if decrement < 1e-10 {
            return false;
        }
        let Some(f0) = barrier(lmis, c, tau, x) else { return false };
        let mut t = 1.0;
        loop {
            let trial: Vec<f64> = x.iter().zip(step.iter()).map(|(xi, si)| xi + t * si).collect();
            if let Some(f1) = barrier(lmis, c, tau, &trial)
                && f1 <= f0 - 0.25 * t * decrement
            {
                *x = trial;
                break;
            }
            t *= 0.5;
            if t < 1e-12 {
                return false;
            }
        }
    }
    false
}

/// Minimizes cᵀx over {x: every F_i(x) ≻ 0} from a strictly feasible `x`, to a duality gap of
/// `gap` (the barrier's m/τ). `stop` ends it early (a feasibility search stops once it has one).
pub fn minimize(lmis: &[Lmi], c: &[f64], mut x: Vec<f64>, gap: f64, stop: &dyn Fn(&[f64]) -> bool) -> Vec<f64> {
    let m: usize = lmis.iter().map(|l| l.f0.nrows()).sum();
    let mut tau = 1.0;
    while (m as f64) / tau > gap {
        if centre(lmis, c, tau, &mut x, stop) {
            break;
        }
        tau *= 8.0;
    }
    x
}

/// A point where every F_i ≻ 0 with a margin of 1e-9 (relative to the blocks' scale), or None.
/// Phase I: minimize s over F_i(x) + s I ≻ 0, s > −1, from x0, stopping once s < 0.
pub fn feasible(lmis: &[Lmi], x0: &[f64]) -> Option<Vec<f64>> {
    let n = x0.len();
    let widen = |l: &Lmi| {
        let size = l.f0.nrows();
        let mut fk = l.fk.clone();
        fk.push(DMatrix::identity(size, size));
        Lmi { f0: l.f0.clone(), fk }
    };
    let mut phase1: Vec<Lmi> = lmis.iter().map(widen).collect();
    let mut floor = Lmi { f0: DMatrix::from_element(1, 1, 1.0), fk: vec![DMatrix::zeros(1, 1); n] };
    floor.fk.push(DMatrix::from_element(1, 1, 1.0));
    phase1.push(floor);
    let worst = lmis.iter().map(|l| l.min_eig(x0)).fold(f64::INFINITY, f64::min);
    if worst > 0.0 {
        return Some(x0.to_vec());
    }
    let mut x = x0.to_vec();
    x.push(-worst + 1.0);
    let mut c = vec![0.0; n];
    c.push(1.0);
    let stop = |x: &[f64]| x[n] < -1e-9;
    let x = minimize(&phase1, &c, x, 1e-10, &stop);
    let point = x[..n].to_vec();
    (lmis.iter().all(|l| l.min_eig(&point) > 0.0)).then_some(point)
}

/// Bisection steps at most: halving a bracket of any finite width reaches the tolerance well
/// before this, so the cap only ends a search whose bracket can no longer shrink.
pub const MAX_BISECTIONS: usize = 200;

/// The largest λ in [lo, hi] for which `point(λ)` exists, by bisection to `tol` (absolute) or
/// 1e-12 of the bracket's magnitude, whichever is larger, in at most [`MAX_BISECTIONS`] steps,
/// with the point; None when even `lo` has none, or the bracket is not finite (gains so large
/// that the Jacobians overflow).
pub fn bisect<T>(lo: f64, hi: f64, tol: f64, point: impl Fn(f64) -> Option<T>) -> Option<(f64, T)> {
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    let mut best = (lo, point(lo)?);
    let (mut a, mut b) = (lo, hi);
    if let Some(p) = point(hi) {
        return Some((hi, p));
    }
    for _ in 0..MAX_BISECTIONS {
        if b - a <= tol.max(1e-12 * a.abs().max(b.abs())) {
            break;
        }
        let mid = 0.5 * (a + b);
        if mid <= a || mid >= b {
            break;
        }
        match point(mid) {
            Some(p) => {
                best = (mid, p);
                a = mid;
            }
            None => b = mid,
        }
    }
    Some(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bisection_of_a_huge_bracket_ends_at_a_relative_tolerance() {
        let calls = std::cell::Cell::new(0usize);
        let threshold = 3.0e17;
        let found = bisect(-1e20, 1e20, 1e-6, |x| {
            calls.set(calls.get() + 1);
            (x <= threshold).then_some(x)
        });
        let (x, _) = found.unwrap_or((f64::NAN, 0.0));
        assert!((x - threshold).abs() <= 1e-11 * 1e20, "{x:e}");
        assert!(calls.get() <= MAX_BISECTIONS + 2);
        // a bracket that overflowed gives no answer instead of a search
        assert!(bisect(f64::NEG_INFINITY, 1.0, 1e-6, Some).is_none());
        assert!(bisect(0.0, f64::NAN, 1e-6, Some).is_none());
        // and a small one still meets the absolute tolerance
        let (x, _) = bisect(0.0, 1.0, 1e-9, |x| (x <= 0.25).then_some(())).unwrap_or((f64::NAN, ()));
        assert!((x - 0.25).abs() <= 1e-9);
    }
}
