//! Travel-time tables between regions (and zones): one Dijkstra per origin, in parallel.
//!
//! Policies plan with the travel time from every region to every other (RHC's τ_ij, the
//! DQN's reachability mask). A* per pair at paper scale is far too slow, so the tables are
//! computed once — from each origin's representative road node (the node nearest the
//! centre of its cells) a full Dijkstra over free-flow times — and stored with the
//! prepared scenario. Origins are independent, so they run on rayon's pool and are
//! collected in origin order: the table does not depend on the thread count.

use crate::road::RoadNetwork;
use glam::Vec2;
use petgraph::algo::dijkstra;
use petgraph::graph::NodeIndex;
use rayon::prelude::*;

/// Free-flow seconds between every pair of places.
#[derive(Debug, Clone, PartialEq)]
pub struct TravelTable {
    /// Place ids, in table order.
    pub ids: Vec<u32>,
    /// Representative node of each place.
    pub nodes: Vec<u32>,
    /// `seconds[i * n + j]`: from place i to place j (0 on the diagonal).
    pub seconds: Vec<f32>,
}

impl TravelTable {
    /// Builds the table for places given as `(id, centre)`.
    pub fn build(network: &RoadNetwork, places: &[(u32, Vec2)]) -> Self {
        let nodes: Vec<NodeIndex> = places
            .iter()
            .map(|(_, c)| network.nearest_node(*c))
            .collect();
        let n = places.len();
        let rows: Vec<Vec<f32>> = nodes
            .par_iter()
            .map(|&src| {
                let dist = dijkstra(network.graph(), src, None, |e| e.weight().time_s);
                nodes
                    .iter()
                    .map(|dst| *dist.get(dst).expect("the network is strongly connected"))
                    .collect()
            })
            .collect();
        let mut seconds = Vec::with_capacity(n * n);
        for r in rows {
            seconds.extend(r);
        }
        TravelTable {
            ids: places.iter().map(|p| p.0).collect(),
            nodes: nodes.iter().map(|n| n.index() as u32).collect(),
            seconds,
        }
    }

    /// Number of places.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether the table is empty.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Seconds from place index i to place index j.
    pub fn get(&self, i: usize, j: usize) -> f32 {
        self.seconds[i * self.ids.len() + j]
    }
}
