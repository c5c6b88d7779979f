//! Field offsets and sizes against the tables of docs/px4_xrce.md §5
//! (computed from PX4's .msg files by an independent script), and every
//! sample through encode and decode.

use super::*;

fn at_u64(b: &[u8], k: usize) -> u64 {
    u64::from_le_bytes(b[k..k + 8].try_into().unwrap())
}
fn at_f32(b: &[u8], k: usize) -> f32 {
    f32::from_le_bytes(b[k..k + 4].try_into().unwrap())
}
fn at_u32(b: &[u8], k: usize) -> u32 {
    u32::from_le_bytes(b[k..k + 4].try_into().unwrap())
}
fn at_u16(b: &[u8], k: usize) -> u16 {
    u16::from_le_bytes(b[k..k + 2].try_into().unwrap())
}

#[test]
fn vehicle_odometry_fields_sit_where_px4_puts_them() {
    let o = VehicleOdometry {
        timestamp: 11,
        timestamp_sample: 12,
        pose_frame: FRAME_NED,
        position: [1.0, 2.0, 3.0],
        q: [0.5, -0.5, 0.5, -0.5],
        velocity_frame: VELOCITY_FRAME_BODY_FRD,
        velocity: [4.0, 5.0, 6.0],
        angular_velocity: [7.0, 8.0, 9.0],
        position_variance: [0.1; 3],
        orientation_variance: [0.2; 3],
        velocity_variance: [0.3, 0.3, 0.25],
        reset_counter: 7,
        quality: -1,
    };
    let mut b = Vec::new();
    o.encode(&mut b);
    assert_eq!(b.len(), VehicleOdometry::SIZE);
    assert_eq!((at_u64(&b, 0), at_u64(&b, 8), b[16]), (11, 12, FRAME_NED));
    assert_eq!(at_f32(&b, 20), 1.0);
    assert_eq!(at_f32(&b, 32), 0.5);
    assert_eq!(b[48], VELOCITY_FRAME_BODY_FRD);
    assert_eq!(at_f32(&b, 52), 4.0);
    assert_eq!(at_f32(&b, 64), 7.0);
    assert_eq!(at_f32(&b, 76), 0.1);
    assert_eq!(at_f32(&b, 88), 0.2);
    assert_eq!(at_f32(&b, 108), 0.25);
    assert_eq!((b[112], b[113]), (7, 0xFF));
    assert_eq!(VehicleOdometry::decode(&b).unwrap(), o);
    assert!(VehicleOdometry::decode(&b[..113]).is_err());
}

#[test]
fn vehicle_status_has_one_prefix_and_a_size_per_version() {
    let s = VehicleStatus {
        timestamp: 1,
        armed_time: 2,
        takeoff_time: 3,
        arming_state: ARMING_STATE_ARMED,
        latest_arming_reason: 4,
        latest_disarming_reason: 5,
        nav_state_timestamp: 6,
        nav_state_user_intention: NAVIGATION_STATE_OFFBOARD,
        nav_state: NAVIGATION_STATE_OFFBOARD,
    };
    for v in Px4Version::ALL {
        let mut b = Vec::new();
        s.encode(v.vehicle_status_size, &mut b);
        assert_eq!(b.len(), v.vehicle_status_size, "{}", v.name);
        assert_eq!((b[24], at_u64(&b, 32), b[40], b[41]), (2, 6, 14, 14));
        let back = VehicleStatus::decode(&b).unwrap();
        assert_eq!(back, s);
        assert!(back.flies_offboard());
    }
    let hold = VehicleStatus {
        nav_state: NAVIGATION_STATE_AUTO_LOITER,
        ..s
    };
    assert!(!hold.flies_offboard());
    let disarmed = VehicleStatus {
        arming_state: 1,
        ..s
    };
    assert!(!disarmed.flies_offboard());
}

#[test]
fn commands_acks_offboard_mode_and_motors_match_px4s_layouts() {
    let c = VehicleCommand {
        param1: 1.0,
        param2: 6.0,
        param3: 0.0,
        param5: 2.5,
        command: VEHICLE_CMD_DO_SET_MODE,
        target_system: 1,
        target_component: 1,
        source_system: 1,
        source_component: 191,
        confirmation: 0,
        from_external: true,
        ..VehicleCommand::default()
    };
    let mut b = Vec::new();
    c.encode(&mut b);
    assert_eq!(b.len(), VehicleCommand::SIZE);
    assert_eq!((at_f32(&b, 8), at_f32(&b, 12)), (1.0, 6.0));
    assert_eq!(f64::from_le_bytes(b[24..32].try_into().unwrap()), 2.5);
    assert_eq!(at_u32(&b, 44), 176);
    assert_eq!((b[48], b[49], b[50]), (1, 1, 1));
    assert_eq!((at_u16(&b, 52), b[54], b[55]), (191, 0, 1));
    assert_eq!(VehicleCommand::decode(&b).unwrap(), c);

    let a = VehicleCommandAck {
        timestamp: 9,
        command: VEHICLE_CMD_COMPONENT_ARM_DISARM,
        result: 2,
        result_param1: 3,
        result_param2: -4,
        target_system: 1,
        target_component: 191,
        from_external: true,
    };
    let mut b = Vec::new();
    a.encode(&mut b);
    assert_eq!(b.len(), VehicleCommandAck::SIZE);
    assert_eq!((at_u32(&b, 8), b[12], b[13]), (400, 2, 3));
    assert_eq!(i32::from_le_bytes(b[16..20].try_into().unwrap()), -4);
    assert_eq!((b[20], at_u16(&b, 22), b[24]), (1, 191, 1));
    assert_eq!(VehicleCommandAck::decode(&b).unwrap(), a);
    assert_eq!(a.result_name(), "MAV_RESULT_DENIED");

    let m = OffboardControlMode::direct_actuator();
    let mut b = Vec::new();
    m.encode(&mut b);
    assert_eq!(b, [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1]);
    assert_eq!(OffboardControlMode::decode(&b).unwrap(), m);

    let mut control = [f32::NAN; ACTUATOR_MOTORS_CONTROLS];
    control[..4].copy_from_slice(&[0.1, 0.2, 0.3, 0.4]);
    let am = ActuatorMotors {
        timestamp: 0,
        timestamp_sample: 5,
        reversible_flags: 0,
        control,
    };
    let mut b = Vec::new();
    am.encode(&mut b);
    assert_eq!(b.len(), ActuatorMotors::SIZE);
    assert_eq!((at_u64(&b, 8), at_u16(&b, 16)), (5, 0));
    assert_eq!(at_f32(&b, 20), 0.1);
    assert!(at_f32(&b, 64).is_nan());
    let back = ActuatorMotors::decode(&b).unwrap();
    assert_eq!(back.control[..4], control[..4]);
    assert!(back.control[4..].iter().all(|c| c.is_nan()));
}

#[test]
fn topic_names_follow_each_version_and_read_back() {
    assert_eq!(
        Px4Topic::VehicleStatus.name(&PX4_V1_15, None),
        "rt/fmu/out/vehicle_status"
    );
    assert_eq!(
        Px4Topic::VehicleStatus.name(&PX4_V1_16, None),
        "rt/fmu/out/vehicle_status_v1"
    );
    assert_eq!(
        Px4Topic::VehicleCommandAck.name(&PX4_MAIN_2026_03, None),
        "rt/fmu/out/vehicle_command_ack_v1"
    );
    // From px4_msgs v1.17.0 and release/1.18 (docs/px4_xrce.md §9).
    let names = |v: &Px4Version| {
        (
            Px4Topic::VehicleStatus.name(v, None),
            Px4Topic::VehicleCommandAck.name(v, None),
            v.vehicle_status_size,
        )
    };
    assert_eq!(
        names(&PX4_V1_17),
        (
            "rt/fmu/out/vehicle_status_v1".into(),
            "rt/fmu/out/vehicle_command_ack".into(),
            80
        )
    );
    assert_eq!(
        names(&PX4_V1_18),
        (
            "rt/fmu/out/vehicle_status_v4".into(),
            "rt/fmu/out/vehicle_command_ack_v1".into(),
            83
        )
    );
    assert_eq!(Px4Version::parse("1.18"), Ok(PX4_V1_18));
    assert!(
        Px4Version::parse("1.14")
            .unwrap_err()
            .contains("1.15, 1.16")
    );
    assert_eq!(
        Px4Topic::ActuatorMotors.name(&PX4_V1_16, Some("px4_1")),
        "rt/px4_1/fmu/in/actuator_motors"
    );
    assert_eq!(
        Px4Topic::VehicleOdometry.type_name(),
        "px4_msgs::msg::dds_::VehicleOdometry_"
    );
    for v in Px4Version::ALL {
        for ns in [None, Some("uav_3")] {
            for t in Px4Topic::ALL {
                assert_eq!(Px4Topic::from_name(&t.name(&v, ns)), Some(t));
            }
        }
    }
    for other in [
        "rt/fmu/out/vehicle_attitude",
        "rt/fmu/in/vehicle_odometry",
        "fmu/out/vehicle_odometry",
        "rt/fmu/out/vehicle_status_vx",
    ] {
        assert_eq!(Px4Topic::from_name(other), None, "{other}");
    }
}

#[test]
fn a_topic_name_gives_its_namespace_and_bad_namespaces_are_named() {
    let v = PX4_V1_16;
    for ns in [None, Some("uav_3"), Some("fleet/px4_2")] {
        for t in Px4Topic::ALL {
            assert_eq!(Px4Topic::parse(&t.name(&v, ns)), Some((t, ns)));
        }
    }
    assert_eq!(super::check_namespace("uav_1"), Ok(()));
    assert_eq!(super::check_namespace("fleet/px4_2"), Ok(()));
    for bad in [
        "",
        "/uav",
        "uav/",
        "a//b",
        "1uav",
        "uav-1",
        "uav 1",
        &"a".repeat(65),
    ] {
        assert!(super::check_namespace(bad).is_err(), "{bad:?}");
    }
}

#[test]
fn px4s_creates_carry_its_endpoint_blobs() {
    use crate::xrce::{Representation, kind};
    let participant = crate::xrce::ObjectId([0x00, 0x11]);
    let mut n = 9u16;
    let mut req = |o| {
        n += 1;
        crate::xrce::BaseObjectRequest {
            request_id: n.to_be_bytes(),
            object_id: o,
        }
    };
    let w = Px4Topic::VehicleOdometry.creates(0x012, participant, &PX4_V1_16, None, &mut req);
    assert_eq!(w[0].request.object_id.kind(), kind::TOPIC);
    assert_eq!(w[1].request.object_id.kind(), kind::PUBLISHER);
    assert_eq!(w[2].parent, Some(w[1].request.object_id));
    // docs/xrce_wire.md §6.4: PX4's DataWriter and DataReader blobs.
    assert_eq!(
        w[2].representation,
        Representation::Binary(vec![0x01, 0x22, 1, 0, 0x0A, 0, 0, 0, 0, 0, 0])
    );
    let r = Px4Topic::ActuatorMotors.creates(0x818, participant, &PX4_V1_16, None, &mut req);
    assert_eq!(r[1].request.object_id.kind(), kind::SUBSCRIBER);
    assert_eq!(
        r[2].representation,
        Representation::Binary(vec![0x81, 0x82, 1, 0, 0x02, 0, 1, 0, 2, 0, 0, 0, 0, 0, 0])
    );
    let Representation::Binary(topic) = &r[0].representation else {
        panic!()
    };
    let mut rd = crate::xrce::CdrReader::new(topic, Endian::Little);
    assert_eq!(rd.string().unwrap(), "rt/fmu/in/actuator_motors");
    assert!(!rd.bool().unwrap() && rd.bool().unwrap());
    assert_eq!(rd.string().unwrap(), "px4_msgs::msg::dds_::ActuatorMotors_");
}
