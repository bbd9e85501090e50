//! # movi from Python: the `movi._movi` extension module
//!
//! Thin PyO3 bindings over the Rust crates, which stay the source of truth: configs are
//! parsed by `SimConfig` (the CLI's errors, naming the field), runs go through
//! `movi_systems::run_to_dir_with` (the CLI's code path), and the environments are
//! `movi_systems::env`'s. This crate only converts between Python objects and Rust values;
//! the `movi` Python package (python/movi/) wraps it in Gymnasium and PettingZoo classes.
//!
//! Panics never cross into Python: every entry point runs under `catch_unwind` and turns a
//! panic into `movi.MoviError` (PyO3 would raise its `PanicException`, a `BaseException`).
//! The simulation runs with the GIL released; a Python policy re-acquires it to decide.

mod agents;
mod batch;
mod convert;
mod fleet;
mod policy;

use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_systems::BuildInfo;
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;

create_exception!(
    _movi,
    ConfigError,
    PyValueError,
    "A configuration that SimConfig rejects: an unknown key, a value out of range (the message names the field, as the CLI's)."
);
create_exception!(
    _movi,
    MoviError,
    PyRuntimeError,
    "A simulation that could not be built or run (scenario, model, output errors; an internal panic)."
);

/// A Rust error as the Python exception that fits it.
pub(crate) fn engine_err(e: movi_engine::EngineError) -> PyErr {
    use movi_engine::EngineError as E;
    match e {
        E::ConfigParse { .. } | E::ConfigValue { .. } | E::ConfigRead { .. } => {
            ConfigError::new_err(e.to_string())
        }
        other => MoviError::new_err(other.to_string()),
    }
}

/// A systems error as a Python exception (config errors as `ConfigError`).
pub(crate) fn systems_err(e: movi_systems::SystemsError) -> PyErr {
    match e {
        movi_systems::SystemsError::Engine(e) => engine_err(e),
        other => MoviError::new_err(other.to_string()),
    }
}

/// Runs `f` on one of rayon's pool threads while the calling thread waits asleep, as the
/// CLI runs everything (its main thread joins the pool): the stages' serial work and their
/// parallel routes then share the pool's threads, one per core. Run on Python's thread, the
/// serial work had gone on beside the pool's workers, which spin a while after each
/// parallel stage: three busy threads on two cores (`movi.run` of the paper-scale
/// no-dispatch day, six runs each alternating: 5.22 → 4.18 s median wall). Where a step runs
/// never changes what it computes.
pub(crate) fn on_pool<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    rayon::scope(|_| f())
}

/// Runs `f`, turning a panic into `MoviError`.
pub(crate) fn guarded<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| payload.downcast_ref::<&str>().copied())
                .unwrap_or("unknown panic");
            Err(MoviError::new_err(format!(
                "internal error (a panic in movi): {msg}"
            )))
        }
    }
}

/// Parses a configuration given as `kind` = "default" (ignores `text`), "json" (a dict,
/// dumped by the Python side), "toml" (a document) or "path" (a TOML file).
pub(crate) fn parse_config(kind: &str, text: &str) -> PyResult<SimConfig> {
    let parsed = match kind {
        "default" => Ok(SimConfig::default()),
        "toml" => SimConfig::from_toml_str(text, "config string"),
        "path" => SimConfig::from_file(std::path::Path::new(text)),
        "json" => SimConfig::from_toml_str(&json_to_toml(text, "config dict")?, "config dict"),
        other => {
            return Err(PyValueError::new_err(format!(
                "unknown config kind {other}"
            )));
        }
    };
    parsed.map_err(engine_err)
}

/// A dict (as JSON) as a TOML document; `what` names it in errors.
pub(crate) fn json_to_toml(text: &str, what: &str) -> PyResult<String> {
    let err = |e: &dyn std::fmt::Display| ConfigError::new_err(format!("{what}: {e}"));
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| err(&e))?;
    let doc = toml::Value::try_from(value).map_err(|e| err(&e))?;
    toml::to_string(&doc).map_err(|e| err(&e))
}

/// A dict (as JSON) as a TOML document (cleaning rules given as a dict).
#[pyfunction]
fn dict_to_toml(json: &str) -> PyResult<String> {
    json_to_toml(json, "dict")
}

/// Whether the configuration sets `dispatch.lambda` itself: then a DQN run uses that λ
/// (refused if its network was trained with another), else the network's (as the CLI).
pub(crate) fn lambda_explicit(kind: &str, text: &str) -> PyResult<bool> {
    use movi_systems::policies::dqn::network::lambda_set_in_toml;
    Ok(match kind {
        "toml" => lambda_set_in_toml(text),
        "path" => std::fs::read_to_string(text)
            .map(|t| lambda_set_in_toml(&t))
            .unwrap_or(false),
        "json" => serde_json::from_str::<serde_json::Value>(text)
            .map_err(|e| ConfigError::new_err(format!("config dict: {e}")))?
            .get("dispatch")
            .and_then(|d| d.get("lambda"))
            .is_some(),
        _ => false,
    })
}

/// The scenario of a run: a prepared directory, or the synthetic city of `config`, with
/// `demand.scale` applied as the CLI does.
pub(crate) fn load_scenario(config: &SimConfig, dir: Option<&PathBuf>) -> PyResult<Scenario> {
    Scenario::for_run(config, dir.map(PathBuf::as_path)).map_err(engine_err)
}

/// The documented default configuration as TOML (what `movi config` prints).
#[pyfunction]
fn default_config_toml() -> String {
    SimConfig::default().to_toml_string()
}

/// The default configuration as JSON (a dict on the Python side).
#[pyfunction]
fn default_config_json() -> PyResult<String> {
    // Through the TOML text, so f32 fields read as written (1.4142135, not its f64 widening).
    let doc: toml::Value = toml::from_str(&SimConfig::default().to_toml_string())
        .map_err(|e| MoviError::new_err(e.to_string()))?;
    serde_json::to_string(&doc).map_err(|e| MoviError::new_err(e.to_string()))
}

/// Parses and validates a configuration, returning its resolved TOML.
#[pyfunction]
fn resolve_config(kind: &str, text: &str, seed: Option<u64>) -> PyResult<String> {
    guarded(|| {
        let mut c = parse_config(kind, text)?;
        if let Some(s) = seed {
            c.seed = s;
        }
        Ok(c.to_toml_string())
    })
}

/// Runs a simulation into `out` (every table and the manifest, as `movi run --out`).
/// `policy`, if given, is a Python object with `decide(observation) -> commands`, named
/// `policy_name` in the outputs. A `dqn` run without its own λ adopts its network's, as
/// `movi run` does. Returns the output directory and the notes the CLI prints (the λ
/// adopted, warnings about the network).
#[pyfunction]
#[pyo3(signature = (kind, text, out, scenario=None, seed=None, policy=None, policy_name=None, cycle_min=None))]
#[allow(clippy::too_many_arguments)]
fn run(
    py: Python<'_>,
    kind: &str,
    text: &str,
    out: PathBuf,
    scenario: Option<PathBuf>,
    seed: Option<u64>,
    policy: Option<Py<PyAny>>,
    policy_name: Option<String>,
    cycle_min: Option<u32>,
) -> PyResult<(String, Vec<String>)> {
    let mut config = guarded(|| parse_config(kind, text))?;
    let explicit = lambda_explicit(kind, text)?;
    let builtin = policy.is_none();
    if let Some(s) = seed {
        config.seed = s;
    }
    let build = BuildInfo {
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_commit: None,
    };
    let (boxed, error) = match policy {
        Some(obj) => {
            let name = policy_name.unwrap_or_else(|| "python:policy".into());
            let cycle = cycle_min.unwrap_or(config.dispatch.cycle_min) as i64 * 60;
            let (p, err) = policy::PyPolicy::new(obj, name, cycle);
            (
                Some(Box::new(p) as Box<dyn movi_engine::policy::DispatchPolicy>),
                Some(err),
            )
        }
        None => {
            if !movi_systems::policies::POLICY_NAMES.contains(&config.dispatch.policy.as_str()) {
                return Err(ConfigError::new_err(format!(
                    "unknown policy `{}`; known policies: {}",
                    config.dispatch.policy,
                    movi_systems::policies::POLICY_NAMES.join(", ")
                )));
            }
            (None, None)
        }
    };
    let result = py.detach(|| {
        on_pool(|| {
            guarded(|| {
                let scenario = load_scenario(&config, scenario.as_ref())?;
                let notes = if builtin {
                    let here = movi_systems::learned::ScenarioStamp::of(&scenario);
                    movi_systems::policies::dqn::network::prepare_run(
                        &mut config,
                        explicit,
                        Some(&here),
                    )
                    .map_err(|e| ConfigError::new_err(e.to_string()))?
                } else {
                    Vec::new()
                };
                movi_systems::run_to_dir_with(&config, &scenario, &out, &build, boxed, |_| {})
                    .map_err(systems_err)?;
                Ok(notes)
            })
        })
    });
    // A Python policy's own exception is the one to raise, not the run's report of it.
    if let Some(err) = error.and_then(|e| e.lock().ok().and_then(|mut g| g.take())) {
        return Err(err);
    }
    let notes = result?;
    Ok((out.display().to_string(), notes))
}

/// The extension module.
#[pymodule]
fn _movi(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("ConfigError", m.py().get_type::<ConfigError>())?;
    m.add("MoviError", m.py().get_type::<MoviError>())?;
    m.add_function(wrap_pyfunction!(default_config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(default_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_config, m)?)?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(dict_to_toml, m)?)?;
    m.add_function(wrap_pyfunction!(batch::prepare, m)?)?;
    m.add_function(wrap_pyfunction!(batch::sweep, m)?)?;
    m.add_class::<fleet::FleetCore>()?;
    m.add_class::<agents::AgentsCore>()?;
    Ok(())
}
