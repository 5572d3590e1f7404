//! `vlaguard fleet ...`: start, watch, record and stop a fleet; make its
//! keys and node configurations. Arguments and printing only; the launchers
//! are in `vlaguard_fleet`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Result};
use clap::Subcommand;
use vlaguard_fleet::view::ViewOptions;
use vlaguard_fleet::{launch, ops, FleetConfig};
use vlaguard_node::SecurityArgs;

/// A running fleet joined as its operator (`fleet record`, `fleet view`).
#[derive(Debug, clap::Args)]
pub struct OperatorArgs {
    /// Fleet file (TOML).
    config: PathBuf,
    /// The cell to join, of a fleet file with `[[cell]]` tables.
    #[arg(long)]
    cell: Option<String>,
    /// The fleet router to join.
    #[arg(long)]
    connect: String,
    /// Key folder from `vlaguard fleet keys` (the operator's key and the trust file).
    #[arg(long)]
    keys: PathBuf,
    /// Mutual TLS with the operator's certificate (the default), or --insecure: plain TCP.
    #[command(flatten)]
    security: SecurityArgs,
}

/// The live Foxglove view of a fleet that this command starts.
#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// Serve the live Foxglove view (cameras, attention, the 3D cell,
    /// scores, verdicts) on ADDR, 127.0.0.1:8765 when given without one: it
    /// shows everything the fleet sends to whoever connects, so name
    /// another address than loopback only on a network you trust.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = vlaguard_fleet::view::DEFAULT_LISTEN)]
    pub view: Option<std::net::SocketAddr>,
    /// With --view: camera and attention images on every this many ticks
    /// (scores, verdicts and the scene on every tick; every second tick
    /// kept the demo at 98% of its unviewed speed, every tick at 94%).
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..))]
    pub view_images_every: u64,
}

impl ViewArgs {
    /// What `fleet up` is told.
    pub fn options(&self) -> Option<ViewOptions> {
        self.view.map(|listen| ViewOptions { listen, image_every_ticks: self.view_images_every })
    }
}

/// Fleet operations.
#[derive(Debug, Subcommand)]
pub enum FleetCommand {
    /// Start a world, its agents, observers and consensus as separate
    /// processes on one Zenoh mesh; a live status line per robot; Ctrl-C stops all.
    /// A fleet of cells starts every cell (each its own `fleet up --cell`,
    /// its report in OUT/CELL), or the one `--cell` names.
    ///
    /// Example: `vlaguard fleet up scenarios/fleet_demo.toml --keys keys/demo --out out/fleet`
    Up {
        /// Fleet file (TOML), e.g. scenarios/fleet_demo.toml.
        config: PathBuf,
        /// The cell to run, of a fleet file with `[[cell]]` tables.
        #[arg(long)]
        cell: Option<String>,
        /// Key folder from `vlaguard fleet keys` (default: throwaway keys in OUT/keys).
        #[arg(long)]
        keys: Option<PathBuf>,
        /// Mutual TLS with the key folder's certificates behind the router's
        /// ACL from its trust file (the default; the router's config is
        /// written to OUT/router.json5), or --insecure: plain TCP.
        #[command(flatten)]
        security: SecurityArgs,
        /// Folder for the report (text, JSON, PNG timeline) and the verdict log.
        #[arg(long, default_value = "out/fleet")]
        out: PathBuf,
        /// Record every envelope the nodes exchange into this MCAP file (for `vlaguard replay`).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Run in the background and return once every node has started;
        /// then `fleet status|logs|down OUT`.
        #[arg(long)]
        detach: bool,
        #[command(flatten)]
        view: ViewArgs,
    },
    /// Each process of a fleet that `fleet up --out OUT` started: running or
    /// stopped, and its log's last line; the report once it has finished.
    ///
    /// Example: `vlaguard fleet status out/fleet`
    Status {
        /// The fleet's folder (`fleet up --out`).
        #[arg(default_value = "out/fleet")]
        out: PathBuf,
    },
    /// The last lines of each node's log (or one node's).
    ///
    /// Example: `vlaguard fleet logs out/fleet consensus --lines 50`
    Logs {
        /// The fleet's folder (`fleet up --out`).
        out: PathBuf,
        /// One node (`world`, `agent-r0`, `observer-o0`, `consensus`, `fleet-up`).
        node: Option<String>,
        /// Lines per log.
        #[arg(long, default_value_t = 20)]
        lines: usize,
    },
    /// Stop a fleet that `fleet up --out OUT` started: it stops every node
    /// and writes its report (as Ctrl-C does); stragglers are killed.
    ///
    /// Example: `vlaguard fleet down out/fleet`
    Down {
        /// The fleet's folder (`fleet up --out`).
        #[arg(default_value = "out/fleet")]
        out: PathBuf,
        /// Seconds to wait before killing what is still running.
        #[arg(long, default_value_t = 20.0)]
        timeout_s: f64,
    },
    /// Join a running fleet's router as the operator and record every
    /// envelope into an MCAP file (one channel per key, a schema per
    /// message type) until Ctrl-C.
    ///
    /// Example: `vlaguard fleet record fleet.toml --connect tcp/127.0.0.1:7447 --keys keys/ --out run.mcap`
    Record {
        #[command(flatten)]
        join: OperatorArgs,
        /// The MCAP file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Join a running fleet's router as the operator and serve its live
    /// view over the Foxglove WebSocket protocol until Ctrl-C: every camera,
    /// each robot's attention over its frame with the confirmed regions, the
    /// cell in 3D coloured by verdict, every check's score per tick, verdict
    /// changes as log lines. Every envelope is checked as any node checks it.
    ///
    /// Example: `vlaguard fleet view fleet.toml --connect tls/127.0.0.1:7447 --keys out/fleet/keys`
    View {
        #[command(flatten)]
        join: OperatorArgs,
        /// Where to serve the view: loopback unless you name another
        /// address (it shows everything the fleet sends to whoever connects).
        #[arg(long, default_value = vlaguard_fleet::view::DEFAULT_LISTEN)]
        listen: std::net::SocketAddr,
        /// Camera and attention images on every this many ticks.
        #[arg(long, value_name = "N", default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..))]
        images_every: u64,
    },
    /// Run one router of a fleet (mutual TLS, the ACL from the key
    /// folder's trust file) until Ctrl-C: one per host of a fleet across hosts.
    ///
    /// Example: `vlaguard fleet router fleet.toml --keys keys/ --listen tls/10.77.0.2:7447 --connect tls/10.77.0.1:7447`
    Router {
        /// Fleet file (TOML).
        config: PathBuf,
        /// The cell to run, of a fleet file with `[[cell]]` tables.
        #[arg(long)]
        cell: Option<String>,
        /// Key folder from `vlaguard fleet keys` (its router certificate must name this host's address).
        #[arg(long)]
        keys: PathBuf,
        /// Where to listen (repeatable; default: the fleet file's `net.listen`, as TLS).
        #[arg(long)]
        listen: Vec<String>,
        /// Other routers to join (repeatable; default: the fleet file's `net.connect`).
        #[arg(long)]
        connect: Vec<String>,
        /// Also write the router's Zenoh configuration here (for `zenohd -c`).
        #[arg(long)]
        config_out: Option<PathBuf>,
    },
    /// Write every node's own configuration (TOML) from a fleet file: the
    /// world's, each agent's, observer's and consensus replica's, for the
    /// node binaries on other hosts (observers and consensus need neither
    /// libtorch nor MuJoCo); `fleet up` writes the same to OUT/nodes/.
    ///
    /// Example: `vlaguard fleet configs fleet.toml --out nodes/`
    Configs {
        /// Fleet file (TOML).
        config: PathBuf,
        /// The cell to run, of a fleet file with `[[cell]]` tables.
        #[arg(long)]
        cell: Option<String>,
        /// Folder for the node configurations (ROLE-ID.toml: world-world.toml, agent-r0.toml, observer-o0.toml, consensus-consensus.toml, ...).
        #[arg(long)]
        out: PathBuf,
    },
    /// Make an ed25519 key pair per node of a fleet file (private keys 0600)
    /// and the public trust file every node checks signatures against.
    ///
    /// Example: `vlaguard fleet keys scenarios/fleet_demo.toml --out keys/demo`
    Keys {
        /// Fleet file (TOML).
        config: PathBuf,
        /// The cell to run, of a fleet file with `[[cell]]` tables.
        #[arg(long)]
        cell: Option<String>,
        /// Folder to write the keys and trust.toml into.
        #[arg(long)]
        out: PathBuf,
        /// Another address the router is reached at, for its certificate (repeatable; 127.0.0.1 is always in).
        #[arg(long)]
        router_ip: Vec<std::net::IpAddr>,
        /// How long the TLS certificates are valid, in days (nodes warn at start within 30 days of the end).
        #[arg(long, default_value_t = vlaguard_protocol::transport::DEFAULT_VALIDITY_DAYS, value_parser = clap::value_parser!(i64).range(1..=36500))]
        valid_days: i64,
    },
}

/// Runs a fleet command.
pub fn run(command: FleetCommand) -> Result<()> {
    match command {
        FleetCommand::Configs { config, cell, out } => launch::configs(&load(&config, &cell)?, &out)?,
        FleetCommand::Up { config, cell, keys, security, out, record, detach, view } => {
            let security = security.mode();
            let whole = FleetConfig::load(&config)?;
            if cell.is_none() && !whole.cells.is_empty() {
                if detach || record.is_some() || view.view.is_some() {
                    bail!(
                        "fleet {:?} has cells: --detach, --record and --view work on one cell (`--cell NAME`)",
                        whole.name
                    );
                }
                launch::up_cells(&whole, &config, keys.as_deref(), security, &out)?;
                return Ok(());
            }
            let cfg = whole.one_cell(cell.as_deref())?;
            if detach {
                let mut args: Vec<String> = vec!["fleet".into(), "up".into(), config.display().to_string()];
                args.extend(["--out".into(), out.display().to_string()]);
                if let Some(c) = &cell {
                    args.extend(["--cell".into(), c.clone()]);
                }
                if let Some(k) = &keys {
                    args.extend(["--keys".into(), k.display().to_string()]);
                }
                args.extend(SecurityArgs::flags(security));
                if let Some(r) = &record {
                    args.extend(["--record".into(), r.display().to_string()]);
                }
                if let Some(v) = &view.view {
                    args.extend(["--view".into(), v.to_string()]);
                    args.extend(["--view-images-every".into(), view.view_images_every.to_string()]);
                }
                let pid = ops::detach(&args, &out, Duration::from_secs(120))?;
                println!(
                    "fleet up running in the background (pid {pid}); `vlaguard fleet status {out}`, `fleet logs {out}`, `fleet down {out}`",
                    out = out.display()
                );
            } else {
                launch::up(&cfg, keys.as_deref(), security, &out, record.as_deref(), view.options().as_ref())?;
            }
        }
        FleetCommand::Status { out } => {
            let s = ops::status(&out)?;
            let state = if s.supervisor.running { "running" } else { "stopped" };
            println!("fleet {:?} on {}: {state} (fleet up, pid {})", s.fleet, s.router, s.supervisor.process.pid);
            if !s.security.is_secure() {
                println!("{}", vlaguard_node::INSECURE_WARNING);
            }
            let alive = s.nodes.iter().filter(|n| n.running).count();
            println!("{alive} of {} nodes running", s.nodes.len());
            for n in &s.nodes {
                let st = if n.running { "running" } else { "stopped" };
                println!("{:<14} pid {:>7}  {:<8} {}", n.process.name, n.process.pid, st, n.last_line);
            }
            if let Some(r) = s.report {
                println!("report: {}", r.display());
            }
        }
        FleetCommand::Logs { out, node, lines } => {
            for (process, tail) in ops::logs(&out, node.as_deref(), lines)? {
                println!("==> {} ({}) <==", process.name, process.log.display());
                for l in &tail {
                    println!("{l}");
                }
            }
        }
        FleetCommand::Down { out, timeout_s } => {
            if !(timeout_s.is_finite() && (0.0..=3600.0).contains(&timeout_s)) {
                bail!("--timeout-s {timeout_s} is not a number of seconds in 0-3600");
            }
            let timeout = Duration::from_secs_f64(timeout_s);
            let down = ops::down(&out, timeout)?;
            if down.killed.is_empty() {
                println!("fleet {:?} is down", down.fleet);
            } else {
                println!("fleet {:?} is down; killed after {timeout:?}: {}", down.fleet, down.killed.join(", "));
            }
            if let Some(r) = down.report {
                println!("report: {}", r.display());
            }
        }
        FleetCommand::Record { join, out } => {
            launch::record(&load(&join.config, &join.cell)?, &join.connect, &join.keys, join.security.mode(), &out)?
        }
        FleetCommand::View { join, listen, images_every } => {
            let options = ViewOptions { listen, image_every_ticks: images_every };
            let cfg = load(&join.config, &join.cell)?;
            vlaguard_fleet::view::watch(&cfg, &join.connect, &join.keys, join.security.mode(), &options)?
        }
        FleetCommand::Router { config, cell, keys, listen, connect, config_out } => {
            let mut cfg = load(&config, &cell)?;
            if !listen.is_empty() {
                cfg.net.listen = listen;
            }
            if !connect.is_empty() {
                cfg.net.connect = connect;
            }
            launch::router(&cfg, &keys, config_out.as_deref())?
        }
        FleetCommand::Keys { config, cell, out, router_ip, valid_days } => {
            launch::keys(&load(&config, &cell)?, &out, &router_ip, valid_days)?
        }
    }
    Ok(())
}

/// The fleet file's one cell a command works on (`--cell`).
fn load(config: &std::path::Path, cell: &Option<String>) -> Result<FleetConfig> {
    Ok(FleetConfig::load(config)?.one_cell(cell.as_deref())?)
}
