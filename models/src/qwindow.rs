//! The Q-network's main branch as plain loops over copied weights ([`WindowNet`]), and
//! what the DQN's exact sequential update needs from it.
//!
//! A single 23 × 23 window is too small for candle's batched kernels to pay off (their
//! per-call overhead is most of the cost), and after a move each decision needs the
//! main-branch values of the current maps. [`WindowNet::main_q`] is the per-window pass;
//! [`WindowNet::patch`] gives the same values, bit for bit, for any rectangle of the
//! whole-map output: every valid convolution here sums each output element in the same
//! order (bias, then input planes, kernel rows, kernel columns) whatever rectangle it is
//! computed over, and no padding is involved, so an element depends only on the inputs
//! under it, not on the window it was computed in.
//!
//! Bounds for skipping passes ([`WindowNet::abs_kernel`], [`WindowNet::abs_bias`],
//! [`WindowNet::rounding`]): ReLU is 1-Lipschitz element by element, so a change `Δx` of
//! the input moves an output by at most `G ⊛ |Δx|`, where `G` is the composition of the
//! absolute weights (a 9 × 9 kernel per input plane); and a float evaluation of the
//! network, in any summation order, is within `rounding · Â` of the exact value, where `Â`
//! is the output of the absolute network (absolute weights and biases, no ReLU) on `|x|`
//! (the standard `γ_n` bound of a dot product, carried through the layers).

use crate::qnet::{MAIN_PLANES, MAIN_SIDE, QNetwork};

/// Side of an output's receptive field on the main planes (9: kernels 3, 5, 3 and 1).
pub const RECEPTIVE: usize = MAIN_SIDE - crate::qnet::ACTION_SIDE + 1;

/// The main branch as plain loops (see the module docs). Same function as
/// [`QNetwork::main_map`] on a window, to float rounding.
#[derive(Debug, Clone)]
pub struct WindowNet {
    layers: Vec<DirectConv>,
    /// The same layers with absolute weights and `γ·|b|` as biases (the error pass).
    abs_layers: Vec<DirectConv>,
    out_w: Vec<f32>,
    out_b: f32,
    /// `γ_n` of the largest fan-in (plus the bias).
    gamma: f32,
}

/// Output channels one accumulator block holds (kept in registers, with [`POSITIONS`]).
const CHANNELS: usize = 8;
/// Consecutive output columns of one block.
const POSITIONS: usize = 8;

/// Eight channels' accumulators and `acc + w·v` on them lane by lane, rounding the
/// product and then the sum: no fused multiply-add, as the reference loops, so every
/// implementation gives the same bits.
trait Lanes: Copy {
    type V: Copy;
    fn load(self, w: [f32; CHANNELS]) -> Self::V;
    fn mul_add(self, acc: Self::V, w: Self::V, v: &f32) -> Self::V;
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
    fn mul_add(self, acc: Self::V, w: Self::V, v: &f32) -> Self::V {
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
    fn mul_add(self, acc: Self::V, w: Self::V, v: &f32) -> Self::V {
        let v: pulp::f32x8 = pulp::cast(self.avx._mm256_broadcast_ss(v));
        self.add_f32x8(acc, self.mul_f32x8(w, v))
    }
    #[inline(always)]
    fn store(self, v: Self::V) -> [f32; CHANNELS] {
        pulp::cast(v)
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
    x: &[f32],
    (sh, sw): (usize, usize),
    l: &DirectConv,
    o0: usize,
    (r, x0): (usize, usize),
    y: &mut [f32],
    (oh, ow): (usize, usize),
) -> usize {
    debug_assert_eq!(k, l.k, "the kernel size the caller specialised for");
    let bias: [f32; CHANNELS] = l.b[o0..o0 + CHANNELS].try_into().expect("a channel block");
    let mut acc = [f.load(bias); P];
    // The slices are cut to their lengths first, so that the loops below need no bounds
    // checks (they were a third of the instructions of the innermost loop).
    let taps = CHANNELS * k * k;
    let block = &l.wt[o0 * l.inp * k * k..][..l.inp * taps];
    for (xc, wc) in x
        .chunks_exact(sh * sw)
        .zip(block.chunks_exact(taps))
        .take(l.inp)
    {
        for ky in 0..k {
            let row = &xc[(r + ky) * sw + x0..][..k - 1 + P];
            let wk = &wc[ky * k * CHANNELS..][..k * CHANNELS];
            for kx in 0..k {
                let w: [f32; CHANNELS] = wk[kx * CHANNELS..][..CHANNELS]
                    .try_into()
                    .expect("a channel block");
                let w = f.load(w);
                let v: &[f32; P] = row[kx..kx + P].try_into().expect("a position block");
                for p in 0..P {
                    acc[p] = f.mul_add(acc[p], w, &v[p]);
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

/// The input planes under outputs `[y0, y1) × [x0, x1)` of a canvas `h × w`.
fn patch_input(
    canvas: &[f32],
    (h, w): (usize, usize),
    (y0, y1): (usize, usize),
    (x0, x1): (usize, usize),
) -> (Vec<f32>, usize, usize) {
    let m = RECEPTIVE - 1;
    assert!(
        y0 < y1 && x0 < x1 && y1 + m <= h && x1 + m <= w,
        "patch inside the canvas"
    );
    let (ih, iw) = (y1 - y0 + m, x1 - x0 + m);
    let mut input = Vec::with_capacity(MAIN_PLANES.len() * ih * iw);
    for p in 0..MAIN_PLANES.len() {
        for y in y0..y0 + ih {
            input.extend_from_slice(&canvas[p * h * w + y * w + x0..][..iw]);
        }
    }
    (input, ih, iw)
}

/// The block at `(r, x0)`: the widest of 12, 8, 6, 4, 2 and 1 columns that fits in the
/// rest of the row. Returns its width.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn row_block<F: Lanes>(
    f: F,
    k: usize,
    x: &[f32],
    dims: (usize, usize),
    l: &DirectConv,
    o0: usize,
    at: (usize, usize),
    y: &mut [f32],
    out: (usize, usize),
) -> usize {
    match out.1 - at.1 {
        12.. => conv_block::<12, F>(f, k, x, dims, l, o0, at, y, out),
        8.. => conv_block::<POSITIONS, F>(f, k, x, dims, l, o0, at, y, out),
        6.. => conv_block::<6, F>(f, k, x, dims, l, o0, at, y, out),
        4.. => conv_block::<4, F>(f, k, x, dims, l, o0, at, y, out),
        2.. => conv_block::<2, F>(f, k, x, dims, l, o0, at, y, out),
        _ => conv_block::<1, F>(f, k, x, dims, l, o0, at, y, out),
    }
}

/// A layer's blocks with the accumulators of `f`, compiled inside `pulp`'s dispatch for
/// the vector unit the CPU has (AVX2 where there is, [`conv_layer`]).
struct Blocks<'a, F> {
    f: F,
    x: &'a [f32],
    dims: (usize, usize),
    l: &'a DirectConv,
    y: &'a mut [f32],
    out: (usize, usize),
}

impl<F: Lanes> pulp::WithSimd for Blocks<'_, F> {
    type Output = ();

    /// Each row in blocks of the widest of 12, 8, 6, 4, 2 and 1 columns that still fits
    /// ([`row_block`]), so that no output is computed twice (a value does not depend on its block). The
    /// exact DQN's passes are narrow (the synthetic city is 6 regions wide: rows of 7 to
    /// 12 outputs in the first layer, 1 to 6 in the last); blocks of one width for the
    /// whole row, overlapping at its end, computed up to 16 outputs for a row of 9.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Blocks {
            f,
            x,
            dims,
            l,
            y,
            out,
        } = self;
        let (oh, ow) = out;
        for o0 in (0..l.out).step_by(CHANNELS) {
            for r in 0..oh {
                let mut x0 = 0;
                while x0 < ow {
                    let at = (r, x0);
                    // Constant kernel sizes (the default's 3 and 5) let the compiler
                    // unroll the kernel loops; any other size runs the same code.
                    x0 += match l.k {
                        3 => row_block(f, 3, x, dims, l, o0, at, y, out),
                        5 => row_block(f, 5, x, dims, l, o0, at, y, out),
                        k => row_block(f, k, x, dims, l, o0, at, y, out),
                    };
                }
            }
        }
    }
}

/// One hidden layer (valid convolution and ReLU) over `sh × sw` planes.
fn conv_layer(x: &[f32], (sh, sw): (usize, usize), l: &DirectConv) -> (Vec<f32>, usize, usize) {
    assert_eq!(x.len(), l.inp * sh * sw, "layer input size");
    let (oh, ow) = (sh + 1 - l.k, sw + 1 - l.k);
    let mut y = vec![0f32; l.out * oh * ow];
    if !l.out.is_multiple_of(CHANNELS) {
        // Other widths than the default 8: the reference loops, same order.
        conv_plain(x, (sh, sw), l, &mut y, (oh, ow));
        return (y, oh, ow);
    }
    let dims = (sh, sw);
    let out = (oh, ow);
    #[cfg(target_arch = "x86_64")]
    if let Some(v3) = pulp::x86::V3::try_new() {
        pulp::Simd::vectorize(
            v3,
            Blocks {
                f: v3,
                x,
                dims,
                l,
                y: &mut y,
                out,
            },
        );
        return (y, oh, ow);
    }
    pulp::Arch::new().dispatch(Blocks {
        f: Portable,
        x,
        dims,
        l,
        y: &mut y,
        out,
    });
    (y, oh, ow)
}

/// One layer over a rectangle in the reference's loop order (bias, then planes, kernel
/// rows and columns, then ReLU), for channel counts the blocks do not divide.
fn conv_plain(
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

#[derive(Debug, Clone)]
struct DirectConv {
    w: Vec<f32>,
    /// The weights as `(out / 8, in, k, k, 8)`: a block of eight output channels' weights
    /// side by side, each block's taps contiguous.
    wt: Vec<f32>,
    b: Vec<f32>,
    out: usize,
    inp: usize,
    k: usize,
}

impl WindowNet {
    /// Copies the weights of `net`.
    pub fn new(net: &QNetwork) -> candle_core::Result<Self> {
        let mut layers = Vec::new();
        for conv in &net.hidden {
            let (out, inp, k, _) = conv.weight().dims4()?;
            let w: Vec<f32> = conv.weight().flatten_all()?.to_vec1()?;
            // Only widths of whole blocks use `wt` (`conv_layer`); others the plain loops.
            let mut wt = vec![0f32; w.len()];
            if out.is_multiple_of(CHANNELS) {
                for o in 0..out {
                    let (blk, lane) = (o / CHANNELS, o % CHANNELS);
                    for i in 0..inp * k * k {
                        wt[(blk * inp * k * k + i) * CHANNELS + lane] = w[o * inp * k * k + i];
                    }
                }
            }
            layers.push(DirectConv {
                w,
                wt,
                b: conv
                    .bias()
                    .map(|b| b.to_vec1())
                    .transpose()?
                    .unwrap_or_else(|| vec![0.0; out]),
                out,
                inp,
                k,
            });
        }
        let out_b = match net.out_main.bias() {
            Some(b) => b.to_vec1::<f32>()?[0],
            None => 0.0,
        };
        let out_w: Vec<f32> = net.out_main.weight().flatten_all()?.to_vec1()?;
        let fan_in = layers
            .iter()
            .map(|l| l.inp * l.k * l.k)
            .chain([out_w.len()])
            .max()
            .unwrap_or(0)
            + 1;
        let u = f64::from(f32::EPSILON) / 2.0;
        let gamma = (fan_in as f64 * u / (1.0 - fan_in as f64 * u)) as f32;
        let abs_layers = layers
            .iter()
            .map(|l| DirectConv {
                w: l.w.iter().map(|v| v.abs()).collect(),
                wt: l.wt.iter().map(|v| v.abs()).collect(),
                b: l.b.iter().map(|v| gamma * v.abs()).collect(),
                out: l.out,
                inp: l.inp,
                k: l.k,
            })
            .collect();
        Ok(WindowNet {
            layers,
            abs_layers,
            out_w,
            out_b,
            gamma,
        })
    }

    /// The main-branch Q-map (225 values) of one 23 × 23 window of the 15 main planes.
    pub fn main_q(&self, window: &[f32]) -> Vec<f32> {
        assert_eq!(
            window.len(),
            MAIN_PLANES.len() * MAIN_SIDE * MAIN_SIDE,
            "window size"
        );
        self.reference_pass(window)
    }

    /// The per-window pass as it always ran (the loops in the order of the weights): the
    /// reference [`WindowNet::forward_rect`]'s blocked loops are tested against, bit for bit.
    fn reference_pass(&self, window: &[f32]) -> Vec<f32> {
        let mut x = window.to_vec();
        let mut side = MAIN_SIDE;
        for l in &self.layers {
            assert_eq!(x.len(), l.inp * side * side, "layer input size");
            let so = side + 1 - l.k;
            let mut y = vec![0f32; l.out * so * so];
            for o in 0..l.out {
                let yo = &mut y[o * so * so..(o + 1) * so * so];
                yo.iter_mut().for_each(|v| *v = l.b[o]);
                for c in 0..l.inp {
                    let xc = &x[c * side * side..(c + 1) * side * side];
                    for ky in 0..l.k {
                        for kx in 0..l.k {
                            let wv = l.w[((o * l.inp + c) * l.k + ky) * l.k + kx];
                            for r in 0..so {
                                let src = &xc[(r + ky) * side + kx..][..so];
                                let dst = &mut yo[r * so..][..so];
                                for (d, s) in dst.iter_mut().zip(src) {
                                    *d += wv * s;
                                }
                            }
                        }
                    }
                }
                yo.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            x = y;
            side = so;
        }
        self.output(&x, side * side)
    }

    /// The 1 × 1 output layer over the last hidden maps (`plane` values each).
    fn output(&self, x: &[f32], plane: usize) -> Vec<f32> {
        let mut q = vec![self.out_b; plane];
        for (c, w) in self.out_w.iter().enumerate() {
            for (qa, h) in q.iter_mut().zip(&x[c * plane..(c + 1) * plane]) {
                *qa += w * h;
            }
        }
        q
    }

    /// The main-branch outputs of `ih × iw` input planes (plane-major): `(ih − 8) × (iw −
    /// 8)` values, row-major.
    pub fn forward_rect(&self, input: &[f32], ih: usize, iw: usize) -> Vec<f32> {
        let mut x = input.to_vec();
        let (mut sh, mut sw) = (ih, iw);
        for l in &self.layers {
            let (y, oh, ow) = conv_layer(&x, (sh, sw), l);
            x = y;
            (sh, sw) = (oh, ow);
        }
        self.output(&x, sh * sw)
    }

    /// [`WindowNet::forward_rect`] with, per output, a bound on how far any float
    /// evaluation of the network on the same input (this one, or candle's in any summation
    /// order) can be from the exact value: per layer `e_l = γ·(|b| + |W|·|ĥ|) + |W|·e_{l−1}`
    /// (a dot product's `γ_n` bound on this evaluation's activations `ĥ`, plus the error
    /// carried in, which ReLU does not grow).
    pub fn forward_rect_bounded(
        &self,
        input: &[f32],
        ih: usize,
        iw: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        let mut x = input.to_vec();
        let mut e = vec![0f32; x.len()];
        let (mut sh, mut sw) = (ih, iw);
        for (l, a) in self.layers.iter().zip(&self.abs_layers) {
            let (y, oh, ow) = conv_layer(&x, (sh, sw), l);
            let u: Vec<f32> = x
                .iter()
                .zip(&e)
                .map(|(v, e)| self.gamma * v.abs() + e)
                .collect();
            e = conv_layer(&u, (sh, sw), a).0;
            x = y;
            (sh, sw) = (oh, ow);
        }
        let plane = sh * sw;
        let q = self.output(&x, plane);
        let mut err = vec![self.gamma * self.out_b.abs(); plane];
        for (c, w) in self.out_w.iter().enumerate() {
            let (xc, ec) = (
                &x[c * plane..(c + 1) * plane],
                &e[c * plane..(c + 1) * plane],
            );
            for ((r, v), e) in err.iter_mut().zip(xc).zip(ec) {
                *r += w.abs() * (self.gamma * v.abs() + e);
            }
        }
        // The bound's own float sums round too.
        err.iter_mut().for_each(|v| *v *= 1.001);
        (q, err)
    }

    /// Outputs `[y0, y1) × [x0, x1)` of the whole-map pass over a canvas of the 15 main
    /// planes, `h × w` each (row-major, `(y1 − y0) × (x1 − x0)` values): bit for bit
    /// what [`WindowNet::main_q`] gives at those positions for any window holding them.
    pub fn patch(
        &self,
        canvas: &[f32],
        dims: (usize, usize),
        ys: (usize, usize),
        xs: (usize, usize),
    ) -> Vec<f32> {
        let (input, ih, iw) = patch_input(canvas, dims, ys, xs);
        self.forward_rect(&input, ih, iw)
    }

    /// [`WindowNet::patch`] with [`WindowNet::forward_rect_bounded`]'s error bounds.
    pub fn patch_bounded(
        &self,
        canvas: &[f32],
        dims: (usize, usize),
        ys: (usize, usize),
        xs: (usize, usize),
    ) -> (Vec<f32>, Vec<f32>) {
        let (input, ih, iw) = patch_input(canvas, dims, ys, xs);
        self.forward_rect_bounded(&input, ih, iw)
    }

    /// The composed absolute weights: `G[plane][ky][kx]` (15 × 9 × 9), how much an output
    /// can move per unit change of the input at that offset from its receptive field's
    /// corner.
    pub fn abs_kernel(&self) -> Vec<f32> {
        self.abs_kernel_from(0)
    }

    /// [`WindowNet::abs_kernel`] from hidden layer `from`'s input on: per input channel
    /// of that layer, a square kernel of side `1 + Σ (k − 1)` over the layers from it.
    pub fn abs_kernel_from(&self, from: usize) -> Vec<f32> {
        self.abs_kernel_from_f64(from)
            .into_iter()
            .map(|v| v as f32)
            .collect()
    }

    /// [`WindowNet::abs_kernel_from`] as summed, in f64 (its own rounding far below f32's).
    pub fn abs_kernel_from_f64(&self, from: usize) -> Vec<f64> {
        // Backwards from the output layer: `g` holds, per input channel of the layer
        // below, the absolute weight paths to the output over an `s × s` footprint.
        let mut g: Vec<f64> = self.out_w.iter().map(|w| f64::from(w.abs())).collect();
        let mut s = 1usize;
        for l in self.layers[from..].iter().rev() {
            let t = s + l.k - 1;
            let mut next = vec![0f64; l.inp * t * t];
            for o in 0..l.out {
                for i in 0..l.inp {
                    for ky in 0..l.k {
                        for kx in 0..l.k {
                            let wv = f64::from(l.w[((o * l.inp + i) * l.k + ky) * l.k + kx].abs());
                            for y in 0..s {
                                for x in 0..s {
                                    next[(i * t + y + ky) * t + x + kx] +=
                                        wv * g[(o * s + y) * s + x];
                                }
                            }
                        }
                    }
                }
            }
            g = next;
            s = t;
        }
        g
    }

    /// The first hidden layer: weights `(out, in, k, k)`, out, in, k.
    pub fn first_layer(&self) -> (&[f32], usize, usize, usize) {
        let l = &self.layers[0];
        (&l.w, l.out, l.inp, l.k)
    }

    /// The absolute network's output on zero inputs (its biases carried through).
    pub fn abs_bias(&self) -> f32 {
        let mut a: Vec<f32> = Vec::new();
        for l in &self.layers {
            a = (0..l.out)
                .map(|o| {
                    let into: f32 = (0..l.inp)
                        .map(|i| {
                            let w = &l.w[(o * l.inp + i) * l.k * l.k..][..l.k * l.k];
                            a.get(i).copied().unwrap_or(0.0)
                                * w.iter().map(|v| v.abs()).sum::<f32>()
                        })
                        .sum();
                    l.b[o].abs() + into
                })
                .collect();
        }
        self.out_b.abs()
            + self
                .out_w
                .iter()
                .zip(&a)
                .map(|(w, v)| w.abs() * v)
                .sum::<f32>()
    }

    /// The relative rounding bound of one float evaluation: its output is within
    /// `rounding() · Â` of the exact network's on the same input, `Â` the absolute
    /// network's output. Per layer `γ_n = n·u / (1 − n·u)` (u = 2⁻²⁴, n the largest
    /// fan-in plus the bias); errors of the layers below pass through the absolute
    /// weights, which `Â` already dominates, so four layers give `γ·Σ (1 + γ)^i`.
    pub fn rounding(&self) -> f32 {
        let fan_in = self
            .layers
            .iter()
            .map(|l| l.inp * l.k * l.k)
            .chain([self.out_w.len()])
            .max()
            .unwrap_or(0)
            + 1;
        let u = f64::from(f32::EPSILON) / 2.0;
        let gamma = fan_in as f64 * u / (1.0 - fan_in as f64 * u);
        let layers = self.layers.len() as i32 + 1;
        let total: f64 = (0..layers).map(|i| gamma * (1.0 + gamma).powi(i)).sum();
        total as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qnet::{ACTIONS, Config, QModel};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_window_net_equals_candle() {
        let model = QModel::new(&Config::default(), 4, "test").unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let main: Vec<f32> = (0..15 * 23 * 23)
            .map(|_| rng.random_range(0.0..2.0))
            .collect();
        let zeros = vec![0f32; 11 * ACTIONS];
        let a = model.q_values(&main, &zeros).unwrap();
        let net = WindowNet::new(&model.net).unwrap();
        let b = net.main_q(&main);
        let (c, err) = net.forward_rect_bounded(&main, 23, 23);
        for (((x, y), z), e) in a.iter().zip(&b).zip(&c).zip(&err) {
            assert!((x - y).abs() < 1e-4, "{x} vs {y}");
            assert_eq!(y.to_bits(), z.to_bits());
            // Candle's and the loops' results are within both evaluations' bounds.
            assert!((x - y).abs() <= 2.0 * e, "{x} vs {y}: bound {e}");
        }
    }

    #[test]
    fn a_patch_equals_every_window_bit_for_bit() {
        let model = QModel::new(&Config::default(), 9, "test").unwrap();
        let net = WindowNet::new(&model.net).unwrap();
        let (h, w) = (31usize, 27usize);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let canvas: Vec<f32> = (0..15 * h * w)
            .map(|_| rng.random_range(0.0..2.0))
            .collect();
        // Widths whose layer rows (target width + 6, + 2, + 0) take every block width,
        // with and without an overlapping last block.
        for (y0, y1, x0, x1) in [
            (2usize, 20usize, 5usize, 11usize),
            (0, 9, 4, 5),
            (1, 4, 3, 6),
            (3, 8, 2, 9),
            (0, 23, 1, 11),
            (4, 6, 0, 19),
        ] {
            check_patch(&net, &canvas, (h, w), (y0, y1), (x0, x1));
        }
    }

    fn check_patch(
        net: &WindowNet,
        canvas: &[f32],
        (h, w): (usize, usize),
        (y0, y1): (usize, usize),
        (x0, x1): (usize, usize),
    ) {
        let patch = net.patch(canvas, (h, w), (y0, y1), (x0, x1));
        assert_eq!(patch.len(), (y1 - y0) * (x1 - x0));
        let mut checked = 0;
        for (wy, wx) in [(0usize, 0usize), (5, 3), (h - 23, w - 23)] {
            let mut crop = Vec::new();
            for p in 0..15 {
                for y in wy..wy + 23 {
                    crop.extend_from_slice(&canvas[p * h * w + y * w + wx..][..23]);
                }
            }
            let q = net.main_q(&crop);
            assert_eq!(q.len(), ACTIONS);
            for (a, qa) in q.iter().enumerate() {
                let (y, x) = (wy + a / 15, wx + a % 15);
                if (y0..y1).contains(&y) && (x0..x1).contains(&x) {
                    let p = patch[(y - y0) * (x1 - x0) + x - x0];
                    assert_eq!(p.to_bits(), qa.to_bits(), "({y},{x}) of {x0}..{x1}");
                    checked += 1;
                }
            }
        }
        assert!(
            checked > 0,
            "no window covers the patch {y0}..{y1} × {x0}..{x1}"
        );
    }

    #[test]
    fn the_bounds_hold_for_a_change_of_the_input() {
        let model = QModel::new(&Config::default(), 5, "test").unwrap();
        let net = WindowNet::new(&model.net).unwrap();
        let g = net.abs_kernel();
        assert_eq!(g.len(), 15 * RECEPTIVE * RECEPTIVE);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let x: Vec<f32> = (0..15 * 81).map(|_| rng.random_range(0.0..2.0)).collect();
        let dx: Vec<f32> = (0..15 * 81).map(|_| rng.random_range(-0.1..0.1)).collect();
        let y: Vec<f32> = x.iter().zip(&dx).map(|(a, b)| a + b).collect();
        let (qx, qy) = (net.forward_rect(&x, 9, 9)[0], net.forward_rect(&y, 9, 9)[0]);
        let bound: f32 = g.iter().zip(&dx).map(|(g, d)| g * d.abs()).sum();
        assert!((qx - qy).abs() <= bound, "{qx} {qy} {bound}");
        // The absolute network dominates the output; the rounding bound is small.
        let abs: f32 = net.abs_bias() + g.iter().zip(&x).map(|(g, v)| g * v).sum::<f32>();
        assert!(qx.abs() <= abs && net.rounding() < 1e-4 && net.rounding() > 1e-6);
    }
}
