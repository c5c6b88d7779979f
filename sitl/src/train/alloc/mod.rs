//! Allocation nets trained from the QP expert (paper §III-B-1).

mod accuracy;
mod dataset;
mod fit;
mod pipeline;
mod trainer;

pub use accuracy::{Accuracy, ErrorPair, PAPER_TABLE_II, TABLE_II_AIRFRAMES};
pub use dataset::{ALLOC_INPUTS, AllocDataset, sample_dataset};
pub use fit::{AffineFit, FitError};
pub use pipeline::{
    LinearFit, PipelineError, TrainAllocOptions, TrainAllocOutcome, train_allocation,
};
pub use trainer::{
    CHUNK_ROWS, EpochRecord, SupervisedConfig, adam_for, constrained_shape, predict,
    train_supervised, unconstrained_shape,
};
