//! A classical geometric position controller (Lee, Leok & McClamroch 2010,
//! on SO(3)) that speaks the learned controller's language: state in, box
//! command in [−1, 1]⁶ out. It checks the environment's frames and signs
//! end to end, is the baseline the learned controller is compared with, and
//! can label states for a regression-fitted controller.
//!
//! `a_d = −k_p e_p − k_d v + g e₃` (world, the desired tilt limited to
//! `max_tilt`), `b₃,d = a_d/‖a_d‖`, yaw held at `yaw` (default 0, east); collective thrust
//! `T = m a_d · R e₃`; torque `τ = J (−k_R e_R − k_ω ω) + ω × J ω` with
//! `e_R = ½ (R_dᵀ R − Rᵀ R_d)^∨`. The body wrench `[0, 0, T, τ]` (a body-z
//! thrust: it assumes rotors roughly along body z) is mapped to the box.

use nalgebra::{Matrix3, Vector3};
use wrenchpilot::Airframe;
use wrenchpilot::airframe::GRAVITY;
use wrenchpilot::allocation::WrenchBox;
use wrenchpilot::wrench::Wrench;

use crate::plant::VehicleState;

/// Gains of [`GeometricController`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeometricGains {
    /// Position gain, 1/s² (default 4).
    pub kp: f64,
    /// Velocity gain, 1/s (default 3).
    pub kd: f64,
    /// Attitude gain, 1/s² (default 100).
    pub kr: f64,
    /// Rate gain, 1/s (default 16).
    pub kw: f64,
    /// Largest commanded tilt, rad (default 40°).
    pub max_tilt: f64,
}

impl Default for GeometricGains {
    fn default() -> Self {
        GeometricGains {
            kp: 4.0,
            kd: 3.0,
            kr: 100.0,
            kw: 16.0,
            max_tilt: 40f64.to_radians(),
        }
    }
}

/// The controller for one airframe.
#[derive(Clone, Debug)]
pub struct GeometricController {
    gains: GeometricGains,
    mass: f64,
    inertia: Matrix3<f64>,
    wrench_box: WrenchBox,
    /// Heading held, rad ENU.
    yaw: f64,
}

fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)])
}

impl GeometricController {
    /// For `airframe` with its PCA box.
    pub fn new(airframe: &Airframe, wrench_box: WrenchBox, gains: GeometricGains) -> Self {
        GeometricController {
            gains,
            mass: airframe.mass,
            inertia: airframe.inertia,
            wrench_box,
            yaw: 0.0,
        }
    }

    /// The same controller holding heading `yaw` (rad, ENU).
    pub fn with_yaw(self, yaw: f64) -> Self {
        GeometricController { yaw, ..self }
    }

    /// The body wrench for `state` holding the set-point `p_ref` (m, ENU).
    pub fn wrench(&self, state: &VehicleState, p_ref: &Vector3<f64>) -> Wrench {
        let g = &self.gains;
        let e3 = Vector3::z();
        let mut a = -g.kp * (state.position - p_ref) - g.kd * state.velocity;
        // Limit the tilt of the desired thrust direction.
        let vertical = (a.z + GRAVITY).max(0.2 * GRAVITY);
        let lateral = Vector3::new(a.x, a.y, 0.0);
        let max_lateral = vertical * g.max_tilt.tan();
        if lateral.norm() > max_lateral {
            a = lateral * (max_lateral / lateral.norm()) + Vector3::new(0.0, 0.0, a.z);
        }
        let a_d = Vector3::new(a.x, a.y, vertical);
        let r = state.attitude.to_rotation_matrix();
        let rm = r.matrix();
        let thrust = self.mass * a_d.dot(&(rm * e3));
        let b3 = a_d.normalize();
        let heading = Vector3::new(self.yaw.cos(), self.yaw.sin(), 0.0);
        let b2 = b3.cross(&heading).normalize();
        let b1 = b2.cross(&b3);
        let rd = Matrix3::from_columns(&[b1, b2, b3]);
        let e_r = 0.5 * vee(&(rd.transpose() * rm - rm.transpose() * rd));
        let w = state.body_rates;
        let torque = self.inertia * (-g.kr * e_r - g.kw * w) + w.cross(&(self.inertia * w));
        Wrench::from_parts(Vector3::new(0.0, 0.0, thrust.max(0.0)), torque)
    }

    /// The box command for `state` holding `p_ref`, clamped to [−1, 1].
    pub fn command(&self, state: &VehicleState, p_ref: &Vector3<f64>) -> [f64; 6] {
        let c = self.wrench_box.to_command(&self.wrench(state, p_ref));
        c.map(|x| x.clamp(-1.0, 1.0))
    }
}
