//! Zenoh configuration every node opens its session with, and helpers for
//! meshes on loopback (tests, the local fleet launcher).
//!
//! Zenoh's defaults listen on every interface and scout by multicast; a
//! fleet node should do neither unless its configuration says so.

use std::collections::BTreeSet;
use std::time::Duration;

use zenoh::Session;

/// How a session joins the mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Talks directly to the peers it connects to or is connected by.
    Peer,
    /// Talks only through a router.
    Client,
    /// Routes for clients and peers.
    Router,
}

impl ZenohMode {
    fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

/// Errors configuring or opening a session.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// An endpoint or setting Zenoh rejects.
    #[error("zenoh configuration {key}: {message}")]
    Config { key: String, message: String },
    /// The session could not be opened.
    #[error("opening the zenoh session failed: {0}")]
    Open(String),
    /// A Zenoh operation failed after opening.
    #[error("zenoh {what} failed: {message}")]
    Operation { what: &'static str, message: String },
    /// The session listens on no TCP locator.
    #[error("the session reports no tcp listening locator")]
    NoLocator,
    /// Waiting for nodes took too long.
    #[error("timed out after {waited:?} with {seen} of {wanted} liveliness tokens on {pattern}")]
    Timeout { pattern: String, seen: usize, wanted: usize, waited: Duration },
}

/// The link lease a fleet's nodes and router use (ms). A node that exits is
/// noticed at once (its socket closes); the lease only finds one that hangs.
/// It was 1 s, and on a 2-core machine with a busy loop per core a router
/// once went a second without a word from a running agent: it closed the
/// link, the agent's messages were lost until it reconnected, and the world
/// waited out its 3 s command timeout (docs/notebook/tests.md, the view entry).
pub const DEFAULT_LEASE_MS: u64 = 5000;

/// Builds a [`zenoh::Config`] with explicit endpoints and multicast scouting off by default.
#[derive(Debug, Clone)]
pub struct ZenohConfigBuilder {
    mode: ZenohMode,
    listen: Vec<String>,
    connect: Vec<String>,
    multicast_scouting: bool,
    lease: Option<Duration>,
    tls: Option<serde_json::Value>,
    acl: Option<serde_json::Value>,
    downsampling: Option<serde_json::Value>,
}

impl ZenohConfigBuilder {
    /// A session in `mode` that listens and connects nowhere yet.
    pub fn new(mode: ZenohMode) -> Self {
        Self {
            mode,
            listen: Vec::new(),
            connect: Vec::new(),
            multicast_scouting: false,
            lease: None,
            tls: None,
            acl: None,
            downsampling: None,
        }
    }

    /// Adds a listening endpoint such as `tcp/127.0.0.1:7447` (port 0: any free one).
    pub fn listen(mut self, endpoint: impl Into<String>) -> Self {
        self.listen.push(endpoint.into());
        self
    }

    /// Adds an endpoint to connect to.
    pub fn connect(mut self, endpoint: impl Into<String>) -> Self {
        self.connect.push(endpoint.into());
        self
    }

    /// Turns multicast scouting on (off by default).
    pub fn multicast_scouting(mut self, enabled: bool) -> Self {
        self.multicast_scouting = enabled;
        self
    }

    /// Sets this node's link lease: how soon a hung node is noticed (Zenoh's default is 10 s).
    /// See [`DEFAULT_LEASE_MS`] for the fleet's.
    pub fn lease(mut self, lease: Duration) -> Self {
        self.lease = Some(lease);
        self
    }

    /// Mutual TLS with these settings ([`crate::transport::tls_settings`]).
    pub fn tls(mut self, settings: serde_json::Value) -> Self {
        self.tls = Some(settings);
        self
    }

    /// Access control (routers; [`crate::transport::acl`]).
    pub fn acl(mut self, acl: serde_json::Value) -> Self {
        self.acl = Some(acl);
        self
    }

    /// Per-link rate caps (routers; [`crate::transport::world_rate_limits`]).
    pub fn downsampling(mut self, rules: serde_json::Value) -> Self {
        self.downsampling = Some(rules);
        self
    }

    /// The Zenoh configuration.
    pub fn build(&self) -> Result<zenoh::Config, NetError> {
        let mut config = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| NetError::Config { key: key.to_owned(), message: e.to_string() })
        };
        let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        set("mode", format!("\"{}\"", self.mode.as_str()))?;
        set("listen/endpoints", json(&self.listen))?;
        set("connect/endpoints", json(&self.connect))?;
        set("scouting/multicast/enabled", self.multicast_scouting.to_string())?;
        if !self.multicast_scouting {
            set("scouting/delay", "0".into())?;
        }
        if let Some(lease) = self.lease {
            set("transport/link/tx/lease", lease.as_millis().to_string())?;
        }
        if let Some(tls) = &self.tls {
            set("transport/link/tls", tls.to_string())?;
        }
        if let Some(acl) = &self.acl {
            set("access_control", acl.to_string())?;
        }
        if let Some(rules) = &self.downsampling {
            set("downsampling", rules.to_string())?;
        }
        Ok(config)
    }

    /// Builds the configuration and opens the session.
    pub async fn open(&self) -> Result<Session, NetError> {
        let config = self.build()?;
        zenoh::open(config).await.map_err(|e| NetError::Open(e.to_string()))
    }
}

/// The first TCP locator a session listens on, e.g. `tcp/127.0.0.1:40123`:
/// how a node that listened on port 0 tells others where to connect.
pub async fn tcp_locator(session: &Session) -> Result<String, NetError> {
    session
        .info()
        .locators()
        .await
        .into_iter()
        .map(|l| l.to_string())
        .find(|l| l.starts_with("tcp/"))
        .ok_or(NetError::NoLocator)
}

/// Opens a peer listening on a free loopback port chosen by the OS (no race
/// between picking and binding) and connected to `connect`; returns it with
/// its locator. Each test mesh gets its own ports this way.
pub async fn open_loopback_peer(connect: &[String]) -> Result<(Session, String), NetError> {
    let mut builder = ZenohConfigBuilder::new(ZenohMode::Peer).listen("tcp/127.0.0.1:0");
    for endpoint in connect {
        builder = builder.connect(endpoint.clone());
    }
    let session = builder.open().await?;
    let locator = tcp_locator(&session).await?;
    Ok((session, locator))
}

/// Waits until `wanted` distinct liveliness tokens matching `pattern` are
/// alive. A node declares its token after its subscribers, so once its token
/// is seen, messages published to it are routed. Blocks the calling thread.
pub fn wait_for_tokens_blocking(
    session: &Session,
    pattern: &str,
    wanted: usize,
    timeout: Duration,
) -> Result<BTreeSet<String>, NetError> {
    use zenoh::Wait;
    let op = |what| move |e: zenoh::Error| NetError::Operation { what, message: e.to_string() };
    let subscriber =
        session.liveliness().declare_subscriber(pattern).history(true).wait().map_err(op("liveliness subscriber"))?;
    let mut seen = BTreeSet::new();
    let deadline = std::time::Instant::now() + timeout;
    while seen.len() < wanted {
        match subscriber.recv_deadline(deadline).map_err(op("liveliness subscriber"))? {
            Some(sample) => {
                let key = sample.key_expr().as_str().to_owned();
                match sample.kind() {
                    zenoh::sample::SampleKind::Put => seen.insert(key),
                    zenoh::sample::SampleKind::Delete => seen.remove(&key),
                };
            }
            None => {
                return Err(NetError::Timeout {
                    pattern: pattern.to_owned(),
                    seen: seen.len(),
                    wanted,
                    waited: timeout,
                })
            }
        }
    }
    subscriber.undeclare().wait().map_err(op("liveliness undeclare"))?;
    Ok(seen)
}

/// [`wait_for_tokens_blocking`] for async callers (needs tokio's multi-thread runtime).
pub async fn wait_for_tokens(
    session: &Session,
    pattern: &str,
    wanted: usize,
    timeout: Duration,
) -> Result<BTreeSet<String>, NetError> {
    tokio::task::block_in_place(|| wait_for_tokens_blocking(session, pattern, wanted, timeout))
}

/// Opens `n` peers on loopback, each on its own OS-chosen port and connected
/// to every earlier one, so the mesh is complete without relying on gossip.
pub async fn open_loopback_mesh(n: usize) -> Result<Vec<Session>, NetError> {
    let mut sessions = Vec::with_capacity(n);
    let mut locators = Vec::with_capacity(n);
    for _ in 0..n {
        let (session, locator) = open_loopback_peer(&locators).await?;
        sessions.push(session);
        locators.push(locator);
    }
    Ok(sessions)
}

/// Closes every session (Zenoh wants this before the runtime ends).
pub async fn close_all(sessions: Vec<Session>) -> Result<(), NetError> {
    for s in sessions {
        s.close().await.map_err(|e| NetError::Operation { what: "close", message: e.to_string() })?;
    }
    Ok(())
}
