//! A bucket grid for nearest-vehicle queries.
//!
//! Matching asks, for every request, "which matchable vehicle is closest, within 5 km?".
//! Scanning the fleet per request is O(requests × vehicles); this index answers in a few
//! buckets. Matching keeps it between ticks, moving in it only the vehicles whose matchable
//! position changed, and takes vehicles out as they are matched. Ties in distance are
//! broken by the smaller vehicle id, so the answer never depends on insertion order.

use glam::Vec2;

/// Uniform buckets of `(id, position)` pairs over a rectangle. Points outside the
/// rectangle go to the nearest edge bucket (their exact distance is still used).
#[derive(Debug, Clone)]
pub struct BucketIndex {
    min: Vec2,
    bucket_m: f32,
    cols: i32,
    rows: i32,
    buckets: Vec<Vec<(u32, Vec2)>>,
    len: usize,
}

impl BucketIndex {
    /// An empty index over `min..max` with square buckets of `bucket_m` metres.
    pub fn new(min: Vec2, max: Vec2, bucket_m: f32) -> Self {
        assert!(
            bucket_m > 0.0,
            "bucket size must be positive, got {bucket_m}"
        );
        let cols = (((max.x - min.x) / bucket_m).ceil() as i32).max(1);
        let rows = (((max.y - min.y) / bucket_m).ceil() as i32).max(1);
        BucketIndex {
            min,
            bucket_m,
            cols,
            rows,
            buckets: vec![Vec::new(); (cols * rows) as usize],
            len: 0,
        }
    }

    /// Number of points held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no point is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn bucket_xy(&self, p: Vec2) -> (i32, i32) {
        // Truncation, not `floor` (a libm call on baseline x86-64, once per vehicle per
        // tick): they differ only on (-1, 0), which the clamp maps to 0 either way.
        let q = (p - self.min) / self.bucket_m;
        (
            (q.x as i32).clamp(0, self.cols - 1),
            (q.y as i32).clamp(0, self.rows - 1),
        )
    }

    /// Adds a point.
    pub fn insert(&mut self, id: u32, p: Vec2) {
        let (x, y) = self.bucket_xy(p);
        self.buckets[(y * self.cols + x) as usize].push((id, p));
        self.len += 1;
    }

    /// Removes a point previously inserted at `p`; returns whether it was there.
    pub fn remove(&mut self, id: u32, p: Vec2) -> bool {
        let (x, y) = self.bucket_xy(p);
        let b = &mut self.buckets[(y * self.cols + x) as usize];
        if let Some(i) = b.iter().position(|(j, _)| *j == id) {
            b.swap_remove(i);
            self.len -= 1;
            true
        } else {
            false
        }
    }

    /// A lower bound on the distance from `q` to any point of bucket `(x, y)`: to its
    /// rectangle (edge buckets reach out to infinity, as they hold the points beyond the
    /// grid), less 10 cm for the rounding of bucket edges and of distances.
    fn bucket_distance(&self, x: i32, y: i32, q: Vec2) -> f32 {
        let gap = |i: i32, n: i32, lo: f32, v: f32| {
            let a = lo + i as f32 * self.bucket_m;
            let below = if i > 0 { a - v } else { f32::NEG_INFINITY };
            let above = if i < n - 1 {
                v - (a + self.bucket_m)
            } else {
                f32::NEG_INFINITY
            };
            below.max(above).max(0.0)
        };
        let (dx, dy) = (
            gap(x, self.cols, self.min.x, q.x),
            gap(y, self.rows, self.min.y, q.y),
        );
        (dx * dx + dy * dy).sqrt() - 0.1
    }

    /// The nearest point within `radius` metres of `q`, as `(id, distance)`; ties go to the
    /// smaller id.
    pub fn nearest_within(&self, q: Vec2, radius: f32) -> Option<(u32, f32)> {
        self.nearest_point_within(q, radius)
            .map(|(id, _, d)| (id, d))
    }

    /// [`BucketIndex::nearest_within`] with the point's position as inserted, `(id,
    /// position, distance)`: matching needs it and would otherwise look the vehicle up in
    /// the world (a cache miss per request at ten times the paper's fleet).
    pub fn nearest_point_within(&self, q: Vec2, radius: f32) -> Option<(u32, Vec2, f32)> {
        if self.len == 0 {
            return None;
        }
        let (cx, cy) = self.bucket_xy(q);
        // Beyond the grid's own size a larger ring finds nothing new.
        let max_ring = ((radius / self.bucket_m)
            .ceil()
            .min(self.cols.max(self.rows) as f32) as i32)
            + 1;
        let mut best: Option<(u32, Vec2, f32)> = None;
        for ring in 0..=max_ring {
            // Every point in ring r lies at least (r - 1) buckets away from q's bucket edge.
            let lower = (ring - 1).max(0) as f32 * self.bucket_m;
            if lower > radius {
                break;
            }
            if let Some((_, _, d)) = best
                && lower > d
            {
                break;
            }
            let visit = |x: i32, y: i32| {
                if x < 0 || y < 0 || x >= self.cols || y >= self.rows {
                    return;
                }
                let bucket = &self.buckets[(y * self.cols + x) as usize];
                if bucket.is_empty() {
                    return;
                }
                // A bucket wholly farther than the radius, or than the best so far, holds
                // nothing better (a point at the best's exact distance is no farther than
                // its bucket, so ties are still seen).
                let bound = best.map_or(radius, |(_, _, d)| d.min(radius));
                if self.bucket_distance(x, y, q) > bound {
                    return;
                }
                for &(id, p) in bucket {
                    let d = p.distance(q);
                    if d > radius {
                        continue;
                    }
                    let better = match best {
                        None => true,
                        Some((bid, _, bd)) => d < bd || (d == bd && id < bid),
                    };
                    if better {
                        best = Some((id, p, d));
                    }
                }
            };
            for_each_ring_cell(cx, cy, ring, visit);
        }
        best
    }
}

/// Calls `f` on each bucket coordinate of the square ring at Chebyshev distance `r`
/// around (cx, cy), once each, without allocating (this runs once per request and once
/// per route end).
pub(crate) fn for_each_ring_cell(cx: i32, cy: i32, r: i32, mut f: impl FnMut(i32, i32)) {
    if r == 0 {
        f(cx, cy);
        return;
    }
    for x in cx - r..=cx + r {
        f(x, cy - r);
        f(x, cy + r);
    }
    for y in cy - r + 1..cy + r {
        f(cx - r, y);
        f(cx + r, y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rings_cover_each_cell_once() {
        let mut seen = std::collections::HashSet::new();
        for r in 0..4 {
            for_each_ring_cell(0, 0, r, |x, y| {
                assert!(seen.insert((x, y)), "{x} {y} twice")
            });
        }
        assert_eq!(seen.len(), 49);
    }

    #[test]
    fn agrees_with_a_brute_force_scan_when_dense_and_at_bucket_edges() {
        // Many points per bucket, points and queries on bucket boundaries (exact ties in
        // distance included) and queries outside the rectangle: the ring bound must never
        // stop a search before a nearer or tied point.
        let mut idx = BucketIndex::new(Vec2::ZERO, Vec2::splat(2_000.0), 250.0);
        let mut pts = Vec::new();
        for i in 0..3000u32 {
            let a = ((i as f32 * 0.618_034).fract() * 2_400.0 - 200.0).round();
            let b = ((i as f32 * 0.414_214).fract() * 2_400.0 - 200.0).round();
            // Every 7th point snapped onto a bucket edge.
            let p = if i % 7 == 0 {
                Vec2::new((a / 250.0).round() * 250.0, b)
            } else {
                Vec2::new(a, b)
            };
            pts.push(p);
            idx.insert(i, p);
        }
        for k in 0..2000u32 {
            let mut q = Vec2::new(
                (k * 37 % 2_300) as f32 - 150.0,
                (k * 91 % 2_300) as f32 - 150.0,
            );
            if k % 5 == 0 {
                q.x = ((q.x / 250.0).round() * 250.0).clamp(-150.0, 2_150.0);
            }
            for radius in [30.0, 400.0] {
                let brute = pts
                    .iter()
                    .enumerate()
                    .map(|(i, p)| (i as u32, p.distance(q)))
                    .filter(|(_, d)| *d <= radius)
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                assert_eq!(idx.nearest_within(q, radius), brute, "query {q} r {radius}");
                let with_point = idx.nearest_point_within(q, radius);
                assert_eq!(with_point.map(|(id, _, d)| (id, d)), brute);
                if let Some((id, p, _)) = with_point {
                    assert_eq!(p, pts[id as usize], "the point as inserted");
                }
            }
        }
    }

    #[test]
    fn rooted_ties_with_different_squares_still_go_to_the_smaller_id() {
        // Points about 700 m from the query whose squared distances differ by an ulp or
        // two but whose square roots round to the same f32: the nearest is decided on
        // rooted distances (ties to the smaller id), so a point with the larger square
        // and the smaller id must win: a search comparing squares would pick the other.
        let q = Vec2::new(5_000.0, 5_000.0);
        let mut ties = 0;
        for k in 0..2000u32 {
            let mut idx = BucketIndex::new(Vec2::ZERO, Vec2::splat(10_000.0), 250.0);
            let a = k as f32 * 0.0157;
            let base = q + Vec2::new(a.cos(), a.sin()) * 700.0;
            // Neighbours of `base` a few ulps away, smaller ids first.
            let pts: Vec<Vec2> = (0..8u32)
                .map(|i| {
                    let step = (i as f32 - 4.0) * 1e-4;
                    Vec2::new(base.x + step, base.y - step * 0.5)
                })
                .collect();
            // Larger ids first: the least square is met before the winner.
            for (i, p) in pts.iter().enumerate().rev() {
                idx.insert(i as u32, *p);
            }
            let brute = pts
                .iter()
                .enumerate()
                .map(|(i, p)| (i as u32, p.distance(q)))
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                .unwrap();
            let min_sq = pts
                .iter()
                .map(|p| (*p - q).length_squared())
                .fold(f32::MAX, f32::min);
            if (pts[brute.0 as usize] - q).length_squared() > min_sq {
                ties += 1;
            }
            assert_eq!(idx.nearest_within(q, 1_000.0), Some(brute), "case {k}");
        }
        assert!(
            ties > 20,
            "only {ties} cases where the winner's square is not the least"
        );
    }

    #[test]
    fn agrees_with_a_brute_force_scan() {
        let mut idx = BucketIndex::new(Vec2::ZERO, Vec2::splat(10_000.0), 500.0);
        // A deterministic scatter, including points outside the rectangle.
        let pts: Vec<Vec2> = (0..400u32)
            .map(|i| {
                let a = (i as f32 * 2.399_963).sin() * 6_000.0 + 5_000.0;
                let b = (i as f32 * 1.618_034).cos() * 6_000.0 + 5_000.0;
                Vec2::new(a, b)
            })
            .collect();
        for (i, p) in pts.iter().enumerate() {
            idx.insert(i as u32, *p);
        }
        assert!(idx.remove(7, pts[7]));
        for k in 0..200u32 {
            let q = Vec2::new((k * 53 % 10_000) as f32, (k * 97 % 10_000) as f32);
            let brute = pts
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != 7)
                .map(|(i, p)| (i as u32, p.distance(q)))
                .filter(|(_, d)| *d <= 1_500.0)
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            assert_eq!(idx.nearest_within(q, 1_500.0), brute, "query {q}");
        }
    }
}
