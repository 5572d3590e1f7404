//! Multi-head attention that can hand back its weights. The weights are
//! computed on every call (they are part of the computation); asking for them
//! only keeps them, so requesting attention never changes the output.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// Multi-head attention with separate query and key/value inputs.
#[derive(Debug)]
pub struct Attention {
    q: nn::Linear,
    k: nn::Linear,
    v: nn::Linear,
    o: nn::Linear,
    heads: i64,
}

impl Attention {
    /// Attention of width `dim` with `heads` heads.
    pub fn new(p: nn::Path, dim: i64, heads: i64) -> Self {
        let c = Default::default();
        Self {
            q: nn::linear(&p / "q", dim, dim, c),
            k: nn::linear(&p / "k", dim, dim, c),
            v: nn::linear(&p / "v", dim, dim, c),
            o: nn::linear(&p / "o", dim, dim, c),
            heads,
        }
    }

    fn split(&self, x: &Tensor) -> Tensor {
        let (b, l, d) = x.size3().unwrap_or((0, 0, 0));
        x.view([b, l, self.heads, d / self.heads]).transpose(1, 2)
    }

    /// `queries` [B, Lq, D] attend to `keys` [B, Lk, D]; `key_padding`
    /// [B, Lk] (true = ignore) is optional. Returns the output [B, Lq, D] and
    /// the weights [B, H, Lq, Lk] (each row sums to one).
    pub fn forward(&self, queries: &Tensor, keys: &Tensor, key_padding: Option<&Tensor>) -> (Tensor, Tensor) {
        let (b, lq, d) = queries.size3().unwrap_or((0, 0, 0));
        let q = self.split(&self.q.forward(queries));
        let k = self.split(&self.k.forward(keys));
        let v = self.split(&self.v.forward(keys));
        let scale = ((d / self.heads) as f64).sqrt();
        let mut logits = q.matmul(&k.transpose(-2, -1)) / scale;
        if let Some(mask) = key_padding {
            logits = logits.masked_fill(&mask.unsqueeze(1).unsqueeze(1), f64::NEG_INFINITY);
        }
        let weights = logits.softmax(-1, Kind::Float);
        let out = weights.matmul(&v).transpose(1, 2).contiguous().view([b, lq, d]);
        (self.o.forward(&out), weights)
    }
}

/// A two-layer MLP with GELU.
#[derive(Debug)]
pub struct Mlp {
    a: nn::Linear,
    b: nn::Linear,
}

impl Mlp {
    /// `dim` -> `dim * ratio` -> `dim`.
    pub fn new(p: nn::Path, dim: i64, ratio: i64) -> Self {
        Self {
            a: nn::linear(&p / "a", dim, dim * ratio, Default::default()),
            b: nn::linear(&p / "b", dim * ratio, dim, Default::default()),
        }
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Tensor {
        self.b.forward(&self.a.forward(x).gelu("none"))
    }
}

/// Pre-norm transformer encoder layer (self-attention + MLP).
#[derive(Debug)]
pub struct EncoderLayer {
    ln1: nn::LayerNorm,
    attn: Attention,
    ln2: nn::LayerNorm,
    mlp: Mlp,
}

impl EncoderLayer {
    /// A layer of width `dim`.
    pub fn new(p: nn::Path, dim: i64, heads: i64, ratio: i64) -> Self {
        Self {
            ln1: nn::layer_norm(&p / "ln1", vec![dim], Default::default()),
            attn: Attention::new(&p / "attn", dim, heads),
            ln2: nn::layer_norm(&p / "ln2", vec![dim], Default::default()),
            mlp: Mlp::new(&p / "mlp", dim, ratio),
        }
    }

    /// Applies the layer; `padding` masks keys.
    pub fn forward(&self, x: &Tensor, padding: Option<&Tensor>) -> Tensor {
        let h = self.ln1.forward(x);
        let x = x + self.attn.forward(&h, &h, padding).0;
        &x + self.mlp.forward(&self.ln2.forward(&x))
    }
}
