//! One complete run into an output directory: simulate, write every table, write the
//! manifest last (so a directory with `complete: true` in its manifest is whole).

use crate::error::SystemsError;
use crate::record::RecordOutcome;
use crate::sim::SimulationBuilder;
use movi_engine::EngineError;
use movi_engine::clock::SimClock;
use movi_engine::config::SimConfig;
use movi_engine::manifest::{Manifest, OutputFile, file_sha256};
use movi_engine::policy::DispatchPolicy;
use movi_engine::scenario::Scenario;
use std::path::Path;
use std::time::Instant;

/// Build information recorded in manifests.
#[derive(Debug, Clone, Default)]
pub struct BuildInfo {
    /// movi's version.
    pub version: String,
    /// Git commit, if known.
    pub git_commit: Option<String>,
}

/// What [`run_to_dir`] produced.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// Metrics and per-vehicle rows.
    pub outcome: RecordOutcome,
    /// The manifest written.
    pub manifest: Manifest,
}

/// Runs `config` on `scenario` with the configured policy, writing all outputs and the
/// manifest into `out_dir` (created if missing). `on_tick` sees the clock after each tick.
pub fn run_to_dir(
    config: &SimConfig,
    scenario: &Scenario,
    out_dir: &Path,
    build: &BuildInfo,
    on_tick: impl FnMut(&SimClock),
) -> Result<RunReport, SystemsError> {
    run_to_dir_with(config, scenario, out_dir, build, None, on_tick)
}

/// [`run_to_dir`] with `policy` instead of the one `config.dispatch.policy` names (a Python
/// policy); the manifest and summary record the policy's own name.
pub fn run_to_dir_with(
    config: &SimConfig,
    scenario: &Scenario,
    out_dir: &Path,
    build: &BuildInfo,
    policy: Option<Box<dyn DispatchPolicy>>,
    on_tick: impl FnMut(&SimClock),
) -> Result<RunReport, SystemsError> {
    // Never into a scenario (whatever the path's spelling); and nothing of an earlier run
    // survives beside this one's manifest (see movi_engine::outdir).
    movi_engine::outdir::guard_run_out(out_dir, scenario.source_dir.as_deref())?;
    std::fs::create_dir_all(out_dir).map_err(|source| EngineError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    movi_engine::outdir::clear_previous_run(out_dir)?;
    let started = Instant::now();
    let mut builder = SimulationBuilder::new(config, scenario).output_dir(out_dir);
    if let Some(p) = policy {
        builder = builder.policy(p);
    }
    let mut sim = builder.build()?;
    let demand_model = sim.demand_model_name().to_string();
    let travel_times = sim.travel_times_name().to_string();
    let policy = sim.labels().policy.clone();
    let movement = sim.movement().as_str().to_string();
    sim.run(on_tick)?;
    let outcome = sim.finish()?;
    let wall_seconds = started.elapsed().as_secs_f64();
    let mut outputs = Vec::new();
    for (file, rows) in &outcome.tables {
        let path = out_dir.join(file);
        let bytes = std::fs::metadata(&path)
            .map_err(|source| EngineError::Io {
                path: path.clone(),
                source,
            })?
            .len();
        outputs.push(OutputFile {
            file: file.to_string(),
            rows: *rows,
            bytes,
            sha256: file_sha256(&path)?,
        });
    }
    let inputs = scenario
        .inputs
        .iter()
        .cloned()
        .chain(crate::learned::model_inputs(config, scenario, &policy)?)
        .collect();
    let manifest = Manifest {
        format: "movi-run/1",
        movi_version: build.version.clone(),
        git_commit: build.git_commit.clone(),
        seed: config.seed,
        policy,
        scenario: scenario.name.clone(),
        config: config.clone(),
        config_toml: config.to_toml_string(),
        inputs,
        network: scenario.network_report.clone(),
        requests: scenario.trips.len() as u64,
        history_trips: scenario.history.len() as u64,
        dropped_trips: scenario.dropped.clone(),
        movement,
        resampler_pool: scenario.pool_report.clone(),
        travel_times,
        demand_model,
        outputs,
        wall_seconds,
        complete: true,
    };
    manifest.write(out_dir)?;
    Ok(RunReport { outcome, manifest })
}
