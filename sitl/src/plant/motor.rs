//! First-order motor model `u̇ = (c − u) / τ` with the command `c` clamped to
//! `[thrust_min, thrust_max]`, discretised exactly: over a step the command is
//! held, so `u(s) = c + (u₀ − c) e^(−s/τ)` for `0 ≤ s ≤ h`. The RK4 stages see
//! the exact thrust at `s = 0`, `h/2` and `h`.

use super::lanes::Real;

/// Per-rotor decay factors of the lag over half a step and a whole step.
#[derive(Clone, Debug, PartialEq)]
pub struct MotorLag {
    /// `e^(−h/(2τ_i))` per rotor (dimensionless).
    pub decay_half: Vec<f64>,
    /// `e^(−h/τ_i)` per rotor (dimensionless).
    pub decay_full: Vec<f64>,
    /// True when there is no lag: the thrust equals the clamped command over
    /// the whole step, from its start.
    pub instantaneous: bool,
    /// `(decay_half, decay_full)` when every rotor has the same time
    /// constant: the kernel then mixes two wrenches instead of summing three.
    pub uniform: Option<(f64, f64)>,
}

impl MotorLag {
    /// Lag of motors with time constants `tau` (s) over steps of `dt` (s).
    /// A time constant of 0 gives instantaneous thrust.
    pub fn new(tau: &[f64], dt: f64) -> Self {
        let decay = |h: f64, t: f64| if t > 0.0 { (-h / t).exp() } else { 0.0 };
        let decay_half: Vec<f64> = tau.iter().map(|&t| decay(0.5 * dt, t)).collect();
        let decay_full: Vec<f64> = tau.iter().map(|&t| decay(dt, t)).collect();
        let uniform = match (decay_half.first(), decay_full.first()) {
            (Some(&h), Some(&f))
                if decay_half.iter().all(|&x| x == h) && decay_full.iter().all(|&x| x == f) =>
            {
                Some((h, f))
            }
            _ => None,
        };
        MotorLag {
            decay_half,
            decay_full,
            instantaneous: false,
            uniform,
        }
    }

    /// No lag: the thrust equals the clamped command at once.
    pub fn instantaneous(rotors: usize) -> Self {
        MotorLag {
            decay_half: vec![0.0; rotors],
            decay_full: vec![0.0; rotors],
            instantaneous: true,
            uniform: Some((0.0, 0.0)),
        }
    }
}

/// Thrust (N) after time `s` from `start` (N) under held command `cmd` (N),
/// given `decay = e^(−s/τ)`.
#[inline(always)]
pub fn lagged_thrust<T: Real>(cmd: T, start: T, decay: f64) -> T {
    cmd + (start - cmd) * T::splat(decay)
}

#[cfg(test)]
mod tests {
    use crate::plant::test_support::shipped;
    use crate::plant::{Fidelity, Plant, PlantConfig, VehicleState};

    /// A step command from 0 to c: after k steps of dt = τ/47 the thrust is
    /// c (1 − e^(−k dt/τ)) to 1e-12 N; after τ it is (1 − e⁻¹) c.
    #[test]
    fn step_response_reaches_one_minus_inverse_e_after_tau() {
        let af = shipped("quad_x");
        let tau = af.rotors[0].time_constant;
        let dt = tau / 47.0;
        let mut plant = Plant::new(&af, PlantConfig::new(Fidelity::High, dt)).unwrap();
        let c = 1.2;
        for k in 1..=47 {
            plant.step(&[c; 4]).unwrap();
            let expect = c * (1.0 - (-(k as f64) * dt / tau).exp());
            for &u in plant.rotor_thrusts() {
                assert!((u - expect).abs() < 1e-12, "step {k}: {u} vs {expect}");
            }
        }
        let one_tau = c * (1.0 - (-1.0f64).exp());
        assert!((plant.rotor_thrusts()[0] - one_tau).abs() < 1e-12);
    }

    /// Commands beyond the bounds act as the bounds: above thrust_max the
    /// thrust approaches thrust_max from below and never exceeds it; below
    /// thrust_min it stays at thrust_min.
    #[test]
    fn command_is_clamped_to_the_bounds() {
        let af = shipped("quad_x");
        let (lo, hi) = (af.rotors[0].thrust_min, af.rotors[0].thrust_max);
        let mut plant = Plant::new(&af, PlantConfig::new(Fidelity::High, 0.01)).unwrap();
        plant
            .reset_with_thrusts(VehicleState::default(), &[lo, hi, lo, hi])
            .unwrap();
        for _ in 0..300 {
            plant.step(&[5.0 * hi, lo - 1.0, 1e9, -1e9]).unwrap();
            let u = plant.rotor_thrusts();
            assert!(u.iter().all(|&x| (lo..=hi).contains(&x)), "{u:?}");
        }
        let u = plant.rotor_thrusts();
        // 3 s = 64 τ: e^(−64) ≈ 1.6e-28 of the step remains.
        assert!(
            (u[0] - hi).abs() < 1e-12 && (u[2] - hi).abs() < 1e-12,
            "{u:?}"
        );
        assert!(
            (u[1] - lo).abs() < 1e-12 && (u[3] - lo).abs() < 1e-12,
            "{u:?}"
        );
    }
}

#[cfg(test)]
mod per_rotor_tests {
    use crate::plant::test_support::{quad_general_inertia, quad_mixed_lag};
    use crate::plant::{Fidelity, Plant, PlantConfig, RigidBodyState, StepModel, VehicleState};
    use nalgebra::{UnitQuaternion, Vector3};

    /// Rotors with different time constants each follow their own
    /// c (1 − e^(−t/τ_i)), to 1e-12 N after 5 steps.
    #[test]
    fn each_rotor_follows_its_own_time_constant() {
        let af = quad_mixed_lag();
        let mut plant = Plant::new(&af, PlantConfig::new(Fidelity::High, 0.01)).unwrap();
        assert!(plant.model().lag.uniform.is_none());
        for _ in 0..5 {
            plant.step(&[1.0; 4]).unwrap();
        }
        for (r, &u) in af.rotors.iter().zip(plant.rotor_thrusts()) {
            let expect = 1.0 - (-0.05 / r.time_constant).exp();
            assert!(
                (u - expect).abs() < 1e-12,
                "τ {}: {u} vs {expect}",
                r.time_constant
            );
        }
    }

    /// The uniform-lag shortcut (mixing the command and start wrenches)
    /// equals the per-rotor sum: 200 steps of a tumbling body with uneven
    /// thrusts, states equal to 1e-12.
    #[test]
    fn uniform_lag_shortcut_equals_per_rotor_sum() {
        let af = quad_general_inertia();
        let fast = StepModel::new(&af, Fidelity::High, 0.01).unwrap();
        assert!(fast.lag.uniform.is_some());
        let mut slow = fast.clone();
        slow.lag.uniform = None;
        let start = VehicleState {
            position: Vector3::new(0.1, 0.2, 0.3),
            velocity: Vector3::new(-0.4, 0.5, 0.1),
            attitude: UnitQuaternion::from_euler_angles(0.5, -0.3, 0.2),
            body_rates: Vector3::new(1.0, -2.0, 0.7),
        };
        let (mut a, mut b): (RigidBodyState<f64>, RigidBodyState<f64>) =
            (start.to_rigid_body(), start.to_rigid_body());
        let (mut ua, mut ub) = ([0.2, 0.4, 0.6, 0.8], [0.2, 0.4, 0.6, 0.8]);
        for k in 0..200 {
            let cmd = [0.3 + 0.001 * k as f64, 1.2, 0.8, 2.5];
            fast.step(&mut a, &mut ua, |i| cmd[i]);
            slow.step(&mut b, &mut ub, |i| cmd[i]);
        }
        let (sa, sb) = (
            VehicleState::from_rigid_body(&a),
            VehicleState::from_rigid_body(&b),
        );
        assert!((sa.position - sb.position).norm() < 1e-12);
        assert!((sa.velocity - sb.velocity).norm() < 1e-12);
        assert!((sa.body_rates - sb.body_rates).norm() < 1e-12);
        assert!(sa.attitude.angle_to(&sb.attitude) < 1e-12);
        for (x, y) in ua.iter().zip(&ub) {
            assert!((x - y).abs() < 1e-12);
        }
    }
}
