//! Demand inference: the historical-average forecast matches the synthetic city's known
//! rate (a regression test for averaging over the days the training span covers, not the
//! dates that saw a trip).

mod common;

use movi_engine::clock::{Calendar, SimClock};
use movi_engine::config::SimConfig;
use movi_engine::demand::{DemandInput, DemandModel, HistoricalAverage};
use movi_engine::scenario::Scenario;
use movi_engine::synthetic::SyntheticCity;

#[test]
fn historical_average_recovers_the_synthetic_rate() {
    let c = SimConfig::default();
    let scenario = Scenario::synthetic(&c).unwrap();
    let start = c.start_time().unwrap();
    let mut ha = HistoricalAverage::from_trips(
        &scenario.history,
        start,
        &scenario.grid,
        scenario.history_span,
    );
    let clock = SimClock::new(start, 60, 86_400, 1800);
    let city = SyntheticCity::new(&c.synthetic);
    let recent = vec![0; scenario.grid.len()];
    // Monday 08:00-10:00 and 18:00-20:00, in half-hours: forecast total vs the generator's
    // expected count (its rate integrated over the half-hour).
    for from_s in [4 * 3600, 5 * 3600, 14 * 3600, 15 * 3600] {
        let f: f32 = ha
            .forecast(&DemandInput {
                clock: &clock,
                from_s,
                horizon_s: 1800,
                grid: &scenario.grid,
                recent: &recent,
                previous: &recent,
            })
            .iter()
            .sum();
        let expected: f32 = (0..30)
            .map(|m| {
                city.rate_per_hour(Calendar::of(clock.datetime(from_s + m * 60 + 30)), false) / 60.0
            })
            .sum();
        assert!(
            (f / expected - 1.0).abs() < 0.08,
            "at {from_s} s: forecast {f}, expected {expected}"
        );
    }
}
