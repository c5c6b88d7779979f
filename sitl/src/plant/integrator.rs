//! Classic fourth-order Runge–Kutta over one step, quaternion renormalised
//! after the step.

use super::lanes::Real;
use super::rigid_body::{RigidBodyParams, derivative};
use super::state::RigidBodyState;

/// Body force (N) and torque (N·m), FLU, at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageWrench<T> {
    /// Force, N, body FLU.
    pub force: [T; 3],
    /// Torque, N·m, body FLU.
    pub torque: [T; 3],
}

/// The applied wrench at the RK4 stage times `t`, `t + h/2` and `t + h`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepWrenches<T> {
    /// Wrench at the start of the step.
    pub start: StageWrench<T>,
    /// Wrench at the middle of the step (stages 2 and 3).
    pub mid: StageWrench<T>,
    /// Wrench at the end of the step (stage 4).
    pub end: StageWrench<T>,
}

/// One RK4 step of length `h` (s) of eqs. 2–5, then `q ← q / |q|`.
#[inline(always)]
pub fn rk4_step<T: Real>(
    body: &RigidBodyParams,
    x: &RigidBodyState<T>,
    h: f64,
    wrench: &StepWrenches<T>,
) -> RigidBodyState<T> {
    let half_h = T::splat(0.5 * h);
    let k1 = derivative(body, x, &wrench.start.force, &wrench.start.torque);
    let k2 = derivative(
        body,
        &x.add_scaled(&k1, half_h),
        &wrench.mid.force,
        &wrench.mid.torque,
    );
    let k3 = derivative(
        body,
        &x.add_scaled(&k2, half_h),
        &wrench.mid.force,
        &wrench.mid.torque,
    );
    let k4 = derivative(
        body,
        &x.add_scaled(&k3, T::splat(h)),
        &wrench.end.force,
        &wrench.end.torque,
    );
    let two = T::splat(2.0);
    let comb = |a: T, b: T, c: T, d: T| a + two * (b + c) + d;
    let sum = RigidBodyState {
        p: std::array::from_fn(|k| comb(k1.p[k], k2.p[k], k3.p[k], k4.p[k])),
        v: std::array::from_fn(|k| comb(k1.v[k], k2.v[k], k3.v[k], k4.v[k])),
        q: std::array::from_fn(|k| comb(k1.q[k], k2.q[k], k3.q[k], k4.q[k])),
        w: std::array::from_fn(|k| comb(k1.w[k], k2.w[k], k3.w[k], k4.w[k])),
    };
    let mut next = x.add_scaled(&sum, T::splat(h / 6.0));
    let q = next.q;
    let inv_norm = T::splat(1.0) / (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    next.q = [
        q[0] * inv_norm,
        q[1] * inv_norm,
        q[2] * inv_norm,
        q[3] * inv_norm,
    ];
    next
}
