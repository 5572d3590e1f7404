//! The live view: a thread that joins the mesh as the operator, takes in
//! what it shows through the node runtime (every envelope checked as any
//! node checks it: signature, sender's key, replay window, bounds), and
//! serves it over the Foxglove WebSocket protocol (the `foxglove` crate's
//! server). It publishes nothing on the mesh. A client that stops reading
//! loses its own oldest messages (the server's per-client queue), never
//! the fleet's time: the view drains the mesh whatever the clients do.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{DropCounts, GuardConfig, NodeIdentity, NodeRuntime};

use crate::{FleetView, ViewCounts, ViewError, ViewLayout};

/// Messages queued per client before its oldest are dropped (images are
/// the bulk: about 10 s of a 4-robot fleet's).
const CLIENT_BACKLOG: usize = 1024;
/// How often the view's own drops, if any changed, go to the log panel.
const DROPS_EVERY: Duration = Duration::from_secs(2);

/// A line of a node's log, for the log panel.
#[derive(Debug, Clone)]
pub struct NodeLogLine {
    /// The node (`agent-r0`, `world`, ...).
    pub node: String,
    /// The line as the node wrote it.
    pub line: String,
}

/// A running live view.
pub struct LiveView {
    address: SocketAddr,
    stop: Arc<AtomicBool>,
    node_logs: std::sync::mpsc::Sender<NodeLogLine>,
    server: Option<WebSocketServerHandle>,
    thread: Option<JoinHandle<Result<LiveSummary, ViewError>>>,
}

/// What a live view did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LiveSummary {
    /// Messages it showed, by kind.
    pub shown: ViewCounts,
    /// Envelopes it admitted.
    pub admitted: u64,
    /// Those its checks dropped, by reason.
    pub dropped: DropCounts,
}

/// Where the view listens when nobody says: loopback only.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8765";

impl LiveView {
    /// Serves `layout`'s fleet, seen on `session` as `identity` (the
    /// operator), on `listen`; `flag` names where the address came from,
    /// for the error when it cannot be served there.
    pub fn start(
        session: zenoh::Session,
        identity: NodeIdentity,
        guard: GuardConfig,
        layout: ViewLayout,
        listen: SocketAddr,
        flag: &str,
    ) -> Result<Self, ViewError> {
        let ctx = Context::new();
        let server = websocket_server(&ctx, &format!("vlaguard {}", layout.fleet), listen, flag, |s| s)?;
        let address = SocketAddr::new(listen.ip(), server.port());
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let fleet = layout.fleet.clone();
        let mut view = FleetView::new(ctx, layout);
        let (node_logs, log_lines) = std::sync::mpsc::channel::<NodeLogLine>();
        // Subscribed before the thread starts, so nothing sent after `start` is missed.
        let (tx, rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("view".into())
            .spawn(move || -> Result<LiveSummary, ViewError> {
                let setup = NodeRuntime::new(&session, &identity, &fleet, guard)
                    .map_err(|e| ViewError::Net(e.to_string()))
                    .and_then(|rt| subscribe(&rt, &fleet).map(|inboxes| (rt, inboxes)));
                let (mut rt, inboxes) = match setup {
                    Ok(ready) => {
                        tx.send(Ok(())).ok();
                        ready
                    }
                    Err(e) => {
                        tx.send(Err(e.to_string())).ok();
                        return Err(e);
                    }
                };
                let mut admitted = 0u64;
                let mut last_drops = (Instant::now(), 0u64);
                while !flag.load(Ordering::Relaxed) {
                    let mut any = false;
                    for inbox in &inboxes {
                        for a in rt.receive_some(inbox) {
                            view.show(&a);
                            admitted += 1;
                            any = true;
                        }
                    }
                    for l in log_lines.try_iter() {
                        any = true;
                        view.log_line(level_of(&l.line), &l.node, l.line, vlaguard_protocol::envelope::now_ns());
                    }
                    if last_drops.0.elapsed() >= DROPS_EVERY {
                        let drops = rt.drops();
                        let total: u64 = drops.0.values().sum();
                        if total != last_drops.1 {
                            let line: Vec<String> = drops.0.iter().map(|(k, v)| format!("{k} {v}")).collect();
                            let now = vlaguard_protocol::envelope::now_ns();
                            view.log_line(
                                foxglove::messages::log::Level::Warning,
                                "view",
                                format!("messages the view dropped: {}", line.join(", ")),
                                now,
                            );
                        }
                        last_drops = (Instant::now(), total);
                    }
                    if !any {
                        std::thread::sleep(Duration::from_millis(3));
                    }
                }
                Ok(LiveSummary { shown: view.counts().clone(), admitted, dropped: rt.drops() })
            })
            .map_err(|e| ViewError::Net(format!("starting the view's thread: {e}")))?;
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(message)) => {
                server.stop().wait_blocking();
                return Err(ViewError::Net(message));
            }
            Err(_) => {
                server.stop().wait_blocking();
                return Err(ViewError::Panicked);
            }
        }
        Ok(Self { address, stop, node_logs, server: Some(server), thread: Some(thread) })
    }

    /// Where to send nodes' log lines for the log panel (`fleet up` tails
    /// its nodes' log files into it).
    pub fn node_logs(&self) -> std::sync::mpsc::Sender<NodeLogLine> {
        self.node_logs.clone()
    }

    /// Where it serves (the port the system chose, where `listen` said 0).
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// The address to open in Foxglove ("Open connection", Foxglove WebSocket).
    pub fn url(&self) -> String {
        format!("ws://{}", self.address)
    }

    /// Stops serving and says what it showed.
    pub fn finish(mut self) -> Result<LiveSummary, ViewError> {
        self.stop.store(true, Ordering::Relaxed);
        let summary = self.thread.take().map(|t| t.join().map_err(|_| ViewError::Panicked)).transpose()?;
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
        summary.unwrap_or_else(|| Ok(LiveSummary::default()))
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
    }
}

/// A log line's level, from the level `tracing` wrote in it.
fn level_of(line: &str) -> foxglove::messages::log::Level {
    use foxglove::messages::log::Level;
    if line.contains(" ERROR ") || line.starts_with("Error: ") {
        Level::Error
    } else if line.contains(" WARN ") {
        Level::Warning
    } else {
        Level::Info
    }
}

/// The Foxglove WebSocket server of `ctx`'s channels on `listen`, set up
/// further by `configure` (`flag` names where the address came from, for the error).
pub(crate) fn websocket_server(
    ctx: &Arc<Context>,
    name: &str,
    listen: SocketAddr,
    flag: &str,
    configure: impl FnOnce(WebSocketServer) -> WebSocketServer,
) -> Result<WebSocketServerHandle, ViewError> {
    let server = WebSocketServer::new()
        .name(name)
        .bind(listen.ip().to_string(), listen.port())
        .context(ctx)
        .message_backlog_size(CLIENT_BACKLOG);
    configure(server).start_blocking().map_err(|e| ViewError::Listen {
        flag: flag.into(),
        addr: listen.to_string(),
        message: e.to_string(),
    })
}

/// What the view reads: frames, attention, evidence, the fused scene,
/// verdicts, commands (who drives) and episode results.
fn subscribe(rt: &NodeRuntime<'_>, fleet: &str) -> Result<Vec<vlaguard_protocol::Inbox>, ViewError> {
    let keys = [
        keys::all(fleet, Topic::Verdict),
        keys::all(fleet, Topic::RobotCommand),
        keys::all(fleet, Topic::AgentAttention),
        keys::all(fleet, Topic::RobotFrame),
        keys::all(fleet, Topic::CameraFrame),
        keys::all(fleet, Topic::ObserverEvidence),
        keys::all(fleet, Topic::Scene),
        keys::eval(fleet, "episode"),
    ];
    keys.into_iter()
        .map(|k| {
            let k = k.map_err(|e| ViewError::Net(e.to_string()))?;
            rt.subscribe(&k).map_err(|e| ViewError::Net(e.to_string()))
        })
        .collect()
}
