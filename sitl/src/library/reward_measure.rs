//! `m_r` (paper §III-C, the measure it keeps): the return a library
//! policy earns on the new airframe. The policy's mean action is flown on
//! the new airframe through the new airframe's own allocation net, from
//! fixed seeded initial states, every environment at once, for one
//! episode each; the measure is the mean return. Its cost is counted in
//! interactions, which a jump-started run adds to its own.

use wrenchpilot::Airframe;
use wrenchpilot::policy::{OBSERVATION_WIDTH, ObservationFrame};

use crate::env::{EnvConfig, EnvError, FrozenAllocation, InitDistribution, RewardWeights, VecEnv};
use crate::plant::Fidelity;
use crate::train::ppo::Learner;

/// Environments flown per library policy. 64: on the shipped library
/// the rankings of quad_random and hex_random at 64 environments put the
/// same entries first, in the same order, as at 256 (the scores moved by
/// at most 2 %, places swapped only among entries within 1 % of each
/// other), at a quarter of the cost; at 32 the quad's second and third
/// swapped (`library select --measure r --envs N`, 2026-12-21). The cost
/// counts against every jump-start.
pub const M_R_ENVS: usize = 64;
/// Steps of the episode, at the training's 100 Hz (5 s: the training's
/// episode length).
pub const M_R_STEPS: usize = 500;
/// Seed of the initial states (the same for every policy and airframe).
pub const M_R_SEED: u64 = 0x4D5F_5245_5741_5244;

/// How `m_r` is flown.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardMeasureSettings {
    /// Environments.
    pub n_envs: usize,
    /// Episode length, steps.
    pub steps: usize,
    /// Seed of initial states.
    pub seed: u64,
    /// Plant fidelity (the library trains in low).
    pub fidelity: Fidelity,
    /// The observation frame of the policies.
    pub observation: ObservationFrame,
}

impl Default for RewardMeasureSettings {
    fn default() -> Self {
        RewardMeasureSettings {
            n_envs: M_R_ENVS,
            steps: M_R_STEPS,
            seed: M_R_SEED,
            fidelity: Fidelity::Low,
            observation: ObservationFrame::Heading,
        }
    }
}

/// One evaluation of `m_r`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardMeasure {
    /// Mean return per episode (higher is more similar).
    pub mean_return: f64,
    /// Episodes that crashed before the end.
    pub crashes: usize,
    /// Environment interactions spent.
    pub interactions: u64,
}

/// Flies `learner`'s mean action on `airframe` through `allocation` and
/// returns the mean episode return under `reward`.
pub fn m_r(
    learner: &Learner,
    airframe: &Airframe,
    allocation: FrozenAllocation,
    reward: RewardWeights,
    settings: &RewardMeasureSettings,
) -> Result<RewardMeasure, EnvError> {
    let n = settings.n_envs;
    let mut cfg = EnvConfig::new(n, settings.fidelity, reward, settings.seed);
    cfg.episode_steps = settings.steps;
    cfg.stagger = false;
    cfg.observation = settings.observation;
    cfg.init = InitDistribution::for_frame(settings.observation);
    let mut env = VecEnv::new(airframe, allocation, cfg)?;
    let act_width = learner.actor.outputs();
    let mut ws = learner.actor.workspace(n);
    let mut normalized = vec![0.0f32; n * OBSERVATION_WIDTH];
    let mut actions = vec![0.0f32; n * act_width];
    let mut returns = vec![0.0f64; n];
    let mut done = vec![false; n];
    let mut crashes = 0;
    let mut interactions = 0u64;
    for _ in 0..settings.steps {
        learner
            .obs_stats
            .normalize(env.observations(), &mut normalized);
        let mu = learner.actor.forward(&normalized, &mut ws);
        for (a, m) in actions.iter_mut().zip(mu) {
            *a = crate::nn::tanh_f32(*m);
        }
        let result = env.step(&actions)?;
        for e in 0..n {
            if done[e] {
                continue;
            }
            interactions += 1;
            returns[e] += result.reward[e] as f64;
            if result.terminated[e] {
                crashes += 1;
                done[e] = true;
            } else if result.truncated[e] {
                done[e] = true;
            }
        }
        if done.iter().all(|&d| d) {
            break;
        }
    }
    Ok(RewardMeasure {
        mean_return: returns.iter().sum::<f64>() / n as f64,
        crashes,
        interactions,
    })
}
