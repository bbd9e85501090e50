//! The CLI side of "λ belongs to the Q-network": a `dqn` or `dqn-star` run without an
//! explicit λ runs at the λ its network was trained with; an explicit λ the network was not
//! trained with is an error naming both (`movi_systems::policies::dqn::network`, which
//! holds the logic the Python module shares).

use anyhow::{Context, Result};
use movi_engine::config::SimConfig;
use movi_systems::learned::ScenarioStamp;
use movi_systems::policies::dqn::network;
use std::path::Path;

/// Whether λ was set explicitly: by a flag, a `--set dispatch.lambda=...` or the config file.
pub fn lambda_explicit(
    config_file: Option<&Path>,
    overrides: &[String],
    flag: bool,
) -> Result<bool> {
    if flag
        || overrides.iter().any(|o| {
            o.split_once('=')
                .is_some_and(|(k, _)| k.trim() == "dispatch.lambda")
        })
    {
        return Ok(true);
    }
    let Some(path) = config_file else {
        return Ok(false);
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str::<toml::Table>(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(network::lambda_set_in_toml(&text))
}

/// For a DQN run on the scenario stamped `here`: adopts the network's λ unless `explicit`,
/// then checks the network against the run (see [`network::prepare_run`]).
pub fn prepare(
    config: &mut SimConfig,
    explicit: bool,
    here: Option<&ScenarioStamp>,
) -> Result<Vec<String>> {
    Ok(network::prepare_run(config, explicit, here)?)
}
