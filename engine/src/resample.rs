//! Full-density demand from a sample: `--demand-scale k`.
//!
//! The shared TLC files are 0.2 % samples. Scaling resamples them, seeded (the same pools,
//! k and seed give the same requests), in one of two ways (`demand.resampler`):
//!
//! **`pooled`** (the default) keeps the city's shape:
//! - *Volume*: for every minute of the run, a Poisson number of requests with mean k × the
//!   run's own sample rate for that hour of the week (sample trips in that hour-of-week bin /
//!   how many times the sample's span contains that hour), so a week keeps its own volume
//!   and rhythm.
//! - *Where*: each request copies a trip drawn uniformly from a pool of *every* trip the
//!   scenario holds (test window, training window and the rest of the given files), binned
//!   by day type (weekday, Saturday, Sunday; days from 4 a.m.) and half-hour of day, so a
//!   bin holds hundreds to thousands of distinct trips instead of the few dozen of one hour
//!   of one week. A bin without trips borrows from the nearest half-hours of its day type
//!   (reported). Both ends then move by a Gaussian kernel of `demand.kernel_m` per axis,
//!   redrawn (up to 8 times, else the recorded point) until they fall on land inside the
//!   service area. The recorded duration and distance are kept.
//!
//! **`hour_of_week`** is movi's earlier resampler, kept for comparison: each request copies
//! a trip of the run's own sample in the same hour of the week, both ends moved to a
//! uniform point of their cell. With a 0.2 % sample that is about 26 distinct trips per
//! hour bin, each copied ~500 times into its own cell, and the pattern jumps at every hour
//! boundary: lumpier than the city. The README compares both with the one real dense slice
//! in the shared data (June 9, 21:05–21:13).

use crate::clock::SimSeconds;
use crate::grid::ServiceGrid;
use crate::scenario::DemandPool;
use crate::trips::Trip;
use chrono::{Datelike, Duration, NaiveDateTime, Timelike};
use glam::Vec2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Poisson};
use serde::Serialize;

/// Day types of the pooled resampler's bins.
pub const DAY_TYPES: [&str; 3] = ["weekday", "saturday", "sunday"];
/// Half-hours per day.
const HALF_HOURS: usize = 48;
/// A pool bin with fewer distinct trips than this is reported as thin.
pub const THIN_BIN: usize = 50;

fn hour_of_week(start: NaiveDateTime, t: SimSeconds) -> usize {
    let at = start + Duration::seconds(t);
    at.weekday().num_days_from_monday() as usize * 24 + at.hour() as usize
}

/// The pooled bin of a time: day type (of the 4 a.m.–4 a.m. day) × half-hour of day.
pub fn pool_bin(start: NaiveDateTime, t: SimSeconds) -> usize {
    let at = start + Duration::seconds(t);
    let day = (at - Duration::hours(4)).weekday().num_days_from_monday();
    let kind = match day {
        5 => 1,
        6 => 2,
        _ => 0,
    };
    kind * HALF_HOURS + at.hour() as usize * 2 + at.minute() as usize / 30
}

/// What the pooled resampler drew from: distinct trips per bin, and the bins that borrowed.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PoolReport {
    /// Trips in the pool.
    pub trips: usize,
    /// Fewest distinct trips in a bin (before borrowing).
    pub min_per_bin: usize,
    /// Median distinct trips per bin.
    pub median_per_bin: usize,
    /// Bins (`day_type hh:mm`) with fewer than [`THIN_BIN`] trips.
    pub thin_bins: Vec<String>,
    /// Bins without trips that borrowed from neighbouring half-hours (`bin <- source`).
    pub borrowed: Vec<String>,
}

fn bin_name(bin: usize) -> String {
    let (kind, hh) = (bin / HALF_HOURS, bin % HALF_HOURS);
    format!("{} {:02}:{:02}", DAY_TYPES[kind], hh / 2, (hh % 2) * 30)
}

/// Origin–destination bins of a pool, each bin borrowing from the nearest non-empty
/// half-hour of its day type when empty; with the report.
pub fn pool_bins(trips: &[Trip], start: NaiveDateTime) -> (Vec<Vec<usize>>, PoolReport) {
    let mut bins: Vec<Vec<usize>> = vec![Vec::new(); DAY_TYPES.len() * HALF_HOURS];
    for (i, t) in trips.iter().enumerate() {
        bins[pool_bin(start, t.request_s)].push(i);
    }
    let mut sizes: Vec<usize> = bins.iter().map(Vec::len).collect();
    sizes.sort_unstable();
    let mut report = PoolReport {
        trips: trips.len(),
        min_per_bin: sizes[0],
        median_per_bin: sizes[sizes.len() / 2],
        thin_bins: (0..bins.len())
            .filter(|&b| bins[b].len() < THIN_BIN)
            .map(bin_name)
            .collect(),
        borrowed: Vec::new(),
    };
    let filled = bins.clone();
    for (b, bin) in bins.iter_mut().enumerate() {
        if !bin.is_empty() {
            continue;
        }
        let (kind, hh) = (b / HALF_HOURS, b % HALF_HOURS);
        let source = (1..HALF_HOURS).find_map(|d| {
            [hh + d, hh + HALF_HOURS - d]
                .into_iter()
                .map(|h| kind * HALF_HOURS + h % HALF_HOURS)
                .find(|&s| !filled[s].is_empty())
        });
        if let Some(s) = source {
            *bin = filled[s].clone();
            report
                .borrowed
                .push(format!("{} <- {}", bin_name(b), bin_name(s)));
        }
    }
    (bins, report)
}

/// The land and area test of kernel-moved ends.
pub struct Landing<'a> {
    /// The service grid (ends must fall inside it).
    pub grid: &'a ServiceGrid,
    /// Per cell: whether vehicles may go there (inside a taxi zone).
    pub land: &'a [bool],
}

impl Landing<'_> {
    fn moved(&self, p: Vec2, sigma: f32, rng: &mut ChaCha8Rng) -> Vec2 {
        if sigma <= 0.0 {
            return p;
        }
        let normal = Normal::new(0.0f32, sigma).expect("a finite non-negative sigma");
        for _ in 0..8 {
            let q = p + Vec2::new(normal.sample(rng), normal.sample(rng));
            if self
                .grid
                .cell_of(q)
                .is_some_and(|c| self.land.get(c as usize).copied().unwrap_or(false))
            {
                return q;
            }
        }
        p
    }
}

/// Per-minute request counts at `scale` × the volume pool's hour-of-week rate; calls
/// `emit(second)` for every request, in time order.
fn volume(
    pool: &DemandPool,
    start: NaiveDateTime,
    end_s: SimSeconds,
    scale: f64,
    rng: &mut ChaCha8Rng,
    mut emit: impl FnMut(usize, SimSeconds, &mut ChaCha8Rng),
) {
    let mut counts = [0usize; 168];
    for t in &pool.trips {
        if t.request_s >= pool.from_s && t.request_s < pool.to_s {
            counts[hour_of_week(start, t.request_s)] += 1;
        }
    }
    // How many hours of each hour-of-week the pool's span covers.
    let mut occurrences = [0u32; 168];
    let mut h = pool.from_s.div_euclid(3600) * 3600;
    while h < pool.to_s {
        occurrences[hour_of_week(start, h)] += 1;
        h += 3600;
    }
    let mut minute = 0;
    while minute < end_s {
        let bin = hour_of_week(start, minute);
        if counts[bin] > 0 && occurrences[bin] > 0 {
            let per_minute = scale * counts[bin] as f64 / occurrences[bin] as f64 / 60.0;
            let n = Poisson::new(per_minute).expect("positive rate").sample(rng) as usize;
            let mut times: Vec<SimSeconds> =
                (0..n).map(|_| minute + rng.random_range(0..60)).collect();
            times.sort_unstable();
            for t in times.into_iter().filter(|t| *t < end_s) {
                emit(bin, t, rng);
            }
        }
        minute += 60;
    }
}

/// A request copying `src`'s recorded ride, made at `t` between the moved ends.
fn copy_of(src: &Trip, id: u64, t: SimSeconds, origin: Vec2, dest: Vec2) -> Trip {
    Trip {
        id,
        request_s: t,
        origin,
        dest,
        duration_s: src.duration_s,
        distance_m: src.distance_m,
    }
}

/// Requests in `[0, end_s)` by the `pooled` resampler: volume from `pool`, trips from
/// `od` (binned by [`pool_bin`]), ends moved by a kernel of `sigma_m` onto land.
#[allow(clippy::too_many_arguments)]
pub fn resample_pooled(
    pool: &DemandPool,
    od: &[Trip],
    start: NaiveDateTime,
    end_s: SimSeconds,
    scale: f64,
    landing: &Landing<'_>,
    sigma_m: f32,
    rng: &mut ChaCha8Rng,
) -> (Vec<Trip>, PoolReport) {
    let (bins, report) = pool_bins(od, start);
    let mut out = Vec::new();
    volume(pool, start, end_s, scale, rng, |_, t, rng| {
        let candidates = &bins[pool_bin(start, t)];
        if candidates.is_empty() {
            return;
        }
        let src = &od[candidates[rng.random_range(0..candidates.len())]];
        let origin = landing.moved(src.origin, sigma_m, rng);
        let dest = landing.moved(src.dest, sigma_m, rng);
        out.push(copy_of(src, out.len() as u64, t, origin, dest));
    });
    (out, report)
}

/// Requests in `[0, end_s)` by the `hour_of_week` resampler: copies of the pool's own
/// trips of the same hour of the week, ends jittered uniformly within their cell.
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
    let jitter = |p: Vec2, rng: &mut ChaCha8Rng| match grid.col_row(p) {
        Some((c, r)) => {
            grid.min
                + (Vec2::new(c as f32, r as f32) + Vec2::new(rng.random(), rng.random()))
                    * grid.cell_size()
        }
        None => p,
    };
    let mut out = Vec::new();
    volume(pool, start, end_s, scale, rng, |bin, t, rng| {
        let candidates = &bins[bin];
        let src = candidates[rng.random_range(0..candidates.len())];
        let origin = jitter(src.origin, rng);
        let dest = jitter(src.dest, rng);
        out.push(copy_of(src, out.len() as u64, t, origin, dest));
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SimRng;

    fn monday() -> NaiveDateTime {
        NaiveDateTime::parse_from_str("2016-06-06T04:00:00", "%Y-%m-%dT%H:%M:%S").unwrap()
    }

    fn two_day_pool() -> DemandPool {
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
        DemandPool {
            trips,
            from_s: 0,
            to_s: 2 * 86_400,
            od: Vec::new(),
        }
    }

    #[test]
    fn scaled_volume_follows_the_pool_rate() {
        let grid = ServiceGrid::covering(Vec2::ZERO, Vec2::splat(3000.0), 150.0);
        let pool = two_day_pool();
        let mut rng = SimRng::new(1).stream("demand.resample");
        let out = resample(&pool, monday(), 2 * 3600, 100.0, &grid, &mut rng);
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
            monday(),
            2 * 3600,
            100.0,
            &grid,
            &mut SimRng::new(1).stream("demand.resample"),
        );
        assert_eq!(out, again);
    }

    #[test]
    fn pooled_keeps_the_volume_draws_from_the_pool_and_lands_on_land() {
        let grid = ServiceGrid::covering(Vec2::ZERO, Vec2::splat(3000.0), 150.0);
        // Land: only the western half.
        let land: Vec<bool> = (0..grid.len() as u32)
            .map(|c| grid.center(c).x < 1500.0)
            .collect();
        let pool = two_day_pool();
        // The od pool: one trip at 4:10 a.m. on a Tuesday (a weekday, same bin as Monday's).
        let od = vec![Trip {
            id: 9,
            request_s: 86_400 + 600,
            origin: Vec2::new(700.0, 700.0),
            dest: Vec2::new(1400.0, 2500.0),
            duration_s: 321.0,
            distance_m: 1234.0,
        }];
        let landing = Landing {
            grid: &grid,
            land: &land,
        };
        let run = |seed| {
            let mut rng = SimRng::new(seed).stream("demand.resample");
            resample_pooled(
                &pool,
                &od,
                monday(),
                2 * 3600,
                100.0,
                &landing,
                300.0,
                &mut rng,
            )
        };
        let (out, report) = run(1);
        let first = out.iter().filter(|t| t.request_s < 3600).count();
        assert!((800..1200).contains(&first), "{first}");
        assert!(out.iter().all(|t| t.duration_s == 321.0));
        // Every end on land (the kernel redraws, else keeps the land point).
        assert!(out.iter().all(|t| {
            let c = grid.cell_of(t.dest).unwrap() as usize;
            land[c] && grid.cell_of(t.origin).is_some()
        }));
        // Moved: ends spread around the source point with about sigma per axis.
        let sd = (out
            .iter()
            .map(|t| (t.origin.y - 700.0).powi(2))
            .sum::<f32>()
            / out.len() as f32)
            .sqrt();
        assert!((250.0..350.0).contains(&sd), "{sd}");
        // The 5-6 a.m. bins were empty in the od pool: they borrowed and say so.
        assert!(
            report
                .borrowed
                .iter()
                .any(|b| b.starts_with("weekday 05:00"))
        );
        assert_eq!(report.min_per_bin, 0);
        assert_eq!(run(1), (out, report));
    }

    #[test]
    fn day_types_follow_the_4am_day() {
        let m = monday();
        // Saturday 2 a.m. belongs to Friday's day (a weekday).
        let sat_2am = 4 * 86_400 + 22 * 3600;
        assert_eq!(pool_bin(m, sat_2am) / HALF_HOURS, 0);
        assert_eq!(pool_bin(m, 5 * 86_400) / HALF_HOURS, 1);
        assert_eq!(pool_bin(m, 6 * 86_400 + 3600) / HALF_HOURS, 2);
        assert_eq!(pool_bin(m, 30 * 60) % HALF_HOURS, 9);
    }
}
