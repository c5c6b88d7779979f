//! The agent driven as PX4's client drives it (docs/px4_xrce.md §1–§3):
//! ping, session, entity creation on the reliable stream, READ_DATA,
//! samples both ways, pings, time sync, losses, restarts and deletion.

use super::*;
use crate::xrce::{
    PX4_SESSION_ID, PX4_V1_16, decode_info, push_get_info, push_submessage, push_timestamp,
};

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

fn msg(session: u8, stream: u8, seq: u16, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut m = Vec::new();
    MessageHeader {
        session_id: session,
        stream_id: stream,
        sequence: seq,
        client_key: None,
    }
    .encode(&mut m);
    body(&mut m);
    m
}

fn px4(stream: u8, seq: u16, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    msg(PX4_SESSION_ID, stream, seq, body)
}

fn create_client(key: [u8; 4]) -> Vec<u8> {
    msg(0x80, 0, 0, |m| {
        CreateClient {
            version: [1, 0],
            vendor: [1, 15],
            client_key: key,
            session_id: PX4_SESSION_ID,
            mtu: 508,
        }
        .push(m)
    })
}

fn req(n: u16, object: ObjectId) -> BaseObjectRequest {
    BaseObjectRequest {
        request_id: n.to_be_bytes(),
        object_id: object,
    }
}

/// Topic, publisher or subscriber, and writer or reader for `topic`, as
/// PX4 creates them, with id `n`.
fn push_endpoint(m: &mut Vec<u8>, n: u16, topic: Px4Topic, participant: ObjectId) {
    push_endpoint_in(m, n, topic, participant, None)
}

fn push_endpoint_in(
    m: &mut Vec<u8>,
    n: u16,
    topic: Px4Topic,
    participant: ObjectId,
    ns: Option<&str>,
) {
    let mut k = 0;
    for c in topic.creates(n, participant, &PX4_V1_16, ns, |o| {
        k += 1;
        req(100 + 3 * n + k, o)
    }) {
        c.push(m);
    }
}

fn statuses(replies: &[Vec<u8>]) -> Vec<(u16, Status)> {
    let mut out = Vec::new();
    for m in replies {
        let (h, subs) = submessages(m).unwrap();
        for s in subs.iter().filter(|s| s.id == id::STATUS) {
            out.push((h.sequence, Status::decode(s).unwrap()));
        }
    }
    out
}

fn acknacks(replies: &[Vec<u8>]) -> Vec<Reliability> {
    let mut out = Vec::new();
    for m in replies {
        let (h, subs) = submessages(m).unwrap();
        for s in subs.iter().filter(|s| s.id == id::ACKNACK) {
            assert_eq!(h.stream_id, STREAM_NONE);
            out.push(Reliability::decode(s).unwrap());
        }
    }
    out
}

/// PX4 acknowledging the agent's reliable stream up to `first_unacked`.
fn px4_acks(first_unacked: u16) -> Vec<u8> {
    px4(STREAM_NONE, 0, |m| {
        Reliability::AckNack {
            first_unacked,
            nack: 0,
            stream_id: 0x80,
        }
        .push(m)
    })
}

const PARTICIPANT: ObjectId = ObjectId([0x00, 0x11]);

/// An agent with PX4's session up, its participant, a reader of
/// actuator_motors (id 0x800 + 24, as v1.16) asked for data, and a writer
/// of vehicle_odometry (id 7); PX4's reliable stream at `seq` next.
fn session() -> (Agent, u16) {
    session_in(Agent::new(), None)
}

/// [`session`] with PX4's topics under namespace `ns`.
fn session_in(mut a: Agent, ns: Option<&str>) -> (Agent, u16) {
    let ping = msg(0x80, 0, 0, push_get_info);
    let r = a.receive(&ping, 0);
    let (_, subs) = submessages(&r.replies[0]).unwrap();
    assert_eq!(&r.replies[0][..4], &[0x80, 0, 0, 0], "the request's header");
    assert_eq!(decode_info(&subs[0]).unwrap(), (true, false));

    let r = a.receive(&create_client([0, 0, 0, 1]), 0);
    assert_eq!(
        r.replies,
        [hex(
            "81 00 00 00 04 01 0B 00 00 00 58 52 43 45 01 00 01 0F 00"
        )]
    );
    assert_eq!(
        r.events,
        [AgentEvent::SessionUp {
            client_key: [0, 0, 0, 1],
            restarted: false
        }]
    );
    let participant = px4(STREAM_RELIABLE, 0, |m| {
        Create {
            request: req(10, PARTICIPANT),
            flags: super::super::FLAG_REPLACE,
            representation: Representation::Xml(
                "<dds><participant><rtps><name>/px4_micro_xrce_dds</name></rtps></participant></dds>"
                    .into(),
            ),
            parent: None,
            domain_id: Some(0),
        }
        .push(m)
    });
    let r = a.receive(&participant, 0);
    assert_eq!(
        statuses(&r.replies),
        [(
            0,
            Status {
                request: req(10, PARTICIPANT),
                status: status::OK
            }
        )]
    );
    assert_eq!(
        acknacks(&r.replies),
        [Reliability::AckNack {
            first_unacked: 1,
            nack: 0,
            stream_id: 0x80
        }]
    );
    let reader = px4(STREAM_RELIABLE, 1, |m| {
        push_endpoint_in(m, 0x800 + 24, Px4Topic::ActuatorMotors, PARTICIPANT, ns)
    });
    let r = a.receive(&reader, 0);
    assert_eq!(statuses(&r.replies).len(), 3);
    assert_eq!(
        r.events,
        [AgentEvent::TopicCreated {
            topic: Px4Topic::ActuatorMotors,
            name: Px4Topic::ActuatorMotors.name(&PX4_V1_16, ns)
        }]
    );
    // PX4 acknowledges the four STATUS messages.
    let ack = px4_acks(4);
    assert!(a.receive(&ack, 0).replies.is_empty());
    let read = px4(STREAM_RELIABLE, 2, |m| {
        ReadData {
            request: req(30, ObjectId::new(0x800 + 24, kind::DATAREADER)),
            preferred_stream: STREAM_BEST_EFFORT,
            max_samples: Some(0xFFFF),
        }
        .push(m)
    });
    let r = a.receive(&read, 0);
    assert_eq!(
        r.events,
        [AgentEvent::ReaderReady(Px4Topic::ActuatorMotors)]
    );
    assert!(
        statuses(&r.replies).is_empty(),
        "no STATUS for a good READ_DATA"
    );
    let writer = px4(STREAM_RELIABLE, 3, |m| {
        push_endpoint_in(m, 7, Px4Topic::VehicleOdometry, PARTICIPANT, ns)
    });
    let r = a.receive(&writer, 0);
    assert_eq!(
        statuses(&r.replies)
            .iter()
            .map(|(seq, _)| *seq)
            .collect::<Vec<_>>(),
        [4, 5, 6]
    );
    (a, 4)
}

#[test]
fn px4s_handshake_creates_a_session_a_reader_and_a_writer() {
    let (a, _) = session();
    assert!(a.in_session());
    assert_eq!(a.mtu(), Some(508));
    assert!(a.reads(Px4Topic::ActuatorMotors));
    assert!(!a.reads(Px4Topic::VehicleCommand));
    assert_eq!(a.counters().created, 7);
}

#[test]
fn with_a_namespace_only_that_vehicles_topics_are_taken() {
    let (mut a, seq) = session_in(Agent::with_namespace(Some("uav_1".into())), Some("uav_1"));
    assert!(a.reads(Px4Topic::ActuatorMotors));
    // PX4 acknowledges the writer's STATUS messages (seq 4 to 6).
    let ack = px4_acks(7);
    a.receive(&ack, 0);
    // Another vehicle's odometry writer (id 8) under uav_2.
    let name = Px4Topic::VehicleOdometry.name(&PX4_V1_16, Some("uav_2"));
    let writer = px4(STREAM_RELIABLE, seq, |m| {
        push_endpoint_in(m, 8, Px4Topic::VehicleOdometry, PARTICIPANT, Some("uav_2"))
    });
    let r = a.receive(&writer, 0);
    assert_eq!(r.events, [AgentEvent::OtherNamespace { name }]);
    assert_eq!(
        statuses(&r.replies).len(),
        3,
        "created, as the reference agent would"
    );
    assert_eq!(a.counters().other_namespace, 1);
    let sample = |id: u16, seq: u16| {
        px4(STREAM_BEST_EFFORT, seq, |m| {
            Sample {
                request: req(200, ObjectId::new(id, kind::DATAWRITER)),
                data: &[0xAB; 114],
            }
            .push(m, id::WRITE_DATA)
        })
    };
    assert!(
        a.receive(&sample(8, 0), 0).events.is_empty(),
        "uav_2's odometry is not flown"
    );
    assert_eq!(a.counters().other_samples, 1);
    assert!(matches!(
        a.receive(&sample(7, 1), 0).events[..],
        [AgentEvent::Sample {
            topic: Px4Topic::VehicleOdometry,
            ..
        }]
    ));
    // Without a namespace every vehicle's topics are taken, with one or none.
    let (mut b, seq) = session_in(Agent::new(), Some("px4_1"));
    let writer = px4(STREAM_RELIABLE, seq, |m| {
        push_endpoint_in(m, 8, Px4Topic::VehicleStatus, PARTICIPANT, None)
    });
    assert!(matches!(
        b.receive(&writer, 0).events[..],
        [AgentEvent::TopicCreated {
            topic: Px4Topic::VehicleStatus,
            ..
        }]
    ));
}

#[test]
fn samples_go_both_ways_with_the_right_ids_and_streams() {
    let (mut a, _) = session();
    let sample: Vec<u8> = (0..68).collect();
    let m = a.publish(Px4Topic::ActuatorMotors, &sample).unwrap();
    let (h, subs) = submessages(&m).unwrap();
    assert_eq!((h.session_id, h.stream_id, h.sequence), (0x81, 0x01, 0));
    assert_eq!(subs[0].id, id::DATA);
    let s = Sample::decode(&subs[0]).unwrap();
    assert_eq!(
        s.request,
        req(30, ObjectId::new(0x800 + 24, kind::DATAREADER))
    );
    assert_eq!(s.data, &sample[..]);
    let m2 = a.publish(Px4Topic::ActuatorMotors, &sample).unwrap();
    assert_eq!(MessageHeader::decode(&m2).unwrap().sequence, 1);
    assert_eq!(
        a.publish(Px4Topic::VehicleCommand, &sample),
        None,
        "not read"
    );

    let odometry = vec![0xAB; 114];
    let write = |seq: u16| {
        px4(STREAM_BEST_EFFORT, seq, |m| {
            Sample {
                request: req(200, ObjectId::new(7, kind::DATAWRITER)),
                data: &odometry,
            }
            .push(m, id::WRITE_DATA)
        })
    };
    let r = a.receive(&write(0), 0);
    assert_eq!(
        r.events,
        [AgentEvent::Sample {
            topic: Px4Topic::VehicleOdometry,
            data: odometry.clone()
        }]
    );
    assert!(
        a.receive(&write(0), 0).events.is_empty(),
        "an old best-effort message"
    );
    assert_eq!(a.receive(&write(5), 0).events.len(), 1);
    // A writer of a topic the daemon does not use: counted.
    let other = px4(STREAM_BEST_EFFORT, 6, |m| {
        Sample {
            request: req(201, ObjectId::new(99, kind::DATAWRITER)),
            data: &[1, 2],
        }
        .push(m, id::WRITE_DATA)
    });
    assert!(a.receive(&other, 0).events.is_empty());
    assert_eq!(a.counters().other_samples, 1);
}

#[test]
fn samples_published_together_share_one_best_effort_message() {
    let (mut a, seq) = session();
    // PX4 also reads offboard_control_mode (reader 0x800 + 20), once it
    // has acknowledged the writer's three STATUS.
    a.receive(&px4_acks(7), 0);
    let reader = px4(STREAM_RELIABLE, seq, |m| {
        push_endpoint(m, 0x800 + 20, Px4Topic::OffboardControlMode, PARTICIPANT)
    });
    assert_eq!(statuses(&a.receive(&reader, 0).replies).len(), 3);
    let read = px4(STREAM_RELIABLE, seq + 1, |m| {
        ReadData {
            request: req(31, ObjectId::new(0x800 + 20, kind::DATAREADER)),
            preferred_stream: STREAM_BEST_EFFORT,
            max_samples: Some(0xFFFF),
        }
        .push(m)
    });
    a.receive(&read, 0);
    assert!(a.reads(Px4Topic::OffboardControlMode));

    let motors: Vec<u8> = (0..66).collect();
    let mode = [7u8; 9];
    let mut out = Vec::new();
    let carried = a.publish_together_into(
        [
            (Px4Topic::ActuatorMotors, &motors[..]),
            (Px4Topic::VehicleCommand, &[1, 2, 3][..]),
            (Px4Topic::OffboardControlMode, &mode[..]),
        ],
        &mut out,
    );
    assert_eq!(carried, [true, false, true], "vehicle_command is not read");
    let (h, subs) = submessages(&out).unwrap();
    assert_eq!((h.session_id, h.stream_id, h.sequence), (0x81, 0x01, 0));
    let samples: Vec<_> = subs.iter().map(|s| Sample::decode(s).unwrap()).collect();
    assert_eq!(subs.len(), 2);
    assert!(subs.iter().all(|s| s.id == id::DATA));
    assert_eq!(samples[0].request.object_id.id(), 0x800 + 24);
    assert_eq!(samples[0].data, &motors[..]);
    assert_eq!(samples[1].request.object_id.id(), 0x800 + 20);
    assert_eq!(
        samples[1].data,
        &mode[..],
        "the second submessage 4-aligned after a 66-byte sample"
    );
    // One sequence number per message, shared with publish.
    let m = a.publish(Px4Topic::ActuatorMotors, &motors).unwrap();
    assert_eq!(MessageHeader::decode(&m).unwrap().sequence, 1);
    // What would pass the client's MTU (508) is left out, for a message
    // of its own.
    let big = vec![0u8; 480];
    let carried = a.publish_together_into(
        [
            (Px4Topic::ActuatorMotors, &motors[..]),
            (Px4Topic::OffboardControlMode, &big[..]),
        ],
        &mut out,
    );
    assert_eq!(carried, [true, false]);
    assert!(out.len() <= 508);
    assert_eq!(submessages(&out).unwrap().1.len(), 1);
    assert_eq!(MessageHeader::decode(&out).unwrap().sequence, 2);
    // Nothing read: nothing written, no sequence number spent.
    let carried = a.publish_together_into([(Px4Topic::VehicleCommand, &mode[..])], &mut out);
    assert_eq!(carried, [false]);
    assert!(out.is_empty());
    let m = a.publish(Px4Topic::ActuatorMotors, &motors).unwrap();
    assert_eq!(MessageHeader::decode(&m).unwrap().sequence, 3);
}

#[test]
fn reliable_messages_out_of_order_are_nacked_then_delivered_in_order() {
    let (mut a, next) = session();
    let create = |seq: u16, n: u16| {
        px4(STREAM_RELIABLE, seq, |m| {
            push_endpoint(m, n, Px4Topic::VehicleStatus, PARTICIPANT)
        })
    };
    let r = a.receive(&create(next + 1, 8), 0);
    assert!(r.events.is_empty(), "held until {next} arrives");
    assert_eq!(
        acknacks(&r.replies),
        [Reliability::AckNack {
            first_unacked: next,
            nack: 0b01,
            stream_id: 0x80
        }]
    );
    let r = a.receive(&create(next, 9), 0);
    assert_eq!(r.events.len(), 2, "both, in order: {:?}", r.events);
    assert_eq!(
        acknacks(&r.replies),
        [Reliability::AckNack {
            first_unacked: next + 2,
            nack: 0,
            stream_id: 0x80
        }]
    );
    // A duplicate changes nothing but is acknowledged again.
    let r = a.receive(&create(next, 9), 0);
    assert!(r.events.is_empty());
    assert_eq!(acknacks(&r.replies).len(), 1);
    // PX4's heartbeat announces two more it sent: both NACKed.
    let hb = px4(STREAM_NONE, 0, |m| {
        Reliability::Heartbeat {
            first_unacked: next + 2,
            last_unacked: next + 3,
            stream_id: 0x80,
        }
        .push(m)
    });
    assert_eq!(
        acknacks(&a.receive(&hb, 0).replies),
        [Reliability::AckNack {
            first_unacked: next + 2,
            nack: 0b11,
            stream_id: 0x80
        }]
    );
}

#[test]
fn unacknowledged_replies_are_heartbeated_and_resent_when_nacked() {
    let (mut a, _) = session();
    // STATUS 4, 5, 6 of the writer are unacknowledged.
    let hb = a.tick().unwrap();
    let (_, subs) = submessages(&hb).unwrap();
    assert_eq!(
        Reliability::decode(&subs[0]).unwrap(),
        Reliability::Heartbeat {
            first_unacked: 4,
            last_unacked: 6,
            stream_id: 0x80
        }
    );
    let nack = px4(STREAM_NONE, 0, |m| {
        Reliability::AckNack {
            first_unacked: 5,
            nack: 0b10,
            stream_id: 0x80,
        }
        .push(m)
    });
    let r = a.receive(&nack, 0);
    assert_eq!(r.replies.len(), 1);
    assert_eq!(MessageHeader::decode(&r.replies[0]).unwrap().sequence, 6);
    let ack = px4_acks(7);
    a.receive(&ack, 0);
    assert_eq!(a.tick(), None);
}

#[test]
fn pings_and_time_sync_in_session_are_answered_at_once() {
    let (mut a, _) = session();
    let ping = px4(STREAM_NONE, 0, push_get_info);
    let r = a.receive(&ping, 0);
    let (h, subs) = submessages(&r.replies[0]).unwrap();
    assert_eq!((h.session_id, h.stream_id), (0x81, 0));
    assert_eq!(decode_info(&subs[0]).unwrap(), (true, true));

    let ts = px4(STREAM_NONE, 0, |m| {
        push_timestamp(m, XrceTime::from_nanos(123_456_789))
    });
    let r = a.receive(&ts, 1_700_000_000_000_000_000);
    let (_, subs) = submessages(&r.replies[0]).unwrap();
    let reply = TimestampReply::decode(&subs[0]).unwrap();
    assert_eq!(reply.originate.nanos(), 123_456_789);
    assert_eq!(reply.transmit.nanos(), 1_700_000_000_000_000_000);
}

#[test]
fn a_reconnection_keeps_the_objects_and_another_client_starts_over() {
    let (mut a, _) = session();
    let r = a.receive(&create_client([0, 0, 0, 1]), 0);
    assert_eq!(
        r.events,
        [AgentEvent::SessionUp {
            client_key: [0, 0, 0, 1],
            restarted: true
        }]
    );
    let m = a.publish(Px4Topic::ActuatorMotors, &[0; 68]).unwrap();
    assert_eq!(
        MessageHeader::decode(&m).unwrap().sequence,
        0,
        "streams restart"
    );
    // PX4's reliable stream restarts at 0 too.
    let again = px4(STREAM_RELIABLE, 0, |m| {
        push_endpoint(m, 10, Px4Topic::VehicleCommandAck, PARTICIPANT)
    });
    assert_eq!(a.receive(&again, 0).events.len(), 1);

    a.receive(&create_client([0, 0, 0, 2]), 0);
    assert!(
        !a.reads(Px4Topic::ActuatorMotors),
        "a new client's objects are its own"
    );
    assert_eq!(a.publish(Px4Topic::ActuatorMotors, &[0; 68]), None);
}

#[test]
fn deleting_the_client_ends_the_session_and_a_stranger_is_told_so() {
    let (mut a, _) = session();
    let delete = px4(STREAM_NONE, 0, |m| {
        push_submessage(m, id::DELETE, 0, |w| {
            w.bytes(&[0x00, 0x02]).bytes(&ObjectId::CLIENT.0);
        })
    });
    let r = a.receive(&delete, 0);
    assert_eq!(r.events, [AgentEvent::SessionClosed]);
    assert_eq!(statuses(&r.replies)[0].1.status, status::OK);
    assert!(!a.in_session());
    assert_eq!(a.publish(Px4Topic::ActuatorMotors, &[0; 68]), None);
    // PX4 still pings in its old session: "no session", so it reconnects.
    let ping = px4(STREAM_NONE, 0, push_get_info);
    let r = a.receive(&ping, 0);
    let (_, subs) = submessages(&r.replies[0]).unwrap();
    assert_eq!(decode_info(&subs[0]).unwrap(), (true, false));
    assert_eq!(a.counters().foreign, 1);
}

#[test]
fn malformed_messages_are_counted_never_a_panic() {
    let (mut a, _) = session();
    let good = px4(STREAM_RELIABLE, 4, |m| {
        push_endpoint(m, 11, Px4Topic::VehicleStatus, PARTICIPANT)
    });
    for n in 0..good.len() {
        let mut b = Agent::new();
        b.receive(&create_client([0, 0, 0, 1]), 0);
        b.receive(&good[..n], 0);
    }
    for k in 0..good.len() {
        let mut m = good.clone();
        m[k] ^= 0x5A;
        a.receive(&m, 0);
    }
    a.receive(&[], 0);
    a.receive(&[0x81], 0);
    assert!(a.counters().malformed > 0);
}

#[test]
fn a_create_in_fragments_is_reassembled() {
    let mut a = Agent::new();
    a.receive(&create_client([0, 0, 0, 1]), 0);
    // A participant whose XML is longer than one message: its submessage
    // bytes (subheader included) cut in three FRAGMENTs on consecutive
    // reliable messages, the last flagged.
    let xml = format!(
        "<dds><participant><rtps><name>{}</name></rtps></participant></dds>",
        "x".repeat(900)
    );
    let create = Create {
        request: req(10, PARTICIPANT),
        flags: super::super::FLAG_REPLACE,
        representation: Representation::Xml(xml),
        parent: None,
        domain_id: Some(0),
    };
    let mut whole = vec![0; 4];
    create.push(&mut whole);
    let inner = whole.split_off(4);
    let parts: Vec<&[u8]> = inner.chunks(400).collect();
    assert_eq!(parts.len(), 3);
    let mut replies = Vec::new();
    // Out of order, too: the second fragment's message first.
    for k in [1usize, 0, 2] {
        let last = k == parts.len() - 1;
        let m = px4(STREAM_RELIABLE, k as u16, |m| {
            push_submessage(
                m,
                id::FRAGMENT,
                if last {
                    super::super::FLAG_LAST_FRAGMENT
                } else {
                    0
                },
                |w| {
                    w.bytes(parts[k]);
                },
            )
        });
        replies.extend(a.receive(&m, 0).replies);
    }
    assert_eq!(
        statuses(&replies),
        [(
            0,
            Status {
                request: req(10, PARTICIPANT),
                status: status::OK
            }
        )]
    );
    assert_eq!(a.counters().created, 1);
}
