//! The CLI side of "λ belongs to the Q-network": a `dqn` or `dqn-star` run without an
//! explicit λ runs at the λ its network was trained with; an explicit λ the network was not
//! trained with is an error naming both (`movi_systems::policies::dqn::network`).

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
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(table
        .get("dispatch")
        .and_then(|d| d.get("lambda"))
        .is_some())
}

/// For a DQN run on the scenario stamped `here`: adopts the network's λ unless `explicit`,
/// then checks the network against the run. Returns lines to tell the user (the λ adopted,
/// warnings about old checkpoints or a shipped network that learned another city).
pub fn prepare(
    config: &mut SimConfig,
    explicit: bool,
    here: Option<&ScenarioStamp>,
) -> Result<Vec<String>> {
    if !config.dispatch.policy.starts_with("dqn") {
        return Ok(Vec::new());
    }
    let mut notes = Vec::new();
    if !explicit && let Some((l, source)) = network::adopt_lambda(config, here)? {
        notes.push(format!(
            "λ = {l}, the λ the Q-network {source} was trained with"
        ));
    }
    let (_, warnings) = network::load_checked(config, here)?;
    notes.extend(warnings.into_iter().map(|w| format!("warning: {w}")));
    Ok(notes)
}

/// The stamp `models.dqn = "auto"` chooses a shipped network by, for a run of `config` on
/// `scenario_dir` (or the synthetic city): `None` unless the run is a DQN on `auto` (the
/// stamp of a prepared scenario costs loading it).
pub fn auto_stamp(
    config: &SimConfig,
    scenario_dir: Option<&Path>,
) -> Result<Option<ScenarioStamp>> {
    if !config.dispatch.policy.starts_with("dqn") || network::model_path(config) != "auto" {
        return Ok(None);
    }
    Ok(Some(match scenario_dir {
        Some(dir) => ScenarioStamp::of(
            &movi_engine::prepared::load(dir, config)
                .with_context(|| format!("loading scenario {}", dir.display()))?,
        ),
        None => ScenarioStamp::of_synthetic(config).context("laying out the synthetic city")?,
    }))
}
