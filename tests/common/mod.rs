//! Shared helpers for the integration tests: tiny hand-built scenarios, a scripted
//! dispatch policy, and Parquet readers.
#![allow(dead_code, missing_docs)]

use arrow_array::RecordBatch;
use glam::Vec2;
use movi_engine::clock::SimClock;
use movi_engine::config::{SimConfig, VehicleStateKind};
use movi_engine::geo::Projection;
use movi_engine::grid::ServiceGrid;
use movi_engine::policy::{DispatchCommand, DispatchPolicy, FleetObservation, PolicyError};
use movi_engine::road::{RoadEdge, RoadNetwork, RoadNode};
use movi_engine::scenario::Scenario;
use movi_engine::travel_time::CongestedRoadTimes;
use movi_engine::trips::Trip;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;

/// A two-way square street grid of `n × n` nodes `spacing` metres apart at `speed` m/s.
pub fn grid_network(n: u32, spacing: f32, speed: f32) -> RoadNetwork {
    let mut nodes = Vec::new();
    for y in 0..n {
        for x in 0..n {
            nodes.push(RoadNode {
                pos: Vec2::new(x as f32 * spacing, y as f32 * spacing),
                source_id: (y * n + x) as i64,
            });
        }
    }
    let e = RoadEdge {
        length_m: spacing,
        time_s: spacing / speed,
    };
    let mut edges = Vec::new();
    for y in 0..n {
        for x in 0..n {
            let i = y * n + x;
            if x + 1 < n {
                edges.push((i, i + 1, e));
                edges.push((i + 1, i, e));
            }
            if y + 1 < n {
                edges.push((i, i + n, e));
                edges.push((i + n, i, e));
            }
        }
    }
    RoadNetwork::from_parts(nodes, edges).unwrap().0
}

/// A trip at `t` seconds from `o` to `d` lasting `dur` seconds.
pub fn trip(id: u64, t: i64, o: (f32, f32), d: (f32, f32), dur: f32) -> Trip {
    let (o, d) = (Vec2::new(o.0, o.1), Vec2::new(d.0, d.1));
    Trip {
        id,
        request_s: t,
        origin: o,
        dest: d,
        duration_s: dur,
        distance_m: (d - o).abs().element_sum(),
    }
}

/// A scenario on an 11 × 11 grid, 100 m blocks (1 km square), 10 m/s, free-flow times.
pub fn tiny_scenario(mut trips: Vec<Trip>) -> Scenario {
    let network = grid_network(11, 100.0, 10.0);
    let (lo, hi) = network.bounds();
    let grid = ServiceGrid::covering(lo - Vec2::splat(75.0), hi + Vec2::splat(75.0), 150.0);
    movi_engine::trips::sort_for_replay(&mut trips);
    Scenario {
        name: "tiny".into(),
        projection: Projection::new(-74.0, 40.75),
        network_report: Default::default(),
        network: Some(std::sync::Arc::new(network)),
        grid,
        trips,
        history: Vec::new(),
        history_span: (0, 0),
        travel_times: CongestedRoadTimes::free_flow(),
        straight_calibration: None,
        inputs: Vec::new(),
        dropped: BTreeMap::new(),
        zones: None,
        demand_pool: None,
        pool_report: None,
        source_dir: None,
        history_weight: 1.0,
    }
}

/// A config for tiny scenarios: `minutes` long, no warm-up beyond one step.
pub fn tiny_config(fleet: u32, minutes: u32) -> SimConfig {
    let mut c = SimConfig::default();
    c.fleet.size = fleet;
    c.sim.duration_min = minutes;
    c.sim.warmup_min = 0;
    c
}

/// A policy that, at every decision, sends each commandable vehicle to a fixed point and
/// also issues the given junk commands (to test validation).
pub struct ScriptedPolicy {
    pub target: Vec2,
    pub junk: Vec<DispatchCommand>,
    pub every_ticks: u64,
    pub decisions: u32,
}

impl DispatchPolicy for ScriptedPolicy {
    fn name(&self) -> &str {
        "scripted"
    }
    fn is_due(&self, clock: &SimClock) -> bool {
        clock.tick.is_multiple_of(self.every_ticks)
    }
    fn decide(
        &mut self,
        obs: &FleetObservation<'_>,
        _rng: &mut ChaCha8Rng,
    ) -> Result<Vec<DispatchCommand>, PolicyError> {
        self.decisions += 1;
        let mut out: Vec<DispatchCommand> = obs
            .vehicles
            .iter()
            .filter(|v| v.state == VehicleStateKind::Idle)
            .map(|v| DispatchCommand {
                vehicle: v.id,
                target: self.target,
            })
            .collect();
        out.extend(self.junk.iter().copied());
        Ok(out)
    }
}

/// All record batches of a Parquet file (the engine's reader; panics in tests).
pub fn read_parquet(path: &Path) -> Vec<RecordBatch> {
    movi_engine::output::read_batches(path).unwrap_or_else(|e| panic!("{e}"))
}

/// A fresh empty directory under the target dir.
pub fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The shared real data (`../shared/data/nyc`, or `$MOVI_DATA`); panics — never skips —
/// when it is missing, so a CI without it cannot pass silently.
pub fn data() -> std::path::PathBuf {
    let dir = std::env::var_os("MOVI_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/nyc"));
    assert!(
        dir.join("trips").is_dir(),
        "real data not found at {} (set MOVI_DATA to the folder holding trips/, zones/, osm/)",
        dir.display()
    );
    dir
}

/// `n` ETA feature rows along a short Manhattan trip, time of day and distance rising.
pub fn eta_rows(n: usize) -> Vec<[f32; 9]> {
    (0..n)
        .map(|i| {
            let f = i as f32 / n as f32;
            [
                0.0,
                1.0,
                f,
                1.0 - f,
                40.75,
                -73.98,
                40.76 + f / 100.0,
                -73.97,
                1.0 + f,
            ]
        })
        .collect()
}
