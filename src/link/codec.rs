//! MAVLink 2 framing: bytes ⇄ messages of the common dialect.
//!
//! The decoder walks a buffer (one UDP datagram, or what a serial port has
//! delivered so far) frame by frame. Every frame that is not a valid,
//! known MAVLink 2 message comes back as a [`FrameError`] that names why,
//! so the caller can count it and go on: garbage never stops the stream.
//! MAVLink 1 frames are skipped whole (and reported) when their length is
//! readable.
//!
//! With a [`Verifier`] (signing on), each decoded frame must also pass the
//! signature and replay checks of [`super::signing`]; without one, a signed
//! frame is taken as an unsigned one would be (its signature unchecked).

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message, calculate_crc};

use super::signing::{Signing, Verifier, wall_ticks};

/// MAVLink 2 start-of-frame marker.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 1 start-of-frame marker.
pub const STX_V1: u8 = 0xFE;
/// Bytes before the payload: STX, len, incompat, compat, seq, sysid, compid,
/// msgid (3).
const HEADER_LEN: usize = 10;
/// CRC bytes after the payload.
const CRC_LEN: usize = 2;
/// Signature bytes after the CRC when the frame is signed.
const SIGNATURE_LEN: usize = super::signing::SIGNATURE_LEN;
/// The only incompatibility flag of MAVLink 2: the frame is signed.
const IFLAG_SIGNED: u8 = 0x01;
/// Largest MAVLink 2 frame, bytes.
pub const MAX_FRAME_LEN: usize = HEADER_LEN + 255 + CRC_LEN + SIGNATURE_LEN;

/// A decoded frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Sender system and component, sequence number.
    pub header: MavHeader,
    /// The message.
    pub message: MavMessage,
}

/// Why bytes were dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, thiserror::Error)]
pub enum FrameError {
    /// Bytes that do not start a frame (skipped up to the next marker).
    #[error("{0} bytes of garbage before a frame marker")]
    Garbage(usize),
    /// The buffer ends inside a frame.
    #[error("truncated frame ({have} of {need} bytes)")]
    Truncated {
        /// Bytes present.
        have: usize,
        /// Bytes the header announces.
        need: usize,
    },
    /// A MAVLink 1 frame (this link speaks MAVLink 2 only).
    #[error("MAVLink 1 frame (message {0}) ignored")]
    Version1(u8),
    /// Incompatibility flags this decoder does not understand.
    #[error("unsupported incompatibility flags {0:#04x}")]
    Flags(u8),
    /// A message id the common dialect does not define.
    #[error("unknown message id {0}")]
    UnknownMessage(u32),
    /// The checksum does not match.
    #[error("bad CRC on message {0}")]
    BadCrc(u32),
    /// The payload does not decode (bad enum value, too long).
    #[error("message {0} does not decode")]
    Payload(u32),
    /// Signing is on and the frame is unsigned (and not allowed unsigned).
    #[error("unsigned message {0} while signing is on")]
    Unsigned(u32),
    /// The signature does not match the key.
    #[error("bad signature on message {0}")]
    BadSignature(u32),
    /// A validly signed frame whose timestamp is not newer than its
    /// stream's last (or, opening a stream, over a minute old): a replay.
    #[error("replayed message {0} (signing timestamp not newer)")]
    Replay(u32),
    /// A validly signed frame that would open one stream too many.
    #[error("message {0} opens a signing stream beyond the table")]
    TooManyStreams(u32),
}

impl FrameError {
    /// Its name in counters (`garbage`, `bad_crc`, `unsigned`, …).
    pub fn name(&self) -> &'static str {
        match self {
            FrameError::Garbage(_) => "garbage",
            FrameError::Truncated { .. } => "truncated",
            FrameError::Version1(_) => "mavlink1",
            FrameError::Flags(_) => "bad_flags",
            FrameError::UnknownMessage(_) => "unknown_message",
            FrameError::BadCrc(_) => "bad_crc",
            FrameError::Payload(_) => "bad_payload",
            FrameError::Unsigned(_) => "unsigned",
            FrameError::BadSignature(_) => "bad_signature",
            FrameError::Replay(_) => "replay",
            FrameError::TooManyStreams(_) => "signing_streams_full",
        }
    }
}

/// The result of looking at the front of a buffer.
#[derive(Clone, Debug, PartialEq)]
// Boxing the frame would allocate on every received message.
#[allow(clippy::large_enum_variant)]
pub enum Decoded {
    /// A frame, and the bytes it used.
    Frame(Frame, usize),
    /// Dropped bytes and why.
    Dropped(FrameError, usize),
    /// The buffer ends inside a frame: keep the bytes and wait for more
    /// (streams), or drop them (datagrams: [`decode_datagram`] reports
    /// [`FrameError::Truncated`]).
    Incomplete(FrameError),
    /// The buffer is empty.
    Empty,
}

/// Decodes the first frame of `buf`.
pub fn decode_front(buf: &[u8]) -> Decoded {
    let Some(&first) = buf.first() else {
        return Decoded::Empty;
    };
    if first != STX_V2 && first != STX_V1 {
        let skip = buf
            .iter()
            .position(|&b| b == STX_V2 || b == STX_V1)
            .unwrap_or(buf.len());
        return Decoded::Dropped(FrameError::Garbage(skip), skip);
    }
    if first == STX_V1 {
        // STX, len, seq, sys, comp, msgid, payload, crc.
        let Some(&len) = buf.get(1) else {
            return Decoded::Incomplete(FrameError::Truncated { have: 1, need: 8 });
        };
        let need = 6 + len as usize + CRC_LEN;
        if buf.len() < need {
            return Decoded::Incomplete(FrameError::Truncated {
                have: buf.len(),
                need,
            });
        }
        return Decoded::Dropped(FrameError::Version1(buf.get(5).copied().unwrap_or(0)), need);
    }
    if buf.len() < HEADER_LEN {
        return Decoded::Incomplete(FrameError::Truncated {
            have: buf.len(),
            need: HEADER_LEN + CRC_LEN,
        });
    }
    let len = buf[1] as usize;
    let flags = buf[2];
    let signed = flags & IFLAG_SIGNED != 0;
    let need = HEADER_LEN + len + CRC_LEN + if signed { SIGNATURE_LEN } else { 0 };
    if flags & !IFLAG_SIGNED != 0 {
        // Without knowing the flag we cannot know the length: resync on the
        // next marker.
        return Decoded::Dropped(FrameError::Flags(flags), 1);
    }
    if buf.len() < need {
        return Decoded::Incomplete(FrameError::Truncated {
            have: buf.len(),
            need,
        });
    }
    let msgid = u32::from_le_bytes([buf[7], buf[8], buf[9], 0]);
    let crc_at = HEADER_LEN + len;
    let crc = u16::from_le_bytes([buf[crc_at], buf[crc_at + 1]]);
    let payload = &buf[HEADER_LEN..crc_at];
    if crc != calculate_crc(&buf[1..crc_at], MavMessage::extra_crc(msgid)) {
        // A frame that fails its CRC may be garbage that happened to hold a
        // marker: skip only the marker and look for the next one.
        let error = match MavMessage::default_message_from_id(msgid) {
            None => FrameError::UnknownMessage(msgid),
            Some(_) => FrameError::BadCrc(msgid),
        };
        return Decoded::Dropped(error, 1);
    }
    match MavMessage::parse(MavlinkVersion::V2, msgid, payload) {
        Ok(message) => Decoded::Frame(
            Frame {
                header: MavHeader {
                    system_id: buf[5] as u32,
                    component_id: buf[6],
                    sequence: buf[4],
                },
                message,
            },
            need,
        ),
        Err(mavlink::error::ParserError::UnknownMessage { .. }) => {
            Decoded::Dropped(FrameError::UnknownMessage(msgid), need)
        }
        Err(_) => Decoded::Dropped(FrameError::Payload(msgid), need),
    }
}

/// A decoded frame through the verifier, when there is one.
fn verified(
    verifier: &mut Option<&mut Verifier>,
    frame: Frame,
    raw: &[u8],
) -> Result<Frame, FrameError> {
    match verifier {
        Some(v) => v.check(raw).map(|()| frame),
        None => Ok(frame),
    }
}

/// Decodes every frame of one datagram, calling `on` with each frame or
/// error in order; with `verifier`, frames that fail signing are errors.
pub fn decode_datagram(
    mut buf: &[u8],
    mut verifier: Option<&mut Verifier>,
    mut on: impl FnMut(Result<Frame, FrameError>),
) {
    loop {
        match decode_front(buf) {
            Decoded::Empty => return,
            Decoded::Frame(frame, used) => {
                on(verified(&mut verifier, frame, &buf[..used]));
                buf = &buf[used..];
            }
            Decoded::Dropped(error, used) => {
                on(Err(error));
                buf = &buf[used..];
            }
            Decoded::Incomplete(error) => {
                on(Err(error));
                return;
            }
        }
    }
}

/// Decoder for a byte stream (serial): keeps a partial frame between reads.
#[derive(Debug, Default)]
pub struct StreamDecoder {
    pending: Vec<u8>,
}

impl StreamDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        StreamDecoder {
            pending: Vec::with_capacity(2 * MAX_FRAME_LEN),
        }
    }

    /// Appends `bytes` and calls `on` for every complete frame or error;
    /// with `verifier`, frames that fail signing are errors.
    pub fn push(
        &mut self,
        bytes: &[u8],
        mut verifier: Option<&mut Verifier>,
        mut on: impl FnMut(Result<Frame, FrameError>),
    ) {
        self.pending.extend_from_slice(bytes);
        let mut at = 0;
        loop {
            match decode_front(&self.pending[at..]) {
                Decoded::Empty | Decoded::Incomplete(_) => break,
                Decoded::Frame(frame, used) => {
                    on(verified(&mut verifier, frame, &self.pending[at..at + used]));
                    at += used;
                }
                Decoded::Dropped(error, used) => {
                    on(Err(error));
                    at += used;
                }
            }
        }
        self.pending.drain(..at);
    }
}

/// Encodes messages as one sender (system, component), numbering them,
/// and signing them when it has a [`Signing`].
pub struct Encoder {
    system_id: u8,
    component_id: u8,
    sequence: u8,
    raw: MAVLinkV2MessageRaw,
    signing: Option<Signing>,
    signed: [u8; MAX_FRAME_LEN],
}

impl Encoder {
    /// An encoder for sender `system_id`/`component_id`.
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Encoder {
            system_id,
            component_id,
            sequence: 0,
            raw: MAVLinkV2MessageRaw::new(),
            signing: None,
            signed: [0; MAX_FRAME_LEN],
        }
    }

    /// The same sender, signing every frame.
    pub fn signed(system_id: u8, component_id: u8, signing: Signing) -> Self {
        Encoder {
            signing: Some(signing),
            ..Encoder::new(system_id, component_id)
        }
    }

    /// The sender's system id.
    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    /// The sender's component id.
    pub fn component_id(&self) -> u8 {
        self.component_id
    }

    /// Serializes `message` as the next frame; the bytes stay valid until the
    /// next call. Allocates nothing.
    pub fn encode(&mut self, message: &MavMessage) -> &[u8] {
        let header = MavHeader {
            system_id: self.system_id as u32,
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.raw = MAVLinkV2MessageRaw::new();
        self.raw.serialize_message(header, message);
        let Some(signing) = &self.signing else {
            return self.raw.raw_bytes();
        };
        // The same frame with the signed flag (which the CRC covers), then
        // link id, timestamp and signature.
        let raw = self.raw.raw_bytes();
        let crc_at = raw.len() - CRC_LEN;
        let out = &mut self.signed;
        out[..crc_at].copy_from_slice(&raw[..crc_at]);
        out[2] |= IFLAG_SIGNED;
        let msgid = u32::from_le_bytes([out[7], out[8], out[9], 0]);
        let crc = calculate_crc(&out[1..crc_at], MavMessage::extra_crc(msgid));
        out[crc_at..crc_at + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
        let mut at = crc_at + CRC_LEN;
        out[at] = signing.link_id();
        let ts = signing.next_timestamp(wall_ticks());
        out[at + 1..at + 7].copy_from_slice(&ts.to_le_bytes()[..6]);
        at += 7;
        let signature = signing.key().signature(&out[..at]);
        out[at..at + 6].copy_from_slice(&signature);
        &out[..at + 6]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{actuator_setpoint, arm, onboard_heartbeat, status_text};
    use mavlink::dialects::common::MavSeverity;

    fn samples() -> Vec<MavMessage> {
        vec![
            onboard_heartbeat(),
            arm((1, 1), true),
            actuator_setpoint(
                (1, 1),
                123_456,
                [0.1, 0.2, 0.3, 0.4, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
            ),
            status_text(MavSeverity::MAV_SEVERITY_WARNING, "wrenchpilot: failsafe"),
        ]
    }

    fn collect(buf: &[u8]) -> Vec<Result<Frame, FrameError>> {
        let mut out = Vec::new();
        decode_datagram(buf, None, |f| out.push(f));
        out
    }

    /// NaN != NaN: compare through the debug text.
    fn same(a: &MavMessage, b: &MavMessage) -> bool {
        format!("{a:?}") == format!("{b:?}")
    }

    #[test]
    fn encoded_frames_decode_to_the_same_messages_and_sender() {
        let mut enc = Encoder::new(42, 191);
        let mut datagram = Vec::new();
        for m in samples() {
            datagram.extend_from_slice(enc.encode(&m));
        }
        let got = collect(&datagram);
        assert_eq!(got.len(), samples().len());
        for (k, (g, m)) in got.iter().zip(samples()).enumerate() {
            let f = g.as_ref().unwrap();
            assert!(same(&f.message, &m), "{k}: {:?}", f.message);
            assert_eq!(
                (f.header.system_id, f.header.component_id, f.header.sequence),
                (42, 191, k as u8)
            );
        }
    }

    #[test]
    fn garbage_truncation_and_corruption_are_reported_and_skipped() {
        let mut enc = Encoder::new(1, 1);
        let good = enc.encode(&arm((1, 1), true)).to_vec();
        // Garbage, then a good frame.
        let mut buf = vec![0x00, 0x13, 0x37];
        buf.extend_from_slice(&good);
        let got = collect(&buf);
        assert_eq!(got[0], Err(FrameError::Garbage(3)));
        assert!(got[1].is_ok());
        // A flipped payload byte: bad CRC, then the next good frame decodes.
        let mut bad = good.clone();
        bad[12] ^= 0x40;
        bad.extend_from_slice(&good);
        let got = collect(&bad);
        assert_eq!(got[0], Err(FrameError::BadCrc(76)));
        assert!(got.iter().any(|f| f.is_ok()), "{got:?}");
        // Truncated.
        let got = collect(&good[..good.len() - 3]);
        assert!(
            matches!(got[..], [Err(FrameError::Truncated { .. })]),
            "{got:?}"
        );
        // An unknown message id with a valid-looking frame.
        let mut unknown = good.clone();
        unknown[7] = 0xff;
        unknown[8] = 0xff;
        assert_eq!(
            collect(&unknown)[0],
            Err(FrameError::UnknownMessage(0xffff))
        );
        // MAVLink 1 heartbeat: skipped whole.
        let v1 = [0xFE, 9, 0, 1, 1, 0, 0, 0, 0, 0, 2, 3, 81, 4, 3, 0xaa, 0xbb];
        let mut buf = v1.to_vec();
        buf.extend_from_slice(&good);
        let got = collect(&buf);
        assert_eq!(got[0], Err(FrameError::Version1(0)));
        assert!(got[1].is_ok());
        // Unknown incompatibility flags.
        let mut flagged = good.clone();
        flagged[2] = 0x04;
        assert_eq!(collect(&flagged)[0], Err(FrameError::Flags(0x04)));
    }

    #[test]
    fn a_stream_split_anywhere_decodes_the_same_frames() {
        let mut enc = Encoder::new(7, 1);
        let mut stream = Vec::new();
        for m in samples() {
            stream.extend_from_slice(enc.encode(&m));
        }
        for cut in 0..stream.len() {
            let mut dec = StreamDecoder::new();
            let mut got = Vec::new();
            dec.push(&stream[..cut], None, |f| got.push(f));
            dec.push(&stream[cut..], None, |f| got.push(f));
            assert_eq!(got.len(), samples().len(), "cut at {cut}");
            assert!(got.iter().all(|f| f.is_ok()), "cut at {cut}: {got:?}");
        }
    }

    #[test]
    fn random_bytes_never_panic() {
        // A seeded xorshift: no dependency needed for noise.
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..2000 {
            let len = (x % 300) as usize;
            let buf: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    if x % 5 == 0 { STX_V2 } else { x as u8 }
                })
                .collect();
            decode_datagram(&buf, None, |_| {});
            StreamDecoder::new().push(&buf, None, |_| {});
        }
    }
}
