//! Thousands of vehicles of one airframe stepped together for PPO.
//!
//! One step, for every environment: the action (a box command in
//! [−1, 1]⁶, already squashed) → the frozen allocation net (one batched
//! forward pass) → thrusts `u_min + range · clamp(y, 0, 1)` → the batched
//! plant (rayon over blocks of four vehicles) → reward on the true state →
//! crash / timeout check → automatic reset → the next observation
//! (`[p_e, v, R6D, ω]`, with sensor noise in high fidelity).
//!
//! Crash rule ([`CrashRule`]): an episode ends as a crash (terminal, no
//! bootstrap) when the state is non-finite, `‖p − p_ref‖ > max_position_error`,
//! `‖v‖ > max_speed` or `‖ω‖ > max_body_rate`. It ends as a timeout
//! (truncated: the learner bootstraps from the final observation) after
//! `episode_steps` steps. A reset draws a fresh initial state
//! ([`InitDistribution`]) with the motors at their hover thrust. The first
//! episodes start at random steps (`stagger`), so timeouts do not all fall in
//! the same step.
//!
//! Domain randomization ([`DomainRandomization`]): the environments are split
//! into shards of equal size, each with its own airframe drawn once at
//! construction (mass, inertia, thrust coefficient and motor time constant
//! scaled by `1 + δ`, δ uniform in ±the given fraction). A thrust-coefficient
//! scale `k` multiplies every commanded thrust and the rotor's bounds: the
//! controller and the allocation net do not know it.
//!
//! Deterministic for a seed: the random draws (resets, noise) are serial in
//! environment order; only the plant step runs on rayon, and it is
//! bit-identical for any thread count.

use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wrenchpilot::Airframe;
use wrenchpilot::allocation::Flyability;
use wrenchpilot::policy::{OBSERVATION_WIDTH, ObservationFrame, OnnxNet};

use super::reward::{RewardInputs, RewardWeights};
use crate::nn::{Activation, Mlp, MlpShape, Workspace};
use crate::plant::{
    BatchPlant, CommandDelay, Fidelity, PlantConfig, PlantError, RigidBodyState, SensorNoise,
    VehicleState,
};

/// Width of an action (a box command).
pub const ACTION_WIDTH: usize = 6;

/// Mixed into the seed of the command delays' draws (their own stream).
const DELAY_SEED: u64 = 0x6465_6c61_7973;

/// Initial-state distribution; each component uniform in ±the value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitDistribution {
    /// Position offset per axis, m (default 2).
    pub position: f64,
    /// Roll and pitch each, rad (default 60°).
    pub attitude: f64,
    /// Yaw relative to the set-point's heading (east, yaw 0), rad (default
    /// 60°): the heading error a controller starts with. With the `heading`
    /// observation the absolute heading does not change what the
    /// controller sees, so this covers every heading; a `world`
    /// observation sees the absolute heading and wants the full circle
    /// ([`InitDistribution::for_frame`]).
    pub yaw: f64,
    /// Velocity per axis, m/s (default 1).
    pub velocity: f64,
    /// Body rate per axis, rad/s (default 1).
    pub body_rates: f64,
}

impl Default for InitDistribution {
    fn default() -> Self {
        InitDistribution {
            position: 2.0,
            attitude: 60f64.to_radians(),
            yaw: 60f64.to_radians(),
            velocity: 1.0,
            body_rates: 1.0,
        }
    }
}

impl InitDistribution {
    /// The default for a controller observing in `frame`: a heading error
    /// of ±60° for `heading` (every absolute heading is the same to it),
    /// the full circle of yaw for `world` (DESIGN.md §7).
    pub fn for_frame(frame: ObservationFrame) -> Self {
        let yaw = match frame {
            ObservationFrame::Heading => 60f64.to_radians(),
            ObservationFrame::World => std::f64::consts::PI,
        };
        InitDistribution {
            yaw,
            ..InitDistribution::default()
        }
    }

    /// One draw.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> VehicleState {
        let mut u = |s: f64| {
            if s > 0.0 {
                rng.random_range(-s..=s)
            } else {
                0.0
            }
        };
        let position = Vector3::new(u(self.position), u(self.position), u(self.position));
        let (roll, pitch, yaw) = (u(self.attitude), u(self.attitude), u(self.yaw));
        let velocity = Vector3::new(u(self.velocity), u(self.velocity), u(self.velocity));
        let body_rates = Vector3::new(u(self.body_rates), u(self.body_rates), u(self.body_rates));
        VehicleState {
            position,
            velocity,
            attitude: UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            body_rates,
        }
    }
}

/// When an episode ends as a crash.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrashRule {
    /// m (default 5).
    pub max_position_error: f64,
    /// m/s (default 15).
    pub max_speed: f64,
    /// rad/s (default 35).
    pub max_body_rate: f64,
}

impl Default for CrashRule {
    fn default() -> Self {
        CrashRule {
            max_position_error: 5.0,
            max_speed: 15.0,
            max_body_rate: 35.0,
        }
    }
}

/// Which limit of a [`CrashRule`] a state broke.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CrashKind {
    /// A state component is NaN or infinite.
    NotFinite,
    /// Beyond `max_position_error`.
    Position,
    /// Faster than `max_speed`.
    Speed,
    /// Turning faster than `max_body_rate`.
    BodyRate,
}

impl CrashKind {
    /// Its name in reports (`eval --csv`).
    pub fn name(self) -> &'static str {
        match self {
            CrashKind::NotFinite => "not_finite",
            CrashKind::Position => "position",
            CrashKind::Speed => "speed",
            CrashKind::BodyRate => "body_rate",
        }
    }
}

impl CrashRule {
    /// Whether `state` at position error `pe` is a crash.
    pub fn crashed(&self, state: &VehicleState, pe: &Vector3<f64>) -> bool {
        self.violation(state, pe).is_some()
    }

    /// The first limit `state` at position error `pe` breaks, in the order
    /// of [`CrashKind`]; `None` when it is no crash.
    pub fn violation(&self, state: &VehicleState, pe: &Vector3<f64>) -> Option<CrashKind> {
        if !state.is_finite() {
            Some(CrashKind::NotFinite)
        } else if pe.norm() > self.max_position_error {
            Some(CrashKind::Position)
        } else if state.velocity.norm() > self.max_speed {
            Some(CrashKind::Speed)
        } else if state.body_rates.norm() > self.max_body_rate {
            Some(CrashKind::BodyRate)
        } else {
            None
        }
    }
}

/// Relative spreads of the randomized parameters (each `δ` uniform in ±).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DomainRandomization {
    /// Mass (default 0.1).
    pub mass: f64,
    /// Inertia (default 0.1).
    pub inertia: f64,
    /// Thrust coefficient (default 0.05).
    pub thrust_coeff: f64,
    /// Motor time constant (default 0.2).
    pub time_constant: f64,
    /// Number of shards (distinct airframes; default 8).
    pub shards: usize,
    /// Longest transport delay of the motor commands, s: each episode
    /// draws its delay uniformly in `[0, this]` ([`CommandDelay`]), so the
    /// policy learns to fly with the latency a companion computer's link,
    /// the autopilot and the ESCs add (default 0: none). Drawn from a
    /// stream of its own: the initial states are those without it.
    pub command_delay_max_s: f64,
}

impl Default for DomainRandomization {
    fn default() -> Self {
        DomainRandomization {
            mass: 0.1,
            inertia: 0.1,
            thrust_coeff: 0.05,
            time_constant: 0.2,
            shards: 8,
            command_delay_max_s: 0.0,
        }
    }
}

/// Everything an environment batch is made from.
#[derive(Clone, Debug)]
pub struct EnvConfig {
    /// Environments (≥ 1).
    pub n_envs: usize,
    /// Plant fidelity.
    pub fidelity: Fidelity,
    /// Physics step = control period, s (default 0.01).
    pub dt: f64,
    /// Steps before a timeout (default 500 = 5 s).
    pub episode_steps: usize,
    /// Initial states.
    pub init: InitDistribution,
    /// Frame of the controller's observation (default `heading`).
    pub observation: ObservationFrame,
    /// Crash rule.
    pub crash: CrashRule,
    /// Reward weights.
    pub reward: RewardWeights,
    /// Domain randomization (none by default).
    pub randomization: Option<DomainRandomization>,
    /// Sensor noise σ (used in high fidelity).
    pub sensor_noise: SensorNoise,
    /// Seed of resets, noise and randomization.
    pub seed: u64,
    /// Start the first episodes at random steps in `[0, episode_steps)`, so
    /// that timeouts are spread over time (default on). Without it every
    /// environment that does not crash times out in the same step, and each
    /// PPO iteration sees all of them at the same phase of their episode.
    pub stagger: bool,
}

impl EnvConfig {
    /// Defaults for `n_envs` environments.
    pub fn new(n_envs: usize, fidelity: Fidelity, reward: RewardWeights, seed: u64) -> Self {
        EnvConfig {
            n_envs,
            fidelity,
            dt: 0.01,
            episode_steps: 500,
            init: InitDistribution::default(),
            observation: ObservationFrame::default(),
            crash: CrashRule::default(),
            reward,
            randomization: None,
            sensor_noise: SensorNoise::default(),
            seed,
            stagger: true,
        }
    }
}

/// Why an environment batch could not be built or stepped.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The plant refused the airframe, the configuration or a step.
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// The allocation net is not usable here.
    #[error("allocation net {path}: {message}")]
    AllocationNet {
        /// Its file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The airframe cannot hover.
    #[error("airframe `{name}`: {message}")]
    Airframe {
        /// Its name.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// Bad configuration.
    #[error("environment: {0}")]
    Config(String),
}

/// The frozen allocation net as a batched MLP: box command → thrust
/// normalized to [0, 1].
#[derive(Clone, Debug)]
pub struct FrozenAllocation {
    mlp: Mlp<f32>,
}

impl FrozenAllocation {
    /// From a loaded ONNX net (it must run on the dense engine: its layers
    /// are then exactly what tract computes).
    pub fn from_onnx(net: &OnnxNet) -> Result<Self, EnvError> {
        let err = |message: String| EnvError::AllocationNet {
            path: net.path().display().to_string(),
            message,
        };
        let layers = net
            .dense_layers()
            .ok_or_else(|| err("not a chain of dense layers".into()))?;
        let mut specs = Vec::new();
        let mut params = Vec::new();
        for l in layers {
            let act = Activation::try_from(l.activation).map_err(err)?;
            specs.push((l.outputs, act));
            params.extend_from_slice(&l.weight);
            params.extend_from_slice(&l.bias);
        }
        let shape = MlpShape::new(layers[0].inputs, specs);
        let mlp = Mlp::from_params(shape, params).map_err(|e| err(e.to_string()))?;
        Ok(FrozenAllocation { mlp })
    }

    /// The net.
    pub fn mlp(&self) -> &Mlp<f32> {
        &self.mlp
    }
}

/// One shard: a plant batch with its own (possibly randomized) airframe.
#[derive(Clone, Debug)]
struct Shard {
    plant: BatchPlant,
    /// First environment index.
    start: usize,
    /// Commanded-thrust scale (thrust-coefficient randomization).
    gain: f64,
    /// Motor thrusts a reset starts from: hover × gain, N.
    hover: Vec<f64>,
}

/// What one step produced, per environment.
#[derive(Clone, Debug, Default)]
pub struct StepResult {
    /// Reward of the transition.
    pub reward: Vec<f32>,
    /// The episode ended in a crash (terminal).
    pub terminated: Vec<bool>,
    /// The episode ended by timeout (bootstrap from `final_obs`).
    pub truncated: Vec<bool>,
    /// For ended episodes, the observation before the reset (`n × 15`).
    pub final_obs: Vec<f32>,
    /// Returns of the episodes that ended in this step.
    pub finished_returns: Vec<f64>,
    /// Of the episodes that ended, how many ended by timeout within 0.1 m
    /// of the target.
    pub finished_successes: usize,
}

/// The observation of a vehicle holding the set-point at the origin with
/// heading `yaw_ref` (rad ENU; training holds 0, east), in `frame`: what
/// training and `eval` feed the controller.
pub fn observe_set_point(
    frame: ObservationFrame,
    state: &VehicleState,
    yaw_ref: f64,
) -> [f32; OBSERVATION_WIDTH] {
    frame.observe(
        &state.position,
        &state.velocity,
        &state.attitude,
        &state.body_rates,
        &Vector3::zeros(),
        &Vector3::zeros(),
        yaw_ref,
    )
}

/// The evolving part of a [`VecEnv`] (see [`VecEnv::snapshot`]).
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSnapshot {
    /// `n_envs × (13 + rotors)`: p, v, q `[w x y z]`, ω, rotor thrusts.
    pub state: Vec<f64>,
    /// Episode steps.
    pub steps: Vec<u32>,
    /// Episode returns so far.
    pub episode_return: Vec<f64>,
    /// Current observations.
    pub obs: Vec<f32>,
}

/// Success radius at the end of an episode, m.
pub const SUCCESS_RADIUS: f64 = 0.1;

/// The batch of environments.
pub struct VecEnv {
    config: EnvConfig,
    shards: Vec<Shard>,
    alloc: FrozenAllocation,
    alloc_ws: Workspace<f32>,
    rotors: usize,
    thrust_min: Vec<f64>,
    thrust_range: Vec<f64>,
    /// Hover thrust per rotor, normalized to the range.
    hover_norm: Vec<f64>,
    thrusts: Vec<f64>,
    /// Per-shard commands (reused).
    shard_cmds: Vec<Vec<f64>>,
    obs: Vec<f32>,
    steps: Vec<u32>,
    episode_return: Vec<f64>,
    rng: StdRng,
    /// Per environment, its commands on their way to the motors (empty
    /// without a command delay).
    delays: Vec<CommandDelay>,
    /// The delays' draws.
    delay_rng: StdRng,
    result: StepResult,
    deviation: Vec<f64>,
    /// Per environment, the allocation net's thrusts beyond their bounds
    /// on the last step, summed over rotors (fractions of the range).
    saturation: Vec<f64>,
}

impl VecEnv {
    /// Builds the batch for `airframe` with its frozen allocation net, and
    /// resets every environment.
    pub fn new(
        airframe: &Airframe,
        alloc: FrozenAllocation,
        config: EnvConfig,
    ) -> Result<Self, EnvError> {
        if config.n_envs == 0 || config.episode_steps == 0 {
            return Err(EnvError::Config(
                "n_envs and episode_steps must be positive".into(),
            ));
        }
        let n = airframe.rotor_count();
        if alloc.mlp.inputs() != ACTION_WIDTH || alloc.mlp.outputs() != n {
            return Err(EnvError::AllocationNet {
                path: "<frozen>".into(),
                message: format!(
                    "maps {} → {}, expected 6 → {n}",
                    alloc.mlp.inputs(),
                    alloc.mlp.outputs()
                ),
            });
        }
        let fly = Flyability::of(airframe).map_err(|e| EnvError::Airframe {
            name: airframe.name.clone(),
            message: e.to_string(),
        })?;
        let thrust_min: Vec<f64> = airframe.rotors.iter().map(|r| r.thrust_min).collect();
        let thrust_range: Vec<f64> = airframe.rotors.iter().map(|r| r.thrust_range()).collect();
        let hover_norm: Vec<f64> = (0..n)
            .map(|i| (fly.hover_thrust[i] - thrust_min[i]) / thrust_range[i])
            .collect();
        let mut rng = StdRng::seed_from_u64(config.seed);
        let shards_n = config
            .randomization
            .map_or(1, |r| r.shards.max(1))
            .min(config.n_envs);
        let per = config.n_envs.div_ceil(shards_n);
        let mut shards = Vec::new();
        let mut start = 0;
        while start < config.n_envs {
            let count = per.min(config.n_envs - start);
            let (af, gain) = match config.randomization {
                Some(dr) => randomized(airframe, &dr, &mut rng),
                None => (airframe.clone(), 1.0),
            };
            let plant_cfg = PlantConfig {
                fidelity: config.fidelity,
                dt: config.dt,
                seed: config.seed,
                sensor_noise: config.sensor_noise,
            };
            shards.push(Shard {
                plant: BatchPlant::new(&af, plant_cfg, count)?,
                start,
                gain,
                hover: fly.hover_thrust.iter().map(|u| u * gain).collect(),
            });
            start += count;
        }
        let n_envs = config.n_envs;
        let delay_max = config.randomization.map_or(0.0, |r| r.command_delay_max_s);
        let delays = if delay_max > 0.0 {
            let line = CommandDelay::new(n, delay_max, config.dt)?;
            vec![line; n_envs]
        } else {
            Vec::new()
        };
        let shard_cmds = shards
            .iter()
            .map(|s| vec![0.0; s.plant.n_envs() * n])
            .collect();
        let mut env = VecEnv {
            alloc_ws: alloc.mlp.workspace(n_envs),
            alloc,
            rotors: n,
            thrust_min,
            thrust_range,
            hover_norm,
            thrusts: vec![0.0; n_envs * n],
            shard_cmds,
            obs: vec![0.0; n_envs * OBSERVATION_WIDTH],
            steps: vec![0; n_envs],
            episode_return: vec![0.0; n_envs],
            rng,
            delays,
            delay_rng: StdRng::seed_from_u64(config.seed ^ DELAY_SEED),
            result: StepResult {
                reward: vec![0.0; n_envs],
                terminated: vec![false; n_envs],
                truncated: vec![false; n_envs],
                final_obs: vec![0.0; n_envs * OBSERVATION_WIDTH],
                finished_returns: Vec::new(),
                finished_successes: 0,
            },
            deviation: vec![0.0; n],
            saturation: vec![0.0; n_envs],
            shards,
            config,
        };
        for e in 0..n_envs {
            env.reset_env(e)?;
            if env.config.stagger {
                env.steps[e] = env.rng.random_range(0..env.config.episode_steps) as u32;
            }
        }
        Ok(env)
    }

    /// Number of environments.
    pub fn n_envs(&self) -> usize {
        self.config.n_envs
    }

    /// Rotors per vehicle.
    pub fn rotor_count(&self) -> usize {
        self.rotors
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// Current observations, `n_envs × 15`.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Steps taken in each environment's current episode.
    pub fn episode_steps(&self) -> &[u32] {
        &self.steps
    }

    /// The true state of environment `e`.
    pub fn state(&self, e: usize) -> Result<VehicleState, EnvError> {
        let (shard, local) = self.locate(e);
        Ok(self.shards[shard].plant.state(local)?)
    }

    /// Reseeds the generator of resets and sensor noise (the trainer does it
    /// at every iteration from the run's seed, so a resumed run draws the
    /// same numbers without saving generator state).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = StdRng::seed_from_u64(seed);
    }

    /// Everything that evolves per environment, for a checkpoint: per
    /// environment the rigid-body state (p, v, q `[w x y z]`, ω), the actual
    /// rotor thrusts, the episode step and the episode return.
    pub fn snapshot(&self) -> Result<EnvSnapshot, EnvError> {
        let n_envs = self.config.n_envs;
        let mut state = Vec::with_capacity(n_envs * (13 + self.rotors));
        for e in 0..n_envs {
            let (shard, local) = self.locate(e);
            let s = self.shards[shard].plant.state(local)?;
            state.extend(s.position.iter().chain(&s.velocity));
            state.extend(s.quaternion_wxyz());
            state.extend(s.body_rates.iter());
            state.extend(self.shards[shard].plant.rotor_thrusts(local)?);
        }
        Ok(EnvSnapshot {
            state,
            steps: self.steps.clone(),
            episode_return: self.episode_return.clone(),
            obs: self.obs.clone(),
        })
    }

    /// Puts every environment back where [`VecEnv::snapshot`] found it
    /// (with a command delay, bit for bit only without one: the commands
    /// in flight are not in the snapshot).
    pub fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), EnvError> {
        let n_envs = self.config.n_envs;
        let stride = 13 + self.rotors;
        if snap.state.len() != n_envs * stride
            || snap.steps.len() != n_envs
            || snap.episode_return.len() != n_envs
            || snap.obs.len() != self.obs.len()
        {
            return Err(EnvError::Config(format!(
                "snapshot is for another batch ({} values for {n_envs} environments of {} rotors)",
                snap.state.len(),
                self.rotors
            )));
        }
        for e in 0..n_envs {
            let x = &snap.state[e * stride..(e + 1) * stride];
            let state = RigidBodyState {
                p: [x[0], x[1], x[2]],
                v: [x[3], x[4], x[5]],
                q: [x[6], x[7], x[8], x[9]],
                w: [x[10], x[11], x[12]],
            };
            let (shard, local) = self.locate(e);
            self.shards[shard]
                .plant
                .restore_exact(local, &state, &x[13..])?;
            // Not in a snapshot: the commands in flight. The line restarts
            // full of the restored thrusts, as after a reset.
            if let Some(line) = self.delays.get_mut(e) {
                line.refill(&x[13..]);
            }
        }
        self.steps.copy_from_slice(&snap.steps);
        self.episode_return.copy_from_slice(&snap.episode_return);
        self.obs.copy_from_slice(&snap.obs);
        Ok(())
    }

    /// Commanded thrusts of the last step, `n_envs × rotors`, N.
    pub fn thrusts(&self) -> &[f64] {
        &self.thrusts
    }

    fn locate(&self, e: usize) -> (usize, usize) {
        let per = self.shards[0].plant.n_envs();
        (e / per, e % per)
    }

    /// Puts environment `e` in a fresh initial state (motors at hover) and
    /// writes its observation.
    pub fn reset_env(&mut self, e: usize) -> Result<(), EnvError> {
        let state = self.config.init.sample(&mut self.rng);
        self.set_state(e, state)
    }

    /// Puts environment `e` in `state` (motors at hover) and writes its
    /// observation; starts a new episode.
    pub fn set_state(&mut self, e: usize, state: VehicleState) -> Result<(), EnvError> {
        let (shard, local) = self.locate(e);
        let shard = &mut self.shards[shard];
        shard.plant.reset_with_thrusts(local, state, &shard.hover)?;
        if let Some(line) = self.delays.get_mut(e) {
            let max = self
                .config
                .randomization
                .map_or(0.0, |r| r.command_delay_max_s);
            let d = self.delay_rng.random_range(0.0..=max);
            line.reset(d, self.config.dt, &shard.hover);
        }
        self.steps[e] = 0;
        self.episode_return[e] = 0.0;
        self.write_obs(e, &state);
        Ok(())
    }

    fn write_obs(&mut self, e: usize, state: &VehicleState) {
        let seen = if self.config.fidelity.sensor_noise() {
            self.config.sensor_noise.apply(state, &mut self.rng)
        } else {
            *state
        };
        let o = observe_set_point(self.config.observation, &seen, 0.0);
        self.obs[e * OBSERVATION_WIDTH..(e + 1) * OBSERVATION_WIDTH].copy_from_slice(&o);
    }

    /// Advances every environment by one control period with `actions`
    /// (`n_envs × 6`, each in [−1, 1]; clamped), resetting the ones whose
    /// episode ended. Returns the per-environment result; the new
    /// observations are [`VecEnv::observations`].
    pub fn step(&mut self, actions: &[f32]) -> Result<&StepResult, EnvError> {
        let n_envs = self.config.n_envs;
        let n = self.rotors;
        if actions.len() != n_envs * ACTION_WIDTH {
            return Err(EnvError::Config(format!(
                "{} action values, expected {}",
                actions.len(),
                n_envs * ACTION_WIDTH
            )));
        }
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::Config(format!(
                "action[{k}] = {} is not finite",
                actions[k]
            )));
        }
        let y = self.alloc.mlp.forward(actions, &mut self.alloc_ws);
        for e in 0..n_envs {
            let mut beyond = 0.0;
            for i in 0..n {
                let raw = y[e * n + i] as f64;
                let yn = raw.clamp(0.0, 1.0);
                beyond += (raw - yn).abs();
                self.thrusts[e * n + i] = self.thrust_min[i] + self.thrust_range[i] * yn;
            }
            self.saturation[e] = beyond;
        }
        for (shard, cmds) in self.shards.iter_mut().zip(&mut self.shard_cmds) {
            let start = shard.start * n;
            for (c, u) in cmds.iter_mut().zip(&self.thrusts[start..]) {
                *c = u * shard.gain;
            }
            let lines = self.delays.iter_mut().skip(shard.start);
            for (line, cmd) in lines.zip(cmds.chunks_mut(n)) {
                line.apply(cmd);
            }
            shard.plant.step(cmds)?;
        }
        self.result.finished_returns.clear();
        self.result.finished_successes = 0;
        for e in 0..n_envs {
            let (shard, local) = self.locate(e);
            let state = self.shards[shard].plant.state(local)?;
            let pe = state.position;
            for i in 0..n {
                self.deviation[i] = (self.thrusts[e * n + i] - self.thrust_min[i])
                    / self.thrust_range[i]
                    - self.hover_norm[i];
            }
            let crashed = self.config.crash.crashed(&state, &pe);
            let mut r = if state.is_finite() {
                let q = state.quaternion_wxyz();
                self.config.reward.reward(&RewardInputs {
                    position_error: pe.into(),
                    velocity: state.velocity.into(),
                    body_rates: state.body_rates.into(),
                    attitude: q,
                    thrust_deviation: &self.deviation,
                })
            } else {
                0.0
            };
            if crashed {
                r -= self.config.reward.crash_penalty;
            }
            r -= self.config.reward.saturation_penalty * self.saturation[e];
            self.steps[e] += 1;
            self.episode_return[e] += r;
            self.result.reward[e] = r as f32;
            let timeout = !crashed && self.steps[e] as usize >= self.config.episode_steps;
            self.result.terminated[e] = crashed;
            self.result.truncated[e] = timeout;
            if crashed || timeout {
                if state.is_finite() {
                    self.write_obs(e, &state);
                }
                let (src, dst) = (
                    &self.obs[e * OBSERVATION_WIDTH..(e + 1) * OBSERVATION_WIDTH],
                    e * OBSERVATION_WIDTH,
                );
                let src: [f32; OBSERVATION_WIDTH] = src.try_into().expect("observation width");
                self.result.final_obs[dst..dst + OBSERVATION_WIDTH].copy_from_slice(&src);
                self.result.finished_returns.push(self.episode_return[e]);
                if timeout && pe.norm() <= SUCCESS_RADIUS {
                    self.result.finished_successes += 1;
                }
                self.reset_env(e)?;
            } else {
                self.write_obs(e, &state);
            }
        }
        Ok(&self.result)
    }
}

/// A copy of `airframe` with randomized mass, inertia, thrust bounds and
/// motor time constant, and the thrust-coefficient scale.
fn randomized(airframe: &Airframe, dr: &DomainRandomization, rng: &mut StdRng) -> (Airframe, f64) {
    let mut scale = |spread: f64| {
        if spread > 0.0 {
            1.0 + rng.random_range(-spread..=spread)
        } else {
            1.0
        }
    };
    let mut af = airframe.clone();
    let m = scale(dr.mass);
    let j = scale(dr.inertia);
    let k = scale(dr.thrust_coeff);
    let tau = scale(dr.time_constant);
    af.mass *= m;
    af.inertia *= j;
    af.inertia_point_mass *= j;
    for r in &mut af.rotors {
        r.time_constant *= tau;
        r.thrust_min *= k;
        r.thrust_max *= k;
        r.thrust_coeff *= k;
    }
    (af, k)
}
