//! The systems crate's error type.

use movi_engine::EngineError;

/// What can stop building or running a simulation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SystemsError {
    /// An engine error (config, network, output, policy failure).
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// The policy name is unknown.
    #[error(transparent)]
    UnknownPolicy(#[from] crate::policies::UnknownPolicy),
    /// The schedule could not be built (a missing ordering between systems).
    #[error("schedule: {0}")]
    Schedule(String),
    /// The scenario cannot be simulated as configured.
    #[error("scenario: {0}")]
    Scenario(String),
}
