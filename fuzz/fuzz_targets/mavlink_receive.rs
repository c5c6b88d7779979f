//! The MAVLink receive path as the daemon runs it: bytes → frames (as
//! datagrams, and as a serial stream cut at a fuzzed point) → the signing
//! check → the vehicle lock → the state and heartbeat mappings.
//!
//! The first byte picks the mode: bit 0 turns signing on; bit 1 makes the
//! CRC of each frame-shaped run of bytes good first, and bit 2 also signs
//! it with the receiver's key, so the fuzzer reaches the payload decoders
//! and the replay table instead of stopping at the checksum.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mavlink::dialects::common::MavMessage;
use mavlink::{Message, calculate_crc};
use wrenchpilot::link::{
    Frame, FrameError, Peer, Signing, SigningKey, StreamDecoder, UnsignedPolicy, VehicleLock,
    VehicleStatus, decode_datagram, from_attitude_and_position, from_odometry,
};

fn map(lock: &mut VehicleLock, f: Result<Frame, FrameError>) {
    let Ok(f) = f else { return };
    let _ = lock.judge(&f.header, &f.message, Peer::Serial);
    match &f.message {
        MavMessage::HEARTBEAT(h) => {
            let _ = VehicleStatus::of(h);
        }
        MavMessage::ODOMETRY(o) => {
            let _ = from_odometry(o);
        }
        MavMessage::ATTITUDE_QUATERNION(a) => {
            let p = Default::default();
            let _ = from_attitude_and_position(a, &p);
        }
        _ => {}
    }
}

/// Walks `bytes` as back-to-back MAVLink 2 frames and makes each one's CRC
/// (and, with `key`, signature) valid.
fn fix_up(bytes: &mut [u8], key: Option<&SigningKey>) {
    let mut at = 0;
    while at + 12 <= bytes.len() {
        if bytes[at] != 0xFD {
            at += 1;
            continue;
        }
        let len = bytes[at + 1] as usize;
        if key.is_some() {
            bytes[at + 2] = 1;
        }
        let signed = bytes[at + 2] == 1;
        let end = at + 12 + len + if signed { 13 } else { 0 };
        if end > bytes.len() {
            return;
        }
        let msgid = u32::from_le_bytes([bytes[at + 7], bytes[at + 8], bytes[at + 9], 0]);
        let crc_at = at + 10 + len;
        let crc = calculate_crc(&bytes[at + 1..crc_at], MavMessage::extra_crc(msgid));
        bytes[crc_at..crc_at + 2].copy_from_slice(&crc.to_le_bytes());
        if let (Some(k), true) = (key, signed) {
            let sig = k.signature(&bytes[at..end - 6]);
            bytes[end - 6..end].copy_from_slice(&sig);
        }
        at = end;
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, bytes)) = data.split_first() else {
        return;
    };
    let key = SigningKey::from_passphrase("fuzz");
    let mut owned;
    let bytes = if mode & 2 == 2 {
        owned = bytes.to_vec();
        fix_up(&mut owned, (mode & 4 == 4).then_some(&key));
        &owned[..]
    } else {
        bytes
    };
    let mut lock = VehicleLock::new(None, None);
    let signing = (mode & 1 == 1)
        .then(|| Signing::starting_at(key.clone(), 1, None, 1 << 40).expect("no timestamp file"));
    let mut verifier = signing
        .as_ref()
        .map(|s| s.verifier(UnsignedPolicy::Px4Allowlist));
    decode_datagram(bytes, verifier.as_mut(), |f| map(&mut lock, f));
    let cut = (mode as usize * 7) % (bytes.len() + 1);
    let mut stream = StreamDecoder::new();
    stream.push(&bytes[..cut], verifier.as_mut(), |f| map(&mut lock, f));
    stream.push(&bytes[cut..], verifier.as_mut(), |f| map(&mut lock, f));
});
