//! The link over loopback UDP against a PX4 played by hand with the
//! protocol's own encoders: session, PX4's writers and readers, its
//! samples as supervisor inputs, motors only in offboard, commands and
//! their acknowledgements.

use std::time::Duration;

use tokio::net::UdpSocket;

use super::*;
use crate::daemon::MAX_MOTORS;
use crate::link::VehicleStatus as Status;
use crate::xrce::{
    BaseObjectRequest, Create, CreateClient, FLAG_REPLACE, MessageHeader, ObjectId, PX4_SESSION_ID,
    PX4_V1_16, ReadData, Reliability, Representation, STREAM_BEST_EFFORT, STREAM_NONE,
    STREAM_RELIABLE, Sample, VehicleStatus as Px4Status, id, kind, submessages,
};

struct Px4 {
    socket: UdpSocket,
    reliable_seq: u16,
    best_effort_seq: u16,
    request: u16,
}

fn message(stream: u8, seq: u16, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut m = Vec::new();
    MessageHeader {
        session_id: PX4_SESSION_ID,
        stream_id: stream,
        sequence: seq,
        client_key: None,
    }
    .encode(&mut m);
    body(&mut m);
    m
}

impl Px4 {
    async fn send(&self, m: &[u8]) {
        self.socket.send(m).await.unwrap();
    }

    /// Every datagram for `ms`, acknowledging the agent's reliable ones.
    async fn drain(&self, ms: u64) -> Vec<Vec<u8>> {
        let mut got = Vec::new();
        let mut buf = vec![0u8; 2048];
        let until = tokio::time::Instant::now() + Duration::from_millis(ms);
        while let Ok(Ok(n)) = tokio::time::timeout_at(until, self.socket.recv(&mut buf)).await {
            let m = buf[..n].to_vec();
            let h = MessageHeader::decode(&m).unwrap();
            if h.stream_id == STREAM_RELIABLE {
                let ack = message(STREAM_NONE, 0, |b| {
                    Reliability::AckNack {
                        first_unacked: h.sequence.wrapping_add(1),
                        nack: 0,
                        stream_id: STREAM_RELIABLE,
                    }
                    .push(b)
                });
                self.send(&ack).await;
            }
            got.push(m);
        }
        got
    }

    fn req(&mut self, object: ObjectId) -> BaseObjectRequest {
        self.request += 1;
        BaseObjectRequest {
            request_id: self.request.to_be_bytes(),
            object_id: object,
        }
    }

    async fn reliable(&mut self, body: impl FnOnce(&mut Vec<u8>)) -> Vec<Vec<u8>> {
        let m = message(STREAM_RELIABLE, self.reliable_seq, body);
        self.reliable_seq += 1;
        self.send(&m).await;
        self.drain(60).await
    }

    /// Topic, publisher/subscriber, writer/reader `n` for `topic`, and a
    /// READ_DATA for a reader.
    async fn endpoint(&mut self, n: u16, topic: Px4Topic) {
        let creates = topic.creates(n, ObjectId([0x00, 0x11]), &PX4_V1_16, None, |o| self.req(o));
        let e = creates[2].request.object_id;
        self.reliable(|m| creates.iter().for_each(|c| c.push(m)))
            .await;
        if !topic.from_px4() {
            let rd = ReadData {
                request: self.req(e),
                preferred_stream: STREAM_BEST_EFFORT,
                max_samples: Some(0xFFFF),
            };
            self.reliable(|m| rd.push(m)).await;
        }
    }

    async fn write(&mut self, writer: u16, sample: &[u8]) {
        let r = self.req(ObjectId::new(writer, kind::DATAWRITER));
        let m = message(STREAM_BEST_EFFORT, self.best_effort_seq, |b| {
            Sample {
                request: r,
                data: sample,
            }
            .push(b, id::WRITE_DATA)
        });
        self.best_effort_seq += 1;
        self.send(&m).await;
    }

    async fn status(&mut self, nav_state: u8) {
        let mut s = Vec::new();
        Px4Status {
            arming_state: crate::xrce::ARMING_STATE_ARMED,
            nav_state,
            ..Px4Status::default()
        }
        .encode(PX4_V1_16.vehicle_status_size, &mut s);
        self.write(8, &s).await;
    }
}

/// The DATA samples in `got`, by reader id.
fn data(got: &[Vec<u8>]) -> Vec<(u16, Vec<u8>)> {
    let mut out = Vec::new();
    for m in got {
        let (_, subs) = submessages(m).unwrap();
        for s in subs.iter().filter(|s| s.id == id::DATA) {
            let d = Sample::decode(s).unwrap();
            out.push((d.request.object_id.id(), d.data.to_vec()));
        }
    }
    out
}

async fn next(inputs: &mut tokio::sync::mpsc::UnboundedReceiver<Input>) -> Input {
    tokio::time::timeout(Duration::from_secs(2), inputs.recv())
        .await
        .expect("an input within 2 s")
        .expect("the source is polled")
}

/// Polls `source` as the run loop does, in a task of its own, so PX4's
/// side of the test can wait for the agent's replies; gives the source
/// back when `stop` turns true.
fn poll_in_background(
    mut source: XrceSource,
    inputs: tokio::sync::mpsc::UnboundedSender<Input>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> tokio::task::JoinHandle<XrceSource> {
    tokio::spawn(async move {
        loop {
            tokio::select! {
                _ = stop.changed() => return source,
                i = source.next() => {
                    let _ = inputs.send(i);
                }
            }
        }
    })
}

const OFFBOARD_MODE: u16 = 0x800 + 9;
const MOTORS: u16 = 0x800 + 24;
const COMMAND: u16 = 0x800 + 20;

#[test]
fn px4_over_xrce_udp_feeds_the_supervisor_and_gets_motors_only_in_offboard() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let config = DaemonConfig::default();
        let (xrce, mut sink) = open_xrce(&config, &"xrce-udp:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let socket = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        socket.connect(xrce.local_addr().unwrap()).await.unwrap();
        // The inputs, as the run loop would take them.
        let (inputs_tx, mut source) = tokio::sync::mpsc::unbounded_channel();
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let polling = poll_in_background(xrce, inputs_tx, stopped);
        let mut px4 = Px4 {
            socket,
            reliable_seq: 0,
            best_effort_seq: 0,
            request: 9,
        };
        let mut cc = Vec::new();
        MessageHeader {
            session_id: 0x80,
            stream_id: 0,
            sequence: 0,
            client_key: None,
        }
        .encode(&mut cc);
        CreateClient {
            version: [1, 0],
            vendor: [1, 15],
            client_key: [0, 0, 0, 1],
            session_id: PX4_SESSION_ID,
            mtu: 508,
        }
        .push(&mut cc);
        px4.send(&cc).await;
        let got = px4.drain(60).await;
        assert_eq!(got.len(), 1, "STATUS_AGENT");

        let participant = Create {
            request: px4.req(ObjectId([0x00, 0x11])),
            flags: FLAG_REPLACE,
            representation: Representation::Reference("px4_participant".into()),
            parent: None,
            domain_id: Some(0),
        };
        px4.reliable(|m| participant.push(m)).await;
        px4.endpoint(7, Px4Topic::VehicleOdometry).await;
        px4.endpoint(8, Px4Topic::VehicleStatus).await;
        px4.endpoint(9, Px4Topic::VehicleCommandAck).await;
        px4.endpoint(OFFBOARD_MODE, Px4Topic::OffboardControlMode)
            .await;
        px4.endpoint(MOTORS, Px4Topic::ActuatorMotors).await;
        px4.endpoint(COMMAND, Px4Topic::VehicleCommand).await;

        // Armed in position mode: a heartbeat's status. The vehicle is
        // found when it is heard, not at the session (PX4 syncs its clock
        // for seconds in between).
        px4.status(2).await;
        assert!(matches!(next(&mut source).await, Input::VehicleFound));
        match next(&mut source).await {
            Input::Heartbeat { status, .. } => assert_eq!(
                status,
                Status {
                    is_autopilot: true,
                    armed: true,
                    mode: Px4Mode::Position
                }
            ),
            _ => panic!("a status"),
        }
        let mut o = Vec::new();
        VehicleOdometry {
            timestamp: 1,
            timestamp_sample: 2_000_000,
            position: [1.0, 2.0, -3.0],
            ..VehicleOdometry::default()
        }
        .encode(&mut o);
        px4.write(7, &o).await;
        match next(&mut source).await {
            Input::State { state, .. } => {
                assert_eq!(state.time_usec, 2_000_000);
                assert_eq!(state.position, nalgebra::Vector3::new(2.0, 1.0, 3.0));
            }
            _ => panic!("a state"),
        }

        let mut controls = [f32::NAN; MAX_MOTORS];
        controls[..4].copy_from_slice(&[0.5, 0.25, 0.75, 1.0]);
        let motors = Action::Motors {
            time_usec: 2_000_000,
            controls,
        };
        sink.apply(std::slice::from_ref(&motors)).await;
        let got = data(&px4.drain(60).await);
        assert_eq!(got.len(), 1, "not in offboard: the mode only: {got:?}");
        assert_eq!(got[0].0, OFFBOARD_MODE);
        assert_eq!(
            OffboardControlMode::decode(&got[0].1).unwrap(),
            OffboardControlMode::direct_actuator()
        );

        px4.status(crate::xrce::NAVIGATION_STATE_OFFBOARD).await;
        assert!(matches!(next(&mut source).await, Input::Heartbeat { .. }));
        sink.apply(std::slice::from_ref(&motors)).await;
        let messages = px4.drain(60).await;
        assert_eq!(
            messages.len(),
            1,
            "one message: the network cannot put the mode before the motors"
        );
        let got = data(&messages);
        assert_eq!(
            got.iter().map(|(k, _)| *k).collect::<Vec<_>>(),
            [MOTORS, OFFBOARD_MODE],
            "the motors first, then the mode"
        );
        let m = ActuatorMotors::decode(&got[0].1).unwrap();
        assert_eq!(m.control[..4], [0.5, 0.25, 0.75, 1.0]);
        assert!(
            m.control[4..].iter().all(|c| c.is_nan()),
            "unused channels NaN"
        );

        // Hand-back: hold through vehicle_command, and its acknowledgement.
        sink.apply(&[Action::Request(Request::Mode(Px4Mode::Hold))])
            .await;
        let got = data(&px4.drain(60).await);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].0, COMMAND);
        let c = VehicleCommand::decode(&got[0].1).unwrap();
        assert_eq!(
            (c.command, c.param1, c.param2, c.param3),
            (176, 1.0, 4.0, 3.0)
        );
        assert!(c.from_external);
        // No motors after it, whatever the supervisor sends.
        sink.apply(std::slice::from_ref(&motors)).await;
        let got = data(&px4.drain(60).await);
        assert!(got.iter().all(|(k, _)| *k != MOTORS), "{got:?}");
        let mut ack = Vec::new();
        VehicleCommandAck {
            command: 176,
            result: 0,
            ..VehicleCommandAck::default()
        }
        .encode(&mut ack);
        px4.write(9, &ack).await;
        match next(&mut source).await {
            Input::Ack {
                request, accepted, ..
            } => assert_eq!((request, accepted), (RequestKind::Mode, true)),
            _ => panic!("the acknowledgement"),
        }

        // Stream requests are answered by the link itself.
        sink.apply(&[Action::Request(Request::Stream {
            message: Stream::Esc,
            interval_us: 20_000.0,
        })])
        .await;
        assert!(matches!(
            next(&mut source).await,
            Input::Ack {
                request: RequestKind::Stream,
                accepted: false,
                ..
            }
        ));
        let _ = stop.send(true);
        let source = polling.await.unwrap();
        assert!(source.counters().accepted > 10);
    });
}
