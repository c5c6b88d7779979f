//! The px4_msgs samples the daemon exchanges with PX4 over XRCE, in PX4's
//! own serialization: fields in `.msg` order, each aligned to its size
//! from the sample's first byte, little-endian, fixed arrays without a
//! length, no encapsulation header, no trailing padding. Layouts and sizes
//! per PX4 version: `docs/px4_xrce.md` §5 (from PX4's `msg/*.msg` at
//! v1.14.0, v1.15.0, v1.16.0 and main, and px4_msgs).
//!
//! Only PX4 ≥ 1.15 bridges `actuator_motors`, `vehicle_command_ack` and
//! `offboard_control_mode.direct_actuator`, so the layouts here are those
//! of v1.15 and later.

use super::cdr::{CdrError, CdrReader, CdrWriter, Endian};
use super::message::{BaseObjectRequest, Create, FLAG_REPLACE, ObjectId, Representation, kind};

/// `vehicle_status.nav_state` in offboard.
pub const NAVIGATION_STATE_OFFBOARD: u8 = 14;
/// `vehicle_status.nav_state` in hold (AUTO.LOITER).
pub const NAVIGATION_STATE_AUTO_LOITER: u8 = 4;
/// `vehicle_status.arming_state` armed.
pub const ARMING_STATE_ARMED: u8 = 2;
/// `vehicle_command.command`: arm or disarm (param1 1 / 0).
pub const VEHICLE_CMD_COMPONENT_ARM_DISARM: u32 = 400;
/// `vehicle_command.command`: set mode (param1 1 = custom, param2 main,
/// param3 sub mode).
pub const VEHICLE_CMD_DO_SET_MODE: u32 = 176;
/// `vehicle_command_ack.result` accepted.
pub const VEHICLE_CMD_RESULT_ACCEPTED: u8 = 0;
/// `vehicle_odometry` frames: NED.
pub const FRAME_NED: u8 = 1;
/// `vehicle_odometry.velocity_frame`: body FRD.
pub const VELOCITY_FRAME_BODY_FRD: u8 = 3;
/// `actuator_motors.control` channels.
pub const ACTUATOR_MOTORS_CONTROLS: usize = 12;

fn writer(out: &mut Vec<u8>) -> CdrWriter<'_> {
    CdrWriter::new(out, Endian::Little)
}

fn reader<'a>(
    sample: &'a [u8],
    size: usize,
    what: &'static str,
) -> Result<CdrReader<'a>, CdrError> {
    if sample.len() < size {
        return Err(CdrError::Short {
            what,
            need: size,
            at: 0,
            have: sample.len(),
        });
    }
    Ok(CdrReader::new(sample, Endian::Little))
}

fn f32s<const N: usize>(r: &mut CdrReader<'_>) -> Result<[f32; N], CdrError> {
    let mut v = [0.0; N];
    for x in &mut v {
        *x = r.f32()?;
    }
    Ok(v)
}

fn put_f32s(w: &mut CdrWriter<'_>, v: &[f32]) {
    for &x in v {
        w.f32(x);
    }
}

/// `vehicle_odometry` (114 bytes, unchanged from v1.14 to main): NED/FRD,
/// as PX4 publishes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleOdometry {
    /// µs (the agent's clock after PX4's time offset).
    pub timestamp: u64,
    /// µs.
    pub timestamp_sample: u64,
    /// [`FRAME_NED`] (or FRD 2, unknown 0).
    pub pose_frame: u8,
    /// m.
    pub position: [f32; 3],
    /// (w, x, y, z), FRD body to the pose frame.
    pub q: [f32; 4],
    /// [`FRAME_NED`], FRD 2 or [`VELOCITY_FRAME_BODY_FRD`].
    pub velocity_frame: u8,
    /// m/s.
    pub velocity: [f32; 3],
    /// rad/s, body FRD.
    pub angular_velocity: [f32; 3],
    /// m².
    pub position_variance: [f32; 3],
    /// rad².
    pub orientation_variance: [f32; 3],
    /// m²/s².
    pub velocity_variance: [f32; 3],
    /// Estimator resets.
    pub reset_counter: u8,
    /// Quality, 0–100 (−1 unknown).
    pub quality: i8,
}

impl Default for VehicleOdometry {
    /// At the origin, level, facing north, at rest, NED frames.
    fn default() -> Self {
        VehicleOdometry {
            timestamp: 0,
            timestamp_sample: 0,
            pose_frame: FRAME_NED,
            position: [0.0; 3],
            q: [1.0, 0.0, 0.0, 0.0],
            velocity_frame: FRAME_NED,
            velocity: [0.0; 3],
            angular_velocity: [0.0; 3],
            position_variance: [0.0; 3],
            orientation_variance: [0.0; 3],
            velocity_variance: [0.0; 3],
            reset_counter: 0,
            quality: 0,
        }
    }
}

impl VehicleOdometry {
    /// Serialized size, bytes.
    pub const SIZE: usize = 114;

    /// Appends the sample.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = writer(out);
        w.u64(self.timestamp)
            .u64(self.timestamp_sample)
            .u8(self.pose_frame);
        put_f32s(&mut w, &self.position);
        put_f32s(&mut w, &self.q);
        w.u8(self.velocity_frame);
        for v in [
            &self.velocity,
            &self.angular_velocity,
            &self.position_variance,
            &self.orientation_variance,
            &self.velocity_variance,
        ] {
            put_f32s(&mut w, v);
        }
        w.u8(self.reset_counter).u8(self.quality as u8);
    }

    /// Reads a sample.
    pub fn decode(sample: &[u8]) -> Result<Self, CdrError> {
        let mut r = reader(sample, Self::SIZE, "vehicle_odometry")?;
        Ok(VehicleOdometry {
            timestamp: r.u64()?,
            timestamp_sample: r.u64()?,
            pose_frame: r.u8()?,
            position: f32s(&mut r)?,
            q: f32s(&mut r)?,
            velocity_frame: r.u8()?,
            velocity: f32s(&mut r)?,
            angular_velocity: f32s(&mut r)?,
            position_variance: f32s(&mut r)?,
            orientation_variance: f32s(&mut r)?,
            velocity_variance: f32s(&mut r)?,
            reset_counter: r.u8()?,
            quality: r.u8()? as i8,
        })
    }
}

/// What the daemon reads of `vehicle_status`: the prefix up to
/// `nav_state`, the same in every PX4 version (the rest changes from
/// version to version; a full-size sample is written zero-filled).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VehicleStatus {
    /// µs.
    pub timestamp: u64,
    /// µs (PX4's boot clock).
    pub armed_time: u64,
    /// µs (PX4's boot clock).
    pub takeoff_time: u64,
    /// [`ARMING_STATE_ARMED`], or 1 disarmed.
    pub arming_state: u8,
    /// Why it last armed.
    pub latest_arming_reason: u8,
    /// Why it last disarmed.
    pub latest_disarming_reason: u8,
    /// µs (PX4's boot clock).
    pub nav_state_timestamp: u64,
    /// The mode the user asked for.
    pub nav_state_user_intention: u8,
    /// The mode flown ([`NAVIGATION_STATE_OFFBOARD`], …).
    pub nav_state: u8,
}

impl VehicleStatus {
    /// Bytes of the common prefix.
    pub const PREFIX: usize = 42;

    /// Appends a sample of `size` bytes (the version's: see
    /// [`Px4Version::vehicle_status_size`]), the fields past the prefix
    /// zero.
    pub fn encode(&self, size: usize, out: &mut Vec<u8>) {
        let start = out.len();
        writer(out)
            .u64(self.timestamp)
            .u64(self.armed_time)
            .u64(self.takeoff_time)
            .u8(self.arming_state)
            .u8(self.latest_arming_reason)
            .u8(self.latest_disarming_reason)
            .u64(self.nav_state_timestamp)
            .u8(self.nav_state_user_intention)
            .u8(self.nav_state);
        out.resize(start + size.max(Self::PREFIX), 0);
    }

    /// Reads the prefix of a sample of any version.
    pub fn decode(sample: &[u8]) -> Result<Self, CdrError> {
        let mut r = reader(sample, Self::PREFIX, "vehicle_status")?;
        Ok(VehicleStatus {
            timestamp: r.u64()?,
            armed_time: r.u64()?,
            takeoff_time: r.u64()?,
            arming_state: r.u8()?,
            latest_arming_reason: r.u8()?,
            latest_disarming_reason: r.u8()?,
            nav_state_timestamp: r.u64()?,
            nav_state_user_intention: r.u8()?,
            nav_state: r.u8()?,
        })
    }

    /// Armed and in offboard: the only state in which the daemon commands
    /// motors (PX4 applies `actuator_motors` in any mode: PX4 issue 25572).
    pub fn flies_offboard(&self) -> bool {
        self.arming_state == ARMING_STATE_ARMED && self.nav_state == NAVIGATION_STATE_OFFBOARD
    }
}

/// `vehicle_command` (56 bytes from v1.15).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct VehicleCommand {
    /// µs (0: PX4 stamps it on arrival).
    pub timestamp: u64,
    /// Parameters 1–4.
    pub param1: f32,
    /// Parameter 2.
    pub param2: f32,
    /// Parameter 3.
    pub param3: f32,
    /// Parameter 4.
    pub param4: f32,
    /// Parameter 5.
    pub param5: f64,
    /// Parameter 6.
    pub param6: f64,
    /// Parameter 7.
    pub param7: f32,
    /// The command ([`VEHICLE_CMD_DO_SET_MODE`], …).
    pub command: u32,
    /// Target system (PX4's MAV_SYS_ID, or 0).
    pub target_system: u8,
    /// Target component (or 0).
    pub target_component: u8,
    /// Our system id.
    pub source_system: u8,
    /// Our component id.
    pub source_component: u16,
    /// Confirmation counter.
    pub confirmation: u8,
    /// From outside PX4 (arming then runs the pre-flight checks).
    pub from_external: bool,
}

impl VehicleCommand {
    /// Serialized size, bytes.
    pub const SIZE: usize = 56;

    /// Appends the sample.
    pub fn encode(&self, out: &mut Vec<u8>) {
        writer(out)
            .u64(self.timestamp)
            .f32(self.param1)
            .f32(self.param2)
            .f32(self.param3)
            .f32(self.param4)
            .f64(self.param5)
            .f64(self.param6)
            .f32(self.param7)
            .u32(self.command)
            .u8(self.target_system)
            .u8(self.target_component)
            .u8(self.source_system)
            .u16(self.source_component)
            .u8(self.confirmation)
            .bool(self.from_external);
    }

    /// Reads a sample.
    pub fn decode(sample: &[u8]) -> Result<Self, CdrError> {
        let mut r = reader(sample, Self::SIZE, "vehicle_command")?;
        Ok(VehicleCommand {
            timestamp: r.u64()?,
            param1: r.f32()?,
            param2: r.f32()?,
            param3: r.f32()?,
            param4: r.f32()?,
            param5: r.f64()?,
            param6: r.f64()?,
            param7: r.f32()?,
            command: r.u32()?,
            target_system: r.u8()?,
            target_component: r.u8()?,
            source_system: r.u8()?,
            source_component: r.u16()?,
            confirmation: r.u8()?,
            from_external: r.u8()? != 0,
        })
    }
}

/// `vehicle_command_ack` (25 bytes from v1.15).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VehicleCommandAck {
    /// µs.
    pub timestamp: u64,
    /// The command answered.
    pub command: u32,
    /// [`VEHICLE_CMD_RESULT_ACCEPTED`], 1 temporarily rejected, 2 denied,
    /// 3 unsupported, 4 failed, 5 in progress, 6 cancelled.
    pub result: u8,
    /// Progress (in progress).
    pub result_param1: u8,
    /// More.
    pub result_param2: i32,
    /// Who asked.
    pub target_system: u8,
    /// Who asked.
    pub target_component: u16,
    /// Answering an external command.
    pub from_external: bool,
}

impl VehicleCommandAck {
    /// Serialized size, bytes.
    pub const SIZE: usize = 25;

    /// Appends the sample.
    pub fn encode(&self, out: &mut Vec<u8>) {
        writer(out)
            .u64(self.timestamp)
            .u32(self.command)
            .u8(self.result)
            .u8(self.result_param1)
            .i32(self.result_param2)
            .u8(self.target_system)
            .u16(self.target_component)
            .bool(self.from_external);
    }

    /// Reads a sample.
    pub fn decode(sample: &[u8]) -> Result<Self, CdrError> {
        let mut r = reader(sample, Self::SIZE, "vehicle_command_ack")?;
        Ok(VehicleCommandAck {
            timestamp: r.u64()?,
            command: r.u32()?,
            result: r.u8()?,
            result_param1: r.u8()?,
            result_param2: r.i32()?,
            target_system: r.u8()?,
            target_component: r.u16()?,
            from_external: r.u8()? != 0,
        })
    }

    /// The result's name, as MAVLink names the same codes.
    pub fn result_name(&self) -> String {
        match self.result {
            0 => "MAV_RESULT_ACCEPTED".into(),
            1 => "MAV_RESULT_TEMPORARILY_REJECTED".into(),
            2 => "MAV_RESULT_DENIED".into(),
            3 => "MAV_RESULT_UNSUPPORTED".into(),
            4 => "MAV_RESULT_FAILED".into(),
            5 => "MAV_RESULT_IN_PROGRESS".into(),
            6 => "MAV_RESULT_CANCELLED".into(),
            r => format!("result {r}"),
        }
    }
}

/// `offboard_control_mode` (15 bytes from v1.15; never versioned).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OffboardControlMode {
    /// µs (0: PX4 stamps it on arrival; PX4 holds offboard while these
    /// keep coming, `COM_OF_LOSS_T`).
    pub timestamp: u64,
    /// Position setpoints.
    pub position: bool,
    /// Velocity setpoints.
    pub velocity: bool,
    /// Acceleration setpoints.
    pub acceleration: bool,
    /// Attitude setpoints.
    pub attitude: bool,
    /// Body-rate setpoints.
    pub body_rate: bool,
    /// Thrust and torque setpoints.
    pub thrust_and_torque: bool,
    /// `actuator_motors` directly (control allocation off).
    pub direct_actuator: bool,
}

impl OffboardControlMode {
    /// Serialized size, bytes.
    pub const SIZE: usize = 15;

    /// Only `direct_actuator`: what the daemon streams.
    pub fn direct_actuator() -> Self {
        OffboardControlMode {
            direct_actuator: true,
            ..Self::default()
        }
    }

    /// Appends the sample.
    pub fn encode(&self, out: &mut Vec<u8>) {
        writer(out)
            .u64(self.timestamp)
            .bool(self.position)
            .bool(self.velocity)
            .bool(self.acceleration)
            .bool(self.attitude)
            .bool(self.body_rate)
            .bool(self.thrust_and_torque)
            .bool(self.direct_actuator);
    }

    /// Reads a sample.
    pub fn decode(sample: &[u8]) -> Result<Self, CdrError> {
        let mut r = reader(sample, Self::SIZE, "offboard_control_mode")?;
        Ok(OffboardControlMode {
            timestamp: r.u64()?,
            position: r.u8()? != 0,
            velocity: r.u8()? != 0,
            acceleration: r.u8()? != 0,
            attitude: r.u8()? != 0,
            body_rate: r.u8()? != 0,
            thrust_and_torque: r.u8()? != 0,
            direct_actuator: r.u8()? != 0,
        })
    }
}

/// `actuator_motors` (68 bytes, unchanged from v1.14 to main).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorMotors {
    /// µs (0: stamped on arrival).
    pub timestamp: u64,
    /// µs.
    pub timestamp_sample: u64,
    /// Bit i: motor i is reversible (0 for ours).
    pub reversible_flags: u16,
    /// Normalized thrust per motor in [0, 1] for non-reversible motors;
    /// NaN stops a motor (and marks the unused channels).
    pub control: [f32; ACTUATOR_MOTORS_CONTROLS],
}

impl ActuatorMotors {
    /// Serialized size, bytes.
    pub const SIZE: usize = 68;

    /// Appends the sample.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = writer(out);
        w.u64(self.timestamp)
            .u64(self.timestamp_sample)
            .u16(self.reversible_flags);
        put_f32s(&mut w, &self.control);
    }

    /// Reads a sample.
    pub fn decode(sample: &[u8]) -> Result<Self, CdrError> {
        let mut r = reader(sample, Self::SIZE, "actuator_motors")?;
        Ok(ActuatorMotors {
            timestamp: r.u64()?,
            timestamp_sample: r.u64()?,
            reversible_flags: r.u16()?,
            control: f32s(&mut r)?,
        })
    }
}

/// What changes between the PX4 versions the daemon speaks to: topic
/// names (versioned from v1.16) and the size of `vehicle_status`. The
/// table, from px4_msgs at each release (`docs/px4_xrce.md` §3, §5, §9):
///
/// | PX4 | `vehicle_status` | bytes | `vehicle_command_ack` |
/// |---|---|---|---|
/// | 1.15 | no suffix | 82 | no suffix |
/// | 1.16 | `_v1` | 80 | no suffix |
/// | 1.17 | `_v1` | 80 | no suffix |
/// | main 2026-03 | `_v2` | 81 | `_v1` |
/// | 1.18 (branch) | `_v4` | 83 | `_v1` |
///
/// The other four topics keep their names and layouts from 1.15 on
/// (odometry 114 B, command 56, offboard_control_mode 15, motors 68);
/// 1.14's bridge has neither `actuator_motors` nor the ack. The daemon
/// reads only the 42-byte prefix of `vehicle_status`, common to all, and
/// maps topics by the names PX4 creates, so it needs no version setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Px4Version {
    /// A name for logs and flags.
    pub name: &'static str,
    /// `vehicle_status` message version (0: no suffix on its topic).
    pub vehicle_status_version: u8,
    /// `vehicle_command_ack` message version.
    pub vehicle_command_ack_version: u8,
    /// Serialized `vehicle_status`, bytes.
    pub vehicle_status_size: usize,
}

/// PX4 v1.15 (`docs/px4_xrce.md` §3, §5).
pub const PX4_V1_15: Px4Version = Px4Version {
    name: "1.15",
    vehicle_status_version: 0,
    vehicle_command_ack_version: 0,
    vehicle_status_size: 82,
};
/// PX4 v1.16.
pub const PX4_V1_16: Px4Version = Px4Version {
    name: "1.16",
    vehicle_status_version: 1,
    vehicle_command_ack_version: 0,
    vehicle_status_size: 80,
};
/// PX4 v1.17.0 (px4_msgs tag `v1.17.0`: `docs/px4_xrce.md` §9).
pub const PX4_V1_17: Px4Version = Px4Version {
    name: "1.17",
    vehicle_status_version: 1,
    vehicle_command_ack_version: 0,
    vehicle_status_size: 80,
};
/// PX4 v1.18 as on its release branch (px4_msgs `release/1.18` of
/// 2026-07-20; no final tag seen: `docs/px4_xrce.md` §9).
pub const PX4_V1_18: Px4Version = Px4Version {
    name: "1.18",
    vehicle_status_version: 4,
    vehicle_command_ack_version: 1,
    vehicle_status_size: 83,
};
/// PX4 main of 2026-03 (commit e7200d5).
pub const PX4_MAIN_2026_03: Px4Version = Px4Version {
    name: "main-2026-03",
    vehicle_status_version: 2,
    vehicle_command_ack_version: 1,
    vehicle_status_size: 81,
};

/// Longest namespace taken, bytes (PX4 caps a topic name at 128).
pub const MAX_NAMESPACE: usize = 64;

/// Whether `ns` can be a PX4 namespace (`uxrce_dds_client -n`): ROS 2 name
/// tokens (letters, digits, `_`, a token not starting with a digit)
/// joined by `/`, at most [`MAX_NAMESPACE`] bytes.
pub fn check_namespace(ns: &str) -> Result<(), &'static str> {
    if ns.is_empty() || ns.len() > MAX_NAMESPACE {
        return Err("must be 1 to 64 bytes");
    }
    for token in ns.split('/') {
        let mut chars = token.chars();
        match chars.next() {
            None => return Err("must not start or end with '/' nor hold '//'"),
            Some(c) if c.is_ascii_digit() => {
                return Err("a token (between '/') must not start with a digit");
            }
            _ => {}
        }
        if !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err("must hold only letters, digits, '_' and '/'");
        }
    }
    Ok(())
}

impl Px4Version {
    /// Every version the daemon knows, oldest first.
    pub const ALL: [Px4Version; 5] = [PX4_V1_15, PX4_V1_16, PX4_V1_17, PX4_MAIN_2026_03, PX4_V1_18];

    /// The version of that [`Px4Version::name`].
    pub fn parse(name: &str) -> Result<Px4Version, String> {
        Px4Version::ALL
            .into_iter()
            .find(|v| v.name == name)
            .ok_or_else(|| {
                let names: Vec<_> = Px4Version::ALL.iter().map(|v| v.name).collect();
                format!("unknown PX4 version {name:?}: one of {}", names.join(", "))
            })
    }
}

/// The topics the daemon uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Px4Topic {
    /// `fmu/out/vehicle_odometry`.
    VehicleOdometry,
    /// `fmu/out/vehicle_status`.
    VehicleStatus,
    /// `fmu/out/vehicle_command_ack`.
    VehicleCommandAck,
    /// `fmu/in/offboard_control_mode`.
    OffboardControlMode,
    /// `fmu/in/actuator_motors`.
    ActuatorMotors,
    /// `fmu/in/vehicle_command`.
    VehicleCommand,
}

impl Px4Topic {
    /// Every topic.
    pub const ALL: [Px4Topic; 6] = [
        Px4Topic::VehicleOdometry,
        Px4Topic::VehicleStatus,
        Px4Topic::VehicleCommandAck,
        Px4Topic::OffboardControlMode,
        Px4Topic::ActuatorMotors,
        Px4Topic::VehicleCommand,
    ];

    fn parts(self) -> (&'static str, &'static str, &'static str) {
        match self {
            Px4Topic::VehicleOdometry => ("out", "vehicle_odometry", "VehicleOdometry"),
            Px4Topic::VehicleStatus => ("out", "vehicle_status", "VehicleStatus"),
            Px4Topic::VehicleCommandAck => ("out", "vehicle_command_ack", "VehicleCommandAck"),
            Px4Topic::OffboardControlMode => ("in", "offboard_control_mode", "OffboardControlMode"),
            Px4Topic::ActuatorMotors => ("in", "actuator_motors", "ActuatorMotors"),
            Px4Topic::VehicleCommand => ("in", "vehicle_command", "VehicleCommand"),
        }
    }

    /// Whether PX4 publishes it (else it subscribes to it).
    pub fn from_px4(self) -> bool {
        self.parts().0 == "out"
    }

    /// The DDS topic name in `version`, under an optional namespace:
    /// `rt/[<ns>/]fmu/<out|in>/<name>[_v<N>]`.
    pub fn name(self, version: &Px4Version, namespace: Option<&str>) -> String {
        let (dir, name, _) = self.parts();
        let v = match self {
            Px4Topic::VehicleStatus => version.vehicle_status_version,
            Px4Topic::VehicleCommandAck => version.vehicle_command_ack_version,
            _ => 0,
        };
        let ns = namespace.map_or(String::new(), |n| format!("{n}/"));
        let suffix = if v == 0 {
            String::new()
        } else {
            format!("_v{v}")
        };
        format!("rt/{ns}fmu/{dir}/{name}{suffix}")
    }

    /// The DDS type name (`px4_msgs::msg::dds_::<Type>_`).
    pub fn type_name(self) -> String {
        format!("px4_msgs::msg::dds_::{}_", self.parts().2)
    }

    /// The three CREATEs PX4 sends for this topic (binary, replace mode):
    /// the topic, its publisher (a topic PX4 writes) or subscriber, and
    /// its datawriter or datareader, all with numeric id `n` under
    /// `participant`, PX4's QoS (best effort, KEEP_LAST; writers
    /// TRANSIENT_LOCAL without a depth, readers VOLATILE with depth 2:
    /// `docs/xrce_wire.md` §6.4). `request` numbers each request.
    pub fn creates(
        self,
        n: u16,
        participant: ObjectId,
        version: &Px4Version,
        namespace: Option<&str>,
        mut request: impl FnMut(ObjectId) -> BaseObjectRequest,
    ) -> [Create; 3] {
        let (group, endpoint) = if self.from_px4() {
            (kind::PUBLISHER, kind::DATAWRITER)
        } else {
            (kind::SUBSCRIBER, kind::DATAREADER)
        };
        let (t, g, e) = (
            ObjectId::new(n, kind::TOPIC),
            ObjectId::new(n, group),
            ObjectId::new(n, endpoint),
        );
        let mut topic_blob = Vec::new();
        CdrWriter::new(&mut topic_blob, Endian::Little)
            .string(&self.name(version, namespace))
            .bool(false)
            .bool(true)
            .string(&self.type_name());
        let mut endpoint_blob = Vec::new();
        {
            let mut w = CdrWriter::new(&mut endpoint_blob, Endian::Little);
            w.bytes(&t.0).bool(true);
            if self.from_px4() {
                w.u16(0x000A).bool(false);
            } else {
                w.u16(0x0002).bool(true).u16(2);
            }
            for _ in 0..4 {
                w.bool(false);
            }
            if !self.from_px4() {
                w.bool(false);
            }
        }
        [
            (t, topic_blob, participant),
            (g, vec![0, 0], participant),
            (e, endpoint_blob, g),
        ]
        .map(|(o, blob, parent)| Create {
            request: request(o),
            flags: FLAG_REPLACE,
            representation: Representation::Binary(blob),
            parent: Some(parent),
            domain_id: None,
        })
    }

    /// The topic a DDS name is, in any version and namespace.
    pub fn from_name(name: &str) -> Option<Px4Topic> {
        Px4Topic::parse(name).map(|(t, _)| t)
    }

    /// The topic a DDS name is and the namespace it is under (`None`:
    /// `rt/fmu/…`, PX4's default; `Some("uav_1")`: `rt/uav_1/fmu/…`).
    pub fn parse(name: &str) -> Option<(Px4Topic, Option<&str>)> {
        let rest = name.strip_prefix("rt/")?;
        let (ns, tail) = if let Some(tail) = rest.strip_prefix("fmu/") {
            (None, tail)
        } else {
            let at = rest.find("/fmu/")?;
            (Some(&rest[..at]), &rest[at + 5..])
        };
        let (dir, base) = tail.split_once('/')?;
        let base = match base.rsplit_once("_v") {
            Some((b, v)) if !v.is_empty() && v.bytes().all(|c| c.is_ascii_digit()) => b,
            _ => base,
        };
        Px4Topic::ALL
            .into_iter()
            .find(|t| t.parts().0 == dir && t.parts().1 == base)
            .map(|t| (t, ns))
    }
}

#[cfg(test)]
mod tests;
