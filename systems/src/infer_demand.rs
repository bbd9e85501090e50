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

use crate::resources::Space;
use bevy_ecs::prelude::*;
use movi_engine::clock::SimClock;
use movi_engine::components::{Position, VehicleStatus};
use movi_engine::config::VehicleStateKind;
use movi_engine::demand::{Demand, DemandInput, DemandMaps};

/// Forecast cadence, seconds.
#[derive(Resource, Debug, Clone, Copy)]
pub struct ForecastCadence {
    /// Seconds between forecast updates.
    pub update_s: i64,
    /// Whether anything reads the forecast (the policy, the forecast output). If not, the
    /// demand model is never asked: the forecast stays zero and `forecast_at_s` negative.
    pub read: bool,
}

/// Refreshes the demand and supply maps, and the forecast when due.
pub fn infer_demand(
    clock: Res<SimClock>,
    space: Res<Space>,
    cadence: Res<ForecastCadence>,
    mut maps: ResMut<DemandMaps>,
    mut model: ResMut<Demand>,
    vehicles: Query<(&Position, &VehicleStatus)>,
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

    maps.idle.iter_mut().for_each(|x| *x = 0);
    for (pos, status) in vehicles.iter() {
        if status.state == VehicleStateKind::Idle {
            maps.idle[space.grid.cell_of_clamped(pos.0) as usize] += 1;
        }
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
