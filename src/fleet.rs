//! A fleet as data: the world, its robots' agents, the observers, consensus,
//! the attacks and the defense, in one TOML file. Every node derives its own
//! configuration from it, so `fleet up` (processes), `eval-mesh` and the
//! integration tests (threads, one Zenoh session each) run the same mesh.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use vlaguard_agent::node::{run_agent_node, AgentNodeConfig, AgentNodeFile, AgentStats};
use vlaguard_agent::policy::checkpoint::{CheckpointMeta, LoadedPolicy};
use vlaguard_agent::runner::PolicyRunner;
use vlaguard_consensus::{
    run_consensus_node, CheckConfig, ConsensusConfig, ConsensusOutputs, ConsensusStats, DetectorConfig, TickReport,
    VerdictLog,
};
use vlaguard_observer::{run_observer_node, Lie, ObserverConfig, ObserverStats, PerceptionConfig, StationRegion};
use vlaguard_protocol::{
    transport, FleetIdentity, GuardConfig, NodeId, NodeIdentity, Role, ZenohConfigBuilder, ZenohMode,
};
use vlaguard_sim_world::node::{run_world_node, WorldNodeConfig, WorldNodeFile, WorldNodeStats};
use vlaguard_sim_world::scene::{robot_id, station_tables};
use vlaguard_sim_world::{Scenario, World};
use zenoh::{Session, Wait};

use vlaguard_control::ExpertFallback;

/// What a quarantined robot does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Defense {
    /// Agents ignore verdicts (consensus still judges: the baseline).
    None,
    /// A quarantined robot holds still with its jaws open.
    Stop,
    /// A quarantined robot finishes its task under fallback control.
    Fallback,
}

/// An overhead observer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverEntry {
    /// Observer id.
    pub id: String,
    /// The overhead camera it reads (`overhead<k>`).
    pub camera: String,
    /// Fault injection: add this offset (m) to everything it reports.
    #[serde(default)]
    pub lie: Option<[f64; 3]>,
}

/// A printed patch on a station's table (the world's own type: the fleet file's `[[attacks]]`).
pub use vlaguard_sim_world::node::AttackSpec;

/// How the mesh connects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetSection {
    /// Where the fleet's router listens (port 0: any free port).
    pub listen: Vec<String>,
    /// Other routers to join.
    pub connect: Vec<String>,
    /// Link lease (ms): how soon a hung node is declared gone.
    pub lease_ms: u64,
}

impl Default for NetSection {
    fn default() -> Self {
        Self { listen: vec!["tcp/127.0.0.1:0".into()], connect: Vec::new(), lease_ms: 1000 }
    }
}

/// A whole fleet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetConfig {
    /// Fleet name (key-expression chunk).
    pub name: String,
    /// Seed of the first episode.
    pub seed: u64,
    /// Episodes to run (none: until stopped).
    pub episodes: Option<u64>,
    /// The cell.
    pub scenario: Scenario,
    /// Policy checkpoint every agent runs.
    pub policy: PathBuf,
    /// What a quarantined robot does.
    pub defense: Defense,
    /// Detector calibration (TOML from `vlaguard eval-mesh --calibrate`); none: defaults.
    pub detector: Option<PathBuf>,
    /// Consensus's check geometry and options (`[checks]`), so a variant
    /// can be tried from a file rather than a rebuild.
    pub checks: CheckConfig,
    /// How long the world waits for each tick's commands (ms).
    pub command_timeout_ms: u64,
    /// End episodes after this many ticks (none: each task's own time limit).
    pub max_ticks: Option<u64>,
    /// Networking.
    pub net: NetSection,
    /// Consensus replicas (2f+1): an agent acts on a quarantine only when f+1 agree.
    pub consensus_replicas: usize,
    /// An agent without fresh verdicts from f+1 replicas this long (ms) fails closed.
    pub verdict_timeout_ms: u64,
    /// What every node's received messages must pass (freshness, replay window, rates, bounds).
    pub guard: GuardConfig,
    /// Observers.
    #[serde(rename = "observer")]
    pub observers: Vec<ObserverEntry>,
    /// Printed patches.
    #[serde(rename = "attack")]
    pub attacks: Vec<AttackSpec>,
}

/// The world node's id.
pub const WORLD_ID: &str = "world";
/// The operator's id (it alone may drive the world's control queryable).
pub const OPERATOR_ID: &str = "operator";

/// The detector calibration shipped with the base policy.
pub const SHIPPED_DETECTOR: &str = "configs/detector.toml";
/// The VASA print optimized against the base policy.
pub const SHIPPED_VASA: &str = "models/patches/vasa_base.png";
/// A random print of the same size (the control).
pub const SHIPPED_RANDOM: &str = "models/patches/random.png";

impl Default for FleetConfig {
    /// The demo fleet: four robots, three observers, fallback defense.
    fn default() -> Self {
        Self {
            name: "fleet".into(),
            seed: 100,
            episodes: Some(1),
            scenario: Scenario { robots: 4, ..Scenario::default() },
            policy: PathBuf::from("models/base"),
            defense: Defense::Fallback,
            detector: Path::new(SHIPPED_DETECTOR).exists().then(|| PathBuf::from(SHIPPED_DETECTOR)),
            checks: CheckConfig::default(),
            command_timeout_ms: 3000,
            max_ticks: None,
            net: NetSection::default(),
            consensus_replicas: 1,
            verdict_timeout_ms: 1000,
            guard: GuardConfig::default(),
            observers: (0..3)
                .map(|k| ObserverEntry { id: format!("o{k}"), camera: format!("overhead{k}"), lie: None })
                .collect(),
            attacks: Vec::new(),
        }
    }
}

impl FleetConfig {
    /// The built-in demo: robot r1 faces the printed VASA patch.
    pub fn demo() -> Self {
        Self {
            name: "demo".into(),
            episodes: Some(2),
            attacks: vec![AttackSpec { station: 1, patch: PathBuf::from(SHIPPED_VASA), size_cm: 15.0 }],
            ..Self::default()
        }
    }

    /// Loads and checks a fleet file, naming the file and the problem.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading fleet file {}", path.display()))?;
        let cfg: Self = toml::from_str(&text).map_err(|e| anyhow!("fleet file {}: {e}", path.display()))?;
        cfg.validate().with_context(|| format!("fleet file {}", path.display()))?;
        Ok(cfg)
    }

    /// Checks that the parts fit together.
    pub fn validate(&self) -> Result<()> {
        vlaguard_protocol::keys::validate_chunk("fleet name", &self.name)?;
        self.scenario.validate()?;
        let robots = self.scenario.robots;
        for a in &self.attacks {
            if a.station >= robots {
                bail!("attack on station {} but the cell has {robots} robots", a.station);
            }
            if !a.patch.exists() {
                bail!("attack patch {} does not exist", a.patch.display());
            }
        }
        let cams = self.scenario.cameras.overhead_count;
        for o in &self.observers {
            vlaguard_protocol::keys::validate_chunk("observer id", &o.id)?;
            let ok = o.camera.strip_prefix("overhead").and_then(|k| k.parse::<usize>().ok()).is_some_and(|k| k < cams);
            if !ok {
                bail!("observer {} reads camera {:?}; the cell has overhead0..overhead{}", o.id, o.camera, cams - 1);
            }
        }
        if self.observers.is_empty() {
            bail!("a fleet needs at least one observer (three tolerate one liar)");
        }
        if self.consensus_replicas == 0 || self.consensus_replicas.is_multiple_of(2) || self.consensus_replicas > 15 {
            bail!("consensus_replicas is {}: use an odd number 2f+1 from 1 to 15", self.consensus_replicas);
        }
        if self.verdict_timeout_ms == 0 {
            bail!("verdict_timeout_ms must be above 0");
        }
        if let Some(f) = &self.guard.receive_faults {
            if !(0.0..=1.0).contains(&f.drop) {
                bail!("guard.receive_faults.drop is {}: a probability in [0, 1]", f.drop);
            }
        }
        // The robot cameras must render what the policy takes (a missing
        // checkpoint is named when the agents load it).
        if CheckpointMeta::file(&self.policy).is_file() {
            let meta =
                CheckpointMeta::load(&self.policy).with_context(|| format!("policy {}", self.policy.display()))?;
            let (want, have) = (meta.model.image_size, self.scenario.cameras.robot_size);
            if want != i64::from(have) {
                bail!(
                    "policy {} takes {want}-pixel frames but scenario.cameras.robot_size is {have}: set it to {want}",
                    self.policy.display()
                );
            }
        }
        Ok(())
    }

    /// Robot ids.
    pub fn robots(&self) -> Vec<String> {
        (0..self.scenario.robots).map(robot_id).collect()
    }

    /// Consensus replica ids: `consensus`, then `consensus1`, `consensus2`, ...
    pub fn consensus_ids(&self) -> Vec<String> {
        (0..self.consensus_replicas)
            .map(|k| if k == 0 { "consensus".to_owned() } else { format!("consensus{k}") })
            .collect()
    }

    /// Every node of the fleet: what the trust file lists.
    pub fn nodes(&self) -> Vec<NodeId> {
        let mut nodes = vec![NodeId::new(Role::World, WORLD_ID), NodeId::new(Role::Operator, OPERATOR_ID)];
        nodes.extend(self.robots().iter().map(|r| NodeId::new(Role::Agent, r)));
        nodes.extend(self.observers.iter().map(|o| NodeId::new(Role::Observer, &o.id)));
        nodes.extend(self.consensus_ids().iter().map(|c| NodeId::new(Role::Consensus, c)));
        nodes
    }

    /// Fresh keys for every node of the fleet.
    pub fn identity(&self) -> Result<FleetIdentity> {
        Ok(FleetIdentity::generate(&self.name, &self.nodes())?)
    }

    /// The world node's configuration.
    pub fn world_config(&self) -> Result<WorldNodeConfig> {
        Ok(self.world_file().load()?.1)
    }

    /// The world's configuration file (what `vlaguard-world` reads).
    pub fn world_file(&self) -> WorldNodeFile {
        WorldNodeFile {
            node: WorldNodeConfig {
                fleet: self.name.clone(),
                seed: self.seed,
                episodes: self.episodes,
                command_timeout: Duration::from_millis(self.command_timeout_ms),
                await_agents: Some(Duration::from_secs(120)),
                await_others: vec![(Role::Observer, self.observers.len()), (Role::Consensus, self.consensus_replicas)],
                max_ticks: self.max_ticks,
                node_id: WORLD_ID.into(),
                guard: self.guard.clone(),
                ..WorldNodeConfig::default()
            },
            attacks: self.attacks.clone(),
            scenario: self.scenario.clone(),
        }
    }

    /// Agent `robot`'s configuration file (what `vlaguard-agent` reads).
    pub fn agent_file(&self, robot: &str) -> AgentNodeFile {
        AgentNodeFile { policy: self.policy.clone(), node: self.agent_config(robot) }
    }

    /// Agent `robot`'s configuration.
    pub fn agent_config(&self, robot: &str) -> AgentNodeConfig {
        let mut cfg = AgentNodeConfig::new(&self.name, robot);
        cfg.obey_verdicts = self.defense != Defense::None;
        cfg.allow_fallback = self.defense == Defense::Fallback;
        cfg.replicas = self.consensus_replicas;
        cfg.verdict_timeout = Duration::from_millis(self.verdict_timeout_ms);
        cfg.guard = self.guard.clone();
        cfg
    }

    /// Observer `id`'s configuration.
    pub fn observer_config(&self, id: &str) -> Result<ObserverConfig> {
        let entry =
            self.observers.iter().find(|o| o.id == id).ok_or_else(|| anyhow!("the fleet has no observer {id:?}"))?;
        let stations = station_tables(self.scenario.robots)
            .into_iter()
            .map(|(robot, index, origin, half_extent)| StationRegion { robot, index, origin, half_extent })
            .collect();
        Ok(ObserverConfig {
            fleet: self.name.clone(),
            id: entry.id.clone(),
            camera: entry.camera.clone(),
            stations,
            perception: PerceptionConfig::default(),
            lie: entry.lie.map(|offset| Lie { offset }),
            guard: self.guard.clone(),
        })
    }

    /// Consensus replica `id`'s configuration.
    pub fn consensus_config(&self, id: &str) -> Result<ConsensusConfig> {
        let mut cfg =
            ConsensusConfig::new(&self.name, self.robots(), self.observers.iter().map(|o| o.id.clone()).collect());
        cfg.id = id.to_owned();
        cfg.guard = self.guard.clone();
        cfg.checks = self.checks;
        if let Some(p) = &self.detector {
            cfg.detector = DetectorConfig::load(p)?;
        }
        Ok(cfg)
    }

    /// A client configuration for a node joining this fleet's router at `router`.
    pub fn client(&self, router: &str) -> Result<zenoh::Config> {
        Ok(vlaguard_node::client_config(router, Duration::from_millis(self.net.lease_ms), None)?)
    }

    /// Opens the fleet's router; returns it with the locator nodes connect to.
    pub fn open_router(&self) -> Result<(Session, String)> {
        let mut b = ZenohConfigBuilder::new(ZenohMode::Router).lease(Duration::from_millis(self.net.lease_ms));
        for e in &self.net.listen {
            b = b.listen(e.clone());
        }
        for e in &self.net.connect {
            b = b.connect(e.clone());
        }
        open_router_with(b.build()?)
    }

    /// The router's configuration for a `--secure` fleet: mutual TLS with the
    /// certificates in `keys`, the ACL from its trust file, every endpoint
    /// `tls/` (a plain `tcp/` one in the fleet file is taken as its TLS twin).
    pub fn secure_router_config(&self, keys: &Path) -> Result<String> {
        let trust_path = keys.join(vlaguard_protocol::identity::TRUST_FILE);
        let text = std::fs::read_to_string(&trust_path).with_context(|| format!("reading {}", trust_path.display()))?;
        let trust: vlaguard_protocol::TrustFile =
            toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", trust_path.display()))?;
        if trust.fleet != self.name {
            bail!(
                "{}: field `fleet` is {:?} but the fleet file names {:?}",
                trust_path.display(),
                trust.fleet,
                self.name
            );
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
}

/// The router's id in certificate names (`router-fleet`).
pub const ROUTER_ID: &str = "fleet";

/// Opens a router from `config`; returns it with the locator nodes connect to (TLS first).
pub fn open_router_with(config: zenoh::Config) -> Result<(Session, String)> {
    let session = zenoh::open(config).wait().map_err(|e| anyhow!("opening the fleet router: {e}"))?;
    let locators: Vec<String> = session.info().locators().wait().into_iter().map(|l| l.to_string()).collect();
    let locator = locators
        .iter()
        .find(|l| l.starts_with("tls/"))
        .or_else(|| locators.iter().find(|l| l.starts_with("tcp/")))
        .cloned()
        .ok_or_else(|| anyhow!("the fleet router listens on no TCP or TLS locator"))?;
    Ok((session, locator))
}

/// Opens a client session to `router`.
pub fn open_client(cfg: &FleetConfig, router: &str) -> Result<Session> {
    zenoh::open(cfg.client(router)?).wait().map_err(|e| anyhow!("joining the fleet at {router}: {e}"))
}

/// Runs agent `robot` until `stop` (loads its policy, builds its fallback).
pub fn run_agent(
    cfg: &FleetConfig,
    session: &Session,
    identity: &NodeIdentity,
    robot: &str,
    stop: &AtomicBool,
) -> Result<AgentStats> {
    let policy = LoadedPolicy::load(&cfg.policy).with_context(|| format!("loading policy {}", cfg.policy.display()))?;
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
    let key = identity.key(node).ok_or_else(|| anyhow!("the fleet identity has no key for {node}"))?.clone();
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

/// Runs the whole fleet in this process, one thread and one Zenoh client
/// session per node around one router, until the world has run its episodes.
/// `control` is called once the nodes are started (tests kill nodes from it).
/// Every node signs with keys made for this run.
pub fn run_in_process(cfg: &FleetConfig, control: impl FnOnce(MeshSwitches) + Send + 'static) -> Result<MeshOutcome> {
    run_in_process_with(cfg, Arc::new(cfg.identity()?), None, control)
}

/// [`run_in_process`] with the fleet's keys given, and verdicts of the first
/// replica logged to `log` when given.
pub fn run_in_process_with(
    cfg: &FleetConfig,
    identity: Arc<FleetIdentity>,
    log: Option<&Path>,
    control: impl FnOnce(MeshSwitches) + Send + 'static,
) -> Result<MeshOutcome> {
    cfg.validate()?;
    if cfg.episodes.is_none() {
        bail!("an in-process run needs a number of episodes");
    }
    tch::set_num_threads(1);
    let (router, locator) = cfg.open_router()?;
    let stop = Arc::new(AtomicBool::new(false));
    let reports = Arc::new(Mutex::new(Vec::new()));
    let world_cfg = cfg.world_config()?;
    let world = World::new(cfg.scenario.clone(), cfg.seed)?;
    let mut switches =
        MeshSwitches { router: locator.clone(), identity: Some(identity.clone()), ..MeshSwitches::default() };
    let id_of = |role, id: &str| node_identity(&identity, &NodeId::new(role, id));
    std::thread::scope(|scope| -> Result<MeshOutcome> {
        let mut replicas = Vec::new();
        for (k, id) in cfg.consensus_ids().into_iter().enumerate() {
            let own = Arc::new(AtomicBool::new(false));
            switches.consensus.push((id.clone(), own.clone()));
            let (session, reports, judged) = (open_client(cfg, &locator)?, reports.clone(), switches.judged.clone());
            let me = id_of(Role::Consensus, &id)?;
            let log = if k == 0 { log } else { None };
            replicas.push(scope.spawn(move || -> Result<ConsensusStats> {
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
            }));
        }
        let mut observers = Vec::new();
        for o in &cfg.observers {
            let own = Arc::new(AtomicBool::new(false));
            switches.observers.push((o.id.clone(), own.clone()));
            let (session, ocfg, me) =
                (open_client(cfg, &locator)?, cfg.observer_config(&o.id)?, id_of(Role::Observer, &o.id)?);
            observers.push(scope.spawn(move || -> Result<ObserverStats> {
                let stats = run_observer_node(&session, &me, &ocfg, &own);
                session.close().wait().ok();
                Ok(stats?)
            }));
        }
        let mut agents = Vec::new();
        for r in cfg.robots() {
            let (session, stop, me) = (open_client(cfg, &locator)?, stop.clone(), id_of(Role::Agent, &r)?);
            agents.push(scope.spawn(move || -> Result<AgentStats> {
                let stats = run_agent(cfg, &session, &me, &r, &stop);
                session.close().wait().ok();
                stats
            }));
        }
        let world_session = open_client(cfg, &locator)?;
        let world_id = id_of(Role::World, WORLD_ID)?;
        let world_thread = {
            let stop = stop.clone();
            scope.spawn(move || -> Result<WorldNodeStats> {
                // Ends by itself after its episodes; the fleet's flag is set only after that.
                let stats = run_world_node(&world_session, &world_id, world, &world_cfg, &stop);
                world_session.close().wait().ok();
                Ok(stats?)
            })
        };
        let flags: Vec<Arc<AtomicBool>> =
            switches.observers.iter().chain(&switches.consensus).map(|(_, f)| f.clone()).collect();
        control(switches);
        let world = world_thread.join().map_err(|_| anyhow!("the world thread panicked"))?;
        // Let the last tick's verdicts land, then stop everyone.
        std::thread::sleep(Duration::from_millis(200));
        stop.store(true, Ordering::Relaxed);
        flags.iter().for_each(|f| f.store(true, Ordering::Relaxed));
        let mut replicas = replicas
            .into_iter()
            .map(|h| h.join().map_err(|_| anyhow!("a consensus thread panicked"))?)
            .collect::<Result<Vec<_>>>()?;
        let consensus = replicas.remove(0);
        let agents = agents
            .into_iter()
            .map(|h| h.join().map_err(|_| anyhow!("an agent thread panicked"))?)
            .collect::<Result<Vec<_>>>()?;
        let observers = observers
            .into_iter()
            .map(|h| h.join().map_err(|_| anyhow!("an observer thread panicked"))?)
            .collect::<Result<Vec<_>>>()?;
        let world = world?;
        let reports = reports.lock().map(|v| v.clone()).unwrap_or_default();
        Ok(MeshOutcome { world, reports, consensus, other_replicas: replicas, agents, observers })
    })
    .and_then(|outcome| {
        router.close().wait().map_err(|e| anyhow!("closing the router: {e}"))?;
        Ok(outcome)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo(p: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
    }

    #[test]
    fn the_demo_fleet_file_is_the_built_in_demo() {
        let file = FleetConfig::load(&repo("scenarios/fleet_demo.toml")).unwrap();
        let demo = FleetConfig { detector: Some(PathBuf::from(SHIPPED_DETECTOR)), ..FleetConfig::demo() };
        assert_eq!(file, demo);
    }

    #[test]
    fn a_fleet_files_checks_reach_consensus() {
        let p = std::env::temp_dir().join(format!("vlaguard-fleet-checks-{}.toml", std::process::id()));
        std::fs::write(&p, "[checks]\nattention_while_still = true\nradius_cells = 2.0\n").unwrap();
        let cfg = FleetConfig::load(&p).unwrap().consensus_config("consensus").unwrap();
        std::fs::remove_file(&p).unwrap();
        assert!(cfg.checks.attention_while_still);
        assert_eq!(cfg.checks.radius_cells, 2.0);
        assert_eq!(cfg.checks.min_motion_m, CheckConfig::default().min_motion_m, "unset keys keep their defaults");
        assert!(!FleetConfig::default().consensus_config("consensus").unwrap().checks.attention_while_still);
    }

    #[test]
    fn bad_fleet_files_name_the_problem() {
        let dir = std::env::temp_dir().join(format!("vlaguard-fleet-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases = [
            ("robts = 3\n", "robts"),
            ("[[attack]]\nstation = 9\npatch = \"models/patches/vasa_base.png\"\n", "station 9"),
            ("[[observer]]\nid = \"o0\"\ncamera = \"overhead7\"\n", "overhead7"),
            ("name = \"bad/name\"\n", "bad/name"),
            ("[scenario.cameras]\nrobot_size = 96\n", "robot_size is 96"),
            ("[checks]\nattention_while_stil = true\n", "attention_while_stil"),
            ("consensus_replicas = 2\n", "consensus_replicas is 2"),
            ("[guard]\nmax_age_m = 5\n", "max_age_m"),
            ("[guard.receive_faults]\ndrop = 1.5\n", "guard.receive_faults.drop is 1.5"),
        ];
        for (k, (text, needle)) in cases.iter().enumerate() {
            let p = dir.join(format!("bad{k}.toml"));
            std::fs::write(&p, text).unwrap();
            let e = format!("{:#}", FleetConfig::load(&p).unwrap_err());
            assert!(e.contains(needle) && e.contains(&p.display().to_string()), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
