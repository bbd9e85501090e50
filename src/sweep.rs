//! `movi sweep`: the Cartesian product of policies × parameter values × seeds, run in
//! parallel into a hive-partitioned directory, resumable, and splittable across machines.
//!
//! Points are numbered in a fixed order — policy, then each `--set` in the order given,
//! then seed — so `--list` and `--point K` agree on every machine, and a Slurm job array
//! (`--emit-slurm`) runs point `$SLURM_ARRAY_TASK_ID` per task into the same layout:
//! `DIR/policy=rhc/lambda=20/horizon=3/seed=1/{summary,timeseries,...}.parquet` (values
//! percent-encoded where they hold anything but letters, digits and `._+-:`, so that a path
//! value stays one level). A point whose `manifest.json` is complete, records the same
//! configuration and whose listed outputs all match their recorded size and SHA-256 is
//! skipped on a rerun; anything else (a crash, a changed config, a deleted or truncated
//! file) is run again.

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_systems::{BuildInfo, RunEnd, SnapshotOptions, run_to_dir_snapshotted};
use rayon::prelude::*;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// One axis of the sweep: a config key and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// The name used in directory names (`lambda`).
    pub name: String,
    /// The dotted config key (`dispatch.lambda`).
    pub key: String,
    /// The values, as TOML literals.
    pub values: Vec<String>,
}

/// Short names for the keys users sweep most.
fn resolve_key(name: &str) -> String {
    match name {
        "lambda" => "dispatch.lambda".into(),
        "horizon" => "dispatch.horizon".into(),
        "cycle" | "cycle_min" => "dispatch.cycle_min".into(),
        "fleet" | "vehicles" => "fleet.size".into(),
        "demand_scale" => "demand.scale".into(),
        "day" => "sim.start".into(),
        other => other.into(),
    }
}

/// Parses `--set name=v1,v2,...`.
pub fn parse_axis(arg: &str) -> Result<Axis> {
    let (name, values) = arg
        .split_once('=')
        .with_context(|| format!("--set {arg}: expected NAME=VALUE[,VALUE...]"))?;
    let name = name.trim();
    let values: Vec<String> = values
        .split(',')
        .map(|v| v.trim().to_string())
        .filter(|v| !v.is_empty())
        .collect();
    if name.is_empty() || values.is_empty() {
        bail!("--set {arg}: expected NAME=VALUE[,VALUE...]");
    }
    // `day=YYYY-MM-DD,...`: each day its own simulation from 4 a.m. (the paper's protocol).
    let values = if name == "day" {
        values
            .iter()
            .map(|v| {
                chrono::NaiveDate::parse_from_str(v, "%Y-%m-%d")
                    .map(|d| format!("\"{d}T04:00:00\""))
                    .with_context(|| format!("--set day={v}: expected a date YYYY-MM-DD"))
            })
            .collect::<Result<Vec<_>>>()?
    } else {
        values
    };
    Ok(Axis {
        name: name.replace('.', "_"),
        key: resolve_key(name),
        values,
    })
}

/// One point of the sweep.
#[derive(Debug, Clone)]
pub struct Point {
    /// Its index.
    pub index: usize,
    /// Its resolved configuration.
    pub config: SimConfig,
    /// Its directory, relative to the sweep's.
    pub rel_dir: PathBuf,
}

/// Expands the product; every point's config is validated here, before anything runs.
pub fn points(
    base: &SimConfig,
    policies: &[String],
    axes: &[Axis],
    seeds: u64,
) -> Result<Vec<Point>> {
    let mut combos: Vec<Vec<(usize, usize)>> = vec![Vec::new()];
    for (a, axis) in axes.iter().enumerate() {
        combos = combos
            .into_iter()
            .flat_map(|c| {
                (0..axis.values.len()).map(move |v| {
                    let mut c = c.clone();
                    c.push((a, v));
                    c
                })
            })
            .collect();
    }
    let mut out = Vec::new();
    for policy in policies {
        for combo in &combos {
            for seed in 1..=seeds {
                let mut config = base.clone();
                config.dispatch.policy = policy.clone();
                config.seed = seed;
                let mut rel = PathBuf::from(format!("policy={policy}"));
                for &(a, v) in combo {
                    let axis = &axes[a];
                    config
                        .apply_override(&format!("{}={}", axis.key, axis.values[v]))
                        .with_context(|| format!("sweep axis {}", axis.name))?;
                    // Quotes of TOML strings stay out of directory names, and a value
                    // is one directory level whatever it holds (a path: `a/b`).
                    rel.push(format!(
                        "{}={}",
                        axis.name,
                        encode_value(axis.values[v].trim_matches('"'))
                    ));
                }
                rel.push(format!("seed={seed}"));
                out.push(Point {
                    index: out.len(),
                    config,
                    rel_dir: rel,
                });
            }
        }
    }
    Ok(out)
}

/// DQN points run at their network's λ unless the sweep sets λ (`explicit`); every DQN
/// point's network is checked before anything runs, so a λ without a network fails at once,
/// naming the network to train (`models.dqn` may hold `{lambda}`: one network per λ).
/// Returns the notes to print (adopted λ, warnings about old checkpoints), once each.
pub fn prepare_dqn(
    points: &mut [Point],
    explicit: bool,
    scenario_dir: Option<&Path>,
) -> Result<Vec<String>> {
    let mut notes = std::collections::BTreeSet::new();
    let mut failures = Vec::new();
    // `auto` picks the shipped network by the scenario's stamp: one prepared scenario has
    // one stamp; the synthetic city's depends on each point's `synthetic` section.
    let mut prepared_stamp: Option<movi_systems::learned::ScenarioStamp> = None;
    for p in points.iter_mut() {
        let here = match (scenario_dir, &prepared_stamp) {
            (Some(_), Some(s)) => Some(s.clone()),
            _ => {
                let s = crate::network::auto_stamp(&p.config, scenario_dir)?;
                if scenario_dir.is_some() && s.is_some() {
                    prepared_stamp.clone_from(&s);
                }
                s
            }
        };
        match crate::network::prepare(&mut p.config, explicit, here.as_ref()) {
            Ok(n) => notes.extend(n),
            Err(e) => failures.push(format!(
                "point {} ({}): {e:#}",
                p.index,
                p.rel_dir.display()
            )),
        }
    }
    if !failures.is_empty() {
        failures.dedup();
        bail!(
            "{} DQN point(s) have no usable network:\n  {}",
            failures.len(),
            failures.join("\n  ")
        );
    }
    Ok(notes.into_iter().collect())
}

/// A value as one hive directory level: percent-encoding (as pyarrow and Polars decode
/// hive values) of every byte outside `A-Z a-z 0-9 . _ + - :` (`:` stays, for the
/// times of `day=`), so `/`, `\`, `%`, `=` and spaces never split or confuse the layout.
pub fn encode_value(v: &str) -> String {
    let mut out = String::with_capacity(v.len());
    for b in v.bytes() {
        if b.is_ascii_alphanumeric() || b"._+-:".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// Whether a point's directory holds a complete run of exactly this configuration: the
/// manifest is complete, records the same configuration, and every output it lists is
/// there with its recorded size and SHA-256.
pub fn is_done(dir: &Path, config: &SimConfig) -> bool {
    let Ok(text) = std::fs::read_to_string(dir.join("manifest.json")) else {
        return false;
    };
    let Ok(m) = serde_json::from_str::<serde_json::Value>(&text) else {
        return false;
    };
    m["config_toml"].as_str() == Some(config.to_toml_string().as_str())
        && movi_engine::manifest::verify_run_dir(dir, true).is_none()
}

/// What [`run_points`] did.
#[derive(Debug, Clone, Copy, Default)]
pub struct Ran {
    /// Points run to the end.
    pub ran: usize,
    /// Points already complete.
    pub skipped: usize,
    /// Points stopped by a signal (with a snapshot) or not started after one.
    pub stopped: usize,
}

/// One point: resumed from its snapshot if it has one (a snapshot another configuration
/// left is set aside: the point starts afresh), else run from the start.
fn run_point(
    p: &Point,
    dir: &Path,
    scenario_dir: Option<&Path>,
    build: &BuildInfo,
    snap: &SnapshotOptions,
) -> Result<RunEnd> {
    let scenario = Scenario::for_run(&p.config, scenario_dir)?;
    let resume =
        movi_systems::run::snapshot_path(dir).is_file() && !movi_systems::run::run_is_complete(dir);
    let opts = |resume| SnapshotOptions {
        resume,
        ..snap.clone()
    };
    if resume {
        match run_to_dir_snapshotted(&p.config, &scenario, dir, build, None, &opts(true), |_| {}) {
            Ok(end) => return Ok(end),
            Err(movi_systems::SystemsError::Engine(
                e @ movi_engine::EngineError::Snapshot { .. },
            )) => {
                eprintln!(
                    "movi sweep: point {}: {e}; running it from the start",
                    p.index
                );
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(run_to_dir_snapshotted(
        &p.config,
        &scenario,
        dir,
        build,
        None,
        &opts(false),
        |_| {},
    )?)
}

/// Runs the given points with `jobs` threads, with snapshots as `snap` says (a point
/// holding a snapshot resumes from it); a set stop flag stops the running points with a
/// snapshot and starts no more.
pub fn run_points(
    points: &[Point],
    out: &Path,
    scenario_dir: Option<&Path>,
    jobs: usize,
    build: &BuildInfo,
    quiet: bool,
    snap: &SnapshotOptions,
) -> Result<Ran> {
    let bar = ProgressBar::new(points.len() as u64);
    if quiet || !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("sweep [{bar:40}] {pos}/{len} points (eta {eta})")
            .expect("valid template"),
    );
    let skipped = AtomicUsize::new(0);
    let stopped = AtomicUsize::new(0);
    let stop_set = || snap.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()
        .context("starting the sweep's threads")?;
    let failures: Vec<String> = pool.install(|| {
        points
            .par_iter()
            .filter_map(|p| {
                let dir = out.join(&p.rel_dir);
                let result = (|| -> Result<()> {
                    if is_done(&dir, &p.config) {
                        skipped.fetch_add(1, Ordering::Relaxed);
                        return Ok(());
                    }
                    if stop_set() {
                        stopped.fetch_add(1, Ordering::Relaxed);
                        return Ok(());
                    }
                    if let RunEnd::Stopped { .. } = run_point(p, &dir, scenario_dir, build, snap)? {
                        stopped.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(())
                })();
                bar.inc(1);
                result
                    .err()
                    .map(|e| format!("point {} ({}): {e:#}", p.index, p.rel_dir.display()))
            })
            .collect()
    });
    bar.finish_and_clear();
    if !failures.is_empty() {
        bail!(
            "{} of {} points failed:\n  {}",
            failures.len(),
            points.len(),
            failures.join("\n  ")
        );
    }
    let skipped = skipped.load(Ordering::Relaxed);
    let stopped = stopped.load(Ordering::Relaxed);
    Ok(Ran {
        ran: points.len() - skipped - stopped,
        skipped,
        stopped,
    })
}
