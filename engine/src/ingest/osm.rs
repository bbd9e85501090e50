//! Road networks from OpenStreetMap: a PBF reader (osmpbf) and the plain CSV
//! nodes/edges format.
//!
//! From a PBF, ways tagged with a drivable `highway` value become directed edges between
//! consecutive nodes: both directions unless `oneway` says otherwise (`yes`/`true`/`1`
//! forward, `-1`/`reverse` backward; motorways and roundabouts are one-way by default;
//! `reversible`/`alternating` ways are skipped and counted). Ways closed to motor vehicles
//! (`access`, `motor_vehicle`, `motorcar` = `no`/`private`) and areas are skipped. Speeds
//! come from `maxspeed` (`25 mph`, `40`, `40 km/h`; the first of a `;` list) or from the
//! default per highway type in [`default_speed_kmh`]. Lengths are great-circle distances.
//!
//! The CSV format is a pair `X.nodes.csv` (`osm_node_id, lon, lat`, WGS84) and
//! `X.edges.csv` (`from_node, to_node, length_m, freespeed_mps`, other columns ignored).
//!
//! Either way the result goes through [`RoadNetwork::from_parts`], which keeps the
//! largest strongly connected component and reports what it dropped.

use super::clean::haversine_m;
use crate::error::{EngineError, Result};
use crate::geo::Projection;
use crate::road::{NetworkReport, RoadEdge, RoadNetwork, RoadNode};
use osmpbf::{Element, ElementReader};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Free-flow speed assumed per `highway` type when `maxspeed` is absent, km/h; `None` for
/// types that are not driven by taxis.
pub fn default_speed_kmh(highway: &str) -> Option<f64> {
    Some(match highway {
        "motorway" => 90.0,
        "motorway_link" => 50.0,
        "trunk" => 70.0,
        "trunk_link" => 40.0,
        "primary" => 45.0,
        "primary_link" => 35.0,
        "secondary" => 40.0,
        "secondary_link" => 30.0,
        "tertiary" => 35.0,
        "tertiary_link" => 30.0,
        "unclassified" => 30.0,
        "residential" => 25.0,
        "living_street" => 10.0,
        "road" => 25.0,
        _ => return None,
    })
}

/// Parses an OSM `maxspeed` value to km/h.
pub fn parse_maxspeed(v: &str) -> Option<f64> {
    let first = v.split(';').next()?.trim().to_ascii_lowercase();
    let (num, factor) = if let Some(n) = first.strip_suffix("mph") {
        (n.trim(), 1.609_344)
    } else if let Some(n) = first.strip_suffix("km/h") {
        (n.trim(), 1.0)
    } else if let Some(n) = first.strip_suffix("kmh") {
        (n.trim(), 1.0)
    } else {
        (first.as_str(), 1.0)
    };
    num.parse::<f64>()
        .ok()
        .filter(|s| *s > 0.0 && s.is_finite())
        .map(|s| s * factor)
}

/// What reading a PBF kept and skipped.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct OsmReport {
    /// Ways read.
    pub ways_read: u64,
    /// Drivable ways used.
    pub ways_used: u64,
    /// Ways skipped, by reason.
    pub ways_skipped: BTreeMap<String, u64>,
    /// Edges whose node was missing from the file.
    pub edges_missing_node: u64,
    /// Nodes dropped for a bad value, by reason (`non_finite_coordinates`,
    /// `coordinates_out_of_range`).
    pub nodes_skipped: BTreeMap<String, u64>,
    /// Edges dropped for a bad value, by reason (`bad_length`: negative or not finite;
    /// `bad_speed`: not positive or not finite; `node_skipped`: an end was dropped).
    pub edges_skipped: BTreeMap<String, u64>,
}

impl OsmReport {
    /// Every problem with the network's values, as `(what, reason, count)`, for stdout.
    pub fn problems(&self) -> Vec<(&'static str, String, u64)> {
        let mut out = Vec::new();
        for (r, n) in &self.nodes_skipped {
            out.push(("nodes", r.clone(), *n));
        }
        for (r, n) in &self.edges_skipped {
            out.push(("edges", r.clone(), *n));
        }
        if self.edges_missing_node > 0 {
            out.push(("edges", "missing_node".to_string(), self.edges_missing_node));
        }
        out
    }
}

fn count(map: &mut BTreeMap<String, u64>, why: &str) {
    *map.entry(why.to_string()).or_default() += 1;
}

/// Why a node's coordinates are unusable, if they are.
fn bad_node(lon: f64, lat: f64) -> Option<&'static str> {
    if !(lon.is_finite() && lat.is_finite()) {
        Some("non_finite_coordinates")
    } else if lon.abs() > 180.0 || lat.abs() > 90.0 {
        Some("coordinates_out_of_range")
    } else {
        None
    }
}

/// Why an edge's length or speed is unusable, if it is.
fn bad_edge(len: f64, speed: f64) -> Option<&'static str> {
    if !(len.is_finite() && len >= 0.0) {
        Some("bad_length")
    } else if !(speed.is_finite() && speed > 0.0) {
        Some("bad_speed")
    } else {
        None
    }
}

/// A network read from a file, before projection.
#[derive(Debug, Clone, Default)]
pub struct NetworkSource {
    /// `(source id, lon, lat)`.
    pub nodes: Vec<(i64, f64, f64)>,
    /// `(from index, to index, length m, speed m/s)`.
    pub edges: Vec<(u32, u32, f64, f64)>,
    /// What the PBF reader skipped (empty for CSV).
    pub osm: OsmReport,
}

impl NetworkSource {
    /// Projects and builds the network (largest strongly connected component).
    pub fn build(&self, projection: &Projection) -> Result<(RoadNetwork, NetworkReport)> {
        let nodes = self
            .nodes
            .iter()
            .map(|&(id, lon, lat)| RoadNode {
                pos: projection.to_local(lon, lat),
                source_id: id,
            })
            .collect();
        let edges = self.edges.iter().map(|&(a, b, len, speed)| {
            (
                a,
                b,
                RoadEdge {
                    length_m: len as f32,
                    time_s: (len / speed) as f32,
                },
            )
        });
        RoadNetwork::from_parts(nodes, edges)
    }
}

fn skip(report: &mut OsmReport, why: &str) {
    *report.ways_skipped.entry(why.to_string()).or_default() += 1;
}

/// Reads drivable roads from an OSM PBF file.
pub fn read_pbf(path: &Path) -> Result<NetworkSource> {
    let bad = |e: osmpbf::Error| EngineError::Input {
        path: path.to_path_buf(),
        message: format!("not a readable OSM PBF file: {e}"),
    };
    // Pass 1: drivable ways, as (node ids, speed km/h, direction).
    let mut report = OsmReport::default();
    let mut ways: Vec<(Vec<i64>, f64, i8)> = Vec::new();
    ElementReader::from_path(path)
        .map_err(bad)?
        .for_each(|el| {
            let Element::Way(w) = el else { return };
            report.ways_read += 1;
            let tags: HashMap<&str, &str> = w.tags().collect();
            let Some(highway) = tags.get("highway") else {
                skip(&mut report, "not_a_road");
                return;
            };
            let Some(default_speed) = default_speed_kmh(highway) else {
                skip(&mut report, "not_drivable");
                return;
            };
            let closed = |k: &str| tags.get(k).is_some_and(|v| matches!(*v, "no" | "private"));
            if closed("access")
                || closed("motor_vehicle")
                || closed("motorcar")
                || tags.get("area") == Some(&"yes")
            {
                skip(&mut report, "closed_to_cars");
                return;
            }
            let implied_oneway = *highway == "motorway"
                || tags
                    .get("junction")
                    .is_some_and(|j| matches!(*j, "roundabout" | "circular"));
            let dir: i8 = match tags.get("oneway").copied() {
                Some("yes" | "true" | "1") => 1,
                Some("-1" | "reverse") => -1,
                Some("reversible" | "alternating") => {
                    skip(&mut report, "reversible");
                    return;
                }
                Some("no" | "false" | "0") => 0,
                _ if implied_oneway => 1,
                _ => 0,
            };
            let speed = tags
                .get("maxspeed")
                .and_then(|v| parse_maxspeed(v))
                .unwrap_or(default_speed);
            let refs: Vec<i64> = w.refs().collect();
            if refs.len() < 2 {
                skip(&mut report, "fewer_than_two_nodes");
                return;
            }
            report.ways_used += 1;
            ways.push((refs, speed, dir));
        })
        .map_err(bad)?;
    if ways.is_empty() {
        return Err(EngineError::Network(format!(
            "{}: no drivable roads ({} ways read)",
            path.display(),
            report.ways_read
        )));
    }
    let mut wanted: HashMap<i64, Option<(f64, f64)>> = HashMap::new();
    for (refs, _, _) in &ways {
        for r in refs {
            wanted.insert(*r, None);
        }
    }
    // Pass 2: coordinates of the nodes those ways use.
    ElementReader::from_path(path)
        .map_err(bad)?
        .for_each(|el| {
            let (id, lon, lat) = match el {
                Element::Node(n) => (n.id(), n.lon(), n.lat()),
                Element::DenseNode(n) => (n.id(), n.lon(), n.lat()),
                _ => return,
            };
            if let Some(slot) = wanted.get_mut(&id) {
                *slot = Some((lon, lat));
            }
        })
        .map_err(bad)?;
    let mut ids: Vec<i64> = wanted
        .iter()
        .filter(|(_, v)| v.is_some())
        .map(|(k, _)| *k)
        .collect();
    ids.sort_unstable();
    let index: HashMap<i64, u32> = ids
        .iter()
        .enumerate()
        .map(|(i, id)| (*id, i as u32))
        .collect();
    let nodes: Vec<(i64, f64, f64)> = ids
        .iter()
        .map(|id| {
            let (lon, lat) = wanted[id].expect("filtered to known nodes");
            (*id, lon, lat)
        })
        .collect();
    let mut edges = Vec::new();
    for (refs, speed_kmh, dir) in &ways {
        let mps = speed_kmh / 3.6;
        for pair in refs.windows(2) {
            let (Some(&a), Some(&b)) = (index.get(&pair[0]), index.get(&pair[1])) else {
                report.edges_missing_node += 1;
                continue;
            };
            let (_, lon1, lat1) = nodes[a as usize];
            let (_, lon2, lat2) = nodes[b as usize];
            let len = haversine_m(lon1, lat1, lon2, lat2);
            if *dir >= 0 {
                edges.push((a, b, len, mps));
            }
            if *dir <= 0 {
                edges.push((b, a, len, mps));
            }
        }
    }
    Ok(NetworkSource {
        nodes,
        edges,
        osm: report,
    })
}

/// The edges file paired with a `X.nodes.csv` file: `X.edges.csv`.
pub fn edges_path_for(nodes: &Path) -> Option<PathBuf> {
    let name = nodes.file_name()?.to_str()?;
    let stem = name.strip_suffix(".nodes.csv")?;
    Some(nodes.with_file_name(format!("{stem}.edges.csv")))
}

fn csv_columns(
    path: &Path,
    rdr: &mut csv::Reader<std::fs::File>,
    need: &[&str],
) -> Result<Vec<usize>> {
    let headers = rdr
        .headers()
        .map_err(|e| EngineError::Input {
            path: path.to_path_buf(),
            message: format!("no header: {e}"),
        })?
        .clone();
    need.iter()
        .map(|n| {
            headers
                .iter()
                .position(|h| h.trim().eq_ignore_ascii_case(n))
                .ok_or_else(|| EngineError::Input {
                    path: path.to_path_buf(),
                    message: format!("missing required column `{n}`"),
                })
        })
        .collect()
}

/// Reads the CSV pair `X.nodes.csv` + `X.edges.csv`.
pub fn read_csv_network(nodes_path: &Path) -> Result<NetworkSource> {
    let edges_path = edges_path_for(nodes_path).ok_or_else(|| EngineError::Input {
        path: nodes_path.to_path_buf(),
        message: "a CSV network is named X.nodes.csv, with X.edges.csv beside it".into(),
    })?;
    let open = |p: &Path| {
        csv::ReaderBuilder::new()
            .from_path(p)
            .map_err(|e| EngineError::Input {
                path: p.to_path_buf(),
                message: e.to_string(),
            })
    };
    let mut rdr = open(nodes_path)?;
    let cols = csv_columns(nodes_path, &mut rdr, &["osm_node_id", "lon", "lat"])?;
    let mut nodes = Vec::new();
    let mut index = HashMap::new();
    let mut report = OsmReport::default();
    let mut skipped_nodes = std::collections::HashSet::new();
    for (i, rec) in rdr.records().enumerate() {
        let line = i + 2;
        let err = |m: String| EngineError::Input {
            path: nodes_path.to_path_buf(),
            message: format!("line {line}: {m}"),
        };
        let rec = rec.map_err(|e| err(e.to_string()))?;
        let f = |k: usize| rec.get(cols[k]).unwrap_or("").trim();
        let id: i64 = f(0)
            .parse()
            .map_err(|_| err(format!("bad osm_node_id `{}`", f(0))))?;
        let lon: f64 = f(1)
            .parse()
            .map_err(|_| err(format!("bad lon `{}`", f(1))))?;
        let lat: f64 = f(2)
            .parse()
            .map_err(|_| err(format!("bad lat `{}`", f(2))))?;
        if let Some(why) = bad_node(lon, lat) {
            count(&mut report.nodes_skipped, why);
            skipped_nodes.insert(id);
            continue;
        }
        if index.insert(id, nodes.len() as u32).is_some() {
            return Err(err(format!("node {id} appears twice")));
        }
        nodes.push((id, lon, lat));
    }
    if nodes.is_empty() {
        return Err(EngineError::Network(format!(
            "{}: no usable nodes (skipped: {:?})",
            nodes_path.display(),
            report.nodes_skipped
        )));
    }
    let mut rdr = open(&edges_path)?;
    let cols = csv_columns(
        &edges_path,
        &mut rdr,
        &["from_node", "to_node", "length_m", "freespeed_mps"],
    )?;
    let mut edges = Vec::new();
    for (i, rec) in rdr.records().enumerate() {
        let line = i + 2;
        let err = |m: String| EngineError::Input {
            path: edges_path.clone(),
            message: format!("line {line}: {m}"),
        };
        let rec = rec.map_err(|e| err(e.to_string()))?;
        let f = |k: usize| rec.get(cols[k]).unwrap_or("").trim();
        let num = |k: usize, what: &str| {
            f(k).parse::<f64>()
                .map_err(|_| err(format!("bad {what} `{}`", f(k))))
        };
        let a: i64 = f(0)
            .parse()
            .map_err(|_| err(format!("bad from_node `{}`", f(0))))?;
        let b: i64 = f(1)
            .parse()
            .map_err(|_| err(format!("bad to_node `{}`", f(1))))?;
        let (len, speed) = (num(2, "length_m")?, num(3, "freespeed_mps")?);
        if let Some(why) = bad_edge(len, speed) {
            count(&mut report.edges_skipped, why);
            continue;
        }
        match (index.get(&a), index.get(&b)) {
            (Some(&x), Some(&y)) => edges.push((x, y, len, speed)),
            _ if skipped_nodes.contains(&a) || skipped_nodes.contains(&b) => {
                count(&mut report.edges_skipped, "node_skipped")
            }
            _ => report.edges_missing_node += 1,
        }
    }
    if edges.is_empty() {
        return Err(EngineError::Network(format!(
            "{}: no usable edges (skipped: {:?})",
            edges_path.display(),
            report.edges_skipped
        )));
    }
    Ok(NetworkSource {
        nodes,
        edges,
        osm: report,
    })
}

/// Reads a network by file name: `*.pbf` as OSM PBF, `*.nodes.csv` as the CSV pair.
pub fn read_network(path: &Path) -> Result<NetworkSource> {
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default()
        .to_ascii_lowercase();
    if name.ends_with(".pbf") {
        read_pbf(path)
    } else if name.ends_with(".nodes.csv") {
        read_csv_network(path)
    } else {
        Err(EngineError::Input {
            path: path.to_path_buf(),
            message: "unknown network format: expected an OSM PBF (*.osm.pbf) or a CSV pair (X.nodes.csv + X.edges.csv)".into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maxspeed_units() {
        assert_eq!(parse_maxspeed("40"), Some(40.0));
        assert!((parse_maxspeed("25 mph").unwrap() - 40.23).abs() < 0.01);
        assert_eq!(parse_maxspeed("50 km/h;30"), Some(50.0));
        assert_eq!(parse_maxspeed("signals"), None);
        assert_eq!(default_speed_kmh("footway"), None);
    }

    #[test]
    fn csv_pair_naming() {
        assert_eq!(
            edges_path_for(Path::new("/d/manhattan.nodes.csv")),
            Some(PathBuf::from("/d/manhattan.edges.csv"))
        );
        assert_eq!(edges_path_for(Path::new("/d/manhattan.csv")), None);
    }
}
