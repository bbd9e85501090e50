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
//!   and offset for a unit increase ([`response`]; a decrease swaps its ends), added per
//!   move;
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

use super::features::{Canvas, MAIN_FEATURES, PAD, REACH, RegionLayout};
use movi_models::qnet::{ACTIONS, MAIN_PLANES, QNetwork, WindowNet};
use movi_models::qwindow::{PassBuffers, RECEPTIVE};

/// How far (regions) one map change reaches an output: the receptive field's half-width
/// plus the 30 × 30 average's reach.
const REACH_OUT: i64 = (RECEPTIVE / 2) as i64 + 15;
const RSIDE: usize = 2 * REACH_OUT as usize + 1;
/// Canvas offset of a target region's output element (the whole-map output of region
/// (r, c) is at (r + 7, c + 7): moves of up to 7 regions each way).
const OFF: usize = REACH as usize;

/// What one network gives the certificate: its plain-loop pass, the response of every
/// output to a unit change of each feature map at a region, and the rounding terms.
#[derive(Debug, Clone)]
pub struct Certifier {
    net: WindowNet,
    kernel: Vec<f32>,
    resp: [Response; MAIN_FEATURES],
    /// Per feature, how much a unit change of its map at one region can raise the
    /// absolute network's output, by offset ([`growth_response`]; the rounding bounds
    /// scale with it).
    growth: [Vec<f64>; MAIN_FEATURES],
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
    /// Tables for `net`.
    pub fn new(net: &QNetwork) -> candle_core::Result<Self> {
        let net = WindowNet::new(net)?;
        let kernel = net.abs_kernel();
        let resp = std::array::from_fn(|f| response(&net, f));
        let growth = std::array::from_fn(|f| growth_response(&kernel, f));
        // Each evaluation's error can grow by `rounding` per unit of the absolute
        // network's growth.
        let rounding = 2.0 * f64::from(net.rounding()) * 1.01;
        Ok(Certifier {
            abs_bias: f64::from(net.abs_bias()),
            net,
            kernel,
            resp,
            growth,
            rounding,
        })
    }
}

/// How far every output can move per unit change (+1) of one feature map at one region.
#[derive(Debug, Clone)]
struct Response {
    /// The change's lower bound per output, by its offset from the region (`RSIDE` ×
    /// `RSIDE`, row-major); never positive.
    lo: Vec<f64>,
    /// Its upper bound; never negative.
    hi: Vec<f64>,
}

/// How much canvas plane `plane` changes at offset `(ey, ex)` from a region whose map
/// changed by one unit: its crop there, its 15 × 15 and 30 × 30 averages over their boxes.
fn unit_change(plane: usize, ey: i64, ex: i64) -> f64 {
    match plane / MAIN_FEATURES {
        0 => f64::from(u8::from(ey == 0 && ex == 0)),
        1 => f64::from(u8::from(ey.abs() <= 7 && ex.abs() <= 7)) / 225.0,
        _ => {
            f64::from(u8::from(
                (-14..=15).contains(&ey) && (-14..=15).contains(&ex),
            )) / 900.0
        }
    }
}

/// `Σ w(plane, ky, kx) · unit_change(plane, dy + ky − k/2, dx + kx − k/2)` over `planes`
/// and a `k × k` kernel: how much an output centred at offset `(dy, dx)` from a region
/// moves when that region's map changes by one unit, through the weights `w`.
fn through_unit_change(
    planes: &[usize],
    k: usize,
    (dy, dx): (i64, i64),
    w: impl Fn(usize, usize, usize) -> f32,
) -> f64 {
    let h = (k / 2) as i64;
    let mut s = 0f64;
    for &p in planes {
        for ky in 0..k {
            for kx in 0..k {
                let u = unit_change(p, dy + ky as i64 - h, dx + kx as i64 - h);
                if u != 0.0 {
                    s += f64::from(w(p, ky, kx)) * u;
                }
            }
        }
    }
    s
}

/// The canvas planes of feature map `f` (its crop and averages).
fn planes_of(f: usize) -> Vec<usize> {
    (0..MAIN_PLANES.len())
        .filter(|p| p % MAIN_FEATURES == f)
        .collect()
}

/// How much a unit change of feature map `f` at one region can raise the absolute
/// network's output, by the output's offset from the region (`RSIDE` × `RSIDE`): the
/// absolute network is linear in |x| through the composed absolute kernel `G`
/// (`kernel`, 15 × 9 × 9), so a change Δ raises it by at most `G ⊛ |Δ|`.
fn growth_response(kernel: &[f32], f: usize) -> Vec<f64> {
    let planes = planes_of(f);
    let mut out = vec![0f64; RSIDE * RSIDE];
    for dy in -REACH_OUT..=REACH_OUT {
        for dx in -REACH_OUT..=REACH_OUT {
            let s = through_unit_change(&planes, RECEPTIVE, (dy, dx), |p, jy, jx| {
                kernel[(p * RECEPTIVE + jy) * RECEPTIVE + jx]
            });
            // Slack for the f32 kernel's own rounding.
            out[(dy + REACH_OUT) as usize * RSIDE + (dx + REACH_OUT) as usize] = s * (1.0 + 1e-5);
        }
    }
    out
}

/// The [`Response`] to feature map `f`, layer by layer as intervals. The first layer is
/// linear, so its change is computed with its signs (a constant change over a 30 × 30 box
/// moves a first-layer unit by the constant times the signed sum of its kernel). ReLU
/// moves a unit in the direction of its input's change and by at most as much, so a unit
/// whose input moves within `[a, b]` moves within `[min(a, 0), max(b, 0)]`, whatever its
/// value; each layer above sums its inputs' intervals through its signed weights. The
/// interval's width is the composed absolute weights' bound on the change's size, but it
/// is not centred on zero: a value's range is half as wide as `±` that bound.
fn response(net: &WindowNet, f: usize) -> Response {
    let layers: Vec<(&[f32], usize, usize, usize)> = net.hidden_layers().collect();
    let halves: Vec<i64> = layers.iter().map(|l| (l.3 / 2) as i64).collect();
    // How far from the changed region a layer's units can change: the output's reach,
    // less the kernels above it.
    let reach = |l: usize| REACH_OUT - halves[l + 1..].iter().sum::<i64>();
    let planes = planes_of(f);
    // In f64: summed in f32 the intervals' own rounding (hundreds of terms per element,
    // three layers) could exceed the slack below.
    let (w1, out1, in1, k1) = layers[0];
    let mut r = reach(0);
    let mut side = 2 * r as usize + 1;
    let (mut lo, mut hi) = (
        vec![0f64; out1 * side * side],
        vec![0f64; out1 * side * side],
    );
    for o in 0..out1 {
        for dy in -r..=r {
            for dx in -r..=r {
                let z = through_unit_change(&planes, k1, (dy, dx), |p, ky, kx| {
                    w1[((o * in1 + p) * k1 + ky) * k1 + kx]
                });
                let i = (o * side + (dy + r) as usize) * side + (dx + r) as usize;
                (lo[i], hi[i]) = (z.min(0.0), z.max(0.0));
            }
        }
    }
    // Each layer's weights applied to its inputs' intervals (zero beyond their reach).
    let through = |w: f32, (a, b): (f64, f64)| {
        let w = f64::from(w);
        if w >= 0.0 {
            (w * a, w * b)
        } else {
            (w * b, w * a)
        }
    };
    for (l, &(w, out, inp, k)) in layers.iter().enumerate().skip(1) {
        let (below, below_side) = (r, side);
        (r, side) = (reach(l), 2 * reach(l) as usize + 1);
        let h = halves[l];
        let (mut nlo, mut nhi) = (vec![0f64; out * side * side], vec![0f64; out * side * side]);
        for o in 0..out {
            for dy in -r..=r {
                for dx in -r..=r {
                    let (mut a, mut b) = (0f64, 0f64);
                    for c in 0..inp {
                        for ky in 0..k {
                            let ey = dy + ky as i64 - h;
                            for kx in 0..k {
                                let ex = dx + kx as i64 - h;
                                if ey.abs() > below || ex.abs() > below {
                                    continue;
                                }
                                let j = (c * below_side + (ey + below) as usize) * below_side
                                    + (ex + below) as usize;
                                let (p, q) =
                                    through(w[((o * inp + c) * k + ky) * k + kx], (lo[j], hi[j]));
                                (a, b) = (a + p, b + q);
                            }
                        }
                    }
                    let i = (o * side + (dy + r) as usize) * side + (dx + r) as usize;
                    (nlo[i], nhi[i]) = (a.min(0.0), b.max(0.0));
                }
            }
        }
        (lo, hi) = (nlo, nhi);
    }
    debug_assert_eq!(r, REACH_OUT);
    // The 1 × 1 output layer (no ReLU).
    let out_w = net.output_weights();
    let mut resp = Response {
        lo: vec![0f64; RSIDE * RSIDE],
        hi: vec![0f64; RSIDE * RSIDE],
    };
    for i in 0..RSIDE * RSIDE {
        let (mut a, mut b) = (0f64, 0f64);
        for (c, &w) in out_w.iter().enumerate() {
            let (p, q) = through(w, (lo[c * RSIDE * RSIDE + i], hi[c * RSIDE * RSIDE + i]));
            (a, b) = (a + p, b + q);
        }
        // Slack for the f32 weights summed here and the canvas's divisions.
        let slack = (b - a) * 1e-5;
        (resp.lo[i], resp.hi[i]) = (a - slack, b + slack);
    }
    resp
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
}

impl Tracker {
    /// At a tick's first decision: the base is a whole-map pass over `canvas` with
    /// error bounds, and every target is exact (the pass's values are, bit for bit, the
    /// reference's window passes over the tick's first maps).
    pub fn start(cert: &Certifier, layout: &RegionLayout, canvas: &Canvas) -> Self {
        let (rows, cols) = (layout.rows, layout.cols);
        let n = rows * cols;
        let (base, err) = cert.net.patch_bounded(
            &canvas.data,
            (canvas.h, canvas.w),
            (OFF, rows + OFF),
            (OFF, cols + OFF),
        );
        let err0 = err.iter().map(|&e| f64::from(e)).collect();
        let abs0 = abs_outputs(cert, canvas, rows, cols);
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
        }
    }

    /// A move changed feature map `feature` at `region` by `change` (scaled units, any
    /// sign): every output it reaches may have moved, and none is exact any more.
    pub fn changed(&mut self, cert: &Certifier, feature: usize, region: usize, change: f64) {
        let (zr, zc) = ((region / self.cols) as i64, (region % self.cols) as i64);
        let resp = &cert.resp[feature];
        let (growth, size) = (&cert.growth[feature], change.abs());
        // A unit change's range, scaled: a decrease swaps its ends.
        let (lo_t, hi_t) = if change >= 0.0 {
            (&resp.lo, &resp.hi)
        } else {
            (&resp.hi, &resp.lo)
        };
        let r0 = (zr - REACH_OUT).max(0) as usize;
        let r1 = ((zr + REACH_OUT + 1) as usize).min(self.rows);
        let c0 = (zc - REACH_OUT).max(0) as usize;
        let c1 = ((zc + REACH_OUT + 1) as usize).min(self.cols);
        let n = c1 - c0;
        for r in r0..r1 {
            let i = (r as i64 - zr + REACH_OUT) as usize * RSIDE
                + (c0 as i64 - zc + REACH_OUT) as usize;
            let t = r * self.cols + c0;
            // Rows cut to length first: no bounds checks in the loop.
            let (lo, hi) = (&mut self.lo[t..][..n], &mut self.hi[t..][..n]);
            for (((lo, hi), a), b) in lo
                .iter_mut()
                .zip(hi)
                .zip(&lo_t[i..][..n])
                .zip(&hi_t[i..][..n])
            {
                *lo += change * a;
                *hi += change * b;
            }
            for (g, d) in self.growth[t..][..n].iter_mut().zip(&growth[i..][..n]) {
                *g += size * d;
            }
        }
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

    /// What the bounds say about the `legal` moves from `region` (`aux` holds each action's
    /// auxiliary term): the best one, if they settle it; else the contenders, every move
    /// whose upper bound reaches the highest lower bound. The others are below the
    /// reference's value of the move holding that lower bound, so the pick among the
    /// contenders is the pick among all (ties included: those left out are strictly lower),
    /// and an exact pass needs only their targets.
    pub fn certify(
        &self,
        cert: &Certifier,
        layout: &RegionLayout,
        region: usize,
        legal: &[usize],
        aux: &[f32; ACTIONS],
    ) -> Verdict {
        let mut bounds = [(0f64, 0f64); ACTIONS];
        // Only the move with the highest lower bound can be settled as the best.
        let mut best: Option<(usize, f64)> = None;
        for &a in legal {
            let t = layout
                .target(region, a)
                .expect("sensible moves stay on the map");
            let (l, h) = self.interval(cert, t, aux[a]);
            bounds[a] = (l, h);
            if best.is_none_or(|(_, v)| l > v) {
                best = Some((a, l));
            }
        }
        match best {
            Some((b, _)) if legal.iter().all(|&a| a == b || bounds[a].1 < bounds[b].0) => {
                Verdict::Settled(b)
            }
            _ => Verdict::Contenders(can_be_best(legal, &bounds)),
        }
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

/// The actions among `legal` whose value can be the highest, given each one's `(lo, hi)`:
/// those whose upper bound reaches the highest lower bound.
fn can_be_best(legal: &[usize], bounds: &[(f64, f64)]) -> Vec<usize> {
    let floor = legal
        .iter()
        .map(|&a| bounds[a].0)
        .fold(f64::NEG_INFINITY, f64::max);
    legal
        .iter()
        .copied()
        .filter(|&a| bounds[a].1 >= floor)
        .collect()
}

const _: () = assert!(PAD == 11 && OFF == 7);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policies::dqn::features::{RegionMaps, SUPPLY_0, SUPPLY_15, SUPPLY_30, Scaling};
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
            let c = can_be_best(&legal, &bounds);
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

    #[test]
    fn a_moves_bound_covers_the_change_of_every_target() {
        let (rows, cols) = (29usize, 6usize);
        let model = QModel::new(&Config::default(), 3, "test").unwrap();
        let cert = Certifier::new(&model.net).unwrap();
        let raw: [Vec<f32>; MAIN_FEATURES] =
            std::array::from_fn(|f| (0..rows * cols).map(|i| ((i * 5 + f) % 9) as f32).collect());
        let mut maps = RegionMaps::new(raw, &vec![true; rows * cols], Scaling::Mean);
        let mut canvas = Canvas::build(&maps, rows, cols);
        let (h, w) = (canvas.h, canvas.w);
        let before = cert
            .net
            .patch(&canvas.data, (h, w), (OFF, rows + OFF), (OFF, cols + OFF));
        let abs_before = abs_outputs(&cert, &canvas, rows, cols);
        let mut t = Tracker {
            rows,
            cols,
            base: before.clone(),
            exact: vec![true; rows * cols],
            lo: vec![0.0; rows * cols],
            hi: vec![0.0; rows * cols],
            growth: vec![0.0; rows * cols],
            abs0: vec![0.0; rows * cols],
            err0: vec![0.0; rows * cols],
            passes: 0,
            buffers: PassBuffers::default(),
        };
        let mut moved = 0;
        // Decreases and increases (a decrease swaps a range's ends), checked after each.
        for (f, region, n) in [
            (SUPPLY_0, 40, -1.0),
            (SUPPLY_30, 40, -1.0),
            (SUPPLY_30, 52, 1.0),
            (SUPPLY_15, 100, 1.0),
            (SUPPLY_0, 7, -1.0),
            (SUPPLY_0, 150, 1.0),
        ] {
            let old = maps.maps[f][region];
            maps.add(f, region, n);
            t.changed(
                &cert,
                f,
                region,
                f64::from(maps.maps[f][region]) - f64::from(old),
            );
            canvas.refill(&maps, rows, cols, f);
            assert!(t.exact.iter().all(|e| !e));
            let after = cert
                .net
                .patch(&canvas.data, (h, w), (OFF, rows + OFF), (OFF, cols + OFF));
            for i in 0..rows * cols {
                let change = f64::from(after[i]) - f64::from(before[i]);
                // Rounding of the two evaluations: far below the bounds here.
                assert!(
                    t.lo[i] - 1e-5 <= change && change <= t.hi[i] + 1e-5,
                    "target {i}: {change} outside [{}, {}]",
                    t.lo[i],
                    t.hi[i]
                );
                moved += usize::from(change != 0.0);
            }
            // The rounding bounds' growth covers the absolute network's.
            for (i, (a, b)) in abs_outputs(&cert, &canvas, rows, cols)
                .iter()
                .zip(&abs_before)
                .enumerate()
            {
                let g = t.growth[i];
                assert!(a - b <= g, "target {i}: grew {} > {g}", a - b);
            }
        }
        assert!(moved > 0, "the change reached no target");
    }
}
