//! The flight envelope: states the daemon will fly on. A state outside it
//! is no state a flyable vehicle is in (a corrupt or hostile estimate, or a
//! vehicle already lost): the daemon does not command on it. Engaged, it
//! fails safe; before engagement it does not stream (so offboard cannot be
//! entered on it).
//!
//! The bounds default to the training's crash rule (5 m from the
//! reference, 15 m/s, 35 rad/s: `CrashRule` in the SITL crate), so every
//! state the daemon flies on is one the controller's training could meet.

use serde::Serialize;

use super::reference::Reference;
use crate::link::VehicleEstimate;

/// Bounds on the state the daemon flies on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Envelope {
    /// Largest distance from the reference, m.
    pub max_position_error_m: f64,
    /// Largest speed, m/s.
    pub max_speed_m_s: f64,
    /// Largest body rate (norm), rad/s.
    pub max_body_rate_rad_s: f64,
}

/// Which bound a state broke, with the value.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "bound", content = "value", rename_all = "snake_case")]
pub enum Breach {
    /// Distance from the reference, m.
    PositionError(f64),
    /// Speed, m/s.
    Speed(f64),
    /// Body rate, rad/s.
    BodyRate(f64),
}

impl std::fmt::Display for Breach {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Breach::PositionError(d) => write!(f, "{d:.3e} m from the reference"),
            Breach::Speed(v) => write!(f, "speed {v:.3e} m/s"),
            Breach::BodyRate(w) => write!(f, "body rate {w:.3e} rad/s"),
        }
    }
}

impl Envelope {
    /// Checks `state` against `reference` (non-finite values breach).
    pub fn check(&self, state: &VehicleEstimate, reference: &Reference) -> Result<(), Breach> {
        let within = |x: f64, bound: f64| x.is_finite() && x <= bound;
        let d = (state.position - reference.position).norm();
        if !within(d, self.max_position_error_m) {
            return Err(Breach::PositionError(d));
        }
        let v = state.velocity.norm();
        if !within(v, self.max_speed_m_s) {
            return Err(Breach::Speed(v));
        }
        let w = state.body_rates.norm();
        if !within(w, self.max_body_rate_rad_s) {
            return Err(Breach::BodyRate(w));
        }
        Ok(())
    }

    /// The same envelope with another position bound.
    pub fn with_position_bound(self, max_position_error_m: f64) -> Self {
        Envelope {
            max_position_error_m,
            ..self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn state(p: [f64; 3], v: [f64; 3], w: [f64; 3]) -> VehicleEstimate {
        VehicleEstimate {
            time_usec: 1,
            position: Vector3::from(p),
            velocity: Vector3::from(v),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::from(w),
        }
    }

    #[test]
    fn each_bound_is_named_and_non_finite_values_breach() {
        let e = Envelope {
            max_position_error_m: 5.0,
            max_speed_m_s: 15.0,
            max_body_rate_rad_s: 35.0,
        };
        let r = Reference::hold(Vector3::new(1.0, 0.0, 0.0));
        assert_eq!(
            e.check(&state([1.0, 4.9, 0.0], [0.0; 3], [0.0; 3]), &r),
            Ok(())
        );
        assert_eq!(
            e.check(&state([1.0, 0.0, 1e30], [0.0; 3], [0.0; 3]), &r),
            Err(Breach::PositionError(1e30))
        );
        assert!(matches!(
            e.check(&state([1.0, 0.0, 0.0], [0.0, 16.0, 0.0], [0.0; 3]), &r),
            Err(Breach::Speed(_))
        ));
        assert!(matches!(
            e.check(&state([1.0, 0.0, 0.0], [0.0; 3], [3e38, 0.0, 0.0]), &r),
            Err(Breach::BodyRate(_))
        ));
        assert!(matches!(
            e.check(&state([f64::NAN, 0.0, 0.0], [0.0; 3], [0.0; 3]), &r),
            Err(Breach::PositionError(_))
        ));
        let tight = e.with_position_bound(1.0);
        assert!(
            tight
                .check(&state([2.5, 0.0, 0.0], [0.0; 3], [0.0; 3]), &r)
                .is_err()
        );
    }
}
