//! DDS-XRCE as PX4's `uxrce_dds_client` speaks it (eProsima's Micro
//! XRCE-DDS, the middleware of PX4 ≥ 1.14), from the agent's side: the
//! serial framing, CDR, and the messages. The byte-level contract, with
//! its sources, is `docs/xrce_wire.md`; what PX4 does with it (topics,
//! types, versions, time sync) is `docs/px4_xrce.md`.

mod agent;
mod cdr;
mod estimate;
mod framing;
mod message;
mod port;
mod px4_msgs;
mod streams;

pub use agent::{Agent, AgentCounters, AgentEvent, Received};
pub use cdr::{CdrError, CdrReader, CdrWriter, Endian};
pub use estimate::{OdometryRefusal, estimate_of, mode_of, status_of};
pub use framing::{
    AGENT_ADDRESS, ESCAPE, ESCAPE_XOR, FLAG, Frame, FrameDecoder, FramingDrops, PX4_ADDRESS,
    PX4_MAX_PAYLOAD, crc16, encode_frame,
};
pub use message::{
    BaseObjectRequest, COOKIE, Create, CreateClient, FLAG_LAST_FRAGMENT, FLAG_LITTLE_ENDIAN,
    FLAG_REPLACE, FLAG_REUSE, MessageError, MessageHeader, ObjectId, PX4_SESSION_ID, ReadData,
    Reliability, Representation, SESSION_NONE_WITH_KEY, SESSION_NONE_WITHOUT_KEY,
    STREAM_BEST_EFFORT, STREAM_NONE, STREAM_RELIABLE, Sample, Status, Submessage, SubmessageIter,
    TimestampReply, VENDOR_EPROSIMA, VERSION, XrceTime, decode_info, decode_request,
    decode_status_agent, decode_timestamp, id, is_reliable, kind, push_get_info, push_info,
    push_status_agent, push_submessage, push_timestamp, status, submessage_iter, submessages,
};
pub use port::{XrcePort, XrceSender};
pub use px4_msgs::{
    ACTUATOR_MOTORS_CONTROLS, ARMING_STATE_ARMED, ActuatorMotors, FRAME_NED, MAX_NAMESPACE,
    NAVIGATION_STATE_AUTO_LOITER, NAVIGATION_STATE_OFFBOARD, OffboardControlMode, PX4_MAIN_2026_03,
    PX4_V1_15, PX4_V1_16, PX4_V1_17, PX4_V1_18, Px4Topic, Px4Version,
    VEHICLE_CMD_COMPONENT_ARM_DISARM, VEHICLE_CMD_DO_SET_MODE, VEHICLE_CMD_RESULT_ACCEPTED,
    VELOCITY_FRAME_BODY_FRD, VehicleCommand, VehicleCommandAck, VehicleOdometry, VehicleStatus,
    check_namespace,
};
pub use streams::{
    BestEffortInput, INPUT_WINDOW, OUTPUT_WINDOW, ReliableInput, ReliableOutput, seq_before,
};
