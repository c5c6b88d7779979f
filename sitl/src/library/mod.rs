//! The policy library (paper §III-C, §IV-A, Algorithm 1): sampled
//! airframes, trained once each, from which a new airframe's training is
//! initialized. So far: the airframe sampler, one entry's training,
//! building a library of them, the three similarity measures, the
//! selection by one of them, the savings experiment (Fig. 7) and the
//! measures' correlation with the savings (Table I).

mod build;
mod correlate;
mod entry;
mod reward_measure;
mod sampling;
mod savings;
mod select;
mod similarity;
mod slurm;

pub use build::{
    BuildError, BuildProgress, BuildSettings, IndexRow, LIBRARY_FILE, LIBRARY_FORMAT_VERSION,
    LibraryIndex, LibraryPlan, PlannedEntry, build_library, plan_library,
};
pub use correlate::{
    CorrelateProgress, CorrelationRow, GOALS, PERMUTATIONS, PairRun, correlate_runs,
    correlation_rows, ranks, spearman, spearman_test, write_correlation,
};
pub use entry::{
    ENTRY_FILE, ENTRY_FORMAT_VERSION, EntryError, EntryProgress, EntryRecord, EntrySettings,
    SEED_FILE, SeedRecord, finished_entry, train_entry,
};
pub use reward_measure::{
    M_R_ENVS, M_R_SEED, M_R_STEPS, RewardMeasure, RewardMeasureSettings, m_r,
};
pub use sampling::{
    FamilyConfig, Sample, SampleSet, Sampler, SamplingConfig, SamplingError, airframe_toml,
    in_ball, on_cap,
};
pub use savings::{
    SavingsError, SavingsProgress, SavingsRow, SavingsRun, SavingsSettings, Variant, plot_savings,
    savings, summarize, write_savings,
};
pub use select::{
    M_R_FINALISTS, M_R_SCREEN_ENVS, Measure, Ranked, RankingSettings, SelectError, Selection,
    entry_checkpoint, select, select_among,
};
pub use similarity::{
    SimilarityError, WD_SAMPLES, acceleration_map, admissible_accelerations, augmented_parameters,
    m_c, m_wd, optimal_assignment, rotor_rotation, wasserstein,
};
pub use slurm::{JOBS_FILE, SlurmOptions, SlurmProgress, build_library_slurm};
