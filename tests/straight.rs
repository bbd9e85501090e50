//! The paper's New York, whole: a scenario prepared without a road network covers the
//! original simulator's service area (every borough inside its box) on its 212 × 219 grid,
//! and runs on straight-line movement; a road scenario can run straight too.

mod common;

use common::{data, temp_dir};
use movi_engine::config::{MovementModel, SimConfig};
use movi_engine::ingest::clean::CleaningRules;
use movi_engine::movement::Router;
use movi_engine::prepared::{self, CellSpec, DateWindow, PAPER_CELL_DEG, PrepareSpec};
use movi_systems::learned::ScenarioStamp;
use movi_systems::policies::dqn::network;
use movi_systems::{BuildInfo, SimulationBuilder, run_to_dir};
use std::path::{Path, PathBuf};

fn sample(month: u32) -> PathBuf {
    data().join(format!("trips/yellow_tripdata_2016-{month:02}.sample.csv"))
}

fn spec(out: &Path, network: Option<PathBuf>) -> PrepareSpec {
    PrepareSpec {
        name: "nyc".into(),
        trips: vec![sample(5), sample(6)],
        network,
        cells: CellSpec::Degrees(PAPER_CELL_DEG),
        zones: data().join("zones/taxi_zones.geojson"),
        out: out.to_path_buf(),
        test: Some(DateWindow {
            from: chrono::NaiveDate::from_ymd_opt(2016, 6, 6).unwrap(),
            to: chrono::NaiveDate::from_ymd_opt(2016, 6, 12).unwrap(),
        }),
        train: None,
        rules: CleaningRules::default(),
        seed: 1,
        region_cells: 5,
        cache: None,
        force: false,
    }
}

/// Monday 7-9 a.m. at full density, 8000 vehicles.
fn rush(policy: &str) -> SimConfig {
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-06T07:00:00".into();
    c.sim.duration_min = 120;
    c.fleet.size = 8000;
    c.dispatch.policy = policy.into();
    c.demand.scale = Some(500.0);
    c
}

#[test]
fn without_a_network_the_scenario_is_the_whole_box_on_the_papers_grid() {
    let dir = temp_dir("straight_whole_box");
    let straight = dir.join("straight");
    let road = dir.join("road");
    let s = prepared::prepare(&spec(&straight, None)).unwrap();
    let r = prepared::prepare(&spec(&road, Some(data().join("osm/manhattan.nodes.csv")))).unwrap();
    assert_eq!(s.grid, (212, 219));
    assert_eq!(s.regions, (43, 44));
    assert_eq!(s.movement, "straight");
    assert!(s.network.is_none() && s.osm.is_none());
    assert!(!s.total.dropped.contains_key("off_network"), "{s:?}");
    assert!(
        r.total.dropped["off_network"] > 1000,
        "{:?}",
        r.total.dropped
    );
    // Every borough's trips stay: about an eighth more than on the Manhattan network.
    assert!(
        s.requests as f64 > 1.1 * r.requests as f64,
        "{} vs {}",
        s.requests,
        r.requests
    );
    assert!(!straight.join("network_nodes.parquet").exists());
    // The straight model's pace was fitted on the training trips: detours a little over 1
    // and New York's midday crawl.
    assert!(s.straight.detour.iter().all(|d| (1.1..1.6).contains(d)));
    assert!(s.straight.speed_kmh[12] < s.straight.speed_kmh[4]);
    // The resampler's pool holds every trip given, binned by day type and half-hour.
    assert!(s.pool.trips as u64 >= s.requests + s.history);
    assert!(s.pool.median_per_bin > 50, "{:?}", s.pool);

    // Runs: straight movement on the straight scenario; both policies see the whole city.
    let c = rush("none");
    let mut scenario = prepared::load(&straight, &c).unwrap();
    assert!(matches!(scenario.router(&c).unwrap(), Router::Straight(_)));
    scenario.apply_demand_scale(500.0, &c).unwrap();
    let zones = scenario.zones.clone().unwrap();
    // Requests outside Manhattan (JFK is zone 132, in Queens) come back at full density.
    let jfk = scenario
        .trips
        .iter()
        .filter(|t| {
            scenario
                .grid
                .cell_of(t.origin)
                .is_some_and(|c| zones.cell_zone[c as usize] == 132)
        })
        .count();
    assert!(jfk > 100, "{jfk} JFK pickups in two morning hours");
    let out = dir.join("run-none");
    let report = run_to_dir(&c, &scenario, &out, &BuildInfo::default(), |_| {}).unwrap();
    assert_eq!(report.manifest.movement, "straight");
    assert!(report.manifest.resampler_pool.is_some());
    let none = report.outcome.summary;
    assert!(none.accepted > 10_000 && none.reject_rate.unwrap() > 0.0);
    let c = rush("rhc");
    let mut sim = SimulationBuilder::new(&c, &scenario).build().unwrap();
    sim.run(|_| {}).unwrap();
    let rhc = sim.finish().unwrap().summary;
    assert!(rhc.dispatches > 0);
    assert!(
        rhc.reject_rate.unwrap() < none.reject_rate.unwrap(),
        "rhc {rhc:?} vs none {none:?}"
    );

    // A road scenario runs straight when asked, and road where it can.
    let mut c = rush("none");
    c.sim.duration_min = 30;
    c.sim.warmup_min = 5;
    c.demand.scale = None;
    c.fleet.size = 50;
    let road_scenario = prepared::load(&road, &c).unwrap();
    assert!(matches!(road_scenario.router(&c).unwrap(), Router::Road(_)));
    // `models.dqn = "auto"` runs the network shipped for the whole-NYC grid here (a scenario
    // prepared under another name and from other months, same grid and area), and falls
    // back with a warning on the Manhattan road scenario, which no shipped network learned.
    let here = ScenarioStamp::of(&scenario);
    let ((stem, _, _), note) = network::auto_choice(Some(&here)).unwrap();
    assert_eq!((stem, note), ("dqn-nyc", None));
    let ((stem, _, _), note) =
        network::auto_choice(Some(&ScenarioStamp::of(&road_scenario))).unwrap();
    let note = note.expect("a warning naming the fallback");
    assert_eq!(stem, "dqn-synthetic");
    assert!(
        note.contains("no shipped Q-network was trained on this scenario")
            && note.contains("dqn-nyc"),
        "{note}"
    );
    c.movement.model = MovementModel::Straight;
    let out = dir.join("run-road-straight");
    let report = run_to_dir(&c, &road_scenario, &out, &BuildInfo::default(), |_| {}).unwrap();
    assert_eq!(report.manifest.movement, "straight");
    // ... but no road movement without roads: an error that names the field.
    let mut c = rush("none");
    c.movement.model = MovementModel::Road;
    let e = SimulationBuilder::new(&c, &scenario)
        .build()
        .err()
        .expect("road movement needs a road network")
        .to_string();
    assert!(
        e.contains("movement.model") && e.contains("without a road network"),
        "{e}"
    );
}
