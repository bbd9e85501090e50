//! Parameter sweeps (`movi sweep`, `movi.sweep` in Python): the Cartesian product of
//! policies × parameter values × seeds, run in parallel into a hive-partitioned directory,
//! resumable, and splittable across machines.
//!
//! Points are numbered in a fixed order — policy, then each axis in the order given, then
//! seed — so a listing and a single point agree on every machine, and a Slurm job array
//! runs point `$SLURM_ARRAY_TASK_ID` per task into the same layout:
//! `DIR/policy=rhc/lambda=20/horizon=3/seed=1/{summary,timeseries,...}.parquet` (values
//! percent-encoded where they hold anything but letters, digits and `._+-:`, so that a path
//! value stays one level). A point whose `manifest.json` is complete, records the same
//! configuration and whose listed outputs all match their recorded size and SHA-256 is
//! skipped on a rerun; a point whose directory holds a snapshot (a run stopped by a signal,
//! or killed after a periodic snapshot) resumes from it; anything else (a crash, a changed
//! config, a deleted or truncated file) is run again.
//!
//! The CLI and the Python module both call this code; only the progress display and the
//! Slurm scripts stay in the CLI.

use crate::policies::POLICY_NAMES;
use crate::policies::dqn::network;
use crate::{BuildInfo, RunEnd, SnapshotOptions, run_to_dir_snapshotted};
use movi_engine::EngineError;
use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Most seeds a sweep takes (each is a point per combination).
pub const MAX_SEEDS: u64 = 100_000;

/// Why a sweep could not be expanded or run. Every message names the axis, point or
/// policy it is about.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SweepError {
    /// An axis is not `NAME=VALUE[,VALUE...]` (or a `day=` value is not a date).
    #[error("--set {arg}: {problem}")]
    Axis {
        /// The axis as given.
        arg: String,
        /// What is wrong with it.
        problem: String,
    },
    /// An axis value the configuration rejects (the message names the field).
    #[error("sweep axis {axis}: {source}")]
    AxisValue {
        /// The axis name.
        axis: String,
        /// The configuration's error.
        source: EngineError,
    },
    /// A point whose values, together, the configuration rejects (each axis's value is
    /// of the right type, but fields checked against each other disagree).
    #[error("sweep point {point}: {source}")]
    PointValue {
        /// The point's directory, naming its values.
        point: String,
        /// The configuration's error.
        source: EngineError,
    },
    /// A policy name `movi policies` does not list.
    #[error("unknown policy `{0}`; known policies: {names}", names = POLICY_NAMES.join(", "))]
    UnknownPolicy(String),
    /// A seed count outside `1..=MAX_SEEDS`.
    #[error("--seeds {0}: expected 1..={MAX_SEEDS} seeds")]
    Seeds(u64),
    /// DQN points whose network is missing or does not fit them (one line per point).
    #[error("{} DQN point(s) have no usable network:\n  {}", .0.len(), .0.join("\n  "))]
    NoNetwork(Vec<String>),
    /// Points that failed to run (one line per point, naming its directory).
    #[error("{} of {total} points failed:\n  {}", failures.len(), failures.join("\n  "))]
    Failed {
        /// One line per failed point.
        failures: Vec<String>,
        /// Points asked for.
        total: usize,
    },
    /// The sweep's threads could not be started.
    #[error("starting the sweep's threads: {0}")]
    Threads(String),
}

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

/// Parses an axis `name=v1,v2,...` (the CLI's `--set`).
pub fn parse_axis(arg: &str) -> Result<Axis, SweepError> {
    let bad = || SweepError::Axis {
        arg: arg.into(),
        problem: "expected NAME=VALUE[,VALUE...]".into(),
    };
    let (name, values) = arg.split_once('=').ok_or_else(bad)?;
    let name = name.trim();
    let values: Vec<String> = values
        .split(',')
        .map(|v| v.trim().to_string())
        .filter(|v| !v.is_empty())
        .collect();
    if name.is_empty() || values.is_empty() {
        return Err(bad());
    }
    // `day=YYYY-MM-DD,...`: each day its own simulation from 4 a.m. (the paper's protocol).
    let values = if name == "day" {
        values
            .iter()
            .map(|v| {
                chrono::NaiveDate::parse_from_str(v, "%Y-%m-%d")
                    .map(|d| format!("\"{d}T04:00:00\""))
                    .map_err(|_| SweepError::Axis {
                        arg: format!("day={v}"),
                        problem: "expected a date YYYY-MM-DD".into(),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?
    } else {
        values
    };
    Ok(Axis {
        name: name.replace('.', "_"),
        key: resolve_key(name),
        values,
    })
}

/// Checks that every policy is one `movi policies` lists.
pub fn check_policies(policies: &[String]) -> Result<(), SweepError> {
    match policies
        .iter()
        .find(|p| !POLICY_NAMES.contains(&p.as_str()))
    {
        Some(p) => Err(SweepError::UnknownPolicy(p.clone())),
        None => Ok(()),
    }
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
) -> Result<Vec<Point>, SweepError> {
    check_policies(policies)?;
    if seeds == 0 || seeds > MAX_SEEDS {
        return Err(SweepError::Seeds(seeds));
    }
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
                // Each axis's value is set, then the point validated once: fields checked
                // against each other are judged on the point's final values, whatever the
                // order of the axes.
                for &(a, v) in combo {
                    let axis = &axes[a];
                    config
                        .set_override(&format!("{}={}", axis.key, axis.values[v]))
                        .map_err(|source| SweepError::AxisValue {
                            axis: axis.name.clone(),
                            source,
                        })?;
                    // Quotes of TOML strings stay out of directory names, and a value
                    // is one directory level whatever it holds (a path: `a/b`).
                    rel.push(format!(
                        "{}={}",
                        axis.name,
                        encode_value(axis.values[v].trim_matches('"'))
                    ));
                }
                rel.push(format!("seed={seed}"));
                config.validate().map_err(|source| {
                    // The failing field's own axis, if it has one; else the point.
                    let field = match &source {
                        EngineError::ConfigValue { field, .. } => Some(field.as_str()),
                        _ => None,
                    };
                    match combo
                        .iter()
                        .find(|&&(a, _)| Some(axes[a].key.as_str()) == field)
                    {
                        Some(&(a, _)) => SweepError::AxisValue {
                            axis: axes[a].name.clone(),
                            source,
                        },
                        None => SweepError::PointValue {
                            point: rel.display().to_string(),
                            source,
                        },
                    }
                })?;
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
) -> Result<Vec<String>, SweepError> {
    let mut notes = std::collections::BTreeSet::new();
    let mut failures = Vec::new();
    // `auto` picks the shipped network by the scenario's stamp: one prepared scenario has
    // one stamp; the synthetic city's depends on each point's `synthetic` section.
    let mut prepared_stamp: Option<crate::learned::ScenarioStamp> = None;
    for p in points.iter_mut() {
        let cached = scenario_dir.and(prepared_stamp.clone());
        let here = match cached {
            Some(s) => Ok(Some(s)),
            None => network::auto_stamp(&p.config, scenario_dir).inspect(|s| {
                if scenario_dir.is_some() && s.is_some() {
                    prepared_stamp.clone_from(s);
                }
            }),
        };
        let prepared = here.and_then(|here| {
            network::prepare_run(&mut p.config, explicit, here.as_ref()).map_err(Into::into)
        });
        match prepared {
            Ok(n) => notes.extend(n),
            Err(e) => failures.push(format!("point {} ({}): {e}", p.index, p.rel_dir.display())),
        }
    }
    if !failures.is_empty() {
        failures.dedup();
        return Err(SweepError::NoNetwork(failures));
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Ran {
    /// Points run to the end.
    pub ran: usize,
    /// Points already complete.
    pub skipped: usize,
    /// Points stopped by a signal (with a snapshot) or not started after one.
    pub stopped: usize,
}

/// One point: resumed from its snapshot if it has one (a snapshot another configuration
/// left is set aside with a note: the point starts afresh), else run from the start.
fn run_point(
    p: &Point,
    dir: &Path,
    scenario_dir: Option<&Path>,
    build: &BuildInfo,
    snap: &SnapshotOptions,
) -> Result<RunEnd, crate::SystemsError> {
    let scenario = Scenario::for_run(&p.config, scenario_dir)?;
    let opts = |resume| SnapshotOptions {
        resume,
        ..snap.clone()
    };
    // Resumes and stops are said on stderr, naming the point: in a cluster's task log they
    // are how one tells a resumed point from one run again from the start.
    let said = |end: RunEnd| {
        if let RunEnd::Stopped { tick, .. } = &end {
            eprintln!(
                "movi sweep: point {}: stopped after tick {tick} with a snapshot",
                p.index
            );
        }
        end
    };
    if crate::run::snapshot_path(dir).is_file() && !crate::run::run_is_complete(dir) {
        eprintln!("movi sweep: point {}: resuming from its snapshot", p.index);
        match run_to_dir_snapshotted(&p.config, &scenario, dir, build, None, &opts(true), |_| {}) {
            Ok(end) => return Ok(said(end)),
            Err(crate::SystemsError::Engine(e @ EngineError::Snapshot { .. })) => {
                eprintln!(
                    "movi sweep: point {}: {e}; running it from the start",
                    p.index
                );
            }
            Err(e) => return Err(e),
        }
    }
    run_to_dir_snapshotted(&p.config, &scenario, dir, build, None, &opts(false), |_| {}).map(said)
}

/// Runs the given points with `jobs` threads, calling `on_point` after each (a progress
/// bar), with snapshots as `snap` says: a point holding a snapshot resumes from it, and a
/// set stop flag stops the running points with a snapshot and starts no more.
pub fn run_points(
    points: &[Point],
    out: &Path,
    scenario_dir: Option<&Path>,
    jobs: usize,
    build: &BuildInfo,
    snap: &SnapshotOptions,
    on_point: &(dyn Fn() + Sync),
) -> Result<Ran, SweepError> {
    let skipped = AtomicUsize::new(0);
    let stopped = AtomicUsize::new(0);
    let stop_set = || snap.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()
        .map_err(|e| SweepError::Threads(e.to_string()))?;
    let failures: Vec<String> = pool.install(|| {
        points
            .par_iter()
            .filter_map(|p| {
                let dir = out.join(&p.rel_dir);
                let result = (|| -> Result<(), crate::SystemsError> {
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
                on_point();
                result
                    .err()
                    .map(|e| format!("point {} ({}): {e}", p.index, p.rel_dir.display()))
            })
            .collect()
    });
    if !failures.is_empty() {
        return Err(SweepError::Failed {
            failures,
            total: points.len(),
        });
    }
    let skipped = skipped.load(Ordering::Relaxed);
    let stopped = stopped.load(Ordering::Relaxed);
    Ok(Ran {
        ran: points.len() - skipped - stopped,
        skipped,
        stopped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_parse_and_expand_in_order() {
        let axes = [
            parse_axis("lambda=10,20").unwrap(),
            parse_axis("day=2016-06-06").unwrap(),
        ];
        assert_eq!(axes[0].key, "dispatch.lambda");
        assert_eq!(axes[1].values, ["\"2016-06-06T04:00:00\""]);
        let pts = points(&SimConfig::default(), &["none".into()], &axes, 2).unwrap();
        let dirs: Vec<String> = pts
            .iter()
            .map(|p| p.rel_dir.display().to_string())
            .collect();
        assert_eq!(
            dirs[..2],
            [
                "policy=none/lambda=10/day=2016-06-06T04:00:00/seed=1",
                "policy=none/lambda=10/day=2016-06-06T04:00:00/seed=2"
            ]
        );
        assert_eq!(pts[2].config.dispatch.lambda, 20.0);
    }

    #[test]
    fn bad_axes_policies_and_seeds_name_what_is_wrong() {
        assert!(
            parse_axis("lambda")
                .unwrap_err()
                .to_string()
                .contains("NAME=VALUE")
        );
        assert!(
            parse_axis("day=6 June")
                .unwrap_err()
                .to_string()
                .contains("YYYY-MM-DD")
        );
        let base = SimConfig::default();
        let neg = [parse_axis("lambda=-5").unwrap()];
        let e = points(&base, &["none".into()], &neg, 1).unwrap_err();
        assert!(e.to_string().contains("dispatch.lambda"), "{e}");
        let e = points(&base, &["nope".into()], &[], 1).unwrap_err();
        assert!(e.to_string().contains("unknown policy `nope`"), "{e}");
        assert!(matches!(
            points(&base, &["none".into()], &[], 0),
            Err(SweepError::Seeds(0))
        ));
    }

    /// Regression: each axis's value was validated on its own, so a sweep of short runs
    /// without warm-up failed at its first point whatever its values.
    #[test]
    fn a_point_is_validated_on_all_its_values() {
        let axes = [
            parse_axis("sim.duration_min=30,60").unwrap(),
            parse_axis("sim.warmup_min=0,10").unwrap(),
        ];
        let pts = points(&SimConfig::default(), &["none".into()], &axes, 1).unwrap();
        let got: Vec<(u32, u32)> = pts
            .iter()
            .map(|p| (p.config.sim.duration_min, p.config.sim.warmup_min))
            .collect();
        assert_eq!(got, [(30, 0), (30, 10), (60, 0), (60, 10)]);
        // A failing field with an axis of its own names the axis; another, the point.
        // The default warm-up (30 min) is as long as these runs: the point is named.
        let clash = [parse_axis("sim.duration_min=30").unwrap()];
        let e = points(&SimConfig::default(), &["none".into()], &clash, 1).unwrap_err();
        assert!(matches!(e, SweepError::PointValue { .. }), "{e}");
        assert!(
            e.to_string().contains("sim_duration_min=30")
                && e.to_string().contains("sim.warmup_min"),
            "{e}"
        );
        let neg = [
            parse_axis("lambda=-5").unwrap(),
            parse_axis("sim.warmup_min=0").unwrap(),
        ];
        let e = points(&SimConfig::default(), &["none".into()], &neg, 1).unwrap_err();
        assert!(
            matches!(&e, SweepError::AxisValue { axis, .. } if axis == "lambda"),
            "{e}"
        );
    }

    #[test]
    fn values_stay_one_directory_level() {
        assert_eq!(encode_value("a/b c%"), "a%2Fb%20c%25");
        assert_eq!(encode_value("2016-06-06T04:00:00"), "2016-06-06T04:00:00");
    }
}
