//! The demand CNN's convolutions for a prediction, the same bits as candle's.
//!
//! candle 0.11 convolves (`cpu_backend::conv2d::conv2d_tiled`) by tiles of 512 output
//! pixels: for each it gathers the inputs under every pixel into a matrix (im2col) and
//! multiplies the kernel by it with its matmul. Its gathering goes element by element,
//! bounds-checking each against the padding, after a copy of the whole input into another
//! layout: on the DQN's day that was most of the forecast's 5–9 ms (perf: of the
//! convolution's 85 samples, its products 16 and page clearing 8). Here each row of a
//! tile's matrix is built by copying runs of input rows, and the product is candle's own
//! matmul on the same two matrices (the same shapes and layouts, so the same kernel call
//! and the same bits: tested against `Tensor::conv2d`).

use candle_core::{DType, Device, Tensor};
use candle_nn::Conv2dConfig;
use rayon::prelude::*;

/// Output pixels per tile: candle's `TILE_SIZE`. A product's bits could depend on its
/// shape (gemm picks kernels by size; with 256 they happened to be the same), so this stays
/// candle's.
const TILE: usize = 512;

/// A convolution's output maps, `(batch, channels, rows, columns)`, as values.
pub(super) type Maps = (Vec<f32>, (usize, usize, usize, usize));

/// `x.conv2d(weight, …)` with `config`'s padding, stride, dilation and groups, bit for bit,
/// as values (the caller adds the biases to them in place): the tiles below for a kernel
/// wider than one cell at stride 1 on the CPU in f32, candle's own convolution otherwise.
pub(super) fn conv2d(
    x: &Tensor,
    weight: &Tensor,
    config: &Conv2dConfig,
) -> candle_core::Result<Maps> {
    let (b, c_in, ih, iw) = x.dims4()?;
    let (c_out, c_in_k, kh, kw) = weight.dims4()?;
    let padding = config.padding;
    let fits = (config.stride, config.dilation, config.groups) == (1, 1, 1)
        && matches!(x.device(), Device::Cpu)
        && x.dtype() == DType::F32
        && weight.dtype() == DType::F32
        && c_in == c_in_k
        && kh * kw > 1
        && ih + 2 * padding >= kh
        && iw + 2 * padding >= kw;
    if !fits {
        let c = config;
        let y = x.conv2d(weight, c.padding, c.stride, c.dilation, c.groups)?;
        return Ok((y.flatten_all()?.to_vec1()?, y.dims4()?));
    }
    let (oh, ow) = (ih + 2 * padding + 1 - kh, iw + 2 * padding + 1 - kw);
    let xs: Vec<f32> = x.flatten_all()?.to_vec1()?;
    let ws: Vec<f32> = weight.flatten_all()?.to_vec1()?;
    // The kernel as candle lays it out for the product: per output channel, kernel row,
    // kernel column, then input channel.
    let k_size = c_in * kh * kw;
    let mut k_flat = Vec::with_capacity(c_out * k_size);
    for o in 0..c_out {
        for ky in 0..kh {
            for kx in 0..kw {
                for c in 0..c_in {
                    k_flat.push(ws[((o * c_in + c) * kh + ky) * kw + kx]);
                }
            }
        }
    }
    let kernel = Tensor::from_vec(k_flat, (c_out, k_size), &Device::Cpu)?;
    let pixels = oh * ow;
    let tiles = pixels.div_ceil(TILE);
    let geometry = Geometry {
        c_in,
        input: (ih, iw),
        kernel: (kh, kw),
        padding,
        ow,
    };
    // Tiles in parallel, as candle runs them (each product is the same whichever thread).
    let products = (0..b * tiles)
        .into_par_iter()
        .map(|bt| {
            let (sample, tile) = (bt / tiles, bt % tiles);
            let start = tile * TILE;
            let size = TILE.min(pixels - start);
            let plane = &xs[sample * c_in * ih * iw..][..c_in * ih * iw];
            let cols = geometry.im2col(plane, start, size);
            let cols = Tensor::from_vec(cols, (k_size, size), &Device::Cpu)?;
            kernel.matmul(&cols)?.flatten_all()?.to_vec1::<f32>()
        })
        .collect::<candle_core::Result<Vec<_>>>()?;
    let mut out = vec![0f32; b * c_out * pixels];
    for (bt, product) in products.iter().enumerate() {
        let (sample, tile) = (bt / tiles, bt % tiles);
        let start = tile * TILE;
        let size = TILE.min(pixels - start);
        for o in 0..c_out {
            out[(sample * c_out + o) * pixels + start..][..size]
                .copy_from_slice(&product[o * size..][..size]);
        }
    }
    Ok((out, (b, c_out, oh, ow)))
}

/// The shape of one convolution.
struct Geometry {
    c_in: usize,
    input: (usize, usize),
    kernel: (usize, usize),
    padding: usize,
    /// Output columns.
    ow: usize,
}

impl Geometry {
    /// The tile of output pixels `start..start + size` (row-major) as candle's matrix:
    /// row `(ky · kw + kx) · c_in + c`, column `t`, the input of channel `c` under pixel
    /// `start + t` at kernel offset `(ky, kx)` (zero in the padding).
    fn im2col(&self, plane: &[f32], start: usize, size: usize) -> Vec<f32> {
        let (ih, iw) = self.input;
        let (kh, kw) = self.kernel;
        let pad = self.padding;
        let mut cols = vec![0f32; self.c_in * kh * kw * size];
        for ky in 0..kh {
            for kx in 0..kw {
                for c in 0..self.c_in {
                    let row = &mut cols[((ky * kw + kx) * self.c_in + c) * size..][..size];
                    let channel = &plane[c * ih * iw..][..ih * iw];
                    // The tile's pixels one output row at a time.
                    let mut t = 0;
                    while t < size {
                        let (oy, ox0) = ((start + t) / self.ow, (start + t) % self.ow);
                        let run = (self.ow - ox0).min(size - t);
                        let iy = (oy + ky).checked_sub(pad).filter(|&iy| iy < ih);
                        if let Some(iy) = iy {
                            // Output columns `ox` whose input `ox + kx − pad` is inside.
                            let lo = pad.saturating_sub(kx).max(ox0);
                            let hi = (iw + pad).saturating_sub(kx).min(ox0 + run);
                            if lo < hi {
                                let src = &channel[iy * iw + lo + kx - pad..][..hi - lo];
                                row[t + lo - ox0..][..hi - lo].copy_from_slice(src);
                            }
                        }
                        t += run;
                    }
                }
            }
        }
        cols
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(shape: (usize, usize, usize, usize), seed: u64) -> Tensor {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n = shape.0 * shape.1 * shape.2 * shape.3;
        let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn bits(t: &Tensor) -> Vec<u32> {
        let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
        v.iter().map(|x| x.to_bits()).collect()
    }

    fn padded(padding: usize) -> Conv2dConfig {
        Conv2dConfig {
            padding,
            ..Default::default()
        }
    }

    #[test]
    fn the_convolution_is_candles_bit_for_bit() {
        // The demand CNN's layers on the synthetic city's grid (3 770 pixels: seven whole
        // tiles and a part), a map smaller than a tile, one narrower than the kernel with
        // its padding, two samples, and an unpadded kernel.
        let cases = [
            ((1, 6, 145, 26), (16, 6, 5, 5), 2),
            ((1, 16, 145, 26), (32, 16, 3, 3), 1),
            ((2, 6, 7, 5), (16, 6, 5, 5), 2),
            ((1, 3, 2, 9), (4, 3, 5, 3), 2),
            ((2, 4, 31, 23), (5, 4, 3, 3), 0),
        ];
        for (i, (xs, ws, pad)) in cases.into_iter().enumerate() {
            let x = random(xs, 2 * i as u64);
            let w = random(ws, 2 * i as u64 + 1);
            let (ours, dims) = conv2d(&x, &w, &padded(pad)).unwrap();
            let candle = x.conv2d(&w, pad, 1, 1, 1).unwrap();
            assert_eq!(dims, candle.dims4().unwrap(), "case {i}");
            let ours: Vec<u32> = ours.iter().map(|v| v.to_bits()).collect();
            assert_eq!(ours, bits(&candle), "case {i}");
        }
    }

    #[test]
    fn other_convolutions_are_candles() {
        let x = random((1, 3, 9, 8), 5);
        let w = random((2, 3, 1, 1), 6);
        let (ours, dims) = conv2d(&x, &w, &padded(0)).unwrap();
        let candle = x.conv2d(&w, 0, 1, 1, 1).unwrap();
        assert_eq!(dims, candle.dims4().unwrap());
        let ours: Vec<u32> = ours.iter().map(|v| v.to_bits()).collect();
        assert_eq!(ours, bits(&candle));
        // A stride is candle's too.
        let w = random((2, 3, 3, 3), 7);
        let strided = Conv2dConfig {
            stride: 2,
            ..Default::default()
        };
        let (ours, dims) = conv2d(&x, &w, &strided).unwrap();
        let candle = x.conv2d(&w, 0, 2, 1, 1).unwrap();
        assert_eq!(dims, candle.dims4().unwrap());
        let ours: Vec<u32> = ours.iter().map(|v| v.to_bits()).collect();
        assert_eq!(ours, bits(&candle));
    }
}
