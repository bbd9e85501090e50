//! The built-in synthetic city: a Manhattan-like street grid and a day of taxi demand,
//! generated from a seed with no data files.
//!
//! # Roads
//! `avenues` north–south avenues `avenue_spacing_m` apart cross `streets` east–west streets
//! `street_spacing_m` apart (defaults 14 × 155, 280 m × 140 m: a 3.6 km × 21.6 km island, Manhattan's size).
//! Every `arterial_every_avenues`-th avenue and `arterial_every_streets`-th street, and the
//! four edges, are two-way arterials at `arterial_speed_kmh`; the others are one-way,
//! alternating direction, at `local_speed_kmh`.
//!
//! # Demand
//! Requests arrive as a Poisson process whose hourly rate follows a city's rhythm: a trough
//! at 4–5 a.m., a morning rise, a broad midday, an evening peak around 7 p.m.; Fridays run
//! late; weekends start slowly and keep going into the night. `weekday_requests` fixes an
//! average weekday's total (default 40 000). Trip ends come from `hotspots` Gaussian
//! hotspots (business, residential and night-life kinds whose pull changes with the hour:
//! residential origins and business destinations in the morning, the reverse in the
//! evening; offices and night-life in the south, homes spread north) with probability
//! `hotspot_share`, otherwise uniformly. Most destinations are
//! drawn as a log-normal displacement from the origin (median `median_trip_km`, σ = 0.65),
//! which gives a realistic trip-length distribution; the rest go to a hotspot. Ride
//! durations are the street-grid distance at a congestion-dependent speed, with
//! log-normal noise and a fixed stop overhead.
//!
//! The layout (hotspot places, sizes, kinds) comes from `layout_seed`, and the requests
//! from the run's seed: two seeds are two days in the same city, and a seed fixes the
//! requests whatever the policy (common random numbers).

use crate::clock::{Calendar, SimSeconds};
use crate::config::SyntheticConfig;
use crate::error::Result;
use crate::geo::Projection;
use crate::rng::SimRng;
use crate::road::{NetworkReport, RoadEdge, RoadNetwork, RoadNode};
use crate::travel_time::{CongestedRoadTimes, interpolate_hourly};
use crate::trips::Trip;
use chrono::{Datelike, Duration, NaiveDateTime};
use glam::Vec2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, LogNormal, Normal, Poisson};

/// Relative request rate per hour of a Monday–Thursday.
const WEEKDAY_RHYTHM: [f32; 24] = [
    0.55, 0.36, 0.25, 0.17, 0.13, 0.18, 0.42, 0.80, 1.00, 1.00, 0.95, 0.95, 1.00, 1.00, 1.05, 1.05,
    1.00, 1.12, 1.38, 1.48, 1.32, 1.22, 1.12, 0.85,
];
/// Relative request rate per hour of a Saturday.
const SATURDAY_RHYTHM: [f32; 24] = [
    1.05, 0.92, 0.75, 0.55, 0.32, 0.20, 0.22, 0.32, 0.48, 0.68, 0.85, 0.95, 1.00, 1.00, 1.00, 1.00,
    1.00, 1.05, 1.15, 1.22, 1.12, 1.08, 1.12, 1.15,
];
/// Relative request rate per hour of a Sunday.
const SUNDAY_RHYTHM: [f32; 24] = [
    1.10, 0.98, 0.80, 0.60, 0.35, 0.20, 0.20, 0.28, 0.42, 0.62, 0.80, 0.90, 0.95, 0.95, 0.92, 0.90,
    0.90, 0.92, 0.95, 0.92, 0.82, 0.72, 0.62, 0.48,
];
/// Travel-time multiplier over free flow per hour of day.
const CONGESTION: [f32; 24] = [
    1.00, 0.95, 0.92, 0.90, 0.90, 0.95, 1.15, 1.45, 1.60, 1.55, 1.45, 1.40, 1.40, 1.40, 1.45, 1.55,
    1.65, 1.70, 1.60, 1.45, 1.30, 1.20, 1.12, 1.05,
];
/// Mean free-flow driving speed of a ride, km/h, before congestion.
const RIDE_FREE_FLOW_KMH: f32 = 30.0;
/// Fixed overhead of a ride (boarding, paying), seconds.
const RIDE_OVERHEAD_S: f32 = 45.0;
/// Shortest straight-line trip generated, metres.
const MIN_TRIP_M: f32 = 250.0;

/// What a hotspot is, which sets how its pull changes through the day.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HotspotKind {
    /// Offices: destinations in the morning, origins in the evening.
    Business,
    /// Homes: origins in the morning, destinations in the evening and at night.
    Residential,
    /// Bars and theatres: evening destinations, late-night origins.
    Nightlife,
}

/// A Gaussian concentration of trip ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hotspot {
    /// Centre, local metres.
    pub center: Vec2,
    /// Standard deviation, metres.
    pub sigma_m: f32,
    /// Base weight.
    pub weight: f32,
    /// Kind.
    pub kind: HotspotKind,
}

impl Hotspot {
    fn pull(&self, hour: f32, as_origin: bool) -> f32 {
        let morning = (7.0..10.5).contains(&hour);
        let evening = (16.0..20.5).contains(&hour);
        let late = !(3.0..21.0).contains(&hour);
        let m = match (self.kind, as_origin) {
            (HotspotKind::Business, true) if evening => 2.2,
            (HotspotKind::Business, true) if morning => 0.4,
            (HotspotKind::Business, false) if morning => 2.4,
            (HotspotKind::Business, false) if evening || late => 0.5,
            (HotspotKind::Residential, true) if morning => 2.2,
            (HotspotKind::Residential, true) if evening => 0.6,
            (HotspotKind::Residential, false) if evening || late => 1.8,
            (HotspotKind::Residential, false) if morning => 0.5,
            (HotspotKind::Nightlife, true) if late => 3.0,
            (HotspotKind::Nightlife, false) if hour >= 18.0 => 2.2,
            (HotspotKind::Nightlife, _) => 0.5,
            _ => 1.0,
        };
        self.weight * m
    }
}

/// Distributions every generated trip draws from, built once per batch of trips.
struct TripDistributions {
    length: LogNormal<f32>,
    noise: LogNormal<f32>,
}

/// The synthetic city: its layout and its generators.
#[derive(Debug, Clone)]
pub struct SyntheticCity {
    /// The parameters it was built from.
    pub config: SyntheticConfig,
    /// Projection for lon/lat outputs (origin at the south-west corner).
    pub projection: Projection,
    /// West–east extent, metres.
    pub width_m: f32,
    /// South–north extent, metres.
    pub height_m: f32,
    /// The hotspots.
    pub hotspots: Vec<Hotspot>,
}

impl SyntheticCity {
    /// Lays out the city from `config.layout_seed`.
    pub fn new(config: &SyntheticConfig) -> Self {
        let width_m = (config.avenues - 1) as f32 * config.avenue_spacing_m;
        let height_m = (config.streets - 1) as f32 * config.street_spacing_m;
        let mut rng = SimRng::new(config.layout_seed).stream("synthetic.layout");
        let kinds = [
            HotspotKind::Business,
            HotspotKind::Residential,
            HotspotKind::Business,
            HotspotKind::Residential,
            HotspotKind::Nightlife,
            HotspotKind::Residential,
            HotspotKind::Business,
            HotspotKind::Residential,
        ];
        // Offices and night-life cluster in the south (downtown, midtown); homes spread
        // over the north: the evening exodus strands vehicles far from the next requests.
        let hotspots = (0..config.hotspots as usize)
            .map(|i| {
                let kind = kinds[i % kinds.len()];
                let band = match kind {
                    HotspotKind::Business => 0.05..0.45,
                    HotspotKind::Nightlife => 0.10..0.50,
                    HotspotKind::Residential => 0.35..0.95,
                };
                Hotspot {
                    center: Vec2::new(
                        width_m * rng.random_range(0.15..0.85),
                        height_m * rng.random_range(band),
                    ),
                    sigma_m: rng.random_range(250.0..700.0),
                    weight: rng.random_range(0.5..1.5),
                    kind,
                }
            })
            .collect();
        SyntheticCity {
            config: config.clone(),
            projection: Projection::new(config.origin_lon, config.origin_lat),
            width_m,
            height_m,
            hotspots,
        }
    }

    /// The street grid as a road network.
    pub fn road_network(&self) -> Result<(RoadNetwork, NetworkReport)> {
        let c = &self.config;
        let (na, ns) = (c.avenues, c.streets);
        let id = |a: u32, s: u32| s * na + a;
        let mut nodes = Vec::with_capacity((na * ns) as usize);
        for s in 0..ns {
            for a in 0..na {
                nodes.push(RoadNode {
                    pos: Vec2::new(a as f32 * c.avenue_spacing_m, s as f32 * c.street_spacing_m),
                    source_id: id(a, s) as i64,
                });
            }
        }
        let local = c.local_speed_kmh / 3.6;
        let arterial = c.arterial_speed_kmh / 3.6;
        let mut edges = Vec::new();
        let mut link = |from: u32, to: u32, len: f32, speed: f32, both: bool| {
            let e = RoadEdge {
                length_m: len,
                time_s: len / speed,
            };
            edges.push((from, to, e));
            if both {
                edges.push((to, from, e));
            }
        };
        for a in 0..na {
            let two_way = a % c.arterial_every_avenues == 0 || a == na - 1;
            let speed = if two_way { arterial } else { local };
            for s in 0..ns - 1 {
                let (lo, hi) = (id(a, s), id(a, s + 1));
                let (from, to) = if a % 2 == 1 { (lo, hi) } else { (hi, lo) };
                link(from, to, c.street_spacing_m, speed, two_way);
            }
        }
        for s in 0..ns {
            let two_way = s % c.arterial_every_streets == 0 || s == ns - 1;
            let speed = if two_way { arterial } else { local };
            for a in 0..na - 1 {
                let (lo, hi) = (id(a, s), id(a + 1, s));
                let (from, to) = if s % 2 == 1 { (lo, hi) } else { (hi, lo) };
                link(from, to, c.avenue_spacing_m, speed, two_way);
            }
        }
        RoadNetwork::from_parts(nodes, edges)
    }

    /// The congestion profile for empty legs (the same one shapes ride durations).
    pub fn congestion(&self) -> CongestedRoadTimes {
        CongestedRoadTimes {
            hourly_factor: CONGESTION,
        }
    }

    /// Expected requests per hour at an instant.
    pub fn rate_per_hour(&self, cal: Calendar, friday: bool) -> f32 {
        let weekday_total: f32 = WEEKDAY_RHYTHM.iter().sum();
        let scale = self.config.weekday_requests / weekday_total;
        let rhythm = match cal.weekday {
            5 => &SATURDAY_RHYTHM,
            6 => &SUNDAY_RHYTHM,
            _ => &WEEKDAY_RHYTHM,
        };
        let boost = if friday && cal.hour >= 19.0 { 1.2 } else { 1.0 };
        interpolate_hourly(rhythm, cal.hour) * scale * boost
    }

    fn inside(&self, p: Vec2) -> bool {
        p.x >= 0.0 && p.y >= 0.0 && p.x <= self.width_m && p.y <= self.height_m
    }

    fn clamp(&self, p: Vec2) -> Vec2 {
        p.clamp(Vec2::ZERO, Vec2::new(self.width_m, self.height_m))
    }

    fn uniform_point(&self, rng: &mut ChaCha8Rng) -> Vec2 {
        Vec2::new(
            rng.random_range(0.0..self.width_m),
            rng.random_range(0.0..self.height_m),
        )
    }

    fn hotspot_point(&self, hour: f32, as_origin: bool, rng: &mut ChaCha8Rng) -> Vec2 {
        // The pulls are computed twice rather than collected: a vector per trip end was a
        // tenth of generating the history (the values, and so the draws, are the same).
        let total: f32 = self.hotspots.iter().map(|h| h.pull(hour, as_origin)).sum();
        let mut pick = rng.random_range(0.0..total);
        let mut chosen = self.hotspots[self.hotspots.len() - 1];
        for h in &self.hotspots {
            let w = h.pull(hour, as_origin);
            if pick < w {
                chosen = *h;
                break;
            }
            pick -= w;
        }
        let n = Normal::new(0.0f32, chosen.sigma_m).expect("sigma is positive");
        for _ in 0..16 {
            let p = chosen.center + Vec2::new(n.sample(rng), n.sample(rng));
            if self.inside(p) {
                return p;
            }
        }
        self.clamp(chosen.center)
    }

    fn trip_end(&self, hour: f32, as_origin: bool, rng: &mut ChaCha8Rng) -> Vec2 {
        if !self.hotspots.is_empty() && rng.random::<f32>() < self.config.hotspot_share {
            self.hotspot_point(hour, as_origin, rng)
        } else {
            self.uniform_point(rng)
        }
    }

    /// The trip-length and ride-time noise distributions (the same for every trip).
    fn trip_distributions(&self) -> TripDistributions {
        TripDistributions {
            length: LogNormal::new((self.config.median_trip_km * 1000.0).ln(), 0.65)
                .expect("median is positive"),
            noise: LogNormal::new(0.0, 0.25).expect("valid"),
        }
    }

    /// One trip requested at `request_s` with calendar `cal`.
    fn trip(
        &self,
        id: u64,
        request_s: SimSeconds,
        cal: Calendar,
        dist: &TripDistributions,
        rng: &mut ChaCha8Rng,
    ) -> Trip {
        let hour = cal.hour;
        let origin = self.trip_end(hour, true, rng);
        let length = &dist.length;
        let mut dest = origin;
        for _ in 0..32 {
            let candidate = if rng.random::<f32>() < 0.3 {
                self.trip_end(hour, false, rng)
            } else {
                let r: f32 = length.sample(rng);
                let a = rng.random_range(0.0..std::f32::consts::TAU);
                origin + Vec2::new(a.cos(), a.sin()) * r
            };
            if self.inside(candidate) && candidate.distance(origin) >= MIN_TRIP_M {
                dest = candidate;
                break;
            }
        }
        if dest.distance(origin) < MIN_TRIP_M {
            // Pathological parameters (a city smaller than a trip): go straight north/south.
            let dy = if origin.y + MIN_TRIP_M <= self.height_m {
                MIN_TRIP_M
            } else {
                -MIN_TRIP_M
            };
            dest = self.clamp(origin + Vec2::new(0.0, dy));
        }
        // Street-grid (L1) distance: rides follow the grid.
        let distance_m = (dest - origin).abs().element_sum();
        let speed = RIDE_FREE_FLOW_KMH / 3.6 / interpolate_hourly(&CONGESTION, hour);
        let noise: f32 = dist.noise.sample(rng);
        let duration_s = RIDE_OVERHEAD_S + distance_m / speed * noise;
        Trip {
            id,
            request_s,
            origin,
            dest,
            duration_s: duration_s.round().max(61.0),
            distance_m,
        }
    }

    /// Requests in `[from_s, to_s)` of a run starting at `start`, ids from `first_id`,
    /// drawn from `rng`, in replay order.
    pub fn generate_trips(
        &self,
        start: NaiveDateTime,
        from_s: SimSeconds,
        to_s: SimSeconds,
        first_id: u64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Trip> {
        let mut trips = Vec::new();
        self.generate_trips_into(start, (from_s, to_s), first_id, rng, &mut trips);
        trips
    }

    /// [`SyntheticCity::generate_trips`] into `trips` (cleared first; its memory reused).
    pub fn generate_trips_into(
        &self,
        start: NaiveDateTime,
        (from_s, to_s): (SimSeconds, SimSeconds),
        first_id: u64,
        rng: &mut ChaCha8Rng,
        trips: &mut Vec<Trip>,
    ) {
        // Each minute's mean count first (no random number drawn), so the trips can be
        // reserved once: grown by doubling, a week of history (2.8 M trips at paper scale)
        // touched twice its final memory, and the page faults of that were a tenth of the
        // drawing thread's time.
        let minutes: Vec<(SimSeconds, f64)> = (from_s.div_euclid(60) * 60..to_s)
            .step_by(60)
            .map(|minute| {
                let at = start + Duration::seconds(minute + 30);
                let friday = at.weekday() == chrono::Weekday::Fri;
                (
                    minute,
                    self.rate_per_hour(Calendar::of(at), friday) as f64 / 60.0,
                )
            })
            .collect();
        let expected: f64 = minutes.iter().map(|m| m.1).sum();
        trips.clear();
        trips.reserve((expected + 4.0 * expected.sqrt()) as usize + 64);
        let dist = self.trip_distributions();
        let mut id = first_id;
        for (minute, mean) in minutes {
            let n = if mean > 0.0 {
                Poisson::new(mean).expect("positive mean").sample(rng) as u64
            } else {
                0
            };
            let mut times: Vec<SimSeconds> =
                (0..n).map(|_| minute + rng.random_range(0..60)).collect();
            times.sort_unstable();
            for t in times {
                if t >= from_s && t < to_s {
                    let cal = Calendar::after(start, t);
                    trips.push(self.trip(id, t, cal, &dist, rng));
                    id += 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SyntheticConfig;

    fn start() -> NaiveDateTime {
        NaiveDateTime::parse_from_str("2016-06-06T04:00:00", "%Y-%m-%dT%H:%M:%S").unwrap()
    }

    #[test]
    fn street_grid_is_strongly_connected() {
        let city = SyntheticCity::new(&SyntheticConfig::default());
        let (net, report) = city.road_network().unwrap();
        assert_eq!(report.components, 1, "{report:?}");
        assert_eq!(net.node_count(), 14 * 155);
    }

    #[test]
    fn a_day_has_the_configured_volume_and_a_night_trough() {
        let city = SyntheticCity::new(&SyntheticConfig::default());
        let mut rng = SimRng::new(3).stream("synthetic.demand");
        let trips = city.generate_trips(start(), 0, 86_400, 0, &mut rng);
        let n = trips.len() as f32;
        assert!((n - 40_000.0).abs() < 1_500.0, "{n} trips on a Monday");
        let per_hour = |h: i64| trips.iter().filter(|t| t.request_s / 3600 == h).count() as f32;
        // Hour 0 of the run is 4-5 a.m.; hour 15 is 7-8 p.m.
        assert!(
            per_hour(15) > 5.0 * per_hour(0),
            "{} vs {}",
            per_hour(15),
            per_hour(0)
        );
        let mut lengths: Vec<f32> = trips.iter().map(|t| t.origin.distance(t.dest)).collect();
        lengths.sort_by(f32::total_cmp);
        let median = lengths[lengths.len() / 2];
        assert!(
            (1_500.0..4_000.0).contains(&median),
            "median trip {median} m"
        );
        assert!(
            trips
                .iter()
                .all(|t| t.duration_s > 60.0 && t.duration_s < 7200.0)
        );
        assert!(trips.windows(2).all(|w| w[0].request_s <= w[1].request_s));
    }

    #[test]
    fn same_seed_same_trips_other_seed_other_trips() {
        let city = SyntheticCity::new(&SyntheticConfig::default());
        let generate = |seed| {
            let mut rng = SimRng::new(seed).stream("synthetic.demand");
            city.generate_trips(start(), 0, 7_200, 0, &mut rng)
        };
        assert_eq!(generate(1), generate(1));
        assert_ne!(generate(1), generate(2));
    }
}
