//! The fixed, deterministic success measure of a training run (issue #11):
//! the learner's mean action (no exploration noise) flown from fixed seeded
//! initial states over the full yaw circle, in the training's fidelity,
//! through the frozen allocation net. One PPO iteration's stochastic
//! episodes are too few and too noisy to stop on; this is the same set of
//! episodes at every evaluation, so two evaluations differ only by the
//! policy.
//!
//! Seeds: episode `k` of the measure is [`crate::eval::fly_episodes`]'
//! episode `k` for seed [`DETERMINISTIC_SEED`], whatever the run's own seed
//! (so runs of different seeds are judged on the same episodes). The
//! validation of candidate iterates uses other episodes (the run's seed
//! plus a constant), and `eval` starts at seed 0.

use wrenchpilot::Airframe;
use wrenchpilot::allocation::{AllocationProblem, WrenchBox};
use wrenchpilot::daemon::{DaemonConfig, IntegralAction};
use wrenchpilot::policy::{NetAllocator, OBSERVATION_WIDTH, ObservationFrame};

use super::trainer::Learner;
use crate::eval::{EvalReport, PolicyController, fly_episodes, guard_failsafe_of};
use crate::plant::Fidelity;

/// Episodes of the deterministic measure (a success resolution of 1 %).
pub const DETERMINISTIC_EPISODES: usize = 100;

/// Their length, s (success: within 0.1 m from 5 s on, as `eval`).
pub const DETERMINISTIC_DURATION_S: f64 = 8.0;

/// Seed of their initial states and plant noise.
pub const DETERMINISTIC_SEED: u64 = 0xD37E_4A11;

/// Iterations between two evaluations of the measure (and the last one).
pub const DETERMINISTIC_EVERY: u64 = 5;

/// Flies learners' mean actions on fixed episodes.
pub struct PolicyEvaluator {
    airframe: Airframe,
    allocation: NetAllocator,
    wrench_box: WrenchBox,
    frame: ObservationFrame,
    fidelity: Fidelity,
}

impl PolicyEvaluator {
    /// The allocation net the learners fly through.
    pub fn allocation_mut(&mut self) -> &mut NetAllocator {
        &mut self.allocation
    }

    /// For learners of `airframe` whose commands go through `allocation`.
    pub fn new(
        airframe: Airframe,
        allocation: NetAllocator,
        frame: ObservationFrame,
        fidelity: Fidelity,
    ) -> Self {
        let wrench_box = allocation.meta().wrench_box.clone();
        PolicyEvaluator {
            airframe,
            allocation,
            wrench_box,
            frame,
            fidelity,
        }
    }

    /// The learner's mean action `tanh μ(normalize(o))` flown for
    /// `episodes` episodes of `duration_s` from `seed`, with `integral`
    /// ([`IntegralAction::OFF`]: the net alone) and, given the bundle's
    /// residual bound `guard` (N and N·m), through the daemon's guard with
    /// its default failsafe rule (`None`: the net's thrusts clamped, as in
    /// training).
    pub fn evaluate(
        &mut self,
        learner: &Learner,
        integral: IntegralAction,
        guard: Option<f64>,
        episodes: usize,
        duration_s: f64,
        seed: u64,
    ) -> Result<EvalReport, String> {
        let mut ws = learner.actor.workspace(1);
        let mut normalized = [0.0f32; OBSERVATION_WIDTH];
        let mut policy = |o: &[f32; OBSERVATION_WIDTH]| {
            learner.obs_stats.normalize(o, &mut normalized);
            let mu = learner.actor.forward(&normalized, &mut ws);
            Ok(std::array::from_fn(|j| crate::nn::tanh_f32(mu[j]) as f64))
        };
        let mut controller = PolicyController::new(
            self.frame,
            &self.wrench_box,
            &mut self.allocation,
            &mut policy,
            integral,
        );
        if let Some(bound) = guard {
            controller = controller.with_guard(
                AllocationProblem::from_airframe(&self.airframe),
                bound,
                guard_failsafe_of(&DaemonConfig::default()),
            )?;
        }
        fly_episodes(
            &self.airframe,
            &mut controller,
            self.fidelity,
            episodes,
            duration_s,
            seed,
        )
    }

    /// The deterministic measure: success rate of the mean action (the
    /// net alone: what the training learns, the paper's setting) on the
    /// fixed episodes.
    pub fn deterministic(&mut self, learner: &Learner) -> Result<EvalReport, String> {
        self.evaluate(
            learner,
            IntegralAction::OFF,
            None,
            DETERMINISTIC_EPISODES,
            DETERMINISTIC_DURATION_S,
            DETERMINISTIC_SEED,
        )
    }
}
