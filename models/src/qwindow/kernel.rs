//! The direct convolution kernel of [`super::WindowNet`]: valid convolutions over a
//! rectangle, blocks of eight output channels by up to eight positions kept in vector
//! registers, each output summed in one fixed order (bias, input planes, kernel rows,
//! kernel columns) whatever block or rectangle it is computed in — which is what makes a
//! patch of the whole-map output equal a window pass bit for bit.

use super::RECEPTIVE;
use crate::qnet::MAIN_PLANES;

/// Output channels one accumulator block holds (kept in registers, with [`POSITIONS`]).
pub(super) const CHANNELS: usize = 8;
/// The most consecutive output columns of one block.
const POSITIONS: usize = 8;

/// Eight channels' accumulators and `acc + w·v` on them lane by lane, rounding the
/// product and then the sum: no fused multiply-add, as the reference loops, so every
/// implementation gives the same bits.
trait Lanes: Copy {
    type V: Copy;
    fn load(self, w: [f32; CHANNELS]) -> Self::V;
    fn mul_then_add(self, acc: Self::V, w: Self::V, v: &f32) -> Self::V;
    fn store(self, v: Self::V) -> [f32; CHANNELS];
}

/// Plain arrays, for any CPU (the compiler vectorises what it can).
#[derive(Clone, Copy)]
struct Portable;

impl Lanes for Portable {
    type V = [f32; CHANNELS];
    #[inline(always)]
    fn load(self, w: [f32; CHANNELS]) -> Self::V {
        w
    }
    #[inline(always)]
    fn mul_then_add(self, acc: Self::V, w: Self::V, v: &f32) -> Self::V {
        std::array::from_fn(|i| acc[i] + w[i] * v)
    }
    #[inline(always)]
    fn store(self, v: Self::V) -> [f32; CHANNELS] {
        v
    }
}

/// AVX2, one 256-bit register per accumulator and the input broadcast from memory: the
/// compiler's own vectorisation of the arrays loaded four inputs at once and spread them
/// with shuffles, which bound the narrow blocks on the shuffle unit.
#[cfg(target_arch = "x86_64")]
impl Lanes for pulp::x86::V3 {
    type V = pulp::f32x8;
    #[inline(always)]
    fn load(self, w: [f32; CHANNELS]) -> Self::V {
        pulp::cast(w)
    }
    #[inline(always)]
    fn mul_then_add(self, acc: Self::V, w: Self::V, v: &f32) -> Self::V {
        let v: pulp::f32x8 = pulp::cast(self.avx._mm256_broadcast_ss(v));
        self.add_f32x8(acc, self.mul_f32x8(w, v))
    }
    #[inline(always)]
    fn store(self, v: Self::V) -> [f32; CHANNELS] {
        pulp::cast(v)
    }
}

/// A layer's input planes inside a larger buffer: plane `c`'s row `y` starts at `start +
/// c·plane + y·row`. The first layer of a patch reads the canvas in place this way
/// instead of a copy of the patch's input.
#[derive(Clone, Copy)]
pub(super) struct Planes<'a> {
    data: &'a [f32],
    start: usize,
    plane: usize,
    row: usize,
}

impl<'a> Planes<'a> {
    /// `data` as contiguous planes of `sh × sw`.
    pub(super) fn dense(data: &'a [f32], (sh, sw): (usize, usize)) -> Self {
        Planes {
            data,
            start: 0,
            plane: sh * sw,
            row: sw,
        }
    }

    /// Whether `inp` planes of `sh × sw` lie inside the buffer.
    fn holds(&self, inp: usize, (sh, sw): (usize, usize)) -> bool {
        inp == 0
            || sh == 0
            || sw == 0
            || self.start + (inp - 1) * self.plane + (sh - 1) * self.row + sw <= self.data.len()
    }

    /// The planes copied out contiguously.
    pub(super) fn to_dense(self, inp: usize, (sh, sw): (usize, usize)) -> Vec<f32> {
        let mut out = Vec::with_capacity(inp * sh * sw);
        for c in 0..inp {
            for y in 0..sh {
                out.extend_from_slice(
                    &self.data[self.start + c * self.plane + y * self.row..][..sw],
                );
            }
        }
        out
    }
}

/// `P` consecutive outputs (one row, from column `x0`) of channels `o0..o0 + 8`: the
/// bias, then every input plane, kernel row and kernel column in turn, then ReLU — the
/// order every output element is summed in whatever the block, so that values do not
/// depend on the rectangle they are computed over. Returns `P`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn conv_block<const P: usize, F: Lanes>(
    f: F,
    k: usize,
    x: Planes<'_>,
    l: &DirectConv,
    o0: usize,
    (r, x0): (usize, usize),
    y: &mut [f32],
    (oh, ow): (usize, usize),
) -> usize {
    debug_assert_eq!(k, l.k, "the kernel size the caller specialised for");
    let bias: [f32; CHANNELS] = l.b[o0..o0 + CHANNELS].try_into().expect("a channel block");
    let mut acc = [f.load(bias); P];
    // The slices are cut to their lengths first, so that the kernel loops below need no
    // bounds checks (they were a third of the instructions of the innermost loop).
    let taps = CHANNELS * k * k;
    let block = &l.wt[o0 * l.inp * k * k..][..l.inp * taps];
    for (c, wc) in block.chunks_exact(taps).enumerate() {
        let xc = &x.data[x.start + c * x.plane..];
        for ky in 0..k {
            let row = &xc[(r + ky) * x.row + x0..][..k - 1 + P];
            let wk = &wc[ky * k * CHANNELS..][..k * CHANNELS];
            for kx in 0..k {
                let w: [f32; CHANNELS] = wk[kx * CHANNELS..][..CHANNELS]
                    .try_into()
                    .expect("a channel block");
                let w = f.load(w);
                let v: &[f32; P] = row[kx..kx + P].try_into().expect("a position block");
                for p in 0..P {
                    acc[p] = f.mul_then_add(acc[p], w, &v[p]);
                }
            }
        }
    }
    for (p, a) in acc.iter().enumerate() {
        for (i, v) in f.store(*a).iter().enumerate() {
            y[(o0 + i) * oh * ow + r * ow + x0 + p] = v.max(0.0);
        }
    }
    P
}

/// The input planes under outputs `[y0, y1) × [x0, x1)` of a canvas of the main planes,
/// `h × w` each, read in place, and their size.
pub(super) fn patch_view(
    canvas: &[f32],
    (h, w): (usize, usize),
    (y0, y1): (usize, usize),
    (x0, x1): (usize, usize),
) -> (Planes<'_>, (usize, usize)) {
    let m = RECEPTIVE - 1;
    assert!(
        y0 < y1 && x0 < x1 && y1 + m <= h && x1 + m <= w,
        "patch inside the canvas"
    );
    assert!(
        canvas.len() >= MAIN_PLANES.len() * h * w,
        "a canvas of the main planes"
    );
    let view = Planes {
        data: canvas,
        start: y0 * w + x0,
        plane: h * w,
        row: w,
    };
    (view, (y1 - y0 + m, x1 - x0 + m))
}

/// The block at `(r, x0)`: the rest of the row in nearly equal blocks of at most
/// [`POSITIONS`] columns, one of them now. Returns its width. Each output is its own chain
/// of additions, so a block of few columns waits on the adder's latency: a row of 9 as
/// blocks of 8 and 1 took about the time of 14 columns, as 5 and 4 of 12. Wider
/// blocks spill the accumulators (the compiler keeps the broadcast inputs of neighbouring
/// kernel columns in registers).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn row_block<F: Lanes>(
    f: F,
    k: usize,
    x: Planes<'_>,
    l: &DirectConv,
    o0: usize,
    at: (usize, usize),
    y: &mut [f32],
    out: (usize, usize),
) -> usize {
    let rest = out.1 - at.1;
    match rest.div_ceil(rest.div_ceil(POSITIONS)) {
        8.. => conv_block::<8, F>(f, k, x, l, o0, at, y, out),
        7 => conv_block::<7, F>(f, k, x, l, o0, at, y, out),
        6 => conv_block::<6, F>(f, k, x, l, o0, at, y, out),
        5 => conv_block::<5, F>(f, k, x, l, o0, at, y, out),
        4 => conv_block::<4, F>(f, k, x, l, o0, at, y, out),
        3 => conv_block::<3, F>(f, k, x, l, o0, at, y, out),
        2 => conv_block::<2, F>(f, k, x, l, o0, at, y, out),
        _ => conv_block::<1, F>(f, k, x, l, o0, at, y, out),
    }
}

/// A layer's blocks with the accumulators of `f`, compiled inside `pulp`'s dispatch for
/// the vector unit the CPU has (AVX2 where there is, [`conv_layer`]).
struct Blocks<'a, F> {
    f: F,
    x: Planes<'a>,
    l: &'a DirectConv,
    y: &'a mut [f32],
    out: (usize, usize),
}

impl<F: Lanes> pulp::WithSimd for Blocks<'_, F> {
    type Output = ();

    /// Each row in nearly equal blocks of at most eight columns ([`row_block`]), so that
    /// no output is computed twice (a value does not depend on its block). The exact DQN's
    /// passes are narrow (the synthetic city is 6 regions wide: rows of 7 to 12 outputs in
    /// the first layer, 1 to 6 in the last); blocks of one width for the whole row, the
    /// last overlapping the one before, computed 16 outputs for a row of 9, and the widest
    /// that fit (12, 8, 6, 4, 2, 1) left narrow blocks that waited on the adder.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Blocks { f, x, l, y, out } = self;
        let (oh, ow) = out;
        for o0 in (0..l.out).step_by(CHANNELS) {
            for r in 0..oh {
                let mut x0 = 0;
                while x0 < ow {
                    let at = (r, x0);
                    // Constant kernel sizes (the default's 3 and 5) let the compiler
                    // unroll the kernel loops; any other size runs the same code.
                    x0 += match l.k {
                        3 => row_block(f, 3, x, l, o0, at, y, out),
                        5 => row_block(f, 5, x, l, o0, at, y, out),
                        k => row_block(f, k, x, l, o0, at, y, out),
                    };
                }
            }
        }
    }
}

/// One hidden layer (valid convolution and ReLU) over `sh × sw` planes, into `y` (its
/// old contents are overwritten: every output is written once). Returns the output size.
pub(super) fn conv_layer(
    x: Planes<'_>,
    (sh, sw): (usize, usize),
    l: &DirectConv,
    y: &mut Vec<f32>,
) -> (usize, usize) {
    assert!(x.holds(l.inp, (sh, sw)), "layer input size");
    let (oh, ow) = (sh + 1 - l.k, sw + 1 - l.k);
    y.resize(l.out * oh * ow, 0.0);
    let out = (oh, ow);
    if !l.out.is_multiple_of(CHANNELS) {
        // Other widths than the default 8: the reference loops, same order.
        let dense;
        let x = if x.start == 0 && x.plane == sh * sw && x.row == sw {
            &x.data[..l.inp * sh * sw]
        } else {
            dense = x.to_dense(l.inp, (sh, sw));
            &dense
        };
        conv_plain(x, (sh, sw), l, y, out);
        return out;
    }
    #[cfg(target_arch = "x86_64")]
    if let Some(v3) = pulp::x86::V3::try_new() {
        pulp::Simd::vectorize(
            v3,
            Blocks {
                f: v3,
                x,
                l,
                y,
                out,
            },
        );
        return out;
    }
    pulp::Arch::new().dispatch(Blocks {
        f: Portable,
        x,
        l,
        y,
        out,
    });
    out
}

/// One layer over a rectangle in the reference's loop order (bias, then planes, kernel
/// rows and columns, then ReLU), for channel counts the blocks do not divide.
pub(super) fn conv_plain(
    x: &[f32],
    (sh, sw): (usize, usize),
    l: &DirectConv,
    y: &mut [f32],
    (oh, ow): (usize, usize),
) {
    for o in 0..l.out {
        let yo = &mut y[o * oh * ow..(o + 1) * oh * ow];
        yo.iter_mut().for_each(|v| *v = l.b[o]);
        for c in 0..l.inp {
            let xc = &x[c * sh * sw..(c + 1) * sh * sw];
            for ky in 0..l.k {
                for kx in 0..l.k {
                    let wv = l.w[((o * l.inp + c) * l.k + ky) * l.k + kx];
                    for r in 0..oh {
                        let src = &xc[(r + ky) * sw + kx..][..ow];
                        let dst = &mut yo[r * ow..][..ow];
                        for (d, s) in dst.iter_mut().zip(src) {
                            *d += wv * s;
                        }
                    }
                }
            }
        }
        yo.iter_mut().for_each(|v| *v = v.max(0.0));
    }
}

/// One hidden layer's weights, as the network holds them and rearranged for the blocks.
#[derive(Debug, Clone)]
pub(super) struct DirectConv {
    pub(super) w: Vec<f32>,
    /// The weights as `(out / 8, in, k, k, 8)`: a block of eight output channels' weights
    /// side by side, each block's taps contiguous.
    pub(super) wt: Vec<f32>,
    pub(super) b: Vec<f32>,
    pub(super) out: usize,
    pub(super) inp: usize,
    pub(super) k: usize,
}
