//! The daemon flying the plant through uXRCE-DDS in lockstep: the plant
//! plays PX4 1.16's XRCE client, the daemon is its agent. The flight is the
//! MAVLink flight, setpoint for setpoint (lockstep is deterministic and
//! both links carry the same numbers); engagement by the pilot's switch
//! works the same way; and the daemon never commands the motors before
//! PX4 reports offboard.

use std::path::PathBuf;

use wrenchpilot::daemon::{EndReason, Engage, Phase};
use wrenchpilot_sitl::fly::{FlyOptions, Scenario, Transport, fly_blocking};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn options(transport: Transport) -> FlyOptions {
    let mut o = FlyOptions::new(
        &root().join("params/airframes/quad_x.toml"),
        &root().join("models/quad_x"),
        Scenario::Step,
    );
    o.duration_s = Some(3.0);
    o.transport = transport;
    o
}

#[test]
fn a_flight_over_xrce_is_the_mavlink_flight_setpoint_for_setpoint() {
    let m = fly_blocking(&options(Transport::Mavlink)).unwrap();
    let x = fly_blocking(&options(Transport::Xrce)).unwrap();
    assert_eq!(
        (m.report.transport.as_str(), x.report.transport.as_str()),
        ("mavlink", "xrce")
    );
    for f in [&m, &x] {
        assert_eq!(f.report.end, EndReason::Completed, "{:?}", f.report);
        assert!(f.report.handed_back, "hold acknowledged");
    }
    let offboard = |f: &wrenchpilot_sitl::fly::Flight| {
        f.ticks
            .iter()
            .filter(|t| t.phase == Phase::Offboard)
            .map(|t| (t.state.time_usec, t.command.controls))
            .collect::<Vec<_>>()
    };
    let (a, b) = (offboard(&m), offboard(&x));
    assert_eq!(a.len(), 751, "0 to 3 s at 250 Hz, both ends");
    assert_eq!(a.len(), b.len());
    for ((ta, ca), (tb, cb)) in a.iter().zip(&b) {
        assert_eq!(ta, tb);
        for (u, v) in ca[..4].iter().zip(&cb[..4]) {
            assert_eq!(u.to_bits(), v.to_bits(), "at {ta} µs");
        }
    }
    assert_eq!(
        m.report.tracking_error_mean.to_bits(),
        x.report.tracking_error_mean.to_bits()
    );
}

#[test]
fn the_pilots_switch_engages_over_xrce_and_the_daemon_never_arms() {
    let mut o = options(Transport::Xrce);
    o.scenario = Scenario::Hover;
    o.daemon.engage = Engage::Operator;
    o.vehicle.pilot.offboard_after_s = Some(0.3);
    let f = fly_blocking(&o).unwrap();
    assert_eq!(f.report.end, EndReason::Completed, "{:?}", f.report);
    assert_eq!(f.report.daemon.engagements, 1);
    assert!(f.report.steady_state_error < 0.05, "{:?}", f.report);
}

#[test]
fn mavlink_only_link_faults_are_refused_with_xrce_naming_why() {
    for (faults, says) in [
        (
            wrenchpilot_sitl::serve::LinkFaults {
                attack: true,
                ..Default::default()
            },
            "MAVLink frames",
        ),
        (
            wrenchpilot_sitl::serve::LinkFaults {
                corrupt: 0.01,
                ..Default::default()
            },
            "no checksum of its own",
        ),
    ] {
        let mut o = options(Transport::Xrce);
        o.link_faults = Some(faults);
        let Err(e) = fly_blocking(&o) else {
            panic!("flew with {says} over XRCE")
        };
        let e = e.to_string();
        assert!(
            e.contains("not with --transport xrce") && e.contains(says),
            "{e}"
        );
    }
}

#[test]
fn a_fifth_of_the_datagrams_lost_each_way_from_the_first_is_recovered_without_a_failsafe() {
    // From the first datagram: PX4's CREATEs on the reliable stream are
    // lost too and come again by HEARTBEAT / ACKNACK; lost commands are
    // sent again; in real time on 100 Hz odometry a stale state needs ten
    // lost in a row, so state still arrives in time.
    // Time sync off (PX4's UXRCE_DDS_SYNCT = 0): with it, PX4 waits 1 s
    // for each lost TIMESTAMP of its 500 and starts only minutes later.
    for seed in [7, 8] {
        let mut o = options(Transport::Xrce);
        o.scenario = Scenario::Hover;
        o.duration_s = Some(3.0);
        o.px4_time_sync = false;
        o.pacing = wrenchpilot_sitl::serve::Pacing::RealTime;
        // A command and its acknowledgement both get through 64 % of the
        // time at this loss: the default 5 attempts leave 0.6 % of the
        // commands unacknowledged (more on a loaded machine, where a late
        // ack counts as lost: seed 8 failed so once beside other flights),
        // 10 leave 4e-5, what a user on such a link would set.
        o.daemon.command_attempts = 10;
        o.link_faults = Some(wrenchpilot_sitl::serve::LinkFaults {
            drop: 0.2,
            seed,
            ..Default::default()
        });
        let f = fly_blocking(&o).unwrap();
        assert_eq!(
            f.report.end,
            EndReason::Completed,
            "seed {seed}: {:?}",
            f.report
        );
        assert!(f.report.handed_back, "seed {seed}: the hold got through");
        let [to_daemon, to_vehicle] = f.proxy.expect("a proxy ran");
        for (way, c) in [("to the daemon", to_daemon), ("to the vehicle", to_vehicle)] {
            let lost = c.dropped as f64 / c.received as f64;
            assert!(
                (0.15..0.25).contains(&lost),
                "seed {seed} {way}: {lost:.3} lost of {}",
                c.received
            );
        }
        assert!(
            // bench --reliability's bound for this loss: at PX4's ≤ 100 Hz
            // a lost datagram holds the command 2.5× longer than at 250 Hz
            // (0.08–0.2 m measured).
            f.report.steady_state_error < 0.25,
            "seed {seed}: {:.4} m",
            f.report.steady_state_error
        );
    }
}

#[test]
fn a_session_started_over_mid_flight_is_taken_up_again() {
    let mut o = options(Transport::Xrce);
    o.scenario = Scenario::Hover;
    o.vehicle.faults.xrce_restart_at_s = Some(1.0);
    let f = fly_blocking(&o).unwrap();
    assert_eq!(f.report.end, EndReason::Completed, "{:?}", f.report);
    assert!(f.report.handed_back);
    assert!(f.report.steady_state_error < 0.05, "{:?}", f.report);
    // Ticks on both sides of the restart.
    let after = f
        .ticks
        .iter()
        .filter(|t| t.phase == Phase::Offboard && t.t > 1.5)
        .count();
    assert!(after > 300, "{after} offboard ticks after the restart");
}

#[test]
fn every_px4_versions_topic_names_and_status_layout_fly() {
    for v in wrenchpilot::xrce::Px4Version::ALL {
        let mut o = options(Transport::Xrce);
        o.scenario = Scenario::Hover;
        o.duration_s = Some(2.0);
        o.px4_version = v;
        let f = fly_blocking(&o).unwrap();
        assert_eq!(
            f.report.end,
            EndReason::Completed,
            "{}: {:?}",
            v.name,
            f.report
        );
        assert!(f.report.handed_back, "{}", v.name);
    }
}

#[test]
fn in_real_time_the_daemon_flies_on_px4s_100_hz_odometry() {
    let mut o = options(Transport::Xrce);
    o.scenario = Scenario::Hover;
    o.pacing = wrenchpilot_sitl::serve::Pacing::RealTime;
    let f = fly_blocking(&o).unwrap();
    assert_eq!(f.report.end, EndReason::Completed, "{:?}", f.report);
    // 3 s of states at PX4's 100 Hz (not the 250 Hz control rate).
    let ticks = f.report.daemon.offboard_ticks;
    assert!((200..=320).contains(&ticks), "{ticks} offboard ticks");
    assert!(f.report.steady_state_error < 0.1, "{:?}", f.report);
}

#[test]
fn a_namespaced_px4_flies_and_another_vehicles_namespace_is_never_flown() {
    let mut o = options(Transport::Xrce);
    o.scenario = Scenario::Hover;
    o.duration_s = Some(2.0);
    o.px4_namespace = Some("uav_1".into());
    o.daemon.xrce_namespace = Some("uav_1".into());
    let f = fly_blocking(&o).unwrap();
    assert_eq!(f.report.end, EndReason::Completed, "{:?}", f.report);
    assert!(f.report.handed_back);

    o.daemon.xrce_namespace = Some("uav_2".into());
    o.daemon.wait_vehicle_s = 2.0;
    let e = match fly_blocking(&o) {
        Err(e) => e.to_string(),
        Ok(f) => panic!("uav_1 flown by uav_2's daemon: {:?}", f.report),
    };
    assert!(
        e.contains("no autopilot heard"),
        "no vehicle_status under uav_2: no vehicle found: {e}"
    );
}
