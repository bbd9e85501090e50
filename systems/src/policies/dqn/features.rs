//! The DQN's inputs: region maps, the padded whole-map canvas of main planes, each
//! vehicle's auxiliary planes, and the sensibleness of each move.
//!
//! The paper's feature table: five main features per region — forecast requests in the
//! next 30 minutes, vehicles expected available now, in 15 and in 30 minutes, and idle
//! vehicles — each seen around the vehicle as a 23 × 23 crop, a 15 × 15 average and a
//! 30 × 30 average (stride 1; zeros outside the map). Because crops and averages are the
//! same for every vehicle at a given map position, they are computed once for the whole
//! map on a canvas padded by 11 regions: a vehicle in region (r, c) reads the 23 × 23
//! window whose top-left corner is canvas (r, c). The counts are scaled by [`Scaling`]:
//! by default divided by a fixed constant (100, as the authors' simulator), so the network
//! sees how tight supply is in absolute terms — "two requests per idle car" reads
//! differently from "a fifth of a request per idle car" — or, as an option, each map by its
//! own mean over reachable regions (relative supply and demand whatever the fleet size).

use movi_engine::config::VehicleStateKind;
use movi_engine::grid::RegionGrid;
use movi_engine::policy::FleetObservation;
use movi_engine::tables::TravelTable;
use movi_models::qnet::{ACTION_SIDE, ACTIONS, AUX_PLANES, MAIN_PLANES, MAIN_SIDE};

/// Regions the canvas adds on every side.
pub const PAD: usize = MAIN_SIDE / 2;
/// Moves reach this many regions each way.
pub const REACH: i64 = (ACTION_SIDE / 2) as i64;
/// The five main features.
pub const MAIN_FEATURES: usize = 5;
/// Index of each main feature.
pub const DEMAND: usize = 0;
/// Vehicles available now.
pub const SUPPLY_0: usize = 1;
/// Vehicles available in 15 minutes.
pub const SUPPLY_15: usize = 2;
/// Vehicles available in 30 minutes.
pub const SUPPLY_30: usize = 3;
/// Idle vehicles (every one, not only those deciding this tick).
pub const IDLE: usize = 4;

/// How raw counts per region become the network's inputs (`dqn.feature_scale`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scaling {
    /// Every map divided by this constant.
    Fixed(f32),
    /// Each map divided by its mean over reachable regions (1 where the mean is 0).
    Mean,
}

impl Scaling {
    /// From the config's fields.
    pub fn of(scale: movi_engine::config::FeatureScale, constant: f32) -> Self {
        match scale {
            movi_engine::config::FeatureScale::Fixed => Scaling::Fixed(constant),
            movi_engine::config::FeatureScale::Mean => Scaling::Mean,
        }
    }
}

/// The DQN's region layout: which regions can be driven to, and how long it takes.
#[derive(Debug, Clone)]
pub struct RegionLayout {
    /// The region grid (`dispatch.region_cells` cells a side).
    pub regions: RegionGrid,
    /// Region rows (south to north).
    pub rows: usize,
    /// Region columns (west to east).
    pub cols: usize,
    /// Each region's row in `table`, if the road network reaches it.
    pub table_index: Vec<Option<usize>>,
    /// Free-flow seconds between reachable regions' centres.
    pub table: TravelTable,
}

impl RegionLayout {
    /// Region id at (row, col), if inside the map.
    pub fn at(&self, row: i64, col: i64) -> Option<usize> {
        (row >= 0 && col >= 0 && (row as usize) < self.rows && (col as usize) < self.cols)
            .then(|| row as usize * self.cols + col as usize)
    }

    /// (row, col) of a region.
    pub fn row_col(&self, region: usize) -> (usize, usize) {
        (region / self.cols, region % self.cols)
    }

    /// The target region of action `a` from `region` (None outside the map).
    pub fn target(&self, region: usize, a: usize) -> Option<usize> {
        let (r, c) = self.row_col(region);
        let dy = (a / ACTION_SIDE) as i64 - REACH;
        let dx = (a % ACTION_SIDE) as i64 - REACH;
        self.at(r as i64 + dy, c as i64 + dx)
    }

    /// Which of the 225 moves from `region` are sensible: inside the map, into a region
    /// the roads reach, and no longer than `max_move_s` at the current congestion
    /// `factor`. Staying is always sensible.
    pub fn sensible(&self, region: usize, factor: f32, max_move_s: f32) -> [bool; ACTIONS] {
        sensible_at(&self.move_times(region), factor, max_move_s)
    }

    /// The free-flow seconds of each of the 225 moves from `region` (infinite outside
    /// the map or where the roads do not reach): what [`RegionLayout::sensible`] reads
    /// from the travel table, kept by the DQN across ticks (the congestion factor changes
    /// every tick; the table lookups were most of finding the sensible moves anew).
    pub fn move_times(&self, region: usize) -> [f32; ACTIONS] {
        let mut out = [f32::INFINITY; ACTIONS];
        let Some(from) = self.table_index[region] else {
            return out;
        };
        for (a, t) in out.iter_mut().enumerate() {
            if let Some(to) = self.target(region, a).and_then(|r| self.table_index[r]) {
                *t = self.table.get(from, to);
            }
        }
        out
    }
}

pub use super::sensible::sensible_at;

/// The five main features' raw counts per region of `regions`: forecast requests, vehicles
/// available now, in 15 and in 30 minutes (by where they will be free), and idle vehicles.
pub fn raw_maps(regions: &RegionGrid, obs: &FleetObservation<'_>) -> [Vec<f32>; MAIN_FEATURES] {
    let n = regions.len();
    let mut raw: [Vec<f32>; MAIN_FEATURES] = std::array::from_fn(|_| vec![0f32; n]);
    for (cell, f) in obs.forecast_per_cell.iter().enumerate() {
        raw[DEMAND][regions.region_of_cell(cell as u32) as usize] += *f;
    }
    let now = obs.now_s as f64;
    for v in obs.vehicles {
        let r = regions.region_of(v.free_at) as usize;
        for (k, feature) in [(0.0, SUPPLY_0), (900.0, SUPPLY_15), (1800.0, SUPPLY_30)] {
            if v.free_at_s <= now + k {
                raw[feature][r] += 1.0;
            }
        }
    }
    // The paper's idle map: every idle vehicle, deciding now or not. A view's cell is its
    // position's on the observation's grid: where that is the regions' grid, the region
    // follows from the cell (`region_of` is the same lookup from the position).
    let same_grid = *obs.grid == regions.cells;
    for v in obs.vehicles {
        if v.state == VehicleStateKind::Idle {
            let r = if same_grid {
                regions.region_of_cell(v.cell)
            } else {
                regions.region_of(v.pos)
            };
            raw[IDLE][r as usize] += 1.0;
        }
    }
    raw
}

/// The five region maps a tick's decisions read and update.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionMaps {
    /// `[feature][region]`, already divided by `scale`.
    pub maps: [Vec<f32>; MAIN_FEATURES],
    /// What each raw map was divided by (the constant, or its mean over reachable
    /// regions, or 1).
    pub scale: [f32; MAIN_FEATURES],
}

impl RegionMaps {
    /// Scales raw counts per region.
    pub fn new(raw: [Vec<f32>; MAIN_FEATURES], reachable: &[bool], scaling: Scaling) -> Self {
        let mut maps = raw;
        if let Scaling::Fixed(k) = scaling {
            for m in maps.iter_mut() {
                m.iter_mut().for_each(|v| *v /= k);
            }
            return RegionMaps {
                maps,
                scale: [k; MAIN_FEATURES],
            };
        }
        let n = reachable.iter().filter(|r| **r).count().max(1) as f32;
        let mut scale = [1f32; MAIN_FEATURES];
        for (f, m) in maps.iter_mut().enumerate() {
            let mean: f32 = m
                .iter()
                .zip(reachable)
                .filter(|(_, r)| **r)
                .map(|(v, _)| *v)
                .sum::<f32>()
                / n;
            if mean > 0.0 {
                scale[f] = mean;
                m.iter_mut().for_each(|v| *v /= mean);
            }
        }
        RegionMaps { maps, scale }
    }

    /// Adds `count` raw vehicles to `feature` at `region`.
    pub fn add(&mut self, feature: usize, region: usize, count: f32) {
        self.maps[feature][region] += count / self.scale[feature];
    }
}

/// The exact sequential update of Algorithm 2 for a vehicle moving from `region` to
/// `target` at congestion `factor`: it leaves `region` now (idle and supply now, in 15 and
/// in 30 minutes, −1) and counts in `target`'s supply in 15 / 30 minutes if the drive is
/// that short. `changed(feature, region, change)` hears each scaled change (the exact
/// mode's bounds follow them). Shared by the `dqn` policy and the sequential agents env.
pub fn apply_move(
    maps: &mut RegionMaps,
    layout: &RegionLayout,
    region: usize,
    target: usize,
    factor: f32,
    mut changed: impl FnMut(usize, usize, f64),
) {
    let travel_s = layout.table_index[region]
        .zip(layout.table_index[target])
        .map_or(f32::INFINITY, |(a, b)| layout.table.get(a, b) * factor);
    let mut add = |feature: usize, at: usize, count: f32| {
        let before = maps.maps[feature][at];
        maps.add(feature, at, count);
        changed(
            feature,
            at,
            f64::from(maps.maps[feature][at]) - f64::from(before),
        );
    };
    add(SUPPLY_0, region, -1.0);
    add(SUPPLY_15, region, -1.0);
    add(SUPPLY_30, region, -1.0);
    add(IDLE, region, -1.0);
    if travel_s <= 900.0 {
        add(SUPPLY_15, target, 1.0);
    }
    if travel_s <= 1800.0 {
        add(SUPPLY_30, target, 1.0);
    }
}

/// The features a move changes (the canvas planes to refill after one).
pub const MOVED_FEATURES: [usize; 4] = [SUPPLY_0, SUPPLY_15, SUPPLY_30, IDLE];

/// The padded canvas of the 15 main planes: `(15, rows + 22, cols + 22)`, row-major.
#[derive(Debug, Clone)]
pub struct Canvas {
    /// Canvas rows.
    pub h: usize,
    /// Canvas columns.
    pub w: usize,
    /// The planes.
    pub data: Vec<f32>,
    /// Memory the refills reuse (the exact DQN refills after most moves: allocating and
    /// zeroing a summed-area table each time was a fifth of the refill).
    scratch: Scratch,
}

/// Canvases are equal when their planes are (whatever their scratch memory holds).
impl PartialEq for Canvas {
    fn eq(&self, other: &Self) -> bool {
        (self.h, self.w, &self.data) == (other.h, other.w, &other.data)
    }
}

/// A refill's working memory.
#[derive(Debug, Clone, Default)]
struct Scratch {
    sat: Sat,
    /// Row spans and column runs of the 15 × 15 and the 30 × 30 boxes.
    rows: [Vec<Span>; 2],
    cols: [Vec<Run>; 2],
    quotients: Vec<f64>,
}

/// A box's clamped bounds along one axis, `start..end`.
type Span = (usize, usize);

/// Box sums over a map: its summed-area table.
#[derive(Debug, Clone, Default)]
struct Sat {
    w: usize,
    sums: Vec<f64>,
}

impl Sat {
    /// The table of `map` (`rows × cols`), in this one's memory.
    fn fill(&mut self, map: &[f32], rows: usize, cols: usize) {
        let w = cols + 1;
        let sums = &mut self.sums;
        if sums.len() != (rows + 1) * w || self.w != w {
            sums.clear();
            sums.resize((rows + 1) * w, 0.0);
            self.w = w;
        }
        // Row 0 and column 0 stay zero; every other entry is written below (rows cut to
        // length first: no bounds checks in the loop).
        for r in 0..rows {
            let (above, below) = sums.split_at_mut((r + 1) * w);
            let (above, row) = (&above[r * w + 1..][..cols], &mut below[1..w]);
            let mut run = 0f64;
            for ((s, a), v) in row.iter_mut().zip(above).zip(&map[r * cols..][..cols]) {
                run += f64::from(*v);
                *s = a + run;
            }
        }
    }

    /// Writes `box sum / area` into `plane` (row stride `stride`, from index `start`) for
    /// every pair of a row's clamped box and a run of columns' (`cols`: runs of equal
    /// clamped boxes, [`runs`]). Positions whose boxes clamp alike get the same value,
    /// computed once: the canvas is mostly padding around a small map (the synthetic city
    /// is 6 regions wide on a canvas of 28 columns), where whole runs of columns, and whole
    /// rows, clamp to the same box. Every distinct box's sum is taken first and all of
    /// them divided in one loop ([`divide_all`]: the same f64 divisions, four to an AVX2
    /// instruction where the CPU has it; one at a time they were most of a refill).
    fn fill_averages(
        &self,
        plane: &mut [f32],
        (start, stride): (usize, usize),
        (rows, cols): (&[Span], &[Run]),
        area: f64,
        quotients: &mut Vec<f64>,
    ) {
        let Some(n) = cols.last().map(|run| run.end) else {
            return;
        };
        let repeats = |k: usize| k > 0 && rows[k - 1] == rows[k];
        let distinct = (0..rows.len()).filter(|&k| !repeats(k)).count();
        quotients.clear();
        quotients.resize(distinct * cols.len(), 0.0);
        let mut sums = quotients.chunks_exact_mut(cols.len());
        let w = self.w;
        for (k, &(r0, r1)) in rows.iter().enumerate() {
            if repeats(k) {
                continue;
            }
            let out = sums.next().expect("a chunk per distinct row");
            // An empty box sums to zero, as the chunk already holds.
            if r0 >= r1 {
                continue;
            }
            let (above, below) = (&self.sums[r0 * w..][..w], &self.sums[r1 * w..][..w]);
            for (s, run) in out.iter_mut().zip(cols) {
                let (c0, c1) = run.span;
                if c0 < c1 {
                    // The box over rows `r0..r1` and columns `c0..c1`, from its corners.
                    *s = below[c1] - above[c1] - below[c0] + above[c0];
                }
            }
        }
        divide_all(quotients, area);
        let mut next = quotients.iter();
        for k in 0..rows.len() {
            let i0 = start + k * stride;
            if repeats(k) {
                plane.copy_within(i0 - stride..i0 - stride + n, i0);
                continue;
            }
            let out = &mut plane[i0..i0 + n];
            // `cols` first: a zip takes from its first iterator before finding the second
            // empty.
            for (run, q) in cols.iter().zip(next.by_ref()) {
                out[run.start..run.end].fill(*q as f32);
            }
        }
    }
}

/// `v / d` for every `v` of `values`, in the widest f64 lanes the CPU has (four with AVX2,
/// against the baseline target's two): the same divisions, correctly rounded lane by lane.
fn divide_all(values: &mut [f64], d: f64) {
    struct Divide<'a>(&'a mut [f64], f64);
    impl pulp::WithSimd for Divide<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, simd: S) {
            let Divide(values, d) = self;
            let (head, tail) = S::as_mut_simd_f64s(values);
            let by = simd.splat_f64s(d);
            for v in head {
                *v = simd.div_f64s(*v, by);
            }
            for v in tail {
                *v /= d;
            }
        }
    }
    pulp::Arch::new().dispatch(Divide(values, d));
}

/// Consecutive positions `start..end` whose boxes clamp to the same `span`.
#[derive(Debug, Clone, Copy)]
struct Run {
    start: usize,
    end: usize,
    span: Span,
}

/// The runs of equal spans in `spans`, in order, into `out`.
fn runs(spans: impl Iterator<Item = Span>, out: &mut Vec<Run>) {
    out.clear();
    for (i, span) in spans.enumerate() {
        match out.last_mut() {
            Some(run) if run.span == span => run.end = i + 1,
            _ => out.push(Run {
                start: i,
                end: i + 1,
                span,
            }),
        }
    }
}

impl Canvas {
    /// Crops and averages of every map, on the padded canvas.
    pub fn build(maps: &RegionMaps, rows: usize, cols: usize) -> Self {
        let (h, w) = (rows + 2 * PAD, cols + 2 * PAD);
        let mut canvas = Canvas {
            h,
            w,
            data: vec![0f32; MAIN_PLANES.len() * h * w],
            scratch: Scratch::default(),
        };
        let features: [usize; MAIN_FEATURES] = std::array::from_fn(|f| f);
        canvas.refill(maps, rows, cols, &features);
        canvas
    }

    /// Recomputes the three planes of each of `features` (after a move changed their
    /// maps): the same values [`Canvas::build`] gives, bit for bit.
    pub fn refill(&mut self, maps: &RegionMaps, rows: usize, cols: usize, features: &[usize]) {
        let (h, w) = (self.h, self.w);
        self.refill_rect(maps, rows, cols, features, (0, h), (0, w));
    }

    /// [`Canvas::refill`] of features `features`, their averages inside canvas rows `ys`
    /// and columns `xs` only (the crop planes are copied whole); outside the rectangle the
    /// averages keep their old values. The exact DQN reads a rectangle of the canvas
    /// after a move: refilling the whole canvas for it was a fifth of an exact-mode day,
    /// mostly its divisions. The boxes' clamped bounds are the same for every feature:
    /// found once.
    pub fn refill_rect(
        &mut self,
        maps: &RegionMaps,
        rows: usize,
        cols: usize,
        features: &[usize],
        (y0, y1): (usize, usize),
        (x0, x1): (usize, usize),
    ) {
        let (h, w) = (self.h, self.w);
        debug_assert!(y0 <= y1 && y1 <= h && x0 <= x1 && x1 <= w);
        let plane = h * w;
        let Scratch {
            sat,
            rows: [rows15, rows30],
            cols: [cols15, cols30],
            quotients,
        } = &mut self.scratch;
        // A box's clamped bounds depend on its row alone and its column alone.
        let clamp = |v: i64, len: usize| v.clamp(0, len as i64) as usize;
        let span = |y: usize, len: usize, before: i64, after: i64| -> (usize, usize) {
            let r = y as i64 - PAD as i64;
            (clamp(r - before, len), clamp(r + after, len))
        };
        runs((x0..x1).map(|x| span(x, cols, 7, 8)), cols15);
        runs((x0..x1).map(|x| span(x, cols, 15, 15)), cols30);
        rows15.clear();
        rows15.extend((y0..y1).map(|y| span(y, rows, 7, 8)));
        rows30.clear();
        rows30.extend((y0..y1).map(|y| span(y, rows, 15, 15)));
        let at = (y0 * w + x0, w);
        for &f in features {
            let m = &maps.maps[f];
            sat.fill(m, rows, cols);
            let (crop, avg15, avg30) = {
                let d = &mut self.data;
                let (a, rest) = d.split_at_mut(MAIN_FEATURES * plane);
                let (b, c) = rest.split_at_mut(MAIN_FEATURES * plane);
                (
                    &mut a[f * plane..(f + 1) * plane],
                    &mut b[f * plane..(f + 1) * plane],
                    &mut c[f * plane..(f + 1) * plane],
                )
            };
            sat.fill_averages(avg15, at, (rows15, cols15), 225.0, quotients);
            sat.fill_averages(avg30, at, (rows30, cols30), 900.0, quotients);
            for r in 0..rows {
                crop[(r + PAD) * w + PAD..][..cols].copy_from_slice(&m[r * cols..(r + 1) * cols]);
            }
        }
    }

    /// The 23 × 23 window of every plane around region (row, col), plane-major.
    pub fn crop(&self, row: usize, col: usize, out: &mut Vec<f32>) {
        out.clear();
        self.append_crop(row, col, out);
    }

    /// [`Canvas::crop`], appended to `out` (a batch of vehicles' planes, one copy).
    pub fn append_crop(&self, row: usize, col: usize, out: &mut Vec<f32>) {
        let plane = self.h * self.w;
        for p in 0..MAIN_PLANES.len() {
            for y in row..row + MAIN_SIDE {
                let start = p * plane + y * self.w + col;
                out.extend_from_slice(&self.data[start..start + MAIN_SIDE]);
            }
        }
    }
}

/// The 11 auxiliary planes of a vehicle in `region` (plane-major, 15 × 15 each).
pub fn aux_planes(
    layout: &RegionLayout,
    region: usize,
    calendar: [f32; 4],
    sensible: &[bool; ACTIONS],
    out: &mut Vec<f32>,
) {
    out.clear();
    out.resize(AUX_PLANES.len() * ACTIONS, 0.0);
    write_aux_planes(layout, region, calendar, sensible, out);
}

/// [`aux_planes`] into a slice of `AUX_PLANES.len() × ACTIONS` floats.
pub fn write_aux_planes(
    layout: &RegionLayout,
    region: usize,
    calendar: [f32; 4],
    sensible: &[bool; ACTIONS],
    out: &mut [f32],
) {
    let values = AuxValues::new(layout, region, calendar);
    for a in 0..ACTIONS {
        for (k, v) in values.of(a, sensible[a]).into_iter().enumerate() {
            out[k * ACTIONS + a] = v;
        }
    }
}

/// The auxiliary planes' values of one vehicle's moves from `region`, move by move: what
/// [`write_aux_planes`] writes, and what a region's auxiliary Q-terms read without the
/// planes (writing and reading 11 planes of 225 values per region and tick was a fifth of
/// the exact DQN's per-region work).
pub struct AuxValues {
    calendar: [f32; 4],
    /// The vehicle's row and column over the map's rows and columns.
    here: [f32; 2],
    /// The target's row (`to_row[dy + 7]`) and column over the map's.
    to_row: [f32; ACTION_SIDE],
    to_col: [f32; ACTION_SIDE],
}

/// Each move's length over the longest's (the same for every region: found once, as
/// every region's 225 square roots at every tick were most of its values' cost).
static MOVE_DISTANCE: std::sync::LazyLock<[f32; ACTIONS]> = std::sync::LazyLock::new(|| {
    let max_d = (2.0 * (REACH * REACH) as f32).sqrt();
    std::array::from_fn(|a| {
        let dy = (a / ACTION_SIDE) as i64 - REACH;
        let dx = (a % ACTION_SIDE) as i64 - REACH;
        ((dy * dy + dx * dx) as f32).sqrt() / max_d
    })
});

impl AuxValues {
    /// The values of moves from `region` at a tick whose cyclic calendar is `calendar`.
    pub fn new(layout: &RegionLayout, region: usize, calendar: [f32; 4]) -> Self {
        let (r, c) = layout.row_col(region);
        let (row, col) = (r as f32, c as f32);
        let (rows, cols) = (layout.rows.max(1) as f32, layout.cols.max(1) as f32);
        let offset = |i: usize| (i as i64 - REACH) as f32;
        AuxValues {
            calendar,
            here: [row / rows, col / cols],
            to_row: std::array::from_fn(|i| (row + offset(i)) / rows),
            to_col: std::array::from_fn(|i| (col + offset(i)) / cols),
        }
    }

    /// Move `a`'s 11 values (whether it is `sensible` is the last).
    pub fn of(&self, a: usize, sensible: bool) -> [f32; AUX_PLANES.len()] {
        let calendar = self.calendar;
        [
            calendar[0],
            calendar[1],
            calendar[2],
            calendar[3],
            if a == ACTIONS / 2 { 1.0 } else { 0.0 },
            self.here[0],
            self.here[1],
            self.to_row[a / ACTION_SIDE],
            self.to_col[a % ACTION_SIDE],
            MOVE_DISTANCE[a],
            if sensible { 1.0 } else { 0.0 },
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_scaling_divides_by_the_constant_whatever_the_map() {
        let raw: [Vec<f32>; 5] = std::array::from_fn(|f| vec![f as f32 * 10.0, 50.0, 0.0]);
        let reachable = [true, true, false];
        let fixed = RegionMaps::new(raw.clone(), &reachable, Scaling::Fixed(100.0));
        assert_eq!(fixed.maps[1], vec![0.1, 0.5, 0.0]);
        // Doubling every count doubles the inputs: absolute tightness is visible.
        let doubled: [Vec<f32>; 5] =
            std::array::from_fn(|f| raw[f].iter().map(|v| v * 2.0).collect());
        let fixed2 = RegionMaps::new(doubled.clone(), &reachable, Scaling::Fixed(100.0));
        assert_eq!(fixed2.maps[1], vec![0.2, 1.0, 0.0]);
        // Mean scaling erases it.
        let (m1, m2) = (
            RegionMaps::new(raw, &reachable, Scaling::Mean),
            RegionMaps::new(doubled, &reachable, Scaling::Mean),
        );
        assert_eq!(m1.maps[1], m2.maps[1]);
        assert_eq!(m1.maps[1], vec![10.0 / 30.0, 50.0 / 30.0, 0.0]);
        // A move adds a raw vehicle through the same scale.
        let mut f = fixed;
        f.add(SUPPLY_0, 2, 1.0);
        assert_eq!(f.maps[SUPPLY_0][2], 0.01);
    }

    /// The canvas as it was built before `refill`: per position, clipped box sums.
    fn build_per_position(maps: &RegionMaps, rows: usize, cols: usize) -> Vec<f32> {
        let (h, w) = (rows + 2 * PAD, cols + 2 * PAD);
        let plane = h * w;
        let mut data = vec![0f32; MAIN_PLANES.len() * plane];
        for (f, m) in maps.maps.iter().enumerate() {
            let mut sat = Sat::default();
            sat.fill(m, rows, cols);
            let sum = |r0: i64, r1: i64, c0: i64, c1: i64| -> f64 {
                let (r0, r1) = (r0.clamp(0, rows as i64), r1.clamp(0, rows as i64));
                let (c0, c1) = (c0.clamp(0, cols as i64), c1.clamp(0, cols as i64));
                if r0 >= r1 || c0 >= c1 {
                    return 0.0;
                }
                let at = |r: i64, c: i64| sat.sums[r as usize * sat.w + c as usize];
                at(r1, c1) - at(r0, c1) - at(r1, c0) + at(r0, c0)
            };
            for y in 0..h {
                let r = y as i64 - PAD as i64;
                for x in 0..w {
                    let c = x as i64 - PAD as i64;
                    let i = y * w + x;
                    if r >= 0 && c >= 0 && (r as usize) < rows && (c as usize) < cols {
                        data[f * plane + i] = m[r as usize * cols + c as usize];
                    }
                    data[(MAIN_FEATURES + f) * plane + i] =
                        (sum(r - 7, r + 8, c - 7, c + 8) / 225.0) as f32;
                    data[(2 * MAIN_FEATURES + f) * plane + i] =
                        (sum(r - 15, r + 15, c - 15, c + 15) / 900.0) as f32;
                }
            }
        }
        data
    }

    #[test]
    fn the_canvas_and_a_refill_equal_per_position_sums_bit_for_bit() {
        let (rows, cols) = (29, 6);
        let raw: [Vec<f32>; 5] = std::array::from_fn(|f| {
            (0..rows * cols)
                .map(|i| ((i * 7 + f * 3) % 11) as f32)
                .collect()
        });
        let mut maps = RegionMaps::new(raw, &vec![true; rows * cols], Scaling::Mean);
        let mut canvas = Canvas::build(&maps, rows, cols);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&canvas.data),
            bits(&build_per_position(&maps, rows, cols))
        );
        maps.add(SUPPLY_15, 40, -1.0);
        maps.add(SUPPLY_15, 47, 1.0);
        canvas.refill(&maps, rows, cols, &[SUPPLY_15]);
        assert_eq!(
            bits(&canvas.data),
            bits(&build_per_position(&maps, rows, cols))
        );
        // A rectangle's refill: the full build's values inside it, the old ones outside.
        let old = canvas.clone();
        maps.add(SUPPLY_15, 100, 1.0);
        let full = build_per_position(&maps, rows, cols);
        let (ys, xs) = ((9, 40), (3, 21));
        canvas.refill_rect(&maps, rows, cols, &[SUPPLY_15], ys, xs);
        let (h, w) = (canvas.h, canvas.w);
        let mut inside_changed = 0;
        for p in 0..MAIN_PLANES.len() {
            for y in 0..h {
                for x in 0..w {
                    let i = p * h * w + y * w + x;
                    let averages_of_f = p != SUPPLY_15 && p % MAIN_FEATURES == SUPPLY_15;
                    let inside = (ys.0..ys.1).contains(&y) && (xs.0..xs.1).contains(&x);
                    let want = if averages_of_f && !inside {
                        old.data[i]
                    } else {
                        full[i]
                    };
                    assert_eq!(
                        canvas.data[i].to_bits(),
                        want.to_bits(),
                        "plane {p} ({y}, {x})"
                    );
                    inside_changed +=
                        usize::from(inside && averages_of_f && old.data[i] != full[i]);
                }
            }
        }
        assert!(inside_changed > 0, "the change reached no refilled average");
    }

    #[test]
    fn canvas_crops_and_averages_match_direct_sums() {
        let (rows, cols) = (9, 6);
        let raw: [Vec<f32>; 5] =
            std::array::from_fn(|f| (0..rows * cols).map(|i| (i * (f + 1) % 7) as f32).collect());
        let maps = RegionMaps {
            maps: raw.clone(),
            scale: [1.0; 5],
        };
        let canvas = Canvas::build(&maps, rows, cols);
        let mut crop = Vec::new();
        let (r, c) = (4usize, 2usize);
        canvas.crop(r, c, &mut crop);
        let at = |f: usize, rr: i64, cc: i64| -> f32 {
            if rr < 0 || cc < 0 || rr >= rows as i64 || cc >= cols as i64 {
                0.0
            } else {
                raw[f][rr as usize * cols + cc as usize]
            }
        };
        // The crop's centre is the vehicle's region.
        for f in 0..5 {
            assert_eq!(crop[f * 529 + 11 * 23 + 11], at(f, r as i64, c as i64));
        }
        // A 15 × 15 average two regions north-east of the centre.
        let (wy, wx) = (13usize, 12usize);
        let (cr, cc) = (r as i64 + wy as i64 - 11, c as i64 + wx as i64 - 11);
        let mut s = 0.0;
        for y in cr - 7..=cr + 7 {
            for x in cc - 7..=cc + 7 {
                s += at(2, y, x);
            }
        }
        let got = crop[(5 + 2) * 529 + wy * 23 + wx];
        assert!((got - s / 225.0).abs() < 1e-5, "{got} vs {}", s / 225.0);
    }
}
