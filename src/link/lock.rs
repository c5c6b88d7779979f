//! Locking onto one vehicle. The first HEARTBEAT from a PX4 autopilot
//! (`MAV_AUTOPILOT_PX4`, with the configured system id and address, when
//! given) fixes the vehicle's system id, component id and address; from
//! then on frames from anyone else, including other components of the same
//! system (a gimbal, a camera, another companion), are ignored and counted,
//! and setpoints only ever go to the locked address.

use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;

use super::messages::VehicleStatus;
use super::transport::Peer;

/// The vehicle, once known.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LockedVehicle {
    /// MAVLink system id.
    pub system_id: u8,
    /// Component id of the autopilot.
    pub component_id: u8,
    /// Where its frames come from and ours go.
    pub peer: Peer,
}

/// What to do with a received frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// From the vehicle: use it.
    Accept,
    /// This heartbeat locked the vehicle: use it.
    Locked(LockedVehicle),
    /// From another sender: drop and count.
    Foreign,
    /// No vehicle yet and this frame does not establish one.
    NotYet,
}

/// The lock state.
#[derive(Clone, Debug, Default)]
pub struct VehicleLock {
    want_system: Option<u8>,
    want_peer: Option<Peer>,
    locked: Option<LockedVehicle>,
}

impl VehicleLock {
    /// A lock that accepts the first autopilot matching `system_id` and
    /// `peer` (each `None` = any).
    pub fn new(system_id: Option<u8>, peer: Option<Peer>) -> Self {
        VehicleLock {
            want_system: system_id,
            want_peer: peer,
            locked: None,
        }
    }

    /// The vehicle, if locked.
    pub fn vehicle(&self) -> Option<LockedVehicle> {
        self.locked
    }

    /// Judges a frame from `peer`.
    pub fn judge(&mut self, header: &MavHeader, message: &MavMessage, peer: Peer) -> Verdict {
        if let Some(v) = self.locked {
            return if header.system_id == v.system_id as u32
                && header.component_id == v.component_id
                && peer == v.peer
            {
                Verdict::Accept
            } else {
                Verdict::Foreign
            };
        }
        let MavMessage::HEARTBEAT(h) = message else {
            return Verdict::NotYet;
        };
        let matches = VehicleStatus::of(h).is_autopilot
            && header.system_id <= u8::MAX as u32
            && self
                .want_system
                .is_none_or(|s| s as u32 == header.system_id)
            && self.want_peer.is_none_or(|p| p == peer);
        if !matches {
            return Verdict::NotYet;
        }
        let v = LockedVehicle {
            system_id: header.system_id as u8,
            component_id: header.component_id,
            peer,
        };
        self.locked = Some(v);
        Verdict::Locked(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{Px4Mode, arm, autopilot_heartbeat, onboard_heartbeat};
    use mavlink::dialects::common::{MavAutopilot, MavType};

    fn header(system_id: u32) -> MavHeader {
        MavHeader {
            system_id,
            component_id: 1,
            sequence: 0,
        }
    }

    fn udp(port: u16) -> Peer {
        Peer::Udp(([127, 0, 0, 1], port).into())
    }

    fn px4() -> MavMessage {
        autopilot_heartbeat(MavType::MAV_TYPE_QUADROTOR, Px4Mode::Position, false)
    }

    #[test]
    fn the_first_autopilot_heartbeat_locks_and_strangers_are_foreign() {
        let mut lock = VehicleLock::new(None, None);
        assert_eq!(
            lock.judge(&header(1), &arm((1, 1), true), udp(1)),
            Verdict::NotYet
        );
        // A ground station's or companion's heartbeat does not lock.
        assert_eq!(
            lock.judge(&header(255), &onboard_heartbeat(), udp(2)),
            Verdict::NotYet
        );
        let v = match lock.judge(&header(1), &px4(), udp(3)) {
            Verdict::Locked(v) => v,
            other => panic!("{other:?}"),
        };
        assert_eq!((v.system_id, v.peer), (1, udp(3)));
        assert_eq!(
            lock.judge(&header(1), &arm((1, 1), true), udp(3)),
            Verdict::Accept
        );
        // Same system id from another address, or another system: foreign.
        assert_eq!(lock.judge(&header(1), &px4(), udp(4)), Verdict::Foreign);
        assert_eq!(lock.judge(&header(2), &px4(), udp(3)), Verdict::Foreign);
        assert_eq!(lock.vehicle(), Some(v));
    }

    #[test]
    fn other_components_of_the_vehicle_system_are_foreign() {
        let mut lock = VehicleLock::new(None, None);
        assert!(matches!(
            lock.judge(&header(1), &px4(), udp(3)),
            Verdict::Locked(_)
        ));
        // A gimbal (component 154) of system 1 on the same link: its
        // heartbeat and its odometry are not the autopilot's.
        let gimbal = MavHeader {
            component_id: 154,
            ..header(1)
        };
        let mut hb = px4();
        if let MavMessage::HEARTBEAT(h) = &mut hb {
            h.autopilot = MavAutopilot::MAV_AUTOPILOT_INVALID;
            h.mavtype = MavType::MAV_TYPE_GIMBAL;
        }
        assert_eq!(lock.judge(&gimbal, &hb, udp(3)), Verdict::Foreign);
        assert_eq!(
            lock.judge(&gimbal, &arm((1, 1), true), udp(3)),
            Verdict::Foreign
        );
        assert_eq!(lock.judge(&header(1), &px4(), udp(3)), Verdict::Accept);
    }

    #[test]
    fn only_a_px4_heartbeat_locks() {
        let mut lock = VehicleLock::new(None, None);
        for autopilot in [
            MavAutopilot::MAV_AUTOPILOT_INVALID,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavAutopilot::MAV_AUTOPILOT_GENERIC,
        ] {
            let mut hb = px4();
            if let MavMessage::HEARTBEAT(h) = &mut hb {
                h.autopilot = autopilot;
            }
            assert_eq!(
                lock.judge(&header(1), &hb, udp(3)),
                Verdict::NotYet,
                "{autopilot:?}"
            );
        }
    }

    #[test]
    fn configured_system_and_address_are_required() {
        let mut lock = VehicleLock::new(Some(7), Some(udp(9)));
        assert_eq!(lock.judge(&header(1), &px4(), udp(9)), Verdict::NotYet);
        assert_eq!(lock.judge(&header(7), &px4(), udp(8)), Verdict::NotYet);
        assert!(matches!(
            lock.judge(&header(7), &px4(), udp(9)),
            Verdict::Locked(_)
        ));
    }
}
