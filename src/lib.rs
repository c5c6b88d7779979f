//! wrenchpilot: physics-aware neural flight control for multirotors of any
//! rotor layout.
//!
//! Modules follow the data flow of DESIGN.md §1; each depends only on those
//! before it: [`airframe`] → [`allocation`] → [`policy`].

pub mod airframe;
pub mod allocation;
pub mod check;
pub mod daemon;
pub mod files;
pub mod link;
pub mod policy;
pub mod wrench;

pub use airframe::{Airframe, AirframeError, Rotor, Spin};
pub use wrench::{Axis, Wrench};
