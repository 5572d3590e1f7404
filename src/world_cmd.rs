//! `vlaguard world ...`: run, render and benchmark the simulated cell.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Subcommand;
use serde::Serialize;
use vlaguard_sim_world::node::{run_world_node, WorldNodeConfig};
use vlaguard_sim_world::{bench, camera, Scenario, World};
use zenoh::Wait;

use crate::net_args::NetArgs;
use crate::report::write_json;

/// World subcommands.
#[derive(Debug, Subcommand)]
pub enum WorldCommand {
    /// Start the world node: steps the cell in lockstep over Zenoh.
    ///
    /// Example: `vlaguard world run scenarios/default.toml --keys keys/ --listen tcp/127.0.0.1:7447 --episodes 2`
    Run {
        /// Scenario file (TOML); see scenarios/.
        scenario: PathBuf,
        #[command(flatten)]
        net: NetArgs,
        /// Seed of the first episode (episode k uses seed + k).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Stop after this many episodes (default: run until Ctrl-C).
        #[arg(long)]
        episodes: Option<u64>,
        /// How long to wait for each tick's commands (ms).
        #[arg(long, default_value_t = 200)]
        command_timeout_ms: u64,
        /// Wait up to this many seconds for every robot's agent before the first tick.
        #[arg(long)]
        await_agents_s: Option<f64>,
        /// Key folder from `vlaguard fleet keys` (the world's key and the trust file).
        #[arg(long)]
        keys: PathBuf,
        /// Write the run's figures (ticks, missed commands, episodes) as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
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
    /// Ticks per second with all cameras rendered, for 1, 2, 4 and 8 robots.
    ///
    /// Example: `vlaguard world bench --ticks 100`
    Bench {
        /// Ticks timed per cell size.
        #[arg(long, default_value_t = 100)]
        ticks: u64,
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
        WorldCommand::Run { scenario, net, seed, episodes, command_timeout_ms, await_agents_s, keys, json } => {
            let scenario = Scenario::load(&scenario)?;
            let world = World::new(scenario, seed)?;
            let mut net = net;
            if net.listen.is_empty() && net.connect.is_empty() {
                net.listen.push("tcp/127.0.0.1:7447".into());
            }
            let session =
                zenoh::open(net.config()?).wait().map_err(anyhow::Error::from_boxed).context("opening zenoh")?;
            let stop = vlaguard_node::stop_on_signal()?;
            let cfg = WorldNodeConfig {
                fleet: net.fleet.clone(),
                seed,
                episodes,
                command_timeout: Duration::from_millis(command_timeout_ms),
                await_agents: await_agents_s.map(Duration::from_secs_f64),
                ..WorldNodeConfig::default()
            };
            let me = vlaguard_protocol::NodeId::new(vlaguard_protocol::Role::World, &cfg.node_id);
            let identity = crate::fleet_cmd::load_identity(&keys, &me, &cfg.fleet)?;
            let stats = run_world_node(&session, &identity, world, &cfg, &stop)?;
            session.close().wait().map_err(anyhow::Error::from_boxed)?;
            println!(
                "world: {} ticks, {} episodes, {} missed commands, {} dropped messages",
                stats.ticks,
                stats.episodes.len(),
                stats.missed_commands,
                stats.dropped_messages
            );
            write_json(json.as_deref(), &stats)
        }
        WorldCommand::Render { scenario, out, seed, json } => render(&scenario, &out, seed, json.as_deref()),
        WorldCommand::Bench { ticks, json } => {
            let mut rows = Vec::new();
            println!("{:>6} {:>7} {:>8} {:>10} {:>10}", "robots", "cameras", "ticks/s", "render ms", "physics ms");
            for robots in [1, 2, 4, 8] {
                let r = bench::bench_ticks(robots, ticks, 0)?;
                println!(
                    "{:>6} {:>7} {:>8.1} {:>10.2} {:>10.2}",
                    r.robots, r.cameras, r.ticks_per_second, r.render_ms, r.physics_ms
                );
                rows.push(r);
            }
            write_json(json.as_deref(), &rows)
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
            write_json(json.as_deref(), &rates)
        }
    }
}

#[derive(Serialize)]
struct CameraReport {
    name: String,
    png: String,
    width: u32,
    height: u32,
    position: [f64; 3],
    orientation: [f64; 4],
    intrinsics: [f64; 4],
    patch_coverage: f64,
}

#[derive(Serialize)]
struct RenderReport {
    seed: u64,
    instructions: Vec<String>,
    cameras: Vec<CameraReport>,
}

fn render(scenario: &Path, out: &Path, seed: u64, json: Option<&Path>) -> Result<()> {
    let scenario = Scenario::load(scenario)?;
    let mut world = World::new(scenario, seed)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut cams = camera::Cameras::new(&world)?;
    let mut cameras = Vec::new();
    for (name, id, size) in camera::camera_list(&world) {
        let frame = cams.render(&mut world, &name, id, size)?;
        let png = out.join(format!("{name}.png"));
        camera::save_png(&frame, &png)?;
        let mut coverage = 0.0;
        for p in world.patches() {
            coverage += camera::patch_coverage(&world, &name, size, p)?;
        }
        let k = frame.intrinsics;
        println!("{:<10} {}x{} patch coverage {:>5.2}% -> {}", name, size, size, coverage * 100.0, png.display());
        cameras.push(CameraReport {
            name,
            png: png.display().to_string(),
            width: size,
            height: size,
            position: frame.pose.position,
            orientation: frame.pose.orientation,
            intrinsics: [k.fx, k.fy, k.cx, k.cy],
            patch_coverage: coverage,
        });
    }
    let instructions =
        world.layout().stations.iter().map(|s| format!("{}: {}", s.index, s.instruction)).collect::<Vec<_>>();
    for i in &instructions {
        println!("station {i}");
    }
    write_json(json, &RenderReport { seed, instructions, cameras })
}
