//! The body wrench `w = [Fx, Fy, Fz, τx, τy, τz]` and its named axes.
//!
//! Force in N, torque in N·m, both in the body frame FLU (DESIGN.md §3). Code
//! indexes a wrench through [`Axis`], never through bare numbers.

use std::fmt;
use std::ops::{Index, IndexMut};

use nalgebra::{Vector3, Vector6};

/// One axis of the wrench space.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Axis {
    /// Force along body x (forward), N.
    Fx,
    /// Force along body y (left), N.
    Fy,
    /// Force along body z (up), N.
    Fz,
    /// Torque about body x (roll), N·m.
    Tx,
    /// Torque about body y (pitch), N·m.
    Ty,
    /// Torque about body z (yaw), N·m.
    Tz,
}

impl Axis {
    /// All six axes in storage order.
    pub const ALL: [Axis; 6] = [Axis::Fx, Axis::Fy, Axis::Fz, Axis::Tx, Axis::Ty, Axis::Tz];
    /// The three force axes.
    pub const FORCE: [Axis; 3] = [Axis::Fx, Axis::Fy, Axis::Fz];
    /// The three torque axes.
    pub const TORQUE: [Axis; 3] = [Axis::Tx, Axis::Ty, Axis::Tz];

    /// Row of this axis in a 6-vector or in the effectiveness matrix.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Short name used in tables and JSON (`Fx` … `Tz`).
    pub const fn name(self) -> &'static str {
        match self {
            Axis::Fx => "Fx",
            Axis::Fy => "Fy",
            Axis::Fz => "Fz",
            Axis::Tx => "Tx",
            Axis::Ty => "Ty",
            Axis::Tz => "Tz",
        }
    }

    /// Unit of a value on this axis.
    pub const fn unit(self) -> &'static str {
        match self {
            Axis::Fx | Axis::Fy | Axis::Fz => "N",
            Axis::Tx | Axis::Ty | Axis::Tz => "N·m",
        }
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A body-frame wrench: force (N) and torque (N·m), FLU.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wrench(pub Vector6<f64>);

impl Wrench {
    /// The zero wrench.
    pub fn zeros() -> Self {
        Wrench(Vector6::zeros())
    }

    /// Builds a wrench from its force (N) and torque (N·m) parts.
    pub fn from_parts(force: Vector3<f64>, torque: Vector3<f64>) -> Self {
        Wrench(Vector6::new(
            force.x, force.y, force.z, torque.x, torque.y, torque.z,
        ))
    }

    /// Builds a wrench from `[Fx, Fy, Fz, τx, τy, τz]`.
    pub fn from_array(values: [f64; 6]) -> Self {
        Wrench(Vector6::from(values))
    }

    /// The force part, N.
    pub fn force(&self) -> Vector3<f64> {
        self.0.fixed_rows::<3>(0).into_owned()
    }

    /// The torque part, N·m.
    pub fn torque(&self) -> Vector3<f64> {
        self.0.fixed_rows::<3>(3).into_owned()
    }

    /// The values as a plain array in axis order.
    pub fn to_array(&self) -> [f64; 6] {
        self.0.into()
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|v| v.is_finite())
    }
}

impl Index<Axis> for Wrench {
    type Output = f64;
    fn index(&self, axis: Axis) -> &f64 {
        &self.0[axis.index()]
    }
}

impl IndexMut<Axis> for Wrench {
    fn index_mut(&mut self, axis: Axis) -> &mut f64 {
        &mut self.0[axis.index()]
    }
}

impl From<Vector6<f64>> for Wrench {
    fn from(v: Vector6<f64>) -> Self {
        Wrench(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_index_in_declared_order() {
        let w = Wrench::from_array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        for (k, axis) in Axis::ALL.iter().enumerate() {
            assert_eq!(w[*axis], (k + 1) as f64);
        }
        assert_eq!(w.force(), Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(w.torque(), Vector3::new(4.0, 5.0, 6.0));
        assert_eq!(Wrench::from_parts(w.force(), w.torque()), w);
    }
}
