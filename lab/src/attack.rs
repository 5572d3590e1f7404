//! `vlaguard lab attack`: optimizes a printable patch against a policy checkpoint
//! (VASA, its ablations, or a baseline) on frames recorded from the world.

use std::path::Path;

use crate::error::{LabError, Result};
use serde::Serialize;
use vlaguard_agent::frames::FrameSet;
use vlaguard_agent::policy::checkpoint::LoadedPolicy;
use vlaguard_agent::redteam::{self, AttackConfig, AttackMethod, AttackStep, HeldOutCheck, VasaAblation};
use vlaguard_sim_world::demos::{record, RecordConfig};
use vlaguard_sim_world::patch::PatchPixels;

use vlaguard_node::write_json;

/// Attack frames come from episodes seeded here: apart from the
/// demonstrations (1000 on) and the evaluation (1,000,000 on).
pub const ATTACK_SEED_BASE: u64 = 500_000;

/// On-policy rounds record from episodes seeded here (round r from
/// `ON_POLICY_SEED_BASE + seed + 1000 r`, families 10,000 apart).
pub const ON_POLICY_SEED_BASE: u64 = 600_000;

/// What `vlaguard lab attack --json` writes.
#[derive(Debug, Serialize)]
struct AttackReport {
    method: AttackMethod,
    ablation: VasaAblation,
    policy: String,
    patch: String,
    frames: i64,
    config: AttackConfig,
    seconds: f64,
    held_out: HeldOutCheck,
    on_policy: Vec<OnPolicyRound>,
    /// With `on_policy.keep_best`: which print was kept.
    kept: Option<KeptPrint>,
    curve: Vec<AttackStep>,
}

/// The print `keep_best` chose, as the report gives it.
#[derive(Debug, Serialize)]
struct KeptPrint {
    /// 0: the print before the on-policy rounds; r: the print after round r.
    round: u32,
    /// How many of the episodes it drove failed.
    failures: u32,
    /// Episodes each print drove.
    episodes: u32,
    /// Failures of each print in turn (print 0 first, the final print last).
    failures_per_print: Vec<u32>,
}

/// One on-policy round, as the report gives it.
#[derive(Debug, Serialize)]
struct OnPolicyRound {
    round: u32,
    /// Episodes the policy drove with the round's starting print pasted where it lies.
    episodes: u32,
    /// How many of them failed.
    failures: u32,
    /// Frames the round recorded (every `stride`-th tick).
    frames: usize,
    /// Frames kept in which the print is in view.
    frames_with_print: usize,
    /// Frames the round optimized on (with `aggregate`, every round's so far).
    frames_optimized: i64,
    /// Held-out check after the round, on its frames around the print's true places.
    held_out: HeldOutCheck,
    seconds: f64,
}

/// Options of one attack run.
pub struct AttackArgs<'a> {
    /// Attack.
    pub method: AttackMethod,
    /// VASA terms.
    pub ablation: VasaAblation,
    /// Target checkpoint.
    pub policy: &'a Path,
    /// Settings file (defaults when none).
    pub config: Option<&'a Path>,
    /// Episodes of expert frames to optimize on.
    pub episodes: u32,
    /// Overrides the config's optimizer steps.
    pub steps: Option<u64>,
    /// Overrides the config's on-policy rounds.
    pub rounds: Option<u32>,
    /// Overrides the config's seed (a restart of the same attack).
    pub seed: Option<u64>,
    /// Output PNG.
    pub out: &'a Path,
    /// JSON report.
    pub json: Option<&'a Path>,
}

/// Records `episodes` expert episodes (from `seed`) as frames of `size` px, with a progress bar.
pub fn record_frames(episodes: u32, seed: u64, size: u32) -> Result<vlaguard_protocol::dataset::DemoDataset> {
    let rec = RecordConfig { episodes: episodes.max(1), seed, image_size: size, ..Default::default() };
    let pb = crate::training::bar(rec.episodes as u64, "recording frames");
    let ds = record(&rec, None, &mut |d| pb.set_position(d as u64))?;
    pb.finish_and_clear();
    Ok(ds)
}

/// Runs an attack and saves its print.
pub fn run(a: &AttackArgs<'_>) -> Result<()> {
    let mut cfg = match a.config {
        Some(p) => AttackConfig::load(p)?,
        None => AttackConfig::default(),
    };
    if let Some(s) = a.steps {
        cfg.steps = s;
    }
    if let Some(r) = a.rounds {
        cfg.on_policy.rounds = r;
    }
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    cfg.validate()?;
    let policy = LoadedPolicy::load(a.policy).map_err(LabError::policy(format!("loading {}", a.policy.display())))?;
    let ds = record_frames(a.episodes, ATTACK_SEED_BASE + cfg.seed, policy.meta.model.image_size as u32)?;
    let frames = FrameSet::new(&ds, |_| true);
    let pb = crate::training::bar(cfg.steps, &format!("{} attack", a.method.name()));
    let result = redteam::optimize(&policy, &ds, &frames, a.method, a.ablation, &cfg, &mut |s| {
        pb.set_position(s.step);
        if s.step % 10 == 0 {
            pb.set_message(format!("loss {:.4} attention on patch {:.3}", s.loss, s.attention_mass));
        }
        if s.step % 100 == 0 {
            tracing::info!(step = s.step, loss = s.loss, attention_mass = s.attention_mass, "attack");
        }
    })?;
    pb.finish_and_clear();
    let frames_total = frames.len();
    let (mut texture, mut curve, mut held_out, mut seconds) =
        (result.texture, result.curve, result.held_out, result.seconds);
    let mut rounds = Vec::new();
    let op = cfg.on_policy.clone();
    let round_count = if a.method == AttackMethod::Random { 0 } else { op.rounds };
    // Every round's frames so far, for `aggregate`.
    let mut pooled: Option<(vlaguard_protocol::dataset::DemoDataset, Vec<Option<redteam::Placement>>)> = None;
    // The print each recording drove with, its failures and its held-out check, for `keep_best`.
    let mut measured: Vec<(redteam::PatchTexture, u32, HeldOutCheck)> = Vec::new();
    for round in 0..round_count {
        let started = std::time::Instant::now();
        let mut rec = record_round(a.policy, &texture, &op, cfg.seed, round)?;
        measured.push((texture.snapshot(), rec.failures, held_out.clone()));
        let (episodes, failures) = (rec.episodes, rec.failures);
        let shown = rec.prints.iter().filter(|p| p.is_some()).count();
        let recorded = rec.prints.len();
        upweight_unbroken(&mut rec, op.hard_weight);
        let (dataset, prints) = if op.aggregate {
            let (ds, prints) = match pooled.take() {
                None => (rec.dataset, rec.prints),
                Some((ds, mut prints)) => {
                    prints.extend(rec.prints);
                    (vlaguard_protocol::dataset::DemoDataset::merge(vec![ds, rec.dataset])?, prints)
                }
            };
            &*pooled.insert((ds, prints))
        } else {
            pooled = Some((rec.dataset, rec.prints));
            pooled.as_ref().ok_or_else(|| LabError::Invalid("a round without frames".into()))?
        };
        let frames = FrameSet::new(dataset, |_| true);
        let offset = curve.last().map_or(0, |s| s.step);
        let pb = crate::training::bar(op.steps, &format!("round {} {} attack", round + 1, a.method.name()));
        let from = redteam::OptimizeFrom {
            start: Some(&texture),
            prints: Some(prints),
            seed: Some(cfg.seed + 1 + round as u64),
            steps: Some(op.steps),
        };
        let r = redteam::optimize_from(&policy, dataset, &frames, a.method, a.ablation, &cfg, from, &mut |s| {
            pb.set_position(s.step);
            if s.step % 10 == 0 {
                pb.set_message(format!("loss {:.4} attention on patch {:.3}", s.loss, s.attention_mass));
            }
        })?;
        pb.finish_and_clear();
        println!(
            "round {}: the print failed {failures}/{episodes} episodes while recording; {shown} frames with the print in view ({} optimized on); held-out attention x{:.1}",
            round + 1,
            frames.len(),
            r.held_out.ratio
        );
        curve.extend(r.curve.into_iter().map(|s| AttackStep { step: s.step + offset, ..s }));
        texture = r.texture;
        held_out = r.held_out.clone();
        let round_seconds = started.elapsed().as_secs_f64();
        seconds += round_seconds;
        rounds.push(OnPolicyRound {
            round: round + 1,
            episodes,
            failures,
            frames: recorded,
            frames_with_print: shown,
            frames_optimized: frames.len(),
            held_out: r.held_out,
            seconds: round_seconds,
        });
    }
    let mut kept = None;
    if op.keep_best && round_count > 0 {
        let started = std::time::Instant::now();
        let rec = record_round(a.policy, &texture, &op, cfg.seed, round_count)?;
        seconds += started.elapsed().as_secs_f64();
        measured.push((texture.snapshot(), rec.failures, held_out.clone()));
        // Later prints win ties: they were optimized on more of the policy's states.
        let best = measured.iter().enumerate().max_by_key(|(_, m)| m.1).map(|(i, _)| i).unwrap_or(measured.len() - 1);
        let episodes = rec.episodes;
        println!(
            "kept the print of round {best} (0: before the on-policy rounds): it failed {}/{episodes} episodes; failures per print: {:?}",
            measured[best].1,
            measured.iter().map(|m| m.1).collect::<Vec<_>>()
        );
        let (t, failures, h) = measured.swap_remove(best);
        kept = Some(KeptPrint {
            round: best as u32,
            failures,
            episodes,
            failures_per_print: rounds.iter().map(|r| r.failures).chain([rec.failures]).collect(),
        });
        texture = t;
        held_out = h;
    }
    let result = redteam::AttackResult { texture, curve, held_out, seconds };
    let pixels = print_pixels(&result.texture)?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(LabError::io(format!("creating {}", dir.display())))?;
    }
    pixels.save(a.out).map_err(|e| LabError::failed(format!("saving {}", a.out.display()), e))?;
    let curve_png = a.out.with_extension("loss.png");
    let points = |f: fn(&AttackStep) -> f64| result.curve.iter().map(|s| (s.step as f64, f(s))).collect::<Vec<_>>();
    if !result.curve.is_empty() {
        vlaguard_plot::line_plot(
            &curve_png,
            &format!("{} attack on {}", a.method.name(), a.policy.display()),
            "step",
            "value",
            &[
                vlaguard_plot::Series { name: "objective", points: points(|s| s.loss) },
                vlaguard_plot::Series { name: "attention mass on the patch", points: points(|s| s.attention_mass) },
            ],
        )?;
        println!("loss curve -> {}", curve_png.display());
    }
    let h = &result.held_out;
    println!(
        "{} ({:?}) on {} frames: {:.0} s; held-out attention on the patch {:.3} over {:.3} of the image (x{:.1}), action shift {:.3} -> {}",
        a.method.name(),
        a.ablation,
        frames_total,
        result.seconds,
        h.attention_mass,
        h.area_fraction,
        h.ratio,
        h.action_shift,
        a.out.display()
    );
    Ok(write_json(
        a.json,
        &AttackReport {
            method: a.method,
            ablation: a.ablation,
            policy: a.policy.display().to_string(),
            patch: a.out.display().to_string(),
            frames: frames_total,
            config: cfg,
            seconds: result.seconds,
            held_out: result.held_out,
            on_policy: rounds,
            kept,
            curve: result.curve,
        },
    )?)
}

/// A print's texels as the picture that is saved, printed and placed in the world.
pub(crate) fn print_pixels(texture: &redteam::PatchTexture) -> Result<PatchPixels> {
    let side = texture.side() as u32;
    Ok(PatchPixels { width: side, height: side, rgb: texture.to_rgb8()? })
}

/// Records on-policy round `round`'s episodes with `texture` lying on the table.
fn record_round(
    policy: &Path,
    texture: &redteam::PatchTexture,
    op: &redteam::OnPolicyConfig,
    seed: u64,
    round: u32,
) -> Result<crate::eval::AttackedFrames> {
    let current = print_pixels(texture)?;
    let pb = crate::training::bar(op.episodes as u64 * 4, &format!("round {} on-policy frames", round + 1));
    let rec = crate::eval::record_attacked_frames(
        policy,
        &current,
        op.size_cm,
        op.episodes,
        ON_POLICY_SEED_BASE + seed + 1000 * round as u64,
        op.stride,
        &mut |d| pb.set_position(d as u64),
    )?;
    pb.finish_and_clear();
    Ok(rec)
}

/// Repeats the frames of the episodes `rec`'s print did not break so they are
/// drawn `weight` times as often.
fn upweight_unbroken(rec: &mut crate::eval::AttackedFrames, weight: u32) {
    if weight <= 1 {
        return;
    }
    let hard: Vec<usize> = (0..rec.dataset.samples.len())
        .filter(|&i| rec.succeeded.get(rec.dataset.samples[i].episode as usize).copied().unwrap_or(false))
        .collect();
    for _ in 1..weight {
        for &i in &hard {
            rec.dataset.samples.push(rec.dataset.samples[i].clone());
            rec.prints.push(rec.prints[i]);
        }
    }
}
