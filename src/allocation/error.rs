//! Errors of the allocation layer, matchable so the guard can act on them.

/// Why an allocation could not be produced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AllocationError {
    /// The requested wrench has a non-finite component.
    #[error("wrench component {axis} is not finite ({value})")]
    NonFiniteWrench {
        /// Axis name (`Fx` … `Tz`).
        axis: &'static str,
        /// The value.
        value: f64,
    },
    /// An output buffer or input vector has the wrong length.
    #[error("{what} has length {found}, expected {expected}")]
    Dimension {
        /// What was passed.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Found length.
        found: usize,
    },
    /// The allocation problem itself is malformed.
    #[error("invalid allocation problem: {0}")]
    InvalidProblem(String),
    /// The QP solver did not return a usable solution.
    #[error("QP solver failed ({stage}): status {status}")]
    SolverFailed {
        /// Which solve (`least slack`, `least effort`, …).
        stage: &'static str,
        /// The solver's status.
        status: String,
    },
}
