//! A bucket grid for nearest-vehicle queries.
//!
//! Matching asks, for every request, "which matchable vehicle is closest, within 5 km?".
//! Scanning the fleet per request is O(requests × vehicles); this index answers in a few
//! buckets. Matching keeps it between ticks, moving in it only the vehicles whose matchable
//! position changed, and takes vehicles out as they are matched. Ties in distance are
//! broken by the smaller vehicle id, so the answer never depends on insertion order, on
//! the order a search visits points in, or on the bucket size.

use glam::Vec2;
use std::cmp::Ordering;

/// Uniform buckets of `(id, position)` pairs over a rectangle. Points outside the
/// rectangle go to the nearest edge bucket (their exact distance is still used).
///
/// Two things keep a search short where the fleet is uneven. Each bucket is sorted by x
/// (then id), so a search scans a bucket outward from the query's x and stops where the
/// x gap alone exceeds its best distance: idle vehicles pile up where rides end and
/// few start, and at ten times the paper's fleet in New York 5 % of searches met piles
/// of over a thousand vehicles, two thirds of every point the searches read. And a count
/// of points per block of buckets lets a search step over empty space a block at a time:
/// a request nothing can serve walks every ring out to its radius.
#[derive(Debug, Clone)]
pub struct BucketIndex {
    min: Vec2,
    bucket_m: f32,
    cols: i32,
    rows: i32,
    /// Row-major; each sorted by [`by_x_then_id`].
    buckets: Vec<Vec<(u32, Vec2)>>,
    /// Points per block of `BLOCK × BLOCK` buckets, row-major over `block_cols` columns.
    blocks: Vec<u32>,
    block_cols: i32,
    len: usize,
}

/// Side, in buckets, of the blocks whose point counts let a search skip empty space.
const BLOCK: i32 = 8;

/// A lower bound's allowance for rounding, metres: f32 distances of points tens of
/// kilometres apart round by millimetres, and a bucket's edges by less.
const ROUNDING_M: f32 = 0.1;

/// The order of a bucket's points: by x, then by id (positions are finite, so
/// `total_cmp` is the numeric order but for the sign of zero, which only has to be
/// consistent).
fn by_x_then_id(a: (u32, Vec2), b: (u32, Vec2)) -> Ordering {
    a.1.x.total_cmp(&b.1.x).then(a.0.cmp(&b.0))
}

/// Whether `(id, d)` is nearer than `best`, ties going to the smaller id.
fn nearer(id: u32, d: f32, best: Option<(u32, Vec2, f32)>) -> bool {
    match best {
        None => true,
        Some((bid, _, bd)) => d < bd || (d == bd && id < bid),
    }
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
        let block_cols = (cols + BLOCK - 1) / BLOCK;
        let block_rows = (rows + BLOCK - 1) / BLOCK;
        BucketIndex {
            min,
            bucket_m,
            cols,
            rows,
            buckets: vec![Vec::new(); (cols * rows) as usize],
            blocks: vec![0; (block_cols * block_rows) as usize],
            block_cols,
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

    fn block_of(&self, x: i32, y: i32) -> usize {
        ((y / BLOCK) * self.block_cols + x / BLOCK) as usize
    }

    /// Adds a point.
    pub fn insert(&mut self, id: u32, p: Vec2) {
        let (x, y) = self.bucket_xy(p);
        let bucket = &mut self.buckets[(y * self.cols + x) as usize];
        let at = bucket.partition_point(|&e| by_x_then_id(e, (id, p)) == Ordering::Less);
        bucket.insert(at, (id, p));
        let block = self.block_of(x, y);
        self.blocks[block] += 1;
        self.len += 1;
    }

    /// Removes point `id` inserted at `p` (the same position, bit for bit); returns
    /// whether it was there.
    pub fn remove(&mut self, id: u32, p: Vec2) -> bool {
        let (x, y) = self.bucket_xy(p);
        let bucket = &mut self.buckets[(y * self.cols + x) as usize];
        match bucket.binary_search_by(|&e| by_x_then_id(e, (id, p))) {
            Ok(i) if bucket[i].1 == p => {
                bucket.remove(i);
                let block = self.block_of(x, y);
                self.blocks[block] -= 1;
                self.len -= 1;
                true
            }
            _ => false,
        }
    }

    /// Calls `f` on the buckets of the square ring at Chebyshev distance `r` around
    /// `(cx, cy)` (a bucket of the grid) that lie in the grid and in a block holding a
    /// point, each once.
    fn for_each_held_ring_bucket(&self, cx: i32, cy: i32, r: i32, mut f: impl FnMut(i32, i32)) {
        if r == 0 {
            f(cx, cy);
            return;
        }
        let held = |x: i32, y: i32| self.blocks[self.block_of(x, y)] > 0;
        let (x0, x1) = ((cx - r).max(0), (cx + r).min(self.cols - 1));
        for y in [cy - r, cy + r] {
            if (0..self.rows).contains(&y) {
                skipping_empty_blocks(x0, x1, |x| held(x, y), |x| f(x, y));
            }
        }
        let (y0, y1) = ((cy - r + 1).max(0), (cy + r - 1).min(self.rows - 1));
        for x in [cx - r, cx + r] {
            if (0..self.cols).contains(&x) {
                skipping_empty_blocks(y0, y1, |y| held(x, y), |y| f(x, y));
            }
        }
    }

    /// A lower bound on the distance from `q` to any point of bucket `(x, y)`: to its
    /// rectangle (edge buckets reach out to infinity, as they hold the points beyond the
    /// grid), less [`ROUNDING_M`].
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
        (dx * dx + dy * dy).sqrt() - ROUNDING_M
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
        // Nothing farther than this can be the answer (a point at the best's exact
        // distance can: ties are still seen).
        let bound = |best: Option<(u32, Vec2, f32)>| best.map_or(radius, |(_, _, d)| d.min(radius));
        for ring in 0..=max_ring {
            // Every point in ring r lies at least (r - 1) buckets away from q's bucket edge.
            let lower = (ring - 1).max(0) as f32 * self.bucket_m;
            if lower > bound(best) {
                break;
            }
            let visit = |x: i32, y: i32| {
                let bucket = &self.buckets[(y * self.cols + x) as usize];
                if bucket.is_empty() || self.bucket_distance(x, y, q) > bound(best) {
                    return;
                }
                let offer = |best: &mut Option<(u32, Vec2, f32)>, id: u32, p: Vec2| {
                    let d = p.distance(q);
                    if d <= radius && nearer(id, d, *best) {
                        *best = Some((id, p, d));
                    }
                };
                // Outward from q's x: a point whose x gap alone, less the rounding of its
                // distance, exceeds the bound is farther, and so is every point beyond it.
                let mid = bucket.partition_point(|(_, p)| p.x < q.x);
                for &(id, p) in &bucket[mid..] {
                    if p.x - q.x - ROUNDING_M > bound(best) {
                        break;
                    }
                    offer(&mut best, id, p);
                }
                for &(id, p) in bucket[..mid].iter().rev() {
                    if q.x - p.x - ROUNDING_M > bound(best) {
                        break;
                    }
                    offer(&mut best, id, p);
                }
            };
            self.for_each_held_ring_bucket(cx, cy, ring, visit);
        }
        best
    }
}

/// Calls `visit` on each of `lo..=hi` (bucket coordinates along one side of a ring) whose
/// block `held` says holds a point, stepping over the rest of a block that does not.
fn skipping_empty_blocks(lo: i32, hi: i32, held: impl Fn(i32) -> bool, mut visit: impl FnMut(i32)) {
    let mut i = lo;
    while i <= hi {
        if held(i) {
            visit(i);
            i += 1;
        } else {
            i = (i / BLOCK + 1) * BLOCK;
        }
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
    fn agrees_with_a_brute_force_scan_over_piles_empty_blocks_and_removals() {
        // Piles of hundreds of points a few metres across (points sharing an x, and
        // exact duplicates with different ids), whole blocks of buckets empty or emptied
        // by removals, and queries in the piles, between them and far out: the x-sorted
        // scan and the block skips must still find the brute-force answer.
        let mut idx = BucketIndex::new(Vec2::ZERO, Vec2::splat(20_000.0), 100.0);
        let centres = [(3_000.0, 3_000.0), (3_050.0, 3_020.0), (15_000.0, 9_000.0)];
        let mut held: Vec<Option<Vec2>> = Vec::new();
        for i in 0..1_500u32 {
            let (cx, cy) = centres[i as usize % 3];
            let a = (i as f32 * 0.618_034).fract() * 40.0;
            let b = (i as f32 * 0.414_214).fract() * 40.0;
            let p = match i % 10 {
                0 => Vec2::new(cx, cy + b),         // a shared x
                1 => Vec2::new(cx + 7.0, cy + 7.0), // duplicates
                _ => Vec2::new(cx + a, cy + b),
            };
            idx.insert(i, p);
            held.push(Some(p));
        }
        // Empty the third pile (its blocks' counts back to zero) and half of the others.
        for i in 0..1_500u32 {
            if i % 3 == 2 || i % 2 == 0 {
                let p = held[i as usize].take().expect("held");
                assert!(
                    !idx.remove(i, p + Vec2::new(0.5, 0.0)),
                    "not at that position"
                );
                assert!(idx.remove(i, p), "point {i}");
                assert!(!idx.remove(i, p), "point {i} already gone");
            }
        }
        assert_eq!(idx.len(), held.iter().flatten().count());
        for k in 0..600u32 {
            let q = match k % 3 {
                0 => Vec2::new(
                    2_990.0 + (k * 7 % 80) as f32,
                    2_990.0 + (k * 13 % 60) as f32,
                ),
                1 => Vec2::new(15_010.0, 9_010.0),
                _ => Vec2::new((k * 53 % 20_000) as f32, (k * 97 % 20_000) as f32),
            };
            for radius in [5.0, 60.0, 5_000.0] {
                let brute = held
                    .iter()
                    .enumerate()
                    .filter_map(|(i, p)| p.map(|p| (i as u32, p.distance(q))))
                    .filter(|(_, d)| *d <= radius)
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                assert_eq!(idx.nearest_within(q, radius), brute, "query {q} r {radius}");
            }
        }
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
