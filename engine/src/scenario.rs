//! A scenario: everything a run replays — road network, service grid, requests, training
//! trips for the forecast, and the travel-time profile.
//!
//! [`Scenario::synthetic`] generates the built-in default city (see [`crate::synthetic`]);
//! prepared real-data scenarios are loaded into the same struct.

use crate::clock::SimSeconds;
use crate::config::{Resampler, SimConfig, StraightPace};
use crate::error::Result;
use crate::geo::Projection;
use crate::grid::ServiceGrid;
use crate::manifest::InputChecksum;
use crate::movement::{MovementModel, Router, StraightLine};
use crate::rng::SimRng;
use crate::road::{NetworkReport, RoadNetwork};
use crate::synthetic::SyntheticCity;
use crate::travel_time::CongestedRoadTimes;
use crate::trips::{self, Trip};
use glam::Vec2;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Side of a service-grid cell, metres (the paper's 150 m).
pub const CELL_M: f32 = 150.0;

/// Everything a run needs besides its configuration.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Name, for outputs.
    pub name: String,
    /// Local projection.
    pub projection: Projection,
    /// Roads; `None` on a straight-line scenario (prepared without `--network`).
    pub network: Option<Arc<RoadNetwork>>,
    /// What building the network kept.
    pub network_report: NetworkReport,
    /// The service grid.
    pub grid: ServiceGrid,
    /// Requests to replay, in replay order, times relative to the run's start.
    pub trips: Vec<Trip>,
    /// Training trips (times relative to the run's start; usually negative).
    pub history: Vec<Trip>,
    /// The span the training trips cover, `[from, to)` seconds relative to the run's
    /// start (what the historical average divides by).
    pub history_span: (SimSeconds, SimSeconds),
    /// Congestion profile of empty legs on the road network.
    pub travel_times: CongestedRoadTimes,
    /// The straight model's pace per hour of day as `movi prepare` fitted it, if any.
    pub straight_calibration: Option<crate::prepared::StraightCalibration>,
    /// Inputs and checksums.
    pub inputs: Vec<InputChecksum>,
    /// Trips dropped while building, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Taxi zones on the grid (prepared real-data scenarios).
    pub zones: Option<crate::ingest::zones::ZoneGrid>,
    /// The trips `--demand-scale` resamples from, with the span they cover (seconds
    /// relative to the run's start); by default the run's own trips over the run.
    pub demand_pool: Option<DemandPool>,
    /// The prepared scenario directory this came from (for policies' cached tables).
    pub source_dir: Option<std::path::PathBuf>,
    /// What the `pooled` resampler drew from, when it ran.
    pub pool_report: Option<crate::resample::PoolReport>,
    /// How many requests each history trip stands for (1 unless `--demand-scale` resampled
    /// the requests: the forecast built from the history is scaled alike).
    pub history_weight: f64,
}

/// Trips to resample demand from, and the time span they cover.
#[derive(Debug, Clone, PartialEq)]
pub struct DemandPool {
    /// The trips (times relative to the run's start).
    pub trips: Vec<Trip>,
    /// Start of the covered span, seconds.
    pub from_s: SimSeconds,
    /// End of the covered span (exclusive), seconds.
    pub to_s: SimSeconds,
    /// Where the `pooled` resampler draws origins and destinations from: every trip of the
    /// scenario (times relative to the run's start); empty means `trips` and the history.
    pub od: Vec<Trip>,
}

/// Runs `run` on this thread while the synthetic history from `from_s` to 0 (seconds
/// before the run's start, on a minute; ids from 2⁴⁰) is drawn from `rng` on rayon's pool,
/// a day's span at a time; then sorts and hashes the days as they come. Returns `run`'s
/// result, the history in replay order and its checksum: the same trips, in the same
/// order and with the same checksum, as drawing the span in one call and sorting and
/// hashing it after (the days are drawn one after another from the one stream, each
/// minute's draws the same, and no request of a day sorts before one of the day before).
/// Hashing a week of history after drawing it was a seventh of the drawing thread's
/// start-up, while the other waited.
fn drawn_with_history<R: Send>(
    city: &SyntheticCity,
    start: chrono::NaiveDateTime,
    from_s: SimSeconds,
    rng: &mut rand_chacha::ChaCha8Rng,
    run: impl FnOnce() -> R + Send,
) -> (R, (Vec<Trip>, String)) {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::mpsc::{TryRecvError, channel};
    // Each minute's draws are made once: a day's span must not split a minute.
    assert_eq!(from_s.rem_euclid(60), 0, "a history starting on a minute");
    let (tx, rx) = channel::<Vec<Trip>>();
    // The days' vectors go back to be drawn into again: two or three allocations for the
    // span, not one a day (at ten times the paper's city a day is 160 MB, whose fresh pages
    // the drawing thread would fault in).
    let (back_tx, back_rx) = channel::<Vec<Trip>>();
    let drawing = &AtomicBool::new(false);
    let days = (-from_s as usize).div_ceil(86_400).max(1);
    rayon::scope(move |s| {
        s.spawn(move |_| {
            drawing.store(true, Ordering::Release);
            let mut id = 1u64 << 40;
            let mut day_s = from_s;
            while day_s < 0 {
                let to_s = (day_s + 86_400).min(0);
                let mut day = back_rx.try_recv().unwrap_or_default();
                city.generate_trips_into(start, (day_s, to_s), id, rng, &mut day);
                id += day.len() as u64;
                day_s = to_s;
                if tx.send(day).is_err() {
                    return;
                }
            }
        });
        let result = run();
        let mut history: Vec<Trip> = Vec::new();
        let mut sha = trips::Checksum::default();
        let mut take = |mut day: Vec<Trip>| {
            trips::sort_for_replay(&mut day);
            sha.update(&day);
            if history.is_empty() {
                // Days differ by little: a first guess at the whole, grown if short.
                history.reserve_exact(day.len() * days + day.len() / 4 + 64);
            }
            history.extend_from_slice(&day);
            // The drawing may have ended: then the vector is simply dropped.
            let _ = back_tx.send(day);
        };
        loop {
            match rx.try_recv() {
                Ok(day) => take(day),
                Err(TryRecvError::Disconnected) => break,
                // Waiting is safe once the drawing runs (on another thread, or done);
                // until then this thread may have to run it itself (a pool of one).
                Err(TryRecvError::Empty) if drawing.load(Ordering::Acquire) => match rx.recv() {
                    Ok(day) => take(day),
                    Err(_) => break,
                },
                // Nothing of the pool's to run here means another thread took the drawing
                // and is about to flag it: give way rather than spin.
                Err(TryRecvError::Empty) => {
                    if rayon::yield_now() != Some(rayon::Yield::Executed) {
                        std::thread::yield_now();
                    }
                }
            }
        }
        (result, (history, sha.finish()))
    })
}

impl Scenario {
    /// The scenario a run of `config` uses: the prepared one in `dir`, else the synthetic
    /// city, with `demand.scale` applied — what `movi run`, `movi sweep` and the Python
    /// module all run, so the same config means the same demand everywhere.
    pub fn for_run(config: &SimConfig, dir: Option<&std::path::Path>) -> Result<Self> {
        let mut scenario = match dir {
            Some(d) => crate::prepared::load(d, config)?,
            None => Self::synthetic(config)?,
        };
        if let Some(k) = config.demand.scale {
            scenario.apply_demand_scale(k, config)?;
        }
        Ok(scenario)
    }

    /// The synthetic city's streets and service grid for `config`: what
    /// [`Scenario::synthetic`] builds before it generates demand (cheap: no trips), and all
    /// that identifies the city to a model trained on it.
    pub fn synthetic_layout(
        config: &SimConfig,
    ) -> Result<(SyntheticCity, RoadNetwork, NetworkReport, ServiceGrid)> {
        let city = SyntheticCity::new(&config.synthetic);
        let (network, network_report) = city.road_network()?;
        let (lo, hi) = network.bounds();
        let grid = ServiceGrid::covering(
            lo - Vec2::splat(CELL_M / 2.0),
            hi + Vec2::splat(CELL_M / 2.0),
            CELL_M,
        );
        Ok((city, network, network_report, grid))
    }

    /// The built-in synthetic city for `config` (its `synthetic` section, clock and seed).
    pub fn synthetic(config: &SimConfig) -> Result<Self> {
        let (city, network, network_report, grid) = Self::synthetic_layout(config)?;
        let start = config.start_time()?;
        let end: SimSeconds = config.sim.duration_min as SimSeconds * 60;
        let root = SimRng::new(config.seed);
        let history_s = config.demand.history_days as SimSeconds * 86_400;
        // The run's requests and the history come from streams of their own, so they are
        // drawn side by side (the history, seven days by default, is most of the work).
        let ((trips, trips_sha256), (history, history_sha256)) = drawn_with_history(
            &city,
            start,
            -history_s,
            &mut root.stream("synthetic.history"),
            || {
                let mut t =
                    city.generate_trips(start, 0, end, 0, &mut root.stream("synthetic.demand"));
                trips::sort_for_replay(&mut t);
                let sha256 = trips::checksum(&t);
                (t, sha256)
            },
        );
        let inputs = vec![
            InputChecksum {
                name: "synthetic.trips".into(),
                sha256: trips_sha256,
            },
            InputChecksum {
                name: "synthetic.history".into(),
                sha256: history_sha256,
            },
        ];
        Ok(Scenario {
            name: "synthetic".into(),
            projection: city.projection,
            network: Some(Arc::new(network)),
            network_report,
            grid,
            trips,
            history,
            history_span: (-history_s, 0),
            travel_times: city.congestion(),
            straight_calibration: None,
            inputs,
            dropped: BTreeMap::new(),
            zones: None,
            demand_pool: None,
            pool_report: None,
            source_dir: None,
            history_weight: 1.0,
        })
    }

    /// The router `config.movement` asks for on this scenario: `auto` is `road` where the
    /// scenario has a road network and `straight` otherwise; `road` without one is an error.
    pub fn router(&self, config: &SimConfig) -> Result<Router> {
        let straight = || Router::Straight(StraightLine::of(&config.movement));
        match (config.movement.model, &self.network) {
            (MovementModel::Straight, _) | (MovementModel::Auto, None) => Ok(straight()),
            (MovementModel::Road | MovementModel::Auto, Some(n)) => Ok(Router::Road(n.clone())),
            (MovementModel::Road, None) => Err(crate::EngineError::ConfigValue {
                field: "movement.model".into(),
                value: "road".into(),
                expected: format!(
                    "`straight` or `auto`: scenario `{}` was prepared without a road network (prepare it with --network for road movement)",
                    self.name
                ),
            }),
        }
    }

    /// The empty-leg time profile of the `road` travel-time provider for `router`: the
    /// road congestion, or the straight model's pace (fixed: 1 at every hour; calibrated:
    /// the scenario's fitted factors, or 1 where it has none).
    pub fn leg_profile(&self, router: &Router, config: &SimConfig) -> CongestedRoadTimes {
        match router {
            Router::Road(_) => self.travel_times.clone(),
            Router::Straight(line) => match (config.movement.pace, &self.straight_calibration) {
                // The router's time is distance × detour / speed; the hour's fitted detour
                // and speed replace them.
                (StraightPace::Calibrated, Some(c)) => {
                    let mut hourly_factor = [1.0; 24];
                    for (h, f) in hourly_factor.iter_mut().enumerate() {
                        *f =
                            (c.detour[h] / (c.speed_kmh[h] / 3.6)) / (line.detour / line.speed_mps);
                    }
                    CongestedRoadTimes { hourly_factor }
                }
                _ => CongestedRoadTimes::free_flow(),
            },
        }
    }

    /// SHA-256 of the road network, or `straight` for a scenario without one: the
    /// network part of a model's scenario stamp.
    pub fn network_checksum(&self) -> String {
        self.network
            .as_ref()
            .map_or_else(|| "straight".to_string(), |n| n.checksum())
    }

    /// Cells vehicles may be sent to: inside a taxi zone on scenarios with zones (land),
    /// else within 500 m of a road node, else every cell.
    pub fn land_cells(&self) -> Vec<bool> {
        if let Some(z) = &self.zones {
            return z.cell_zone.iter().map(|&z| z != 0).collect();
        }
        match &self.network {
            Some(net) => (0..self.grid.len() as u32)
                .map(|c| {
                    let p = self.grid.center(c);
                    net.node_pos(net.nearest_node(p)).distance(p) <= 500.0
                })
                .collect(),
            None => vec![true; self.grid.len()],
        }
    }

    /// Replaces the requests by a resampling at `scale` times the pool's hour-of-week
    /// rate (see [`crate::resample`]), seeded from `config.seed`.
    pub fn apply_demand_scale(&mut self, scale: f64, config: &SimConfig) -> Result<()> {
        let end: SimSeconds = config.sim.duration_min as SimSeconds * 60;
        let pool = self.demand_pool.take().unwrap_or_else(|| DemandPool {
            trips: self.trips.clone(),
            from_s: 0,
            to_s: end,
            od: Vec::new(),
        });
        crate::budget::check_demand_scale(
            scale,
            pool.trips.len(),
            pool.to_s - pool.from_s,
            config,
        )?;
        let mut rng = SimRng::new(config.seed).stream("demand.resample");
        let start = config.start_time()?;
        let mut trips = match config.demand.resampler {
            Resampler::HourOfWeek => {
                crate::resample::resample(&pool, start, end, scale, &self.grid, &mut rng)
            }
            Resampler::Pooled => {
                let od: Vec<Trip> = if pool.od.is_empty() {
                    pool.trips.iter().chain(&self.history).copied().collect()
                } else {
                    pool.od.clone()
                };
                let land = self.land_cells();
                let landing = crate::resample::Landing {
                    grid: &self.grid,
                    land: &land,
                };
                let (trips, report) = crate::resample::resample_pooled(
                    &pool,
                    &od,
                    start,
                    end,
                    scale,
                    &landing,
                    config.demand.kernel_m,
                    &mut rng,
                );
                self.pool_report = Some(report);
                trips
            }
        };
        self.demand_pool = Some(pool);
        trips::sort_for_replay(&mut trips);
        self.inputs.push(InputChecksum {
            name: format!("resampled.trips(scale={scale})"),
            sha256: trips::checksum(&trips),
        });
        self.trips = trips;
        self.history_weight = scale;
        self.retain_inside_grid();
        Ok(())
    }

    /// Drops trips whose ends fall outside the grid, counting them under
    /// `outside_grid`, so that every request has a cell.
    pub fn retain_inside_grid(&mut self) {
        let grid = self.grid;
        let before = self.trips.len();
        self.trips
            .retain(|t| grid.cell_of(t.origin).is_some() && grid.cell_of(t.dest).is_some());
        let dropped = (before - self.trips.len()) as u64;
        if dropped > 0 {
            *self.dropped.entry("outside_grid".into()).or_default() += dropped;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: the Python environments built the synthetic city without the run's
    /// `demand.scale`, so the same config met other demand than `movi run`.
    #[test]
    fn a_run_s_scenario_carries_its_demand_scale() {
        let mut c = SimConfig::default();
        c.sim.duration_min = 120;
        let plain = Scenario::for_run(&c, None).unwrap();
        assert_eq!(
            plain.trips.len(),
            Scenario::synthetic(&c).unwrap().trips.len()
        );
        c.demand.scale = Some(2.0);
        let scaled = Scenario::for_run(&c, None).unwrap();
        let ratio = scaled.trips.len() as f64 / plain.trips.len() as f64;
        assert!((1.7..2.3).contains(&ratio), "{ratio}");
    }

    /// The history drawn day by day on the pool and hashed as its days come is the history
    /// drawn in one call and hashed after: the same trips, ids and checksum, on a pool of
    /// one thread (where the drawing runs on the waiting thread itself) and of two.
    #[test]
    fn a_history_drawn_day_by_day_is_the_history_drawn_at_once() {
        let c = SimConfig {
            synthetic: crate::config::SyntheticConfig {
                weekday_requests: 6_000.0,
                ..Default::default()
            },
            ..Default::default()
        };
        let city = SyntheticCity::new(&c.synthetic);
        let start = c.start_time().unwrap();
        let root = SimRng::new(7);
        // Two and a half days: a partial first day too.
        let from_s = -(2 * 86_400 + 43_200);
        let mut whole = city.generate_trips(
            start,
            from_s,
            0,
            1 << 40,
            &mut root.stream("synthetic.history"),
        );
        trips::sort_for_replay(&mut whole);
        let want = (whole.clone(), trips::checksum(&whole));
        assert!(whole.len() > 10_000);
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let (ran, got) = pool.install(|| {
                let mut rng = root.stream("synthetic.history");
                drawn_with_history(&city, start, from_s, &mut rng, || 42)
            });
            assert_eq!(ran, 42);
            assert!(got == want, "{threads} threads: another history");
        }
        // No history: nothing drawn, the checksum of nothing.
        let (_, (none, sha)) = drawn_with_history(
            &city,
            start,
            0,
            &mut root.stream("synthetic.history"),
            || (),
        );
        assert!(none.is_empty());
        assert_eq!(sha, trips::checksum(&[]));
    }
}
