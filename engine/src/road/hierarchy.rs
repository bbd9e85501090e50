//! The contraction hierarchy behind [`RoadNetwork::route`]: built once per network with
//! `fast_paths`, queried by a bidirectional upward search, unpacked to the full node path.
//!
//! A* on Manhattan settles thousands of nodes per request (0.3 ms); the hierarchy answers
//! in microseconds. It works on integer weights, so free-flow times become whole
//! microseconds ([`WEIGHT_PER_SECOND`]): finer than f32 resolves a several-second edge, so
//! the fastest path is the same as A*'s except between paths whose times tie to within
//! rounding. The route's times are then added up from the f32 edges of the path, exactly
//! as for A*.
//!
//! A network whose times do not fit that resolution (an edge under a microsecond, or so
//! long that sums could overflow), or whose hierarchy disagrees with A* on a few probe
//! pairs, keeps routing by A*: [`RoadNetwork::routing`] gives the reason, printed once to
//! stderr when it happens.
//!
//! The hierarchy can be cached in a file keyed by [`RoadNetwork::hierarchy_key`] (a
//! prepared scenario stores one): a file written for another network, for another format,
//! or damaged is ignored and the hierarchy rebuilt, never used.

use super::RoadNetwork;
use crate::error::{EngineError, Result};
use fast_paths::{FastGraph, InputGraph, PathCalculator};
use petgraph::graph::NodeIndex;
use petgraph::visit::EdgeRef;
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// Hierarchy weight units per second of free-flow time (microseconds).
pub const WEIGHT_PER_SECOND: f64 = 1e6;

/// Largest edge weight accepted (about 11.6 days): sums over any path stay far below
/// `usize::MAX`, so the search cannot overflow.
const MAX_EDGE_WEIGHT: f64 = 1e12;

/// Format tag of a cached hierarchy file.
const CACHE_FORMAT: &str = "movi-hierarchy/1";

/// Probe pairs checked against A* after a build or a load.
const PROBES: usize = 8;

/// How a network routes.
#[derive(Debug, Clone, PartialEq)]
pub enum Routing {
    /// Not decided yet: the hierarchy is built on the first route.
    Pending,
    /// Contraction hierarchy.
    Hierarchy,
    /// A* on every request, with the reason the hierarchy could not be used.
    AStar(String),
}

/// Where the hierarchy of [`RoadNetwork::use_cached_hierarchy`] came from.
#[derive(Debug, Clone, PartialEq)]
pub enum CacheOutcome {
    /// Read from the file.
    Cached,
    /// Built: the file was missing, or unusable for the given reason.
    Built(Option<String>),
    /// The network had already decided how it routes; the file was not read.
    AlreadySet,
}

/// A prepared hierarchy.
pub(super) struct Hierarchy {
    graph: FastGraph,
    /// Distinguishes hierarchies for the per-thread search state.
    id: u64,
}

impl std::fmt::Debug for Hierarchy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hierarchy")
            .field("nodes", &self.graph.get_num_nodes())
            .field("out_edges", &self.graph.get_num_out_edges())
            .field("in_edges", &self.graph.get_num_in_edges())
            .finish()
    }
}

/// The router a network settled on.
#[derive(Debug)]
pub(super) enum Router {
    Hierarchy(Hierarchy),
    AStar(String),
}

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

thread_local! {
    /// Search state of the last hierarchy this thread queried (O(nodes) to allocate).
    static CALCULATOR: RefCell<Option<(u64, PathCalculator)>> = const { RefCell::new(None) };
}

impl Hierarchy {
    fn new(graph: FastGraph) -> Self {
        Hierarchy {
            graph,
            id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
        }
    }

    /// The fastest node path, or `None` if the hierarchy finds none.
    pub(super) fn path(&self, from: NodeIndex, to: NodeIndex) -> Option<Vec<NodeIndex>> {
        CALCULATOR.with(|cell| {
            let mut slot = cell.borrow_mut();
            if slot.as_ref().is_none_or(|(id, _)| *id != self.id) {
                *slot = Some((self.id, fast_paths::create_calculator(&self.graph)));
            }
            let (_, calc) = slot.as_mut().expect("just set");
            let p = calc.calc_path(&self.graph, from.index(), to.index())?;
            Some(p.get_nodes().iter().map(|&n| NodeIndex::new(n)).collect())
        })
    }
}

/// Integer weights of the network's edges, or why they do not fit.
fn input_graph(net: &RoadNetwork) -> std::result::Result<InputGraph, String> {
    let mut input = InputGraph::new();
    for e in net.graph.edge_references() {
        let t = e.weight().time_s;
        let w = (t as f64 * WEIGHT_PER_SECOND).round();
        if !(1.0..=MAX_EDGE_WEIGHT).contains(&w) {
            return Err(format!(
                "edge {} -> {} takes {t} s, outside the hierarchy's range of 1 µs to {} s",
                e.source().index(),
                e.target().index(),
                MAX_EDGE_WEIGHT / WEIGHT_PER_SECOND
            ));
        }
        input.add_edge(e.source().index(), e.target().index(), w as usize);
    }
    input.freeze();
    if input.get_num_nodes() != net.node_count() {
        return Err(format!(
            "the hierarchy's input has {} nodes, the network {}",
            input.get_num_nodes(),
            net.node_count()
        ));
    }
    Ok(input)
}

/// Checks a hierarchy against A* on a few spread-out node pairs.
fn probe(net: &RoadNetwork, h: &Hierarchy) -> std::result::Result<(), String> {
    let n = net.node_count();
    if h.graph.get_num_nodes() != n {
        return Err(format!(
            "the hierarchy has {} nodes, the network {n}",
            h.graph.get_num_nodes()
        ));
    }
    for i in 0..PROBES {
        // Deterministic, spread over the index range, both directions.
        let a = NodeIndex::new(i * n / PROBES);
        let b = NodeIndex::new((n - 1 - i * n / (2 * PROBES)) % n);
        let (a, b) = if i % 2 == 0 { (a, b) } else { (b, a) };
        if a == b {
            continue;
        }
        let reference = net.shortest_path(a, b).map(|(t, _)| t);
        let found = h.path(a, b).and_then(|p| net.path_time(&p));
        match (reference, found) {
            (Some(r), Some(f)) if (r - f).abs() <= 1e-3 + 1e-5 * r => {}
            (r, f) => {
                return Err(format!(
                    "the hierarchy disagrees with A* from node {} to {}: {f:?} s against {r:?} s",
                    a.index(),
                    b.index()
                ));
            }
        }
    }
    Ok(())
}

/// Builds and checks the hierarchy, or says why A* stays.
pub(super) fn build(net: &RoadNetwork) -> Router {
    let h = match input_graph(net) {
        Ok(input) => Hierarchy::new(fast_paths::prepare(&input)),
        Err(why) => return Router::AStar(why),
    };
    match probe(net, &h) {
        Ok(()) => Router::Hierarchy(h),
        Err(why) => Router::AStar(why),
    }
}

/// First line of a cache file; the serialized [`FastGraph`] follows.
#[derive(Serialize, Deserialize)]
struct CacheHeader {
    format: String,
    network: String,
    graph_sha256: String,
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    format!("{:x}", Sha256::digest(bytes))
}

/// Reads a cached hierarchy for `net`, or says why it cannot be used.
fn read_cache(net: &RoadNetwork, path: &Path) -> std::result::Result<Hierarchy, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("unreadable: {e}"))?;
    let split = bytes
        .iter()
        .position(|&b| b == b'\n')
        .ok_or("no header line")?;
    let header: CacheHeader =
        serde_json::from_slice(&bytes[..split]).map_err(|e| format!("malformed header: {e}"))?;
    if header.format != CACHE_FORMAT {
        return Err(format!(
            "format `{}`, expected `{CACHE_FORMAT}`",
            header.format
        ));
    }
    let key = net.hierarchy_key();
    if header.network != key {
        return Err(format!(
            "built for another network (checksum {}, this one {key})",
            header.network
        ));
    }
    let body = &bytes[split + 1..];
    if sha256_hex(body) != header.graph_sha256 {
        return Err("damaged (the graph's checksum does not match)".into());
    }
    let graph: FastGraph =
        serde_json::from_slice(body).map_err(|e| format!("malformed graph: {e}"))?;
    let h = Hierarchy::new(graph);
    probe(net, &h)?;
    Ok(h)
}

impl RoadNetwork {
    fn router(&self) -> &Router {
        self.router.get_or_init(|| {
            let r = build(self);
            if let Router::AStar(why) = &r {
                eprintln!("movi: road routing falls back to A*: {why}");
            }
            r
        })
    }

    /// The hierarchy, if this network routes by one (building it on first use).
    pub(super) fn hierarchy(&self) -> Option<&Hierarchy> {
        match self.router() {
            Router::Hierarchy(h) => Some(h),
            Router::AStar(_) => None,
        }
    }

    /// How this network routes, without building anything.
    pub fn routing(&self) -> Routing {
        match self.router.get() {
            None => Routing::Pending,
            Some(Router::Hierarchy(_)) => Routing::Hierarchy,
            Some(Router::AStar(why)) => Routing::AStar(why.clone()),
        }
    }

    /// Builds the routing hierarchy now (otherwise the first route does) and says how the
    /// network routes.
    pub fn prepare_routing(&self) -> Routing {
        self.router();
        self.routing()
    }

    /// SHA-256 of what the hierarchy depends on (node count, every edge's ends and time,
    /// the weight resolution), hex: the key of a cached hierarchy. Unlike
    /// [`RoadNetwork::checksum`] it ignores positions, which a prepared scenario stores as
    /// longitude and latitude and so reads back a rounding apart.
    pub fn hierarchy_key(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(CACHE_FORMAT.as_bytes());
        h.update(WEIGHT_PER_SECOND.to_le_bytes());
        h.update((self.graph.node_count() as u64).to_le_bytes());
        for e in self.graph.edge_references() {
            h.update((e.source().index() as u32).to_le_bytes());
            h.update((e.target().index() as u32).to_le_bytes());
            h.update(e.weight().time_s.to_le_bytes());
        }
        format!("{:x}", h.finalize())
    }

    /// Writes the hierarchy (built if needed) to `path`. A network that routes by A*
    /// writes nothing.
    pub fn write_hierarchy(&self, path: &Path) -> Result<()> {
        let Some(h) = self.hierarchy() else {
            return Ok(());
        };
        let body = serde_json::to_vec(&h.graph).map_err(|e| EngineError::Network(e.to_string()))?;
        let header = CacheHeader {
            format: CACHE_FORMAT.into(),
            network: self.hierarchy_key(),
            graph_sha256: sha256_hex(&body),
        };
        let mut out =
            serde_json::to_vec(&header).map_err(|e| EngineError::Network(e.to_string()))?;
        out.push(b'\n');
        out.extend_from_slice(&body);
        std::fs::write(path, out).map_err(|e| EngineError::Io {
            path: path.to_path_buf(),
            source: e,
        })
    }

    /// Routes by the hierarchy cached at `path` if it was written for this network (same
    /// [`RoadNetwork::hierarchy_key`]), intact, and agrees with A* on the probe pairs;
    /// otherwise builds it. A file that exists but cannot be used is reported on stderr.
    pub fn use_cached_hierarchy(&self, path: &Path) -> CacheOutcome {
        if self.router.get().is_some() {
            return CacheOutcome::AlreadySet;
        }
        let (router, outcome) = if !path.exists() {
            (build(self), CacheOutcome::Built(None))
        } else {
            match read_cache(self, path) {
                Ok(h) => (Router::Hierarchy(h), CacheOutcome::Cached),
                Err(why) => {
                    eprintln!(
                        "movi: cached road hierarchy {} not used, rebuilding: {why}",
                        path.display()
                    );
                    (build(self), CacheOutcome::Built(Some(why)))
                }
            }
        };
        if let Router::AStar(why) = &router {
            eprintln!("movi: road routing falls back to A*: {why}");
        }
        if self.router.set(router).is_err() {
            return CacheOutcome::AlreadySet;
        }
        outcome
    }
}
