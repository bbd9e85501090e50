//! Rust values as Python objects and back: observations as dicts of numpy arrays (moved,
//! not copied, into numpy), commands from Python sequences.

use glam::Vec2;
use movi_engine::policy::{DispatchCommand, FleetObservation};
use movi_systems::env::RegionObservation;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A region observation as `{name: array (rows, cols)}` plus `time_of_day` and `calendar`.
pub fn region_obs<'py>(
    py: Python<'py>,
    o: RegionObservation,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let map = |v: Vec<f32>| -> PyResult<Bound<'py, numpy::PyArray2<f32>>> {
        Array2::from_shape_vec((rows, cols), v)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyValueError::new_err(e.to_string()))
    };
    d.set_item("idle", map(o.idle)?)?;
    d.set_item("recent_demand", map(o.recent_demand)?)?;
    d.set_item("forecast_demand", map(o.forecast_demand)?)?;
    d.set_item("available_now", map(o.available_now)?)?;
    d.set_item("available_15", map(o.available_15)?)?;
    d.set_item("available_30", map(o.available_30)?)?;
    d.set_item("time_of_day", vec![o.time_of_day].into_pyarray(py))?;
    d.set_item("calendar", o.calendar.to_vec().into_pyarray(py))?;
    let t = o.vehicles;
    let v = PyDict::new(py);
    let n = t.id.len();
    v.set_item("id", t.id.into_pyarray(py))?;
    let position: Vec<f32> = t.position.into_iter().flatten().collect();
    v.set_item(
        "position",
        Array2::from_shape_vec((n, 2), position)
            .map_err(|e| PyValueError::new_err(e.to_string()))?
            .into_pyarray(py),
    )?;
    v.set_item("region", t.region.into_pyarray(py))?;
    v.set_item("state", t.state.into_pyarray(py))?;
    v.set_item("available_at", t.available_at_s.into_pyarray(py))?;
    d.set_item("vehicles", v)?;
    Ok(d)
}

/// What a Python policy's `decide` receives: the policy observation of the Rust policies.
///
/// `vehicles`: `id`, `x`, `y`, `cell`, `state` (0 idle, 1 dispatched, 2 en route,
/// 3 occupied), `free_at_s`, `free_x`, `free_y`, `last_dispatch_s` (one array each, by id);
/// per service cell: `idle_per_cell`, `recent_per_cell`, `forecast_per_cell`, `cell_x`,
/// `cell_y` (centres, local metres); per region (`regions`): the maps of `FleetEnv`;
/// `now_s`, `hour`, `weekday`.
pub fn policy_obs<'py>(
    py: Python<'py>,
    obs: &FleetObservation<'_>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let vs = obs.vehicles;
    let f = |g: &dyn Fn(&movi_engine::policy::VehicleView) -> f64| -> Bound<'py, PyArray1<f64>> {
        vs.iter().map(g).collect::<Vec<f64>>().into_pyarray(py)
    };
    let v = PyDict::new(py);
    v.set_item(
        "id",
        vs.iter()
            .map(|v| v.id)
            .collect::<Vec<u32>>()
            .into_pyarray(py),
    )?;
    v.set_item("x", f(&|v| v.pos.x as f64))?;
    v.set_item("y", f(&|v| v.pos.y as f64))?;
    v.set_item(
        "cell",
        vs.iter()
            .map(|v| v.cell)
            .collect::<Vec<u32>>()
            .into_pyarray(py),
    )?;
    v.set_item(
        "state",
        vs.iter()
            .map(|v| v.state.index() as u8)
            .collect::<Vec<u8>>()
            .into_pyarray(py),
    )?;
    v.set_item("free_at_s", f(&|v| v.free_at_s))?;
    v.set_item("free_x", f(&|v| v.free_at.x as f64))?;
    v.set_item("free_y", f(&|v| v.free_at.y as f64))?;
    v.set_item("last_dispatch_s", f(&|v| v.last_dispatch_s))?;
    d.set_item("vehicles", v)?;
    d.set_item("idle_per_cell", obs.idle_per_cell.to_vec().into_pyarray(py))?;
    d.set_item(
        "recent_per_cell",
        obs.recent_requests_per_cell.to_vec().into_pyarray(py),
    )?;
    d.set_item(
        "forecast_per_cell",
        obs.forecast_per_cell.to_vec().into_pyarray(py),
    )?;
    let centres: Vec<Vec2> = (0..obs.grid.len() as u32)
        .map(|c| obs.grid.center(c))
        .collect();
    d.set_item(
        "cell_x",
        centres
            .iter()
            .map(|c| c.x)
            .collect::<Vec<f32>>()
            .into_pyarray(py),
    )?;
    d.set_item(
        "cell_y",
        centres
            .iter()
            .map(|c| c.y)
            .collect::<Vec<f32>>()
            .into_pyarray(py),
    )?;
    let (rows, cols) = (obs.regions.rows as usize, obs.regions.cols as usize);
    d.set_item(
        "regions",
        region_obs(py, RegionObservation::of(obs), rows, cols)?,
    )?;
    d.set_item("now_s", obs.now_s)?;
    d.set_item("hour", obs.calendar.hour)?;
    d.set_item("weekday", obs.calendar.weekday)?;
    Ok(d)
}

/// Commands from what a Python policy returned: an iterable of `(vehicle, x, y)` (a list
/// of tuples, or an array of shape (n, 3)). Ids out of range and non-finite targets are
/// passed on for the Dispatch stage to drop and count, as any policy's.
pub fn commands(ret: &Bound<'_, PyAny>) -> PyResult<Vec<DispatchCommand>> {
    if ret.is_none() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for (k, item) in ret.try_iter()?.enumerate() {
        let item = item?;
        let parsed: PyResult<Vec<f64>> = item.extract();
        let (id, x, y) = match parsed.as_deref() {
            Ok(&[id, x, y]) => (id, x, y),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "decide() returned {} at index {k}: expected (vehicle, x, y)",
                    item.repr().map(|r| r.to_string()).unwrap_or_default()
                )));
            }
        };
        let vehicle = if id.is_finite() && id >= 0.0 && id.fract() == 0.0 && id < u32::MAX as f64 {
            id as u32
        } else {
            u32::MAX
        };
        out.push(DispatchCommand {
            vehicle,
            target: Vec2::new(x as f32, y as f32),
        });
    }
    Ok(out)
}
