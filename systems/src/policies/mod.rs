//! The dispatch policies, built by name.
//!
//! Every policy implements [`movi_engine::policy::DispatchPolicy`]; [`build`] is the only
//! place that knows their names. The environment holds whichever it is given as a boxed
//! trait object and never asks which one it runs.

pub mod dqn;
pub mod external;
mod none;
pub mod rhc;

pub use external::{External, Mailbox};
pub use none::NoDispatch;
pub use rhc::Rhc;

use movi_engine::config::SimConfig;
use movi_engine::policy::DispatchPolicy;
use movi_engine::scenario::Scenario;

/// Names accepted by [`build`] (and `--policy`).
pub const POLICY_NAMES: &[&str] = &["none", "rhc", "dqn", "dqn-star"];

/// An unknown policy name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown policy `{name}`; known policies: {known}")]
pub struct UnknownPolicy {
    /// The name asked for.
    pub name: String,
    /// The names available.
    pub known: String,
}

/// Why a policy could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PolicyBuildError {
    /// The name is unknown.
    #[error(transparent)]
    Unknown(#[from] UnknownPolicy),
    /// The scenario lacks what the policy needs.
    #[error("policy `{policy}`: {message}")]
    Scenario {
        /// The policy.
        policy: String,
        /// What is missing.
        message: String,
    },
}

/// Builds the policy called `name` for a run of `scenario` with `config`.
pub fn build(
    name: &str,
    config: &SimConfig,
    scenario: &Scenario,
) -> Result<Box<dyn DispatchPolicy>, PolicyBuildError> {
    match name {
        "none" => Ok(Box::new(NoDispatch)),
        "rhc" => Ok(Box::new(Rhc::new(config, scenario)?)),
        "dqn" | "dqn-star" => {
            let model = dqn::load_model(config, scenario)?;
            Ok(Box::new(dqn::Dqn::new(
                config,
                scenario,
                model,
                name == "dqn-star",
            )))
        }
        _ => Err(UnknownPolicy {
            name: name.to_string(),
            known: POLICY_NAMES.join(", "),
        }
        .into()),
    }
}
