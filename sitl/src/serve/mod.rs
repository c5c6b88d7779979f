//! The plant as a MAVLink vehicle (a PX4 stand-in, DESIGN.md §8): the
//! synchronous [`SimVehicle`] and the [`serve`] loop that puts it on a link;
//! the [`FaultProxy`] that damages that link and can carry an [`Attacker`];
//! PX4's side of uXRCE-DDS ([`XrceClient`]).

mod attacker;
mod fault_proxy;
mod server;
mod vehicle;
mod xrce_bridge;
mod xrce_client;
mod xrce_server;

pub use attacker::{ATTACK_PERIOD, Attacker, Injected, REPLAY_AGE};
pub use fault_proxy::{FaultProxy, LinkFaults, ProxyCounts};
pub use server::{AUTOPILOT_COMPONENT, Pacing, serve};
pub use vehicle::{
    FaultPlan, OFFBOARD_TIMEOUT_S, PX4_ONBOARD_DEFAULT_HZ, PilotPlan, SimVehicle, StreamRates,
    TruthSample, VehicleConfig, odometry,
};
pub use xrce_bridge::{message_of, sample_of};
pub use xrce_client::{ClientEvent, XrceClient};
pub use xrce_server::{PLANT_CLIENT_KEY, Px4Client, serve_xrce};
