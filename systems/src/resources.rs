//! Resources the stages share: run settings, lookup tables, the request feed, and the
//! fault slot through which a stage stops the run with an error.

use bevy_ecs::prelude::*;
use glam::Vec2;
use movi_engine::EngineError;
use movi_engine::config::{SimConfig, VehicleStateKind};
use movi_engine::geo::Projection;
use movi_engine::grid::{RegionGrid, ServiceGrid};
use movi_engine::movement::Router;
use movi_engine::road::Route;
use movi_engine::spatial::BucketIndex;
use movi_engine::trips::Trip;
use std::sync::{Arc, OnceLock};

/// The run's configuration and the values derived from it once.
#[derive(Resource, Debug, Clone)]
pub struct Settings {
    /// The resolved configuration.
    pub config: SimConfig,
    /// Largest vehicle-to-pickup distance, metres.
    pub max_pickup_m: f32,
    /// Longest pickup ETA, seconds, if limited.
    pub max_pickup_eta_s: Option<f64>,
    /// Vehicle states that may be matched.
    pub matchable: Vec<VehicleStateKind>,
}

impl Settings {
    /// Derives settings from a validated configuration.
    pub fn new(config: &SimConfig) -> Self {
        Settings {
            config: config.clone(),
            max_pickup_m: config.matching.max_pickup_km * 1000.0,
            max_pickup_eta_s: config.matching.max_pickup_eta_min.map(|m| m as f64 * 60.0),
            matchable: config.matching.matchable.clone(),
        }
    }
}

/// How legs are routed: the road network or straight lines (`movement.model`).
#[derive(Resource, Debug, Clone)]
pub struct Routing(pub Arc<Router>);

/// The service grid, its regions and the projection.
#[derive(Resource, Debug, Clone, Copy)]
pub struct Space {
    /// The 150 m grid.
    pub grid: ServiceGrid,
    /// Dispatch regions.
    pub regions: RegionGrid,
    /// Local projection (for lon/lat outputs).
    pub projection: Projection,
}

/// Vehicle entities by id (index = id).
#[derive(Resource, Debug, Clone, Default)]
pub struct VehicleEntities(pub Vec<Entity>);

/// The requests LoadRequests loaded this tick, which Match takes: a request waits only for
/// the Match of the tick it arrives in (it is matched or rejected there), so these are all
/// the waiting requests.
#[derive(Resource, Debug, Default)]
pub struct NewRequests(pub Vec<Trip>);

/// The requests still to be loaded, in replay order.
#[derive(Resource, Debug, Clone, Default)]
pub struct TripFeed {
    /// All trips of the run.
    pub trips: Vec<Trip>,
    /// Index of the next trip to load.
    pub cursor: usize,
}

/// The matching stage's nearest-vehicle index, kept between ticks: each tick Match
/// moves in it only the vehicles whose state changed (from the [`VehicleStateChanged`]
/// messages, which say where the vehicle is) and the matchable vehicles that moved (an
/// idle vehicle waits where it is, so most vehicles do not), which Move lists as it moves
/// them ([`MatchIndex::moved_to`]). Rebuilding it every tick had grown faster than the
/// fleet (a random bucket write per vehicle: 14.5× from 1× to 10× the paper's New York).
/// Its answers do not depend on what order points went in (ties go to the smaller id), so
/// the kept index answers as a rebuilt one would; a snapshot does not store it (a restored
/// simulation's first Match puts the fleet in).
///
/// [`VehicleStateChanged`]: movi_engine::events::VehicleStateChanged
#[derive(Resource, Debug, Clone)]
pub struct MatchIndex {
    index: BucketIndex,
    /// Where each vehicle (by id) is in the index, if it is.
    held: Vec<Option<Vec2>>,
    /// Where Move left the vehicles it moved without their stopping, in its order, since
    /// the last Match: every matchable one (cruising to a dispatch target), and the others
    /// too when it moved them all.
    moved: Vec<(u32, Vec2)>,
    /// Whether the fleet has been put in (by the first Match of a built or restored
    /// simulation); after that Match follows the vehicles' state changes.
    synced: bool,
}

impl MatchIndex {
    /// An index holding none of a fleet of `fleet` vehicles (ids `0..fleet`).
    pub fn new(index: BucketIndex, fleet: usize) -> Self {
        assert!(index.is_empty(), "a new match index starts empty");
        Self {
            index,
            held: vec![None; fleet],
            moved: Vec::new(),
            synced: false,
        }
    }

    /// Whether the fleet has been put in ([`MatchIndex::set`] for every vehicle, then
    /// [`MatchIndex::mark_synced`]).
    pub fn synced(&self) -> bool {
        self.synced
    }

    /// Marks the fleet put in, forgetting what Move listed before (the fleet as it is now
    /// holds it).
    pub fn mark_synced(&mut self) {
        self.synced = true;
        self.moved.clear();
    }

    /// Move left vehicle `id`, still moving, at `at` (every matchable vehicle that moves
    /// is listed; others may be, and are skipped: the index does not hold them).
    pub fn moved_to(&mut self, id: u32, at: Vec2) {
        self.moved.push((id, at));
    }

    /// Puts the vehicles Move listed where it left them — those the index holds: after
    /// Move, a vehicle can only have changed state by an order, whose message Match follows
    /// first, and one not matchable (no longer, or never: Move lists them all when every
    /// position is read) stays out — and forgets the list. The moving matchable vehicles
    /// are all in it: every other matchable vehicle waits where its last state change put
    /// it.
    pub fn follow_moved(&mut self) {
        let mut moved = std::mem::take(&mut self.moved);
        for &(id, at) in &moved {
            if self.held[id as usize].is_some() {
                self.set(id, Some(at));
            }
        }
        moved.clear();
        self.moved = moved;
    }

    /// Puts vehicle `id` at `at` in the index, or takes it out (`None`: not matchable).
    pub fn set(&mut self, id: u32, at: Option<Vec2>) {
        let i = id as usize;
        if self.held[i] == at {
            return;
        }
        if let Some(old) = self.held[i] {
            let was = self.index.remove(id, old);
            debug_assert!(was, "vehicle {id} was held at {old}");
        }
        if let Some(p) = at {
            self.index.insert(id, p);
        }
        self.held[i] = at;
    }

    /// Where the index holds vehicle `id`, if it does.
    pub fn held(&self, id: u32) -> Option<Vec2> {
        self.held[id as usize]
    }

    /// The index.
    pub fn index(&self) -> &BucketIndex {
        &self.index
    }
}

/// Ride routes computed ahead, off the main thread. When Match assigns a vehicle, the
/// ride it will start at the pickup is already known (the trip's origin to its
/// destination), so its route is searched on rayon's pool while the main thread goes on
/// with the tick; Move takes it when the vehicle boards, or computes it then if it is not
/// done. Routes are pure functions of their ends, so this is a cache: what it holds never
/// changes a result (a snapshot does not store it, and a restored run computes its rides
/// when they start).
#[derive(Resource, Debug, Default)]
pub struct RideRoutes(pub Vec<Option<PendingRide>>);

/// A route searched on the pool: empty until its job (or whoever needs it first) fills it.
pub type RouteSlot = Arc<OnceLock<Route>>;

/// The ride route of a vehicle going to a pickup, by vehicle id in [`RideRoutes`].
#[derive(Debug, Clone)]
pub struct PendingRide {
    /// The pickup (the trip's origin).
    pub from: Vec2,
    /// The trip's destination.
    pub to: Vec2,
    /// Filled by the pool (or by whoever needs it first).
    pub route: RouteSlot,
}

impl RideRoutes {
    /// Starts the searches of `rides` (`(vehicle id, from, to)`) on rayon's pool, one job
    /// for all of them; a vehicle's earlier entry is replaced. A pool of one thread starts
    /// nothing: a job spawned from its only thread (the CLI's main thread is one of the
    /// pool's) would wait until that thread blocks, which it never does, so Move computes
    /// those rides itself. Nor do straight-line routes (two points: not worth a job).
    pub fn start(&mut self, router: &Arc<Router>, rides: &[(u32, Vec2, Vec2)]) {
        if rides.is_empty()
            || rayon::current_num_threads() < 2
            || matches!(**router, Router::Straight(_))
        {
            return;
        }
        let mut jobs = Vec::with_capacity(rides.len());
        for &(vehicle, from, to) in rides {
            let route = Arc::new(OnceLock::new());
            jobs.push((from, to, Arc::downgrade(&route)));
            let v = vehicle as usize;
            if v >= self.0.len() {
                self.0.resize(v + 1, None);
            }
            self.0[v] = Some(PendingRide { from, to, route });
        }
        let router = router.clone();
        // The job holds its slots weakly: a ride Move has already taken (computed there,
        // the job not having run) is skipped, and its route is not kept alive by a job
        // still queued — as jobs spawned from a pool thread whose siblings are all busy
        // (a sweep running one point per thread) are, until that thread is free.
        rayon::spawn(move || {
            use rayon::prelude::*;
            jobs.par_iter().for_each(|(from, to, slot)| {
                if let Some(route) = slot.upgrade() {
                    route.get_or_init(|| router.route(*from, *to));
                }
            });
        });
    }

    /// The slot of `vehicle`'s ride if one was started for exactly these ends, taken out
    /// of the cache (it may still be empty: its job not run yet, or running); `None`
    /// otherwise.
    pub fn take(&mut self, vehicle: u32, from: Vec2, to: Vec2) -> Option<RouteSlot> {
        let ride = self.0.get_mut(vehicle as usize)?.take()?;
        (ride.from == from && ride.to == to).then_some(ride.route)
    }
}

/// An error raised inside a stage; the runner stops at the end of the tick and returns it.
#[derive(Resource, Debug, Default)]
pub struct RunFault(pub Option<EngineError>);

impl RunFault {
    /// Records the first error (later ones are usually consequences of it).
    pub fn raise(&mut self, e: EngineError) {
        if self.0.is_none() {
            self.0 = Some(e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use movi_engine::config::{MovementConfig, SyntheticConfig};
    use movi_engine::movement::StraightLine;
    use movi_engine::synthetic::SyntheticCity;

    /// A sweep runs one point per pool thread, so a job spawned by one point can wait in
    /// its thread's queue until the point ends: it must not keep the point's rides alive
    /// meanwhile (it held them strongly once: a point's ride routes stayed in memory until
    /// it finished; a two-point paper-scale sweep on two threads peaked at 804 MB, against
    /// 581 MB once the job held them weakly).
    #[test]
    fn a_queued_job_does_not_hold_the_rides_it_would_compute() {
        let (net, _) = SyntheticCity::new(&SyntheticConfig::default())
            .road_network()
            .unwrap();
        let router = Arc::new(Router::Road(Arc::new(net)));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        // Occupy one of the two threads until the end, as another sweep point would.
        let (started_tx, started_rx) = std::sync::mpsc::channel::<()>();
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        pool.spawn(move || {
            started_tx.send(()).unwrap();
            release_rx.recv().ok();
        });
        started_rx.recv().unwrap();
        let (a, b) = (Vec2::new(500.0, 800.0), Vec2::new(2300.0, 9400.0));
        pool.install(|| {
            let mut rides = RideRoutes::default();
            rides.start(&router, &[(3, a, b)]);
            assert!(rides.take(3, b, a).is_none(), "other ends: not this ride");
            rides.start(&router, &[(3, a, b)]);
            let slot = rides.take(3, a, b).expect("started for these ends");
            // The job is queued on this thread (the other is busy): it holds the slot
            // weakly, so this is the only handle and the route moves out without a copy.
            assert_eq!(Arc::strong_count(&slot), 1);
            slot.get_or_init(|| router.route(a, b));
            let route = Arc::try_unwrap(slot).unwrap().into_inner().unwrap();
            assert!((route.distance_m - router.route(a, b).distance_m).abs() < 1e-3);
        });
        release_tx.send(()).unwrap();
        // Straight lines: nothing is started.
        let straight = Arc::new(Router::Straight(StraightLine::of(
            &MovementConfig::default(),
        )));
        pool.install(|| {
            let mut rides = RideRoutes::default();
            rides.start(&straight, &[(3, a, b)]);
            assert!(rides.take(3, a, b).is_none());
        });
    }

    /// The kept index answers every query as one rebuilt from the current positions
    /// would, through vehicles that move, leave and come back (and leave twice).
    #[test]
    fn the_kept_match_index_answers_as_a_rebuilt_one() {
        use rand::{Rng, SeedableRng};
        let (min, max) = (Vec2::ZERO, Vec2::splat(3_000.0));
        let mut kept = MatchIndex::new(BucketIndex::new(min, max, 250.0), 300);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut at: Vec<Option<Vec2>> = vec![None; 300];
        for _ in 0..40 {
            for (id, a) in at.iter_mut().enumerate() {
                let r: f64 = rng.random();
                if r < 0.2 {
                    *a = None;
                } else if r < 0.4 || a.is_none() {
                    // Points on bucket edges and outside the grid too.
                    let mut p = Vec2::new(
                        rng.random_range(-200.0..3_200.0),
                        rng.random_range(-200.0..3_200.0),
                    );
                    if rng.random::<f64>() < 0.2 {
                        p = (p / 250.0).round() * 250.0;
                    }
                    *a = Some(p);
                }
                kept.set(id as u32, *a);
                if rng.random::<f64>() < 0.05 {
                    kept.set(id as u32, None);
                    kept.set(id as u32, *a);
                }
            }
            let mut rebuilt = BucketIndex::new(min, max, 250.0);
            for (id, a) in at.iter().enumerate() {
                if let Some(p) = a {
                    rebuilt.insert(id as u32, *p);
                }
            }
            assert_eq!(kept.index().len(), rebuilt.len());
            for _ in 0..50 {
                let q = Vec2::new(
                    rng.random_range(-100.0..3_100.0),
                    rng.random_range(-100.0..3_100.0),
                );
                let r = rng.random_range(10.0..2_000.0);
                assert_eq!(
                    kept.index().nearest_point_within(q, r),
                    rebuilt.nearest_point_within(q, r),
                    "query {q} radius {r}"
                );
            }
        }
    }

    /// The vehicles Move listed go where it left them if the index still holds them, and
    /// nowhere if not; syncing forgets the list.
    #[test]
    fn moved_vehicles_go_where_move_left_them_if_still_held() {
        let (min, max) = (Vec2::ZERO, Vec2::splat(3_000.0));
        let mut index = MatchIndex::new(BucketIndex::new(min, max, 250.0), 4);
        let (a, b) = (Vec2::new(100.0, 100.0), Vec2::new(2_000.0, 900.0));
        index.set(0, Some(a));
        index.set(1, Some(a));
        index.moved_to(0, b);
        index.moved_to(2, b);
        // Vehicle 1 moved too but left the index (an order made it unmatchable) first.
        index.moved_to(1, b);
        index.set(1, None);
        index.follow_moved();
        assert_eq!(index.held(0), Some(b));
        assert_eq!((index.held(1), index.held(2)), (None, None));
        assert_eq!(index.index().len(), 1);
        assert_eq!(index.index().nearest_within(b, 10.0), Some((0, 0.0)));
        // The list was forgotten: following it again changes nothing.
        index.set(0, Some(a));
        index.follow_moved();
        assert_eq!(index.held(0), Some(a));
        index.moved_to(0, b);
        assert!(!index.synced());
        index.mark_synced();
        assert!(index.synced());
        index.follow_moved();
        assert_eq!(index.held(0), Some(a), "syncing forgets what Move listed");
    }
}
