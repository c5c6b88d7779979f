//! Rigid-body dynamics, paper eqs. 2–5:
//!
//! ```text
//! ṗ = v
//! v̇ = R(q) F / m + g,          g = [0, 0, −9.81] m/s²
//! q̇ = ½ q ⊗ [0, ω]
//! ω̇ = J⁻¹ (τ − ω × J ω)
//! ```

use nalgebra::Matrix3;
use wrenchpilot::airframe::GRAVITY;

use super::lanes::Real;
use super::state::RigidBodyState;

/// Mass properties of the body, precomputed for the kernel.
#[derive(Clone, Debug, PartialEq)]
pub struct RigidBodyParams {
    /// Mass, kg.
    pub mass: f64,
    /// 1 / mass, 1/kg.
    pub inv_mass: f64,
    /// Inertia J about the centre of mass, kg·m², body FLU, row-major.
    pub inertia: [[f64; 3]; 3],
    /// J⁻¹, 1/(kg·m²), row-major.
    pub inv_inertia: [[f64; 3]; 3],
    /// Gravity magnitude, m/s² (world vector `[0, 0, −gravity]`).
    pub gravity: f64,
}

impl RigidBodyParams {
    /// From mass (kg, > 0) and a positive-definite inertia (kg·m²); `None`
    /// when the inertia cannot be inverted.
    pub fn new(mass: f64, inertia: &Matrix3<f64>) -> Option<Self> {
        let inv = inertia.try_inverse()?;
        let rows = |m: &Matrix3<f64>| -> [[f64; 3]; 3] {
            std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
        };
        Some(RigidBodyParams {
            mass,
            inv_mass: 1.0 / mass,
            inertia: rows(inertia),
            inv_inertia: rows(&inv),
            gravity: GRAVITY,
        })
    }
}

#[inline(always)]
fn mat_vec<T: Real>(m: &[[f64; 3]; 3], v: &[T; 3]) -> [T; 3] {
    std::array::from_fn(|r| {
        T::splat(m[r][0]) * v[0] + T::splat(m[r][1]) * v[1] + T::splat(m[r][2]) * v[2]
    })
}

#[inline(always)]
fn cross<T: Real>(a: &[T; 3], b: &[T; 3]) -> [T; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Rotates the body vector `f` into the world frame with the quaternion
/// `q = [w, u]`: `f + w t + u × t`, `t = 2 u × f` (exact for unit `q`).
#[inline(always)]
pub fn rotate<T: Real>(q: &[T; 4], f: &[T; 3]) -> [T; 3] {
    let u = [q[1], q[2], q[3]];
    let two = T::splat(2.0);
    let c = cross(&u, f);
    let t = [two * c[0], two * c[1], two * c[2]];
    let ut = cross(&u, &t);
    std::array::from_fn(|k| f[k] + q[0] * t[k] + ut[k])
}

/// Time derivative of the state under the body force `force` (N, FLU) and
/// body torque `torque` (N·m, FLU), eqs. 2–5.
#[inline(always)]
pub fn derivative<T: Real>(
    body: &RigidBodyParams,
    x: &RigidBodyState<T>,
    force: &[T; 3],
    torque: &[T; 3],
) -> RigidBodyState<T> {
    let inv_m = T::splat(body.inv_mass);
    let fw = rotate(&x.q, force);
    let v_dot = [
        fw[0] * inv_m,
        fw[1] * inv_m,
        fw[2] * inv_m - T::splat(body.gravity),
    ];

    let half = T::splat(0.5);
    let [qw, qx, qy, qz] = x.q;
    let [wx, wy, wz] = x.w;
    // ½ q ⊗ [0, ω] = ½ [−u·ω, w ω + u × ω]
    let q_dot = [
        -half * (qx * wx + qy * wy + qz * wz),
        half * (qw * wx + (qy * wz - qz * wy)),
        half * (qw * wy + (qz * wx - qx * wz)),
        half * (qw * wz + (qx * wy - qy * wx)),
    ];

    let jw = mat_vec(&body.inertia, &x.w);
    let gyro = cross(&x.w, &jw);
    let net = [
        torque[0] - gyro[0],
        torque[1] - gyro[1],
        torque[2] - gyro[2],
    ];
    let w_dot = mat_vec(&body.inv_inertia, &net);

    RigidBodyState {
        p: x.v,
        v: v_dot,
        q: q_dot,
        w: w_dot,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn rotate_matches_nalgebra() {
        let q = UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0);
        let f = Vector3::new(0.2, -1.5, 3.0);
        let c = q.quaternion();
        let r = rotate(&[c.w, c.i, c.j, c.k], &[f.x, f.y, f.z]);
        let expect = q * f;
        for k in 0..3 {
            assert!((r[k] - expect[k]).abs() < 1e-14, "{r:?} vs {expect:?}");
        }
    }

    #[test]
    fn quaternion_rate_is_half_q_times_omega() {
        let q = UnitQuaternion::from_euler_angles(0.4, 0.1, -0.7);
        let w = Vector3::new(1.0, -2.0, 0.5);
        let body = RigidBodyParams::new(1.0, &Matrix3::identity()).unwrap();
        let c = q.quaternion();
        let x = RigidBodyState {
            p: [0.0; 3],
            v: [0.0; 3],
            q: [c.w, c.i, c.j, c.k],
            w: [w.x, w.y, w.z],
        };
        let d = derivative(&body, &x, &[0.0; 3], &[0.0; 3]);
        let expect = q.quaternion() * nalgebra::Quaternion::new(0.0, w.x, w.y, w.z) * 0.5;
        let got = [expect.w, expect.i, expect.j, expect.k];
        for (dq, g) in d.q.iter().zip(got) {
            assert!((dq - g).abs() < 1e-15);
        }
        // Free body with J = I: no gyroscopic term, zero force ⇒ v̇ = g.
        assert_eq!(d.v, [0.0, 0.0, -GRAVITY]);
        assert_eq!(d.w, [0.0; 3]);
    }
}
