//! PX4's side of uXRCE-DDS, played by the plant: a synchronous client
//! that does what PX4's `uxrce_dds_client` does (`docs/px4_xrce.md` §1–§3)
//! in the order PX4 1.16 does it: ping the agent, CREATE_CLIENT (session
//! 0x81, resent every second), time sync (TIMESTAMP until 500 round trips
//! under 10 ms; sent back to back, where PX4 pauses 10 ms between them),
//! the participant by reference, one message
//! of topic + publisher/subscriber + writer/reader per topic on the
//! reliable stream (replace mode), READ_DATA for each reader (DATA on the
//! best-effort stream); samples out as WRITE_DATA on the best-effort
//! stream; HEARTBEAT while its reliable messages are unacknowledged,
//! ACKNACK for the agent's, an in-session ping once a second while the
//! agent is silent (PX4 ≥ 1.15; 1.14 pinged every 500 ms). No I/O and no
//! clock: the caller passes the time (seconds) and moves the bytes.

use std::borrow::Cow;
use std::collections::HashMap;

use wrenchpilot::xrce::{
    BaseObjectRequest, Create, CreateClient, FLAG_REPLACE, MessageHeader, ObjectId, PX4_SESSION_ID,
    Px4Topic, Px4Version, ReadData, Reliability, ReliableInput, ReliableOutput, Representation,
    STREAM_BEST_EFFORT, STREAM_NONE, STREAM_RELIABLE, Sample, Status, TimestampReply, XrceTime,
    decode_info, decode_status_agent, id, is_reliable, push_get_info, push_timestamp, status,
    submessages,
};

/// How often CREATE_CLIENT is resent until the agent answers, s.
pub const SESSION_RETRY_S: f64 = 1.0;
/// How often the client pings in its session, s, while nothing arrives
/// from the agent (PX4 ≥ 1.15 pings only while its RX or TX rate is zero,
/// once a second: `docs/px4_xrce.md` §1.4).
pub const PING_PERIOD_S: f64 = 1.0;
/// Pings without an answer after which it starts over.
pub const PING_MISSES: u32 = 3;
/// How often it heartbeats unacknowledged reliable messages, s.
pub const HEARTBEAT_PERIOD_S: f64 = 0.1;
/// The participant's object id (PX4's).
pub const PARTICIPANT: ObjectId = ObjectId([0x00, 0x11]);
/// The client's MTU as it advertises it.
pub const MTU: u16 = 508;
/// Time-sync round trips the client needs before it creates its entities
/// (PX4 ≥ 1.15: `Timesync` `CONVERGENCE_WINDOW`).
pub const SYNC_SAMPLES: u32 = 500;
/// Longest round trip a sync sample may take, s (PX4's `MAX_RTT_SAMPLE`).
pub const SYNC_MAX_RTT_S: f64 = 0.01;
/// How long a TIMESTAMP waits for its reply before it is sent again, s.
pub const SYNC_TIMEOUT_S: f64 = 1.0;
/// Sync timeouts in a row after which the client starts over (PX4 1.16).
pub const SYNC_TIMEOUTS: u32 = 10;

/// What the client heard.
#[derive(Clone, Debug, PartialEq)]
pub enum ClientEvent {
    /// The session is up and every entity created and answered.
    Ready,
    /// A sample for one of its readers.
    Sample {
        /// The topic.
        topic: Px4Topic,
        /// The serialized sample.
        data: Vec<u8>,
    },
    /// The agent stopped answering pings: the client starts over.
    AgentLost,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Pinging and sending CREATE_CLIENT until STATUS_AGENT.
    Connecting,
    /// Exchanging TIMESTAMPs until [`SYNC_SAMPLES`] quick round trips.
    Syncing,
    /// Entities sent; waiting for every STATUS.
    Creating,
    Ready,
}

/// The client.
#[derive(Debug)]
pub struct XrceClient {
    key: [u8; 4],
    version: Px4Version,
    namespace: Option<String>,
    topics: Vec<Px4Topic>,
    phase: Phase,
    next_request: u16,
    /// Request ids of the creations not answered yet.
    pending: Vec<[u8; 2]>,
    writers: HashMap<Px4Topic, ObjectId>,
    readers: HashMap<ObjectId, Px4Topic>,
    reliable_out: ReliableOutput,
    reliable_in: ReliableInput,
    best_effort_seq: u16,
    last_best_effort_in: Option<u16>,
    last_session_try: Option<f64>,
    last_heartbeat: f64,
    last_ping: f64,
    pings_unanswered: u32,
    /// When the agent was last heard, s (client clock).
    last_rx: f64,
    last_sync_sent: f64,
    sync_timeouts: u32,
    sync_good: u32,
    /// Sum of the agent-minus-client offsets of the good samples, ns.
    sync_offset_sum: i128,
    /// Synchronise the clock before creating entities (PX4's
    /// `UXRCE_DDS_SYNCT`, on by default).
    time_sync: bool,
}

fn header(stream_id: u8, sequence: u16) -> Vec<u8> {
    let mut m = Vec::with_capacity(128);
    MessageHeader {
        session_id: PX4_SESSION_ID,
        stream_id,
        sequence,
        client_key: None,
    }
    .encode(&mut m);
    m
}

impl XrceClient {
    /// A client with key `key` bridging `topics` with `version`'s names.
    pub fn new(
        key: [u8; 4],
        version: Px4Version,
        namespace: Option<String>,
        topics: &[Px4Topic],
    ) -> Self {
        XrceClient {
            key,
            version,
            namespace,
            topics: topics.to_vec(),
            phase: Phase::Connecting,
            next_request: 10,
            pending: Vec::new(),
            writers: HashMap::new(),
            readers: HashMap::new(),
            reliable_out: ReliableOutput::default(),
            reliable_in: ReliableInput::default(),
            best_effort_seq: 0,
            last_best_effort_in: None,
            time_sync: true,
            last_session_try: None,
            last_heartbeat: 0.0,
            last_ping: 0.0,
            pings_unanswered: 0,
            last_rx: 0.0,
            last_sync_sent: 0.0,
            sync_timeouts: 0,
            sync_good: 0,
            sync_offset_sum: 0,
        }
    }

    /// Whether every entity is created and the session up.
    pub fn is_ready(&self) -> bool {
        self.phase == Phase::Ready
    }

    fn request(&mut self, object: ObjectId) -> BaseObjectRequest {
        let r = self.next_request;
        self.next_request = self.next_request.wrapping_add(1);
        BaseObjectRequest {
            request_id: r.to_be_bytes(),
            object_id: object,
        }
    }

    fn reliable(&mut self, body: impl FnOnce(&mut Vec<u8>)) -> Vec<Vec<u8>> {
        let mut b = vec![0; 4];
        body(&mut b);
        let b = b.split_off(4);
        self.reliable_out.push(b, |s| header(STREAM_RELIABLE, s))
    }

    /// What is due at time `t` (s): connection attempts, pings,
    /// heartbeats.
    pub fn tick(&mut self, t: f64) -> (Vec<ClientEvent>, Vec<Vec<u8>>) {
        let mut out = Vec::new();
        let mut events = Vec::new();
        match self.phase {
            Phase::Connecting => {
                if self
                    .last_session_try
                    .is_none_or(|l| t - l >= SESSION_RETRY_S)
                {
                    self.last_session_try = Some(t);
                    let sessionless = || {
                        let mut m = Vec::new();
                        MessageHeader {
                            session_id: 0x80,
                            stream_id: STREAM_NONE,
                            sequence: 0,
                            client_key: None,
                        }
                        .encode(&mut m);
                        m
                    };
                    let mut ping = sessionless();
                    push_get_info(&mut ping);
                    out.push(ping);
                    let mut m = sessionless();
                    CreateClient {
                        version: [1, 0],
                        vendor: [0x01, 0x0F],
                        client_key: self.key,
                        session_id: PX4_SESSION_ID,
                        mtu: MTU,
                    }
                    .push(&mut m);
                    out.push(m);
                }
            }
            Phase::Syncing => {
                if t - self.last_sync_sent >= SYNC_TIMEOUT_S {
                    self.sync_timeouts += 1;
                    if self.sync_timeouts > SYNC_TIMEOUTS {
                        events.push(ClientEvent::AgentLost);
                        self.restart();
                        return (events, out);
                    }
                    out.push(self.timestamp(t));
                }
            }
            Phase::Creating | Phase::Ready if t - self.last_rx < PING_PERIOD_S => {
                // The agent is heard: no pings (PX4 ≥ 1.15).
                self.pings_unanswered = 0;
            }
            Phase::Creating | Phase::Ready => {
                if t - self.last_ping >= PING_PERIOD_S {
                    self.last_ping = t;
                    if self.pings_unanswered >= PING_MISSES {
                        events.push(ClientEvent::AgentLost);
                        self.restart();
                        return (events, out);
                    }
                    self.pings_unanswered += 1;
                    let mut m = header(STREAM_NONE, 0);
                    push_get_info(&mut m);
                    out.push(m);
                }
            }
        }
        if t - self.last_heartbeat >= HEARTBEAT_PERIOD_S {
            self.last_heartbeat = t;
            if let Some(hb) = self.reliable_out.heartbeat(STREAM_RELIABLE) {
                let mut m = header(STREAM_NONE, 0);
                hb.push(&mut m);
                out.push(m);
            }
        }
        (events, out)
    }

    /// With `on = false`, as PX4 with `UXRCE_DDS_SYNCT = 0`: entities are
    /// created right after the session, without the time sync (whose 1 s
    /// wait per lost TIMESTAMP makes PX4's start-up take minutes on a lossy
    /// link).
    pub fn with_time_sync(mut self, on: bool) -> Self {
        self.time_sync = on;
        self
    }

    /// Starts over: ping, CREATE_CLIENT, every entity again.
    pub fn restart(&mut self) {
        let fresh = XrceClient::new(self.key, self.version, self.namespace.clone(), &self.topics)
            .with_time_sync(self.time_sync);
        *self = fresh;
    }

    /// Takes one message from the agent.
    pub fn receive(&mut self, message: &[u8], t: f64) -> (Vec<ClientEvent>, Vec<Vec<u8>>) {
        self.last_rx = t;
        let mut events = Vec::new();
        let mut out = Vec::new();
        let Ok(h) = MessageHeader::decode(message) else {
            return (events, out);
        };
        if h.session_id != PX4_SESSION_ID && h.session_id != 0x80 {
            return (events, out);
        }
        // What to read now: a reliable message brings every one it frees,
        // in order; any other is read as it is, once.
        let messages: Vec<Cow<'_, [u8]>> = if is_reliable(h.stream_id) {
            let delivered = self.reliable_in.receive(h.sequence, message);
            let mut ack = header(STREAM_NONE, 0);
            self.reliable_in.acknack(h.stream_id as u16).push(&mut ack);
            out.push(ack);
            delivered.into_iter().map(Cow::Owned).collect()
        } else {
            if h.stream_id != STREAM_NONE {
                let newer = self
                    .last_best_effort_in
                    .is_none_or(|l| wrenchpilot::xrce::seq_before(l, h.sequence));
                if !newer {
                    return (events, out);
                }
                self.last_best_effort_in = Some(h.sequence);
            }
            vec![Cow::Borrowed(message)]
        };
        for m in messages {
            let Ok((_, subs)) = submessages(&m) else {
                continue;
            };
            for s in &subs {
                match s.id {
                    id::STATUS_AGENT
                        if self.phase == Phase::Connecting
                            && decode_status_agent(s) == Ok(status::OK) =>
                    {
                        self.last_ping = t;
                        if self.time_sync {
                            self.phase = Phase::Syncing;
                            out.push(self.timestamp(t));
                        } else {
                            out.extend(self.create_entities());
                        }
                    }
                    id::TIMESTAMP_REPLY if self.phase == Phase::Syncing => {
                        if let Ok(r) = TimestampReply::decode(s) {
                            self.sync_timeouts = 0;
                            let (t0, t3) = (r.originate.nanos(), (t * 1e9) as i64);
                            if ((t3 - t0) as f64) * 1e-9 < SYNC_MAX_RTT_S {
                                self.sync_good += 1;
                                // PX4: offset = (t0 + t3) / 2 − T2, the agent's
                                // transmit time; kept as agent − client.
                                self.sync_offset_sum +=
                                    (r.transmit.nanos() - (t0 + t3) / 2) as i128;
                            }
                            if self.sync_good >= SYNC_SAMPLES {
                                out.extend(self.create_entities());
                            } else {
                                out.push(self.timestamp(t));
                            }
                        }
                    }
                    id::STATUS => {
                        if let Ok(st) = Status::decode(s) {
                            let ok = st.status == status::OK || st.status == status::OK_MATCHED;
                            if ok {
                                self.pending.retain(|r| *r != st.request.request_id);
                                if self.pending.is_empty() && self.phase == Phase::Creating {
                                    self.phase = Phase::Ready;
                                    events.push(ClientEvent::Ready);
                                }
                            }
                        }
                    }
                    id::INFO => {
                        if let Ok((true, true)) = decode_info(s) {
                            self.pings_unanswered = 0;
                        }
                    }
                    id::DATA => {
                        if let Ok(d) = Sample::decode(s)
                            && let Some(topic) = self.readers.get(&d.request.object_id)
                        {
                            events.push(ClientEvent::Sample {
                                topic: *topic,
                                data: d.data.to_vec(),
                            });
                        }
                    }
                    id::ACKNACK => {
                        if let Ok(Reliability::AckNack {
                            first_unacked,
                            nack,
                            ..
                        }) = Reliability::decode(s)
                        {
                            out.extend(
                                self.reliable_out
                                    .acknack(first_unacked, nack, |q| header(STREAM_RELIABLE, q)),
                            );
                        }
                    }
                    id::HEARTBEAT => {
                        if let Ok(Reliability::Heartbeat {
                            first_unacked,
                            last_unacked,
                            stream_id,
                        }) = Reliability::decode(s)
                        {
                            self.reliable_in.heartbeat(first_unacked, last_unacked);
                            let mut ack = header(STREAM_NONE, 0);
                            self.reliable_in.acknack(stream_id as u16).push(&mut ack);
                            out.push(ack);
                        }
                    }
                    _ => {}
                }
            }
        }
        (events, out)
    }

    /// A TIMESTAMP of time `t`, s (the client's clock).
    fn timestamp(&mut self, t: f64) -> Vec<u8> {
        self.last_sync_sent = t;
        let mut m = header(STREAM_NONE, 0);
        push_timestamp(&mut m, XrceTime::from_nanos((t * 1e9) as i64));
        m
    }

    /// The agent's clock minus the client's, ns, from the sync samples so
    /// far (`None` before the first); PX4 adds it to the timestamps it
    /// sends.
    pub fn time_offset_ns(&self) -> Option<i64> {
        (self.sync_good > 0).then(|| (self.sync_offset_sum / self.sync_good as i128) as i64)
    }

    /// Quick time-sync round trips so far.
    pub fn sync_samples(&self) -> u32 {
        self.sync_good
    }

    fn create_entities(&mut self) -> Vec<Vec<u8>> {
        self.phase = Phase::Creating;
        self.reliable_out.reset();
        self.reliable_in = ReliableInput::default();
        self.best_effort_seq = 0;
        self.last_best_effort_in = None;
        self.pending.clear();
        let mut out = Vec::new();
        let p = Create {
            request: self.request(PARTICIPANT),
            flags: FLAG_REPLACE,
            representation: Representation::Reference("px4_participant".into()),
            parent: None,
            domain_id: Some(0),
        };
        self.pending.push(p.request.request_id);
        out.extend(self.reliable(|m| p.push(m)));
        let topics = self.topics.clone();
        let (mut publication, mut subscription) = (1u16, 0x800u16);
        for topic in topics {
            let n = if topic.from_px4() {
                publication += 1;
                publication - 1
            } else {
                subscription += 1;
                subscription - 1
            };
            let version = self.version;
            let namespace = self.namespace.clone();
            let creates = topic.creates(n, PARTICIPANT, &version, namespace.as_deref(), |o| {
                self.request(o)
            });
            let e = creates[2].request.object_id;
            self.pending
                .extend(creates.iter().map(|c| c.request.request_id));
            out.extend(self.reliable(|m| creates.iter().for_each(|c| c.push(m))));
            if topic.from_px4() {
                self.writers.insert(topic, e);
            } else {
                self.readers.insert(e, topic);
                let rd = ReadData {
                    request: self.request(e),
                    preferred_stream: STREAM_BEST_EFFORT,
                    max_samples: Some(0xFFFF),
                };
                out.extend(self.reliable(|m| rd.push(m)));
            }
        }
        out
    }

    /// The WRITE_DATA of a sample of `topic` (one PX4 writes), or `None`
    /// before the session is ready.
    pub fn publish(&mut self, topic: Px4Topic, sample: &[u8]) -> Option<Vec<u8>> {
        if self.phase != Phase::Ready {
            return None;
        }
        let writer = *self.writers.get(&topic)?;
        let request = self.request(writer);
        let seq = self.best_effort_seq;
        self.best_effort_seq = seq.wrapping_add(1);
        let mut m = header(STREAM_BEST_EFFORT, seq);
        Sample {
            request,
            data: sample,
        }
        .push(&mut m, id::WRITE_DATA);
        Some(m)
    }
}

#[cfg(test)]
mod tests;
