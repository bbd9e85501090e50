//! `FleetCore`: the Rust side of `movi.FleetEnv` (see `movi_systems::env`).

use crate::convert::region_obs;
use crate::{MoviError, guarded, on_pool, parse_config, systems_err};
use movi_systems::env::{EnvError, FleetEnv, FleetStep};
use numpy::{PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// An environment error as a Python exception.
pub(crate) fn env_err(e: EnvError) -> PyErr {
    match e {
        EnvError::Shape { .. } | EnvError::Value(_) => PyValueError::new_err(e.to_string()),
        EnvError::Systems(s) => systems_err(s),
        other => MoviError::new_err(other.to_string()),
    }
}

/// What a step returns: (observation, reward, terminated, info).
type StepOutcome<'py> = (Bound<'py, PyDict>, f64, bool, Bound<'py, PyDict>);

/// The fleet environment's core.
#[pyclass(module = "movi._movi", unsendable)]
pub struct FleetCore {
    env: FleetEnv,
    rows: usize,
    cols: usize,
}

#[pymethods]
impl FleetCore {
    #[new]
    #[pyo3(signature = (kind, text, scenario=None))]
    fn new(kind: &str, text: &str, scenario: Option<PathBuf>) -> PyResult<Self> {
        guarded(|| {
            let config = parse_config(kind, text)?;
            let scenario = scenario
                .as_ref()
                .map(|d| crate::load_scenario(&config, Some(d)))
                .transpose()?;
            let env = FleetEnv::new(config, scenario).map_err(env_err)?;
            let (rows, cols) = env.shape().map_err(env_err)?;
            Ok(FleetCore { env, rows, cols })
        })
    }

    /// (rows, cols) of the region maps.
    fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// The fleet size.
    fn fleet(&self) -> u32 {
        self.env.config().fleet.size
    }

    /// λ of the reward.
    fn lambda_(&self) -> f32 {
        self.env.config().dispatch.lambda
    }

    /// Starts an episode; returns the first observation.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyDict>> {
        let o = guarded(|| on_pool(|| self.env.reset(seed)).map_err(env_err))?;
        region_obs(py, o, self.rows, self.cols)
    }

    /// One decision: returns (observation, reward, terminated, info).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        flow: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<StepOutcome<'py>> {
        let n = self.rows * self.cols;
        if flow.shape() != [n, n] {
            return Err(PyValueError::new_err(format!(
                "action: expected shape ({n}, {n}) (regions × regions), got {:?}",
                flow.shape()
            )));
        }
        let flow = flow
            .as_slice()
            .map(|s| s.to_vec())
            .or_else(|_| Ok::<_, PyErr>(flow.as_array().iter().copied().collect::<Vec<f64>>()))?;
        let s = guarded(|| on_pool(|| self.env.step(&flow)).map_err(env_err))?;
        self.outcome(py, s)
    }

    /// One decision by per-vehicle targets (`targets[id]`: a region id, -1: no order);
    /// returns (observation, reward, terminated, info).
    fn step_targets<'py>(
        &mut self,
        py: Python<'py>,
        targets: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<StepOutcome<'py>> {
        let targets: Vec<Option<usize>> = targets
            .as_array()
            .iter()
            .map(|&t| usize::try_from(t).ok())
            .collect();
        let s = guarded(|| on_pool(|| self.env.step_targets(&targets)).map_err(env_err))?;
        self.outcome(py, s)
    }

    /// Whether the episode has ended.
    fn terminated(&self) -> bool {
        self.env.terminated()
    }

    /// The simulation's state now (a decision point) as bytes, for `restore`.
    fn snapshot<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyBytes>> {
        let bytes = guarded(|| self.env.snapshot().map_err(env_err))?;
        Ok(pyo3::types::PyBytes::new(py, &bytes))
    }

    /// Goes back to a state `snapshot` returned in this episode.
    fn restore(&mut self, state: &[u8]) -> PyResult<()> {
        guarded(|| self.env.restore(state).map_err(env_err))
    }
}

impl FleetCore {
    fn outcome<'py>(&self, py: Python<'py>, s: FleetStep) -> PyResult<StepOutcome<'py>> {
        let info = PyDict::new(py);
        info.set_item("served", s.served)?;
        info.set_item("dispatch_minutes", s.dispatch_min)?;
        info.set_item("moves", s.moves)?;
        info.set_item("invalid_commands", s.invalid_commands)?;
        info.set_item("now_s", s.obs.now_s)?;
        let t = &s.totals;
        info.set_item("requests", t.requests)?;
        info.set_item("accepted", t.accepted)?;
        info.set_item("rejected", t.rejected_no_vehicle + t.rejected_pickup_eta)?;
        info.set_item("dispatches", t.dispatches)?;
        info.set_item("total_invalid_commands", t.invalid_commands)?;
        info.set_item(
            "mean_wait_s",
            if t.accepted > 0 {
                t.wait_sum_s / t.accepted as f64
            } else {
                0.0
            },
        )?;
        let obs = region_obs(py, s.obs, self.rows, self.cols)?;
        Ok((obs, s.reward, s.terminated, info))
    }
}
