//! The Q-network's main branch over copied weights ([`WindowNet`]): the plain loops of the
//! reference and a blocked vector kernel (`kernel.rs`) that gives the same bits, and what
//! the DQN's exact sequential update needs from them.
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
use kernel::{CHANNELS, DirectConv, Planes, conv_layer, conv_plain, patch_view};

mod kernel;

/// Side of an output's receptive field on the main planes (9: kernels 3, 5, 3 and 1).
pub const RECEPTIVE: usize = MAIN_SIDE - crate::qnet::ACTION_SIDE + 1;

/// The main branch over copied weights, the plain loops and the blocked kernel (see the
/// module docs). Same function as [`QNetwork::main_map`] on a window, to float rounding.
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

/// Memory one pass reuses ([`WindowNet::patch_with`]): two layers' activations and the
/// output.
#[derive(Debug, Clone, Default)]
pub struct PassBuffers {
    a: Vec<f32>,
    b: Vec<f32>,
    q: Vec<f32>,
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
            conv_plain(&x, (side, side), l, &mut y, (so, so));
            x = y;
            side = so;
        }
        self.output(&x, side * side)
    }

    /// The 1 × 1 output layer over the last hidden maps (`plane` values each).
    fn output(&self, x: &[f32], plane: usize) -> Vec<f32> {
        let mut q = Vec::new();
        self.output_into(x, plane, &mut q);
        q
    }

    /// [`WindowNet::output`] into `q`.
    fn output_into(&self, x: &[f32], plane: usize, q: &mut Vec<f32>) {
        q.clear();
        q.resize(plane, self.out_b);
        for (c, w) in self.out_w.iter().enumerate() {
            for (qa, h) in q.iter_mut().zip(&x[c * plane..(c + 1) * plane]) {
                *qa += w * h;
            }
        }
    }

    /// The hidden layers and the output over `x` (`ih × iw` planes), in `buf`.
    fn forward_planes<'b>(
        &self,
        x: Planes<'_>,
        (ih, iw): (usize, usize),
        buf: &'b mut PassBuffers,
    ) -> &'b [f32] {
        let (first, rest) = self
            .layers
            .split_first()
            .expect("the main branch has hidden layers");
        let (mut input, mut output) = (std::mem::take(&mut buf.a), std::mem::take(&mut buf.b));
        let mut size = conv_layer(x, (ih, iw), first, &mut output);
        for l in rest {
            std::mem::swap(&mut input, &mut output);
            size = conv_layer(Planes::dense(&input, size), size, l, &mut output);
        }
        self.output_into(&output, size.0 * size.1, &mut buf.q);
        (buf.a, buf.b) = (input, output);
        &buf.q
    }

    /// The main-branch outputs of `ih × iw` input planes (plane-major): `(ih − 8) × (iw −
    /// 8)` values, row-major.
    pub fn forward_rect(&self, input: &[f32], ih: usize, iw: usize) -> Vec<f32> {
        assert_eq!(input.len(), MAIN_PLANES.len() * ih * iw, "input size");
        let mut buf = PassBuffers::default();
        self.forward_planes(Planes::dense(input, (ih, iw)), (ih, iw), &mut buf);
        buf.q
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
        assert_eq!(input.len(), MAIN_PLANES.len() * ih * iw, "input size");
        let mut x = input.to_vec();
        let mut e = vec![0f32; x.len()];
        let (mut sh, mut sw) = (ih, iw);
        for (l, a) in self.layers.iter().zip(&self.abs_layers) {
            let mut y = Vec::new();
            let (oh, ow) = conv_layer(Planes::dense(&x, (sh, sw)), (sh, sw), l, &mut y);
            let u: Vec<f32> = x
                .iter()
                .zip(&e)
                .map(|(v, e)| self.gamma * v.abs() + e)
                .collect();
            conv_layer(Planes::dense(&u, (sh, sw)), (sh, sw), a, &mut e);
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
        let mut buf = PassBuffers::default();
        self.patch_with(canvas, dims, ys, xs, &mut buf);
        buf.q
    }

    /// [`WindowNet::patch`] reading the canvas in place and reusing `buf`'s memory (the
    /// exact DQN's passes after a move take a few microseconds each: copying their input
    /// and allocating and zeroing every layer's output was a tenth of that).
    pub fn patch_with<'b>(
        &self,
        canvas: &[f32],
        dims: (usize, usize),
        ys: (usize, usize),
        xs: (usize, usize),
        buf: &'b mut PassBuffers,
    ) -> &'b [f32] {
        let (x, size) = patch_view(canvas, dims, ys, xs);
        self.forward_planes(x, size, buf)
    }

    /// [`WindowNet::patch`] with [`WindowNet::forward_rect_bounded`]'s error bounds.
    pub fn patch_bounded(
        &self,
        canvas: &[f32],
        dims: (usize, usize),
        ys: (usize, usize),
        xs: (usize, usize),
    ) -> (Vec<f32>, Vec<f32>) {
        let (x, (ih, iw)) = patch_view(canvas, dims, ys, xs);
        self.forward_rect_bounded(&x.to_dense(MAIN_PLANES.len(), (ih, iw)), ih, iw)
    }

    /// The composed absolute weights: `G[plane][ky][kx]` (15 × 9 × 9), how much an output
    /// can move per unit change of the input at that offset from its receptive field's
    /// corner.
    pub fn abs_kernel(&self) -> Vec<f32> {
        self.abs_kernel_f64()
            .into_iter()
            .map(|v| v as f32)
            .collect()
    }

    /// [`WindowNet::abs_kernel`] as summed, in f64 (its own rounding far below f32's).
    fn abs_kernel_f64(&self) -> Vec<f64> {
        // Backwards from the output layer: `g` holds, per input channel of the layer
        // below, the absolute weight paths to the output over an `s × s` footprint.
        let mut g: Vec<f64> = self.out_w.iter().map(|w| f64::from(w.abs())).collect();
        let mut s = 1usize;
        for l in self.layers.iter().rev() {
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

    /// The hidden layers' weights, first to last: `(weights (out, in, k, k), out, in, k)`.
    pub fn hidden_layers(&self) -> impl Iterator<Item = (&[f32], usize, usize, usize)> {
        self.layers.iter().map(|l| (&l.w[..], l.out, l.inp, l.k))
    }

    /// The 1 × 1 output layer's weights, one per channel of the last hidden layer.
    pub fn output_weights(&self) -> &[f32] {
        &self.out_w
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
        let main = random_planes(15 * 23 * 23, 8);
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
        let canvas = random_planes(15 * h * w, 3);
        // Widths whose layer rows (target width + 6, + 2, + 0) take every block width (1
        // to 8) and rows of several blocks (12 as 6 + 6, 25 as 7 + 6 + 6 + 6).
        let rects = [
            (5usize, 12usize, 7usize, 9usize),
            (2, 20, 5, 11),
            (0, 9, 4, 5),
            (1, 4, 3, 6),
            (3, 8, 2, 9),
            (0, 23, 1, 11),
            (4, 6, 0, 19),
        ];
        for (y0, y1, x0, x1) in rects {
            check_patch(&net, &canvas, (h, w), (y0, y1), (x0, x1));
        }
        // One set of buffers reused over patches of every size gives each patch's values.
        let mut buffers = PassBuffers::default();
        for (y0, y1, x0, x1) in rects.into_iter().chain(rects.into_iter().rev()) {
            let q = net.patch_with(&canvas, (h, w), (y0, y1), (x0, x1), &mut buffers);
            let fresh = net.patch(&canvas, (h, w), (y0, y1), (x0, x1));
            assert_eq!(q.len(), fresh.len());
            assert!(
                q.iter()
                    .zip(&fresh)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
            );
        }
    }

    /// Filters that are not whole blocks of eight (the plain loops, reading the canvas
    /// copied out) and kernel sizes other than the specialised 3 and 5.
    #[test]
    fn a_patch_equals_every_window_for_other_widths_and_kernels() {
        let config = Config {
            filters: [6, 16, 8],
            kernels: [1, 7, 3],
        };
        let model = QModel::new(&config, 11, "test").unwrap();
        let net = WindowNet::new(&model.net).unwrap();
        let (h, w) = (29usize, 26usize);
        let canvas = random_planes(15 * h * w, 8);
        for (y0, y1, x0, x1) in [
            (1usize, 20usize, 2usize, 13usize),
            (0, 6, 0, 9),
            (3, 4, 5, 6),
        ] {
            check_patch(&net, &canvas, (h, w), (y0, y1), (x0, x1));
        }
    }

    /// `n` inputs drawn uniformly from 0..2 with `seed`.
    fn random_planes(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(0.0..2.0)).collect()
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
        // The pass with error bounds gives the same values (the exact DQN takes a tick's
        // first one as the reference's).
        let (bounded, _) = net.patch_bounded(canvas, (h, w), (y0, y1), (x0, x1));
        assert!(
            patch
                .iter()
                .zip(&bounded)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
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
