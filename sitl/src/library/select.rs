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
use crate::train::ppo::{CONTROLLER_CHECKPOINT, Learner, PpoConfig, checkpoint};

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
    /// `m_r`: the environments its score was flown in (the full number
    /// for the finalists, the screening's for the others); `None` for the
    /// other measures.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub envs: Option<usize>,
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
    /// `m_r`: the environments the finalists (every entry, unscreened)
    /// were flown in.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub m_r_envs: Option<usize>,
    /// `m_r`: the environments of the screening flight, when there was one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub screen_envs: Option<usize>,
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
/// new airframe's unconstrained allocation net in `alloc_dir`, screened
/// as [`RankingSettings::default`] says.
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
        &RankingSettings::default(),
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

/// How `m_r` ranks a library. Every entry is first flown in
/// `screen_envs` environments (screening), then the `finalists` best of
/// them again in `m_r.n_envs` (the full measure, which decides): the price
/// of a ranking grows with the library at the screening's rate, not the
/// full measure's. Screening is skipped where it would not fly fewer
/// episodes (`screen_envs` 0, or `entries · screen_envs + finalists ·
/// n_envs` not below `entries · n_envs`: a library of four entries or
/// fewer with the defaults). Episodes, not interactions: where an entry
/// left out by the screening crashes early in the full flight, screening
/// can cost a few more interactions than flying every entry in full
/// (quad_random among the shipped quads: 133.4 k against 132.7 k).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RankingSettings {
    /// The full measure.
    pub m_r: RewardMeasureSettings,
    /// Environments of the screening flight.
    pub screen_envs: usize,
    /// Entries flown in full after screening (at least 1).
    pub finalists: usize,
}

/// Environments of `m_r`'s screening flight. 8: on the shipped library the
/// three entries that score best at 64 environments are among the best
/// four at 8, for quad_random and for hex_random (`library select
/// --measure r --envs 8`, 2026-12-21: quad the same three, hex_random's
/// first, second and third of 64 placed first, third and fourth).
pub const M_R_SCREEN_ENVS: usize = 8;
/// Entries flown in full after screening.
pub const M_R_FINALISTS: usize = 4;

impl Default for RankingSettings {
    fn default() -> Self {
        RankingSettings {
            m_r: RewardMeasureSettings::default(),
            screen_envs: M_R_SCREEN_ENVS,
            finalists: M_R_FINALISTS,
        }
    }
}

impl RankingSettings {
    /// Every entry flown in full, no screening.
    pub fn unscreened(m_r: RewardMeasureSettings) -> Self {
        RankingSettings {
            m_r,
            screen_envs: 0,
            finalists: usize::MAX,
        }
    }

    /// Whether ranking `entries` screens first: only where that flies
    /// fewer episodes than flying every entry in full.
    pub fn screens(&self, entries: usize) -> bool {
        let (n, s, f) = (
            entries as u128,
            self.screen_envs as u128,
            self.m_r.n_envs as u128,
        );
        let k = self.finalists.max(1) as u128;
        s > 0 && k < n && n * s + k * f < n * f
    }
}

/// An entry that can be scored.
struct Candidate {
    name: String,
    rotors: usize,
    seed: u64,
    checkpoint: PathBuf,
    /// Its policy, loaded once for every flight of it.
    learner: Learner,
}

/// [`select`] over the entries of the index that `keep` accepts (the
/// others are left out, not listed as skipped), `m_r` flown as `ranking`
/// says.
pub fn select_among(
    library: &Path,
    airframe: &Airframe,
    alloc_dir: &Path,
    measure: Measure,
    ranking_settings: &RankingSettings,
    keep: &dyn Fn(&IndexRow) -> bool,
) -> Result<Selection, SelectError> {
    let start = Instant::now();
    let index: LibraryIndex = read_toml(&library.join(LIBRARY_FILE))?;
    let alloc_err = |message: String| SelectError::File {
        path: alloc_dir.to_path_buf(),
        message,
    };
    // m_r flies every policy through the new airframe's own net.
    let allocation = match measure {
        Measure::R => {
            let net = NetAllocator::load(alloc_dir, AllocationKind::Unconstrained, airframe)
                .map_err(|e| alloc_err(e.to_string()))?;
            let frozen =
                FrozenAllocation::from_onnx(net.net()).map_err(|e| alloc_err(e.to_string()))?;
            Some((frozen, net.meta().box_version))
        }
        _ => None,
    };
    let mut ranking = Vec::new();
    let mut candidates = Vec::new();
    let mut skipped = Vec::new();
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
        let checkpoint = dir.join(format!("seed-{seed}")).join(CONTROLLER_CHECKPOINT);
        let score = match (measure, &allocation) {
            (Measure::C, _) => match m_c(airframe, &theirs) {
                Ok(d) => d,
                Err(e) => {
                    skipped.push((row.name.clone(), e.to_string()));
                    continue;
                }
            },
            (Measure::Wd, _) => m_wd(airframe, &theirs, 1).map_err(|e| entry_err(e.to_string()))?,
            (Measure::R, Some((_, version))) => {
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
                let (learner, _) = checkpoint::load(&checkpoint, &PpoConfig::default())
                    .map_err(|e| entry_err(e.to_string()))?;
                candidates.push(Candidate {
                    name: row.name.clone(),
                    rotors: row.rotors,
                    seed,
                    checkpoint,
                    learner,
                });
                continue;
            }
            (Measure::R, None) => unreachable!("m_r's allocation is loaded above"),
        };
        ranking.push(Ranked {
            entry: row.name.clone(),
            rotors: row.rotors,
            score,
            seed,
            checkpoint,
            envs: None,
        });
    }
    let mut interactions = 0u64;
    let mut screen_envs = None;
    if let Some((alloc, _)) = &allocation {
        let reward = library_reward()?;
        let mut fly = |c: &Candidate, n_envs: usize| -> Result<Ranked, SelectError> {
            let entry_err = |message: String| SelectError::Entry {
                entry: c.name.clone(),
                message,
            };
            let settings = RewardMeasureSettings {
                n_envs,
                ..ranking_settings.m_r
            };
            let m = m_r(
                &c.learner,
                airframe,
                alloc.clone(),
                reward.clone(),
                &settings,
            )
            .map_err(|e| entry_err(e.to_string()))?;
            interactions += m.interactions;
            Ok(Ranked {
                entry: c.name.clone(),
                rotors: c.rotors,
                score: m.mean_return,
                seed: c.seed,
                checkpoint: c.checkpoint.clone(),
                envs: Some(n_envs),
            })
        };
        let full = ranking_settings.m_r.n_envs;
        if ranking_settings.screens(candidates.len()) {
            screen_envs = Some(ranking_settings.screen_envs);
            let mut screened = candidates
                .iter()
                .enumerate()
                .map(|(i, c)| Ok((i, fly(c, ranking_settings.screen_envs)?)))
                .collect::<Result<Vec<_>, SelectError>>()?;
            screened.sort_by(|(_, a), (_, b)| better_first(a, b, measure));
            let rest = screened.split_off(ranking_settings.finalists.max(1));
            for (i, _) in &screened {
                ranking.push(fly(&candidates[*i], full)?);
            }
            sort_ranking(&mut ranking, measure);
            // The screened-out follow the finalists, in their screening's
            // order.
            ranking.extend(rest.into_iter().map(|(_, r)| r));
        } else {
            for c in &candidates {
                ranking.push(fly(c, full)?);
            }
            sort_ranking(&mut ranking, measure);
        }
    } else {
        sort_ranking(&mut ranking, measure);
    }
    if ranking.is_empty() {
        let why = skipped
            .first()
            .map_or(String::new(), |(name, why)| format!(" ({name}: {why})"));
        return Err(SelectError::Empty(library.to_path_buf(), why));
    }
    Ok(Selection {
        measure: measure.name(),
        ranking,
        skipped,
        interactions,
        m_r_envs: allocation.as_ref().map(|_| ranking_settings.m_r.n_envs),
        screen_envs,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// Best first.
fn sort_ranking(ranking: &mut [Ranked], measure: Measure) {
    ranking.sort_by(|a, b| better_first(a, b, measure));
}

/// The order of two scored entries, the more similar first.
fn better_first(a: &Ranked, b: &Ranked, measure: Measure) -> std::cmp::Ordering {
    let o = a.score.total_cmp(&b.score);
    if measure.higher_is_better() {
        o.reverse()
    } else {
        o
    }
}
