//! `vlaguard fleet status|logs|down` on a fleet that `fleet up` started
//! (in the foreground or with `--detach`): `fleet up` writes
//! `OUT/fleet.state.json` naming its own process and every node's, with its
//! log; these commands read it. A process is taken for the one named only
//! while its command line still names the program, so a reused PID is not
//! mistaken for a node.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use crate::error::{FleetError, Result};
use serde::{Deserialize, Serialize};

/// Where `fleet up` keeps the state of a running fleet.
pub const STATE_FILE: &str = "fleet.state.json";

/// One process of a fleet.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProcessEntry {
    /// Node name (`world`, `agent-r0`, ...; `fleet up` for the supervisor).
    pub name: String,
    /// Process id.
    pub pid: u32,
    /// The program's file name, to tell it from a process that reused the id.
    pub program: String,
    /// Its log.
    pub log: PathBuf,
}

/// What `fleet up` writes once every node is started.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FleetState {
    /// Fleet name.
    pub fleet: String,
    /// The router nodes joined.
    pub router: String,
    /// How its links are protected (`--insecure`: plain TCP).
    pub security: vlaguard_node::LinkSecurity,
    /// The `fleet up` process: it stops the nodes and writes the report.
    pub supervisor: ProcessEntry,
    /// Every node.
    pub nodes: Vec<ProcessEntry>,
}

impl FleetState {
    /// Writes the state into `out`.
    pub fn write(&self, out: &Path) -> Result<()> {
        let path = out.join(STATE_FILE);
        std::fs::write(&path, serde_json::to_string_pretty(self)?).map_err(FleetError::write(&path))
    }

    /// Reads the state of the fleet started into `out`.
    pub fn read(out: &Path) -> Result<Self> {
        let path = out.join(STATE_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            // A fleet of cells keeps one folder per cell.
            let mut cells: Vec<String> = std::fs::read_dir(out)
                .into_iter()
                .flatten()
                .flatten()
                .filter(|d| d.path().join(STATE_FILE).is_file())
                .map(|d| d.path().display().to_string())
                .collect();
            cells.sort();
            let message = if cells.is_empty() {
                format!("{e} (was a fleet started with `fleet up --out {}`?)", out.display())
            } else {
                format!("{e}: {} holds a fleet of cells; name one: {}", out.display(), cells.join(", "))
            };
            FleetError::File { path: path.clone(), message }
        })?;
        serde_json::from_str(&text).map_err(|e| FleetError::File { path, message: e.to_string() })
    }
}

/// Whether `p` is still running (and is still the program it was).
pub fn running(p: &ProcessEntry) -> bool {
    let Ok(cmdline) = std::fs::read(format!("/proc/{}/cmdline", p.pid)) else { return false };
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{}/stat", p.pid)) else { return false };
    // A zombie has exited; its parent has not collected it yet.
    let zombie = stat.rsplit_once(')').is_some_and(|(_, rest)| rest.trim_start().starts_with('Z'));
    !zombie && String::from_utf8_lossy(&cmdline).contains(&p.program)
}

fn signal(pid: u32, sig: &str) {
    let _ = Command::new("kill").arg(sig).arg(pid.to_string()).stderr(std::process::Stdio::null()).status();
}

fn last_line(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let line = text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("");
    let line: String = line.chars().filter(|c| !c.is_control()).collect();
    if line.chars().count() > 100 {
        format!("{}...", line.chars().take(100).collect::<String>())
    } else {
        line
    }
}

/// One node's line in `fleet status`.
#[derive(Debug, Clone, Serialize)]
pub struct NodeStatus {
    /// The process.
    pub process: ProcessEntry,
    /// Whether it still runs.
    pub running: bool,
    /// Its log's last line (control characters removed, at most 100 characters).
    pub last_line: String,
}

/// What `fleet status` shows.
#[derive(Debug, Clone, Serialize)]
pub struct FleetStatus {
    /// Fleet name.
    pub fleet: String,
    /// The router nodes joined.
    pub router: String,
    /// How its links are protected (`--insecure`: plain TCP).
    pub security: vlaguard_node::LinkSecurity,
    /// The `fleet up` process.
    pub supervisor: NodeStatus,
    /// Every node.
    pub nodes: Vec<NodeStatus>,
    /// The report, once the fleet has stopped and written it.
    pub report: Option<PathBuf>,
}

fn node_status(p: &ProcessEntry) -> NodeStatus {
    NodeStatus { process: p.clone(), running: running(p), last_line: last_line(&p.log) }
}

/// `vlaguard fleet status OUT`: which processes of the fleet started into `out` still run.
pub fn status(out: &Path) -> Result<FleetStatus> {
    let state = FleetState::read(out)?;
    let supervisor = node_status(&state.supervisor);
    let report = out.join("report.txt");
    let report = (!supervisor.running && report.is_file()).then_some(report);
    let nodes = state.nodes.iter().map(node_status).collect();
    Ok(FleetStatus { fleet: state.fleet, router: state.router, security: state.security, supervisor, nodes, report })
}

/// `vlaguard fleet logs OUT [NODE]`: the last `lines` lines of each node's log (or one node's),
/// with the process they belong to.
pub fn logs(out: &Path, node: Option<&str>, lines: usize) -> Result<Vec<(ProcessEntry, Vec<String>)>> {
    let state = FleetState::read(out)?;
    let mut all = state.nodes.clone();
    all.push(state.supervisor.clone());
    if let Some(name) = node {
        if !all.iter().any(|n| n.name == name) {
            let names: Vec<&str> = all.iter().map(|n| n.name.as_str()).collect();
            return Err(FleetError::Invalid(format!(
                "fleet {:?} has no node {name:?}; it has {}",
                state.fleet,
                names.join(", ")
            )));
        }
    }
    Ok(all
        .into_iter()
        .filter(|n| node.is_none_or(|name| n.name == name))
        .map(|n| {
            let text = std::fs::read_to_string(&n.log).unwrap_or_default();
            let tail: Vec<String> = text.lines().map(str::to_owned).collect();
            let from = tail.len().saturating_sub(lines);
            (n, tail[from..].to_vec())
        })
        .collect())
}

/// What `fleet down` did.
#[derive(Debug, Clone, Serialize)]
pub struct DownReport {
    /// Fleet name.
    pub fleet: String,
    /// Processes still running after the timeout, killed.
    pub killed: Vec<String>,
    /// The report `fleet up` wrote, if it did.
    pub report: Option<PathBuf>,
}

/// `vlaguard fleet down OUT`: asks `fleet up` to stop every node and write
/// its report (SIGINT, as Ctrl-C does); nodes it left behind are stopped
/// directly; anything still running after `timeout` is killed.
pub fn down(out: &Path, timeout: Duration) -> Result<DownReport> {
    let state = FleetState::read(out)?;
    let deadline = Instant::now() + timeout;
    let wait = |procs: &[&ProcessEntry]| {
        while procs.iter().any(|p| running(p)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    if running(&state.supervisor) {
        signal(state.supervisor.pid, "-INT");
        wait(&[&state.supervisor]);
    }
    let left: Vec<&ProcessEntry> = state.nodes.iter().filter(|n| running(n)).collect();
    for n in &left {
        signal(n.pid, "-INT");
    }
    wait(&left);
    let mut killed = Vec::new();
    for p in state.nodes.iter().chain([&state.supervisor]) {
        if running(p) {
            signal(p.pid, "-KILL");
            killed.push(p.name.clone());
        }
    }
    let report = Some(out.join("report.txt")).filter(|r| r.is_file());
    Ok(DownReport { fleet: state.fleet, killed, report })
}

/// `fleet up --detach`: runs `fleet up` with `args` as a background process
/// (its own process group, so the terminal's Ctrl-C does not reach it;
/// output to OUT/fleet-up.log), waits until it has started every node, and
/// returns its process id.
pub fn detach(args: &[String], out: &Path, timeout: Duration) -> Result<u32> {
    use std::os::unix::process::CommandExt;
    std::fs::create_dir_all(out).map_err(FleetError::write(out))?;
    let state = out.join(STATE_FILE);
    let _ = std::fs::remove_file(&state);
    let log_path = out.join("fleet-up.log");
    let log = std::fs::File::create(&log_path).map_err(FleetError::write(&log_path))?;
    let exe = std::env::current_exe().map_err(FleetError::process("locating the vlaguard binary"))?;
    let mut child = Command::new(exe)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(log.try_clone().map_err(FleetError::write(&log_path))?)
        .stderr(log)
        .process_group(0)
        .spawn()
        .map_err(FleetError::process("starting fleet up in the background"))?;
    let deadline = Instant::now() + timeout;
    while !state.is_file() {
        if let Some(st) = child.try_wait().map_err(FleetError::process("watching fleet up"))? {
            return Err(FleetError::Invalid(format!(
                "fleet up exited ({st}) before it started its nodes:\n{}",
                std::fs::read_to_string(&log_path).unwrap_or_default()
            )));
        }
        if Instant::now() >= deadline {
            return Err(FleetError::Invalid(format!(
                "fleet up did not start its nodes within {timeout:?}; see {}",
                log_path.display()
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(child.id())
}
