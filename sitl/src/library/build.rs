//! Building a library (paper §IV-A): sample each family's airframes, train
//! every one as an entry, and index them. The library is a directory:
//!
//! ```text
//! DIR/library.toml        the index: how it was built, one row per entry
//! DIR/airframes/NAME.toml the sampled airframes
//! DIR/entries/NAME/       one entry each (see `entry.rs`)
//! ```
//!
//! Building is resumable: the samples are reproducible and each entry is
//! idempotent, so a second run after an interruption trains only what is
//! missing. The index is rewritten after every entry.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::entry::{EntryError, EntryProgress, EntryRecord, EntrySettings, train_entry};
use super::sampling::{Sampler, SamplingConfig, SamplingError, airframe_toml};

/// Version of `library.toml`.
pub const LIBRARY_FORMAT_VERSION: u32 = 1;
/// The index file.
pub const LIBRARY_FILE: &str = "library.toml";

/// How a library is built.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuildSettings {
    /// Families to sample (names of `[family.NAME]`).
    pub families: Vec<String>,
    /// Base airframes per family.
    pub count: usize,
    /// Close neighbours per base airframe.
    pub neighbours: usize,
    /// Sampling seed.
    pub sampling_seed: u64,
    /// How each entry is trained.
    pub entry: EntrySettings,
}

/// One row of the index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IndexRow {
    /// Airframe (and entry directory) name.
    pub name: String,
    /// Its family.
    pub family: String,
    /// Rotor count.
    pub rotors: usize,
    /// Base index in the family.
    pub base: usize,
    /// Neighbour index of its base, if it is a neighbour.
    pub neighbour: Option<usize>,
    /// `learned` or `discarded`.
    pub status: String,
    /// Median interactions to the goal over the seeds.
    pub median_interactions: Option<u64>,
}

/// `library.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LibraryIndex {
    /// Format version.
    pub format_version: u32,
    /// How it was built.
    pub settings: BuildSettings,
    /// The entries trained so far, in build order.
    pub entries: Vec<IndexRow>,
    /// Rejected sampling draws by reason, over the families.
    pub rejected: std::collections::BTreeMap<String, u64>,
}

/// Why a build failed.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// Sampling.
    #[error(transparent)]
    Sampling(#[from] SamplingError),
    /// An entry.
    #[error("entry {name}: {source}")]
    Entry {
        /// Which.
        name: String,
        /// Why.
        source: Box<EntryError>,
    },
    /// Submitting to Slurm or gathering its results.
    #[error("slurm: {0}")]
    Slurm(String),
    /// Files.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

/// What the build reports as it goes.
pub enum BuildProgress<'a> {
    /// Entry `k` of `total` (`name`) starts.
    Entry(usize, usize, &'a str),
    /// An entry's training progress.
    Training(EntryProgress<'a>),
}

/// One airframe of a library's plan: sampled and written, to be trained.
#[derive(Clone, Debug)]
pub struct PlannedEntry {
    /// Family name.
    pub family: String,
    /// Rotor count.
    pub rotors: usize,
    /// Airframe (and entry directory) name.
    pub name: String,
    /// Base index in the family.
    pub base: usize,
    /// Neighbour index of its base, if it is a neighbour.
    pub neighbour: Option<usize>,
    /// Its airframe file under `DIR/airframes/`.
    pub airframe: PathBuf,
    /// Its entry directory, `DIR/entries/NAME`.
    pub dir: PathBuf,
}

impl PlannedEntry {
    /// Its row of the index, once trained.
    pub fn row(&self, record: &EntryRecord) -> IndexRow {
        IndexRow {
            name: self.name.clone(),
            family: self.family.clone(),
            rotors: self.rotors,
            base: self.base,
            neighbour: self.neighbour,
            status: record.status.clone(),
            median_interactions: record.median_interactions(),
        }
    }
}

/// A library's plan: every sampled airframe (written to `DIR/airframes/`,
/// reproducibly), in build order, and the rejected draws by reason.
pub struct LibraryPlan {
    /// The entries to train.
    pub entries: Vec<PlannedEntry>,
    /// Rejected sampling draws by reason, over the families.
    pub rejected: std::collections::BTreeMap<String, u64>,
}

pub(super) fn io_error(path: &Path, e: &dyn std::fmt::Display) -> BuildError {
    BuildError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Samples every family of `settings` and writes the airframes into
/// `dir/airframes/` (fast and reproducible: a resumed build gets the same
/// files).
pub fn plan_library(
    config: &SamplingConfig,
    settings: &BuildSettings,
    dir: &Path,
) -> Result<LibraryPlan, BuildError> {
    let airframes = dir.join("airframes");
    std::fs::create_dir_all(&airframes).map_err(|e| io_error(&airframes, &e))?;
    let mut entries = Vec::new();
    let mut rejected = std::collections::BTreeMap::new();
    for family in &settings.families {
        let sampler = Sampler::new(config, family)?;
        let set = sampler.sample(settings.count, settings.neighbours, settings.sampling_seed)?;
        for (r, n) in set.rejected {
            *rejected.entry(r).or_default() += n;
        }
        for s in set.samples {
            let name = s.params.name.clone();
            let path = airframes.join(format!("{name}.toml"));
            let header = format!(
                "# Sampled for the policy library (family {family}, base {}{}, seed {}).\n",
                s.base,
                s.neighbour
                    .map_or(String::new(), |j| format!(", neighbour {j}")),
                settings.sampling_seed
            );
            std::fs::write(&path, airframe_toml(&s.params, &header))
                .map_err(|e| io_error(&path, &e))?;
            entries.push(PlannedEntry {
                family: family.clone(),
                rotors: sampler.nominal().rotor_count(),
                dir: dir.join("entries").join(&name),
                name,
                base: s.base,
                neighbour: s.neighbour,
                airframe: path,
            });
        }
    }
    Ok(LibraryPlan { entries, rejected })
}

/// Builds (or resumes) the library in `dir`, training the entries one
/// after the other on this machine.
pub fn build_library(
    config: &SamplingConfig,
    settings: &BuildSettings,
    dir: &Path,
    mut progress: impl FnMut(BuildProgress),
) -> Result<LibraryIndex, BuildError> {
    let plan = plan_library(config, settings, dir)?;
    let mut index = LibraryIndex {
        format_version: LIBRARY_FORMAT_VERSION,
        settings: settings.clone(),
        entries: Vec::new(),
        rejected: plan.rejected,
    };
    let total = plan.entries.len();
    for (k, planned) in plan.entries.iter().enumerate() {
        progress(BuildProgress::Entry(k, total, &planned.name));
        let record = train_entry(&planned.airframe, &planned.dir, &settings.entry, |p| {
            progress(BuildProgress::Training(p))
        })
        .map_err(|source| BuildError::Entry {
            name: planned.name.clone(),
            source: Box::new(source),
        })?;
        index.entries.push(planned.row(&record));
        write_index(dir, &index)?;
    }
    write_index(dir, &index)?;
    Ok(index)
}

pub(super) fn write_index(dir: &Path, index: &LibraryIndex) -> Result<(), BuildError> {
    let path = dir.join(LIBRARY_FILE);
    let text = toml::to_string(index).map_err(|e| BuildError::Io {
        path: path.clone(),
        message: e.to_string(),
    })?;
    let tmp = dir.join("library.toml.tmp");
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, &path))
        .map_err(|e| BuildError::Io {
            path,
            message: e.to_string(),
        })
}
