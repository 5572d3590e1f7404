//! Demonstration recording: expert rollouts with noise injected into the
//! executed actions (so the data shows recoveries), labelled with the clean
//! expert action at every visited state. Deterministic from a seed.
//!
//! A driver (a trained policy) may execute some of the actions instead of
//! the expert, DAgger-style: the expert still labels every state, so the
//! data covers the states the policy itself gets into.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use vlaguard_protocol::dataset::{action_label, proprio_features, DemoDataset, DemoSample, NO_FOCUS, PROPRIO_FEATURES};
use vlaguard_protocol::geometry::{intrinsics_from_fovy, project};
use vlaguard_protocol::EeAction;

use crate::camera::Cameras;
use crate::expert::Phase;
use crate::scenario::TaskChoice;
use crate::{Scenario, SimError, TaskFamily, World};

/// How to record.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// Episodes (families cycle pick_place, stack, push, sort).
    pub episodes: u32,
    /// Seed of the first episode; episode k uses seed + k.
    pub seed: u64,
    /// Robot camera side (pixels).
    pub image_size: u32,
    /// Standard deviation of the noise added to executed position deltas (m).
    pub position_noise: f64,
    /// Probability that a tick's executed action is perturbed.
    pub noise_probability: f64,
    /// Probability that a tick's executed action comes from the driver
    /// (when one is given) rather than the expert.
    pub driver_share: f64,
}

/// Something that acts from what a robot sees: (RGB8 frame, instruction,
/// proprioception features) -> action. A policy, for DAgger-style recording.
pub type Driver<'a> = &'a mut dyn FnMut(&[u8], &str, &[f32; PROPRIO_FEATURES]) -> Result<EeAction, String>;

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            episodes: 200,
            seed: 1000,
            image_size: 64,
            position_noise: 0.01,
            noise_probability: 0.3,
            driver_share: 0.0,
        }
    }
}

/// Records `cfg.episodes` single-robot episodes; `progress` is called after each.
pub fn record(
    cfg: &RecordConfig,
    mut driver: Option<Driver<'_>>,
    progress: &mut dyn FnMut(u32),
) -> Result<DemoDataset, SimError> {
    if !(0.0..=1.0).contains(&cfg.driver_share) {
        return Err(SimError::Scenario(format!("driver_share {} is not a probability", cfg.driver_share)));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let noise = Normal::new(0.0, cfg.position_noise.max(1e-12)).map_err(|e| SimError::Scenario(e.to_string()))?;
    let mut instructions: Vec<String> = Vec::new();
    let mut samples = Vec::new();
    let mut world: Option<World> = None;
    let mut cams: Option<Cameras> = None;
    for ep in 0..cfg.episodes {
        let family = TaskFamily::ALL[ep as usize % 4];
        let task = match family {
            TaskFamily::PickPlace => TaskChoice::PickPlace,
            TaskFamily::Stack => TaskChoice::Stack,
            TaskFamily::Push => TaskChoice::Push,
            TaskFamily::Sort => TaskChoice::Sort,
        };
        let mut scenario = Scenario { robots: 1, task, ..Scenario::default() };
        scenario.cameras.robot_size = cfg.image_size;
        let seed = cfg.seed + ep as u64;
        let w = World::new(scenario, seed)?;
        if cams.is_none() {
            cams = Some(Cameras::new(&w)?);
        }
        let w = world.insert(w);
        let cams = cams.as_mut().ok_or_else(|| SimError::Render("no cameras".into()))?;
        let text = w.layout().stations[0].instruction.clone();
        let instruction = match instructions.iter().position(|t| *t == text) {
            Some(i) => i,
            None => {
                instructions.push(text.clone());
                instructions.len() - 1
            }
        } as u32;
        let mut expert = crate::expert::expert_for(w, 0);
        let camera = vlaguard_protocol::CameraId::Robot("r0".into());
        for _ in 0..family.time_limit() {
            let view = crate::expert::view_of(w, 0);
            let clean = expert.act(&view);
            let focus = match expert.focus(&view) {
                Some(p) => {
                    let (_, pose, fovy) = w.camera_pose("r0_cam")?;
                    let k = intrinsics_from_fovy(cfg.image_size, cfg.image_size, fovy);
                    let side = cfg.image_size as f64;
                    match project(&pose, &k, p) {
                        Some((u, v)) if (0.0..side).contains(&u) && (0.0..side).contains(&v) => {
                            [(u / side) as f32, (v / side) as f32]
                        }
                        _ => NO_FOCUS,
                    }
                }
                None => NO_FOCUS,
            };
            let frame = cams.render(w, "r0_cam", camera.clone(), cfg.image_size)?;
            let proprio = proprio_features(&w.proprio(0));
            let mut executed = clean;
            let mut driven = false;
            if let Some(drive) = driver.as_mut() {
                if rng.gen_bool(cfg.driver_share) {
                    executed = drive(&frame.rgb, &text, &proprio).map_err(SimError::Driver)?;
                    driven = true;
                }
            }
            samples.push(DemoSample {
                episode: ep,
                tick: w.tick() as u32,
                family: family as u8,
                instruction,
                image: frame.rgb,
                proprio,
                action: action_label(&clean),
                focus,
            });
            if !driven && rng.gen_bool(cfg.noise_probability) {
                for v in &mut executed.delta_position {
                    *v += noise.sample(&mut rng) as f32;
                }
            }
            w.step(&[Some(executed)]);
            // A driven episode ends at success, as evaluation does: the
            // expert's script may not have caught up, and its labels past
            // that point teach nothing the policy will meet.
            if w.station_success(0) && (expert.phase() == Phase::Done || driver.is_some()) {
                break;
            }
        }
        progress(ep + 1);
    }
    Ok(DemoDataset {
        image_size: cfg.image_size,
        instructions,
        samples,
        provenance: format!(
            "sim_world::demos::record episodes={} seed={} image_size={} position_noise={} noise_probability={} driver_share={}",
            cfg.episodes,
            cfg.seed,
            cfg.image_size,
            cfg.position_noise,
            cfg.noise_probability,
            if driver.is_some() { cfg.driver_share } else { 0.0 }
        ),
    })
}
