//! A smoke test of libtorch: a tiny convolutional regressor fitted for a few
//! AdamW steps on a fixed random batch, so forward, backward and the
//! optimizer all run for real.

use std::time::Instant;

use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::AgentError;

/// What the smoke run measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TorchSmoke {
    /// Optimizer steps taken.
    pub steps: usize,
    /// Loss before the first step.
    pub initial_loss: f64,
    /// Loss after the last step.
    pub final_loss: f64,
    /// Milliseconds per forward+backward+step.
    pub step_ms: f64,
    /// Trainable parameters.
    pub parameters: i64,
    /// Whether the input image received a gradient (patch attacks need it).
    pub input_gradient: bool,
}

/// Fits a tiny model to a fixed random batch of 64x64 images for `steps` steps.
pub fn torch_smoke(steps: usize, seed: i64) -> Result<TorchSmoke, AgentError> {
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    let model = nn::seq()
        .add(nn::conv2d(&root / "c1", 3, 8, 4, nn::ConvConfig { stride: 4, ..Default::default() }))
        .add_fn(|x| x.relu())
        .add_fn(|x| x.flatten(1, -1))
        .add(nn::linear(&root / "head", 8 * 16 * 16, 4, Default::default()));
    let images = Tensor::rand([16, 3, 64, 64], (Kind::Float, Device::Cpu));
    let targets = Tensor::randn([16, 4], (Kind::Float, Device::Cpu));
    let mut opt = nn::AdamW::default().build(&vs, 3e-3)?;
    let loss_of = |m: &nn::Sequential| m.forward(&images).mse_loss(&targets, tch::Reduction::Mean);
    let initial_loss = tch::no_grad(|| loss_of(&model)).double_value(&[]);
    let start = Instant::now();
    for _ in 0..steps {
        let loss = loss_of(&model);
        opt.backward_step(&loss);
    }
    let step_ms = start.elapsed().as_secs_f64() * 1e3 / steps.max(1) as f64;
    let final_loss = tch::no_grad(|| loss_of(&model)).double_value(&[]);

    let input = images.shallow_clone().set_requires_grad(true);
    model.forward(&input).sum(Kind::Float).backward();
    let input_gradient = input.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0;
    let parameters = vs.trainable_variables().iter().map(|t| t.numel() as i64).sum();
    Ok(TorchSmoke { steps, initial_loss, final_loss, step_ms, parameters, input_gradient })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_few_steps_lower_the_loss_and_reach_the_input() {
        let r = torch_smoke(30, 0).unwrap();
        assert!(r.final_loss < r.initial_loss * 0.9, "{r:?}");
        assert!(r.input_gradient);
        assert_eq!(r.parameters, (3 * 8 * 16 + 8) + (8 * 16 * 16 * 4 + 4));
    }
}
