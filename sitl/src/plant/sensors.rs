//! Sensor noise on what the vehicle reports (the estimator's output the
//! controller sees): additive white Gaussian noise on position, velocity and
//! body rates, and a small random body-frame rotation on the attitude.
//!
//! The noise never touches the true state the dynamics integrate.

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;

use super::state::VehicleState;

/// Standard deviations of the measurement noise, per axis.
///
/// The paper (§IV-C) adds sensor noise but does not give its level. The
/// defaults are our engineering choice for an EKF output fused with a
/// motion-capture or good GNSS/vision source at 100 Hz: centimetre-level
/// position, a few cm/s velocity, a fraction of a degree attitude and a
/// gyro-like rate noise. They are not taken from a published source.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorNoise {
    /// Position noise σ per axis, m (default 0.01).
    pub position: f64,
    /// Velocity noise σ per axis, m/s (default 0.02).
    pub velocity: f64,
    /// Attitude noise σ per axis of the rotation vector of the error
    /// rotation, rad (default 0.005 ≈ 0.29°).
    pub attitude: f64,
    /// Body-rate noise σ per axis, rad/s (default 0.01).
    pub body_rates: f64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        SensorNoise {
            position: 0.01,
            velocity: 0.02,
            attitude: 0.005,
            body_rates: 0.01,
        }
    }
}

impl SensorNoise {
    /// No noise at all.
    pub const OFF: SensorNoise = SensorNoise {
        position: 0.0,
        velocity: 0.0,
        attitude: 0.0,
        body_rates: 0.0,
    };

    /// Every σ times `factor` (0: [`SensorNoise::OFF`]).
    pub fn scaled(&self, factor: f64) -> SensorNoise {
        SensorNoise {
            position: self.position * factor,
            velocity: self.velocity * factor,
            attitude: self.attitude * factor,
            body_rates: self.body_rates * factor,
        }
    }

    /// True when every σ is finite and ≥ 0.
    pub fn is_valid(&self) -> bool {
        [self.position, self.velocity, self.attitude, self.body_rates]
            .iter()
            .all(|s| s.is_finite() && *s >= 0.0)
    }

    /// The measured state: `state` with one draw of noise from `rng`.
    /// Attitude: `q ⊗ exp(δ)` with `δ ~ N(0, σ² I)` in the body frame.
    pub fn apply<R: Rng + ?Sized>(&self, state: &VehicleState, rng: &mut R) -> VehicleState {
        let mut gauss3 = |sigma: f64| {
            let x: f64 = rng.sample(StandardNormal);
            let y: f64 = rng.sample(StandardNormal);
            let z: f64 = rng.sample(StandardNormal);
            Vector3::new(x, y, z) * sigma
        };
        let dp = gauss3(self.position);
        let dv = gauss3(self.velocity);
        let da = gauss3(self.attitude);
        let dw = gauss3(self.body_rates);
        VehicleState {
            position: state.position + dp,
            velocity: state.velocity + dv,
            attitude: state.attitude * UnitQuaternion::from_scaled_axis(da),
            body_rates: state.body_rates + dw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn sample_std(values: &[f64]) -> f64 {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    }

    /// Over 1e5 draws the sample σ of every component (attitude: of the
    /// rotation vector of q⁻¹ q_meas) is within 5 % of the configured σ.
    #[test]
    fn sample_std_matches_sigma() {
        let noise = SensorNoise {
            position: 0.03,
            velocity: 0.1,
            attitude: 0.02,
            body_rates: 0.05,
        };
        let truth = VehicleState {
            position: Vector3::new(1.0, -2.0, 3.0),
            velocity: Vector3::new(0.5, 0.0, -0.2),
            attitude: UnitQuaternion::from_euler_angles(0.2, -0.4, 1.0),
            body_rates: Vector3::new(0.1, 0.2, -0.3),
        };
        let mut rng = StdRng::seed_from_u64(11);
        let n = 100_000;
        let mut cols: Vec<Vec<f64>> = (0..12).map(|_| Vec::with_capacity(n)).collect();
        for _ in 0..n {
            let m = noise.apply(&truth, &mut rng);
            let dp = m.position - truth.position;
            let dv = m.velocity - truth.velocity;
            let da = (truth.attitude.inverse() * m.attitude).scaled_axis();
            let dw = m.body_rates - truth.body_rates;
            for k in 0..3 {
                cols[k].push(dp[k]);
                cols[3 + k].push(dv[k]);
                cols[6 + k].push(da[k]);
                cols[9 + k].push(dw[k]);
            }
        }
        let sigmas = [
            noise.position,
            noise.velocity,
            noise.attitude,
            noise.body_rates,
        ];
        for (c, col) in cols.iter().enumerate() {
            let s = sample_std(col);
            let sigma = sigmas[c / 3];
            assert!(
                (s / sigma - 1.0).abs() < 0.05,
                "component {c}: std {s} vs σ {sigma}"
            );
        }
    }

    #[test]
    fn same_seed_same_noise_and_off_is_exact() {
        let truth = VehicleState::default();
        let noise = SensorNoise::default();
        let a = noise.apply(&truth, &mut StdRng::seed_from_u64(3));
        let b = noise.apply(&truth, &mut StdRng::seed_from_u64(3));
        let c = noise.apply(&truth, &mut StdRng::seed_from_u64(4));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_eq!(
            SensorNoise::OFF.apply(&truth, &mut StdRng::seed_from_u64(3)),
            truth
        );
    }
}
