//! The supervised training loop the ETA model and the demand CNN share.
//!
//! Mini-batch AdamW on a mean-squared error, batches drawn by a seeded shuffle each epoch,
//! losses recorded per epoch on the training and validation sets (evaluated in chunks so
//! large maps do not need one huge tensor).

use crate::Result;
use candle_core::{D, Device, Tensor};
use candle_nn::{AdamW, Module, Optimizer, ParamsAdamW, VarMap};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Hyper-parameters of a supervised fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    /// Passes over the training set.
    pub epochs: usize,
    /// Samples per gradient step.
    pub batch_size: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Seed of the initial weights and of the batch shuffles.
    pub seed: u64,
}

/// Losses after one epoch (mean squared error in normalised units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochLoss {
    /// 1-based epoch.
    pub epoch: usize,
    /// Training-set loss after the epoch.
    pub train_loss: f64,
    /// Validation-set loss after the epoch.
    pub validation_loss: f64,
}

/// Mean squared error of `model` on `(x, y)`, evaluated `chunk` samples at a time.
pub fn mse(model: &impl Module, x: &Tensor, y: &Tensor, chunk: usize) -> Result<f64> {
    let n = x.dim(0)?;
    if n == 0 {
        return Ok(f64::NAN);
    }
    let mut sum = 0f64;
    let mut count = 0usize;
    let mut start = 0;
    while start < n {
        let len = chunk.min(n - start);
        let pred = model.forward(&x.narrow(0, start, len)?)?;
        let target = y.narrow(0, start, len)?;
        let diff = (pred - &target)?;
        sum += diff.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        count += target.elem_count();
        start += len;
    }
    Ok(sum / count as f64)
}

/// Trains `model` (whose variables live in `varmap`) on `(x_train, y_train)`, reporting
/// each epoch's losses to `progress`.
#[allow(clippy::too_many_arguments)]
pub fn fit(
    model: &impl Module,
    varmap: &VarMap,
    x_train: &Tensor,
    y_train: &Tensor,
    x_val: &Tensor,
    y_val: &Tensor,
    config: &FitConfig,
    progress: &mut dyn FnMut(&EpochLoss),
) -> Result<Vec<EpochLoss>> {
    let n = x_train.dim(0)?;
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: config.lr,
            weight_decay: config.weight_decay,
            ..Default::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed_ba7c);
    let mut order: Vec<u32> = (0..n as u32).collect();
    let mut curve = Vec::with_capacity(config.epochs);
    let eval_chunk = config.batch_size.max(1) * 4;
    for epoch in 1..=config.epochs {
        order.shuffle(&mut rng);
        for batch in order.chunks(config.batch_size.max(1)) {
            let idx = Tensor::from_slice(batch, batch.len(), &Device::Cpu)?;
            let xb = x_train.index_select(&idx, 0)?;
            let yb = y_train.index_select(&idx, 0)?;
            let pred = model.forward(&xb)?;
            let loss = (pred - yb)?.sqr()?.mean_all()?;
            opt.backward_step(&loss)?;
        }
        let e = EpochLoss {
            epoch,
            train_loss: mse(model, x_train, y_train, eval_chunk)?,
            validation_loss: mse(model, x_val, y_val, eval_chunk)?,
        };
        progress(&e);
        curve.push(e);
    }
    Ok(curve)
}

/// Row-wise mean and standard deviation of an `n × f` row-major table (std floored at
/// 1e-6 so constant features normalise to zero rather than to NaN).
pub fn column_stats(rows: &[f32], features: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (rows.len() / features).max(1) as f64;
    let mut mean = vec![0f64; features];
    for r in rows.chunks(features) {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += *v as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0f64; features];
    for r in rows.chunks(features) {
        for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
            *s += (*v as f64 - m).powi(2);
        }
    }
    let std = var
        .iter()
        .map(|s| ((s / n).sqrt() as f32).max(1e-6))
        .collect();
    (mean.iter().map(|m| *m as f32).collect(), std)
}

/// Flattens the last dimension away: `(n, 1)` → `(n)`.
pub fn squeeze_last(t: &Tensor) -> Result<Tensor> {
    Ok(t.squeeze(D::Minus1)?)
}
