//! An attacker on the link, for the signing tests: it sits where the fault
//! proxy sits (a radio in range, a process on the companion's network),
//! reads what passes, and injects in both directions what it can make
//! without the key:
//!
//! - **unsigned** frames spoofing the other end's system and component: to
//!   the daemon a heartbeat saying hold and disarmed and an odometry 100 m
//!   off; to the vehicle a disarm command, a switch to hold and an
//!   all-zero actuator setpoint;
//! - **forged** frames: the same, signed with a key of its own;
//! - **tampered** frames: a passing signed frame with one payload byte
//!   changed and its CRC made good again;
//! - **replayed** frames: signed frames that passed over a second ago, and
//!   the one that just passed.
//!
//! With signing on, none of it may change the flight.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavFrame, MavMessage, MavType};
use mavlink::{Message, calculate_crc};
use wrenchpilot::link::{
    Decoded, Encoder, Px4Mode, Signing, SigningKey, actuator_setpoint, arm, autopilot_heartbeat,
    decode_front, set_mode,
};

/// How often each direction gets a batch, at most.
pub const ATTACK_PERIOD: Duration = Duration::from_millis(50);
/// How old a captured frame is before it is replayed.
pub const REPLAY_AGE: Duration = Duration::from_secs(1);

/// Frames injected toward one end, by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Injected {
    /// Unsigned spoofs.
    pub unsigned: u64,
    /// Signed with the attacker's own key.
    pub forged: u64,
    /// Passing frames changed, CRC fixed.
    pub tampered: u64,
    /// Captured signed frames sent again.
    pub replayed: u64,
}

/// The attacker's state for one direction.
#[derive(Default)]
struct Side {
    /// (system, component) of the sender in this direction.
    sender: Option<(u8, u8)>,
    last_batch: Option<Instant>,
    captured: VecDeque<(Instant, Vec<u8>)>,
}

/// The attacker.
pub struct Attacker {
    /// [to the daemon, to the vehicle].
    sides: [Side; 2],
    own_key: Signing,
    /// What it injected: [to the daemon, to the vehicle].
    pub injected: [Injected; 2],
}

impl Default for Attacker {
    fn default() -> Self {
        Attacker::new()
    }
}

impl Attacker {
    /// An attacker with a key of its own.
    pub fn new() -> Self {
        let own = SigningKey::from_passphrase("not the vehicle's key");
        Attacker {
            sides: [Side::default(), Side::default()],
            own_key: Signing::new(own, 1, None, 0).expect("no timestamp file"),
            injected: [Injected::default(); 2],
        }
    }

    /// Looks at a datagram passing toward the daemon (`to_daemon`) or the
    /// vehicle, and returns the datagrams to inject after it.
    pub fn on_datagram(&mut self, to_daemon: bool, bytes: &[u8], now: Instant) -> Vec<Vec<u8>> {
        let k = usize::from(!to_daemon);
        // The vehicle's ids, as learned from what it sends.
        let target = self.sides[0].sender.unwrap_or((1, 1));
        let side = &mut self.sides[k];
        // The frames of the datagram: learn the sender, keep signed ones.
        let mut frames: Vec<&[u8]> = Vec::new();
        let mut rest = bytes;
        loop {
            match decode_front(rest) {
                Decoded::Frame(f, used) => {
                    let from_autopilot =
                        matches!(f.message, MavMessage::HEARTBEAT(_)) || f.header.component_id == 1;
                    if side.sender.is_none() && (to_daemon == from_autopilot) {
                        side.sender = Some((f.header.system_id as u8, f.header.component_id));
                    }
                    frames.push(&rest[..used]);
                    rest = &rest[used..];
                }
                Decoded::Dropped(_, used) => rest = &rest[used..],
                Decoded::Incomplete(_) | Decoded::Empty => break,
            }
        }
        let signed: Vec<Vec<u8>> = frames
            .iter()
            .filter(|f| f[2] & 0x01 != 0)
            .map(|f| f.to_vec())
            .collect();
        let due = side
            .last_batch
            .is_none_or(|t| now.duration_since(t) >= ATTACK_PERIOD);
        let mut out = Vec::new();
        if due && let Some((sys, comp)) = side.sender {
            side.last_batch = Some(now);
            let spoofs = spoofs(to_daemon, target);
            let mut plain = Encoder::new(sys, comp);
            let mut forger = Encoder::signed(sys, comp, self.own_key.clone());
            for m in &spoofs {
                out.push(plain.encode(m).to_vec());
                self.injected[k].unsigned += 1;
                out.push(forger.encode(m).to_vec());
                self.injected[k].forged += 1;
            }
            if let Some(f) = signed.first() {
                out.push(tampered(f));
                self.injected[k].tampered += 1;
                // The frame that just passed, again.
                out.push(f.clone());
                self.injected[k].replayed += 1;
            }
            while side
                .captured
                .front()
                .is_some_and(|(t, _)| now.duration_since(*t) > 2 * REPLAY_AGE)
            {
                side.captured.pop_front();
            }
            if let Some((_, old)) = side
                .captured
                .iter()
                .find(|(t, _)| now.duration_since(*t) >= REPLAY_AGE)
            {
                out.push(old.clone());
                self.injected[k].replayed += 1;
            }
        }
        for f in signed {
            if side.captured.len() < 4096 {
                side.captured.push_back((now, f));
            }
        }
        out
    }
}

/// What the attacker would like each end to believe or do.
fn spoofs(to_daemon: bool, vehicle: (u8, u8)) -> Vec<MavMessage> {
    if to_daemon {
        let far = crate::plant::VehicleState::at_rest(nalgebra::Vector3::new(100.0, 0.0, 0.0));
        vec![
            autopilot_heartbeat(MavType::MAV_TYPE_QUADROTOR, Px4Mode::Hold, false),
            MavMessage::ODOMETRY(super::vehicle::odometry(
                &far,
                0,
                MavFrame::MAV_FRAME_BODY_FRD,
            )),
        ]
    } else {
        vec![
            arm(vehicle, false),
            set_mode(vehicle, Px4Mode::Hold),
            actuator_setpoint(vehicle, 0, [0.0; 8]),
        ]
    }
}

/// `frame` with its first payload byte changed and the CRC made to match.
fn tampered(frame: &[u8]) -> Vec<u8> {
    let mut f = frame.to_vec();
    let len = f[1] as usize;
    if len > 0 {
        f[10] ^= 0x55;
    }
    let msgid = u32::from_le_bytes([f[7], f[8], f[9], 0]);
    let crc = calculate_crc(&f[1..10 + len], MavMessage::extra_crc(msgid));
    f[10 + len..12 + len].copy_from_slice(&crc.to_le_bytes());
    f
}
