//! The controller's observation `o = [p_e, v, R6D, ω] ∈ R¹⁵` (paper
//! §III-B-2, DESIGN.md §7), built the same way by the training environment,
//! the evaluation and the daemon.
//!
//! Layout ([`OBSERVATION_LAYOUT`], recorded in every bundle):
//!
//! | index | name | meaning |
//! |---|---|---|
//! | 0–2 | `pe_x pe_y pe_z` | position error `p − p_ref`, m, world ENU |
//! | 3–5 | `v_x v_y v_z` | velocity, m/s, world ENU (with a trajectory: `v − v_ref`) |
//! | 6–8 | `r11 r21 r31` | first column of R (body x axis in the world) |
//! | 9–11 | `r12 r22 r32` | second column of R (body y axis in the world) |
//! | 12–14 | `w_x w_y w_z` | body rates, rad/s, body FLU |
//!
//! `R` is the body → world rotation of the attitude quaternion (w first,
//! Hamilton). The 6-D representation is that of Zhou et al. (continuous,
//! no double cover).

use nalgebra::{UnitQuaternion, Vector3};

/// Observation width.
pub const OBSERVATION_WIDTH: usize = 15;

/// Names of the observation entries, in order.
pub const OBSERVATION_LAYOUT: [&str; OBSERVATION_WIDTH] = [
    "pe_x", "pe_y", "pe_z", "v_x", "v_y", "v_z", "r11", "r21", "r31", "r12", "r22", "r32", "w_x",
    "w_y", "w_z",
];

/// Name of the controller net's input in ONNX files.
pub const CONTROLLER_INPUT: &str = "observation";

/// Name of the controller net's output in ONNX files (the normalized box
/// command in [−1, 1]⁶).
pub const CONTROLLER_OUTPUT: &str = "box_command";

/// Writes the observation of a vehicle at `position` (m, ENU) with
/// `velocity` (m/s, ENU), `attitude` (body → world) and `body_rates`
/// (rad/s, FLU), relative to the reference `position_ref` and
/// `velocity_ref` (zero for set-point hover).
pub fn observe(
    position: &Vector3<f64>,
    velocity: &Vector3<f64>,
    attitude: &UnitQuaternion<f64>,
    body_rates: &Vector3<f64>,
    position_ref: &Vector3<f64>,
    velocity_ref: &Vector3<f64>,
) -> [f32; OBSERVATION_WIDTH] {
    let q = attitude.quaternion();
    observe_wxyz(
        &(position - position_ref).into(),
        &(velocity - velocity_ref).into(),
        &[q.w, q.i, q.j, q.k],
        &(*body_rates).into(),
    )
}

/// [`observe`] on plain arrays: position error (m), velocity (error), m/s,
/// quaternion `[w, x, y, z]` (need not be exactly unit: it is normalized
/// here), body rates (rad/s).
pub fn observe_wxyz(
    position_error: &[f64; 3],
    velocity: &[f64; 3],
    q: &[f64; 4],
    body_rates: &[f64; 3],
) -> [f32; OBSERVATION_WIDTH] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let [w, x, y, z] = q.map(|c| c / n);
    // First two columns of the rotation matrix of (w, x, y, z).
    let c1 = [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y + w * z),
        2.0 * (x * z - w * y),
    ];
    let c2 = [
        2.0 * (x * y - w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z + w * x),
    ];
    let mut o = [0.0f32; OBSERVATION_WIDTH];
    let values = position_error
        .iter()
        .chain(velocity)
        .chain(&c1)
        .chain(&c2)
        .chain(body_rates);
    for (slot, v) in o.iter_mut().zip(values) {
        *slot = *v as f32;
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_columns_match_nalgebra() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.7, 2.1);
        let o = observe(
            &Vector3::new(1.0, 2.0, 3.0),
            &Vector3::new(-1.0, 0.5, 0.0),
            &q,
            &Vector3::new(0.1, 0.2, 0.3),
            &Vector3::new(0.5, 0.5, 0.5),
            &Vector3::zeros(),
        );
        let r = q.to_rotation_matrix();
        let m = r.matrix();
        let expect = [
            0.5,
            1.5,
            2.5,
            -1.0,
            0.5,
            0.0,
            m[(0, 0)],
            m[(1, 0)],
            m[(2, 0)],
            m[(0, 1)],
            m[(1, 1)],
            m[(2, 1)],
            0.1,
            0.2,
            0.3,
        ];
        for (k, (a, b)) in o.iter().zip(expect).enumerate() {
            assert!(
                (*a as f64 - b).abs() < 1e-6,
                "{} = {a}, expected {b}",
                OBSERVATION_LAYOUT[k]
            );
        }
    }

    #[test]
    fn yaw_90_degrees_by_hand() {
        // Yawed +90° about z (ENU): body x points to world y (north), body
        // y to world −x.
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let o = observe(
            &Vector3::zeros(),
            &Vector3::zeros(),
            &q,
            &Vector3::zeros(),
            &Vector3::zeros(),
            &Vector3::zeros(),
        );
        let expect = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0];
        for (a, b) in o[6..12].iter().zip(expect) {
            assert!((*a - b).abs() < 1e-7, "{:?}", &o[6..12]);
        }
    }
}
