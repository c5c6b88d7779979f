//! Allocation accuracy as in the paper's Table II: the maximum and mean
//! absolute error between a net's thrusts and the QP expert's, normalized to
//! the thrust range, over fresh samples.

use serde::{Deserialize, Serialize};

/// Error statistics of a net against the expert (normalized thrust units).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Accuracy {
    /// Largest absolute error over all samples and rotors.
    pub max_abs: f64,
    /// Mean absolute error over all samples and rotors.
    pub mean_abs: f64,
    /// Root-mean-square error.
    pub rms: f64,
    /// Samples evaluated.
    pub samples: usize,
}

impl Accuracy {
    /// Compares predictions with targets (both normalized, row-major, same
    /// length; `outputs` per sample).
    pub fn measure(predictions: &[f64], targets: &[f64], outputs: usize) -> Accuracy {
        assert_eq!(
            predictions.len(),
            targets.len(),
            "prediction and target lengths differ"
        );
        let count = predictions.len();
        if count == 0 {
            return Accuracy::default();
        }
        let (mut max_abs, mut sum_abs, mut sum_sq) = (0.0f64, 0.0, 0.0);
        for (p, t) in predictions.iter().zip(targets) {
            let e = (p - t).abs();
            max_abs = max_abs.max(if e.is_nan() { f64::INFINITY } else { e });
            sum_abs += e;
            sum_sq += e * e;
        }
        Accuracy {
            max_abs,
            mean_abs: sum_abs / count as f64,
            rms: (sum_sq / count as f64).sqrt(),
            samples: count / outputs.max(1),
        }
    }
}

/// `(max, mean)` absolute error, normalized thrust.
pub type ErrorPair = (f64, f64);

/// The paper's Table II values per airframe kind:
/// `(row name, constrained, unconstrained)`.
pub const PAPER_TABLE_II: [(&str, ErrorPair, ErrorPair); 6] = [
    ("quadrotor", (2.7e-2, 1.2e-3), (4.4e-5, 5.2e-6)),
    ("quadrotor tilted 10°", (2.5e-2, 1.3e-3), (4.0e-5, 5.0e-6)),
    ("random quadrotor", (4.3e-2, 1.8e-3), (8.4e-5, 8.1e-6)),
    ("hexarotor", (9.0e-2, 6.0e-3), (5.9e-4, 1.4e-5)),
    ("hexarotor tilted 10°", (1.5e0, 7e-3), (1.7e-3, 3.8e-4)),
    ("random hexarotor", (1.1e0, 4e-3), (8.7e-5, 7.4e-6)),
];

/// The shipped airframe standing for each row of [`PAPER_TABLE_II`].
pub const TABLE_II_AIRFRAMES: [&str; 6] = [
    "quad_x",
    "quad_x_tilt10",
    "quad_random",
    "hex_x",
    "hex_x_tilt10",
    "hex_random",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_by_hand() {
        let a = Accuracy::measure(&[0.0, 0.5, 1.0, 0.2], &[0.1, 0.5, 0.7, 0.2], 2);
        assert!((a.max_abs - 0.3).abs() < 1e-12);
        assert!((a.mean_abs - 0.1).abs() < 1e-12);
        assert!((a.rms - (0.1f64 / 4.0).sqrt()).abs() < 1e-12);
        assert_eq!(a.samples, 2);
        assert_eq!(
            Accuracy::measure(&[f64::NAN], &[0.0], 1).max_abs,
            f64::INFINITY
        );
    }
}
