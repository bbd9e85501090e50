//! The exact sequential update of Algorithm 2 without a window pass per decision.
//!
//! The reference is a pass over the deciding vehicle's 23 × 23 window of the current
//! canvas (`WindowNet::main_q`) for every decision. (Until 2026-12-18 a tick's decisions
//! before its first move read candle's whole-map pass instead: the same values to
//! rounding, summed in another order.) A decision only needs the best sensible move, and
//! a move shifts the maps by one vehicle at two regions. So each target region keeps a
//! value of moving into it (`base`: the tick's whole-map pass through
//! [`WindowNet::patch_bounded`], bit for bit the windows' values before the first move,
//! or the last exact pass over it) and a range the reference lies in around it:
//!
//! - the change since: the first layer is linear, so a unit change of one feature map
//!   at one region moves its units by known amounts (signs kept); ReLU moves a unit in
//!   the direction of its input's change and by at most as much, so each layer above
//!   carries an interval of change through its signed weights — one range per feature
//!   and offset for a unit increase, and one per group of maps a move changes together at
//!   one region (`response.rs`; a decrease swaps its ends), added per move;
//! - rounding: both evaluations are within the running error bound of the tick's first
//!   pass (which grows with the change), and the canvas's own f32 rounding adds 2⁻²⁴ of
//!   its values through the absolute network.
//!
//! When the best move's lower bound beats every other sensible move's upper bound, it is
//! the move the reference picks; otherwise the targets the decision reads are recomputed
//! exactly (`WindowNet::patch`: bit for bit the window pass's values) and the decision is
//! the reference's, ties and all.
//!
//! Translation equivariance makes all of this per target region, not per deciding vehicle:
//! the main-branch value of a move into region T is the same output element of the
//! whole-map pass whichever region the move starts from.

use super::features::{Canvas, PAD, REACH, RegionLayout};
use movi_models::qnet::{ACTIONS, MAIN_PLANES, QNetwork, WindowNet};
use movi_models::qwindow::{PassBuffers, RECEPTIVE};
use response::{GROUPS, Responses, Tables};

mod response;

/// How far (regions) one map change reaches an output: the receptive field's half-width
/// plus the 30 × 30 average's reach.
const REACH_OUT: i64 = (RECEPTIVE / 2) as i64 + 15;
const RSIDE: usize = 2 * REACH_OUT as usize + 1;
/// Canvas offset of a target region's output element (the whole-map output of region
/// (r, c) is at (r + 7, c + 7): moves of up to 7 regions each way).
const OFF: usize = REACH as usize;

/// What one network gives the certificate: its plain-loop pass, the response of every
/// output to a unit change of each feature map (and of each group of maps a move changes
/// together) at a region, how much such a change can raise the absolute network's output
/// (the rounding bounds scale with it), and the rounding terms.
#[derive(Debug, Clone)]
pub struct Certifier {
    net: WindowNet,
    kernel: Vec<f32>,
    tables: Responses,
    abs_bias: f64,
    /// How the rounding of two evaluations grows with the absolute network's output (per
    /// unit of its growth).
    rounding: f64,
}

/// The canvas's own rounding (f32 of exact sums): 2⁻²⁴ of each of two canvases' values,
/// through the absolute weights (per unit of the absolute network's output).
const CANVAS_ROUNDING: f64 = 1.0 / (1u64 << 22) as f64;
/// The base's error bound covers its own evaluation; the reference's (a window pass over
/// the current maps, the same loops) is of the same size to first order.
const TWO_EVALUATIONS: f64 = 2.1;

impl Certifier {
    /// Tables for `net` on a map `cols` regions wide, with those of the groups of maps a
    /// move changes together if `groups` (two more tables to build, worth it where the
    /// certifier serves many ticks; a network in training is new every tick).
    pub fn new(net: &QNetwork, cols: usize, groups: bool) -> candle_core::Result<Self> {
        let net = WindowNet::new(net)?;
        let kernel = net.abs_kernel();
        let tables = Responses::new(&net, &kernel, cols, groups);
        // Each evaluation's error can grow by `rounding` per unit of the absolute
        // network's growth.
        let rounding = 2.0 * f64::from(net.rounding()) * 1.01;
        Ok(Certifier {
            abs_bias: f64::from(net.abs_bias()),
            net,
            kernel,
            tables,
            rounding,
        })
    }
}

/// The absolute network's output at every target region of a `rows × cols` map on
/// `canvas` (an upper bound: with slack for the f32 kernel's own rounding).
fn abs_outputs(cert: &Certifier, canvas: &Canvas, rows: usize, cols: usize) -> Vec<f64> {
    let plane = canvas.h * canvas.w;
    let rf = RECEPTIVE * RECEPTIVE;
    let mut out = vec![0f64; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let mut s = cert.abs_bias;
            for p in 0..MAIN_PLANES.len() {
                for ky in 0..RECEPTIVE {
                    let row = &canvas.data[p * plane + (r + OFF + ky) * canvas.w + c + OFF..]
                        [..RECEPTIVE];
                    let g = &cert.kernel[p * rf + ky * RECEPTIVE..][..RECEPTIVE];
                    s += g
                        .iter()
                        .zip(row)
                        .map(|(g, v)| f64::from(*g) * f64::from(v.abs()))
                        .sum::<f64>();
                }
            }
            out[r * cols + c] = s * (1.0 + 1e-5);
        }
    }
    out
}

/// A rectangle of target regions (rows, columns; ends exclusive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Targets {
    rows: (usize, usize),
    cols: (usize, usize),
}

impl Targets {
    /// The canvas rows and columns an exact pass over these targets reads: each target's
    /// output element and the receptive field below and right of it.
    pub fn canvas_rect(&self) -> ((usize, usize), (usize, usize)) {
        let m = RECEPTIVE - 1;
        (
            (self.rows.0 + OFF, self.rows.1 + OFF + m),
            (self.cols.0 + OFF, self.cols.1 + OFF + m),
        )
    }
}

/// What [`Tracker::certify`] concludes about a decision.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// The bounds settle it: the reference picks this move.
    Settled(usize),
    /// They do not: the reference's pick is one of these moves.
    Contenders(Vec<usize>),
}

/// One tick's bounds, from its first decision on.
#[derive(Debug, Clone)]
pub struct Tracker {
    rows: usize,
    cols: usize,
    /// Per target region: the last main-branch value of a move into it.
    base: Vec<f32>,
    /// Whether `base` is the reference's value for the current maps, bit for bit.
    exact: Vec<bool>,
    /// Bounds on how far the exact value has moved since `base` was computed: it lies in
    /// `base + [lo, hi]`.
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// How much the absolute network's output can have grown at each target since the
    /// tick started (the rounding bounds scale with it).
    growth: Vec<f64>,
    /// The absolute network's output at the tick's start.
    abs0: Vec<f64>,
    /// Bound on the rounding of the tick's first evaluation (`base` at the start).
    err0: Vec<f64>,
    /// Exact passes (each over the targets one decision reads).
    pub passes: u64,
    /// Their memory, reused from pass to pass.
    buffers: PassBuffers,
    /// [`Tracker::certify`]'s bounds in the order of its moves, reused from decision to
    /// decision.
    bounds: Vec<(f64, f64)>,
}

impl Tracker {
    /// At a tick's first decision: the base is a whole-map pass over `canvas` with
    /// error bounds, and every target is exact (the pass's values are, bit for bit, the
    /// reference's window passes over the tick's first maps).
    pub fn start(cert: &Certifier, layout: &RegionLayout, canvas: &Canvas) -> Self {
        let (rows, cols) = (layout.rows, layout.cols);
        // Two independent passes over the same canvas, side by side on rayon's pool (the
        // same values on any number of threads).
        let ((base, err), abs0) = rayon::join(
            || {
                cert.net.patch_bounded(
                    &canvas.data,
                    (canvas.h, canvas.w),
                    (OFF, rows + OFF),
                    (OFF, cols + OFF),
                )
            },
            || abs_outputs(cert, canvas, rows, cols),
        );
        let err0 = err.iter().map(|&e| f64::from(e)).collect();
        Tracker::exact_at((rows, cols), base, abs0, err0)
    }

    /// A tracker whose every target is exact at `base`, with the absolute network's
    /// outputs `abs0` and the rounding bounds `err0` of the evaluation that gave it.
    fn exact_at(
        (rows, cols): (usize, usize),
        base: Vec<f32>,
        abs0: Vec<f64>,
        err0: Vec<f64>,
    ) -> Self {
        let n = rows * cols;
        Tracker {
            rows,
            cols,
            base,
            exact: vec![true; n],
            lo: vec![0.0; n],
            hi: vec![0.0; n],
            growth: vec![0.0; n],
            abs0,
            err0,
            passes: 0,
            buffers: PassBuffers::default(),
            bounds: Vec::new(),
        }
    }

    /// A move changed feature map `feature` at `region` by `change` (scaled units, any
    /// sign): every output it reaches may have moved, and none is exact any more.
    fn changed(&mut self, cert: &Certifier, feature: usize, region: usize, change: f64) {
        let tables = cert.tables.single[feature]
            .as_ref()
            .expect("a move changes only the maps it moves, never the forecast");
        self.add_change(tables, region, change, 0.0, change.abs());
    }

    /// A move's changes `(feature, region, change)`, as `features::apply_move` makes them:
    /// the maps of a group of [`GROUPS`] changed at one region by amounts within 10⁻³ of
    /// each other (they differ by the maps' f32 rounding) are added through the group's
    /// table, widened by their differences; the others one by one.
    pub fn moved(&mut self, cert: &Certifier, changes: &[(usize, usize, f64)]) {
        let mut rest = changes;
        while let Some(&(_, region, c)) = rest.first() {
            let here = rest.iter().take_while(|x| x.1 == region).count();
            let (group, after) = rest.split_at(here);
            rest = after;
            let joint = GROUPS
                .iter()
                .position(|g| g.len() == group.len() && g.iter().zip(group).all(|(f, x)| *f == x.0))
                .and_then(|k| cert.tables.groups.get(k));
            // Each map's change is c + e with |e| ≤ `spread`: the group's range for c, widened
            // by the absolute network's response to the residuals (`growth`: the residual's
            // first-layer change moves every unit above by at most its absolute weights'
            // share, which is what the growth table composes).
            let spread = group.iter().map(|x| (x.2 - c).abs()).fold(0.0, f64::max);
            match joint {
                Some(tables) if c != 0.0 && spread <= c.abs() * 1e-3 => {
                    let size = group.iter().map(|x| x.2.abs()).fold(0.0, f64::max);
                    self.add_change(tables, region, c, spread, size);
                }
                _ => {
                    for &(f, at, change) in group {
                        self.changed(cert, f, at, change);
                    }
                }
            }
        }
    }

    /// Adds to every target a change at `region` reaches: `change` times the tables'
    /// range (ends swapped for a decrease), widened by `widen` times their growth, and
    /// `grow` times their growth to the rounding terms' growth. None is exact any more.
    fn add_change(&mut self, tables: &Tables, region: usize, change: f64, widen: f64, grow: f64) {
        let z = ((region / self.cols) as i64, (region % self.cols) as i64);
        let (lo, hi, growth) = (&mut self.lo, &mut self.hi, &mut self.growth);
        tables.each_run(
            z,
            (self.rows, self.cols),
            change >= 0.0,
            |t, lo_t, hi_t, g_t| {
                let n = lo_t.len();
                // Slices cut to length first: no bounds checks in the loops.
                let (lo, hi, growth) =
                    (&mut lo[t..][..n], &mut hi[t..][..n], &mut growth[t..][..n]);
                for ((lo, a), g) in lo.iter_mut().zip(lo_t).zip(g_t) {
                    *lo += change * a - widen * g;
                }
                for ((hi, b), g) in hi.iter_mut().zip(hi_t).zip(g_t) {
                    *hi += change * b + widen * g;
                }
                for (gr, g) in growth.iter_mut().zip(g_t) {
                    *gr += grow * g;
                }
            },
        );
        self.exact.iter_mut().for_each(|e| *e = false);
    }

    /// Bounds `(lo, hi)` on the reference's value of action `a` moving into target `t`
    /// (`aux` its auxiliary term): the value itself where `t` is exact.
    fn interval(&self, cert: &Certifier, t: usize, aux: f32) -> (f64, f64) {
        if self.exact[t] {
            let q = f64::from(self.base[t] + aux);
            return (q, q);
        }
        let r = (TWO_EVALUATIONS * self.err0[t]
            + cert.rounding * self.growth[t]
            + CANVAS_ROUNDING * (self.abs0[t] + self.growth[t]))
            * (1.0 + 1e-9);
        let m = f64::from(self.base[t]) + f64::from(aux);
        let (l, h) = ((m + self.lo[t]) - r, (m + self.hi[t]) + r);
        // The reference adds in f32: allow its last rounding, and f64's here.
        let slack = |v: f64| v.abs() * (f64::from(f32::EPSILON) + 1e-12) + 1e-38;
        (l - slack(l), h + slack(h))
    }

    /// What the bounds say about the `legal` moves (into `targets`, one each; `aux` holds
    /// each action's auxiliary term): the best one, if they settle it; else the
    /// contenders, every move whose upper bound reaches the highest lower bound. The
    /// others are below the reference's value of the move holding that lower bound, so the
    /// pick among the contenders is the pick among all (ties included: those left out are
    /// strictly lower), and an exact pass needs only their targets.
    pub fn certify(
        &mut self,
        cert: &Certifier,
        legal: &[usize],
        targets: &[usize],
        aux: &[f32; ACTIONS],
    ) -> Verdict {
        debug_assert_eq!(legal.len(), targets.len(), "a target per move");
        // In the order of `legal` (memory reused from decision to decision).
        let mut bounds = std::mem::take(&mut self.bounds);
        bounds.clear();
        // Only the move with the highest lower bound (the first of equal ones) can be
        // settled as the best.
        let mut best: Option<(usize, f64)> = None;
        for (i, (&a, &t)) in legal.iter().zip(targets).enumerate() {
            let (l, h) = self.interval(cert, t, aux[a]);
            bounds.push((l, h));
            if best.is_none_or(|(_, v)| l > v) {
                best = Some((i, l));
            }
        }
        let verdict = match best {
            Some((b, l)) if bounds.iter().enumerate().all(|(i, x)| i == b || x.1 < l) => {
                Verdict::Settled(legal[b])
            }
            _ => Verdict::Contenders(can_be_best(legal, &bounds)),
        };
        self.bounds = bounds;
        verdict
    }

    /// The targets an exact pass for the `legal` moves from `region` recomputes (every
    /// non-exact one they read, or the whole map where that costs little more), or `None`
    /// when all are exact.
    pub fn stale_targets(
        &self,
        layout: &RegionLayout,
        region: usize,
        legal: &[usize],
    ) -> Option<Targets> {
        let (mut r0, mut r1, mut c0, mut c1) = (usize::MAX, 0, usize::MAX, 0);
        for &a in legal {
            let t = layout
                .target(region, a)
                .expect("sensible moves stay on the map");
            if !self.exact[t] {
                let (r, c) = (t / self.cols, t % self.cols);
                (r0, r1, c0, c1) = (r0.min(r), r1.max(r + 1), c0.min(c), c1.max(c + 1));
            }
        }
        if r0 >= r1 {
            return None;
        }
        // On a small map the whole of it costs little more than the box, and spares the
        // passes of the decisions until the next move.
        let cost = |h: usize, w: usize| (h + RECEPTIVE - 3) * (w + RECEPTIVE - 3);
        if 4 * cost(self.rows, self.cols) <= 5 * cost(r1 - r0, c1 - c0) {
            (r0, r1, c0, c1) = (0, self.rows, 0, self.cols);
        }
        Some(Targets {
            rows: (r0, r1),
            cols: (c0, c1),
        })
    }

    /// Recomputes `targets` exactly on `canvas`, which must be current inside
    /// [`Targets::canvas_rect`].
    pub fn refresh(&mut self, cert: &Certifier, canvas: &Canvas, targets: Targets) {
        let ((r0, r1), (c0, c1)) = (targets.rows, targets.cols);
        self.passes += 1;
        let q = cert.net.patch_with(
            &canvas.data,
            (canvas.h, canvas.w),
            (r0 + OFF, r1 + OFF),
            (c0 + OFF, c1 + OFF),
            &mut self.buffers,
        );
        let pw = c1 - c0;
        for r in r0..r1 {
            for c in c0..c1 {
                let t = r * self.cols + c;
                self.base[t] = q[(r - r0) * pw + c - c0];
                self.exact[t] = true;
                (self.lo[t], self.hi[t]) = (0.0, 0.0);
            }
        }
    }

    /// The reference's pick among `legal` once every target it reads is exact: the highest
    /// Q-value, the lowest action on ties (as the window pass's decision).
    pub fn exact_best(
        &self,
        layout: &RegionLayout,
        region: usize,
        legal: &[usize],
        aux: &[f32; ACTIONS],
    ) -> usize {
        let q = |a: usize| {
            let t = layout
                .target(region, a)
                .expect("sensible moves stay on the map");
            debug_assert!(self.exact[t]);
            self.base[t] + aux[a]
        };
        *legal
            .iter()
            .max_by(|&&a, &&b| q(a).total_cmp(&q(b)).then(b.cmp(&a)))
            .expect("staying is always sensible")
    }
}

/// The actions among `legal` whose value can be the highest, given each one's `(lo, hi)`
/// (`bounds`, in the order of `legal`): those whose upper bound reaches the highest lower
/// bound. (Its second pass over the bounds runs only for the decisions they do not settle;
/// finding the floor in `certify`'s loop put it on every decision's path.)
fn can_be_best(legal: &[usize], bounds: &[(f64, f64)]) -> Vec<usize> {
    let floor = bounds.iter().map(|b| b.0).fold(f64::NEG_INFINITY, f64::max);
    legal
        .iter()
        .zip(bounds)
        .filter(|(_, b)| b.1 >= floor)
        .map(|(&a, _)| a)
        .collect()
}

const _: () = assert!(PAD == 11 && OFF == 7);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policies::dqn::features::{
        IDLE, MAIN_FEATURES, RegionMaps, SUPPLY_0, SUPPLY_15, SUPPLY_30, Scaling,
    };
    use movi_models::qnet::{Config, QModel};

    #[test]
    fn the_best_of_any_values_within_the_bounds_is_a_contender() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..2000 {
            let n = rng.random_range(1..40);
            let legal: Vec<usize> = (0..n).map(|i| i * 3).collect();
            let mut bounds = vec![(0f64, 0f64); 3 * n];
            let mut values = vec![f64::NEG_INFINITY; 3 * n];
            for &a in &legal {
                let mid: f64 = rng.random_range(-3.0..3.0);
                // Some exact (a point), some wide, values anywhere inside; ties occur.
                let r: f64 = if rng.random::<f64>() < 0.2 {
                    0.0
                } else {
                    rng.random_range(0.0..2.0)
                };
                bounds[a] = (mid - r, mid + r);
                values[a] = if rng.random::<f64>() < 0.1 {
                    mid + r
                } else {
                    (mid + rng.random_range(-r..=r)).clamp(mid - r, mid + r)
                };
            }
            let in_order: Vec<(f64, f64)> = legal.iter().map(|&a| bounds[a]).collect();
            let c = can_be_best(&legal, &in_order);
            let best = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            // Every action attaining the highest value (so the reference's tie-break among
            // them) is a contender.
            for &a in &legal {
                if values[a] == best {
                    assert!(c.contains(&a), "{a} attains {best} but is not a contender");
                }
            }
            assert!(!c.is_empty() && c.iter().all(|a| legal.contains(a)));
        }
    }

    /// A tracker whose targets are all exact at `base`, with no rounding terms.
    fn fresh(rows: usize, cols: usize, base: Vec<f32>) -> Tracker {
        let n = rows * cols;
        Tracker::exact_at((rows, cols), base, vec![0.0; n], vec![0.0; n])
    }

    /// Applies `steps` (each a move's changes: feature, region, raw count) to a `rows ×
    /// cols` map scaled by `scaling`, adding each step to the bounds through
    /// [`Tracker::moved`] (or change by change), and checks after every step that each
    /// target's true change lies within its range and the absolute network's growth within
    /// the rounding terms'. Returns the tracker and the last step's true changes.
    fn check_bounds(
        (rows, cols): (usize, usize),
        scaling: Scaling,
        cert: &Certifier,
        steps: &[&[(usize, usize, f32)]],
        by_move: bool,
    ) -> (Tracker, Vec<f64>) {
        let raw: [Vec<f32>; MAIN_FEATURES] =
            std::array::from_fn(|f| (0..rows * cols).map(|i| ((i * 5 + f) % 9) as f32).collect());
        let mut maps = RegionMaps::new(raw, &vec![true; rows * cols], scaling);
        let mut canvas = Canvas::build(&maps, rows, cols);
        let (h, w) = (canvas.h, canvas.w);
        let before = cert
            .net
            .patch(&canvas.data, (h, w), (OFF, rows + OFF), (OFF, cols + OFF));
        let abs_before = abs_outputs(cert, &canvas, rows, cols);
        let mut t = fresh(rows, cols, before.clone());
        let mut moved = 0;
        let mut last = Vec::new();
        for step in steps {
            let mut changes = Vec::new();
            for &(f, region, n) in *step {
                let old = maps.maps[f][region];
                maps.add(f, region, n);
                changes.push((f, region, f64::from(maps.maps[f][region]) - f64::from(old)));
                canvas.refill(&maps, rows, cols, &[f]);
            }
            if by_move {
                t.moved(cert, &changes);
            } else {
                for (f, region, change) in changes {
                    t.changed(cert, f, region, change);
                }
            }
            assert!(t.exact.iter().all(|e| !e));
            let after = cert
                .net
                .patch(&canvas.data, (h, w), (OFF, rows + OFF), (OFF, cols + OFF));
            for i in 0..rows * cols {
                let change = f64::from(after[i]) - f64::from(before[i]);
                // Rounding of the two evaluations (a few of the outputs' ulps).
                let tol = 1e-5 + 1e-6 * f64::from(before[i].abs());
                assert!(
                    t.lo[i] - tol <= change && change <= t.hi[i] + tol,
                    "target {i}: {change} outside [{}, {}]",
                    t.lo[i],
                    t.hi[i]
                );
                moved += usize::from(change != 0.0);
            }
            last = (0..rows * cols)
                .map(|i| f64::from(after[i]) - f64::from(before[i]))
                .collect();
            // The rounding bounds' growth covers the absolute network's (on canvases whose
            // own f32 rounding the bounds allow for apart, `CANVAS_ROUNDING`).
            for (i, (a, b)) in abs_outputs(cert, &canvas, rows, cols)
                .iter()
                .zip(&abs_before)
                .enumerate()
            {
                let g = t.growth[i] + CANVAS_ROUNDING * (a + b);
                assert!(a - b <= g, "target {i}: grew {} > {g}", a - b);
            }
        }
        assert!(moved > 0, "the change reached no target");
        (t, last)
    }

    #[test]
    fn a_moves_bound_covers_the_change_of_every_target() {
        let model = QModel::new(&Config::default(), 3, "test").unwrap();
        let cert = Certifier::new(&model.net, 6, false).unwrap();
        // Decreases and increases (a decrease swaps a range's ends), checked after each.
        let steps: Vec<&[(usize, usize, f32)]> = vec![
            &[(SUPPLY_0, 40, -1.0)],
            &[(SUPPLY_30, 40, -1.0)],
            &[(SUPPLY_30, 52, 1.0)],
            &[(SUPPLY_15, 100, 1.0)],
            &[(SUPPLY_0, 7, -1.0)],
            &[(SUPPLY_0, 150, 1.0)],
        ];
        check_bounds((29, 6), Scaling::Mean, &cert, &steps, false);
    }

    /// On a network whose weights are all positive and whose units never clip, a change's
    /// range is exact at one end (every unit moves with the input, ReLUs included; ten
    /// vehicles, so that the outputs' f32 rounding is small beside it): a group's table
    /// must give the true change of all its maps together, so a wrong table, a missing map
    /// or a wrong sign shows. (There a group's table is the sum of its maps' tables, so
    /// this does not show whether groups are used: the widths in the test above do.) And
    /// where a group's maps change by slightly different amounts, its range and growth
    /// must still cover the map-by-map ones, whose ends are exact here: without the
    /// widening by the differences, or with the first change's size as the growth's,
    /// they would not.
    #[test]
    fn a_groups_range_is_the_true_change_where_no_unit_clips() {
        let model = QModel::new(&Config::default(), 3, "test").unwrap();
        let positive: Vec<_> = model
            .weights()
            .unwrap()
            .into_iter()
            .map(|(name, dims, w)| {
                let w = if name.ends_with("bias") {
                    vec![1.0; w.len()]
                } else {
                    w.iter().map(|v| v.abs()).collect()
                };
                (name, dims, w)
            })
            .collect();
        model.set_weights(&positive).unwrap();
        let leave = [
            (SUPPLY_0, 40, -10.0),
            (SUPPLY_15, 40, -10.0),
            (SUPPLY_30, 40, -10.0),
            (IDLE, 40, -10.0),
        ];
        let arrive = [(SUPPLY_15, 47, 10.0), (SUPPLY_30, 47, 10.0)];
        for (rows, cols) in [(29, 6), (12, 30)] {
            let cert = Certifier::new(&model.net, cols, true).unwrap();
            for (step, up) in [(&leave[..], false), (&arrive[..], true)] {
                let (t, change) =
                    check_bounds((rows, cols), Scaling::Fixed(100.0), &cert, &[step], true);
                let mut reached = 0;
                for (i, c) in change.iter().enumerate() {
                    let end = if up { t.hi[i] } else { t.lo[i] };
                    assert!(
                        (c - end).abs() <= 1e-2 * end.abs() + 1e-4,
                        "target {i}: {c} against {end}"
                    );
                    reached += usize::from(*c != 0.0);
                }
                assert!(reached > 0);
            }
            // Unequal changes of one group (the first the smallest): the group's range
            // must reach the exact end the maps give one by one.
            let single = Certifier::new(&model.net, cols, false).unwrap();
            let changes: Vec<(usize, usize, f64)> = [(SUPPLY_0, 0.1), (SUPPLY_15, 0.10009)]
                .into_iter()
                .chain([(SUPPLY_30, 0.10005), (IDLE, 0.10008)])
                .map(|(f, c)| (f, 40, -c))
                .collect();
            let (mut grouped, mut apart) = (
                fresh(rows, cols, vec![0.0; rows * cols]),
                fresh(rows, cols, vec![0.0; rows * cols]),
            );
            grouped.moved(&cert, &changes);
            apart.moved(&single, &changes);
            let slack = |v: f64| 1e-12 * v.abs();
            for i in 0..rows * cols {
                assert!(
                    grouped.lo[i] <= apart.lo[i] + slack(apart.lo[i]),
                    "target {i}: {} above {}",
                    grouped.lo[i],
                    apart.lo[i]
                );
                assert!(
                    grouped.hi[i] >= apart.hi[i] - slack(apart.hi[i]),
                    "target {i}"
                );
                assert!(
                    grouped.growth[i] >= apart.growth[i] - slack(apart.growth[i]),
                    "target {i}"
                );
            }
            assert!(
                apart.lo.iter().any(|l| *l < 0.0),
                "the change reached a target"
            );
        }
    }

    /// Whole moves (four maps where a vehicle leaves, two where it arrives within 15
    /// minutes, one beyond) through the groups' tables, on a narrow map (tables by source
    /// column) and a wide one (by offset), under fixed scaling (every map changes by the
    /// same amount: the groups' tables) and mean scaling (each by its own: map by map).
    #[test]
    fn whole_moves_bounds_cover_every_targets_change_narrow_or_wide_grouped_or_not() {
        let model = QModel::new(&Config::default(), 3, "test").unwrap();
        let leave = |r| {
            [
                (SUPPLY_0, r, -1.0),
                (SUPPLY_15, r, -1.0),
                (SUPPLY_30, r, -1.0),
                (IDLE, r, -1.0),
            ]
        };
        for (rows, cols) in [(29, 6), (12, 30)] {
            let (a, b, c, d) = (40, 47, 100, 95);
            let m1 = [&leave(a)[..], &[(SUPPLY_15, b, 1.0), (SUPPLY_30, b, 1.0)]].concat();
            let m2 = [&leave(c)[..], &[(SUPPLY_30, d, 1.0)]].concat();
            let m3 = [&leave(b)[..], &[(SUPPLY_15, a, 1.0), (SUPPLY_30, a, 1.0)]].concat();
            let steps: Vec<&[(usize, usize, f32)]> = vec![&m1, &m2, &m3];
            let grouped = Certifier::new(&model.net, cols, true).unwrap();
            let single = Certifier::new(&model.net, cols, false).unwrap();
            let scaling = Scaling::Fixed(100.0);
            let (joint, _) = check_bounds((rows, cols), scaling, &grouped, &steps, true);
            let (apart, _) = check_bounds((rows, cols), scaling, &single, &steps, true);
            check_bounds((rows, cols), Scaling::Mean, &grouped, &steps, true);
            // The groups' ranges are the narrower (the first layer sums a group's change
            // with its signs before the ReLUs widen it).
            let width = |t: &Tracker| t.hi.iter().zip(&t.lo).map(|(h, l)| h - l).sum::<f64>();
            assert!(
                width(&joint) < 0.95 * width(&apart),
                "{} against {}",
                width(&joint),
                width(&apart)
            );
        }
    }

    /// A narrow map's tables laid out by source column give the bounds the tables by
    /// offset give, bit for bit.
    #[test]
    fn tables_by_column_add_what_tables_by_offset_add() {
        let model = QModel::new(&Config::default(), 5, "test").unwrap();
        let narrow = Certifier::new(&model.net, 6, true).unwrap();
        let by_offset = Certifier::new(&model.net, REACH_OUT as usize + 2, true).unwrap();
        let mut a = fresh(29, 6, vec![0.0; 29 * 6]);
        let mut b = fresh(29, 6, vec![0.0; 29 * 6]);
        for (f, region, change) in [
            (SUPPLY_0, 0, -0.01),
            (IDLE, 173, 0.02),
            (SUPPLY_15, 90, -0.03),
        ] {
            a.changed(&narrow, f, region, change);
            b.changed(&by_offset, f, region, change);
        }
        let moves = [
            (SUPPLY_0, 60, -0.01),
            (SUPPLY_15, 60, -0.01),
            (SUPPLY_30, 60, -0.01),
            (IDLE, 60, -0.01),
            (SUPPLY_15, 5, 0.01),
            (SUPPLY_30, 5, 0.01),
        ];
        a.moved(&narrow, &moves);
        b.moved(&by_offset, &moves);
        assert_eq!((&a.lo, &a.hi, &a.growth), (&b.lo, &b.hi, &b.growth));
        assert!(
            a.hi.iter().all(|h| *h > 0.0),
            "every target of the narrow map is within reach"
        );
    }
}
