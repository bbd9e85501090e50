//! Demand maps and forecasts.
//!
//! Both policies plan against a forecast `w̄` of requests per location over the next 30
//! minutes. The engine holds it in [`DemandMaps`], refreshed by the InferDemand stage from
//! a [`DemandModel`]. The built-in model is [`HistoricalAverage`]: the mean count per cell
//! in the same half-hour of the same kind of day (weekday or weekend) over training trips.
//! The paper's demand CNN plugs in behind the same trait.

use crate::clock::{Calendar, SimClock, SimSeconds};
use crate::grid::{CellId, ServiceGrid};
use crate::trips::Trip;
use bevy_ecs::prelude::*;
use chrono::{Datelike, Duration, NaiveDateTime, Timelike};

/// Length of a historical slot, seconds.
pub const SLOT_S: SimSeconds = 1800;
const SLOTS_PER_DAY: usize = 48;

/// What a demand model sees when asked for a forecast.
#[derive(Debug)]
pub struct DemandInput<'a> {
    /// The clock.
    pub clock: &'a SimClock,
    /// Start of the forecast window, seconds.
    pub from_s: SimSeconds,
    /// Length of the window, seconds.
    pub horizon_s: SimSeconds,
    /// The grid.
    pub grid: &'a ServiceGrid,
    /// Requests per cell in the last horizon (observed).
    pub recent: &'a [u32],
    /// Requests per cell in the horizon before that (observed; zeros early in a run).
    pub previous: &'a [u32],
}

/// Something that forecasts requests per cell.
pub trait DemandModel: Send + Sync {
    /// Its name, for manifests.
    fn name(&self) -> &str;
    /// Expected requests per cell in `[from_s, from_s + horizon_s)`, one per grid cell.
    fn forecast(&mut self, input: &DemandInput<'_>) -> Vec<f32>;
}

/// The model a world uses, a resource.
#[derive(Resource)]
pub struct Demand(pub Box<dyn DemandModel>);

/// Observed and forecast demand, dense over the service grid, a resource.
#[derive(Resource, Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DemandMaps {
    /// Pickup cells of the requests that arrived during the current tick (filled by
    /// LoadRequests, folded into `recent` by InferDemand).
    pub arrivals: Vec<CellId>,
    /// Requests per cell over the last `horizon_s`.
    pub recent: Vec<u32>,
    /// Per-tick arrival cells of the last horizon, oldest first (to slide `recent`).
    pub window: std::collections::VecDeque<Vec<CellId>>,
    /// Requests per cell in the horizon before `recent` (demand models that read two
    /// consecutive maps, as the paper's CNN does).
    pub previous: Vec<u32>,
    /// Per-tick arrival cells of that earlier horizon, oldest first.
    pub previous_window: std::collections::VecDeque<Vec<CellId>>,
    /// Idle vehicles per cell, as of the last InferDemand.
    pub idle: Vec<u32>,
    /// Forecast requests per cell in the next `horizon_s`.
    pub forecast: Vec<f32>,
    /// Forecast horizon, seconds.
    pub horizon_s: SimSeconds,
    /// Forecasts for consecutive slots of `slot_s` from the last update (planning
    /// policies look several slots ahead).
    pub slots: Vec<Vec<f32>>,
    /// Length of a planning slot, seconds.
    pub slot_s: SimSeconds,
    /// When the forecast was last updated (negative before the first).
    pub forecast_at_s: SimSeconds,
}

impl DemandMaps {
    /// Empty maps for a grid.
    pub fn new(cells: usize, horizon_s: SimSeconds, slot_s: SimSeconds, slots: usize) -> Self {
        DemandMaps {
            arrivals: Vec::new(),
            recent: vec![0; cells],
            window: Default::default(),
            previous: vec![0; cells],
            previous_window: Default::default(),
            idle: vec![0; cells],
            forecast: vec![0.0; cells],
            horizon_s,
            slots: vec![vec![0.0; cells]; slots],
            slot_s,
            forecast_at_s: -1,
        }
    }
}

/// Mean requests per (day kind, half-hour, cell) over training trips.
#[derive(Debug, Clone)]
pub struct HistoricalAverage {
    /// `[day_kind][slot][cell]` flattened: expected requests in that half-hour.
    means: Vec<f32>,
    cells: usize,
}

fn day_kind(weekday: u32) -> usize {
    usize::from(weekday >= 5)
}

impl HistoricalAverage {
    /// Builds the table from trips whose times are seconds relative to `start`, observed
    /// over `span` (`[from, to)` seconds, relative to `start`; training trips usually
    /// precede the run, so both are negative). Each (day kind, half-hour) is averaged over
    /// the number of times the span contains that half-hour — not over the dates that saw a
    /// trip, which overcounts spans that start or end mid-day. Trips outside the grid or
    /// the span are ignored; a half-hour the span never contains forecasts zero.
    pub fn from_trips(
        trips: &[Trip],
        start: NaiveDateTime,
        grid: &ServiceGrid,
        span: (SimSeconds, SimSeconds),
    ) -> Self {
        let cells = grid.len();
        let key = |t: SimSeconds| {
            let at = start + Duration::seconds(t);
            let kind = day_kind(at.weekday().num_days_from_monday());
            kind * SLOTS_PER_DAY + (at.hour() * 2 + at.minute() / 30) as usize
        };
        let mut occurrences = vec![0u32; 2 * SLOTS_PER_DAY];
        let mut t = span.0.div_euclid(SLOT_S) * SLOT_S;
        while t < span.1 {
            // A half-hour counts when the span covers it entirely.
            if t >= span.0 && t + SLOT_S <= span.1 {
                occurrences[key(t)] += 1;
            }
            t += SLOT_S;
        }
        let mut counts = vec![0f64; 2 * SLOTS_PER_DAY * cells];
        for t in trips {
            if t.request_s < span.0 || t.request_s >= span.1 {
                continue;
            }
            let Some(cell) = grid.cell_of(t.origin) else {
                continue;
            };
            counts[key(t.request_s) * cells + cell as usize] += 1.0;
        }
        let means = counts
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let n = occurrences[i / cells];
                if n == 0 { 0.0 } else { (c / n as f64) as f32 }
            })
            .collect();
        HistoricalAverage { means, cells }
    }

    /// The same table with every mean multiplied by `k` (history trips standing for `k`
    /// requests each).
    pub fn scaled(mut self, k: f64) -> Self {
        for m in &mut self.means {
            *m = (*m as f64 * k) as f32;
        }
        self
    }

    fn slot_means(&self, kind: usize, slot: usize) -> &[f32] {
        let i = (kind * SLOTS_PER_DAY + slot) * self.cells;
        &self.means[i..i + self.cells]
    }
}

impl DemandModel for HistoricalAverage {
    fn name(&self) -> &str {
        "historical_average"
    }

    fn forecast(&mut self, input: &DemandInput<'_>) -> Vec<f32> {
        let mut out = vec![0f32; self.cells];
        let mut t = input.from_s;
        let end = input.from_s + input.horizon_s;
        while t < end {
            let dt = input.clock.datetime(t);
            let cal = Calendar::of(dt);
            let slot = (dt.hour() * 2 + dt.minute() / 30) as usize;
            let slot_end = t - (dt.minute() as i64 % 30) * 60 - dt.second() as i64 + SLOT_S;
            let piece = slot_end.min(end) - t;
            let share = piece as f32 / SLOT_S as f32;
            for (o, m) in out
                .iter_mut()
                .zip(self.slot_means(day_kind(cal.weekday), slot))
            {
                *o += m * share;
            }
            t += piece;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec2;

    #[test]
    fn averages_over_days_and_splits_windows_across_slots() {
        let grid = ServiceGrid::covering(Vec2::ZERO, Vec2::new(300.0, 150.0), 150.0);
        let start =
            NaiveDateTime::parse_from_str("2016-06-06T04:00:00", "%Y-%m-%dT%H:%M:%S").unwrap();
        let trip = |day: i64, s: i64, x: f32| Trip {
            id: 0,
            request_s: day * 86_400 + s,
            origin: Vec2::new(x, 10.0),
            dest: Vec2::ZERO,
            duration_s: 600.0,
            distance_m: 1000.0,
        };
        // Two weekdays of history before the Monday start (the previous Thu and Fri):
        // 4 trips in cell 0 in 04:00-04:30 on one, 2 on the other; one in cell 1.
        let mut trips = vec![];
        for _ in 0..4 {
            trips.push(trip(-4, 60, 10.0));
        }
        for _ in 0..2 {
            trips.push(trip(-3, 120, 10.0));
        }
        trips.push(trip(-3, 1_900, 200.0));
        // The history covers Thursday and Friday, 04:00 to 04:00.
        let mut ha =
            HistoricalAverage::from_trips(&trips, start, &grid, (-4 * 86_400, -2 * 86_400));
        let clock = SimClock::new(start, 60, 86_400, 0);
        let recent = vec![0; 2];
        let f = ha.forecast(&DemandInput {
            clock: &clock,
            from_s: 0,
            horizon_s: 1800,
            grid: &grid,
            recent: &recent,
            previous: &recent,
        });
        assert_eq!(f, vec![3.0, 0.0]);
        // 04:15-04:45: half of slot 04:00 (1.5) and half of slot 04:30 (0.25 in cell 1).
        let f = ha.forecast(&DemandInput {
            clock: &clock,
            from_s: 900,
            horizon_s: 1800,
            grid: &grid,
            recent: &recent,
            previous: &recent,
        });
        assert_eq!(f, vec![1.5, 0.25]);
    }
}
