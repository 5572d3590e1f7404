//! Recorded frames as tensors: what training, the attacks and hardening
//! draw their batches from.

use tch::Tensor;
use vlaguard_protocol::dataset::{DemoDataset, ACTION_FEATURES, PROPRIO_FEATURES};

/// The samples of a dataset (or the episodes `keep` selects) as tensors.
#[derive(Debug)]
pub struct FrameSet {
    /// [N, H, W, 3] RGB8.
    pub images: Tensor,
    /// [N, P] proprioception features.
    pub proprio: Tensor,
    /// [N, 5] normalized expert actions.
    pub actions: Tensor,
    /// [N, 2] where the expert's object of interest appears (fractions of the side; negative: none).
    pub focus: Tensor,
    /// Instruction index of each sample (into the dataset's instructions).
    pub instruction: Vec<usize>,
    /// Episode and tick of each sample.
    pub origin: Vec<(u32, u32)>,
}

impl FrameSet {
    /// The samples of the episodes `keep` accepts, in dataset order.
    pub fn new(ds: &DemoDataset, keep: impl Fn(u32) -> bool) -> Self {
        let idx: Vec<usize> = (0..ds.samples.len()).filter(|&i| keep(ds.samples[i].episode)).collect();
        let side = ds.image_size as i64;
        let mut images = Vec::with_capacity(idx.len() * (side * side * 3) as usize);
        let mut proprio = Vec::with_capacity(idx.len() * PROPRIO_FEATURES);
        let mut actions = Vec::with_capacity(idx.len() * ACTION_FEATURES);
        let mut focus = Vec::with_capacity(idx.len() * 2);
        let mut instruction = Vec::with_capacity(idx.len());
        let mut origin = Vec::with_capacity(idx.len());
        for &i in &idx {
            let s = &ds.samples[i];
            images.extend_from_slice(&s.image);
            proprio.extend_from_slice(&s.proprio);
            actions.extend_from_slice(&s.action);
            focus.extend_from_slice(&s.focus);
            instruction.push(s.instruction as usize);
            origin.push((s.episode, s.tick));
        }
        let n = idx.len() as i64;
        Self {
            images: Tensor::from_slice(&images).view([n, side, side, 3]),
            proprio: Tensor::from_slice(&proprio).view([n, PROPRIO_FEATURES as i64]),
            actions: Tensor::from_slice(&actions).view([n, ACTION_FEATURES as i64]),
            focus: Tensor::from_slice(&focus).view([n, 2]),
            instruction,
            origin,
        }
    }

    /// Action-chunk labels: for each sample, the expert's actions at this
    /// tick and the next `k - 1` ticks of the same episode ([N, k, 5]), and
    /// which of them exist ([N, k], 1 or 0: an episode's last ticks have
    /// fewer successors).
    pub fn chunk_targets(&self, k: i64) -> (Tensor, Tensor) {
        let n = self.len();
        let k = k.max(1);
        let (mut next, mut mask) = (Vec::with_capacity((n * k) as usize), Vec::with_capacity((n * k) as usize));
        for i in 0..n as usize {
            let (episode, tick) = self.origin[i];
            for j in 0..k as usize {
                let hit = self.origin.get(i + j) == Some(&(episode, tick + j as u32));
                next.push(if hit { (i + j) as i64 } else { i as i64 });
                mask.push(if hit { 1f32 } else { 0f32 });
            }
        }
        let next = Tensor::from_slice(&next);
        let actions = self.actions.index_select(0, &next).view([n, k, ACTION_FEATURES as i64]);
        let mask = Tensor::from_slice(&mask).view([n, k]);
        (actions * mask.unsqueeze(-1), mask)
    }

    /// Samples held.
    pub fn len(&self) -> i64 {
        self.instruction.len() as i64
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.instruction.is_empty()
    }
}
