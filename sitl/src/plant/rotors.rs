//! Per-rotor forces and torques → body wrench.
//!
//! Written from the physics of one rotor, independently of the airframe
//! crate's effectiveness matrix, so that tests can check the two agree: a
//! rotor with unit thrust axis `a`, position `t`, spin sign α and reaction
//! coefficient `c_q` producing thrust `u` (N) applies the body force `a u`
//! and the body torque `t × (a u) − α c_q u a`.

use wrenchpilot::{Rotor, Wrench};

use super::PlantError;
use super::lanes::Real;

/// Force (N) and torque (N·m) about the centre of mass, body FLU, of one
/// rotor producing `thrust` N.
pub fn rotor_wrench(rotor: &Rotor, thrust: f64) -> Wrench {
    let force = rotor.axis * thrust;
    let lever = rotor.position.cross(&force);
    let reaction = rotor.axis * (-rotor.spin.alpha() * rotor.torque_coeff * thrust);
    Wrench::from_parts(force, lever + reaction)
}

/// Total body wrench of all rotors at thrusts `thrust` (N, rotor order).
pub fn body_wrench(rotors: &[Rotor], thrust: &[f64]) -> Result<Wrench, PlantError> {
    if thrust.len() != rotors.len() {
        return Err(PlantError::ThrustLength {
            expected: rotors.len(),
            found: thrust.len(),
        });
    }
    Ok(rotors
        .iter()
        .zip(thrust)
        .fold(Wrench::zeros(), |acc, (r, &u)| {
            Wrench(acc.0 + rotor_wrench(r, u).0)
        }))
}

/// The wrench of one newton of thrust of each rotor, `[Fx, Fy, Fz, τx, τy,
/// τz]` per rotor: what the kernel multiplies by the thrusts.
pub fn unit_columns(rotors: &[Rotor]) -> Vec<[f64; 6]> {
    rotors
        .iter()
        .map(|r| rotor_wrench(r, 1.0).to_array())
        .collect()
}

/// `w += column · u` for one rotor (kernel form of the sum above).
#[inline(always)]
pub fn accumulate<T: Real>(w: &mut [T; 6], column: &[f64; 6], u: T) {
    for k in 0..6 {
        w[k] = w[k] + T::splat(column[k]) * u;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::test_support::{airframe_files, load};
    use nalgebra::DVector;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// On every shipped airframe, for random thrusts in [thrust_min,
    /// thrust_max]: the per-rotor sum and the kernel's column form both equal
    /// F·u from `Airframe::effectiveness()`, to 1e-12 per component.
    #[test]
    fn rotor_sum_equals_effectiveness_times_thrust_on_every_airframe() {
        let files = airframe_files();
        assert!(
            files.len() >= 6,
            "expected the shipped airframes, found {files:?}"
        );
        let mut rng = StdRng::seed_from_u64(7);
        for file in files {
            let af = load(&file);
            let f = af.effectiveness();
            let cols = unit_columns(&af.rotors);
            for _ in 0..50 {
                let u: Vec<f64> = af
                    .rotors
                    .iter()
                    .map(|r| rng.random_range(r.thrust_min..r.thrust_max))
                    .collect();
                let expect = &f * DVector::from_column_slice(&u);
                let got = body_wrench(&af.rotors, &u).unwrap();
                let mut kernel = [0.0; 6];
                for (c, &ui) in cols.iter().zip(&u) {
                    accumulate(&mut kernel, c, ui);
                }
                for k in 0..6 {
                    assert!(
                        (got.0[k] - expect[k]).abs() < 1e-12,
                        "{}: row {k}: {} vs {}",
                        af.name,
                        got.0[k],
                        expect[k]
                    );
                    assert!(
                        (kernel[k] - expect[k]).abs() < 1e-12,
                        "{}: kernel row {k}",
                        af.name
                    );
                }
            }
        }
    }

    #[test]
    fn body_wrench_refuses_wrong_length() {
        let af = load(&airframe_files()[0]);
        let err = body_wrench(&af.rotors, &[1.0]).unwrap_err();
        assert_eq!(
            err,
            PlantError::ThrustLength {
                expected: af.rotor_count(),
                found: 1
            }
        );
    }
}
