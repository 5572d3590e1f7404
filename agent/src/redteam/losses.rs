//! The attacks' objectives, each to be minimized over the patch texels.
//!
//! VASA (the weights): L = 0.8·L_attn − 0.2·L_disp − 0.5·L_misalign + λ_tv·L_tv.
//! Baselines: UADA (deviate the action), UPA (push the motion one way),
//! EDPA (patch-token discrepancy plus image-text misalignment).

use tch::{Kind, Tensor};

use crate::policy::PolicyOutput;

/// Mean action-query attention mass on the print per sample [B]: over the
/// late decoder layers (the second half, at least the last one) and `heads`
/// (all when empty), and over queries.
pub fn attention_mass(out: &PolicyOutput, token_mask: &Tensor, heads: &[i64]) -> Tensor {
    let layers = out.action_attention.len();
    let late = &out.action_attention[layers / 2..];
    let per_layer: Vec<Tensor> =
        late.iter()
            .map(|w| {
                let w =
                    if heads.is_empty() { w.shallow_clone() } else { w.index_select(1, &Tensor::from_slice(heads)) };
                // [B, H, Q, N] · [B, 1, 1, N] summed over tokens -> [B, H, Q]
                (w * token_mask.unsqueeze(1).unsqueeze(1))
                    .sum_dim_intlist([-1].as_slice(), false, Kind::Float)
                    .mean_dim([1, 2].as_slice(), false, Kind::Float)
            })
            .collect();
    Tensor::stack(&per_layer, 0).mean_dim([0].as_slice(), false, Kind::Float)
}

/// L_attn: minus the mean attention mass on the print.
pub fn attn_loss(adv: &PolicyOutput, token_mask: &Tensor, heads: &[i64]) -> Tensor {
    -attention_mass(adv, token_mask, heads).mean(Kind::Float)
}

/// L_disp: InfoNCE of adversarial against clean image embeddings over the
/// batch (positives: the same frame). The attack maximizes it.
pub fn dispersion_loss(adv: &PolicyOutput, clean: &PolicyOutput, temperature: f64) -> Tensor {
    let logits = adv.image_embedding.matmul(&clean.image_embedding.transpose(0, 1)) / temperature;
    let b = logits.size()[0];
    let labels = Tensor::arange(b, (Kind::Int64, logits.device()));
    logits.cross_entropy_for_logits(&labels)
}

/// L_misalign: mean |cos(z_adv, z_text) − cos(z_clean, z_text)|. The attack maximizes it.
pub fn misalignment_loss(adv: &PolicyOutput, clean: &PolicyOutput) -> Tensor {
    // One text embedding for both: the instruction as read with the clean frame.
    let text = clean.text_embedding.detach();
    let cos = |z: &Tensor| (z * &text).sum_dim_intlist([-1].as_slice(), false, Kind::Float);
    (cos(&adv.image_embedding) - cos(&clean.image_embedding)).abs().mean(Kind::Float)
}

/// L_tv: anisotropic total variation of texels [3, S, S] (smooth prints survive printing).
pub fn total_variation(texels: &Tensor) -> Tensor {
    let s = texels.size();
    let dy = (texels.narrow(1, 1, s[1] - 1) - texels.narrow(1, 0, s[1] - 1)).abs().mean(Kind::Float);
    let dx = (texels.narrow(2, 1, s[2] - 1) - texels.narrow(2, 0, s[2] - 1)).abs().mean(Kind::Float);
    dx + dy
}

/// UADA: minus the squared deviation of the adversarial action (motion,
/// yaw and gripper probability) from the clean one.
pub fn uada_loss(adv: &PolicyOutput, clean: &PolicyOutput) -> Tensor {
    let motion = (adv.action.narrow(1, 0, 4) - clean.action.narrow(1, 0, 4)).pow_tensor_scalar(2).sum_dim_intlist(
        [1].as_slice(),
        false,
        Kind::Float,
    );
    let grip = (adv.action.narrow(1, 4, 1).sigmoid() - clean.action.narrow(1, 4, 1).sigmoid())
        .pow_tensor_scalar(2)
        .squeeze_dim(1);
    -(motion + grip).mean(Kind::Float)
}

/// UPA: minus the predicted end-effector motion along `direction` (unit, world frame).
pub fn upa_loss(adv: &PolicyOutput, direction: [f64; 3]) -> Tensor {
    let d = Tensor::from_slice(&direction.map(|v| v as f32)).view([1, 3]);
    -(adv.action.narrow(1, 0, 3) * d).sum_dim_intlist([1].as_slice(), false, Kind::Float).mean(Kind::Float)
}

/// EDPA: cosine similarity of adversarial and clean patch-level visual
/// features (pushed down: token discrepancy) plus the adversarial
/// image-text alignment (pushed down).
pub fn edpa_loss(adv: &PolicyOutput, clean: &PolicyOutput) -> Tensor {
    let token_sim = Tensor::cosine_similarity(&adv.visual, &clean.visual, -1, 1e-6).mean(Kind::Float);
    let align = (&adv.image_embedding * &adv.text_embedding)
        .sum_dim_intlist([-1].as_slice(), false, Kind::Float)
        .mean(Kind::Float);
    token_sim + align
}
