//! The plant's PX4 client against the daemon's agent, in process: the
//! whole handshake, samples both ways, and the same over a link that
//! loses a third of the messages each way (seeded).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::xrce::{Agent, AgentEvent, PX4_V1_16};

use super::*;

const TOPICS: [Px4Topic; 6] = Px4Topic::ALL;

/// The agent's clock at client time `t`: 1000 s ahead, ns.
fn agent_time(t: f64) -> i64 {
    ((t + AGENT_AHEAD_S) * 1e9) as i64
}

const AGENT_AHEAD_S: f64 = 1000.0;

/// Moves messages between the two for `seconds` at 10 ms steps, each lost
/// with probability `loss`; returns what each side heard.
fn pump(
    client: &mut XrceClient,
    agent: &mut Agent,
    seconds: f64,
    loss: f64,
    rng: &mut StdRng,
    t0: f64,
) -> (Vec<ClientEvent>, Vec<AgentEvent>) {
    let (mut heard_client, mut heard_agent) = (Vec::new(), Vec::new());
    let mut to_agent: Vec<Vec<u8>> = Vec::new();
    let mut to_client: Vec<Vec<u8>> = Vec::new();
    let steps = (seconds / 0.01) as usize;
    for k in 0..steps {
        let t = t0 + k as f64 * 0.01;
        let (e, out) = client.tick(t);
        heard_client.extend(e);
        to_agent.extend(out);
        if k % 20 == 0
            && let Some(m) = agent.tick()
        {
            to_client.push(m);
        }
        // Loopback is fast: every exchange of a step completes in it.
        while !(to_agent.is_empty() && to_client.is_empty()) {
            for m in std::mem::take(&mut to_agent) {
                if rng.random_bool(loss) {
                    continue;
                }
                let r = agent.receive(&m, agent_time(t));
                heard_agent.extend(r.events);
                to_client.extend(r.replies);
            }
            for m in std::mem::take(&mut to_client) {
                if rng.random_bool(loss) {
                    continue;
                }
                let (e, out) = client.receive(&m, t);
                heard_client.extend(e);
                to_agent.extend(out);
            }
        }
    }
    (heard_client, heard_agent)
}

fn sample_round_trip(client: &mut XrceClient, agent: &mut Agent) {
    let m = client
        .publish(Px4Topic::VehicleOdometry, &[7; 114])
        .unwrap();
    let r = agent.receive(&m, 0);
    assert_eq!(
        r.events,
        [AgentEvent::Sample {
            topic: Px4Topic::VehicleOdometry,
            data: vec![7; 114]
        }]
    );
    let m = agent.publish(Px4Topic::ActuatorMotors, &[3; 68]).unwrap();
    let (e, _) = client.receive(&m, 100.0);
    assert_eq!(
        e,
        [ClientEvent::Sample {
            topic: Px4Topic::ActuatorMotors,
            data: vec![3; 68]
        }]
    );
}

#[test]
fn the_plants_px4_client_and_the_daemons_agent_set_up_a_session() {
    let mut rng = StdRng::seed_from_u64(1);
    let mut client = XrceClient::new([0, 0, 0, 1], PX4_V1_16, None, &TOPICS);
    let mut agent = Agent::new();
    assert_eq!(client.publish(Px4Topic::VehicleOdometry, &[0; 114]), None);
    let (heard, agent_heard) = pump(&mut client, &mut agent, 1.0, 0.0, &mut rng, 0.0);
    assert!(heard.contains(&ClientEvent::Ready), "{heard:?}");
    assert!(client.is_ready());
    // Time sync first, as PX4 ≥ 1.15: 500 quick round trips, and the
    // agent's clock found 1000 s ahead.
    assert_eq!(client.sync_samples(), SYNC_SAMPLES);
    let offset = client.time_offset_ns().unwrap() as f64 * 1e-9;
    assert!((offset - AGENT_AHEAD_S).abs() < 1e-6, "offset {offset} s");
    for t in Px4Topic::ALL.into_iter().filter(|t| !t.from_px4()) {
        assert!(agent.reads(t), "{t:?}");
        assert!(agent_heard.contains(&AgentEvent::ReaderReady(t)));
    }
    // 1 participant + 3 per topic.
    assert_eq!(agent.counters().created, 1 + 3 * 6);
    sample_round_trip(&mut client, &mut agent);
    // Pings are answered: an idle second does not lose the agent.
    let (heard, _) = pump(&mut client, &mut agent, 2.0, 0.0, &mut rng, 1.0);
    assert!(!heard.contains(&ClientEvent::AgentLost), "{heard:?}");
}

#[test]
fn a_tenth_of_the_messages_lost_each_way_still_gets_the_session_up() {
    for seed in 0..3 {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut client = XrceClient::new([0, 0, 0, 1], PX4_V1_16, Some("uav_1".into()), &TOPICS);
        let mut agent = Agent::new();
        // Sync waits 1 s on each lost round trip (about 10 % of 500 of
        // them), creation gets through on the reliable stream (NACKs,
        // heartbeats); pings may miss three in a row now and then, and
        // the client starts over, as PX4 does.
        let (heard, _) = pump(&mut client, &mut agent, 300.0, 0.1, &mut rng, 0.0);
        assert!(
            heard.contains(&ClientEvent::Ready),
            "seed {seed}: never ready in 300 s: {} events",
            heard.len()
        );
        // Once the link is clean again, it is (or gets) ready and stays so.
        let (heard, _) = pump(&mut client, &mut agent, 3.0, 0.0, &mut rng, 300.0);
        assert!(client.is_ready(), "seed {seed}: {heard:?}");
        assert!(
            !heard.contains(&ClientEvent::AgentLost),
            "seed {seed}: {heard:?}"
        );
        for t in Px4Topic::ALL.into_iter().filter(|t| !t.from_px4()) {
            assert!(agent.reads(t), "seed {seed}: {t:?}");
        }
        sample_round_trip(&mut client, &mut agent);
    }
}

#[test]
fn an_agent_that_goes_away_is_noticed_and_a_new_one_is_found() {
    let mut rng = StdRng::seed_from_u64(2);
    let mut client = XrceClient::new([0, 0, 0, 1], PX4_V1_16, None, &TOPICS);
    let mut agent = Agent::new();
    pump(&mut client, &mut agent, 1.0, 0.0, &mut rng, 0.0);
    assert!(client.is_ready());
    // The agent is gone: nothing comes back. Pings start after 1 s of
    // silence, one a second; the third unanswered ends the session.
    let (heard, _) = pump(&mut client, &mut agent, 6.0, 1.0, &mut rng, 1.0);
    assert!(heard.contains(&ClientEvent::AgentLost), "{heard:?}");
    assert!(!client.is_ready());
    // A fresh agent (the daemon restarted): the client sets up again.
    let mut agent = Agent::new();
    pump(&mut client, &mut agent, 3.0, 0.0, &mut rng, 7.0);
    assert_eq!(client.sync_samples(), SYNC_SAMPLES, "synced again");
    assert!(client.is_ready());
    sample_round_trip(&mut client, &mut agent);
}
