//! A Python object as a dispatch policy: `obj.decide(observation) -> commands`, asked on
//! the dispatch cycle. Its exception stops the run and is re-raised to the caller as is.

use crate::convert;
use movi_engine::clock::SimClock;
use movi_engine::policy::{DispatchCommand, DispatchPolicy, FleetObservation, PolicyError};
use movi_systems::policies::external::on_cycle;
use pyo3::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex};

/// Where the policy leaves the Python exception that stopped the run.
pub type ErrorSlot = Arc<Mutex<Option<PyErr>>>;

/// The policy.
pub struct PyPolicy {
    obj: Py<PyAny>,
    name: String,
    cycle_s: i64,
    error: ErrorSlot,
}

impl PyPolicy {
    /// `obj` named `name` (`python:<qualname>`), due every `cycle_s` seconds.
    pub fn new(obj: Py<PyAny>, name: String, cycle_s: i64) -> (Self, ErrorSlot) {
        let error = ErrorSlot::default();
        (
            PyPolicy {
                obj,
                name,
                cycle_s: cycle_s.max(1),
                error: error.clone(),
            },
            error,
        )
    }
}

impl DispatchPolicy for PyPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn is_due(&self, clock: &SimClock) -> bool {
        on_cycle(clock, Some(self.cycle_s))
    }

    fn decide(
        &mut self,
        obs: &FleetObservation<'_>,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Vec<DispatchCommand>, PolicyError> {
        Python::attach(|py| {
            let o = convert::policy_obs(py, obs)?;
            let ret = self.obj.bind(py).call_method1("decide", (o,))?;
            convert::commands(&ret)
        })
        .map_err(|e| {
            let msg = e.to_string();
            if let Ok(mut slot) = self.error.lock() {
                slot.get_or_insert(e);
            }
            PolicyError(format!("decide() raised {msg}"))
        })
    }
}
