//! The VLA-style policy: visual tokens from image patches, a language
//! encoder, text-to-visual fusion, and a few action-query tokens that
//! cross-attend to the visual tokens to produce the action.
//!
//! Every visual cue reaching the action passes through the action queries'
//! cross-attention: that is the pathway VASA hijacks and APFT protects.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::attention::{Attention, EncoderLayer, Mlp};
use super::config::PolicyConfig;

/// Variable-store prefix of the visual encoder (the only part APFT tunes).
pub const VISION_PREFIX: &str = "vision";

/// One action-decoder layer: the queries attend to themselves and the
/// instruction's tokens (so each query can read the words that say what to
/// look for), then cross-attend to the visual tokens, then an MLP.
#[derive(Debug)]
struct DecoderLayer {
    ln1: nn::LayerNorm,
    self_attn: Attention,
    ln2: nn::LayerNorm,
    cross: Attention,
    ln3: nn::LayerNorm,
    mlp: Mlp,
}

/// Everything one forward pass produces.
#[derive(Debug)]
pub struct PolicyOutput {
    /// [B, 5]: end-effector delta (3) and yaw delta (1), normalized, and the gripper-close logit.
    pub action: Tensor,
    /// [B, K, 5]: this tick's action and the next K - 1 (K = `action_chunk`; `action` is the first).
    pub action_chunk: Tensor,
    /// [B, N, D]: patch-level visual features (the encoder's output).
    pub visual: Tensor,
    /// [B, E]: image embedding in the joint space (unit norm).
    pub image_embedding: Tensor,
    /// [B, E]: instruction embedding in the joint space (unit norm).
    pub text_embedding: Tensor,
    /// Per decoder layer, [B, H, Q, N]: action-query -> visual attention.
    pub action_attention: Vec<Tensor>,
    /// [B, H, L, N]: text -> visual attention of the fusion step.
    pub text_attention: Tensor,
}

impl PolicyOutput {
    /// The batch `times` over, in order (the output of a batch stacked on
    /// itself, without running the network again).
    pub fn repeated(&self, times: usize) -> Self {
        let rep = |t: &Tensor| Tensor::cat(&vec![t; times], 0);
        Self {
            action: rep(&self.action),
            action_chunk: rep(&self.action_chunk),
            visual: rep(&self.visual),
            image_embedding: rep(&self.image_embedding),
            text_embedding: rep(&self.text_embedding),
            action_attention: self.action_attention.iter().map(rep).collect(),
            text_attention: rep(&self.text_attention),
        }
    }
}

/// The policy network.
#[derive(Debug)]
pub struct VlaPolicy {
    cfg: PolicyConfig,
    stem: Vec<nn::Conv2D>,
    patch_embed: nn::Conv2D,
    vis_pos: Tensor,
    vision: Vec<EncoderLayer>,
    vis_ln: nn::LayerNorm,
    word_embed: nn::Embedding,
    text_pos: Tensor,
    text: Vec<EncoderLayer>,
    text_ln: nn::LayerNorm,
    fusion_ln: nn::LayerNorm,
    fusion: Attention,
    queries: Tensor,
    text_to_query: nn::Linear,
    proprio_in: nn::Linear,
    decoder: Vec<DecoderLayer>,
    dec_ln: nn::LayerNorm,
    head: Mlp,
    head_out: nn::Linear,
    img_proj: nn::Linear,
    txt_proj: nn::Linear,
}

impl VlaPolicy {
    /// Builds the network's variables under `root`.
    pub fn new(root: &nn::Path, cfg: &PolicyConfig, vocab_size: i64) -> Self {
        let (d, h, r) = (cfg.dim, cfg.heads, cfg.mlp_ratio);
        let v = root / VISION_PREFIX;
        let t = root / "language";
        let a = root / "action";
        let init = nn::Init::Randn { mean: 0.0, stdev: 0.02 };
        let ln = |p: nn::Path| nn::layer_norm(p, vec![d], Default::default());
        // Convolutional stem: stride-2 3x3 convolutions down to half a patch,
        // then a 2x2 stride-2 projection to tokens (or one linear patch projection).
        let c = cfg.stem_channels;
        let halvings = if c > 0 { cfg.patch_size.trailing_zeros() as i64 - 1 } else { 0 };
        let stem: Vec<nn::Conv2D> = (0..halvings)
            .map(|i| {
                let conv = nn::ConvConfig { stride: 2, padding: 1, ..Default::default() };
                nn::conv2d(&v / format!("stem{i}"), if i == 0 { 3 } else { c }, c, 3, conv)
            })
            .collect();
        let (embed_in, embed_k) = if c > 0 { (if halvings > 0 { c } else { 3 }, 2) } else { (3, cfg.patch_size) };
        Self {
            cfg: cfg.clone(),
            stem,
            patch_embed: nn::conv2d(
                &v / "patch_embed",
                embed_in,
                d,
                embed_k,
                nn::ConvConfig { stride: embed_k, ..Default::default() },
            ),
            vis_pos: v.var("pos", &[1, cfg.visual_tokens(), d], init),
            vision: (0..cfg.vision_layers).map(|i| EncoderLayer::new(&v / format!("layer{i}"), d, h, r)).collect(),
            vis_ln: ln(&v / "ln"),
            word_embed: nn::embedding(&t / "embed", vocab_size, d, Default::default()),
            text_pos: t.var("pos", &[1, cfg.max_words, d], init),
            text: (0..cfg.text_layers).map(|i| EncoderLayer::new(&t / format!("layer{i}"), d, h, r)).collect(),
            text_ln: ln(&t / "ln"),
            fusion_ln: ln(&t / "fusion_ln"),
            fusion: Attention::new(&t / "fusion", d, h),
            queries: a.var("queries", &[1, cfg.action_queries, d], init),
            text_to_query: nn::linear(&a / "text_to_query", d, d, Default::default()),
            proprio_in: nn::linear(&a / "proprio_in", cfg.proprio_dim, d, Default::default()),
            decoder: (0..cfg.decoder_layers)
                .map(|i| {
                    let p = &a / format!("layer{i}");
                    DecoderLayer {
                        ln1: ln(&p / "ln1"),
                        self_attn: Attention::new(&p / "self_attn", d, h),
                        ln2: ln(&p / "ln2"),
                        cross: Attention::new(&p / "cross", d, h),
                        ln3: ln(&p / "ln3"),
                        mlp: Mlp::new(&p / "mlp", d, r),
                    }
                })
                .collect(),
            dec_ln: ln(&a / "ln"),
            head: Mlp::new(&a / "head", d, r),
            head_out: nn::linear(&a / "head_out", d, 5 * cfg.action_chunk, Default::default()),
            img_proj: nn::linear(root / "heads" / "image", d, cfg.embed_dim, Default::default()),
            txt_proj: nn::linear(root / "heads" / "text", d, cfg.embed_dim, Default::default()),
        }
    }

    /// The sizes this network was built with.
    pub fn config(&self) -> &PolicyConfig {
        &self.cfg
    }

    /// Patch-level visual features [B, N, D] of images [B, 3, H, W] in [0, 1].
    pub fn encode_visual(&self, images: &Tensor) -> Tensor {
        let mut x = (images - 0.5) / 0.25;
        for conv in &self.stem {
            x = conv.forward(&x).gelu("none");
        }
        let x = self.patch_embed.forward(&x);
        let mut x = x.flatten(2, -1).transpose(1, 2) + &self.vis_pos;
        for layer in &self.vision {
            x = layer.forward(&x, None);
        }
        self.vis_ln.forward(&x)
    }

    /// Runs the policy. `tokens` [B, L] (L = max_words), `padding` [B, L]
    /// (true where there is no word), `proprio` [B, P].
    pub fn forward(&self, images: &Tensor, tokens: &Tensor, padding: &Tensor, proprio: &Tensor) -> PolicyOutput {
        let visual = self.encode_visual(images);
        self.forward_from_visual(visual, tokens, padding, proprio)
    }

    /// The rest of the forward pass, from visual features.
    pub fn forward_from_visual(
        &self,
        visual: Tensor,
        tokens: &Tensor,
        padding: &Tensor,
        proprio: &Tensor,
    ) -> PolicyOutput {
        // Language.
        let mut t = self.word_embed.forward(tokens) + &self.text_pos;
        for layer in &self.text {
            t = layer.forward(&t, Some(padding));
        }
        let t = self.text_ln.forward(&t);
        // Fusion: text tokens look at the image.
        let (fused, text_attention) = self.fusion.forward(&self.fusion_ln.forward(&t), &visual, None);
        let t = &t + fused;
        let keep = padding.logical_not().to_kind(Kind::Float).unsqueeze(-1);
        let count = keep.sum_dim_intlist([1].as_slice(), false, Kind::Float).clamp_min(1.0);
        let pooled_text = (&t * &keep).sum_dim_intlist([1].as_slice(), false, Kind::Float) / &count;
        // Action queries, conditioned on the instruction and the body state.
        let cond = self.text_to_query.forward(&pooled_text) + self.proprio_in.forward(proprio);
        let mut q = &self.queries + cond.unsqueeze(1);
        let mut action_attention = Vec::with_capacity(self.decoder.len());
        let queries = q.size()[1];
        let no_padding = Tensor::zeros([padding.size()[0], queries], (Kind::Bool, padding.device()));
        let context_padding = Tensor::cat(&[no_padding, padding.shallow_clone()], 1);
        for layer in &self.decoder {
            let h = layer.ln1.forward(&q);
            let context = Tensor::cat(&[&h, &t], 1);
            q = &q + layer.self_attn.forward(&h, &context, Some(&context_padding)).0;
            let (cross, w) = layer.cross.forward(&layer.ln2.forward(&q), &visual, None);
            q = &q + cross;
            q = &q + layer.mlp.forward(&layer.ln3.forward(&q));
            action_attention.push(w);
        }
        let pooled_q = self.dec_ln.forward(&q).mean_dim([1].as_slice(), false, Kind::Float);
        let action_chunk =
            self.head_out.forward(&(self.head.forward(&pooled_q) + &pooled_q)).view([-1, self.cfg.action_chunk, 5]);
        let action = action_chunk.select(1, 0);
        let image_embedding = unit(&self.img_proj.forward(&visual.mean_dim([1].as_slice(), false, Kind::Float)));
        let text_embedding = unit(&self.txt_proj.forward(&pooled_text));
        PolicyOutput { action, action_chunk, visual, image_embedding, text_embedding, action_attention, text_attention }
    }
}

fn unit(x: &Tensor) -> Tensor {
    x / x.norm_scalaropt_dim(2.0, [-1].as_slice(), true).clamp_min(1e-6)
}
