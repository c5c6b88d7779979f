//! Why the plant refused an input. The state is never modified by a refused
//! call.

/// A refused plant input or configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// A thrust vector (or batch of them) has the wrong number of entries.
    #[error("thrust vector has {found} entries, expected {expected}")]
    ThrustLength {
        /// Entries expected (rotors, or environments × rotors).
        expected: usize,
        /// Entries given.
        found: usize,
    },
    /// A thrust command is NaN or infinite.
    #[error("thrust command of rotor {rotor} (environment {env}) is not finite: {value}")]
    NonFiniteThrust {
        /// Environment index (0 for the single-vehicle plant).
        env: usize,
        /// Rotor index, 0-based, in airframe order.
        rotor: usize,
        /// The offending value.
        value: f64,
    },
    /// A state given to `reset` has a NaN or infinite component.
    #[error("state given to reset is not finite: {0}")]
    NonFiniteState(String),
    /// An environment index is out of range.
    #[error("environment index {index} out of range (batch of {n_envs})")]
    EnvIndex {
        /// The index given.
        index: usize,
        /// Environments in the batch.
        n_envs: usize,
    },
    /// A configuration value cannot be used.
    #[error("invalid plant configuration: {0}")]
    Config(String),
}
