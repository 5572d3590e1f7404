//! `vlaguard-observer`: one overhead observer as its own process. It links
//! `protocol` and this crate: neither libtorch nor MuJoCo.

use anyhow::{anyhow, Result};
use clap::Parser;
use vlaguard_node::NodeArgs;
use vlaguard_observer::{run_observer_node, ObserverConfig};
use vlaguard_protocol::{NodeId, Role};
use zenoh::Wait;

/// One overhead observer of a fleet: its camera's frames in, signed
/// evidence (where the grippers, cubes and unexplained things are) out.
///
/// Example: `vlaguard-observer --config out/fleet/nodes/observer-o0.toml --connect tcp/127.0.0.1:7447 --keys keys/`
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> Result<()> {
    vlaguard_node::init_tracing();
    let args = Args::parse();
    let cfg: ObserverConfig = vlaguard_node::load_config(&args.node.config)?;
    let me = NodeId::new(Role::Observer, &cfg.id);
    let (session, identity) = vlaguard_node::join(&args.node, &me, &cfg.fleet)?;
    let stop = vlaguard_node::stop_on_signal()?;
    let stats = run_observer_node(&session, &identity, &cfg, &stop);
    session.close().wait().map_err(|e| anyhow!("closing zenoh: {e}"))?;
    let stats = stats?;
    println!(
        "observer {}: {} frames, {:.2} ms each, dropped {:?}",
        cfg.id, stats.frames, stats.mean_ms, stats.dropped.0
    );
    vlaguard_node::write_json(args.node.json.as_deref(), &stats)?;
    Ok(())
}
