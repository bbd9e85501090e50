//! The DQN's Q-network: a convolutional network with a 15 × 15 map of action values.
//!
//! Oda & Joe-Wong, Section V ("Streamlined DQN Training") and the feature table: the main
//! input is 15 planes of 23 × 23 regions around the vehicle — five features (forecast
//! demand over the next 30 minutes; expected available vehicles now, in 15 and in 30
//! minutes; idle vehicles) each cropped, averaged over 15 × 15 and over 30 × 30 — and the
//! auxiliary input 11 planes of 15 × 15 (calendar, position, coordinates, move
//! coordinates, distance, sensibleness). Three hidden layers and one output layer: three
//! valid convolutions shrink 23 × 23 to 15 × 15 (kernel sizes summing to 11), then a
//! 1 × 1 convolution over the hidden maps and the auxiliary planes gives one Q-value per
//! move (up to 7 regions each way).
//!
//! The 1 × 1 output layer is kept as two parts — `out_main` over the hidden maps (with the
//! bias) and `out_aux` over the auxiliary planes — which is the same function as one 1 × 1
//! convolution over their concatenation. The split is what makes inference cheap: the
//! hidden layers are translation-equivariant, so [`QNetwork::main_map`] convolves the
//! whole (padded) region map once and every vehicle's 15 × 15 window of it equals the
//! per-vehicle forward pass; only the auxiliary term is per vehicle.

use crate::checkpoint::{self, Loaded, Normalisation, Sidecar};
use crate::{ModelError, Result, device};
use candle_core::{DType, Module, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, VarBuilder, VarMap, conv2d, conv2d_no_bias};
use serde::{Deserialize, Serialize};
use std::path::Path;

pub use crate::qwindow::WindowNet;

/// The checkpoint kind.
pub const KIND: &str = "q_network";
/// Side of the main planes, regions.
pub const MAIN_SIDE: usize = 23;
/// Side of the action map and auxiliary planes (moves of up to 7 regions each way).
pub const ACTION_SIDE: usize = 15;
/// Actions.
pub const ACTIONS: usize = ACTION_SIDE * ACTION_SIDE;
/// The action "stay" (the centre of the map).
pub const STAY: usize = ACTIONS / 2;

/// Main input planes, in order.
pub const MAIN_PLANES: [&str; 15] = [
    "demand_crop",
    "supply_0_crop",
    "supply_15_crop",
    "supply_30_crop",
    "idle_crop",
    "demand_avg15",
    "supply_0_avg15",
    "supply_15_avg15",
    "supply_30_avg15",
    "idle_avg15",
    "demand_avg30",
    "supply_0_avg30",
    "supply_15_avg30",
    "supply_30_avg30",
    "idle_avg30",
];

/// Auxiliary input planes, in order.
pub const AUX_PLANES: [&str; 11] = [
    "dow_sin",
    "dow_cos",
    "hour_sin",
    "hour_cos",
    "position",
    "vehicle_row",
    "vehicle_col",
    "move_row",
    "move_col",
    "move_distance",
    "sensible",
];

/// Every input plane, main then auxiliary (the checkpoint's feature list).
pub fn feature_names() -> Vec<&'static str> {
    MAIN_PLANES
        .iter()
        .chain(AUX_PLANES.iter())
        .copied()
        .collect()
}

/// Architecture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Filters of the three hidden layers (default 8, 8, 8: the paper gives no widths, and
    /// on a CPU every filter costs decisions per second).
    pub filters: [usize; 3],
    /// Their kernel sizes, odd, shrinking 23 to 15 (default 3, 5, 3).
    pub kernels: [usize; 3],
}

impl Default for Config {
    fn default() -> Self {
        Config {
            filters: [8, 8, 8],
            kernels: [3, 5, 3],
        }
    }
}

impl Config {
    /// Checks that the valid convolutions take 23 × 23 to 15 × 15.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let shrink: usize = self.kernels.iter().map(|k| k.saturating_sub(1)).sum();
        if shrink != MAIN_SIDE - ACTION_SIDE || self.kernels.iter().any(|k| k % 2 == 0) {
            return Err(format!(
                "kernel sizes {:?} must be odd and shrink {MAIN_SIDE} to {ACTION_SIDE} (sum 11)",
                self.kernels
            ));
        }
        if self.filters.contains(&0) {
            return Err("every hidden layer needs at least one filter".into());
        }
        Ok(())
    }
}

/// The network.
#[derive(Debug, Clone)]
pub struct QNetwork {
    pub(crate) hidden: [Conv2d; 3],
    pub(crate) out_main: Conv2d,
    out_aux: Conv2d,
}

impl QNetwork {
    /// Builds the layers under `vb` (`conv1..3`, `out_main`, `out_aux`).
    pub fn new(config: &Config, vb: VarBuilder) -> Result<Self> {
        config.validate().map_err(ModelError::Data)?;
        let valid = Conv2dConfig::default();
        let f = config.filters;
        let k = config.kernels;
        Ok(QNetwork {
            hidden: [
                conv2d(MAIN_PLANES.len(), f[0], k[0], valid, vb.pp("conv1"))?,
                conv2d(f[0], f[1], k[1], valid, vb.pp("conv2"))?,
                conv2d(f[1], f[2], k[2], valid, vb.pp("conv3"))?,
            ],
            out_main: conv2d(f[2], 1, 1, valid, vb.pp("out_main"))?,
            out_aux: conv2d_no_bias(AUX_PLANES.len(), 1, 1, valid, vb.pp("out_aux"))?,
        })
    }

    /// The main branch through the output layer's main part: `(b, 15, h, w)` →
    /// `(b, 1, h − 8, w − 8)`. On a 23 × 23 crop that is the vehicle's 15 × 15 map; on a
    /// whole padded region map, every vehicle's window at once.
    pub fn main_map(&self, main: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = main.clone();
        for conv in &self.hidden {
            h = conv.forward(&h)?.relu()?;
        }
        self.out_main.forward(&h)
    }

    /// Q-values: main `(b, 15, 23, 23)`, auxiliary `(b, 11, 15, 15)` → `(b, 225)`.
    pub fn forward(&self, main: &Tensor, aux: &Tensor) -> candle_core::Result<Tensor> {
        let q = (self.main_map(main)? + self.out_aux.forward(aux)?)?;
        q.flatten_from(1)
    }

    /// The same Q-values as [`QNetwork::forward`], with every convolution written as
    /// shifted windows and a matrix product. Used for training: candle differentiates a
    /// convolution through a transposed convolution whose CPU kernel is slow, while the
    /// gradient of a matrix product is two more matrix products.
    pub fn forward_train(&self, main: &Tensor, aux: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = main.clone();
        for conv in &self.hidden {
            h = conv_as_matmul(&h, conv)?.relu()?;
        }
        let q = (conv_as_matmul(&h, &self.out_main)? + conv_as_matmul(aux, &self.out_aux)?)?;
        q.flatten_from(1)
    }

    /// The output layer's weights on the auxiliary planes (for the per-vehicle term of a
    /// whole-map evaluation).
    pub fn aux_weights(&self) -> candle_core::Result<Vec<f32>> {
        self.out_aux.weight().flatten_all()?.to_vec1::<f32>()
    }
}

/// A valid, stride-1 convolution as im2col (shifted narrows, stacked) and one batched
/// matrix product.
fn conv_as_matmul(x: &Tensor, conv: &Conv2d) -> candle_core::Result<Tensor> {
    let w = conv.weight();
    let (b, c, h, wd) = x.dims4()?;
    let (o, _, k, _) = w.dims4()?;
    let (ho, wo) = (h + 1 - k, wd + 1 - k);
    // Channels first, batch folded into the columns: one (o × c·k·k) · (c·k·k × b·ho·wo)
    // product instead of b small ones.
    let xc = x.transpose(0, 1)?; // (c, b, h, w)
    let cols = if k == 1 {
        xc.contiguous()?.reshape((c, b * h * wd))?
    } else {
        let mut patches = Vec::with_capacity(k * k);
        for dy in 0..k {
            for dx in 0..k {
                patches.push(xc.narrow(2, dy, ho)?.narrow(3, dx, wo)?);
            }
        }
        // (c, k·k, b, ho, wo): the (c, dy, dx) order of the weight's (o, c, ky, kx) layout.
        Tensor::stack(&patches, 1)?.reshape((c * k * k, b * ho * wo))?
    };
    let y = w.reshape((o, c * k * k))?.matmul(&cols)?; // (o, b·ho·wo)
    let y = y.reshape((o, b, ho, wo))?.transpose(0, 1)?;
    match conv.bias() {
        Some(bias) => y.broadcast_add(&bias.reshape((1, o, 1, 1))?),
        None => Ok(y),
    }
}

/// One weight by name: (name, shape, values).
pub type NamedWeight = (String, Vec<usize>, Vec<f32>);

/// A Q-network with its variables and sidecar.
pub struct QModel {
    varmap: VarMap,
    /// The network.
    pub net: QNetwork,
    /// Its sidecar.
    pub sidecar: Sidecar,
}

impl std::fmt::Debug for QModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QModel")
            .field("kind", &self.sidecar.kind)
            .field("grid", &self.sidecar.grid)
            .field("config", &self.sidecar.config)
            .finish_non_exhaustive()
    }
}

impl QModel {
    /// A fresh network initialised from `seed`.
    pub fn new(config: &Config, seed: u64, movi_version: &str) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device());
        let net = QNetwork::new(config, vb)?;
        crate::init::seeded(&varmap, seed)?;
        Ok(QModel {
            varmap,
            net,
            sidecar: Sidecar {
                format: checkpoint::FORMAT.into(),
                kind: KIND.into(),
                features: feature_names().iter().map(|s| s.to_string()).collect(),
                grid: None,
                config: serde_json::to_value(config).expect("config serialises"),
                normalisation: Normalisation::identity(MAIN_PLANES.len() + AUX_PLANES.len()),
                training: serde_json::Value::Null,
                movi_version: movi_version.into(),
            },
        })
    }

    /// Loads a checkpoint file.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_loaded(checkpoint::load_file(path)?)
    }

    /// Builds from checkpoint contents, checking kind, planes and shapes.
    pub fn from_loaded(loaded: Loaded) -> Result<Self> {
        let config: Config = loaded.config(KIND, &feature_names())?;
        let mut model = QModel::new(&config, 0, &loaded.sidecar.movi_version)?;
        loaded.install(&model.varmap)?;
        model.sidecar = loaded.sidecar;
        Ok(model)
    }

    /// Saves weights and sidecar.
    pub fn save(&self, path: &Path) -> Result<()> {
        checkpoint::save(&self.varmap, &self.sidecar, path)
    }

    /// Its architecture.
    pub fn config(&self) -> Config {
        serde_json::from_value(self.sidecar.config.clone()).expect("validated at build")
    }

    /// The trainable variables.
    pub fn vars(&self) -> Vec<candle_core::Var> {
        self.varmap.all_vars()
    }

    /// Every weight by name, sorted: (name, shape, values).
    pub fn weights(&self) -> Result<Vec<NamedWeight>> {
        let data = self.varmap.data().lock().expect("varmap lock poisoned");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        names
            .into_iter()
            .map(|n| {
                let t = data[n].as_tensor();
                Ok((
                    n.clone(),
                    t.dims().to_vec(),
                    t.flatten_all()?.to_vec1::<f32>()?,
                ))
            })
            .collect()
    }

    /// Sets every weight from [`QModel::weights`]' output: names and shapes must match.
    pub fn set_weights(&self, weights: &[NamedWeight]) -> Result<()> {
        let data = self.varmap.data().lock().expect("varmap lock poisoned");
        if weights.len() != data.len() {
            return Err(ModelError::State(format!(
                "{} weights given, the network has {}",
                weights.len(),
                data.len()
            )));
        }
        for (name, dims, values) in weights {
            let var = data
                .get(name)
                .ok_or_else(|| ModelError::State(format!("the network has no weight `{name}`")))?;
            if var.dims() != dims.as_slice() {
                return Err(ModelError::State(format!(
                    "weight `{name}` has shape {:?}, given {dims:?}",
                    var.dims()
                )));
            }
            var.set(&Tensor::from_slice(values, dims.as_slice(), &device())?)?;
        }
        Ok(())
    }

    /// The variable called `name`, if any.
    pub fn var(&self, name: &str) -> Option<candle_core::Var> {
        self.varmap
            .data()
            .lock()
            .expect("varmap lock poisoned")
            .get(name)
            .cloned()
    }

    /// Copies every weight from `other` (same architecture): the target-network sync.
    pub fn copy_from(&self, other: &QModel) -> Result<()> {
        let src = other.varmap.data().lock().expect("varmap lock poisoned");
        let dst = self.varmap.data().lock().expect("varmap lock poisoned");
        for (name, var) in dst.iter() {
            let s = src.get(name).unwrap_or_else(|| {
                panic!("copy_from between different architectures: `{name}` missing")
            });
            var.set(&s.as_tensor().copy()?)?;
        }
        Ok(())
    }

    /// Q-values of a batch given as flat row-major planes: `main` holds `b × 15 × 23 × 23`
    /// values, `aux` `b × 11 × 15 × 15`.
    pub fn q_values(&self, main: &[f32], aux: &[f32]) -> Result<Vec<f32>> {
        let b = aux.len() / (AUX_PLANES.len() * ACTIONS);
        let m = Tensor::from_slice(
            main,
            (b, MAIN_PLANES.len(), MAIN_SIDE, MAIN_SIDE),
            &device(),
        )?;
        let a = Tensor::from_slice(
            aux,
            (b, AUX_PLANES.len(), ACTION_SIDE, ACTION_SIDE),
            &device(),
        )?;
        Ok(self.net.forward(&m, &a)?.flatten_all()?.to_vec1::<f32>()?)
    }

    /// The main-branch map of a whole padded canvas `(15, h, w)` → `(h − 8) × (w − 8)`
    /// values, row-major.
    pub fn main_map(&self, canvas: &[f32], h: usize, w: usize) -> Result<Vec<f32>> {
        let t = Tensor::from_slice(canvas, (1, MAIN_PLANES.len(), h, w), &device())?;
        Ok(self.net.main_map(&t)?.flatten_all()?.to_vec1::<f32>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn whole_map_windows_equal_per_vehicle_forward_passes() {
        let model = QModel::new(&Config::default(), 7, "test").unwrap();
        let (h, w) = (30usize, 27usize);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let canvas: Vec<f32> = (0..15 * h * w)
            .map(|_| rng.random_range(0.0..2.0))
            .collect();
        let map = model.main_map(&canvas, h, w).unwrap();
        let (mh, mw) = (h - 8, w - 8);
        let aux: Vec<f32> = (0..11 * ACTIONS)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let wa = model.net.aux_weights().unwrap();
        for (y0, x0) in [(0usize, 0usize), (3, 4), (h - 23, w - 23)] {
            let mut crop = Vec::with_capacity(15 * 23 * 23);
            for p in 0..15 {
                for y in y0..y0 + 23 {
                    crop.extend_from_slice(&canvas[p * h * w + y * w + x0..][..23]);
                }
            }
            let q = model.q_values(&crop, &aux).unwrap();
            for a in 0..ACTIONS {
                let (ay, ax) = (a / 15, a % 15);
                let aux_term: f32 = (0..11).map(|k| wa[k] * aux[k * ACTIONS + a]).sum();
                let fast = map[(y0 + ay) * mw + x0 + ax] + aux_term;
                assert!(
                    (fast - q[a]).abs() < 1e-4,
                    "window ({y0},{x0}) action {a}: {fast} vs {}",
                    q[a]
                );
            }
            let _ = mh;
        }
    }

    #[test]
    fn the_training_forward_equals_the_convolution_forward() {
        let model = QModel::new(&Config::default(), 11, "test").unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let b = 3;
        let main: Vec<f32> = (0..b * 15 * 23 * 23)
            .map(|_| rng.random_range(0.0..2.0))
            .collect();
        let aux: Vec<f32> = (0..b * 11 * ACTIONS)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let m = Tensor::from_slice(&main, (b, 15, 23, 23), &device()).unwrap();
        let a = Tensor::from_slice(&aux, (b, 11, 15, 15), &device()).unwrap();
        let x = model
            .net
            .forward(&m, &a)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let y = model
            .net
            .forward_train(&m, &a)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(x.len(), y.len());
        for (p, q) in x.iter().zip(&y) {
            assert!((p - q).abs() < 1e-4, "{p} vs {q}");
        }
    }

    #[test]
    fn kernels_must_shrink_23_to_15() {
        let bad = Config {
            filters: [4, 4, 4],
            kernels: [3, 3, 3],
        };
        assert!(bad.validate().is_err());
        assert!(Config::default().validate().is_ok());
    }
}
