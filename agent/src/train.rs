//! Behaviour cloning with a contrastive image-text loss: AdamW, warm-up then
//! cosine learning-rate schedule, validation by held-out episodes,
//! checkpoints and resume.

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor};
use vlaguard_protocol::dataset::DemoDataset;

use crate::frames::FrameSet;
use crate::policy::checkpoint::LoadedPolicy;
use crate::policy::{PolicyConfig, PolicyOutput};
use crate::AgentError;

/// Optimisation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSettings {
    /// Optimizer steps.
    pub steps: u64,
    /// Samples per step.
    pub batch_size: i64,
    /// Peak learning rate (AdamW).
    pub learning_rate: f64,
    /// Final learning rate of the cosine schedule.
    pub min_learning_rate: f64,
    /// Linear warm-up steps.
    pub warmup_steps: u64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Every k-th episode is held out for validation.
    pub validation_every: u32,
    /// Weight of the contrastive image-text loss.
    pub contrastive_weight: f64,
    /// Temperature of the contrastive loss.
    pub temperature: f64,
    /// Weight of the attention-grounding loss: cross-entropy between the
    /// last decoder layer's action-query attention (mean over heads and
    /// queries) and a blob at the expert's object of interest.
    pub focus_weight: f64,
    /// Width of that blob (in visual tokens).
    pub focus_sigma: f64,
    /// Random image shift for augmentation (pixels, each way).
    pub augment_shift: i64,
    /// Validate every this many steps.
    pub eval_every: u64,
    /// Save a checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Seed for initialisation and batches.
    pub seed: i64,
    /// Decay of an exponential moving average of the weights (0: off). When
    /// on, validation and every checkpoint use the averaged weights, which
    /// smooth out the last steps' gradient noise (closed-loop behaviour is
    /// sensitive to it); the raw final weights go to `OUT/raw/`.
    pub ema_decay: f64,
}

impl Default for TrainSettings {
    fn default() -> Self {
        Self {
            steps: 6000,
            batch_size: 32,
            learning_rate: 1e-3,
            min_learning_rate: 2e-5,
            warmup_steps: 200,
            weight_decay: 0.01,
            validation_every: 10,
            contrastive_weight: 0.1,
            temperature: 0.1,
            focus_weight: 0.2,
            focus_sigma: 0.7,
            augment_shift: 2,
            eval_every: 250,
            checkpoint_every: 1000,
            seed: 0,
            ema_decay: 0.0,
        }
    }
}

/// A training configuration file: model sizes and optimisation settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Model sizes.
    pub model: PolicyConfig,
    /// Optimisation.
    pub train: TrainSettings,
}

impl TrainConfig {
    /// Reads a TOML config; errors name the file and the field.
    pub fn load(path: &Path) -> Result<Self, AgentError> {
        let cfg: Self = crate::read_toml(path)?;
        cfg.model.validate().map_err(AgentError::Config)?;
        Ok(cfg)
    }
}

/// Progress reported to the caller.
#[derive(Debug, Clone, Serialize)]
pub struct TrainProgress {
    /// Step just taken.
    pub step: u64,
    /// Its training loss.
    pub loss: f64,
    /// Latest validation loss (behaviour cloning only).
    pub val_loss: Option<f64>,
    /// Current learning rate.
    pub learning_rate: f64,
}

/// What a training run achieved.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// Steps taken in total (including resumed ones).
    pub steps: u64,
    /// Mean training loss over the last 100 steps.
    pub final_train_loss: f64,
    /// Validation behaviour-cloning loss at the end.
    pub final_val_loss: f64,
    /// Validation loss at every evaluation: (step, loss).
    pub val_curve: Vec<(u64, f64)>,
    /// Training samples and validation samples.
    pub samples: (usize, usize),
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Trainable parameters.
    pub parameters: i64,
}

/// Behaviour-cloning loss (motion MSE + gripper BCE) of an output against normalized labels.
pub fn bc_loss(out: &PolicyOutput, target: &Tensor) -> Tensor {
    let motion = out.action.narrow(1, 0, 4).mse_loss(&target.narrow(1, 0, 4), tch::Reduction::Mean);
    let grip = out.action.narrow(1, 4, 1).binary_cross_entropy_with_logits::<Tensor>(
        &target.narrow(1, 4, 1),
        None,
        None,
        tch::Reduction::Mean,
    );
    motion + grip
}

/// Behaviour-cloning loss over an action chunk: motion MSE and gripper BCE of
/// `out.action_chunk` [B, K, 5] against `target` [B, K, 5], counting only the
/// steps `mask` [B, K] marks as labelled. With K = 1 and a full mask it is [`bc_loss`].
pub fn chunk_bc_loss(out: &PolicyOutput, target: &Tensor, mask: &Tensor) -> Tensor {
    let pred = &out.action_chunk;
    let count = mask.sum(Kind::Float).clamp_min(1.0);
    let motion = (pred.narrow(2, 0, 4) - target.narrow(2, 0, 4)).square().mean_dim([2].as_slice(), false, Kind::Float);
    let grip = pred.narrow(2, 4, 1).squeeze_dim(2).binary_cross_entropy_with_logits::<Tensor>(
        &target.narrow(2, 4, 1).squeeze_dim(2),
        None,
        None,
        tch::Reduction::None,
    );
    ((motion + grip) * mask).sum(Kind::Float) / count
}

/// Symmetric InfoNCE between image and text embeddings; samples with the same
/// instruction count as positives for each other.
pub fn contrastive_loss(out: &PolicyOutput, instruction: &[usize], temperature: f64) -> Tensor {
    let b = instruction.len() as i64;
    let same: Vec<f32> =
        instruction.iter().flat_map(|a| instruction.iter().map(move |c| (a == c) as i32 as f32)).collect();
    let same = Tensor::from_slice(&same).view([b, b]);
    let targets = &same / same.sum_dim_intlist([1].as_slice(), true, Kind::Float);
    let logits = out.image_embedding.matmul(&out.text_embedding.transpose(0, 1)) / temperature;
    let i2t = -(&targets * logits.log_softmax(1, Kind::Float))
        .sum_dim_intlist([1].as_slice(), false, Kind::Float)
        .mean(Kind::Float);
    let t2i = -(&targets * logits.log_softmax(0, Kind::Float))
        .sum_dim_intlist([0].as_slice(), false, Kind::Float)
        .mean(Kind::Float);
    (i2t + t2i) / 2.0
}

/// Linear warm-up to `peak` over `warmup` steps, then cosine decay to `min` at `total`.
pub fn warmup_cosine(peak: f64, min: f64, warmup: u64, total: u64, step: u64) -> f64 {
    if step < warmup {
        return peak * (step + 1) as f64 / warmup as f64;
    }
    let t = (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64;
    min + 0.5 * (peak - min) * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
}

fn lr_at(s: &TrainSettings, step: u64) -> f64 {
    warmup_cosine(s.learning_rate, s.min_learning_rate, s.warmup_steps, s.steps, step)
}

/// Images [B, H, W, 3] u8 -> [B, 3, H, W] float in [0, 1].
pub(crate) fn prepare(images: &Tensor, shift: i64) -> Tensor {
    prepare_shifted(images, shift).0
}

/// Like [`prepare`], randomly shifted by up to `shift` pixels; also returns
/// how far the content moved (pixels, x and y).
fn prepare_shifted(images: &Tensor, shift: i64) -> (Tensor, [i64; 2]) {
    let x = images.permute([0, 3, 1, 2]).to_kind(Kind::Float) / 255.0;
    if shift == 0 {
        return (x, [0, 0]);
    }
    let (_, _, h, w) = x.size4().unwrap_or((0, 0, 0, 0));
    let padded = x.pad([shift, shift, shift, shift], "replicate", None);
    let dx = Tensor::randint(2 * shift + 1, [1], (Kind::Int64, Device::Cpu)).int64_value(&[0]);
    let dy = Tensor::randint(2 * shift + 1, [1], (Kind::Int64, Device::Cpu)).int64_value(&[0]);
    (padded.narrow(2, dy, h).narrow(3, dx, w), [shift - dx, shift - dy])
}

/// Attention-grounding loss: cross-entropy of the last decoder layer's
/// action-query attention (mean over heads and queries, [B, N]) against a
/// Gaussian blob over the token grid at `focus` ([B, 2], fractions of the
/// image side; samples with a negative focus are skipped).
pub fn focus_loss(out: &PolicyOutput, focus: &Tensor, grid: i64, sigma: f64) -> Tensor {
    let Some(last) = out.action_attention.last() else {
        return Tensor::zeros([], (Kind::Float, Device::Cpu));
    };
    let attn = last.mean_dim([1, 2].as_slice(), false, Kind::Float); // [B, N]
    let centres = (Tensor::arange(grid, (Kind::Float, Device::Cpu)) + 0.5) / grid as f64; // token centres
    let fx = focus.narrow(1, 0, 1); // [B, 1]
    let fy = focus.narrow(1, 1, 1);
    let s2 = 2.0 * (sigma / grid as f64).powi(2);
    let gx = (-(centres.unsqueeze(0) - &fx).square() / s2).exp(); // [B, G]
    let gy = (-(centres.unsqueeze(0) - &fy).square() / s2).exp();
    let blob = (gy.unsqueeze(2) * gx.unsqueeze(1)).flatten(1, -1); // [B, G*G], row-major like the tokens
    let blob = &blob / blob.sum_dim_intlist([1].as_slice(), true, Kind::Float).clamp_min(1e-12);
    let valid = fx.ge(0.0).logical_and(&fy.ge(0.0)).to_kind(Kind::Float).squeeze_dim(1); // [B]
    let ce = -(blob * (attn + 1e-8).log()).sum_dim_intlist([1].as_slice(), false, Kind::Float);
    (ce * &valid).sum(Kind::Float) / valid.sum(Kind::Float).clamp_min(1.0)
}

fn instructions_of(policy: &LoadedPolicy, ds: &DemoDataset, idx: &[usize]) -> (Tensor, Tensor) {
    let texts: Vec<&str> = idx.iter().map(|&i| ds.instructions[i].as_str()).collect();
    policy.encode_instructions(&texts)
}

/// Trains `policy` on `ds`, saving checkpoints into `out`. `start_step` > 0 resumes the schedule.
pub fn train(
    policy: &mut LoadedPolicy,
    ds: &DemoDataset,
    settings: &TrainSettings,
    out: &Path,
    start_step: u64,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainReport, AgentError> {
    if ds.image_size as i64 != policy.meta.model.image_size {
        return Err(AgentError::Config(format!(
            "dataset images are {} px, the model expects {}",
            ds.image_size, policy.meta.model.image_size
        )));
    }
    let every = settings.validation_every.max(2);
    let train_split = FrameSet::new(ds, |e| e % every != every - 1);
    let val_split = FrameSet::new(ds, |e| e % every == every - 1);
    if train_split.is_empty() {
        return Err(AgentError::Config("the dataset has no training samples".into()));
    }
    let (chunk_actions, chunk_mask) = train_split.chunk_targets(policy.meta.model.action_chunk);
    tch::manual_seed(settings.seed + start_step as i64);
    let mut opt = tch::nn::AdamW::default().wd(settings.weight_decay).build(&policy.vars, settings.learning_rate)?;
    let started = Instant::now();
    let mut recent = std::collections::VecDeque::new();
    let mut val_curve = Vec::new();
    let mut val_loss = f64::NAN;
    let parameters = policy.vars.trainable_variables().iter().map(|t| t.numel() as i64).sum();
    if !(0.0..1.0).contains(&settings.ema_decay) {
        return Err(AgentError::Config(format!("ema_decay {} must lie in [0, 1)", settings.ema_decay)));
    }
    let mut ema = (settings.ema_decay > 0.0).then(|| WeightAverage::new(policy));
    for step in start_step..settings.steps {
        let lr = lr_at(settings, step);
        opt.set_lr(lr);
        let idx = Tensor::randint(train_split.len(), [settings.batch_size], (Kind::Int64, Device::Cpu));
        let picked: Vec<i64> = Vec::<i64>::try_from(&idx).map_err(AgentError::Torch)?;
        let instr: Vec<usize> = picked.iter().map(|&i| train_split.instruction[i as usize]).collect();
        let (images, moved) = prepare_shifted(&train_split.images.index_select(0, &idx), settings.augment_shift);
        let (tokens, padding) = instructions_of(policy, ds, &instr);
        let out_t = policy.net.forward(&images, &tokens, &padding, &train_split.proprio.index_select(0, &idx));
        let side = ds.image_size as f64;
        let focus = train_split.focus.index_select(0, &idx);
        // The focus moves with the shifted content (and stays "none" when negative).
        let shifted =
            &focus + Tensor::from_slice(&[moved[0] as f32 / side as f32, moved[1] as f32 / side as f32]).view([1, 2]);
        let focus = shifted.where_self(&focus.ge(0.0), &focus);
        let loss = chunk_bc_loss(&out_t, &chunk_actions.index_select(0, &idx), &chunk_mask.index_select(0, &idx))
            + contrastive_loss(&out_t, &instr, settings.temperature) * settings.contrastive_weight
            + focus_loss(&out_t, &focus, policy.meta.model.grid(), settings.focus_sigma) * settings.focus_weight;
        opt.backward_step(&loss);
        if let Some(ema) = ema.as_mut() {
            ema.update(policy, settings.ema_decay);
        }
        let l = loss.double_value(&[]);
        recent.push_back(l);
        if recent.len() > 100 {
            recent.pop_front();
        }
        let last = step + 1 == settings.steps;
        let validating = (step + 1) % settings.eval_every == 0 || last;
        let saving = (step + 1) % settings.checkpoint_every == 0 || last;
        if validating || saving {
            policy.meta.provenance = format!("trained {} steps", step + 1);
            if saving && last && ema.is_some() {
                policy.save(&out.join("raw"))?;
            }
            let raw = ema.as_ref().map(|e| e.swap_in(policy));
            let result = (|| {
                if validating {
                    val_loss = validate(policy, ds, &val_split, settings.batch_size)?;
                    val_curve.push((step + 1, val_loss));
                }
                if saving {
                    if ema.is_some() {
                        policy.meta.provenance =
                            format!("trained {} steps, weights averaged (decay {})", step + 1, settings.ema_decay);
                    }
                    policy.save(out)?;
                }
                Ok::<(), AgentError>(())
            })();
            if let Some(raw) = raw {
                copy_into(policy, &raw);
            }
            result?;
        }
        progress(&TrainProgress {
            step: step + 1,
            loss: l,
            val_loss: val_loss.is_finite().then_some(val_loss),
            learning_rate: lr,
        });
    }
    Ok(TrainReport {
        steps: settings.steps,
        final_train_loss: recent.iter().sum::<f64>() / recent.len().max(1) as f64,
        final_val_loss: val_loss,
        val_curve,
        samples: (train_split.len() as usize, val_split.len() as usize),
        seconds: started.elapsed().as_secs_f64(),
        parameters,
    })
}

/// An exponential moving average of every variable of a policy.
struct WeightAverage {
    shadow: Vec<(String, Tensor)>,
}

/// A copy of every variable of a policy, by name.
fn snapshot(policy: &LoadedPolicy) -> Vec<(String, Tensor)> {
    tch::no_grad(|| policy.vars.variables().into_iter().map(|(n, t)| (n, t.detach().copy())).collect())
}

/// Writes named tensors into the policy's variables of those names.
fn copy_into(policy: &mut LoadedPolicy, tensors: &[(String, Tensor)]) {
    let mut vars = policy.vars.variables();
    tch::no_grad(|| {
        for (name, t) in tensors {
            if let Some(v) = vars.get_mut(name) {
                v.copy_(t);
            }
        }
    });
}

impl WeightAverage {
    fn new(policy: &LoadedPolicy) -> Self {
        Self { shadow: snapshot(policy) }
    }

    fn update(&mut self, policy: &LoadedPolicy, decay: f64) {
        let vars = policy.vars.variables();
        tch::no_grad(|| {
            for (name, avg) in self.shadow.iter_mut() {
                if let Some(v) = vars.get(name) {
                    let _ = avg.g_mul_scalar_(decay).g_add_(&(v * (1.0 - decay)));
                }
            }
        });
    }

    /// Puts the averaged weights into the policy; returns the raw ones.
    fn swap_in(&self, policy: &mut LoadedPolicy) -> Vec<(String, Tensor)> {
        let raw = snapshot(policy);
        copy_into(policy, &self.shadow);
        raw
    }
}

fn validate(policy: &LoadedPolicy, ds: &DemoDataset, split: &FrameSet, batch: i64) -> Result<f64, AgentError> {
    if split.is_empty() {
        return Ok(f64::NAN);
    }
    let mut total = 0.0;
    let mut count = 0;
    tch::no_grad(|| -> Result<(), AgentError> {
        let mut start = 0;
        while start < split.len() {
            let n = batch.min(split.len() - start);
            let images = prepare(&split.images.narrow(0, start, n), 0);
            let instr = &split.instruction[start as usize..(start + n) as usize];
            let (tokens, padding) = instructions_of(policy, ds, instr);
            let out = policy.net.forward(&images, &tokens, &padding, &split.proprio.narrow(0, start, n));
            total += bc_loss(&out, &split.actions.narrow(0, start, n)).double_value(&[]) * n as f64;
            count += n;
            start += n;
        }
        Ok(())
    })?;
    Ok(total / count as f64)
}
