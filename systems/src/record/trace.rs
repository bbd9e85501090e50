//! The optional trace tables (`positions.parquet`, `dispatches.parquet`,
//! `forecast.parquet`; see [`movi_engine::output::trace`]), written by Record alongside the
//! metrics.
//!
//! Positions are sampled at the end of every tick whose end is a multiple of
//! `output.positions_every_s` (after dispatch, so a vehicle sent away in that tick is
//! already `dispatched`), vehicles in id order: a run of D seconds writes
//! `vehicles × ⌊D / N⌋` rows. The forecast rows are the demand maps as InferDemand left
//! them in a tick that updated the forecast (before matching and dispatch: what the
//! policy planned with).

use super::OutputMode;
use crate::resources::{Space, VehicleEntities};
use bevy_ecs::prelude::*;
use glam::Vec2;
use movi_engine::Result;
use movi_engine::components::{Position, VehicleStatus};
use movi_engine::config::OutputConfig;
use movi_engine::demand::DemandMaps;
use movi_engine::events::VehicleDispatched;
use movi_engine::output::{DispatchRow, ForecastRow, PositionRow, SpoolMark, TableWriter};
use std::path::Path;

/// The open trace files and what they need to label rows.
pub struct TraceWriters {
    positions: Option<TableWriter<PositionRow>>,
    every_s: i64,
    /// Sampled vehicle ids, sorted (empty: all).
    vehicles: Vec<u32>,
    dispatches: Option<TableWriter<DispatchRow>>,
    forecast: Option<TableWriter<ForecastRow>>,
    /// Taxi zone of each grid cell (0: none), on scenarios with zones.
    cell_zone: Option<Vec<u32>>,
    policy: String,
}

impl TraceWriters {
    /// Opens the trace tables `output` asks for in `dir`.
    pub fn create(
        dir: &Path,
        output: &OutputConfig,
        cell_zone: Option<Vec<u32>>,
        policy: &str,
        mode: &OutputMode,
    ) -> Result<Self> {
        let mut vehicles = output.positions_vehicles.clone();
        vehicles.sort_unstable();
        Ok(TraceWriters {
            positions: mode.open(dir, output.positions_every_s > 0, |m| m.positions)?,
            every_s: output.positions_every_s as i64,
            vehicles,
            dispatches: mode.open(dir, output.dispatches, |m| m.dispatches)?,
            forecast: mode.open(dir, output.forecast, |m| m.forecast)?,
            cell_zone,
            policy: policy.to_string(),
        })
    }

    /// Whether positions are due at `t_end`.
    pub fn positions_due(&self, t_end: i64) -> bool {
        self.positions.is_some() && t_end > 0 && t_end % self.every_s == 0
    }

    /// Writes the sampled vehicles' positions at `t_end`.
    pub fn write_positions(
        &mut self,
        t_end: i64,
        start_ms: i64,
        space: &Space,
        ids: &VehicleEntities,
        vehicles: &Query<(&Position, &VehicleStatus)>,
    ) -> Result<()> {
        let Some(w) = self.positions.as_mut() else {
            return Ok(());
        };
        let all: Vec<u32>;
        let which = if self.vehicles.is_empty() {
            all = (0..ids.0.len() as u32).collect();
            &all
        } else {
            &self.vehicles
        };
        for &v in which {
            let (pos, status) = vehicles
                .get(ids.0[v as usize])
                .expect("vehicle entities are never despawned");
            let (lon, lat) = space.projection.to_lonlat(pos.0);
            w.push(PositionRow {
                time_s: t_end,
                time_ms: start_ms + t_end * 1000,
                vehicle_id: v,
                lon,
                lat,
                state: status.state.as_str(),
            })?;
        }
        Ok(())
    }

    fn zone(&self, space: &Space, p: Vec2) -> Option<u32> {
        self.zone_of_cell(space.grid.cell_of_clamped(p))
    }

    fn zone_of_cell(&self, cell: u32) -> Option<u32> {
        let z = self.cell_zone.as_ref()?[cell as usize];
        (z != 0).then_some(z)
    }

    /// Writes the demand maps if InferDemand updated the forecast at `tick_end` (every
    /// cell where the forecast, the recent requests or the idle count is not zero).
    pub fn write_forecast(
        &mut self,
        tick_end: i64,
        start_ms: i64,
        space: &Space,
        maps: &DemandMaps,
    ) -> Result<()> {
        if self.forecast.is_none() || maps.forecast_at_s != tick_end {
            return Ok(());
        }
        let rows: Vec<ForecastRow> = (0..space.grid.len())
            .filter(|&c| maps.forecast[c] != 0.0 || maps.recent[c] != 0 || maps.idle[c] != 0)
            .map(|c| {
                let cell = c as u32;
                let (lon, lat) = space.projection.to_lonlat(space.grid.center(cell));
                ForecastRow {
                    time_s: tick_end,
                    time_ms: start_ms + tick_end * 1000,
                    cell,
                    lon,
                    lat,
                    region: space.regions.region_of_cell(cell),
                    zone: self.zone_of_cell(cell),
                    forecast: maps.forecast[c] as f64,
                    horizon_s: maps.horizon_s,
                    recent: maps.recent[c],
                    idle: maps.idle[c],
                }
            })
            .collect();
        let w = self.forecast.as_mut().expect("checked above");
        for r in rows {
            w.push(r)?;
        }
        Ok(())
    }

    /// Writes the tick's dispatch orders (already sorted by time and vehicle).
    pub fn write_dispatches(
        &mut self,
        orders: &[VehicleDispatched],
        start_ms: i64,
        space: &Space,
    ) -> Result<()> {
        if self.dispatches.is_none() {
            return Ok(());
        }
        let rows: Vec<DispatchRow> = orders
            .iter()
            .map(|d| {
                let (from_lon, from_lat) = space.projection.to_lonlat(d.from);
                let (to_lon, to_lat) = space.projection.to_lonlat(d.to);
                let time_s = d.at_s.round() as i64;
                DispatchRow {
                    time_s,
                    time_ms: start_ms + time_s * 1000,
                    vehicle_id: d.vehicle,
                    from_lon,
                    from_lat,
                    to_lon,
                    to_lat,
                    from_region: space.regions.region_of(d.from),
                    to_region: space.regions.region_of(d.to),
                    from_zone: self.zone(space, d.from),
                    to_zone: self.zone(space, d.to),
                    arrive_s: d.arrive_s,
                    policy: self.policy.clone(),
                }
            })
            .collect();
        let w = self.dispatches.as_mut().expect("checked above");
        for r in rows {
            w.push(r)?;
        }
        Ok(())
    }

    /// Checkpoints the spooled trace tables (see [`TableWriter::checkpoint`]): the marks
    /// of positions, dispatches and forecast, each if written.
    pub fn checkpoint(&mut self) -> Result<[Option<SpoolMark>; 3]> {
        fn mark<R: movi_engine::output::Table>(
            w: &mut Option<TableWriter<R>>,
        ) -> Result<Option<SpoolMark>> {
            w.as_mut().map(|w| w.checkpoint()).transpose()
        }
        Ok([
            mark(&mut self.positions)?,
            mark(&mut self.dispatches)?,
            mark(&mut self.forecast)?,
        ])
    }

    /// Closes the files; returns `(file, rows)` of each written.
    pub fn finish(self) -> Result<Vec<(&'static str, u64)>> {
        use movi_engine::output::Table;
        let mut out = Vec::new();
        if let Some(w) = self.positions {
            out.push((PositionRow::FILE, w.finish()?));
        }
        if let Some(w) = self.dispatches {
            out.push((DispatchRow::FILE, w.finish()?));
        }
        if let Some(w) = self.forecast {
            out.push((ForecastRow::FILE, w.finish()?));
        }
        Ok(out)
    }
}
