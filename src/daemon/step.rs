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

use crate::Airframe;
use crate::allocation::{AllocationProblem, Allocator, WrenchBox};
use crate::link::VehicleEstimate;
use crate::policy::{Bundle, NetAllocator, OBSERVATION_WIDTH, OnnxNet, observe};
use crate::wrench::Wrench;

use super::guard::{Guard, GuardCounts, GuardDecision};
use super::reference::Reference;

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
    controller: OnnxNet,
    allocation: NetAllocator,
    wrench_box: WrenchBox,
    problem: AllocationProblem,
    guard: Guard,
    box_raw: [f32; 6],
    thrusts: Vec<f64>,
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
        Ok(ControlStep {
            guard: Guard::new(problem.clone(), bundle.meta.guard_residual_bound)?,
            problem,
            wrench_box: bundle.meta.wrench_box.clone(),
            controller: bundle.controller,
            allocation: bundle.allocation,
            box_raw: [0.0; 6],
            thrusts: vec![0.0; n],
        })
    }

    /// The guard (counts, forcing the fallback).
    pub fn guard_mut(&mut self) -> &mut Guard {
        &mut self.guard
    }

    /// Guard decisions so far.
    pub fn guard_counts(&self) -> GuardCounts {
        self.guard.counts()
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
        let observation = observe(
            &state.position,
            &state.velocity,
            &state.attitude,
            &state.body_rates,
            &reference.position,
            &reference.velocity,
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
        let wrench = self.wrench_box.to_wrench(&box_command);
        let net_ok = self
            .allocation
            .allocate_into(&wrench, &mut self.thrusts)
            .is_ok();
        let decision = self.guard.check(&wrench, &mut self.thrusts, net_ok);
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
    Ok(())
}
