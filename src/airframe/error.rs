//! Errors of loading and validating an airframe file.

use std::path::PathBuf;

/// Why an airframe file was refused. Every variant names the file; validation
/// errors also name the field and the offending value.
#[derive(Debug, thiserror::Error)]
pub enum AirframeError {
    /// The file could not be read.
    #[error("{file}: cannot read airframe file: {source}")]
    Io {
        /// The airframe file.
        file: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema (unknown or
    /// missing field, wrong type). The message is the parser's and carries the
    /// line and the field.
    #[error("{file}: {message}")]
    Parse {
        /// The airframe file.
        file: PathBuf,
        /// The parser's message, flattened to one line.
        message: String,
    },
    /// A field holds a value the model cannot use.
    #[error("{file}: field `{field}` = {value}: {problem}")]
    Invalid {
        /// The airframe file.
        file: PathBuf,
        /// Dotted path of the field, e.g. `rotor[2].axis`.
        field: String,
        /// The offending value as written.
        value: String,
        /// What is wrong with it.
        problem: String,
    },
}

impl AirframeError {
    /// The field a validation error is about, if it is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            AirframeError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}
