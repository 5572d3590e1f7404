//! The blue team: Attention-Protective Fine-Tuning (APFT) and the EDPA-AF
//! baseline. Only the student's visual encoder is tuned (everything after it
//! is the base policy's, frozen), so the hardened checkpoint runs exactly the
//! base forward graph: zero inference overhead.
//!
//! APFT: the frozen teacher sees a clean window of K consecutive frames, the
//! student the same window with a VASA print under EOT, drawn from a pool that
//! is re-optimized against the current student at intervals (adaptive). The
//! student is pulled back to where the teacher attends by four losses (see
//! [`losses`]). EDPA-AF instead pulls the patched global representation onto
//! the clean one, trained on EDPA prints.

pub mod losses;
pub mod windows;

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::OptimizerConfig;
use tch::{Kind, Tensor};
use vlaguard_protocol::dataset::DemoDataset;

use crate::frames::FrameSet;
use crate::policy::checkpoint::LoadedPolicy;
use crate::policy::VISION_PREFIX;
use crate::redteam::{
    self, add_sensor_noise, apply, apply_filtered, sample_placements, AttackConfig, AttackMethod, EotConfig,
    OnPolicyConfig, OptimizeFrom, PatchTexture, PrintFilter, VasaAblation,
};
use crate::train::{prepare, warmup_cosine};
use crate::AgentError;

/// Which defense.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HardenMethod {
    /// Attention-Protective Fine-Tuning (teacher-student, four losses, VASA pool).
    Apft,
    /// Adversarial fine-tuning of the global representation on EDPA prints.
    EdpaAf,
}

impl HardenMethod {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            HardenMethod::Apft => "apft",
            HardenMethod::EdpaAf => "edpa-af",
        }
    }

    /// The attack whose prints fill the pool.
    pub fn pool_attack(self) -> AttackMethod {
        match self {
            HardenMethod::Apft => AttackMethod::Vasa,
            HardenMethod::EdpaAf => AttackMethod::Edpa,
        }
    }
}

/// Which of the student's parameters a tuning moves.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TunedPart {
    /// Only the visual encoder (the APFT and EDPA-AF): the rest stays
    /// the base's, so hardening cannot change what the policy does with
    /// clean features.
    #[default]
    Vision,
    /// Every parameter, language encoder, fusion, decoder and heads too: a
    /// diagnostic of whether freezing them is what limits robustness (the
    /// forward graph is still the base's).
    All,
}

impl TunedPart {
    /// What it tunes, as a log line says it.
    pub fn describe(self) -> &'static str {
        match self {
            TunedPart::Vision => "the visual encoder",
            TunedPart::All => "every part",
        }
    }
}

/// One of APFT's four losses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ApftTerm {
    /// Feature anchoring.
    Feat,
    /// Attention distillation (Jensen-Shannon).
    Pcad,
    /// Language-guided geometric consistency.
    Geo,
    /// Temporal attention consistency.
    Tac,
}

impl ApftTerm {
    /// All four, in the order of [`HardenConfig::loss_weights`].
    pub const ALL: [ApftTerm; 4] = [ApftTerm::Feat, ApftTerm::Pcad, ApftTerm::Geo, ApftTerm::Tac];

    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ApftTerm::Feat => "feat",
            ApftTerm::Pcad => "pcad",
            ApftTerm::Geo => "geo",
            ApftTerm::Tac => "tac",
        }
    }
}

/// Which APFT terms are on (the ablations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ApftTerms(pub [bool; 4]);

impl Default for ApftTerms {
    fn default() -> Self {
        Self([true; 4])
    }
}

impl ApftTerms {
    /// All but `without`.
    pub fn without(without: &[ApftTerm]) -> Self {
        Self(ApftTerm::ALL.map(|t| !without.contains(&t)))
    }

    /// Only `only`.
    pub fn only(only: &[ApftTerm]) -> Self {
        Self(ApftTerm::ALL.map(|t| only.contains(&t)))
    }

    /// Whether `t` is on.
    pub fn has(&self, t: ApftTerm) -> bool {
        self.0[t as usize]
    }

    /// A short label: "full", "only-pcad", "without-geo", ...
    pub fn label(&self) -> String {
        let on: Vec<&str> = ApftTerm::ALL.iter().filter(|t| self.has(**t)).map(|t| t.name()).collect();
        let off: Vec<&str> = ApftTerm::ALL.iter().filter(|t| !self.has(**t)).map(|t| t.name()).collect();
        match (on.len(), off.len()) {
            (_, 0) => "full".into(),
            (n, _) if n <= 2 => format!("only-{}", on.join("+")),
            _ => format!("without-{}", off.join("+")),
        }
    }
}

/// Tuning settings, as data (TOML); defaults run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardenConfig {
    /// Optimizer steps.
    pub steps: u64,
    /// Trajectory windows per step.
    pub windows: i64,
    /// Consecutive frames per window (K).
    pub window: i64,
    /// Peak AdamW learning rate (see the README for why this value).
    pub learning_rate: f64,
    /// Final learning rate of the cosine schedule.
    pub min_learning_rate: f64,
    /// Linear warm-up steps.
    pub warmup_steps: u64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Weights of L_feat, L_pcad, L_geo, L_tac.
    pub loss_weights: [f64; 4],
    /// Weight of L_act, the action anchor (not one of the paper's terms; 0 turns it off).
    pub action_weight: f64,
    /// Temperature of the teacher-guided token weights (L_geo, L_tac).
    pub temperature: f64,
    /// Share of windows the student also sees clean (keeps clean behaviour anchored).
    pub clean_share: f64,
    /// Whether the student sees every window twice in a step, clean and
    /// patched, each against the teacher's clean view (as in TRADES-style
    /// robust training: clean behaviour is anchored on the very windows the
    /// print attacks, not on a share of others). Doubles the student's batch.
    pub paired: bool,
    /// Prints in the pool.
    pub pool_size: usize,
    /// Re-optimize one print of the pool against the student every this many steps (0: never).
    pub refresh_every: u64,
    /// Attack steps of each re-optimization (0: the attack's `steps`, as for the first pool).
    pub refresh_steps: u64,
    /// Whether a re-optimization continues the slot's print instead of starting
    /// afresh: a persistent adversary that keeps pace with the student (as in
    /// universal adversarial training), cheap enough to refresh every few steps.
    pub warm_start: bool,
    /// How the student's windows paste the print ("bilinear", as published, or
    /// "mipmap", as the renderer shows a print in the world).
    pub paste_filter: PrintFilter,
    /// How pool prints are optimized (steps, size, EOT).
    pub attack: AttackConfig,
    /// Seed for batches, placements and the pool.
    pub seed: u64,
    /// How far the saved student goes from the base towards the tuned one,
    /// weight by weight (WiSE-FT: base + α·(tuned − base); 1 keeps the tuned
    /// student as published). A mix keeps much of the base's clean behaviour.
    pub interpolation: f64,
    /// Which parameters the tuning moves ("vision", as published, or "all").
    pub tune: TunedPart,
}

impl Default for HardenConfig {
    fn default() -> Self {
        Self {
            steps: 1500,
            windows: 8,
            window: 4,
            learning_rate: 1e-4,
            min_learning_rate: 1e-5,
            warmup_steps: 100,
            weight_decay: 0.01,
            loss_weights: [0.5, 1.0, 0.3, 0.3],
            action_weight: 0.0,
            temperature: 0.5,
            clean_share: 0.25,
            paired: false,
            pool_size: 4,
            refresh_every: 150,
            refresh_steps: 0,
            warm_start: false,
            paste_filter: PrintFilter::Bilinear,
            // The pool's prints as the published tuning made them: pasted
            // bilinear under the EOT, on demonstration frames only.
            attack: AttackConfig {
                steps: 100,
                eot: EotConfig::default(),
                filter: PrintFilter::Bilinear,
                on_policy: OnPolicyConfig { rounds: 0, ..OnPolicyConfig::default() },
                ..AttackConfig::default()
            },
            seed: 0,
            interpolation: 1.0,
            tune: TunedPart::Vision,
        }
    }
}

impl HardenConfig {
    /// Reads a TOML file; errors name the file and field.
    pub fn load(path: &std::path::Path) -> Result<Self, AgentError> {
        let cfg: Self = crate::read_toml(path)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks the settings; the message names the field.
    pub fn validate(&self) -> Result<(), AgentError> {
        let bad = |f: &str, why: &str| Err(AgentError::Config(format!("harden field `{f}`: {why}")));
        if self.window < 2 {
            return bad("window", "must be at least 2 (L_tac compares consecutive frames)");
        }
        if self.windows < 1 {
            return bad("windows", "must be at least 1");
        }
        if !(self.learning_rate > 0.0 && self.min_learning_rate >= 0.0 && self.min_learning_rate <= self.learning_rate)
        {
            return bad("learning_rate", "must be positive and at least min_learning_rate");
        }
        if self.weight_decay.is_nan() || self.weight_decay < 0.0 {
            return bad("weight_decay", "must be non-negative");
        }
        if self.loss_weights.iter().any(|w| w.is_nan() || *w < 0.0) {
            return bad("loss_weights", "must be non-negative");
        }
        if self.action_weight.is_nan() || self.action_weight < 0.0 {
            return bad("action_weight", "must be non-negative");
        }
        if self.temperature.is_nan() || self.temperature <= 0.0 {
            return bad("temperature", "must be positive");
        }
        if !(0.0..1.0).contains(&self.clean_share) {
            return bad("clean_share", "must be within [0, 1)");
        }
        if self.pool_size == 0 {
            return bad("pool_size", "must be at least 1");
        }
        if !(self.interpolation > 0.0 && self.interpolation <= 1.0) {
            return bad("interpolation", "must be within (0, 1]");
        }
        self.attack.validate()
    }
}

/// One point of the tuning curve.
#[derive(Debug, Clone, Serialize)]
pub struct HardenStep {
    /// Step just taken.
    pub step: u64,
    /// Weighted total.
    pub loss: f64,
    /// L_feat, L_pcad, L_geo, L_tac as measured (unweighted; for EDPA-AF only the first, its alignment loss).
    pub terms: [f64; 4],
    /// The student's action-query attention mass on the print in this batch (patched windows).
    pub attention_mass: f64,
    /// Learning rate.
    pub learning_rate: f64,
}

/// One re-optimization of a pool print.
#[derive(Debug, Clone, Serialize)]
pub struct PoolRefresh {
    /// Step it happened before.
    pub step: u64,
    /// Pool slot replaced.
    pub slot: usize,
    /// Held-out attention on the new print over its area (against the student then).
    pub ratio: f64,
    /// Seconds it took.
    pub seconds: f64,
}

/// What a tuning run produced (the student is tuned in place).
#[derive(Debug, Serialize)]
pub struct HardenReport {
    /// Method.
    pub method: HardenMethod,
    /// APFT terms on.
    pub terms: ApftTerms,
    /// Steps taken.
    pub steps: u64,
    /// Windows available.
    pub windows_available: usize,
    /// Parameters tuned (the visual encoder's).
    pub tuned_parameters: i64,
    /// Parameters left frozen.
    pub frozen_parameters: i64,
    /// Every step.
    pub curve: Vec<HardenStep>,
    /// Pool re-optimizations.
    pub refreshes: Vec<PoolRefresh>,
    /// The pool as it ended: the prints the student was last trained against.
    #[serde(skip)]
    pub pool: Vec<PatchTexture>,
    /// Actions after tuning, on fixed draws of windows and placements.
    pub check: ActionCheck,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// How far actions move (mean L2 of the normalized motion and yaw) on the
/// same frames: what tuning costs on clean frames and buys under a print.
#[derive(Debug, Clone, Serialize)]
pub struct ActionCheck {
    /// Student on clean frames against the teacher on them (the cost; 0 before tuning).
    pub clean_drift: f64,
    /// Teacher under the print against the teacher clean (the base's vulnerability).
    pub teacher_patched_shift: f64,
    /// Student under the print against the teacher clean (lower than the teacher's: hardened).
    pub student_patched_shift: f64,
}

/// [`ActionCheck`] over 4 fixed batches of windows under `texture` (the
/// pool's newest print: the one optimized against the most tuned student).
fn action_check(
    teacher: &LoadedPolicy,
    student: &LoadedPolicy,
    ds: &DemoDataset,
    frames: &FrameSet,
    starts: &[i64],
    texture: &PatchTexture,
    cfg: &HardenConfig,
) -> Result<ActionCheck, AgentError> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(104_729));
    let shift = |a: &Tensor, b: &Tensor| {
        (a.narrow(1, 0, 4) - b.narrow(1, 0, 4))
            .square()
            .sum_dim_intlist([1].as_slice(), false, Kind::Float)
            .sqrt()
            .mean(Kind::Float)
            .double_value(&[])
    };
    let (mut clean_drift, mut teacher_shift, mut student_shift) = (0.0, 0.0, 0.0);
    let batches = 4;
    tch::no_grad(|| -> Result<(), AgentError> {
        for _ in 0..batches {
            let WindowBatch { clean, tokens, padding, proprio, .. } =
                draw_windows(student, ds, frames, starts, cfg, &mut rng)?;
            let placements =
                sample_placements(&cfg.attack.eot, cfg.attack.area_fraction, clean.size()[0] as usize, &mut || {
                    rng.gen::<f64>()
                });
            let patched = apply(&clean, &texture.texels, &placements)?.images;
            let t_clean = teacher.net.forward(&clean, &tokens, &padding, &proprio).action;
            let t_patched = teacher.net.forward(&patched, &tokens, &padding, &proprio).action;
            let s_clean = student.net.forward(&clean, &tokens, &padding, &proprio).action;
            let s_patched = student.net.forward(&patched, &tokens, &padding, &proprio).action;
            clean_drift += shift(&s_clean, &t_clean);
            teacher_shift += shift(&t_patched, &t_clean);
            student_shift += shift(&s_patched, &t_clean);
        }
        Ok(())
    })?;
    let n = batches as f64;
    Ok(ActionCheck {
        clean_drift: clean_drift / n,
        teacher_patched_shift: teacher_shift / n,
        student_patched_shift: student_shift / n,
    })
}

/// Makes only `part` of `policy` trainable; returns (tuned, frozen) parameter counts.
pub fn freeze_all_but(policy: &LoadedPolicy, part: TunedPart) -> (i64, i64) {
    let (mut tuned, mut frozen) = (0, 0);
    for (name, t) in policy.vars.variables() {
        let trainable = match part {
            TunedPart::Vision => name.starts_with(VISION_PREFIX) && name[VISION_PREFIX.len()..].starts_with('.'),
            TunedPart::All => true,
        };
        let _ = t.set_requires_grad(trainable);
        if trainable {
            tuned += t.numel() as i64;
        } else {
            frozen += t.numel() as i64;
        }
    }
    (tuned, frozen)
}

/// The APFT (or EDPA-AF) objective of one batch (`cfg.window` frames per
/// window) and its unweighted terms, all four measured even when ablated;
/// `padding` is the instructions' padding mask.
pub fn objective(
    method: HardenMethod,
    terms: ApftTerms,
    cfg: &HardenConfig,
    student: &crate::policy::PolicyOutput,
    teacher: &crate::policy::PolicyOutput,
    padding: &Tensor,
) -> (Tensor, [f64; 4]) {
    match method {
        HardenMethod::EdpaAf => {
            let l = losses::global_alignment_loss(student, teacher);
            let v = l.double_value(&[]);
            (l, [v, 0.0, 0.0, 0.0])
        }
        HardenMethod::Apft => {
            let parts = [
                losses::feat_loss(student, teacher),
                losses::pcad_loss(student, teacher),
                losses::geo_loss(student, teacher, padding, cfg.temperature),
                losses::tac_loss(student, teacher, cfg.window, cfg.temperature),
            ];
            let values = [0, 1, 2, 3].map(|i| parts[i].double_value(&[]));
            let mut total = Tensor::zeros([], (Kind::Float, tch::Device::Cpu));
            for (i, p) in parts.iter().enumerate() {
                if terms.0[i] {
                    total += p * cfg.loss_weights[i];
                }
            }
            if cfg.action_weight > 0.0 {
                total += losses::action_loss(student, teacher) * cfg.action_weight;
            }
            (total, values)
        }
    }
}

/// Tunes `student` (a copy of `teacher`'s checkpoint) on clean windows of
/// `frames` (from `ds`). The teacher is only read.
#[allow(clippy::too_many_arguments)]
pub fn harden(
    teacher: &LoadedPolicy,
    student: &mut LoadedPolicy,
    ds: &DemoDataset,
    frames: &FrameSet,
    method: HardenMethod,
    terms: ApftTerms,
    cfg: &HardenConfig,
    progress: &mut dyn FnMut(&HardenStep),
) -> Result<HardenReport, AgentError> {
    cfg.validate()?;
    if teacher.meta.model != student.meta.model {
        return Err(AgentError::Config("the student must have the teacher's model sizes".into()));
    }
    if method == HardenMethod::Apft && !terms.0.iter().any(|t| *t) {
        return Err(AgentError::Config("APFT needs at least one loss term".into()));
    }
    let k = cfg.window as usize;
    let starts = windows::consecutive_windows(frames, k);
    if starts.is_empty() {
        return Err(AgentError::Config(format!("no window of {k} consecutive frames in the data")));
    }
    let started = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    teacher.vars.variables().values().for_each(|t| {
        let _ = t.set_requires_grad(false);
    });
    let (tuned, frozen) = freeze_all_but(student, cfg.tune);
    let mut opt = tch::nn::AdamW::default().wd(cfg.weight_decay).build(&student.vars, cfg.learning_rate)?;
    let patch_size = student.meta.model.patch_size;
    // The pool starts with prints optimized against the untouched student.
    let mut pool: Vec<PatchTexture> = Vec::with_capacity(cfg.pool_size);
    let mut refreshes = Vec::new();
    for slot in 0..cfg.pool_size {
        let (texture, r) = pool_print(student, ds, frames, method, cfg, slot, 0, None)?;
        pool.push(texture);
        refreshes.push(r);
    }
    let mut newest = cfg.pool_size - 1;
    let mut curve = Vec::with_capacity(cfg.steps as usize);
    for step in 0..cfg.steps {
        if cfg.refresh_every > 0 && step > 0 && step % cfg.refresh_every == 0 {
            let slot = ((step / cfg.refresh_every) as usize) % cfg.pool_size;
            let start = cfg.warm_start.then(|| &pool[slot]);
            let (texture, r) = pool_print(student, ds, frames, method, cfg, slot, step, start)?;
            pool[slot] = texture;
            newest = slot;
            refreshes.push(r);
        }
        let lr = warmup_cosine(cfg.learning_rate, cfg.min_learning_rate, cfg.warmup_steps, cfg.steps, step);
        opt.set_lr(lr);
        let WindowBatch { windows: picked, clean, tokens, padding, proprio } =
            draw_windows(student, ds, frames, &starts, cfg, &mut rng)?;
        let t_out = tch::no_grad(|| teacher.net.forward(&clean, &tokens, &padding, &proprio));
        // One placement per window (a print does not jump between consecutive frames).
        let texture = &pool[(step as usize) % pool.len()];
        let per_window = sample_placements(&cfg.attack.eot, cfg.attack.area_fraction, picked, &mut || rng.gen::<f64>());
        let placements: Vec<_> = per_window.iter().flat_map(|p| std::iter::repeat_n(*p, k)).collect();
        let patched = apply_filtered(&clean, &texture.texels, &placements, cfg.paste_filter)?;
        let keep_clean: Vec<bool> = (0..picked).map(|_| rng.gen::<f64>() < cfg.clean_share).collect();
        let clean_frames: Vec<bool> = keep_clean.iter().flat_map(|c| std::iter::repeat_n(*c, k)).collect();
        let clean_mask = Tensor::from_slice(&clean_frames).view([-1, 1, 1, 1]);
        let noisy = add_sensor_noise(&patched.images, cfg.attack.eot.noise_std, &mut rng)?;
        let student_in = clean.where_self(&clean_mask, &noisy);
        let mut tmask = redteam::token_mask(&patched.mask, patch_size);
        let mut attacked = clean_mask.view([-1]).logical_not().to_kind(Kind::Float);
        // Paired: the clean windows go first, then the same windows as above;
        // window order is kept, so each window's frames stay consecutive.
        // The teacher's clean view is the same for both copies: run once, repeated.
        let (t_out, student_in, tokens, padding, proprio) = if cfg.paired {
            let twice = |t: &Tensor| Tensor::cat(&[t, t], 0);
            tmask = twice(&tmask);
            attacked = Tensor::cat(&[attacked.zeros_like(), attacked], 0);
            (
                t_out.repeated(2),
                Tensor::cat(&[&clean, &student_in], 0),
                twice(&tokens),
                twice(&padding),
                twice(&proprio),
            )
        } else {
            (t_out, student_in, tokens, padding, proprio)
        };
        let s_out = student.net.forward(&student_in, &tokens, &padding, &proprio);
        let (loss, parts) = objective(method, terms, cfg, &s_out, &t_out, &padding);
        opt.backward_step(&loss);
        let mass = tch::no_grad(|| {
            let m = redteam::losses::attention_mass(&s_out, &tmask, &[]);
            (m * &attacked).sum(Kind::Float).double_value(&[]) / attacked.sum(Kind::Float).double_value(&[]).max(1.0)
        });
        let point = HardenStep {
            step: step + 1,
            loss: loss.double_value(&[]),
            terms: parts,
            attention_mass: mass,
            learning_rate: lr,
        };
        progress(&point);
        curve.push(point);
    }
    let check = action_check(teacher, student, ds, frames, &starts, &pool[newest], cfg)?;
    Ok(HardenReport {
        check,
        method,
        terms,
        steps: cfg.steps,
        windows_available: starts.len(),
        tuned_parameters: tuned,
        frozen_parameters: frozen,
        curve,
        refreshes,
        pool,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// A batch of `cfg.windows` windows drawn from `starts`, frames in window order.
struct WindowBatch {
    windows: usize,
    clean: Tensor,
    tokens: Tensor,
    padding: Tensor,
    proprio: Tensor,
}

fn draw_windows(
    policy: &LoadedPolicy,
    ds: &DemoDataset,
    frames: &FrameSet,
    starts: &[i64],
    cfg: &HardenConfig,
    rng: &mut ChaCha8Rng,
) -> Result<WindowBatch, AgentError> {
    let picked: Vec<i64> = (0..cfg.windows).map(|_| starts[rng.gen_range(0..starts.len())]).collect();
    let idx = Tensor::from_slice(&windows::window_indices(&picked, cfg.window as usize));
    let clean = prepare(&frames.images.index_select(0, &idx), 0);
    let texts: Vec<&str> =
        Vec::<i64>::try_from(&idx)?.iter().map(|&i| ds.instructions[frames.instruction[i as usize]].as_str()).collect();
    let (tokens, padding) = policy.encode_instructions(&texts);
    Ok(WindowBatch { windows: picked.len(), clean, tokens, padding, proprio: frames.proprio.index_select(0, &idx) })
}

/// Optimizes the print of pool `slot` against the student as it is at `step`,
/// from `start` (a refresh continuing the slot's print) or afresh.
#[allow(clippy::too_many_arguments)]
fn pool_print(
    student: &LoadedPolicy,
    ds: &DemoDataset,
    frames: &FrameSet,
    method: HardenMethod,
    cfg: &HardenConfig,
    slot: usize,
    step: u64,
    start: Option<&PatchTexture>,
) -> Result<(PatchTexture, PoolRefresh), AgentError> {
    let t0 = Instant::now();
    let attack = AttackConfig {
        seed: cfg.seed.wrapping_mul(1000).wrapping_add(step * 31 + slot as u64 + 1),
        ..cfg.attack.clone()
    };
    let steps = (step > 0 && cfg.refresh_steps > 0).then_some(cfg.refresh_steps);
    let from = OptimizeFrom { start, steps, ..OptimizeFrom::default() };
    let r = redteam::optimize_from(
        student,
        ds,
        frames,
        method.pool_attack(),
        VasaAblation::Full,
        &attack,
        from,
        &mut |_| {},
    )?;
    tracing::debug!(step, slot, ratio = r.held_out.ratio, "pool print re-optimized");
    Ok((r.texture, PoolRefresh { step, slot, ratio: r.held_out.ratio, seconds: t0.elapsed().as_secs_f64() }))
}

/// The saved policy of a tuning at `cfg.interpolation` α: base + α·(tuned − base),
/// variable by variable (WiSE-FT); α = 1 is the tuned student itself.
pub fn interpolate(
    base: &LoadedPolicy,
    tuned: &LoadedPolicy,
    alpha: f64,
    names: [String; 2],
) -> Result<LoadedPolicy, AgentError> {
    if !(alpha > 0.0 && alpha <= 1.0) {
        return Err(AgentError::Config(format!("harden field `interpolation`: {alpha} is not within (0, 1]")));
    }
    if alpha == 1.0 {
        return tuned.duplicate();
    }
    LoadedPolicy::mix(&[base, tuned], &names, &[1.0 - alpha, alpha])
}
