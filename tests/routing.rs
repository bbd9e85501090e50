//! The contraction hierarchy against A*, the reference, on the synthetic city and the
//! shared Manhattan network: the same free-flow time on every pair (within float
//! rounding), and the same trajectory wherever the fastest path is unique — a different
//! trajectory is only allowed when its time ties A*'s.

mod common;

use common::{data, temp_dir};
use glam::Vec2;
use movi_engine::config::SimConfig;
use movi_engine::geo::{LonLatBox, Projection};
use movi_engine::ingest::clean::CleaningRules;
use movi_engine::ingest::osm::read_csv_network;
use movi_engine::prepared::{self, DateWindow, PrepareSpec};
use movi_engine::road::{CacheOutcome, RoadNetwork, Routing};
use movi_engine::synthetic::SyntheticCity;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Routes `pairs` random point pairs inside `lo..hi` both ways and returns how many
/// trajectories differed (each one a tie).
fn agree(net: &RoadNetwork, lo: Vec2, hi: Vec2, pairs: usize, seed: u64) -> usize {
    assert_eq!(net.prepare_routing(), Routing::Hierarchy);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut point = || Vec2::new(rng.random_range(lo.x..hi.x), rng.random_range(lo.y..hi.y));
    let mut differ = 0;
    for _ in 0..pairs {
        let (a, b) = (point(), point());
        let (ch, astar) = (net.route(a, b), net.route_astar(a, b));
        let (tc, ta) = (ch.time_s(), astar.time_s());
        assert!(
            (tc - ta).abs() <= 1e-3 + 1e-5 * ta,
            "{a} -> {b}: hierarchy {tc} s, A* {ta} s"
        );
        assert!(ch.cum_time_s.windows(2).all(|w| w[1] >= w[0]));
        assert_eq!(ch.points.first(), Some(&a));
        assert_eq!(ch.points.last(), Some(&b));
        if ch.points != astar.points {
            differ += 1;
        }
    }
    differ
}

#[test]
fn the_synthetic_city_routes_like_a_star() {
    let city = SyntheticCity::new(&SimConfig::default().synthetic);
    let (net, _) = city.road_network().unwrap();
    let (lo, hi) = net.bounds();
    let differ = agree(&net, lo, hi, 2000, 1);
    // A regular grid at uniform speeds ties often; the times above still agree.
    eprintln!("synthetic city: {differ} of 2000 trajectories differ, each a tie");
}

#[test]
fn manhattan_routes_like_a_star() {
    let proj = Projection::new(LonLatBox::NYC.lon_min, LonLatBox::NYC.lat_min);
    let csv = read_csv_network(&data().join("osm/manhattan.nodes.csv")).unwrap();
    let (net, _) = csv.build(&proj).unwrap();
    let (lo, hi) = net.bounds();
    let differ = agree(&net, lo, hi, 1000, 2);
    // Real streets have distinct times: ties are rare.
    assert!(
        differ <= 10,
        "{differ} of 1000 Manhattan trajectories differ"
    );
    eprintln!("manhattan: {differ} of 1000 trajectories differ, each a tie");
}

/// The same graph as a new network (nothing decided about its routing yet).
fn rebuilt(net: &RoadNetwork) -> RoadNetwork {
    let g = net.graph();
    let edges: Vec<_> = g
        .raw_edges()
        .iter()
        .map(|e| {
            (
                e.source().index() as u32,
                e.target().index() as u32,
                e.weight,
            )
        })
        .collect();
    RoadNetwork::from_parts(g.node_weights().copied().collect(), edges)
        .unwrap()
        .0
}

#[test]
fn a_prepared_scenario_caches_the_hierarchy_of_its_own_network_only() {
    let out = temp_dir("routing_cache").join("scenario");
    let day = chrono::NaiveDate::from_ymd_opt(2016, 6, 9).unwrap();
    prepared::prepare(&PrepareSpec {
        name: "test".into(),
        trips: vec![data().join("trips/yellow_tripdata_2016-06.head998.csv")],
        network: Some(data().join("osm/manhattan.nodes.csv")),
        cells: prepared::CellSpec::Degrees(prepared::PAPER_CELL_DEG),
        zones: data().join("zones/taxi_zones.geojson"),
        out: out.clone(),
        test: Some(DateWindow { from: day, to: day }),
        train: None,
        rules: CleaningRules::default(),
        seed: 1,
        region_cells: 5,
        cache: None,
        force: false,
    })
    .unwrap();
    let path = out.join(prepared::HIERARCHY_FILE);
    assert!(path.is_file());
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-09T21:05:00".into();
    c.sim.duration_min = 10;
    let scenario = prepared::load(&out, &c).unwrap();
    let network = scenario.network.as_deref().expect("a road scenario");
    assert_eq!(network.routing(), Routing::Hierarchy);
    // The network read back has the key prepare wrote: the cache is what load used.
    assert_eq!(
        rebuilt(network).use_cached_hierarchy(&path),
        CacheOutcome::Cached
    );
    // Another network's hierarchy in its place is rebuilt, never used.
    let city = SyntheticCity::new(&SimConfig::default().synthetic);
    city.road_network()
        .unwrap()
        .0
        .write_hierarchy(&path)
        .unwrap();
    let CacheOutcome::Built(Some(why)) = rebuilt(network).use_cached_hierarchy(&path) else {
        panic!("another network's hierarchy was used");
    };
    assert!(why.contains("another network"), "{why}");
    let again = prepared::load(&out, &c).unwrap();
    let network = again.network.as_deref().expect("a road scenario");
    let (lo, hi) = network.bounds();
    agree(network, lo, hi, 50, 3);
}

/// A short synthetic day on road movement (where routes can be searched ahead).
fn road_day(minutes: u32, fleet: u32) -> (SimConfig, movi_engine::scenario::Scenario) {
    let mut c = SimConfig::default();
    c.sim.duration_min = minutes;
    c.output.requests = false;
    c.fleet.size = fleet;
    c.movement.model = movi_engine::config::MovementModel::Road;
    let s = movi_engine::scenario::Scenario::synthetic(&c).unwrap();
    (c, s)
}

/// The run's summary under `policy`.
fn summary_of(
    c: &SimConfig,
    s: &movi_engine::scenario::Scenario,
    policy: Box<dyn movi_engine::policy::DispatchPolicy>,
) -> movi_engine::output::SummaryRow {
    let mut sim = movi_systems::SimulationBuilder::new(c, s)
        .policy(policy)
        .build()
        .unwrap();
    sim.run(|_| {}).unwrap();
    sim.finish().unwrap().summary
}

/// Sends every third idle vehicle to a point of its own every few ticks, and (when
/// `announce`) says so ahead ([`FleetObservation::route_ahead`]) with the right target for
/// some, a wrong one for others, for vehicles it does not order, for unknown vehicles and
/// for a non-finite target.
struct Announcer {
    announce: bool,
}

impl movi_engine::policy::DispatchPolicy for Announcer {
    fn name(&self) -> &str {
        "announcer"
    }
    fn is_due(&self, clock: &movi_engine::clock::SimClock) -> bool {
        clock.tick.is_multiple_of(5)
    }
    fn decide(
        &mut self,
        obs: &movi_engine::policy::FleetObservation<'_>,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Vec<movi_engine::policy::DispatchCommand>, movi_engine::policy::PolicyError> {
        let (lo, hi) = (obs.grid.min, obs.grid.max());
        let mut out = Vec::new();
        for v in obs.vehicles {
            if v.state != movi_engine::config::VehicleStateKind::Idle || v.id % 3 != 0 {
                continue;
            }
            let f = ((v.id as u64 * 7919 + obs.now_s as u64) % 1000) as f32 / 1000.0;
            let target = lo + (hi - lo) * Vec2::new(f, 1.0 - f);
            if self.announce {
                match v.id % 4 {
                    0 => obs.route_ahead(v.id, target),
                    1 => obs.route_ahead(v.id, target + Vec2::new(400.0, 0.0)),
                    2 => {
                        obs.route_ahead(v.id, target + Vec2::new(0.0, 300.0));
                        obs.route_ahead(v.id, target);
                    }
                    _ => obs.route_ahead(v.id + 1, target),
                }
            }
            out.push(movi_engine::policy::DispatchCommand {
                vehicle: v.id,
                target,
            });
        }
        if self.announce {
            obs.route_ahead(u32::MAX, lo);
            obs.route_ahead(0, Vec2::splat(f32::NAN));
        }
        Ok(out)
    }
}

/// Routes announced ahead are a cache: a run whose policy announces (right, wrong, unused
/// and invalid announcements) equals the run whose policy does not, on road movement
/// (where they are searched on the pool).
#[test]
fn routes_announced_ahead_change_nothing() {
    let (c, s) = road_day(120, 300);
    // Two threads, or nothing is searched ahead (a pool of one starts no jobs).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let run =
        |announce: bool| pool.install(|| summary_of(&c, &s, Box::new(Announcer { announce })));
    let (with, without) = (run(true), run(false));
    assert!(with.dispatches > 500, "too few moves: {}", with.dispatches);
    assert_eq!(format!("{with:?}"), format!("{without:?}"));
}

/// Re-routes dispatched vehicles (and sends some idle ones away) every few ticks, saying
/// it reads moving vehicles' positions or not as `reads`.
struct Redispatcher {
    reads: bool,
}

impl movi_engine::policy::DispatchPolicy for Redispatcher {
    fn name(&self) -> &str {
        "redispatcher"
    }
    fn is_due(&self, clock: &movi_engine::clock::SimClock) -> bool {
        clock.tick.is_multiple_of(3)
    }
    fn reads_moving_positions(&self) -> bool {
        self.reads
    }
    fn commandable(&self) -> &[movi_engine::config::VehicleStateKind] {
        &[
            movi_engine::config::VehicleStateKind::Idle,
            movi_engine::config::VehicleStateKind::Dispatched,
        ]
    }
    fn decide(
        &mut self,
        obs: &movi_engine::policy::FleetObservation<'_>,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Vec<movi_engine::policy::DispatchCommand>, movi_engine::policy::PolicyError> {
        use movi_engine::config::VehicleStateKind::{Dispatched, Idle};
        let (lo, hi) = (obs.grid.min, obs.grid.max());
        let tick = (obs.now_s / 60) as u32;
        Ok(obs
            .vehicles
            .iter()
            .filter(|v| (v.state == Idle && v.id % 5 == tick % 5) || v.state == Dispatched)
            .map(|v| {
                let f = ((v.id * 31 + tick * 17) % 100) as f32 / 100.0;
                movi_engine::policy::DispatchCommand {
                    vehicle: v.id,
                    target: lo + (hi - lo) * Vec2::new(f, 1.0 - f),
                }
            })
            .collect())
    }
}

/// A policy that may re-route dispatched vehicles sees where they are, whatever it says
/// of reading moving vehicles' positions: their moves start there (Move interpolates them
/// on its decision ticks even when dispatched vehicles are not matchable).
#[test]
fn re_routed_vehicles_start_where_they_are_whatever_the_policy_reads() {
    let (mut c, s) = road_day(90, 200);
    c.matching.matchable = vec![movi_engine::config::VehicleStateKind::Idle];
    let run = |reads: bool| summary_of(&c, &s, Box::new(Redispatcher { reads }));
    let (without, with) = (run(false), run(true));
    assert!(with.dispatches > 1000, "too few moves: {}", with.dispatches);
    assert_eq!(format!("{without:?}"), format!("{with:?}"));
}
