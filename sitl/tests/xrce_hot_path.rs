//! The daemon's uXRCE-DDS hot path allocates nothing: once a session is up
//! and warm, PX4's odometry sample received (`Agent::receive_into`),
//! decoded and turned into a state estimate, and `actuator_motors`
//! encoded and published into the link's buffer (`Agent::publish_into`),
//! tick after tick, without a heap allocation. Counted by this test
//! binary's global allocator, on this thread only.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use wrenchpilot::xrce::{
    ACTUATOR_MOTORS_CONTROLS, ActuatorMotors, Agent, AgentEvent, PX4_V1_16, Px4Topic, Received,
    VehicleOdometry, estimate_of,
};
use wrenchpilot_sitl::serve::XrceClient;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, counting the calls that allocate while this
/// thread counts.
struct Counting;

fn count() {
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        }
    });
}

// SAFETY: every call is passed on to `System` unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations `f` makes on this thread.
fn allocations_of(f: impl FnOnce()) -> usize {
    ALLOCATIONS.with(|n| n.set(0));
    COUNTING.with(|on| on.set(true));
    f();
    COUNTING.with(|on| on.set(false));
    ALLOCATIONS.with(|n| n.get())
}

/// A session between the plant's PX4 client and the daemon's agent, every
/// topic created and PX4's readers ready.
fn session() -> (XrceClient, Agent) {
    let mut client = XrceClient::new([0, 0, 0, 1], PX4_V1_16, None, &Px4Topic::ALL);
    let mut agent = Agent::new();
    let mut readers = 0;
    for k in 0..2000 {
        let t = k as f64 * 0.01;
        let (_, out) = client.tick(t);
        let mut to_agent = out;
        while !to_agent.is_empty() {
            let mut to_client = Vec::new();
            for m in std::mem::take(&mut to_agent) {
                let r = agent.receive(&m, (t * 1e9) as i64);
                readers += r
                    .events
                    .iter()
                    .filter(|e| matches!(e, AgentEvent::ReaderReady(_)))
                    .count();
                to_client.extend(r.replies);
            }
            for m in to_client {
                to_agent.extend(client.receive(&m, t).1);
            }
        }
        if client.is_ready() && readers >= 3 {
            return (client, agent);
        }
    }
    panic!(
        "no session within 20 s (client ready {}, readers {readers})",
        client.is_ready()
    );
}

#[test]
fn odometry_in_and_actuator_motors_out_allocate_nothing_once_warm() {
    let (mut client, mut agent) = session();
    // PX4's side (the plant's client) allocates; its datagrams are made
    // before counting.
    let odometry: Vec<Vec<u8>> = (0..201u64)
        .map(|k| {
            let sample = VehicleOdometry {
                timestamp: 1_000_000 + 10_000 * k,
                timestamp_sample: 1_000_000 + 10_000 * k,
                q: [1.0, 0.0, 0.0, 0.0],
                ..VehicleOdometry::default()
            };
            let mut data = Vec::new();
            sample.encode(&mut data);
            client
                .publish(Px4Topic::VehicleOdometry, &data)
                .expect("odometry is published once the session is up")
        })
        .collect();
    let mut received = Received::default();
    let mut motors = Vec::with_capacity(ActuatorMotors::SIZE);
    let mut message = Vec::with_capacity(256);
    let mut mode = Vec::new();
    wrenchpilot::xrce::OffboardControlMode::direct_actuator().encode(&mut mode);
    let mut states = 0;
    let mut tick = |datagram: &[u8], states: &mut usize| {
        agent.receive_into(datagram, 0, &mut received);
        for e in &received.events {
            if let AgentEvent::Sample {
                topic: Px4Topic::VehicleOdometry,
                data,
            } = e
            {
                let o = VehicleOdometry::decode(data).expect("a whole sample");
                let state = estimate_of(&o).expect("a valid estimate");
                *states += 1;
                motors.clear();
                ActuatorMotors {
                    timestamp: 0,
                    timestamp_sample: state.time_usec,
                    reversible_flags: 0,
                    control: [0.5; ACTUATOR_MOTORS_CONTROLS],
                }
                .encode(&mut motors);
                // As the daemon sends them: the motors and the mode in one
                // message.
                let [sent, _] = agent.publish_together_into(
                    [
                        (Px4Topic::ActuatorMotors, &motors[..]),
                        (Px4Topic::OffboardControlMode, &mode[..]),
                    ],
                    &mut message,
                );
                assert!(sent);
            }
        }
    };
    // Warm: the buffers grow to their size.
    for d in &odometry[..10] {
        tick(d, &mut states);
    }
    assert_eq!(states, 10, "every odometry sample became a state");
    let n = allocations_of(|| {
        for d in &odometry[10..200] {
            tick(d, &mut states);
        }
    });
    assert_eq!(states, 200);
    assert_eq!(n, 0, "allocations on the hot path over 190 ticks");
    // The counter counts: a sample received into fresh buffers allocates.
    let fresh = allocations_of(|| {
        let r = agent.receive(&odometry[200], 0);
        assert_eq!(r.events.len(), 1);
    });
    assert!(fresh > 0);
}
