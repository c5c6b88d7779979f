//! Picking the entry a new airframe's training starts from (Algorithm 1):
//! every learned entry of a library scored by one similarity measure
//! against the new airframe, ranked best first, with what scoring cost.

use std::path::{Path, PathBuf};
use std::time::Instant;

use wrenchpilot::Airframe;
use wrenchpilot::policy::{AllocationKind, AllocationMeta, NetAllocator};

use super::build::{IndexRow, LIBRARY_FILE, LibraryIndex};
use super::entry::{ENTRY_FILE, EntryRecord};
use super::reward_measure::{RewardMeasureSettings, m_r};
use super::similarity::{m_c, m_wd};
use crate::env::{FrozenAllocation, RewardKind, RewardTable, RewardWeights};
use crate::train::ppo::{CONTROLLER_CHECKPOINT, PpoConfig, checkpoint};

/// A similarity measure (paper §III-C).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Measure {
    /// `m_r`: the library policy's mean return on the new airframe (higher
    /// is better).
    R,
    /// `m_wd`: Wasserstein distance of the admissible acceleration sets
    /// (lower is better).
    Wd,
    /// `m_c`: distance of the augmented parameter vectors, same rotor count
    /// only (lower is better).
    C,
}

impl Measure {
    /// Its CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Measure::R => "r",
            Measure::Wd => "wd",
            Measure::C => "c",
        }
    }

    /// Whether a larger score is more similar.
    pub fn higher_is_better(self) -> bool {
        self == Measure::R
    }
}

/// One scored entry.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Ranked {
    /// Entry name.
    pub entry: String,
    /// Its rotor count.
    pub rotors: usize,
    /// The measure's value.
    pub score: f64,
    /// The seed whose checkpoint would be used (the one that reached the
    /// goal in the fewest interactions).
    pub seed: u64,
    /// That checkpoint.
    pub checkpoint: PathBuf,
}

/// The ranking and its price.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Selection {
    /// The measure.
    pub measure: &'static str,
    /// Best first.
    pub ranking: Vec<Ranked>,
    /// Entries not scored, with why (discarded, other rotor count for
    /// `m_c`).
    pub skipped: Vec<(String, String)>,
    /// Environment interactions spent scoring (`m_r` only).
    pub interactions: u64,
    /// Wall time, s.
    pub wall_s: f64,
}

/// Why a selection could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SelectError {
    /// A library file.
    #[error("{path}: {message}")]
    File {
        /// Which.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Scoring an entry.
    #[error("entry {entry}: {message}")]
    Entry {
        /// Which.
        entry: String,
        /// What went wrong.
        message: String,
    },
    /// Nothing to choose from: the library, and why its entries were
    /// skipped (the first entry's reason, if any was).
    #[error("{0}: no learned entry can be scored{1}")]
    Empty(PathBuf, String),
}

pub(super) fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, SelectError> {
    let file = |message: String| SelectError::File {
        path: path.to_path_buf(),
        message,
    };
    let text = wrenchpilot::files::read_bounded_string(path, wrenchpilot::files::TEXT_FILE_LIMIT)
        .map_err(|e| file(e.to_string()))?;
    toml::from_str(&text).map_err(|e| file(e.to_string()))
}

/// The reward every library run is trained and scored with (the shipped
/// table's position-only weights).
pub(super) fn library_reward() -> Result<RewardWeights, SelectError> {
    Ok(RewardTable::shipped()
        .map_err(|message| SelectError::File {
            path: "params/reward.toml".into(),
            message,
        })?
        .get(RewardKind::PositionOnly)
        .clone())
}

/// Scores every learned entry of the library in `library` against
/// `airframe` by `measure`; `m_r` flies the entries' policies through the
/// new airframe's unconstrained allocation net in `alloc_dir`.
pub fn select(
    library: &Path,
    airframe: &Airframe,
    alloc_dir: &Path,
    measure: Measure,
) -> Result<Selection, SelectError> {
    select_among(
        library,
        airframe,
        alloc_dir,
        measure,
        &RewardMeasureSettings::default(),
        &|_| true,
    )
}

/// The checkpoint of entry `name` a jump-start uses: that of the seed
/// which reached the goal in the fewest interactions.
pub fn entry_checkpoint(library: &Path, name: &str) -> Result<PathBuf, SelectError> {
    let dir = library.join("entries").join(name);
    let record: EntryRecord = read_toml(&dir.join(ENTRY_FILE))?;
    best_seed(&record)
        .map(|seed| dir.join(format!("seed-{seed}")).join(CONTROLLER_CHECKPOINT))
        .ok_or_else(|| SelectError::Entry {
            entry: name.into(),
            message: "no seed reached the goal".into(),
        })
}

/// The seed of an entry that reached the goal in the fewest interactions.
pub(super) fn best_seed(record: &EntryRecord) -> Option<u64> {
    record
        .seeds
        .iter()
        .filter_map(|s| Some((s.interactions_to_goal?, s.seed)))
        .min()
        .map(|(_, seed)| seed)
}

/// [`select`] over the entries of the index that `keep` accepts (the
/// others are left out, not listed as skipped), `m_r` flown as
/// `m_r_settings` say.
pub fn select_among(
    library: &Path,
    airframe: &Airframe,
    alloc_dir: &Path,
    measure: Measure,
    m_r_settings: &RewardMeasureSettings,
    keep: &dyn Fn(&IndexRow) -> bool,
) -> Result<Selection, SelectError> {
    let start = Instant::now();
    let index: LibraryIndex = read_toml(&library.join(LIBRARY_FILE))?;
    let mut allocation = None;
    let reward = library_reward()?;
    let mut ranking = Vec::new();
    let mut skipped = Vec::new();
    let mut interactions = 0u64;
    for row in index.entries.iter().filter(|r| keep(r)) {
        let dir = library.join("entries").join(&row.name);
        let record: EntryRecord = read_toml(&dir.join(ENTRY_FILE))?;
        let Some(seed) = best_seed(&record) else {
            skipped.push((
                row.name.clone(),
                "discarded (no seed reached the goal)".into(),
            ));
            continue;
        };
        let entry_err = |message: String| SelectError::Entry {
            entry: row.name.clone(),
            message,
        };
        let theirs =
            Airframe::load(&dir.join("airframe.toml")).map_err(|e| entry_err(e.to_string()))?;
        let checkpoint_dir = dir.join(format!("seed-{seed}")).join(CONTROLLER_CHECKPOINT);
        let score = match measure {
            Measure::C => match m_c(airframe, &theirs) {
                Ok(d) => d,
                Err(e) => {
                    skipped.push((row.name.clone(), e.to_string()));
                    continue;
                }
            },
            Measure::Wd => m_wd(airframe, &theirs, 1).map_err(|e| entry_err(e.to_string()))?,
            Measure::R => {
                let (alloc, version) = match &allocation {
                    Some(a) => a,
                    None => {
                        let net =
                            NetAllocator::load(alloc_dir, AllocationKind::Unconstrained, airframe)
                                .map_err(|e| SelectError::File {
                                    path: alloc_dir.to_path_buf(),
                                    message: e.to_string(),
                                })?;
                        let frozen = FrozenAllocation::from_onnx(net.net()).map_err(|e| {
                            SelectError::File {
                                path: alloc_dir.to_path_buf(),
                                message: e.to_string(),
                            }
                        })?;
                        allocation.insert((frozen, net.meta().box_version))
                    }
                };
                // A policy commands box coordinates: flown through a net of
                // another box construction its commands mean other wrenches.
                let meta_path =
                    AllocationMeta::path(&dir.join("alloc"), AllocationKind::Unconstrained);
                let theirs_version = AllocationMeta::load(&meta_path)
                    .map_err(|e| entry_err(e.to_string()))?
                    .box_version;
                if theirs_version != *version {
                    skipped.push((
                        row.name.clone(),
                        format!(
                            "trained in box version {theirs_version}, the new airframe's net \
                             ({}) is version {version}: regenerate that net with train-alloc, \
                             or rebuild the library",
                            alloc_dir.display()
                        ),
                    ));
                    continue;
                }
                let (learner, _) = checkpoint::load(&checkpoint_dir, &PpoConfig::default())
                    .map_err(|e| entry_err(e.to_string()))?;
                let m = m_r(
                    &learner,
                    airframe,
                    alloc.clone(),
                    reward.clone(),
                    m_r_settings,
                )
                .map_err(|e| entry_err(e.to_string()))?;
                interactions += m.interactions;
                m.mean_return
            }
        };
        ranking.push(Ranked {
            entry: row.name.clone(),
            rotors: row.rotors,
            score,
            seed,
            checkpoint: checkpoint_dir,
        });
    }
    if ranking.is_empty() {
        let why = skipped
            .first()
            .map_or(String::new(), |(name, why)| format!(" ({name}: {why})"));
        return Err(SelectError::Empty(library.to_path_buf(), why));
    }
    ranking.sort_by(|a, b| {
        let o = a.score.total_cmp(&b.score);
        if measure.higher_is_better() {
            o.reverse()
        } else {
            o
        }
    });
    Ok(Selection {
        measure: measure.name(),
        ranking,
        skipped,
        interactions,
        wall_s: start.elapsed().as_secs_f64(),
    })
}
