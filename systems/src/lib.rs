//! # movi-systems: the stages of a tick, and the policies that steer the fleet
//!
//! A movi run is a bevy_ecs [`World`](bevy_ecs::world::World) — vehicles and grid cells as
//! entities; clock, network, forecasts, the tick's requests and books as resources — and one
//! [`Tick`](movi_engine::stage::Tick) schedule run in a plain loop. The schedule's six
//! stages are chained once, in the paper's order (Algorithm 3):
//!
//! 1. [`load_requests`] — the tick's trip requests are handed to Match;
//! 2. [`matching`] — each goes to the closest matchable vehicle within 5 km, or is
//!    rejected;
//! 3. [`movement`] — vehicles follow their road trajectories; pickups, drop-offs and
//!    dispatch arrivals change their state at the exact arrival time;
//! 4. [`infer_demand`] — observed supply and demand per cell, and the forecast;
//! 5. [`dispatch`] — the policy decides where idle vehicles go; orders are routed;
//! 6. [`record`] — messages become metrics and Parquet rows.
//!
//! The first five are mechanics: they change the world and report what happened as
//! messages. Only the last reads those messages, so measurement never feeds back into the
//! simulation (A/B Street's events). Policies (`none`, `rhc`) live in [`policies`] behind
//! [`DispatchPolicy`](movi_engine::policy::DispatchPolicy); [`placement`] holds the η
//! placement they share. [`sim`] assembles a world and drives it; [`run`] adds the output
//! directory and manifest; [`stepping`] lets an agent outside the loop stop at each decision
//! point, and [`env`] is what the Python environments step (region flows, per-vehicle
//! agents).
//!
//! ## Determinism
//! The schedule runs single-threaded with ambiguity detection at error level. Requests are
//! matched in (time, id) order, nearest-vehicle ties go to the smaller id, policies see
//! vehicles sorted by id, and the recorder sorts each tick's messages before using them:
//! a seed and a configuration fix every output byte.

pub mod dispatch;
pub mod env;
pub mod error;
pub mod infer_demand;
pub mod learned;
pub mod load_requests;
pub mod matching;
pub mod movement;
pub mod placement;
pub mod policies;
pub mod record;
pub mod resources;
pub mod run;
pub mod sim;
pub mod snapshot;
pub mod stepping;
pub mod sweep;

pub use error::SystemsError;
pub use run::{
    BuildInfo, RunEnd, RunReport, SnapshotOptions, SnapshotStats, run_to_dir,
    run_to_dir_snapshotted, run_to_dir_with,
};
pub use sim::{Simulation, SimulationBuilder};
pub use stepping::Pause;
