//! Throughput of the cell: control ticks per second with every camera
//! rendered, and the expert success rate per family.

use std::time::Instant;

use serde::Serialize;

use crate::camera::{camera_list, Cameras, Culling};
use crate::expert::{run_experts, Expert};
use crate::scenario::TaskChoice;
use crate::{Scenario, SimError, TaskFamily, World};

/// One row of `vlaguard world bench`.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    /// Robots in the cell.
    pub robots: usize,
    /// Cameras in the cell (the overhead ones rendered every
    /// `cameras.overhead_every_ticks`, the rest every tick).
    pub cameras: usize,
    /// Ticks timed.
    pub ticks: u64,
    /// Control ticks per second, everything included.
    pub ticks_per_second: f64,
    /// Milliseconds per tick spent rendering.
    pub render_ms: f64,
    /// The same, by part, per tick (ms).
    pub render_split_ms: crate::camera::RenderTimes,
    /// Milliseconds per tick in physics, IK and the experts.
    pub physics_ms: f64,
    /// How the cameras chose what to draw.
    pub culling: Culling,
    /// Milliseconds per camera frame (render time / frames).
    pub frame_ms: f64,
}

/// Times `ticks` control ticks of `base`'s cell with `robots` robots driven
/// by their experts, rendering every camera when it is due (the overhead
/// ones every `cameras.overhead_every_ticks`), culling or not. `on_start`
/// is called once the world and its renderers are built, as the timed ticks begin.
pub fn bench_ticks(
    base: &Scenario,
    robots: usize,
    ticks: u64,
    seed: u64,
    culling: Culling,
    on_start: impl FnOnce(),
) -> Result<BenchRow, SimError> {
    let scenario = Scenario { robots, ..base.clone() };
    let mut world = World::new(scenario, seed)?;
    let mut cams = Cameras::with_culling(&world, culling)?;
    let list = camera_list(&world);
    let mut experts: Vec<Expert> = (0..robots).map(|i| crate::expert::expert_for(&world, i)).collect();
    let (mut render, mut physics) = (0.0, 0.0);
    on_start();
    let start = Instant::now();
    for _ in 0..ticks {
        let t0 = Instant::now();
        let tick = world.tick();
        for (name, id, size) in &list {
            if crate::camera::camera_due(&world, id, tick) {
                cams.render(&mut world, name, id.clone(), *size)?;
            }
        }
        let t1 = Instant::now();
        let actions: Vec<_> = (0..robots).map(|i| Some(experts[i].act(&crate::expert::view_of(&world, i)))).collect();
        world.step(&actions);
        render += (t1 - t0).as_secs_f64();
        physics += t1.elapsed().as_secs_f64();
    }
    let total = start.elapsed().as_secs_f64();
    Ok(BenchRow {
        robots,
        cameras: list.len(),
        ticks,
        ticks_per_second: ticks as f64 / total,
        render_ms: render * 1e3 / ticks as f64,
        render_split_ms: {
            let t = cams.times();
            let per = |x: f64| x / ticks.max(1) as f64;
            crate::camera::RenderTimes {
                frames: t.frames,
                geoms: t.geoms / ticks.max(1),
                scene: per(t.scene),
                draw: per(t.draw),
                copy: per(t.copy),
                stills: t.stills,
            }
        },
        physics_ms: physics * 1e3 / ticks as f64,
        culling,
        frame_ms: render * 1e3 / cams.times().frames.max(1) as f64,
    })
}

/// Expert success over seeds for one family.
#[derive(Debug, Clone, Serialize)]
pub struct ExpertRate {
    /// Family.
    pub family: TaskFamily,
    /// Episodes run.
    pub episodes: u64,
    /// Successful episodes.
    pub successes: u64,
    /// successes / episodes.
    pub success_rate: f64,
    /// Mean control ticks per episode.
    pub mean_ticks: f64,
}

/// Runs each family's expert on seeds `0..seeds` (one robot) and reports success rates.
pub fn expert_rates(seeds: u64) -> Result<Vec<ExpertRate>, SimError> {
    let mut out = Vec::new();
    for (task, family) in [
        (TaskChoice::PickPlace, TaskFamily::PickPlace),
        (TaskChoice::Stack, TaskFamily::Stack),
        (TaskChoice::Push, TaskFamily::Push),
        (TaskChoice::Sort, TaskFamily::Sort),
    ] {
        let scenario = Scenario { robots: 1, task, ..Scenario::default() };
        let (mut successes, mut ticks) = (0, 0);
        for seed in 0..seeds {
            let mut world = World::new(scenario.clone(), seed)?;
            let o = &run_experts(&mut world)[0];
            successes += o.success as u64;
            ticks += o.ticks;
        }
        out.push(ExpertRate {
            family,
            episodes: seeds,
            successes,
            success_rate: successes as f64 / seeds.max(1) as f64,
            mean_ticks: ticks as f64 / seeds.max(1) as f64,
        });
    }
    Ok(out)
}
