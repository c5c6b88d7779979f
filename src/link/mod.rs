//! The MAVLink side of the daemon (DESIGN.md §8). So far: the frame
//! conventions (the only place NED/FRD meets ENU/FLU) and the vehicle state
//! read from ODOMETRY or ATTITUDE_QUATERNION + LOCAL_POSITION_NED.

mod frames;
mod state;

pub use state::{StateRefusal, VehicleEstimate, from_attitude_and_position, from_odometry};

pub use frames::{
    attitude_enu_flu_to_ned_frd, attitude_ned_frd_to_enu_flu, enu_to_ned, flu_to_frd, frd_to_flu,
    ned_to_enu,
};
