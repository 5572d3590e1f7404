//! The whole mesh in one process: one thread and one Zenoh client session
//! per node around one router. `eval-mesh` and the integration tests run
//! the same nodes `fleet up` starts as processes, and can kill one mid-run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::Serialize;
use vlaguard_agent::node::{run_agent_node, AgentStats};
use vlaguard_agent::policy::checkpoint::LoadedPolicy;
use vlaguard_agent::runner::PolicyRunner;
use vlaguard_consensus::{run_consensus_node, ConsensusOutputs, ConsensusStats, TickReport, VerdictLog};
use vlaguard_control::ExpertFallback;
use vlaguard_observer::{run_observer_node, ObserverStats};
use vlaguard_protocol::{FleetIdentity, NodeId, NodeIdentity, Role};
use vlaguard_sim_world::node::{run_world_node, WorldNodeStats};
use vlaguard_sim_world::World;
use vlaguard_verifier::{run_verifier_node, VerifierNodeFile, VerifierStats};
use zenoh::{Session, Wait};

use crate::config::{FleetConfig, WORLD_ID};
use crate::error::{FleetError, Result};
use crate::recording::Recording;

/// Opens a client session to `router`.
pub fn open_client(cfg: &FleetConfig, router: &str) -> Result<Session> {
    zenoh::open(cfg.client(router)?).wait().map_err(|e| FleetError::zenoh(format!("joining the fleet at {router}"), e))
}

/// Runs agent `robot` until `stop` (loads its policy, builds its fallback).
pub fn run_agent(
    cfg: &FleetConfig,
    session: &Session,
    identity: &NodeIdentity,
    robot: &str,
    stop: &AtomicBool,
) -> Result<AgentStats> {
    let policy =
        LoadedPolicy::load(&cfg.policy).map_err(|source| FleetError::Policy { path: cfg.policy.clone(), source })?;
    let mut runner = PolicyRunner::new(policy);
    let mut fallback = ExpertFallback::default();
    Ok(run_agent_node(session, identity, &cfg.agent_config(robot), &mut runner, Some(&mut fallback), stop)?)
}

/// Runs consensus replica `id` until `stop`, logging its verdicts to `log` when given.
pub fn run_consensus(
    cfg: &FleetConfig,
    session: &Session,
    identity: &NodeIdentity,
    id: &str,
    log: Option<&Path>,
    stop: &AtomicBool,
    on_tick: Option<&mut dyn FnMut(&TickReport)>,
) -> Result<ConsensusStats> {
    let ccfg = cfg.consensus_config(id)?;
    let mut log = log.map(VerdictLog::open).transpose()?;
    let reference = vlaguard_consensus::expert_reference();
    let out = ConsensusOutputs { on_tick, log: log.as_mut() };
    Ok(run_consensus_node(session, identity, &ccfg, Some(&reference), stop, out)?)
}

/// `node`'s identity from an in-memory fleet identity.
pub fn node_identity(identity: &FleetIdentity, node: &NodeId) -> Result<NodeIdentity> {
    let key = identity
        .key(node)
        .ok_or_else(|| FleetError::Invalid(format!("the fleet identity has no key for {node}")))?
        .clone();
    Ok(NodeIdentity { key, trust: Arc::new(identity.store()?) })
}

/// Everything an in-process mesh run produced.
#[derive(Debug, Default, Serialize)]
pub struct MeshOutcome {
    /// The world's run: episodes and per-robot success.
    pub world: WorldNodeStats,
    /// Every judgement consensus (its first replica) made.
    pub reports: Vec<TickReport>,
    /// The first consensus replica's counters.
    pub consensus: ConsensusStats,
    /// The other replicas' counters.
    pub other_replicas: Vec<ConsensusStats>,
    /// Per agent.
    pub agents: Vec<AgentStats>,
    /// Per observer.
    pub observers: Vec<ObserverStats>,
    /// Per verifier.
    pub verifiers: Vec<VerifierStats>,
}

impl MeshOutcome {
    /// What the nodes dropped (every consensus replica, agents, world,
    /// observers), by reason, summed: where an attack on the wire went.
    pub fn drops(&self) -> BTreeMap<String, u64> {
        let mut all = self.consensus.dropped.clone();
        for r in &self.other_replicas {
            for (k, v) in &r.dropped {
                *all.entry(k.clone()).or_default() += v;
            }
        }
        let others = self
            .agents
            .iter()
            .map(|a| &a.dropped)
            .chain([&self.world.dropped])
            .chain(self.observers.iter().map(|o| &o.dropped))
            .chain(self.verifiers.iter().map(|v| &v.dropped));
        for d in others {
            for (k, v) in &d.0 {
                *all.entry(k.clone()).or_default() += v;
            }
        }
        all
    }
}

/// Stop switches for the nodes of an in-process mesh, so tests can kill one,
/// and where its router listens, so tests can join it.
#[derive(Debug, Clone, Default)]
pub struct MeshSwitches {
    /// The router's locator.
    pub router: String,
    /// Per observer id.
    pub observers: Vec<(String, Arc<AtomicBool>)>,
    /// Per consensus replica id.
    pub consensus: Vec<(String, Arc<AtomicBool>)>,
    /// Robot-ticks consensus has judged so far.
    pub judged: Arc<std::sync::atomic::AtomicU64>,
    /// The fleet's keys (tests steal one to attack as an insider).
    pub identity: Option<Arc<FleetIdentity>>,
    /// Set once the world has run its episodes (what runs beside the mesh stops then).
    pub finished: Arc<AtomicBool>,
}

impl MeshSwitches {
    /// Waits until consensus has judged `n` robot-ticks (the mesh is up and
    /// running), or `timeout`; says which. A test that kills a node before
    /// every node has announced itself tests start-up, not the fault.
    pub fn wait_until_judged(&self, n: u64, timeout: Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        while self.judged.load(Ordering::Relaxed) < n {
            if std::time::Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        true
    }

    /// Stops observer `id` (its session closes; its liveliness ends).
    pub fn kill_observer(&self, id: &str) {
        for (o, s) in &self.observers {
            if o == id {
                s.store(true, Ordering::Relaxed);
            }
        }
    }

    /// Stops consensus replica `id`.
    pub fn kill_consensus(&self, id: &str) {
        for (c, s) in &self.consensus {
            if c == id {
                s.store(true, Ordering::Relaxed);
            }
        }
    }
}

/// A verifier in this process: the fleet's policy, checked against the
/// pinned hash, one runner per covered robot.
fn run_verifier(
    file: &VerifierNodeFile,
    session: &Session,
    me: &NodeIdentity,
    stop: &AtomicBool,
) -> Result<VerifierStats> {
    let hash = vlaguard_agent::policy::checkpoint::checkpoint_sha256(&file.policy)?;
    if hash != file.node.policy_sha256 {
        return Err(FleetError::Invalid(format!(
            "policy {} hashes to {hash}, not the fleet's policy_sha256 {}",
            file.policy.display(),
            file.node.policy_sha256
        )));
    }
    let policy = LoadedPolicy::load(&file.policy)?;
    let runners =
        file.node.robots.iter().map(|_| Ok(PolicyRunner::new(policy.duplicate()?))).collect::<Result<Vec<_>>>()?;
    Ok(run_verifier_node(session, me, &file.node, runners, stop)?)
}

/// Runs the whole fleet in this process, one thread and one Zenoh client
/// session per node around one router, until the world has run its episodes.
/// `control` is called once the nodes are started (tests kill nodes from it).
/// Every node signs with keys made for this run.
pub fn run_in_process(cfg: &FleetConfig, control: impl FnOnce(MeshSwitches) + Send + 'static) -> Result<MeshOutcome> {
    run_in_process_with(cfg, Arc::new(cfg.identity()?), &InProcessOptions::default(), control)
}

/// What an in-process run writes besides its outcome.
#[derive(Debug, Clone, Default)]
pub struct InProcessOptions {
    /// Log the first replica's verdicts here (hash chained).
    pub log: Option<PathBuf>,
    /// Record every envelope into this MCAP file, with these tags.
    pub record: Option<(PathBuf, BTreeMap<String, String>)>,
}

/// [`run_in_process`] with the fleet's keys given, and a verdict log or a
/// recording when `options` ask for them.
pub fn run_in_process_with(
    cfg: &FleetConfig,
    identity: Arc<FleetIdentity>,
    options: &InProcessOptions,
    control: impl FnOnce(MeshSwitches) + Send + 'static,
) -> Result<MeshOutcome> {
    cfg.validate()?;
    if !cfg.cells.is_empty() {
        return Err(FleetError::Invalid(format!(
            "fleet {:?} has {} cells: a run of one mesh takes one cell (run_cells_in_process runs them all)",
            cfg.name,
            cfg.cells.len()
        )));
    }
    let (router, locator) = cfg.open_loopback_router()?;
    let outcome = run_cell_on(cfg, identity, options, &router, &locator, control);
    router.close().wait().map_err(|e| FleetError::zenoh("closing the router", e))?;
    outcome
}

/// One cell's outcome in a fleet of cells.
#[derive(Debug, Default, Serialize)]
pub struct CellOutcome {
    /// The cell's name (its key space is `<fleet>.<cell>`).
    pub cell: String,
    /// What its mesh did.
    pub outcome: MeshOutcome,
}

/// Runs every cell of `cfg` at once in this process, each with its own keys,
/// world, agents, observers and consensus, all around one router: a fleet of
/// cells, one mesh. A one-cell fleet gives one outcome. `control` is called
/// once per cell, with the cell's own configuration, when its nodes are started.
pub fn run_cells_in_process(
    cfg: &FleetConfig,
    control: impl Fn(&FleetConfig, MeshSwitches) + Sync,
) -> Result<Vec<CellOutcome>> {
    cfg.validate()?;
    let cells = cfg.cells();
    let identities = cells.iter().map(|c| c.identity().map(Arc::new)).collect::<Result<Vec<_>>>()?;
    let (router, locator) = cfg.open_loopback_router()?;
    let outcomes = std::thread::scope(|scope| {
        let handles: Vec<_> = cells
            .iter()
            .zip(identities)
            .map(|(cell, identity)| {
                let (router, locator, control) = (&router, locator.as_str(), &control);
                scope.spawn(move || {
                    run_cell_on(cell, identity, &InProcessOptions::default(), router, locator, |m| control(cell, m))
                })
            })
            .collect();
        handles
            .into_iter()
            .zip(&cells)
            .map(|(h, cell)| {
                let outcome = h.join().map_err(|_| FleetError::Panicked("cell"))??;
                Ok(CellOutcome { cell: cell.name.clone(), outcome })
            })
            .collect::<Result<Vec<_>>>()
    });
    router.close().wait().map_err(|e| FleetError::zenoh("closing the router", e))?;
    outcomes
}

/// Sets every switch it holds when dropped.
struct StopOnExit(Vec<Arc<AtomicBool>>);

impl Drop for StopOnExit {
    fn drop(&mut self) {
        self.0.iter().for_each(|f| f.store(true, Ordering::Relaxed));
    }
}

/// Runs one cell's nodes around the running `router` (listening on `locator`).
fn run_cell_on(
    cfg: &FleetConfig,
    identity: Arc<FleetIdentity>,
    options: &InProcessOptions,
    router: &Session,
    locator: &str,
    control: impl FnOnce(MeshSwitches) + Send,
) -> Result<MeshOutcome> {
    let log = options.log.as_deref();
    if cfg.episodes.is_none() {
        return Err(FleetError::Invalid("an in-process run needs a number of episodes".into()));
    }
    tch::set_num_threads(1);
    let recording = match &options.record {
        Some((path, tags)) => {
            let trust = toml::to_string_pretty(&identity.trust)?;
            Some(Recording::start(router, cfg, trust, tags.clone(), path)?)
        }
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let reports = Arc::new(Mutex::new(Vec::new()));
    let world_cfg = cfg.world_config()?;
    let world = World::new(cfg.scenario.clone(), cfg.seed)?;
    let mut switches =
        MeshSwitches { router: locator.to_owned(), identity: Some(identity.clone()), ..MeshSwitches::default() };
    let id_of = |role, id: &str| node_identity(&identity, &NodeId::new(role, id));
    std::thread::scope(|scope| -> Result<MeshOutcome> {
        // Every node's stop switch: dropped once the world is done, or when
        // this closure returns early, before the scope waits for the nodes
        // (a run that fails half-way stops the nodes it started).
        let mut started = StopOnExit(vec![stop.clone(), switches.finished.clone()]);
        let mut replicas = Vec::new();
        for (k, id) in cfg.consensus_ids().into_iter().enumerate() {
            let own = Arc::new(AtomicBool::new(false));
            started.0.push(own.clone());
            switches.consensus.push((id.clone(), own.clone()));
            let (session, reports, judged) = (open_client(cfg, locator)?, reports.clone(), switches.judged.clone());
            let me = id_of(Role::Consensus, &id)?;
            let log = if k == 0 { log } else { None };
            replicas.push(named(scope, format!("consensus-{id}"), move || -> Result<ConsensusStats> {
                let mut sink = |r: &TickReport| {
                    judged.fetch_add(1, Ordering::Relaxed);
                    if let Ok(mut v) = reports.lock() {
                        v.push(r.clone());
                    }
                };
                let on_tick: Option<&mut dyn FnMut(&TickReport)> = if k == 0 { Some(&mut sink) } else { None };
                let stats = run_consensus(cfg, &session, &me, &id, log, &own, on_tick);
                session.close().wait().ok();
                stats
            })?);
        }
        let mut observers = Vec::new();
        for o in &cfg.observers {
            let own = Arc::new(AtomicBool::new(false));
            started.0.push(own.clone());
            switches.observers.push((o.id.clone(), own.clone()));
            let (session, ocfg, me) =
                (open_client(cfg, locator)?, cfg.observer_config(&o.id)?, id_of(Role::Observer, &o.id)?);
            observers.push(named(scope, format!("observer-{}", o.id), move || -> Result<ObserverStats> {
                let stats = run_observer_node(&session, &me, &ocfg, &own);
                session.close().wait().ok();
                Ok(stats?)
            })?);
        }
        let mut verifiers = Vec::new();
        for v in cfg.verifier_list() {
            let (session, stop, me) = (open_client(cfg, locator)?, stop.clone(), id_of(Role::Verifier, &v.id)?);
            let file = cfg.verifier_file(&v.id)?;
            verifiers.push(named(scope, format!("verifier-{}", v.id), move || -> Result<VerifierStats> {
                let stats = run_verifier(&file, &session, &me, &stop);
                session.close().wait().ok();
                stats
            })?);
        }
        let mut agents = Vec::new();
        for r in cfg.robots() {
            let (session, stop, me) = (open_client(cfg, locator)?, stop.clone(), id_of(Role::Agent, &r)?);
            agents.push(named(scope, format!("agent-{r}"), move || -> Result<AgentStats> {
                let stats = run_agent(cfg, &session, &me, &r, &stop);
                session.close().wait().ok();
                stats
            })?);
        }
        let world_session = open_client(cfg, locator)?;
        let world_id = id_of(Role::World, WORLD_ID)?;
        let world_thread = {
            let stop = stop.clone();
            named(scope, "world".to_owned(), move || -> Result<WorldNodeStats> {
                // Ends by itself after its episodes; the fleet's flag is set only after that.
                let stats = run_world_node(&world_session, &world_id, world, &world_cfg, &stop);
                world_session.close().wait().ok();
                Ok(stats?)
            })?
        };
        let (finished, watch) = (switches.finished.clone(), switches.clone());
        control(switches);
        let world = world_thread.join().map_err(|_| FleetError::Panicked("world"))?;
        finished.store(true, Ordering::Relaxed);
        // Let consensus judge the world's last ticks before stopping
        // everyone: their evidence may still be on the way (a fixed 200 ms
        // lost the last tick once, loaded, under a flood). Bounded by the
        // tick deadline after which consensus judges a tick without it,
        // and 3 s more, for a consensus that is dead, lost a tick, or is
        // starved (1 s more lost the last tick again, loaded, under a
        // flood); said when it runs out, with how far consensus got.
        if let (Ok(w), Some(id)) = (&world, cfg.consensus_ids().first()) {
            let robot_ticks = w.ticks.saturating_mul(cfg.robots().len() as u64);
            let deadline = Duration::from_millis(cfg.consensus_config(id)?.tick_deadline_ms);
            if !watch.wait_until_judged(robot_ticks, deadline + Duration::from_secs(3)) {
                tracing::warn!(
                    judged = watch.judged.load(Ordering::Relaxed),
                    robot_ticks,
                    "the world ended before consensus judged every robot-tick it ran; stopping the mesh anyway"
                );
            }
        }
        drop(started);
        let mut replicas = replicas
            .into_iter()
            .map(|h| h.join().map_err(|_| FleetError::Panicked("consensus"))?)
            .collect::<Result<Vec<_>>>()?;
        let consensus = replicas.remove(0);
        let agents = agents
            .into_iter()
            .map(|h| h.join().map_err(|_| FleetError::Panicked("agent"))?)
            .collect::<Result<Vec<_>>>()?;
        let observers = observers
            .into_iter()
            .map(|h| h.join().map_err(|_| FleetError::Panicked("observer"))?)
            .collect::<Result<Vec<_>>>()?;
        let verifiers = verifiers
            .into_iter()
            .map(|h| h.join().map_err(|_| FleetError::Panicked("verifier"))?)
            .collect::<Result<Vec<_>>>()?;
        let world = world?;
        let reports = reports.lock().map(|v| v.clone()).unwrap_or_default();
        Ok(MeshOutcome { world, reports, consensus, other_replicas: replicas, agents, observers, verifiers })
    })
    .and_then(|outcome| {
        if let Some(r) = recording {
            let done = r.finish()?;
            if done.lost > 0 {
                return Err(FleetError::Invalid(format!(
                    "{}: {} envelopes could not be recorded",
                    done.path.display(),
                    done.lost
                )));
            }
        }
        Ok(outcome)
    })
}

/// A node's thread, named for it (`world`, `agent-r0`, ...): what the OS
/// shows and the benches' CPU account groups by; threads the node starts
/// (libtorch's) inherit the name.
fn named<'scope, 'env, T: Send + 'scope>(
    scope: &'scope std::thread::Scope<'scope, 'env>,
    name: String,
    f: impl FnOnce() -> T + Send + 'scope,
) -> Result<std::thread::ScopedJoinHandle<'scope, T>> {
    std::thread::Builder::new()
        .name(name.clone())
        .spawn_scoped(scope, f)
        .map_err(FleetError::process(format!("starting {name}")))
}
