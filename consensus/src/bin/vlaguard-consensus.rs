//! `vlaguard-consensus`: one consensus replica as its own process. It links
//! `protocol`, `control` (the reference expert) and this crate: neither
//! libtorch nor MuJoCo.

use std::path::PathBuf;

use anyhow::Result;
use clap::Parser;
use vlaguard_consensus::{expert_reference, run_consensus_node, ConsensusConfig, ConsensusOutputs, VerdictLog};
use vlaguard_node::NodeArgs;
use vlaguard_protocol::{NodeId, Role};

/// One consensus replica of a fleet: fuses the observers' evidence,
/// cross-checks every robot's intent and attention, signs verdicts.
///
/// Example: `vlaguard-consensus --config out/fleet/nodes/consensus-consensus.toml --connect tcp/127.0.0.1:7447 --keys keys/ --log out/fleet/verdicts.log`
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// Append every verdict to this hash-chained log (fsync per tick).
    #[arg(long)]
    log: Option<PathBuf>,
}

fn main() -> Result<()> {
    vlaguard_node::init_tracing();
    let args = Args::parse();
    let cfg: ConsensusConfig = vlaguard_node::load_config(&args.node.config)?;
    let me = NodeId::new(Role::Consensus, &cfg.id);
    let mut log = args.log.as_deref().map(VerdictLog::open).transpose()?;
    let reference = expert_reference();
    let stats = vlaguard_node::run(&args.node, &me, &cfg.fleet, |session, identity, stop| {
        let outputs = ConsensusOutputs { on_tick: None, log: log.as_mut() };
        run_consensus_node(session, identity, &cfg, Some(&reference), stop, outputs)
    })??;
    println!(
        "consensus {}: {} ticks judged, dropped {:?}, observers lost {:?}",
        cfg.id, stats.ticks, stats.dropped, stats.observers_lost
    );
    Ok(())
}
