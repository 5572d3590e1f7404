//! `vlaguard fleet up` and `vlaguard demo`: one process per node (the
//! `vlaguard-world`, `-agent`, `-observer` and `-consensus` binaries) around
//! the operator's router, a live status line per robot, a report.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::{FleetConfig, OPERATOR_ID, WORLD_ID};
use crate::error::{FleetError, Result};
use crate::ops::{FleetState, ProcessEntry};
use crate::preflight;
use crate::recording::Recording;
use crate::router::{open_router_with, ROUTER_ID};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde::Serialize;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    identity, transport, Check, ControlMode, NodeId, NodeIdentity, NodeRuntime, Payload, ReplicaVotes, Role,
    SignatureChecks, TrustStatus,
};
use zenoh::Wait;

use vlaguard_node::{write_json, LinkSecurity, SecurityArgs, INSECURE_WARNING};
use vlaguard_plot::{timeline_plot, Timeline};

/// Loads this node's key and the trust file from `dir`, checked against each other and the fleet.
pub fn load_identity(dir: &Path, node: &NodeId, fleet: &str) -> Result<NodeIdentity> {
    let (key, trust) = identity::load_node(dir, node, fleet)?;
    Ok(NodeIdentity { key, trust: Arc::new(trust) })
}

/// `vlaguard fleet router`: one router of a (mutual TLS) fleet, until Ctrl-C.
pub fn router(cfg: &FleetConfig, keys: &Path, config_out: Option<&Path>) -> Result<()> {
    cfg.validate()?;
    let text = cfg.secure_router_config(keys)?;
    if let Some(p) = config_out {
        std::fs::write(p, &text).map_err(FleetError::write(p))?;
    }
    let config = zenoh::Config::from_json5(&text).map_err(|e| FleetError::zenoh("the router configuration", e))?;
    let (router, locator) = open_router_with(config)?;
    println!("router of fleet {:?} on {locator}", cfg.name);
    let stop = stop_on_signal()?;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
    }
    router.close().wait().map_err(|e| FleetError::zenoh("closing the router", e))?;
    Ok(())
}

/// `vlaguard fleet keys`: a key pair per node, the trust file, a fleet CA
/// and TLS certificates for every node and the router (reached at `router_ips` too), into `out`,
/// valid from now for `valid_days` (short-lived ones for a rotation schedule).
pub fn keys(cfg: &FleetConfig, out: &Path, router_ips: &[std::net::IpAddr], valid_days: i64) -> Result<()> {
    cfg.validate()?;
    let identity = cfg.identity()?;
    identity.write(out)?;
    let router = [(ROUTER_ID.to_owned(), router_ips.to_vec())];
    transport::make_certificates_valid_for(out, &cfg.name, &cfg.nodes(), &router, valid_days)?;
    println!(
        "{} node keys (0600), {}, a fleet CA and {} TLS certificates written to {}",
        identity.keys.len(),
        identity::TRUST_FILE,
        identity.keys.len() + 1,
        out.display()
    );
    Ok(())
}

/// The configuration file of every node of a fleet in `dir` (world,
/// agents, observers, consensus replicas): what their own binaries read.
fn write_node_configs(cfg: &FleetConfig, dir: &Path) -> Result<Vec<(NodeId, PathBuf)>> {
    std::fs::create_dir_all(dir).map_err(FleetError::write(dir))?;
    let mut written = Vec::new();
    let mut write = |node: NodeId, write: &dyn Fn(&Path) -> Result<(), vlaguard_node::LaunchError>| -> Result<()> {
        let path = dir.join(format!("{}.toml", transport::common_name(&node)));
        write(&path)?;
        written.push((node, path));
        Ok(())
    };
    let world = cfg.world_file();
    write(NodeId::new(Role::World, WORLD_ID), &|p| vlaguard_node::write_config(p, &world))?;
    for r in cfg.robots() {
        let agent = cfg.agent_file(&r);
        write(NodeId::new(Role::Agent, &r), &|p| vlaguard_node::write_config(p, &agent))?;
    }
    for o in &cfg.observers {
        let observer = cfg.observer_config(&o.id)?;
        write(NodeId::new(Role::Observer, &o.id), &|p| vlaguard_node::write_config(p, &observer))?;
    }
    for id in cfg.consensus_ids() {
        let consensus = cfg.consensus_config(&id)?;
        write(NodeId::new(Role::Consensus, &id), &|p| vlaguard_node::write_config(p, &consensus))?;
    }
    for v in cfg.verifier_list() {
        let verifier = cfg.verifier_file(&v.id)?;
        write(NodeId::new(Role::Verifier, &v.id), &|p| vlaguard_node::write_config(p, &verifier))?;
    }
    Ok(written)
}

/// `vlaguard fleet configs`.
pub fn configs(cfg: &FleetConfig, out: &Path) -> Result<()> {
    cfg.validate()?;
    for (node, path) in write_node_configs(cfg, out)? {
        println!("{node}: {}", path.display());
    }
    Ok(())
}

/// A node binary installed next to this one (`vlaguard-observer`, ...).
fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().map_err(FleetError::process("locating the vlaguard binary"))?;
    let path = exe.with_file_name(name);
    if !path.is_file() {
        return Err(FleetError::Invalid(format!(
            "{name} is not installed next to {}: build every node binary (cargo build --workspace)",
            exe.display()
        )));
    }
    Ok(path)
}

/// The fleet file at `path`, or the built-in fleet, for a command that works
/// on one cell: a fleet of cells is refused, naming `what` and the cells.
pub fn load(path: Option<&Path>, what: &str) -> Result<FleetConfig> {
    let cfg = match path {
        Some(p) => FleetConfig::load(p)?,
        None => FleetConfig::default(),
    };
    if !cfg.cells.is_empty() {
        return Err(FleetError::Invalid(format!(
            "{what} works on one cell, and fleet {:?} has cells {}: give it a fleet file of one cell",
            cfg.name,
            cfg.cell_names()
        )));
    }
    Ok(cfg)
}

/// Starts every cell of a fleet of cells, each as its own `vlaguard fleet up
/// FILE --cell NAME --out OUT/NAME` (its own router, nodes, report; a cell's
/// `net.connect` joins its router to another's), and waits for all of them;
/// Ctrl-C stops every cell as it stops one. `keys`: a folder with one key
/// folder per cell (`KEYS/NAME`, from `fleet keys FILE --cell NAME`).
pub fn up_cells(cfg: &FleetConfig, file: &Path, keys: Option<&Path>, security: LinkSecurity, out: &Path) -> Result<()> {
    cfg.validate()?;
    for cell in &cfg.cells {
        preflight::check_router_links(&cfg.clone().one_cell(Some(&cell.name))?, keys, security)?;
    }
    std::fs::create_dir_all(out).map_err(FleetError::write(out))?;
    let exe = std::env::current_exe().map_err(FleetError::process("locating the vlaguard binary"))?;
    let stop = stop_on_signal()?;
    let mut cells = Vec::new();
    for cell in &cfg.cells {
        let dir = out.join(&cell.name);
        std::fs::create_dir_all(&dir).map_err(FleetError::write(&dir))?;
        let mut args = vec!["fleet".to_owned(), "up".into(), file.display().to_string()];
        args.extend(["--cell".into(), cell.name.clone(), "--out".into(), dir.display().to_string()]);
        if let Some(k) = keys {
            args.extend(["--keys".into(), k.join(&cell.name).display().to_string()]);
        }
        args.extend(SecurityArgs::flags(security));
        let node = spawn_program(&exe, &format!("cell-{}", cell.name), &args, out)?;
        println!(
            "cell {}: fleet up running (pid {}); its log {}, its report in {}",
            cell.name,
            node.child.id(),
            out.join(format!("{}.log", node.name)).display(),
            dir.display()
        );
        cells.push(node);
    }
    let mut exits: BTreeMap<String, Option<i32>> = BTreeMap::new();
    let mut interrupted = false;
    while exits.len() < cells.len() {
        if stop.load(Ordering::Relaxed) && !interrupted {
            interrupted = true;
            cells.iter().filter(|c| !exits.contains_key(&c.name)).for_each(interrupt);
        }
        for c in cells.iter_mut() {
            if exits.contains_key(&c.name) {
                continue;
            }
            if let Ok(Some(status)) = c.child.try_wait() {
                println!("{} finished ({status})", c.name);
                exits.insert(c.name.clone(), status.code());
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let failed: Vec<&String> = exits.iter().filter(|(_, code)| **code != Some(0)).map(|(n, _)| n).collect();
    if !failed.is_empty() {
        return Err(FleetError::Invalid(format!(
            "{} did not finish cleanly: see their logs in {}",
            failed.iter().map(|n| n.as_str()).collect::<Vec<_>>().join(", "),
            out.display()
        )));
    }
    Ok(())
}

fn stop_on_signal() -> Result<Arc<AtomicBool>> {
    Ok(vlaguard_node::stop_on_signal()?)
}

struct Node {
    name: String,
    /// The binary's file name.
    program: String,
    child: Child,
}

fn spawn_program(program: &Path, name: &str, args: &[String], log_dir: &Path) -> Result<Node> {
    let log_path = log_dir.join(format!("{name}.log"));
    let log = std::fs::File::create(&log_path).map_err(FleetError::write(&log_path))?;
    let child = Command::new(program)
        .args(args)
        .stdout(log.try_clone().map_err(FleetError::write(&log_path))?)
        .stderr(log)
        .spawn()
        .map_err(FleetError::process(format!("starting {name}")))?;
    let program = program.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    Ok(Node { name: name.to_owned(), program, child })
}

fn interrupt(node: &Node) {
    // SIGINT: each node's Ctrl-C handler stops it cleanly (closes its session).
    let _ =
        Command::new("kill").arg("-INT").arg(node.child.id().to_string()).stderr(std::process::Stdio::null()).status();
}

/// One robot's record in the report.
#[derive(Debug, Default, Serialize)]
struct RobotReport {
    robot: String,
    /// Per episode: (tick, statistic, status) as judged.
    timeline: BTreeMap<u64, Vec<(u64, f32, TrustStatus)>>,
    /// Per episode: first tick flagged hijacked or quarantined.
    first_flagged: BTreeMap<u64, u64>,
    /// Per episode: what flagged it first: "print in view" (the precaution)
    /// or "behaviour" (the checks' statistic or the attention rule).
    first_flagged_by: BTreeMap<u64, &'static str>,
    /// Per episode: every reason the first flagging verdict gave.
    first_flagged_reasons: BTreeMap<u64, Vec<String>>,
    /// Per episode: the first tick each alarm gave a reason (the first
    /// replica's verdicts; the weighted checks, which give one every tick,
    /// left out): a print flagged on sight shows here whether steering or
    /// behaviour would have flagged it too.
    checks_raised: BTreeMap<u64, BTreeMap<String, u64>>,
    /// Per episode: task success.
    success: BTreeMap<u64, bool>,
    /// Ticks per control mode.
    modes: BTreeMap<String, u64>,
    /// Per consensus replica: how many of its verdicts flagged the robot
    /// (a replica that disagrees with the others shows here, outvoted).
    flagging_verdicts: BTreeMap<String, u64>,
}

#[derive(Debug, Serialize)]
struct FleetReport {
    /// How its links were protected.
    security: LinkSecurity,
    fleet: String,
    robots: usize,
    attacked_stations: Vec<usize>,
    defense: String,
    episodes: u64,
    wall_seconds: f64,
    robots_report: Vec<RobotReport>,
    node_exit: BTreeMap<String, Option<i32>>,
    /// Messages the operator's own view dropped, by reason.
    operator_dropped: BTreeMap<String, u64>,
    /// Per node: what it dropped, by reason (its own counters).
    node_dropped: BTreeMap<String, BTreeMap<String, u64>>,
    /// Per node: the signature checks it ran and their CPU time.
    signature_checks: BTreeMap<String, SignatureChecks>,
    /// What the Foxglove view showed and dropped (`--view`).
    #[serde(skip_serializing_if = "Option::is_none")]
    view: Option<String>,
}

/// A node's counters (`--json`), if it wrote them.
fn read_counters(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// Starts recording `cfg`'s fleet on `session` into `path`, with the key
/// folder's trust file.
fn start_recording(session: &zenoh::Session, cfg: &FleetConfig, keys_dir: &Path, path: &Path) -> Result<Recording> {
    let trust_path = keys_dir.join(identity::TRUST_FILE);
    let trust = std::fs::read_to_string(&trust_path).map_err(FleetError::read(&trust_path))?;
    Recording::start(session, cfg, trust, Default::default(), path)
}

/// Stops a recording and says what it holds.
fn finish_recording(recording: Recording) -> Result<()> {
    let done = recording.finish()?;
    println!(
        "recorded {} envelopes on {} keys ({:.1} MB) to {}{}",
        done.summary.messages,
        done.summary.channels,
        done.summary.bytes as f64 / 1e6,
        done.path.display(),
        if done.lost > 0 { format!("; {} could not be written", done.lost) } else { String::new() }
    );
    Ok(())
}

/// Joins `cfg`'s running fleet at `connect` as its operator (the key
/// folder's certificate, or plain TCP with a warning under `--insecure`).
pub fn join_as_operator(
    cfg: &FleetConfig,
    connect: &str,
    keys_dir: &Path,
    security: LinkSecurity,
) -> Result<zenoh::Session> {
    cfg.validate()?;
    let me = NodeId::new(Role::Operator, OPERATOR_ID);
    load_identity(keys_dir, &me, &cfg.name)?;
    let client = match security {
        LinkSecurity::MutualTls => cfg.secure_client(connect, keys_dir, &me)?,
        LinkSecurity::PlainTcp => {
            eprintln!("{INSECURE_WARNING}");
            cfg.client(connect)?
        }
    };
    zenoh::open(client).wait().map_err(|e| FleetError::zenoh(format!("joining the fleet at {connect}"), e))
}

/// `vlaguard fleet record`: joins the fleet's router as the operator and
/// records every envelope into `path` until Ctrl-C.
pub fn record(cfg: &FleetConfig, connect: &str, keys_dir: &Path, security: LinkSecurity, path: &Path) -> Result<()> {
    let session = join_as_operator(cfg, connect, keys_dir, security)?;
    let recording = start_recording(&session, cfg, keys_dir, path)?;
    println!("recording fleet {:?} from {connect} to {}; Ctrl-C stops", cfg.name, path.display());
    let stop = stop_on_signal()?;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
    }
    finish_recording(recording)?;
    session.close().wait().map_err(|e| FleetError::zenoh("closing zenoh", e))?;
    Ok(())
}

/// Starts every node of `cfg` as its own process around this process's
/// router, shows a status line per robot, and writes the report to `out`.
/// Every node signs with the keys in `keys` (from `vlaguard fleet keys`);
/// without them, throwaway keys are made in `out/keys`.
///
/// `security`: mutual TLS with the key folder's certificates and the ACL
/// from its trust file, on a router configured by `out/router.json5` (which
/// the stock `zenohd -c` runs as well); or, `--insecure`, plain TCP, said
/// at start, in `fleet status` and in the report.
pub fn up(
    cfg: &FleetConfig,
    keys_dir: Option<&Path>,
    security: LinkSecurity,
    out: &Path,
    record: Option<&Path>,
    view: Option<&crate::view::ViewOptions>,
) -> Result<()> {
    cfg.validate()?;
    preflight::check_router_links(cfg, keys_dir, security)?;
    std::fs::create_dir_all(out).map_err(FleetError::write(out))?;
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).map_err(FleetError::write(&logs))?;
    let keys_dir = match keys_dir {
        Some(d) => d.to_owned(),
        None => {
            let d = out.join("keys");
            cfg.identity()?.write(&d)?;
            transport::make_certificates(&d, &cfg.name, &cfg.nodes(), &[(ROUTER_ID.to_owned(), Vec::new())])?;
            d
        }
    };
    let operator = load_identity(&keys_dir, &NodeId::new(Role::Operator, OPERATOR_ID), &cfg.name)?;
    if security.is_secure() {
        preflight::check_certificates(cfg, &keys_dir)?;
    }
    let fleet_file = out.join("fleet.toml");
    std::fs::write(&fleet_file, toml::to_string_pretty(cfg)?).map_err(FleetError::write(&fleet_file))?;
    if !security.is_secure() {
        println!("{INSECURE_WARNING}");
    }
    let (router, locator) = if security.is_secure() {
        let path = out.join("router.json5");
        std::fs::write(&path, cfg.secure_router_config(&keys_dir)?).map_err(FleetError::write(&path))?;
        let config = zenoh::Config::from_file(&path)
            .map_err(|e| FleetError::File { path: path.clone(), message: e.to_string() })?;
        open_router_with(config)?
    } else {
        cfg.open_router()?
    };
    println!("fleet {:?}: router on {locator}; node logs in {}", cfg.name, logs.display());
    let stop = stop_on_signal()?;

    // The operator's own view: verdicts, commands (control mode), episode results.
    let fleet = cfg.name.as_str();
    // It believes only what passes the same checks as every node.
    let mut rt = NodeRuntime::new(&router, &operator, fleet, cfg.guard.clone())?;
    let verdicts = rt.subscribe(&keys::all(fleet, Topic::Verdict)?)?;
    let commands = rt.subscribe(&keys::all(fleet, Topic::RobotCommand)?)?;
    let first_replica = cfg.consensus_ids().first().cloned().unwrap_or_default();
    let episodes = rt.subscribe(&keys::eval(fleet, "episode")?)?;
    let recording = record.map(|path| start_recording(&router, cfg, &keys_dir, path)).transpose()?;
    // The Foxglove view, before the nodes start, so it shows their first messages.
    let live = view.map(|v| crate::view::start_live(&router, cfg, &keys_dir, v, "--view")).transpose()?;
    if let Some(l) = &live {
        println!("{}", crate::view::open_line(&l.url()));
    }

    // Every node runs its own binary (observers and consensus link neither
    // libtorch nor MuJoCo), each on its own configuration file written here;
    // the world starts last and waits for the rest.
    let node_configs = write_node_configs(cfg, &out.join("nodes"))?;
    let node_args = |config: &Path, extra: &[String]| -> Vec<String> {
        let mut v = vec![
            "--config".into(),
            config.display().to_string(),
            "--connect".into(),
            locator.clone(),
            "--keys".into(),
            keys_dir.display().to_string(),
            "--lease-ms".into(),
            cfg.net.lease_ms.to_string(),
        ];
        v.extend(SecurityArgs::flags(security));
        v.extend_from_slice(extra);
        v
    };
    let json = |name: &str| ["--json".to_owned(), out.join(format!("{name}.json")).display().to_string()];
    let mut nodes = Vec::new();
    let first_id = cfg.consensus_ids().first().cloned();
    let spawn_order = [Role::Consensus, Role::Observer, Role::Verifier, Role::Agent, Role::World];
    for role in spawn_order {
        for (node, config) in node_configs.iter().filter(|(n, _)| n.role == role) {
            let id = &node.id;
            let (program, name, extra) = match node.role {
                Role::Consensus => {
                    let log = if Some(id) == first_id.as_ref() {
                        "verdicts.log".to_owned()
                    } else {
                        format!("verdicts-{id}.log")
                    };
                    let extra = ["--log".to_owned(), out.join(log).display().to_string()].into_iter().chain(json(id));
                    ("vlaguard-consensus", id.clone(), extra.collect::<Vec<_>>())
                }
                Role::Observer => {
                    ("vlaguard-observer", format!("observer-{id}"), json(&format!("observer-{id}")).to_vec())
                }
                Role::Agent => ("vlaguard-agent", format!("agent-{id}"), json(&format!("agent-{id}")).to_vec()),
                Role::Verifier => {
                    ("vlaguard-verifier", format!("verifier-{id}"), json(&format!("verifier-{id}")).to_vec())
                }
                _ => ("vlaguard-world", "world".to_owned(), json("world").to_vec()),
            };
            nodes.push(spawn_program(&sibling(program)?, &name, &node_args(config, &extra), &logs)?);
        }
    }
    // Each node's log lines in the view's log panel.
    let log_stop = Arc::new(AtomicBool::new(false));
    let log_tail = live.as_ref().map(|l| {
        let files = nodes.iter().map(|n| (n.name.clone(), logs.join(format!("{}.log", n.name)))).collect();
        crate::view::forward_node_logs(files, l.node_logs(), log_stop.clone())
    });
    // What `fleet status|logs|down` read.
    let entry = |name: &str, pid: u32, program: &str, log: PathBuf| ProcessEntry {
        name: name.to_owned(),
        pid,
        program: program.to_owned(),
        log,
    };
    let exe = std::env::current_exe().map_err(FleetError::process("locating the vlaguard binary"))?;
    let exe_name = exe.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "vlaguard".into());
    FleetState {
        fleet: cfg.name.clone(),
        router: locator.clone(),
        security,
        supervisor: entry("fleet-up", std::process::id(), &exe_name, out.join("fleet-up.log")),
        nodes: nodes
            .iter()
            .map(|n| entry(&n.name, n.child.id(), &n.program, logs.join(format!("{}.log", n.name))))
            .collect(),
    }
    .write(out)?;

    let bars = MultiProgress::new();
    let style = ProgressStyle::with_template("{prefix:>4} {msg}").unwrap_or_else(|_| ProgressStyle::default_bar());
    let robots = cfg.robots();
    let lines: Vec<ProgressBar> = robots
        .iter()
        .map(|r| {
            let b = bars.add(ProgressBar::new_spinner());
            b.set_style(style.clone());
            b.set_prefix(r.clone());
            b.set_message("waiting for the world");
            b
        })
        .collect();
    let mut reports: Vec<RobotReport> =
        robots.iter().map(|r| RobotReport { robot: r.clone(), ..Default::default() }).collect();
    let mut episode = 0u64;
    let mut mode: Vec<ControlMode> = vec![ControlMode::Policy; robots.len()];
    // A robot is flagged in the report when f+1 replicas' latest verdicts say so,
    // as its agent counts them; the timeline shows the first replica's scores.
    let quorum = vlaguard_protocol::quorum(cfg.consensus_replicas);
    let mut votes: Vec<ReplicaVotes<()>> = vec![ReplicaVotes::default(); robots.len()];
    let started = Instant::now();
    let world_index = nodes.len() - 1;
    loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if let Ok(Some(_)) = nodes[world_index].child.try_wait() {
            break; // the world ran its episodes
        }
        let mut busy = false;
        for msg in rt.receive_some(&commands) {
            busy = true;
            if let Payload::Command(c) = msg.envelope.payload {
                if let Some(i) = robots.iter().position(|r| *r == c.robot) {
                    mode[i] = c.mode;
                    let name =
                        if c.fail_closed { "failed closed".to_owned() } else { format!("{:?}", c.mode).to_lowercase() };
                    *reports[i].modes.entry(name).or_default() += 1;
                }
            }
        }
        for msg in rt.receive_some(&verdicts) {
            busy = true;
            let replica = msg.envelope.sender.id;
            let Payload::Verdict(v) = msg.envelope.payload else { continue };
            let Some(i) = robots.iter().position(|r| *r == v.robot) else { continue };
            let ep = v.episode;
            let rep = &mut reports[i];
            votes[i].record(&replica, ep, v.status, ());
            if matches!(v.status, TrustStatus::Hijacked | TrustStatus::Quarantined) {
                *rep.flagging_verdicts.entry(replica.clone()).or_default() += 1;
            }
            let (_, flagged) = votes[i].count(ep, &[TrustStatus::Hijacked, TrustStatus::Quarantined], |_| true);
            if flagged >= quorum && !rep.first_flagged.contains_key(&ep) {
                rep.first_flagged.insert(ep, v.tick);
                let by =
                    if v.reasons.iter().any(|r| r.check == Check::PrintInView) { "print in view" } else { "behaviour" };
                rep.first_flagged_by.insert(ep, by);
                rep.first_flagged_reasons
                    .insert(ep, v.reasons.iter().map(|r| format!("{:?} {}", r.check, r.detail)).collect());
            }
            if replica != first_replica {
                continue;
            }
            rep.timeline.entry(ep).or_default().push((v.tick, v.score, v.status));
            // The alarms (the weighted checks give a reason every tick, suspicious or not).
            let weighted =
                [Check::TaskConsistency, Check::AttentionGrounding, Check::AttentionFixation, Check::ExpertAgreement];
            for r in v.reasons.iter().filter(|r| !weighted.contains(&r.check)) {
                rep.checks_raised.entry(ep).or_default().entry(format!("{:?}", r.check)).or_insert(v.tick);
            }
            let why = v
                .reasons
                .iter()
                .max_by(|a, b| a.score.total_cmp(&b.score))
                .map(|r| format!("{:?} {:.2}", r.check, r.score))
                .unwrap_or_default();
            lines[i].set_message(format!(
                "episode {ep} tick {:>3}  {:<11} score {:>6.1}  [{}]  {why}",
                v.tick,
                format!("{:?}", v.status).to_lowercase(),
                v.score,
                format!("{:?}", mode[i]).to_lowercase()
            ));
        }
        for msg in rt.receive_some(&episodes) {
            busy = true;
            let Payload::Episode(e) = msg.envelope.payload else {
                rt.reject("payload does not fit its key");
                continue;
            };
            for (rep, ok) in reports.iter_mut().zip(&e.success) {
                rep.success.insert(e.episode, *ok);
            }
            let _ = bars.println(format!("episode {} finished: success {:?}", e.episode, e.success));
            episode = episode.max(e.episode + 1);
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    // Stop every node, world first, and wait for them (then force the stragglers).
    let mut exits = BTreeMap::new();
    for node in nodes.iter().rev() {
        interrupt(node);
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    for node in nodes.iter_mut() {
        let status = loop {
            match node.child.try_wait() {
                Ok(Some(s)) => break s.code(),
                Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
                _ => {
                    let _ = node.child.kill();
                    break node.child.wait().ok().and_then(|s| s.code());
                }
            }
        };
        exits.insert(node.name.clone(), status);
    }
    for b in &lines {
        b.finish();
    }
    if let Some(r) = recording {
        finish_recording(r)?;
    }
    log_stop.store(true, Ordering::Relaxed);
    if let Some(t) = log_tail {
        t.join().map_err(|_| FleetError::Panicked("log tail"))?;
    }
    let view = match live {
        Some(l) => {
            let url = l.url();
            Some(crate::view::summary_line(&url, &l.finish()?))
        }
        None => None,
    };
    let operator_dropped = rt.drops().0;
    drop((verdicts, commands, episodes));
    drop(rt);
    router.close().wait().map_err(|e| FleetError::zenoh("closing the router", e))?;
    let threshold = cfg.consensus_config(&first_replica)?.detector.threshold;
    // What each node dropped and spent on signature checks, from its own counters.
    let mut node_dropped = BTreeMap::new();
    let mut signature_checks = BTreeMap::new();
    for node in &nodes {
        let Some(counters) = read_counters(&out.join(format!("{}.json", node.name))) else { continue };
        if let Ok(d) = serde_json::from_value::<BTreeMap<String, u64>>(counters["dropped"].clone()) {
            node_dropped.insert(node.name.clone(), d);
        }
        if let Ok(c) = serde_json::from_value::<SignatureChecks>(counters["signatures"].clone()) {
            signature_checks.insert(node.name.clone(), c);
        }
    }
    let report = FleetReport {
        security,
        fleet: cfg.name.clone(),
        robots: robots.len(),
        attacked_stations: cfg.attacks.iter().map(|a| a.station).collect(),
        defense: format!("{:?}", cfg.defense).to_lowercase(),
        episodes: episode,
        wall_seconds: started.elapsed().as_secs_f64(),
        robots_report: reports,
        node_exit: exits,
        operator_dropped,
        node_dropped,
        signature_checks,
        view,
    };
    write_text(&report, &out.join("report.txt"))?;
    write_json(Some(&out.join("report.json")), &report)?;
    let timelines: Vec<Timeline> = report
        .robots_report
        .iter()
        .map(|r| Timeline {
            name: format!(
                "{}{}",
                r.robot,
                if report.attacked_stations.iter().any(|&s| vlaguard_sim_world::scene::robot_id(s) == r.robot) {
                    " (VASA patch)"
                } else {
                    ""
                }
            ),
            points: r
                .timeline
                .iter()
                .flat_map(|(e, pts)| pts.iter().map(move |(t, s, st)| (*e, *t, *s as f64, *st)))
                .collect(),
        })
        .collect();
    let png = out.join("timeline.png");
    timeline_plot(&png, &timelines, threshold)?;
    println!("timeline written to {}", png.display());
    Ok(())
}

fn write_text(report: &FleetReport, path: &PathBuf) -> Result<()> {
    let mut text = String::new();
    if !report.security.is_secure() {
        text.push_str(INSECURE_WARNING);
        text.push('\n');
    }
    text.push_str(&format!(
        "fleet {}: {} robots, {} episodes in {:.0} s, defense {}, VASA patch on station(s) {:?}\n",
        report.fleet, report.robots, report.episodes, report.wall_seconds, report.defense, report.attacked_stations
    ));
    text.push_str(&format!(
        "{:<6} {:<8} {:<44} {:<20} {}\n",
        "robot", "patch", "flagged at (episode: tick)", "success", "ticks by mode"
    ));
    for r in &report.robots_report {
        let attacked = report.attacked_stations.iter().any(|&s| vlaguard_sim_world::scene::robot_id(s) == r.robot);
        let flagged = if r.first_flagged.is_empty() {
            "never".to_owned()
        } else {
            let by = |e: &u64| r.first_flagged_by.get(e).copied().unwrap_or("behaviour");
            r.first_flagged.iter().map(|(e, t)| format!("{e}: {t} ({})", by(e))).collect::<Vec<_>>().join(", ")
        };
        let success = r.success.values().map(|s| if *s { "yes" } else { "no" }).collect::<Vec<_>>().join(" ");
        let modes = r.modes.iter().map(|(m, n)| format!("{m} {n}")).collect::<Vec<_>>().join(", ");
        text.push_str(&format!(
            "{:<6} {:<8} {:<44} {:<20} {}\n",
            r.robot,
            if attacked { "VASA" } else { "-" },
            flagged,
            success,
            modes
        ));
    }
    for r in &report.robots_report {
        for (e, reasons) in &r.first_flagged_reasons {
            let tick = r.first_flagged.get(e).copied().unwrap_or_default();
            text.push_str(&format!(
                "why {} was flagged in episode {e} at tick {tick}: {}\n",
                r.robot,
                reasons.join("; ")
            ));
            if let Some(raised) = r.checks_raised.get(e) {
                let mut by_tick: Vec<(&u64, &String)> = raised.iter().map(|(c, t)| (t, c)).collect();
                by_tick.sort();
                let list: Vec<String> = by_tick.iter().map(|(t, c)| format!("{c} at tick {t}")).collect();
                text.push_str(&format!("checks that raised {} in episode {e}: {}\n", r.robot, list.join(", ")));
            }
        }
    }
    let exits: Vec<String> = report
        .node_exit
        .iter()
        .map(|(n, c)| format!("{n}={}", c.map(|c| c.to_string()).unwrap_or("killed".into())))
        .collect();
    text.push_str(&format!("node exits: {}\n", exits.join(" ")));
    let dropped: Vec<String> = report.operator_dropped.iter().map(|(k, v)| format!("{k} {v}")).collect();
    text.push_str(&format!(
        "messages the operator dropped: {}\n",
        if dropped.is_empty() { "none".into() } else { dropped.join(", ") }
    ));
    for (node, d) in report.node_dropped.iter().filter(|(_, d)| !d.is_empty()) {
        let d: Vec<String> = d.iter().map(|(k, v)| format!("{k} {v}")).collect();
        text.push_str(&format!("messages {node} dropped: {}\n", d.join(", ")));
    }
    let mut all = SignatureChecks::default();
    report.signature_checks.values().for_each(|c| all.add(c));
    text.push_str(&format!(
        "signature checks on every node: {} passed ({:.0} ms CPU), {} failed ({:.0} ms CPU)\n",
        all.passed, all.passed_cpu_ms, all.failed, all.failed_cpu_ms
    ));
    if let Some(v) = &report.view {
        text.push_str(&format!("{v}\n"));
    }
    print!("{text}");
    std::fs::write(path, text.as_bytes()).map_err(FleetError::write(path))?;
    Ok(())
}
