//! The vehicle over uXRCE-DDS: [`SimVehicle`] behind PX4's XRCE client,
//! talking to the daemon's agent over UDP, paced as [`super::serve`] paces
//! it (real time, or one physics period per motor command answering the
//! current state while offboard).

use std::time::Instant;

use mavlink::dialects::common::MavMessage;
use tokio::sync::watch;
use tokio::time::{MissedTickBehavior, interval};
use wrenchpilot::link::Px4Mode;
use wrenchpilot::xrce::{Px4Topic, Px4Version, XrcePort};

use super::server::{AUTOPILOT_COMPONENT, Pacing, on_timer, step_if_answered};
use super::vehicle::SimVehicle;
use super::xrce_bridge::{message_of, sample_of};
use super::xrce_client::{ClientEvent, XrceClient};

/// The shortest interval of PX4's bridged topics, µs (1.15 and 1.16 poll
/// every uORB topic at 10 ms; main's `rate_limit` of `vehicle_odometry` is
/// 100 Hz: `docs/px4_xrce.md` §3.2).
pub const PX4_ODOMETRY_INTERVAL_US: f64 = 1e6 / wrenchpilot::daemon::PX4_ODOMETRY_HZ;

/// Which PX4 the plant's client plays.
#[derive(Clone, Debug, PartialEq)]
pub struct Px4Client {
    /// Its topic names and `vehicle_status` size.
    pub version: Px4Version,
    /// `uxrce_dds_client -n NS`.
    pub namespace: Option<String>,
    /// `UXRCE_DDS_SYNCT` (on: 500 TIMESTAMP round trips before the
    /// entities).
    pub time_sync: bool,
}

impl Default for Px4Client {
    /// PX4 1.16's defaults.
    fn default() -> Self {
        Px4Client {
            version: wrenchpilot::xrce::PX4_V1_16,
            namespace: None,
            time_sync: true,
        }
    }
}

/// How often `vehicle_status` is published without a change, s.
pub const STATUS_PERIOD_S: f64 = 0.2;

/// The client key the plant uses (PX4's `UXRCE_DDS_KEY` default).
pub const PLANT_CLIENT_KEY: [u8; 4] = [0, 0, 0, 1];

async fn send(port: &mut XrcePort, messages: Vec<Vec<u8>>) {
    for m in messages {
        if let Err(e) = port.send(&m, None).await {
            tracing::debug!(error = %e, "vehicle XRCE send failed");
        }
    }
}

/// Serves `vehicle` to the agent at the other end of `port` (UDP: its
/// `peer`), as PX4 `version` bridges it, until `shutdown` turns true;
/// returns it.
pub async fn serve_xrce(
    mut vehicle: SimVehicle,
    pacing: Pacing,
    mut port: XrcePort,
    px4: Px4Client,
    mut shutdown: watch::Receiver<bool>,
) -> SimVehicle {
    let version = px4.version;
    let mut client = XrceClient::new(PLANT_CLIENT_KEY, version, px4.namespace, &Px4Topic::ALL)
        .with_time_sync(px4.time_sync);
    let started = Instant::now();
    let mut timer = interval(vehicle.period());
    timer.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut buf = vec![0u8; 2048];
    let mut out: Vec<MavMessage> = Vec::with_capacity(8);
    let mut steps_since_tick = 0u64;
    let mut restarted = false;
    let system_id = vehicle.system_id();
    // PX4's bridge publishes vehicle_odometry without being asked, at most
    // every 10 ms; the plant does the same in real time, and in lockstep
    // after each step (as it does for a MAVLink daemon that asked: a
    // difference, noted in the README).
    let period_us = (vehicle.period().as_secs_f64() * 1e6).max(PX4_ODOMETRY_INTERVAL_US);
    let ask = wrenchpilot::link::set_message_interval(
        (system_id, AUTOPILOT_COMPONENT),
        wrenchpilot::link::ODOMETRY_ID,
        period_us as f32,
    );
    let _ = vehicle.handle(&ask, (0, AUTOPILOT_COMPONENT), Instant::now());
    // vehicle_status as PX4 publishes it: at once on a change of arming
    // or mode, else at 5 Hz (PX4 main's rate limit).
    let mut last_status: Option<(bool, Px4Mode, f64)> = None;
    let status_due = |vehicle: &SimVehicle, last: &mut Option<(bool, Px4Mode, f64)>, t: f64| {
        if vehicle.heartbeat_stopped() {
            return None;
        }
        let now = (vehicle.armed(), vehicle.mode());
        let due = last.is_none_or(|(a, m, at)| (a, m) != now || t - at >= STATUS_PERIOD_S);
        if due {
            *last = Some((now.0, now.1, t));
        }
        due.then(|| {
            wrenchpilot::link::autopilot_heartbeat(
                mavlink::dialects::common::MavType::MAV_TYPE_QUADROTOR,
                now.1,
                now.0,
            )
        })
    };
    // The vehicle's messages as samples, once PX4's writers exist.
    let publish = |client: &mut XrceClient, out: &mut Vec<MavMessage>| -> Vec<Vec<u8>> {
        out.drain(..)
            .filter_map(|m| sample_of(&m, &version))
            .filter_map(|(topic, data)| client.publish(topic, &data))
            .collect()
    };
    loop {
        tokio::select! {
            biased;
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow() {
                    return vehicle;
                }
            }
            got = port.recv(&mut buf) => {
                let Ok((n, _)) = got else { continue };
                let now = Instant::now();
                let t = now.duration_since(started).as_secs_f64();
                let (events, replies) = client.receive(&buf[..n], t);
                send(&mut port, replies).await;
                let mut stepped = false;
                for e in events {
                    let ClientEvent::Sample { topic, data } = e else { continue };
                    if topic == Px4Topic::OffboardControlMode {
                        vehicle.offboard_signal(now);
                        continue;
                    }
                    let Some(m) = message_of(topic, &data, system_id) else { continue };
                    let (reply, answers) = vehicle.handle(&m, (0, AUTOPILOT_COMPONENT), now);
                    out.extend(reply);
                    stepped |= step_if_answered(&mut vehicle, answers, pacing);
                }
                if stepped {
                    steps_since_tick += 1;
                    vehicle.outgoing(now, true, &mut out);
                }
                out.extend(status_due(&vehicle, &mut last_status, t));
                let samples = publish(&mut client, &mut out);
                send(&mut port, samples).await;
            }
            _ = timer.tick() => {
                let now = Instant::now();
                let t = now.duration_since(started).as_secs_f64();
                if !restarted && vehicle.xrce_restart_due() {
                    restarted = true;
                    tracing::info!("vehicle: the XRCE client starts its session over");
                    client.restart();
                }
                let (_, messages) = client.tick(t);
                send(&mut port, messages).await;
                on_timer(&mut vehicle, now, pacing, steps_since_tick, &mut out);
                steps_since_tick = 0;
                out.extend(status_due(&vehicle, &mut last_status, t));
                let samples = publish(&mut client, &mut out);
                send(&mut port, samples).await;
            }
        }
    }
}
