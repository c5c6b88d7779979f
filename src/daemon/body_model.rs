//! The daemon's own model of the vehicle: rigid body (paper eqs. 2–5) and
//! first-order motor lag, noise-free. The probe flights fly it
//! ([`ProbeBody`](super::ProbeBody)) and the latency compensation predicts
//! with it ([`LatencyCompensation`](super::LatencyCompensation)).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::Airframe;
use crate::airframe::GRAVITY;
use crate::wrench::Wrench;

/// Mass, inertia and motor time constants of an airframe.
#[derive(Clone, Debug)]
pub struct BodyModel {
    /// kg.
    mass: f64,
    /// kg·m², body.
    inertia: Matrix3<f64>,
    inv_inertia: Matrix3<f64>,
    /// Per rotor, s.
    time_constant: Vec<f64>,
}

impl BodyModel {
    /// `airframe`'s model; `None` if its inertia cannot be inverted.
    pub fn new(airframe: &Airframe) -> Option<Self> {
        Some(BodyModel {
            mass: airframe.mass,
            inertia: airframe.inertia,
            inv_inertia: airframe.inertia.try_inverse()?,
            time_constant: airframe.rotors.iter().map(|r| r.time_constant).collect(),
        })
    }

    /// Moves the rotor `thrust`s (N) toward `target` over `dt` s through
    /// each motor's lag (exact for a target held over the interval).
    pub fn lag(&self, thrust: &mut [f64], target: &[f64], dt: f64) {
        for ((u, c), tau) in thrust.iter_mut().zip(target).zip(&self.time_constant) {
            let k = 1.0 - (-dt / tau.max(1e-6)).exp();
            *u += k * (c - *u);
        }
    }

    /// The linear acceleration (world ENU, gravity included, m/s²) and
    /// the angular one (body, rad/s²) of the body at attitude `q` and body
    /// rates `w` under body `wrench`.
    pub fn accelerations(
        &self,
        q: &UnitQuaternion<f64>,
        w: &Vector3<f64>,
        wrench: &Wrench,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let a = q * wrench.force() / self.mass - Vector3::new(0.0, 0.0, GRAVITY);
        let w_dot = self.inv_inertia * (wrench.torque() - w.cross(&(self.inertia * w)));
        (a, w_dot)
    }
}
