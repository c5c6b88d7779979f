//! Errors of the in-memory network API (checkpoint files have their own,
//! [`CheckpointError`](super::CheckpointError)).

/// A network, parameter vector or optimizer state that does not fit.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NnError {
    /// The shape cannot describe a net (no layers, a zero width, a bad slope).
    #[error("invalid network shape: {0}")]
    InvalidShape(String),
    /// A parameter vector of the wrong length for the shape.
    #[error("{found} parameters for shape {shape}, expected {expected}")]
    ParamCount {
        /// The shape, displayed.
        shape: String,
        /// `shape.param_count()`.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// Adam moments whose length does not match the parameters.
    #[error(
        "Adam state holds {found} moments (m {m}, v {v}), the network has {expected} parameters"
    )]
    AdamLength {
        /// Parameters of the network.
        expected: usize,
        /// The smaller of `m` and `v` lengths when they differ, else their length.
        found: usize,
        /// Length of the first moment.
        m: usize,
        /// Length of the second moment.
        v: usize,
    },
    /// Adam state recorded for a different architecture.
    #[error("Adam state belongs to a network of shape {found}, not {expected}: {detail}")]
    AdamShape {
        /// Shape recorded in the state.
        found: String,
        /// Shape of the receiving network.
        expected: String,
        /// First difference.
        detail: String,
    },
}
