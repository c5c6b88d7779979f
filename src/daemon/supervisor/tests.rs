//! Every phase transition and failsafe of the supervisor on a manual
//! clock, with the shipped quad_x step: no sockets, no simulator, no real
//! time. Deadlines are the config's; the clock is moved past them by hand.

use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use mavlink::dialects::common::MavResult;

use super::*;
use crate::daemon::clock::ManualClock;
use crate::daemon::{RecordMeta, Recording, SupervisorReplay, replay_supervisor};
use crate::policy::Bundle;
use crate::{Airframe, daemon::Breach};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn quad_step() -> ControlStep {
    let af = Airframe::load(&root().join("params/airframes/quad_x.toml")).unwrap();
    let bundle = Bundle::load(&root().join("models/quad_x"), &af).unwrap();
    ControlStep::new(&af, bundle).unwrap()
}

/// 250 Hz, auto engagement, a 1 s flight.
fn auto_config() -> DaemonConfig {
    DaemonConfig {
        engage: Engage::Auto,
        duration_s: Some(1.0),
        ..DaemonConfig::default()
    }
}

fn operator_config() -> DaemonConfig {
    DaemonConfig {
        engage: Engage::Operator,
        ..DaemonConfig::default()
    }
}

const PERIOD: Duration = Duration::from_millis(4);

/// Keeps the ticks and the journal.
#[derive(Default)]
struct Sink {
    ticks: Vec<TickRecord>,
    journal: Vec<JournalEntry>,
}

impl TickSink for Sink {
    fn record(&mut self, tick: &TickRecord) {
        self.ticks.push(*tick);
    }

    fn wants_journal(&self) -> bool {
        true
    }

    fn journal(&mut self, entry: JournalEntry) {
        self.journal.push(entry);
    }
}

/// A supervisor, its clock, what it recorded and the vehicle clock.
struct Rig<'c> {
    sup: Supervisor<'c>,
    clock: ManualClock,
    sink: Sink,
    /// The vehicle's clock, µs.
    stamp: u64,
}

/// Level at `p`, at rest, facing ENU yaw `yaw`.
fn resting(stamp: u64, p: Vector3<f64>, yaw: f64) -> VehicleEstimate {
    VehicleEstimate {
        time_usec: stamp,
        position: p,
        velocity: Vector3::zeros(),
        attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        body_rates: Vector3::zeros(),
    }
}

fn status(mode: Px4Mode, armed: bool) -> VehicleStatus {
    VehicleStatus {
        is_autopilot: true,
        armed,
        mode,
    }
}

fn motors(actions: &[Action]) -> usize {
    actions
        .iter()
        .filter(|a| matches!(a, Action::Motors { .. }))
        .count()
}

fn requests(actions: &[Action]) -> Vec<Request> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Request(r) => Some(*r),
            _ => None,
        })
        .collect()
}

fn notices(actions: &[Action], severity: Severity) -> Vec<String> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Notify(s, t) if *s == severity => Some(t.clone()),
            _ => None,
        })
        .collect()
}

const ACCEPTED: MavResult = MavResult::MAV_RESULT_ACCEPTED;

impl<'c> Rig<'c> {
    fn new(config: &'c DaemonConfig) -> Self {
        let clock = ManualClock::new();
        Rig {
            sup: Supervisor::new(config, quad_step(), Box::new(clock.clone())),
            clock,
            sink: Sink::default(),
            stamp: 10_000_000,
        }
    }

    fn feed(&mut self, input: Input) -> Vec<Action> {
        self.sup.process(input, &mut self.sink).to_vec()
    }

    fn ack(&mut self, request: RequestKind, result: MavResult) -> Vec<Action> {
        self.feed(Input::Ack {
            request,
            accepted: result == ACCEPTED,
            result: format!("{result:?}"),
        })
    }

    fn heartbeat(&mut self, mode: Px4Mode, armed: bool) -> Vec<Action> {
        let received = self.clock.now();
        self.feed(Input::Heartbeat {
            status: status(mode, armed),
            received,
        })
    }

    /// One control period: the clocks move on, a state at the origin
    /// arrives (just now), and the watchdog ticks.
    fn period_with(&mut self, state: VehicleEstimate) -> Vec<Action> {
        self.clock.advance(PERIOD);
        self.stamp += PERIOD.as_micros() as u64;
        let received = self.clock.now();
        let mut a = self.feed(Input::State { state, received });
        a.extend(self.feed(Input::Tick));
        a
    }

    fn period(&mut self) -> Vec<Action> {
        let s = resting(
            self.stamp + PERIOD.as_micros() as u64,
            Vector3::zeros(),
            0.0,
        );
        self.period_with(s)
    }

    /// Finds the vehicle and acknowledges both stream requests.
    fn streams_up(&mut self) {
        let a = self.feed(Input::VehicleFound);
        assert_eq!(
            requests(&a),
            [Request::Stream {
                message: Stream::Esc,
                interval_us: ESC_INTERVAL_US
            }]
        );
        let a = self.ack(RequestKind::Stream, ACCEPTED);
        assert_eq!(
            requests(&a),
            [Request::Stream {
                message: Stream::Odometry,
                interval_us: 4000.0
            }]
        );
        assert!(self.ack(RequestKind::Stream, ACCEPTED).is_empty());
        assert_eq!(self.sup.phase(), Phase::WaitState);
    }

    /// `engage = "auto"` to offboard: prestream, arm, offboard, each
    /// acknowledged.
    fn auto_engaged(&mut self) {
        self.streams_up();
        self.heartbeat(Px4Mode::Position, false);
        let a = self.period();
        assert_eq!(motors(&a), 1, "setpoints stream from the first state");
        assert_eq!(self.sup.phase(), Phase::Prestream);
        let mut asked = Vec::new();
        for _ in 0..60 {
            asked.extend(requests(&self.period()));
            if !asked.is_empty() {
                break;
            }
        }
        assert_eq!(asked, [Request::Arm], "arms once prestream_ms is over");
        assert!(self.clock.now() - self.sup.started >= Duration::from_millis(200));
        let a = self.ack(RequestKind::Arm, ACCEPTED);
        assert_eq!(requests(&a), [Request::Mode(Px4Mode::Offboard)]);
        let a = self.ack(RequestKind::Mode, ACCEPTED);
        assert_eq!(self.sup.phase(), Phase::Offboard);
        assert_eq!(notices(&a, Severity::Info).len(), 1, "{a:?}");
        self.heartbeat(Px4Mode::Offboard, true);
    }

    /// `engage = "operator"`: streams up, the vehicle armed in position
    /// mode, then the pilot's switch into offboard.
    fn operator_engaged(&mut self) {
        self.streams_up();
        self.heartbeat(Px4Mode::Position, true);
        for _ in 0..5 {
            assert_eq!(motors(&self.period()), 1);
        }
        assert_eq!(self.sup.phase(), Phase::AwaitOperator);
        let a = self.heartbeat(Px4Mode::Offboard, true);
        assert_eq!(self.sup.phase(), Phase::Offboard);
        assert_eq!(
            notices(&a, Severity::Info),
            ["wrenchpilot: offboard control taken (pilot switch)"]
        );
    }

    /// After a failsafe or the end: the hold was asked for and nothing
    /// more reaches the motors.
    fn handed_back_to_hold(&mut self, a: &[Action]) {
        assert_eq!(requests(a), [Request::Mode(Px4Mode::Hold)], "{a:?}");
        assert_eq!(self.sup.phase(), Phase::HandingBack);
        for _ in 0..3 {
            assert_eq!(motors(&self.period()), 0, "no setpoint after the hand-back");
        }
        self.ack(RequestKind::Mode, ACCEPTED);
        assert!(self.sup.is_done());
    }

    /// Shuts down (acknowledging the hold if one is asked for) and reports.
    fn finish(&mut self) -> RunReport {
        let a = self.feed(Input::Shutdown);
        if requests(&a).contains(&Request::Mode(Px4Mode::Hold)) {
            self.ack(RequestKind::Mode, ACCEPTED);
        }
        self.report()
    }

    /// The journal as a record carries it.
    fn recording(&self) -> Recording {
        Recording {
            meta: RecordMeta {
                airframe: "quad_x".into(),
                bundle: "models/quad_x".into(),
                step: self.sup.config.step_settings(),
                daemon: Some(self.sup.config.clone()),
            },
            ticks: Vec::new(),
            models: Default::default(),
            truncated: None,
            journal: self.sink.journal.clone(),
            journal_gap: None,
        }
    }

    /// A fresh supervisor re-driven from the journal.
    fn replayed(&self, recording: &Recording) -> SupervisorReplay {
        replay_supervisor(recording, quad_step(), |_| Ok(quad_step())).expect("a journal")
    }

    /// Re-driven from its journal, a fresh supervisor does the same.
    fn replays_exactly(&self) {
        let r = self.replayed(&self.recording());
        assert_eq!(r.inputs, self.sink.journal.len());
        assert_eq!((r.mismatches, &r.first_mismatch), (0, &None), "{r:?}");
        assert_eq!(r.stopped, None);
        assert_eq!(r.end, self.sup.end.clone().filter(|_| self.sup.done));
    }

    fn report(&self) -> RunReport {
        self.sup
            .report(LinkCounters::default())
            .expect("the run is over")
    }
}

#[test]
fn an_auto_flight_arms_engages_flies_its_duration_and_hands_back() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    let mut last = Vec::new();
    let mut flown = 0;
    while rig.sup.phase() == Phase::Offboard {
        last = rig.period();
        flown += 1;
        assert!(flown <= 300, "1 s at 250 Hz ends the flight");
    }
    assert!((250..=252).contains(&flown), "{flown} periods");
    rig.handed_back_to_hold(&last);
    let r = rig.report();
    assert_eq!(r.end, EndReason::Completed);
    assert!(r.handed_back);
    assert_eq!(r.engagements, 1);
    assert!((r.offboard_s - 1.0).abs() < 0.005, "{}", r.offboard_s);
    assert_eq!(r.ticks as usize, rig.sink.ticks.len());
    assert!(
        rig.sink
            .ticks
            .iter()
            .filter(|t| t.phase == Phase::Offboard)
            .all(|t| t.t >= 0.0)
    );
    assert_eq!(r.latency_us.count as u64, r.offboard_ticks);
    rig.replays_exactly();
}

#[test]
fn a_changed_input_or_clock_read_in_the_journal_is_found_on_replay() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    for _ in 0..50 {
        rig.period();
    }
    rig.replays_exactly();
    let clean = rig.recording();
    // A state moved by 1 cm: the motors answer differently.
    let mut moved = clean.clone();
    let k = moved
        .journal
        .iter()
        .rposition(|e| matches!(e.input, InputRecord::State { .. }))
        .unwrap();
    if let InputRecord::State { state, .. } = &mut moved.journal[k].input {
        state.position[0] += 0.01;
    }
    let r = rig.replayed(&moved);
    assert_eq!(r.mismatches, 1, "{r:?}");
    assert!(
        r.first_mismatch
            .unwrap()
            .starts_with(&format!("entry {k} "))
    );
    // A watchdog tick read 1 s later: the state is stale there.
    let mut late = clean.clone();
    let k = late
        .journal
        .iter()
        .rposition(|e| e.input == InputRecord::Tick)
        .unwrap();
    late.journal[k].clock_ns[0] += 1_000_000_000;
    let r = rig.replayed(&late);
    assert!(r.mismatches >= 1, "{r:?}");
    assert!(r.first_mismatch.unwrap().contains("stale state"));
    // One clock read too few recorded.
    let mut short = clean;
    let k = short
        .journal
        .iter()
        .rposition(|e| matches!(e.input, InputRecord::State { .. }))
        .unwrap();
    short.journal[k].clock_ns.pop();
    let r = rig.replayed(&short);
    assert!(r.mismatches >= 1, "{r:?}");
}

#[test]
fn refused_odometry_asks_for_attitude_and_local_position() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.feed(Input::VehicleFound);
    rig.ack(RequestKind::Stream, MavResult::MAV_RESULT_UNSUPPORTED); // ESC: no matter
    let a = rig.ack(RequestKind::Stream, MavResult::MAV_RESULT_UNSUPPORTED);
    assert_eq!(
        requests(&a),
        [Request::Stream {
            message: Stream::Attitude,
            interval_us: 4000.0
        }]
    );
    let a = rig.ack(RequestKind::Stream, ACCEPTED);
    assert_eq!(
        requests(&a),
        [Request::Stream {
            message: Stream::LocalPosition,
            interval_us: 4000.0
        }]
    );
    rig.ack(RequestKind::Stream, ACCEPTED);
    assert_eq!(rig.sup.phase(), Phase::WaitState);
}

#[test]
fn an_ack_for_another_request_is_ignored() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.feed(Input::VehicleFound);
    assert!(rig.ack(RequestKind::Mode, ACCEPTED).is_empty());
    assert_eq!(rig.sup.phase(), Phase::RequestStreams);
}

#[test]
fn the_operator_engages_and_the_daemon_never_arms_or_asks_for_offboard() {
    let config = operator_config();
    let mut rig = Rig::new(&config);
    let mut all = Vec::new();
    rig.streams_up();
    rig.heartbeat(Px4Mode::Position, false);
    for _ in 0..100 {
        all.extend(rig.period());
    }
    assert_eq!(
        rig.sup.phase(),
        Phase::AwaitOperator,
        "waits, even disarmed"
    );
    // Armed but not yet switched: still waiting.
    all.extend(rig.heartbeat(Px4Mode::Position, true));
    all.extend(rig.period());
    all.extend(rig.heartbeat(Px4Mode::Offboard, true));
    assert_eq!(rig.sup.phase(), Phase::Offboard);
    for _ in 0..50 {
        all.extend(rig.period());
    }
    // The pilot switches out: commanding stops, the mode is left alone …
    let a = rig.heartbeat(Px4Mode::Position, true);
    assert_eq!(rig.sup.phase(), Phase::AwaitOperator);
    assert_eq!(notices(&a, Severity::Notice).len(), 1);
    all.extend(a);
    // … and the next switch in engages again.
    all.extend(rig.period());
    all.extend(rig.heartbeat(Px4Mode::Offboard, true));
    assert_eq!(rig.sup.phase(), Phase::Offboard);
    let streams = |r: &Request| matches!(r, Request::Stream { .. });
    assert!(
        requests(&all).iter().all(streams),
        "asked for: {:?}",
        requests(&all)
    );
    assert_eq!(rig.finish().engagements, 2);
}

#[test]
fn a_vehicle_already_in_offboard_gets_no_setpoints_until_switched_out_and_in() {
    let config = operator_config();
    let mut rig = Rig::new(&config);
    rig.streams_up();
    rig.heartbeat(Px4Mode::Offboard, true);
    for _ in 0..20 {
        assert_eq!(motors(&rig.period()), 0);
    }
    assert_eq!(rig.sup.phase(), Phase::AwaitOperator);
    rig.heartbeat(Px4Mode::Position, true);
    assert_eq!(motors(&rig.period()), 1);
    rig.heartbeat(Px4Mode::Offboard, true);
    assert_eq!(rig.sup.phase(), Phase::Offboard);
    assert_eq!(rig.finish().envelope_holds, 20);
}

#[test]
fn states_before_the_first_status_are_not_streamed_nor_taken_for_offboard() {
    // Over uXRCE-DDS odometry (100 Hz) often comes before the first
    // vehicle_status (5 Hz): the mode is unknown, so nothing is streamed,
    // and it is not a vehicle found in offboard.
    let config = operator_config();
    let mut rig = Rig::new(&config);
    rig.streams_up();
    for _ in 0..20 {
        assert_eq!(motors(&rig.period()), 0);
    }
    assert_eq!(rig.sup.phase(), Phase::AwaitOperator);
    rig.heartbeat(Px4Mode::Position, true);
    assert_eq!(motors(&rig.period()), 1, "streams once the mode is known");
    rig.heartbeat(Px4Mode::Offboard, true);
    assert_eq!(rig.sup.phase(), Phase::Offboard, "one switch in engages");
    assert_eq!(rig.finish().envelope_holds, 0);
}

#[test]
fn a_vehicle_silent_before_its_first_state_is_link_lost_after_link_timeout_s() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.streams_up();
    rig.clock.advance(Duration::from_secs_f64(2.9));
    rig.feed(Input::Tick);
    assert!(!rig.sup.is_done(), "within link_timeout_s");
    rig.clock.advance(Duration::from_millis(200));
    let a = rig.feed(Input::Tick);
    assert!(rig.sup.is_done());
    assert!(
        requests(&a).is_empty(),
        "no control was taken: no mode change"
    );
    assert_eq!(
        rig.report().end,
        EndReason::Failsafe(FailsafeReason::LinkLost)
    );
}

#[test]
fn a_state_sent_again_in_control_gets_the_same_answer_not_a_second_tick() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    let first = rig.period();
    let ticks = rig.sink.ticks.len();
    // The same sample again (a lockstep vehicle's kick, a duplicated
    // datagram), then a fresh one.
    let again = resting(rig.stamp, Vector3::zeros(), 0.0);
    let received = rig.clock.now();
    let repeat = rig.feed(Input::State {
        state: again,
        received,
    });
    let controls = |a: &[Action]| {
        a.iter()
            .find_map(|x| match x {
                Action::Motors {
                    time_usec,
                    controls,
                } => Some((*time_usec, *controls)),
                _ => None,
            })
            .expect("a setpoint")
    };
    let (t1, c1) = controls(&first);
    let (t2, c2) = controls(&repeat);
    assert_eq!(t1, t2);
    assert_eq!(
        c1.map(f32::to_bits),
        c2.map(f32::to_bits),
        "the same command again"
    );
    assert_eq!(rig.sink.ticks.len(), ticks, "no second tick on one state");
    assert_eq!(motors(&rig.period()), 1);
    assert_eq!(rig.sink.ticks.len(), ticks + 1);
    assert_eq!(rig.finish().repeated_states, 1);
}

#[test]
fn stale_state_in_offboard_is_a_failsafe_after_stale_periods() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    rig.period();
    // 10 periods (40 ms) of silence are allowed; the 11th trips.
    let mut a = Vec::new();
    for k in 0..11 {
        rig.clock.advance(PERIOD);
        a = rig.feed(Input::Tick);
        if k < 10 {
            assert!(a.is_empty(), "tripped after {} ms", 4 * (k + 1));
        }
    }
    assert_eq!(
        notices(&a, Severity::Critical),
        ["wrenchpilot failsafe: stale state"]
    );
    rig.handed_back_to_hold(&a);
    let r = rig.report();
    assert_eq!(r.end, EndReason::Failsafe(FailsafeReason::StaleState));
    assert!((r.failsafe_after_ms.unwrap() - 44.0).abs() < 1e-6);
}

#[test]
fn a_frozen_vehicle_clock_is_stale_although_states_keep_coming() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    let frozen = rig.stamp + 4000;
    let mut tripped = None;
    for k in 0..20 {
        let a = rig.period_with(resting(frozen, Vector3::zeros(), 0.0));
        if requests(&a).contains(&Request::Mode(Px4Mode::Hold)) {
            tripped = Some(k);
            break;
        }
        assert_eq!(motors(&a), 1, "a repeated stamp is still flown");
    }
    assert_eq!(tripped, Some(11), "fresh once, then 40 ms allowed");
    assert_eq!(
        rig.sup.end,
        Some(EndReason::Failsafe(FailsafeReason::StaleState))
    );
}

#[test]
fn states_stamped_behind_or_leaping_ahead_are_dropped_and_counted() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    rig.period();
    let now = rig.stamp;
    // A late datagram (behind, within a second): never flown.
    let a = rig.period_with(resting(now - 2_000, Vector3::zeros(), 0.0));
    assert_eq!(motors(&a), 0);
    // A leap of more than MAX_STAMP_STEP_US: dropped in control.
    let a = rig.period_with(resting(now + MAX_STAMP_STEP_US + 1, Vector3::zeros(), 0.0));
    assert_eq!(motors(&a), 0);
    // Far behind: dropped too.
    let a = rig.period_with(resting(now - 5 * MAX_STAMP_STEP_US, Vector3::zeros(), 0.0));
    assert_eq!(motors(&a), 0);
    let a = rig.period_with(resting(now + 4_000, Vector3::zeros(), 0.0));
    assert_eq!(motors(&a), 1, "the next sane stamp flies");
    let r = rig.finish();
    assert_eq!((r.out_of_order, r.clock_faults), (1, 2));
}

#[test]
fn before_control_a_leaping_stamp_resyncs_the_clock() {
    let config = operator_config();
    let mut rig = Rig::new(&config);
    rig.streams_up();
    rig.heartbeat(Px4Mode::Position, true);
    rig.period();
    // A rebooted vehicle: its clock starts over.
    rig.stamp = 10;
    let a = rig.period();
    assert_eq!(motors(&a), 1);
    assert_eq!(rig.finish().clock_faults, 0);
}

#[test]
fn a_silent_autopilot_is_link_lost_although_states_keep_coming() {
    let config = DaemonConfig {
        duration_s: None,
        ..auto_config()
    };
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    let mut periods = 0;
    let a = loop {
        let a = rig.period();
        periods += 1;
        if !requests(&a).is_empty() {
            break a;
        }
        assert!(periods < 1000);
    };
    assert_eq!(
        notices(&a, Severity::Critical),
        ["wrenchpilot failsafe: link lost"]
    );
    // Heartbeat last heard when offboard was acknowledged: 3 s + a period.
    assert_eq!(periods, 751);
    rig.handed_back_to_hold(&a);
    assert_eq!(
        rig.report().end,
        EndReason::Failsafe(FailsafeReason::LinkLost)
    );
}

#[test]
fn late_ticks_in_a_row_are_a_deadline_overrun_and_isolated_ones_are_not() {
    let config = DaemonConfig {
        duration_s: None,
        ..auto_config()
    };
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    let late = |rig: &mut Rig| {
        rig.clock.advance(PERIOD);
        rig.stamp += 4000;
        // Received 5 ms ago (queued behind something): past the 4 ms
        // deadline however fast the step is.
        let received = rig.clock.now() - Duration::from_millis(5);
        let s = resting(rig.stamp, Vector3::zeros(), 0.0);
        rig.feed(Input::State { state: s, received })
    };
    for _ in 0..10 {
        assert!(requests(&late(&mut rig)).is_empty());
        assert!(requests(&late(&mut rig)).is_empty());
        rig.period();
    }
    assert!(requests(&late(&mut rig)).is_empty());
    assert!(requests(&late(&mut rig)).is_empty());
    let a = late(&mut rig);
    assert_eq!(motors(&a), 1, "the third late tick is still sent");
    assert_eq!(
        notices(&a, Severity::Critical),
        ["wrenchpilot failsafe: deadline overrun"]
    );
    rig.handed_back_to_hold(&a);
    assert_eq!(rig.report().deadline_misses, 23);
}

#[test]
fn a_non_finite_state_is_a_failsafe_in_control_and_only_a_hold_before() {
    let bad = || Input::Refused {
        corrupt: true,
        reason: "ODOMETRY: field `x` is not finite".into(),
    };
    let config = operator_config();
    let mut rig = Rig::new(&config);
    rig.streams_up();
    rig.heartbeat(Px4Mode::Position, true);
    rig.period();
    assert!(rig.feed(bad()).is_empty());
    assert_eq!(rig.sup.phase(), Phase::AwaitOperator);
    rig.heartbeat(Px4Mode::Offboard, true);
    let a = rig.feed(bad());
    assert_eq!(notices(&a, Severity::Critical).len(), 1);
    rig.handed_back_to_hold(&a);
    assert!(matches!(
        rig.report().end,
        EndReason::Failsafe(FailsafeReason::NonFiniteState(_))
    ));

    // A frame the daemon does not read (another pose frame) is only not
    // flown, in control too.
    let mut rig = Rig::new(&config);
    rig.operator_engaged();
    let a = rig.feed(Input::Refused {
        corrupt: false,
        reason: "ODOMETRY pose frame MAV_FRAME_BODY_FRD is not supported".into(),
    });
    assert!(a.is_empty());
    assert_eq!(rig.sup.phase(), Phase::Offboard);

    // A NaN that reaches the step (not refused by the link) is a fault.
    let mut rig = Rig::new(&config);
    rig.operator_engaged();
    let mut s = resting(rig.stamp + 4000, Vector3::zeros(), 0.0);
    s.velocity.y = f64::NAN;
    let a = rig.period_with(s);
    assert_eq!(motors(&a), 0, "a NaN state never reaches the motors");
    rig.handed_back_to_hold(&a);
}

#[test]
fn leaving_the_envelope_is_a_failsafe_in_control_and_a_hold_before() {
    let config = operator_config();
    let mut rig = Rig::new(&config);
    rig.streams_up();
    rig.heartbeat(Px4Mode::Position, true);
    rig.period();
    let mut fast = resting(rig.stamp + 4000, Vector3::zeros(), 0.0);
    fast.velocity.x = 20.0;
    assert_eq!(motors(&rig.period_with(fast)), 0);
    assert_eq!(rig.sup.phase(), Phase::AwaitOperator);
    rig.heartbeat(Px4Mode::Offboard, true);
    let mut fast = resting(rig.stamp + 4000, Vector3::zeros(), 0.0);
    fast.velocity.x = 20.0;
    let a = rig.period_with(fast);
    assert_eq!(motors(&a), 0);
    rig.handed_back_to_hold(&a);
    let r = rig.report();
    assert!(
        matches!(
            r.end,
            EndReason::Failsafe(FailsafeReason::Envelope(Breach::Speed { .. }))
        ),
        "{:?}",
        r.end
    );
    assert_eq!(r.envelope_holds, 1);
}

#[test]
fn a_set_point_too_far_when_the_pilot_switches_hands_back() {
    let config = DaemonConfig {
        setpoint: Some([10.0, 0.0, 0.0]),
        ..operator_config()
    };
    let mut rig = Rig::new(&config);
    rig.streams_up();
    rig.heartbeat(Px4Mode::Position, true);
    assert_eq!(motors(&rig.period()), 0, "too far to stream");
    let a = rig.heartbeat(Px4Mode::Offboard, true);
    rig.handed_back_to_hold(&a);
    assert!(matches!(
        rig.report().end,
        EndReason::Failsafe(FailsafeReason::SetpointTooFar(d)) if (d - 10.0).abs() < 1e-9
    ));
}

#[test]
fn an_auto_set_point_too_far_ends_the_run_without_touching_the_mode() {
    let config = DaemonConfig {
        setpoint: Some([0.0, 5.0, 0.0]),
        ..auto_config()
    };
    let mut rig = Rig::new(&config);
    rig.streams_up();
    let a = rig.period();
    assert!(requests(&a).is_empty(), "{a:?}");
    assert!(rig.sup.is_done());
    assert!(!rig.report().handed_back);
}

#[test]
fn a_refused_arm_ends_the_run_and_still_asks_for_hold() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.streams_up();
    rig.heartbeat(Px4Mode::Position, false);
    while rig.sup.phase() != Phase::Arming {
        rig.period();
    }
    let a = rig.ack(RequestKind::Arm, MavResult::MAV_RESULT_DENIED);
    rig.handed_back_to_hold(&a);
    assert_eq!(
        rig.report().end,
        EndReason::CommandFailed("arm: MAV_RESULT_DENIED".into())
    );
}

#[test]
fn an_unacknowledged_request_is_retried_then_the_run_ends() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    let first = rig.feed(Input::VehicleFound);
    assert_eq!(requests(&first).len(), 1);
    let mut sent = 1;
    for _ in 0..100 {
        rig.clock.advance(Duration::from_millis(50));
        let a = rig.feed(Input::Tick);
        sent += requests(&a).len();
        if rig.sup.is_done() {
            break;
        }
    }
    assert_eq!(sent, 5, "command_attempts");
    assert_eq!(
        rig.report().end,
        EndReason::CommandFailed("MAV_CMD_SET_MESSAGE_INTERVAL: no acknowledgement".into())
    );
}

#[test]
fn a_hold_never_acknowledged_ends_the_run_not_handed_back() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    let a = rig.feed(Input::Shutdown);
    assert_eq!(requests(&a), [Request::Mode(Px4Mode::Hold)]);
    let mut retries = 0;
    while !rig.sup.is_done() {
        rig.clock.advance(Duration::from_millis(100));
        retries += requests(&rig.feed(Input::Tick)).len();
        assert!(retries <= 4);
    }
    assert_eq!(retries, 4);
    let r = rig.report();
    assert_eq!(r.end, EndReason::Shutdown);
    assert!(!r.handed_back);
}

#[test]
fn shutdown_before_control_ends_without_a_mode_change() {
    let config = operator_config();
    let mut rig = Rig::new(&config);
    rig.streams_up();
    rig.heartbeat(Px4Mode::Position, true);
    rig.period();
    let a = rig.feed(Input::Shutdown);
    assert!(requests(&a).is_empty());
    assert!(rig.sup.is_done());
    assert_eq!(rig.report().end, EndReason::Shutdown);
}

#[test]
fn no_vehicle_within_wait_vehicle_s_ends_the_run() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.clock.advance(Duration::from_secs_f64(9.9));
    rig.feed(Input::Tick);
    assert!(!rig.sup.is_done());
    rig.clock.advance(Duration::from_millis(200));
    rig.feed(Input::Tick);
    assert!(rig.sup.is_done() && rig.sup.vehicle_missing());
}

#[test]
fn link_failure_and_a_closed_receiver_are_link_lost() {
    for input in [|| Input::LinkFailed("gone".into()), || Input::LinkClosed] {
        let config = auto_config();
        let mut rig = Rig::new(&config);
        rig.auto_engaged();
        let a = rig.feed(input());
        rig.handed_back_to_hold(&a);
        assert_eq!(
            rig.report().end,
            EndReason::Failsafe(FailsafeReason::LinkLost)
        );
    }
}

#[test]
fn a_disarm_in_auto_mode_ends_the_run_and_leaves_the_mode_alone() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    rig.period();
    let a = rig.heartbeat(Px4Mode::Offboard, false);
    assert!(requests(&a).is_empty());
    assert!(rig.sup.is_done());
    assert_eq!(
        rig.report().end,
        EndReason::ModeChanged("OFFBOARD (disarmed)".into())
    );
}

#[test]
fn an_esc_that_stays_slow_fails_its_motor_and_the_flight_goes_on() {
    let config = DaemonConfig {
        duration_s: None,
        ..auto_config()
    };
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    rig.period();
    let hover_rpm = |rig: &Rig, m: usize| {
        let t = rig.sup.last_thrusts[m];
        // thrust = c ω²: find ω for the commanded thrust by bisection on
        // the step's own curve.
        let (mut lo, mut hi) = (0.0, 100_000.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if rig.sup.step.thrust_at_rpm(m, mid) < t {
                lo = mid
            } else {
                hi = mid
            }
        }
        lo as i32
    };
    for k in 0..MOTOR_LOW_REPORTS {
        let rpm = [
            0,
            hover_rpm(&rig, 1),
            hover_rpm(&rig, 2),
            hover_rpm(&rig, 3),
        ];
        let a = rig.feed(Input::Esc { first: 0, rpm });
        if k + 1 < MOTOR_LOW_REPORTS {
            assert!(a.is_empty());
        } else {
            assert_eq!(
                notices(&a, Severity::Critical),
                ["wrenchpilot: motor 1 failed, flying without it"]
            );
        }
        rig.period();
    }
    assert_eq!(rig.sup.phase(), Phase::Offboard);
    let a = rig.period();
    assert_eq!(motors(&a), 1);
    assert_eq!(rig.finish().failed_motors, [0]);
}

#[test]
fn a_swap_replaces_the_step_between_ticks_and_a_refusal_keeps_it() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    rig.period();
    let a = rig.feed(Input::Swap {
        bundle: "models/broken".into(),
        validated: Err("no controller.onnx".into()),
    });
    assert_eq!(
        notices(&a, Severity::Warning),
        ["wrenchpilot: swap refused: no controller.onnx"]
    );
    rig.period();
    assert_eq!(rig.sink.ticks.last().unwrap().model, 0);
    let a = rig.feed(Input::Swap {
        bundle: "models/quad_x".into(),
        validated: Ok(Box::new(quad_step())),
    });
    assert_eq!(
        notices(&a, Severity::Notice),
        ["wrenchpilot: model swapped to quad_x"]
    );
    rig.period();
    assert_eq!(rig.sink.ticks.last().unwrap().model, 1);
    let r = rig.finish();
    rig.replays_exactly();
    assert_eq!((r.swaps.accepted, r.swaps.rejected), (1, 1));
    assert_eq!(r.guard.net + r.guard.qp + r.guard.pinv, r.ticks);
}

#[test]
fn decide_hands_back_the_setpoint_and_flush_records_it_after() {
    // The daemon's loop: the actions are applied between the two calls,
    // so nothing of the sink stands between a state and its setpoint.
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    rig.period();
    let (ticks, entries) = (rig.sink.ticks.len(), rig.sink.journal.len());
    rig.clock.advance(PERIOD);
    rig.stamp += PERIOD.as_micros() as u64;
    let state = resting(rig.stamp, Vector3::zeros(), 0.0);
    let received = rig.clock.now();
    let actions = rig
        .sup
        .decide(Input::State { state, received }, true)
        .to_vec();
    assert_eq!(motors(&actions), 1);
    assert_eq!(
        rig.sink.ticks.len(),
        ticks,
        "nothing recorded before the flush"
    );
    assert_eq!(rig.sink.journal.len(), entries);
    rig.sup.flush(&mut rig.sink);
    assert_eq!(rig.sink.ticks.len(), ticks + 1);
    assert_eq!(rig.sink.ticks.last().unwrap().state.time_usec, rig.stamp);
    let entry = rig.sink.journal.last().unwrap();
    assert_eq!(rig.sink.journal.len(), entries + 1);
    assert_eq!(entry.actions.len(), actions.len());
    // Flushed once: a second flush gives nothing more.
    rig.sup.flush(&mut rig.sink);
    assert_eq!(
        (rig.sink.ticks.len(), rig.sink.journal.len()),
        (ticks + 1, entries + 1)
    );
    // The journal of the split calls replays as that of process does.
    rig.feed(Input::Tick);
    rig.finish();
    rig.replays_exactly();
}

#[test]
fn a_slow_vehicle_clock_is_backstopped_by_the_companions() {
    let config = auto_config();
    let mut rig = Rig::new(&config);
    rig.auto_engaged();
    let mut a = Vec::new();
    let mut periods = 0;
    // The vehicle's clock runs at a tenth of the companion's; the state
    // is fresh every period (the stamps still advance).
    while requests(&a).is_empty() {
        rig.clock.advance(PERIOD);
        rig.stamp += 400;
        let received = rig.clock.now();
        let s = resting(rig.stamp, Vector3::zeros(), 0.0);
        a = rig.feed(Input::State { state: s, received });
        rig.heartbeat(Px4Mode::Offboard, true);
        periods += 1;
        assert!(periods < 3000);
    }
    // 2 d + 5 s = 7 s on the companion's clock.
    assert!((periods as f64 * 0.004 - 7.0).abs() < 0.01, "{periods}");
    rig.handed_back_to_hold(&a);
    assert_eq!(rig.report().end, EndReason::Completed);
}

/// Random inputs, seeded: whatever the vehicle and the link do, the
/// daemon never arms or asks for offboard under `engage = "operator"`,
/// never commands the motors outside a streaming phase or after the
/// hand-back, and every command it sends is finite and in [0, 1].
#[test]
fn random_input_sequences_keep_the_supervisors_invariants() {
    let config = DaemonConfig {
        duration_s: Some(0.5),
        ..operator_config()
    };
    let (mut flown, mut handed) = (0, 0);
    for seed in 0..12u64 {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut rig = Rig::new(&config);
        let mut handed_back = false;
        for _ in 0..1500 {
            if rig.sup.is_done() {
                break;
            }
            let phase = rig.sup.phase();
            let a = match rng.random_range(0..200) {
                0..110 => {
                    let mut s = resting(
                        rig.stamp + 4000,
                        Vector3::new(
                            rng.random_range(-1.0..1.0),
                            rng.random_range(-1.0..1.0),
                            rng.random_range(-1.0..1.0),
                        ),
                        rng.random_range(-3.2..3.2),
                    );
                    if rng.random_bool(0.02) {
                        s.body_rates.x = f64::NAN;
                    }
                    if rng.random_bool(0.03) {
                        s.time_usec = rng.random_range(0..4_000_000);
                    }
                    rig.period_with(s)
                }
                110..140 => {
                    let mode = [Px4Mode::Position, Px4Mode::Offboard, Px4Mode::Hold]
                        [rng.random_range(0..3)];
                    rig.heartbeat(mode, rng.random_bool(0.8))
                }
                140..160 => {
                    let kind = [RequestKind::Stream, RequestKind::Arm, RequestKind::Mode]
                        [rng.random_range(0..3)];
                    let result = if rng.random_bool(0.8) {
                        ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_DENIED
                    };
                    rig.ack(kind, result)
                }
                160..166 => rig.feed(Input::VehicleFound),
                166..195 => {
                    rig.clock
                        .advance(Duration::from_millis(rng.random_range(1..40)));
                    rig.feed(Input::Tick)
                }
                195..199 => rig.feed(Input::Refused {
                    corrupt: rng.random_bool(0.5),
                    reason: "q".into(),
                }),
                _ => rig.feed(Input::Shutdown),
            };
            for action in &a {
                match action {
                    Action::Request(r) => assert!(
                        matches!(r, Request::Stream { .. } | Request::Mode(Px4Mode::Hold)),
                        "seed {seed}: asked for {r:?}"
                    ),
                    Action::Motors { controls, .. } => {
                        assert!(!handed_back, "seed {seed}: motors after the hand-back");
                        assert!(phase.streams() || rig.sup.phase().streams());
                        for c in &controls[..4] {
                            assert!((0.0..=1.0).contains(c), "seed {seed}: control {c}");
                        }
                    }
                    Action::Notify(..) => {}
                }
            }
            handed_back |= rig.sup.phase() == Phase::HandingBack || rig.sup.is_done();
        }
        rig.replays_exactly();
        flown += (rig.sup.engagements > 0) as u32;
        handed += handed_back as u32;
    }
    // The sequences reach control and the hand-back, or they test little.
    assert!(flown >= 6 && handed >= 6, "{flown} engaged, {handed} ended");
}
