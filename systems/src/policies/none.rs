//! The no-dispatch baseline: idle vehicles wait where they dropped off their last
//! passenger (the paper's "NO").

use movi_engine::clock::SimClock;
use movi_engine::policy::{DispatchCommand, DispatchPolicy, FleetObservation, PolicyError};
use rand_chacha::ChaCha8Rng;

/// Never dispatches.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoDispatch;

impl DispatchPolicy for NoDispatch {
    fn name(&self) -> &str {
        "none"
    }

    fn is_due(&self, _clock: &SimClock) -> bool {
        false
    }

    fn reads_forecast(&self) -> bool {
        false
    }

    fn save_state(&self) -> Result<Vec<u8>, PolicyError> {
        // Stateless: the whole decision comes from the observation.
        Ok(Vec::new())
    }

    fn restore_state(&mut self, _state: &[u8]) -> Result<(), PolicyError> {
        Ok(())
    }

    fn decide(
        &mut self,
        _obs: &FleetObservation<'_>,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Vec<DispatchCommand>, PolicyError> {
        Ok(Vec::new())
    }
}
