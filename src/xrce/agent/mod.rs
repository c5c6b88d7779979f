//! The XRCE agent side of one PX4 client, as a plain synchronous state
//! machine: [`Agent::receive`] takes one message from PX4 and returns what
//! happened and what to send back; [`Agent::publish`] makes the DATA of a
//! sample for one of PX4's readers; [`Agent::tick`] sends the heartbeats
//! of unacknowledged replies. No I/O, no clock of its own (the caller
//! passes the time for TIMESTAMP_REPLY), one client: the transport keeps
//! to one peer. What it answers, and why: `docs/xrce_wire.md` §8–§9.

use std::collections::HashMap;

use super::cdr::{CdrReader, Endian};
use super::message::{
    BaseObjectRequest, Create, CreateClient, MessageError, MessageHeader, ObjectId, ReadData,
    Reliability, Representation, STREAM_BEST_EFFORT, STREAM_NONE, STREAM_RELIABLE, Sample, Status,
    Submessage, TimestampReply, XrceTime, decode_request, decode_timestamp, id, is_reliable, kind,
    push_info, push_status_agent, status, submessage_iter, submessages,
};
use super::px4_msgs::Px4Topic;
use super::streams::{BestEffortInput, ReliableInput, ReliableOutput};

/// What a message from PX4 did.
#[derive(Clone, Debug, PartialEq)]
pub enum AgentEvent {
    /// A session began (`restarted`: the same client and session again,
    /// as after PX4's reconnection; its objects are kept).
    SessionUp {
        /// The client key.
        client_key: [u8; 4],
        /// Whether it was a restart of the session already known.
        restarted: bool,
    },
    /// PX4 deleted its session.
    SessionClosed,
    /// A topic of ours was created under another namespace than the
    /// agent's: another vehicle's, not flown.
    OtherNamespace {
        /// Its DDS name as PX4 sent it.
        name: String,
    },
    /// A topic of ours was created (a writer or a reader of PX4's).
    TopicCreated {
        /// Which.
        topic: Px4Topic,
        /// Its DDS name as PX4 sent it.
        name: String,
    },
    /// PX4 asked for a topic's samples: [`Agent::publish`] now reaches it.
    ReaderReady(Px4Topic),
    /// A sample PX4 published.
    Sample {
        /// Its topic.
        topic: Px4Topic,
        /// The serialized sample.
        data: Vec<u8>,
    },
}

/// What the agent counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AgentCounters {
    /// Messages that did not decode.
    pub malformed: u64,
    /// Messages of no session the agent knows.
    pub foreign: u64,
    /// Samples of topics the daemon does not use.
    pub other_samples: u64,
    /// Objects created.
    pub created: u64,
    /// Topics of ours created under a namespace other than the agent's
    /// (another vehicle's), taken as foreign.
    pub other_namespace: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Client {
    key: [u8; 4],
    session_id: u8,
    mtu: u16,
}

#[derive(Clone, Debug, PartialEq, Eq)]
enum Object {
    Topic(Option<Px4Topic>),
    /// A datawriter or datareader, and its topic object.
    Endpoint(ObjectId),
    Other,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Reader {
    request: BaseObjectRequest,
    stream: u8,
}

/// One PX4 client's agent.
#[derive(Debug, Default)]
pub struct Agent {
    client: Option<Client>,
    objects: HashMap<ObjectId, Object>,
    readers: HashMap<Px4Topic, Reader>,
    reliable_in: ReliableInput,
    best_effort_in: BestEffortInput,
    reliable_out: ReliableOutput,
    best_effort_seq: u16,
    fragments: Vec<u8>,
    counters: AgentCounters,
    namespace: Option<String>,
}

/// What [`Agent::receive`] returns, and [`Agent::receive_into`] fills.
#[derive(Debug, Default)]
pub struct Received {
    /// What happened.
    pub events: Vec<AgentEvent>,
    /// Messages to send back, in order.
    pub replies: Vec<Vec<u8>>,
    /// Byte buffers of samples already handed on, kept for the next ones.
    spare: Vec<Vec<u8>>,
}

impl Received {
    /// Empties it for the next message, keeping its buffers: the events'
    /// and the samples' bytes (so a sample that fits in one already used
    /// allocates nothing).
    pub fn clear(&mut self) {
        for e in self.events.drain(..) {
            if let AgentEvent::Sample { mut data, .. } = e {
                data.clear();
                self.spare.push(data);
            }
        }
        self.replies.clear();
    }

    fn push_sample(&mut self, topic: Px4Topic, bytes: &[u8]) {
        let mut data = self.spare.pop().unwrap_or_default();
        data.extend_from_slice(bytes);
        self.events.push(AgentEvent::Sample { topic, data });
    }
}

impl Agent {
    /// An agent with no client yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// An agent that takes only the topics under PX4's namespace `ns`
    /// (`uxrce_dds_client -n ns`: `rt/ns/fmu/…`; `None`: any namespace,
    /// including none).
    pub fn with_namespace(ns: Option<String>) -> Self {
        Agent {
            namespace: ns,
            ..Self::default()
        }
    }

    /// What it counted.
    pub fn counters(&self) -> AgentCounters {
        self.counters
    }

    /// Whether a session is up.
    pub fn in_session(&self) -> bool {
        self.client.is_some()
    }

    /// The largest message the client takes, bytes.
    pub fn mtu(&self) -> Option<u16> {
        self.client.map(|c| c.mtu)
    }

    /// Whether PX4 reads `topic` (it created the reader and asked for data).
    pub fn reads(&self, topic: Px4Topic) -> bool {
        self.readers.contains_key(&topic)
    }

    fn header(&self, stream_id: u8, sequence: u16) -> Vec<u8> {
        client_header(
            self.client.expect("a header is made in a session"),
            stream_id,
            sequence,
        )
    }

    /// Takes one message from PX4; `agent_time_ns` is the agent's clock
    /// (for TIMESTAMP_REPLY).
    pub fn receive(&mut self, message: &[u8], agent_time_ns: i64) -> Received {
        let mut r = Received::default();
        self.receive_into(message, agent_time_ns, &mut r);
        r
    }

    /// [`Agent::receive`] into `r` (cleared first, its buffers reused): a
    /// best-effort sample, what PX4 streams its topics as, then allocates
    /// nothing once `r` has held one as long.
    pub fn receive_into(&mut self, message: &[u8], agent_time_ns: i64, r: &mut Received) {
        r.clear();
        let (header, subs) = match submessage_iter(message) {
            Ok(x) if x.1.clone().all(|s| s.is_ok()) => x,
            _ => {
                self.counters.malformed += 1;
                return;
            }
        };
        let subs = || subs.clone().flatten();
        if header.session_id == 0x00 || header.session_id == 0x80 {
            for s in subs() {
                self.sessionless(message, &header, &s, r);
            }
            return;
        }
        let ours = self.client.is_some_and(|c| {
            c.session_id == header.session_id
                && (header.session_id >= 0x80 || header.client_key == Some(c.key))
        });
        if !ours {
            self.counters.foreign += 1;
            // A client we lost (an agent restart): say so to its pings.
            for s in subs().filter(|s| s.id == id::GET_INFO) {
                if let Ok(req) = decode_request(&s) {
                    let mut m = message[..header.len()].to_vec();
                    push_info(&mut m, &req, false);
                    r.replies.push(m);
                }
            }
            return;
        }
        match header.stream_id {
            STREAM_NONE => {
                for s in subs() {
                    self.submessage(&s, header.stream_id, agent_time_ns, r);
                }
            }
            sid if is_reliable(sid) => {
                let delivered = self.reliable_in.receive(header.sequence, message);
                for m in delivered {
                    match submessages(&m) {
                        Ok((_, subs)) => {
                            for s in &subs {
                                self.submessage(s, sid, agent_time_ns, r);
                            }
                        }
                        Err(_) => self.counters.malformed += 1,
                    }
                }
                self.send_acknack(sid, r);
            }
            sid => {
                if self.best_effort_in.accept(header.sequence) {
                    for s in subs() {
                        self.submessage(&s, sid, agent_time_ns, r);
                    }
                }
            }
        }
    }

    fn send_acknack(&mut self, stream_id: u8, r: &mut Received) {
        let mut m = self.header(STREAM_NONE, 0);
        self.reliable_in.acknack(stream_id as u16).push(&mut m);
        r.replies.push(m);
    }

    /// Messages outside a session: the ping, CREATE_CLIENT, and DELETE of
    /// the client.
    fn sessionless(
        &mut self,
        message: &[u8],
        header: &MessageHeader,
        s: &Submessage<'_>,
        r: &mut Received,
    ) {
        match s.id {
            id::GET_INFO => {
                if let Ok(req) = decode_request(s) {
                    let mut m = message[..header.len()].to_vec();
                    push_info(&mut m, &req, self.client.is_some());
                    r.replies.push(m);
                }
            }
            id::CREATE_CLIENT => match CreateClient::decode(s) {
                Ok(c) => self.create_client(c, r),
                Err(_) => self.counters.malformed += 1,
            },
            id::DELETE => {
                if let Ok(req) = decode_request(s) {
                    let mut m = message[..header.len()].to_vec();
                    Status {
                        request: req,
                        status: status::OK,
                    }
                    .push(&mut m);
                    r.replies.push(m);
                }
            }
            _ => self.counters.foreign += 1,
        }
    }

    fn create_client(&mut self, c: CreateClient, r: &mut Received) {
        let status_of = if c.version[0] != 1 {
            status::ERR_INCOMPATIBLE
        } else if c.client_key == [0; 4] {
            status::ERR_INVALID_DATA
        } else {
            status::OK
        };
        let client = Client {
            key: c.client_key,
            session_id: c.session_id,
            mtu: c.mtu,
        };
        if status_of == status::OK {
            let restarted = self
                .client
                .is_some_and(|k| k.key == client.key && k.session_id == client.session_id);
            if !restarted {
                self.objects.clear();
                self.readers.clear();
            }
            self.client = Some(client);
            self.reliable_in = ReliableInput::default();
            self.best_effort_in = BestEffortInput::default();
            self.reliable_out.reset();
            self.best_effort_seq = 0;
            self.fragments.clear();
            r.events.push(AgentEvent::SessionUp {
                client_key: client.key,
                restarted,
            });
        }
        // The reply goes in the client's session (stream 0, seq 0).
        let mut m = client_header(client, STREAM_NONE, 0);
        push_status_agent(&mut m, status_of);
        r.replies.push(m);
    }

    /// Queues a reliable reply (STATUS) on the agent's stream 0x80.
    fn reliable_reply(&mut self, body: Vec<u8>, r: &mut Received) {
        let client = self.client.expect("in a session");
        let header = |seq: u16| client_header(client, STREAM_RELIABLE, seq);
        r.replies.extend(self.reliable_out.push(body, header));
    }

    fn status_reply(&mut self, request: BaseObjectRequest, on: u8, code: u8, r: &mut Received) {
        let mut body = Vec::new();
        // The header is added by the stream: the body's submessage aligns
        // as after a 4-byte header.
        body.extend_from_slice(&[0; 4]);
        Status {
            request,
            status: code,
        }
        .push(&mut body);
        let body = body.split_off(4);
        if is_reliable(on) {
            self.reliable_reply(body, r);
        } else {
            let seq = self.next_best_effort();
            let mut m = self.header(STREAM_BEST_EFFORT, seq);
            m.extend_from_slice(&body);
            r.replies.push(m);
        }
    }

    fn next_best_effort(&mut self) -> u16 {
        let s = self.best_effort_seq;
        self.best_effort_seq = s.wrapping_add(1);
        s
    }

    fn submessage(&mut self, s: &Submessage<'_>, stream: u8, agent_time_ns: i64, r: &mut Received) {
        let result: Result<(), MessageError> = (|| {
            match s.id {
                id::CREATE => {
                    let c = Create::decode(s)?;
                    let code = self.create(&c, r);
                    self.status_reply(c.request, stream, code, r);
                }
                id::READ_DATA => {
                    let rd = ReadData::decode(s)?;
                    self.read_data(rd, stream, r);
                }
                id::WRITE_DATA => {
                    let sample = Sample::decode(s)?;
                    match self.topic_of(sample.request.object_id) {
                        Some(topic) => r.push_sample(topic, sample.data),
                        None => self.counters.other_samples += 1,
                    }
                }
                id::HEARTBEAT => {
                    if let Reliability::Heartbeat {
                        first_unacked,
                        last_unacked,
                        stream_id,
                    } = Reliability::decode(s)?
                    {
                        self.reliable_in.heartbeat(first_unacked, last_unacked);
                        self.send_acknack(stream_id, r);
                    }
                }
                id::ACKNACK => {
                    if let Reliability::AckNack {
                        first_unacked,
                        nack,
                        ..
                    } = Reliability::decode(s)?
                    {
                        let client = self.client.expect("in a session");
                        let header = |seq: u16| client_header(client, STREAM_RELIABLE, seq);
                        r.replies
                            .extend(self.reliable_out.acknack(first_unacked, nack, header));
                    }
                }
                id::GET_INFO => {
                    let req = decode_request(s)?;
                    let mut m = self.header(STREAM_NONE, 0);
                    push_info(&mut m, &req, true);
                    r.replies.push(m);
                }
                id::TIMESTAMP => {
                    let t = decode_timestamp(s)?;
                    let now = XrceTime::from_nanos(agent_time_ns);
                    let mut m = self.header(STREAM_NONE, 0);
                    TimestampReply {
                        transmit: now,
                        receive: now,
                        originate: t,
                    }
                    .push(&mut m);
                    r.replies.push(m);
                }
                id::DELETE => {
                    let req = decode_request(s)?;
                    if req.object_id.kind() == kind::CLIENT {
                        let mut m = self.header(STREAM_NONE, 0);
                        Status {
                            request: req,
                            status: status::OK,
                        }
                        .push(&mut m);
                        r.replies.push(m);
                        *self = Agent {
                            counters: self.counters,
                            namespace: self.namespace.take(),
                            ..Agent::default()
                        };
                        r.events.push(AgentEvent::SessionClosed);
                    } else {
                        let known = self.objects.remove(&req.object_id).is_some();
                        let code = if known {
                            status::OK
                        } else {
                            status::ERR_UNKNOWN_REFERENCE
                        };
                        self.status_reply(req, stream, code, r);
                    }
                }
                id::FRAGMENT => {
                    self.fragments.extend_from_slice(s.payload);
                    if s.flags & super::message::FLAG_LAST_FRAGMENT != 0 {
                        // The reassembled submessages, aligned as after a
                        // 4-byte header.
                        let mut m = self.header(stream, 0);
                        m.append(&mut self.fragments);
                        if let Ok((_, subs)) = submessages(&m) {
                            for inner in &subs {
                                if inner.id != id::FRAGMENT {
                                    self.submessage(inner, stream, agent_time_ns, r);
                                }
                            }
                        } else {
                            self.counters.malformed += 1;
                        }
                    }
                }
                _ => {}
            }
            Ok(())
        })();
        if result.is_err() {
            self.counters.malformed += 1;
        }
    }

    /// Records an object; the STATUS code for it.
    fn create(&mut self, c: &Create, r: &mut Received) -> u8 {
        let oid = c.request.object_id;
        let object = match oid.kind() {
            kind::TOPIC => match &c.representation {
                Representation::Binary(blob) => {
                    let mut b = CdrReader::new(blob, Endian::Little);
                    match b.string() {
                        Ok(name) => match Px4Topic::parse(&name) {
                            Some((_, ns))
                                if self.namespace.is_some() && ns != self.namespace.as_deref() =>
                            {
                                self.counters.other_namespace += 1;
                                r.events.push(AgentEvent::OtherNamespace { name });
                                Object::Topic(None)
                            }
                            Some((t, _)) => {
                                r.events.push(AgentEvent::TopicCreated { topic: t, name });
                                Object::Topic(Some(t))
                            }
                            None => Object::Topic(None),
                        },
                        Err(_) => return status::ERR_INVALID_DATA,
                    }
                }
                _ => Object::Topic(None),
            },
            kind::DATAWRITER | kind::DATAREADER => match &c.representation {
                Representation::Binary(blob) if blob.len() >= 2 => {
                    Object::Endpoint(ObjectId([blob[0], blob[1]]))
                }
                _ => Object::Other,
            },
            _ => Object::Other,
        };
        // Replace, reuse or not: the agent keeps no DDS entity to clash
        // with, so every create succeeds (PX4 ≥ 1.16 drops the whole
        // session when one fails).
        self.objects.insert(oid, object);
        self.counters.created += 1;
        status::OK
    }

    fn topic_of(&self, endpoint: ObjectId) -> Option<Px4Topic> {
        match self.objects.get(&endpoint)? {
            Object::Endpoint(topic) => match self.objects.get(topic)? {
                Object::Topic(t) => *t,
                _ => None,
            },
            _ => None,
        }
    }

    fn read_data(&mut self, rd: ReadData, stream: u8, r: &mut Received) {
        match self.topic_of(rd.request.object_id) {
            Some(topic) => {
                self.readers.insert(
                    topic,
                    Reader {
                        request: rd.request,
                        stream: rd.preferred_stream,
                    },
                );
                r.events.push(AgentEvent::ReaderReady(topic));
            }
            None if self.objects.contains_key(&rd.request.object_id) => {}
            None => self.status_reply(rd.request, stream, status::ERR_UNKNOWN_REFERENCE, r),
        }
    }

    /// The message carrying `sample` to PX4's reader of `topic`, or `None`
    /// when PX4 does not read it (no session, no reader, no READ_DATA).
    pub fn publish(&mut self, topic: Px4Topic, sample: &[u8]) -> Option<Vec<u8>> {
        let mut out = Vec::new();
        self.publish_into(topic, sample, &mut out).then_some(out)
    }

    /// [`publish`](Self::publish) into `out` (cleared first, its capacity
    /// reused: a sample on a best-effort stream, as PX4 reads
    /// `actuator_motors`, allocates nothing); `false` when PX4 does not
    /// read `topic`.
    pub fn publish_into(&mut self, topic: Px4Topic, sample: &[u8], out: &mut Vec<u8>) -> bool {
        out.clear();
        let Some(reader) = self.readers.get(&topic).copied() else {
            return false;
        };
        let data = Sample {
            request: reader.request,
            data: sample,
        };
        if is_reliable(reader.stream) {
            // The stream keeps the body to send it again.
            let mut body = vec![0; 4];
            data.push(&mut body, id::DATA);
            let body = body.split_off(4);
            let mut r = Received::default();
            self.reliable_reply(body, &mut r);
            match r.replies.first() {
                Some(m) => {
                    out.extend_from_slice(m);
                    true
                }
                None => false,
            }
        } else {
            let seq = self.next_best_effort();
            let client = self.client.expect("a reader exists in a session");
            encode_client_header(client, reader.stream, seq, out);
            data.push(out, id::DATA);
            true
        }
    }

    /// The `samples` for PX4's readers of their topics as one best-effort
    /// message in `out` (cleared first, its capacity reused): one sequence
    /// number, so they arrive together or not at all. Sent as separate
    /// messages, a later one overtaking an earlier one on the network
    /// (UDP reorders) makes PX4's best-effort stream drop the earlier as
    /// old: `actuator_motors` lost behind its own `offboard_control_mode`.
    /// Returns which samples the message carries; the others (not read by
    /// PX4, read on another or a reliable stream, or past the client's
    /// MTU) are left for [`publish_into`](Self::publish_into). `out` is
    /// empty when it carries none.
    pub fn publish_together_into<const N: usize>(
        &mut self,
        samples: [(Px4Topic, &[u8]); N],
        out: &mut Vec<u8>,
    ) -> [bool; N] {
        out.clear();
        let mut carried = [false; N];
        let Some(client) = self.client else {
            return carried;
        };
        let mut stream = None;
        for (k, (topic, sample)) in samples.iter().enumerate() {
            let Some(reader) = self.readers.get(topic).copied() else {
                continue;
            };
            if is_reliable(reader.stream) || stream.is_some_and(|s| s != reader.stream) {
                continue;
            }
            let before = out.len();
            if stream.is_none() {
                stream = Some(reader.stream);
                let seq = self.next_best_effort();
                encode_client_header(client, reader.stream, seq, out);
            }
            Sample {
                request: reader.request,
                data: sample,
            }
            .push(out, id::DATA);
            if out.len() > usize::from(client.mtu) && before > 0 {
                out.truncate(before);
                continue;
            }
            carried[k] = true;
        }
        carried
    }

    /// The HEARTBEAT for the agent's unacknowledged replies (call every
    /// 200 ms, as eProsima's agent does).
    pub fn tick(&mut self) -> Option<Vec<u8>> {
        let hb = self.reliable_out.heartbeat(STREAM_RELIABLE)?;
        let mut m = self.header(STREAM_NONE, 0);
        hb.push(&mut m);
        Some(m)
    }
}

/// A message header in `c`'s session.
fn client_header(c: Client, stream_id: u8, sequence: u16) -> Vec<u8> {
    let mut out = Vec::with_capacity(64);
    encode_client_header(c, stream_id, sequence, &mut out);
    out
}

/// Appends a message header in `c`'s session to `out`.
fn encode_client_header(c: Client, stream_id: u8, sequence: u16, out: &mut Vec<u8>) {
    MessageHeader {
        session_id: c.session_id,
        stream_id,
        sequence,
        client_key: (c.session_id < 0x80).then_some(c.key),
    }
    .encode(out);
}

#[cfg(test)]
mod tests;
