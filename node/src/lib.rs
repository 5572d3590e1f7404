//! What every node binary does around its tick loop, in one place: read
//! its arguments and its own configuration file (the operator's `vlaguard
//! fleet up` or `fleet configs` writes one per node), load its key and the
//! trust file, join the fleet's router (mutual TLS with its own certificate
//! and never anything else, unless told `--insecure`: plain TCP), stop on
//! Ctrl-C, and write its counters as JSON. A node binary links this, its own
//! crate and `protocol`, so an observer or consensus host needs neither
//! libtorch nor MuJoCo.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde::Serialize;
use vlaguard_protocol::{identity, transport, NodeId, NodeIdentity, ZenohConfigBuilder, ZenohMode};
use zenoh::{Session, Wait};

/// Why a node could not start (or write its counters).
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// A file that is missing, unreadable, or does not parse; names the file and field.
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    /// A key, trust file or certificate refused.
    #[error(transparent)]
    Identity(#[from] vlaguard_protocol::IdentityError),
    /// A Zenoh configuration that could not be built.
    #[error(transparent)]
    Net(#[from] vlaguard_protocol::NetError),
    /// The router could not be joined.
    #[error("joining the fleet at {router}: {message}")]
    Join { router: String, message: String },
    /// A secure node (the default) given an endpoint that is not TLS.
    #[error("--connect {0:?}: a node connects over mutual TLS (a tls/ endpoint) unless started with --insecure")]
    NotTls(String),
    /// An --insecure node given a TLS endpoint.
    #[error("--connect {0:?}: an --insecure node joins over plain TCP (a tcp/ endpoint); drop --insecure to use TLS")]
    NotPlain(String),
    /// The session did not close cleanly.
    #[error("closing the session: {0}")]
    Close(String),
    /// The Ctrl-C handler could not be installed.
    #[error("installing the Ctrl-C handler: {0}")]
    Signal(String),
}

/// The arguments every node binary takes.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// This node's configuration (TOML), as `vlaguard fleet up` writes it
    /// to OUT/nodes/ or `vlaguard fleet configs` to a folder.
    #[arg(long)]
    pub config: PathBuf,
    /// The fleet router to join (tls/HOST:PORT; tcp/HOST:PORT with --insecure).
    #[arg(long)]
    pub connect: String,
    /// Key folder from `vlaguard fleet keys`: this node's private key and the trust file.
    #[arg(long)]
    pub keys: PathBuf,
    /// Mutual TLS (the default) or plain TCP.
    #[command(flatten)]
    pub security: SecurityArgs,
    /// Session lease (ms): how soon the router notices this node hung (one
    /// that exits is noticed at once: its socket closes).
    #[arg(long, default_value_t = vlaguard_protocol::net::DEFAULT_LEASE_MS)]
    pub lease_ms: u64,
    /// Write the node's counters as JSON to this path when it stops.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// How a fleet's links are protected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LinkSecurity {
    /// Mutual TLS with fleet certificates, behind the router's ACL: the default.
    MutualTls,
    /// Plain TCP, no ACL (`--insecure`): for a lab on loopback only.
    PlainTcp,
}

impl LinkSecurity {
    /// Whether links are mutual TLS.
    pub fn is_secure(self) -> bool {
        self == LinkSecurity::MutualTls
    }
}

/// What an `--insecure` fleet or node prints on start, in `fleet status` and in its report.
pub const INSECURE_WARNING: &str = "WARNING: --insecure: plain TCP and no router ACL; any process that reaches \
the router can join the fleet, read all its traffic and flood it (signatures still refuse forgeries)";

/// The security flags every command that joins a fleet takes: mutual TLS
/// behind the router's ACL unless `--insecure` is given.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct SecurityArgs {
    /// Mutual TLS with the key folder's certificates behind the router's ACL:
    /// the default, so this flag only says so.
    #[arg(long)]
    pub secure: bool,
    /// Plain TCP with no router ACL: any process that reaches the router can
    /// join, read the traffic and flood it. For a lab on loopback; prints a warning.
    #[arg(long, conflicts_with = "secure")]
    pub insecure: bool,
}

impl SecurityArgs {
    /// The mode these flags ask for.
    pub fn mode(&self) -> LinkSecurity {
        if self.insecure {
            LinkSecurity::PlainTcp
        } else {
            LinkSecurity::MutualTls
        }
    }

    /// The arguments that ask a child process for `mode` again.
    pub fn flags(mode: LinkSecurity) -> Vec<String> {
        match mode {
            LinkSecurity::MutualTls => Vec::new(),
            LinkSecurity::PlainTcp => vec!["--insecure".to_owned()],
        }
    }
}

/// How a node binary starts: tracing on, its arguments parsed ([`NodeArgs`];
/// `about` is its `--help` text, `name` its binary's name), its
/// configuration file read. A bad argument prints clap's message and exits 2.
pub fn start<C: DeserializeOwned>(name: &'static str, about: &'static str) -> Result<(NodeArgs, C), LaunchError> {
    use clap::{Args, FromArgMatches};
    init_tracing();
    // After the arguments: their struct's own doc would otherwise be the about text.
    let command = NodeArgs::augment_args(clap::Command::new(name).version(env!("CARGO_PKG_VERSION")))
        .about(about)
        .long_about(about);
    let args = NodeArgs::from_arg_matches(&command.get_matches()).unwrap_or_else(|e| e.exit());
    let config = load_config(&args.config)?;
    Ok((args, config))
}

/// Reads a node's configuration file; an unknown or bad field is named.
pub fn load_config<C: DeserializeOwned>(path: &Path) -> Result<C, LaunchError> {
    let file = |message: String| LaunchError::File { path: path.to_owned(), message };
    let text = std::fs::read_to_string(path).map_err(|e| file(e.to_string()))?;
    toml::from_str(&text).map_err(|e| file(e.to_string()))
}

/// Writes a node's configuration file (what [`load_config`] reads back).
pub fn write_config<C: Serialize>(path: &Path, cfg: &C) -> Result<(), LaunchError> {
    let file = |message: String| LaunchError::File { path: path.to_owned(), message };
    let text = toml::to_string_pretty(cfg).map_err(|e| file(e.to_string()))?;
    std::fs::write(path, text).map_err(|e| file(e.to_string()))
}

/// The Zenoh client configuration for `node` of `fleet` joining `router`:
/// with `secure` (the default) the key folder's mutual TLS for this node's
/// own certificate (checked: [`transport::tls_settings`], which warns of one
/// about to expire), otherwise plain TCP. A secure node refuses an endpoint
/// that is not TLS, an insecure one an endpoint that is.
pub fn client_config(
    router: &str,
    lease: Duration,
    secure: Option<(&Path, &NodeId, &str)>,
) -> Result<zenoh::Config, LaunchError> {
    let mut builder = ZenohConfigBuilder::new(ZenohMode::Client).connect(router.to_owned()).lease(lease);
    match secure {
        Some((keys, node, fleet)) => {
            if !router.starts_with("tls/") {
                return Err(LaunchError::NotTls(router.to_owned()));
            }
            builder = builder.tls(transport::tls_settings(keys, &transport::common_name(node), fleet)?);
        }
        None if router.starts_with("tls/") => return Err(LaunchError::NotPlain(router.to_owned())),
        None => {}
    }
    Ok(builder.build()?)
}

/// Loads `node`'s identity from the key folder and joins the router.
pub fn join(args: &NodeArgs, node: &NodeId, fleet: &str) -> Result<(Session, NodeIdentity), LaunchError> {
    let (key, trust) = identity::load_node(&args.keys, node, fleet)?;
    let mode = args.security.mode();
    if !mode.is_secure() {
        tracing::warn!("{INSECURE_WARNING}");
    }
    let secure = mode.is_secure().then_some((args.keys.as_path(), node, fleet));
    let config = client_config(&args.connect, Duration::from_millis(args.lease_ms), secure)?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| LaunchError::Join { router: args.connect.clone(), message: e.to_string() })?;
    Ok((session, NodeIdentity { key, trust: Arc::new(trust) }))
}

/// A node's run, as every node binary does it: joins the fleet as `node`,
/// runs `body` (the node's tick loop) with the session, its identity and a
/// Ctrl-C stop switch, closes the session, and writes what `body` returned
/// to `--json`. Outer error: the launch; inner: the node's own.
pub fn run<S: Serialize, E>(
    args: &NodeArgs,
    node: &NodeId,
    fleet: &str,
    body: impl FnOnce(&Session, &NodeIdentity, &AtomicBool) -> Result<S, E>,
) -> Result<Result<S, E>, LaunchError> {
    let (session, identity) = join(args, node, fleet)?;
    let stop = stop_on_signal()?;
    let out = body(&session, &identity, &stop);
    session.close().wait().map_err(|e| LaunchError::Close(e.to_string()))?;
    if let Ok(stats) = &out {
        write_json(args.json.as_deref(), stats)?;
    }
    Ok(out)
}

/// A flag set on Ctrl-C (SIGINT) or SIGTERM: the node finishes its tick and stops.
pub fn stop_on_signal() -> Result<Arc<AtomicBool>, LaunchError> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)).map_err(|e| LaunchError::Signal(e.to_string()))?;
    Ok(stop)
}

/// Writes `value` as pretty JSON to `path` when given.
pub fn write_json<T: Serialize>(path: Option<&Path>, value: &T) -> Result<(), LaunchError> {
    let Some(path) = path else { return Ok(()) };
    let file = |message: String| LaunchError::File { path: path.to_owned(), message };
    let text = serde_json::to_string_pretty(value).map_err(|e| file(e.to_string()))?;
    std::fs::write(path, text).map_err(|e| file(e.to_string()))
}

/// `tracing` to stderr, filtered by `RUST_LOG` (default: info for us, warn
/// for zenoh, and a link's failure: Zenoh tells it at debug, and a link
/// closed by its lease or a reset is where lost messages start), in colour
/// only on a terminal (never into a log file).
pub fn init_tracing() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(
            "info,zenoh=warn,zenoh::net::runtime::orchestrator=error,zenoh_transport::unicast::universal::link=debug",
        )
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .try_init();
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Flags {
        #[command(flatten)]
        security: SecurityArgs,
    }

    #[test]
    fn nodes_are_secure_unless_told_insecure_and_never_both() {
        let mode = |args: &[&str]| Flags::try_parse_from([&["node"], args].concat()).map(|f| f.security.mode());
        assert_eq!(mode(&[]).ok(), Some(LinkSecurity::MutualTls));
        assert_eq!(mode(&["--secure"]).ok(), Some(LinkSecurity::MutualTls));
        assert_eq!(mode(&["--insecure"]).ok(), Some(LinkSecurity::PlainTcp));
        let both = mode(&["--secure", "--insecure"]).unwrap_err().to_string();
        assert!(both.contains("--insecure") && both.contains("--secure"), "{both}");
        assert_eq!(SecurityArgs::flags(LinkSecurity::PlainTcp), ["--insecure"]);
    }

    #[test]
    fn a_secure_node_refuses_plain_tcp_and_an_insecure_one_tls() {
        let node = NodeId::new(vlaguard_protocol::Role::Agent, "r0");
        let lease = Duration::from_secs(1);
        let secure = Some((Path::new("/nonexistent"), &node, "f"));
        let e = client_config("tcp/127.0.0.1:7447", lease, secure).unwrap_err().to_string();
        assert!(e.contains("--connect") && e.contains("--insecure"), "{e}");
        let e = client_config("tls/127.0.0.1:7447", lease, None).unwrap_err().to_string();
        assert!(e.contains("--connect") && e.contains("--insecure"), "{e}");
        assert!(client_config("tcp/127.0.0.1:7447", lease, None).is_ok());
    }
}
