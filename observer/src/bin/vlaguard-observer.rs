//! `vlaguard-observer`: one overhead observer as its own process. It links
//! `protocol` and this crate: neither libtorch nor MuJoCo.

use anyhow::Result;
use vlaguard_node::NodeArgs;
use vlaguard_observer::{run_observer_node, ObserverConfig};
use vlaguard_protocol::{NodeId, Role};

/// What `--help` says.
const ABOUT: &str = "One overhead observer of a fleet: its camera's frames in, signed evidence (where the grippers, cubes and unexplained things are) out.\n\nExample: `vlaguard-observer --config out/fleet/nodes/observer-o0.toml --connect tcp/127.0.0.1:7447 --keys keys/`";

fn main() -> Result<()> {
    let (args, cfg): (NodeArgs, ObserverConfig) = vlaguard_node::start(env!("CARGO_BIN_NAME"), ABOUT)?;
    let me = NodeId::new(Role::Observer, &cfg.id);
    let stats = vlaguard_node::run(&args, &me, &cfg.fleet, |session, identity, stop| {
        run_observer_node(session, identity, &cfg, stop)
    })??;
    println!(
        "observer {}: {} frames, {:.2} ms each, dropped {:?}",
        cfg.id, stats.frames, stats.mean_ms, stats.dropped.0
    );
    Ok(())
}
