//! The messages of the wire contract (DESIGN.md §8), built and read in one
//! place: heartbeats, commands and their acknowledgements, actuator
//! setpoints, status texts, and PX4's custom-mode encoding.

use mavlink::dialects::common::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage,
    MavModeFlag, MavResult, MavSeverity, MavState, MavType, SET_ACTUATOR_CONTROL_TARGET_DATA,
    STATUSTEXT_DATA,
};

/// How often both ends send HEARTBEAT.
pub const LINK_HEARTBEAT_PERIOD: std::time::Duration = std::time::Duration::from_secs(1);

/// Message ids the daemon asks the vehicle to stream.
pub const ODOMETRY_ID: u32 = 331;
/// ATTITUDE_QUATERNION, the fallback attitude source.
pub const ATTITUDE_QUATERNION_ID: u32 = 31;
/// ESC_STATUS (rpm, voltage, current of 4 ESCs per message; PX4 streams it
/// to a companion on request).
pub const ESC_STATUS_ID: u32 = 291;
/// LOCAL_POSITION_NED, the fallback position source.
pub const LOCAL_POSITION_NED_ID: u32 = 32;

/// PX4's main flight modes, as they appear in `custom_mode` (PX4
/// `px4_custom_mode.h`: main mode in bits 16–23, sub mode in bits 24–31).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Px4Mode {
    /// Position control (main mode 3).
    Position,
    /// Auto / loiter, PX4's hold (main 4, sub 3): where control goes back to.
    Hold,
    /// Offboard (main 6): the daemon's setpoints drive the vehicle.
    Offboard,
    /// Any other mode, by its raw main and sub mode.
    Other(u8, u8),
}

impl Px4Mode {
    /// `(main, sub)`.
    pub const fn main_sub(self) -> (u8, u8) {
        match self {
            Px4Mode::Position => (3, 0),
            Px4Mode::Hold => (4, 3),
            Px4Mode::Offboard => (6, 0),
            Px4Mode::Other(m, s) => (m, s),
        }
    }

    /// The `custom_mode` word of HEARTBEAT.
    pub const fn custom_mode(self) -> u32 {
        let (main, sub) = self.main_sub();
        ((main as u32) << 16) | ((sub as u32) << 24)
    }

    /// Reads a `custom_mode` word.
    pub fn from_custom_mode(word: u32) -> Self {
        Px4Mode::from_main_sub(((word >> 16) & 0xff) as u8, ((word >> 24) & 0xff) as u8)
    }

    /// Reads main and sub mode (as DO_SET_MODE's param2 and param3 carry
    /// them).
    pub fn from_main_sub(main: u8, sub: u8) -> Self {
        match (main, sub) {
            (3, _) => Px4Mode::Position,
            (4, 3) => Px4Mode::Hold,
            (6, _) => Px4Mode::Offboard,
            (m, s) => Px4Mode::Other(m, s),
        }
    }

    /// A name for logs.
    pub fn name(self) -> String {
        match self {
            Px4Mode::Position => "POSCTL".into(),
            Px4Mode::Hold => "AUTO.LOITER".into(),
            Px4Mode::Offboard => "OFFBOARD".into(),
            Px4Mode::Other(m, s) => format!("mode {m}.{s}"),
        }
    }
}

/// The daemon's own heartbeat (an onboard controller, not an autopilot).
pub fn onboard_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A PX4 autopilot's heartbeat in `mode`, armed or not.
pub fn autopilot_heartbeat(mavtype: MavType, mode: Px4Mode, armed: bool) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: mode.custom_mode(),
        mavtype,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode,
        system_status: if armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        },
        mavlink_version: 3,
    })
}

/// What a vehicle's heartbeat says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VehicleStatus {
    /// Whether the heartbeat is a PX4 autopilot's (`MAV_AUTOPILOT_PX4`, and
    /// not a GCS or a companion component): the only kind whose
    /// `custom_mode` the daemon reads as PX4 modes, and the only kind it
    /// locks onto.
    pub is_autopilot: bool,
    /// Armed.
    pub armed: bool,
    /// PX4 mode.
    pub mode: Px4Mode,
}

impl VehicleStatus {
    /// Reads a heartbeat.
    pub fn of(h: &HEARTBEAT_DATA) -> Self {
        VehicleStatus {
            is_autopilot: h.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4
                && h.mavtype != MavType::MAV_TYPE_GCS
                && h.mavtype != MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            armed: h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            mode: Px4Mode::from_custom_mode(h.custom_mode),
        }
    }
}

fn command(target: (u8, u8), command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: target.0,
        target_component: target.1,
        confirmation: 0,
    })
}

/// MAV_CMD_SET_MESSAGE_INTERVAL: stream `message_id` every `interval_us`.
pub fn set_message_interval(target: (u8, u8), message_id: u32, interval_us: f32) -> MavMessage {
    command(
        target,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [message_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// MAV_CMD_COMPONENT_ARM_DISARM.
pub fn arm(target: (u8, u8), armed: bool) -> MavMessage {
    command(
        target,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [if armed { 1.0 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// MAV_CMD_DO_SET_MODE to a PX4 custom mode.
pub fn set_mode(target: (u8, u8), mode: Px4Mode) -> MavMessage {
    let (main, sub) = mode.main_sub();
    command(
        target,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            main as f32,
            sub as f32,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}

/// COMMAND_ACK for `command` with `result`, addressed to `target`.
pub fn command_ack(target: (u8, u8), command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: target.0,
        target_component: target.1,
    })
}

/// SET_ACTUATOR_CONTROL_TARGET, group 0: `controls[i] = u_i / u_max,i` in
/// [0, 1], NaN in unused slots.
pub fn actuator_setpoint(target: (u8, u8), time_usec: u64, controls: [f32; 8]) -> MavMessage {
    MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
        time_usec,
        controls,
        group_mlx: 0,
        target_system: target.0,
        target_component: target.1,
    })
}

/// STATUSTEXT (cut to the message's 50 characters, on a char boundary).
pub fn status_text(severity: MavSeverity, text: &str) -> MavMessage {
    let mut end = text.len().min(50);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text[..end].into(),
        id: 0,
        chunk_seq: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_custom_modes_encode_as_px4_does() {
        // PX4 px4_custom_mode.h: offboard is main mode 6 → 0x0006_0000;
        // AUTO.LOITER is main 4, sub 3 → 0x0304_0000.
        assert_eq!(Px4Mode::Offboard.custom_mode(), 0x0006_0000);
        assert_eq!(Px4Mode::Hold.custom_mode(), 0x0304_0000);
        for m in [
            Px4Mode::Position,
            Px4Mode::Hold,
            Px4Mode::Offboard,
            Px4Mode::Other(4, 4),
        ] {
            assert_eq!(Px4Mode::from_custom_mode(m.custom_mode()), m);
        }
    }

    #[test]
    fn heartbeats_say_who_is_an_autopilot() {
        let MavMessage::HEARTBEAT(h) = onboard_heartbeat() else {
            unreachable!()
        };
        assert!(!VehicleStatus::of(&h).is_autopilot);
        let MavMessage::HEARTBEAT(h) =
            autopilot_heartbeat(MavType::MAV_TYPE_QUADROTOR, Px4Mode::Offboard, true)
        else {
            unreachable!()
        };
        let s = VehicleStatus::of(&h);
        assert!(s.is_autopilot && s.armed && s.mode == Px4Mode::Offboard);
    }

    #[test]
    fn status_text_is_cut_on_a_char_boundary() {
        let long = "é".repeat(40);
        let MavMessage::STATUSTEXT(t) = status_text(MavSeverity::MAV_SEVERITY_INFO, &long) else {
            unreachable!()
        };
        assert_eq!(t.text.to_str().unwrap(), "é".repeat(25));
    }
}
