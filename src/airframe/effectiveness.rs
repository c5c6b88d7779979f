//! Geometry → effectiveness matrix F (paper eq. 6, DESIGN.md §4): a pure
//! function of the rotors.

use nalgebra::{Matrix6xX, Vector3, Vector6};

use super::Rotor;

/// The effectiveness (allocation) matrix F, 6×n: `w = F u` with `u` the
/// per-rotor thrusts in N and `w` the body wrench (rows Fx Fy Fz τx τy τz).
pub type Effectiveness = Matrix6xX<f64>;

/// Column of F for one rotor: `[a ; t × a − α c_q a]`, the wrench produced by
/// one newton of thrust.
pub fn rotor_column(
    position: &Vector3<f64>,
    axis: &Vector3<f64>,
    alpha: f64,
    torque_coeff: f64,
) -> Vector6<f64> {
    let torque = position.cross(axis) - alpha * torque_coeff * axis;
    Vector6::new(axis.x, axis.y, axis.z, torque.x, torque.y, torque.z)
}

/// The effectiveness matrix of a set of rotors, columns in rotor order.
pub fn effectiveness(rotors: &[Rotor]) -> Effectiveness {
    Matrix6xX::from_fn(rotors.len(), |row, col| {
        let r = &rotors[col];
        rotor_column(&r.position, &r.axis, r.spin.alpha(), r.torque_coeff)[row]
    })
}
