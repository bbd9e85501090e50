//! `AgentsCore`: the Rust side of `movi.VehicleAgentsEnv` (see
//! `movi_systems::env::agents`).

use crate::fleet::env_err;
use crate::{guarded, on_pool, parse_config};
use movi_systems::env::agents::VehicleAgents;
use numpy::ndarray::{Array2, Array4};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray4, PyReadonlyArray1, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::path::PathBuf;

/// The observation arrays of the due vehicles: main planes (n, 15, 23, 23), auxiliary
/// planes (n, 11, 15, 15), action masks (n, 225).
type Planes<'py> = (
    Bound<'py, PyArray4<f32>>,
    Bound<'py, PyArray4<f32>>,
    Bound<'py, PyArray2<i8>>,
);

/// What `step` returns: moves, invalid commands, terminated, (vehicle, reward) pairs,
/// whether the simulation advanced.
type StepResult = (u64, u64, bool, Vec<(u32, f32)>, bool);

/// The per-vehicle environment's core.
#[pyclass(module = "movi._movi", unsendable)]
pub struct AgentsCore {
    env: VehicleAgents,
}

#[pymethods]
impl AgentsCore {
    #[new]
    #[pyo3(signature = (kind, text, scenario=None, sequential=false))]
    fn new(kind: &str, text: &str, scenario: Option<PathBuf>, sequential: bool) -> PyResult<Self> {
        guarded(|| {
            let config = parse_config(kind, text)?;
            let scenario = scenario
                .as_ref()
                .map(|d| crate::load_scenario(&config, Some(d)))
                .transpose()?;
            Ok(AgentsCore {
                env: VehicleAgents::new(config, scenario)
                    .map_err(env_err)?
                    .sequential(sequential),
            })
        })
    }

    /// The fleet size.
    fn fleet(&self) -> usize {
        self.env.fleet()
    }

    /// Starts an episode, running it to the first tick with a vehicle due.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, seed: Option<u64>) -> PyResult<()> {
        guarded(|| on_pool(|| self.env.reset(seed)).map_err(env_err))
    }

    /// The vehicles due (ids) and each one's reward since its previous decision.
    fn agents<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<u32>>, Bound<'py, PyArray1<f32>>) {
        let a = self.env.agents();
        (
            a.iter()
                .map(|a| a.vehicle)
                .collect::<Vec<_>>()
                .into_pyarray(py),
            a.iter()
                .map(|a| a.reward)
                .collect::<Vec<_>>()
                .into_pyarray(py),
        )
    }

    /// The due vehicles' feature planes and action masks, in agent order.
    fn observe<'py>(&self, py: Python<'py>) -> PyResult<Planes<'py>> {
        let n = self.env.agents().len();
        let (mut main, mut aux, mut mask) = (Vec::new(), Vec::new(), Vec::new());
        guarded(|| {
            self.env.observe_all(&mut main, &mut aux, &mut mask);
            Ok(())
        })?;
        let shape_err = |e: numpy::ndarray::ShapeError| PyValueError::new_err(e.to_string());
        Ok((
            Array4::from_shape_vec((n, 15, 23, 23), main)
                .map_err(shape_err)?
                .into_pyarray(py),
            Array4::from_shape_vec((n, 11, 15, 15), aux)
                .map_err(shape_err)?
                .into_pyarray(py),
            Array2::from_shape_vec((n, 225), mask)
                .map_err(shape_err)?
                .into_pyarray(py),
        ))
    }

    /// One move per due vehicle (-1: none, the vehicle stays); returns (moves, invalid
    /// commands, terminated, final rewards as (vehicle, reward) pairs, whether the
    /// simulation advanced: in sequential mode only after a tick's last vehicle).
    fn step(&mut self, actions: PyReadonlyArray1<'_, i64>) -> PyResult<StepResult> {
        let n = self.env.agents().len();
        if actions.len() != n {
            return Err(PyValueError::new_err(format!(
                "expected {n} actions (one per due vehicle), got {}",
                actions.len()
            )));
        }
        let acts: Vec<Option<usize>> = actions
            .as_array()
            .iter()
            .map(|&a| (a >= 0).then_some(a as usize))
            .collect();
        let s = guarded(|| on_pool(|| self.env.step(&acts)).map_err(env_err))?;
        Ok((
            s.moves,
            s.invalid_commands,
            s.terminated,
            s.final_rewards,
            s.advanced,
        ))
    }

    /// Whether the episode has ended.
    fn terminated(&self) -> bool {
        self.env.terminated()
    }
}
