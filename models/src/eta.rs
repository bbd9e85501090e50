//! The ETA model: a multi-layer perceptron predicting trip durations.
//!
//! Oda & Joe-Wong, Section V ("ETA Model"): the input is the sine and cosine of the day of
//! week and of the hour, the pickup and drop-off latitude and longitude, and the trip
//! distance; the output the trip time. Inputs and target are normalised with statistics of
//! the training split, stored in the checkpoint. The paper reports an RMSE of 4.740
//! (train) and 4.739 (validation) minutes on a random 70/30 split of May 2016.
//!
//! The honest baseline is a distance/speed regression, `minutes = a + b · km`, fitted by
//! least squares on the same training split.

use crate::checkpoint::{self, Loaded, Normalisation, Sidecar};
use crate::fit::{EpochLoss, FitConfig, column_stats, fit};
use crate::{ModelError, Result, device};
use candle_core::{DType, Module, Tensor};
use candle_nn::{Linear, VarBuilder, VarMap, linear};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The checkpoint kind.
pub const KIND: &str = "eta_mlp";

/// Input features, in order.
pub const FEATURES: [&str; 9] = [
    "dow_sin",
    "dow_cos",
    "hour_sin",
    "hour_cos",
    "pickup_lat",
    "pickup_lon",
    "dropoff_lat",
    "dropoff_lon",
    "distance_km",
];

/// Architecture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Widths of the hidden layers (default 64, 64), ReLU between.
    pub hidden: Vec<usize>,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            hidden: vec![64, 64],
        }
    }
}

/// candle 0.11 hands an element-wise operation (the bias added, the ReLU) over this many
/// elements or more to its own thread pool (`candle_core::utils::barrier_pool`), whose
/// threads spin 25 000 rounds after each operation before they sleep. Beside rayon's pool,
/// which already keeps every core busy with the tick's other work, that thread takes its
/// cores away: at ten times the paper's city (a few thousand legs a tick, 64 wide) it spun
/// about 2.8 s of a day's CPU. A forward pass is kept below the size (the matrix products
/// still go to rayon's pool through gemm).
pub const ELEMENTWISE_POOL_MIN: usize = 64 * 1024;

/// gemm 0.19 multiplies a product of up to this many rows (here, for these layers) with
/// other kernels than a larger one, which can change a value's last bit.
const GEMM_FEW_ROWS: usize = 256;

/// [`EtaModel::rows_per_pass`] of a network whose widest layer is `widest` wide.
fn rows_per_pass(widest: usize) -> usize {
    let most = (ELEMENTWISE_POOL_MIN - 1) / widest.max(1);
    if most >= 2 * GEMM_FEW_ROWS + 2 {
        most
    } else {
        usize::MAX
    }
}

/// The perceptron: normalised features in, normalised minutes out.
#[derive(Debug, Clone)]
pub struct EtaMlp {
    layers: Vec<Linear>,
}

impl EtaMlp {
    /// Builds the layers under `vb` (`layer0`, `layer1`, ..., the last is the output).
    pub fn new(config: &Config, vb: VarBuilder) -> Result<Self> {
        let mut layers = Vec::new();
        let mut width = FEATURES.len();
        for (i, &h) in config.hidden.iter().enumerate() {
            layers.push(linear(width, h, vb.pp(format!("layer{i}")))?);
            width = h;
        }
        layers.push(linear(
            width,
            1,
            vb.pp(format!("layer{}", config.hidden.len())),
        )?);
        Ok(EtaMlp { layers })
    }

    /// The widest layer's output width.
    fn widest(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.weight().dim(0).unwrap_or(1))
            .max()
            .unwrap_or(1)
    }
}

impl Module for EtaMlp {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = xs.clone();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h)?;
            if i < last {
                h = h.relu()?;
            }
        }
        Ok(h)
    }
}

/// The raw feature vector of one trip.
pub fn features(
    calendar: [f32; 4],
    pickup_lat: f64,
    pickup_lon: f64,
    dropoff_lat: f64,
    dropoff_lon: f64,
    distance_m: f32,
) -> [f32; 9] {
    [
        calendar[0],
        calendar[1],
        calendar[2],
        calendar[3],
        pickup_lat as f32,
        pickup_lon as f32,
        dropoff_lat as f32,
        dropoff_lon as f32,
        distance_m / 1000.0,
    ]
}

/// One training example.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EtaSample {
    /// Raw features ([`features`]).
    pub features: [f32; 9],
    /// Recorded trip time, minutes.
    pub minutes: f32,
}

/// A trained or loaded ETA model, ready to predict.
pub struct EtaModel {
    varmap: VarMap,
    net: EtaMlp,
    /// Its sidecar (normalisation, training record).
    pub sidecar: Sidecar,
}

impl std::fmt::Debug for EtaModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EtaModel")
            .field("kind", &self.sidecar.kind)
            .field("grid", &self.sidecar.grid)
            .field("config", &self.sidecar.config)
            .finish_non_exhaustive()
    }
}

impl EtaModel {
    fn build(config: &Config) -> Result<(VarMap, EtaMlp)> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device());
        let net = EtaMlp::new(config, vb)?;
        Ok((varmap, net))
    }

    /// Loads a checkpoint file.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_loaded(checkpoint::load_file(path)?)
    }

    /// Builds from checkpoint contents, checking kind, features and shapes.
    pub fn from_loaded(loaded: Loaded) -> Result<Self> {
        let config: Config = loaded.config(KIND, &FEATURES)?;
        let (varmap, net) = Self::build(&config)?;
        loaded.install(&varmap)?;
        Ok(EtaModel {
            varmap,
            net,
            sidecar: loaded.sidecar,
        })
    }

    /// Saves weights and sidecar.
    pub fn save(&self, path: &Path) -> Result<()> {
        checkpoint::save(&self.varmap, &self.sidecar, path)
    }

    fn normalised(&self, rows: &[[f32; 9]]) -> Result<Tensor> {
        let n = &self.sidecar.normalisation;
        let flat: Vec<f32> = rows
            .iter()
            .flat_map(|r| {
                r.iter()
                    .zip(&n.input_mean)
                    .zip(&n.input_std)
                    .map(|((x, m), s)| (x - m) / s)
            })
            .collect();
        Ok(Tensor::from_vec(
            flat,
            (rows.len(), FEATURES.len()),
            &device(),
        )?)
    }

    /// The most rows one forward pass takes (see [`ELEMENTWISE_POOL_MIN`]): unlimited
    /// where a layer is so wide that passes under the size would be small enough for gemm
    /// to multiply them with its kernels for few rows (a batch cut in nearly equal passes
    /// has each over half the most: over [`GEMM_FEW_ROWS`] if the most is twice that and
    /// two more).
    fn rows_per_pass(&self) -> usize {
        rows_per_pass(self.net.widest())
    }

    /// Predicted minutes for every row, in forward passes of at most
    /// [`Self::rows_per_pass`] rows, a batch cut into passes of nearly equal size. A pass's
    /// size can change a row's last bit ([`GEMM_FEW_ROWS`]), so the passes are kept large
    /// (each over half the most), and a test checks that they give the bits of one uncut
    /// pass.
    pub fn predict_minutes(&self, rows: &[[f32; 9]]) -> Result<Vec<f32>> {
        let n = &self.sidecar.normalisation;
        let mut minutes = Vec::with_capacity(rows.len());
        let passes = rows.len().div_ceil(self.rows_per_pass());
        let mut start = 0;
        for pass in 0..passes {
            // The first `rows.len() % passes` passes take one row more.
            let len = rows.len() / passes + usize::from(pass < rows.len() % passes);
            let out = self
                .net
                .forward(&self.normalised(&rows[start..start + len])?)?;
            let out = out.flatten_all()?.to_vec1::<f32>()?;
            minutes.extend(out.into_iter().map(|y| y * n.target_std + n.target_mean));
            start += len;
        }
        debug_assert_eq!(start, rows.len());
        Ok(minutes)
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EtaTraining {
    /// Architecture.
    pub config: Config,
    /// Optimiser settings and seed.
    pub fit: FitConfig,
    /// Share of samples held out for validation (the paper's 30 %).
    pub validation_share: f64,
}

impl Default for EtaTraining {
    fn default() -> Self {
        EtaTraining {
            config: Config::default(),
            fit: FitConfig {
                epochs: 20,
                batch_size: 512,
                lr: 2e-3,
                weight_decay: 1e-4,
                seed: 1,
            },
            validation_share: 0.3,
        }
    }
}

/// What training measured, in minutes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EtaReport {
    /// Training samples.
    pub train_rows: usize,
    /// Validation samples.
    pub validation_rows: usize,
    /// RMSE of the model on the training split.
    pub train_rmse_min: f64,
    /// RMSE of the model on the validation split.
    pub validation_rmse_min: f64,
    /// The baseline's intercept (minutes) and slope (minutes per km).
    pub baseline: [f64; 2],
    /// RMSE of the baseline on the training split.
    pub baseline_train_rmse_min: f64,
    /// RMSE of the baseline on the validation split.
    pub baseline_validation_rmse_min: f64,
    /// Per-epoch losses (normalised units).
    pub curve: Vec<EpochLoss>,
    /// SHA-256 of the training data.
    pub data_sha256: String,
}

/// Least-squares `minutes = a + b·km`.
pub fn fit_baseline(samples: &[&EtaSample]) -> [f64; 2] {
    let n = samples.len().max(1) as f64;
    let (mut sx, mut sy, mut sxx, mut sxy) = (0f64, 0f64, 0f64, 0f64);
    for s in samples {
        let x = s.features[8] as f64;
        let y = s.minutes as f64;
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
    }
    let var = sxx - sx * sx / n;
    let b = if var > 0.0 {
        (sxy - sx * sy / n) / var
    } else {
        0.0
    };
    [(sy - b * sx) / n, b]
}

/// RMSE of `predict` over `samples`.
pub fn rmse(samples: &[&EtaSample], predicted: &[f32]) -> f64 {
    let n = samples.len().max(1) as f64;
    let se: f64 = samples
        .iter()
        .zip(predicted)
        .map(|(s, p)| (s.minutes as f64 - *p as f64).powi(2))
        .sum();
    (se / n).sqrt()
}

/// Trains on a seeded random split of `samples`.
pub fn train(
    samples: &[EtaSample],
    training: &EtaTraining,
    movi_version: &str,
    progress: &mut dyn FnMut(&EpochLoss),
) -> Result<(EtaModel, EtaReport)> {
    if samples.len() < 10 {
        return Err(ModelError::Data(format!(
            "{} trips: need at least 10 to split 70/30",
            samples.len()
        )));
    }
    if let Some(i) = samples
        .iter()
        .position(|s| !s.minutes.is_finite() || s.features.iter().any(|f| !f.is_finite()))
    {
        return Err(ModelError::Data(format!(
            "sample {i} has a non-finite value"
        )));
    }
    let data_sha256 = checkpoint::checksum_f32(
        samples
            .iter()
            .flat_map(|s| [&s.features[..], std::slice::from_ref(&s.minutes)]),
    );
    let mut order: Vec<usize> = (0..samples.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(training.fit.seed ^ 0x5_1117));
    let n_val = ((samples.len() as f64) * training.validation_share).round() as usize;
    let n_val = n_val.clamp(1, samples.len() - 1);
    let (val_idx, train_idx) = order.split_at(n_val);
    let train_set: Vec<&EtaSample> = train_idx.iter().map(|&i| &samples[i]).collect();
    let val_set: Vec<&EtaSample> = val_idx.iter().map(|&i| &samples[i]).collect();

    let flat: Vec<f32> = train_set.iter().flat_map(|s| s.features).collect();
    let (input_mean, input_std) = column_stats(&flat, FEATURES.len());
    let minutes: Vec<f32> = train_set.iter().map(|s| s.minutes).collect();
    let (tm, ts) = column_stats(&minutes, 1);
    let normalisation = Normalisation {
        input_mean,
        input_std,
        target_mean: tm[0],
        target_std: ts[0],
    };
    let (varmap, net) = EtaModel::build(&training.config)?;
    crate::init::seeded(&varmap, training.fit.seed)?;
    let mut model = EtaModel {
        varmap,
        net,
        sidecar: Sidecar {
            format: checkpoint::FORMAT.into(),
            kind: KIND.into(),
            features: FEATURES.iter().map(|s| s.to_string()).collect(),
            grid: None,
            config: serde_json::to_value(&training.config).expect("config serialises"),
            normalisation,
            training: serde_json::Value::Null,
            movi_version: movi_version.into(),
        },
    };
    let tensors = |set: &[&EtaSample]| -> Result<(Tensor, Tensor)> {
        let rows: Vec<[f32; 9]> = set.iter().map(|s| s.features).collect();
        let x = model.normalised(&rows)?;
        let n = &model.sidecar.normalisation;
        let y: Vec<f32> = set
            .iter()
            .map(|s| (s.minutes - n.target_mean) / n.target_std)
            .collect();
        Ok((x, Tensor::from_vec(y, (set.len(), 1), &device())?))
    };
    let (xt, yt) = tensors(&train_set)?;
    let (xv, yv) = tensors(&val_set)?;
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

    let predict = |set: &[&EtaSample]| -> Result<Vec<f32>> {
        let rows: Vec<[f32; 9]> = set.iter().map(|s| s.features).collect();
        let mut out = Vec::with_capacity(rows.len());
        for c in rows.chunks(65_536) {
            out.extend(model.predict_minutes(c)?);
        }
        Ok(out)
    };
    let baseline = fit_baseline(&train_set);
    let base = |set: &[&EtaSample]| -> Vec<f32> {
        set.iter()
            .map(|s| (baseline[0] + baseline[1] * s.features[8] as f64) as f32)
            .collect()
    };
    let report = EtaReport {
        train_rows: train_set.len(),
        validation_rows: val_set.len(),
        train_rmse_min: rmse(&train_set, &predict(&train_set)?),
        validation_rmse_min: rmse(&val_set, &predict(&val_set)?),
        baseline,
        baseline_train_rmse_min: rmse(&train_set, &base(&train_set)),
        baseline_validation_rmse_min: rmse(&val_set, &base(&val_set)),
        curve,
        data_sha256,
    };
    model.sidecar.training = serde_json::json!({
        "training": training,
        "report": report,
    });
    Ok((model, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic_trips(n: usize) -> Vec<EtaSample> {
        // Minutes = 2 + 3·km, slower at rush hour; a learnable, non-linear rule.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        use rand::Rng;
        (0..n)
            .map(|_| {
                let km: f32 = rng.random_range(0.5..10.0);
                let hour: f32 = rng.random_range(0.0..24.0);
                let h = std::f32::consts::TAU * hour / 24.0;
                let rush = if (7.0..10.0).contains(&hour) {
                    1.5
                } else {
                    1.0
                };
                EtaSample {
                    features: [0.0, 1.0, h.sin(), h.cos(), 40.75, -73.98, 40.76, -73.97, km],
                    minutes: 2.0 + 3.0 * km * rush,
                }
            })
            .collect()
    }

    #[test]
    fn loss_falls_and_save_load_predicts_identically() {
        let samples = synthetic_trips(2000);
        let mut training = EtaTraining::default();
        training.fit.epochs = 15;
        training.fit.batch_size = 64;
        let (model, report) = train(&samples, &training, "test", &mut |_| {}).unwrap();
        let first = report.curve.first().unwrap().train_loss;
        let last = report.curve.last().unwrap().train_loss;
        assert!(last < first * 0.5, "loss {first} -> {last}");
        // The rush-hour factor is beyond a straight line: the MLP must beat it.
        assert!(
            report.validation_rmse_min < report.baseline_validation_rmse_min,
            "{report:?}"
        );
        let dir = std::env::temp_dir().join(format!("movi-eta-{}", std::process::id()));
        let path = dir.join("eta.safetensors");
        model.save(&path).unwrap();
        let back = EtaModel::load(&path).unwrap();
        let rows: Vec<[f32; 9]> = samples[..50].iter().map(|s| s.features).collect();
        assert_eq!(
            model.predict_minutes(&rows).unwrap(),
            back.predict_minutes(&rows).unwrap()
        );
        // Same seed, same weights.
        let (again, _) = train(&samples, &training, "test", &mut |_| {}).unwrap();
        assert_eq!(
            model.predict_minutes(&rows).unwrap(),
            again.predict_minutes(&rows).unwrap()
        );
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn a_batch_cut_into_passes_gives_the_bits_of_one_uncut_pass() {
        let samples = synthetic_trips(5000);
        let mut training = EtaTraining::default();
        training.fit.epochs = 1;
        let (model, _) = train(&samples[..200], &training, "test", &mut |_| {}).unwrap();
        let per_pass = model.rows_per_pass();
        assert_eq!(model.net.widest(), 64);
        assert!(per_pass * 64 < ELEMENTWISE_POOL_MIN);
        assert!((per_pass + 1) * 64 >= ELEMENTWISE_POOL_MIN);
        let rows: Vec<[f32; 9]> = samples.iter().map(|s| s.features).collect();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let norm = &model.sidecar.normalisation;
        for n in [
            1,
            300,
            per_pass,
            per_pass + 1,
            1100,
            2 * per_pass + 1,
            3000,
            5000,
        ] {
            let cut = model.predict_minutes(&rows[..n]).unwrap();
            let uncut: Vec<f32> = model
                .net
                .forward(&model.normalised(&rows[..n]).unwrap())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .into_iter()
                .map(|y| y * norm.target_std + norm.target_mean)
                .collect();
            assert_eq!(bits(&cut), bits(&uncut), "{n} rows");
        }
        assert!(model.predict_minutes(&[]).unwrap().is_empty());
        // Layers so wide that passes under candle's size would be few rows: one pass.
        assert_eq!(rows_per_pass(127), 516);
        assert_eq!(rows_per_pass(128), usize::MAX);
        assert_eq!(rows_per_pass(1 << 20), usize::MAX);
    }

    #[test]
    fn a_checkpoint_of_another_kind_or_feature_set_is_refused() {
        let samples = synthetic_trips(100);
        let mut training = EtaTraining::default();
        training.fit.epochs = 1;
        let (mut model, _) = train(&samples, &training, "test", &mut |_| {}).unwrap();
        let dir = std::env::temp_dir().join(format!("movi-eta-kind-{}", std::process::id()));
        let path = dir.join("eta.safetensors");
        model.sidecar.features[8] = "distance_miles".into();
        model.save(&path).unwrap();
        let err = EtaModel::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("distance_miles") && err.contains("eta.safetensors"),
            "{err}"
        );
        model.sidecar.features[8] = "distance_km".into();
        model.sidecar.kind = "demand_cnn".into();
        model.save(&path).unwrap();
        let err = EtaModel::load(&path).unwrap_err().to_string();
        assert!(err.contains("expected `eta_mlp`"), "{err}");
        std::fs::remove_dir_all(dir).ok();
    }
}
