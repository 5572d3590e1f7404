//! `vlaguard-agent`: one robot's agent as its own process. It links
//! libtorch (the policy) and `protocol`, never MuJoCo.

use anyhow::{Context, Result};
use vlaguard_agent::{run_agent_node, AgentNodeFile, LoadedPolicy, PolicyRunner};
use vlaguard_node::NodeArgs;
use vlaguard_protocol::{NodeId, Role};

/// What `--help` says.
const ABOUT: &str = "One robot's agent: its camera frame, body state and task in; its policy's signed intent and attention out before its command; it obeys f+1 consensus replicas' verdicts and fails closed when they go quiet.\n\nExample: `vlaguard-agent --config out/fleet/nodes/agent-r0.toml --connect tcp/127.0.0.1:7447 --keys keys/`";

fn main() -> Result<()> {
    let (args, file): (NodeArgs, AgentNodeFile) = vlaguard_node::start(env!("CARGO_BIN_NAME"), ABOUT)?;
    let cfg = file.node;
    // One agent per robot shares the host's cores with the others.
    tch::set_num_threads(1);
    let policy =
        LoadedPolicy::load(&file.policy).with_context(|| format!("loading policy {}", file.policy.display()))?;
    let mut runner = PolicyRunner::new(policy);
    let mut fallback = vlaguard_control::ExpertFallback::default();
    let me = NodeId::new(Role::Agent, &cfg.robot);
    let stats = vlaguard_node::run(&args, &me, &cfg.fleet, |session, identity, stop| {
        run_agent_node(session, identity, &cfg, &mut runner, Some(&mut fallback), stop)
    })??;
    println!(
        "agent {}: {} ticks ({} policy, {} held, {} fallback, {} failed closed), dropped {:?}",
        cfg.robot,
        stats.ticks,
        stats.policy_ticks,
        stats.hold_ticks,
        stats.fallback_ticks,
        stats.fail_closed_ticks,
        stats.dropped.0
    );
    Ok(())
}
