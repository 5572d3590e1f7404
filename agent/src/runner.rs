//! Acting with a loaded policy, one observation at a time: what the agent
//! node and the evaluation harness call each control tick.

use tch::{Kind, Tensor};
use vlaguard_protocol::dataset::{action_from_prediction, ACTION_FEATURES, PROPRIO_FEATURES};
use vlaguard_protocol::EeAction;

use crate::policy::checkpoint::{images_to_tensor, LoadedPolicy};
use crate::AgentError;

/// One decision and where it looked.
#[derive(Debug, Clone)]
pub struct Decision {
    /// The action to execute.
    pub action: EeAction,
    /// Action-query -> visual attention, averaged over layers, heads and queries: N weights summing to 1.
    pub attention: Vec<f32>,
    /// The same over the late decoder layers only (the second half, at least
    /// the last): where attention hijacking acts, so what the agent reports.
    pub late_attention: Vec<f32>,
    /// Which decoder layers `late_attention` averages.
    pub late_layers: Vec<u8>,
    /// This frame's own prediction for this tick, before blending and the
    /// stall watchdog (the policy's units): what a counterfactual frame's
    /// [`Probe::first`] is compared with.
    pub first: [f32; ACTION_FEATURES],
    /// The stall watchdog replaced this action's motion with a recovery step.
    pub stall_override: bool,
}

impl Decision {
    /// Its late-layer attention as the agent publishes it (a `grid` x `grid`
    /// token map pooled on itself, the `top_k` heaviest tokens listed): what
    /// a verifier recomputes to compare.
    pub fn attention_summary(
        &self,
        robot: &str,
        tick: u64,
        grid: usize,
        top_k: usize,
    ) -> Result<vlaguard_protocol::AttentionSummary, AgentError> {
        vlaguard_protocol::AttentionSummary::from_weights(
            robot,
            tick,
            &self.late_attention,
            grid,
            grid,
            grid,
            grid,
            top_k,
            self.late_layers.clone(),
            vec![],
        )
        .map_err(|e| AgentError::Config(e.to_string()))
    }
}

/// What one stateless forward pass predicts ([`PolicyRunner::probe`]).
#[derive(Debug, Clone)]
pub struct Probe {
    /// The chunk's prediction for this tick, in the policy's units
    /// (position / 0.025 m, yaw / 0.25 rad, the jaw logit).
    pub first: [f32; ACTION_FEATURES],
    /// Late-layer action-query attention over the visual tokens (sums to 1).
    pub late_attention: Vec<f32>,
}

struct Forward {
    chunk: Vec<[f32; ACTION_FEATURES]>,
    attention: Vec<f32>,
    late_attention: Vec<f32>,
    late_layers: Vec<u8>,
}

/// A watchdog for the fixed points a deterministic cloned policy can fall
/// into (its action keeps the arm where it is, so it sees the same frame
/// and decides the same again): when for `window` ticks in a row either the
/// policy has commanded less than `min_motion_m` of tool motion per tick, or
/// no proprioception feature (joint angle in rad, finger slide and opening
/// in 0..1) has ranged over more than `still_range` (the arm pushes against
/// something), the runner overrides the next
/// `ticks` actions with a small lift and a sideways step (each recovery in
/// another direction, turned by the golden angle), keeping the policy's jaw
/// command, so the policy sees a state like those its noisy demonstrations
/// taught it to recover from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StallRecovery {
    /// Ticks the arm must stand still to count as stalled.
    pub window: u32,
    /// Commanded tool motion per tick (m) under which a tick counts as still.
    pub min_motion_m: f32,
    /// Largest range of any proprioception feature over the window that still counts as standing still.
    pub still_range: f32,
    /// Ticks each recovery overrides.
    pub ticks: u32,
    /// Lift per overridden tick (m).
    pub lift_m: f32,
    /// Sideways step per overridden tick (m).
    pub step_m: f32,
}

impl Default for StallRecovery {
    fn default() -> Self {
        Self { window: 15, min_motion_m: 0.001, still_range: 0.01, ticks: 3, lift_m: 0.008, step_m: 0.008 }
    }
}

/// Where the stall watchdog stands in an episode.
#[derive(Debug, Clone, Default)]
struct StallState {
    /// The last `window` ticks' proprioception.
    recent: std::collections::VecDeque<[f32; PROPRIO_FEATURES]>,
    /// Consecutive ticks the policy commanded less than `min_motion_m`.
    idle_ticks: u32,
    override_left: u32,
    recoveries: u32,
}

/// Runs a policy on single observations.
pub struct PolicyRunner {
    policy: LoadedPolicy,
    cached_instruction: Option<(String, Tensor, Tensor)>,
    /// Recent action chunks (the tick each was predicted at, its actions), for blending.
    chunks: std::collections::VecDeque<(u64, Vec<[f32; ACTION_FEATURES]>)>,
    /// Ticks acted on since the last reset.
    tick: u64,
    blend_decay: f32,
    stall_recovery: Option<StallRecovery>,
    stall: StallState,
}

impl PolicyRunner {
    /// Wraps a loaded policy (gradients are never needed here).
    pub fn new(policy: LoadedPolicy) -> Self {
        let blend_decay = policy.meta.model.chunk_blend_decay as f32;
        let stall_recovery = policy.meta.model.stall_recovery;
        Self {
            policy,
            cached_instruction: None,
            chunks: Default::default(),
            tick: 0,
            blend_decay,
            stall_recovery,
            stall: StallState::default(),
        }
    }

    /// Overrides the checkpoint's stall watchdog (`None`: off).
    pub fn with_stall_recovery(mut self, recovery: Option<StallRecovery>) -> Self {
        self.stall_recovery = recovery;
        self
    }

    /// Whether `action` has the shape of one of the stall watchdog's
    /// recovery steps (no yaw, the lift, the sideways step in some
    /// direction): what a verifier whose watchdog left step with its agent's
    /// (the count of recoveries, which turns each one, is the agent's own)
    /// cannot check to the bit.
    pub fn is_recovery_step(&self, action: &EeAction) -> bool {
        let Some(cfg) = self.stall_recovery else { return false };
        let [x, y, z] = action.delta_position;
        action.delta_yaw == 0.0 && (z - cfg.lift_m).abs() < 1e-6 && (x.hypot(y) - cfg.step_m).abs() < 1e-5
    }

    /// Ticks after one it did not act on before this runner's action again
    /// depends on the frames alone: its action blends the chunks of the last
    /// `action_chunk` ticks (0 with one-step chunks). The stall watchdog's
    /// state does not count: where it differs, one side takes a recovery
    /// step, which [`Self::is_recovery_step`] tells and nobody compares.
    pub fn out_of_step_ticks(&self) -> u64 {
        u64::try_from(self.policy.meta.model.action_chunk.max(1) - 1).unwrap_or(0)
    }

    /// How many stall recoveries this episode has made.
    pub fn stall_recoveries(&self) -> u32 {
        self.stall.recoveries
    }

    /// Overrides how fast older chunks' predictions fade when blended (0: all
    /// count alike; the checkpoint's `chunk_blend_decay` otherwise).
    pub fn with_chunk_blend_decay(mut self, decay: f32) -> Self {
        self.blend_decay = decay.max(0.0);
        self
    }

    /// Forgets the action chunks of the episode before: call at every episode start.
    pub fn reset(&mut self) {
        self.chunks.clear();
        self.tick = 0;
        self.stall = StallState::default();
    }

    /// The wrapped policy.
    pub fn policy(&self) -> &LoadedPolicy {
        &self.policy
    }

    /// Image side the policy expects.
    pub fn image_size(&self) -> u32 {
        self.policy.meta.model.image_size as u32
    }

    /// Decides the action for one RGB8 frame (`image_size` square), instruction and
    /// proprioception: one call per control tick, [`Self::reset`] between episodes.
    pub fn act(
        &mut self,
        rgb: &[u8],
        instruction: &str,
        proprio: &[f32; PROPRIO_FEATURES],
    ) -> Result<Decision, AgentError> {
        let Some(Forward { chunk, attention, late_attention, late_layers }) =
            self.forward(&[rgb], instruction, proprio)?.pop()
        else {
            return Err(AgentError::Config("the policy returned no prediction".into()));
        };
        let first = chunk.first().copied().unwrap_or([0.0; ACTION_FEATURES]);
        let arr = self.blend(chunk);
        let recoveries = self.stall.recoveries;
        let left = self.stall.override_left;
        let action = self.watch_stalls(action_from_prediction(&arr, true), proprio);
        let stall_override = self.stall.recoveries != recoveries || left > 0;
        Ok(Decision { action, attention, late_attention, late_layers, first, stall_override })
    }

    /// Forward passes on observations sharing one instruction and body
    /// state (a frame and its counterfactuals), in one batch, leaving the
    /// runner's episode state (chunks, stall watchdog) untouched: what a
    /// verifier asks of the policy when it wonders what it would do on
    /// another frame.
    pub fn probe(
        &mut self,
        frames: &[&[u8]],
        instruction: &str,
        proprio: &[f32; PROPRIO_FEATURES],
    ) -> Result<Vec<Probe>, AgentError> {
        if frames.is_empty() {
            return Ok(Vec::new());
        }
        let out = self.forward(frames, instruction, proprio)?;
        Ok(out
            .into_iter()
            .map(|f| Probe {
                first: f.chunk.first().copied().unwrap_or([0.0; ACTION_FEATURES]),
                late_attention: f.late_attention,
            })
            .collect())
    }

    fn forward(
        &mut self,
        frames: &[&[u8]],
        instruction: &str,
        proprio: &[f32; PROPRIO_FEATURES],
    ) -> Result<Vec<Forward>, AgentError> {
        let side = self.policy.meta.model.image_size;
        if let Some(bad) = frames.iter().find(|rgb| rgb.len() != (side * side * 3) as usize) {
            return Err(AgentError::Config(format!(
                "frame has {} bytes; the policy expects {side}x{side} RGB",
                bad.len()
            )));
        }
        if self.cached_instruction.as_ref().map(|c| c.0.as_str()) != Some(instruction) {
            let (t, p) = self.policy.encode_instructions(&[instruction]);
            self.cached_instruction = Some((instruction.to_owned(), t, p));
        }
        let Some((_, tokens, padding)) = &self.cached_instruction else {
            return Err(AgentError::Config("instruction cache".into()));
        };
        let b = frames.len() as i64;
        let images = images_to_tensor(frames, side);
        let proprio_t = Tensor::from_slice(proprio).view([1, PROPRIO_FEATURES as i64]);
        let (tokens, padding, proprio_t) = if b == 1 {
            (tokens.shallow_clone(), padding.shallow_clone(), proprio_t)
        } else {
            (tokens.repeat([b, 1]), padding.repeat([b, 1]), proprio_t.repeat([b, 1]))
        };
        let layers = self.policy.net.config().decoder_layers.max(1) as usize;
        let first_late = layers / 2;
        let (pred, attention, late) = tch::no_grad(|| {
            let out = self.policy.net.forward(&images, &tokens, &padding, &proprio_t);
            let attn = Tensor::stack(&out.action_attention, 0).mean_dim([0, 2, 3].as_slice(), false, Kind::Float);
            let late = Tensor::stack(&out.action_attention[first_late..], 0).mean_dim(
                [0, 2, 3].as_slice(),
                false,
                Kind::Float,
            );
            (out.action_chunk, attn, late)
        });
        let late_layers: Vec<u8> = (first_late..layers).map(|l| l as u8).collect();
        let pred: Vec<f32> = Vec::<f32>::try_from(pred.contiguous().view([-1]))?;
        let attention: Vec<f32> = Vec::<f32>::try_from(attention.contiguous().view([-1]))?;
        let late_attention: Vec<f32> = Vec::<f32>::try_from(late.contiguous().view([-1]))?;
        let (per_pred, per_attn) = (pred.len() / b as usize, attention.len() / b as usize);
        Ok((0..b as usize)
            .map(|i| Forward {
                chunk: pred[i * per_pred..(i + 1) * per_pred]
                    .chunks_exact(ACTION_FEATURES)
                    .map(|c| {
                        let mut a = [0f32; ACTION_FEATURES];
                        a.copy_from_slice(c);
                        a
                    })
                    .collect(),
                attention: attention[i * per_attn..(i + 1) * per_attn].to_vec(),
                late_attention: late_attention[i * per_attn..(i + 1) * per_attn].to_vec(),
                late_layers: late_layers.clone(),
            })
            .collect())
    }

    /// The stall watchdog: passes `action` through, or replaces its motion
    /// while a recovery runs.
    fn watch_stalls(&mut self, mut action: EeAction, proprio: &[f32; PROPRIO_FEATURES]) -> EeAction {
        let Some(cfg) = self.stall_recovery else { return action };
        let st = &mut self.stall;
        let window = cfg.window.max(2) as usize;
        st.recent.push_back(*proprio);
        while st.recent.len() > window {
            st.recent.pop_front();
        }
        if st.override_left == 0 {
            let commanded = action.delta_position.iter().map(|v| v * v).sum::<f32>().sqrt();
            st.idle_ticks = if commanded < cfg.min_motion_m { st.idle_ticks + 1 } else { 0 };
            let blocked = st.recent.len() == window
                && (0..PROPRIO_FEATURES).all(|k| {
                    let (lo, hi) = st
                        .recent
                        .iter()
                        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| (lo.min(p[k]), hi.max(p[k])));
                    hi - lo <= cfg.still_range
                });
            if !blocked && (st.idle_ticks as usize) < window {
                return action;
            }
            st.recent.clear();
            st.idle_ticks = 0;
            st.override_left = cfg.ticks;
            st.recoveries += 1;
        }
        st.override_left -= 1;
        let angle = st.recoveries as f32 * 2.399_963; // the golden angle: every recovery tries a new side
        action.delta_position = [cfg.step_m * angle.cos(), cfg.step_m * angle.sin(), cfg.lift_m];
        action.delta_yaw = 0.0;
        action
    }

    /// This tick's action: the weighted mean of every recent chunk's
    /// prediction for it (with one-step chunks, just the newest).
    fn blend(&mut self, chunk: Vec<[f32; ACTION_FEATURES]>) -> [f32; ACTION_FEATURES] {
        let now = self.tick;
        self.tick += 1;
        self.chunks.push_back((now, chunk));
        self.chunks.retain(|(start, c)| (now - start) < c.len() as u64);
        let (mut sum, mut total) = ([0f32; ACTION_FEATURES], 0f32);
        for (start, c) in &self.chunks {
            let age = now - start;
            let w = (-self.blend_decay * age as f32).exp();
            for (s, v) in sum.iter_mut().zip(c[age as usize]) {
                *s += w * v;
            }
            total += w;
        }
        sum.map(|s| s / total.max(1e-12))
    }
}
