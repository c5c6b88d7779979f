//! `wrenchpilot run`: the daemon's tasks around the control step.
//!
//! - the receive task ([`super::receive`]) turns frames into events;
//! - the heartbeat task sends our HEARTBEAT at 1 Hz;
//! - the control loop (this file) reacts to each new state with one
//!   [`ControlStep::step`] and sends the setpoint itself, so nothing sits
//!   between the state and the motors; a watchdog timer in the same loop
//!   checks staleness, the link and pending commands every control period.
//!
//! Sequence: lock onto the vehicle (its PX4 autopilot's system and
//! component) → request the state stream (SET_MESSAGE_INTERVAL, ODOMETRY;
//! ATTITUDE_QUATERNION + LOCAL_POSITION_NED when refused) → stream
//! setpoints → engage → fly → hand back. Engagement is the operator's by
//! default (`engage = "operator"`): the daemon streams setpoints holding
//! the vehicle where it is (what PX4 needs to allow the switch) and takes
//! control only when it sees the pilot or ground station switch the armed
//! vehicle into offboard, after having seen it out of offboard (a vehicle
//! already in offboard when the daemon starts must be switched out and back
//! in); it never arms and never requests offboard. When the pilot switches
//! out, the daemon stops commanding and waits for the next switch in. With
//! `engage = "auto"` (SITL, `fly`) the daemon arms (`arm`) and requests
//! offboard itself after `prestream_ms`.
//!
//! States are flown on only inside the flight envelope ([`Envelope`]) and
//! with a sane vehicle clock: a stamp that goes backwards or leaps more
//! than [`MAX_STAMP_STEP_US`] ahead is dropped and counted, and a repeated
//! stamp is flown but does not count as fresh (a frozen clock trips the
//! stale-state failsafe). `duration_s` is flown on the vehicle clock so
//! checked, with a backstop on the companion's monotonic clock.
//!
//! Hand-back (end of the flight, SIGINT/SIGTERM, or any failsafe): stop
//! sending setpoints at once (the last output is never held), send a
//! STATUSTEXT, and switch the vehicle to PX4's hold (AUTO.LOITER) through
//! DO_SET_MODE, retried until acknowledged. Failsafe triggers: no state for
//! `stale_periods` control periods, a non-finite state, no vehicle
//! heartbeat for `link_timeout_s`, `deadline_misses` late ticks in a row, a
//! fault of the step, a state outside the envelope, the guard replacing
//! the net on more than `max_fallback_fraction` of a second's ticks, a
//! set-point farther than `max_setpoint_distance_m` when control begins.
//! If the pilot switches the vehicle out of offboard (or disarms it), the
//! daemon stops commanding and leaves the mode alone. Only a vehicle the
//! daemon itself put into offboard, or that the pilot put into offboard
//! for it, is switched to hold: before engagement a failsafe only stops the
//! stream.

use std::io;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavSeverity};
use nalgebra::Vector3;
use serde::Serialize;
use tokio::sync::{mpsc, watch};
use tracing::{info, warn};

use crate::link::{
    ATTITUDE_QUATERNION_ID, ESC_STATUS_ID, Encoder, LINK_HEARTBEAT_PERIOD, LOCAL_POSITION_NED_ID,
    LinkAddress, LinkSender, LockedVehicle, ODOMETRY_ID, Peer, Px4Mode, Signing, SigningKey,
    StateRefusal, UnsignedPolicy, VehicleEstimate, VehicleLock, VehicleStatus, actuator_setpoint,
    arm, onboard_heartbeat, open, set_message_interval, set_mode, status_text,
};

use super::config::{DaemonConfig, Engage};
use super::envelope::{Breach, Envelope};
use super::guard::GuardCounts;
use super::receive::{Event, LinkCounters, receive_task};
use super::reference::{Reference, Trajectory};
use super::step::{ControlStep, MAX_MOTORS, MotorCommand, StepFault};
use super::validate::validate_bundle;
use crate::Airframe;

/// Why a flight ended.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", content = "detail", rename_all = "snake_case")]
pub enum EndReason {
    /// The configured duration was flown.
    Completed,
    /// SIGINT/SIGTERM (or the caller's shutdown).
    Shutdown,
    /// A failsafe fired.
    Failsafe(FailsafeReason),
    /// The vehicle left offboard on its own (pilot or autopilot).
    ModeChanged(String),
    /// The vehicle refused or never acknowledged a command.
    CommandFailed(String),
}

/// What made the daemon stop commanding.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeReason {
    /// No state for more than `stale_periods` control periods.
    StaleState,
    /// The vehicle sent a NaN/infinite or corrupt state.
    NonFiniteState(String),
    /// No heartbeat for `link_timeout_s`, or the link failed.
    LinkLost,
    /// `deadline_misses` ticks in a row were late.
    DeadlineOverrun,
    /// The control step could not produce a command.
    StepFault(String),
    /// The state left the flight envelope.
    Envelope(Breach),
    /// The guard replaced the net on too many of a second's ticks.
    GuardFallbacks {
        /// Fallbacks in the window.
        fallbacks: u32,
        /// Ticks in the window.
        ticks: u32,
    },
    /// The set-point was too far from the vehicle when control would begin, m.
    SetpointTooFar(f64),
}

impl FailsafeReason {
    fn text(&self) -> String {
        match self {
            FailsafeReason::Envelope(b) => format!("outside the envelope ({b})"),
            FailsafeReason::GuardFallbacks { fallbacks, ticks } => {
                format!("guard fell back on {fallbacks} of {ticks} ticks")
            }
            FailsafeReason::SetpointTooFar(d) => format!("set-point {d:.2} m away"),
            FailsafeReason::StaleState => "stale state".into(),
            FailsafeReason::NonFiniteState(f) => format!("bad state ({f})"),
            FailsafeReason::LinkLost => "link lost".into(),
            FailsafeReason::DeadlineOverrun => "deadline overrun".into(),
            FailsafeReason::StepFault(f) => format!("step fault ({f})"),
        }
    }
}

/// Errors that stop the daemon before it flies.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Bad settings.
    #[error(transparent)]
    Config(#[from] super::config::ConfigError),
    /// The link address does not parse.
    #[error(transparent)]
    Address(#[from] crate::link::AddressError),
    /// The link could not be opened.
    #[error("link {address}: {source}")]
    Link {
        /// The address.
        address: String,
        /// The cause.
        source: io::Error,
    },
    /// Signing was asked for and cannot be set up.
    #[error(transparent)]
    Signing(#[from] crate::link::SigningError),
    /// No vehicle heartbeat in time.
    #[error("no autopilot heartbeat on {address} within {seconds} s")]
    NoVehicle {
        /// The address.
        address: String,
        /// How long we waited.
        seconds: f64,
    },
}

/// Percentiles of a set of durations, µs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// Samples.
    pub count: usize,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl Percentiles {
    /// Of `samples` (seconds); reported in µs.
    pub fn of(samples: &[f64]) -> Self {
        if samples.is_empty() {
            return Percentiles::default();
        }
        let mut s = samples.to_vec();
        s.sort_by(f64::total_cmp);
        let at = |q: f64| s[((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1] * 1e6;
        Percentiles {
            count: s.len(),
            p50: at(0.5),
            p99: at(0.99),
            max: s[s.len() - 1] * 1e6,
        }
    }
}

/// Timing samples kept for the report's percentiles: the last
/// [`TIMING_SAMPLES`] (4.4 min at 250 Hz), so a run without end keeps its
/// memory flat.
pub const TIMING_SAMPLES: usize = 1 << 16;

/// The last [`TIMING_SAMPLES`] values pushed (a ring).
struct Window {
    values: Vec<f64>,
    next: usize,
}

impl Window {
    fn new() -> Self {
        Window {
            values: Vec::with_capacity(TIMING_SAMPLES),
            next: 0,
        }
    }

    fn push(&mut self, v: f64) {
        if self.values.len() < TIMING_SAMPLES {
            self.values.push(v);
        } else {
            self.values[self.next] = v;
            self.next = (self.next + 1) % TIMING_SAMPLES;
        }
    }
}

/// What a run did.
#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    /// Why it ended.
    pub end: EndReason,
    /// Whether the vehicle acknowledged the hand-back to hold.
    pub handed_back: bool,
    /// Control ticks (setpoints sent), all phases.
    pub ticks: u64,
    /// Ticks in offboard.
    pub offboard_ticks: u64,
    /// Offboard time flown, s (vehicle clock).
    pub offboard_s: f64,
    /// Guard decisions.
    pub guard: GuardCounts,
    /// Late ticks.
    pub deadline_misses: u64,
    /// State frame received → setpoint frame sent, offboard ticks (the last
    /// [`TIMING_SAMPLES`]).
    pub latency_us: Percentiles,
    /// The control step alone, offboard ticks (the last [`TIMING_SAMPLES`]).
    pub compute_us: Percentiles,
    /// What the receive task counted.
    pub link: LinkCounters,
    /// Model swaps.
    pub swaps: SwapCounts,
    /// Times control was taken (each pilot switch into offboard, or the
    /// daemon's own engagement).
    pub engagements: u64,
    /// States dropped for their stamp (far backwards, or leaping ahead).
    pub clock_faults: u64,
    /// States dropped as late datagrams (stamped behind the last one flown).
    pub out_of_order: u64,
    /// Ticks not streamed before engagement: the state was outside the
    /// envelope, the set-point too far, or the vehicle in offboard without
    /// an operator switch seen.
    pub envelope_holds: u64,
    /// For a stale-state or link-lost failsafe: how long the last state
    /// (or heartbeat) was old when it fired, ms.
    pub failsafe_after_ms: Option<f64>,
    /// Motors declared failed from ESC telemetry (index from 0), in order;
    /// from then on allocated around through the QP expert.
    pub failed_motors: Vec<usize>,
}

/// Largest step of the vehicle's stamps between two states flown on, µs;
/// a state stamped farther ahead is dropped.
pub const MAX_STAMP_STEP_US: u64 = 1_000_000;

/// Interval of the ESC telemetry asked for, µs (50 Hz).
pub const ESC_INTERVAL_US: f32 = 20_000.0;

/// A motor is declared failed when its ESC reports under this fraction of
/// the thrust commanded …
pub const MOTOR_LOW_FRACTION: f64 = 0.25;
/// … while at least this fraction of its thrust range is commanded …
pub const MOTOR_CHECK_FROM: f64 = 0.15;
/// … in this many ESC reports in a row (60 ms at 50 Hz, past the motor lag).
pub const MOTOR_LOW_REPORTS: u32 = 3;

/// Window over which guard fallbacks are counted, s.
pub const FALLBACK_WINDOW_S: f64 = 1.0;

/// Where the control loop is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Waiting for the vehicle's heartbeat.
    WaitVehicle,
    /// Requesting the state stream.
    RequestStreams,
    /// Waiting for the first state.
    WaitState,
    /// Streaming setpoints before asking for offboard (`engage = "auto"`).
    Prestream,
    /// Streaming setpoints, waiting for the pilot to switch the armed
    /// vehicle into offboard (`engage = "operator"`).
    AwaitOperator,
    /// Arm requested.
    Arming,
    /// Offboard requested.
    Engaging,
    /// In offboard: the daemon flies.
    Offboard,
    /// Hold requested; no more setpoints.
    HandingBack,
}

/// One control tick, for recording and replay.
#[derive(Clone, Copy, Debug)]
pub struct TickRecord {
    /// Phase in which it ran.
    pub phase: Phase,
    /// Time since offboard began, s (vehicle clock; negative before).
    pub t: f64,
    /// The state the step saw.
    pub state: VehicleEstimate,
    /// The reference.
    pub reference: Reference,
    /// The step's output.
    pub command: MotorCommand,
    /// The step's compute time, s.
    pub compute_s: f64,
    /// State frame received → setpoint frame sent, s.
    pub latency_s: f64,
    /// Which bundle flew it: 0 the first, +1 per accepted swap.
    pub model: u32,
}

/// Receives every tick (a recorder, or a flight log in memory).
pub trait TickSink: Send {
    /// One tick.
    fn record(&mut self, tick: &TickRecord);

    /// Model `model` (the [`TickRecord::model`] of the ticks from now on)
    /// is the bundle in `bundle`.
    fn model_swapped(&mut self, _model: u32, _bundle: &std::path::Path) {}
}

impl TickSink for Vec<TickRecord> {
    fn record(&mut self, tick: &TickRecord) {
        self.push(*tick);
    }
}

/// A sink that keeps nothing.
pub struct NoSink;

impl TickSink for NoSink {
    fn record(&mut self, _: &TickRecord) {}
}

/// How the caller steers a running daemon.
pub struct DaemonControl {
    /// Becomes `true` to hand back and stop (SIGINT/SIGTERM).
    pub shutdown: watch::Receiver<bool>,
    /// Model swaps, if the caller offers them.
    pub swap: Option<ModelSwap>,
}

impl DaemonControl {
    /// Shutdown only, no model swaps.
    pub fn new(shutdown: watch::Receiver<bool>) -> Self {
        DaemonControl {
            shutdown,
            swap: None,
        }
    }
}

/// Requests to fly another bundle: each path is validated completely
/// ([`validate_bundle`], off the control loop) and, if it passes, replaces
/// the running step between two ticks; if not, the running one stays and
/// the reason is logged, counted and sent as STATUSTEXT.
pub struct ModelSwap {
    /// The airframe the bundles must be made for.
    pub airframe: Arc<Airframe>,
    /// Bundle directories to swap to.
    pub requests: mpsc::Receiver<PathBuf>,
}

/// What happened to model swap requests.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SwapCounts {
    /// Bundles swapped in.
    pub accepted: u64,
    /// Bundles refused.
    pub rejected: u64,
    /// Why the last refusal happened.
    pub last_error: Option<String>,
}

struct Outbox {
    tx: LinkSender,
    /// Held from encoding to sending: frames leave in the order of their
    /// sequence numbers and signing timestamps (a receiver drops a signed
    /// frame older than the last one of its stream as a replay).
    encoder: Arc<tokio::sync::Mutex<Encoder>>,
}

impl Outbox {
    async fn send(&self, peer: Peer, message: &MavMessage) -> io::Result<()> {
        let mut e = self.encoder.lock().await;
        let bytes = e.encode(message);
        self.tx.send(peer, bytes).await
    }
}

struct Pending {
    command: MavCmd,
    message: MavMessage,
    sent: Instant,
    attempts: u32,
}

/// Flies `step` on the vehicle at the configured link until the flight ends.
pub async fn run(
    config: &DaemonConfig,
    mut step: ControlStep,
    mut control: DaemonControl,
    sink: &mut dyn TickSink,
) -> Result<RunReport, RunError> {
    config.validate()?;
    let address: LinkAddress = config
        .link
        .as_deref()
        .unwrap_or("udpin:0.0.0.0:14540")
        .parse()?;
    step.guard_mut().force_fallback(config.force_qp);
    step.set_feedforward(config.feedforward);
    step.set_integral(config.integral());
    info!(
        position_gain = ?step.position_gain().as_slice(),
        lead_s = ?step.feedforward_lead().as_slice(),
        heading_offset_deg = step.feedforward().heading_offset().to_degrees(),
        quasi_static_map = step.feedforward().has_map(),
        feedforward = config.feedforward,
        "control step ready"
    );
    let signing = match &config.signing_key {
        Some(path) => {
            let (key, stored) = SigningKey::load(path)?;
            let signing = Signing::new(
                key,
                config.signing_link_id,
                config.signing_timestamp_file().as_deref(),
                stored,
            )?;
            info!(key = %path.display(), link_id = config.signing_link_id,
                "MAVLink 2 signing on: unsigned and wrongly signed frames are dropped");
            Some(signing)
        }
        None => None,
    };
    let (mut rx, tx, known_peer) = open(&address).await.map_err(|source| RunError::Link {
        address: address.to_string(),
        source,
    })?;
    if let Some(s) = &signing {
        rx.verify_with(s.verifier(UnsignedPolicy::Refuse));
    }
    let want_peer = config.vehicle_address.map(Peer::Udp).or(known_peer);
    let lock = VehicleLock::new(config.vehicle_system_id, want_peer);
    let counters = Arc::new(Mutex::new(LinkCounters::default()));
    let (events_tx, mut events) = mpsc::channel(256);
    let receiver = tokio::spawn(receive_task(rx, lock, events_tx, counters.clone()));
    let outbox = Arc::new(Outbox {
        tx,
        encoder: Arc::new(tokio::sync::Mutex::new(match signing {
            Some(s) => Encoder::signed(config.system_id, config.component_id, s),
            None => Encoder::new(config.system_id, config.component_id),
        })),
    });
    let (peer_tx, peer_rx) = watch::channel(known_peer);
    let heartbeat = tokio::spawn(heartbeat_task(outbox.clone(), peer_rx));
    info!(link = %address, "waiting for the vehicle's heartbeat");

    let mut fl = Flight::new(config, outbox);
    let started = Instant::now();
    // A persistent timer polled first: a flood of events cannot starve the
    // watchdog.
    let mut watchdog = tokio::time::interval(fl.period);
    watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut shutdown_seen = false;
    let (swap_airframe, mut swap_requests) = match control.swap.take() {
        Some(ModelSwap { airframe, requests }) => (Some(airframe), Some(requests)),
        None => (None, None),
    };
    let (swap_done_tx, mut swap_done) = mpsc::channel::<(PathBuf, Result<ControlStep, String>)>(4);
    let mut guard_before = GuardCounts::default();
    let result = loop {
        tokio::select! {
            biased;
            Some((path, validated)) = swap_done.recv() => {
                match validated {
                    Ok(mut new_step) => {
                        new_step.guard_mut().force_fallback(config.force_qp);
                        new_step.set_feedforward(config.feedforward);
                        new_step.set_integral(config.integral());
                        for &m in step.failed_motors() {
                            if let Err(e) = new_step.fail_motor(m) {
                                warn!(motor = m + 1, error = %e, "failed motor not carried over the swap");
                            }
                        }
                        let old = step.guard_counts();
                        guard_before.net += old.net;
                        guard_before.qp += old.qp;
                        guard_before.pinv += old.pinv;
                        step = new_step;
                        fl.swapped(&path).await;
                        sink.model_swapped(fl.model, &path);
                    }
                    Err(e) => fl.swap_refused(&path, e).await,
                }
            }
            Some(path) = next_request(&mut swap_requests) => {
                if let Some(af) = swap_airframe.clone() {
                    info!(bundle = %path.display(), "model swap requested: validating");
                    let tx = swap_done_tx.clone();
                    tokio::task::spawn_blocking(move || {
                        lower_this_threads_priority();
                        let r = validate_bundle(&af, &path).map(|(s, _)| s).map_err(|e| e.to_string());
                        let _ = tx.blocking_send((path, r));
                    });
                }
            }
            changed = control.shutdown.changed(), if !shutdown_seen => {
                // A dropped sender is no request: only `true` is.
                if changed.is_err() {
                    shutdown_seen = true;
                } else if *control.shutdown.borrow() {
                    shutdown_seen = true;
                    fl.shutdown().await;
                }
            }
            _ = watchdog.tick() => {
                if fl.phase == Phase::WaitVehicle
                    && started.elapsed().as_secs_f64() > config.wait_vehicle_s
                {
                    break Err(RunError::NoVehicle {
                        address: address.to_string(),
                        seconds: config.wait_vehicle_s,
                    });
                }
                fl.watchdog().await;
            }
            ev = events.recv() => match ev {
                Some(Event::Locked(v)) => {
                    let _ = peer_tx.send(Some(v.peer));
                    fl.locked(v).await;
                }
                Some(e) => fl.event(e, &mut step, sink).await,
                None => fl.failsafe(FailsafeReason::LinkLost).await,
            },
        }
        if let Some(mut report) = fl.finished(&step, &counters) {
            report.guard.net += guard_before.net;
            report.guard.qp += guard_before.qp;
            report.guard.pinv += guard_before.pinv;
            break Ok(report);
        }
    };
    receiver.abort();
    heartbeat.abort();
    result
}

/// Gives the calling thread the lowest scheduling priority (nice 19), so a
/// swap's validation (QP probes, probe flights: tens of milliseconds of
/// CPU) never delays a control tick. Linux: per-thread nice; elsewhere a
/// no-op.
fn lower_this_threads_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: plain syscalls on the calling thread's own id.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let _ = libc::setpriority(libc::PRIO_PROCESS, tid, 19);
    }
}

async fn next_request(r: &mut Option<mpsc::Receiver<PathBuf>>) -> Option<PathBuf> {
    match r {
        Some(r) => r.recv().await,
        None => std::future::pending().await,
    }
}

async fn heartbeat_task(outbox: Arc<Outbox>, mut peer: watch::Receiver<Option<Peer>>) {
    let mut tick = tokio::time::interval(LINK_HEARTBEAT_PERIOD);
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let p = *peer.borrow();
                if let Some(p) = p {
                    let _ = outbox.send(p, &onboard_heartbeat()).await;
                }
            }
            changed = peer.changed() => {
                if changed.is_err() {
                    return;
                }
            }
        }
    }
}

/// The control loop's state.
struct Flight<'c> {
    config: &'c DaemonConfig,
    outbox: Arc<Outbox>,
    period: Duration,
    stale_after: Duration,
    deadline: f64,
    phase: Phase,
    vehicle: Option<LockedVehicle>,
    status: Option<VehicleStatus>,
    last_heartbeat: Option<Instant>,
    last_state: Option<Instant>,
    queue: Vec<MavMessage>,
    pending: Option<Pending>,
    prestream_until: Option<Instant>,
    centre: Vector3<f64>,
    /// Heading held, rad ENU: the vehicle's when the state stream came up.
    yaw_ref: f64,
    t0_usec: Option<u64>,
    offboard_s: f64,
    end: Option<EndReason>,
    handed_back: bool,
    done: bool,
    ticks: u64,
    offboard_ticks: u64,
    misses_in_row: u32,
    deadline_misses: u64,
    latencies: Window,
    computes: Window,
    last_fallback_log: Option<Instant>,
    model: u32,
    swaps: SwapCounts,
    envelope: Envelope,
    /// The vehicle was seen out of offboard (or disarmed) since control was
    /// last taken: a switch into offboard now is a new operator act.
    operator_out: bool,
    /// Stamp of the last state accepted, µs (vehicle clock).
    last_stamp: Option<u64>,
    last_position: Option<Vector3<f64>>,
    /// When control was taken (monotonic; the duration's backstop).
    offboard_since: Option<Instant>,
    window_ticks: u32,
    window_fallbacks: u32,
    engagements: u64,
    clock_faults: u64,
    out_of_order: u64,
    envelope_holds: u64,
    failsafe_after_ms: Option<f64>,
    last_warn: Option<Instant>,
    /// The last command's thrusts, N.
    last_thrusts: [f64; MAX_MOTORS],
    /// Consecutive low ESC reports per motor.
    motor_low: [u32; MAX_MOTORS],
}

fn cmd_of(m: &MavMessage) -> MavCmd {
    match m {
        MavMessage::COMMAND_LONG(c) => c.command,
        _ => MavCmd::MAV_CMD_DO_SET_MODE,
    }
}

impl<'c> Flight<'c> {
    fn new(config: &'c DaemonConfig, outbox: Arc<Outbox>) -> Self {
        let period = Duration::from_secs_f64(config.period_s());
        Flight {
            config,
            outbox,
            period,
            stale_after: period.mul_f64(config.stale_periods),
            deadline: config.deadline_s(),
            phase: Phase::WaitVehicle,
            vehicle: None,
            status: None,
            last_heartbeat: None,
            last_state: None,
            queue: Vec::new(),
            pending: None,
            prestream_until: None,
            centre: Vector3::zeros(),
            yaw_ref: 0.0,
            t0_usec: None,
            offboard_s: 0.0,
            end: None,
            handed_back: false,
            done: false,
            ticks: 0,
            offboard_ticks: 0,
            misses_in_row: 0,
            deadline_misses: 0,
            latencies: Window::new(),
            computes: Window::new(),
            last_fallback_log: None,
            model: 0,
            swaps: SwapCounts::default(),
            envelope: config.envelope(),
            operator_out: false,
            last_stamp: None,
            last_position: None,
            offboard_since: None,
            window_ticks: 0,
            window_fallbacks: 0,
            engagements: 0,
            clock_faults: 0,
            out_of_order: 0,
            envelope_holds: 0,
            failsafe_after_ms: None,
            last_warn: None,
            last_thrusts: [0.0; MAX_MOTORS],
            motor_low: [0; MAX_MOTORS],
        }
    }

    /// Whether a repeated warning may be logged now (at most once a second).
    fn warn_due(&mut self) -> bool {
        let due = self
            .last_warn
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
        if due {
            self.last_warn = Some(Instant::now());
        }
        due
    }

    fn target(&self) -> (u8, u8) {
        self.vehicle
            .map_or((0, 0), |v| (v.system_id, v.component_id))
    }

    async fn send(&self, m: &MavMessage) {
        if let Some(v) = self.vehicle
            && let Err(e) = self.outbox.send(v.peer, m).await
        {
            warn!(error = %e, "send failed");
        }
    }

    async fn issue(&mut self, m: MavMessage) {
        self.send(&m).await;
        self.pending = Some(Pending {
            command: cmd_of(&m),
            message: m,
            sent: Instant::now(),
            attempts: 1,
        });
    }

    async fn next_queued(&mut self) {
        if self.queue.is_empty() {
            return;
        }
        let m = self.queue.remove(0);
        self.issue(m).await;
    }

    async fn locked(&mut self, v: LockedVehicle) {
        info!(system = v.system_id, component = v.component_id, peer = %v.peer, "vehicle locked");
        self.vehicle = Some(v);
        self.last_heartbeat = Some(Instant::now());
        self.phase = Phase::RequestStreams;
        let interval_us = (self.config.period_s() * 1e6) as f32;
        let target = self.target();
        // ESC telemetry first (for motor-failure detection; refused by
        // vehicles without it, which changes nothing else), the state last:
        // its refusal is what asks for the 31 + 32 pair.
        self.queue = vec![
            set_message_interval(target, ESC_STATUS_ID, ESC_INTERVAL_US),
            set_message_interval(target, ODOMETRY_ID, interval_us),
        ];
        self.next_queued().await;
    }

    async fn status_text(&self, severity: MavSeverity, text: &str) {
        self.send(&status_text(severity, text)).await;
    }

    async fn event(&mut self, e: Event, step: &mut ControlStep, sink: &mut dyn TickSink) {
        match e {
            Event::Locked(_) => {}
            Event::Heartbeat(s, at) => {
                self.last_heartbeat = Some(at);
                self.status = Some(s);
                let in_offboard = s.mode == Px4Mode::Offboard && s.armed;
                match self.phase {
                    Phase::Offboard if !in_offboard => self.left_offboard(s).await,
                    Phase::Offboard => {}
                    Phase::AwaitOperator if in_offboard && self.operator_out => {
                        self.operator_engaged(step).await;
                    }
                    _ if !in_offboard => self.operator_out = true,
                    _ => {}
                }
            }
            Event::Ack(command, result) => self.ack(command, result).await,
            Event::Esc(index, rpm) => self.esc(index, rpm, step).await,
            Event::State(s, at) => self.state(s, at, step, sink).await,
            Event::Refused(r) => {
                if matches!(
                    r,
                    StateRefusal::NonFinite { .. } | StateRefusal::NotUnit { .. }
                ) && self.watched()
                {
                    self.failsafe(FailsafeReason::NonFiniteState(r.to_string()))
                        .await;
                }
            }
            Event::LinkError(e) => {
                warn!(error = %e, "link failed");
                self.failsafe(FailsafeReason::LinkLost).await;
            }
        }
    }

    /// Whether setpoints are streamed.
    fn streaming(&self) -> bool {
        matches!(
            self.phase,
            Phase::Prestream
                | Phase::AwaitOperator
                | Phase::Arming
                | Phase::Engaging
                | Phase::Offboard
        )
    }

    /// Whether the daemon asked for the vehicle, or was given it: only
    /// then does a hand-back switch the vehicle to hold.
    fn took_control(&self) -> bool {
        matches!(
            self.phase,
            Phase::Arming | Phase::Engaging | Phase::Offboard
        )
    }

    /// Whether stale state, link loss and bad states are failsafes (while
    /// waiting for the pilot they only stop the stream, which stops by
    /// itself without states).
    fn watched(&self) -> bool {
        self.took_control() || self.phase == Phase::Prestream
    }

    /// The pilot switched into offboard (after having been out of it):
    /// control is taken here, at the vehicle's position and heading.
    async fn operator_engaged(&mut self, step: &mut ControlStep) {
        self.operator_out = false;
        self.phase = Phase::Offboard;
        let d = self
            .last_position
            .map_or(f64::INFINITY, |p| (p - self.centre).norm());
        if d > self.config.max_setpoint_distance_m {
            self.failsafe(FailsafeReason::SetpointTooFar(d)).await;
            return;
        }
        self.taken(step);
        info!(
            centre = ?self.centre.as_slice(),
            heading_deg = self.yaw_ref.to_degrees(),
            "the pilot switched to offboard: control taken"
        );
        self.status_text(
            MavSeverity::MAV_SEVERITY_INFO,
            "wrenchpilot: offboard control taken (pilot switch)",
        )
        .await;
    }

    /// Control begins (either engagement).
    fn taken(&mut self, step: &mut ControlStep) {
        self.begin_control();
        step.reset();
    }

    /// The flight clock, the engagement count and the fallback window
    /// start over (either engagement).
    fn begin_control(&mut self) {
        self.t0_usec = None;
        self.offboard_since = Some(Instant::now());
        self.engagements += 1;
        self.window_ticks = 0;
        self.window_fallbacks = 0;
    }

    /// The vehicle left offboard (or was disarmed) while the daemon flew.
    async fn left_offboard(&mut self, s: VehicleStatus) {
        let mode = if s.armed {
            s.mode.name()
        } else {
            format!("{} (disarmed)", s.mode.name())
        };
        self.operator_out = true;
        match self.config.engage {
            Engage::Operator => {
                warn!(%mode, "the vehicle left offboard: no longer commanding; waiting for the next switch into offboard");
                self.phase = Phase::AwaitOperator;
                self.offboard_since = None;
                self.status_text(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "wrenchpilot: pilot took over; switch to offboard to engage again",
                )
                .await;
            }
            Engage::Auto => {
                warn!(%mode, "the vehicle left offboard: no longer commanding");
                self.end = Some(EndReason::ModeChanged(mode));
                self.done = true;
            }
        }
    }

    /// Checks a state's stamp against the last one accepted: `false` drops
    /// it. A stamp up to [`MAX_STAMP_STEP_US`] behind is a late datagram,
    /// dropped and counted as out of order. In control, a stamp further
    /// behind or leaping ahead is dropped and counted as a clock fault;
    /// before control the clock is re-synced to it (a rebooted vehicle).
    /// In control a repeated stamp is flown but is not fresh (before it,
    /// the simulator's frozen lockstep start repeats its stamp).
    fn clock_ok(&mut self, s: &VehicleEstimate, at: Instant) -> bool {
        if let Some(prev) = self.last_stamp {
            if s.time_usec < prev && prev - s.time_usec <= MAX_STAMP_STEP_US {
                // A late (reordered) or replayed datagram: never flown.
                self.out_of_order += 1;
                return false;
            }
            let sane = s.time_usec >= prev && s.time_usec - prev <= MAX_STAMP_STEP_US;
            if !sane && self.took_control() {
                self.clock_faults += 1;
                if self.warn_due() {
                    warn!(
                        stamp_us = s.time_usec,
                        last_us = prev,
                        faults = self.clock_faults,
                        "state dropped: its stamp is not a sane step of the vehicle clock"
                    );
                }
                return false;
            }
            if sane && s.time_usec == prev && self.took_control() {
                return true;
            }
        }
        self.last_stamp = Some(s.time_usec);
        self.last_state = Some(at);
        true
    }

    async fn ack(&mut self, command: MavCmd, result: MavResult) {
        let Some(p) = &self.pending else { return };
        if p.command != command {
            return;
        }
        self.pending = None;
        let ok = result == MavResult::MAV_RESULT_ACCEPTED;
        match self.phase {
            Phase::RequestStreams => {
                if !ok && command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && self.queue.is_empty() {
                    info!(
                        ?result,
                        "ODOMETRY refused: asking for ATTITUDE_QUATERNION + LOCAL_POSITION_NED"
                    );
                    let us = (self.config.period_s() * 1e6) as f32;
                    let t = self.target();
                    self.queue = vec![
                        set_message_interval(t, ATTITUDE_QUATERNION_ID, us),
                        set_message_interval(t, LOCAL_POSITION_NED_ID, us),
                    ];
                }
                if self.queue.is_empty() {
                    self.phase = Phase::WaitState;
                } else {
                    self.next_queued().await;
                }
            }
            Phase::Arming if ok => {
                self.engage().await;
            }
            Phase::Engaging if ok => {
                info!("offboard engaged");
                self.phase = Phase::Offboard;
                self.begin_control();
                self.status_text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "wrenchpilot: offboard control engaged",
                )
                .await;
            }
            Phase::Arming | Phase::Engaging => {
                let what = if self.phase == Phase::Arming {
                    "arm"
                } else {
                    "offboard"
                };
                warn!(?result, "{what} refused");
                self.hand_back(EndReason::CommandFailed(format!("{what}: {result:?}")))
                    .await;
            }
            Phase::HandingBack => {
                self.handed_back = ok;
                self.done = true;
            }
            _ => {}
        }
    }

    async fn engage(&mut self) {
        self.phase = Phase::Engaging;
        let t = self.target();
        self.issue(set_mode(t, Px4Mode::Offboard)).await;
    }

    async fn state(
        &mut self,
        s: VehicleEstimate,
        at: Instant,
        step: &mut ControlStep,
        sink: &mut dyn TickSink,
    ) {
        if !self.clock_ok(&s, at) {
            return;
        }
        if self.phase == Phase::WaitState {
            self.centre = self.config.setpoint.map_or(s.position, Vector3::from);
            self.yaw_ref = crate::policy::heading(&s.attitude);
            step.reset();
            match self.config.engage {
                Engage::Auto => {
                    let d = (s.position - self.centre).norm();
                    if d > self.config.max_setpoint_distance_m {
                        self.failsafe(FailsafeReason::SetpointTooFar(d)).await;
                        return;
                    }
                    self.phase = Phase::Prestream;
                    self.prestream_until =
                        Some(at + Duration::from_millis(self.config.prestream_ms));
                    info!(
                        centre = ?self.centre.as_slice(),
                        heading_deg = self.yaw_ref.to_degrees(),
                        "state stream up; streaming setpoints"
                    );
                }
                Engage::Operator => {
                    self.phase = Phase::AwaitOperator;
                    info!(
                        "state stream up; streaming setpoints; control is taken when the pilot switches the armed vehicle into offboard"
                    );
                    if !self.operator_out {
                        info!(
                            "the vehicle is in offboard already: it must be switched out and back in"
                        );
                    }
                    self.status_text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "wrenchpilot: ready; switch to offboard to engage",
                    )
                    .await;
                }
            }
        }
        if !self.streaming() {
            return;
        }
        if self.phase == Phase::AwaitOperator && !self.operator_out {
            // The vehicle is in offboard without a switch the daemon saw (a
            // restart mid-flight, another offboard source): streaming would
            // have it fly this daemon's setpoints unengaged. Nothing is sent;
            // PX4's offboard-loss failsafe takes the vehicle, and a switch
            // out and back in engages.
            self.envelope_holds += 1;
            if self.warn_due() {
                warn!(
                    "the vehicle is in offboard without an operator switch seen: not streaming until it leaves offboard"
                );
            }
            return;
        }
        if self.phase == Phase::AwaitOperator && self.config.setpoint.is_none() {
            // Hold where the vehicle is, whenever the pilot switches.
            self.centre = s.position;
            self.yaw_ref = crate::policy::heading(&s.attitude);
        }
        self.last_position = Some(s.position);
        let t = if self.phase == Phase::Offboard {
            let t0 = *self.t0_usec.get_or_insert(s.time_usec);
            s.time_usec.saturating_sub(t0) as f64 * 1e-6
        } else {
            -1.0
        };
        let trajectory: Trajectory = self.config.trajectory;
        let lead = if self.config.feedforward {
            step.feedforward_lead()
        } else {
            Vector3::zeros()
        };
        let reference = trajectory
            .at_with_lead(&self.centre, t.max(0.0), &lead)
            .with_yaw(self.yaw_ref);
        let envelope = if self.took_control() {
            self.envelope
        } else {
            self.envelope
                .with_position_bound(self.config.max_setpoint_distance_m)
        };
        if let Err(breach) = envelope.check(&s, &reference) {
            if self.took_control() {
                self.failsafe(FailsafeReason::Envelope(breach)).await;
            } else {
                self.envelope_holds += 1;
                if self.warn_due() {
                    warn!(%breach, held = self.envelope_holds, "state outside the envelope: no setpoints streamed");
                }
            }
            return;
        }
        let begin = Instant::now();
        let now = begin.duration_since(at);
        let result = step.step(&s, &reference, now);
        let compute = begin.elapsed().as_secs_f64();
        let command = match result {
            Ok(c) => c,
            Err(fault) => {
                self.fault(fault).await;
                return;
            }
        };
        self.last_thrusts = command.thrusts;
        let m = actuator_setpoint(self.target(), s.time_usec, command.controls);
        self.send(&m).await;
        let latency = at.elapsed().as_secs_f64();
        self.ticks += 1;
        if command.decision.is_fallback() {
            let quiet = self
                .last_fallback_log
                .is_some_and(|l| l.elapsed() < Duration::from_secs(1));
            if !quiet {
                warn!(decision = command.decision.name(), counts = ?step.guard_counts(), "guard fell back to the QP");
                self.last_fallback_log = Some(Instant::now());
            }
        }
        sink.record(&TickRecord {
            phase: self.phase,
            t,
            state: s,
            reference,
            command,
            compute_s: compute,
            latency_s: latency,
            model: self.model,
        });
        if self.phase != Phase::Offboard {
            if self.phase == Phase::Prestream
                && self.prestream_until.is_some_and(|u| Instant::now() >= u)
            {
                let armed = self.status.is_some_and(|s| s.armed);
                if self.config.arm && !armed {
                    self.phase = Phase::Arming;
                    let tg = self.target();
                    self.issue(arm(tg, true)).await;
                } else {
                    self.engage().await;
                }
            }
            return;
        }
        self.offboard_ticks += 1;
        self.offboard_s = t;
        self.latencies.push(latency);
        self.computes.push(compute);
        if latency > self.deadline {
            self.deadline_misses += 1;
            self.misses_in_row += 1;
            if self.misses_in_row >= self.config.deadline_misses {
                self.failsafe(FailsafeReason::DeadlineOverrun).await;
                return;
            }
        } else {
            self.misses_in_row = 0;
        }
        self.window_ticks += 1;
        if command.decision.is_unforced_fallback() {
            self.window_fallbacks += 1;
        }
        if self.window_ticks as f64 >= FALLBACK_WINDOW_S * self.config.rate_hz {
            let (fallbacks, ticks) = (self.window_fallbacks, self.window_ticks);
            self.window_ticks = 0;
            self.window_fallbacks = 0;
            if fallbacks as f64 > self.config.max_fallback_fraction * ticks as f64 {
                self.failsafe(FailsafeReason::GuardFallbacks { fallbacks, ticks })
                    .await;
                return;
            }
        }
        if let Some(d) = self.config.duration_s {
            // The vehicle clock, checked step by step; the companion's
            // monotonic clock as a backstop against a vehicle clock that
            // runs slow (lockstep simulation runs it fast, never slow).
            let backstop = self
                .offboard_since
                .is_some_and(|t0| t0.elapsed().as_secs_f64() > 2.0 * d + 5.0);
            if backstop {
                warn!(
                    offboard_s = t,
                    "duration reached on the companion's clock before the vehicle's: handing back"
                );
            }
            if t >= d || backstop {
                self.hand_back(EndReason::Completed).await;
            }
        }
    }

    /// ESC telemetry while flying: a motor that turns far slower than
    /// commanded for [`MOTOR_LOW_REPORTS`] reports is declared failed and
    /// allocated around from the next tick.
    async fn esc(&mut self, index: u8, rpm: [i32; 4], step: &mut ControlStep) {
        if self.phase != Phase::Offboard {
            return;
        }
        for (j, r) in rpm.iter().enumerate() {
            let m = index as usize + j;
            if m >= step.motors() || step.failed_motors().contains(&m) {
                continue;
            }
            let commanded = self.last_thrusts[m];
            let measured = step.thrust_at_rpm(m, *r as f64);
            let checked = commanded >= MOTOR_CHECK_FROM * step.thrust_max()[m];
            if checked && measured < MOTOR_LOW_FRACTION * commanded {
                self.motor_low[m] += 1;
            } else {
                self.motor_low[m] = 0;
            }
            if self.motor_low[m] >= MOTOR_LOW_REPORTS {
                match step.fail_motor(m) {
                    Ok(()) => {
                        warn!(
                            motor = m + 1,
                            rpm = r,
                            commanded_n = commanded,
                            "motor failure: allocating around it through the QP expert"
                        );
                        self.status_text(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            &format!("wrenchpilot: motor {} failed, flying without it", m + 1),
                        )
                        .await;
                    }
                    Err(e) => {
                        self.failsafe(FailsafeReason::StepFault(format!(
                            "motor {} failed and cannot be allocated around: {e}",
                            m + 1
                        )))
                        .await;
                        return;
                    }
                }
            }
        }
    }

    async fn swapped(&mut self, path: &std::path::Path) {
        self.model += 1;
        self.swaps.accepted += 1;
        info!(bundle = %path.display(), model = self.model, "model swapped in");
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        self.status_text(
            MavSeverity::MAV_SEVERITY_NOTICE,
            &format!("wrenchpilot: model swapped to {name}"),
        )
        .await;
    }

    async fn swap_refused(&mut self, path: &std::path::Path, error: String) {
        self.swaps.rejected += 1;
        warn!(bundle = %path.display(), %error, "model swap refused; the running bundle stays");
        self.status_text(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("wrenchpilot: swap refused: {error}"),
        )
        .await;
        self.swaps.last_error = Some(error);
    }

    async fn fault(&mut self, fault: StepFault) {
        let reason = match &fault {
            StepFault::NonFiniteState(f) => FailsafeReason::NonFiniteState(f.to_string()),
            other => FailsafeReason::StepFault(other.to_string()),
        };
        self.failsafe(reason).await;
    }

    async fn watchdog(&mut self) {
        let now = Instant::now();
        if let Some(p) = &mut self.pending
            && now.duration_since(p.sent) > Duration::from_millis(self.config.command_timeout_ms)
        {
            if p.attempts < self.config.command_attempts {
                p.attempts += 1;
                p.sent = now;
                let m = p.message.clone();
                self.send(&m).await;
            } else {
                let command = p.command;
                self.pending = None;
                if self.phase == Phase::HandingBack {
                    warn!("hold mode never acknowledged");
                    self.done = true;
                } else {
                    warn!(?command, "command never acknowledged");
                    self.hand_back(EndReason::CommandFailed(format!(
                        "{command:?}: no acknowledgement"
                    )))
                    .await;
                }
                return;
            }
        }
        if !self.watched() {
            return;
        }
        if let Some(t) = self.last_state
            && now.duration_since(t) > self.stale_after
        {
            self.failsafe_after_ms = Some(now.duration_since(t).as_secs_f64() * 1e3);
            self.failsafe(FailsafeReason::StaleState).await;
        } else if let Some(t) = self.last_heartbeat
            && now.duration_since(t).as_secs_f64() > self.config.link_timeout_s
        {
            self.failsafe_after_ms = Some(now.duration_since(t).as_secs_f64() * 1e3);
            self.failsafe(FailsafeReason::LinkLost).await;
        }
    }

    async fn failsafe(&mut self, reason: FailsafeReason) {
        if self.phase == Phase::HandingBack || self.done {
            return;
        }
        warn!(reason = %reason.text(), "FAILSAFE: stop commanding, hand back to the autopilot");
        self.status_text(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            &format!("wrenchpilot failsafe: {}", reason.text()),
        )
        .await;
        self.hand_back(EndReason::Failsafe(reason)).await;
    }

    async fn shutdown(&mut self) {
        if self.streaming() {
            self.hand_back(EndReason::Shutdown).await;
        } else if self.phase != Phase::HandingBack {
            self.end = Some(EndReason::Shutdown);
            self.done = true;
        }
    }

    async fn hand_back(&mut self, reason: EndReason) {
        if self.phase == Phase::HandingBack {
            return;
        }
        let had_control = self.took_control();
        self.end = Some(reason);
        self.phase = Phase::HandingBack;
        self.queue.clear();
        if self.vehicle.is_none() || !had_control {
            self.done = true;
            return;
        }
        info!("handing control back to the autopilot (AUTO.LOITER)");
        self.status_text(
            MavSeverity::MAV_SEVERITY_NOTICE,
            "wrenchpilot: control handed back (hold)",
        )
        .await;
        let t = self.target();
        self.issue(set_mode(t, Px4Mode::Hold)).await;
    }

    fn finished(
        &mut self,
        step: &ControlStep,
        counters: &Mutex<LinkCounters>,
    ) -> Option<RunReport> {
        if !self.done {
            return None;
        }
        let link = counters.lock().unwrap_or_else(|p| p.into_inner()).clone();
        Some(RunReport {
            end: self.end.clone().unwrap_or(EndReason::Shutdown),
            handed_back: self.handed_back,
            ticks: self.ticks,
            offboard_ticks: self.offboard_ticks,
            offboard_s: self.offboard_s,
            guard: step.guard_counts(),
            deadline_misses: self.deadline_misses,
            latency_us: Percentiles::of(&self.latencies.values),
            compute_us: Percentiles::of(&self.computes.values),
            link,
            swaps: self.swaps.clone(),
            engagements: self.engagements,
            clock_faults: self.clock_faults,
            out_of_order: self.out_of_order,
            envelope_holds: self.envelope_holds,
            failsafe_after_ms: self.failsafe_after_ms,
            failed_motors: step.failed_motors().to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timing_window_keeps_the_last_samples_only() {
        let mut w = Window::new();
        for k in 0..(TIMING_SAMPLES + 10) {
            w.push(k as f64);
        }
        assert_eq!(w.values.len(), TIMING_SAMPLES);
        let min = w.values.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(min, 10.0, "the oldest ten were replaced");
        assert_eq!(
            Percentiles::of(&w.values).max,
            (TIMING_SAMPLES + 9) as f64 * 1e6
        );
    }
}
