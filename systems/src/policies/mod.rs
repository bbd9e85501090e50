//! The dispatch policies, built by name.
//!
//! Every policy implements [`movi_engine::policy::DispatchPolicy`]; [`build`] is the only
//! place that knows their names. The environment holds whichever it is given as a boxed
//! trait object and never asks which one it runs.

mod none;

pub use none::NoDispatch;

use movi_engine::config::SimConfig;
use movi_engine::policy::DispatchPolicy;

/// Names accepted by [`build`] (and `--policy`).
pub const POLICY_NAMES: &[&str] = &["none"];

/// An unknown policy name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown policy `{name}`; known policies: {known}")]
pub struct UnknownPolicy {
    /// The name asked for.
    pub name: String,
    /// The names available.
    pub known: String,
}

/// Builds the policy called `name` for a run with `config`.
pub fn build(name: &str, config: &SimConfig) -> Result<Box<dyn DispatchPolicy>, UnknownPolicy> {
    let _ = config;
    match name {
        "none" => Ok(Box::new(NoDispatch)),
        _ => Err(UnknownPolicy {
            name: name.to_string(),
            known: POLICY_NAMES.join(", "),
        }),
    }
}
