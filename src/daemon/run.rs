//! `wrenchpilot run`: the daemon's tasks around the flight supervisor.
//!
//! Every decision is the [`Supervisor`]'s (phases, engagement, failsafes,
//! swaps, hand-back: see its module); the loop here only moves inputs and
//! actions: it feeds each input of the vehicle link's [`StateSource`], each
//! watchdog tick (every control period, polled first so a flood of inputs
//! cannot starve it), each finished swap validation and the shutdown
//! request to [`Supervisor::process`], and gives the actions it returns to
//! the link's [`MotorSink`] at once, so nothing sits between a state and
//! the motors.

use std::io;
use std::path::PathBuf;
use std::sync::Arc;

use tokio::sync::{mpsc, watch};
use tracing::{info, warn};

use crate::Airframe;
use crate::link::LinkAddress;

use super::clock::MonotonicClock;
use super::config::DaemonConfig;
use super::mavlink_link::open_mavlink;
use super::report::RunReport;
use super::step::ControlStep;
use super::supervisor::{Input, Supervisor};
use super::tick::TickSink;
use super::validate::validate_bundle_for;
use super::vehicle_link::{MotorSink, StateSource};
use super::xrce_link::open_xrce;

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
    #[error(
        "no autopilot heard on {address} within {seconds} s (MAVLink: no PX4 HEARTBEAT; \
         uXRCE-DDS: no vehicle_status)"
    )]
    NoVehicle {
        /// The address.
        address: String,
        /// How long we waited.
        seconds: f64,
    },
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

/// Flies `step` on the vehicle at the configured link until the flight ends.
pub async fn run(
    config: &DaemonConfig,
    step: ControlStep,
    control: DaemonControl,
    sink: &mut dyn TickSink,
) -> Result<RunReport, RunError> {
    config.validate()?;
    let address: LinkAddress = config
        .link
        .as_deref()
        .unwrap_or("udpin:0.0.0.0:14540")
        .parse()?;
    let supervisor = Supervisor::new(config, step, Box::new(MonotonicClock));
    let report = match address {
        LinkAddress::XrceUdp(_) | LinkAddress::XrceSerial { .. } => {
            let (source, motors) = open_xrce(config, &address).await?;
            info!(link = %address, "uXRCE-DDS agent listening: waiting for PX4's session");
            if config.rate_hz > PX4_ODOMETRY_HZ {
                warn!(
                    rate_hz = config.rate_hz,
                    stale_ms = 1e3 * config.stale_periods / config.rate_hz,
                    "PX4's bridge publishes vehicle_odometry at most at 100 Hz: staleness and \
                     deadlines are measured in periods of rate_hz, so --rate 100 matches PX4"
                );
            }
            run_on_link(supervisor, source, motors, control, sink).await
        }
        _ => {
            let (source, motors) = open_mavlink(config, &address).await?;
            info!(link = %address, "waiting for the vehicle's heartbeat");
            run_on_link(supervisor, source, motors, control, sink).await
        }
    };
    report.ok_or_else(|| RunError::NoVehicle {
        address: address.to_string(),
        seconds: config.wait_vehicle_s,
    })
}

/// The most PX4's uXRCE-DDS bridge publishes `vehicle_odometry` at, Hz
/// (`docs/px4_xrce.md` §3.2).
pub const PX4_ODOMETRY_HZ: f64 = 100.0;

/// Drives `supervisor` with the inputs of `source`, its watchdog ticks,
/// the caller's shutdown and swap requests, and applies its actions to
/// `motors` at once, until it is done. `None`: no vehicle was found within
/// `wait_vehicle_s`.
pub async fn run_on_link<S: StateSource, M: MotorSink>(
    mut supervisor: Supervisor<'_>,
    mut source: S,
    mut motors: M,
    mut control: DaemonControl,
    sink: &mut dyn TickSink,
) -> Option<RunReport> {
    // A persistent timer polled first: a flood of inputs cannot starve the
    // watchdog.
    let mut watchdog = tokio::time::interval(supervisor.period());
    watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut shutdown_seen = false;
    let (swap_airframe, mut swap_requests) = match control.swap.take() {
        Some(ModelSwap { airframe, requests }) => (Some(airframe), Some(requests)),
        None => (None, None),
    };
    let (swap_done_tx, mut swap_done) =
        mpsc::channel::<(PathBuf, Result<Box<ControlStep>, String>)>(4);
    let swap_config = supervisor.config().clone();
    loop {
        let input = tokio::select! {
            biased;
            Some((bundle, validated)) = swap_done.recv() => Input::Swap { bundle, validated },
            Some(path) = next_request(&mut swap_requests) => {
                if let Some(af) = swap_airframe.clone() {
                    info!(bundle = %path.display(), "model swap requested: validating");
                    let tx = swap_done_tx.clone();
                    let config = swap_config.clone();
                    tokio::task::spawn_blocking(move || {
                        lower_this_threads_priority();
                        let r = validate_bundle_for(&af, &path, &config)
                            .map(|(s, _)| Box::new(s))
                            .map_err(|e| e.to_string());
                        let _ = tx.blocking_send((path, r));
                    });
                }
                continue;
            }
            changed = control.shutdown.changed(), if !shutdown_seen => {
                // A dropped sender is no request: only `true` is.
                if changed.is_err() {
                    shutdown_seen = true;
                    continue;
                }
                if !*control.shutdown.borrow() {
                    continue;
                }
                shutdown_seen = true;
                Input::Shutdown
            }
            _ = watchdog.tick() => Input::Tick,
            input = source.next() => input,
        };
        // The setpoint first; the sink records the tick after it is sent.
        motors
            .apply(supervisor.decide(input, sink.wants_journal()))
            .await;
        supervisor.flush(sink);
        if supervisor.is_done() {
            if supervisor.vehicle_missing() {
                return None;
            }
            return supervisor.report(source.counters());
        }
    }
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

#[cfg(test)]
mod tests {
    //! The run loop over a link that is not MAVLink: an in-process vehicle
    //! behind the two traits, which acknowledges every request and reports
    //! itself resting at the origin.

    use std::time::{Duration, Instant};

    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;
    use crate::daemon::{Action, Engage, LinkCounters, Request, TickRecord};
    use crate::link::{Px4Mode, VehicleEstimate, VehicleStatus};
    use crate::policy::Bundle;

    struct Source(mpsc::UnboundedReceiver<Input>);

    impl StateSource for Source {
        async fn next(&mut self) -> Input {
            match self.0.recv().await {
                Some(i) => i,
                None => std::future::pending().await,
            }
        }

        fn counters(&self) -> LinkCounters {
            LinkCounters::default()
        }
    }

    struct Sink(mpsc::UnboundedSender<Action>);

    impl MotorSink for Sink {
        async fn apply(&mut self, actions: &[Action]) {
            for a in actions {
                let _ = self.0.send(a.clone());
            }
        }
    }

    /// Acknowledges every request, arms and switches mode as asked, and
    /// streams a resting state every 4 ms and its status every 100 ms.
    async fn vehicle(
        inputs: mpsc::UnboundedSender<Input>,
        mut actions: mpsc::UnboundedReceiver<Action>,
    ) {
        let _ = inputs.send(Input::VehicleFound);
        let (mut armed, mut mode) = (false, Px4Mode::Position);
        let mut tick = tokio::time::interval(Duration::from_millis(4));
        let mut stamp = 0u64;
        loop {
            tokio::select! {
                a = actions.recv() => match a {
                    Some(Action::Request(r)) => {
                        match r {
                            Request::Arm => armed = true,
                            Request::Mode(m) => mode = m,
                            Request::Stream { .. } => {}
                        }
                        let _ = inputs.send(Input::Ack {
                            request: r.kind(),
                            accepted: true,
                            result: "ACCEPTED".into(),
                        });
                    }
                    Some(_) => {}
                    None => return,
                },
                _ = tick.tick() => {
                    stamp += 4000;
                    let received = Instant::now();
                    let state = VehicleEstimate {
                        time_usec: stamp,
                        position: Vector3::zeros(),
                        velocity: Vector3::zeros(),
                        attitude: UnitQuaternion::identity(),
                        body_rates: Vector3::zeros(),
                    };
                    if inputs.send(Input::State { state, received }).is_err() {
                        return;
                    }
                    if stamp % 100_000 == 0 {
                        let status = VehicleStatus { is_autopilot: true, armed, mode };
                        let _ = inputs.send(Input::Heartbeat { status, received });
                    }
                }
            }
        }
    }

    #[test]
    fn the_run_loop_flies_any_link_behind_the_two_traits() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let af = Airframe::load(&root.join("params/airframes/quad_x.toml")).unwrap();
        let bundle = Bundle::load(&root.join("models/quad_x"), &af).unwrap();
        let step = ControlStep::new(&af, bundle).unwrap();
        let config = DaemonConfig {
            engage: Engage::Auto,
            duration_s: Some(0.5),
            ..DaemonConfig::default()
        };
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let (in_tx, in_rx) = mpsc::unbounded_channel();
        let (out_tx, out_rx) = mpsc::unbounded_channel();
        let (_stop, shutdown) = watch::channel(false);
        let mut ticks: Vec<TickRecord> = Vec::new();
        let report = rt.block_on(async {
            tokio::spawn(vehicle(in_tx, out_rx));
            let sup = Supervisor::new(&config, step, Box::new(MonotonicClock));
            run_on_link(
                sup,
                Source(in_rx),
                Sink(out_tx),
                DaemonControl::new(shutdown),
                &mut ticks,
            )
            .await
        });
        let r = report.expect("the vehicle was found");
        assert_eq!(r.end, crate::daemon::EndReason::Completed, "{r:?}");
        assert!(r.handed_back);
        assert!((r.offboard_s - 0.5).abs() < 0.01, "{}", r.offboard_s);
        assert_eq!(r.ticks as usize, ticks.len());
    }
}
