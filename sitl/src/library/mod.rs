//! The policy library (paper §III-C, §IV-A, Algorithm 1): sampled
//! airframes, trained once each, from which a new airframe's training is
//! initialized. So far: the airframe sampler, one entry's training, and
//! building a library of them.

mod build;
mod entry;
mod sampling;

pub use build::{
    BuildError, BuildProgress, BuildSettings, IndexRow, LIBRARY_FILE, LIBRARY_FORMAT_VERSION,
    LibraryIndex, build_library,
};
pub use entry::{
    ENTRY_FILE, ENTRY_FORMAT_VERSION, EntryError, EntryProgress, EntryRecord, EntrySettings,
    SEED_FILE, SeedRecord, train_entry,
};
pub use sampling::{
    FamilyConfig, Sample, SampleSet, Sampler, SamplingConfig, SamplingError, airframe_toml,
    in_ball, on_cap,
};
