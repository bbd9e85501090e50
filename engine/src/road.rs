//! The road network: a directed petgraph graph with travel times, nearest-node snapping
//! through a bucket grid ([`nearest`]), and fastest routes by a contraction hierarchy ([`hierarchy`], built
//! once per network), with A* as the reference and the fallback.
//!
//! Every leg a vehicle drives — to a pickup, to a drop-off, to a dispatch target — is a
//! [`Route`]: the snapped start, the node sequence of the fastest path, the snapped end,
//! with the free-flow time at each point. The movement stage then stretches a route's
//! times to the leg's duration (the ETA model's answer, or a trip's recorded duration), so
//! vehicles follow real streets at the pace the simulation decided.
//!
//! Only the largest strongly connected component of an input network is kept: outside it
//! some routes would not exist, and a simulation must never find a vehicle stranded.

use crate::error::{EngineError, Result};
use glam::Vec2;
use petgraph::algo::tarjan_scc;
use petgraph::graph::{DiGraph, NodeIndex};
use petgraph::visit::EdgeRef;
use serde::{Deserialize, Serialize};
use smallvec::{SmallVec, smallvec};
use std::sync::{Arc, OnceLock};

mod hierarchy;
mod nearest;
pub use hierarchy::{CacheOutcome, Routing, WEIGHT_PER_SECOND};

/// Speed assumed on the straight stubs between a point and its nearest node, m/s
/// (about 20 km/h: manoeuvring in and out of the street network).
pub const ACCESS_SPEED_MPS: f32 = 5.5;

/// A road intersection or shape point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadNode {
    /// Position, local metres.
    pub pos: Vec2,
    /// Identifier in the source data (an OSM node id, or a generated index).
    pub source_id: i64,
}

/// A directed road segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadEdge {
    /// Length in metres.
    pub length_m: f32,
    /// Free-flow travel time in seconds.
    pub time_s: f32,
}

/// What building a network kept and dropped.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NetworkReport {
    /// Nodes given.
    pub nodes_in: usize,
    /// Edges given.
    pub edges_in: usize,
    /// Edges dropped because an end was unknown, the length or time was not positive and
    /// finite, or it was a self-loop.
    pub edges_invalid: usize,
    /// Strongly connected components found.
    pub components: usize,
    /// Nodes kept (the largest component).
    pub nodes_kept: usize,
    /// Edges kept.
    pub edges_kept: usize,
    /// Total length of kept edges, km.
    pub length_km: f64,
}

/// A fastest path between two points, with the free-flow time at every point.
///
/// Points and times are held inline up to two: a straight-line leg (every leg of the
/// paper's New York) allocates nothing for its route, where two vectors a leg were most
/// of the run's allocations (two legs a request, a pickup and a ride).
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Points from start to end, local metres (at least two).
    pub points: SmallVec<[Vec2; 2]>,
    /// Free-flow seconds from the start to each point (first is 0, non-decreasing).
    pub cum_time_s: SmallVec<[f32; 2]>,
    /// Length in metres.
    pub distance_m: f32,
}

impl Route {
    /// Free-flow duration in seconds.
    pub fn time_s(&self) -> f32 {
        *self
            .cum_time_s
            .last()
            .expect("a route has at least two points")
    }

    /// A straight two-point route (used when start and end snap to the same node).
    pub fn straight(from: Vec2, to: Vec2) -> Self {
        let d = from.distance(to);
        Route {
            points: smallvec![from, to],
            cum_time_s: smallvec![0.0, d / ACCESS_SPEED_MPS],
            distance_m: d,
        }
    }
}

/// The road graph, a resource of the world.
#[derive(Debug, Clone)]
pub struct RoadNetwork {
    graph: DiGraph<RoadNode, RoadEdge>,
    index: nearest::NodeGrid,
    max_speed_mps: f32,
    /// Set once, on the first route or from a cache; shared by clones (the graph never
    /// changes after building).
    router: Arc<OnceLock<hierarchy::Router>>,
}

impl RoadNetwork {
    /// Builds a network from nodes and `(from, to, edge)` triples (indices into `nodes`),
    /// keeping the largest strongly connected component.
    pub fn from_parts(
        nodes: Vec<RoadNode>,
        edges: impl IntoIterator<Item = (u32, u32, RoadEdge)>,
    ) -> Result<(Self, NetworkReport)> {
        let mut report = NetworkReport {
            nodes_in: nodes.len(),
            ..Default::default()
        };
        let mut full: DiGraph<RoadNode, RoadEdge> = DiGraph::with_capacity(nodes.len(), 0);
        for n in &nodes {
            full.add_node(*n);
        }
        for (a, b, e) in edges {
            report.edges_in += 1;
            let ok = (a as usize) < nodes.len()
                && (b as usize) < nodes.len()
                && a != b
                && e.length_m.is_finite()
                && e.length_m > 0.0
                && e.time_s.is_finite()
                && e.time_s > 0.0;
            if ok {
                full.add_edge(NodeIndex::new(a as usize), NodeIndex::new(b as usize), e);
            } else {
                report.edges_invalid += 1;
            }
        }
        let components = tarjan_scc(&full);
        report.components = components.len();
        let largest = components
            .into_iter()
            .max_by_key(|c| c.len())
            .filter(|c| c.len() >= 2)
            .ok_or_else(|| {
                EngineError::Network(format!(
                    "no two nodes are mutually reachable ({} nodes, {} valid edges given)",
                    report.nodes_in,
                    report.edges_in - report.edges_invalid
                ))
            })?;
        let mut keep: Vec<Option<NodeIndex>> = vec![None; full.node_count()];
        let mut sorted = largest;
        sorted.sort_unstable();
        let mut graph = DiGraph::with_capacity(sorted.len(), full.edge_count());
        for old in &sorted {
            keep[old.index()] = Some(graph.add_node(full[*old]));
        }
        let mut max_speed = 0.0f32;
        for e in full.edge_references() {
            if let (Some(a), Some(b)) = (keep[e.source().index()], keep[e.target().index()]) {
                let w = *e.weight();
                max_speed = max_speed.max(w.length_m / w.time_s);
                report.length_km += w.length_m as f64 / 1000.0;
                graph.add_edge(a, b, w);
            }
        }
        report.nodes_kept = graph.node_count();
        report.edges_kept = graph.edge_count();
        let positions: Vec<Vec2> = graph.node_weights().map(|n| n.pos).collect();
        let index = nearest::NodeGrid::new(&positions);
        Ok((
            RoadNetwork {
                graph,
                index,
                max_speed_mps: max_speed,
                router: Arc::new(OnceLock::new()),
            },
            report,
        ))
    }

    /// SHA-256 over every node position and edge, hex: the network's identity in cache keys.
    pub fn checksum(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        for n in self.graph.node_weights() {
            h.update(n.pos.x.to_le_bytes());
            h.update(n.pos.y.to_le_bytes());
        }
        for e in self.graph.edge_references() {
            h.update((e.source().index() as u32).to_le_bytes());
            h.update((e.target().index() as u32).to_le_bytes());
            h.update(e.weight().time_s.to_le_bytes());
        }
        format!("{:x}", h.finalize())
    }

    /// The graph.
    pub fn graph(&self) -> &DiGraph<RoadNode, RoadEdge> {
        &self.graph
    }

    /// Number of nodes.
    pub fn node_count(&self) -> usize {
        self.graph.node_count()
    }

    /// Position of a node.
    pub fn node_pos(&self, n: NodeIndex) -> Vec2 {
        self.graph[n].pos
    }

    /// Fastest free-flow speed on any edge, m/s (the A* heuristic divides by it).
    pub fn max_speed_mps(&self) -> f32 {
        self.max_speed_mps
    }

    /// South-west and north-east corners of the nodes' bounding box.
    pub fn bounds(&self) -> (Vec2, Vec2) {
        self.index.bounds()
    }

    /// The node nearest to a point.
    pub fn nearest_node(&self, p: Vec2) -> NodeIndex {
        NodeIndex::new(self.index.nearest(p) as usize)
    }

    /// Fastest node path by A* with the straight-line / top-speed heuristic (admissible,
    /// so the path is optimal). Returns the free-flow time and the nodes.
    ///
    /// Scores live in per-thread arrays indexed by node (reset lazily by a generation
    /// stamp) rather than in a hash map, and the heap breaks equal scores by node index,
    /// so the answer is the same on every run and every thread.
    pub fn shortest_path(&self, from: NodeIndex, to: NodeIndex) -> Option<(f32, Vec<NodeIndex>)> {
        use std::cell::RefCell;
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;

        #[derive(Default)]
        struct Scratch {
            g: Vec<f32>,
            parent: Vec<u32>,
            stamp: Vec<u32>,
            generation: u32,
        }
        thread_local! {
            static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
        }
        /// Heap entry: f = g + h as ordered bits (non-negative floats order like their
        /// bits), then node index.
        type Entry = Reverse<(u32, u32)>;

        let n = self.graph.node_count();
        let goal = self.graph[to].pos;
        let inv_speed = 1.0 / self.max_speed_mps;
        let h = |v: usize| self.graph[NodeIndex::new(v)].pos.distance(goal) * inv_speed;
        SCRATCH.with(|cell| {
            let mut sc = cell.borrow_mut();
            if sc.g.len() != n {
                *sc = Scratch {
                    g: vec![0.0; n],
                    parent: vec![0; n],
                    stamp: vec![0; n],
                    generation: 0,
                };
            }
            sc.generation = sc.generation.wrapping_add(1);
            if sc.generation == 0 {
                sc.stamp.iter_mut().for_each(|s| *s = 0);
                sc.generation = 1;
            }
            let generation = sc.generation;
            let (src, dst) = (from.index(), to.index());
            let mut heap: BinaryHeap<Entry> = BinaryHeap::new();
            sc.g[src] = 0.0;
            sc.parent[src] = src as u32;
            sc.stamp[src] = generation;
            heap.push(Reverse((h(src).to_bits(), src as u32)));
            while let Some(Reverse((f_bits, v))) = heap.pop() {
                let v = v as usize;
                let gv = sc.g[v];
                // Stale entry: a better path to v was found after this one was pushed.
                if f32::from_bits(f_bits) > gv + h(v) + 1e-3 {
                    continue;
                }
                if v == dst {
                    let mut path = vec![to];
                    let mut cur = v;
                    while cur != src {
                        cur = sc.parent[cur] as usize;
                        path.push(NodeIndex::new(cur));
                    }
                    path.reverse();
                    return Some((gv, path));
                }
                for e in self.graph.edges(NodeIndex::new(v)) {
                    let w = e.target().index();
                    let cand = gv + e.weight().time_s;
                    if sc.stamp[w] != generation || cand < sc.g[w] {
                        sc.stamp[w] = generation;
                        sc.g[w] = cand;
                        sc.parent[w] = v as u32;
                        heap.push(Reverse(((cand + h(w)).to_bits(), w as u32)));
                    }
                }
            }
            None
        })
    }

    /// Free-flow seconds along a node path (the fastest edge between consecutive nodes), or
    /// `None` if two consecutive nodes share no edge.
    pub fn path_time(&self, path: &[NodeIndex]) -> Option<f32> {
        let mut t = 0.0f32;
        for w in path.windows(2) {
            t += self.fastest_edge(w[0], w[1])?.time_s;
        }
        Some(t)
    }

    fn fastest_edge(&self, a: NodeIndex, b: NodeIndex) -> Option<RoadEdge> {
        self.graph
            .edges_connecting(a, b)
            .map(|e| *e.weight())
            .min_by(|x, y| x.time_s.total_cmp(&y.time_s))
    }

    /// The fastest route from one point to another, through their nearest nodes, by the
    /// contraction hierarchy (A* where the network has none, see [`RoadNetwork::routing`]).
    pub fn route(&self, from: Vec2, to: Vec2) -> Route {
        let (a, b) = (self.nearest_node(from), self.nearest_node(to));
        if a == b {
            return Route::straight(from, to);
        }
        self.hierarchy()
            .and_then(|h| h.path(a, b))
            .filter(|p| p.first() == Some(&a) && p.last() == Some(&b))
            .and_then(|p| self.assemble(from, to, &p))
            // A path that is not a chain of edges would be a hierarchy bug: A* decides.
            .unwrap_or_else(|| self.route_astar(from, to))
    }

    /// [`RoadNetwork::route`] by A* on every call: the reference the hierarchy is tested
    /// against.
    pub fn route_astar(&self, from: Vec2, to: Vec2) -> Route {
        let (a, b) = (self.nearest_node(from), self.nearest_node(to));
        if a == b {
            return Route::straight(from, to);
        }
        let (_, path) = self
            .shortest_path(a, b)
            .expect("the network is strongly connected, so every node pair has a path");
        self.assemble(from, to, &path)
            .expect("consecutive A* path nodes share an edge")
    }

    /// The route along a node path (at least one node), with straight stubs from `from` and
    /// to `to`, or `None` if two consecutive nodes share no edge.
    fn assemble(&self, from: Vec2, to: Vec2, path: &[NodeIndex]) -> Option<Route> {
        let mut points: SmallVec<[Vec2; 2]> = SmallVec::with_capacity(path.len() + 2);
        let mut cum: SmallVec<[f32; 2]> = SmallVec::with_capacity(path.len() + 2);
        let mut t = 0.0f32;
        let mut d = 0.0f32;
        points.push(from);
        cum.push(0.0);
        let first = self.graph[*path.first()?].pos;
        let stub = from.distance(first);
        d += stub;
        t += stub / ACCESS_SPEED_MPS;
        points.push(first);
        cum.push(t);
        for w in path.windows(2) {
            let e = self.fastest_edge(w[0], w[1])?;
            t += e.time_s;
            d += e.length_m;
            points.push(self.graph[w[1]].pos);
            cum.push(t);
        }
        let stub = points.last().expect("non-empty").distance(to);
        d += stub;
        t += stub / ACCESS_SPEED_MPS;
        points.push(to);
        cum.push(t);
        Some(Route {
            points,
            cum_time_s: cum,
            distance_m: d,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(x: f32, y: f32) -> RoadNode {
        RoadNode {
            pos: Vec2::new(x, y),
            source_id: 0,
        }
    }
    fn edge(len: f32, speed: f32) -> RoadEdge {
        RoadEdge {
            length_m: len,
            time_s: len / speed,
        }
    }

    #[test]
    fn keeps_largest_component_and_reports_drops() {
        // 0 <-> 1 <-> 2 strongly connected; 3 only reachable (one-way), 4 isolated.
        let nodes = vec![
            node(0.0, 0.0),
            node(100.0, 0.0),
            node(200.0, 0.0),
            node(300.0, 0.0),
            node(0.0, 500.0),
        ];
        let e = edge(100.0, 10.0);
        let edges = vec![
            (0, 1, e),
            (1, 0, e),
            (1, 2, e),
            (2, 1, e),
            (2, 3, e),
            (3, 3, e),
            (0, 9, e),
        ];
        let (net, rep) = RoadNetwork::from_parts(nodes, edges).unwrap();
        assert_eq!(rep.nodes_kept, 3);
        assert_eq!(rep.edges_kept, 4);
        assert_eq!(rep.edges_invalid, 2);
        assert_eq!(net.node_count(), 3);
        assert_eq!(net.nearest_node(Vec2::new(290.0, 0.0)).index(), 2);
    }

    #[test]
    fn routes_take_the_faster_way_and_are_at_least_straight_line_long() {
        // A square: direct slow edge 0->2, or fast detour 0->1->2.
        let nodes = vec![node(0.0, 0.0), node(500.0, 500.0), node(1000.0, 0.0)];
        let edges = vec![
            (0, 2, edge(1000.0, 5.0)),
            (2, 0, edge(1000.0, 5.0)),
            (0, 1, edge(707.0, 20.0)),
            (1, 2, edge(707.0, 20.0)),
        ];
        let (net, _) = RoadNetwork::from_parts(nodes, edges).unwrap();
        let r = net.route(Vec2::new(0.0, 10.0), Vec2::new(1000.0, -10.0));
        assert_eq!(r.points.len(), 5);
        assert!(r.distance_m >= 1000.0);
        assert!((r.time_s() - (1414.0 / 20.0 + 20.0 / ACCESS_SPEED_MPS)).abs() < 0.01);
        assert!(r.cum_time_s.windows(2).all(|w| w[1] >= w[0]));
    }

    /// A two-way grid whose edge times all differ (a hash of the edge's index), so
    /// shortest paths are unique.
    fn uneven_grid(n: u32) -> RoadNetwork {
        let mut nodes = Vec::new();
        for y in 0..n {
            for x in 0..n {
                nodes.push(node(x as f32 * 100.0, y as f32 * 100.0));
            }
        }
        let mut edges = Vec::new();
        let mut link = |a: u32, b: u32| {
            let k = edges.len() as u32;
            let time_s = 8.0 + (k.wrapping_mul(7919) % 1009) as f32 * 0.004_13;
            edges.push((
                a,
                b,
                RoadEdge {
                    length_m: 100.0,
                    time_s,
                },
            ));
        };
        for y in 0..n {
            for x in 0..n {
                let i = y * n + x;
                if x + 1 < n {
                    link(i, i + 1);
                    link(i + 1, i);
                }
                if y + 1 < n {
                    link(i, i + n);
                    link(i + n, i);
                }
            }
        }
        RoadNetwork::from_parts(nodes, edges).unwrap().0
    }

    fn points(n: usize, side: f32) -> Vec<Vec2> {
        (0..n)
            .map(|i| {
                let i = i as f32 + 0.5;
                Vec2::new(
                    (i * 0.618_034).fract() * side,
                    (i * 0.754_877_7).fract() * side,
                )
            })
            .collect()
    }

    #[test]
    fn the_hierarchy_routes_like_a_star() {
        let net = uneven_grid(12);
        assert_eq!(net.routing(), Routing::Pending);
        assert_eq!(net.prepare_routing(), Routing::Hierarchy);
        let (src, dst) = (points(60, 1100.0), points(61, 1100.0));
        for (a, b) in src.iter().zip(dst.iter().rev()) {
            let (ch, astar) = (net.route(*a, *b), net.route_astar(*a, *b));
            assert!((ch.time_s() - astar.time_s()).abs() < 1e-3, "{a} -> {b}");
            assert_eq!(ch.points, astar.points, "{a} -> {b}");
        }
    }

    #[test]
    fn times_below_the_hierarchys_resolution_fall_back_to_a_star() {
        let nodes = vec![node(0.0, 0.0), node(100.0, 0.0), node(200.0, 0.0)];
        let tiny = RoadEdge {
            length_m: 100.0,
            time_s: 1e-7,
        };
        let edges = vec![
            (0, 1, tiny),
            (1, 0, tiny),
            (1, 2, edge(100.0, 10.0)),
            (2, 1, edge(100.0, 10.0)),
        ];
        let (net, _) = RoadNetwork::from_parts(nodes, edges).unwrap();
        let Routing::AStar(why) = net.prepare_routing() else {
            panic!("{:?}", net.routing());
        };
        assert!(why.contains("1 µs"), "{why}");
        let r = net.route(Vec2::new(0.0, 0.0), Vec2::new(200.0, 0.0));
        assert_eq!(
            r,
            net.route_astar(Vec2::new(0.0, 0.0), Vec2::new(200.0, 0.0))
        );
        assert_eq!(r.points.len(), 5);
    }

    #[test]
    fn a_cached_hierarchy_is_used_only_for_its_own_network() {
        let dir = std::env::temp_dir().join(format!("movi_road_cache_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("h.json");
        let net = uneven_grid(9);
        net.write_hierarchy(&path).unwrap();
        // The same network built again: its cache is used and routes the same.
        let again = uneven_grid(9);
        assert_eq!(again.hierarchy_key(), net.hierarchy_key());
        assert_eq!(again.use_cached_hierarchy(&path), CacheOutcome::Cached);
        assert_eq!(again.routing(), Routing::Hierarchy);
        assert_eq!(again.use_cached_hierarchy(&path), CacheOutcome::AlreadySet);
        for (a, b) in points(30, 800.0).iter().zip(points(31, 800.0).iter().rev()) {
            assert_eq!(again.route(*a, *b), net.route(*a, *b));
        }
        // Another network (one more row of nodes) rebuilds.
        let other = uneven_grid(10);
        let CacheOutcome::Built(Some(why)) = other.use_cached_hierarchy(&path) else {
            panic!("another network's cache was used");
        };
        assert!(why.contains("another network"), "{why}");
        assert_eq!(other.routing(), Routing::Hierarchy);
        // A damaged file rebuilds; a missing one builds quietly.
        let mut bytes = std::fs::read(&path).unwrap();
        let last = bytes.len() - 2;
        bytes[last] = if bytes[last] == b'1' { b'2' } else { b'1' };
        std::fs::write(&path, &bytes).unwrap();
        let CacheOutcome::Built(Some(why)) = uneven_grid(9).use_cached_hierarchy(&path) else {
            panic!("a damaged cache was used");
        };
        assert!(why.contains("damaged"), "{why}");
        let missing = dir.join("none.json");
        assert_eq!(
            uneven_grid(9).use_cached_hierarchy(&missing),
            CacheOutcome::Built(None)
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_hierarchy_is_the_same_on_every_build() {
        let dir = std::env::temp_dir().join(format!("movi_road_det_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (p1, p2) = (dir.join("1.json"), dir.join("2.json"));
        uneven_grid(15).write_hierarchy(&p1).unwrap();
        uneven_grid(15).write_hierarchy(&p2).unwrap();
        assert!(std::fs::read(&p1).unwrap() == std::fs::read(&p2).unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_network_without_cycles_is_an_error() {
        let nodes = vec![node(0.0, 0.0), node(1.0, 0.0)];
        let err = RoadNetwork::from_parts(nodes, vec![(0, 1, edge(1.0, 1.0))]).unwrap_err();
        assert!(err.to_string().contains("mutually reachable"), "{err}");
    }
}
