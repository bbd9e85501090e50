//! The systems crate's error type.

use movi_engine::EngineError;

/// What can stop building or running a simulation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SystemsError {
    /// An engine error (config, network, output, policy failure).
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// The policy could not be built (unknown name, or the scenario lacks what it needs).
    #[error(transparent)]
    Policy(#[from] crate::policies::PolicyBuildError),
    /// The schedule could not be built (a missing ordering between systems).
    #[error("schedule: {0}")]
    Schedule(String),
    /// A learned model could not be loaded, trained or run.
    #[error(transparent)]
    Model(#[from] movi_models::ModelError),
    /// The scenario cannot be simulated as configured.
    #[error("scenario: {0}")]
    Scenario(String),
}
