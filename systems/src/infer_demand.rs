//! Stage InferDemand: the supply and demand maps a policy plans with.
//!
//! Every tick: this tick's arrivals slide into the observed-requests window (the last
//! `demand.horizon_min` minutes per cell) and idle vehicles are counted per cell. The maps
//! are the cells' counts: copying them into every cell entity each tick was a tenth of the
//! paper's New York no-dispatch day on its 212 × 219 grid, and only snapshots read them.
//! Every `demand.update_min` minutes the demand model forecasts requests per cell over the
//! next horizon from the end of the tick — when something reads it: a policy that plans
//! with it, or the forecast output. The no-dispatch baseline reads none, and the forecast
//! was an eighth of its main thread.
//!
//! The idle map follows the vehicles' state changes ([`VehicleStateChanged`], which says
//! where the vehicle is): an idle vehicle waits where it is, so its cell changes only with
//! its state, and each vehicle's cell is kept. Counting the whole fleet every tick read 88
//! bytes of status a vehicle (6 % of New York at ten times the paper's fleet, out of
//! cache); looking up the vehicles that changed was as slow (a cache miss each). A built or
//! restored simulation counts the fleet once.

use crate::resources::{Space, VehicleEntities};
use bevy_ecs::prelude::*;
use glam::Vec2;
use movi_engine::clock::SimClock;
use movi_engine::components::{Position, Vehicle, VehicleStatus};
use movi_engine::config::VehicleStateKind;
use movi_engine::demand::{Demand, DemandInput, DemandMaps};
use movi_engine::events::VehicleStateChanged;

/// Forecast cadence, seconds.
#[derive(Resource, Debug, Clone, Copy)]
pub struct ForecastCadence {
    /// Seconds between forecast updates.
    pub update_s: i64,
    /// Whether anything reads the forecast (the policy, the forecast output). If not, the
    /// demand model is never asked: the forecast stays zero and `forecast_at_s` negative.
    pub read: bool,
}

/// Where each vehicle counts in the idle map, by vehicle id: its cell, or [`NOT_IDLE`].
/// Empty until the system first runs, which counts the whole fleet.
#[derive(Debug, Default)]
pub struct IdleCells(Vec<u32>);

/// An [`IdleCells`] entry for a vehicle that is not idle.
const NOT_IDLE: u32 = u32::MAX;

/// Refreshes the demand and supply maps, and the forecast when due.
#[allow(clippy::too_many_arguments)]
pub fn infer_demand(
    clock: Res<SimClock>,
    space: Res<Space>,
    cadence: Res<ForecastCadence>,
    ids: Res<VehicleEntities>,
    mut maps: ResMut<DemandMaps>,
    mut model: ResMut<Demand>,
    mut cells: Local<IdleCells>,
    mut changes: MessageReader<VehicleStateChanged>,
    vehicles: Query<(&Vehicle, &Position, &VehicleStatus)>,
) {
    let maps = &mut *maps;
    let arrivals = std::mem::take(&mut maps.arrivals);
    for &c in &arrivals {
        maps.recent[c as usize] += 1;
    }
    maps.window.push_back(arrivals);
    let keep = (maps.horizon_s / clock.dt).max(1) as usize;
    while maps.window.len() > keep {
        let old = maps.window.pop_front().expect("non-empty");
        for &c in &old {
            maps.recent[c as usize] -= 1;
            maps.previous[c as usize] += 1;
        }
        maps.previous_window.push_back(old);
    }
    while maps.previous_window.len() > keep {
        for c in maps.previous_window.pop_front().expect("non-empty") {
            maps.previous[c as usize] -= 1;
        }
    }

    let idle_cell = |state: VehicleStateKind, at: Vec2| {
        if state == VehicleStateKind::Idle {
            space.grid.cell_of_clamped(at)
        } else {
            NOT_IDLE
        }
    };
    let cells = &mut cells.0;
    if cells.len() != ids.0.len() {
        // The changes so far are in what the fleet is now.
        changes.clear();
        maps.idle.fill(0);
        *cells = vec![NOT_IDLE; ids.0.len()];
        for (v, pos, status) in vehicles.iter() {
            let c = idle_cell(status.state, pos.0);
            cells[v.id as usize] = c;
            if c != NOT_IDLE {
                maps.idle[c as usize] += 1;
            }
        }
    } else {
        // A vehicle's changes come in the order they happened: its last one holds.
        for e in changes.read() {
            let (c, old) = (idle_cell(e.to, e.position), cells[e.vehicle as usize]);
            if c != old {
                if old != NOT_IDLE {
                    maps.idle[old as usize] -= 1;
                }
                if c != NOT_IDLE {
                    maps.idle[c as usize] += 1;
                }
                cells[e.vehicle as usize] = c;
            }
        }
    }
    #[cfg(debug_assertions)]
    {
        let mut counted = vec![0; maps.idle.len()];
        for (_, pos, status) in vehicles.iter() {
            let c = idle_cell(status.state, pos.0);
            if c != NOT_IDLE {
                counted[c as usize] += 1;
            }
        }
        assert_eq!(counted, maps.idle, "the idle map missed a vehicle's change");
    }

    let t = clock.tick_end();
    if cadence.read && (maps.forecast_at_s < 0 || t % cadence.update_s == 0) {
        let forecast = model.0.forecast(&DemandInput {
            clock: &clock,
            from_s: t,
            horizon_s: maps.horizon_s,
            grid: &space.grid,
            recent: &maps.recent,
            previous: &maps.previous,
        });
        assert_eq!(
            forecast.len(),
            space.grid.len(),
            "demand model `{}` returned {} cells for a grid of {}",
            model.0.name(),
            forecast.len(),
            space.grid.len()
        );
        maps.forecast = forecast;
        for k in 0..maps.slots.len() {
            let slot = model.0.forecast(&DemandInput {
                clock: &clock,
                from_s: t + k as i64 * maps.slot_s,
                horizon_s: maps.slot_s,
                grid: &space.grid,
                recent: &maps.recent,
                previous: &maps.previous,
            });
            maps.slots[k] = slot;
        }
        maps.forecast_at_s = t;
    }
}
