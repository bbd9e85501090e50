//! Errors of the models crate.

use std::path::PathBuf;

/// What can go wrong building, training, saving or loading a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A Candle operation failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A checkpoint's sidecar is unreadable or does not match what the caller runs.
    #[error("checkpoint {path}: {problem}")]
    Checkpoint {
        /// The weights or sidecar file.
        path: PathBuf,
        /// What is wrong, and what was expected.
        problem: String,
    },
    /// Training data is unusable (empty, non-finite, too small to split).
    #[error("training data: {0}")]
    Data(String),
    /// A saved training state is unreadable or does not fit the model.
    #[error("training state: {0}")]
    State(String),
}

/// Result with [`ModelError`].
pub type Result<T> = std::result::Result<T, ModelError>;
