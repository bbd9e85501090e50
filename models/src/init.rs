//! Seeded weight initialisation.
//!
//! candle-nn's initialisers draw from the thread's unseeded generator, so two trainings
//! with the same seed would start from different weights. After a model is built on a
//! fresh [`VarMap`], [`seeded`] overwrites every variable, in name order, from one ChaCha
//! stream: biases start at zero, weights uniform in ±sqrt(3 / fan_in) (LeCun uniform,
//! fan_in = every dimension but the first).

use crate::Result;
use candle_core::Tensor;
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Re-initialises every variable of `varmap` from `seed`.
pub fn seeded(varmap: &VarMap, seed: u64) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().expect("varmap lock poisoned");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let values: Vec<f32> = if name.ends_with("bias") || dims.len() < 2 {
            vec![0.0; n]
        } else {
            let fan_in: usize = dims[1..].iter().product();
            let bound = (3.0 / fan_in as f32).sqrt();
            (0..n).map(|_| rng.random_range(-bound..bound)).collect()
        };
        var.set(&Tensor::from_vec(values, dims.as_slice(), var.device())?)?;
    }
    Ok(())
}
