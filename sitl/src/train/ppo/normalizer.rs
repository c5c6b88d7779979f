//! Running mean and variance (Chan et al.'s parallel merge of Welford
//! statistics), for observation normalization and for scaling rewards by
//! the spread of the discounted return.

use serde::{Deserialize, Serialize};

/// Per-dimension running mean and (population) variance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningStats {
    /// Samples seen (a float so huge counts do not overflow TOML integers).
    pub count: f64,
    /// Mean per dimension.
    pub mean: Vec<f64>,
    /// Variance per dimension.
    pub var: Vec<f64>,
}

/// Floor of the variance used when normalizing (a constant observation,
/// e.g. a degenerate axis, must not blow up).
pub const VAR_FLOOR: f64 = 1e-8;

/// Normalized values are clipped to ± this.
pub const CLIP: f64 = 10.0;

impl RunningStats {
    /// No samples yet: mean 0, variance 1.
    pub fn new(dims: usize) -> Self {
        RunningStats {
            count: 0.0,
            mean: vec![0.0; dims],
            var: vec![1.0; dims],
        }
    }

    /// Dimensions.
    pub fn dims(&self) -> usize {
        self.mean.len()
    }

    /// Merges a batch of rows (`rows × dims`, row-major).
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dims();
        let n = (rows.len() / d) as f64;
        if n == 0.0 {
            return;
        }
        for k in 0..d {
            let (mut s, mut s2) = (0.0f64, 0.0f64);
            for r in rows.chunks_exact(d) {
                s += r[k] as f64;
            }
            let m = s / n;
            for r in rows.chunks_exact(d) {
                let x = r[k] as f64 - m;
                s2 += x * x;
            }
            self.merge(k, n, m, s2 / n);
        }
        self.count += n;
    }

    /// Merges a batch of scalar samples (dims must be 1).
    pub fn update_scalars(&mut self, xs: &[f64]) {
        debug_assert_eq!(self.dims(), 1);
        let n = xs.len() as f64;
        if n == 0.0 {
            return;
        }
        let m = xs.iter().sum::<f64>() / n;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
        self.merge(0, n, m, v);
        self.count += n;
    }

    fn merge(&mut self, k: usize, n: f64, m: f64, v: f64) {
        let total = self.count + n;
        let delta = m - self.mean[k];
        let mean = self.mean[k] + delta * n / total;
        let m2 = self.var[k] * self.count + v * n + delta * delta * self.count * n / total;
        self.mean[k] = mean;
        self.var[k] = m2 / total;
    }

    /// `1/√(var + floor)` per dimension.
    pub fn inv_std(&self, k: usize) -> f64 {
        1.0 / (self.var[k].max(0.0) + VAR_FLOOR).sqrt()
    }

    /// Writes `clip((x − mean) / std)` of `rows` into `out`.
    pub fn normalize(&self, rows: &[f32], out: &mut [f32]) {
        let d = self.dims();
        let scale: Vec<(f64, f64)> = (0..d).map(|k| (self.mean[k], self.inv_std(k))).collect();
        for (r, o) in rows.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            for k in 0..d {
                let (m, s) = scale[k];
                o[k] = ((r[k] as f64 - m) * s).clamp(-CLIP, CLIP) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_batches_equal_the_whole() {
        let data: Vec<f32> = (0..300)
            .map(|k| ((k * 37 % 101) as f32).sin() * 3.0 + k as f32 * 0.01)
            .collect();
        let mut a = RunningStats::new(3);
        for chunk in data.chunks(3 * 17) {
            a.update(chunk);
        }
        for k in 0..3 {
            let xs: Vec<f64> = data.iter().skip(k).step_by(3).map(|&x| x as f64).collect();
            let m = xs.iter().sum::<f64>() / xs.len() as f64;
            let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64;
            assert!((a.mean[k] - m).abs() < 1e-9 && (a.var[k] - v).abs() < 1e-9);
        }
        assert_eq!(a.count, 100.0);
    }
}
