//! How far a change of the maps at one region can move each output: the tables the
//! exact mode's bounds are built from, once per network.
//!
//! A move changes several maps at once where the vehicle leaves (supply now, in 15 and in
//! 30 minutes, idle: −1 each) and where it arrives within 15 minutes (supply in 15 and in
//! 30 minutes: +1 each). Each such group has its own table besides the single maps': the
//! first layer is linear, so the group's change is summed there with its signs before the
//! intervals widen at the ReLUs above — a sixth narrower than the sum of its maps' ranges
//! where the vehicle leaves — and a move adds two tables instead of six.
//!
//! On a map narrow enough that every column is within reach of every other (the synthetic
//! city is 6 regions wide), each table is also laid out per source column as whole rows
//! of targets, so that a change adds to one contiguous run of targets rather than a short
//! run per row.

use super::{REACH_OUT, RSIDE};
use crate::policies::dqn::features::{MAIN_FEATURES, MOVED_FEATURES, SUPPLY_15, SUPPLY_30};
use movi_models::qnet::{MAIN_PLANES, WindowNet};
use movi_models::qwindow::RECEPTIVE;

/// The maps a move changes together at one region, in the order `features::apply_move`
/// changes them: where a vehicle leaves, and where it arrives within 15 minutes.
pub(super) const GROUPS: [&[usize]; 2] = [&MOVED_FEATURES, &[SUPPLY_15, SUPPLY_30]];

/// One table of a change's effect by target, as [`Response`] and the growth tables hold
/// it (by offset, `RSIDE` × `RSIDE`), and on a narrow map also per source column.
#[derive(Debug, Clone)]
pub(super) struct Table {
    by_offset: Vec<f64>,
    /// `[source column][(row offset + REACH_OUT) · cols + target column]`, where the map
    /// is at most `REACH_OUT + 1` columns wide; else empty.
    by_column: Vec<Vec<f64>>,
}

impl Table {
    fn new(by_offset: Vec<f64>, cols: usize) -> Self {
        let narrow = cols as i64 <= REACH_OUT + 1;
        let by_column = if narrow {
            (0..cols as i64)
                .map(|zc| {
                    let mut t = Vec::with_capacity(RSIDE * cols);
                    for dy in 0..RSIDE {
                        for c in 0..cols as i64 {
                            t.push(by_offset[dy * RSIDE + (c - zc + REACH_OUT) as usize]);
                        }
                    }
                    t
                })
                .collect()
        } else {
            Vec::new()
        };
        Table {
            by_offset,
            by_column,
        }
    }

    /// The table's values along target row `r` (of a `cols`-wide map), columns
    /// `c0..c0 + n`, for a change at region `(zr, zc)` (the row within reach).
    fn row(&self, (zr, zc): (i64, i64), r: usize, c0: usize, n: usize) -> &[f64] {
        let dy = (r as i64 - zr + REACH_OUT) as usize;
        &self.by_offset[dy * RSIDE + (c0 as i64 - zc + REACH_OUT) as usize..][..n]
    }
}

/// A change's three tables: its range's ends and the absolute network's growth.
#[derive(Debug, Clone)]
pub(super) struct Tables {
    pub(super) lo: Table,
    pub(super) hi: Table,
    pub(super) growth: Table,
}

impl Tables {
    fn new(resp: Response, growth: Vec<f64>, cols: usize) -> Self {
        Tables {
            lo: Table::new(resp.lo, cols),
            hi: Table::new(resp.hi, cols),
            growth: Table::new(growth, cols),
        }
    }

    /// For each target within reach of region `(zr, zc)` of a `rows × cols` map, calls
    /// `add(first target, lo, hi, growth)` with the tables' values over a run of targets
    /// (whole rows at once on a narrow map); a decrease (`up` false) swaps the range's
    /// ends.
    pub(super) fn each_run(
        &self,
        (zr, zc): (i64, i64),
        (rows, cols): (usize, usize),
        up: bool,
        mut add: impl FnMut(usize, &[f64], &[f64], &[f64]),
    ) {
        let (lo, hi) = if up {
            (&self.lo, &self.hi)
        } else {
            (&self.hi, &self.lo)
        };
        let r0 = (zr - REACH_OUT).max(0) as usize;
        let r1 = ((zr + REACH_OUT + 1) as usize).min(rows);
        let narrow = !self.growth.by_column.is_empty();
        debug_assert!(
            !narrow || self.growth.by_column.len() == cols,
            "tables laid out for a map {} columns wide, used on one {cols} wide",
            self.growth.by_column.len()
        );
        if narrow {
            let (i, n) = (
                (r0 as i64 - zr + REACH_OUT) as usize * cols,
                (r1 - r0) * cols,
            );
            let col = zc as usize;
            add(
                r0 * cols,
                &lo.by_column[col][i..][..n],
                &hi.by_column[col][i..][..n],
                &self.growth.by_column[col][i..][..n],
            );
            return;
        }
        let c0 = (zc - REACH_OUT).max(0) as usize;
        let c1 = ((zc + REACH_OUT + 1) as usize).min(cols);
        let n = c1 - c0;
        for r in r0..r1 {
            add(
                r * cols + c0,
                lo.row((zr, zc), r, c0, n),
                hi.row((zr, zc), r, c0, n),
                self.growth.row((zr, zc), r, c0, n),
            );
        }
    }
}

/// Every table of one network for a map `cols` wide: per feature map a move changes
/// ([`MOVED_FEATURES`]; the forecast never changes within a tick), and per group of
/// [`GROUPS`] (where asked for).
#[derive(Debug, Clone)]
pub(super) struct Responses {
    /// By feature; `None` for the forecast.
    pub(super) single: [Option<Tables>; MAIN_FEATURES],
    /// Empty unless built with groups.
    pub(super) groups: Vec<Tables>,
}

impl Responses {
    /// The tables of `net` (`kernel` its composed absolute kernel) for a map `cols` wide,
    /// with the groups' if `groups`.
    pub(super) fn new(net: &WindowNet, kernel: &[f32], cols: usize, groups: bool) -> Self {
        let tables = |features: &[usize]| {
            Tables::new(
                response(net, features),
                growth_response(kernel, features),
                cols,
            )
        };
        Responses {
            single: std::array::from_fn(|f| MOVED_FEATURES.contains(&f).then(|| tables(&[f]))),
            groups: if groups {
                GROUPS.iter().map(|g| tables(g)).collect()
            } else {
                Vec::new()
            },
        }
    }
}

/// How far every output can move per unit change (+1) of some feature maps at one region.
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

/// The canvas planes of feature maps `features` (their crops and averages).
fn planes_of(features: &[usize]) -> Vec<usize> {
    (0..MAIN_PLANES.len())
        .filter(|p| features.contains(&(p % MAIN_FEATURES)))
        .collect()
}

/// How much a unit change of feature maps `features` at one region can raise the absolute
/// network's output, by the output's offset from the region (`RSIDE` × `RSIDE`): the
/// absolute network is linear in |x| through the composed absolute kernel `G`
/// (`kernel`, 15 × 9 × 9), so a change Δ raises it by at most `G ⊛ |Δ|`.
fn growth_response(kernel: &[f32], features: &[usize]) -> Vec<f64> {
    let planes = planes_of(features);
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

/// The [`Response`] to a unit change of feature maps `features` together, layer by layer
/// as intervals. The first layer is
/// linear, so its change is computed with its signs (a constant change over a 30 × 30 box
/// moves a first-layer unit by the constant times the signed sum of its kernel). ReLU
/// moves a unit in the direction of its input's change and by at most as much, so a unit
/// whose input moves within `[a, b]` moves within `[min(a, 0), max(b, 0)]`, whatever its
/// value; each layer above sums its inputs' intervals through its signed weights. The
/// interval's width is the composed absolute weights' bound on the change's size, but it
/// is not centred on zero: a value's range is half as wide as `±` that bound.
fn response(net: &WindowNet, features: &[usize]) -> Response {
    let layers: Vec<(&[f32], usize, usize, usize)> = net.hidden_layers().collect();
    let halves: Vec<i64> = layers.iter().map(|l| (l.3 / 2) as i64).collect();
    // How far from the changed region a layer's units can change: the output's reach,
    // less the kernels above it.
    let reach = |l: usize| REACH_OUT - halves[l + 1..].iter().sum::<i64>();
    let planes = planes_of(features);
    // In f64: summed in f32 the intervals' own rounding (hundreds of terms per element,
    // three layers) could exceed the slack below.
    let (w1, out1, in1, k1) = layers[0];
    let mut r = reach(0);
    let mut side = 2 * r as usize + 1;
    let (mut lo, mut hi) = (
        vec![0f64; out1 * side * side],
        vec![0f64; out1 * side * side],
    );
    // Each plane's unit change by offset, over the outputs' reach plus the kernel's: an
    // output row is then one run of multiply-adds per weight, each output summing plane,
    // kernel row, kernel column in turn, zero changes skipped (as `through_unit_change`).
    let h1 = k1 / 2;
    let us = side + 2 * h1;
    let unit: Vec<Vec<f64>> = planes
        .iter()
        .map(|&p| {
            let e = r + h1 as i64;
            (-e..=e)
                .flat_map(|ey| (-e..=e).map(move |ex| unit_change(p, ey, ex)))
                .collect()
        })
        .collect();
    let mut z = vec![0f64; side];
    for o in 0..out1 {
        for oy in 0..side {
            z.fill(0.0);
            for (&p, u) in planes.iter().zip(&unit) {
                for ky in 0..k1 {
                    let row = &u[(oy + ky) * us..][..us];
                    for kx in 0..k1 {
                        let wv = f64::from(w1[((o * in1 + p) * k1 + ky) * k1 + kx]);
                        for (z, u) in z.iter_mut().zip(&row[kx..][..side]) {
                            // Adding zero where the plane does not change there (not
                            // `wv · 0`: a non-finite weight multiplies nothing it misses).
                            *z += if *u != 0.0 { wv * u } else { 0.0 };
                        }
                    }
                }
            }
            let i0 = (o * side + oy) * side;
            for (i, z) in z.iter().enumerate() {
                (lo[i0 + i], hi[i0 + i]) = (z.min(0.0), z.max(0.0));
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
        let below_side = side;
        (r, side) = (reach(l), 2 * reach(l) as usize + 1);
        let h = halves[l] as usize;
        // The inputs' intervals padded with zeros beyond their reach (a kernel reads up to
        // `2h` past it), so that an output row is one run of multiply-adds per weight: each
        // output still sums its terms in the order input plane, kernel row, kernel column
        // (the padding adds zeros, which change no sum while the weights are finite).
        let (pad, ps) = (2 * h, below_side + 4 * h);
        let padded = |v: &[f64]| {
            let mut p = vec![0f64; inp * ps * ps];
            for c in 0..inp {
                for y in 0..below_side {
                    p[(c * ps + y + pad) * ps + pad..][..below_side]
                        .copy_from_slice(&v[(c * below_side + y) * below_side..][..below_side]);
                }
            }
            p
        };
        let (plo, phi) = (padded(&lo), padded(&hi));
        let (mut nlo, mut nhi) = (vec![0f64; out * side * side], vec![0f64; out * side * side]);
        let (mut a, mut b) = (vec![0f64; side], vec![0f64; side]);
        for o in 0..out {
            for oy in 0..side {
                a.fill(0.0);
                b.fill(0.0);
                for c in 0..inp {
                    for ky in 0..k {
                        let row = (c * ps + oy + ky) * ps;
                        let (rlo, rhi) = (&plo[row..][..ps], &phi[row..][..ps]);
                        for kx in 0..k {
                            let wv = f64::from(w[((o * inp + c) * k + ky) * k + kx]);
                            // A negative weight maps an interval's ends to the other ends.
                            let (x, y) = if wv >= 0.0 { (rlo, rhi) } else { (rhi, rlo) };
                            let (x, y) = (&x[kx..][..side], &y[kx..][..side]);
                            for ((a, b), (x, y)) in
                                a.iter_mut().zip(b.iter_mut()).zip(x.iter().zip(y))
                            {
                                *a += wv * x;
                                *b += wv * y;
                            }
                        }
                    }
                }
                let i0 = (o * side + oy) * side;
                for (i, (a, b)) in a.iter().zip(&b).enumerate() {
                    (nlo[i0 + i], nhi[i0 + i]) = (a.min(0.0), b.max(0.0));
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
