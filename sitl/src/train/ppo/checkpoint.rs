//! The PPO checkpoint: one directory holding
//!
//! - `actor.safetensors` + `actor.toml` and `critic.safetensors` +
//!   `critic.toml`: the nets with their Adam moments (the MLP checkpoint
//!   format of [`crate::nn::checkpoint`]);
//! - `ppo.toml`: hyper-parameters, seed, log σ and its Adam state,
//!   observation and return statistics, counters, the learning curve;
//! - `env.safetensors`: the environments' evolving state (vehicles, motor
//!   thrusts, episode steps and returns, observations, discounted returns),
//!   so that `--resume` continues bit for bit.
//!
//! A library entry is such a directory: `--init-from` takes its actor,
//! critic, Adam moments and statistics (Algorithm 1) and ignores the rest.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::env::EnvSnapshot;
pub use crate::nn::CheckpointError;
use crate::nn::{AdamState, CheckpointMeta, checkpoint as mlp_checkpoint};

use super::normalizer::RunningStats;
use super::trainer::{CurvePoint, Learner, PpoConfig};
use crate::nn::Adam;

/// Version of `ppo.toml`.
pub const PPO_CHECKPOINT_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PpoFile {
    format_version: u32,
    created_by: String,
    seed: u64,
    iteration: u64,
    env_steps: u64,
    config: PpoConfig,
    log_std: Vec<f32>,
    adam_log_std: AdamState<f32>,
    obs_stats: RunningStats,
    ret_stats: RunningStats,
    #[serde(default)]
    curve: Vec<CurvePointRow>,
}

/// A curve point with NaN written as absent (TOML has NaN, but keeping the
/// file readable by every TOML reader is nicer).
#[derive(Serialize, Deserialize)]
struct CurvePointRow {
    iteration: u64,
    env_steps: u64,
    mean_return: Option<f64>,
    success_rate: Option<f64>,
    #[serde(default)]
    det_success: Option<f64>,
    episodes: u64,
    mean_reward: f64,
    lr_actor: f64,
    kl: f64,
    wall_s: f64,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

impl From<&CurvePoint> for CurvePointRow {
    fn from(p: &CurvePoint) -> Self {
        CurvePointRow {
            iteration: p.iteration,
            env_steps: p.env_steps,
            mean_return: finite(p.mean_return),
            success_rate: finite(p.success_rate),
            det_success: finite(p.det_success),
            episodes: p.episodes,
            mean_reward: p.mean_reward,
            lr_actor: p.lr_actor,
            kl: p.kl,
            wall_s: p.wall_s,
        }
    }
}

impl From<&CurvePointRow> for CurvePoint {
    fn from(p: &CurvePointRow) -> Self {
        CurvePoint {
            iteration: p.iteration,
            env_steps: p.env_steps,
            mean_return: p.mean_return.unwrap_or(f64::NAN),
            success_rate: p.success_rate.unwrap_or(f64::NAN),
            det_success: p.det_success.unwrap_or(f64::NAN),
            episodes: p.episodes,
            mean_reward: p.mean_reward,
            lr_actor: p.lr_actor,
            kl: p.kl,
            wall_s: p.wall_s,
        }
    }
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `learner` (and the environments, if given) to `dir`.
pub fn save(
    dir: &Path,
    learner: &Learner,
    env: Option<&EnvSnapshot>,
    provenance: &toml::Table,
) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut meta = CheckpointMeta::new(learner.seed);
    meta.step = learner.iteration;
    meta.provenance = provenance.clone();
    mlp_checkpoint::save(
        dir,
        "actor",
        &learner.actor,
        Some(&learner.adam_actor),
        &meta,
    )?;
    mlp_checkpoint::save(
        dir,
        "critic",
        &learner.critic,
        Some(&learner.adam_critic),
        &meta,
    )?;
    let file = PpoFile {
        format_version: PPO_CHECKPOINT_VERSION,
        created_by: meta.created_by.clone(),
        seed: learner.seed,
        iteration: learner.iteration,
        env_steps: learner.env_steps,
        config: learner.config.clone(),
        log_std: learner.log_std.clone(),
        adam_log_std: learner.adam_log_std.state(),
        obs_stats: learner.obs_stats.clone(),
        ret_stats: learner.ret_stats.clone(),
        curve: learner.curve.iter().map(CurvePointRow::from).collect(),
    };
    let path = dir.join("ppo.toml");
    let text = toml::to_string(&file).map_err(|e| CheckpointError::Unwritable {
        path: path.clone(),
        message: e.to_string(),
    })?;
    std::fs::write(&path, text).map_err(io(&path))?;
    let env_path = dir.join("env.safetensors");
    let mut blobs: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    let f64s = |v: &[f64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    blobs.push((
        "disc_return",
        Dtype::F64,
        vec![learner.disc_return.len()],
        f64s(&learner.disc_return),
    ));
    if let Some(s) = env {
        blobs.push(("state", Dtype::F64, vec![s.state.len()], f64s(&s.state)));
        blobs.push((
            "episode_return",
            Dtype::F64,
            vec![s.episode_return.len()],
            f64s(&s.episode_return),
        ));
        blobs.push((
            "steps",
            Dtype::U32,
            vec![s.steps.len()],
            s.steps.iter().flat_map(|x| x.to_le_bytes()).collect(),
        ));
        blobs.push((
            "obs",
            Dtype::F32,
            vec![s.obs.len()],
            s.obs.iter().flat_map(|x| x.to_le_bytes()).collect(),
        ));
    }
    let st_err = |e: &dyn std::fmt::Display| CheckpointError::SafeTensors {
        path: env_path.clone(),
        message: e.to_string(),
    };
    let views = blobs
        .iter()
        .map(|(n, dt, shape, bytes)| {
            TensorView::new(*dt, shape.clone(), bytes).map(|v| (n.to_string(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| st_err(&e))?;
    let mut info = HashMap::new();
    info.insert("format".to_string(), "wrenchpilot-ppo-env".to_string());
    let bytes = safetensors::serialize(views, Some(info)).map_err(|e| st_err(&e))?;
    std::fs::write(&env_path, bytes).map_err(io(&env_path))
}

/// The `[provenance]` table of a checkpoint's actor (airframe, fidelity,
/// reward, allocation, observation frame, …).
pub fn provenance(dir: &Path) -> Result<toml::Table, CheckpointError> {
    let path = dir.join("actor.toml");
    let text = wrenchpilot::files::read_bounded_string(&path, wrenchpilot::files::TEXT_FILE_LIMIT)
        .map_err(io(&path))?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| CheckpointError::Toml {
        path: path.clone(),
        message: e.to_string(),
    })?;
    Ok(table
        .get("provenance")
        .and_then(|v| v.as_table())
        .cloned()
        .unwrap_or_default())
}

/// Reads a checkpoint; the actor and critic must have the shapes of
/// `expected` (a different shape is a [`CheckpointError::ShapeMismatch`]
/// naming the net). Returns the learner and the environments' snapshot if
/// one was saved.
pub fn load(
    dir: &Path,
    expected: &PpoConfig,
) -> Result<(Learner, Option<EnvSnapshot>), CheckpointError> {
    let (actor, adam_actor, _) =
        mlp_checkpoint::load::<f32>(dir, "actor", Some(&expected.actor_shape()))?;
    let (critic, adam_critic, _) =
        mlp_checkpoint::load::<f32>(dir, "critic", Some(&expected.critic_shape()))?;
    let path = dir.join("ppo.toml");
    let text = wrenchpilot::files::read_bounded_string(&path, wrenchpilot::files::TEXT_FILE_LIMIT)
        .map_err(io(&path))?;
    let file: PpoFile = toml::from_str(&text).map_err(|e| CheckpointError::Toml {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if file.format_version != PPO_CHECKPOINT_VERSION {
        return Err(CheckpointError::FormatVersion {
            path,
            found: file.format_version,
            supported: PPO_CHECKPOINT_VERSION,
        });
    }
    let missing = |what: &str| CheckpointError::Toml {
        path: dir.join(format!("{what}.toml")),
        message: "no Adam state saved".into(),
    };
    let adam_actor = adam_actor.ok_or_else(|| missing("actor"))?;
    let adam_critic = adam_critic.ok_or_else(|| missing("critic"))?;
    if file.log_std.len() != expected.actor_shape().outputs()
        || file.obs_stats.dims() != expected.actor_shape().inputs
    {
        return Err(CheckpointError::Toml {
            path,
            message: format!(
                "log_std has {} entries and obs_stats {} dims, the actor {} → {}",
                file.log_std.len(),
                file.obs_stats.dims(),
                expected.actor_shape().inputs,
                expected.actor_shape().outputs()
            ),
        });
    }
    // The environments' state is optional: a library entry keeps only the
    // learner (`--init-from` needs nothing else; `--resume` does).
    let env_path = dir.join("env.safetensors");
    let (disc_return, snapshot) = if env_path.exists() {
        read_env(&env_path)?
    } else {
        (Vec::new(), None)
    };
    let learner = Learner {
        config: file.config,
        seed: file.seed,
        actor,
        log_std: file.log_std,
        critic,
        adam_actor,
        adam_log_std: Adam::from_state(file.adam_log_std),
        adam_critic,
        obs_stats: file.obs_stats,
        ret_stats: file.ret_stats,
        disc_return,
        iteration: file.iteration,
        env_steps: file.env_steps,
        curve: file.curve.iter().map(CurvePoint::from).collect(),
    };
    Ok((learner, snapshot))
}

/// Reads `env.safetensors`: the discounted returns and, when saved, the
/// environments' snapshot.
fn read_env(env_path: &Path) -> Result<(Vec<f64>, Option<EnvSnapshot>), CheckpointError> {
    let bytes =
        wrenchpilot::files::read_bounded(env_path, wrenchpilot::files::CHECKPOINT_FILE_LIMIT)
            .map_err(io(env_path))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| CheckpointError::SafeTensors {
        path: env_path.to_path_buf(),
        message: e.to_string(),
    })?;
    let get = |name: &str| -> Option<Vec<u8>> { st.tensor(name).ok().map(|v| v.data().to_vec()) };
    let to_f64 = |b: Vec<u8>| -> Vec<f64> {
        b.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect()
    };
    let disc_return =
        get("disc_return")
            .map(to_f64)
            .ok_or_else(|| CheckpointError::MissingTensor {
                path: env_path.to_path_buf(),
                name: "disc_return".into(),
            })?;
    let snapshot = match (
        get("state"),
        get("episode_return"),
        get("steps"),
        get("obs"),
    ) {
        (Some(state), Some(ret), Some(steps), Some(obs)) => Some(EnvSnapshot {
            state: to_f64(state),
            episode_return: to_f64(ret),
            steps: steps
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect(),
            obs: obs
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect(),
        }),
        _ => None,
    };
    Ok((disc_return, snapshot))
}
