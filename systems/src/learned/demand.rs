//! The demand CNN as the demand model, and the half-hourly maps it learns from.
//!
//! On each forecast update (the InferDemand stage, every `demand.update_min`) the CNN reads
//! the observed requests per cell of the last half-hour and of the one before, with the
//! calendar of now, and predicts the next half-hour per cell: that is the forecast
//! resource, which policies aggregate to their regions. Planning slots further ahead keep
//! the CNN's spatial pattern and take their level from the historical average: slot k is
//! the CNN map × (city-wide historical total of slot k) / (city-wide historical total of
//! the next half-hour). Until a run has observed two full half-hours the CNN has no input,
//! and the historical average answers.

use crate::error::SystemsError;
use movi_engine::clock::{Calendar, SimSeconds};
use movi_engine::config::SimConfig;
use movi_engine::demand::{DemandInput, DemandModel, HistoricalAverage, SLOT_S};
use movi_engine::grid::ServiceGrid;
use movi_engine::scenario::Scenario;
use movi_engine::trips::Trip;
use movi_models::checkpoint::Loaded;
use movi_models::demand_cnn::{DemandCnnModel, DemandSeries};

/// The learned demand model.
#[derive(Debug)]
pub struct CnnDemand {
    model: DemandCnnModel,
    history: HistoricalAverage,
    name: String,
    /// The CNN's next-half-hour map, and the tick it was computed for.
    cached: Option<(SimSeconds, Vec<f32>)>,
}

impl CnnDemand {
    /// Wraps a loaded checkpoint; its grid must be the scenario's and the forecast horizon
    /// the CNN's half-hour.
    pub fn new(
        loaded: Loaded,
        config: &SimConfig,
        scenario: &Scenario,
        history: HistoricalAverage,
    ) -> Result<Self, SystemsError> {
        let source = loaded.source.clone();
        let model = DemandCnnModel::from_loaded(loaded)?;
        model.sidecar.expect_grid(
            &source,
            scenario.grid.rows as usize,
            scenario.grid.cols as usize,
        )?;
        if config.demand.horizon_min as i64 * 60 != SLOT_S {
            return Err(SystemsError::Scenario(format!(
                "the demand CNN {} predicts half-hours; demand.horizon_min is {} (expected 30)",
                source.display(),
                config.demand.horizon_min
            )));
        }
        Ok(CnnDemand {
            model,
            history,
            name: format!("demand_cnn:{}", source.display()),
            cached: None,
        })
    }

    fn next_half_hour(&mut self, input: &DemandInput<'_>) -> Vec<f32> {
        let now = input.clock.tick_end();
        if let Some((at, map)) = &self.cached
            && *at == now
        {
            return map.clone();
        }
        let last: Vec<f32> = input.recent.iter().map(|&c| c as f32).collect();
        let before: Vec<f32> = input.previous.iter().map(|&c| c as f32).collect();
        let cal = input.clock.calendar(now).cyclic();
        let map = self
            .model
            .predict(&last, &before, cal)
            .unwrap_or_else(|e| panic!("demand CNN forward pass at t = {now} s failed: {e}"));
        self.cached = Some((now, map.clone()));
        map
    }
}

impl DemandModel for CnnDemand {
    fn name(&self) -> &str {
        &self.name
    }

    fn forecast(&mut self, input: &DemandInput<'_>) -> Vec<f32> {
        let now = input.clock.tick_end();
        // Two full half-hours observed, or the CNN sees empty maps.
        if now < 2 * SLOT_S {
            return self.history.forecast(input);
        }
        let cnn = self.next_half_hour(input);
        let total = |m: &[f32]| m.iter().map(|&v| v as f64).sum::<f64>();
        let scale = if input.from_s == now {
            input.horizon_s as f64 / SLOT_S as f64
        } else {
            let next = self.history.forecast(&DemandInput {
                from_s: now,
                horizon_s: SLOT_S,
                ..*input
            });
            let ahead = self.history.forecast(input);
            let (n, a) = (total(&next), total(&ahead));
            if n > 0.0 {
                a / n
            } else {
                input.horizon_s as f64 / SLOT_S as f64
            }
        };
        cnn.into_iter().map(|v| (v as f64 * scale) as f32).collect()
    }
}

/// Half-hourly request maps of `trips` (times relative to `start`) over `span`, from the
/// first half-hour boundary in it: the CNN's training data.
pub fn series(
    trips: &[Trip],
    start: chrono::NaiveDateTime,
    grid: &ServiceGrid,
    span: (SimSeconds, SimSeconds),
) -> DemandSeries {
    use chrono::Timelike;
    let into_slot = |t: SimSeconds| {
        let at = start + chrono::Duration::seconds(t);
        (at.minute() as i64 % 30) * 60 + at.second() as i64
    };
    let offset = into_slot(span.0);
    let first = if offset == 0 {
        span.0
    } else {
        span.0 + SLOT_S - offset
    };
    let n = ((span.1 - first).max(0) / SLOT_S) as usize;
    let cells = grid.len();
    let mut maps = vec![vec![0f32; cells]; n];
    for t in trips {
        if t.request_s < first {
            continue;
        }
        let k = ((t.request_s - first) / SLOT_S) as usize;
        if k >= n {
            continue;
        }
        if let Some(c) = grid.cell_of(t.origin) {
            maps[k][c as usize] += 1.0;
        }
    }
    let mut calendar = Vec::with_capacity(n);
    let mut slot_of_week = Vec::with_capacity(n);
    for k in 0..n {
        let cal = Calendar::of(start + chrono::Duration::seconds(first + k as i64 * SLOT_S));
        calendar.push(cal.cyclic());
        slot_of_week.push((cal.weekday * 48 + (cal.hour * 2.0).round() as u32 % 48) as u16);
    }
    DemandSeries {
        rows: grid.rows as usize,
        cols: grid.cols as usize,
        maps,
        calendar,
        slot_of_week,
    }
}
