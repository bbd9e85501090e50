//! A policy whose orders come from outside the simulation: an agent that steps the run
//! ([`crate::stepping`]) posts its orders into a [`Mailbox`] at a decision point, and the
//! Dispatch stage takes them when the tick is completed. The environment validates and
//! counts them as it does any policy's.

use movi_engine::clock::SimClock;
use movi_engine::policy::{DispatchCommand, DispatchPolicy, FleetObservation, PolicyError};
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex};

/// Orders waiting for the next decision, shared between the agent and the policy.
#[derive(Debug, Clone, Default)]
pub struct Mailbox(Arc<Mutex<Vec<DispatchCommand>>>);

impl Mailbox {
    /// Replaces the waiting orders.
    pub fn post(&self, commands: Vec<DispatchCommand>) {
        *self.0.lock().unwrap_or_else(|p| p.into_inner()) = commands;
    }

    /// Takes the waiting orders.
    pub fn take(&self) -> Vec<DispatchCommand> {
        std::mem::take(&mut *self.0.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// The policy of an externally driven run.
#[derive(Debug)]
pub struct External {
    name: String,
    cycle_s: Option<i64>,
    mailbox: Mailbox,
}

impl External {
    /// A policy named `name` that is due every `cycle_s` seconds (every tick if `None`),
    /// and the mailbox its orders go into.
    pub fn new(name: impl Into<String>, cycle_s: Option<i64>) -> (Self, Mailbox) {
        let mailbox = Mailbox::default();
        (
            External {
                name: name.into(),
                cycle_s: cycle_s.filter(|c| *c > 0),
                mailbox: mailbox.clone(),
            },
            mailbox,
        )
    }
}

/// Whether a policy deciding every `cycle_s` seconds is due at this tick (its end is a
/// multiple of the cycle, as RHC's).
pub fn on_cycle(clock: &SimClock, cycle_s: Option<i64>) -> bool {
    cycle_s.is_none_or(|c| clock.tick_end() % c == 0)
}

impl DispatchPolicy for External {
    fn name(&self) -> &str {
        &self.name
    }

    fn is_due(&self, clock: &SimClock) -> bool {
        on_cycle(clock, self.cycle_s)
    }

    fn save_state(&self) -> Result<Vec<u8>, PolicyError> {
        // The agent posts its orders after observing, so between decisions there is
        // nothing of its own to keep; a restored simulation has a fresh mailbox.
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
        Ok(self.mailbox.take())
    }
}
