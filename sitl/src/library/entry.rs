//! One library entry (paper §IV-A): an airframe trained from scratch once
//! per seed, as the library trains all of them (low fidelity, position-only
//! reward, the unconstrained allocation net), kept with everything a later
//! jump-start needs. An entry is one directory:
//!
//! ```text
//! DIR/airframe.toml          the airframe, byte for byte
//! DIR/alloc/                 its unconstrained allocation net (exact fit)
//! DIR/seed-S/                per seed: the training's outputs (bundle,
//!                            controller_checkpoint/ with actor, critic,
//!                            every Adam state and the statistics,
//!                            learning_curve.csv/png, validation.csv)
//! DIR/seed-S/seed.toml       that seed's result (written last)
//! DIR/entry.toml             the entry's record (written last of all)
//! ```
//!
//! Training an entry is idempotent: a seed whose `seed.toml` exists is not
//! trained again, and an entry whose `entry.toml` matches the airframe file
//! and the settings is returned as it is, so an interrupted build resumes
//! where it stopped. An entry none of whose seeds reached the goal is
//! recorded as `discarded` (the paper drops airframes that learn in no
//! seed), not left out.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use wrenchpilot::policy::sha256_file;

use crate::env::RewardKind;
use crate::plant::Fidelity;
use crate::train::alloc::{LinearFit, TrainAllocOptions, train_allocation};
use crate::train::ppo::{CurvePoint, ExportIterate, TrainOptions, setup, train, write_outputs};

/// Version of `entry.toml` and `seed.toml`.
pub const ENTRY_FORMAT_VERSION: u32 = 1;
/// The entry's record file.
pub const ENTRY_FILE: &str = "entry.toml";
/// A seed's record file.
pub const SEED_FILE: &str = "seed.toml";

/// How entries are trained (the same for every entry of a library).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EntrySettings {
    /// Seeds, each a run from scratch.
    pub seeds: Vec<u64>,
    /// Interactions at most per run.
    pub max_steps: u64,
    /// The goal: deterministic success (0–1) a run stops at.
    pub target_success: f64,
    /// Interactions a run trains on past the goal, ending with its best
    /// iterate from the goal on (`TrainOptions::past_goal_steps`; 0 in
    /// entries built before it existed: they stopped at the goal).
    #[serde(default)]
    pub past_goal_steps: u64,
    /// Environments.
    pub n_envs: usize,
    /// Labelled wrenches for the allocation net.
    pub alloc_samples: usize,
}

/// Interactions an entry trains on past its goal. An entry that stops the
/// first time it meets the goal sits at its edge: `quad_s1_000` so built,
/// re-initialized on its own airframe, fell from 96 % deterministic
/// success to 0 % before it met the goal again 1.31 M interactions later,
/// and jump-started held-out quad_random in 1.15–1.47 M; trained 3 M past
/// its goal it jump-started quad_random to the goal at the first check
/// (0.16 M) in each of three seeds (README, library).
pub const LIBRARY_PAST_GOAL_STEPS: u64 = 3_000_000;

impl EntrySettings {
    /// The library's settings: 3 seeds, 95 % deterministic success within
    /// 20 M interactions, 1024 environments (the training benchmark's: with
    /// 256, quad_x seed 0 took 18.4 M interactions to 95 %, with 1024 5.4 M).
    pub fn library() -> Self {
        EntrySettings {
            seeds: vec![0, 1, 2],
            max_steps: 20_000_000,
            target_success: 0.95,
            past_goal_steps: LIBRARY_PAST_GOAL_STEPS,
            n_envs: 1024,
            alloc_samples: 20_000,
        }
    }
}

/// One seed's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeedRecord {
    /// Format version.
    pub format_version: u32,
    /// The seed.
    pub seed: u64,
    /// Interactions at which the goal was first met (`None`: not met).
    pub interactions_to_goal: Option<u64>,
    /// Interactions used in all.
    pub interactions: u64,
    /// Why the run stopped.
    pub stopped: String,
    /// Wall time, s.
    pub wall_s: f64,
    /// The best deterministic success measured during the run (`None`:
    /// never measured; it is flown once the stochastic success is half the
    /// goal).
    pub best_det_success: Option<f64>,
}

/// The entry's record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EntryRecord {
    /// Format version.
    pub format_version: u32,
    /// Airframe name.
    pub airframe: String,
    /// SHA-256 of `airframe.toml`.
    pub airframe_sha256: String,
    /// `learned` (some seed met the goal) or `discarded`.
    pub status: String,
    /// How it was trained.
    pub settings: EntrySettings,
    /// Per seed, in the order of `settings.seeds`.
    pub seeds: Vec<SeedRecord>,
    /// Largest error of the allocation net against the expert, fraction of
    /// the thrust range.
    pub allocation_max_error: f64,
    /// What made it: program and version.
    pub provenance: String,
}

impl EntryRecord {
    /// Whether some seed met the goal.
    pub fn learned(&self) -> bool {
        self.status == "learned"
    }

    /// The median interactions to the goal over the seeds (a seed that did
    /// not meet it counts as infinitely many); `None` when most did not.
    pub fn median_interactions(&self) -> Option<u64> {
        let mut v: Vec<u64> = self
            .seeds
            .iter()
            .map(|s| s.interactions_to_goal.unwrap_or(u64::MAX))
            .collect();
        v.sort_unstable();
        v.get(v.len() / 2).copied().filter(|&n| n != u64::MAX)
    }
}

/// Why an entry could not be trained.
#[derive(Debug, thiserror::Error)]
pub enum EntryError {
    /// Files.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A record that does not parse.
    #[error("{path}: {message}")]
    Record {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The allocation net.
    #[error("allocation net: {0}")]
    Allocation(#[from] crate::train::alloc::PipelineError),
    /// PPO.
    #[error(transparent)]
    Train(#[from] crate::train::ppo::TrainError),
    /// The settings.
    #[error("entry settings: {0}")]
    Settings(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> EntryError + '_ {
    move |source| EntryError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn read_record<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, EntryError> {
    let text = wrenchpilot::files::read_bounded_string(path, wrenchpilot::files::TEXT_FILE_LIMIT)
        .map_err(io(path))?;
    toml::from_str(&text).map_err(|e| EntryError::Record {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Writes `value` to `path` through a temporary file renamed over it: a
/// record exists whole or not at all.
fn write_record<T: Serialize>(path: &Path, value: &T) -> Result<(), EntryError> {
    let text = toml::to_string(value).map_err(|e| EntryError::Record {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let tmp = path.with_extension("toml.tmp");
    std::fs::write(&tmp, text).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// What an entry's training reports while it runs.
pub enum EntryProgress<'a> {
    /// A seed was already done.
    SeedDone(&'a SeedRecord),
    /// A training iteration of a seed.
    Iteration(u64, &'a CurvePoint),
}

/// The allocation net every library airframe gets: the unconstrained one,
/// fitted exactly (least squares) on `samples` labelled wrenches, in `dir`.
pub(super) fn fit_allocation(
    airframe: &Path,
    dir: &Path,
    samples: usize,
) -> Result<crate::train::alloc::TrainAllocOutcome, crate::train::alloc::PipelineError> {
    let mut alloc = TrainAllocOptions::defaults(airframe.to_path_buf(), false, dir.to_path_buf());
    alloc.samples = samples;
    alloc.eval_samples = samples.min(10_000);
    alloc.linear_fit = LinearFit::LeastSquares;
    train_allocation(&alloc, |_| {}, |_| {})
}

/// How every library run trains (entries, and the runs that measure a
/// jump-start against them): low fidelity, the position-only reward, to
/// the goal or the budget of `settings`, through the allocation net in
/// `alloc_dir`, exporting the learner as it stopped (the checkpoint a
/// jump-start loads, with its Adam state).
pub(super) fn run_options(
    airframe: &Path,
    out: PathBuf,
    alloc_dir: &Path,
    seed: u64,
    settings: &EntrySettings,
) -> TrainOptions {
    let mut opts = TrainOptions::new(airframe.to_path_buf(), out);
    opts.alloc_dir = Some(alloc_dir.to_path_buf());
    opts.fidelity = Fidelity::Low;
    opts.reward = RewardKind::PositionOnly;
    opts.seed = seed;
    opts.max_steps = settings.max_steps;
    opts.target_success = Some(settings.target_success);
    opts.past_goal_steps = settings.past_goal_steps;
    opts.n_envs = settings.n_envs;
    opts.export = ExportIterate::Last;
    opts
}

/// The deterministic success (0–1) of a run's learning curve at each point
/// it was flown, against interactions.
pub(super) fn det_success_curve(curve: &[CurvePoint]) -> Vec<(f64, f64)> {
    curve
        .iter()
        .filter(|p| p.det_success.is_finite())
        .map(|p| (p.env_steps as f64, p.det_success))
        .collect()
}

fn finished(
    entry_path: &Path,
    airframe_sha: &str,
    settings: &EntrySettings,
) -> Result<Option<EntryRecord>, EntryError> {
    if !entry_path.is_file() {
        return Ok(None);
    }
    let old: EntryRecord = read_record(entry_path)?;
    Ok((old.airframe_sha256 == airframe_sha && &old.settings == settings).then_some(old))
}

/// The record of the entry in `dir` if it is finished for `airframe` with
/// `settings` (what [`train_entry`] would return without training), else
/// `None`; an unreadable record is an error.
pub fn finished_entry(
    airframe: &Path,
    dir: &Path,
    settings: &EntrySettings,
) -> Result<Option<EntryRecord>, EntryError> {
    let sha = sha256_file(airframe).map_err(|e| EntryError::Record {
        path: airframe.to_path_buf(),
        message: e.to_string(),
    })?;
    finished(&dir.join(ENTRY_FILE), &sha, settings)
}

/// Trains (or finishes, or returns) the entry of `airframe` in `dir`.
pub fn train_entry(
    airframe: &Path,
    dir: &Path,
    settings: &EntrySettings,
    mut progress: impl FnMut(EntryProgress),
) -> Result<EntryRecord, EntryError> {
    if settings.seeds.is_empty() {
        return Err(EntryError::Settings("no seeds".into()));
    }
    if !(settings.target_success > 0.0 && settings.target_success <= 1.0) {
        return Err(EntryError::Settings(format!(
            "target_success {} is outside (0, 1]",
            settings.target_success
        )));
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let af_path = dir.join("airframe.toml");
    let source_sha = sha256_file(airframe).map_err(|e| EntryError::Record {
        path: airframe.to_path_buf(),
        message: e.to_string(),
    })?;
    match sha256_file(&af_path).ok().filter(|_| af_path.is_file()) {
        Some(sha) if sha == source_sha => {}
        Some(_) => {
            return Err(EntryError::Settings(format!(
                "{} holds another airframe than {}: use a new directory",
                dir.display(),
                airframe.display()
            )));
        }
        None => {
            std::fs::copy(airframe, &af_path).map_err(io(&af_path))?;
        }
    }
    let entry_path = dir.join(ENTRY_FILE);
    if let Some(done) = finished(&entry_path, &source_sha, settings)? {
        return Ok(done);
    }
    let af = wrenchpilot::Airframe::load(&af_path).map_err(|e| EntryError::Record {
        path: af_path.clone(),
        message: e.to_string(),
    })?;

    let alloc_dir = dir.join("alloc");
    let alloc_out = fit_allocation(&af_path, &alloc_dir, settings.alloc_samples)?;

    let mut seeds = Vec::with_capacity(settings.seeds.len());
    for &seed in &settings.seeds {
        let seed_dir = dir.join(format!("seed-{seed}"));
        let seed_path = seed_dir.join(SEED_FILE);
        if seed_path.is_file() {
            let done: SeedRecord = read_record(&seed_path)?;
            progress(EntryProgress::SeedDone(&done));
            seeds.push(done);
            continue;
        }
        let opts = run_options(&af_path, seed_dir.clone(), &alloc_dir, seed, settings);
        let mut s = setup(&opts)?;
        let mut best: Option<f64> = None;
        let outcome = train(&mut s, &opts, |p| {
            if p.det_success.is_finite() {
                best = Some(best.map_or(p.det_success, |b| b.max(p.det_success)));
            }
            progress(EntryProgress::Iteration(seed, p))
        })?;
        write_outputs(&mut s, &opts, &outcome)?;
        let record = SeedRecord {
            format_version: ENTRY_FORMAT_VERSION,
            seed,
            interactions_to_goal: outcome.reached.as_ref().map(|p| p.env_steps),
            interactions: outcome.env_steps,
            stopped: outcome.stopped.to_string(),
            wall_s: outcome.wall_s,
            best_det_success: best,
        };
        write_record(&seed_path, &record)?;
        seeds.push(record);
    }
    let learned = seeds.iter().any(|s| s.interactions_to_goal.is_some());
    let record = EntryRecord {
        format_version: ENTRY_FORMAT_VERSION,
        airframe: af.name.clone(),
        airframe_sha256: source_sha,
        status: if learned { "learned" } else { "discarded" }.into(),
        settings: settings.clone(),
        seeds,
        allocation_max_error: alloc_out.accuracy.max_abs,
        provenance: format!("wrenchpilot-sitl {}", env!("CARGO_PKG_VERSION")),
    };
    write_record(&entry_path, &record)?;
    Ok(record)
}
