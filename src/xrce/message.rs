//! XRCE messages: the header, submessages at 4-byte boundaries, and the
//! payloads an agent reads and writes, each with its encoder and decoder
//! (the agent answers PX4; the plant, playing PX4, sends the other half).
//! Layouts: `docs/xrce_wire.md` §3–§6.

use super::cdr::{CdrError, CdrReader, CdrWriter, Endian};

/// Session id of a message outside any session, with a client key.
pub const SESSION_NONE_WITH_KEY: u8 = 0x00;
/// Session id of a message outside any session, without a key (PX4's
/// CREATE_CLIENT and ping).
pub const SESSION_NONE_WITHOUT_KEY: u8 = 0x80;
/// The session id PX4 always asks for.
pub const PX4_SESSION_ID: u8 = 0x81;
/// The stream without sequencing (ACKNACK, HEARTBEAT, replies to
/// CREATE_CLIENT and pings).
pub const STREAM_NONE: u8 = 0x00;
/// The first best-effort stream (PX4 writes samples on it and reads DATA
/// from it).
pub const STREAM_BEST_EFFORT: u8 = 0x01;
/// The first reliable stream (entity creation, READ_DATA; the agent's
/// STATUS replies).
pub const STREAM_RELIABLE: u8 = 0x80;
/// "XRCE".
pub const COOKIE: [u8; 4] = *b"XRCE";
/// Protocol version 1.0.
pub const VERSION: [u8; 2] = [1, 0];
/// eProsima's vendor id (what PX4's client sends; we send it too).
pub const VENDOR_EPROSIMA: [u8; 2] = [0x01, 0x0F];

/// Whether a stream is reliable.
pub fn is_reliable(stream_id: u8) -> bool {
    stream_id >= 0x80
}

/// A malformed message.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MessageError {
    /// The payload does not decode.
    #[error("XRCE submessage {id}: {source}")]
    Cdr {
        /// Submessage id.
        id: u8,
        /// The CDR error.
        source: CdrError,
    },
    /// Shorter than a header.
    #[error("XRCE message of {0} bytes: shorter than its header")]
    ShortHeader(usize),
    /// A submessage longer than what is left.
    #[error("XRCE submessage {id} at offset {at} declares {len} bytes, {have} left")]
    SubmessageLength {
        /// Submessage id.
        id: u8,
        /// Where its header is.
        at: usize,
        /// Its declared length.
        len: usize,
        /// Bytes left.
        have: usize,
    },
    /// A value out of its range.
    #[error("XRCE submessage {id}: {what}")]
    Invalid {
        /// Submessage id.
        id: u8,
        /// What is wrong.
        what: String,
    },
}

/// The message header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MessageHeader {
    /// Session (0x00–0x7F carry the client key, 0x80–0xFF do not).
    pub session_id: u8,
    /// Stream.
    pub stream_id: u8,
    /// Sequence number on the stream (little-endian on the wire).
    pub sequence: u16,
    /// The client key, present iff `session_id < 0x80`.
    pub client_key: Option<[u8; 4]>,
}

impl MessageHeader {
    /// Its length on the wire.
    pub fn len(&self) -> usize {
        if self.session_id < 0x80 { 8 } else { 4 }
    }

    /// Whether the header is empty (never: for clippy's `len` rule).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Appends it to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        out.push(self.session_id);
        out.push(self.stream_id);
        out.extend_from_slice(&self.sequence.to_le_bytes());
        if self.session_id < 0x80 {
            out.extend_from_slice(&self.client_key.unwrap_or_default());
        }
    }

    /// Reads it from the start of `message`.
    pub fn decode(message: &[u8]) -> Result<Self, MessageError> {
        if message.len() < 4 {
            return Err(MessageError::ShortHeader(message.len()));
        }
        let session_id = message[0];
        let client_key = if session_id < 0x80 {
            if message.len() < 8 {
                return Err(MessageError::ShortHeader(message.len()));
            }
            Some([message[4], message[5], message[6], message[7]])
        } else {
            None
        };
        Ok(MessageHeader {
            session_id,
            stream_id: message[1],
            sequence: u16::from_le_bytes([message[2], message[3]]),
            client_key,
        })
    }
}

/// Submessage ids.
pub mod id {
    /// CREATE_CLIENT.
    pub const CREATE_CLIENT: u8 = 0;
    /// CREATE.
    pub const CREATE: u8 = 1;
    /// GET_INFO (the ping).
    pub const GET_INFO: u8 = 2;
    /// DELETE.
    pub const DELETE: u8 = 3;
    /// STATUS_AGENT.
    pub const STATUS_AGENT: u8 = 4;
    /// STATUS.
    pub const STATUS: u8 = 5;
    /// INFO.
    pub const INFO: u8 = 6;
    /// WRITE_DATA.
    pub const WRITE_DATA: u8 = 7;
    /// READ_DATA.
    pub const READ_DATA: u8 = 8;
    /// DATA.
    pub const DATA: u8 = 9;
    /// ACKNACK.
    pub const ACKNACK: u8 = 10;
    /// HEARTBEAT.
    pub const HEARTBEAT: u8 = 11;
    /// RESET.
    pub const RESET: u8 = 12;
    /// FRAGMENT.
    pub const FRAGMENT: u8 = 13;
    /// TIMESTAMP.
    pub const TIMESTAMP: u8 = 14;
    /// TIMESTAMP_REPLY.
    pub const TIMESTAMP_REPLY: u8 = 15;
}

/// Flag bit 0: the payload is little-endian.
pub const FLAG_LITTLE_ENDIAN: u8 = 0x01;
/// CREATE: reuse an existing object.
pub const FLAG_REUSE: u8 = 0x02;
/// CREATE: replace an existing object.
pub const FLAG_REPLACE: u8 = 0x04;
/// FRAGMENT: the last one.
pub const FLAG_LAST_FRAGMENT: u8 = 0x02;

/// One submessage of a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Submessage<'a> {
    /// Its id.
    pub id: u8,
    /// Its flags.
    pub flags: u8,
    /// The payload.
    pub payload: &'a [u8],
    /// Offset of the payload from the message start (CDR alignment).
    pub offset: usize,
}

impl<'a> Submessage<'a> {
    /// The payload's byte order.
    pub fn endian(&self) -> Endian {
        if self.flags & FLAG_LITTLE_ENDIAN != 0 {
            Endian::Little
        } else {
            Endian::Big
        }
    }

    /// A CDR reader of the payload, aligned from the message start.
    pub fn reader(&self) -> CdrReader<'a> {
        CdrReader::at_offset(self.payload, self.endian(), self.offset)
    }
}

/// The submessages of `message` after its header, in order; the first
/// malformed one ends the list with its error.
pub fn submessages(message: &[u8]) -> Result<(MessageHeader, Vec<Submessage<'_>>), MessageError> {
    let (header, iter) = submessage_iter(message)?;
    Ok((header, iter.collect::<Result<_, _>>()?))
}

/// The header of `message` and an iterator over its submessages, in
/// order, without collecting them (nothing is allocated): it yields the
/// first malformed one's error, then ends.
pub fn submessage_iter(
    message: &[u8],
) -> Result<(MessageHeader, SubmessageIter<'_>), MessageError> {
    let header = MessageHeader::decode(message)?;
    let at = header.len();
    Ok((
        header,
        SubmessageIter {
            message,
            at,
            failed: false,
        },
    ))
}

/// The submessages of a message ([`submessage_iter`]).
#[derive(Clone, Debug)]
pub struct SubmessageIter<'a> {
    message: &'a [u8],
    at: usize,
    failed: bool,
}

impl<'a> Iterator for SubmessageIter<'a> {
    type Item = Result<Submessage<'a>, MessageError>;

    fn next(&mut self) -> Option<Self::Item> {
        let message = self.message;
        let at = self.at.div_ceil(4) * 4;
        if self.failed || at + 4 > message.len() {
            return None;
        }
        let id = message[at];
        let flags = message[at + 1];
        let len = u16::from_le_bytes([message[at + 2], message[at + 3]]) as usize;
        let start = at + 4;
        if start + len > message.len() {
            self.failed = true;
            return Some(Err(MessageError::SubmessageLength {
                id,
                at,
                len,
                have: message.len() - start,
            }));
        }
        self.at = start + len;
        Some(Ok(Submessage {
            id,
            flags,
            payload: &message[start..start + len],
            offset: start,
        }))
    }
}

/// Appends a submessage to the message in `out` (which holds its header
/// and any submessages before): pads to 4 bytes, writes the subheader,
/// lets `payload` write little-endian CDR aligned from the message start,
/// and fills in the length.
pub fn push_submessage(
    out: &mut Vec<u8>,
    id: u8,
    flags: u8,
    payload: impl FnOnce(&mut CdrWriter<'_>),
) {
    while out.len() % 4 != 0 {
        out.push(0);
    }
    let sub = out.len();
    out.extend_from_slice(&[id, flags | FLAG_LITTLE_ENDIAN, 0, 0]);
    let start = out.len();
    payload(&mut CdrWriter::at_offset(out, Endian::Little, start));
    let len = (out.len() - start) as u16;
    out[sub + 2..sub + 4].copy_from_slice(&len.to_le_bytes());
}

fn cdr(id: u8) -> impl Fn(CdrError) -> MessageError {
    move |source| MessageError::Cdr { id, source }
}

/// An object id: 12-bit id and 4-bit kind, big-endian on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ObjectId(pub [u8; 2]);

/// Object kinds.
pub mod kind {
    /// A participant.
    pub const PARTICIPANT: u8 = 0x01;
    /// A topic.
    pub const TOPIC: u8 = 0x02;
    /// A publisher.
    pub const PUBLISHER: u8 = 0x03;
    /// A subscriber.
    pub const SUBSCRIBER: u8 = 0x04;
    /// A data writer.
    pub const DATAWRITER: u8 = 0x05;
    /// A data reader.
    pub const DATAREADER: u8 = 0x06;
    /// A requester (eProsima).
    pub const REQUESTER: u8 = 0x07;
    /// A replier (eProsima).
    pub const REPLIER: u8 = 0x08;
    /// The agent.
    pub const AGENT: u8 = 0x0D;
    /// The client.
    pub const CLIENT: u8 = 0x0E;
}

impl ObjectId {
    /// The agent object (`FF FD`).
    pub const AGENT: ObjectId = ObjectId([0xFF, 0xFD]);
    /// The client object (`FF FE`).
    pub const CLIENT: ObjectId = ObjectId([0xFF, 0xFE]);

    /// Object `id` (12 bits) of `kind`.
    pub fn new(id: u16, kind: u8) -> Self {
        let v = ((id & 0x0FFF) << 4) | (kind as u16 & 0x0F);
        ObjectId(v.to_be_bytes())
    }

    /// The 12-bit id.
    pub fn id(&self) -> u16 {
        u16::from_be_bytes(self.0) >> 4
    }

    /// The kind.
    pub fn kind(&self) -> u8 {
        self.0[1] & 0x0F
    }
}

/// A request id (big-endian on the wire) and the object it is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BaseObjectRequest {
    /// Request id.
    pub request_id: [u8; 2],
    /// Object id.
    pub object_id: ObjectId,
}

impl BaseObjectRequest {
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(BaseObjectRequest {
            request_id: r.array()?,
            object_id: ObjectId(r.array()?),
        })
    }

    fn write(&self, w: &mut CdrWriter<'_>) {
        w.bytes(&self.request_id).bytes(&self.object_id.0);
    }
}

/// Result status values.
pub mod status {
    /// OK.
    pub const OK: u8 = 0x00;
    /// OK, an existing object matched.
    pub const OK_MATCHED: u8 = 0x01;
    /// The object exists.
    pub const ERR_ALREADY_EXISTS: u8 = 0x82;
    /// Refused.
    pub const ERR_DENIED: u8 = 0x83;
    /// No such object.
    pub const ERR_UNKNOWN_REFERENCE: u8 = 0x84;
    /// Malformed.
    pub const ERR_INVALID_DATA: u8 = 0x85;
    /// Another version.
    pub const ERR_INCOMPATIBLE: u8 = 0x86;
    /// Out of resources.
    pub const ERR_RESOURCES: u8 = 0x87;
}

/// CREATE_CLIENT: a client asks for a session.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CreateClient {
    /// Protocol version.
    pub version: [u8; 2],
    /// Vendor.
    pub vendor: [u8; 2],
    /// The client's key.
    pub client_key: [u8; 4],
    /// The session it asks for.
    pub session_id: u8,
    /// The largest message it takes, bytes.
    pub mtu: u16,
}

impl CreateClient {
    /// Reads the payload.
    pub fn decode(s: &Submessage<'_>) -> Result<Self, MessageError> {
        let e = cdr(s.id);
        let mut r = s.reader();
        let cookie: [u8; 4] = r.array().map_err(&e)?;
        if cookie != COOKIE {
            return Err(MessageError::Invalid {
                id: s.id,
                what: format!("cookie {cookie:02X?}, not \"XRCE\""),
            });
        }
        let version = r.array().map_err(&e)?;
        let vendor = r.array().map_err(&e)?;
        let client_key = r.array().map_err(&e)?;
        let session_id = r.u8().map_err(&e)?;
        if r.bool().map_err(&e)? {
            // Properties: a sequence of (name, value) strings.
            for _ in 0..r.u32().map_err(&e)? {
                r.string().map_err(&e)?;
                r.string().map_err(&e)?;
            }
        }
        let mtu = r.u16().map_err(&e)?;
        Ok(CreateClient {
            version,
            vendor,
            client_key,
            session_id,
            mtu,
        })
    }

    /// Appends it (no properties).
    pub fn push(&self, out: &mut Vec<u8>) {
        push_submessage(out, id::CREATE_CLIENT, 0, |w| {
            w.bytes(&COOKIE)
                .bytes(&self.version)
                .bytes(&self.vendor)
                .bytes(&self.client_key)
                .u8(self.session_id)
                .bool(false)
                .u16(self.mtu);
        });
    }
}

/// Appends STATUS_AGENT with `status` (the reply to CREATE_CLIENT).
pub fn push_status_agent(out: &mut Vec<u8>, status: u8) {
    push_submessage(out, id::STATUS_AGENT, 0, |w| {
        w.u8(status)
            .u8(0)
            .bytes(&COOKIE)
            .bytes(&VERSION)
            .bytes(&VENDOR_EPROSIMA)
            .bool(false);
    });
}

/// The status of a STATUS_AGENT.
pub fn decode_status_agent(s: &Submessage<'_>) -> Result<u8, MessageError> {
    s.reader().u8().map_err(cdr(s.id))
}

/// STATUS: the reply to a CREATE or DELETE.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Status {
    /// What it answers.
    pub request: BaseObjectRequest,
    /// The result.
    pub status: u8,
}

impl Status {
    /// Appends it.
    pub fn push(&self, out: &mut Vec<u8>) {
        push_submessage(out, id::STATUS, 0, |w| {
            self.request.write(w);
            w.u8(self.status).u8(0);
        });
    }

    /// Reads it.
    pub fn decode(s: &Submessage<'_>) -> Result<Self, MessageError> {
        let e = cdr(s.id);
        let mut r = s.reader();
        Ok(Status {
            request: BaseObjectRequest::read(&mut r).map_err(&e)?,
            status: r.u8().map_err(&e)?,
        })
    }
}

/// GET_INFO (the client's ping) or DELETE: the request alone (GET_INFO's
/// info mask is not needed to answer).
pub fn decode_request(s: &Submessage<'_>) -> Result<BaseObjectRequest, MessageError> {
    BaseObjectRequest::read(&mut s.reader()).map_err(cdr(s.id))
}

/// The ping: GET_INFO for the agent's activity.
pub fn push_get_info(out: &mut Vec<u8>) {
    push_submessage(out, id::GET_INFO, 0, |w| {
        BaseObjectRequest {
            request_id: [0x00, 0x0A],
            object_id: ObjectId::AGENT,
        }
        .write(w);
        w.u32(0x02);
    });
}

/// Appends the INFO that answers a ping `request`: the agent's
/// configuration and activity, available; `in_session` says the pinging
/// endpoint has a session (PX4 reconnects when it reads that it has not).
pub fn push_info(out: &mut Vec<u8>, request: &BaseObjectRequest, in_session: bool) {
    push_submessage(out, id::INFO, 0, |w| {
        request.write(w);
        w.u8(status::OK).u8(in_session as u8);
        // Configuration: the agent's representation.
        w.bool(true)
            .u8(kind::AGENT)
            .bytes(&COOKIE)
            .bytes(&VERSION)
            .bytes(&VENDOR_EPROSIMA)
            .bool(false);
        // Activity: available, no locators.
        w.bool(true).u8(kind::AGENT).i16(1).u32(0);
    });
}

/// Whether an INFO reply says the agent is available and the session is
/// known: `(available, in_session)`.
pub fn decode_info(s: &Submessage<'_>) -> Result<(bool, bool), MessageError> {
    let e = cdr(s.id);
    let mut r = s.reader();
    BaseObjectRequest::read(&mut r).map_err(&e)?;
    let _status = r.u8().map_err(&e)?;
    let in_session = r.u8().map_err(&e)? != 0;
    if r.bool().map_err(&e)? {
        let _kind = r.u8().map_err(&e)?;
        let _: [u8; 8] = r.array().map_err(&e)?;
        r.bool().map_err(&e)?;
    }
    let mut available = false;
    if r.bool().map_err(&e)? {
        let _kind = r.u8().map_err(&e)?;
        available = r.i16().map_err(&e)? > 0;
    }
    Ok((available, in_session))
}

/// How a CREATE describes its object.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Representation {
    /// The name of an agent-side profile.
    Reference(String),
    /// A Fast-DDS XML profile.
    Xml(String),
    /// A binary representation (its own CDR, origin at its first byte).
    Binary(Vec<u8>),
}

/// CREATE: one object.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Create {
    /// Request and object.
    pub request: BaseObjectRequest,
    /// Reuse / replace flags.
    pub flags: u8,
    /// The representation.
    pub representation: Representation,
    /// The parent object (participant, publisher or subscriber); `None`
    /// for a participant.
    pub parent: Option<ObjectId>,
    /// A participant's domain.
    pub domain_id: Option<i16>,
}

impl Create {
    /// Reads it.
    pub fn decode(s: &Submessage<'_>) -> Result<Self, MessageError> {
        let e = cdr(s.id);
        let mut r = s.reader();
        let request = BaseObjectRequest::read(&mut r).map_err(&e)?;
        let kind = r.u8().map_err(&e)?;
        if kind != request.object_id.kind() {
            return Err(MessageError::Invalid {
                id: s.id,
                what: format!(
                    "object kind {kind} differs from its id's {}",
                    request.object_id.kind()
                ),
            });
        }
        let representation = match r.u8().map_err(&e)? {
            0x01 => Representation::Reference(r.string().map_err(&e)?),
            0x02 => Representation::Xml(r.string().map_err(&e)?),
            0x03 => Representation::Binary(r.octets().map_err(&e)?.to_vec()),
            f => {
                return Err(MessageError::Invalid {
                    id: s.id,
                    what: format!("representation format {f}"),
                });
            }
        };
        let (parent, domain_id) = match kind {
            kind::PARTICIPANT => (None, Some(r.i16().map_err(&e)?)),
            kind::TOPIC
            | kind::PUBLISHER
            | kind::SUBSCRIBER
            | kind::DATAWRITER
            | kind::DATAREADER
            | kind::REQUESTER
            | kind::REPLIER => (Some(ObjectId(r.array().map_err(&e)?)), None),
            other => {
                return Err(MessageError::Invalid {
                    id: s.id,
                    what: format!("object kind {other} is not created here"),
                });
            }
        };
        Ok(Create {
            request,
            flags: s.flags & (FLAG_REUSE | FLAG_REPLACE),
            representation,
            parent,
            domain_id,
        })
    }

    /// Appends it.
    pub fn push(&self, out: &mut Vec<u8>) {
        push_submessage(out, id::CREATE, self.flags, |w| {
            self.request.write(w);
            w.u8(self.request.object_id.kind());
            match &self.representation {
                Representation::Reference(s) => w.u8(0x01).string(s),
                Representation::Xml(s) => w.u8(0x02).string(s),
                Representation::Binary(b) => w.u8(0x03).octets(b),
            };
            if let Some(d) = self.domain_id {
                w.i16(d);
            }
            if let Some(p) = self.parent {
                w.bytes(&p.0);
            }
        });
    }
}

/// WRITE_DATA (from the client) or DATA (to it): a request and one raw
/// sample (CDR body, its own alignment origin, no encapsulation header).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sample<'a> {
    /// WRITE_DATA: the writer; DATA: the READ_DATA's request and the reader.
    pub request: BaseObjectRequest,
    /// The serialized sample.
    pub data: &'a [u8],
}

impl<'a> Sample<'a> {
    /// Reads a WRITE_DATA or DATA payload (FORMAT_DATA).
    pub fn decode(s: &Submessage<'a>) -> Result<Self, MessageError> {
        let e = cdr(s.id);
        if s.flags & 0x0E != 0 {
            return Err(MessageError::Invalid {
                id: s.id,
                what: format!(
                    "data format 0x{:02X} (only FORMAT_DATA is read)",
                    s.flags & 0x0E
                ),
            });
        }
        let mut r = s.reader();
        let request = BaseObjectRequest::read(&mut r).map_err(&e)?;
        Ok(Sample {
            request,
            data: r.rest(),
        })
    }

    /// Appends it as submessage `id` (WRITE_DATA or DATA).
    pub fn push(&self, out: &mut Vec<u8>, id: u8) {
        push_submessage(out, id, 0, |w| {
            self.request.write(w);
            w.bytes(self.data);
        });
    }
}

/// READ_DATA: where and how to deliver a reader's samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReadData {
    /// The reader.
    pub request: BaseObjectRequest,
    /// The stream DATA is to go on.
    pub preferred_stream: u8,
    /// Samples to deliver: `None` one; `Some(0xFFFF)` without end.
    pub max_samples: Option<u16>,
}

impl ReadData {
    /// Reads it.
    pub fn decode(s: &Submessage<'_>) -> Result<Self, MessageError> {
        let e = cdr(s.id);
        let mut r = s.reader();
        let request = BaseObjectRequest::read(&mut r).map_err(&e)?;
        let preferred_stream = r.u8().map_err(&e)?;
        let _format = r.u8().map_err(&e)?;
        if r.bool().map_err(&e)? {
            r.string().map_err(&e)?;
        }
        let max_samples = if r.bool().map_err(&e)? {
            let m = r.u16().map_err(&e)?;
            for _ in 0..3 {
                r.u16().map_err(&e)?;
            }
            Some(m)
        } else {
            None
        };
        Ok(ReadData {
            request,
            preferred_stream,
            max_samples,
        })
    }

    /// Appends it.
    pub fn push(&self, out: &mut Vec<u8>) {
        push_submessage(out, id::READ_DATA, 0, |w| {
            self.request.write(w);
            w.u8(self.preferred_stream).u8(0).bool(false);
            match self.max_samples {
                Some(m) => {
                    w.bool(true).u16(m).u16(0).u16(0).u16(0);
                }
                None => {
                    w.bool(false);
                }
            }
        });
    }
}

/// ACKNACK or HEARTBEAT about a reliable stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    /// ACKNACK: everything before `first_unacked` arrived; bit i of
    /// `nack` says `first_unacked + i` is missing.
    AckNack {
        /// First sequence number not received.
        first_unacked: u16,
        /// Missing ones from there.
        nack: u16,
        /// The stream.
        stream_id: u8,
    },
    /// HEARTBEAT: the sender holds `first_unacked..=last_unacked`.
    Heartbeat {
        /// First held.
        first_unacked: u16,
        /// Last sent.
        last_unacked: u16,
        /// The stream.
        stream_id: u8,
    },
}

impl Reliability {
    /// Reads an ACKNACK or HEARTBEAT.
    pub fn decode(s: &Submessage<'_>) -> Result<Self, MessageError> {
        let e = cdr(s.id);
        let mut r = s.reader();
        let first_unacked = r.u16().map_err(&e)?;
        match s.id {
            id::ACKNACK => {
                let [high, low] = r.array().map_err(&e)?;
                Ok(Reliability::AckNack {
                    first_unacked,
                    nack: u16::from_be_bytes([high, low]),
                    stream_id: r.u8().map_err(&e)?,
                })
            }
            _ => Ok(Reliability::Heartbeat {
                first_unacked,
                last_unacked: r.u16().map_err(&e)?,
                stream_id: r.u8().map_err(&e)?,
            }),
        }
    }

    /// Appends it.
    pub fn push(&self, out: &mut Vec<u8>) {
        match *self {
            Reliability::AckNack {
                first_unacked,
                nack,
                stream_id,
            } => push_submessage(out, id::ACKNACK, 0, |w| {
                w.u16(first_unacked)
                    .bytes(&nack.to_be_bytes())
                    .u8(stream_id);
            }),
            Reliability::Heartbeat {
                first_unacked,
                last_unacked,
                stream_id,
            } => push_submessage(out, id::HEARTBEAT, 0, |w| {
                w.u16(first_unacked).u16(last_unacked).u8(stream_id);
            }),
        }
    }
}

/// A time as XRCE carries it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct XrceTime {
    /// Seconds.
    pub seconds: i32,
    /// Nanoseconds.
    pub nanoseconds: u32,
}

impl XrceTime {
    /// From nanoseconds.
    pub fn from_nanos(ns: i64) -> Self {
        XrceTime {
            seconds: ns.div_euclid(1_000_000_000) as i32,
            nanoseconds: ns.rem_euclid(1_000_000_000) as u32,
        }
    }

    /// In nanoseconds.
    pub fn nanos(&self) -> i64 {
        self.seconds as i64 * 1_000_000_000 + self.nanoseconds as i64
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(XrceTime {
            seconds: r.i32()?,
            nanoseconds: r.u32()?,
        })
    }

    fn write(&self, w: &mut CdrWriter<'_>) {
        w.i32(self.seconds).u32(self.nanoseconds);
    }
}

/// TIMESTAMP: the client's clock when it sent it.
pub fn decode_timestamp(s: &Submessage<'_>) -> Result<XrceTime, MessageError> {
    XrceTime::read(&mut s.reader()).map_err(cdr(s.id))
}

/// Appends TIMESTAMP.
pub fn push_timestamp(out: &mut Vec<u8>, t: XrceTime) {
    push_submessage(out, id::TIMESTAMP, 0, |w| t.write(w));
}

/// TIMESTAMP_REPLY: when the agent sent it, when it received the
/// TIMESTAMP, and the TIMESTAMP's own time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TimestampReply {
    /// The agent's clock at sending.
    pub transmit: XrceTime,
    /// The agent's clock at receiving the TIMESTAMP.
    pub receive: XrceTime,
    /// The TIMESTAMP's time (the client's clock).
    pub originate: XrceTime,
}

impl TimestampReply {
    /// Appends it.
    pub fn push(&self, out: &mut Vec<u8>) {
        push_submessage(out, id::TIMESTAMP_REPLY, 0, |w| {
            self.transmit.write(w);
            self.receive.write(w);
            self.originate.write(w);
        });
    }

    /// Reads it.
    pub fn decode(s: &Submessage<'_>) -> Result<Self, MessageError> {
        let e = cdr(s.id);
        let mut r = s.reader();
        Ok(TimestampReply {
            transmit: XrceTime::read(&mut r).map_err(&e)?,
            receive: XrceTime::read(&mut r).map_err(&e)?,
            originate: XrceTime::read(&mut r).map_err(&e)?,
        })
    }
}

#[cfg(test)]
mod tests;
