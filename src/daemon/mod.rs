//! The companion daemon: the synchronous control step with its guard, the
//! references it follows, and (in `run`) the tokio tasks around them.

mod guard;
mod reference;
mod step;

pub use guard::{BOUND_TOLERANCE, FallbackReason, Guard, GuardCounts, GuardDecision};
pub use reference::{
    LISSAJOUS_AMPLITUDE_X, LISSAJOUS_AMPLITUDE_Y, LISSAJOUS_PERIOD_S, Reference, Trajectory,
};
pub use step::{ControlStep, MAX_MOTORS, MotorCommand, StepBuildError, StepFault};
