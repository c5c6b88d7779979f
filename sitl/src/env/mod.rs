//! The vectorised RL environment (paper §III-B-2): many vehicles of one
//! airframe on the batched plant, the frozen allocation net between the
//! action and the motors, the paper's reward, crashes, timeouts and resets.

mod baseline;
mod reward;
mod vec_env;

pub use baseline::{GeometricController, GeometricGains};
pub use reward::{
    Kernel, RewardInputs, RewardKind, RewardTable, RewardTerms, RewardWeights, alignment,
};
pub use vec_env::{
    ACTION_WIDTH, CrashKind, CrashRule, DomainRandomization, EnvConfig, EnvError, EnvSnapshot,
    FrozenAllocation, InitDistribution, SUCCESS_RADIUS, StepResult, VecEnv, observe_set_point,
};
