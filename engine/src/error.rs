//! The engine's error type.

use std::path::PathBuf;

/// Everything that can go wrong while building or running a movi world.
///
/// Every variant names the file, field or value it is about, so the message alone tells a
/// user what to fix.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EngineError {
    /// A configuration file could not be read.
    #[error("cannot read config file {path}: {source}")]
    ConfigRead {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A configuration file is not valid TOML for [`crate::config::SimConfig`].
    #[error("invalid config {origin}: {message}")]
    ConfigParse {
        /// Where the text came from (a path, or "override").
        origin: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A configuration value is out of its allowed range.
    #[error("invalid config value `{field}` = {value}: {expected}")]
    ConfigValue {
        /// Dotted field name, e.g. `fleet.size`.
        field: String,
        /// The value given.
        value: String,
        /// What was expected.
        expected: String,
    },
    /// A road network is unusable.
    #[error("road network: {0}")]
    Network(String),
    /// Writing an output file failed.
    #[error("cannot write {path}: {message}")]
    Output {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// A snapshot cannot be restored here (foreign, truncated, another run's).
    #[error("snapshot {path}: {message}")]
    Snapshot {
        /// The snapshot file.
        path: PathBuf,
        /// Why it is refused.
        message: String,
    },
    /// An input file is malformed or lacks something required.
    #[error("{path}: {message}")]
    Input {
        /// The file.
        path: PathBuf,
        /// What is wrong, and what was expected.
        message: String,
    },
    /// An I/O error on a named file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A dispatch policy failed in a way that must stop the run.
    #[error("dispatch policy `{policy}`: {message}")]
    Policy {
        /// The policy's name.
        policy: String,
        /// What failed.
        message: String,
    },
}

/// Shorthand for results in the engine.
pub type Result<T, E = EngineError> = std::result::Result<T, E>;
