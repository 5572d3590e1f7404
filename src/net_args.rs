//! Zenoh options shared by every node subcommand.

use anyhow::Result;
use clap::Args;
use vlaguard_protocol::{ZenohConfigBuilder, ZenohMode};

/// How a node joins the mesh.
#[derive(Debug, Clone, Args)]
pub struct NetArgs {
    /// Fleet name (key-expression chunk).
    #[arg(long, default_value = "fleet")]
    pub fleet: String,
    /// Zenoh mode: peer, client or router.
    #[arg(long, default_value = "peer", value_parser = parse_mode)]
    pub mode: ZenohMode,
    /// Endpoints to listen on (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoints to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Enable multicast scouting (off by default).
    #[arg(long)]
    pub multicast: bool,
}

fn parse_mode(s: &str) -> Result<ZenohMode, String> {
    match s {
        "peer" => Ok(ZenohMode::Peer),
        "client" => Ok(ZenohMode::Client),
        "router" => Ok(ZenohMode::Router),
        other => Err(format!("unknown zenoh mode {other:?} (peer, client or router)")),
    }
}

impl NetArgs {
    /// The Zenoh configuration these options describe.
    pub fn config(&self) -> Result<zenoh::Config> {
        let mut b = ZenohConfigBuilder::new(self.mode).multicast_scouting(self.multicast);
        for e in &self.listen {
            b = b.listen(e.clone());
        }
        for e in &self.connect {
            b = b.connect(e.clone());
        }
        Ok(b.build()?)
    }
}
