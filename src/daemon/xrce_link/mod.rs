//! The uXRCE-DDS vehicle link (stock PX4 ≥ 1.15): the daemon is the XRCE
//! agent PX4's `uxrce_dds_client` connects to, over UDP, with no agent, DDS
//! stack or ROS 2 beside it. One task owns the socket and the
//! [`Agent`](crate::xrce::Agent); [`XrceSource`] hands the supervisor its
//! inputs from PX4's samples, [`XrceSink`] turns its actions into PX4's
//! topics:
//!
//! - `vehicle_odometry` → states (NED/FRD → ENU/FLU); `vehicle_status` →
//!   the status a heartbeat carries on MAVLink; `vehicle_command_ack` →
//!   acknowledgements of arm and mode commands;
//! - motor setpoints → `offboard_control_mode` with only `direct_actuator`
//!   set, each time, and `actuator_motors` (unused channels NaN) only
//!   while PX4's last `vehicle_status` says armed and in offboard (PX4
//!   applies `actuator_motors` in any mode: PX4 issue 25572);
//! - arm and mode requests → `vehicle_command` (400; 176 with PX4's main
//!   and sub mode); stream-rate requests are answered here (PX4 streams
//!   its topics at its own rates), ESC telemetry refused (not bridged);
//! - operator messages go to the log (XRCE has no STATUSTEXT).
//!
//! Timestamps sent are 0: PX4 stamps them on arrival (`docs/px4_xrce.md`
//! §4), so no clock offset can make offboard look stale.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use tokio::net::UdpSocket;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tracing::{info, warn};

use crate::link::{LinkAddress, Px4Mode};
use crate::xrce::{
    ACTUATOR_MOTORS_CONTROLS, AGENT_ADDRESS, ActuatorMotors, Agent, AgentEvent,
    OffboardControlMode, PX4_ADDRESS, Px4Topic, VEHICLE_CMD_COMPONENT_ARM_DISARM,
    VEHICLE_CMD_DO_SET_MODE, VEHICLE_CMD_RESULT_ACCEPTED, VehicleCommand, VehicleCommandAck,
    VehicleOdometry, VehicleStatus, XrcePort, XrceSender, estimate_of, status_of,
};

use super::config::DaemonConfig;
use super::receive::LinkCounters;
use super::report::{Percentiles, Window};
use super::run::RunError;
use super::supervisor::{Action, Input, Request, RequestKind, Severity, Stream};
use super::vehicle_link::{MotorSink, StateSource};

/// How often the agent heartbeats its unacknowledged replies.
pub const XRCE_HEARTBEAT_PERIOD: Duration = Duration::from_millis(200);

/// The receive side: inputs made from PX4's samples.
pub struct XrceSource {
    local: Option<SocketAddr>,
    inputs: mpsc::Receiver<Input>,
    open: bool,
    counters: Arc<Mutex<LinkCounters>>,
    wire: Arc<Mutex<Window>>,
    task: JoinHandle<()>,
}

/// The send side: setpoints encoded and sent from the control loop's task
/// itself (no hand-off on the hot path); commands handed to the link task.
pub struct XrceSink {
    actions: mpsc::Sender<Action>,
    shared: Arc<Mutex<Shared>>,
    sender: XrceSender,
    counters: Arc<Mutex<LinkCounters>>,
    wire: Arc<Mutex<Window>>,
    mode: Vec<u8>,
    motors: Vec<u8>,
}

/// What the link task and the sink share: PX4's session and what PX4 last
/// said. Locked only between awaits.
struct Shared {
    agent: Agent,
    /// Where PX4 sends from (UDP).
    peer: Option<SocketAddr>,
    /// PX4's last `vehicle_status`: armed and in offboard.
    flies_offboard: bool,
    /// The last state handed on (its stamp, when its sample arrived).
    last_state: Option<(u64, Instant)>,
}

fn locked<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn count(counters: &Mutex<LinkCounters>, what: &str) {
    *locked(counters)
        .dropped
        .entry(what.to_string())
        .or_default() += 1;
}

/// Opens the agent at `address` (`xrce-udp:` binds there, `xrce-serial:`
/// opens the device) and starts its task.
pub async fn open_xrce(
    config: &DaemonConfig,
    address: &LinkAddress,
) -> Result<(XrceSource, XrceSink), RunError> {
    let link_error = |source| RunError::Link {
        address: address.to_string(),
        source,
    };
    let (port, local) = match address {
        LinkAddress::XrceUdp(bind) => {
            let socket = UdpSocket::bind(bind).await.map_err(link_error)?;
            let local = socket.local_addr().map_err(link_error)?;
            (XrcePort::udp(socket, None), Some(local))
        }
        LinkAddress::XrceSerial { device, baud } => (
            XrcePort::serial(device, *baud, AGENT_ADDRESS, PX4_ADDRESS).map_err(link_error)?,
            None,
        ),
        other => {
            return Err(link_error(std::io::Error::other(format!(
                "{other} is not a uXRCE-DDS address"
            ))));
        }
    };
    let (inputs_tx, inputs) = mpsc::channel(256);
    let (actions, actions_rx) = mpsc::channel(64);
    let counters = Arc::new(Mutex::new(LinkCounters::default()));
    let wire = Arc::new(Mutex::new(Window::new()));
    let shared = Arc::new(Mutex::new(Shared {
        agent: Agent::with_namespace(config.xrce_namespace.clone()),
        peer: None,
        flies_offboard: false,
        last_state: None,
    }));
    let sender = port.sender();
    let task = tokio::spawn(
        LinkTask {
            port,
            shared: shared.clone(),
            inputs: inputs_tx,
            found: false,
            source_system: config.system_id,
            source_component: config.component_id as u16,
            counters: counters.clone(),
        }
        .run(actions_rx),
    );
    Ok((
        XrceSource {
            local,
            inputs,
            open: true,
            counters: counters.clone(),
            wire: wire.clone(),
            task,
        },
        XrceSink {
            actions,
            shared,
            sender,
            counters,
            wire,
            mode: Vec::with_capacity(OffboardControlMode::SIZE),
            motors: Vec::with_capacity(ActuatorMotors::SIZE),
        },
    ))
}

impl XrceSource {
    /// Where the agent listens over UDP (PX4's `UXRCE_DDS_AG_IP` and
    /// `_PRT`); `None` on a serial line.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.local
    }
}

impl StateSource for XrceSource {
    async fn next(&mut self) -> Input {
        if !self.open {
            return std::future::pending().await;
        }
        match self.inputs.recv().await {
            Some(i) => i,
            None => {
                self.open = false;
                Input::LinkClosed
            }
        }
    }

    fn counters(&self) -> LinkCounters {
        let mut c = self
            .counters
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        let wire = self.wire.lock().unwrap_or_else(|p| p.into_inner());
        c.wire_latency_us = Some(Percentiles::of(&wire.values));
        c
    }
}

impl Drop for XrceSource {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl MotorSink for XrceSink {
    async fn apply(&mut self, actions: &[Action]) {
        for a in actions {
            match a {
                Action::Motors {
                    controls,
                    time_usec,
                } => self.motors(*time_usec, controls).await,
                // The task is gone only when the source is: nothing to do.
                other => {
                    let _ = self.actions.send(other.clone()).await;
                }
            }
        }
    }
}

impl XrceSink {
    /// `offboard_control_mode` (direct_actuator) every tick, and
    /// `actuator_motors` answering the state stamped `time_usec` while PX4
    /// says armed and offboard.
    async fn motors(&mut self, time_usec: u64, controls: &[f32]) {
        self.mode.clear();
        OffboardControlMode::direct_actuator().encode(&mut self.mode);
        let mut control = [f32::NAN; ACTUATOR_MOTORS_CONTROLS];
        for (c, u) in control.iter_mut().zip(controls) {
            *c = *u;
        }
        self.motors.clear();
        ActuatorMotors {
            timestamp: 0,
            // The sample the command answers (PX4 moves it into its clock
            // like every timestamp_sample).
            timestamp_sample: time_usec,
            reversible_flags: 0,
            control,
        }
        .encode(&mut self.motors);
        let (mode, motors, peer, answered) = {
            let mut sh = locked(&self.shared);
            let mode = sh.agent.publish(Px4Topic::OffboardControlMode, &self.mode);
            // Streamed so PX4 may switch to offboard; the motors only
            // once it has.
            let motors = if sh.flies_offboard {
                Some(sh.agent.publish(Px4Topic::ActuatorMotors, &self.motors))
            } else {
                None
            };
            let answered = sh
                .last_state
                .filter(|(stamp, _)| *stamp == time_usec)
                .map(|(_, received)| received);
            (mode, motors, sh.peer, answered)
        };
        let motors_sent = matches!(motors, Some(Some(_)));
        for (topic, m) in [
            (Px4Topic::OffboardControlMode, Some(mode)),
            (Px4Topic::ActuatorMotors, motors),
        ] {
            match m {
                Some(Some(m)) => {
                    if let Err(e) = self.sender.send(&m, peer).await {
                        warn!(error = %e, "XRCE send failed");
                    }
                }
                Some(None) => count(&self.counters, &format!("unread_{topic:?}")),
                None => {}
            }
        }
        if motors_sent && let Some(received) = answered {
            locked(&self.wire).push(received.elapsed().as_secs_f64());
        }
    }
}

struct LinkTask {
    port: XrcePort,
    shared: Arc<Mutex<Shared>>,
    inputs: mpsc::Sender<Input>,
    found: bool,
    source_system: u8,
    source_component: u16,
    counters: Arc<Mutex<LinkCounters>>,
}

fn unix_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

impl LinkTask {
    fn count(&self, what: &str) {
        count(&self.counters, what);
    }

    async fn send(&mut self, message: &[u8]) {
        let peer = locked(&self.shared).peer;
        if let Err(e) = self.port.send(message, peer).await {
            warn!(error = %e, "XRCE send failed");
        }
    }

    async fn input(&self, i: Input) {
        if self.inputs.try_send(i).is_err() {
            let mut c = self.counters.lock().unwrap_or_else(|p| p.into_inner());
            c.events_lost += 1;
        }
    }

    async fn run(mut self, mut actions: mpsc::Receiver<Action>) {
        let mut buf = vec![0u8; 65536];
        let mut heartbeat = tokio::time::interval(XRCE_HEARTBEAT_PERIOD);
        loop {
            tokio::select! {
                got = self.port.recv(&mut buf) => match got {
                    Ok((n, from)) => {
                        let received = Instant::now();
                        self.datagram(&buf[..n], from, received).await;
                    }
                    Err(e) => {
                        self.input(Input::LinkFailed(e.to_string())).await;
                        return;
                    }
                },
                a = actions.recv() => match a {
                    Some(a) => self.action(a).await,
                    None => return,
                },
                _ = heartbeat.tick() => {
                    let m = locked(&self.shared).agent.tick();
                    if let Some(m) = m {
                        self.send(&m).await;
                    }
                }
            }
        }
    }

    async fn datagram(&mut self, message: &[u8], from: Option<SocketAddr>, received: Instant) {
        let r = {
            let mut sh = locked(&self.shared);
            if from.is_some() && sh.peer.is_some() && from != sh.peer && sh.agent.in_session() {
                // One PX4 per daemon: another sender is not our vehicle.
                drop(sh);
                locked(&self.counters).foreign += 1;
                return;
            }
            if from.is_some() {
                sh.peer = from;
            }
            sh.agent.receive(message, unix_ns())
        };
        {
            let mut c = self.counters.lock().unwrap_or_else(|p| p.into_inner());
            c.accepted += 1;
        }
        for m in &r.replies {
            self.send(m).await;
        }
        for e in r.events {
            self.event(e, received).await;
        }
    }

    async fn event(&mut self, e: AgentEvent, received: Instant) {
        match e {
            AgentEvent::SessionUp {
                client_key,
                restarted,
            } => {
                let peer = locked(&self.shared).peer;
                info!(key = ?client_key, restarted, ?peer, "PX4's uXRCE-DDS session up");
            }
            AgentEvent::SessionClosed => {
                warn!("PX4 closed its uXRCE-DDS session");
                locked(&self.shared).flies_offboard = false;
            }
            AgentEvent::TopicCreated { topic, name } => {
                info!(?topic, %name, "PX4 topic bridged");
            }
            AgentEvent::OtherNamespace { name } => {
                warn!(%name, "PX4 topic under another namespace than xrce_namespace: not flown");
            }
            AgentEvent::ReaderReady(topic) => info!(?topic, "PX4 reads"),
            AgentEvent::Sample { topic, data } => self.sample(topic, &data, received).await,
        }
    }

    async fn sample(&mut self, topic: Px4Topic, data: &[u8], received: Instant) {
        match topic {
            Px4Topic::VehicleOdometry => match VehicleOdometry::decode(data) {
                Ok(o) => match estimate_of(&o) {
                    Ok(state) => {
                        locked(&self.shared).last_state = Some((state.time_usec, received));
                        self.input(Input::State { state, received }).await
                    }
                    Err(r) => {
                        self.input(Input::Refused {
                            corrupt: r.corrupt(),
                            reason: r.to_string(),
                        })
                        .await
                    }
                },
                Err(_) => self.count("short_vehicle_odometry"),
            },
            Px4Topic::VehicleStatus => match VehicleStatus::decode(data) {
                Ok(s) => {
                    if !self.found {
                        // Found when heard, as on MAVLink at the first
                        // heartbeat: PX4 ≥ 1.15 syncs its clock for about
                        // 5 s after the session is up, before its writers
                        // exist (wait_vehicle_s bounds the wait).
                        self.found = true;
                        self.input(Input::VehicleFound).await;
                    }
                    locked(&self.shared).flies_offboard = s.flies_offboard();
                    self.input(Input::Heartbeat {
                        status: status_of(&s),
                        received,
                    })
                    .await;
                }
                Err(_) => self.count("short_vehicle_status"),
            },
            Px4Topic::VehicleCommandAck => match VehicleCommandAck::decode(data) {
                Ok(a) => {
                    let request = match a.command {
                        VEHICLE_CMD_COMPONENT_ARM_DISARM => RequestKind::Arm,
                        VEHICLE_CMD_DO_SET_MODE => RequestKind::Mode,
                        _ => return,
                    };
                    self.input(Input::Ack {
                        request,
                        accepted: a.result == VEHICLE_CMD_RESULT_ACCEPTED,
                        result: a.result_name(),
                    })
                    .await;
                }
                Err(_) => self.count("short_vehicle_command_ack"),
            },
            _ => {}
        }
    }

    async fn publish(&mut self, topic: Px4Topic, sample: &[u8]) {
        let m = locked(&self.shared).agent.publish(topic, sample);
        match m {
            Some(m) => self.send(&m).await,
            None => self.count(&format!("unread_{topic:?}")),
        }
    }

    fn command(&self, command: u32, params: [f32; 3]) -> Vec<u8> {
        let mut out = Vec::with_capacity(VehicleCommand::SIZE);
        VehicleCommand {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            command,
            // 0: any system and component (PX4's commander takes it).
            target_system: 0,
            target_component: 0,
            source_system: self.source_system,
            source_component: self.source_component,
            from_external: true,
            ..VehicleCommand::default()
        }
        .encode(&mut out);
        out
    }

    async fn action(&mut self, a: Action) {
        match a {
            // The sink sends setpoints itself.
            Action::Motors { .. } => {}
            Action::Request(Request::Stream { message, .. }) => {
                // PX4 streams its topics at its own rates; ESC telemetry is
                // not bridged.
                let accepted = message != Stream::Esc;
                self.input(Input::Ack {
                    request: RequestKind::Stream,
                    accepted,
                    result: if accepted {
                        "streamed by PX4's bridge".into()
                    } else {
                        "not bridged over uXRCE-DDS".into()
                    },
                })
                .await;
            }
            Action::Request(Request::Arm) => {
                let c = self.command(VEHICLE_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]);
                self.publish(Px4Topic::VehicleCommand, &c).await;
            }
            Action::Request(Request::Mode(m)) => {
                let (main, sub) = m.main_sub();
                let c = self.command(VEHICLE_CMD_DO_SET_MODE, [1.0, main as f32, sub as f32]);
                self.publish(Px4Topic::VehicleCommand, &c).await;
                if m != Px4Mode::Offboard {
                    locked(&self.shared).flies_offboard = false;
                }
            }
            Action::Notify(severity, text) => match severity {
                Severity::Critical | Severity::Warning => warn!(%text, "to the operator"),
                _ => info!(%text, "to the operator"),
            },
        }
    }
}

#[cfg(test)]
mod tests;
