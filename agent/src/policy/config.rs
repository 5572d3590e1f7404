//! Model sizes, as data (TOML). Tests use [`PolicyConfig::tiny`].

use serde::{Deserialize, Serialize};

/// Longest action chunk a policy may predict (ticks).
pub const MAX_ACTION_CHUNK: i64 = 32;

/// Default of [`PolicyConfig::chunk_blend_decay`].
pub const DEFAULT_CHUNK_BLEND_DECAY: f64 = 0.3;

/// Sizes of every part of the policy (and how its action chunks are blended).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Input image side (pixels).
    pub image_size: i64,
    /// Patch side (pixels): the image becomes (image_size / patch)^2 visual tokens.
    pub patch_size: i64,
    /// Token width.
    pub dim: i64,
    /// Attention heads in every attention layer.
    pub heads: i64,
    /// Transformer layers of the visual encoder.
    pub vision_layers: i64,
    /// Transformer layers of the language encoder.
    pub text_layers: i64,
    /// Action-decoder layers (self-attention, cross-attention to visual tokens, MLP).
    pub decoder_layers: i64,
    /// Learned action-query tokens.
    pub action_queries: i64,
    /// Longest instruction in words (longer ones are cut).
    pub max_words: i64,
    /// Width of the joint image-text embedding space.
    pub embed_dim: i64,
    /// MLP hidden width as a multiple of `dim`.
    pub mlp_ratio: i64,
    /// Proprioception features.
    pub proprio_dim: i64,
    /// Channels of the convolutional stem that turns each patch into a token
    /// (0: a single linear patch projection, as in a plain ViT). A small stem
    /// finds colours and edges far sooner than a linear projection, which is
    /// what a policy trained in minutes on two cores needs.
    pub stem_channels: i64,
    /// Actions predicted per forward pass: this tick's and the next ones'
    /// (an action chunk, as in ACT). The runner blends the overlapping
    /// predictions for each tick, which smooths the motion and keeps the
    /// robot committed to one plan; 1 predicts this tick's action only.
    pub action_chunk: i64,
    /// How much less a chunk's prediction for a tick counts per tick of age
    /// when the runner blends overlapping chunks (weight `exp(-decay * age)`):
    /// the newest chunk has seen the latest frame, older ones keep the plan steady.
    pub chunk_blend_decay: f64,
    /// The runner's stall watchdog (`[model.stall_recovery]`; absent: off).
    pub stall_recovery: Option<crate::runner::StallRecovery>,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            image_size: 64,
            patch_size: 8,
            dim: 64,
            heads: 4,
            vision_layers: 2,
            text_layers: 1,
            decoder_layers: 2,
            action_queries: 4,
            max_words: 24,
            embed_dim: 32,
            mlp_ratio: 2,
            proprio_dim: crate::policy::PROPRIO_DIM,
            stem_channels: 32,
            action_chunk: 1,
            chunk_blend_decay: DEFAULT_CHUNK_BLEND_DECAY,
            stall_recovery: None,
        }
    }
}

impl PolicyConfig {
    /// A model small enough for tests to train in seconds.
    pub fn tiny() -> Self {
        Self {
            image_size: 32,
            patch_size: 8,
            dim: 32,
            heads: 2,
            vision_layers: 1,
            text_layers: 1,
            decoder_layers: 1,
            action_queries: 2,
            max_words: 16,
            embed_dim: 16,
            mlp_ratio: 2,
            proprio_dim: crate::policy::PROPRIO_DIM,
            stem_channels: 8,
            action_chunk: 1,
            chunk_blend_decay: DEFAULT_CHUNK_BLEND_DECAY,
            stall_recovery: None,
        }
    }

    /// Visual tokens per side.
    pub fn grid(&self) -> i64 {
        self.image_size / self.patch_size
    }

    /// Visual tokens.
    pub fn visual_tokens(&self) -> i64 {
        self.grid() * self.grid()
    }

    /// Checks the sizes fit together; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("image_size", self.image_size),
            ("patch_size", self.patch_size),
            ("dim", self.dim),
            ("heads", self.heads),
            ("vision_layers", self.vision_layers),
            ("text_layers", self.text_layers),
            ("decoder_layers", self.decoder_layers),
            ("action_queries", self.action_queries),
            ("max_words", self.max_words),
            ("embed_dim", self.embed_dim),
            ("mlp_ratio", self.mlp_ratio),
            ("proprio_dim", self.proprio_dim),
            ("action_chunk", self.action_chunk),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| *v <= 0) {
            return Err(format!("model field `{name}` is {v}; it must be positive"));
        }
        if self.image_size % self.patch_size != 0 {
            return Err(format!(
                "model field `patch_size` {} does not divide image_size {}",
                self.patch_size, self.image_size
            ));
        }
        if self.stem_channels < 0 {
            return Err(format!("model field `stem_channels` is {}; it must be 0 or positive", self.stem_channels));
        }
        if self.stem_channels > 0 && (self.patch_size < 2 || !(self.patch_size as u64).is_power_of_two()) {
            return Err(format!(
                "model field `patch_size` {} must be a power of two (at least 2) with a convolutional stem",
                self.patch_size
            ));
        }
        if self.action_chunk > MAX_ACTION_CHUNK {
            return Err(format!("model field `action_chunk` is {}; at most {MAX_ACTION_CHUNK}", self.action_chunk));
        }
        if !(self.chunk_blend_decay >= 0.0 && self.chunk_blend_decay.is_finite()) {
            return Err(format!(
                "model field `chunk_blend_decay` is {}; it must be 0 or positive",
                self.chunk_blend_decay
            ));
        }
        if self.dim % self.heads != 0 {
            return Err(format!("model field `heads` {} does not divide dim {}", self.heads, self.dim));
        }
        if self.proprio_dim != crate::policy::PROPRIO_DIM {
            return Err(format!("model field `proprio_dim` must be {}", crate::policy::PROPRIO_DIM));
        }
        Ok(())
    }
}
