//! The uXRCE-DDS vehicle link (stock PX4 ≥ 1.15): the daemon is the XRCE
//! agent PX4's `uxrce_dds_client` connects to, over UDP, with no agent, DDS
//! stack or ROS 2 beside it. No task of its own: [`XrceSource`] receives
//! in the control loop's task and hands the supervisor its inputs from
//! PX4's samples, [`XrceSink`] turns its actions into PX4's topics and
//! sends them there and then (non-blocking sends), both through one
//! [`Agent`](crate::xrce::Agent) session, so a state and its setpoint
//! cross no task boundary:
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

use std::collections::VecDeque;

use tokio::net::UdpSocket;
use tokio::time::{Interval, MissedTickBehavior};
use tracing::{info, warn};

use crate::link::{LinkAddress, Px4Mode};
use crate::xrce::{
    ACTUATOR_MOTORS_CONTROLS, AGENT_ADDRESS, ActuatorMotors, Agent, AgentEvent,
    OffboardControlMode, PX4_ADDRESS, Px4Topic, Received, VEHICLE_CMD_COMPONENT_ARM_DISARM,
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

/// Inputs waiting for the supervisor, at most (more are counted as lost).
const PENDING_INPUTS: usize = 256;

/// The receive side: inputs made from PX4's samples.
pub struct XrceSource {
    local: Option<SocketAddr>,
    port: XrcePort,
    buf: Vec<u8>,
    heartbeat: Interval,
    link: Arc<Mutex<Link>>,
    open: bool,
}

/// The send side: the supervisor's actions as PX4's topics.
pub struct XrceSink {
    link: Arc<Mutex<Link>>,
}

/// PX4's session as the source and the sink share it. Every method is
/// synchronous: the lock is never held across an await.
struct Link {
    agent: Agent,
    sender: XrceSender,
    /// Where PX4 sends from (UDP).
    peer: Option<SocketAddr>,
    found: bool,
    /// PX4's last `vehicle_status`: armed and in offboard.
    flies_offboard: bool,
    /// The last state handed on (its stamp, when its sample arrived).
    last_state: Option<(u64, Instant)>,
    pending: VecDeque<Input>,
    source_system: u8,
    source_component: u16,
    counters: LinkCounters,
    /// Sample received → motors sent, s.
    wire: Window,
    mode: Vec<u8>,
    motors: Vec<u8>,
    /// The message being sent (its capacity reused tick after tick).
    message: Vec<u8>,
    /// What the agent made of the last datagram (its buffers reused).
    received: Received,
}

fn locked<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Opens the agent at `address` (`xrce-udp:` binds there, `xrce-serial:`
/// opens the device).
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
    let link = Arc::new(Mutex::new(Link {
        agent: Agent::with_namespace(config.xrce_namespace.clone()),
        sender: port.sender(),
        peer: None,
        found: false,
        flies_offboard: false,
        last_state: None,
        pending: VecDeque::with_capacity(PENDING_INPUTS),
        source_system: config.system_id,
        source_component: config.component_id as u16,
        counters: LinkCounters::default(),
        wire: Window::new(),
        mode: Vec::with_capacity(OffboardControlMode::SIZE),
        motors: Vec::with_capacity(ActuatorMotors::SIZE),
        message: Vec::with_capacity(256),
        received: Received::default(),
    }));
    let mut heartbeat = tokio::time::interval(XRCE_HEARTBEAT_PERIOD);
    heartbeat.set_missed_tick_behavior(MissedTickBehavior::Skip);
    Ok((
        XrceSource {
            local,
            port,
            buf: vec![0u8; 65536],
            heartbeat,
            link: link.clone(),
            open: true,
        },
        XrceSink { link },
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
        loop {
            if let Some(i) = locked(&self.link).pending.pop_front() {
                return i;
            }
            if !self.open {
                return std::future::pending().await;
            }
            // Cancel-safe: the port keeps what arrived, and all that
            // follows a completed receive is synchronous.
            tokio::select! {
                got = self.port.recv(&mut self.buf) => match got {
                    Ok((n, from)) => {
                        let received = Instant::now();
                        locked(&self.link).datagram(&self.buf[..n], from, received);
                    }
                    Err(e) => {
                        self.open = false;
                        warn!(error = %e, "uXRCE-DDS link failed");
                        return Input::LinkFailed(e.to_string());
                    }
                },
                _ = self.heartbeat.tick() => locked(&self.link).heartbeat(),
            }
        }
    }

    fn counters(&self) -> LinkCounters {
        let link = locked(&self.link);
        let mut c = link.counters.clone();
        c.wire_latency_us = Some(Percentiles::of(&link.wire.values));
        c
    }
}

impl MotorSink for XrceSink {
    async fn apply(&mut self, actions: &[Action]) {
        let mut link = locked(&self.link);
        for a in actions {
            link.action(a);
        }
    }
}

fn unix_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

impl Link {
    fn count(&mut self, what: &str) {
        *self.counters.dropped.entry(what.to_string()).or_default() += 1;
    }

    /// Sends without waiting (a full socket buffer drops the message, and
    /// counts it: XRCE's reliable stream sends it again, a sample is
    /// superseded by the next).
    fn send(&mut self, message: &[u8]) {
        if let Err(e) = self.sender.try_send(message, self.peer) {
            self.count("send_failed");
            warn!(error = %e, "XRCE send failed");
        }
    }

    fn input(&mut self, i: Input) {
        if self.pending.len() >= PENDING_INPUTS {
            self.counters.events_lost += 1;
        } else {
            self.pending.push_back(i);
        }
    }

    fn heartbeat(&mut self) {
        if let Some(m) = self.agent.tick() {
            self.send(&m);
        }
    }

    fn datagram(&mut self, message: &[u8], from: Option<SocketAddr>, received: Instant) {
        if from.is_some() && self.peer.is_some() && from != self.peer && self.agent.in_session() {
            // One PX4 per daemon: another sender is not our vehicle.
            self.counters.foreign += 1;
            return;
        }
        if from.is_some() {
            self.peer = from;
        }
        let mut r = std::mem::take(&mut self.received);
        self.agent.receive_into(message, unix_ns(), &mut r);
        self.counters.accepted += 1;
        for m in &r.replies {
            self.send(m);
        }
        for e in &r.events {
            self.event(e, received);
        }
        self.received = r;
    }

    fn event(&mut self, e: &AgentEvent, received: Instant) {
        match e {
            AgentEvent::SessionUp {
                client_key,
                restarted,
            } => {
                info!(key = ?client_key, restarted = *restarted, peer = ?self.peer, "PX4's uXRCE-DDS session up");
            }
            AgentEvent::SessionClosed => {
                warn!("PX4 closed its uXRCE-DDS session");
                self.flies_offboard = false;
            }
            AgentEvent::TopicCreated { topic, name } => {
                info!(?topic, %name, "PX4 topic bridged");
            }
            AgentEvent::OtherNamespace { name } => {
                warn!(%name, "PX4 topic under another namespace than xrce_namespace: not flown");
            }
            AgentEvent::ReaderReady(topic) => info!(?topic, "PX4 reads"),
            AgentEvent::Sample { topic, data } => self.sample(*topic, data, received),
        }
    }

    fn sample(&mut self, topic: Px4Topic, data: &[u8], received: Instant) {
        match topic {
            Px4Topic::VehicleOdometry => match VehicleOdometry::decode(data) {
                Ok(o) => match estimate_of(&o) {
                    Ok(state) => {
                        self.last_state = Some((state.time_usec, received));
                        self.input(Input::State { state, received });
                    }
                    Err(r) => self.input(Input::Refused {
                        corrupt: r.corrupt(),
                        reason: r.to_string(),
                    }),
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
                        self.input(Input::VehicleFound);
                    }
                    self.flies_offboard = s.flies_offboard();
                    self.input(Input::Heartbeat {
                        status: status_of(&s),
                        received,
                    });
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
                    });
                }
                Err(_) => self.count("short_vehicle_command_ack"),
            },
            _ => {}
        }
    }

    fn publish(&mut self, topic: Px4Topic, sample: &[u8]) -> bool {
        let mut message = std::mem::take(&mut self.message);
        let read = self.agent.publish_into(topic, sample, &mut message);
        if read {
            self.send(&message);
        } else {
            self.count(&format!("unread_{topic:?}"));
        }
        self.message = message;
        read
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

    /// `actuator_motors` answering the state stamped `time_usec` while PX4
    /// says armed and offboard, and `offboard_control_mode`
    /// (direct_actuator) every tick, both in one message
    /// ([`Agent::publish_together_into`]): sent as two, the mode could
    /// overtake the motors on the network and PX4 would drop the motors as
    /// old.
    fn motors(&mut self, time_usec: u64, controls: &[f32]) {
        let mut motors = std::mem::take(&mut self.motors);
        motors.clear();
        if self.flies_offboard {
            let mut control = [f32::NAN; ACTUATOR_MOTORS_CONTROLS];
            for (c, u) in control.iter_mut().zip(controls) {
                *c = *u;
            }
            ActuatorMotors {
                timestamp: 0,
                // The sample the command answers (PX4 moves it into its
                // clock like every timestamp_sample).
                timestamp_sample: time_usec,
                reversible_flags: 0,
                control,
            }
            .encode(&mut motors);
        }
        // Streamed before offboard too, so PX4 may switch to it; the
        // motors only once it has.
        let mut mode = std::mem::take(&mut self.mode);
        mode.clear();
        OffboardControlMode::direct_actuator().encode(&mut mode);
        let mut message = std::mem::take(&mut self.message);
        let [motors_sent, mode_sent] = if self.flies_offboard {
            self.agent.publish_together_into(
                [
                    (Px4Topic::ActuatorMotors, &motors[..]),
                    (Px4Topic::OffboardControlMode, &mode[..]),
                ],
                &mut message,
            )
        } else {
            let [mode_sent] = self
                .agent
                .publish_together_into([(Px4Topic::OffboardControlMode, &mode[..])], &mut message);
            [false, mode_sent]
        };
        if !message.is_empty() {
            self.send(&message);
        }
        self.message = message;
        // What one message could not carry goes on its own.
        let motors_sent =
            motors_sent || (self.flies_offboard && self.publish(Px4Topic::ActuatorMotors, &motors));
        if !mode_sent {
            self.publish(Px4Topic::OffboardControlMode, &mode);
        }
        if motors_sent
            && let Some((stamp, received)) = self.last_state
            && stamp == time_usec
        {
            self.wire.push(received.elapsed().as_secs_f64());
        }
        self.motors = motors;
        self.mode = mode;
    }

    fn action(&mut self, a: &Action) {
        match a {
            Action::Motors {
                controls,
                time_usec,
            } => self.motors(*time_usec, controls),
            Action::Request(Request::Stream { message, .. }) => {
                // PX4 streams its topics at its own rates; ESC telemetry is
                // not bridged.
                let accepted = *message != Stream::Esc;
                self.input(Input::Ack {
                    request: RequestKind::Stream,
                    accepted,
                    result: if accepted {
                        "streamed by PX4's bridge".into()
                    } else {
                        "not bridged over uXRCE-DDS".into()
                    },
                });
            }
            Action::Request(Request::Arm) => {
                let c = self.command(VEHICLE_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]);
                self.publish(Px4Topic::VehicleCommand, &c);
            }
            Action::Request(Request::Mode(m)) => {
                let (main, sub) = m.main_sub();
                let c = self.command(VEHICLE_CMD_DO_SET_MODE, [1.0, main as f32, sub as f32]);
                self.publish(Px4Topic::VehicleCommand, &c);
                if *m != Px4Mode::Offboard {
                    self.flies_offboard = false;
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
