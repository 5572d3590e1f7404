//! `vlaguard-verifier`: a verifier as its own process. It links libtorch
//! (the robots' policy) and `protocol`, never MuJoCo.

use anyhow::{bail, Context, Result};
use vlaguard_agent::policy::checkpoint::checkpoint_sha256;
use vlaguard_agent::{LoadedPolicy, PolicyRunner};
use vlaguard_node::NodeArgs;
use vlaguard_protocol::{NodeId, Role};
use vlaguard_verifier::{run_verifier_node, VerifierNodeFile};

/// What `--help` says.
const ABOUT: &str = "A verifier: re-runs each covered robot's policy on the world's signed frames, against what its agent announced and with each suspicious region filled in, and publishes signed findings.\n\nExample: `vlaguard-verifier --config out/fleet/nodes/verifier-v0.toml --connect tls/127.0.0.1:7447 --keys keys/`";

fn main() -> Result<()> {
    let (args, file): (NodeArgs, VerifierNodeFile) = vlaguard_node::start(env!("CARGO_BIN_NAME"), ABOUT)?;
    let cfg = file.node;
    tch::set_num_threads(1);
    let hash = checkpoint_sha256(&file.policy).with_context(|| format!("hashing policy {}", file.policy.display()))?;
    if hash != cfg.policy_sha256 {
        bail!(
            "policy {} has SHA-256 {hash}, the fleet's policy_sha256 is {}: refusing to verify robots against another policy",
            file.policy.display(),
            cfg.policy_sha256
        );
    }
    let policy =
        LoadedPolicy::load(&file.policy).with_context(|| format!("loading policy {}", file.policy.display()))?;
    let mut runners = Vec::new();
    for _ in &cfg.robots {
        runners.push(PolicyRunner::new(policy.duplicate()?));
    }
    let me = NodeId::new(Role::Verifier, &cfg.id);
    let stats = vlaguard_node::run(&args, &me, &cfg.fleet, |session, identity, stop| {
        run_verifier_node(session, identity, &cfg, runners, stop)
    })??;
    println!(
        "verifier {}: {} robot-ticks, {} forwards, {:.2} ms per robot-tick, dropped {:?}",
        cfg.id, stats.robot_ticks, stats.forwards, stats.mean_ms_per_robot_tick, stats.dropped.0
    );
    Ok(())
}
