//! An attacker on the fleet's router, as a separate process: the
//! `vlaguard-mesh-attacker` red team (a plain Zenoh client with a key no
//! trust file lists and, optionally, a key stolen from a fleet node). It
//! prints what it sent as JSON.
//!
//! Example: attacker --router tcp/127.0.0.1:7447 --fleet demo --seconds 8 \
//!          --stolen-key keys/observer-o1.key --stolen-id o1

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use vlaguard_mesh_attacker::AttackPlan;
use vlaguard_protocol::{NodeId, NodeKey, Role};

#[derive(Debug, Parser)]
#[command(about = "Attacks a VLAGuard fleet from its router, as an outsider or with a stolen key")]
struct Args {
    /// The fleet's router.
    #[arg(long)]
    router: String,
    /// Fleet name.
    #[arg(long)]
    fleet: String,
    /// How long to attack (s).
    #[arg(long, default_value_t = 8.0)]
    seconds: f64,
    /// A fleet node's private key the attacker stole (PKCS#8 PEM).
    #[arg(long)]
    stolen_key: Option<PathBuf>,
    /// The observer id that key belongs to.
    #[arg(long, default_value = "o1")]
    stolen_id: String,
    /// Messages per second of the flood.
    #[arg(long, default_value_t = 10_000)]
    flood_rate: u32,
    /// With a stolen key: up to this much longer (s) until an episode has
    /// ended and its lie about that episode's last tick was told.
    #[arg(long, default_value_t = 0.0)]
    outlast_episode: f64,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let stolen = match &args.stolen_key {
        Some(p) => Some(NodeKey::load(p, NodeId::new(Role::Observer, &args.stolen_id))?),
        None => None,
    };
    let outlast_episode = Duration::try_from_secs_f64(args.outlast_episode)
        .map_err(|e| anyhow::anyhow!("--outlast-episode {}: {e}", args.outlast_episode))?;
    let plan = AttackPlan { flood_rate: args.flood_rate, outlast_episode, ..AttackPlan::all(stolen) };
    let never = AtomicBool::new(false);
    let sent = vlaguard_mesh_attacker::run(
        &args.router,
        &args.fleet,
        &plan,
        &never,
        Some(
            Duration::try_from_secs_f64(args.seconds)
                .map_err(|e| anyhow::anyhow!("--seconds {}: {e}", args.seconds))?,
        ),
    )?;
    println!("{}", serde_json::to_string(&sent)?);
    Ok(())
}
