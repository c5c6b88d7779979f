//! Wind on the vehicle as an external force: a mean plus gusts, each axis a
//! first-order Gauss–Markov process (exponentially correlated noise, the
//! one-pole form of the Dryden turbulence spectrum), discretised exactly:
//!
//! ```text
//! g[k+1] = a g[k] + σ √(1 − a²) n[k],   a = exp(−dt/τ),   n ~ N(0, 1)
//! ```
//!
//! so the gust force is stationary with standard deviation σ per axis and
//! correlation time τ, whatever the step. Seeded: the same seed gives the
//! same wind.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

/// Wind settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gusts {
    /// Mean force, N, world ENU.
    pub mean_n: [f64; 3],
    /// Standard deviation of the gust force per axis, N, world ENU.
    pub sigma_n: [f64; 3],
    /// Correlation time of the gusts, s (> 0).
    pub tau_s: f64,
    /// Seed of the gust draws.
    pub seed: u64,
}

impl Gusts {
    /// Gusts of σ `horizontal` N on x and y and `vertical` N on z, 2 s
    /// correlation, no mean.
    pub fn new(horizontal: f64, vertical: f64, seed: u64) -> Self {
        Gusts {
            mean_n: [0.0; 3],
            sigma_n: [horizontal, horizontal, vertical],
            tau_s: 2.0,
            seed,
        }
    }
}

/// The wind as it blows: the gust process's state.
#[derive(Clone, Debug)]
pub struct Wind {
    gusts: Gusts,
    /// Current gust force, N.
    gust: [f64; 3],
    rng: StdRng,
}

impl Wind {
    /// The wind at rest (gusts start from zero).
    pub fn new(gusts: Gusts) -> Self {
        Wind {
            gusts,
            gust: [0.0; 3],
            rng: StdRng::seed_from_u64(gusts.seed),
        }
    }

    /// Advances the gusts by `dt` s and returns the force, N, world ENU.
    pub fn step(&mut self, dt: f64) -> Vector3<f64> {
        let a = (-dt / self.gusts.tau_s.max(1e-9)).exp();
        let b = (1.0 - a * a).max(0.0).sqrt();
        for k in 0..3 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            self.gust[k] = a * self.gust[k] + self.gusts.sigma_n[k] * b * n;
        }
        Vector3::from(std::array::from_fn(|k| self.gusts.mean_n[k] + self.gust[k]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seeded, 2 000 000 steps of 4 ms (8000 s: N_eff = T/2τ = 2000
    /// independent samples): the sample mean within 4 σ/√N_eff of the
    /// mean, the standard deviation within 6 % of σ (its standard error is
    /// 1/√(2 N_eff) = 1.6 %), and the lag-τ autocorrelation within 0.08 of
    /// e⁻¹ (standard error about 0.02).
    #[test]
    fn gusts_have_the_stated_mean_spread_and_correlation() {
        let g = Gusts {
            mean_n: [0.3, -0.2, 0.0],
            sigma_n: [0.5, 0.5, 0.2],
            tau_s: 2.0,
            seed: 11,
        };
        let dt = 0.004;
        let mut w = Wind::new(g);
        let xs: Vec<Vector3<f64>> = (0..2_000_000).map(|_| w.step(dt)).collect();
        let lag = (g.tau_s / dt) as usize;
        let n_eff = xs.len() as f64 * dt / (2.0 * g.tau_s);
        for k in 0..3 {
            let v: Vec<f64> = xs.iter().map(|x| x[k] - g.mean_n[k]).collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
            let sd = var.sqrt();
            assert!(
                mean.abs() < 4.0 * g.sigma_n[k] / n_eff.sqrt(),
                "axis {k}: mean {mean}"
            );
            assert!((sd / g.sigma_n[k] - 1.0).abs() < 0.06, "axis {k}: sd {sd}");
            let cov = v[..v.len() - lag]
                .iter()
                .zip(&v[lag..])
                .map(|(a, b)| (a - mean) * (b - mean))
                .sum::<f64>()
                / (v.len() - lag) as f64;
            let rho = cov / var;
            assert!((rho - (-1.0f64).exp()).abs() < 0.08, "axis {k}: ρ(τ) {rho}");
        }
        // Seeded.
        let mut again = Wind::new(g);
        assert_eq!(again.step(dt), xs[0]);
    }
}
