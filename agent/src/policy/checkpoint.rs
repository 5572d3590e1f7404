//! A policy on disk: `policy.toml` (model sizes, vocabulary, provenance) and
//! `weights.safetensors` (the tch variable store).

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

use super::{PolicyConfig, Tokenizer, VlaPolicy};
use crate::AgentError;

const META: &str = "policy.toml";
const WEIGHTS: &str = "weights.safetensors";

/// What `policy.toml` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    /// Model sizes.
    pub model: PolicyConfig,
    /// Vocabulary, in id order (ids 2..).
    pub vocabulary: Vec<String>,
    /// How the weights were made (command, steps, ...), free text.
    #[serde(default)]
    pub provenance: String,
}

impl CheckpointMeta {
    /// Where a checkpoint folder keeps it.
    pub fn file(dir: &Path) -> std::path::PathBuf {
        dir.join(META)
    }

    /// Reads a checkpoint folder's sizes and vocabulary without its weights
    /// (a fleet file checks its cameras against them before any node starts).
    pub fn load(dir: &Path) -> Result<Self, AgentError> {
        let meta_path = Self::file(dir);
        let text = std::fs::read_to_string(&meta_path)
            .map_err(|e| AgentError::Checkpoint(format!("reading {}: {e}", meta_path.display())))?;
        toml::from_str(&text).map_err(|e| AgentError::Checkpoint(format!("{}: {e}", meta_path.display())))
    }
}

/// The SHA-256 (hex) of a checkpoint folder's `policy.toml` and
/// `weights.safetensors`, in that order: what a fleet file pins its policy
/// by, so a verifier re-runs exactly the policy the agents run.
pub fn checkpoint_sha256(dir: &Path) -> Result<String, AgentError> {
    use sha2::Digest;
    let mut hash = sha2::Sha256::new();
    for name in [META, WEIGHTS] {
        let path = dir.join(name);
        let bytes =
            std::fs::read(&path).map_err(|e| AgentError::Checkpoint(format!("reading {}: {e}", path.display())))?;
        hash.update((bytes.len() as u64).to_le_bytes());
        hash.update(&bytes);
    }
    Ok(hex::encode(hash.finalize()))
}

/// What [`LoadedPolicy::init_from`] carried over.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WeightTransfer {
    /// Variables copied as they were.
    pub copied: usize,
    /// Variables filled by repeating a smaller source variable.
    pub repeated: Vec<String>,
    /// Position embeddings of a square token grid resized to another grid.
    pub resized: Vec<String>,
    /// Variables left freshly initialised (absent from the source or of another shape).
    pub fresh: Vec<String>,
}

/// The visual tokens' position embeddings (one per cell of the token grid).
const VISUAL_POSITIONS: &str = "vision.pos";

/// The side and width of a [1, side * side, width] token-grid variable.
fn square_grid(shape: &[i64]) -> Option<(i64, i64)> {
    let [1, n, d] = shape else { return None };
    let side = (*n as f64).sqrt().round() as i64;
    (side * side == *n && side > 1).then_some((side, *d))
}

/// A loaded policy, ready to act.
pub struct LoadedPolicy {
    /// Variables (trainable unless frozen).
    pub vars: nn::VarStore,
    /// The network.
    pub net: VlaPolicy,
    /// The tokenizer.
    pub tokenizer: Tokenizer,
    /// Metadata.
    pub meta: CheckpointMeta,
}

impl LoadedPolicy {
    /// A freshly initialised policy (seeded) over `vocabulary`.
    pub fn fresh(model: PolicyConfig, vocabulary: Vec<String>, seed: i64) -> Result<Self, AgentError> {
        model.validate().map_err(AgentError::Config)?;
        tch::manual_seed(seed);
        let vars = nn::VarStore::new(Device::Cpu);
        let tokenizer = Tokenizer::new(&vocabulary);
        let net = VlaPolicy::new(&vars.root(), &model, tokenizer.vocab_size());
        Ok(Self { vars, net, tokenizer, meta: CheckpointMeta { model, vocabulary, provenance: String::new() } })
    }

    /// Loads a checkpoint folder.
    pub fn load(dir: &Path) -> Result<Self, AgentError> {
        let meta = CheckpointMeta::load(dir)?;
        let mut p = Self::fresh(meta.model.clone(), meta.vocabulary.clone(), 0)?;
        p.meta = meta;
        let weights = dir.join(WEIGHTS);
        p.vars.load(&weights).map_err(|e| AgentError::Checkpoint(format!("loading {}: {e}", weights.display())))?;
        Ok(p)
    }

    /// An independent copy (its own variables), e.g. a mix's starting point.
    pub fn duplicate(&self) -> Result<Self, AgentError> {
        let mut p = Self::fresh(self.meta.model.clone(), self.meta.vocabulary.clone(), 0)?;
        p.meta = self.meta.clone();
        p.vars.copy(&self.vars)?;
        Ok(p)
    }

    /// Starts from another checkpoint's weights (fine-tuning a changed
    /// architecture): every variable with the same name and shape is copied;
    /// one whose first dimension is a whole multiple of the source's (a
    /// longer action chunk's head) is filled with the source repeated, so
    /// each chunk step starts as the one-step policy; position embeddings
    /// of a square token grid of another size (another image size) are
    /// resized bilinearly; the rest stay fresh.
    pub fn init_from(&mut self, dir: &Path) -> Result<WeightTransfer, AgentError> {
        let source = Self::load(dir)?;
        if source.meta.vocabulary != self.meta.vocabulary {
            return Err(AgentError::Checkpoint(format!(
                "{}: its vocabulary differs from this policy's",
                dir.display()
            )));
        }
        let from = source.vars.variables();
        let mut report = WeightTransfer::default();
        tch::no_grad(|| {
            for (name, mut var) in self.vars.variables() {
                let (want, have) = (var.size(), from.get(&name).map(|t| t.size()));
                // A token grid of another size (another image size): the
                // position embeddings can be resized as a 2-D grid.
                let grid_resize =
                    match (name == VISUAL_POSITIONS, have.as_deref().and_then(square_grid), square_grid(&want)) {
                        (true, Some((from_side, d)), Some((to_side, d_want))) if d == d_want => {
                            Some((from_side, to_side, d))
                        }
                        _ => None,
                    };
                match (from.get(&name), have, grid_resize) {
                    (Some(t), Some(have), _) if have == want => {
                        var.copy_(t);
                        report.copied += 1;
                    }
                    (Some(t), Some(have), _)
                        if have.len() == want.len()
                            && have[0] > 0
                            && want[0] % have[0] == 0
                            && have[1..] == want[1..] =>
                    {
                        let mut times = vec![1; want.len()];
                        times[0] = want[0] / have[0];
                        var.copy_(&t.repeat(times.as_slice()));
                        report.repeated.push(name);
                    }
                    (Some(t), Some(_), Some((from_side, to_side, d))) => {
                        let grid = t.view([1, from_side, from_side, d]).permute([0, 3, 1, 2]);
                        let resized = grid.upsample_bilinear2d([to_side, to_side], false, None, None);
                        var.copy_(&resized.permute([0, 2, 3, 1]).reshape([1, to_side * to_side, d]));
                        report.resized.push(name);
                    }
                    _ => report.fresh.push(name),
                }
            }
        });
        report.fresh.sort();
        report.repeated.sort();
        report.resized.sort();
        Ok(report)
    }

    /// The weighted mean of several checkpoints' weights (a "model soup"):
    /// fine-tunings of one ancestor often sit in one basin, where their
    /// average generalizes better than either. All must share the model
    /// sizes and vocabulary; `weights` (one per checkpoint, any positive
    /// scale) are normalized to sum to one. The soup keeps the first
    /// checkpoint's stall watchdog.
    pub fn average(dirs: &[&Path], weights: &[f64]) -> Result<Self, AgentError> {
        let parts = dirs.iter().map(|d| Self::load(d)).collect::<Result<Vec<_>, _>>()?;
        let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
        Self::mix(&parts.iter().collect::<Vec<_>>(), &names, weights)
    }

    /// [`Self::average`] of policies already loaded, named `names` in errors
    /// and provenance (a hardened student mixed back towards its base, as
    /// WiSE-FT does, is one).
    pub fn mix(parts: &[&Self], names: &[String], weights: &[f64]) -> Result<Self, AgentError> {
        let Some(first) = parts.first() else {
            return Err(AgentError::Checkpoint("averaging needs at least one checkpoint".into()));
        };
        if weights.len() != parts.len()
            || names.len() != parts.len()
            || weights.iter().any(|w| !w.is_finite() || *w <= 0.0)
        {
            return Err(AgentError::Checkpoint(format!(
                "averaging {} checkpoints needs as many positive weights, got {weights:?}",
                parts.len()
            )));
        }
        let total: f64 = weights.iter().sum();
        let mut soup = first.duplicate()?;
        let mut sums: std::collections::HashMap<String, Tensor> =
            soup.vars.variables().into_iter().map(|(n, t)| (n, t.detach() * (weights[0] / total))).collect();
        for ((other, name), w) in parts.iter().zip(names).zip(weights).skip(1) {
            // The watchdog is how the runner acts, not the network: it may differ (the first one's is kept).
            let sizes = PolicyConfig { stall_recovery: soup.meta.model.stall_recovery, ..other.meta.model.clone() };
            if sizes != soup.meta.model || other.meta.vocabulary != soup.meta.vocabulary {
                return Err(AgentError::Checkpoint(format!(
                    "{name}: its model sizes or vocabulary differ from {}'s",
                    names[0]
                )));
            }
            for (var, t) in other.vars.variables() {
                let sum = sums
                    .get_mut(&var)
                    .ok_or_else(|| AgentError::Checkpoint(format!("{name}: unknown variable {var}")))?;
                *sum = &*sum + t.detach() * (w / total);
            }
        }
        tch::no_grad(|| {
            for (name, mut var) in soup.vars.variables() {
                if let Some(sum) = sums.get(&name) {
                    var.copy_(sum);
                }
            }
        });
        let described: Vec<String> = names.iter().zip(weights).map(|(d, w)| format!("{d} x{:.3}", w / total)).collect();
        soup.meta.provenance = format!("average of {}", described.join(" + "));
        Ok(soup)
    }

    /// Saves to a checkpoint folder (created if needed).
    pub fn save(&self, dir: &Path) -> Result<(), AgentError> {
        std::fs::create_dir_all(dir).map_err(|e| AgentError::Checkpoint(format!("creating {}: {e}", dir.display())))?;
        let text = toml::to_string(&self.meta).map_err(|e| AgentError::Checkpoint(e.to_string()))?;
        std::fs::write(dir.join(META), text).map_err(|e| AgentError::Checkpoint(format!("writing {META}: {e}")))?;
        self.vars.save(dir.join(WEIGHTS))?;
        Ok(())
    }

    /// Token ids [B, L] and padding mask [B, L] for instructions.
    pub fn encode_instructions(&self, texts: &[&str]) -> (Tensor, Tensor) {
        let len = self.meta.model.max_words as usize;
        let mut ids = Vec::with_capacity(texts.len() * len);
        let mut pad = Vec::with_capacity(texts.len() * len);
        for t in texts {
            let (tok, real) = self.tokenizer.encode(t, len);
            // An empty instruction still gets one (unknown) token so attention has a key.
            let real = real.max(1);
            pad.extend((0..len).map(|i| i >= real));
            ids.extend(
                tok.into_iter().enumerate().map(|(i, v)| if i == 0 && v == 0 { super::tokenizer::UNK } else { v }),
            );
        }
        let b = texts.len() as i64;
        (Tensor::from_slice(&ids).view([b, len as i64]), Tensor::from_slice(&pad).view([b, len as i64]))
    }
}

/// RGB8 images (row-major H x W x 3 each) as a float batch [B, 3, H, W] in [0, 1].
pub fn images_to_tensor(images: &[&[u8]], side: i64) -> Tensor {
    let b = images.len() as i64;
    let flat: Vec<u8> = images.iter().flat_map(|i| i.iter().copied()).collect();
    Tensor::from_slice(&flat).view([b, side, side, 3]).permute([0, 3, 1, 2]).to_kind(Kind::Float) / 255.0
}
