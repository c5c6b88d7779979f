//! The SITL plant: rigid-body multirotor dynamics (paper §III-A, eqs. 2–5)
//! driven by per-rotor thrusts through a first-order motor model, integrated
//! with RK4, with optional sensor noise on the reported state.
//!
//! ```text
//! thrust cmd ─clamp─► motor lag (exact exp.) ─► rotor forces/torques ─► wrench
//!        ─► RK4 over ṗ = v, v̇ = R F/m + g, q̇ = ½ q⊗ω, ω̇ = J⁻¹(τ − ω×Jω) ─► state ─► sensors
//! ```
//!
//! [`CommandDelay`] delays the commands on their way to the motors.
//! [`Plant`] steps one vehicle; [`BatchPlant`] steps many with the same
//! arithmetic (bit-identical trajectories) in chunked structure-of-arrays
//! form over rayon.

mod batch;
mod delay;
mod error;
mod fidelity;
pub mod inputs;
mod integrator;
mod lanes;
mod model;
mod motor;
mod rigid_body;
mod rotors;
mod sensors;
mod single;
mod state;
mod wind;

#[cfg(test)]
mod test_support;
#[cfg(test)]
mod tests;

pub use batch::BatchPlant;
pub use delay::CommandDelay;
pub use error::PlantError;
pub use fidelity::{Fidelity, UnknownFidelity};
pub use integrator::{StageWrench, StepWrenches, rk4_step};
pub use lanes::{F64x4, LANES, Real};
pub use model::StepModel;
pub use motor::{MotorLag, lagged_thrust};
pub use rigid_body::{RigidBodyParams, derivative, rotate};
pub use rotors::{accumulate, body_wrench, rotor_wrench, unit_columns};
pub use sensors::SensorNoise;
pub use single::{Plant, PlantConfig};
pub use state::{RigidBodyState, VehicleState};
pub use wind::{Gusts, Wind};
