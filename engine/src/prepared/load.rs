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

/// Refuses trip rows a run cannot replay (a scenario edited or written by another tool):
/// a repeated `trip_id`, a drop-off before its pickup, a non-finite or out-of-range
/// coordinate or distance. Each error names the file, the column and the row.
fn check_trips(path: &Path, rows: &[(Trip, CleanTrip)]) -> Result<()> {
    for (i, (t, c)) in rows.iter().enumerate() {
        let row = i + 1;
        if c.dropoff_s < c.pickup_s {
            return Err(err(
                path,
                format!(
                    "row {row} (trip_id {}): dropoff_time precedes pickup_time",
                    t.id
                ),
            ));
        }
        for (name, v, lim) in [
            ("pickup_lon", c.o_lon, 180.0),
            ("pickup_lat", c.o_lat, 90.0),
            ("dropoff_lon", c.d_lon, 180.0),
            ("dropoff_lat", c.d_lat, 90.0),
        ] {
            if !v.is_finite() || v.abs() > lim {
                return Err(err(
                    path,
                    format!(
                        "row {row} (trip_id {}): column `{name}` = {v}, expected a finite degree in -{lim}..={lim}",
                        t.id
                    ),
                ));
            }
        }
        if !(c.distance_m.is_finite() && c.distance_m >= 0.0) {
            return Err(err(
                path,
                format!(
                    "row {row} (trip_id {}): column `distance_m` = {}, expected a finite distance >= 0",
                    t.id, c.distance_m
                ),
            ));
        }
    }
    let mut ids: Vec<(u64, usize)> = rows
        .iter()
        .enumerate()
        .map(|(i, (t, _))| (t.id, i + 1))
        .collect();
    ids.sort_unstable();
    if let Some(w) = ids.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(err(
            path,
            format!(
                "trip_id {} appears more than once (rows {} and {}): every request needs its own id",
                w[0].0, w[0].1, w[1].1
            ),
        ));
    }
    Ok(())
}

/// Refuses a `scenario.json` whose geometry would make a run divide by zero, overflow
/// or allocate without bound (a file edited by hand or damaged).
fn check_meta(path: &Path, meta: &ScenarioMeta) -> Result<()> {
    let g = &meta.grid;
    let p = &meta.projection;
    let positive = |v: f32| v.is_finite() && v > 0.0;
    if !(positive(g.cell_w) && positive(g.cell_h) && g.min.is_finite()) {
        return Err(err(
            path,
            format!(
                "grid: cell_w = {}, cell_h = {}, min = {}: expected positive cells and a finite corner",
                g.cell_w, g.cell_h, g.min
            ),
        ));
    }
    if g.cols == 0 || g.rows == 0 || g.cols as u64 * g.rows as u64 > u32::MAX as u64 {
        return Err(err(
            path,
            format!(
                "grid: {} x {} cells: expected at least one and at most {} cells",
                g.cols,
                g.rows,
                u32::MAX
            ),
        ));
    }
    crate::budget::check(
        &format!("the scenario's grid ({} x {} cells)", g.cols, g.rows),
        g.cols as f64 * g.rows as f64 * crate::budget::BYTES_PER_CELL as f64,
        "scenario.json grid",
        format!("{} x {}", g.cols, g.rows),
    )?;
    if !(p.lat0.is_finite() && p.lat0.abs() < 89.0 && p.lon0.is_finite() && p.lon0.abs() <= 180.0) {
        return Err(err(
            path,
            format!(
                "projection: lon0 = {}, lat0 = {}: expected finite degrees (|lat0| < 89)",
                p.lon0, p.lat0
            ),
        ));
    }
    if meta.region_cells == 0 {
        return Err(err(path, "region_cells = 0: expected at least one cell"));
    }
    if meta.requests_span.1 <= meta.requests_span.0 {
        return Err(err(
            path,
            format!(
                "requests_span {:?}: expected a start before its end",
                meta.requests_span
            ),
        ));
    }
    Ok(())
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
    check_meta(&meta_path, &meta)?;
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
    if let Some((h, f)) = meta
        .congestion
        .iter()
        .enumerate()
        .find(|(_, f)| !(f.is_finite() && **f > 0.0))
    {
        return Err(err(
            &meta_path,
            format!("congestion[{h}] = {f}: expected a positive, finite factor"),
        ));
    }
    let requests_path = dir.join("requests.parquet");
    let rows = read_trip_file(&requests_path, start_s)?;
    check_trips(&requests_path, &rows)?;
    let mut pool: Vec<Trip> = rows.into_iter().map(to_trip).collect();
    trips::sort_for_replay(&mut pool);
    let end = end_s - start_s;
    let run_trips: Vec<Trip> = pool
        .iter()
        .filter(|t| t.request_s >= 0 && t.request_s < end)
        .copied()
        .collect();
    let history_path = dir.join("history.parquet");
    let rows = read_trip_file(&history_path, start_s)?;
    check_trips(&history_path, &rows)?;
    let mut history: Vec<Trip> = rows.into_iter().map(to_trip).collect();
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
            let (x, y) = (lon.value(i), lat.value(i));
            if !(x.is_finite() && y.is_finite() && x.abs() <= 180.0 && y.abs() <= 90.0) {
                return Err(err(
                    &nodes_path,
                    format!(
                        "road network: node {} has lon/lat ({x}, {y}), expected finite degrees",
                        nodes.len()
                    ),
                ));
            }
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
            let (l, t) = (len.value(i), time.value(i));
            if !(l.is_finite() && l >= 0.0 && t.is_finite() && t > 0.0) {
                return Err(err(
                    &edges_path,
                    format!(
                        "road network: edge {} has length_m = {l}, time_s = {t}; expected a \
                         finite length >= 0 and a positive, finite time",
                        edges.len()
                    ),
                ));
            }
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
