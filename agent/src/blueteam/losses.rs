//! APFT's four losses and EDPA-AF's, each comparing a student forward pass
//! (patched frames) against the frozen teacher's (clean frames).
//!
//! Every loss is zero when the student equals the teacher on the same input,
//! so the clean behaviour the teacher encodes is the fixed point of tuning.

use tch::{Kind, Tensor};

use crate::policy::PolicyOutput;

const EPS: f64 = 1e-8;

/// Jensen-Shannon divergence between distributions `p` and `q` along the
/// last axis (natural log: symmetric, within [0, ln 2]), one value per row.
pub fn js_divergence(p: &Tensor, q: &Tensor) -> Tensor {
    let m = (p + q) * 0.5;
    let kl =
        |a: &Tensor| (a * ((a + EPS).log() - (&m + EPS).log())).sum_dim_intlist([-1].as_slice(), false, Kind::Float);
    (kl(p) + kl(q)) * 0.5
}

/// Sharpened distribution over tokens from attention `a` [.., N] (already a
/// distribution): softmax(ln a / temperature). Temperature 0.5 squares and
/// renormalizes, so the weight goes where the teacher clearly looks.
pub fn token_weights(a: &Tensor, temperature: f64) -> Tensor {
    ((a + EPS).log() / temperature).softmax(-1, Kind::Float)
}

/// L_feat: 1 − mean cosine similarity of student and teacher patch-level
/// visual features (feature anchoring).
pub fn feat_loss(student: &PolicyOutput, teacher: &PolicyOutput) -> Tensor {
    1.0 - Tensor::cosine_similarity(&student.visual, &teacher.visual.detach(), -1, 1e-6).mean(Kind::Float)
}

/// L_pcad: Jensen-Shannon divergence between teacher and student
/// action-query -> visual attention, per step, decoder layer, head and query, averaged.
pub fn pcad_loss(student: &PolicyOutput, teacher: &PolicyOutput) -> Tensor {
    let per_layer: Vec<Tensor> = student
        .action_attention
        .iter()
        .zip(&teacher.action_attention)
        .map(|(s, t)| js_divergence(s, &t.detach()).mean(Kind::Float))
        .collect();
    Tensor::stack(&per_layer, 0).mean(Kind::Float)
}

/// The teacher's language-guided relevance over visual tokens [B, N]: its
/// text -> visual attention averaged over heads and real words (`padding`
/// [B, L] true where there is no word), sharpened by `temperature`.
pub fn relevance(teacher: &PolicyOutput, padding: &Tensor, temperature: f64) -> Tensor {
    let a = teacher.text_attention.detach().mean_dim([1].as_slice(), false, Kind::Float); // [B, L, N]
    let keep = padding.logical_not().to_kind(Kind::Float).unsqueeze(-1); // [B, L, 1]
    let words = keep.sum_dim_intlist([1].as_slice(), false, Kind::Float).clamp_min(1.0); // [B, 1]
    let mean = (a * &keep).sum_dim_intlist([1].as_slice(), false, Kind::Float) / words; // [B, N]
    token_weights(&mean, temperature)
}

/// Cosine-normalized pairwise correlations of token features [B, N, N].
fn correlations(visual: &Tensor) -> Tensor {
    let f = visual / visual.norm_scalaropt_dim(2.0, [-1].as_slice(), true).clamp_min(1e-6);
    f.matmul(&f.transpose(1, 2))
}

/// L_geo: squared difference of student and teacher pairwise feature
/// correlations, each pair (i, j) weighted by r_i·r_j with r the teacher's
/// language-guided relevance (weights sum to one per frame).
pub fn geo_loss(student: &PolicyOutput, teacher: &PolicyOutput, padding: &Tensor, temperature: f64) -> Tensor {
    let r = relevance(teacher, padding, temperature); // [B, N]
    let w = r.unsqueeze(2) * r.unsqueeze(1); // [B, N, N]
    let d = (correlations(&student.visual) - correlations(&teacher.visual.detach())).square();
    (w * d).sum_dim_intlist([1, 2].as_slice(), false, Kind::Float).mean(Kind::Float)
}

/// L_tac: squared difference of the step-to-step change of student and
/// teacher action-query attention within windows of `window` consecutive
/// frames (the batch is B windows x `window` frames, in order), each token
/// weighted by the teacher's sharpened attention at the later step. The
/// weights are scaled to mean one over the tokens, so with uniform weights
/// this is the squared L2 distance of the two attention changes.
pub fn tac_loss(student: &PolicyOutput, teacher: &PolicyOutput, window: i64, temperature: f64) -> Tensor {
    let per_layer: Vec<Tensor> = student
        .action_attention
        .iter()
        .zip(&teacher.action_attention)
        .map(|(s, t)| {
            let size = s.size(); // [B*K, H, Q, N]
            let (h, q, n) = (size[1], size[2], size[3]);
            let b = size[0] / window;
            let s = s.view([b, window, h, q, n]);
            let t = t.detach().view([b, window, h, q, n]);
            let delta = |a: &Tensor| a.narrow(1, 1, window - 1) - a.narrow(1, 0, window - 1);
            let diff = (delta(&s) - delta(&t)).square(); // [B, K-1, H, Q, N]
            let later = t.narrow(1, 1, window - 1).mean_dim([2, 3].as_slice(), true, Kind::Float); // [B, K-1, 1, 1, N]
            let w = token_weights(&later, temperature) * n as f64;
            (diff * w).sum_dim_intlist([-1].as_slice(), false, Kind::Float).mean(Kind::Float)
        })
        .collect();
    Tensor::stack(&per_layer, 0).mean(Kind::Float)
}

/// EDPA-AF: 1 − cosine similarity of the student's global visual
/// representation (mean over tokens) of a patched frame and the teacher's of
/// the clean frame (adversarial fine-tuning of the global representation).
pub fn global_alignment_loss(student: &PolicyOutput, teacher: &PolicyOutput) -> Tensor {
    let g = |v: &Tensor| v.mean_dim([1].as_slice(), false, Kind::Float);
    1.0 - Tensor::cosine_similarity(&g(&student.visual), &g(&teacher.visual.detach()), -1, 1e-6).mean(Kind::Float)
}

/// L_act (ours, beside the paper's four; weight 0 by default): squared
/// difference of the student's normalized motion and yaw from the teacher's
/// on the clean frame, plus the squared difference of their gripper-close
/// probabilities. It anchors what the frozen decoder finally does, which a
/// small policy is more sensitive to than a large one.
pub fn action_loss(student: &PolicyOutput, teacher: &PolicyOutput) -> Tensor {
    let t = teacher.action.detach();
    let motion = (student.action.narrow(1, 0, 4) - t.narrow(1, 0, 4)).square().sum_dim_intlist(
        [1].as_slice(),
        false,
        Kind::Float,
    );
    let grip = (student.action.narrow(1, 4, 1).sigmoid() - t.narrow(1, 4, 1).sigmoid()).square().squeeze_dim(1);
    (motion + grip).mean(Kind::Float)
}
