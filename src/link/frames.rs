//! NED/FRD (MAVLink, PX4) ⇄ ENU/FLU (everything else in wrenchpilot), here
//! and nowhere else (DESIGN.md §3).
//!
//! - World: ENU `(east, north, up)` ⇄ NED `(north, east, down)`:
//!   `[x, y, z] ↦ [y, x, −z]` (its own inverse).
//! - Body: FLU `(forward, left, up)` ⇄ FRD `(forward, right, down)`:
//!   `[x, y, z] ↦ [x, −y, −z]` (its own inverse).
//! - Attitude: `R_ENU←FLU = A · R_NED←FRD · B` with `A` the world map and
//!   `B` the body map, both proper rotations: `A` is π about `(1, 1, 0)/√2`
//!   (quaternion `(0, √½, √½, 0)`), `B` is π about x (`(0, 1, 0, 0)`).
//!   Quaternions are w-first, Hamilton, body → world.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// A world vector from NED to ENU (or back: the map is an involution).
pub fn ned_to_enu(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, -v.z)
}

/// A world vector from ENU to NED.
pub fn enu_to_ned(v: &Vector3<f64>) -> Vector3<f64> {
    ned_to_enu(v)
}

/// A body vector from FRD to FLU (an involution too).
pub fn frd_to_flu(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// A body vector from FLU to FRD.
pub fn flu_to_frd(v: &Vector3<f64>) -> Vector3<f64> {
    frd_to_flu(v)
}

fn world_map() -> UnitQuaternion<f64> {
    let s = std::f64::consts::FRAC_1_SQRT_2;
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, s, s, 0.0))
}

fn body_map() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

/// Attitude FRD → NED (PX4's) to FLU → ENU (ours).
pub fn attitude_ned_frd_to_enu_flu(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    world_map() * q * body_map()
}

/// Attitude FLU → ENU (ours) to FRD → NED (PX4's).
pub fn attitude_enu_flu_to_ned_frd(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    world_map().inverse() * q * body_map().inverse()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};
    use std::f64::consts::FRAC_PI_2;

    const TOL: f64 = 1e-12;

    fn same_rotation(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> bool {
        a.angle_to(b) < 1e-9
    }

    #[test]
    fn round_trips_on_random_values() {
        let mut rng = StdRng::seed_from_u64(42);
        for _ in 0..1000 {
            let v = Vector3::new(
                rng.random_range(-9.0..9.0),
                rng.random_range(-9.0..9.0),
                rng.random_range(-9.0..9.0),
            );
            assert!((enu_to_ned(&ned_to_enu(&v)) - v).norm() < TOL);
            assert!((flu_to_frd(&frd_to_flu(&v)) - v).norm() < TOL);
            let q = UnitQuaternion::from_euler_angles(
                rng.random_range(-3.1..3.1),
                rng.random_range(-1.5..1.5),
                rng.random_range(-3.1..3.1),
            );
            let back = attitude_enu_flu_to_ned_frd(&attitude_ned_frd_to_enu_flu(&q));
            assert!(same_rotation(&back, &q));
            // The attitude map agrees with the vector maps: a body vector
            // rotated into the world is the same physical vector either way.
            let b = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let world_ned = q * flu_to_frd(&b);
            let world_enu = attitude_ned_frd_to_enu_flu(&q) * b;
            assert!((ned_to_enu(&world_ned) - world_enu).norm() < 1e-12);
        }
    }

    #[test]
    fn level_and_nose_north_is_yaw_90_in_enu() {
        // PX4 identity: nose north, level. In ENU/FLU: body x along world y
        // (north), body z up: a yaw of +90°.
        let q = attitude_ned_frd_to_enu_flu(&UnitQuaternion::identity());
        let expect = UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2);
        assert!(same_rotation(&q, &expect), "{q:?}");
    }

    #[test]
    fn yawed_90_in_ned_is_nose_east_level_in_enu() {
        // NED yaw +90° (clockwise seen from above): nose east. In ENU that is
        // yaw 0: body x along world x.
        let q_ned = UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2);
        let q = attitude_ned_frd_to_enu_flu(&q_ned);
        assert!(same_rotation(&q, &UnitQuaternion::identity()), "{q:?}");
    }

    #[test]
    fn pitched_nose_down_points_the_body_x_axis_below_the_horizon() {
        // NED: nose north, pitched down 30° (negative pitch in FRD).
        let theta = 30f64.to_radians();
        let q_ned = UnitQuaternion::from_euler_angles(0.0, -theta, 0.0);
        let q = attitude_ned_frd_to_enu_flu(&q_ned);
        let nose = q * Vector3::x();
        // North and down in ENU: (0, cos θ, −sin θ).
        assert!(
            (nose - Vector3::new(0.0, theta.cos(), -theta.sin())).norm() < TOL,
            "{nose}"
        );
        // Body up (FLU z) leans forward, i.e. north.
        let up = q * Vector3::z();
        assert!(up.y > 0.0 && up.z > 0.0, "{up}");
    }

    #[test]
    fn rolled_right_in_frd_tilts_the_left_axis_up() {
        // NED: nose north, rolled right 20° (right wing down).
        let phi = 20f64.to_radians();
        let q = attitude_ned_frd_to_enu_flu(&UnitQuaternion::from_euler_angles(phi, 0.0, 0.0));
        // FLU y (left wing) points west and up.
        let left = q * Vector3::y();
        assert!(
            (left - Vector3::new(-phi.cos(), 0.0, phi.sin())).norm() < TOL,
            "{left}"
        );
    }

    #[test]
    fn hand_worked_vectors() {
        // 1 m north, 2 m east, 3 m down in NED is (2, 1, −3) in ENU.
        assert_eq!(
            ned_to_enu(&Vector3::new(1.0, 2.0, 3.0)),
            Vector3::new(2.0, 1.0, -3.0)
        );
        // A yaw rate of +1 rad/s in FRD (clockwise from above) is −1 in FLU.
        assert_eq!(
            frd_to_flu(&Vector3::new(0.0, 0.0, 1.0)),
            Vector3::new(0.0, 0.0, -1.0)
        );
    }
}
