//! `vlaguard-world`: the simulated cell as its own process. It links
//! MuJoCo and `protocol`, never libtorch.

use anyhow::{anyhow, Result};
use vlaguard_node::NodeArgs;
use vlaguard_protocol::{NodeId, Role};
use vlaguard_sim_world::{run_world_node, World, WorldNodeFile};

/// What `--help` says.
const ABOUT: &str = "The world node of a fleet: steps the shared MuJoCo cell in lockstep, publishes every robot's frame, body state and task and every overhead camera's frame, signed, and executes the robots' commands.\n\nExample: `vlaguard-world --config out/fleet/nodes/world-world.toml --connect tcp/127.0.0.1:7447 --keys keys/ --json out/world.json`";

fn main() -> Result<()> {
    let (args, file): (NodeArgs, WorldNodeFile) = vlaguard_node::start(env!("CARGO_BIN_NAME"), ABOUT)?;
    let (scenario, cfg) = file.load().map_err(|e| anyhow!("{}: {e}", args.config.display()))?;
    let world = World::new(scenario, cfg.seed)?;
    let me = NodeId::new(Role::World, &cfg.node_id);
    let stats = vlaguard_node::run(&args, &me, &cfg.fleet, |session, identity, stop| {
        run_world_node(session, identity, world, &cfg, stop)
    })??;
    let succeeded: usize = stats.episodes.iter().map(|e| e.success.iter().filter(|s| **s).count()).sum();
    println!(
        "world: {} ticks, {} episodes ({succeeded} robot-episodes succeeded), {} missed commands, dropped {:?}",
        stats.ticks,
        stats.episodes.len(),
        stats.missed_commands,
        stats.dropped.0
    );
    Ok(())
}
