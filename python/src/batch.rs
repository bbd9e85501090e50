//! `movi.prepare` and `movi.sweep`: the CLI's `movi prepare` and `movi sweep` over the same
//! library code (`movi_engine::prepared`, `movi_systems::sweep`); this file only converts
//! arguments and errors. Both run with the GIL released.

use crate::{ConfigError, MoviError, engine_err, guarded, lambda_explicit, parse_config};
use movi_engine::ingest::clean::CleaningRules;
use movi_engine::prepared::{self, CellSpec, DateWindow, PrepareSpec};
use movi_systems::BuildInfo;
use movi_systems::sweep::{self as sw, SweepError};
use pyo3::prelude::*;
use std::path::PathBuf;

/// A sweep error as the Python exception that fits it: what the user wrote wrong (an
/// axis, a policy, a seed count, a network that does not fit) is a `ConfigError`.
fn sweep_err(e: SweepError) -> PyErr {
    match e {
        SweepError::Failed { .. } | SweepError::Threads(_) => MoviError::new_err(e.to_string()),
        other => ConfigError::new_err(other.to_string()),
    }
}

fn window(field: &str, w: Option<(String, String)>) -> PyResult<Option<DateWindow>> {
    w.map(|(from, to)| DateWindow::parse(field, &from, &to).map_err(engine_err))
        .transpose()
}

/// Prepares a real-data scenario into `out` (`movi prepare`); returns the report
/// (`prepare_report.json`) as JSON. `rules` is (kind, text) as configs are: "path" or
/// "toml"; `test` and `train` are (first day, last day).
#[pyfunction]
#[pyo3(signature = (trips, zones, out, network=None, cells="paper", test=None, train=None, rules=None, seed=1, name=None, region_cells=5, cache=None, force=false))]
#[allow(clippy::too_many_arguments)]
pub fn prepare(
    py: Python<'_>,
    trips: Vec<PathBuf>,
    zones: PathBuf,
    out: PathBuf,
    network: Option<PathBuf>,
    cells: &str,
    test: Option<(String, String)>,
    train: Option<(String, String)>,
    rules: Option<(String, String)>,
    seed: u64,
    name: Option<String>,
    region_cells: u32,
    cache: Option<PathBuf>,
    force: bool,
) -> PyResult<String> {
    let rules = match rules {
        None => CleaningRules::default(),
        Some((kind, text)) => match kind.as_str() {
            "path" => CleaningRules::from_file(std::path::Path::new(&text)),
            _ => CleaningRules::from_toml_str(&text, "rules"),
        }
        .map_err(engine_err)?,
    };
    let spec = PrepareSpec {
        name: name.unwrap_or_else(|| prepared::spec::default_name(&out)),
        trips,
        network,
        cells: CellSpec::parse("cells", cells).map_err(engine_err)?,
        zones,
        out,
        test: window("test", test)?,
        train: window("train", train)?,
        rules,
        seed,
        region_cells,
        cache,
        force,
    };
    py.detach(|| {
        guarded(|| {
            let report = prepared::prepare(&spec).map_err(engine_err)?;
            serde_json::to_string(&report).map_err(|e| MoviError::new_err(e.to_string()))
        })
    })
}

/// What `sweep` returns: points run, points skipped (complete already), the notes the
/// CLI prints (λ adopted, warnings), and each point's directory relative to `out`.
type SweepOutcome = (usize, usize, Vec<String>, Vec<String>);

/// Runs a sweep into `out` (`movi sweep`): every policy × every combination of the axes
/// (`NAME=V1,V2,...`, the CLI's `--set`) × seeds 1..=`seeds`, `jobs` points at once.
/// `list_only`: expand and check the points, run nothing.
#[pyfunction]
#[pyo3(signature = (kind, text, out, axes, policies, seeds=1, scenario=None, jobs=None, list_only=false))]
#[allow(clippy::too_many_arguments)]
pub fn sweep(
    py: Python<'_>,
    kind: &str,
    text: &str,
    out: PathBuf,
    axes: Vec<String>,
    policies: Vec<String>,
    seeds: u64,
    scenario: Option<PathBuf>,
    jobs: Option<usize>,
    list_only: bool,
) -> PyResult<SweepOutcome> {
    let base = guarded(|| parse_config(kind, text))?;
    let axes = axes
        .iter()
        .map(|a| sw::parse_axis(a))
        .collect::<Result<Vec<_>, _>>()
        .map_err(sweep_err)?;
    let explicit = axes.iter().any(|a| a.key == "dispatch.lambda") || lambda_explicit(kind, text)?;
    let build = BuildInfo {
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_commit: None,
    };
    py.detach(|| {
        guarded(|| {
            let mut points = sw::points(&base, &policies, &axes, seeds).map_err(sweep_err)?;
            let notes =
                sw::prepare_dqn(&mut points, explicit, scenario.as_deref()).map_err(sweep_err)?;
            let dirs = points
                .iter()
                .map(|p| p.rel_dir.display().to_string())
                .collect();
            if list_only {
                return Ok((0, 0, notes, dirs));
            }
            let jobs =
                jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            // Python sweeps take no snapshots; a point a CLI sweep left with one resumes.
            let snap = movi_systems::SnapshotOptions::default();
            let r = sw::run_points(
                &points,
                &out,
                scenario.as_deref(),
                jobs,
                &build,
                &snap,
                &|| {},
            )
            .map_err(sweep_err)?;
            Ok((r.ran, r.skipped, notes, dirs))
        })
    })
}
