//! Nearest road node to a point: a uniform bucket grid over the nodes.
//!
//! Every route snaps both of its ends to their nearest nodes, so a paper-scale day asks
//! this about two million times. An R-tree answered it through a heap of candidate
//! subtrees (a tenth of a no-dispatch day's time, measured with `perf`); the nodes never
//! move after the network is built, so a flat grid with about two nodes per bucket,
//! searched ring by ring from the query's bucket, answers in a handful of buckets.
//!
//! Distances are compared squared, in `f32`, as the R-tree did; equal squared distances
//! go to the smaller node index, so the answer never depends on build or thread order.

use glam::Vec2;

/// Nodes bucketed by position (their indices, sorted within each bucket by nothing in
/// particular: ties are broken explicitly).
#[derive(Debug, Clone)]
pub(super) struct NodeGrid {
    min: Vec2,
    max: Vec2,
    bucket_m: f32,
    inv_bucket: f32,
    cols: i32,
    rows: i32,
    /// Bucket `b` holds `items[starts[b]..starts[b + 1]]`.
    starts: Vec<u32>,
    items: Vec<(u32, Vec2)>,
}

impl NodeGrid {
    /// A grid over `points` (at least one), indexed by their position in the slice.
    pub(super) fn new(points: &[Vec2]) -> Self {
        assert!(!points.is_empty(), "a node grid needs at least one node");
        let (mut min, mut max) = (points[0], points[0]);
        for p in points {
            min = min.min(*p);
            max = max.max(*p);
        }
        let extent = (max - min).max(Vec2::splat(1.0));
        // About two nodes per bucket on average.
        let bucket_m = ((extent.x * extent.y) / (points.len() as f32 / 2.0))
            .sqrt()
            .max(1.0);
        let cols = ((extent.x / bucket_m).ceil() as i32).clamp(1, 1 << 14);
        let rows = ((extent.y / bucket_m).ceil() as i32).clamp(1, 1 << 14);
        let mut grid = NodeGrid {
            min,
            max,
            bucket_m,
            inv_bucket: 1.0 / bucket_m,
            cols,
            rows,
            starts: Vec::new(),
            items: Vec::new(),
        };
        let mut counts = vec![0u32; (cols * rows) as usize + 1];
        let buckets: Vec<usize> = points.iter().map(|p| grid.bucket_of(*p)).collect();
        for &b in &buckets {
            counts[b + 1] += 1;
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let mut fill = counts.clone();
        let mut items = vec![(0u32, Vec2::ZERO); points.len()];
        for (i, (&b, p)) in buckets.iter().zip(points).enumerate() {
            items[fill[b] as usize] = (i as u32, *p);
            fill[b] += 1;
        }
        grid.starts = counts;
        grid.items = items;
        grid
    }

    /// South-west and north-east corners of the nodes' bounding box.
    pub(super) fn bounds(&self) -> (Vec2, Vec2) {
        (self.min, self.max)
    }

    fn bucket_xy(&self, p: Vec2) -> (i32, i32) {
        // Truncation, not `floor`: they differ only on (-1, 0), clamped to 0 either way.
        let q = (p - self.min) * self.inv_bucket;
        (
            (q.x as i32).clamp(0, self.cols - 1),
            (q.y as i32).clamp(0, self.rows - 1),
        )
    }

    fn bucket_of(&self, p: Vec2) -> usize {
        let (x, y) = self.bucket_xy(p);
        (y * self.cols + x) as usize
    }

    /// Index of the node nearest to `q` (smallest squared distance, then smallest index).
    pub(super) fn nearest(&self, q: Vec2) -> u32 {
        let (cx, cy) = self.bucket_xy(q);
        let mut best: Option<(f32, u32)> = None;
        let max_ring = self.cols.max(self.rows);
        for ring in 0..=max_ring {
            // Every node in ring r lies at least (r - 1) buckets from q (also when q is
            // outside the grid: clamping only moves its bucket towards the nodes).
            if let Some((d2, _)) = best {
                let lower = (ring - 1).max(0) as f32 * self.bucket_m;
                if lower * lower > d2 {
                    break;
                }
            }
            let visit = |x: i32, y: i32| {
                if x < 0 || y < 0 || x >= self.cols || y >= self.rows {
                    return;
                }
                let b = (y * self.cols + x) as usize;
                let (s, e) = (self.starts[b] as usize, self.starts[b + 1] as usize);
                for &(id, p) in &self.items[s..e] {
                    let d2 = p.distance_squared(q);
                    let better = match best {
                        None => true,
                        Some((bd2, bid)) => d2 < bd2 || (d2 == bd2 && id < bid),
                    };
                    if better {
                        best = Some((d2, id));
                    }
                }
            };
            crate::spatial::for_each_ring_cell(cx, cy, ring, visit);
        }
        best.expect("the grid holds at least one node").1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(points: &[Vec2], q: Vec2) -> u32 {
        points
            .iter()
            .enumerate()
            .map(|(i, p)| (p.distance_squared(q), i as u32))
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
            .expect("non-empty")
            .1
    }

    #[test]
    fn agrees_with_a_brute_force_scan_inside_and_outside() {
        // A deterministic irregular scatter plus an exact lattice (ties everywhere).
        let mut pts: Vec<Vec2> = (0..700u32)
            .map(|i| {
                let a = (i as f32 * 2.399_963).sin() * 4_000.0 + 5_000.0;
                let b = (i as f32 * 1.618_034).cos() * 3_000.0 + 4_000.0;
                Vec2::new(a, b)
            })
            .collect();
        pts.extend((0..100).map(|i| Vec2::new((i % 10) as f32 * 250.0, (i / 10) as f32 * 250.0)));
        let grid = NodeGrid::new(&pts);
        for k in 0..3000u32 {
            let q = Vec2::new(
                (k * 53 % 14_000) as f32 - 2_000.0,
                (k * 97 % 12_000) as f32 - 2_000.0,
            );
            assert_eq!(grid.nearest(q), brute(&pts, q), "query {q}");
        }
        // Exactly between lattice nodes: the smaller index wins.
        let q = Vec2::new(125.0, 0.0);
        assert_eq!(grid.nearest(q), brute(&pts, q));
    }

    #[test]
    fn one_node_and_collinear_nodes() {
        let one = NodeGrid::new(&[Vec2::new(3.0, 4.0)]);
        assert_eq!(one.nearest(Vec2::new(-1e6, 1e6)), 0);
        let line: Vec<Vec2> = (0..50).map(|i| Vec2::new(i as f32 * 10.0, 0.0)).collect();
        let grid = NodeGrid::new(&line);
        for k in 0..200 {
            let q = Vec2::new(k as f32 * 3.1 - 40.0, (k % 7) as f32 * 100.0 - 300.0);
            assert_eq!(grid.nearest(q), brute(&line, q), "query {q}");
        }
    }
}
