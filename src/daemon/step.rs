//! The control step: one synchronous function from a state estimate and a
//! reference to per-motor setpoints, driven identically by the daemon, the
//! simulator and the tests (copper-rs style: no I/O, no clock of its own).
//!
//! ```text
//! state, reference ─► observation ─► controller net ─► box command ∈ [−1,1]⁶
//!   ─► PCA box ─► wrench ─► allocation net ─► guard (QP fallback) ─► u / u_max
//! ```
//!
//! Nothing on the path allocates once the step is built (the guard's QP
//! fallback is the exception: clarabel may).

use std::time::Duration;

use nalgebra::Vector3;

use crate::Airframe;
use crate::allocation::{AllocationProblem, Allocator, WrenchBox};
use crate::link::VehicleEstimate;
use crate::policy::{Bundle, NetAllocator, OBSERVATION_WIDTH, ObservationFrame, OnnxNet, heading};
use crate::wrench::Wrench;

use super::feedforward::FeedForward;
use super::guard::{Guard, GuardCounts, GuardDecision};
use super::latency::LatencyCompensation;
use super::periodic::PeriodicCorrection;
use super::preview::{ClosedLoopResponse, TrackingPreview, identify_closed_loop};
use super::reference::{Reference, Trajectory};
use super::vertical::VerticalLaw;

/// Longest interval between two states over which the integral action
/// integrates, s (a gap in the stream is not integrated across).
pub const MAX_INTEGRAL_DT_S: f64 = 0.05;

/// Integral action on the position error (off when `gain` is 0): the
/// position the observation is taken against is moved by
/// `δ̇ = −gain · (p − p_ref)` while `‖p − p_ref‖ < radius_m` (conditional
/// integration: a large transient winds nothing up), each component of `δ`
/// clamped to `±limit_m`. A feed-forward policy settles a few centimetres
/// off its set-point (it has no integral action of its own); this removes
/// that offset, at any heading, for any bundle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntegralAction {
    /// 1/s (the offset's time constant is `1/gain`).
    pub gain: f64,
    /// Largest offset per world axis, m.
    pub limit_m: f64,
    /// Error below which it integrates, m.
    pub radius_m: f64,
}

/// What the daemon's settings choose about a step; the rest is the
/// bundle's. [`ControlStep::new`] starts with [`StepSettings::NET_ONLY`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepSettings {
    /// The acceleration feed-forward on trajectories
    /// ([`ControlStep::set_feedforward`]).
    pub feedforward: bool,
    /// The collective set from the net's own vertical law through the tilt
    /// ([`VerticalLaw`]).
    pub height_decoupling: bool,
    /// The integral action on the position error.
    pub integral: IntegralAction,
    /// Every tick allocated by the QP (to measure the fallback).
    pub force_qp: bool,
    /// The latency compensated, s (0: none): the net is shown the state
    /// this far ahead ([`LatencyCompensation`]).
    pub latency_s: f64,
}

impl StepSettings {
    /// The nets alone: no feed-forward, no height decoupling, no integral
    /// action, the allocation net guarded as usual.
    pub const NET_ONLY: StepSettings = StepSettings {
        feedforward: false,
        height_decoupling: false,
        integral: IntegralAction::OFF,
        force_qp: false,
        latency_s: 0.0,
    };
}

impl IntegralAction {
    /// No integral action.
    pub const OFF: IntegralAction = IntegralAction {
        gain: 0.0,
        limit_m: 0.0,
        radius_m: 0.0,
    };

    /// One step of the rule: `offset` (m, world ENU, added to the
    /// reference position) after `dt` seconds at position error
    /// `error = p − p_ref` (m). A pure function of its arguments, so every
    /// flier of a policy (the daemon's step, the training's validation)
    /// integrates alike.
    pub fn advance(&self, offset: &mut Vector3<f64>, error: &Vector3<f64>, dt: f64) {
        if self.gain > 0.0 && error.norm() < self.radius_m {
            *offset -= error * (self.gain * dt);
            *offset = offset.map(|d| d.clamp(-self.limit_m, self.limit_m));
        }
    }
}

/// Most motors one setpoint message carries (SET_ACTUATOR_CONTROL_TARGET
/// has 8 controls per group).
pub const MAX_MOTORS: usize = 8;

/// Why a step produced no command. The caller must not command the motors
/// (failsafe), never hold the last output.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StepFault {
    /// The state estimate has a NaN or infinite component.
    #[error("state estimate field `{0}` is not finite")]
    NonFiniteState(&'static str),
    /// The reference has a NaN or infinite component.
    #[error("reference field `{0}` is not finite")]
    NonFiniteReference(&'static str),
    /// The controller net failed or produced a non-finite command.
    #[error("controller net: {0}")]
    Controller(String),
}

/// The output of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorCommand {
    /// When the step ran (the caller's clock).
    pub stamp: Duration,
    /// Motors in use (the airframe's rotor count).
    pub motors: usize,
    /// Normalized setpoints `u_i / u_max,i` ∈ [0, 1]; NaN past `motors`.
    pub controls: [f32; MAX_MOTORS],
    /// Thrusts, N (zero past `motors`).
    pub thrusts: [f64; MAX_MOTORS],
    /// The observation the controller saw.
    pub observation: [f32; OBSERVATION_WIDTH],
    /// The controller's box command, clipped to [−1, 1].
    pub box_command: [f64; 6],
    /// The requested body wrench (FLU, N and N·m).
    pub wrench: Wrench,
    /// `F u − w`: what the final thrusts do not deliver.
    pub unallocated: Wrench,
    /// What the guard did.
    pub decision: GuardDecision,
}

impl MotorCommand {
    /// The normalized setpoints of the motors in use.
    pub fn active_controls(&self) -> &[f32] {
        &self.controls[..self.motors]
    }
}

/// Errors building a step.
#[derive(Debug, thiserror::Error)]
pub enum StepBuildError {
    /// The airframe has more motors than a setpoint message carries.
    #[error("airframe `{name}` has {rotors} rotors; at most {MAX_MOTORS} can be commanded")]
    TooManyMotors {
        /// Airframe name.
        name: String,
        /// Its rotor count.
        rotors: usize,
    },
    /// The guard could not be built.
    #[error("guard: {0}")]
    Guard(#[from] crate::allocation::AllocationError),
}

/// A bundle ready to fly: both nets, the box, and the guard.
pub struct ControlStep {
    /// The policy's quasi-static answer to a position error, identified
    /// at start-up.
    ff: FeedForward,
    feedforward: bool,
    /// Which acceleration the feed-forward asks for a trajectory's,
    /// designed from the closed loop
    /// ([`ControlStep::identify_tracking_preview`]).
    preview: Option<TrackingPreview>,
    /// The closed loop the preview was designed from.
    closed_loop: Option<ClosedLoopResponse>,
    /// The correction learnt for a periodic trajectory, if any.
    periodic: Option<PeriodicCorrection>,
    /// The per-axis lead (before the preview, or where it failed).
    lead: TrackingPreview,
    /// The net's vertical law, identified at start-up (`None`: the net
    /// has none to hold height with, and its collective is flown).
    vertical: Option<VerticalLaw>,
    height_decoupling: bool,
    /// The state predicted over the link's latency (none by default).
    latency: LatencyCompensation,
    integral: IntegralAction,
    /// The integral action's reference offset, m, world ENU.
    integral_offset: Vector3<f64>,
    /// Stamp of the last state integrated, µs (vehicle clock).
    integral_stamp: Option<u64>,
    /// The integral action holds its offset ([`ControlStep::hold_integral`]).
    integral_held: bool,
    frame: ObservationFrame,
    controller: OnnxNet,
    allocation: NetAllocator,
    wrench_box: WrenchBox,
    /// The box's `A⁻¹`, inverted once at load, not every tick.
    box_inverse: nalgebra::Matrix6<f64>,
    problem: AllocationProblem,
    guard: Guard,
    box_raw: [f32; 6],
    thrusts: Vec<f64>,
    /// The net's thrusts for its own collective when the height
    /// decoupling's would make the guard replace them.
    thrusts_own: Vec<f64>,
    /// Rotors declared failed: allocated around through the QP, commanded
    /// at their lower bound.
    failed: Vec<usize>,
    /// Thrust coefficient c_t per rotor, N/(rad/s)² (ESC rpm → thrust).
    thrust_coeff: Vec<f64>,
    guard_bound: f64,
    /// Decisions of guards replaced by [`ControlStep::fail_motor`].
    guard_before: GuardCounts,
}

impl ControlStep {
    /// Builds the step for a loaded bundle.
    pub fn new(airframe: &Airframe, bundle: Bundle) -> Result<Self, StepBuildError> {
        let n = airframe.rotor_count();
        if n > MAX_MOTORS {
            return Err(StepBuildError::TooManyMotors {
                name: airframe.name.clone(),
                rotors: n,
            });
        }
        let problem = AllocationProblem::from_airframe(airframe);
        let mut step = ControlStep {
            ff: FeedForward::none(),
            feedforward: false,
            preview: None,
            closed_loop: None,
            periodic: None,
            lead: TrackingPreview::lead(&Vector3::zeros()),
            vertical: None,
            height_decoupling: false,
            latency: LatencyCompensation::new(airframe, 0.0),
            integral: IntegralAction::OFF,
            integral_offset: Vector3::zeros(),
            integral_stamp: None,
            integral_held: false,
            frame: bundle.frame,
            guard: Guard::new(problem.clone(), bundle.meta.guard_residual_bound)?,
            problem,
            wrench_box: bundle.meta.wrench_box.clone(),
            box_inverse: bundle.meta.wrench_box.frame_inverse(),
            controller: bundle.controller,
            allocation: bundle.allocation,
            box_raw: [0.0; 6],
            thrusts: vec![0.0; n],
            thrusts_own: vec![0.0; n],
            failed: Vec::new(),
            thrust_coeff: airframe.rotors.iter().map(|r| r.thrust_coeff).collect(),
            guard_bound: bundle.meta.guard_residual_bound,
            guard_before: GuardCounts::default(),
        };
        let tau = airframe.rotors.iter().map(|r| r.time_constant).sum::<f64>() / n as f64;
        let ff = FeedForward::identify(
            &mut |pe, q, w| step.policy_wrench(pe, Vector3::zeros(), q, w),
            airframe.mass,
            &airframe.inertia,
            tau,
        );
        step.lead = TrackingPreview::lead(&ff.lead());
        step.ff = ff;
        step.vertical =
            VerticalLaw::identify(&mut |e_z, v_z| step.vertical_force(e_z, v_z), airframe.mass);
        Ok(step)
    }

    /// The vertical force the controller asks, level, heading east, at rest
    /// horizontally on its set-point, at height error `e_z` (m) and climb
    /// rate `v_z` (m/s), N (identification only).
    fn vertical_force(&mut self, e_z: f64, v_z: f64) -> Option<f64> {
        let w = self.policy_wrench(
            Vector3::new(0.0, 0.0, e_z),
            Vector3::new(0.0, 0.0, v_z),
            nalgebra::UnitQuaternion::identity(),
            Vector3::zeros(),
        )?;
        Some(w.force().z)
    }

    /// Applies the daemon's choices (feed-forward, height decoupling,
    /// integral action, forced QP) and clears the step's state. With a
    /// rotor declared failed the QP stays forced whatever `force_qp` says
    /// (the allocation net was trained with every rotor).
    pub fn configure(&mut self, settings: &StepSettings) {
        self.guard
            .force_fallback(settings.force_qp || !self.failed.is_empty());
        self.set_feedforward(settings.feedforward);
        self.set_height_decoupling(settings.height_decoupling);
        self.latency.set_latency(settings.latency_s);
        self.set_integral(settings.integral);
    }

    /// Turns the height decoupling on or off (off by default): on, near
    /// the reference and near level, the collective is the one whose world
    /// vertical force is the net's own vertical law ([`VerticalLaw`]), so
    /// a horizontal manoeuvre does not move the height.
    pub fn set_height_decoupling(&mut self, on: bool) {
        self.height_decoupling = on;
    }

    /// The net's vertical law identified at start-up, if it has one.
    pub fn vertical_law(&self) -> Option<&VerticalLaw> {
        self.vertical.as_ref()
    }

    /// The wrench the controller asks for at position error `pe`, velocity
    /// `v`, attitude `q` and body rates `w` (identification only).
    fn policy_wrench(
        &mut self,
        pe: Vector3<f64>,
        v: Vector3<f64>,
        q: nalgebra::UnitQuaternion<f64>,
        w: Vector3<f64>,
    ) -> Option<Wrench> {
        let z = Vector3::zeros();
        let o = self.frame.observe(&pe, &v, &q, &w, &z, &z, 0.0);
        self.controller.run(&o, &mut self.box_raw).ok()?;
        let c = self.box_raw.map(|c| (c as f64).clamp(-1.0, 1.0));
        let wrench = self.wrench_box.to_wrench_with(&self.box_inverse, &c);
        wrench.is_finite().then_some(wrench)
    }

    /// The policy's identified position gain per world axis (x, y, z), 1/s².
    pub fn position_gain(&self) -> Vector3<f64> {
        self.ff.gain()
    }

    /// The identified feed-forward (gains, lead, quasi-static map).
    pub fn feedforward(&self) -> &FeedForward {
        &self.ff
    }

    /// How far ahead (s, per world axis) a trajectory's acceleration should
    /// be taken for the feed-forward: the identified tilt lag horizontally,
    /// the motor time constant vertically ([`TrackingPreview::lead`]).
    pub fn feedforward_lead(&self) -> Vector3<f64> {
        self.ff.lead()
    }

    /// The filter from a trajectory's acceleration to the one the
    /// feed-forward asks ([`TrackingPreview`]): the one identified from the
    /// closed loop, else the per-axis lead.
    pub fn tracking_preview(&self) -> &TrackingPreview {
        self.preview.as_ref().unwrap_or(&self.lead)
    }

    /// The per-axis lead the feed-forward took before the preview
    /// ([`TrackingPreview::lead`]).
    pub fn lead_preview(&self) -> &TrackingPreview {
        &self.lead
    }

    /// Flies the closed loop on the daemon's model of `airframe` and
    /// designs the tracking preview from its response (about 0.1 s of
    /// compute; the step's settings are left as they were and its state
    /// reset). Keeps the per-axis lead and returns `false` if that fails.
    pub fn identify_tracking_preview(&mut self, airframe: &Airframe) -> bool {
        let heading_frame = self.observes_heading_frame();
        self.closed_loop = identify_closed_loop(airframe, self);
        self.preview = self.closed_loop.as_ref().and_then(|response| {
            TrackingPreview::design(response, self.ff.lead().z, heading_frame)
        });
        self.periodic = None;
        self.preview.is_some()
    }

    /// Whether the net observes the position error in its heading frame.
    pub fn observes_heading_frame(&self) -> bool {
        self.frame == ObservationFrame::Heading
    }

    /// Learns the [`PeriodicCorrection`] for `trajectory` (coming up to
    /// speed over `ramp_s`) flown at `rate_hz` on the daemon's model of
    /// `airframe` (1.1–1.8 s of compute on a 2-core x86 for the Lissajous
    /// at 250 Hz; needs the tracking preview identified). Returns whether
    /// it has one; a trajectory that is not periodic has none.
    pub fn learn_periodic_correction(
        &mut self,
        airframe: &Airframe,
        trajectory: Trajectory,
        ramp_s: f64,
        rate_hz: f64,
    ) -> bool {
        self.periodic = None;
        if self.preview.is_none() {
            return false;
        }
        let Some(response) = self.closed_loop.take() else {
            return false;
        };
        self.periodic =
            PeriodicCorrection::learn(airframe, self, trajectory, ramp_s, rate_hz, &response);
        self.closed_loop = Some(response);
        self.periodic.is_some()
    }

    /// The correction learnt for `trajectory`, if any.
    pub fn periodic_correction(&self, trajectory: Trajectory) -> Option<&PeriodicCorrection> {
        self.periodic
            .as_ref()
            .filter(|c| c.trajectory() == trajectory)
    }

    /// Runs `f` with the settings the tracking preview is identified
    /// under (the feed-forward and, if the net has a vertical law, the
    /// height decoupling on; no integral action or latency compensation),
    /// then restores the step's own.
    pub(crate) fn with_identification_settings<R>(&mut self, f: impl FnOnce(&mut Self) -> R) -> R {
        let saved = (
            self.feedforward,
            self.height_decoupling,
            self.integral,
            self.latency.latency_s(),
        );
        self.feedforward = true;
        self.height_decoupling = self.vertical.is_some();
        self.integral = IntegralAction::OFF;
        self.latency.set_latency(0.0);
        let r = f(self);
        self.feedforward = saved.0;
        self.height_decoupling = saved.1;
        self.integral = saved.2;
        self.latency.set_latency(saved.3);
        r
    }

    /// Turns the acceleration feed-forward on or off (off by default). On,
    /// the position the observation is taken against is moved so that on
    /// the trajectory the net's quasi-static answer is `a_ref`, in every
    /// axis ([`FeedForward::error_for`]; for a PD law
    /// `a = −k_p e_p − k_d e_v` that is a shift of `a_ref / k_p`).
    pub fn set_feedforward(&mut self, on: bool) {
        self.feedforward = on;
    }

    /// The target shift for `acceleration`, found in the frame the net was
    /// identified in: world axes for a `world` observation, the vehicle's
    /// heading frame for a `heading` one (identified heading east, where
    /// the two agree). World ENU, m.
    fn feedforward_shift(
        &self,
        state: &VehicleEstimate,
        acceleration: &Vector3<f64>,
    ) -> Vector3<f64> {
        match self.frame {
            ObservationFrame::World => -self.ff.error_for(acceleration),
            ObservationFrame::Heading => {
                let turn = nalgebra::Rotation3::from_axis_angle(
                    &Vector3::z_axis(),
                    heading(&state.attitude),
                );
                turn * -self.ff.error_for(&(turn.inverse() * acceleration))
            }
        }
    }

    /// The height shift that cancels what the horizontal error the net is
    /// about to see does to its collective (quasi-static, from the map),
    /// m; 0 where the map does not reach.
    fn vertical_decoupling(&self, state: &VehicleEstimate, target: &Vector3<f64>) -> f64 {
        let e = state.position - target;
        let e = match self.frame {
            ObservationFrame::World => e,
            ObservationFrame::Heading => {
                nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), -heading(&state.attitude))
                    * e
            }
        };
        // Shown `c` more height error (target lower by c), the net asks
        // `a_z` less.
        -self.ff.vertical_cancel(e.xy()).unwrap_or(0.0)
    }

    /// Sets the integral action ([`IntegralAction::OFF`] by default) and
    /// clears its state.
    pub fn set_integral(&mut self, integral: IntegralAction) {
        self.integral = integral;
        self.reset();
    }

    /// While `held`, the integral action keeps its offset and integrates
    /// nothing (the supervisor holds it at a trajectory's start:
    /// [`crate::daemon::DaemonConfig::integral_held_at`]).
    pub fn hold_integral(&mut self, held: bool) {
        self.integral_held = held;
    }

    /// Clears what the step carries from tick to tick (the integral
    /// action's offset): call it when control (re)starts.
    pub fn reset(&mut self) {
        self.integral_offset = Vector3::zeros();
        self.integral_stamp = None;
        self.latency.reset();
    }

    fn integrate(&mut self, state: &VehicleEstimate, reference: &Reference) {
        let dt = match self.integral_stamp {
            Some(t0) if state.time_usec > t0 => {
                ((state.time_usec - t0) as f64 * 1e-6).min(MAX_INTEGRAL_DT_S)
            }
            _ => 0.0,
        };
        self.integral_stamp = Some(state.time_usec);
        if self.integral_held {
            return;
        }
        let e = state.position - reference.position;
        self.integral.advance(&mut self.integral_offset, &e, dt);
    }

    /// Declares rotor `i` failed: from the next tick the QP expert allocates
    /// with that rotor producing nothing (the net was trained with every
    /// rotor), and the rotor is commanded at its lower bound.
    pub fn fail_motor(&mut self, i: usize) -> Result<(), crate::allocation::AllocationError> {
        if self.failed.contains(&i) {
            return Ok(());
        }
        let problem = self.problem.without_rotor(i)?;
        let mut guard = Guard::new(problem.clone(), self.guard_bound)?;
        guard.force_fallback(true);
        self.problem = problem;
        let old = std::mem::replace(&mut self.guard, guard).counts();
        self.guard_before.net += old.net;
        self.guard_before.qp += old.qp;
        self.guard_before.pinv += old.pinv;
        self.failed.push(i);
        Ok(())
    }

    /// Upper thrust bound per rotor, N.
    pub fn thrust_max(&self) -> &[f64] {
        self.problem.thrust_max().as_slice()
    }

    /// Rotors declared failed, in the order they were.
    pub fn failed_motors(&self) -> &[usize] {
        &self.failed
    }

    /// The thrust of rotor `i` turning at `rpm`, N (`c_t ω²`).
    pub fn thrust_at_rpm(&self, i: usize, rpm: f64) -> f64 {
        let w = rpm * std::f64::consts::TAU / 60.0;
        self.thrust_coeff.get(i).map_or(f64::NAN, |c| c * w * w)
    }

    /// The guard (counts, forcing the fallback).
    pub fn guard_mut(&mut self) -> &mut Guard {
        &mut self.guard
    }

    /// Guard decisions so far.
    pub fn guard_counts(&self) -> GuardCounts {
        let c = self.guard.counts();
        GuardCounts {
            net: c.net + self.guard_before.net,
            qp: c.qp + self.guard_before.qp,
            pinv: c.pinv + self.guard_before.pinv,
        }
    }

    /// Motors commanded.
    pub fn motors(&self) -> usize {
        self.thrusts.len()
    }

    /// One control tick: `state` and `reference` at time `now` → setpoints.
    pub fn step(
        &mut self,
        state: &VehicleEstimate,
        reference: &Reference,
        now: Duration,
    ) -> Result<MotorCommand, StepFault> {
        check_state(state)?;
        check_reference(reference)?;
        let predicted = self.latency.predict(state, &self.problem);
        let state = &predicted;
        self.integrate(state, reference);
        let mut target = reference.position + self.integral_offset;
        if self.feedforward {
            target += self.feedforward_shift(state, &reference.acceleration);
            target.z += self.vertical_decoupling(state, &target);
        }
        // What the net sees stays within what it was trained on: a far
        // set-point is seen MAX_OBSERVED_ERROR_M away in its direction, and
        // speeds and rates (which the daemon's envelope bounds anyway) are
        // clipped in norm.
        let target = state.position + clip_norm(target - state.position, MAX_OBSERVED_ERROR_M);
        // Missing a rotor, the vehicle gives up its heading: the net is
        // told to hold the heading it has (it still damps the yaw rate, and
        // the QP gives yaw up first), so it spends nothing on a heading it
        // cannot hold.
        let rates = clip_norm(state.body_rates, MAX_OBSERVED_RATE);
        let yaw_ref = if self.failed.is_empty() {
            // A heading error beyond the training's is shown at its edge
            // (the net then turns at the rate it learned for it).
            let psi = heading(&state.attitude);
            let e = wrap_angle(reference.yaw - psi);
            psi + e.clamp(-MAX_OBSERVED_HEADING_ERROR, MAX_OBSERVED_HEADING_ERROR)
        } else {
            crate::policy::heading(&state.attitude)
        };
        let observation = self.frame.observe(
            &state.position,
            &clip_norm(state.velocity, MAX_OBSERVED_SPEED),
            &state.attitude,
            &rates,
            &target,
            &reference.velocity,
            yaw_ref,
        );
        self.controller
            .run(&observation, &mut self.box_raw)
            .map_err(|e| StepFault::Controller(e.to_string()))?;
        if let Some(k) = self.box_raw.iter().position(|c| !c.is_finite()) {
            return Err(StepFault::Controller(format!(
                "box command component {k} is {}",
                self.box_raw[k]
            )));
        }
        let box_command = self.box_raw.map(|c| (c as f64).clamp(-1.0, 1.0));
        let mut wrench = self
            .wrench_box
            .to_wrench_with(&self.box_inverse, &box_command);
        let own = wrench;
        if self.height_decoupling
            && let Some(law) = &self.vertical
        {
            let error = state.position - (reference.position + self.integral_offset);
            let a_ref = if self.feedforward {
                reference.acceleration.z
            } else {
                0.0
            };
            let decoupled = law.decouple(
                &wrench,
                &state.attitude,
                &error,
                state.velocity.z - reference.velocity.z,
                a_ref,
            );
            // Kept inside the box the allocation net was trained on (the
            // net's own collective is: its command is clipped to it). Far
            // away or steep, nothing changed and nothing is computed.
            if decoupled.0[2] != wrench.0[2] {
                let (lo, hi) = self.wrench_box.collective_range(&decoupled);
                if lo <= hi {
                    wrench.0[2] = decoupled.0[2].clamp(lo, hi);
                }
            }
        }
        let net_ok = self
            .allocation
            .allocate_into(&wrench, &mut self.thrusts)
            .is_ok();
        let mut judged = self.guard.judge(&wrench, &mut self.thrusts, net_ok);
        // The decoupling yields where the net cannot allocate its
        // collective (with the lateral force and torques the net asks, it
        // can leave the admissible set: a fully actuated airframe braking
        // hard) but can allocate its own: it never makes the guard replace
        // the net.
        if judged.is_some() && wrench.0[2] != own.0[2] {
            let own_ok = self
                .allocation
                .allocate_into(&own, &mut self.thrusts_own)
                .is_ok();
            if self
                .guard
                .judge(&own, &mut self.thrusts_own, own_ok)
                .is_none()
            {
                wrench = own;
                judged = None;
                std::mem::swap(&mut self.thrusts, &mut self.thrusts_own);
            }
        }
        let decision = self.guard.decide(&wrench, &mut self.thrusts, judged);
        for &i in &self.failed {
            self.thrusts[i] = self.problem.thrust_min()[i];
        }
        self.latency.commanded(&self.thrusts);
        let achieved = self.problem.achieved(&self.thrusts);
        let n = self.thrusts.len();
        let mut command = MotorCommand {
            stamp: now,
            motors: n,
            controls: [f32::NAN; MAX_MOTORS],
            thrusts: [0.0; MAX_MOTORS],
            observation,
            box_command,
            wrench,
            unallocated: Wrench(achieved.0 - wrench.0),
            decision,
        };
        let u_max = self.problem.thrust_max();
        for i in 0..n {
            command.thrusts[i] = self.thrusts[i];
            command.controls[i] = (self.thrusts[i] / u_max[i]).clamp(0.0, 1.0) as f32;
        }
        Ok(command)
    }
}

/// Largest position error the controller is shown, m: the training's
/// initial states reach √3·2 ≈ 3.46 m.
pub const MAX_OBSERVED_ERROR_M: f64 = 3.5;
/// Largest heading error the controller is shown, rad (the training's
/// initial heading errors reach ±60°).
pub const MAX_OBSERVED_HEADING_ERROR: f64 = std::f64::consts::FRAC_PI_3;
/// Largest speed the controller is shown, m/s (the training's crash bound).
pub const MAX_OBSERVED_SPEED: f64 = 15.0;
/// Largest body rate the controller is shown, rad/s (the crash bound).
pub const MAX_OBSERVED_RATE: f64 = 35.0;

/// `a` wrapped to [−π, π), rad.
fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    (a + PI).rem_euclid(TAU) - PI
}

/// `v` scaled down to norm `max` if longer (the norm taken without
/// overflow, so a 1e300 m error keeps its direction).
fn clip_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let m = v.amax();
    if !(m > 0.0 && m.is_finite()) {
        return v;
    }
    let u = v / m;
    let nu = u.norm();
    if m * nu > max { u * (max / nu) } else { v }
}

fn check_state(s: &VehicleEstimate) -> Result<(), StepFault> {
    let q = s.attitude.quaternion();
    let fields: [(&'static str, bool); 4] = [
        ("position", s.position.iter().all(|x| x.is_finite())),
        ("velocity", s.velocity.iter().all(|x| x.is_finite())),
        ("attitude", q.coords.iter().all(|x| x.is_finite())),
        ("body_rates", s.body_rates.iter().all(|x| x.is_finite())),
    ];
    match fields.iter().find(|(_, ok)| !ok) {
        Some((name, _)) => Err(StepFault::NonFiniteState(name)),
        None => Ok(()),
    }
}

fn check_reference(r: &Reference) -> Result<(), StepFault> {
    if !r.position.iter().all(|x| x.is_finite()) {
        return Err(StepFault::NonFiniteReference("position"));
    }
    if !r.velocity.iter().all(|x| x.is_finite()) {
        return Err(StepFault::NonFiniteReference("velocity"));
    }
    if !r.acceleration.iter().all(|x| x.is_finite()) {
        return Err(StepFault::NonFiniteReference("acceleration"));
    }
    if !r.yaw.is_finite() {
        return Err(StepFault::NonFiniteReference("yaw"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: IntegralAction = IntegralAction {
        gain: 0.5,
        limit_m: 0.2,
        radius_m: 0.3,
    };

    #[test]
    fn a_constant_error_inside_the_radius_integrates_linearly() {
        let e = Vector3::new(0.05, -0.02, 0.01);
        let mut offset = Vector3::zeros();
        for _ in 0..100 {
            RULE.advance(&mut offset, &e, 0.01);
        }
        // δ = −gain · e · t after t = 1 s.
        let expected = -e * 0.5;
        assert!((offset - expected).norm() < 1e-12, "{offset:?}");
    }

    #[test]
    fn the_offset_is_clamped_per_axis() {
        let e = Vector3::new(0.2, -0.1, 0.0);
        let mut offset = Vector3::zeros();
        for _ in 0..10_000 {
            RULE.advance(&mut offset, &e, 0.01);
        }
        assert_eq!(offset, Vector3::new(-0.2, 0.2, 0.0));
    }

    #[test]
    fn nothing_integrates_outside_the_radius_or_when_off() {
        let start = Vector3::new(0.01, 0.02, -0.03);
        let mut offset = start;
        RULE.advance(&mut offset, &Vector3::new(0.3, 0.0, 0.0), 0.01);
        assert_eq!(offset, start, "at the radius");
        IntegralAction::OFF.advance(&mut offset, &Vector3::new(0.01, 0.0, 0.0), 0.01);
        assert_eq!(offset, start, "off");
    }
}
