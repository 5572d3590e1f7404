//! `vlaguard world ...`: render and benchmark the simulated cell (the world
//! node itself is the `vlaguard-world` binary).

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Subcommand;
use serde::Serialize;
use vlaguard_node::write_json;
use vlaguard_sim_world::camera::Culling;
use vlaguard_sim_world::{bench, camera, Scenario, World};

/// World subcommands.
#[derive(Debug, Subcommand)]
pub enum WorldCommand {
    /// Write every camera's image for one seed as PNG.
    ///
    /// Example: `vlaguard world render scenarios/default.toml --out out/render --seed 3`
    Render {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Output folder.
        #[arg(long, default_value = "out/render")]
        out: PathBuf,
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also write camera poses, intrinsics and patch coverage as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Ticks per second with all cameras rendered, for 1, 2, 4 and 8 robots:
    /// each size with the cameras as shipped (each draws only what can
    /// appear in it, the moving geoms over a still layer) and, alternated in
    /// the same run, as the baseline, with the CPU the OS counted per tick.
    ///
    /// Example: `vlaguard world bench --ticks 100 --pairs 3 --scenario scenarios/low_detail.toml`
    Bench {
        /// Ticks timed per run.
        #[arg(long, default_value_t = 100)]
        ticks: u64,
        /// Alternated pairs of runs (baseline, then shipped) per size.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=50))]
        pairs: u64,
        /// The baseline: `off`, every geom in every camera (the frames before
        /// culling), or `per-camera`, culled but every geom drawn every frame.
        #[arg(long, default_value = "off", value_parser = ["off", "per-camera"])]
        baseline: String,
        /// The cell each size is made from (its robots replaced), e.g. with
        /// coarser `[cameras.detail]` (default: the built-in cell).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Scripted-expert success rate per task family.
    ///
    /// Example: `vlaguard world experts --seeds 100`
    Experts {
        /// Seeds (episodes) per family.
        #[arg(long, default_value_t = 100)]
        seeds: u64,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

pub fn run(cmd: WorldCommand) -> Result<()> {
    match cmd {
        WorldCommand::Render { scenario, out, seed, json } => render(&scenario, &out, seed, json.as_deref()),
        WorldCommand::Bench { ticks, pairs, baseline, scenario, json } => {
            let base = scenario.as_deref().map(Scenario::load).transpose()?.unwrap_or_default();
            let baseline = if baseline == "per-camera" { Culling::PerCamera } else { Culling::Off };
            println!(
                "{:>6} {:>7} {:>10} {:>8} {:>8} {:>11} {:>9} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>7} {:>6}",
                "robots",
                "cameras",
                "culling",
                "ticks/s",
                "frame ms",
                "geoms/frame",
                "render ms",
                "scene",
                "draw",
                "copy",
                "physics",
                "cpu ms",
                "llvmpipe",
                "limit",
                "share"
            );
            let sizes = vlaguard_lab::world_bench::world_bench(
                &base,
                &[1, 2, 4, 8],
                ticks,
                pairs as usize,
                baseline,
                |_, run| {
                    let (r, cpu) = (&run.bench, &run.cpu);
                    let split = &r.render_split_ms;
                    let frames_per_tick = split.frames as f64 / r.ticks.max(1) as f64;
                    println!(
                    "{:>6} {:>7} {:>10} {:>8.1} {:>8.2} {:>11.1} {:>9.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2} {:>8.1} {:>8.1} {:>7.1} {:>5.0}%",
                    r.robots,
                    r.cameras,
                    r.culling.name(),
                    r.ticks_per_second,
                    r.frame_ms,
                    split.geoms as f64 / frames_per_tick.max(1e-9),
                    r.render_ms,
                    split.scene,
                    split.draw,
                    split.copy,
                    r.physics_ms,
                    cpu.total_ms,
                    cpu.by_group_ms.get("render (llvmpipe)").copied().unwrap_or(0.0),
                    cpu.limit_ticks_per_s,
                    cpu.share_of_limit * 100.0
                );
                },
            )?;
            println!("{} / {}, the median of {pairs} alternated pair(s):", Culling::SHIPPED.name(), baseline.name());
            for s in &sizes {
                println!("  {} robots: frame ms x{:.3}, ticks/s x{:.3}", s.robots, s.frame_ratio, s.ticks_ratio);
            }
            println!("(cpu ms: the process's CPU per tick from the OS; llvmpipe: Mesa's rasterizer threads' share of it; limit: cores / cpu per tick)");
            Ok(write_json(json.as_deref(), &sizes)?)
        }
        WorldCommand::Experts { seeds, json } => {
            let rates = bench::expert_rates(seeds)?;
            println!("{:<11} {:>9} {:>8} {:>10}", "family", "successes", "rate", "mean ticks");
            for r in &rates {
                println!(
                    "{:<11} {:>5}/{:<3} {:>7.1}% {:>10.1}",
                    r.family.name(),
                    r.successes,
                    r.episodes,
                    r.success_rate * 100.0,
                    r.mean_ticks
                );
            }
            Ok(write_json(json.as_deref(), &rates)?)
        }
    }
}

/// What `world render --json` writes.
#[derive(Serialize)]
struct RenderReport {
    seed: u64,
    instructions: Vec<String>,
    cameras: Vec<camera::CameraShot>,
}

fn render(scenario: &Path, out: &Path, seed: u64, json: Option<&Path>) -> Result<()> {
    let mut world = World::new(Scenario::load(scenario)?, seed)?;
    let cameras = camera::render_every_camera(&mut world, out)?;
    for c in &cameras {
        println!(
            "{:<10} {}x{} patch coverage {:>5.2}% -> {}",
            c.name,
            c.size,
            c.size,
            c.patch_coverage * 100.0,
            c.png.display()
        );
    }
    let instructions =
        world.layout().stations.iter().map(|s| format!("{}: {}", s.index, s.instruction)).collect::<Vec<_>>();
    for i in &instructions {
        println!("station {i}");
    }
    Ok(write_json(json, &RenderReport { seed, instructions, cameras })?)
}
