//! The flight supervisor: phases, engagement, the watchdog, every
//! failsafe, model swaps and the hand-back, as one synchronous state
//! machine. [`Supervisor::process`] takes one [`Input`] and returns the
//! [`Action`]s it asks for; it reads time only from its [`Clock`], does no
//! I/O and never waits, so the daemon's tasks ([`super::run`]) only move
//! bytes, and tests drive every transition on a [`super::ManualClock`].
//!
//! Sequence: find the vehicle → request the state stream (ESC telemetry,
//! then ODOMETRY; ATTITUDE_QUATERNION + LOCAL_POSITION_NED when refused) →
//! stream setpoints → engage → fly → hand back. Engagement is the
//! operator's by default (`engage = "operator"`): the daemon streams
//! setpoints holding the vehicle where it is (what PX4 needs to allow the
//! switch) and takes control only when it sees the pilot or ground station
//! switch the armed vehicle into offboard, after having seen it out of
//! offboard (a vehicle already in offboard when the daemon starts must be
//! switched out and back in); it never arms and never requests offboard.
//! When the pilot switches out, the daemon stops commanding and waits for
//! the next switch in. With `engage = "auto"` (SITL, `fly`) the daemon arms
//! (`arm`) and requests offboard itself after `prestream_ms`.
//!
//! States are flown on only inside the flight envelope ([`Envelope`]) and
//! with a sane vehicle clock: a stamp that goes backwards or leaps more
//! than [`MAX_STAMP_STEP_US`] ahead is dropped and counted, and a repeated
//! stamp is flown but does not count as fresh (a frozen clock trips the
//! stale-state failsafe). `duration_s` is flown on the vehicle clock so
//! checked, with a backstop on the companion's monotonic clock.
//!
//! Hand-back (end of the flight, shutdown, or any failsafe): stop sending
//! setpoints at once (the last output is never held), tell the operator,
//! and switch the vehicle to PX4's hold (AUTO.LOITER), retried until
//! acknowledged. Failsafe triggers: no state for `stale_periods` control
//! periods, a non-finite state, no vehicle heartbeat for `link_timeout_s`,
//! `deadline_misses` late ticks in a row, a fault of the step, a state
//! outside the envelope, the guard replacing the net on more than
//! `max_fallback_fraction` of a second's ticks, a set-point farther than
//! `max_setpoint_distance_m` when control begins, a failed motor that
//! cannot be allocated around. If the pilot switches the vehicle out of
//! offboard (or disarms it), the daemon stops commanding and leaves the
//! mode alone. Only a vehicle the daemon itself put into offboard, or that
//! the pilot put into offboard for it, is switched to hold: before
//! engagement a failsafe only stops the stream.

mod journal;
mod protocol;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use tracing::{debug, info, warn};

use crate::link::{Px4Mode, VehicleEstimate, VehicleStatus};

use super::clock::{Clock, ns_since};
use super::config::{DaemonConfig, Engage};
use super::envelope::Envelope;
use super::guard::{FallbackWindow, GuardCounts};
use super::receive::LinkCounters;
use super::reference::Trajectory;
use super::report::{EndReason, FailsafeReason, Percentiles, RunReport, SwapCounts, Window};
use super::step::{ControlStep, MAX_MOTORS, StepFault};
use super::tick::{Phase, TickRecord, TickSink};

pub use journal::{ActionRecord, InputRecord, JournalEntry};
pub use protocol::{Action, Input, Request, RequestKind, Severity, Stream};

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

/// A request sent and not yet acknowledged.
struct Pending {
    request: Request,
    sent: Instant,
    attempts: u32,
}

/// What one decision leaves for the tick sink, given it by
/// [`Supervisor::flush`].
#[derive(Default)]
struct Unrecorded {
    tick: Option<TickRecord>,
    swapped: Option<PathBuf>,
    journal: Option<InputRecord>,
}

impl Unrecorded {
    fn is_empty(&self) -> bool {
        self.tick.is_none() && self.swapped.is_none() && self.journal.is_none()
    }
}

/// The flight supervisor: owns the control step and everything the flight
/// knows; see the module documentation for what it does.
pub struct Supervisor<'c> {
    config: &'c DaemonConfig,
    clock: Box<dyn Clock>,
    step: ControlStep,
    /// Guard counts of the steps swapped out.
    guard_before: GuardCounts,
    actions: Vec<Action>,
    /// Clock reads of the input being processed (for the journal).
    reads: Vec<Instant>,
    /// What the last decision left for the tick sink.
    unrecorded: Unrecorded,
    started: Instant,
    stale_after: Duration,
    deadline: f64,
    phase: Phase,
    vehicle_found: bool,
    vehicle_missing: bool,
    status: Option<VehicleStatus>,
    last_heartbeat: Option<Instant>,
    last_state: Option<Instant>,
    queue: Vec<Request>,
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
    fallback_window: FallbackWindow,
    engagements: u64,
    clock_faults: u64,
    out_of_order: u64,
    repeated_states: u64,
    /// The stamp of the last state answered and the controls sent for it.
    last_answer: Option<(u64, [f32; MAX_MOTORS])>,
    envelope_holds: u64,
    failsafe_after_ms: Option<f64>,
    last_warn: Option<Instant>,
    /// The last command's thrusts, N.
    last_thrusts: [f64; MAX_MOTORS],
    /// Consecutive low ESC reports per motor.
    motor_low: [u32; MAX_MOTORS],
}

/// Applies the daemon's settings to a step (the first, and each swapped in).
fn configure(step: &mut ControlStep, config: &DaemonConfig) {
    step.configure(&config.step_settings());
}

impl<'c> Supervisor<'c> {
    /// The settings it flies with.
    pub fn config(&self) -> &'c DaemonConfig {
        self.config
    }

    /// A supervisor for `config` (validated by the caller) flying `step`,
    /// reading time from `clock`; it starts waiting for the vehicle.
    pub fn new(config: &'c DaemonConfig, mut step: ControlStep, clock: Box<dyn Clock>) -> Self {
        configure(&mut step, config);
        info!(
            position_gain = ?step.position_gain().as_slice(),
            lead_s = ?step.feedforward_lead().as_slice(),
            tracking_preview = if !config.tracking_preview {
                "off (per-axis lead)"
            } else if step.tracking_preview().is_identified() {
                "identified"
            } else {
                "not identified (per-axis lead)"
            },
            periodic_correction = step
                .periodic_correction(config.trajectory)
                .is_some(),
            heading_offset_deg = step.feedforward().heading_offset().to_degrees(),
            quasi_static_map = step.feedforward().has_map(),
            feedforward = config.feedforward,
            vertical_law = ?step.vertical_law().map(|l| (l.k_p, l.k_d)),
            height_decoupling = config.height_decoupling,
            "control step ready"
        );
        let period = Duration::from_secs_f64(config.period_s());
        let started = clock.now();
        Supervisor {
            config,
            clock,
            step,
            guard_before: GuardCounts::default(),
            actions: Vec::with_capacity(8),
            reads: Vec::with_capacity(8),
            unrecorded: Unrecorded::default(),
            started,
            stale_after: period.mul_f64(config.stale_periods),
            deadline: config.deadline_s(),
            phase: Phase::WaitVehicle,
            vehicle_found: false,
            vehicle_missing: false,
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
            fallback_window: FallbackWindow::new(config.rate_hz, config.max_fallback_fraction),
            engagements: 0,
            clock_faults: 0,
            out_of_order: 0,
            repeated_states: 0,
            last_answer: None,
            envelope_holds: 0,
            failsafe_after_ms: None,
            last_warn: None,
            last_thrusts: [0.0; MAX_MOTORS],
            motor_low: [0; MAX_MOTORS],
        }
    }

    /// Where the flight is.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The control period the watchdog's [`Input::Tick`] should come at.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.config.period_s())
    }

    /// The step being flown.
    pub fn step(&self) -> &ControlStep {
        &self.step
    }

    /// The run is over: nothing more will be asked of the link.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// No vehicle was found within `wait_vehicle_s` (the run is over
    /// without a flight).
    pub fn vehicle_missing(&self) -> bool {
        self.vehicle_missing
    }

    /// What the run did, once it [`is_done`](Self::is_done); `link` is
    /// what the receiver counted.
    pub fn report(&self, link: LinkCounters) -> Option<RunReport> {
        if !self.done {
            return None;
        }
        let now = self.step.guard_counts();
        Some(RunReport {
            end: self.end.clone().unwrap_or(EndReason::Shutdown),
            handed_back: self.handed_back,
            ticks: self.ticks,
            offboard_ticks: self.offboard_ticks,
            offboard_s: self.offboard_s,
            guard: GuardCounts {
                net: now.net + self.guard_before.net,
                qp: now.qp + self.guard_before.qp,
                pinv: now.pinv + self.guard_before.pinv,
            },
            deadline_misses: self.deadline_misses,
            latency_us: Percentiles::of(&self.latencies.values),
            compute_us: Percentiles::of(&self.computes.values),
            link,
            swaps: self.swaps.clone(),
            engagements: self.engagements,
            clock_faults: self.clock_faults,
            out_of_order: self.out_of_order,
            repeated_states: self.repeated_states,
            envelope_holds: self.envelope_holds,
            failsafe_after_ms: self.failsafe_after_ms,
            failed_motors: self.step.failed_motors().to_vec(),
        })
    }

    /// Takes one input; returns what the link is to do, in order. Ticks
    /// flown are given to `sink`. (The daemon's loop uses [`decide`] and
    /// [`flush`] instead, so the sink's work comes after the send.)
    ///
    /// [`decide`]: Self::decide
    /// [`flush`]: Self::flush
    pub fn process(&mut self, input: Input, sink: &mut dyn TickSink) -> &[Action] {
        self.decide(input, sink.wants_journal());
        self.flush(sink);
        &self.actions
    }

    /// Takes one input; returns what the link is to do, in order. What the
    /// input leaves for a tick sink (the tick flown, a swap, the journal
    /// entry when `journal`) waits for [`flush`](Self::flush): recording
    /// never stands between a state and its setpoint.
    pub fn decide(&mut self, input: Input, journal: bool) -> &[Action] {
        debug_assert!(
            self.unrecorded.is_empty(),
            "decide called again before flush: a tick record would be lost"
        );
        self.actions.clear();
        self.reads.clear();
        self.unrecorded = Unrecorded {
            journal: journal.then(|| InputRecord::of(&input, self.started)),
            ..Unrecorded::default()
        };
        match input {
            Input::VehicleFound => self.vehicle_found(),
            Input::Heartbeat { status, received } => self.heartbeat(status, received),
            Input::State { state, received } => self.state(state, received),
            Input::Refused { corrupt, reason } => {
                if corrupt && self.phase.is_watched() {
                    self.failsafe(FailsafeReason::NonFiniteState(reason));
                }
            }
            Input::Ack {
                request,
                accepted,
                result,
            } => self.ack(request, accepted, &result),
            Input::Esc { first, rpm } => self.esc(first, rpm),
            Input::LinkFailed(e) => {
                warn!(error = %e, "link failed");
                self.failsafe(FailsafeReason::LinkLost);
            }
            Input::LinkClosed => self.failsafe(FailsafeReason::LinkLost),
            Input::Tick => self.watchdog(),
            Input::Shutdown => self.shutdown(),
            Input::Swap { bundle, validated } => match validated {
                Ok(step) => self.swap(bundle, *step),
                Err(e) => self.swap_refused(&bundle, e),
            },
        }
        &self.actions
    }

    /// Gives `sink` what the last [`decide`](Self::decide) left for it: the
    /// tick flown, the model swapped in, the journal entry. Once per
    /// decision, after its actions are applied.
    pub fn flush(&mut self, sink: &mut dyn TickSink) {
        let u = std::mem::take(&mut self.unrecorded);
        if let Some(tick) = &u.tick {
            sink.record(tick);
        }
        if let Some(bundle) = &u.swapped {
            sink.model_swapped(self.model, bundle);
        }
        if let Some(input) = u.journal {
            sink.journal(JournalEntry {
                input,
                clock_ns: self
                    .reads
                    .iter()
                    .map(|t| ns_since(self.started, *t))
                    .collect(),
                actions: self.actions.iter().map(ActionRecord::of).collect(),
            });
        }
    }

    /// The time now, kept for the journal.
    fn now(&mut self) -> Instant {
        let t = self.clock.now();
        self.reads.push(t);
        t
    }

    /// Whether a repeated warning may be logged now (at most once a second).
    fn warn_due(&mut self) -> bool {
        let now = self.now();
        let due = self
            .last_warn
            .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1));
        if due {
            self.last_warn = Some(now);
        }
        due
    }

    fn notify(&mut self, severity: Severity, text: impl Into<String>) {
        if self.vehicle_found {
            self.actions.push(Action::Notify(severity, text.into()));
        }
    }

    fn issue(&mut self, request: Request) {
        if self.vehicle_found {
            self.actions.push(Action::Request(request));
        }
        self.pending = Some(Pending {
            request,
            sent: self.now(),
            attempts: 1,
        });
    }

    fn next_queued(&mut self) {
        if self.queue.is_empty() {
            return;
        }
        let r = self.queue.remove(0);
        self.issue(r);
    }

    fn stream_interval_us(&self) -> f32 {
        (self.config.period_s() * 1e6) as f32
    }

    fn vehicle_found(&mut self) {
        if self.vehicle_found {
            return;
        }
        self.vehicle_found = true;
        self.last_heartbeat = Some(self.now());
        if self.phase != Phase::WaitVehicle {
            return;
        }
        self.phase = Phase::RequestStreams;
        let interval_us = self.stream_interval_us();
        // ESC telemetry first (for motor-failure detection; refused by
        // vehicles without it, which changes nothing else), the state last:
        // its refusal is what asks for the attitude + position pair.
        self.queue = vec![
            Request::Stream {
                message: Stream::Esc,
                interval_us: ESC_INTERVAL_US,
            },
            Request::Stream {
                message: Stream::Odometry,
                interval_us,
            },
        ];
        self.next_queued();
    }

    fn heartbeat(&mut self, s: VehicleStatus, at: Instant) {
        self.last_heartbeat = Some(at);
        self.status = Some(s);
        let in_offboard = s.mode == Px4Mode::Offboard && s.armed;
        match self.phase {
            Phase::Offboard if !in_offboard => self.left_offboard(s),
            Phase::Offboard => {}
            Phase::AwaitOperator if in_offboard && self.operator_out => self.operator_engaged(),
            _ if !in_offboard => self.operator_out = true,
            _ => {}
        }
    }

    /// The pilot switched into offboard (after having been out of it):
    /// control is taken here, at the vehicle's position and heading.
    fn operator_engaged(&mut self) {
        self.operator_out = false;
        self.phase = Phase::Offboard;
        let d = self
            .last_position
            .map_or(f64::INFINITY, |p| (p - self.centre).norm());
        if d > self.config.max_setpoint_distance_m {
            self.failsafe(FailsafeReason::SetpointTooFar(d));
            return;
        }
        self.begin_control();
        self.step.reset();
        info!(
            centre = ?self.centre.as_slice(),
            heading_deg = self.yaw_ref.to_degrees(),
            "the pilot switched to offboard: control taken"
        );
        self.notify(
            Severity::Info,
            "wrenchpilot: offboard control taken (pilot switch)",
        );
    }

    /// The flight clock, the engagement count and the fallback window
    /// start over (either engagement).
    fn begin_control(&mut self) {
        self.t0_usec = None;
        self.offboard_since = Some(self.now());
        self.engagements += 1;
        self.fallback_window.reset();
    }

    /// The vehicle left offboard (or was disarmed) while the daemon flew.
    fn left_offboard(&mut self, s: VehicleStatus) {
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
                self.notify(
                    Severity::Notice,
                    "wrenchpilot: pilot took over; switch to offboard to engage again",
                );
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
            if !sane && self.phase.has_control() {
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
            if sane && s.time_usec == prev && self.phase.has_control() {
                return true;
            }
        }
        self.last_stamp = Some(s.time_usec);
        self.last_state = Some(at);
        true
    }

    fn ack(&mut self, kind: RequestKind, ok: bool, result: &str) {
        let Some(p) = &self.pending else { return };
        if p.request.kind() != kind {
            return;
        }
        self.pending = None;
        match self.phase {
            Phase::RequestStreams => {
                if !ok && kind == RequestKind::Stream && self.queue.is_empty() {
                    info!(
                        result,
                        "ODOMETRY refused: asking for ATTITUDE_QUATERNION + LOCAL_POSITION_NED"
                    );
                    let interval_us = self.stream_interval_us();
                    self.queue = vec![
                        Request::Stream {
                            message: Stream::Attitude,
                            interval_us,
                        },
                        Request::Stream {
                            message: Stream::LocalPosition,
                            interval_us,
                        },
                    ];
                }
                if self.queue.is_empty() {
                    self.phase = Phase::WaitState;
                } else {
                    self.next_queued();
                }
            }
            Phase::Arming if ok => self.engage(),
            Phase::Engaging if ok => {
                info!("offboard engaged");
                self.phase = Phase::Offboard;
                self.begin_control();
                self.notify(Severity::Info, "wrenchpilot: offboard control engaged");
            }
            Phase::Arming | Phase::Engaging => {
                let what = if self.phase == Phase::Arming {
                    "arm"
                } else {
                    "offboard"
                };
                warn!(result, "{what} refused");
                self.hand_back(EndReason::CommandFailed(format!("{what}: {result}")));
            }
            Phase::HandingBack => {
                self.handed_back = ok;
                self.done = true;
            }
            _ => {}
        }
    }

    fn engage(&mut self) {
        self.phase = Phase::Engaging;
        self.issue(Request::Mode(Px4Mode::Offboard));
    }

    /// The state stream came up: hold here (or at the configured
    /// set-point) and start streaming. `false`: the flight ended instead.
    fn stream_up(&mut self, s: &VehicleEstimate, at: Instant) -> bool {
        self.centre = self.config.setpoint.map_or(s.position, Vector3::from);
        self.yaw_ref = crate::policy::heading(&s.attitude);
        self.step.reset();
        match self.config.engage {
            Engage::Auto => {
                let d = (s.position - self.centre).norm();
                if d > self.config.max_setpoint_distance_m {
                    self.failsafe(FailsafeReason::SetpointTooFar(d));
                    return false;
                }
                self.phase = Phase::Prestream;
                self.prestream_until = Some(at + Duration::from_millis(self.config.prestream_ms));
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
                if self.status.is_some() && !self.operator_out {
                    info!(
                        "the vehicle is in offboard already: it must be switched out and back in"
                    );
                }
                self.notify(
                    Severity::Info,
                    "wrenchpilot: ready; switch to offboard to engage",
                );
            }
        }
        true
    }

    fn state(&mut self, s: VehicleEstimate, at: Instant) {
        if !self.clock_ok(&s, at) {
            return;
        }
        if self.phase == Phase::WaitState && !self.stream_up(&s, at) {
            return;
        }
        if !self.phase.streams() {
            return;
        }
        if self.phase == Phase::AwaitOperator && self.status.is_none() {
            // No mode known yet (over uXRCE-DDS odometry can come before
            // the first vehicle_status): streaming could have a vehicle
            // already in offboard fly it unengaged. Not a hold: the next
            // status decides.
            debug!("no vehicle status yet: not streaming until the mode is known");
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
        if self.phase == Phase::Offboard
            && let Some((stamp, controls)) = self.last_answer
            && stamp == s.time_usec
        {
            // In control, the same sample again (a re-sent datagram, as a
            // lockstep vehicle sends when an answer is slow): the same
            // answer, not a second tick on one state. (Before, a frozen
            // vehicle's states all share a stamp and each is a tick.)
            self.repeated_states += 1;
            self.actions.push(Action::Motors {
                time_usec: stamp,
                controls,
            });
            return;
        }
        self.last_position = Some(s.position);
        let t = if self.phase == Phase::Offboard {
            let t0 = *self.t0_usec.get_or_insert(s.time_usec);
            s.time_usec.saturating_sub(t0) as f64 * 1e-6
        } else {
            -1.0
        };
        let trajectory: Trajectory = self.config.trajectory;
        let reference = if self.config.feedforward {
            let preview = if self.config.tracking_preview {
                self.step.tracking_preview()
            } else {
                self.step.lead_preview()
            };
            let ramp_s = self.config.trajectory_ramp_s;
            let mut r =
                trajectory.at_with_preview(&self.centre, t.max(0.0), ramp_s, preview, self.yaw_ref);
            if self.config.tracking_preview && self.config.periodic_correction {
                if let Some(c) = self.step.periodic_correction(trajectory) {
                    r.acceleration += c.acceleration(t.max(0.0), self.yaw_ref);
                }
            }
            r
        } else {
            trajectory.at(&self.centre, t.max(0.0), self.config.trajectory_ramp_s)
        }
        .with_yaw(self.yaw_ref);
        let envelope = if self.phase.has_control() {
            self.envelope
        } else {
            self.envelope
                .with_position_bound(self.config.max_setpoint_distance_m)
        };
        if let Err(breach) = envelope.check(&s, &reference) {
            if self.phase.has_control() {
                self.failsafe(FailsafeReason::Envelope(breach));
            } else {
                self.envelope_holds += 1;
                if self.warn_due() {
                    warn!(%breach, held = self.envelope_holds, "state outside the envelope: no setpoints streamed");
                }
            }
            return;
        }
        let begin = self.now();
        self.step.hold_integral(self.config.integral_held_at(t));
        let result = self.step.step(&s, &reference, begin.duration_since(at));
        let end = self.now();
        let compute = end.duration_since(begin).as_secs_f64();
        let command = match result {
            Ok(c) => c,
            Err(fault) => {
                self.fault(fault);
                return;
            }
        };
        self.last_thrusts = command.thrusts;
        self.last_answer = Some((s.time_usec, command.controls));
        self.actions.push(Action::Motors {
            time_usec: s.time_usec,
            controls: command.controls,
        });
        // State received → setpoint handed to the link (sent right after
        // this call returns).
        let latency = end.duration_since(at).as_secs_f64();
        self.ticks += 1;
        if command.decision.is_fallback() {
            let quiet = self
                .last_fallback_log
                .is_some_and(|l| end.duration_since(l) < Duration::from_secs(1));
            if !quiet {
                warn!(decision = command.decision.name(), counts = ?self.step.guard_counts(), "guard fell back to the QP");
                self.last_fallback_log = Some(end);
            }
        }
        self.unrecorded.tick = Some(TickRecord {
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
            if self.phase == Phase::Prestream && self.prestream_until.is_some_and(|u| end >= u) {
                let armed = self.status.is_some_and(|s| s.armed);
                if self.config.arm && !armed {
                    self.phase = Phase::Arming;
                    self.issue(Request::Arm);
                } else {
                    self.engage();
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
                self.failsafe(FailsafeReason::DeadlineOverrun);
                return;
            }
        } else {
            self.misses_in_row = 0;
        }
        if let Some((fallbacks, ticks)) = self.fallback_window.tick(command.decision) {
            self.failsafe(FailsafeReason::GuardFallbacks { fallbacks, ticks });
            return;
        }
        if let Some(d) = self.config.duration_s {
            // The vehicle clock, checked step by step; the companion's
            // monotonic clock as a backstop against a vehicle clock that
            // runs slow (lockstep simulation runs it fast, never slow).
            let backstop = self
                .offboard_since
                .is_some_and(|t0| end.duration_since(t0).as_secs_f64() > 2.0 * d + 5.0);
            if backstop {
                warn!(
                    offboard_s = t,
                    "duration reached on the companion's clock before the vehicle's: handing back"
                );
            }
            if t >= d || backstop {
                self.hand_back(EndReason::Completed);
            }
        }
    }

    /// ESC telemetry while flying: a motor that turns far slower than
    /// commanded for [`MOTOR_LOW_REPORTS`] reports is declared failed and
    /// allocated around from the next tick.
    fn esc(&mut self, first: u8, rpm: [i32; 4]) {
        if self.phase != Phase::Offboard {
            return;
        }
        for (j, r) in rpm.iter().enumerate() {
            let m = first as usize + j;
            if m >= self.step.motors() || self.step.failed_motors().contains(&m) {
                continue;
            }
            let commanded = self.last_thrusts[m];
            let measured = self.step.thrust_at_rpm(m, *r as f64);
            let checked = commanded >= MOTOR_CHECK_FROM * self.step.thrust_max()[m];
            if checked && measured < MOTOR_LOW_FRACTION * commanded {
                self.motor_low[m] += 1;
            } else {
                self.motor_low[m] = 0;
            }
            if self.motor_low[m] >= MOTOR_LOW_REPORTS {
                match self.step.fail_motor(m) {
                    Ok(()) => {
                        warn!(
                            motor = m + 1,
                            rpm = r,
                            commanded_n = commanded,
                            "motor failure: allocating around it through the QP expert"
                        );
                        self.notify(
                            Severity::Critical,
                            format!("wrenchpilot: motor {} failed, flying without it", m + 1),
                        );
                    }
                    Err(e) => {
                        self.failsafe(FailsafeReason::StepFault(format!(
                            "motor {} failed and cannot be allocated around: {e}",
                            m + 1
                        )));
                        return;
                    }
                }
            }
        }
    }

    /// A validated bundle replaces the running step between two ticks; the
    /// daemon's settings and the motors declared failed carry over.
    fn swap(&mut self, bundle: PathBuf, mut step: ControlStep) {
        configure(&mut step, self.config);
        for &m in self.step.failed_motors() {
            if let Err(e) = step.fail_motor(m) {
                warn!(motor = m + 1, error = %e, "failed motor not carried over the swap");
            }
        }
        let old = self.step.guard_counts();
        self.guard_before.net += old.net;
        self.guard_before.qp += old.qp;
        self.guard_before.pinv += old.pinv;
        self.step = step;
        self.model += 1;
        self.swaps.accepted += 1;
        info!(bundle = %bundle.display(), model = self.model, "model swapped in");
        let name = bundle.file_name().map_or_else(
            || bundle.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        self.notify(
            Severity::Notice,
            format!("wrenchpilot: model swapped to {name}"),
        );
        self.unrecorded.swapped = Some(bundle);
    }

    fn swap_refused(&mut self, bundle: &Path, error: String) {
        self.swaps.rejected += 1;
        warn!(bundle = %bundle.display(), %error, "model swap refused; the running bundle stays");
        self.notify(
            Severity::Warning,
            format!("wrenchpilot: swap refused: {error}"),
        );
        self.swaps.last_error = Some(error);
    }

    fn fault(&mut self, fault: StepFault) {
        let reason = match &fault {
            StepFault::NonFiniteState(f) => FailsafeReason::NonFiniteState(f.to_string()),
            other => FailsafeReason::StepFault(other.to_string()),
        };
        self.failsafe(reason);
    }

    fn watchdog(&mut self) {
        let now = self.now();
        if self.phase == Phase::WaitVehicle
            && now.duration_since(self.started).as_secs_f64() > self.config.wait_vehicle_s
        {
            self.vehicle_missing = true;
            self.done = true;
            return;
        }
        let timeout = Duration::from_millis(self.config.command_timeout_ms);
        if let Some(p) = &mut self.pending
            && now.duration_since(p.sent) > timeout
        {
            if p.attempts < self.config.command_attempts {
                p.attempts += 1;
                p.sent = now;
                let r = p.request;
                if self.vehicle_found {
                    self.actions.push(Action::Request(r));
                }
            } else {
                let request = p.request;
                self.pending = None;
                if self.phase == Phase::HandingBack {
                    warn!("hold mode never acknowledged");
                    self.done = true;
                } else {
                    warn!(?request, "command never acknowledged");
                    self.hand_back(EndReason::CommandFailed(format!(
                        "{}: no acknowledgement",
                        mavlink_name(request.kind())
                    )));
                }
                return;
            }
        }
        if matches!(self.phase, Phase::RequestStreams | Phase::WaitState)
            && let Some(t) = self.last_heartbeat
            && now.duration_since(t).as_secs_f64() > self.config.link_timeout_s
        {
            // Found, then silent before any state (over uXRCE-DDS: a
            // session whose status never comes, as under another
            // namespace): the run ends rather than waits unseen.
            self.failsafe_after_ms = Some(now.duration_since(t).as_secs_f64() * 1e3);
            self.failsafe(FailsafeReason::LinkLost);
            return;
        }
        if !self.phase.is_watched() {
            return;
        }
        if let Some(t) = self.last_state
            && now.duration_since(t) > self.stale_after
        {
            self.failsafe_after_ms = Some(now.duration_since(t).as_secs_f64() * 1e3);
            self.failsafe(FailsafeReason::StaleState);
        } else if let Some(t) = self.last_heartbeat
            && now.duration_since(t).as_secs_f64() > self.config.link_timeout_s
        {
            self.failsafe_after_ms = Some(now.duration_since(t).as_secs_f64() * 1e3);
            self.failsafe(FailsafeReason::LinkLost);
        }
    }

    fn failsafe(&mut self, reason: FailsafeReason) {
        if self.phase == Phase::HandingBack || self.done {
            return;
        }
        warn!(reason = %reason.text(), "FAILSAFE: stop commanding, hand back to the autopilot");
        self.notify(
            Severity::Critical,
            format!("wrenchpilot failsafe: {}", reason.text()),
        );
        self.hand_back(EndReason::Failsafe(reason));
    }

    fn shutdown(&mut self) {
        if self.phase.streams() {
            self.hand_back(EndReason::Shutdown);
        } else if self.phase != Phase::HandingBack {
            self.end = Some(EndReason::Shutdown);
            self.done = true;
        }
    }

    fn hand_back(&mut self, reason: EndReason) {
        if self.phase == Phase::HandingBack {
            return;
        }
        let had_control = self.phase.has_control();
        self.end = Some(reason);
        self.phase = Phase::HandingBack;
        self.queue.clear();
        if !self.vehicle_found || !had_control {
            self.done = true;
            return;
        }
        info!("handing control back to the autopilot (AUTO.LOITER)");
        self.notify(Severity::Notice, "wrenchpilot: control handed back (hold)");
        self.issue(Request::Mode(Px4Mode::Hold));
    }
}

/// The MAVLink command a request kind is sent as (the name reports have
/// always used).
fn mavlink_name(kind: RequestKind) -> &'static str {
    match kind {
        RequestKind::Stream => "MAV_CMD_SET_MESSAGE_INTERVAL",
        RequestKind::Arm => "MAV_CMD_COMPONENT_ARM_DISARM",
        RequestKind::Mode => "MAV_CMD_DO_SET_MODE",
    }
}
