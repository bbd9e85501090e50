//! The stages of a tick, in order.

use bevy_ecs::prelude::*;
use bevy_ecs::schedule::ScheduleLabel;

/// The schedule run once per simulation step.
#[derive(ScheduleLabel, Debug, Clone, PartialEq, Eq, Hash)]
pub struct Tick;

/// The stages of a tick, chained once in this order (Algorithm 3 of the paper, with
/// demand inference made explicit and analytics last).
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// Requests whose time falls in the tick are handed to Match.
    LoadRequests,
    /// Each request goes to the closest matchable vehicle, or is rejected.
    Match,
    /// Vehicles advance along their trajectories; arrivals change state.
    Move,
    /// Observed supply and demand maps; forecast updates.
    InferDemand,
    /// The policy decides; its orders are routed.
    Dispatch,
    /// Metrics and output rows, from the tick's messages. Nothing else writes outputs.
    Record,
}

impl Stage {
    /// All stages in order.
    pub const ORDER: [Stage; 6] = [
        Stage::LoadRequests,
        Stage::Match,
        Stage::Move,
        Stage::InferDemand,
        Stage::Dispatch,
        Stage::Record,
    ];
}
