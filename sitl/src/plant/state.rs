//! The vehicle state `x = [p, v, q, ω]` (paper §III-A) and its flat form used
//! by the dynamics kernel.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::lanes::Real;

/// State of one rigid multirotor (paper §III-A, DESIGN.md §3 conventions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleState {
    /// Position of the centre of mass, m, world ENU.
    pub position: Vector3<f64>,
    /// Velocity of the centre of mass, m/s, world ENU.
    pub velocity: Vector3<f64>,
    /// Attitude, Hamilton unit quaternion (w first), body FLU → world ENU.
    pub attitude: UnitQuaternion<f64>,
    /// Angular velocity, rad/s, body FLU.
    pub body_rates: Vector3<f64>,
}

impl Default for VehicleState {
    /// At rest at the origin, level (identity attitude).
    fn default() -> Self {
        Self::at_rest(Vector3::zeros())
    }
}

impl VehicleState {
    /// At rest at `position` (m, ENU), level.
    pub fn at_rest(position: Vector3<f64>) -> Self {
        VehicleState {
            position,
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
        }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.position.iter().all(|v| v.is_finite())
            && self.velocity.iter().all(|v| v.is_finite())
            && self.attitude.coords.iter().all(|v| v.is_finite())
            && self.body_rates.iter().all(|v| v.is_finite())
    }

    /// Quaternion as `[w, x, y, z]`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        let q = self.attitude.quaternion();
        [q.w, q.i, q.j, q.k]
    }

    pub(crate) fn to_rigid_body(self) -> RigidBodyState<f64> {
        let p = self.position;
        let v = self.velocity;
        let w = self.body_rates;
        RigidBodyState {
            p: [p.x, p.y, p.z],
            v: [v.x, v.y, v.z],
            q: self.quaternion_wxyz(),
            w: [w.x, w.y, w.z],
        }
    }

    pub(crate) fn from_rigid_body(x: &RigidBodyState<f64>) -> Self {
        VehicleState {
            position: Vector3::from(x.p),
            velocity: Vector3::from(x.v),
            // The kernel keeps q normalised; new_unchecked keeps the bits.
            attitude: UnitQuaternion::new_unchecked(Quaternion::new(
                x.q[0], x.q[1], x.q[2], x.q[3],
            )),
            body_rates: Vector3::from(x.w),
        }
    }
}

/// Flat rigid-body state over a [`Real`] lane type: position (m, ENU),
/// velocity (m/s, ENU), quaternion `[w, x, y, z]` (body → world), body rates
/// (rad/s, FLU). Also used for time derivatives of the state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidBodyState<T> {
    /// Position, m, world ENU.
    pub p: [T; 3],
    /// Velocity, m/s, world ENU.
    pub v: [T; 3],
    /// Quaternion `[w, x, y, z]`, body → world.
    pub q: [T; 4],
    /// Body rates, rad/s, body FLU.
    pub w: [T; 3],
}

impl<T: Real> RigidBodyState<T> {
    /// `self + h · d`, component-wise.
    #[inline(always)]
    pub fn add_scaled(&self, d: &Self, h: T) -> Self {
        RigidBodyState {
            p: std::array::from_fn(|k| self.p[k] + h * d.p[k]),
            v: std::array::from_fn(|k| self.v[k] + h * d.v[k]),
            q: std::array::from_fn(|k| self.q[k] + h * d.q[k]),
            w: std::array::from_fn(|k| self.w[k] + h * d.w[k]),
        }
    }
}
