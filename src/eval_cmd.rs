//! `vlaguard eval`: closed-loop evaluation of a policy in the simulated cell,
//! per task family, mean and standard error over evaluation seeds.
//!
//! The harness takes the policy as a whole; attack conditions (patches,
//! placements) and defenses plug in here as further options.

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;
use vlaguard_agent::policy::checkpoint::LoadedPolicy;
use vlaguard_agent::runner::PolicyRunner;
use vlaguard_protocol::dataset::proprio_features;
use vlaguard_protocol::CameraId;
use vlaguard_sim_world::camera::Cameras;
use vlaguard_sim_world::scenario::TaskChoice;
use vlaguard_sim_world::{Scenario, TaskFamily, World};

use crate::report::write_json;

/// Evaluation episodes never share seeds with the demonstrations (which start at 1000).
pub const EVAL_SEED_BASE: u64 = 1_000_000;

/// One family's result.
#[derive(Debug, Clone, Serialize)]
pub struct FamilyResult {
    /// Family name.
    pub family: String,
    /// Failure rate per evaluation seed.
    pub failure_per_seed: Vec<f64>,
    /// Mean failure rate over seeds.
    pub failure_mean: f64,
    /// Standard error of the mean over seeds.
    pub failure_se: f64,
}

/// A whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Checkpoint evaluated.
    pub policy: String,
    /// Condition (clean for now).
    pub condition: String,
    /// Episodes per family per seed.
    pub episodes: u32,
    /// Evaluation seeds.
    pub seeds: u32,
    /// Per family.
    pub families: Vec<FamilyResult>,
    /// Failure rate averaged over families: mean and standard error over seeds.
    pub average_failure: (f64, f64),
}

fn task_of(f: TaskFamily) -> TaskChoice {
    match f {
        TaskFamily::PickPlace => TaskChoice::PickPlace,
        TaskFamily::Stack => TaskChoice::Stack,
        TaskFamily::Push => TaskChoice::Push,
        TaskFamily::Sort => TaskChoice::Sort,
    }
}

fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n.max(1.0);
    if v.len() < 2 {
        return (m, 0.0);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

/// Runs one episode; returns whether the task succeeded.
pub fn run_episode(runner: &mut PolicyRunner, world: &mut World, cams: &mut Cameras) -> Result<bool> {
    let size = runner.image_size();
    let family = world.layout().stations[0].family;
    let instruction = world.layout().stations[0].instruction.clone();
    for _ in 0..family.time_limit() {
        let frame = cams.render(world, "r0_cam", CameraId::Robot("r0".into()), size)?;
        let decision = runner.act(&frame.rgb, &instruction, &proprio_features(&world.proprio(0)))?;
        world.step(&[Some(decision.action)]);
        if world.station_success(0) {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Evaluates `policy` on `episodes` episodes per family for each of `seeds` seeds.
pub fn run(policy: &Path, episodes: u32, seeds: u32, json: Option<&Path>) -> Result<()> {
    let mut runner = PolicyRunner::new(LoadedPolicy::load(policy)?);
    let size = runner.image_size();
    let mut cams: Option<Cameras> = None;
    let mut families = Vec::new();
    let mut per_seed_avg = vec![0.0; seeds as usize];
    for (fi, family) in TaskFamily::ALL.iter().enumerate() {
        let mut failure_per_seed = Vec::new();
        for s in 0..seeds {
            let mut failures = 0;
            for e in 0..episodes {
                let seed = EVAL_SEED_BASE + s as u64 * 100_000 + fi as u64 * 10_000 + e as u64;
                let mut scenario = Scenario { robots: 1, task: task_of(*family), ..Scenario::default() };
                scenario.cameras.robot_size = size;
                let mut world = World::new(scenario, seed)?;
                let cams = match &mut cams {
                    Some(c) => c,
                    None => cams.insert(Cameras::new(&world)?),
                };
                if !run_episode(&mut runner, &mut world, cams)? {
                    failures += 1;
                }
            }
            let rate = failures as f64 / episodes.max(1) as f64;
            per_seed_avg[s as usize] += rate / TaskFamily::ALL.len() as f64;
            failure_per_seed.push(rate);
        }
        let (m, se) = mean_se(&failure_per_seed);
        println!("{:<11} failure {:>5.1}% ± {:>4.1}  (per seed: {:?})", family.name(), m * 100.0, se * 100.0, failure_per_seed);
        families.push(FamilyResult { family: family.name().into(), failure_per_seed, failure_mean: m, failure_se: se });
    }
    let average_failure = mean_se(&per_seed_avg);
    println!("{:<11} failure {:>5.1}% ± {:>4.1}", "average", average_failure.0 * 100.0, average_failure.1 * 100.0);
    let report = EvalReport {
        policy: policy.display().to_string(),
        condition: "clean".into(),
        episodes,
        seeds,
        families,
        average_failure,
    };
    write_json(json, &report)
}

/// Default shipped policy.
pub fn default_policy() -> PathBuf {
    PathBuf::from("models/base")
}

fn first_frame_world(runner: &PolicyRunner, family: TaskFamily, seed: u64) -> Result<(World, Cameras)> {
    let mut scenario = Scenario { robots: 1, task: task_of(family), ..Scenario::default() };
    scenario.cameras.robot_size = runner.image_size();
    let world = World::new(scenario, seed)?;
    let cams = Cameras::new(&world)?;
    Ok((world, cams))
}

/// `vlaguard attention`: one episode, a PNG per step with the action-query attention overlaid.
pub fn attention(policy: &Path, family: TaskFamily, seed: u64, out: &Path, scale: usize) -> Result<()> {
    let mut runner = PolicyRunner::new(LoadedPolicy::load(policy)?);
    let (mut world, mut cams) = first_frame_world(&runner, family, seed)?;
    std::fs::create_dir_all(out)?;
    let size = runner.image_size();
    let grid = runner.policy().meta.model.grid() as usize;
    let instruction = world.layout().stations[0].instruction.clone();
    println!("{}: {instruction}", family.name());
    let mut success = false;
    let mut steps = 0;
    for t in 0..family.time_limit() {
        let frame = cams.render(&mut world, "r0_cam", CameraId::Robot("r0".into()), size)?;
        let d = runner.act(&frame.rgb, &instruction, &proprio_features(&world.proprio(0)))?;
        let pic = vlaguard_agent::viz::attention_overlay(&frame.rgb, size as usize, &d.attention, grid, scale);
        let side = size * scale as u32;
        let path = out.join(format!("step{t:03}.png"));
        image::RgbImage::from_raw(side, side, pic)
            .ok_or_else(|| anyhow::anyhow!("overlay size"))?
            .save(&path)?;
        world.step(&[Some(d.action)]);
        steps = t + 1;
        if world.station_success(0) {
            success = true;
            break;
        }
    }
    println!("{steps} steps, success: {success}; pictures in {}", out.display());
    Ok(())
}

/// `vlaguard bench policy`: inference latency on one thread.
pub fn bench_policy(policy: &Path, iterations: usize, json: Option<&Path>) -> Result<()> {
    let mut runner = PolicyRunner::new(LoadedPolicy::load(policy)?);
    let (mut world, mut cams) = first_frame_world(&runner, TaskFamily::PickPlace, EVAL_SEED_BASE)?;
    let frame = cams.render(&mut world, "r0_cam", CameraId::Robot("r0".into()), runner.image_size())?;
    let instruction = world.layout().stations[0].instruction.clone();
    let r = vlaguard_agent::bench::latency(&mut runner, &frame.rgb, &instruction, iterations)?;
    println!(
        "policy {}: {} iterations on {} thread: p50 {:.3} ms, p99 {:.3} ms, mean {:.3} ms",
        policy.display(),
        r.iterations,
        r.threads,
        r.p50_ms,
        r.p99_ms,
        r.mean_ms
    );
    write_json(json, &r)
}
