//! The hierarchy's query: `fast_paths`' bidirectional upward search, step for step, on a
//! leaner copy of its graph.
//!
//! `fast_paths::PathCalculator` is what every route used to call. Its search is sound but
//! pays for things a simulator asking millions of routes notices: two vectors allocated per
//! query for its start and end lists, per-node records of 32 bytes, an indirection through
//! the node ranks for every adjacency lookup, and — the largest — it keeps popping both
//! heaps until they are empty after the answer is known (each pop past the best weight is
//! discarded, so the heaps drain one entry per round).
//!
//! [`UpwardGraph::path`] runs the same algorithm: the same alternation of one forward and
//! one backward settle, the same stall-on-demand test, the same strict `<` for a better
//! meeting node, `std`'s `BinaryHeap` over items ordered by weight alone (as `fast_paths`'
//! `HeapItem`), fed the same pushes in the same order — so its heaps evolve identically and
//! it returns the same node path, ties between equal-weight paths included. It stops a
//! direction at the first pop past the best weight: nothing popped after that could relax
//! an edge or improve the meeting (the heap's minimum only grows once a direction stops
//! pushing), so stopping changes nothing but the time. Unit tests check the paths against
//! `PathCalculator` on graphs full of ties.
//!
//! The graph is read from `fast_paths`' own serialized form (its fields are private, its
//! serde names are not), and serializes back to the same bytes, so cached hierarchy files
//! keep their format.

use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

const INVALID: u32 = u32::MAX;

/// `fast_paths::FastGraph` field for field (its serialized form).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct RawGraph {
    num_nodes: usize,
    ranks: Vec<usize>,
    edges_fwd: Vec<RawEdge>,
    first_edge_ids_fwd: Vec<usize>,
    edges_bwd: Vec<RawEdge>,
    first_edge_ids_bwd: Vec<usize>,
}

/// `fast_paths::FastGraphEdge`.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct RawEdge {
    base_node: usize,
    adj_node: usize,
    weight: usize,
    replaced_in_edge: usize,
    replaced_out_edge: usize,
}

/// An edge as the search reads it.
#[derive(Debug, Clone, Copy)]
struct Edge {
    weight: u64,
    adj: u32,
}

/// An edge as unpacking reads it: its ends, or the two edges a shortcut replaces.
#[derive(Debug, Clone, Copy)]
struct Unpack {
    base: u32,
    adj: u32,
    /// `INVALID` for an original edge.
    replaced_in: u32,
    replaced_out: u32,
}

/// One direction of the hierarchy: per node the range of its upward edges.
#[derive(Debug, Clone)]
struct Side {
    range: Vec<(u32, u32)>,
    edges: Vec<Edge>,
    unpack: Vec<Unpack>,
}

/// The hierarchy in the form [`UpwardGraph::path`] searches.
#[derive(Debug, Clone)]
pub(super) struct UpwardGraph {
    raw: RawGraph,
    fwd: Side,
    bwd: Side,
}

impl RawGraph {
    /// `fast_paths`' graph, through its serialized form.
    pub(super) fn from_fast_graph(g: &fast_paths::FastGraph) -> Result<Self, String> {
        let bytes = serde_json::to_vec(g).map_err(|e| e.to_string())?;
        serde_json::from_slice(&bytes).map_err(|e| format!("malformed graph: {e}"))
    }
}

impl UpwardGraph {
    /// The search form of `raw`, or why it is not a well-formed hierarchy.
    pub(super) fn new(raw: RawGraph) -> Result<Self, String> {
        let n = raw.num_nodes;
        if raw.ranks.len() != n
            || raw.first_edge_ids_fwd.len() != n + 1
            || raw.first_edge_ids_bwd.len() != n + 1
        {
            return Err(format!(
                "a hierarchy of {n} nodes with arrays of other lengths"
            ));
        }
        let fits = |v: usize| v < INVALID as usize;
        if !fits(n) || !fits(raw.edges_fwd.len()) || !fits(raw.edges_bwd.len()) {
            return Err("a hierarchy too large for 32-bit node and edge ids".into());
        }
        let side = |first: &[usize], edges: &[RawEdge]| -> Result<Side, String> {
            let id = |v: usize, bound: usize| -> Result<u32, String> {
                if v == usize::MAX {
                    Ok(INVALID)
                } else if v < bound {
                    Ok(v as u32)
                } else {
                    Err(format!("an id {v} out of range (below {bound})"))
                }
            };
            let mut range = Vec::with_capacity(n);
            for &r in &raw.ranks {
                if r >= n {
                    return Err(format!("a rank {r} of {n} nodes"));
                }
                let (b, e) = (first[r], first[r + 1]);
                if b > e || e > edges.len() {
                    return Err(format!("an edge range {b}..{e} of {} edges", edges.len()));
                }
                range.push((b as u32, e as u32));
            }
            let mut search = Vec::with_capacity(edges.len());
            let mut unpack = Vec::with_capacity(edges.len());
            for e in edges {
                let u = Unpack {
                    base: id(e.base_node, n)?,
                    adj: id(e.adj_node, n)?,
                    // Checked against the other side's edge count below.
                    replaced_in: id(e.replaced_in_edge, INVALID as usize)?,
                    replaced_out: id(e.replaced_out_edge, INVALID as usize)?,
                };
                if u.base == INVALID || u.adj == INVALID {
                    return Err("an edge without both ends".into());
                }
                if (u.replaced_in == INVALID) != (u.replaced_out == INVALID) {
                    return Err("a shortcut replacing only one edge".into());
                }
                if e.weight as u64 >= u64::MAX / 4 {
                    return Err(format!("an edge weight {} too large", e.weight));
                }
                search.push(Edge {
                    weight: e.weight as u64,
                    adj: u.adj,
                });
                unpack.push(u);
            }
            Ok(Side {
                range,
                edges: search,
                unpack,
            })
        };
        let fwd = side(&raw.first_edge_ids_fwd, &raw.edges_fwd)?;
        let bwd = side(&raw.first_edge_ids_bwd, &raw.edges_bwd)?;
        // A shortcut's replaced edges index the other side's arrays too: check both.
        let (nf, nb) = (fwd.edges.len() as u32, bwd.edges.len() as u32);
        for s in [&fwd, &bwd] {
            for u in &s.unpack {
                if u.replaced_in != INVALID && (u.replaced_in >= nb || u.replaced_out >= nf) {
                    return Err("a shortcut replacing an edge that does not exist".into());
                }
            }
        }
        Ok(UpwardGraph { raw, fwd, bwd })
    }

    /// Node count.
    pub(super) fn node_count(&self) -> usize {
        self.raw.num_nodes
    }

    /// Upward edges (forward, backward).
    pub(super) fn edge_counts(&self) -> (usize, usize) {
        (self.fwd.edges.len(), self.bwd.edges.len())
    }

    /// The graph as `fast_paths` serializes its own (the cache file's body).
    pub(super) fn raw(&self) -> &RawGraph {
        &self.raw
    }

    /// The fastest node path from `start` to `end` (both `< node_count()`) as
    /// `fast_paths::PathCalculator::calc_path` finds it, or `None` if there is none.
    pub(super) fn path(&self, search: &mut Search, start: u32, end: u32) -> Option<Vec<u32>> {
        search.reset(self.node_count());
        let (f, b) = (&mut search.fwd, &mut search.bwd);
        let mut best = u64::MAX;
        let mut meeting = INVALID;
        if start == end {
            best = 0;
            meeting = end;
        }
        f.update(start, 0, start, INVALID);
        f.heap.push(Item::new(0, start));
        b.update(end, 0, end, INVALID);
        b.heap.push(Item::new(0, end));
        let (mut f_on, mut b_on) = (true, true);
        while f_on || b_on {
            if f_on {
                f_on = step(&self.fwd, &self.bwd, f, b, &mut best, &mut meeting);
            }
            if b_on {
                b_on = step(&self.bwd, &self.fwd, b, f, &mut best, &mut meeting);
            }
        }
        if meeting == INVALID {
            return None;
        }
        let mut nodes = Vec::new();
        let mut node = meeting;
        while f.data[node as usize].inc_edge != INVALID {
            self.unpack_fwd(&mut nodes, f.data[node as usize].inc_edge, true);
            node = f.data[node as usize].parent;
        }
        nodes.reverse();
        node = meeting;
        while b.data[node as usize].inc_edge != INVALID {
            self.unpack_bwd(&mut nodes, b.data[node as usize].inc_edge, false);
            node = b.data[node as usize].parent;
        }
        // The backward tree's root stores the end node as its own parent.
        nodes.push(node);
        Some(nodes)
    }

    fn unpack_fwd(&self, nodes: &mut Vec<u32>, edge: u32, reverse: bool) {
        let u = self.fwd.unpack[edge as usize];
        if u.replaced_in == INVALID {
            nodes.push(u.base);
        } else if reverse {
            self.unpack_fwd(nodes, u.replaced_out, reverse);
            self.unpack_bwd(nodes, u.replaced_in, reverse);
        } else {
            self.unpack_bwd(nodes, u.replaced_in, reverse);
            self.unpack_fwd(nodes, u.replaced_out, reverse);
        }
    }

    fn unpack_bwd(&self, nodes: &mut Vec<u32>, edge: u32, reverse: bool) {
        let u = self.bwd.unpack[edge as usize];
        if u.replaced_in == INVALID {
            nodes.push(u.adj);
        } else if reverse {
            self.unpack_fwd(nodes, u.replaced_out, reverse);
            self.unpack_bwd(nodes, u.replaced_in, reverse);
        } else {
            self.unpack_bwd(nodes, u.replaced_in, reverse);
            self.unpack_fwd(nodes, u.replaced_out, reverse);
        }
    }
}

/// One settle of one direction (`fast_paths`' inner loop): pops until it settles a node,
/// stalls or discards entries on the way. Returns whether the direction goes on: `false`
/// once its heap is empty or its minimum is past the best weight.
fn step(
    this: &Side,
    other: &Side,
    s: &mut SearchSide,
    o: &SearchSide,
    best: &mut u64,
    meeting: &mut u32,
) -> bool {
    while let Some(curr) = s.heap.pop() {
        let v = curr.node as usize;
        if s.settled(v) {
            continue;
        }
        if curr.weight > *best {
            return false;
        }
        // Stall on demand: reached more cheaply through a higher node of this direction's
        // search along one of the other side's edges into it.
        let (sb, se) = other.range[v];
        let stalled = other.edges[sb as usize..se as usize].iter().any(|e| {
            let w = s.weight(e.adj as usize);
            w != u64::MAX && w + e.weight < curr.weight
        });
        if stalled {
            continue;
        }
        let (b, e) = this.range[v];
        for id in b..e {
            let edge = this.edges[id as usize];
            let w = curr.weight + edge.weight;
            if w < s.weight(edge.adj as usize) {
                s.update(edge.adj, w, curr.node, id);
                s.heap.push(Item::new(w, edge.adj));
            }
        }
        s.data[v].settled = true;
        let ow = o.weight(v);
        if ow != u64::MAX && curr.weight + ow < *best {
            *best = curr.weight + ow;
            *meeting = curr.node;
        }
        return true;
    }
    false
}

/// Per-thread search state, reused across queries (O(nodes) to allocate).
#[derive(Debug, Default)]
pub(super) struct Search {
    fwd: SearchSide,
    bwd: SearchSide,
}

impl Search {
    fn reset(&mut self, nodes: usize) {
        self.fwd.reset(nodes);
        self.bwd.reset(nodes);
    }
}

#[derive(Debug, Clone, Copy)]
struct NodeData {
    weight: u64,
    parent: u32,
    inc_edge: u32,
    /// The query this record belongs to (an older one: the node is unreached).
    stamp: u32,
    settled: bool,
}

#[derive(Debug, Default)]
struct SearchSide {
    data: Vec<NodeData>,
    stamp: u32,
    heap: BinaryHeap<Item>,
}

impl SearchSide {
    fn reset(&mut self, nodes: usize) {
        self.heap.clear();
        if self.data.len() != nodes || self.stamp == u32::MAX {
            self.data = vec![
                NodeData {
                    weight: u64::MAX,
                    parent: INVALID,
                    inc_edge: INVALID,
                    stamp: 0,
                    settled: false,
                };
                nodes
            ];
            self.stamp = 0;
        }
        self.stamp += 1;
    }

    fn weight(&self, v: usize) -> u64 {
        let d = &self.data[v];
        if d.stamp == self.stamp {
            d.weight
        } else {
            u64::MAX
        }
    }

    fn settled(&self, v: usize) -> bool {
        let d = &self.data[v];
        d.stamp == self.stamp && d.settled
    }

    fn update(&mut self, v: u32, weight: u64, parent: u32, inc_edge: u32) {
        self.data[v as usize] = NodeData {
            weight,
            parent,
            inc_edge,
            stamp: self.stamp,
            settled: false,
        };
    }
}

/// A heap entry ordered by weight alone, smallest first — `fast_paths`' `HeapItem`, so
/// that `BinaryHeap` breaks ties between equal weights the same way.
#[derive(Debug, Clone, Copy)]
struct Item {
    weight: u64,
    node: u32,
}

impl Item {
    fn new(weight: u64, node: u32) -> Self {
        Item { weight, node }
    }
}

impl PartialEq for Item {
    fn eq(&self, other: &Self) -> bool {
        self.weight == other.weight
    }
}

impl Eq for Item {}

impl PartialOrd for Item {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Item {
    fn cmp(&self, other: &Self) -> Ordering {
        self.weight.cmp(&other.weight).reverse()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fast_paths::InputGraph;
    use rand::{Rng, SeedableRng};

    /// A grid of `side × side` nodes with two-way edges of few distinct weights (so most
    /// pairs have many fastest paths), plus some one-way diagonals.
    fn tied_grid(side: usize, seed: u64) -> InputGraph {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut g = InputGraph::new();
        let id = |r: usize, c: usize| r * side + c;
        for r in 0..side {
            for c in 0..side {
                for (rr, cc) in [(r + 1, c), (r, c + 1)] {
                    if rr < side && cc < side {
                        let w = [10, 10, 10, 20][rng.random_range(0..4)];
                        g.add_edge(id(r, c), id(rr, cc), w);
                        g.add_edge(id(rr, cc), id(r, c), w);
                    }
                }
                if r + 1 < side && c + 1 < side && rng.random::<f32>() < 0.1 {
                    g.add_edge(id(r, c), id(r + 1, c + 1), 20);
                }
            }
        }
        g.freeze();
        g
    }

    fn same_paths_as_fast_paths(input: &InputGraph, pairs: usize, seed: u64) {
        let fast = fast_paths::prepare(input);
        let raw = RawGraph::from_fast_graph(&fast).unwrap();
        assert_eq!(
            serde_json::to_vec(&raw).unwrap(),
            serde_json::to_vec(&fast).unwrap(),
            "the copy serializes as fast_paths' own graph"
        );
        let g = UpwardGraph::new(raw).unwrap();
        let mut calc = fast_paths::create_calculator(&fast);
        let mut search = Search::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n = g.node_count();
        let mut long = 0;
        for i in 0..pairs {
            let (a, b) = (rng.random_range(0..n), rng.random_range(0..n));
            let reference = calc
                .calc_path(&fast, a, b)
                .map(|p| p.get_nodes().iter().map(|&v| v as u32).collect::<Vec<_>>());
            let ours = g.path(&mut search, a as u32, b as u32);
            assert_eq!(ours, reference, "pair {i}: {a} -> {b}");
            long += usize::from(ours.as_ref().is_some_and(|p| p.len() > 6));
        }
        assert!(long > pairs / 2, "the pairs exercised few long paths");
    }

    #[test]
    fn the_same_paths_as_fast_paths_where_paths_tie() {
        for seed in 0..4 {
            same_paths_as_fast_paths(&tied_grid(24, seed), 1500, 100 + seed);
        }
    }

    #[test]
    fn the_same_answer_where_there_is_no_path() {
        // Two one-way chains: 0 -> 1 -> 2, 3 -> 4; nothing leads from 2 to 3.
        let mut input = InputGraph::new();
        for (a, b, w) in [(0, 1, 5), (1, 2, 5), (3, 4, 5), (2, 0, 7)] {
            input.add_edge(a, b, w);
        }
        input.freeze();
        let fast = fast_paths::prepare(&input);
        let g = UpwardGraph::new(RawGraph::from_fast_graph(&fast).unwrap()).unwrap();
        let mut calc = fast_paths::create_calculator(&fast);
        let mut search = Search::default();
        for a in 0..5 {
            for b in 0..5 {
                let reference = calc
                    .calc_path(&fast, a, b)
                    .map(|p| p.get_nodes().iter().map(|&v| v as u32).collect::<Vec<_>>());
                assert_eq!(
                    g.path(&mut search, a as u32, b as u32),
                    reference,
                    "{a} -> {b}"
                );
            }
        }
    }

    #[test]
    fn a_damaged_graph_is_refused() {
        let fast = fast_paths::prepare(&tied_grid(5, 1));
        let good = RawGraph::from_fast_graph(&fast).unwrap();
        let mut bad = good.clone();
        bad.ranks[3] = 999;
        assert!(UpwardGraph::new(bad).unwrap_err().contains("rank"));
        let mut bad = good.clone();
        bad.first_edge_ids_fwd.pop();
        assert!(UpwardGraph::new(bad).is_err());
        let mut bad = good.clone();
        bad.edges_fwd[0].adj_node = 1 << 40;
        assert!(UpwardGraph::new(bad).unwrap_err().contains("out of range"));
        assert!(UpwardGraph::new(good).is_ok());
    }
}
