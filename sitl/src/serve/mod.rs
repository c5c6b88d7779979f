//! The plant as a MAVLink vehicle (a PX4 stand-in, DESIGN.md §8): the
//! synchronous [`SimVehicle`] and the [`serve`] loop that puts it on a link.

mod server;
mod vehicle;

pub use server::{AUTOPILOT_COMPONENT, Pacing, serve};
pub use vehicle::{
    FaultPlan, OFFBOARD_TIMEOUT_S, PilotPlan, SimVehicle, TruthSample, VehicleConfig, odometry,
};
