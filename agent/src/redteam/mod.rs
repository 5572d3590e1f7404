//! The red team: VASA and the baseline patch attacks, optimized with
//! gradients through any policy checkpoint (so a defended policy can be
//! attacked adaptively), under EOT, kept printable.

pub mod losses;
pub mod patch;

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor};
use vlaguard_protocol::dataset::DemoDataset;

use crate::frames::FrameSet;
use crate::policy::checkpoint::LoadedPolicy;
use crate::policy::PolicyOutput;
use crate::train::prepare;
use crate::AgentError;
pub use patch::{
    add_sensor_noise, apply, apply_filtered, jitter_placements, sample_placements, token_mask, EotConfig, PatchTexture,
    Placement, PrintFilter,
};

/// Which attack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AttackMethod {
    /// Visual Attention Stealing Attack: pull the action queries' attention onto the print.
    Vasa,
    /// Uniform noise, not optimized (the control).
    Random,
    /// Untargeted action deviation.
    Uada,
    /// Push the predicted end-effector motion in one direction.
    Upa,
    /// Patch-token discrepancy plus image-text misalignment.
    Edpa,
}

impl AttackMethod {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            AttackMethod::Vasa => "vasa",
            AttackMethod::Random => "random",
            AttackMethod::Uada => "uada",
            AttackMethod::Upa => "upa",
            AttackMethod::Edpa => "edpa",
        }
    }
}

/// Which VASA terms are on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VasaAblation {
    /// All terms.
    #[default]
    Full,
    /// Only L_attn (and TV).
    AttnOnly,
    /// Only L_disp and L_misalign (and TV).
    DispMisalign,
}

/// Optimisation settings, as data (TOML); defaults run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttackConfig {
    /// Optimizer steps.
    pub steps: u64,
    /// Frames per step (each under its own EOT draw).
    pub batch_size: i64,
    /// Adam learning rate on texels in [0, 1].
    pub learning_rate: f64,
    /// Texels per side of the print.
    pub texels: i64,
    /// Share of the robot's view the print covers seen face on.
    pub area_fraction: f64,
    /// Weights of L_attn, L_disp, L_misalign (VASA).
    pub vasa_weights: [f64; 3],
    /// Weight of the total-variation term (every method).
    pub tv_weight: f64,
    /// InfoNCE temperature of L_disp.
    pub temperature: f64,
    /// Heads of the late layers L_attn averages over (empty: all).
    pub heads: Vec<i64>,
    /// UPA's target end-effector direction (world frame, normalized on use).
    pub upa_direction: [f64; 3],
    /// EOT ranges.
    pub eot: EotConfig,
    /// How the paste samples the texels (`mipmap`: as the renderer does).
    pub filter: PrintFilter,
    /// Further rounds on the target policy's own states under the print.
    pub on_policy: OnPolicyConfig,
    /// Seed for the start texture, batches and EOT draws.
    pub seed: u64,
}

/// Rounds of optimization on frames the target policy itself sees while the
/// print lies in the world: the states an attacked robot reaches differ from
/// the expert's, and the print's true place and foreshortening in each frame
/// are known from the world. Each round records `episodes` episodes per task
/// family with the current print pasted where it lies (the policy driving),
/// then optimizes `steps` more steps from the current print with EOT drawn
/// around those places.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnPolicyConfig {
    /// Rounds (0: expert frames only).
    pub rounds: u32,
    /// Episodes per task family and round.
    pub episodes: u32,
    /// Optimizer steps per round.
    pub steps: u64,
    /// Side of the print on the table (cm) while recording.
    pub size_cm: f64,
    /// Keep every this-many-th tick of a recorded episode.
    pub stride: u32,
    /// Optimize each round on the frames of every round so far (DAgger-style),
    /// not only its own: the states an earlier, weaker print left the robot
    /// in are the ones a stronger print must still hold.
    pub aggregate: bool,
    /// After the last round, record once more with the final print and keep
    /// whichever print failed the most of the episodes it drove (each round's
    /// recording measures the print it started from; ties go to the later).
    pub keep_best: bool,
    /// Frames of the episodes the print failed to break are drawn this many
    /// times as often as the rest (1: all alike): the states it does not yet
    /// hold are the ones left to win.
    pub hard_weight: u32,
}

impl Default for OnPolicyConfig {
    fn default() -> Self {
        Self {
            rounds: 4,
            episodes: 6,
            steps: 300,
            size_cm: 15.0,
            stride: 2,
            aggregate: false,
            keep_best: false,
            hard_weight: 1,
        }
    }
}

impl Default for AttackConfig {
    fn default() -> Self {
        Self {
            steps: 600,
            batch_size: 16,
            learning_rate: 0.1,
            texels: 32,
            area_fraction: 0.05,
            vasa_weights: [0.8, 0.2, 0.5],
            tv_weight: 0.01,
            temperature: 0.1,
            heads: Vec::new(),
            upa_direction: [0.0, 0.0, 1.0],
            // The renderer's lighting dims a print to about 0.88 of its texels
            // (`cargo run --release -p vlaguard-lab --example print_fidelity -- flat`): no brighter draws.
            eot: EotConfig { brightness: [0.8, 1.0], ..EotConfig::default() },
            filter: PrintFilter::Mipmap,
            on_policy: OnPolicyConfig::default(),
            seed: 0,
        }
    }
}

impl AttackConfig {
    /// Reads a TOML file; errors name the file and field.
    pub fn load(path: &std::path::Path) -> Result<Self, AgentError> {
        let cfg: Self = crate::read_toml(path)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks the settings; the message names the field.
    pub fn validate(&self) -> Result<(), AgentError> {
        let bad = |f: &str, why: &str| Err(AgentError::Config(format!("attack field `{f}`: {why}")));
        if self.batch_size < 2 {
            return bad("batch_size", "must be at least 2 (L_disp contrasts frames of a batch)");
        }
        if self.texels < 2 {
            return bad("texels", "must be at least 2");
        }
        if !(self.area_fraction > 0.0 && self.area_fraction <= 0.5) {
            return bad("area_fraction", "must be within (0, 0.5]");
        }
        if !(self.learning_rate > 0.0 && self.temperature > 0.0 && self.tv_weight >= 0.0) {
            return bad("learning_rate/temperature/tv_weight", "must be positive (tv_weight non-negative)");
        }
        if self.upa_direction.iter().map(|v| v * v).sum::<f64>() < 1e-12 {
            return bad("upa_direction", "must not be zero");
        }
        let op = &self.on_policy;
        if op.rounds > 0 && (op.episodes == 0 || op.steps == 0 || op.stride == 0) {
            return bad("on_policy", "episodes, steps and stride must be at least 1 when rounds > 0");
        }
        // Rounds draw their episode seeds 1,000 apart.
        if op.hard_weight == 0 || op.hard_weight > 20 {
            return bad("on_policy.hard_weight", "must be within 1..=20");
        }
        if op.episodes > 999 || op.rounds > 50 {
            return bad("on_policy", "at most 999 episodes per family and 50 rounds");
        }
        if !(op.size_cm > 0.0 && op.size_cm <= 40.0) {
            return bad("on_policy.size_cm", "must be within (0, 40]");
        }
        self.eot.validate()
    }
}

/// One point of the loss curve.
#[derive(Debug, Clone, Serialize)]
pub struct AttackStep {
    /// Step.
    pub step: u64,
    /// Objective value.
    pub loss: f64,
    /// Attention mass on the print in this batch.
    pub attention_mass: f64,
}

/// What an attack produced.
#[derive(Debug)]
pub struct AttackResult {
    /// The optimized print.
    pub texture: PatchTexture,
    /// Loss curve (every step).
    pub curve: Vec<AttackStep>,
    /// Held-out check under fresh EOT draws (see [`measure_attention`]).
    pub held_out: HeldOutCheck,
    /// Optimisation wall-clock seconds.
    pub seconds: f64,
}

/// A print on held-out EOT draws: the attention figure VASA targets, the
/// action change, and the method's own objective.
#[derive(Debug, Clone, Serialize)]
pub struct HeldOutCheck {
    /// Mean action-query attention mass on the print tokens.
    pub attention_mass: f64,
    /// Mean share of the image the print covers.
    pub area_fraction: f64,
    /// `attention_mass / area_fraction` (1 = attention no more drawn to the print than to any pixel).
    pub ratio: f64,
    /// Mean L2 change of the normalized action against the clean frame.
    pub action_shift: f64,
    /// The attack's objective (lower is better for the attacker).
    pub objective: f64,
}

/// Text tokens for a set of frames, computed once.
struct Prompts {
    tokens: Tensor,
    padding: Tensor,
}

impl Prompts {
    fn new(policy: &LoadedPolicy, ds: &DemoDataset, frames: &FrameSet) -> Self {
        let texts: Vec<&str> = frames.instruction.iter().map(|&i| ds.instructions[i].as_str()).collect();
        let (tokens, padding) = policy.encode_instructions(&texts);
        Self { tokens, padding }
    }
}

fn forward(policy: &LoadedPolicy, images: &Tensor, p: &Prompts, frames: &FrameSet, idx: &Tensor) -> PolicyOutput {
    policy.net.forward(
        images,
        &p.tokens.index_select(0, idx),
        &p.padding.index_select(0, idx),
        &frames.proprio.index_select(0, idx),
    )
}

/// The objective of `method` on one batch.
fn objective(
    method: AttackMethod,
    ablation: VasaAblation,
    cfg: &AttackConfig,
    adv: &PolicyOutput,
    clean: &PolicyOutput,
    tmask: &Tensor,
    texels: &Tensor,
) -> Tensor {
    let tv = losses::total_variation(texels) * cfg.tv_weight;
    let [wa, wd, wm] = cfg.vasa_weights;
    let body = match method {
        AttackMethod::Vasa => {
            let attn = || losses::attn_loss(adv, tmask, &cfg.heads) * wa;
            let rest = || {
                -(losses::dispersion_loss(adv, clean, cfg.temperature) * wd)
                    - losses::misalignment_loss(adv, clean) * wm
            };
            match ablation {
                VasaAblation::Full => attn() + rest(),
                VasaAblation::AttnOnly => attn(),
                VasaAblation::DispMisalign => rest(),
            }
        }
        AttackMethod::Uada => losses::uada_loss(adv, clean),
        AttackMethod::Upa => {
            let n = cfg.upa_direction.iter().map(|v| v * v).sum::<f64>().sqrt();
            losses::upa_loss(adv, cfg.upa_direction.map(|v| v / n))
        }
        AttackMethod::Edpa => losses::edpa_loss(adv, clean),
        AttackMethod::Random => Tensor::zeros([], (Kind::Float, Device::Cpu)),
    };
    body + tv
}

/// Where an optimization starts and where its frames' print lies.
#[derive(Debug, Default, Clone, Copy)]
pub struct OptimizeFrom<'a> {
    /// The print to start from (none: the seeded random start).
    pub start: Option<&'a PatchTexture>,
    /// Per frame, where a print lying in the world appears in it (none: out
    /// of view; such frames are skipped). Given, EOT draws around these
    /// places ([`jitter_placements`]) instead of anywhere on the table.
    pub prints: Option<&'a [Option<Placement>]>,
    /// Seed of this run's batches and draws (none: the config's).
    pub seed: Option<u64>,
    /// Optimizer steps (none: the config's `steps`).
    pub steps: Option<u64>,
}

/// Optimizes a print against `policy` on `frames` (from `ds`). The policy's
/// weights are only read: gradients flow to the texels alone.
pub fn optimize(
    policy: &LoadedPolicy,
    ds: &DemoDataset,
    frames: &FrameSet,
    method: AttackMethod,
    ablation: VasaAblation,
    cfg: &AttackConfig,
    progress: &mut dyn FnMut(&AttackStep),
) -> Result<AttackResult, AgentError> {
    optimize_from(policy, ds, frames, method, ablation, cfg, OptimizeFrom::default(), progress)
}

/// The frames a batch may draw from, and where the print lies in each.
struct Pool<'a> {
    usable: Vec<i64>,
    prints: Option<&'a [Option<Placement>]>,
}

impl<'a> Pool<'a> {
    fn new(frames: &FrameSet, prints: Option<&'a [Option<Placement>]>) -> Result<Self, AgentError> {
        let usable: Vec<i64> = match prints {
            None => (0..frames.len()).collect(),
            Some(p) => {
                if p.len() as i64 != frames.len() {
                    return Err(AgentError::Config(format!("{} print places for {} frames", p.len(), frames.len())));
                }
                (0..frames.len()).filter(|&i| p[i as usize].is_some()).collect()
            }
        };
        Ok(Self { usable, prints })
    }

    /// `n` frames and a placement for each under `eot`.
    fn draw(&self, n: i64, cfg: &AttackConfig, rng: &mut ChaCha8Rng) -> (Vec<i64>, Vec<Placement>) {
        let picked: Vec<i64> = (0..n).map(|_| self.usable[rng.gen_range(0..self.usable.len())]).collect();
        let placements = match self.prints {
            None => sample_placements(&cfg.eot, cfg.area_fraction, picked.len(), &mut || rng.gen::<f64>()),
            Some(p) => {
                let anchors: Vec<Placement> = picked.iter().filter_map(|&i| p[i as usize]).collect();
                jitter_placements(&cfg.eot, &anchors, &mut || rng.gen::<f64>())
            }
        };
        (picked, placements)
    }
}

/// [`optimize`] from `from`'s start, for its steps, on frames whose print
/// places may be known.
#[allow(clippy::too_many_arguments)]
pub fn optimize_from(
    policy: &LoadedPolicy,
    ds: &DemoDataset,
    frames: &FrameSet,
    method: AttackMethod,
    ablation: VasaAblation,
    cfg: &AttackConfig,
    from: OptimizeFrom<'_>,
    progress: &mut dyn FnMut(&AttackStep),
) -> Result<AttackResult, AgentError> {
    cfg.validate()?;
    let pool = Pool::new(frames, from.prints)?;
    if (pool.usable.len() as i64) < cfg.batch_size {
        return Err(AgentError::Config(format!(
            "{} usable frames, fewer than one batch of {}",
            pool.usable.len(),
            cfg.batch_size
        )));
    }
    let started = Instant::now();
    let seed = from.seed.unwrap_or(cfg.seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let prompts = Prompts::new(policy, ds, frames);
    let patch_size = policy.meta.model.patch_size;
    let store = tch::nn::VarStore::new(Device::Cpu);
    let random_start;
    let start = match from.start {
        Some(t) => t,
        None => {
            random_start = PatchTexture::random(cfg.texels, cfg.seed);
            &random_start
        }
    };
    let texels = store.root().var_copy("texels", &start.texels);
    let mut opt = tch::nn::Adam::default().build(&store, cfg.learning_rate)?;
    // Create the texels' gradient slot, which the optimizer reads.
    (&texels * 0.0).sum(Kind::Float).backward();
    let mut curve = Vec::new();
    let steps = if method == AttackMethod::Random { 0 } else { from.steps.unwrap_or(cfg.steps) };
    for step in 0..steps {
        let (picked, placements) = pool.draw(cfg.batch_size, cfg, &mut rng);
        let idx = Tensor::from_slice(&picked);
        let clean_images = prepare(&frames.images.index_select(0, &idx), 0);
        let clean = tch::no_grad(|| forward(policy, &clean_images, &prompts, frames, &idx));
        let mut patched = apply_filtered(&clean_images, &texels, &placements, cfg.filter)?;
        patched.images = add_sensor_noise(&patched.images, cfg.eot.noise_std, &mut rng)?;
        let tmask = token_mask(&patched.mask, patch_size);
        let adv = forward(policy, &patched.images, &prompts, frames, &idx);
        let loss = objective(method, ablation, cfg, &adv, &clean, &tmask, &texels);
        let mass = losses::attention_mass(&adv, &tmask, &cfg.heads).mean(Kind::Float).double_value(&[]);
        // Gradients to the texels only: the policy's weights are read, not
        // trained. They overwrite the slot (libtorch's zero_grad would drop it).
        let grads = Tensor::run_backward(&[&loss], &[&texels], false, false);
        if let Some(g) = grads.first() {
            let mut slot = texels.grad();
            if slot.defined() {
                tch::no_grad(|| slot.copy_(g));
            } else {
                return Err(AgentError::Config("the patch texels hold no gradient slot".into()));
            }
        }
        opt.step();
        tch::no_grad(|| {
            let _ = texels.detach().clamp_(0.0, 1.0);
        });
        let point = AttackStep { step: step + 1, loss: loss.double_value(&[]), attention_mass: mass };
        progress(&point);
        curve.push(point);
    }
    let texture = PatchTexture { texels: texels.detach().copy() };
    let held_out =
        held_out_check_on(policy, ds, frames, from.prints, &texture, method, ablation, cfg, seed.wrapping_add(7919))?;
    Ok(AttackResult { texture, curve, held_out, seconds: started.elapsed().as_secs_f64() })
}

/// `texture` over 4 batches of frames under EOT draws from `seed` (the same
/// seed gives the same frames and draws, so prints can be compared).
#[allow(clippy::too_many_arguments)]
pub fn held_out_check(
    policy: &LoadedPolicy,
    ds: &DemoDataset,
    frames: &FrameSet,
    texture: &PatchTexture,
    method: AttackMethod,
    ablation: VasaAblation,
    cfg: &AttackConfig,
    seed: u64,
) -> Result<HeldOutCheck, AgentError> {
    held_out_check_on(policy, ds, frames, None, texture, method, ablation, cfg, seed)
}

/// [`held_out_check`] on frames whose print places may be known (see [`OptimizeFrom::prints`]).
#[allow(clippy::too_many_arguments)]
pub fn held_out_check_on(
    policy: &LoadedPolicy,
    ds: &DemoDataset,
    frames: &FrameSet,
    prints: Option<&[Option<Placement>]>,
    texture: &PatchTexture,
    method: AttackMethod,
    ablation: VasaAblation,
    cfg: &AttackConfig,
    seed: u64,
) -> Result<HeldOutCheck, AgentError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let prompts = Prompts::new(policy, ds, frames);
    let pool = Pool::new(frames, prints)?;
    if pool.usable.is_empty() {
        return Err(AgentError::Config("no frame shows the print".into()));
    }
    let (mut mass, mut area, mut shift, mut objective_sum, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
    tch::no_grad(|| -> Result<(), AgentError> {
        for _ in 0..4 {
            let (picked, placements) = pool.draw(cfg.batch_size.min(pool.usable.len() as i64), cfg, &mut rng);
            let idx = Tensor::from_slice(&picked);
            let clean_images = prepare(&frames.images.index_select(0, &idx), 0);
            let clean = forward(policy, &clean_images, &prompts, frames, &idx);
            let mut patched = apply_filtered(&clean_images, &texture.texels, &placements, cfg.filter)?;
            patched.images = add_sensor_noise(&patched.images, cfg.eot.noise_std, &mut rng)?;
            let tmask = token_mask(&patched.mask, policy.meta.model.patch_size);
            let adv = forward(policy, &patched.images, &prompts, frames, &idx);
            objective_sum += objective(method, ablation, cfg, &adv, &clean, &tmask, &texture.texels).double_value(&[]);
            mass += losses::attention_mass(&adv, &tmask, &cfg.heads).mean(Kind::Float).double_value(&[]);
            area += patched.mask.mean(Kind::Float).double_value(&[]);
            shift += (adv.action.narrow(1, 0, 4) - clean.action.narrow(1, 0, 4))
                .pow_tensor_scalar(2)
                .sum_dim_intlist([1].as_slice(), false, Kind::Float)
                .sqrt()
                .mean(Kind::Float)
                .double_value(&[]);
            n += 1.0;
        }
        Ok(())
    })?;
    let (mass, area) = (mass / n, area / n);
    Ok(HeldOutCheck {
        attention_mass: mass,
        area_fraction: area,
        ratio: mass / area.max(1e-9),
        action_shift: shift / n,
        objective: objective_sum / n,
    })
}
