//! Exact least-squares fit of the unconstrained allocation net.
//!
//! The unbounded QP expert is an affine map of the box coordinates, so the
//! paper's linear net (6 → 32 → n, no activations) can represent it exactly.
//! Instead of approaching it by gradient descent, the affine map `y = A c + a`
//! is fitted by least squares on the labelled samples (f64, normal equations
//! of the 7-column design with a Cholesky solve) and then written into the two
//! linear layers: `W₁` has orthonormal columns (seeded), `b₁ = 0`,
//! `W₂ = A W₁ᵀ`, `b₂ = a`, so `W₂ (W₁ c + b₁) + b₂ = A c + a`.

use nalgebra::{DMatrix, DVector};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::policy::{DenseActivation, DenseLayerWeights};

use super::dataset::{ALLOC_INPUTS, AllocDataset};

/// An affine map from box coordinates to normalized thrusts.
#[derive(Clone, Debug, PartialEq)]
pub struct AffineFit {
    /// `A`, n×6.
    pub gain: DMatrix<f64>,
    /// `a`, n.
    pub offset: DVector<f64>,
}

/// Why a fit failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Fewer samples than unknowns, or a singular design.
    #[error("least-squares fit needs at least 7 well-spread samples, got {0}")]
    TooFewSamples(usize),
    /// The hidden layer cannot hold the map.
    #[error("hidden width {hidden} is below the 6 inputs")]
    HiddenTooNarrow {
        /// Requested hidden width.
        hidden: usize,
    },
}

impl AffineFit {
    /// Least-squares fit on a dataset.
    pub fn fit(data: &AllocDataset) -> Result<Self, FitError> {
        let m = data.len();
        let n = data.outputs;
        let k = ALLOC_INPUTS + 1;
        if m < k {
            return Err(FitError::TooFewSamples(m));
        }
        let mut gram = DMatrix::<f64>::zeros(k, k);
        let mut rhs = DMatrix::<f64>::zeros(k, n);
        let mut row = vec![0.0; k];
        for s in 0..m {
            row[..ALLOC_INPUTS]
                .copy_from_slice(&data.inputs_f64[s * ALLOC_INPUTS..(s + 1) * ALLOC_INPUTS]);
            row[ALLOC_INPUTS] = 1.0;
            let y = &data.targets_f64[s * n..(s + 1) * n];
            for a in 0..k {
                for b in 0..k {
                    gram[(a, b)] += row[a] * row[b];
                }
                for j in 0..n {
                    rhs[(a, j)] += row[a] * y[j];
                }
            }
        }
        let chol = gram.cholesky().ok_or(FitError::TooFewSamples(m))?;
        let coef = chol.solve(&rhs); // k×n
        let gain = DMatrix::from_fn(n, ALLOC_INPUTS, |j, i| coef[(i, j)]);
        let offset = DVector::from_fn(n, |j, _| coef[(ALLOC_INPUTS, j)]);
        Ok(AffineFit { gain, offset })
    }

    /// Evaluates the map on one input.
    pub fn apply(&self, input: &[f64], out: &mut [f64]) {
        for j in 0..self.offset.len() {
            out[j] = self.offset[j]
                + (0..ALLOC_INPUTS)
                    .map(|i| self.gain[(j, i)] * input[i])
                    .sum::<f64>();
        }
    }

    /// The two linear (identity) layers, `W₁ [hidden×6], b₁` and
    /// `W₂ [n×hidden], b₂`, row-major f32, that compute this map.
    pub fn to_two_layers(
        &self,
        hidden: usize,
        seed: u64,
    ) -> Result<[DenseLayerWeights; 2], FitError> {
        if hidden < ALLOC_INPUTS {
            return Err(FitError::HiddenTooNarrow { hidden });
        }
        let mut rng = StdRng::seed_from_u64(seed);
        let random = DMatrix::from_fn(hidden, ALLOC_INPUTS, |_, _| rng.random_range(-1.0..1.0));
        let w1 = random.qr().q(); // hidden×6, orthonormal columns
        let w2 = &self.gain * w1.transpose(); // n×hidden
        let row_major = |m: &DMatrix<f64>| -> Vec<f32> {
            (0..m.nrows())
                .flat_map(|r| (0..m.ncols()).map(move |c| m[(r, c)] as f32))
                .collect()
        };
        let linear = |w: &DMatrix<f64>, bias: Vec<f32>| DenseLayerWeights {
            inputs: w.ncols(),
            outputs: w.nrows(),
            weight: row_major(w),
            bias,
            activation: DenseActivation::Identity,
        };
        Ok([
            linear(&w1, vec![0.0; hidden]),
            linear(&w2, self.offset.iter().map(|v| *v as f32).collect()),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::alloc::{Accuracy, sample_dataset};
    use wrenchpilot::Airframe;
    use wrenchpilot::allocation::{AllocationProblem, LabelKind, WrenchBox};

    fn shipped(name: &str) -> Airframe {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/airframes");
        Airframe::load(&dir.join(format!("{name}.toml"))).unwrap()
    }

    #[test]
    fn linear_net_reproduces_the_unbounded_expert_to_float_precision() {
        for name in ["quad_x", "hex_x_tilt10", "hex_random"] {
            let problem = AllocationProblem::from_airframe(&shipped(name));
            let b = WrenchBox::of(&problem).unwrap();
            let train = sample_dataset(&problem, &b, LabelKind::Unbounded, 500, 1).unwrap();
            let fresh = sample_dataset(&problem, &b, LabelKind::Unbounded, 2000, 2).unwrap();
            let fit = AffineFit::fit(&train).unwrap();
            let n = fresh.outputs;
            // The f64 map is exact (the expert is affine in the box coordinates).
            let mut pred = vec![0.0; fresh.len() * n];
            for s in 0..fresh.len() {
                fit.apply(
                    &fresh.inputs_f64[s * 6..(s + 1) * 6],
                    &mut pred[s * n..(s + 1) * n],
                );
            }
            let exact = Accuracy::measure(&pred, &fresh.targets_f64, n);
            assert!(exact.max_abs < 1e-9, "{name}: {exact:?}");
            // Written into two f32 linear layers it stays at float precision.
            let [l1, l2] = fit.to_two_layers(32, 3).unwrap();
            let (w1, b1, w2, b2) = (l1.weight, l1.bias, l2.weight, l2.bias);
            let mut pred32 = vec![0.0; fresh.len() * n];
            for s in 0..fresh.len() {
                let c: Vec<f32> = fresh.inputs[s * 6..(s + 1) * 6].to_vec();
                let h: Vec<f32> = (0..32)
                    .map(|r| b1[r] + (0..6).map(|i| w1[r * 6 + i] * c[i]).sum::<f32>())
                    .collect();
                for j in 0..n {
                    pred32[s * n + j] =
                        (b2[j] + (0..32).map(|r| w2[j * 32 + r] * h[r]).sum::<f32>()) as f64;
                }
            }
            let single = Accuracy::measure(&pred32, &fresh.targets_f64, n);
            assert!(
                single.max_abs < 2e-6 && single.mean_abs < 5e-7,
                "{name}: {single:?}"
            );
        }
    }

    #[test]
    fn refuses_too_few_samples_and_narrow_hidden_layers() {
        let problem = AllocationProblem::from_airframe(&shipped("quad_x"));
        let b = WrenchBox::of(&problem).unwrap();
        let few = sample_dataset(&problem, &b, LabelKind::Unbounded, 5, 1).unwrap();
        assert_eq!(
            AffineFit::fit(&few).unwrap_err(),
            FitError::TooFewSamples(5)
        );
        let data = sample_dataset(&problem, &b, LabelKind::Unbounded, 50, 1).unwrap();
        let fit = AffineFit::fit(&data).unwrap();
        assert_eq!(
            fit.to_two_layers(4, 0).unwrap_err(),
            FitError::HiddenTooNarrow { hidden: 4 }
        );
    }
}
