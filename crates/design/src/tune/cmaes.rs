//! CMA-ES, the (μ/μ_w, λ) covariance matrix adaptation evolution strategy of Hansen (2016, "The
//! CMA Evolution Strategy: A Tutorial", arXiv:1604.00772): its default weights, learning rates
//! and step-size control, the covariance's eigendecomposition every generation. It minimizes;
//! `ask` draws a generation, `tell` takes its fitnesses in the same order. Deterministic: its
//! normals come from ChaCha8 seeded by the caller.

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The search state.
pub struct Cmaes {
    n: usize,
    lambda: usize,
    weights: Vec<f64>,
    mu_eff: f64,
    c_sigma: f64,
    d_sigma: f64,
    c_c: f64,
    c_1: f64,
    c_mu: f64,
    chi_n: f64,
    pub mean: DVector<f64>,
    pub sigma: f64,
    cov: DMatrix<f64>,
    b: DMatrix<f64>,
    d: DVector<f64>,
    p_sigma: DVector<f64>,
    p_c: DVector<f64>,
    generation: usize,
    rng: ChaCha8Rng,
    /// The last generation's steps y = B D z (x = mean + σ y).
    ys: Vec<DVector<f64>>,
}

impl Cmaes {
    /// A search of dimension `mean.len()` from `mean` with step size `sigma` and `lambda`
    /// candidates per generation (at least 2), its normals from `seed`.
    pub fn new(mean: DVector<f64>, sigma: f64, lambda: usize, seed: u64) -> Self {
        let n = mean.len();
        let lambda = lambda.max(2);
        let mu = lambda / 2;
        let raw: Vec<f64> = (0..mu).map(|i| ((lambda as f64 + 1.0) / 2.0).ln() - ((i + 1) as f64).ln()).collect();
        let sum: f64 = raw.iter().sum();
        let weights: Vec<f64> = raw.iter().map(|w| w / sum).collect();
        let mu_eff = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
        let nf = n as f64;
        let c_sigma = (mu_eff + 2.0) / (nf + mu_eff + 5.0);
        let d_sigma = 1.0 + 2.0 * (((mu_eff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + c_sigma;
        let c_c = (4.0 + mu_eff / nf) / (nf + 4.0 + 2.0 * mu_eff / nf);
        let c_1 = 2.0 / ((nf + 1.3).powi(2) + mu_eff);
        let c_mu = (1.0 - c_1).min(2.0 * (mu_eff - 2.0 + 1.0 / mu_eff) / ((nf + 2.0).powi(2) + mu_eff));
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        Cmaes {
            n,
            lambda,
            weights,
            mu_eff,
            c_sigma,
            d_sigma,
            c_c,
            c_1,
            c_mu,
            chi_n,
            mean,
            sigma,
            cov: DMatrix::identity(n, n),
            b: DMatrix::identity(n, n),
            d: DVector::from_element(n, 1.0),
            p_sigma: DVector::zeros(n),
            p_c: DVector::zeros(n),
            generation: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            ys: Vec::new(),
        }
    }

    pub fn lambda(&self) -> usize {
        self.lambda
    }

    /// A standard normal deviate (Box–Muller on two 53-bit uniforms).
    fn normal(&mut self) -> f64 {
        let u = |r: &mut ChaCha8Rng| ((r.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64);
        let (u1, u2) = (u(&mut self.rng), u(&mut self.rng));
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// The next generation's λ candidates.
    pub fn ask(&mut self) -> Vec<DVector<f64>> {
        self.ys = (0..self.lambda)
            .map(|_| {
                let z = DVector::from_fn(self.n, |_, _| self.normal());
                &self.b * z.component_mul(&self.d)
            })
            .collect();
        self.ys.iter().map(|y| &self.mean + y * self.sigma).collect()
    }

    /// The fitnesses (lower is better) of the candidates of the last `ask`, in its order.
    pub fn tell(&mut self, fitness: &[f64]) {
        let mut order: Vec<usize> = (0..self.ys.len().min(fitness.len())).collect();
        order.sort_by(|&a, &b| fitness[a].total_cmp(&fitness[b]));
        let mut y_w = DVector::zeros(self.n);
        for (w, &k) in self.weights.iter().zip(&order) {
            y_w += &self.ys[k] * *w;
        }
        self.mean += &y_w * self.sigma;
        // C^(-1/2) y_w = B D^-1 Bᵀ y_w
        let inv_sqrt = &self.b * DMatrix::from_diagonal(&self.d.map(|v| 1.0 / v)) * self.b.transpose();
        let cs = (self.c_sigma * (2.0 - self.c_sigma) * self.mu_eff).sqrt();
        self.p_sigma = &self.p_sigma * (1.0 - self.c_sigma) + inv_sqrt * &y_w * cs;
        self.generation += 1;
        let norm = self.p_sigma.norm();
        let decay = 1.0 - (1.0 - self.c_sigma).powi(2 * self.generation as i32);
        let h_sigma = norm / decay.sqrt() < (1.4 + 2.0 / (self.n as f64 + 1.0)) * self.chi_n;
        let h = if h_sigma { 1.0 } else { 0.0 };
        let cc = (self.c_c * (2.0 - self.c_c) * self.mu_eff).sqrt();
        self.p_c = &self.p_c * (1.0 - self.c_c) + &y_w * (h * cc);
        let mut rank_mu = DMatrix::zeros(self.n, self.n);
        for (w, &k) in self.weights.iter().zip(&order) {
            rank_mu += &self.ys[k] * self.ys[k].transpose() * *w;
        }
        let keep = 1.0 - self.c_1 - self.c_mu + (1.0 - h) * self.c_1 * self.c_c * (2.0 - self.c_c);
        self.cov = &self.cov * keep + &self.p_c * self.p_c.transpose() * self.c_1 + rank_mu * self.c_mu;
        self.sigma *= ((self.c_sigma / self.d_sigma) * (norm / self.chi_n - 1.0)).exp();
        // the eigendecomposition, C kept symmetric
        let sym = (&self.cov + self.cov.transpose()) * 0.5;
        let eig = SymmetricEigen::new(sym.clone());
        self.cov = sym;
        self.b = eig.eigenvectors;
        self.d = eig.eigenvalues.map(|v| v.max(1e-300).sqrt());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn minimize(f: impl Fn(&DVector<f64>) -> f64, x0: DVector<f64>, sigma: f64, gens: usize) -> f64 {
        let mut es = Cmaes::new(x0, sigma, 16, 7);
        let mut best = f64::INFINITY;
        for _ in 0..gens {
            let xs = es.ask();
            let fs: Vec<f64> = xs.iter().map(&f).collect();
            best = fs.iter().copied().fold(best, f64::min);
            es.tell(&fs);
        }
        best
    }

    /// The sphere's minimum 0 at the origin, to 1e-12, from far away.
    #[test]
    fn it_finds_the_minimum_of_the_sphere() {
        let best = minimize(|x| x.norm_squared(), DVector::from_element(4, 3.0), 1.0, 300);
        assert!(best < 1e-12, "{best}");
    }

    /// Rosenbrock's valley (minimum 0 at (1, 1, 1, 1)), which needs the covariance to adapt.
    #[test]
    fn it_finds_the_minimum_of_rosenbrocks_function() {
        let f = |x: &DVector<f64>| {
            (0..x.len() - 1).map(|i| 100.0 * (x[i + 1] - x[i] * x[i]).powi(2) + (1.0 - x[i]).powi(2)).sum()
        };
        let best = minimize(f, DVector::zeros(4), 0.5, 600);
        assert!(best < 1e-10, "{best}");
    }

    /// An ill-conditioned ellipsoid (axes 1 to 10^3): solved only by learning the covariance.
    #[test]
    fn it_learns_an_ill_conditioned_ellipsoid() {
        let f = |x: &DVector<f64>| (0..4).map(|i| 10f64.powi(2 * i as i32) * x[i] * x[i]).sum::<f64>();
        let best = minimize(f, DVector::from_element(4, 1.0), 0.5, 400);
        assert!(best < 1e-10, "{best}");
    }

    /// The same seed, the same search.
    #[test]
    fn it_is_deterministic() {
        let run = || {
            let mut es = Cmaes::new(DVector::from_element(3, 1.0), 0.3, 8, 42);
            let xs = es.ask();
            let fs: Vec<f64> = xs.iter().map(|x| x.norm_squared()).collect();
            es.tell(&fs);
            es.ask()
        };
        assert_eq!(run(), run());
    }
}
