//! The companion daemon: the synchronous control step with its guard, the
//! references it follows, the flight supervisor (a synchronous state
//! machine around the step), and (in `run`) the tokio tasks that only do
//! its I/O.

mod body_model;
mod clock;
mod config;
mod envelope;
mod feedforward;
mod guard;
mod latency;
mod mavlink_link;
mod mcap_lengths;
mod periodic;
mod preview;
mod probe_flight;
mod receive;
mod record;
mod reference;
mod replay;
mod report;
mod run;
mod secant;
mod start_correction;
mod step;
mod supervisor;
mod tick;
mod validate;
mod vehicle_link;
mod vertical;
mod xrce_link;

pub use body_model::BodyModel;
pub use clock::{Clock, ManualClock, MonotonicClock, ScriptedClock};
pub use config::{ConfigError, DEFAULT_INTEGRAL, DaemonConfig, Engage};
pub use envelope::{Breach, Envelope};
pub use feedforward::{FeedForward, MAP_HALF_WIDTH_M};
pub use guard::{
    BOUND_TOLERANCE, FALLBACK_WINDOW_S, FallbackReason, FallbackWindow, Guard, GuardCounts,
    GuardDecision,
};
pub use latency::{LatencyCompensation, MAX_LATENCY_S};
pub use mavlink_link::{MavlinkSink, MavlinkSource, open_mavlink};
pub use mcap_lengths::first_bad_record;
pub use periodic::{
    PERIODIC_HARMONICS, PERIODIC_HEADINGS, PERIODIC_ITERATIONS, PERIODIC_SETTLE_PERIODS,
    PeriodicCorrection,
};
pub use preview::{
    ClosedLoopResponse, IDENTIFY_FLIGHT_S, IDENTIFY_RATE_HZ, IDENTIFY_STEP_ACCELERATION,
    PREVIEW_AHEAD_S, PREVIEW_BANDWIDTH_HZ, PREVIEW_BEHIND_S, PREVIEW_TAP_S, TrackingPreview,
    identify_closed_loop,
};
pub use probe_flight::{
    PROBE_FLIGHT_S, PROBE_FLIGHTS, PROBE_MAX_EXCURSION_M, PROBE_SETTLED_M, PROBE_SETTLED_SPEED,
    ProbeBody, ProbeFlight, probe_flights,
};
pub use receive::{Event, LinkCounters};
pub use record::{
    COMMAND_TOPIC, FLUSH_INTERVAL, MODEL_TOPIC, McapRecorder, REFERENCE_TOPIC, RecordError,
    RecordMeta, RecordedTick, Recording, STATE_TOPIC, SUPERVISOR_TOPIC, TIMING_TOPIC,
    parse_recording, read_recording, record_file, write_recording,
};
pub use reference::{
    LISSAJOUS_AMPLITUDE_X, LISSAJOUS_AMPLITUDE_Y, LISSAJOUS_PERIOD_S, LISSAJOUS_RAMP_S, Reference,
    Trajectory, TrajectoryClock,
};
pub use replay::{ReplayReport, SupervisorReplay, replay, replay_supervisor, replay_with};
pub use report::{EndReason, FailsafeReason, Percentiles, RunReport, SwapCounts, TIMING_SAMPLES};
pub use run::{DaemonControl, ModelSwap, PX4_ODOMETRY_HZ, RunError, run, run_on_link};
pub use secant::SecantModel;
pub use step::{
    ControlStep, IntegralAction, MAX_INTEGRAL_DT_S, MAX_MOTORS, MAX_OBSERVED_ERROR_M,
    MAX_OBSERVED_HEADING_ERROR, MAX_OBSERVED_RATE, MAX_OBSERVED_SPEED, MotorCommand,
    StepBuildError, StepFault, StepSettings,
};
pub use supervisor::{
    Action, ActionRecord, ESC_INTERVAL_US, Input, InputRecord, JournalEntry, MAX_STAMP_STEP_US,
    MOTOR_CHECK_FROM, MOTOR_LOW_FRACTION, MOTOR_LOW_REPORTS, Request, RequestKind, Severity,
    Stream, Supervisor,
};
pub use tick::{NoSink, Phase, StateRecord, TickRecord, TickSink};
pub use validate::{
    BundleCheck, MAX_OVER_BOUND, PREVIEW_REPORT_HZ, PROBE_STATES, PROBE_WRENCHES, RestingCommand,
    ValidationError, resting_command, validate_bundle, validate_bundle_for,
};
pub use vehicle_link::{MotorSink, StateSource};
pub use vertical::{
    DECOUPLE_FULL_RADIUS_M, DECOUPLE_FULL_TILT, DECOUPLE_NO_RADIUS_M, DECOUPLE_NO_TILT,
    VerticalLaw, VerticalProbe,
};
pub use xrce_link::{XRCE_HEARTBEAT_PERIOD, XrceSink, XrceSource, open_xrce};
