//! The comparison of two trials metric by metric: the paired t-test across lanes (lane k is the
//! same virtual patient in both), or Welch's unpaired test when the lanes are not the same
//! patients and the study says so; Student's t distribution from the regularized incomplete beta
//! function (Numerical Recipes' continued fraction, Lentz's method).

use serde::Serialize;

/// One metric's comparison of trial `b` against trial `a` (differences are b − a).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Test {
    /// "paired t" or "Welch t (unpaired)".
    pub test: &'static str,
    /// Pairs (paired) or the smaller sample (unpaired) the test used.
    pub n: usize,
    pub mean_a: f64,
    pub mean_b: f64,
    /// Mean of b − a (paired: of the lanes' differences).
    pub difference: f64,
    /// The 95 % confidence interval of the difference.
    pub ci95: [f64; 2],
    pub t: f64,
    pub df: f64,
    /// Two-sided.
    pub p: f64,
}

fn mean_var(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = if x.len() > 1 { x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, v)
}

/// (t, p) of a difference `d` with standard error `se` on `df` degrees of freedom; a zero
/// standard error gives p = 1 for no difference and 0 for any other.
fn t_and_p(d: f64, se: f64, df: f64) -> (f64, f64) {
    if se == 0.0 {
        return if d == 0.0 { (0.0, 1.0) } else { (d.signum() * f64::INFINITY, 0.0) };
    }
    let t = d / se;
    (t, two_sided_p(t, df))
}

/// The paired t-test of b − a over pairs (a[k], b[k]); None with fewer than 2 pairs.
pub fn paired(a: &[f64], b: &[f64]) -> Option<Test> {
    let n = a.len().min(b.len());
    if n < 2 {
        return None;
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
    let (md, vd) = mean_var(&d);
    let df = (n - 1) as f64;
    let se = (vd / n as f64).sqrt();
    let (t, p) = t_and_p(md, se, df);
    let h = t_quantile(0.975, df) * se;
    Some(Test {
        test: "paired t",
        n,
        mean_a: mean_var(&a[..n]).0,
        mean_b: mean_var(&b[..n]).0,
        difference: md,
        ci95: [md - h, md + h],
        t,
        df,
        p,
    })
}

/// Welch's unpaired t-test of mean(b) − mean(a); None with fewer than 2 values on a side.
pub fn welch(a: &[f64], b: &[f64]) -> Option<Test> {
    if a.len() < 2 || b.len() < 2 {
        return None;
    }
    let ((ma, va), (mb, vb)) = (mean_var(a), mean_var(b));
    let (sa, sb) = (va / a.len() as f64, vb / b.len() as f64);
    let se = (sa + sb).sqrt();
    let df = if sa + sb > 0.0 {
        (sa + sb).powi(2) / (sa * sa / (a.len() - 1) as f64 + sb * sb / (b.len() - 1) as f64)
    } else {
        (a.len() + b.len() - 2) as f64
    };
    let d = mb - ma;
    let (t, p) = t_and_p(d, se, df);
    let h = t_quantile(0.975, df) * se;
    Some(Test {
        test: "Welch t (unpaired)",
        n: a.len().min(b.len()),
        mean_a: ma,
        mean_b: mb,
        difference: d,
        ci95: [d - h, d + h],
        t,
        df,
        p,
    })
}

/// P(|T| ≥ |t|) for Student's t on `df` degrees of freedom: I_{df/(df+t²)}(df/2, 1/2).
pub fn two_sided_p(t: f64, df: f64) -> f64 {
    if !t.is_finite() {
        return 0.0;
    }
    incomplete_beta(df / (df + t * t), 0.5 * df, 0.5).clamp(0.0, 1.0)
}

/// The q quantile of Student's t on `df` degrees of freedom (q in (0.5, 1)), by bisection on
/// [`two_sided_p`].
pub fn t_quantile(q: f64, df: f64) -> f64 {
    let target = 2.0 * (1.0 - q);
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while two_sided_p(hi, df) > target && hi < 1e12 {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if two_sided_p(mid, df) > target { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms: about 15 digits).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = G[0];
    for (k, g) in G.iter().enumerate().skip(1) {
        a += g / (x + k as f64);
    }
    let t = x + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The regularized incomplete beta function I_x(a, b).
pub fn incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        ln_front.exp() * beta_fraction(x, a, b) / a
    } else {
        1.0 - ln_front.exp() * beta_fraction(1.0 - x, b, a) / b
    }
}

/// The continued fraction of the incomplete beta function (modified Lentz).
fn beta_fraction(x: f64, a: f64, b: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=300 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = 1.0 + aa / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = 1.0 + aa / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Student's t against published table values (two-sided p and quantiles).
    #[test]
    fn t_distribution_matches_tables() {
        for (t, df, p) in [(2.228139, 10.0, 0.05), (1.812461, 10.0, 0.10), (2.0, 10.0, 0.073388), (1.959964, 1e7, 0.05)]
        {
            assert!((two_sided_p(t, df) - p).abs() < 2e-6, "t {t} df {df}: {}", two_sided_p(t, df));
        }
        // df = 1 is Cauchy: P(|T| > 1) = 1/2
        assert!((two_sided_p(1.0, 1.0) - 0.5).abs() < 1e-12);
        assert!((t_quantile(0.975, 10.0) - 2.228139).abs() < 1e-5);
        assert!((t_quantile(0.975, 99.0) - 1.984217).abs() < 1e-5);
    }

    /// The paired test on a textbook sample, and the degenerate cases.
    #[test]
    fn paired_and_welch_tests() -> Result<(), &'static str> {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [1.5, 2.9, 3.2, 4.8, 5.6];
        // differences 0.5 0.9 0.2 0.8 0.6: mean 0.6, sd 0.273861, t = 0.6 / (0.273861 / sqrt 5)
        let r = paired(&a, &b).ok_or("no test")?;
        assert!((r.difference - 0.6).abs() < 1e-12);
        assert!((r.t - 4.898979).abs() < 1e-5, "{}", r.t);
        assert!((r.p - 0.008050).abs() < 2e-5, "{}", r.p);
        assert!(r.ci95[0] < 0.6 && r.ci95[1] > 0.6);
        let same = paired(&a, &a).ok_or("no test")?;
        assert_eq!((same.t, same.p), (0.0, 1.0));
        let shifted = paired(&a, &a.map(|x| x + 1.0)).ok_or("no test")?;
        assert_eq!(shifted.p, 0.0);
        assert!(paired(&[1.0], &[2.0]).is_none());
        // Welch: equal variances and sizes give the pooled t on 2n - 2 degrees of freedom
        let w = welch(&a, &a.map(|x| x + 1.0)).ok_or("no test")?;
        assert!((w.df - 8.0).abs() < 1e-12 && (w.t - 1.0).abs() < 1e-12, "{w:?}");
        Ok(())
    }
}
