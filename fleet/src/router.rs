//! The fleet's router and the sessions that join it: plain TCP for the
//! lab's in-process meshes and `--insecure` fleets (with rate caps on the
//! world's keys), mutual TLS behind the ACL for secure ones.

use std::path::Path;
use std::time::Duration;

use vlaguard_protocol::transport::{self, WorldKeys};
use vlaguard_protocol::{NodeId, ZenohConfigBuilder, ZenohMode};
use vlaguard_sim_world::scene::robot_id;
use zenoh::{Session, Wait};

use crate::config::FleetConfig;
use crate::error::{FleetError, Result};

impl FleetConfig {
    /// A client configuration for a node joining this fleet's router at `router`.
    pub fn client(&self, router: &str) -> Result<zenoh::Config> {
        Ok(vlaguard_node::client_config(router, Duration::from_millis(self.net.lease_ms), None)?)
    }

    /// [`Self::open_router`] for the lab's in-process meshes (`eval-mesh`,
    /// `bench mesh`), which run plain TCP with no ACL so that the wire
    /// threats can reach them: refused on any address but loopback.
    pub fn open_loopback_router(&self) -> Result<(Session, String)> {
        let loopback = |e: &String| {
            let host = e.split_once('/').map_or("", |(_, a)| a);
            host.starts_with("127.") || host.starts_with("localhost:") || host.starts_with("[::1]:")
        };
        if let Some(e) = self.net.listen.iter().chain(&self.net.connect).find(|e| !loopback(e)) {
            return Err(FleetError::Invalid(format!(
                "net endpoint {e:?}: the lab's in-process meshes run plain TCP without an ACL, on loopback only \
                 (127.0.0.1); run a fleet across hosts with `fleet up`"
            )));
        }
        self.open_router()
    }

    /// Opens the fleet's router (plain TCP); returns it with the locator nodes connect to.
    pub fn open_router(&self) -> Result<(Session, String)> {
        let mut b = ZenohConfigBuilder::new(ZenohMode::Router).lease(Duration::from_millis(self.net.lease_ms));
        for e in &self.net.listen {
            b = b.listen(e.clone());
        }
        for e in &self.net.connect {
            b = b.connect(e.clone());
        }
        if self.net.world_key_hz > 0.0 {
            let caps = transport::world_rate_limits(&self.world_keys(), self.net.world_key_hz)
                .map_err(|e| FleetError::Invalid(format!("[net] world_key_hz: {e}")))?;
            b = b.downsampling(caps);
        }
        open_router_with(b.build()?)
    }

    /// The router's configuration for a `--secure` fleet: mutual TLS with the
    /// certificates in `keys`, the ACL from its trust file, every endpoint
    /// `tls/` (a plain `tcp/` one in the fleet file is taken as its TLS twin).
    pub fn secure_router_config(&self, keys: &Path) -> Result<String> {
        let trust_path = keys.join(vlaguard_protocol::identity::TRUST_FILE);
        let text = std::fs::read_to_string(&trust_path)
            .map_err(|source| FleetError::Read { path: trust_path.clone(), source })?;
        let trust: vlaguard_protocol::TrustFile =
            toml::from_str(&text).map_err(|e| FleetError::File { path: trust_path.clone(), message: e.to_string() })?;
        if trust.fleet != self.name {
            return Err(FleetError::Invalid(format!(
                "{}: field `fleet` is {:?} but the fleet file names {:?}",
                trust_path.display(),
                trust.fleet,
                self.name
            )));
        }
        let tls = |v: &[String]| v.iter().map(|e| e.replacen("tcp/", "tls/", 1)).collect::<Vec<_>>();
        Ok(transport::router_config(
            keys,
            ROUTER_ID,
            &trust,
            &tls(&self.net.listen),
            &tls(&self.net.connect),
            self.net.lease_ms,
        )?)
    }

    /// A client configuration for node `node` of a `--secure` fleet joining `router` (a `tls/` endpoint).
    pub fn secure_client(&self, router: &str, keys: &Path, node: &NodeId) -> Result<zenoh::Config> {
        let lease = Duration::from_millis(self.net.lease_ms);
        Ok(vlaguard_node::client_config(router, lease, Some((keys, node, &self.name)))?)
    }

    /// Every cell's world keys, for the router's rate caps.
    pub fn world_keys(&self) -> Vec<WorldKeys> {
        self.cells()
            .iter()
            .map(|c| WorldKeys { fleet: c.name.clone(), robots: (0..c.scenario.robots).map(robot_id).collect() })
            .collect()
    }
}

/// The router's id in certificate names (`router-fleet`).
pub const ROUTER_ID: &str = "fleet";

/// Opens a router from `config`; returns it with the locator nodes connect to (TLS first).
pub fn open_router_with(config: zenoh::Config) -> Result<(Session, String)> {
    let session = zenoh::open(config).wait().map_err(|e| FleetError::zenoh("opening the fleet router", e))?;
    let locators: Vec<String> = session.info().locators().wait().into_iter().map(|l| l.to_string()).collect();
    let locator = locators
        .iter()
        .find(|l| l.starts_with("tls/"))
        .or_else(|| locators.iter().find(|l| l.starts_with("tcp/")))
        .cloned()
        .ok_or_else(|| FleetError::Invalid("the fleet router listens on no TCP or TLS locator".into()))?;
    Ok((session, locator))
}
