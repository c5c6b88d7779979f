//! PPO for the position controller (paper §III-B-2): GAE, clipped
//! surrogate, value loss, entropy bonus, KL-adaptive learning rate,
//! observation and return normalization, gradient clipping and the CAPS
//! smoothness terms; checkpoints that carry the actor, the critic and all
//! Adam moments (Algorithm 1's initialization).

mod bench;
pub mod checkpoint;
mod deterministic;
mod gae;
mod normalizer;
mod run;
mod trainer;

pub use bench::{BENCH_SEEDS, BENCH_SUCCESS, train_rows};
pub use deterministic::{
    DETERMINISTIC_DURATION_S, DETERMINISTIC_EPISODES, DETERMINISTIC_EVERY, DETERMINISTIC_SEED,
    PolicyEvaluator,
};
pub use gae::gae;
pub use normalizer::RunningStats;
pub use run::{
    BEST_CHECKPOINT, BEST_WINDOW, CANDIDATES, CONTROLLER_CHECKPOINT, Candidate, DET_CANDIDATES,
    DETERMINISTIC_GATE, ExportIterate, Setup, TrainError, TrainOptions, TrainOutcome,
    VALIDATION_EPISODES, VALIDATION_INTEGRAL, Validation, default_models_dir, guard_residual_bound,
    setup, train, write_outputs,
};
pub use trainer::{CurvePoint, IterationStats, Learner, Ppo, PpoConfig};
