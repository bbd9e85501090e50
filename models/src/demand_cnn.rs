//! The demand CNN: expected requests per cell over the next half-hour.
//!
//! Oda & Joe-Wong, Section V ("Demand Prediction"): a convolutional network whose input is
//! the demand maps of the last two time steps over the city grid plus constant planes of
//! the sine and cosine of the day of week and hour, with two hidden convolutional layers —
//! 16 filters of 5 × 5, then 32 of 3 × 3 — and a 1 × 1 output layer. The paper reports an
//! RMSE of 1.047 (train) and 0.980 (validation) requests per cell and half-hour.
//!
//! Padding keeps the map size ("same" convolutions), so one network serves any grid; the
//! checkpoint still records the grid it was trained on, and loading it for another grid is
//! an error. Count maps are divided by a scale stored in the checkpoint; predictions are
//! clamped at zero.
//!
//! The baseline is the historical average of the same half-hour of the week per cell over
//! the training slots.

use crate::checkpoint::{self, Loaded, Normalisation, Sidecar};
use crate::fit::{EpochLoss, FitConfig, fit};
use crate::{ModelError, Result, device};
use candle_core::{DType, Module, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, VarBuilder, VarMap, conv2d};
use serde::{Deserialize, Serialize};
use std::path::Path;

mod conv;

/// The checkpoint kind.
pub const KIND: &str = "demand_cnn";

/// Input planes, in order.
pub const FEATURES: [&str; 6] = [
    "requests_last_slot",
    "requests_slot_before",
    "dow_sin",
    "dow_cos",
    "hour_sin",
    "hour_cos",
];

/// Architecture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Filters of the first hidden layer (default 16).
    pub filters1: usize,
    /// Its kernel size (default 5).
    pub kernel1: usize,
    /// Filters of the second hidden layer (default 32).
    pub filters2: usize,
    /// Its kernel size (default 3).
    pub kernel2: usize,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            filters1: 16,
            kernel1: 5,
            filters2: 32,
            kernel2: 3,
        }
    }
}

/// The network: `(batch, 6, rows, cols)` in, `(batch, 1, rows, cols)` out.
#[derive(Debug, Clone)]
pub struct DemandCnn {
    conv1: Conv2d,
    conv2: Conv2d,
    out: Conv2d,
}

impl DemandCnn {
    /// Builds the layers under `vb` (`conv1`, `conv2`, `out`).
    pub fn new(config: &Config, vb: VarBuilder) -> Result<Self> {
        let same = |k: usize| Conv2dConfig {
            padding: k / 2,
            ..Default::default()
        };
        Ok(DemandCnn {
            conv1: conv2d(
                FEATURES.len(),
                config.filters1,
                config.kernel1,
                same(config.kernel1),
                vb.pp("conv1"),
            )?,
            conv2: conv2d(
                config.filters1,
                config.filters2,
                config.kernel2,
                same(config.kernel2),
                vb.pp("conv2"),
            )?,
            out: conv2d(config.filters2, 1, 1, Default::default(), vb.pp("out"))?,
        })
    }
}

impl Module for DemandCnn {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.conv1.forward(xs)?.relu()?;
        let h = self.conv2.forward(&h)?.relu()?;
        self.out.forward(&h)
    }
}

impl DemandCnn {
    /// [`Module::forward`] for a prediction (no gradient): each layer's bias, and the
    /// ReLU, are added here to candle's convolution, the same operations in the same
    /// order (candle's broadcast add and `max(0)`), so the same bits. candle hands an
    /// element-wise operation over 64 Ki elements to a thread pool of its own, whose
    /// thread spins after each (`crate::eta::ELEMENTWISE_POOL_MIN`): the second layer's 32
    /// maps of the synthetic city's 145 × 26 grid are 120 640 values, and on the DQN's
    /// and RHC's days that thread spun beside rayon's busy ones.
    pub fn predict_forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let h = conv_then(&self.conv1, xs, true)?;
        let h = conv_then(&self.conv2, &h, true)?;
        conv_then(&self.out, &h, false)
    }
}

/// `conv`'s convolution of `x`, its bias added per channel and, if `relu`, `max(0)`.
fn conv_then(conv: &Conv2d, x: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    let (mut values, (batch, channels, rows, cols)) =
        self::conv::conv2d(x, conv.weight(), conv.config())?;
    let bias = conv.bias().map(Tensor::to_vec1::<f32>).transpose()?;
    // One map per (sample, channel), in that order.
    for (k, map) in values.chunks_mut(rows * cols).enumerate() {
        let b = bias.as_ref().map(|b| b[k % channels]);
        for v in map {
            if let Some(b) = b {
                *v += b;
            }
            if relu {
                *v = v.max(0f32);
            }
        }
    }
    Tensor::from_vec(values, (batch, channels, rows, cols), x.device())
}

/// Half-hourly request counts over a grid: the training data.
#[derive(Debug, Clone, PartialEq)]
pub struct DemandSeries {
    /// Grid rows.
    pub rows: usize,
    /// Grid columns.
    pub cols: usize,
    /// Requests per cell (row-major), one map per consecutive half-hour.
    pub maps: Vec<Vec<f32>>,
    /// sin/cos of day of week and hour at each slot's start.
    pub calendar: Vec<[f32; 4]>,
    /// Half-hour of the week (0..336) of each slot's start.
    pub slot_of_week: Vec<u16>,
}

/// A trained or loaded demand CNN.
pub struct DemandCnnModel {
    varmap: VarMap,
    net: DemandCnn,
    /// Its sidecar.
    pub sidecar: Sidecar,
}

impl std::fmt::Debug for DemandCnnModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DemandCnnModel")
            .field("kind", &self.sidecar.kind)
            .field("grid", &self.sidecar.grid)
            .field("config", &self.sidecar.config)
            .finish_non_exhaustive()
    }
}

impl DemandCnnModel {
    fn build(config: &Config) -> Result<(VarMap, DemandCnn)> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device());
        let net = DemandCnn::new(config, vb)?;
        Ok((varmap, net))
    }

    /// Loads a checkpoint file.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_loaded(checkpoint::load_file(path)?)
    }

    /// Builds from checkpoint contents, checking kind, features and shapes.
    pub fn from_loaded(loaded: Loaded) -> Result<Self> {
        let config: Config = loaded.config(KIND, &FEATURES)?;
        if loaded.sidecar.grid.is_none() {
            return Err(ModelError::Checkpoint {
                path: loaded.source.clone(),
                problem: "no grid shape recorded".into(),
            });
        }
        let (varmap, net) = Self::build(&config)?;
        loaded.install(&varmap)?;
        Ok(DemandCnnModel {
            varmap,
            net,
            sidecar: loaded.sidecar,
        })
    }

    /// Saves weights and sidecar.
    pub fn save(&self, path: &Path) -> Result<()> {
        checkpoint::save(&self.varmap, &self.sidecar, path)
    }

    /// The grid it was trained on, rows × columns.
    pub fn grid(&self) -> [usize; 2] {
        self.sidecar.grid.expect("checked at load")
    }

    fn input(&self, samples: &[(&[f32], &[f32], [f32; 4])]) -> Result<Tensor> {
        let [rows, cols] = self.grid();
        let cells = rows * cols;
        let scale = self.sidecar.normalisation.input_std[0];
        let mut flat = Vec::with_capacity(samples.len() * FEATURES.len() * cells);
        for (last, before, cal) in samples {
            assert!(
                last.len() == cells && before.len() == cells,
                "demand maps of {} and {} cells for a {rows} × {cols} grid",
                last.len(),
                before.len()
            );
            flat.extend(last.iter().map(|v| v / scale));
            flat.extend(before.iter().map(|v| v / scale));
            for c in cal {
                flat.extend(std::iter::repeat_n(*c, cells));
            }
        }
        Ok(Tensor::from_vec(
            flat,
            (samples.len(), FEATURES.len(), rows, cols),
            &device(),
        )?)
    }

    /// Expected requests per cell in the next half-hour, from the counts of the last
    /// half-hour, of the one before, and the calendar at the forecast's start.
    pub fn predict(&self, last: &[f32], before: &[f32], calendar: [f32; 4]) -> Result<Vec<f32>> {
        let x = self.input(&[(last, before, calendar)])?;
        let y = self
            .net
            .predict_forward(&x)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let s = self.sidecar.normalisation.target_std;
        Ok(y.into_iter().map(|v| (v * s).max(0.0)).collect())
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemandTraining {
    /// Architecture.
    pub config: Config,
    /// Optimiser settings and seed.
    pub fit: FitConfig,
    /// Share of slots, the last ones, held out for validation (the paper's 30 %).
    pub validation_share: f64,
}

impl Default for DemandTraining {
    fn default() -> Self {
        DemandTraining {
            config: Config::default(),
            fit: FitConfig {
                epochs: 12,
                batch_size: 8,
                lr: 3e-3,
                weight_decay: 0.0,
                seed: 1,
            },
            validation_share: 0.3,
        }
    }
}

/// What training measured, in requests per cell and half-hour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemandReport {
    /// Training samples (target slots).
    pub train_slots: usize,
    /// Validation samples.
    pub validation_slots: usize,
    /// RMSE of the CNN on the training slots.
    pub train_rmse: f64,
    /// RMSE of the CNN on the validation slots.
    pub validation_rmse: f64,
    /// RMSE of the historical average (same half-hour of the week, training slots) there.
    pub baseline_train_rmse: f64,
    /// RMSE of the historical average on the validation slots.
    pub baseline_validation_rmse: f64,
    /// Per-epoch losses (normalised units).
    pub curve: Vec<EpochLoss>,
    /// SHA-256 of the maps.
    pub data_sha256: String,
}

/// Trains on the first `1 − validation_share` of the slots, validates on the rest.
pub fn train(
    series: &DemandSeries,
    training: &DemandTraining,
    movi_version: &str,
    progress: &mut dyn FnMut(&EpochLoss),
) -> Result<(DemandCnnModel, DemandReport)> {
    let cells = series.rows * series.cols;
    let n = series.maps.len();
    if n < 8 {
        return Err(ModelError::Data(format!(
            "{n} half-hour slots: need at least 8 (two inputs and a target in each split)"
        )));
    }
    if series.calendar.len() != n || series.slot_of_week.len() != n {
        return Err(ModelError::Data(format!(
            "{n} maps but {} calendars and {} slot indices",
            series.calendar.len(),
            series.slot_of_week.len()
        )));
    }
    if let Some(k) = series.maps.iter().position(|m| m.len() != cells) {
        return Err(ModelError::Data(format!(
            "map {k} has {} cells, the grid {} × {} has {cells}",
            series.maps[k].len(),
            series.rows,
            series.cols
        )));
    }
    let data_sha256 = checkpoint::checksum_f32(series.maps.iter().map(|m| m.as_slice()));
    // Targets are slots 2..n; the first share trains, the rest validates.
    let targets: Vec<usize> = (2..n).collect();
    let n_val = ((targets.len() as f64) * training.validation_share).round() as usize;
    let n_val = n_val.clamp(1, targets.len() - 1);
    let (train_t, val_t) = targets.split_at(targets.len() - n_val);

    let train_maps = || train_t.iter().flat_map(|&k| series.maps[k].iter());
    let count = (train_t.len() * cells).max(1) as f64;
    let mean = train_maps().map(|v| *v as f64).sum::<f64>() / count;
    let var = train_maps()
        .map(|v| (*v as f64 - mean).powi(2))
        .sum::<f64>()
        / count;
    let scale = (var.sqrt() as f32).max(1e-3);
    let mut input_std = vec![1.0; FEATURES.len()];
    input_std[0] = scale;
    input_std[1] = scale;
    let (varmap, net) = DemandCnnModel::build(&training.config)?;
    crate::init::seeded(&varmap, training.fit.seed)?;
    let mut model = DemandCnnModel {
        varmap,
        net,
        sidecar: Sidecar {
            format: checkpoint::FORMAT.into(),
            kind: KIND.into(),
            features: FEATURES.iter().map(|s| s.to_string()).collect(),
            grid: Some([series.rows, series.cols]),
            config: serde_json::to_value(&training.config).expect("config serialises"),
            normalisation: Normalisation {
                input_mean: vec![0.0; FEATURES.len()],
                input_std,
                target_mean: 0.0,
                target_std: scale,
            },
            training: serde_json::Value::Null,
            movi_version: movi_version.into(),
        },
    };
    let tensors = |ks: &[usize]| -> Result<(Tensor, Tensor)> {
        let samples: Vec<(&[f32], &[f32], [f32; 4])> = ks
            .iter()
            .map(|&k| {
                (
                    series.maps[k - 1].as_slice(),
                    series.maps[k - 2].as_slice(),
                    series.calendar[k],
                )
            })
            .collect();
        let x = model.input(&samples)?;
        let y: Vec<f32> = ks
            .iter()
            .flat_map(|&k| series.maps[k].iter().map(|v| v / scale))
            .collect();
        let y = Tensor::from_vec(y, (ks.len(), 1, series.rows, series.cols), &device())?;
        Ok((x, y))
    };
    let (xt, yt) = tensors(train_t)?;
    let (xv, yv) = tensors(val_t)?;
    let curve = fit(
        &model.net,
        &model.varmap,
        &xt,
        &yt,
        &xv,
        &yv,
        &training.fit,
        progress,
    )?;

    let cnn_rmse = |ks: &[usize]| -> Result<f64> {
        let mut se = 0f64;
        for &k in ks {
            let p = model.predict(&series.maps[k - 1], &series.maps[k - 2], series.calendar[k])?;
            se += p
                .iter()
                .zip(&series.maps[k])
                .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
                .sum::<f64>();
        }
        Ok((se / (ks.len() * cells).max(1) as f64).sqrt())
    };
    let ha = historical_average(series, train_t);
    let ha_rmse = |ks: &[usize]| -> f64 {
        let mut se = 0f64;
        for &k in ks {
            let m = &ha[series.slot_of_week[k] as usize];
            se += m
                .iter()
                .zip(&series.maps[k])
                .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
                .sum::<f64>();
        }
        (se / (ks.len() * cells).max(1) as f64).sqrt()
    };
    let report = DemandReport {
        train_slots: train_t.len(),
        validation_slots: val_t.len(),
        train_rmse: cnn_rmse(train_t)?,
        validation_rmse: cnn_rmse(val_t)?,
        baseline_train_rmse: ha_rmse(train_t),
        baseline_validation_rmse: ha_rmse(val_t),
        curve,
        data_sha256,
    };
    model.sidecar.training = serde_json::json!({ "training": training, "report": report });
    Ok((model, report))
}

/// Mean map per half-hour of the week over the slots `ks` (zeros for a half-hour they
/// never contain).
pub fn historical_average(series: &DemandSeries, ks: &[usize]) -> Vec<Vec<f32>> {
    let cells = series.rows * series.cols;
    let mut sums = vec![vec![0f64; cells]; 336];
    let mut counts = [0u32; 336];
    for &k in ks {
        let w = series.slot_of_week[k] as usize % 336;
        counts[w] += 1;
        for (s, v) in sums[w].iter_mut().zip(&series.maps[k]) {
            *s += *v as f64;
        }
    }
    sums.into_iter()
        .zip(counts)
        .map(|(s, c)| {
            s.into_iter()
                .map(|v| if c == 0 { 0.0 } else { (v / c as f64) as f32 })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn a_prediction_pass_gives_the_bits_of_candles_forward() {
        // The synthetic city's grid: the second layer's maps cross candle's size.
        let (rows, cols) = (145, 26);
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device());
        let net = DemandCnn::new(&Config::default(), vb).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = FEATURES.len() * rows * cols;
        // Counts, some cells empty: ReLU's zeros and negatives both occur.
        let x: Vec<f32> = (0..n)
            .map(|_| rng.random_range(-1.0f32..3.0).max(0.0))
            .collect();
        let x = Tensor::from_vec(x, (1, FEATURES.len(), rows, cols), &device()).unwrap();
        let bits = |t: Tensor| {
            let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            v.into_iter().map(f32::to_bits).collect::<Vec<_>>()
        };
        let ours = net.predict_forward(&x).unwrap();
        assert_eq!(ours.dims4().unwrap(), (1, 1, rows, cols));
        assert_eq!(bits(ours), bits(net.forward(&x).unwrap()));
    }

    /// Demand that persists: each slot's map is last slot's rate field plus noise, with a
    /// hotspot that wanders, so the recent maps carry what a weekly average cannot.
    fn wandering_series(slots: usize) -> DemandSeries {
        let (rows, cols) = (12, 10);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut maps = Vec::new();
        let mut calendar = Vec::new();
        let mut slot_of_week = Vec::new();
        for k in 0..slots {
            let hr = (k / 8) % rows;
            let hc = (k / 5) % cols;
            let mut m = vec![0f32; rows * cols];
            for r in 0..rows {
                for c in 0..cols {
                    let d2 = (r as f32 - hr as f32).powi(2) + (c as f32 - hc as f32).powi(2);
                    let rate = 0.2 + 6.0 * (-d2 / 4.0).exp();
                    m[r * cols + c] = (rate + rng.random_range(-0.3f32..0.3)).max(0.0).round();
                }
            }
            maps.push(m);
            let h = std::f32::consts::TAU * (k % 48) as f32 / 48.0;
            calendar.push([0.0, 1.0, h.sin(), h.cos()]);
            slot_of_week.push((k % 336) as u16);
        }
        DemandSeries {
            rows,
            cols,
            maps,
            calendar,
            slot_of_week,
        }
    }

    #[test]
    fn learns_persistence_beats_the_weekly_average_and_round_trips() {
        let series = wandering_series(120);
        let mut training = DemandTraining::default();
        training.fit.epochs = 25;
        let (model, report) = train(&series, &training, "test", &mut |_| {}).unwrap();
        let first = report.curve.first().unwrap().train_loss;
        let last = report.curve.last().unwrap().train_loss;
        assert!(last < first, "loss {first} -> {last}");
        assert!(
            report.validation_rmse < report.baseline_validation_rmse,
            "{report:?}"
        );
        let dir = std::env::temp_dir().join(format!("movi-cnn-{}", std::process::id()));
        let path = dir.join("demand.safetensors");
        model.save(&path).unwrap();
        let back = DemandCnnModel::load(&path).unwrap();
        let a = model
            .predict(&series.maps[5], &series.maps[4], series.calendar[6])
            .unwrap();
        let b = back
            .predict(&series.maps[5], &series.maps[4], series.calendar[6])
            .unwrap();
        assert_eq!(a, b);
        assert_eq!(back.grid(), [12, 10]);
        std::fs::remove_dir_all(dir).ok();
    }
}
