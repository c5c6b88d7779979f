//! The receive task: frames from the link → lock check → events for the
//! control loop. Everything that is not usable is counted by reason and
//! dropped; nothing here can stop the daemon but the link itself closing.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use mavlink::dialects::common::{
    ATTITUDE_QUATERNION_DATA, LOCAL_POSITION_NED_DATA, MavCmd, MavMessage, MavResult,
};
use serde::Serialize;
use tokio::sync::mpsc;

use crate::link::{
    Frame, FrameError, LinkReceiver, LockedVehicle, StateRefusal, VehicleEstimate, VehicleLock,
    VehicleStatus, Verdict, from_attitude_and_position, from_odometry,
};

/// What the control loop hears.
#[derive(Clone, Debug)]
pub enum Event {
    /// The vehicle was identified.
    Locked(LockedVehicle),
    /// A heartbeat from the vehicle.
    Heartbeat(VehicleStatus, Instant),
    /// A state estimate and when its frame arrived.
    State(VehicleEstimate, Instant),
    /// A state message that could not be used.
    Refused(StateRefusal),
    /// A command acknowledgement.
    Ack(MavCmd, MavResult),
    /// ESC telemetry: the index of the first ESC and four rpm values.
    Esc(u8, [i32; 4]),
    /// The link failed (the task ends after this).
    LinkError(String),
}

/// What the receive task counted.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LinkCounters {
    /// Frames from the vehicle that were used or looked at.
    pub accepted: u64,
    /// Frames from other senders, ignored.
    pub foreign: u64,
    /// Frames before the vehicle was identified.
    pub before_lock: u64,
    /// Dropped bytes by reason (`garbage`, `bad_crc`, `truncated`, …).
    pub dropped: BTreeMap<String, u64>,
    /// Refused state messages by reason.
    pub refused_states: BTreeMap<String, u64>,
    /// Events the control loop was too slow to take.
    pub events_lost: u64,
    /// uXRCE-DDS: PX4's odometry sample received → its `actuator_motors`
    /// datagram sent, measured by the link task (both channel hops, the
    /// step and the send included), µs; `None` on MAVLink links.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wire_latency_us: Option<super::report::Percentiles>,
}

fn refusal_name(r: &StateRefusal) -> &'static str {
    match r {
        StateRefusal::PoseFrame(_) => "pose_frame",
        StateRefusal::VelocityFrame(_) => "velocity_frame",
        StateRefusal::NonFinite { .. } => "non_finite",
        StateRefusal::NotUnit { .. } => "not_unit_quaternion",
    }
}

struct Receiver {
    lock: VehicleLock,
    events: mpsc::Sender<Event>,
    odometry_seen: bool,
    attitude: Option<ATTITUDE_QUATERNION_DATA>,
    position: Option<LOCAL_POSITION_NED_DATA>,
}

impl Receiver {
    fn emit(&self, counters: &mut LinkCounters, e: Event) {
        if self.events.try_send(e).is_err() {
            counters.events_lost += 1;
        }
    }

    fn frame(
        &mut self,
        counters: &mut LinkCounters,
        frame: Frame,
        peer: crate::link::Peer,
        at: Instant,
    ) {
        match self.lock.judge(&frame.header, &frame.message, peer) {
            Verdict::Foreign => {
                counters.foreign += 1;
                return;
            }
            Verdict::NotYet => {
                counters.before_lock += 1;
                return;
            }
            Verdict::Locked(v) => self.emit(counters, Event::Locked(v)),
            Verdict::Accept => {}
        }
        counters.accepted += 1;
        let state = match frame.message {
            MavMessage::HEARTBEAT(h) => {
                self.emit(counters, Event::Heartbeat(VehicleStatus::of(&h), at));
                return;
            }
            MavMessage::COMMAND_ACK(a) => {
                self.emit(counters, Event::Ack(a.command, a.result));
                return;
            }
            MavMessage::ESC_STATUS(e) => {
                self.emit(counters, Event::Esc(e.index, e.rpm));
                return;
            }
            MavMessage::ODOMETRY(o) => {
                self.odometry_seen = true;
                from_odometry(&o)
            }
            MavMessage::ATTITUDE_QUATERNION(a) if !self.odometry_seen => {
                self.attitude = Some(a);
                match self.pair() {
                    Some(s) => s,
                    None => return,
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) if !self.odometry_seen => {
                self.position = Some(p);
                return;
            }
            _ => return,
        };
        match state {
            Ok(s) => self.emit(counters, Event::State(s, at)),
            Err(r) => {
                *counters
                    .refused_states
                    .entry(refusal_name(&r).into())
                    .or_default() += 1;
                self.emit(counters, Event::Refused(r));
            }
        }
    }

    /// The fallback pair: an attitude with a position no older than 50 ms.
    fn pair(&mut self) -> Option<Result<VehicleEstimate, StateRefusal>> {
        let (a, p) = (self.attitude.as_ref()?, self.position.as_ref()?);
        if a.time_boot_ms.abs_diff(p.time_boot_ms) > 50 {
            return None;
        }
        Some(from_attitude_and_position(a, p))
    }
}

/// Runs until the link fails or the control loop goes away.
pub async fn receive_task(
    mut rx: LinkReceiver,
    lock: VehicleLock,
    events: mpsc::Sender<Event>,
    counters: Arc<Mutex<LinkCounters>>,
) {
    let mut r = Receiver {
        lock,
        events,
        odometry_seen: false,
        attitude: None,
        position: None,
    };
    let mut batch: Vec<(crate::link::Peer, Result<Frame, FrameError>)> = Vec::with_capacity(32);
    loop {
        if r.events.is_closed() {
            return;
        }
        let result = rx.recv(|peer, f| batch.push((peer, f))).await;
        let at = Instant::now();
        let mut c = counters.lock().unwrap_or_else(|p| p.into_inner());
        for (peer, f) in batch.drain(..) {
            match f {
                Ok(frame) => r.frame(&mut c, frame, peer, at),
                Err(e) => *c.dropped.entry(e.name().into()).or_default() += 1,
            }
        }
        if let Err(e) = result {
            // UDP reports ICMP port-unreachable from an earlier send as a
            // receive error on some platforms: not fatal.
            if e.kind() == std::io::ErrorKind::ConnectionRefused
                || e.kind() == std::io::ErrorKind::ConnectionReset
            {
                continue;
            }
            r.emit(&mut c, Event::LinkError(e.to_string()));
            return;
        }
    }
}
