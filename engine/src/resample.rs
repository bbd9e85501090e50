//! Full-density demand from a sample: `--demand-scale k`.
//!
//! The shared TLC files are 0.2 % samples. Scaling resamples them: for every minute of the
//! run, the number of requests is Poisson with mean k × the pool's rate for that hour of
//! the week (pool trips in that hour-of-week bin / how many times the pool's span contains
//! that hour), and each request copies a trip drawn uniformly from the same bin, requested
//! at a uniform second of the minute, with both ends moved to a uniform point of their
//! 150 m cell (so copies of one trip do not stack on one spot). The recorded duration and
//! distance are kept. With k = 500 a 0.2 % sample approximates the full volume. Seeded:
//! the same pool, k and seed give the same requests.

use crate::clock::SimSeconds;
use crate::grid::ServiceGrid;
use crate::scenario::DemandPool;
use crate::trips::Trip;
use chrono::{Datelike, Duration, NaiveDateTime, Timelike};
use glam::Vec2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson};

fn hour_of_week(start: NaiveDateTime, t: SimSeconds) -> usize {
    let at = start + Duration::seconds(t);
    at.weekday().num_days_from_monday() as usize * 24 + at.hour() as usize
}

/// Requests in `[0, end_s)` resampled from `pool` at `scale` times its rate.
pub fn resample(
    pool: &DemandPool,
    start: NaiveDateTime,
    end_s: SimSeconds,
    scale: f64,
    grid: &ServiceGrid,
    rng: &mut ChaCha8Rng,
) -> Vec<Trip> {
    let mut bins: Vec<Vec<&Trip>> = vec![Vec::new(); 168];
    for t in &pool.trips {
        if t.request_s >= pool.from_s && t.request_s < pool.to_s {
            bins[hour_of_week(start, t.request_s)].push(t);
        }
    }
    // How many hours of each hour-of-week the pool's span covers.
    let mut occurrences = [0u32; 168];
    let mut h = pool.from_s.div_euclid(3600) * 3600;
    while h < pool.to_s {
        occurrences[hour_of_week(start, h)] += 1;
        h += 3600;
    }
    let jitter = |p: Vec2, rng: &mut ChaCha8Rng| match grid.col_row(p) {
        Some((c, r)) => {
            grid.min
                + (Vec2::new(c as f32, r as f32) + Vec2::new(rng.random(), rng.random()))
                    * grid.cell_m
        }
        None => p,
    };
    let mut out = Vec::new();
    let mut id = 0u64;
    let mut minute = 0;
    while minute < end_s {
        let bin = hour_of_week(start, minute);
        let candidates = &bins[bin];
        if !candidates.is_empty() && occurrences[bin] > 0 {
            let per_minute = scale * candidates.len() as f64 / occurrences[bin] as f64 / 60.0;
            let n = Poisson::new(per_minute).expect("positive rate").sample(rng) as usize;
            let mut times: Vec<SimSeconds> =
                (0..n).map(|_| minute + rng.random_range(0..60)).collect();
            times.sort_unstable();
            for t in times.into_iter().filter(|t| *t < end_s) {
                let src = candidates[rng.random_range(0..candidates.len())];
                let origin = jitter(src.origin, rng);
                let dest = jitter(src.dest, rng);
                out.push(Trip {
                    id,
                    request_s: t,
                    origin,
                    dest,
                    duration_s: src.duration_s,
                    distance_m: src.distance_m,
                });
                id += 1;
            }
        }
        minute += 60;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SimRng;

    #[test]
    fn scaled_volume_follows_the_pool_rate() {
        let start =
            NaiveDateTime::parse_from_str("2016-06-06T04:00:00", "%Y-%m-%dT%H:%M:%S").unwrap();
        let grid = ServiceGrid::covering(Vec2::ZERO, Vec2::splat(3000.0), 150.0);
        // Two days of pool: 10 trips in each 4-5 a.m. hour, 2 in each 5-6 a.m. hour.
        let mut trips = vec![];
        for day in 0..2 {
            for k in 0..12 {
                let t = day * 86_400 + if k < 10 { k * 300 } else { 3600 + k * 60 };
                trips.push(Trip {
                    id: trips.len() as u64,
                    request_s: t,
                    origin: Vec2::new(100.0, 100.0),
                    dest: Vec2::new(2000.0, 2000.0),
                    duration_s: 600.0,
                    distance_m: 2500.0,
                });
            }
        }
        let pool = DemandPool {
            trips,
            from_s: 0,
            to_s: 2 * 86_400,
        };
        let mut rng = SimRng::new(1).stream("demand.resample");
        let out = resample(&pool, start, 2 * 3600, 100.0, &grid, &mut rng);
        // Monday 4-5 a.m. occurs once in the pool's span, with 10 trips: 100 × 10 an hour.
        // Monday 5-6 a.m. has 2 trips: 200 an hour.
        let first: usize = out.iter().filter(|t| t.request_s < 3600).count();
        let second: usize = out.iter().filter(|t| t.request_s >= 3600).count();
        assert!((800..1200).contains(&first), "{first}");
        assert!((130..280).contains(&second), "{second}");
        // Ends stay in their cells.
        assert!(
            out.iter()
                .all(|t| grid.cell_of(t.origin) == grid.cell_of(Vec2::new(100.0, 100.0)))
        );
        let again = resample(
            &pool,
            start,
            2 * 3600,
            100.0,
            &grid,
            &mut SimRng::new(1).stream("demand.resample"),
        );
        assert_eq!(out, again);
    }
}
