//! PPO (Schulman et al. 2017) for the position controller, on the
//! vectorised environment.
//!
//! - Policy: a Gaussian over the actor's pre-squash output `μ(o)` with a
//!   state-independent learned `log σ`; the environment gets `tanh(a)` (the
//!   paper's tanh squashing). The ratio and the KL use the density of the
//!   unsquashed `a`: the tanh Jacobian is the same for the old and the new
//!   policy at the same `a`, so it cancels in the ratio; the entropy bonus is
//!   the Gaussian's (a documented equivalent of the squashed one). The
//!   exported controller is `tanh μ(o)`, which differs from the mean action
//!   by `O(σ²)`. A Gaussian around `tanh μ` (clipped) removes that
//!   difference but, measured on quad_x in high fidelity, flew worse
//!   (98 % success and 6.5 cm offset against 100 % and 5 cm).
//! - Actor 15 → 32 → 24 → 6, tanh hidden layers (the paper's); the exported
//!   controller adds the final tanh and folds the observation normalization
//!   into its first layer, so it maps raw observations to box commands.
//! - Critic 15 → 64 → 64 → 1 tanh by default (sizes in [`PpoConfig`]).
//! - GAE, clipped surrogate, value loss, entropy bonus, KL-adaptive learning
//!   rate (÷1.5 above 2× the target, ×1.5 below half of it, per minibatch),
//!   gradient clipping by global norm, observation normalization (running
//!   statistics), rewards scaled by the running spread of the discounted
//!   return.
//! - CAPS (Mysore et al. 2021) on the deterministic action `π(o) = tanh μ(o)`:
//!   temporal `λ_T ‖π(o_t) − π(o_{t+1})‖²` (within an episode) and spatial
//!   `λ_S ‖π(o) − π(õ)‖²` with `õ = o + ξ`, `ξ` uniform with standard
//!   deviation `caps_sigma` per normalized observation entry. Squared norms
//!   (the paper's reference uses plain norms; squared ones have a smooth
//!   gradient at zero).
//!
//! Deterministic for a seed and a thread count (and in fact for any thread
//! count: every parallel reduction is chunked in a fixed order): the random
//! generators are reseeded from `(seed, iteration)` at each iteration, so a
//! run resumed from a checkpoint continues bit for bit.

use std::ops::Range;
use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use wrenchpilot::policy::OBSERVATION_WIDTH;

use super::gae::gae;
use super::normalizer::RunningStats;
use crate::env::{ACTION_WIDTH, EnvError, VecEnv};
use crate::nn::{
    Activation, Adam, AdamConfig, ChunkSlot, ChunkedGrads, Mlp, MlpShape, Workspace,
    clip_global_norm, tanh_f32,
};
use crate::onnx::DenseLayerWeights;

const OBS: usize = OBSERVATION_WIDTH;
const ACT: usize = ACTION_WIDTH;
/// Extra accumulators at the head of each chunk's scratch: 6 log σ
/// gradients, KL sum, clipped count, surrogate loss sum, CAPS loss sum.
const EXTRAS: usize = ACT + 4;

/// PPO hyper-parameters. In TOML (`--ppo FILE`) every field is optional and
/// defaults to [`PpoConfig::default`]; unknown fields are refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Steps per environment per iteration.
    pub rollout_steps: usize,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Samples per minibatch.
    pub minibatch: usize,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub lambda: f64,
    /// Surrogate clip ε.
    pub clip: f64,
    /// Entropy bonus coefficient.
    pub entropy_coef: f64,
    /// Initial actor learning rate (then KL-adaptive).
    pub lr_actor: f64,
    /// Critic learning rate.
    pub lr_critic: f64,
    /// KL target of the adaptive learning rate (0 disables it).
    pub kl_target: f64,
    /// Bounds of the adaptive learning rate.
    pub lr_min: f64,
    /// Upper bound of the adaptive learning rate.
    pub lr_max: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Initial log σ of the Gaussian.
    pub init_log_std: f64,
    /// CAPS temporal weight λ_T.
    pub caps_temporal: f64,
    /// CAPS spatial weight λ_S.
    pub caps_spatial: f64,
    /// CAPS spatial perturbation σ (normalized observation units).
    pub caps_sigma: f64,
    /// Share of each minibatch the CAPS terms are estimated on, in (0, 1]:
    /// the first `⌈f·rows⌉` rows of every gradient chunk (rows are shuffled,
    /// so a uniform subset), each term a mean over those rows. The terms
    /// cost two extra actor passes per row they see.
    pub caps_fraction: f64,
    /// Actor hidden widths (the paper: 32, 24).
    pub actor_hidden: Vec<usize>,
    /// Critic hidden widths.
    pub critic_hidden: Vec<usize>,
    /// Activation of the critic's hidden layers.
    pub critic_activation: Activation,
    /// Rows per parallel gradient chunk.
    pub chunk_rows: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            rollout_steps: 32,
            epochs: 4,
            minibatch: 4096,
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            entropy_coef: 0.0,
            lr_actor: 3e-4,
            lr_critic: 1e-3,
            kl_target: 0.01,
            lr_min: 1e-5,
            lr_max: 1e-2,
            max_grad_norm: 1.0,
            init_log_std: -1.5,
            caps_temporal: 0.01,
            caps_spatial: 0.01,
            caps_sigma: 0.05,
            caps_fraction: 0.25,
            actor_hidden: vec![32, 24],
            critic_hidden: vec![64, 64],
            critic_activation: Activation::Tanh,
            chunk_rows: 512,
        }
    }
}

impl PpoConfig {
    /// Reads a TOML file of overrides.
    pub fn load(path: &std::path::Path) -> Result<Self, String> {
        let text =
            wrenchpilot::files::read_bounded_string(path, wrenchpilot::files::TEXT_FILE_LIMIT)
                .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        let config: PpoConfig = toml::from_str(&text).map_err(|e| {
            format!(
                "{}: {}",
                path.display(),
                e.to_string().lines().next().unwrap_or_default()
            )
        })?;
        config
            .validate()
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(config)
    }

    /// Checks every field's range; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let int = |name: &str, v: usize, lo: usize, hi: usize| {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} = {v} is outside {lo}..={hi}"))
            }
        };
        let real = |name: &str, v: f64, lo: f64, hi: f64| {
            if wrenchpilot::arg_range::within(v, lo, hi) {
                Ok(())
            } else {
                Err(format!("{name} = {v} is outside {lo}..={hi}"))
            }
        };
        int("rollout_steps", self.rollout_steps, 1, 100_000)?;
        int("epochs", self.epochs, 1, 1000)?;
        int("minibatch", self.minibatch, 1, 1 << 24)?;
        int("chunk_rows", self.chunk_rows, 1, 1 << 20)?;
        real("gamma", self.gamma, 0.0, 1.0)?;
        real("lambda", self.lambda, 0.0, 1.0)?;
        real("clip", self.clip, 0.0, 10.0)?;
        real("entropy_coef", self.entropy_coef, 0.0, 10.0)?;
        real("lr_actor", self.lr_actor, 0.0, 1.0)?;
        real("lr_critic", self.lr_critic, 0.0, 1.0)?;
        real("kl_target", self.kl_target, 0.0, 10.0)?;
        real("lr_min", self.lr_min, 0.0, 1.0)?;
        real("lr_max", self.lr_max, self.lr_min, 1.0)?;
        real("max_grad_norm", self.max_grad_norm, 0.0, 1e6)?;
        real("init_log_std", self.init_log_std, -20.0, 5.0)?;
        real("caps_temporal", self.caps_temporal, 0.0, 1e3)?;
        real("caps_spatial", self.caps_spatial, 0.0, 1e3)?;
        real("caps_sigma", self.caps_sigma, 0.0, 10.0)?;
        if !(self.caps_fraction > 0.0 && self.caps_fraction <= 1.0) {
            return Err(format!(
                "caps_fraction = {} is outside (0, 1]",
                self.caps_fraction
            ));
        }
        for (name, widths) in [
            ("actor_hidden", &self.actor_hidden),
            ("critic_hidden", &self.critic_hidden),
        ] {
            if widths.len() > 16 || widths.iter().any(|w| !(1..=4096).contains(w)) {
                return Err(format!(
                    "{name} = {widths:?}: at most 16 layers of 1..=4096 units"
                ));
            }
        }
        Ok(())
    }

    /// The actor's shape (identity output: the mean of the Gaussian).
    pub fn actor_shape(&self) -> MlpShape {
        MlpShape::dense(
            OBS,
            &self.actor_hidden,
            Activation::Tanh,
            ACT,
            Activation::Identity,
        )
    }

    /// The critic's shape.
    pub fn critic_shape(&self) -> MlpShape {
        MlpShape::dense(
            OBS,
            &self.critic_hidden,
            self.critic_activation,
            1,
            Activation::Identity,
        )
    }
}

/// One point of the learning curve (one iteration).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Iteration (1-based).
    pub iteration: u64,
    /// Environment interactions so far.
    pub env_steps: u64,
    /// Mean return of the episodes that ended in this iteration (NaN if none).
    pub mean_return: f64,
    /// Fraction of those that ended by timeout within 0.1 m (NaN if none).
    pub success_rate: f64,
    /// Success rate of the deterministic measure after this iteration
    /// (the mean action on fixed episodes, see `PolicyEvaluator`; NaN when
    /// it was not evaluated at this iteration).
    pub det_success: f64,
    /// Episodes that ended in this iteration.
    pub episodes: u64,
    /// Mean reward per step over the rollout.
    pub mean_reward: f64,
    /// Actor learning rate after the iteration.
    pub lr_actor: f64,
    /// Mean approximate KL of the last epoch.
    pub kl: f64,
    /// Wall time since the start of the run (including resumed parts), s.
    pub wall_s: f64,
}

/// The learner: actor, log σ, critic, their Adam states, normalization
/// statistics, counters and the learning curve. Everything in it is saved
/// by the checkpoint.
#[derive(Clone, Debug)]
pub struct Learner {
    /// Hyper-parameters.
    pub config: PpoConfig,
    /// Seed of the run.
    pub seed: u64,
    /// Actor (pre-squash mean).
    pub actor: Mlp<f32>,
    /// log σ per action dimension.
    pub log_std: Vec<f32>,
    /// Critic.
    pub critic: Mlp<f32>,
    /// Adam of the actor.
    pub adam_actor: Adam<f32>,
    /// Adam of log σ.
    pub adam_log_std: Adam<f32>,
    /// Adam of the critic.
    pub adam_critic: Adam<f32>,
    /// Observation statistics.
    pub obs_stats: RunningStats,
    /// Statistics of the discounted return (reward scaling).
    pub ret_stats: RunningStats,
    /// Discounted return accumulated per environment.
    pub disc_return: Vec<f64>,
    /// Iterations done.
    pub iteration: u64,
    /// Environment interactions done.
    pub env_steps: u64,
    /// The learning curve.
    pub curve: Vec<CurvePoint>,
}

impl Learner {
    /// A fresh learner for `n_envs` environments.
    pub fn new(config: PpoConfig, seed: u64, n_envs: usize) -> Self {
        let actor = Mlp::<f32>::new(config.actor_shape(), seed);
        // The last layer of the actor starts small: near-zero mean commands
        // (the box centre) at the start.
        let mut actor = actor;
        let last = actor.layer_count() - 1;
        for k in actor.weight_range(last) {
            actor.params_mut()[k] *= 0.01;
        }
        let critic = Mlp::<f32>::new(config.critic_shape(), seed ^ 0x5EED_C817);
        let adam_actor = Adam::for_mlp(AdamConfig::with_lr(config.lr_actor), &actor);
        let adam_critic = Adam::for_mlp(AdamConfig::with_lr(config.lr_critic), &critic);
        let adam_log_std = Adam::new(AdamConfig::with_lr(config.lr_actor), ACT);
        Learner {
            log_std: vec![config.init_log_std as f32; ACT],
            config,
            seed,
            actor,
            critic,
            adam_actor,
            adam_log_std,
            adam_critic,
            obs_stats: RunningStats::new(OBS),
            ret_stats: RunningStats::new(1),
            disc_return: vec![0.0; n_envs],
            iteration: 0,
            env_steps: 0,
            curve: Vec::new(),
        }
    }

    /// The deterministic controller as exported layers: normalization folded
    /// into the first layer, tanh on the output.
    pub fn controller_layers(&self) -> Vec<DenseLayerWeights> {
        let mut layers = crate::onnx::layers_of(&self.actor);
        // x_n = clip((x − m) s): W x_n + b = (W diag(s)) x + (b − W diag(s) m).
        // The clip at ±10σ is dropped: states that far out are outside
        // anything the controller was trained on anyway.
        let first = &mut layers[0];
        for o in 0..first.outputs {
            let mut shift = 0.0f64;
            for i in 0..first.inputs {
                let s = self.obs_stats.inv_std(i);
                let w = first.weight[o * first.inputs + i] as f64 * s;
                first.weight[o * first.inputs + i] = w as f32;
                shift += w * self.obs_stats.mean[i];
            }
            first.bias[o] = (first.bias[o] as f64 - shift) as f32;
        }
        let last = layers.len() - 1;
        layers[last].activation = wrenchpilot::policy::DenseActivation::Tanh;
        layers
    }
}

/// Buffers of one rollout, time-major (`t · N + e`).
struct Rollout {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    /// The next observation belongs to the same episode.
    cont: Vec<bool>,
    actions: Vec<f32>,
    logp: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    ends: Vec<bool>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

/// Minibatch gathered contiguously.
#[derive(Default)]
struct Minibatch {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    /// Seed of the CAPS perturbations `ξ` of this minibatch: each gradient
    /// chunk draws its rows' `ξ` from its own generator seeded by this and
    /// the chunk's first row, in parallel and independent of the thread
    /// count.
    noise_seed: u64,
    cont: Vec<f32>,
    actions: Vec<f32>,
    logp: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
}

/// Statistics of one iteration.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IterationStats {
    /// The curve point recorded.
    pub point: Option<CurvePoint>,
    /// Value loss of the last epoch.
    pub value_loss: f64,
    /// Fraction of clipped ratios in the last epoch.
    pub clip_fraction: f64,
}

/// Runs PPO iterations on an environment batch.
pub struct Ppo {
    /// The learner.
    pub learner: Learner,
    env: VecEnv,
    roll: Rollout,
    mb: Minibatch,
    actor_ws: Vec<Workspace<f32>>,
    critic_ws: Vec<Workspace<f32>>,
    actor_chunks: ChunkedGrads<f32>,
    critic_chunks: ChunkedGrads<f32>,
    actor_grads: Vec<f32>,
    critic_grads: Vec<f32>,
    obs_n: Vec<f32>,
    mu: Vec<f32>,
    act: Vec<f32>,
    value: Vec<f32>,
    single_ws: Workspace<f32>,
    /// Scale of `lr_max` (1 by default; the run anneals it).
    lr_cap_scale: f64,
    /// Per-step scratch of the collection: timed-out environments and their
    /// final observations (raw and normalized).
    truncated: Vec<usize>,
    truncated_obs: Vec<f32>,
    truncated_obs_n: Vec<f32>,
    wall_offset: f64,
}

/// The actor's objective on a gathered minibatch: the clipped surrogate
/// (mean over the rows) plus the CAPS terms (mean over the CAPS rows), as a
/// loss to minimise. [`ActorLoss::chunk`] is one gradient chunk's share.
struct ActorLoss<'a> {
    mb: &'a Minibatch,
    log_std: &'a [f32],
    inv_var: [f32; ACT],
    inv_m: f32,
    clip: f64,
    caps_temporal: f32,
    caps_spatial: f32,
    half_width: f32,
    caps_fraction: f64,
    inv_caps: f32,
}

impl<'a> ActorLoss<'a> {
    fn new(mb: &'a Minibatch, log_std: &'a [f32], c: &PpoConfig, chunk_rows: usize) -> Self {
        let m = mb.logp.len();
        let mut inv_var = [0.0f32; ACT];
        for (v, l) in inv_var.iter_mut().zip(log_std) {
            *v = (-2.0 * l).exp();
        }
        let mut loss = ActorLoss {
            mb,
            log_std,
            inv_var,
            inv_m: 1.0 / m as f32,
            clip: c.clip,
            caps_temporal: c.caps_temporal as f32,
            caps_spatial: c.caps_spatial as f32,
            half_width: (c.caps_sigma * 3f64.sqrt()) as f32,
            caps_fraction: c.caps_fraction,
            inv_caps: 0.0,
        };
        let caps_total: usize = (0..m.div_ceil(chunk_rows))
            .map(|k| loss.caps_rows(chunk_rows.min(m - k * chunk_rows)))
            .sum();
        loss.inv_caps = 1.0 / caps_total as f32;
        loss
    }

    /// CAPS rows of a chunk of `cr` rows: its first `⌈f·cr⌉`.
    fn caps_rows(&self, cr: usize) -> usize {
        ((cr as f64 * self.caps_fraction).ceil() as usize).clamp(1, cr)
    }

    /// The chunk `rows`' share of the loss; accumulates its parameter
    /// gradient into `slot.grads` and, at the head of `slot.scratch`, the
    /// log σ gradient (`ACT`), Σ KL estimate, the clipped count, the loss
    /// and the CAPS part of it.
    fn chunk(&self, mlp: &Mlp<f32>, rows: Range<usize>, slot: &mut ChunkSlot<f32>) -> f64 {
        let mb = self.mb;
        let (log_std, inv_var, inv_m) = (self.log_std, &self.inv_var, self.inv_m);
        let (lt, ls) = (self.caps_temporal, self.caps_spatial);
        let cr = rows.len();
        // Rows of the pass: the chunk's observations, then the next and the
        // perturbed observations of its first `cc` rows.
        let cc = self.caps_rows(cr);
        let total = cr + 2 * cc;
        let need = EXTRAS + total * OBS + total * ACT;
        if slot.scratch.len() < need {
            slot.scratch.resize(need, 0.0);
        }
        slot.scratch[..EXTRAS].fill(0.0);
        {
            let input = &mut slot.scratch[EXTRAS..EXTRAS + total * OBS];
            input[..cr * OBS].copy_from_slice(&mb.obs[rows.start * OBS..rows.end * OBS]);
            let caps_end = rows.start + cc;
            input[cr * OBS..(cr + cc) * OBS]
                .copy_from_slice(&mb.next_obs[rows.start * OBS..caps_end * OBS]);
            let (clean, noisy) = input.split_at_mut((cr + cc) * OBS);
            let mut noise =
                StdRng::seed_from_u64(iteration_seed(mb.noise_seed, rows.start as u64, 3));
            for (n, o) in noisy.iter_mut().zip(&clean[..cc * OBS]) {
                let xi: f32 = noise.random_range(-1.0f32..1.0);
                *n = *o + self.half_width * xi;
            }
        }
        let (head, rest) = slot.scratch.split_at_mut(EXTRAS + total * OBS);
        let (extras, input) = head.split_at_mut(EXTRAS);
        let d_out = &mut rest[..total * ACT];
        d_out.fill(0.0);
        let mu = mlp.forward(input, &mut slot.ws);
        let mut loss = 0.0f64;
        for r in 0..cr {
            let g = rows.start + r;
            let a = &mb.actions[g * ACT..(g + 1) * ACT];
            let mu_r = &mu[r * ACT..(r + 1) * ACT];
            let mut logp = 0.0f64;
            for j in 0..ACT {
                let d = (a[j] - mu_r[j]) as f64;
                logp += -0.5 * d * d * inv_var[j] as f64 - log_std[j] as f64 - 0.5 * LN_2PI;
            }
            let log_ratio = logp - mb.logp[g] as f64;
            let ratio = log_ratio.exp();
            extras[ACT] += ((ratio - 1.0) - log_ratio) as f32;
            let adv = mb.adv[g] as f64;
            let unclipped = ratio * adv;
            let clipped = ratio.clamp(1.0 - self.clip, 1.0 + self.clip) * adv;
            loss -= unclipped.min(clipped) * inv_m as f64;
            // Gradient flows only where the unclipped term is the min.
            let active = unclipped <= clipped;
            if !active {
                extras[ACT + 1] += 1.0;
            }
            if active {
                let dl_dlogp = (-adv * ratio) as f32 * inv_m;
                for j in 0..ACT {
                    let d = a[j] - mu_r[j];
                    d_out[r * ACT + j] += dl_dlogp * d * inv_var[j];
                    extras[j] += dl_dlogp * (d * d * inv_var[j] - 1.0);
                }
            }
            if r >= cc {
                continue;
            }
            // CAPS on π = tanh μ, a mean over the minibatch's CAPS rows.
            let cont = mb.cont[g];
            let w = self.inv_caps;
            for j in 0..ACT {
                let p0 = tanh_f32(mu_r[j]);
                let pt = tanh_f32(mu[(cr + r) * ACT + j]);
                let ps = tanh_f32(mu[(cr + cc + r) * ACT + j]);
                let dt = (p0 - pt) * cont;
                let ds = p0 - ps;
                let caps = lt * dt * dt + ls * ds * ds;
                extras[ACT + 3] += caps * w;
                loss += (caps * w) as f64;
                let g0 = 2.0 * w * (lt * dt + ls * ds) * (1.0 - p0 * p0);
                d_out[r * ACT + j] += g0;
                d_out[(cr + r) * ACT + j] -= 2.0 * w * lt * dt * (1.0 - pt * pt);
                d_out[(cr + cc + r) * ACT + j] -= 2.0 * w * ls * ds * (1.0 - ps * ps);
            }
        }
        extras[ACT + 2] += loss as f32;
        mlp.backward(&mut slot.ws, d_out, &mut slot.grads, None);
        loss
    }
}

/// Rows per forward chunk during collection.
const FORWARD_CHUNK: usize = 256;

fn forward_rows(mlp: &Mlp<f32>, input: &[f32], out: &mut [f32], wss: &mut [Workspace<f32>]) {
    let (ni, no) = (mlp.inputs(), mlp.outputs());
    input
        .par_chunks(FORWARD_CHUNK * ni)
        .zip(out.par_chunks_mut(FORWARD_CHUNK * no))
        .zip(wss.par_iter_mut())
        .for_each(|((x, y), ws)| y.copy_from_slice(mlp.forward(x, ws)));
}

/// Seed of iteration `it`'s generators.
fn iteration_seed(seed: u64, it: u64, stream: u64) -> u64 {
    let mut z =
        seed ^ it.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

const LN_2PI: f64 = 1.837_877_066_409_345_5;

impl Ppo {
    /// PPO on `env` with `learner` (fresh, resumed or initialized from a
    /// library entry).
    pub fn new(learner: Learner, env: VecEnv) -> Result<Self, EnvError> {
        let n = env.n_envs();
        if learner.disc_return.len() != n {
            return Err(EnvError::Config(format!(
                "the learner was made for {} environments, the batch has {n}",
                learner.disc_return.len()
            )));
        }
        let s = learner.config.rollout_steps * n;
        let chunks = n.div_ceil(FORWARD_CHUNK);
        let roll = Rollout {
            obs: vec![0.0; s * OBS],
            next_obs: vec![0.0; s * OBS],
            cont: vec![false; s],
            actions: vec![0.0; s * ACT],
            logp: vec![0.0; s],
            values: vec![0.0; s],
            rewards: vec![0.0; s],
            ends: vec![false; s],
            advantages: vec![0.0; s],
            returns: vec![0.0; s],
        };
        Ok(Ppo {
            actor_ws: (0..chunks)
                .map(|_| learner.actor.workspace(FORWARD_CHUNK))
                .collect(),
            critic_ws: (0..chunks)
                .map(|_| learner.critic.workspace(FORWARD_CHUNK))
                .collect(),
            actor_chunks: ChunkedGrads::new(learner.config.chunk_rows),
            critic_chunks: ChunkedGrads::new(learner.config.chunk_rows),
            actor_grads: learner.actor.zero_grads(),
            critic_grads: learner.critic.zero_grads(),
            obs_n: vec![0.0; n * OBS],
            mu: vec![0.0; n * ACT],
            act: vec![0.0; n * ACT],
            value: vec![0.0; n],
            single_ws: learner.critic.workspace(1),
            lr_cap_scale: 1.0,
            truncated: Vec::new(),
            truncated_obs: Vec::new(),
            truncated_obs_n: Vec::new(),
            wall_offset: learner.curve.last().map_or(0.0, |p| p.wall_s),
            roll,
            mb: Minibatch::default(),
            learner,
            env,
        })
    }

    /// Scales the adaptive learning rate's upper bound `lr_max` (a
    /// schedule: the run lowers it towards the end so the last iterate is
    /// not the noisiest).
    pub fn set_lr_cap_scale(&mut self, scale: f64) {
        self.lr_cap_scale = scale;
    }

    /// The environment batch.
    pub fn env(&self) -> &VecEnv {
        &self.env
    }

    /// Consumes the trainer, giving back the learner and the environments.
    pub fn into_parts(self) -> (Learner, VecEnv) {
        (self.learner, self.env)
    }

    /// One iteration: collect a rollout, compute advantages, update.
    pub fn iterate(&mut self) -> Result<IterationStats, EnvError> {
        let start = Instant::now();
        let it = self.learner.iteration;
        let seed = self.learner.seed;
        self.env.reseed(iteration_seed(seed, it, 1));
        let mut rng = StdRng::seed_from_u64(iteration_seed(seed, it, 2));
        let (returns, successes, reward_sum) = self.collect(&mut rng)?;
        let (kl, value_loss, clip_fraction) = self.update(&mut rng);
        let n = self.env.n_envs() as u64;
        let steps = self.learner.config.rollout_steps as u64 * n;
        self.learner.iteration += 1;
        self.learner.env_steps += steps;
        let episodes = returns.len() as u64;
        let nan_if_none = |x: f64| if episodes == 0 { f64::NAN } else { x };
        let point = CurvePoint {
            iteration: self.learner.iteration,
            env_steps: self.learner.env_steps,
            mean_return: nan_if_none(returns.iter().sum::<f64>() / episodes.max(1) as f64),
            success_rate: nan_if_none(successes as f64 / episodes.max(1) as f64),
            det_success: f64::NAN,
            episodes,
            mean_reward: reward_sum / steps as f64,
            lr_actor: self.learner.adam_actor.config().lr,
            kl,
            wall_s: self.wall_offset + start.elapsed().as_secs_f64(),
        };
        self.wall_offset = point.wall_s;
        self.learner.curve.push(point);
        Ok(IterationStats {
            point: Some(point),
            value_loss,
            clip_fraction,
        })
    }

    fn collect(&mut self, rng: &mut StdRng) -> Result<(Vec<f64>, usize, f64), EnvError> {
        let n = self.env.n_envs();
        let t_len = self.learner.config.rollout_steps;
        let gamma = self.learner.config.gamma;
        let std: Vec<f32> = self.learner.log_std.iter().map(|l| l.exp()).collect();
        let mut finished = Vec::new();
        let mut successes = 0;
        let mut reward_sum = 0.0;
        for t in 0..t_len {
            let raw = self.env.observations();
            self.learner.obs_stats.update(raw);
            self.learner.obs_stats.normalize(raw, &mut self.obs_n);
            let base = t * n;
            self.roll.obs[base * OBS..(base + n) * OBS].copy_from_slice(&self.obs_n);
            forward_rows(
                &self.learner.actor,
                &self.obs_n,
                &mut self.mu,
                &mut self.actor_ws,
            );
            forward_rows(
                &self.learner.critic,
                &self.obs_n,
                &mut self.value,
                &mut self.critic_ws,
            );
            for e in 0..n {
                let mut logp = 0.0f64;
                for j in 0..ACT {
                    let eps: f32 = rng.sample(StandardNormal);
                    let a = self.mu[e * ACT + j] + std[j] * eps;
                    self.roll.actions[(base + e) * ACT + j] = a;
                    self.act[e * ACT + j] = tanh_f32(a);
                    logp += -0.5 * (eps as f64) * (eps as f64)
                        - self.learner.log_std[j] as f64
                        - 0.5 * LN_2PI;
                }
                self.roll.logp[base + e] = logp as f32;
                self.roll.values[base + e] = self.value[e];
            }
            let result = self.env.step(&self.act)?;
            finished.extend_from_slice(&result.finished_returns);
            successes += result.finished_successes;
            // Reward scaling by the spread of the discounted return.
            for e in 0..n {
                let r = result.reward[e] as f64;
                reward_sum += r;
                self.learner.disc_return[e] = gamma * self.learner.disc_return[e] + r;
            }
            self.learner
                .ret_stats
                .update_scalars(&self.learner.disc_return);
            let inv = self.learner.ret_stats.inv_std(0) as f32;
            let truncated = &mut self.truncated;
            let truncated_obs = &mut self.truncated_obs;
            truncated.clear();
            truncated_obs.clear();
            for e in 0..n {
                let k = base + e;
                self.roll.rewards[k] = result.reward[e] * inv;
                let end = result.terminated[e] || result.truncated[e];
                self.roll.ends[k] = end;
                self.roll.cont[k] = !end;
                if end {
                    self.learner.disc_return[e] = 0.0;
                }
                if result.truncated[e] {
                    truncated.push(e);
                    truncated_obs.extend_from_slice(&result.final_obs[e * OBS..(e + 1) * OBS]);
                }
            }
            // Bootstrap the timeouts from their final observation.
            if !truncated.is_empty() {
                let on = &mut self.truncated_obs_n;
                on.resize(truncated_obs.len(), 0.0);
                self.learner.obs_stats.normalize(truncated_obs, on);
                for (j, &e) in truncated.iter().enumerate() {
                    let v = self
                        .learner
                        .critic
                        .forward(&on[j * OBS..(j + 1) * OBS], &mut self.single_ws)[0];
                    self.roll.rewards[base + e] += (gamma as f32) * v;
                }
            }
            let next = self.env.observations();
            self.learner
                .obs_stats
                .normalize(next, &mut self.roll.next_obs[base * OBS..(base + n) * OBS]);
        }
        // Values after the last step.
        let raw = self.env.observations();
        self.learner.obs_stats.normalize(raw, &mut self.obs_n);
        forward_rows(
            &self.learner.critic,
            &self.obs_n,
            &mut self.value,
            &mut self.critic_ws,
        );
        let c = &self.learner.config;
        gae(
            n,
            &self.roll.rewards,
            &self.roll.values,
            &self.roll.ends,
            &self.value,
            c.gamma,
            c.lambda,
            &mut self.roll.advantages,
            &mut self.roll.returns,
        );
        Ok((finished, successes, reward_sum))
    }

    fn gather(&mut self, idx: &[u32], rng: &mut StdRng) {
        let m = idx.len();
        let mb = &mut self.mb;
        let roll = &self.roll;
        mb.obs.resize(m * OBS, 0.0);
        mb.next_obs.resize(m * OBS, 0.0);
        mb.cont.resize(m, 0.0);
        mb.actions.resize(m * ACT, 0.0);
        mb.logp.resize(m, 0.0);
        mb.adv.resize(m, 0.0);
        mb.ret.resize(m, 0.0);
        mb.noise_seed = rng.random();
        // The wide rows in parallel blocks (plain copies: any split gives
        // the same result).
        const ROWS: usize = 512;
        mb.obs
            .par_chunks_mut(ROWS * OBS)
            .zip(mb.next_obs.par_chunks_mut(ROWS * OBS))
            .zip(mb.actions.par_chunks_mut(ROWS * ACT))
            .zip(idx.par_chunks(ROWS))
            .for_each(|(((obs, next_obs), actions), ids)| {
                for (r, &k) in ids.iter().enumerate() {
                    let k = k as usize;
                    obs[r * OBS..(r + 1) * OBS].copy_from_slice(&roll.obs[k * OBS..(k + 1) * OBS]);
                    next_obs[r * OBS..(r + 1) * OBS]
                        .copy_from_slice(&roll.next_obs[k * OBS..(k + 1) * OBS]);
                    actions[r * ACT..(r + 1) * ACT]
                        .copy_from_slice(&roll.actions[k * ACT..(k + 1) * ACT]);
                }
            });
        for (r, &k) in idx.iter().enumerate() {
            let k = k as usize;
            mb.cont[r] = if roll.cont[k] { 1.0 } else { 0.0 };
            mb.logp[r] = roll.logp[k];
            mb.adv[r] = roll.advantages[k];
            mb.ret[r] = roll.returns[k];
        }
        // Advantages normalized per minibatch.
        let mean = mb.adv.iter().map(|&a| a as f64).sum::<f64>() / m as f64;
        let var = mb
            .adv
            .iter()
            .map(|&a| (a as f64 - mean).powi(2))
            .sum::<f64>()
            / m as f64;
        let inv = 1.0 / (var.sqrt() + 1e-8);
        for a in &mut mb.adv {
            *a = ((*a as f64 - mean) * inv) as f32;
        }
    }

    /// The update; returns (KL of the last epoch, value loss, clip fraction).
    fn update(&mut self, rng: &mut StdRng) -> (f64, f64, f64) {
        let s = self.roll.logp.len();
        let c = self.learner.config.clone();
        let m = c.minibatch.min(s);
        let mut order: Vec<u32> = (0..s as u32).collect();
        let (mut kl_epoch, mut vloss_epoch, mut clip_epoch) = (0.0, 0.0, 0.0);
        for _ in 0..c.epochs {
            // Fisher–Yates with the iteration's generator.
            for i in (1..s).rev() {
                let j = rng.random_range(0..=i);
                order.swap(i, j);
            }
            let (mut kl_sum, mut vl_sum, mut clip_sum, mut batches) = (0.0, 0.0, 0.0, 0usize);
            for idx in order.chunks(m) {
                if idx.len() < m / 2 {
                    continue;
                }
                self.gather(idx, rng);
                let (kl, clipped) = self.actor_step(&c);
                let vl = self.critic_step(&c);
                kl_sum += kl;
                clip_sum += clipped;
                vl_sum += vl;
                batches += 1;
                if c.kl_target > 0.0 {
                    let lr = self.learner.adam_actor.config().lr;
                    let cap = (c.lr_max * self.lr_cap_scale).max(c.lr_min);
                    let lr = if kl > 2.0 * c.kl_target {
                        (lr / 1.5).max(c.lr_min)
                    } else if kl < 0.5 * c.kl_target {
                        lr * 1.5
                    } else {
                        lr
                    };
                    let lr = lr.min(cap);
                    self.learner.adam_actor.set_lr(lr);
                    self.learner.adam_log_std.set_lr(lr);
                }
            }
            let b = batches.max(1) as f64;
            kl_epoch = kl_sum / b;
            vloss_epoch = vl_sum / b;
            clip_epoch = clip_sum / b;
        }
        (kl_epoch, vloss_epoch, clip_epoch)
    }

    /// One actor (and log σ) step on the gathered minibatch; returns (KL,
    /// clipped fraction).
    fn actor_step(&mut self, c: &PpoConfig) -> (f64, f64) {
        let m = self.mb.logp.len();
        let ent = c.entropy_coef as f32;
        let objective = ActorLoss::new(
            &self.mb,
            &self.learner.log_std,
            c,
            self.actor_chunks.chunk_rows(),
        );
        self.actor_chunks.compute(
            &self.learner.actor,
            m,
            &mut self.actor_grads,
            |mlp, rows, slot| objective.chunk(mlp, rows, slot),
        );
        // log σ gradient, KL and clip counts, reduced in chunk order.
        let mut g_log_std = [0.0f32; ACT];
        let (mut kl, mut clipped) = (0.0f64, 0.0f64);
        for slot in self.actor_chunks.last_slots() {
            for j in 0..ACT {
                g_log_std[j] += slot.scratch[j];
            }
            kl += slot.scratch[ACT] as f64;
            clipped += slot.scratch[ACT + 1] as f64;
        }
        for g in &mut g_log_std {
            *g -= ent; // −c_ent ∂H/∂log σ, H = Σ log σ + const.
        }
        clip_global_norm(&mut self.actor_grads, c.max_grad_norm);
        self.learner
            .adam_actor
            .step(self.learner.actor.params_mut(), &self.actor_grads);
        self.learner
            .adam_log_std
            .step(&mut self.learner.log_std, &g_log_std);
        for l in &mut self.learner.log_std {
            *l = l.clamp(-5.0, 1.0);
        }
        (kl / m as f64, clipped / m as f64)
    }

    /// One critic step; returns the value loss.
    fn critic_step(&mut self, c: &PpoConfig) -> f64 {
        let m = self.mb.ret.len();
        let mb = &self.mb;
        let inv_m = 1.0 / m as f32;
        let loss = self.critic_chunks.compute(
            &self.learner.critic,
            m,
            &mut self.critic_grads,
            |mlp, rows, slot| {
                let cr = rows.len();
                if slot.scratch.len() < cr {
                    slot.scratch.resize(cr, 0.0);
                }
                let v = mlp.forward(&mb.obs[rows.start * OBS..rows.end * OBS], &mut slot.ws);
                let mut loss = 0.0f64;
                for r in 0..cr {
                    let d = v[r] - mb.ret[rows.start + r];
                    loss += (d * d * inv_m) as f64;
                    slot.scratch[r] = 2.0 * d * inv_m;
                }
                let d_out = &slot.scratch[..cr];
                mlp.backward(&mut slot.ws, d_out, &mut slot.grads, None);
                loss
            },
        );
        clip_global_norm(&mut self.critic_grads, c.max_grad_norm);
        self.learner
            .adam_critic
            .step(self.learner.critic.params_mut(), &self.critic_grads);
        loss
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minibatch of `m` random rows whose old log-probabilities are within
    /// ±0.05 of the current policy's, so that no ratio is near the clip.
    fn minibatch(actor: &Mlp<f32>, log_std: &[f32], m: usize, seed: u64) -> Minibatch {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut u = |s: f32| rng.random_range(-s..s);
        let obs: Vec<f32> = (0..m * OBS).map(|_| u(1.5)).collect();
        let next_obs: Vec<f32> = obs.iter().map(|o| o + 0.3 * u(1.0)).collect();
        let mut ws = actor.workspace(m);
        let mu = actor.forward(&obs, &mut ws).to_vec();
        let mut actions = vec![0.0; m * ACT];
        let mut logp = vec![0.0; m];
        for r in 0..m {
            let mut lp = 0.0f64;
            for j in 0..ACT {
                let eps = u(1.5);
                actions[r * ACT + j] = mu[r * ACT + j] + log_std[j].exp() * eps;
                lp += -0.5 * (eps as f64).powi(2) - log_std[j] as f64 - 0.5 * LN_2PI;
            }
            logp[r] = (lp + u(0.05) as f64) as f32;
        }
        Minibatch {
            obs,
            next_obs,
            noise_seed: 17,
            cont: (0..m).map(|r| if r % 5 == 3 { 0.0 } else { 1.0 }).collect(),
            actions,
            logp,
            // Mostly positive, so that the log σ gradient is not ~0.
            adv: (0..m).map(|_| 0.6 + u(0.8)).collect(),
            ret: vec![0.0; m],
        }
    }

    fn loss_and_grads(
        actor: &Mlp<f32>,
        mb: &Minibatch,
        log_std: &[f32],
        c: &PpoConfig,
    ) -> (f64, Vec<f32>, [f32; ACT]) {
        let m = mb.logp.len();
        let mut chunks = ChunkedGrads::new(c.chunk_rows);
        let mut grads = actor.zero_grads();
        let objective = ActorLoss::new(mb, log_std, c, c.chunk_rows);
        let loss = chunks.compute(actor, m, &mut grads, |mlp, rows, slot| {
            objective.chunk(mlp, rows, slot)
        });
        let mut g_log_std = [0.0f32; ACT];
        for slot in chunks.last_slots() {
            for j in 0..ACT {
                g_log_std[j] += slot.scratch[j];
            }
        }
        (loss, grads, g_log_std)
    }

    /// The actor objective's gradient (surrogate + CAPS, through the tanh
    /// squashing and the Gaussian) against central differences of the
    /// objective, for every parameter and every log σ, with CAPS on the
    /// whole minibatch and on a quarter of it, over uneven chunks. The loss
    /// is `f32` arithmetic summed in `f64`: h = 2e-3, tolerance 2 % of the
    /// largest parameter gradient (1 % of the largest log σ gradient) plus
    /// 1e-4.
    #[test]
    fn actor_gradient_matches_finite_differences() {
        for caps_fraction in [1.0, 0.25] {
            let c = PpoConfig {
                caps_temporal: 0.5,
                caps_spatial: 0.5,
                caps_sigma: 0.3,
                caps_fraction,
                chunk_rows: 16,
                actor_hidden: vec![8, 6],
                ..PpoConfig::default()
            };
            let mut actor = Mlp::<f32>::new(c.actor_shape(), 5);
            let mut log_std = vec![-0.7f32, -0.5, -0.9, -0.6, -0.8, -0.4];
            let mb = minibatch(&actor, &log_std, 40, 9);
            let (_, grads, g_log_std) = loss_and_grads(&actor, &mb, &log_std, &c);
            let scale = grads.iter().fold(0.0f32, |m, g| m.max(g.abs())) as f64;
            let scale_ls = g_log_std.iter().fold(0.0f32, |m, g| m.max(g.abs())) as f64;
            assert!(
                scale > 1e-3 && scale_ls > 1e-2,
                "degenerate test: gradients {scale}, {scale_ls}"
            );
            let h = 2e-3f32;
            let tol = 0.02 * scale + 1e-4;
            let tol_ls = 0.01 * scale_ls + 1e-4;
            for p in 0..actor.param_count() {
                let orig = actor.params()[p];
                actor.params_mut()[p] = orig + h;
                let lp = loss_and_grads(&actor, &mb, &log_std, &c).0;
                actor.params_mut()[p] = orig - h;
                let lm = loss_and_grads(&actor, &mb, &log_std, &c).0;
                actor.params_mut()[p] = orig;
                let fd = (lp - lm) / (2.0 * h as f64);
                assert!(
                    (grads[p] as f64 - fd).abs() <= tol,
                    "caps_fraction {caps_fraction}: parameter {p}: {} vs {fd}",
                    grads[p]
                );
            }
            for j in 0..ACT {
                let orig = log_std[j];
                log_std[j] = orig + h;
                let lp = loss_and_grads(&actor, &mb, &log_std, &c).0;
                log_std[j] = orig - h;
                let lm = loss_and_grads(&actor, &mb, &log_std, &c).0;
                log_std[j] = orig;
                let fd = (lp - lm) / (2.0 * h as f64);
                assert!(
                    (g_log_std[j] as f64 - fd).abs() <= tol_ls,
                    "caps_fraction {caps_fraction}: log σ {j}: {} vs {fd}",
                    g_log_std[j]
                );
            }
        }
    }

    /// With a quarter of the rows, the CAPS part of the loss is the mean
    /// over exactly those rows: the CAPS loss changes when a row outside
    /// the subset changes only through the surrogate, never through CAPS.
    #[test]
    fn caps_on_a_fraction_sees_only_its_rows() {
        let c = PpoConfig {
            caps_fraction: 0.25,
            chunk_rows: 16,
            ..PpoConfig::default()
        };
        let actor = Mlp::<f32>::new(c.actor_shape(), 3);
        let log_std = vec![-0.5f32; ACT];
        let mut mb = minibatch(&actor, &log_std, 32, 4);
        let caps_of = |mb: &Minibatch| {
            let mut chunks = ChunkedGrads::new(c.chunk_rows);
            let mut grads = actor.zero_grads();
            let objective = ActorLoss::new(mb, &log_std, &c, c.chunk_rows);
            chunks.compute(&actor, 32, &mut grads, |mlp, rows, slot| {
                objective.chunk(mlp, rows, slot)
            });
            chunks
                .last_slots()
                .iter()
                .map(|s| s.scratch[ACT + 3] as f64)
                .sum::<f64>()
        };
        let before = caps_of(&mb);
        assert!(before > 0.0);
        // Row 10 of chunk 0 (rows 0..16) is past its 4 CAPS rows.
        for j in 0..OBS {
            mb.next_obs[10 * OBS + j] += 1.0;
        }
        assert_eq!(caps_of(&mb), before);
        // Row 2 is one of them.
        for j in 0..OBS {
            mb.next_obs[2 * OBS + j] += 1.0;
        }
        assert_ne!(caps_of(&mb), before);
    }
}
