//! Stepping a simulation from outside its loop: stop at each decision point, look, go on.
//!
//! A tick is two schedules back to back (see [`crate::sim`]): the mechanics up to the
//! demand maps, then Dispatch and Record. [`Simulation::run_to_decision`] runs ticks until
//! the Dispatch stage of the current tick is about to ask the policy, and stops there:
//! the vehicles have moved and the maps are current, exactly what the policy will see.
//! [`Simulation::observe`] builds that observation (the same code as the Dispatch stage),
//! and the next `run_to_decision` (or [`Simulation::step`]) completes the tick, the policy
//! deciding as usual. An agent outside the simulation (the Python bindings) therefore
//! drives it through a policy whose orders it posts before resuming
//! ([`crate::policies::External`]): the run is the same code path as `movi run`, so the
//! same seed and orders give the same outputs.

use crate::dispatch::{decision_due, observation, vehicle_views};
use crate::error::SystemsError;
use crate::record::{Recorder, Totals};
use crate::resources::{Routing, Space};
use crate::sim::Simulation;
use movi_engine::clock::SimClock;
use movi_engine::components::{Position, Vehicle, VehicleStatus};
use movi_engine::demand::DemandMaps;
use movi_engine::policy::{FleetObservation, Policy};

/// Where [`Simulation::run_to_decision`] stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pause {
    /// At a decision point: the policy decides when the tick is completed.
    Decision,
    /// Every tick has run.
    Finished,
}

impl Simulation {
    /// Whether the current tick waits at its decision point.
    pub fn paused(&self) -> bool {
        self.paused
    }

    /// Completes a paused tick, then runs ticks until the next one whose Dispatch stage
    /// will ask the policy (stopping before that stage), or to the end.
    pub fn run_to_decision(&mut self) -> Result<Pause, SystemsError> {
        loop {
            if self.paused {
                self.step()?;
            }
            if self.finished() {
                return Ok(Pause::Finished);
            }
            self.pre.run(&mut self.world);
            self.paused = true;
            self.take_fault()?;
            let clock = self.world.resource::<SimClock>();
            if decision_due(clock, self.world.resource::<Policy>().0.as_ref()) {
                return Ok(Pause::Decision);
            }
        }
    }

    /// Calls `f` with the observation the policy sees at the current decision point (or,
    /// when not paused, with the state after the last completed tick).
    pub fn observe<R>(&mut self, f: impl FnOnce(&FleetObservation<'_>) -> R) -> R {
        // Move interpolates only the positions its tick's stages read; bring the rest up
        // to where Move last took the fleet (this tick when paused, else the last one).
        let clock = self.world.resource::<SimClock>();
        let moved_to = if self.paused {
            clock.tick_end()
        } else {
            clock.now
        };
        crate::movement::refresh_positions(&mut self.world, moved_to as f64);
        let mut query = self.world.query::<(&Vehicle, &Position, &VehicleStatus)>();
        let world = &self.world;
        let space = world.resource::<Space>();
        let views = vehicle_views(&space.grid, query.iter(world));
        let obs = observation(
            world.resource::<SimClock>(),
            space,
            world.resource::<Routing>(),
            world.resource::<DemandMaps>(),
            &views,
            None,
        );
        f(&obs)
    }

    /// The metrics' running totals (requests in the measured window so far).
    pub fn totals(&self) -> Totals {
        self.world
            .get_resource::<Recorder>()
            .map(|r| r.totals())
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use movi_engine::config::SimConfig;
    use movi_engine::scenario::Scenario;

    fn small() -> SimConfig {
        let mut c = SimConfig::default();
        c.fleet.size = 40;
        c.synthetic.weekday_requests = 2000.0;
        c.sim.duration_min = 120;
        c.sim.warmup_min = 30;
        c.dispatch.policy = "rhc".into();
        c
    }

    #[test]
    fn stepping_to_every_decision_gives_the_plain_runs_summary() {
        let config = small();
        let scenario = Scenario::synthetic(&config).unwrap();
        let mut plain = crate::SimulationBuilder::new(&config, &scenario)
            .build()
            .unwrap();
        plain.run(|_| {}).unwrap();
        let plain = plain.finish().unwrap().summary;
        let mut stepped = crate::SimulationBuilder::new(&config, &scenario)
            .build()
            .unwrap();
        let mut decisions = 0;
        while stepped.run_to_decision().unwrap() == Pause::Decision {
            let now = stepped.observe(|o| o.now_s);
            assert_eq!(now % (config.dispatch.cycle_min as i64 * 60), 0);
            assert!(now >= 30 * 60);
            decisions += 1;
        }
        assert_eq!(decisions, 90 / config.dispatch.cycle_min as usize);
        assert_eq!(stepped.finish().unwrap().summary, plain);
    }
}
