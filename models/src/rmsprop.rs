//! RMSProp, the optimiser the paper's DQN trains with (candle-nn ships SGD and AdamW only).
//!
//! PyTorch's formulation: `v ← α·v + (1 − α)·g²`, `θ ← θ − lr·g / (√v + ε)`, with the
//! running average `v` per variable, starting at zero.

use candle_core::{Result, Tensor, Var};
use candle_nn::Optimizer;

/// RMSProp hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RmsPropConfig {
    /// Learning rate (default 2.5e-4).
    pub lr: f64,
    /// Smoothing constant of the squared-gradient average (default 0.95).
    pub alpha: f64,
    /// Added to the denominator (default 1e-6).
    pub eps: f64,
}

impl Default for RmsPropConfig {
    fn default() -> Self {
        RmsPropConfig {
            lr: 2.5e-4,
            alpha: 0.95,
            eps: 1e-6,
        }
    }
}

/// The optimiser: variables and their squared-gradient averages.
#[derive(Debug)]
pub struct RmsProp {
    vars: Vec<(Var, Tensor)>,
    config: RmsPropConfig,
}

impl RmsProp {
    /// The squared-gradient average of `var` (the state a resumed training needs).
    pub fn state_of(&self, var: &Var) -> Option<&Tensor> {
        let id = var.as_tensor().id();
        self.vars
            .iter()
            .find(|(v, _)| v.as_tensor().id() == id)
            .map(|(_, sq)| sq)
    }

    /// Replaces the squared-gradient average of `var`; false if it is not optimised here.
    pub fn set_state_of(&mut self, var: &Var, sq: Tensor) -> bool {
        let id = var.as_tensor().id();
        match self.vars.iter_mut().find(|(v, _)| v.as_tensor().id() == id) {
            Some((_, s)) => {
                *s = sq;
                true
            }
            None => false,
        }
    }
}

impl Optimizer for RmsProp {
    type Config = RmsPropConfig;

    fn new(vars: Vec<Var>, config: RmsPropConfig) -> Result<Self> {
        let vars = vars
            .into_iter()
            .filter(|v| v.dtype().is_float())
            .map(|v| {
                let sq = v.zeros_like()?;
                Ok((v, sq))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(RmsProp { vars, config })
    }

    fn step(&mut self, grads: &candle_core::backprop::GradStore) -> Result<()> {
        let RmsPropConfig { lr, alpha, eps } = self.config;
        for (var, sq) in &mut self.vars {
            let Some(g) = grads.get(var) else { continue };
            let next = ((&*sq * alpha)? + (g.sqr()? * (1.0 - alpha))?)?;
            let update = (g / (next.sqrt()? + eps)?)?;
            var.set(&var.sub(&(update * lr)?)?)?;
            *sq = next;
        }
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        self.config.lr
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.config.lr = lr;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn first_step_moves_each_weight_by_lr_over_sqrt_one_minus_alpha() {
        // With v = 0, the first step is lr·g / (√((1−α)·g²) + ε) ≈ lr / √(1−α) · sign(g).
        let w = Var::from_vec(vec![1.0f32, -2.0], 2, &Device::Cpu).unwrap();
        let mut opt = RmsProp::new(
            vec![w.clone()],
            RmsPropConfig {
                lr: 0.01,
                alpha: 0.75,
                eps: 0.0,
            },
        )
        .unwrap();
        // loss = sum(w²): g = 2w.
        let loss = w.as_tensor().sqr().unwrap().sum_all().unwrap();
        opt.backward_step(&loss).unwrap();
        let got = w.as_tensor().to_vec1::<f32>().unwrap();
        assert!((got[0] - (1.0 - 0.02)).abs() < 1e-6, "{got:?}");
        assert!((got[1] - (-2.0 + 0.02)).abs() < 1e-6, "{got:?}");
    }

    #[test]
    fn minimises_a_quadratic() {
        let w = Var::from_vec(vec![3.0f32, -1.5, 0.7], 3, &Device::Cpu).unwrap();
        let mut opt = RmsProp::new(
            vec![w.clone()],
            RmsPropConfig {
                lr: 0.05,
                ..Default::default()
            },
        )
        .unwrap();
        for _ in 0..400 {
            let loss = w.as_tensor().sqr().unwrap().sum_all().unwrap();
            opt.backward_step(&loss).unwrap();
        }
        let got = w.as_tensor().to_vec1::<f32>().unwrap();
        assert!(got.iter().all(|x| x.abs() < 0.1), "{got:?}");
    }
}
