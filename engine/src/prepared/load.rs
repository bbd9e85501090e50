//! Loading a prepared scenario directory into a [`Scenario`] for a run.

use super::{FORMAT, ScenarioMeta, err};
use crate::config::SimConfig;
use crate::error::{EngineError, Result};
use crate::ingest::tlc::CleanTrip;
use crate::ingest::zones::ZoneGrid;
use crate::manifest::{InputChecksum, file_sha256};
use crate::output::{column, read_batches};
use crate::road::{RoadEdge, RoadNetwork, RoadNode};
use crate::scenario::{DemandPool, Scenario};
use crate::travel_time::CongestedRoadTimes;
use crate::trips::{self, Trip};
use arrow_array::types::{
    Float32Type, Float64Type, Int64Type, TimestampMillisecondType, UInt32Type, UInt64Type,
};
use chrono::NaiveDateTime;
use glam::Vec2;
use std::collections::BTreeMap;
use std::path::Path;

/// The road network's contraction hierarchy, keyed by the network (see
/// [`RoadNetwork::use_cached_hierarchy`]).
pub const HIERARCHY_FILE: &str = "network_hierarchy.json";

fn read_trip_file(path: &Path, start: i64) -> Result<Vec<(Trip, CleanTrip)>> {
    let mut out = Vec::new();
    for b in read_batches(path)? {
        let id = column::<UInt64Type>(&b, "trip_id", path)?;
        let pk = column::<TimestampMillisecondType>(&b, "pickup_time", path)?;
        let dr = column::<TimestampMillisecondType>(&b, "dropoff_time", path)?;
        let f = |n: &str| column::<Float64Type>(&b, n, path);
        let (ol, oa, dl, da, dist) = (
            f("pickup_lon")?,
            f("pickup_lat")?,
            f("dropoff_lon")?,
            f("dropoff_lat")?,
            f("distance_m")?,
        );
        for i in 0..b.num_rows() {
            let c = CleanTrip {
                pickup_s: pk.value(i) / 1000,
                dropoff_s: dr.value(i) / 1000,
                o_lon: ol.value(i),
                o_lat: oa.value(i),
                d_lon: dl.value(i),
                d_lat: da.value(i),
                distance_m: dist.value(i),
            };
            let t = Trip {
                id: id.value(i),
                request_s: c.pickup_s - start,
                origin: Vec2::ZERO,
                dest: Vec2::ZERO,
                duration_s: (c.dropoff_s - c.pickup_s) as f32,
                distance_m: c.distance_m as f32,
            };
            out.push((t, c));
        }
    }
    Ok(out)
}

/// Loads a prepared scenario for a run configured by `config` (its `sim.start` must lie in
/// the scenario's test window).
pub fn load(dir: &Path, config: &SimConfig) -> Result<Scenario> {
    let meta_path = dir.join("scenario.json");
    let text = std::fs::read_to_string(&meta_path).map_err(|e| err(dir, format!("not a prepared scenario (no readable scenario.json: {e}); create one with `movi prepare`")))?;
    let raw: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| err(&meta_path, format!("malformed: {e}")))?;
    // Check the format before the fields, so an older scenario gets a useful message.
    let format = raw["format"].as_str().unwrap_or("none");
    if format != FORMAT {
        return Err(err(
            &meta_path,
            format!("format `{format}`, expected `{FORMAT}`: prepare it again with this movi"),
        ));
    }
    let meta: ScenarioMeta =
        serde_json::from_value(raw).map_err(|e| err(&meta_path, format!("malformed: {e}")))?;
    let start: NaiveDateTime = config.start_time()?;
    let start_s = start.and_utc().timestamp();
    let end_s = start_s + config.sim.duration_min as i64 * 60;
    let (span_from, span_to) = meta.requests_span;
    if start_s < span_from || end_s > span_to {
        let show = |s: i64| {
            chrono::DateTime::from_timestamp(s, 0)
                .map(|d| d.naive_utc().to_string())
                .unwrap_or_default()
        };
        return Err(EngineError::ConfigValue {
            field: "sim.start".into(),
            value: format!("{} + {} min", config.sim.start, config.sim.duration_min),
            expected: format!(
                "a run inside the scenario's requests, {} to {}",
                show(span_from),
                show(span_to)
            ),
        });
    }
    let proj = meta.projection;
    let to_trip = |(mut t, c): (Trip, CleanTrip)| {
        t.origin = proj.to_local(c.o_lon, c.o_lat);
        t.dest = proj.to_local(c.d_lon, c.d_lat);
        t
    };
    let mut pool: Vec<Trip> = read_trip_file(&dir.join("requests.parquet"), start_s)?
        .into_iter()
        .map(to_trip)
        .collect();
    trips::sort_for_replay(&mut pool);
    let end = end_s - start_s;
    let run_trips: Vec<Trip> = pool
        .iter()
        .filter(|t| t.request_s >= 0 && t.request_s < end)
        .copied()
        .collect();
    let mut history: Vec<Trip> = read_trip_file(&dir.join("history.parquet"), start_s)?
        .into_iter()
        .map(to_trip)
        .collect();
    trips::sort_for_replay(&mut history);

    let network = match meta.network {
        Some(_) => Some(std::sync::Arc::new(read_network(dir, &proj)?)),
        None => None,
    };
    let other: Vec<Trip> = match dir.join("other_trips.parquet") {
        p if p.exists() => read_trip_file(&p, start_s)?
            .into_iter()
            .map(to_trip)
            .collect(),
        _ => Vec::new(),
    };
    let mut cell_zone = vec![0u32; meta.grid.len()];
    let cz_path = dir.join("cell_zones.parquet");
    for b in read_batches(&cz_path)? {
        let c = column::<UInt32Type>(&b, "cell", &cz_path)?;
        let z = column::<UInt32Type>(&b, "zone", &cz_path)?;
        for i in 0..b.num_rows() {
            if let Some(slot) = cell_zone.get_mut(c.value(i) as usize) {
                *slot = z.value(i);
            }
        }
    }
    let zones_json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("zones.json")).map_err(|e| EngineError::Io {
            path: dir.join("zones.json"),
            source: e,
        })?,
    )
    .map_err(|e| err(&dir.join("zones.json"), e.to_string()))?;
    let zones_in_area: Vec<u32> = serde_json::from_value(zones_json["zones_in_area"].clone())
        .map_err(|e| err(&dir.join("zones.json"), e.to_string()))?;
    let adjacency: BTreeMap<u32, Vec<u32>> =
        serde_json::from_value(zones_json["adjacency"].clone())
            .map_err(|e| err(&dir.join("zones.json"), e.to_string()))?;
    let mut inputs = meta.inputs.clone();
    inputs.push(InputChecksum {
        name: "scenario.requests".into(),
        sha256: file_sha256(&dir.join("requests.parquet"))?,
    });
    inputs.push(InputChecksum {
        name: "scenario.run_trips".into(),
        sha256: trips::checksum(&run_trips),
    });
    let od: Vec<Trip> = pool.iter().chain(&history).chain(&other).copied().collect();
    let mut scenario = Scenario {
        name: meta.name.clone(),
        projection: proj,
        network,
        network_report: meta.network.clone().unwrap_or_default(),
        grid: meta.grid,
        trips: run_trips,
        history,
        history_span: (meta.history_span.0 - start_s, meta.history_span.1 - start_s),
        travel_times: CongestedRoadTimes {
            hourly_factor: meta.congestion,
        },
        straight_calibration: Some(meta.straight),
        inputs,
        dropped: meta.dropped.clone(),
        zones: Some(ZoneGrid {
            cell_zone,
            zones_in_area,
            adjacency,
        }),
        demand_pool: Some(DemandPool {
            od,
            trips: pool,
            from_s: span_from - start_s,
            to_s: span_to - start_s,
        }),
        pool_report: None,
        source_dir: Some(dir.to_path_buf()),
        history_weight: 1.0,
    };
    scenario.retain_inside_grid();
    Ok(scenario)
}

/// Reads the road network of a prepared scenario.
fn read_network(dir: &Path, proj: &crate::geo::Projection) -> Result<RoadNetwork> {
    let nodes_path = dir.join("network_nodes.parquet");
    let mut nodes = Vec::new();
    for b in read_batches(&nodes_path)? {
        let sid = column::<Int64Type>(&b, "source_id", &nodes_path)?;
        let lon = column::<Float64Type>(&b, "lon", &nodes_path)?;
        let lat = column::<Float64Type>(&b, "lat", &nodes_path)?;
        for i in 0..b.num_rows() {
            nodes.push(RoadNode {
                pos: proj.to_local(lon.value(i), lat.value(i)),
                source_id: sid.value(i),
            });
        }
    }
    let edges_path = dir.join("network_edges.parquet");
    let mut edges = Vec::new();
    for b in read_batches(&edges_path)? {
        let from = column::<UInt32Type>(&b, "from", &edges_path)?;
        let to = column::<UInt32Type>(&b, "to", &edges_path)?;
        let len = column::<Float32Type>(&b, "length_m", &edges_path)?;
        let time = column::<Float32Type>(&b, "time_s", &edges_path)?;
        for i in 0..b.num_rows() {
            edges.push((
                from.value(i),
                to.value(i),
                RoadEdge {
                    length_m: len.value(i),
                    time_s: time.value(i),
                },
            ));
        }
    }
    let (network, _) = RoadNetwork::from_parts(nodes, edges)?;
    // Prepare stored the hierarchy; one for another network, or a missing one, is rebuilt.
    network.use_cached_hierarchy(&dir.join(HIERARCHY_FILE));
    Ok(network)
}

/// Reads a travel-time table of a prepared scenario (`region_times.parquet` or
/// `zone_times.parquet`) as `(from, to) → seconds`.
pub fn read_table(path: &Path) -> Result<BTreeMap<(u32, u32), f32>> {
    let mut out = BTreeMap::new();
    for b in read_batches(path)? {
        let from = column::<UInt32Type>(&b, "from", path)?;
        let to = column::<UInt32Type>(&b, "to", path)?;
        let s = column::<Float32Type>(&b, "seconds", path)?;
        for i in 0..b.num_rows() {
            out.insert((from.value(i), to.value(i)), s.value(i));
        }
    }
    Ok(out)
}
