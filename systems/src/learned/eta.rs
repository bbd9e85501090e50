//! The ETA perceptron as the travel-time provider, and the trips it learns from.
//!
//! Every leg of a tick is one row of one forward pass: the departure's calendar, both
//! ends in WGS84 (the scenario's projection) and the road-route distance. The prediction
//! is floored at the leg's free-flow road time — no leg is faster than empty roads — and
//! at one second.

use crate::error::SystemsError;
use movi_engine::clock::Calendar;
use movi_engine::geo::Projection;
use movi_engine::scenario::Scenario;
use movi_engine::travel_time::{LegQuery, TravelTimeProvider};
use movi_engine::trips::Trip;
use movi_models::checkpoint::Loaded;
use movi_models::eta::{self, EtaModel, EtaSample};

/// The learned provider.
#[derive(Debug)]
pub struct LearnedEta {
    model: EtaModel,
    projection: Projection,
    name: String,
}

impl LearnedEta {
    /// Wraps a loaded checkpoint for `scenario`'s projection.
    pub fn new(loaded: Loaded, scenario: &Scenario) -> Result<Self, SystemsError> {
        let name = format!("eta_mlp:{}", loaded.source.display());
        Ok(LearnedEta {
            model: EtaModel::from_loaded(loaded)?,
            projection: scenario.projection,
            name,
        })
    }

    /// Predicted seconds for each leg (the provider's answer, before flooring).
    pub fn predict_s(&self, legs: &[LegQuery]) -> Result<Vec<f32>, SystemsError> {
        let rows: Vec<[f32; 9]> = legs
            .iter()
            .map(|l| {
                let (o_lon, o_lat) = self.projection.to_lonlat(l.from);
                let (d_lon, d_lat) = self.projection.to_lonlat(l.to);
                eta::features(
                    l.when.cyclic(),
                    o_lat,
                    o_lon,
                    d_lat,
                    d_lon,
                    l.road_distance_m,
                )
            })
            .collect();
        Ok(self
            .model
            .predict_minutes(&rows)?
            .into_iter()
            .map(|m| m * 60.0)
            .collect())
    }
}

impl TravelTimeProvider for LearnedEta {
    fn name(&self) -> &str {
        &self.name
    }

    fn leg_times(&self, legs: &[LegQuery]) -> Vec<f32> {
        let predicted = self
            .predict_s(legs)
            .unwrap_or_else(|e| panic!("ETA forward pass over {} legs failed: {e}", legs.len()));
        predicted
            .into_iter()
            .zip(legs)
            .map(|(p, l)| {
                let p = if p.is_finite() { p } else { l.road_time_s };
                p.max(l.road_time_s).max(1.0)
            })
            .collect()
    }
}

/// Training samples from trips (times relative to `start`): the recorded duration against
/// the calendar, both ends and the recorded distance.
pub fn samples(
    trips: &[Trip],
    start: chrono::NaiveDateTime,
    projection: &Projection,
) -> Vec<EtaSample> {
    trips
        .iter()
        .map(|t| {
            let when = Calendar::of(start + chrono::Duration::seconds(t.request_s));
            let (o_lon, o_lat) = projection.to_lonlat(t.origin);
            let (d_lon, d_lat) = projection.to_lonlat(t.dest);
            EtaSample {
                features: eta::features(when.cyclic(), o_lat, o_lon, d_lat, d_lon, t.distance_m),
                minutes: t.duration_s / 60.0,
            }
        })
        .collect()
}

/// Training samples from cleaned TLC rows (naive local times, WGS84 ends).
pub fn samples_from_clean(trips: &[movi_engine::ingest::tlc::CleanTrip]) -> Vec<EtaSample> {
    trips
        .iter()
        .filter_map(|t| {
            let at = chrono::DateTime::from_timestamp(t.pickup_s, 0)?.naive_utc();
            Some(EtaSample {
                features: eta::features(
                    Calendar::of(at).cyclic(),
                    t.o_lat,
                    t.o_lon,
                    t.d_lat,
                    t.d_lon,
                    t.distance_m as f32,
                ),
                minutes: (t.dropoff_s - t.pickup_s) as f32 / 60.0,
            })
        })
        .collect()
}
