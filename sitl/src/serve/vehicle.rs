//! The simulated vehicle behind the link: the plant with PX4's behaviour as
//! far as the daemon sees it. A plain synchronous state machine; the
//! server ([`super::server`]) only moves its messages and paces it.
//!
//! - Modes: hold (PX4's AUTO.LOITER, flown by the geometric controller
//!   through the pseudo-inverse allocation, PX4's own method), position
//!   (treated as hold), offboard (the received setpoints drive the motors).
//! - Commands: ARM/DISARM, DO_SET_MODE (offboard only when armed and a
//!   setpoint arrived in the last 0.5 s, as PX4 requires), and
//!   SET_MESSAGE_INTERVAL, each answered with COMMAND_ACK.
//! - SET_ACTUATOR_CONTROL_TARGET group 0: `controls[i] × thrust_max_i`,
//!   NaN = motor off (thrust_min).
//! - Offboard loss: no setpoint for `offboard_timeout_s` (wall clock) ⇒
//!   hold where it is.
//! - Starts disarmed, as PX4 boots (frozen until armed), and streams, as
//!   PX4 does on an onboard link without being asked, ODOMETRY (pose
//!   LOCAL_NED, velocity in the configured frame), ATTITUDE_QUATERNION,
//!   LOCAL_POSITION_NED and ESC_STATUS at PX4's default rates
//!   ([`PX4_ONBOARD_DEFAULT_HZ`]), each at the interval
//!   SET_MESSAGE_INTERVAL asks for instead once asked; HEARTBEAT at 1 Hz.

use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    ATTITUDE_QUATERNION_DATA, COMMAND_LONG_DATA, LOCAL_POSITION_NED_DATA, MavCmd, MavFrame,
    MavMessage, MavResult, MavType, ODOMETRY_DATA,
};
use nalgebra::{UnitQuaternion, Vector3};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::{AllocationProblem, Allocator, Flyability, PinvAllocator, WrenchBox};
use wrenchpilot::link::{
    ATTITUDE_QUATERNION_ID, LINK_HEARTBEAT_PERIOD, LOCAL_POSITION_NED_ID, ODOMETRY_ID, Px4Mode,
    attitude_enu_flu_to_ned_frd, autopilot_heartbeat, command_ack, enu_to_ned, flu_to_frd,
};

use crate::env::{GeometricController, GeometricGains};
use crate::plant::{
    CommandDelay, Fidelity, Gusts, Plant, PlantConfig, PlantError, SensorNoise, VehicleState, Wind,
};

/// How long a setpoint keeps offboard alive, and how recent one must be to
/// enter offboard, s (PX4's COM_OF_LOSS_T is 1 s by default; 0.5 s here).
pub const OFFBOARD_TIMEOUT_S: f64 = 0.5;

/// Faults the vehicle can inject into its own stream, each from a time
/// (vehicle clock, s since the first offboard tick) on, to exercise the
/// daemon's failsafes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaultPlan {
    /// Send bursts of garbage and corrupted frames from here on.
    pub garbage_from_s: Option<f64>,
    /// Report a NaN position from here on.
    pub nan_state_from_s: Option<f64>,
    /// Stop streaming state from here on (heartbeats continue).
    pub stop_state_from_s: Option<f64>,
    /// Stop sending heartbeats from here on (state continues).
    pub stop_heartbeat_from_s: Option<f64>,
    /// Report a position 10³⁰ m away from here on (finite, implausible).
    pub huge_state_from_s: Option<f64>,
    /// Stamp one state an hour ahead at this time (the rest stay right).
    pub stamp_jump_at_s: Option<f64>,
    /// Freeze the stamps of the state stream from here on.
    pub frozen_clock_from_s: Option<f64>,
    /// Motor (index from 0) stuck at zero thrust from this time on, s.
    pub motor_failure: Option<(usize, f64)>,
    /// uXRCE-DDS only: PX4's XRCE client starts its session over at this
    /// time (as after PX4 lost its agent), once.
    pub xrce_restart_at_s: Option<f64>,
    /// Wind on the vehicle (an external force), from the first step on.
    pub gusts: Option<Gusts>,
}

/// Settings of the simulated vehicle.
#[derive(Clone, Debug)]
pub struct VehicleConfig {
    /// Plant fidelity.
    pub fidelity: Fidelity,
    /// Physics rate, Hz (one step per setpoint in lockstep).
    pub rate_hz: f64,
    /// Plant noise seed.
    pub seed: u64,
    /// MAVLink system id.
    pub system_id: u8,
    /// Where the vehicle starts, hovering in hold, m ENU.
    pub start: Vector3<f64>,
    /// Its heading, held in hold, rad ENU (0 east; PX4's yaw 0, north, is
    /// π/2).
    pub start_yaw: f64,
    /// Starts armed (in the air, in hold) rather than disarmed and frozen
    /// (PX4's boot state, the default).
    pub start_armed: bool,
    /// Frame of ODOMETRY's velocity: LOCAL_NED or BODY_FRD (PX4 has used both).
    pub velocity_frame: MavFrame,
    /// Refuse ODOMETRY (the daemon must fall back to 31 + 32).
    pub no_odometry: bool,
    /// Injected faults.
    pub faults: FaultPlan,
    /// The simulated pilot.
    pub pilot: PilotPlan,
    /// Keep the truth log of every physics step (flights read it; a
    /// long-running `serve` does not, and keeps memory flat).
    pub keep_truth: bool,
    /// Start armed in offboard, as if a companion had just stopped
    /// streaming (a daemon restarted mid-flight): offboard holds for
    /// `offboard_timeout_s` without setpoints.
    pub start_offboard: bool,
    /// How long offboard survives without setpoints, and how recent one
    /// must be to enter it, s (PX4's COM_OF_LOSS_T; [`OFFBOARD_TIMEOUT_S`]).
    pub offboard_timeout_s: f64,
    /// Transport delay of offboard motor commands on their way to the
    /// motors (state age, link, autopilot, ESC), s; 0 by default. Applied
    /// per physics step ([`CommandDelay`]), so it adds to the link's own.
    pub command_delay_s: f64,
    /// Noise on the state the vehicle reports, at high fidelity (low
    /// fidelity reports the true state). [`SensorNoise::OFF`] shows what
    /// of a flight's error is deterministic.
    pub sensor_noise: SensorNoise,
}

/// What a simulated pilot does with the mode switch, each on the wall
/// clock (the daemon with `engage = "operator"` waits for it).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PilotPlan {
    /// Arm (if disarmed) and switch to offboard this long after setpoints
    /// start arriving, s (PX4 allows offboard only on a setpoint stream).
    pub offboard_after_s: Option<f64>,
    /// Switch back to hold this long after switching to offboard, s.
    pub hold_after_s: Option<f64>,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        VehicleConfig {
            fidelity: Fidelity::High,
            rate_hz: 250.0,
            seed: 1,
            system_id: 1,
            start: Vector3::zeros(),
            start_yaw: 0.0,
            start_armed: false,
            velocity_frame: MavFrame::MAV_FRAME_BODY_FRD,
            no_odometry: false,
            faults: FaultPlan::default(),
            pilot: PilotPlan::default(),
            keep_truth: true,
            start_offboard: false,
            offboard_timeout_s: OFFBOARD_TIMEOUT_S,
            command_delay_s: 0.0,
            sensor_noise: SensorNoise::default(),
        }
    }
}

/// Stream rates, Hz.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamRates {
    /// ODOMETRY.
    pub odometry: f64,
    /// ATTITUDE_QUATERNION.
    pub attitude_quaternion: f64,
    /// LOCAL_POSITION_NED.
    pub local_position_ned: f64,
    /// ESC_STATUS.
    pub esc_status: f64,
}

/// What PX4 streams on an onboard link (`MAV_<n>_MODE` onboard) before
/// anyone asks: PX4-Autopilot `src/modules/mavlink/mavlink_main.cpp`,
/// `Mavlink::configure_streams_to_default`, `MAVLINK_MODE_ONBOARD`.
pub const PX4_ONBOARD_DEFAULT_HZ: StreamRates = StreamRates {
    odometry: 30.0,
    attitude_quaternion: 50.0,
    local_position_ned: 30.0,
    esc_status: 10.0,
};

/// The normalized setpoints of hover thrust (what a companion that just
/// stopped last sent).
fn hover_controls(hover: &[f64], thrust_max: &[f64]) -> [f32; 8] {
    let mut c = [f32::NAN; 8];
    for (i, (h, m)) in hover.iter().zip(thrust_max).enumerate().take(8) {
        c[i] = (h / m) as f32;
    }
    c
}

/// One physics step of the truth, for flight reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthSample {
    /// Vehicle clock, µs (as in its messages).
    pub time_usec: u64,
    /// True state.
    pub state: VehicleState,
    /// Actual rotor thrusts, N (first 8 rotors).
    pub thrusts: [f64; 8],
    /// Mode at the step.
    pub offboard: bool,
}

/// The vehicle.
pub struct SimVehicle {
    config: VehicleConfig,
    plant: Plant,
    hold_ctrl: GeometricController,
    pinv: PinvAllocator,
    thrust_max: Vec<f64>,
    thrust_min: Vec<f64>,
    cmd: Vec<f64>,
    /// Offboard commands on their way to the motors.
    delay: CommandDelay,
    /// Whether the last physics step flew an offboard command.
    delayed_last_step: bool,
    mode: Px4Mode,
    armed: bool,
    hold_at: Vector3<f64>,
    setpoint: Option<[f32; 8]>,
    last_setpoint: Option<Instant>,
    first_setpoint: Option<Instant>,
    /// When the simulated pilot switched to offboard.
    pilot_offboard_at: Option<Instant>,
    pilot_done: bool,
    /// Stream intervals, µs (0 = off): PX4's defaults until asked.
    odometry_us: f64,
    attitude_us: f64,
    position_us: f64,
    esc_us: f64,
    next_esc: f64,
    /// ODOMETRY, ATTITUDE_QUATERNION, LOCAL_POSITION_NED asked for by
    /// SET_MESSAGE_INTERVAL (lockstep forces those after each step).
    requested: [bool; 3],
    /// Time spent disarmed, s: the vehicle clock runs on while the plant
    /// stands still.
    idle_s: f64,
    /// c_t per rotor, N/(rad/s)² (thrust → the rpm ESC_STATUS reports).
    thrust_coeff: Vec<f64>,
    next_odometry: f64,
    next_attitude: f64,
    next_position: f64,
    next_heartbeat: Option<Instant>,
    boot_usec: u64,
    offboard_t0: Option<f64>,
    was_offboard: bool,
    truth: Vec<TruthSample>,
    stamp_jumped: bool,
    frozen_stamp: Option<u64>,
    /// Frames the link layer dropped, by reason (bad CRC, unsigned, …).
    link_drops: std::collections::BTreeMap<String, u64>,
    wind: Option<Wind>,
}

impl SimVehicle {
    /// A vehicle of `airframe`, hovering at `config.start` in hold.
    pub fn new(airframe: &Airframe, config: VehicleConfig) -> Result<Self, PlantError> {
        let dt = 1.0 / config.rate_hz;
        let wind = config.faults.gusts.map(Wind::new);
        let mut plant = Plant::new(
            airframe,
            PlantConfig::new(config.fidelity, dt)
                .with_seed(config.seed)
                .with_sensor_noise(config.sensor_noise),
        )?;
        let problem = AllocationProblem::from_airframe(airframe);
        let hover = Flyability::of(airframe)
            .map_err(|e| PlantError::Config(e.to_string()))?
            .hover_thrust;
        let mut start = VehicleState::at_rest(config.start);
        start.attitude =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), config.start_yaw);
        plant.reset_with_thrusts(start, &hover)?;
        let wrench_box = WrenchBox::of(&problem).map_err(|e| PlantError::Config(e.to_string()))?;
        let n = airframe.rotor_count();
        let mut v = SimVehicle {
            hold_ctrl: GeometricController::new(airframe, wrench_box, GeometricGains::default())
                .with_yaw(config.start_yaw),
            pinv: PinvAllocator::new(problem.clone()),
            thrust_max: problem.thrust_max().iter().copied().collect(),
            thrust_min: problem.thrust_min().iter().copied().collect(),
            plant,
            cmd: vec![0.0; n],
            delay: CommandDelay::new(n, config.command_delay_s, dt)?,
            delayed_last_step: false,
            mode: Px4Mode::Hold,
            armed: config.start_armed,
            hold_at: config.start,
            setpoint: None,
            last_setpoint: None,
            first_setpoint: None,
            pilot_offboard_at: None,
            pilot_done: false,
            odometry_us: if config.no_odometry {
                0.0
            } else {
                1e6 / PX4_ONBOARD_DEFAULT_HZ.odometry
            },
            attitude_us: 1e6 / PX4_ONBOARD_DEFAULT_HZ.attitude_quaternion,
            position_us: 1e6 / PX4_ONBOARD_DEFAULT_HZ.local_position_ned,
            esc_us: 1e6 / PX4_ONBOARD_DEFAULT_HZ.esc_status,
            requested: [false; 3],
            idle_s: 0.0,
            next_esc: 0.0,
            thrust_coeff: airframe.rotors.iter().map(|r| r.thrust_coeff).collect(),
            next_odometry: 0.0,
            next_attitude: 0.0,
            next_position: 0.0,
            next_heartbeat: None,
            boot_usec: 1_000_000,
            offboard_t0: None,
            was_offboard: false,
            truth: Vec::new(),
            stamp_jumped: false,
            frozen_stamp: None,
            link_drops: std::collections::BTreeMap::new(),
            wind,
            config,
        };
        if v.config.start_offboard {
            v.armed = true;
            v.last_setpoint = Some(Instant::now());
            v.setpoint = Some(hover_controls(&hover, &v.thrust_max));
            v.enter(Px4Mode::Offboard);
        }
        Ok(v)
    }

    /// The MAVLink system id.
    pub fn system_id(&self) -> u8 {
        self.config.system_id
    }

    /// Current mode.
    pub fn mode(&self) -> Px4Mode {
        self.mode
    }

    /// Armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The true state.
    pub fn state(&self) -> VehicleState {
        self.plant.state()
    }

    /// Counts a frame the link layer dropped (a [`FrameError`] name).
    ///
    /// [`FrameError`]: wrenchpilot::link::FrameError
    pub fn note_link_drop(&mut self, reason: &str) {
        match self.link_drops.get_mut(reason) {
            Some(n) => *n += 1,
            None => {
                self.link_drops.insert(reason.to_string(), 1);
            }
        }
    }

    /// Frames the link layer dropped, by reason.
    pub fn link_drops(&self) -> &std::collections::BTreeMap<String, u64> {
        &self.link_drops
    }

    /// Every physics step so far.
    pub fn truth(&self) -> &[TruthSample] {
        &self.truth
    }

    /// Takes the truth log.
    pub fn take_truth(&mut self) -> Vec<TruthSample> {
        std::mem::take(&mut self.truth)
    }

    /// The vehicle clock, µs.
    pub fn time_usec(&self) -> u64 {
        self.boot_usec + ((self.plant.time() + self.idle_s) * 1e6).round() as u64
    }

    /// Seconds since offboard first began (vehicle clock), if it did.
    pub fn offboard_time(&self) -> Option<f64> {
        self.offboard_t0.map(|t0| self.plant.time() - t0)
    }

    /// Whether the injected heartbeat loss has begun (its status goes
    /// silent on every link).
    pub fn heartbeat_stopped(&self) -> bool {
        self.fault_active(self.config.faults.stop_heartbeat_from_s)
    }

    /// Whether the injected XRCE session restart is due.
    pub fn xrce_restart_due(&self) -> bool {
        self.fault_active(self.config.faults.xrce_restart_at_s)
    }

    fn fault_active(&self, from: Option<f64>) -> bool {
        match (from, self.offboard_time()) {
            (Some(f), Some(t)) => t >= f,
            _ => false,
        }
    }

    /// Whether injected garbage is due.
    pub fn garbage_due(&self) -> bool {
        self.fault_active(self.config.faults.garbage_from_s)
    }

    /// Whether physics waits for setpoints (lockstep): in offboard, and
    /// before the first offboard (a frozen start, so lockstep flights are
    /// deterministic). After offboard ends, hold runs on the wall clock.
    pub fn lockstep_waits(&self) -> bool {
        self.mode == Px4Mode::Offboard || !self.was_offboard
    }

    /// Handles one message from the daemon; returns the reply and, for a
    /// setpoint, the state time (µs) it answers (lockstep steps only on a
    /// setpoint that answers the current state). `now` is the wall clock.
    pub fn handle(
        &mut self,
        message: &MavMessage,
        from: (u8, u8),
        now: Instant,
    ) -> (Option<MavMessage>, Option<u64>) {
        match message {
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(s) => {
                if s.group_mlx != 0
                    || (s.target_system != 0 && s.target_system != self.config.system_id)
                {
                    return (None, None);
                }
                self.setpoint = Some(s.controls);
                self.last_setpoint = Some(now);
                self.first_setpoint.get_or_insert(now);
                (None, Some(s.time_usec))
            }
            MavMessage::COMMAND_LONG(c) => {
                if c.target_system != 0 && c.target_system != self.config.system_id {
                    return (None, None);
                }
                let result = self.command(c, now);
                (Some(command_ack(from, c.command, result)), None)
            }
            _ => (None, None),
        }
    }

    /// An `offboard_control_mode` arrived (uXRCE-DDS): like a setpoint,
    /// it keeps offboard alive and lets the vehicle enter it (PX4 requires
    /// that stream, not motor setpoints, before it switches), without
    /// changing what drives the motors.
    pub fn offboard_signal(&mut self, now: Instant) {
        self.last_setpoint = Some(now);
        self.first_setpoint.get_or_insert(now);
    }

    fn command(&mut self, c: &COMMAND_LONG_DATA, now: Instant) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.armed = c.param1 > 0.5;
                if self.armed {
                    self.enter(Px4Mode::Hold);
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let mode = Px4Mode::from_main_sub(c.param2 as u8, c.param3 as u8);
                match mode {
                    Px4Mode::Offboard => {
                        let fresh = self.last_setpoint.is_some_and(|t| {
                            now.duration_since(t).as_secs_f64() < self.config.offboard_timeout_s
                        });
                        if !(self.armed && fresh) {
                            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                        }
                        self.enter(Px4Mode::Offboard);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    Px4Mode::Hold | Px4Mode::Position => {
                        self.enter(Px4Mode::Hold);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    Px4Mode::Other(..) => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.param1 as u32;
                // −1 disables, 0 means the default rate (taken as the physics
                // rate); anything else must be an interval of at most 10 s
                // (a NaN or absurd one is denied and changes nothing).
                let us = match c.param2 {
                    -1.0 => 0.0,
                    0.0 => 1e6 / self.config.rate_hz,
                    x if x.is_finite() && x > 0.0 && x <= 1e7 => x as f64,
                    _ => return MavResult::MAV_RESULT_DENIED,
                };
                match id {
                    ODOMETRY_ID if self.config.no_odometry => MavResult::MAV_RESULT_UNSUPPORTED,
                    ODOMETRY_ID => {
                        self.odometry_us = us;
                        self.next_odometry = 0.0;
                        self.requested[0] = true;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    ATTITUDE_QUATERNION_ID => {
                        self.attitude_us = us;
                        self.next_attitude = 0.0;
                        self.requested[1] = true;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    LOCAL_POSITION_NED_ID => {
                        self.position_us = us;
                        self.next_position = 0.0;
                        self.requested[2] = true;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    wrenchpilot::link::ESC_STATUS_ID => {
                        self.esc_us = us;
                        self.next_esc = 0.0;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    _ => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn enter(&mut self, mode: Px4Mode) {
        if mode == self.mode {
            return;
        }
        if mode == Px4Mode::Offboard {
            self.was_offboard = true;
            if self.offboard_t0.is_none() {
                self.offboard_t0 = Some(self.plant.time());
            }
        } else {
            self.hold_at = self.plant.state().position;
        }
        tracing::info!(from = %self.mode.name(), to = %mode.name(), "vehicle mode");
        self.mode = mode;
    }

    /// The simulated pilot's switches that are due at `now` (wall clock).
    pub fn pilot(&mut self, now: Instant) {
        let plan = self.config.pilot;
        if let (Some(after), Some(first), None) = (
            plan.offboard_after_s,
            self.first_setpoint,
            self.pilot_offboard_at,
        ) && now.duration_since(first).as_secs_f64() >= after
        {
            let fresh = self.last_setpoint.is_some_and(|t| {
                now.duration_since(t).as_secs_f64() < self.config.offboard_timeout_s
            });
            if fresh {
                tracing::info!("pilot: arm and switch to offboard");
                self.armed = true;
                self.enter(Px4Mode::Offboard);
                self.pilot_offboard_at = Some(now);
                // The switch shows in the next heartbeat.
                self.next_heartbeat = None;
            }
        }
        if let (Some(after), Some(at), false) =
            (plan.hold_after_s, self.pilot_offboard_at, self.pilot_done)
            && now.duration_since(at).as_secs_f64() >= after
        {
            tracing::info!("pilot: switch to hold");
            self.pilot_done = true;
            self.enter(Px4Mode::Hold);
            self.next_heartbeat = None;
        }
    }

    /// ESC_STATUS messages (4 ESCs each) with each rotor's rpm from its
    /// actual thrust, `ω = √(u / c_t)`.
    fn push_esc_status(&self, out: &mut Vec<MavMessage>) {
        let thrusts = self.plant.rotor_thrusts();
        for (k, chunk) in thrusts.chunks(4).enumerate() {
            let mut rpm = [0i32; 4];
            for (j, u) in chunk.iter().enumerate() {
                let c = self.thrust_coeff[4 * k + j];
                let w = if c > 0.0 {
                    (u.max(0.0) / c).sqrt()
                } else {
                    0.0
                };
                rpm[j] = (w * 60.0 / std::f64::consts::TAU).round() as i32;
            }
            out.push(MavMessage::ESC_STATUS(
                mavlink::dialects::common::ESC_STATUS_DATA {
                    index: (4 * k) as u8,
                    time_usec: self.time_usec(),
                    rpm,
                    voltage: [16.0; 4],
                    current: [0.0; 4],
                },
            ));
        }
    }

    /// Drops to hold when offboard setpoints stopped (wall clock).
    pub fn check_offboard_loss(&mut self, now: Instant) {
        if self.mode == Px4Mode::Offboard
            && self.last_setpoint.is_none_or(|t| {
                now.duration_since(t).as_secs_f64() > self.config.offboard_timeout_s
            })
        {
            tracing::warn!("offboard setpoints lost: hold");
            self.enter(Px4Mode::Hold);
        }
    }

    /// One physics period with the current mode's motor commands.
    pub fn step(&mut self) -> Result<(), PlantError> {
        if !self.armed {
            // On the ground: nothing moves, the clock runs on.
            self.idle_s += 1.0 / self.config.rate_hz;
            return Ok(());
        }
        match (self.mode, self.setpoint) {
            (Px4Mode::Offboard, Some(controls)) => {
                let previous = self.plant.rotor_thrusts();
                if !self.delayed_last_step {
                    // Before the first offboard command arrived, the
                    // motors flew what they fly now.
                    self.delay.reset(
                        self.config.command_delay_s,
                        1.0 / self.config.rate_hz,
                        previous,
                    );
                    self.delayed_last_step = true;
                }
                for i in 0..self.cmd.len() {
                    let c = controls.get(i).copied().unwrap_or(f32::NAN);
                    self.cmd[i] = if c.is_finite() {
                        (c.clamp(0.0, 1.0) as f64) * self.thrust_max[i]
                    } else {
                        self.thrust_min[i]
                    };
                }
                self.delay.apply(&mut self.cmd);
            }
            _ => {
                self.delayed_last_step = false;
                let w = self
                    .hold_ctrl
                    .wrench(&self.plant.measured_state(), &self.hold_at);
                if self.pinv.allocate_into(&w, &mut self.cmd).is_err() {
                    self.cmd.copy_from_slice(&self.thrust_min);
                }
            }
        }
        if let Some((i, from)) = self.config.faults.motor_failure
            && self.fault_active(Some(from))
            && i < self.cmd.len()
        {
            self.cmd[i] = 0.0;
        }
        if let Some(w) = &mut self.wind {
            let dt = 1.0 / self.config.rate_hz;
            self.plant.set_disturbance(w.step(dt))?;
        }
        self.plant.step(&self.cmd)?;
        let mut thrusts = [0.0; 8];
        for (t, u) in thrusts.iter_mut().zip(self.plant.rotor_thrusts()) {
            *t = *u;
        }
        if self.config.keep_truth {
            self.truth.push(TruthSample {
                time_usec: self.time_usec(),
                state: self.plant.state(),
                thrusts,
                offboard: self.mode == Px4Mode::Offboard,
            });
        }
        Ok(())
    }

    /// The messages due now: state streams at their intervals (vehicle
    /// clock; `force_state` sends the state now, as lockstep does after each
    /// step) and the heartbeat (wall clock).
    pub fn outgoing(&mut self, now: Instant, force_state: bool, out: &mut Vec<MavMessage>) {
        let hb_due = self.next_heartbeat.is_none_or(|t| now >= t);
        if hb_due {
            self.next_heartbeat = Some(now + LINK_HEARTBEAT_PERIOD);
            if !self.fault_active(self.config.faults.stop_heartbeat_from_s) {
                out.push(autopilot_heartbeat(
                    MavType::MAV_TYPE_QUADROTOR,
                    self.mode,
                    self.armed,
                ));
            }
        }
        if self.fault_active(self.config.faults.stop_state_from_s) {
            return;
        }
        let t = (self.plant.time() + self.idle_s) * 1e6;
        // Forced (lockstep) are the streams the daemon asked for; the
        // others keep their rates on the vehicle clock.
        let due = |next: &mut f64, interval: f64, requested: bool| -> bool {
            if interval <= 0.0 {
                return false;
            }
            if force_state && requested {
                *next = t + interval;
                return true;
            }
            if t + 1e-3 >= *next {
                // On the schedule, not from this step: a 30 Hz stream
                // over 4 ms steps is 30 Hz, not one per 9 steps; after a
                // pause it starts over rather than bursting.
                *next = if *next + interval > t {
                    *next + interval
                } else {
                    t + interval
                };
                return true;
            }
            false
        };
        let (mut o, mut a, mut p) = (self.next_odometry, self.next_attitude, self.next_position);
        let send_o = due(&mut o, self.odometry_us, self.requested[0]);
        let send_a = due(&mut a, self.attitude_us, self.requested[1]);
        let send_p = due(&mut p, self.position_us, self.requested[2]);
        (self.next_odometry, self.next_attitude, self.next_position) = (o, a, p);
        let mut e = self.next_esc;
        // ESC telemetry at its own interval (forced state sends skip it).
        if self.esc_us > 0.0 && t + 1e-3 >= e {
            e = t + self.esc_us;
            self.push_esc_status(out);
        }
        self.next_esc = e;
        if !(send_o || send_a || send_p) {
            return;
        }
        let mut s = self.plant.measured_state();
        let faults = &self.config.faults;
        if self.fault_active(faults.nan_state_from_s) {
            s.position.x = f64::NAN;
        }
        if self.fault_active(faults.huge_state_from_s) {
            s.position.z = 1e30;
        }
        let mut time_usec = self.time_usec();
        if self.fault_active(faults.frozen_clock_from_s) {
            time_usec = *self.frozen_stamp.get_or_insert(time_usec);
        }
        if !self.stamp_jumped && self.fault_active(faults.stamp_jump_at_s) {
            self.stamp_jumped = true;
            time_usec += 3_600_000_000;
        }
        if send_o {
            out.push(MavMessage::ODOMETRY(odometry(
                &s,
                time_usec,
                self.config.velocity_frame,
            )));
        }
        if send_p {
            out.push(MavMessage::LOCAL_POSITION_NED(local_position(
                &s, time_usec,
            )));
        }
        if send_a {
            out.push(MavMessage::ATTITUDE_QUATERNION(attitude_quaternion(
                &s, time_usec,
            )));
        }
    }

    /// The period of one physics step.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.config.rate_hz)
    }
}

fn f3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn q_ned(q: &UnitQuaternion<f64>) -> [f32; 4] {
    let q = attitude_enu_flu_to_ned_frd(q);
    let q = q.quaternion();
    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
}

/// ODOMETRY of a state: pose in LOCAL_NED, velocity in `velocity_frame`.
pub fn odometry(s: &VehicleState, time_usec: u64, velocity_frame: MavFrame) -> ODOMETRY_DATA {
    let p = f3(&enu_to_ned(&s.position));
    let v = match velocity_frame {
        MavFrame::MAV_FRAME_BODY_FRD => f3(&flu_to_frd(&(s.attitude.inverse() * s.velocity))),
        _ => f3(&enu_to_ned(&s.velocity)),
    };
    let w = f3(&flu_to_frd(&s.body_rates));
    ODOMETRY_DATA {
        time_usec,
        x: p[0],
        y: p[1],
        z: p[2],
        q: q_ned(&s.attitude),
        vx: v[0],
        vy: v[1],
        vz: v[2],
        rollspeed: w[0],
        pitchspeed: w[1],
        yawspeed: w[2],
        pose_covariance: [f32::NAN; 21],
        velocity_covariance: [f32::NAN; 21],
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: velocity_frame,
        reset_counter: 0,
        estimator_type: Default::default(),
        quality: 100,
    }
}

fn local_position(s: &VehicleState, time_usec: u64) -> LOCAL_POSITION_NED_DATA {
    let p = f3(&enu_to_ned(&s.position));
    let v = f3(&enu_to_ned(&s.velocity));
    LOCAL_POSITION_NED_DATA {
        time_boot_ms: (time_usec / 1000) as u32,
        x: p[0],
        y: p[1],
        z: p[2],
        vx: v[0],
        vy: v[1],
        vz: v[2],
    }
}

fn attitude_quaternion(s: &VehicleState, time_usec: u64) -> ATTITUDE_QUATERNION_DATA {
    let q = q_ned(&s.attitude);
    let w = f3(&flu_to_frd(&s.body_rates));
    ATTITUDE_QUATERNION_DATA {
        time_boot_ms: (time_usec / 1000) as u32,
        q1: q[0],
        q2: q[1],
        q3: q[2],
        q4: q[3],
        rollspeed: w[0],
        pitchspeed: w[1],
        yawspeed: w[2],
        repr_offset_q: [0.0; 4],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wrenchpilot::link::set_message_interval;

    fn quad() -> Airframe {
        Airframe::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../params/airframes/quad_x.toml"),
        )
        .unwrap()
    }

    fn odometry_count(v: &mut SimVehicle, now: Instant) -> usize {
        let mut out = Vec::new();
        for _ in 0..10 {
            v.step().unwrap();
            v.outgoing(now, false, &mut out);
        }
        out.iter()
            .filter(|m| matches!(m, MavMessage::ODOMETRY(_)))
            .count()
    }

    /// One second of vehicle time (250 steps), everything sent counted by
    /// kind, and the ODOMETRY stamps.
    fn one_second(
        v: &mut SimVehicle,
    ) -> (std::collections::BTreeMap<&'static str, usize>, Vec<u64>) {
        let mut out = Vec::new();
        let t0 = Instant::now();
        for k in 0..250 {
            v.step().unwrap();
            v.outgoing(t0 + Duration::from_millis(4 * k), false, &mut out);
        }
        let mut counts = std::collections::BTreeMap::new();
        let mut stamps = Vec::new();
        for m in &out {
            let name = match m {
                MavMessage::ODOMETRY(o) => {
                    stamps.push(o.time_usec);
                    "ODOMETRY"
                }
                MavMessage::ATTITUDE_QUATERNION(_) => "ATTITUDE_QUATERNION",
                MavMessage::LOCAL_POSITION_NED(_) => "LOCAL_POSITION_NED",
                MavMessage::ESC_STATUS(_) => "ESC_STATUS",
                MavMessage::HEARTBEAT(_) => "HEARTBEAT",
                _ => "other",
            };
            *counts.entry(name).or_default() += 1;
        }
        (counts, stamps)
    }

    #[test]
    fn like_px4_it_boots_disarmed_and_streams_its_onboard_defaults_unasked() {
        let mut v = SimVehicle::new(&quad(), VehicleConfig::default()).unwrap();
        assert!(!v.armed());
        let (counts, stamps) = one_second(&mut v);
        let rate = |name: &str| counts.get(name).copied().unwrap_or(0);
        // At most one off for where the second starts.
        for (name, hz) in [
            ("ODOMETRY", PX4_ONBOARD_DEFAULT_HZ.odometry),
            (
                "ATTITUDE_QUATERNION",
                PX4_ONBOARD_DEFAULT_HZ.attitude_quaternion,
            ),
            (
                "LOCAL_POSITION_NED",
                PX4_ONBOARD_DEFAULT_HZ.local_position_ned,
            ),
            ("ESC_STATUS", PX4_ONBOARD_DEFAULT_HZ.esc_status),
        ] {
            assert!(
                (rate(name) as f64 - hz).abs() <= 1.0,
                "{name}: {} in 1 s, PX4 streams {hz} Hz",
                rate(name)
            );
        }
        assert_eq!(rate("HEARTBEAT"), 1);
        assert!(
            stamps.windows(2).all(|w| w[1] > w[0]),
            "the clock runs on while disarmed"
        );
        assert!(!v.armed(), "nothing arms it but a command");
        // Asked for, ODOMETRY comes at the interval asked.
        let now = Instant::now();
        v.handle(
            &set_message_interval((1, 1), ODOMETRY_ID, 4000.0),
            (1, 191),
            now,
        );
        let (counts, _) = one_second(&mut v);
        assert_eq!(counts["ODOMETRY"], 250);
        // A vehicle without ODOMETRY does not stream it.
        let mut v = SimVehicle::new(
            &quad(),
            VehicleConfig {
                no_odometry: true,
                ..VehicleConfig::default()
            },
        )
        .unwrap();
        assert!(!one_second(&mut v).0.contains_key("ODOMETRY"));
    }

    #[test]
    fn a_nan_or_absurd_message_interval_is_denied_and_changes_nothing() {
        let mut v = SimVehicle::new(&quad(), VehicleConfig::default()).unwrap();
        let now = Instant::now();
        let ack = |v: &mut SimVehicle, us: f32| match v
            .handle(
                &set_message_interval((1, 1), ODOMETRY_ID, us),
                (1, 191),
                now,
            )
            .0
        {
            Some(MavMessage::COMMAND_ACK(a)) => a.result,
            other => panic!("{other:?}"),
        };
        assert_eq!(ack(&mut v, 4000.0), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(odometry_count(&mut v, now), 10);
        for bad in [f32::NAN, f32::INFINITY, -5.0, 1e12] {
            assert_eq!(ack(&mut v, bad), MavResult::MAV_RESULT_DENIED, "{bad}");
            assert_eq!(odometry_count(&mut v, now), 10, "{bad} stopped the stream");
        }
        assert_eq!(ack(&mut v, -1.0), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(odometry_count(&mut v, now), 0, "−1 disables");
    }

    #[test]
    fn a_command_delay_has_the_motors_fly_each_offboard_command_that_much_later() {
        let vehicle = |delay_s: f64| {
            SimVehicle::new(
                &quad(),
                VehicleConfig {
                    start_offboard: true,
                    command_delay_s: delay_s,
                    ..VehicleConfig::default()
                },
            )
            .unwrap()
        };
        // 8 ms at 250 Hz: two physics steps exactly.
        let (mut now_, mut late) = (vehicle(0.0), vehicle(0.008));
        let mut controls = [f32::NAN; 8];
        controls[..4].copy_from_slice(&[1.0, 0.2, 0.3, 0.4]);
        let setpoint = MavMessage::SET_ACTUATOR_CONTROL_TARGET(
            mavlink::dialects::common::SET_ACTUATOR_CONTROL_TARGET_DATA {
                time_usec: 0,
                controls,
                group_mlx: 0,
                target_system: 0,
                target_component: 0,
            },
        );
        for v in [&mut now_, &mut late] {
            v.step().unwrap();
            v.handle(&setpoint, (1, 191), Instant::now());
            for _ in 0..6 {
                v.step().unwrap();
            }
        }
        let thrusts =
            |v: &SimVehicle| -> Vec<[f64; 8]> { v.truth().iter().map(|s| s.thrusts).collect() };
        let (a, b) = (thrusts(&now_), thrusts(&late));
        assert_eq!(a.len(), 7);
        assert!(a[1][0] > a[0][0], "the undelayed motor 0 spins up at once");
        // The hover command in f32 moves the thrust by ~1e-9 N a step: the
        // comparisons allow 1e-6 N.
        let close = |x: &[f64; 8], y: &[f64; 8]| x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-6);
        assert!(close(&b[1], &a[0]), "still the command before");
        assert!(close(&b[2], &a[0]));
        for k in 3..7 {
            assert!(
                close(&b[k], &a[k - 2]),
                "step {k}: two steps late: {:?} vs {:?}",
                b[k],
                a[k - 2]
            );
        }
        assert!(
            a[3][0] - a[0][0] > 0.01,
            "a change the tolerance cannot hide"
        );
    }

    #[test]
    fn with_its_sensor_noise_off_the_vehicle_reports_its_true_position() {
        // Hovering in hold at a start off the origin; ODOMETRY is NED.
        let largest_report_error = |noise: SensorNoise| {
            let mut v = SimVehicle::new(
                &quad(),
                VehicleConfig {
                    start_armed: true,
                    start: Vector3::new(1.0, -2.0, 3.0),
                    sensor_noise: noise,
                    ..VehicleConfig::default()
                },
            )
            .unwrap();
            let t0 = Instant::now();
            let mut worst = 0.0f64;
            for k in 0..250 {
                v.step().unwrap();
                let mut out = Vec::new();
                v.outgoing(t0 + Duration::from_millis(4 * k), true, &mut out);
                let truth = v.truth().last().unwrap().state.position;
                for m in &out {
                    if let MavMessage::ODOMETRY(o) = m {
                        let enu = Vector3::new(o.y as f64, o.x as f64, -o.z as f64);
                        worst = worst.max((enu - truth).norm());
                    }
                }
            }
            worst
        };
        // f32 on the wire: well under a micrometre at a few metres.
        let off = largest_report_error(SensorNoise::OFF);
        assert!(off < 1e-6, "{off} m");
        // The default's 1 cm σ per axis shows in a second of reports.
        let default = largest_report_error(SensorNoise::default());
        assert!(default > 0.01, "{default} m");
        // Scaled: σ × factor.
        let half = SensorNoise::default().scaled(0.5);
        assert_eq!(half.position, 0.005);
        assert_eq!(SensorNoise::default().scaled(0.0), SensorNoise::OFF);
    }

    #[test]
    fn a_vehicle_without_a_truth_log_keeps_its_memory_flat() {
        let mut v = SimVehicle::new(
            &quad(),
            VehicleConfig {
                keep_truth: false,
                ..VehicleConfig::default()
            },
        )
        .unwrap();
        for _ in 0..1000 {
            v.step().unwrap();
        }
        assert!(v.truth().is_empty());
    }
}
