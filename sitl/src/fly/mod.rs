//! `wrenchpilot-sitl fly`: the main job. Starts the simulated vehicle and
//! the daemon as two tasks talking real MAVLink 2 over loopback UDP, flies
//! a scenario, and reports what a flight test reports.
//!
//! The vehicle starts hovering in hold at the origin. Scenarios (the
//! daemon's reference, ENU):
//! - `hover`: hold the position where offboard began, 10 s;
//! - `step`: the set-point (1, −1, 0.5) m, 10 s;
//! - `lissajous`: the 5.5 s figure eight around the start, two loops (11 s).
//!
//! Errors are the *true* position (the plant's, not the noisy estimate)
//! against the reference at the same vehicle time. Tracking error: every
//! offboard tick from 1 s on (the first second is the engagement
//! transient). Steady-state error: the mean over the last 3 s.

pub mod bench;
pub mod reliability;
pub mod soak;
pub mod tamper;

use std::net::{SocketAddr, UdpSocket as StdUdpSocket};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;
use tokio::sync::watch;
use wrenchpilot::Airframe;
use wrenchpilot::daemon::{
    DaemonConfig, DaemonControl, EndReason, JournalEntry, McapRecorder, ModelSwap, Percentiles,
    Phase, RecordMeta, RunReport, TickRecord, TickSink, Trajectory, record_file, run,
    validate_bundle_for,
};
use wrenchpilot::link::{Peer, Signing, SigningKey, udp_halves};

use crate::plant::Fidelity;
use crate::report::{PlotSpec, Series, panel_plot};
use crate::serve::{
    FaultProxy, LinkFaults, Pacing, ProxyCounts, SimVehicle, TruthSample, VehicleConfig, serve,
};

/// Why a flight could not be flown.
#[derive(Debug, thiserror::Error)]
pub enum FlyError {
    /// The airframe file.
    #[error(transparent)]
    Airframe(#[from] wrenchpilot::AirframeError),
    /// The bundle failed validation.
    #[error(transparent)]
    Validation(#[from] wrenchpilot::daemon::ValidationError),
    /// The plant.
    #[error(transparent)]
    Plant(#[from] crate::plant::PlantError),
    /// Sockets.
    #[error("loopback UDP: {0}")]
    Io(#[from] std::io::Error),
    /// The daemon did not fly.
    #[error(transparent)]
    Daemon(#[from] wrenchpilot::daemon::RunError),
    /// The vehicle task panicked.
    #[error("vehicle task: {0}")]
    Task(String),
    /// The plot.
    #[error(transparent)]
    Plot(#[from] crate::report::PlotError),
    /// The flight record.
    #[error(transparent)]
    Record(#[from] wrenchpilot::daemon::RecordError),
    /// Options that do not go together.
    #[error("{0}")]
    Options(String),
}

/// How the daemon and the plant talk.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// MAVLink 2 (SET_ACTUATOR_CONTROL_TARGET: our plant, PX4 ≤ 1.13).
    #[default]
    Mavlink,
    /// uXRCE-DDS (`actuator_motors`: PX4 ≥ 1.15), the plant playing PX4's
    /// client (1.16's names unless [`FlyOptions::px4_version`] says
    /// otherwise) and the daemon its agent.
    Xrce,
}

/// A flight scenario.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scenario {
    /// Hold where offboard began.
    Hover,
    /// Fly to (1, −1, 0.5) m and hold.
    Step,
    /// The figure eight.
    Lissajous,
}

impl Scenario {
    /// The CLI name.
    pub const fn name(self) -> &'static str {
        match self {
            Scenario::Hover => "hover",
            Scenario::Step => "step",
            Scenario::Lissajous => "lissajous",
        }
    }

    /// Default length of the offboard part, s.
    pub fn duration_s(self) -> f64 {
        match self {
            Scenario::Hover | Scenario::Step => 10.0,
            Scenario::Lissajous => 2.0 * wrenchpilot::daemon::LISSAJOUS_PERIOD_S,
        }
    }
}

impl std::str::FromStr for Scenario {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "hover" => Ok(Scenario::Hover),
            "step" => Ok(Scenario::Step),
            "lissajous" => Ok(Scenario::Lissajous),
            _ => Err(format!(
                "unknown scenario `{s}` (expected hover, step or lissajous)"
            )),
        }
    }
}

/// The set-point of the step scenario, m ENU.
pub const STEP_SETPOINT: [f64; 3] = [1.0, -1.0, 0.5];
/// Staleness allowed in lockstep flights, s (wall clock).
pub const LOCKSTEP_STALE_S: f64 = 0.2;
/// Tracking error counts from this time after engagement, s.
pub const TRACKING_FROM_S: f64 = 1.0;
/// The steady-state error averages this final window, s.
pub const STEADY_WINDOW_S: f64 = 3.0;

/// What to fly.
#[derive(Clone, Debug)]
pub struct FlyOptions {
    /// Airframe file.
    pub airframe: PathBuf,
    /// Bundle directory.
    pub models: PathBuf,
    /// Scenario.
    pub scenario: Scenario,
    /// Pacing of the vehicle.
    pub pacing: Pacing,
    /// Offboard time, s (default: the scenario's).
    pub duration_s: Option<f64>,
    /// Daemon settings (link, setpoint, trajectory and duration are set
    /// from the scenario).
    pub daemon: DaemonConfig,
    /// Vehicle settings (fidelity, rate, faults…).
    pub vehicle: VehicleConfig,
    /// Record every tick to this MCAP file as the flight goes (created
    /// before the flight: it must not exist; a directory gets a new file).
    pub record: Option<PathBuf>,
    /// Damage the link through a [`FaultProxy`] between the two.
    pub link_faults: Option<LinkFaults>,
    /// The vehicle's MAVLink 2 signing key file (the daemon's is
    /// `daemon.signing_key`; a flight normally gives both the same one).
    pub vehicle_signing_key: Option<PathBuf>,
    /// Keep every tick in memory for the report (off for soak runs, whose
    /// ticks go to the record only; the report's errors are then NaN).
    pub keep_ticks: bool,
    /// MAVLink or uXRCE-DDS.
    pub transport: Transport,
    /// Over uXRCE-DDS: the PX4 version whose topic names and
    /// `vehicle_status` size the plant's client uses.
    pub px4_version: wrenchpilot::xrce::Px4Version,
    /// Over uXRCE-DDS: the namespace the plant's client puts its topics
    /// under (`uxrce_dds_client -n`).
    pub px4_namespace: Option<String>,
    /// Over uXRCE-DDS: whether the plant's client syncs its clock first
    /// (PX4's `UXRCE_DDS_SYNCT`).
    pub px4_time_sync: bool,
}

impl FlyOptions {
    /// The shipped quadrotor, high fidelity, lockstep.
    pub fn new(airframe: &Path, models: &Path, scenario: Scenario) -> Self {
        FlyOptions {
            airframe: airframe.to_path_buf(),
            models: models.to_path_buf(),
            scenario,
            pacing: Pacing::Lockstep,
            duration_s: None,
            // SITL: the daemon engages by itself (a real vehicle's default
            // is the pilot's switch).
            daemon: DaemonConfig {
                engage: wrenchpilot::daemon::Engage::Auto,
                ..DaemonConfig::default()
            },
            vehicle: VehicleConfig {
                fidelity: Fidelity::High,
                ..VehicleConfig::default()
            },
            record: None,
            link_faults: None,
            vehicle_signing_key: None,
            keep_ticks: true,
            transport: Transport::Mavlink,
            px4_version: wrenchpilot::xrce::PX4_V1_16,
            px4_namespace: None,
            px4_time_sync: true,
        }
    }
}

/// The flight's numbers (`--json` prints this).
#[derive(Clone, Debug, Serialize)]
pub struct FlyReport {
    /// Scenario name.
    pub scenario: String,
    /// Mean position error over the last 3 s, m.
    pub steady_state_error: f64,
    /// Mean position error from 1 s on, m.
    pub tracking_error_mean: f64,
    /// Largest position error from 1 s on, m.
    pub tracking_error_max: f64,
    /// Largest height error `|z − z_ref|` from 1 s on, m.
    pub height_error_max: f64,
    /// Mean heading of the true attitude minus the reference heading over
    /// the last 3 s, degrees (wrapped to ±180).
    pub heading_offset_deg: f64,
    /// RMS of the true roll and pitch body rates at the ticks of the last
    /// 3 s, rad/s: a few tenths in a steady hover; a limit cycle (more
    /// latency than the net tolerates) shows as rad/s with the motors
    /// swinging end to end.
    pub tilt_rate_rms: f64,
    /// The vehicle's added transport delay of the motor commands, ms
    /// (`fly --command-delay`).
    pub command_delay_ms: f64,
    /// Ticks on which the guard replaced the allocation net.
    pub guard_fallbacks: u64,
    /// State frame received → setpoint frame sent, µs.
    pub latency_us: Percentiles,
    /// The control step alone, µs.
    pub compute_us: Percentiles,
    /// Offboard time flown, s.
    pub flight_s: f64,
    /// Wall time of the whole run (handshake included), s.
    pub wall_s: f64,
    /// Offboard time over wall time.
    pub realtime_factor: f64,
    /// Late ticks.
    pub deadline_misses: u64,
    /// Why the flight ended.
    pub end: EndReason,
    /// Whether the vehicle acknowledged the hand-back.
    pub handed_back: bool,
    /// `lockstep` or `realtime`.
    pub pacing: String,
    /// `mavlink` or `xrce`.
    pub transport: String,
    /// Plant fidelity.
    pub fidelity: String,
    /// The daemon's full report.
    pub daemon: RunReport,
    /// Frames the vehicle's link layer dropped, by reason.
    pub vehicle_link_drops: std::collections::BTreeMap<String, u64>,
}

/// Everything a flight produced.
pub struct Flight {
    /// The numbers.
    pub report: FlyReport,
    /// Every daemon tick.
    pub ticks: Vec<TickRecord>,
    /// Every physics step of the vehicle.
    pub truth: Vec<TruthSample>,
    /// What the fault proxy did (to the daemon, to the vehicle), if one ran.
    pub proxy: Option<[ProxyCounts; 2]>,
    /// Ticks written to the record and dropped, if one was written.
    pub recorded: Option<(u64, u64)>,
}

/// A loopback UDP address nobody is using right now.
pub fn free_loopback() -> Result<SocketAddr, FlyError> {
    let s = StdUdpSocket::bind("127.0.0.1:0")?;
    Ok(s.local_addr()?)
}

/// Flies the scenario (needs a tokio runtime with at least 2 workers for
/// honest latencies; works on 1).
pub async fn fly(opts: &FlyOptions) -> Result<Flight, FlyError> {
    let (_keep, shutdown) = watch::channel(false);
    fly_until(opts, shutdown).await
}

/// [`fly`] on a runtime of its own (two workers, as the daemon runs), for
/// callers that are not async.
pub fn fly_blocking(opts: &FlyOptions) -> Result<Flight, FlyError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(fly(opts))
}

/// [`fly`], handing back early when `shutdown` turns true (what SIGINT
/// does to `wrenchpilot run`).
pub async fn fly_until(
    opts: &FlyOptions,
    shutdown: watch::Receiver<bool>,
) -> Result<Flight, FlyError> {
    fly_with(opts, shutdown, None).await
}

/// [`fly_until`], also swapping to each bundle directory sent on `swaps`
/// (validated first; a bad one is refused and the flight goes on).
pub async fn fly_with(
    opts: &FlyOptions,
    shutdown: watch::Receiver<bool>,
    swaps: Option<tokio::sync::mpsc::Receiver<PathBuf>>,
) -> Result<Flight, FlyError> {
    let airframe = Airframe::load(&opts.airframe)?;
    let daemon_addr = free_loopback()?;
    let duration = opts.duration_s.unwrap_or(opts.scenario.duration_s());
    let mut config = opts.daemon.clone();
    config.link = Some(match opts.transport {
        Transport::Mavlink => format!("udpin:{daemon_addr}"),
        Transport::Xrce => format!("xrce-udp:{daemon_addr}"),
    });
    if opts.transport == Transport::Xrce {
        if opts.vehicle_signing_key.is_some() {
            return Err(FlyError::Options(
                "signing is MAVLink's: not with --transport xrce".into(),
            ));
        }
        if let Some(f) = &opts.link_faults {
            if f.attack {
                return Err(FlyError::Options(
                    "the attacker forges MAVLink frames: not with --transport xrce".into(),
                ));
            }
            if f.corrupt > 0.0 {
                return Err(FlyError::Options(
                    "corrupted datagrams: uXRCE-DDS over UDP has no checksum of its own and \
                     relies on UDP's, which drops a damaged datagram before it arrives (model \
                     that as a drop); not with --transport xrce"
                        .into(),
                ));
            }
        }
    }
    config.duration_s = Some(duration);
    config.trajectory = match opts.scenario {
        Scenario::Lissajous => Trajectory::Lissajous,
        _ => Trajectory::Hover,
    };
    config.setpoint = match opts.scenario {
        Scenario::Step => Some(STEP_SETPOINT),
        _ => None,
    };
    config.rate_hz = match (opts.transport, opts.pacing) {
        // PX4's bridge publishes vehicle_odometry at most at 100 Hz: the
        // control rate (staleness and deadlines) is that rate.
        (Transport::Xrce, Pacing::RealTime) => opts
            .vehicle
            .rate_hz
            .min(wrenchpilot::daemon::PX4_ODOMETRY_HZ),
        _ => opts.vehicle.rate_hz,
    };
    // With the trajectory and the rate the daemon flies.
    let (step, _) = validate_bundle_for(&airframe, &opts.models, &config)?;
    if opts.pacing == Pacing::Lockstep {
        // In lockstep the vehicle's time stands still while either end is
        // descheduled, so wall-clock staleness says nothing about the
        // flight: allow a busy machine 200 ms (a stopped stream still
        // trips it).
        config.stale_periods = config.stale_periods.max(LOCKSTEP_STALE_S * config.rate_hz);
        // For the same reason a tick is late only past the same 200 ms,
        // unless a deadline was set explicitly (the deadline test sets one).
        if config.deadline_us.is_none() {
            config.deadline_us = Some(LOCKSTEP_STALE_S * 1e6);
        }
    }

    // The record file first: an unwritable path fails before the flight.
    let recorder = match &opts.record {
        Some(path) => Some(McapRecorder::create(
            &record_file(path),
            &RecordMeta {
                airframe: airframe.name.clone(),
                bundle: opts.models.display().to_string(),
                step: config.step_settings(),
                daemon: Some(config.clone()),
            },
        )?),
        None => None,
    };
    let vehicle = SimVehicle::new(&airframe, opts.vehicle.clone())?;
    let vehicle_signing = match &opts.vehicle_signing_key {
        Some(path) => {
            let (key, stored) =
                SigningKey::load(path).map_err(wrenchpilot::daemon::RunError::from)?;
            Some(Signing::new(key, 0, None, stored).map_err(wrenchpilot::daemon::RunError::from)?)
        }
        None => None,
    };
    let socket = tokio::net::UdpSocket::bind("127.0.0.1:0").await?;
    let (stop_vehicle, stop_rx) = watch::channel(false);
    // Datagrams go through the fault proxy when there is one, either way.
    let proxy = match opts.link_faults {
        Some(f) => Some(FaultProxy::start(daemon_addr, f).await?),
        None => None,
    };
    let vehicle_sends_to = proxy.as_ref().map_or(daemon_addr, |p| p.vehicle_side);
    let vehicle_task = match opts.transport {
        Transport::Xrce => tokio::spawn(crate::serve::serve_xrce(
            vehicle,
            opts.pacing,
            wrenchpilot::xrce::XrcePort::udp(socket, Some(vehicle_sends_to)),
            crate::serve::Px4Client {
                version: opts.px4_version,
                namespace: opts.px4_namespace.clone(),
                time_sync: opts.px4_time_sync,
            },
            stop_rx,
        )),
        Transport::Mavlink => {
            let (rx, tx, peer) = udp_halves(Arc::new(socket), Some(Peer::Udp(vehicle_sends_to)));
            tokio::spawn(serve(
                vehicle,
                opts.pacing,
                rx,
                tx,
                peer,
                vehicle_signing,
                stop_rx,
            ))
        }
    };
    finish_flight(
        opts,
        &airframe,
        step,
        config,
        duration,
        shutdown,
        swaps,
        recorder,
        stop_vehicle,
        vehicle_task,
        proxy,
    )
    .await
}

/// Flies the daemon against the vehicle task already serving, then stops
/// it and reports.
#[allow(clippy::too_many_arguments)]
async fn finish_flight(
    opts: &FlyOptions,
    airframe: &Airframe,
    step: wrenchpilot::daemon::ControlStep,
    config: DaemonConfig,
    duration: f64,
    shutdown: watch::Receiver<bool>,
    swaps: Option<tokio::sync::mpsc::Receiver<PathBuf>>,
    mut recorder: Option<McapRecorder>,
    stop_vehicle: watch::Sender<bool>,
    vehicle_task: tokio::task::JoinHandle<SimVehicle>,
    proxy: Option<FaultProxy>,
) -> Result<Flight, FlyError> {
    let started = Instant::now();
    let mut ticks: Vec<TickRecord> = if opts.keep_ticks {
        Vec::with_capacity(((duration * config.rate_hz) as usize).min(1 << 22) + 4096)
    } else {
        Vec::new()
    };
    let control = DaemonControl {
        shutdown,
        swap: swaps.map(|requests| ModelSwap {
            airframe: Arc::new(airframe.clone()),
            requests,
        }),
    };
    let result = run(
        &config,
        step,
        control,
        &mut Tee {
            ticks: &mut ticks,
            keep: opts.keep_ticks,
            recorder: recorder.as_mut(),
            // Lockstep time waits for the writer; real time never does.
            wait: opts.pacing == Pacing::Lockstep,
        },
    )
    .await;
    let recorded = match recorder {
        Some(r) => Some(r.finish()?),
        None => None,
    };
    let wall_s = started.elapsed().as_secs_f64();
    // Let the vehicle answer the hand-back, then stop it.
    let _ = stop_vehicle.send(true);
    let mut vehicle = vehicle_task
        .await
        .map_err(|e| FlyError::Task(e.to_string()))?;
    let proxy = match proxy {
        Some(p) => Some(p.stop().await),
        None => None,
    };
    let daemon = result?;
    let truth = vehicle.take_truth();
    let mut report = summarize(opts, &ticks, &truth, daemon, wall_s);
    report.vehicle_link_drops = vehicle.link_drops().clone();
    Ok(Flight {
        report,
        ticks,
        truth,
        proxy,
        recorded,
    })
}

/// The flight's ticks kept in memory and, with a record, streamed to it.
struct Tee<'a> {
    ticks: &'a mut Vec<TickRecord>,
    keep: bool,
    recorder: Option<&'a mut McapRecorder>,
    wait: bool,
}

impl TickSink for Tee<'_> {
    fn record(&mut self, tick: &TickRecord) {
        if self.keep {
            self.ticks.push(*tick);
        }
        match self.recorder.as_deref_mut() {
            Some(r) if self.wait => r.record_waiting(tick),
            Some(r) => r.record(tick),
            None => {}
        }
    }

    fn model_swapped(&mut self, model: u32, bundle: &Path) {
        if let Some(r) = self.recorder.as_deref_mut() {
            r.model_swapped(model, bundle);
        }
    }

    fn wants_journal(&self) -> bool {
        self.recorder.as_deref().is_some_and(|r| r.wants_journal())
    }

    fn journal(&mut self, entry: JournalEntry) {
        match self.recorder.as_deref_mut() {
            Some(r) if self.wait => r.journal_waiting(entry),
            Some(r) => r.journal(entry),
            None => {}
        }
    }
}

fn summarize(
    opts: &FlyOptions,
    ticks: &[TickRecord],
    truth: &[TruthSample],
    daemon: RunReport,
    wall_s: f64,
) -> FlyReport {
    let errors = tracking_errors(ticks, truth);
    let height_error_max = position_errors(ticks, truth)
        .iter()
        .filter(|(t, _)| *t >= TRACKING_FROM_S)
        .map(|(_, e)| e.z.abs())
        .fold(f64::NAN, f64::max);
    let flight_s = daemon.offboard_s;
    let heading_offsets = heading_errors(ticks, truth);
    let heading_offset_deg = {
        let last: Vec<f64> = heading_offsets
            .iter()
            .filter(|(t, _)| *t >= flight_s - STEADY_WINDOW_S)
            .map(|(_, e)| e.to_degrees())
            .collect();
        if last.is_empty() {
            f64::NAN
        } else {
            last.iter().sum::<f64>() / last.len() as f64
        }
    };
    let tilt_rates: Vec<f64> = offboard_truth(ticks, truth)
        .into_iter()
        .filter(|(k, _)| k.t >= flight_s - STEADY_WINDOW_S)
        .map(|(_, s)| s.state.body_rates.xy().norm_squared())
        .collect();
    let tracked: Vec<f64> = errors
        .iter()
        .filter(|(t, _)| *t >= TRACKING_FROM_S)
        .map(|(_, e)| *e)
        .collect();
    let steady: Vec<f64> = errors
        .iter()
        .filter(|(t, _)| *t >= flight_s - STEADY_WINDOW_S)
        .map(|(_, e)| *e)
        .collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    FlyReport {
        scenario: opts.scenario.name().into(),
        steady_state_error: mean(&steady),
        tracking_error_mean: mean(&tracked),
        tracking_error_max: tracked.iter().copied().fold(f64::NAN, f64::max),
        height_error_max,
        heading_offset_deg,
        tilt_rate_rms: mean(&tilt_rates).sqrt(),
        command_delay_ms: opts.vehicle.command_delay_s * 1e3,
        guard_fallbacks: daemon.guard.fallbacks(),
        latency_us: daemon.latency_us,
        compute_us: daemon.compute_us,
        flight_s,
        wall_s,
        realtime_factor: flight_s / wall_s,
        deadline_misses: daemon.deadline_misses,
        end: daemon.end.clone(),
        handed_back: daemon.handed_back,
        pacing: match opts.pacing {
            Pacing::Lockstep => "lockstep".into(),
            Pacing::RealTime => "realtime".into(),
        },
        transport: match opts.transport {
            Transport::Mavlink => "mavlink".into(),
            Transport::Xrce => "xrce".into(),
        },
        fidelity: opts.vehicle.fidelity.name().into(),
        daemon,
        vehicle_link_drops: Default::default(),
    }
}

/// `(t, ‖p_true − p_ref‖)` for every offboard tick whose state time has a
/// truth sample.
pub fn tracking_errors(ticks: &[TickRecord], truth: &[TruthSample]) -> Vec<(f64, f64)> {
    position_errors(ticks, truth)
        .into_iter()
        .map(|(t, e)| (t, e.norm()))
        .collect()
}

/// Every offboard tick with the true state the vehicle was in when the
/// tick's state was measured.
fn offboard_truth<'a>(
    ticks: &'a [TickRecord],
    truth: &'a [TruthSample],
) -> Vec<(&'a TickRecord, &'a TruthSample)> {
    let by_time: std::collections::HashMap<u64, &TruthSample> =
        truth.iter().map(|s| (s.time_usec, s)).collect();
    ticks
        .iter()
        .filter(|k| k.phase == Phase::Offboard)
        .filter_map(|k| Some((k, *by_time.get(&k.state.time_usec)?)))
        .collect()
}

/// The true heading minus the reference heading, rad wrapped to ±π, at
/// every offboard tick (time since offboard, s).
pub fn heading_errors(ticks: &[TickRecord], truth: &[TruthSample]) -> Vec<(f64, f64)> {
    offboard_truth(ticks, truth)
        .into_iter()
        .map(|(k, s)| {
            let e = wrenchpilot::policy::heading(&s.state.attitude) - k.reference.yaw;
            let e =
                (e + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            (k.t, e)
        })
        .collect()
}

/// The true position minus the reference, m ENU, at every offboard tick
/// (time since offboard, s).
pub fn position_errors(
    ticks: &[TickRecord],
    truth: &[TruthSample],
) -> Vec<(f64, nalgebra::Vector3<f64>)> {
    offboard_truth(ticks, truth)
        .into_iter()
        .map(|(k, s)| (k.t, s.state.position - k.reference.position))
        .collect()
}

/// Writes the flight plot: reference vs. flown path (top view), position
/// error over time, and per-motor thrusts.
pub fn plot(path: &Path, flight: &Flight, rotors: usize) -> Result<(), FlyError> {
    let by_time: std::collections::HashMap<u64, &TruthSample> =
        flight.truth.iter().map(|s| (s.time_usec, s)).collect();
    let off: Vec<&TickRecord> = flight
        .ticks
        .iter()
        .filter(|k| k.phase == Phase::Offboard)
        .collect();
    let reference: Vec<(f64, f64)> = off
        .iter()
        .map(|k| (k.reference.position.x, k.reference.position.y))
        .collect();
    let flown: Vec<(f64, f64)> = off
        .iter()
        .filter_map(|k| by_time.get(&k.state.time_usec))
        .map(|s| (s.state.position.x, s.state.position.y))
        .collect();
    let errors = tracking_errors(&flight.ticks, &flight.truth);
    let z_ref: Vec<(f64, f64)> = off.iter().map(|k| (k.t, k.reference.position.z)).collect();
    let z: Vec<(f64, f64)> = off
        .iter()
        .filter_map(|k| {
            by_time
                .get(&k.state.time_usec)
                .map(|s| (k.t, s.state.position.z))
        })
        .collect();
    let names: Vec<String> = (1..=rotors).map(|i| format!("motor {i}")).collect();
    let thrusts: Vec<Vec<(f64, f64)>> = (0..rotors)
        .map(|i| {
            off.iter()
                .filter_map(|k| by_time.get(&k.state.time_usec).map(|s| (k.t, s.thrusts[i])))
                .collect()
        })
        .collect();
    let title = format!("{} — top view", flight.report.scenario);
    let panels = vec![
        (
            PlotSpec {
                title: &title,
                x_label: "x (m, east)",
                y_label: "y (m, north)",
                log_y: false,
            },
            vec![
                Series {
                    label: "reference",
                    points: &reference,
                },
                Series {
                    label: "flown (true)",
                    points: &flown,
                },
            ],
        ),
        (
            PlotSpec {
                title: "position error and height",
                x_label: "t (s)",
                y_label: "m",
                log_y: false,
            },
            vec![
                Series {
                    label: "|p - p_ref|",
                    points: &errors,
                },
                Series {
                    label: "z reference",
                    points: &z_ref,
                },
                Series {
                    label: "z flown",
                    points: &z,
                },
            ],
        ),
        (
            PlotSpec {
                title: "rotor thrusts",
                x_label: "t (s)",
                y_label: "N",
                log_y: false,
            },
            names
                .iter()
                .zip(&thrusts)
                .map(|(n, p)| Series {
                    label: n,
                    points: p,
                })
                .collect(),
        ),
    ];
    panel_plot(path, (1800, 560), &panels)?;
    Ok(())
}
