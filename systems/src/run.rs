//! One complete run into an output directory: simulate, write every table, write the
//! manifest last (so a directory with `complete: true` in its manifest is whole). With
//! [`SnapshotOptions`] the run also writes snapshots into the directory as it goes, stops
//! on request with one, and resumes from one (see [`crate::snapshot`]).

use crate::error::SystemsError;
use crate::record::{OutputMode, RecordOutcome};
use crate::sim::SimulationBuilder;
use movi_engine::EngineError;
use movi_engine::clock::SimClock;
use movi_engine::config::SimConfig;
use movi_engine::manifest::{Manifest, OutputFile, file_sha256};
use movi_engine::policy::{DispatchPolicy, Policy};
use movi_engine::scenario::Scenario;
use movi_engine::snapshot::Snapshot;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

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
    /// Snapshots this process took and restored.
    pub snapshots: SnapshotStats,
}

/// What snapshots cost a run (wall-clock timings of this process).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SnapshotStats {
    /// Snapshots written.
    pub taken: u32,
    /// Size of the last one, bytes.
    pub last_bytes: u64,
    /// Seconds the last one took (state captured, tables checkpointed, file written).
    pub last_seconds: f64,
    /// Seconds the slowest one took.
    pub max_seconds: f64,
    /// Seconds reading, checking and restoring the snapshot resumed from (beyond building
    /// the simulation), if resumed.
    pub restore_seconds: Option<f64>,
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
    match run_to_dir_snapshotted(
        config,
        scenario,
        out_dir,
        build,
        policy,
        &SnapshotOptions::default(),
        on_tick,
    )? {
        RunEnd::Finished(report) => Ok(*report),
        RunEnd::Stopped { .. } => unreachable!("a run without snapshot options never stops"),
    }
}

/// When a run takes snapshots, and whether it resumes from one (see [`crate::snapshot`]).
/// Any of them makes the run spool its tables (see [`OutputMode`]).
#[derive(Debug, Clone, Default)]
pub struct SnapshotOptions {
    /// Wall-clock time between snapshots.
    pub every: Option<Duration>,
    /// Completed ticks between snapshots (`tick % n == 0`).
    pub every_ticks: Option<u64>,
    /// Set (by a signal handler) to ask for a snapshot and a stop at the next tick
    /// boundary.
    pub stop: Option<Arc<AtomicBool>>,
    /// Continue from the snapshot in the output directory instead of starting afresh.
    pub resume: bool,
    /// Print a line to stderr for every snapshot written and the one restored.
    pub report: bool,
    /// For tests of crash safety: abort the process (no destructors, no flushing, as a
    /// kill -9 would) right after this tick and its snapshot, if one is due.
    pub abort_after_tick: Option<u64>,
}

impl SnapshotOptions {
    /// Whether the run must be able to snapshot.
    pub fn enabled(&self) -> bool {
        self.every.is_some() || self.every_ticks.is_some() || self.stop.is_some() || self.resume
    }
}

/// How a run with [`SnapshotOptions`] ended.
#[derive(Debug)]
pub enum RunEnd {
    /// It ran to the end: every output and the manifest are written.
    Finished(Box<RunReport>),
    /// It was asked to stop: a snapshot is written, the outputs are not.
    Stopped {
        /// The snapshot.
        snapshot: PathBuf,
        /// Ticks completed.
        tick: u64,
        /// What the snapshots cost.
        stats: SnapshotStats,
    },
}

/// The snapshot file of a run directory.
pub fn snapshot_path(out_dir: &Path) -> PathBuf {
    out_dir
        .join(movi_engine::snapshot::SNAPSHOT_DIR)
        .join(movi_engine::snapshot::SNAPSHOT_FILE)
}

fn refuse(dir: &Path, message: String) -> SystemsError {
    SystemsError::Engine(EngineError::Snapshot {
        path: dir.to_path_buf(),
        message,
    })
}

/// [`run_to_dir_with`], taking snapshots and resuming from them as `opts` say; stops
/// (with a snapshot) when `opts.stop` is set. Resuming a directory whose manifest says
/// the run is complete, or one without a snapshot, is an error saying so.
pub fn run_to_dir_snapshotted(
    config: &SimConfig,
    scenario: &Scenario,
    out_dir: &Path,
    build: &BuildInfo,
    policy: Option<Box<dyn DispatchPolicy>>,
    opts: &SnapshotOptions,
    mut on_tick: impl FnMut(&SimClock),
) -> Result<RunEnd, SystemsError> {
    // Never into a scenario (whatever the path's spelling); and nothing of an earlier run
    // survives beside this one's manifest (see movi_engine::outdir).
    movi_engine::outdir::guard_run_out(out_dir, scenario.source_dir.as_deref())?;
    let started = Instant::now();
    let snap_path = snapshot_path(out_dir);
    let mut builder = SimulationBuilder::new(config, scenario).output_dir(out_dir);
    if let Some(p) = policy {
        builder = builder.policy(p);
    }
    let mut stats = SnapshotStats::default();
    let mut sim = if opts.resume {
        if run_is_complete(out_dir) {
            return Err(refuse(
                out_dir,
                "the run is finished (its manifest.json says complete): nothing to resume".into(),
            ));
        }
        if !snap_path.is_file() {
            return Err(refuse(
                out_dir,
                format!(
                    "holds no snapshot to resume ({} is missing)",
                    snap_path.display()
                ),
            ));
        }
        let t = Instant::now();
        let snap = Snapshot::read(&snap_path)?;
        let (sim, build_s) = builder.restore_timed(&snap, &snap_path)?;
        let restore_s = t.elapsed().as_secs_f64() - build_s;
        stats.restore_seconds = Some(restore_s);
        if opts.report {
            eprintln!(
                "resumed after tick {}: snapshot read and restored in {restore_s:.3} s \
                 (building the simulation: {build_s:.3} s)",
                snap.header.tick
            );
        }
        sim
    } else {
        std::fs::create_dir_all(out_dir).map_err(|source| EngineError::Io {
            path: out_dir.to_path_buf(),
            source,
        })?;
        movi_engine::outdir::clear_previous_run(out_dir)?;
        let mode = if opts.enabled() {
            OutputMode::Spooled
        } else {
            OutputMode::Direct
        };
        builder.output_mode(mode).build()?
    };
    if opts.enabled() {
        // A policy that cannot save its state fails here, not at the first snapshot.
        sim.world
            .resource::<Policy>()
            .0
            .save_state()
            .map_err(|e| refuse(out_dir, format!("cannot take snapshots: {e}")))?;
    }
    let mut last = Instant::now();
    while !sim.finished() {
        sim.step()?;
        on_tick(sim.clock());
        if sim.finished() {
            break;
        }
        let tick = sim.clock().tick;
        let stop = opts.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst));
        let due = stop
            || opts.every_ticks.is_some_and(|n| n > 0 && tick % n == 0)
            || opts.every.is_some_and(|d| last.elapsed() >= d);
        if due {
            let t = Instant::now();
            let path = sim.snapshot_to(out_dir)?;
            let s = t.elapsed().as_secs_f64();
            stats.taken += 1;
            stats.last_seconds = s;
            stats.max_seconds = stats.max_seconds.max(s);
            stats.last_bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
            if opts.report {
                eprintln!(
                    "snapshot after tick {tick}: {:.1} MB in {s:.3} s ({})",
                    stats.last_bytes as f64 / 1e6,
                    path.display()
                );
            }
            last = Instant::now();
        }
        if stop {
            return Ok(RunEnd::Stopped {
                snapshot: snap_path,
                tick,
                stats,
            });
        }
        if opts.abort_after_tick == Some(tick) {
            std::process::abort();
        }
    }
    let mut report = finish_run(sim, config, scenario, out_dir, build, started)?;
    report.snapshots = stats;
    // The run is whole: its snapshot (and the emptied spool) would only say otherwise.
    let dir = out_dir.join(movi_engine::snapshot::SNAPSHOT_DIR);
    if dir.is_dir() {
        std::fs::remove_dir_all(&dir).map_err(|source| EngineError::Io { path: dir, source })?;
    }
    Ok(RunEnd::Finished(Box::new(report)))
}

/// Whether `dir` holds a complete run's manifest.
pub fn run_is_complete(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join(movi_engine::outdir::RUN_MARKER))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| v["complete"] == serde_json::Value::Bool(true))
}

/// Finishes `sim` into `out_dir`: every table, then the manifest.
fn finish_run(
    sim: crate::sim::Simulation,
    config: &SimConfig,
    scenario: &Scenario,
    out_dir: &Path,
    build: &BuildInfo,
    started: Instant,
) -> Result<RunReport, SystemsError> {
    let demand_model = sim.demand_model_name().to_string();
    let travel_times = sim.travel_times_name().to_string();
    let policy = sim.labels().policy.clone();
    let movement = sim.movement().as_str().to_string();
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
    Ok(RunReport {
        outcome,
        manifest,
        snapshots: SnapshotStats::default(),
    })
}
