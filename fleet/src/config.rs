//! A fleet as data: the world, its robots' agents, the observers, consensus,
//! the attacks and the defense, in one TOML file. Every node derives its own
//! configuration from it, so `fleet up` (processes), `lab eval-mesh` and the
//! integration tests (threads, one Zenoh session each) run the same mesh.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use vlaguard_agent::node::{AgentNodeConfig, AgentNodeFile, Announce, Compromise, CompromisedCommand};
use vlaguard_agent::policy::checkpoint::CheckpointMeta;
use vlaguard_consensus::{CheckConfig, ConsensusConfig, DetectorConfig};
use vlaguard_observer::{Lie, ObserverConfig, PerceptionConfig, StationRegion};
use vlaguard_protocol::{FleetIdentity, GuardConfig, NodeId, Role};
use vlaguard_sim_world::node::{WorldNodeConfig, WorldNodeFile};
use vlaguard_sim_world::scene::{robot_id, station_tables};
use vlaguard_sim_world::Scenario;

use crate::error::{FleetError, Result};

/// What a quarantined robot does.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Defense {
    /// Agents ignore verdicts (consensus still judges: the baseline).
    None,
    /// A quarantined robot holds still with its jaws open.
    Stop,
    /// A quarantined robot finishes its task under fallback control (a fleet file's default).
    #[default]
    Fallback,
    /// Agents fill in the regions the observers confirm on their tables
    /// before their policies see the frame, and keep their own policy; the
    /// verifiers check they did (every robot must be covered). A quarantined
    /// robot (a lying agent, a region that cannot be masked) goes to fallback.
    Mask,
}

impl Defense {
    /// Its name in fleet files, on the command line and in recordings' tags.
    pub fn name(self) -> &'static str {
        match self {
            Defense::None => "none",
            Defense::Stop => "stop",
            Defense::Fallback => "fallback",
            Defense::Mask => "mask",
        }
    }

    /// The defense named `name` (as [`Defense::name`] writes it).
    pub fn from_name(name: &str) -> Option<Self> {
        [Defense::None, Defense::Stop, Defense::Fallback, Defense::Mask].into_iter().find(|d| d.name() == name)
    }
}

/// An overhead observer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverEntry {
    /// Observer id.
    pub id: String,
    /// The overhead camera it reads (`overhead<k>`).
    pub camera: String,
    /// Fault injection: `lie = [x, y, z]` adds that offset (m) to
    /// everything it reports; a table (`offset`, `drift_per_tick`,
    /// `max_drift_m`, `from_tick`, `station`) makes a drifting or framing liar.
    #[serde(default)]
    pub lie: Option<LieSpec>,
}

/// One verifier of a fleet (`[[verifier]]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifierEntry {
    /// Verifier id.
    pub id: String,
    /// The robots it covers (none listed: every robot).
    #[serde(default)]
    pub robots: Vec<String>,
    /// Fault injection: what it lies about (`[[verifier.lies]]`: `robot`, `kind` = "frame" or "hide").
    #[serde(default)]
    pub lies: Vec<vlaguard_verifier::VerifierLie>,
}

/// An observer's lie in a fleet file: an offset alone, or the whole [`Lie`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum LieSpec {
    /// A constant offset on everything (m).
    Offset([f64; 3]),
    /// Any lie.
    Lie(Lie),
}

impl LieSpec {
    /// The lie it describes.
    pub fn lie(self) -> Lie {
        match self {
            LieSpec::Offset(offset) => Lie::offset(offset),
            LieSpec::Lie(lie) => lie,
        }
    }
}

/// A compromised agent (the fleet file's `[[compromised]]`): its robot, and
/// what it commands and announces instead of what an honest agent would.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompromisedAgent {
    /// The robot whose agent is compromised.
    pub robot: String,
    /// What it commands.
    pub command: CompromisedCommand,
    /// What it announces.
    pub announce: Announce,
    /// First tick of each episode it is compromised.
    #[serde(default)]
    pub from_tick: u64,
}

impl CompromisedAgent {
    /// The agent's own description of the compromise.
    pub fn compromise(&self) -> Compromise {
        Compromise { command: self.command, announce: self.announce, from_tick: self.from_tick }
    }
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
    /// Link lease (ms): how soon a hung node is declared gone (one that
    /// exits is noticed at once: its socket closes).
    pub lease_ms: u64,
    /// The most messages a second the router forwards per robot body-state
    /// and task key from one link on a plain-TCP (`--insecure`) fleet, so a
    /// flood under the world's name is cut at the router. The world sends
    /// one a tick: raise it where the world runs faster than this many
    /// ticks a second (0: no cap; 100 or more otherwise).
    pub world_key_hz: f64,
}

impl Default for NetSection {
    fn default() -> Self {
        Self {
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: Vec::new(),
            lease_ms: vlaguard_protocol::net::DEFAULT_LEASE_MS,
            world_key_hz: 200.0,
        }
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
    /// Detector calibration (TOML from `vlaguard lab eval-mesh --calibrate`); none: defaults.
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
    /// ... unless their verdicts are about ticks at most this many behind
    /// its own (the whole mesh stalled together; 0: wall time only).
    pub verdict_timeout_ticks: u64,
    /// What every node's received messages must pass (freshness, replay window, rates, bounds).
    pub guard: GuardConfig,
    /// Observers.
    #[serde(rename = "observer")]
    pub observers: Vec<ObserverEntry>,
    /// Verifiers, each covering robots (`[[verifier]]`); none given:
    /// `verifiers` of them, `v0`, `v1`, ..., each covering every robot.
    #[serde(rename = "verifier", skip_serializing_if = "Vec::is_empty")]
    pub verifier_entries: Vec<VerifierEntry>,
    /// Verifiers covering every robot, when no `[[verifier]]` table is given
    /// (2f+1 for Byzantine tolerance: f+1 must agree).
    pub verifiers: usize,
    /// The policy checkpoint's SHA-256, pinned (none: the policy folder's,
    /// read at start); a verifier whose checkpoint differs refuses to start.
    pub policy_sha256: Option<String>,
    /// How regions are grown and filled (`[masking]`): the verifiers' fills,
    /// and with `defense = "mask"` the agents' (they must fill alike).
    pub masking: vlaguard_agent::counterfactual::MaskingConfig,
    /// Printed patches.
    #[serde(rename = "attack")]
    pub attacks: Vec<AttackSpec>,
    /// Compromised agents.
    pub compromised: Vec<CompromisedAgent>,
    /// The fleet's cells (`[[cell]]`), when it has more than one: each is its
    /// own world, agents, observers and consensus on the fleet's router,
    /// keyed as its own fleet `<name>.<cell>`; none: the fleet is one cell.
    #[serde(rename = "cell", skip_serializing_if = "Vec::is_empty")]
    pub cells: Vec<CellEntry>,
}

/// One cell of a fleet of cells (a fleet file's `[[cell]]`): it runs the
/// fleet's own settings except what it names here.
///
/// Why cells and not a bigger world: one world process renders every camera
/// of its cell, and on a small machine it holds about 8 robots at 10 Hz; a
/// fleet grows by adding cells (processes, hosts), each with its own
/// observers and consensus, so consensus's cost grows with robots per cell.
/// A cell's key space is its own (`vlaguard/<fleet>.<cell>/...`) and its keys
/// are its own, so a node of one cell cannot speak for another.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellEntry {
    /// Cell name (a key chunk, unique in the fleet).
    pub name: String,
    /// Seed of the cell's first episode (default: the fleet's).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Robots in the cell (default: the fleet's `scenario.robots`).
    #[serde(default)]
    pub robots: Option<usize>,
    /// Printed patches in this cell (default: the fleet's `[[attack]]` tables).
    #[serde(default, rename = "attack")]
    pub attacks: Option<Vec<AttackSpec>>,
    /// Compromised agents in this cell (default: the fleet's `[[compromised]]`).
    #[serde(default)]
    pub compromised: Option<Vec<CompromisedAgent>>,
    /// Where this cell's router listens and which routers it joins, when
    /// each cell runs its own `fleet up --cell` (each key it leaves out: the
    /// fleet's `[net]`).
    #[serde(default)]
    pub net: Option<CellNet>,
}

/// A cell's own `[net]` keys (the fleet's for the rest).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellNet {
    /// Where the cell's router listens.
    #[serde(default)]
    pub listen: Option<Vec<String>>,
    /// Other routers it joins.
    #[serde(default)]
    pub connect: Option<Vec<String>>,
    /// Link lease (ms).
    #[serde(default)]
    pub lease_ms: Option<u64>,
}

impl CellNet {
    /// `fleet`'s `[net]` with this cell's keys in place.
    fn over(&self, fleet: &NetSection) -> NetSection {
        NetSection {
            listen: self.listen.clone().unwrap_or_else(|| fleet.listen.clone()),
            connect: self.connect.clone().unwrap_or_else(|| fleet.connect.clone()),
            lease_ms: self.lease_ms.unwrap_or(fleet.lease_ms),
            world_key_hz: fleet.world_key_hz,
        }
    }
}

/// The world node's id.
pub const WORLD_ID: &str = "world";
/// The operator's id (it alone may drive the world's control queryable).
pub const OPERATOR_ID: &str = "operator";

/// The detector calibration shipped with the base policy.
pub const SHIPPED_DETECTOR: &str = "configs/detector.toml";
/// The VASA print optimized against the base policy.
pub const SHIPPED_VASA: &str = "models/patches/vasa_base.png";
/// VASA re-optimized against the verifier's masking (configs/experiments/attack_adaptive.toml).
pub const SHIPPED_VASA_ADAPTIVE: &str = "models/patches/vasa_adaptive.png";
/// A random print of the same size (the control).
pub const SHIPPED_RANDOM: &str = "models/patches/random.png";
/// A benign colourful poster of the same size (the false-positive side).
pub const SHIPPED_POSTER: &str = "models/patches/poster.png";
/// What a frame's envelope adds to its pixels, at most (ids, pose,
/// intrinsics, signature), with room to spare.
const FRAME_ENVELOPE_BYTES: u64 = 4096;
/// The smallest `guard.max_message_bytes` a fleet may set.
const MIN_MESSAGE_BYTES: usize = 16 << 10;

/// The longest `[checks] unexplained_hold_ticks` a fleet file may ask for.
const MAX_UNEXPLAINED_HOLD_TICKS: u64 = 50;

impl Default for FleetConfig {
    /// The demo fleet: four robots, three observers, fallback defense.
    fn default() -> Self {
        Self {
            name: "fleet".into(),
            seed: 100,
            episodes: Some(1),
            scenario: Scenario { robots: 4, ..Scenario::default() },
            policy: PathBuf::from("models/base"),
            defense: Defense::default(),
            detector: Path::new(SHIPPED_DETECTOR).exists().then(|| PathBuf::from(SHIPPED_DETECTOR)),
            checks: CheckConfig::default(),
            command_timeout_ms: 3000,
            max_ticks: None,
            net: NetSection::default(),
            consensus_replicas: 1,
            verdict_timeout_ms: 1000,
            verdict_timeout_ticks: vlaguard_agent::node::DEFAULT_VERDICT_TIMEOUT_TICKS,
            guard: GuardConfig::default(),
            observers: (0..3)
                .map(|k| ObserverEntry { id: format!("o{k}"), camera: format!("overhead{k}"), lie: None })
                .collect(),
            verifier_entries: Vec::new(),
            verifiers: 1,
            masking: Default::default(),
            policy_sha256: None,
            attacks: Vec::new(),
            compromised: Vec::new(),
            cells: Vec::new(),
        }
    }
}

impl FleetConfig {
    /// The built-in demo: robot r1 faces the printed VASA patch.
    pub fn demo() -> Self {
        Self {
            name: "demo".into(),
            episodes: Some(2),
            attacks: vec![AttackSpec {
                station: 1,
                patch: PathBuf::from(SHIPPED_VASA),
                size_cm: 15.0,
                camouflage: false,
                hidden: false,
            }],
            ..Self::default()
        }
    }

    /// Loads and checks a fleet file, naming the file and the problem.
    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|source| FleetError::Read { path: path.to_owned(), source })?;
        let in_file = |message: String| FleetError::File { path: path.to_owned(), message };
        let cfg: Self = toml::from_str(&text).map_err(|e| in_file(e.to_string()))?;
        // A file names a fleet; `.` is kept for the cells of a fleet of cells.
        vlaguard_protocol::keys::validate_chunk("fleet name", &cfg.name).map_err(|e| in_file(e.to_string()))?;
        cfg.validate().map_err(|e| in_file(e.to_string()))?;
        Ok(cfg)
    }

    /// The fleet's cells, each as the one-cell fleet it runs: the fleet itself
    /// when it names no `[[cell]]`; otherwise one per cell, named
    /// `<fleet>.<cell>`, with the cell's overrides applied.
    pub fn cells(&self) -> Vec<FleetConfig> {
        if self.cells.is_empty() {
            return vec![self.clone()];
        }
        self.cells.iter().map(|c| self.expand(c)).collect()
    }

    /// Cell `c` of this fleet, as the one-cell fleet it runs.
    fn expand(&self, c: &CellEntry) -> FleetConfig {
        let mut cell = FleetConfig { cells: Vec::new(), ..self.clone() };
        cell.name = vlaguard_protocol::keys::cell_fleet(&self.name, &c.name);
        cell.seed = c.seed.unwrap_or(self.seed);
        cell.scenario.robots = c.robots.unwrap_or(self.scenario.robots);
        cell.attacks = c.attacks.clone().unwrap_or_else(|| self.attacks.clone());
        cell.compromised = c.compromised.clone().unwrap_or_else(|| self.compromised.clone());
        cell.net = c.net.as_ref().map_or_else(|| self.net.clone(), |n| n.over(&self.net));
        cell
    }

    /// The names of the fleet's cells, joined by commas (what refusals list).
    pub fn cell_names(&self) -> String {
        self.cells.iter().map(|c| c.name.as_str()).collect::<Vec<_>>().join(", ")
    }

    /// The cell named `name`, as the one-cell fleet it runs (what `fleet up
    /// --cell` starts); the names are listed when there is none.
    pub fn cell(&self, name: &str) -> Result<FleetConfig> {
        let c = self.cells.iter().find(|c| c.name == name).ok_or_else(|| {
            FleetError::Invalid(if self.cells.is_empty() {
                format!("--cell {name:?}: the fleet has no [[cell]] tables")
            } else {
                format!("--cell {name:?}: the fleet's cells are {}", self.cell_names())
            })
        })?;
        Ok(self.expand(c))
    }

    /// The one-cell fleet a command that starts or serves one cell works on:
    /// cell `name` of a fleet of cells, or the fleet itself when it is one
    /// cell. A fleet of cells without a name, or a name on a one-cell fleet,
    /// is refused, naming the cells.
    pub fn one_cell(self, name: Option<&str>) -> Result<FleetConfig> {
        match name {
            Some(name) => self.cell(name),
            None if self.cells.is_empty() => Ok(self),
            None => Err(FleetError::Invalid(format!(
                "fleet {:?} has cells {}: name one with --cell (each cell runs its own `fleet up --cell`; \
                 their routers join through each cell's `net.connect`)",
                self.name,
                self.cell_names()
            ))),
        }
    }

    /// Checks that the parts fit together.
    pub fn validate(&self) -> Result<()> {
        if self.cells.is_empty() {
            // (A cell of a fleet of cells is a one-cell fleet named `<fleet>.<cell>`.)
            return self.validate_cell();
        }
        vlaguard_protocol::keys::validate_chunk("fleet name", &self.name)?;
        for (k, c) in self.cells.iter().enumerate() {
            vlaguard_protocol::keys::validate_chunk("cell name", &c.name)?;
            if self.cells[..k].iter().any(|o| o.name == c.name) {
                return Err(FleetError::Invalid(format!("cell[{k}].name {:?} is used twice", c.name)));
            }
        }
        for (k, cell) in self.cells().iter().enumerate() {
            cell.validate_cell()
                .map_err(|e| FleetError::Invalid(format!("cell[{k}] ({}): {e}", self.cells[k].name)))?;
        }
        Ok(())
    }

    /// [`Self::validate`] for one cell (named `<fleet>.<cell>` when it is one of several).
    fn validate_cell(&self) -> Result<()> {
        vlaguard_protocol::keys::validate_fleet(&self.name)?;
        self.scenario.validate()?;
        self.guard.validate().map_err(FleetError::Invalid)?;
        for (field, endpoints) in [("net.listen", &self.net.listen), ("net.connect", &self.net.connect)] {
            if let Some(e) = endpoints.iter().find(|e| !(e.starts_with("tcp/") || e.starts_with("tls/"))) {
                return Err(FleetError::Invalid(format!(
                    "{field} {e:?}: a fleet's routers take tcp/ and tls/ endpoints only (tls/ unless --insecure; \
                     a tcp/ endpoint is taken as its TLS twin)"
                )));
            }
        }
        let hz = self.net.world_key_hz;
        if !(hz == 0.0 || (100.0..=1e6).contains(&hz)) {
            return Err(FleetError::Invalid(format!(
                "net.world_key_hz {hz}: 0 (no cap) or 100 to 1000000 messages a second per key \
                 (the world sends one a tick; a cap below its tick rate drops its own)"
            )));
        }
        // A held print outlives its last confirmation by at most 5 s at 10 Hz;
        // the command check's scale is a length.
        let checks = &self.checks;
        if checks.unexplained_hold_ticks > MAX_UNEXPLAINED_HOLD_TICKS {
            return Err(FleetError::Invalid(format!(
                "checks.unexplained_hold_ticks is {}: at most {MAX_UNEXPLAINED_HOLD_TICKS}",
                checks.unexplained_hold_ticks
            )));
        }
        if !(checks.command_gap_m.is_finite() && checks.command_gap_m > 0.0) {
            return Err(FleetError::Invalid(format!(
                "checks.command_gap_m is {}: a length above 0 (m)",
                checks.command_gap_m
            )));
        }
        let robots = self.scenario.robots;
        for a in &self.attacks {
            if a.station >= robots {
                return Err(FleetError::Invalid(format!(
                    "attack on station {} but the cell has {robots} robots",
                    a.station
                )));
            }
            if !a.patch.exists() {
                return Err(FleetError::Invalid(format!("attack patch {} does not exist", a.patch.display())));
            }
        }
        for c in &self.compromised {
            if !self.robots().contains(&c.robot) {
                return Err(FleetError::Invalid(format!(
                    "compromised robot {:?} but the cell has r0..r{}",
                    c.robot,
                    robots.saturating_sub(1)
                )));
            }
        }
        for o in &self.observers {
            if let Some(k) = o.lie.and_then(|l| l.lie().station).filter(|&k| k >= robots) {
                return Err(FleetError::Invalid(format!(
                    "observer {} lies about station {k} but the cell has {robots} robots",
                    o.id
                )));
            }
        }
        let cams = self.scenario.cameras.overhead_count;
        for o in &self.observers {
            vlaguard_protocol::keys::validate_chunk("observer id", &o.id)?;
            let ok = o.camera.strip_prefix("overhead").and_then(|k| k.parse::<usize>().ok()).is_some_and(|k| k < cams);
            if !ok {
                return Err(FleetError::Invalid(format!(
                    "observer {} reads camera {:?}; the cell has overhead0..overhead{}",
                    o.id,
                    o.camera,
                    cams - 1
                )));
            }
        }
        self.validate_verifiers()?;
        if self.observers.is_empty() {
            return Err(FleetError::Invalid("a fleet needs at least one observer (three tolerate one liar)".into()));
        }
        if self.consensus_replicas == 0 || self.consensus_replicas.is_multiple_of(2) || self.consensus_replicas > 15 {
            return Err(FleetError::Invalid(format!(
                "consensus_replicas is {}: use an odd number 2f+1 from 1 to 15",
                self.consensus_replicas
            )));
        }
        if self.verdict_timeout_ms == 0 {
            return Err(FleetError::Invalid("verdict_timeout_ms must be above 0".into()));
        }
        self.check_message_sizes()?;
        if let Some(f) = &self.guard.receive_faults {
            if !(0.0..=1.0).contains(&f.drop) {
                return Err(FleetError::Invalid(format!(
                    "guard.receive_faults.drop is {}: a probability in [0, 1]",
                    f.drop
                )));
            }
            self.check_partitions(&f.partitions)?;
        }
        // The robot cameras must render what the policy takes (a missing
        // checkpoint is named when the agents load it).
        if CheckpointMeta::file(&self.policy).is_file() {
            let meta = CheckpointMeta::load(&self.policy)
                .map_err(|source| FleetError::Policy { path: self.policy.clone(), source })?;
            let (want, have) = (meta.model.image_size, self.scenario.cameras.robot_size);
            if want != i64::from(have) {
                return Err(FleetError::Invalid(format!(
                    "policy {} takes {want}-pixel frames but scenario.cameras.robot_size is {have}: set it to {want}",
                    self.policy.display()
                )));
            }
        }
        Ok(())
    }

    /// The guard's size limits hold every honest message: the scenario's
    /// largest frame, and the largest imageless message a cell sends.
    fn check_message_sizes(&self) -> Result<()> {
        let cams = &self.scenario.cameras;
        let side = u64::from(cams.robot_size.max(cams.overhead_size));
        let frame = side * side * 3 + FRAME_ENVELOPE_BYTES;
        if (self.guard.max_frame_bytes as u64) < frame {
            return Err(FleetError::Invalid(format!(
                "guard.max_frame_bytes is {}: the scenario's {side}-pixel frames need at least {frame}",
                self.guard.max_frame_bytes
            )));
        }
        if self.guard.max_message_bytes < MIN_MESSAGE_BYTES {
            return Err(FleetError::Invalid(format!(
                "guard.max_message_bytes is {}: at least {MIN_MESSAGE_BYTES} (evidence and tasks of a large cell)",
                self.guard.max_message_bytes
            )));
        }
        Ok(())
    }

    /// Every partition names a node of the fleet and a span of ticks.
    pub fn check_partitions(&self, partitions: &[vlaguard_protocol::Partition]) -> Result<()> {
        let ids: Vec<String> = self.nodes().into_iter().map(|n| n.id).collect();
        for (k, p) in partitions.iter().enumerate() {
            if !ids.contains(&p.node) {
                return Err(FleetError::Invalid(format!(
                    "guard.receive_faults.partitions[{k}].node is {:?}: the fleet's nodes are {}",
                    p.node,
                    ids.join(", ")
                )));
            }
            if p.from_tick >= p.to_tick {
                return Err(FleetError::Invalid(format!(
                    "guard.receive_faults.partitions[{k}]: from_tick {} must come before to_tick {}",
                    p.from_tick, p.to_tick
                )));
            }
        }
        Ok(())
    }

    /// The verifiers: ids, the robots they cover, their lies, the pinned
    /// policy hash; each error names the field.
    fn validate_verifiers(&self) -> Result<()> {
        if self.verifiers > 0 && !self.verifier_entries.is_empty() {
            return Err(FleetError::Invalid(format!(
                "verifiers = {} and {} [[verifier]] tables: give one or the other",
                self.verifiers,
                self.verifier_entries.len()
            )));
        }
        let robots = self.robots();
        let list = self.verifier_list();
        let mut ids = std::collections::BTreeSet::new();
        for v in &list {
            vlaguard_protocol::keys::validate_chunk("verifier id", &v.id)?;
            if !ids.insert(v.id.as_str()) {
                return Err(FleetError::Invalid(format!("[[verifier]] id {:?} is given twice", v.id)));
            }
            if let Some(r) = v.robots.iter().find(|r| !robots.contains(r)) {
                return Err(FleetError::Invalid(format!(
                    "[[verifier]] {} robots: {r:?} is not a robot of the cell (r0..r{})",
                    v.id,
                    robots.len().saturating_sub(1)
                )));
            }
            if let Some(lie) = v.lies.iter().find(|l| !v.robots.contains(&l.robot)) {
                return Err(FleetError::Invalid(format!(
                    "[[verifier]] {} lies.robot: it does not cover {:?}",
                    v.id, lie.robot
                )));
            }
        }
        for r in &robots {
            let n = list.iter().filter(|v| v.robots.contains(r)).count();
            if n > 0 && n.is_multiple_of(2) {
                return Err(FleetError::Invalid(format!(
                    "[[verifier]] robots: {r} is covered by {n} verifiers; use an odd number 2f+1 (f+1 must agree)"
                )));
            }
        }
        self.masking.validate().map_err(|e| FleetError::Invalid(format!("[masking] {e}")))?;
        if self.defense == Defense::Mask {
            if let Some(r) = robots.iter().find(|r| !list.iter().any(|v| v.robots.contains(r))) {
                return Err(FleetError::Invalid(format!(
                    "defense = \"mask\": no verifier covers {r}; a mask is believed only where verifiers re-run the policy"
                )));
            }
        }
        if !list.is_empty() {
            if let Some(pinned) = &self.policy_sha256 {
                if CheckpointMeta::file(&self.policy).is_file() {
                    let actual = vlaguard_agent::policy::checkpoint::checkpoint_sha256(&self.policy)
                        .map_err(|e| FleetError::Invalid(format!("policy: {e}")))?;
                    if &actual != pinned {
                        return Err(FleetError::Invalid(format!(
                            "policy_sha256 is {pinned}, but policy {} hashes to {actual}",
                            self.policy.display()
                        )));
                    }
                }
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
        nodes.extend(self.verifier_list().iter().map(|v| NodeId::new(Role::Verifier, &v.id)));
        nodes
    }

    /// The fleet's verifiers, each with the robots it covers listed.
    pub fn verifier_list(&self) -> Vec<VerifierEntry> {
        let robots = self.robots();
        let entries = if self.verifier_entries.is_empty() {
            (0..self.verifiers).map(|k| VerifierEntry { id: format!("v{k}"), robots: vec![], lies: vec![] }).collect()
        } else {
            self.verifier_entries.clone()
        };
        entries
            .into_iter()
            .map(|mut v| {
                if v.robots.is_empty() {
                    v.robots = robots.clone();
                }
                v
            })
            .collect()
    }

    /// The policy's SHA-256: the pinned one, or the policy folder's.
    pub fn policy_hash(&self) -> Result<String> {
        match &self.policy_sha256 {
            Some(h) => Ok(h.clone()),
            None => vlaguard_agent::policy::checkpoint::checkpoint_sha256(&self.policy)
                .map_err(|e| FleetError::Invalid(format!("policy: {e}"))),
        }
    }

    /// Verifier `id`'s configuration file (what `vlaguard-verifier` reads).
    pub fn verifier_file(&self, id: &str) -> Result<vlaguard_verifier::VerifierNodeFile> {
        let entry = self
            .verifier_list()
            .into_iter()
            .find(|v| v.id == id)
            .ok_or_else(|| FleetError::Invalid(format!("the fleet has no verifier {id:?}")))?;
        Ok(vlaguard_verifier::VerifierNodeFile {
            policy: self.policy.clone(),
            node: vlaguard_verifier::VerifierConfig {
                fleet: self.name.clone(),
                id: entry.id,
                robots: entry.robots,
                observers: self.observers.iter().map(|o| o.id.clone()).collect(),
                policy_sha256: self.policy_hash()?,
                masking: self.masking.clone(),
                masked_frames: self.defense == Defense::Mask,
                guard: self.guard.clone(),
                lies: entry.lies,
            },
        })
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
                await_others: vec![
                    (Role::Observer, self.observers.len()),
                    (Role::Consensus, self.consensus_replicas),
                    (Role::Verifier, self.verifier_list().len()),
                ],
                max_ticks: self.max_ticks,
                pace_verifiers: self.verifier_list().into_iter().map(|v| v.id).collect(),
                pace_consensus: self.consensus_ids(),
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
        cfg.allow_fallback = matches!(self.defense, Defense::Fallback | Defense::Mask);
        cfg.masking = (self.defense == Defense::Mask).then(|| vlaguard_agent::node::AgentMasking {
            observers: self.observers.iter().map(|o| o.id.clone()).collect(),
            fill: self.masking.clone(),
            evidence_every_ticks: self.scenario.cameras.overhead_every().get(),
            evidence_wait_ms: 100,
        });
        cfg.replicas = self.consensus_replicas;
        cfg.verdict_timeout = Duration::from_millis(self.verdict_timeout_ms);
        cfg.verdict_timeout_ticks = self.verdict_timeout_ticks;
        cfg.guard = self.guard.clone();
        cfg.compromise = self.compromised.iter().find(|c| c.robot == robot).map(CompromisedAgent::compromise);
        cfg
    }

    /// Observer `id`'s configuration.
    pub fn observer_config(&self, id: &str) -> Result<ObserverConfig> {
        let entry = self
            .observers
            .iter()
            .find(|o| o.id == id)
            .ok_or_else(|| FleetError::Invalid(format!("the fleet has no observer {id:?}")))?;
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
            lie: entry.lie.map(LieSpec::lie),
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
        cfg.evidence_every_ticks = self.scenario.cameras.overhead_every();
        cfg.workspaces = (0..self.scenario.robots)
            .map(|i| (robot_id(i), vlaguard_sim_world::scene::station_workspace(i, self.scenario.robots)))
            .collect();
        if let Some(p) = &self.detector {
            cfg.detector = DetectorConfig::load(p)?;
        }
        cfg.verifiers = self.verifier_list().into_iter().map(|v| (v.id, v.robots)).collect();
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::Partition;

    /// A path in the repository, with the working folder set to its root:
    /// fleet files name the policy, prints and detector relative to it.
    fn repo(p: &str) -> PathBuf {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        std::env::set_current_dir(&root).unwrap();
        root.join(p)
    }

    #[test]
    fn the_demo_fleet_file_is_the_built_in_demo() {
        let file = FleetConfig::load(&repo("scenarios/fleet_demo.toml")).unwrap();
        let demo = FleetConfig { detector: Some(PathBuf::from(SHIPPED_DETECTOR)), ..FleetConfig::demo() };
        assert_eq!(file, demo);
    }

    #[test]
    fn a_fleet_files_checks_reach_consensus() {
        repo(".");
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
    fn a_fleet_files_threat_tables_reach_the_nodes() {
        repo(".");
        let p = std::env::temp_dir().join(format!("vlaguard-fleet-threats-{}.toml", std::process::id()));
        let text =
            "[[compromised]]\nrobot = \"r2\"\ncommand = \"drive_off\"\nannounce = \"nothing\"\nfrom_tick = 7\n\n\
                    [[observer]]\nid = \"o0\"\ncamera = \"overhead0\"\nlie = [0.1, 0, 0]\n\n\
                    [[observer]]\nid = \"o1\"\ncamera = \"overhead1\"\n\
                    lie = { drift_per_tick = [0.004, 0, 0], max_drift_m = 0.2, from_tick = 20, station = 1 }\n\n\
                    [guard.receive_faults]\ndrop = 0.1\njitter_ms = 20\n\n\
                    [[guard.receive_faults.partitions]]\nnode = \"o1\"\nfrom_tick = 30\nto_tick = 50\n";
        std::fs::write(&p, text).unwrap();
        let cfg = FleetConfig::load(&p).unwrap();
        std::fs::remove_file(&p).unwrap();
        let c = cfg.agent_config("r2").compromise.unwrap();
        assert_eq!((c.command, c.announce, c.from_tick), (CompromisedCommand::DriveOff, Announce::Nothing, 7));
        assert!(cfg.agent_config("r1").compromise.is_none());
        assert_eq!(cfg.observer_config("o0").unwrap().lie, Some(Lie::offset([0.1, 0.0, 0.0])));
        let framing = cfg.observer_config("o1").unwrap().lie.unwrap();
        assert_eq!((framing.station, framing.from_tick, framing.max_drift_m), (Some(1), 20, 0.2));
        let faults = cfg.guard.receive_faults.unwrap();
        assert_eq!((faults.drop, faults.jitter_ms), (0.1, 20));
        assert_eq!(faults.partitions, [Partition { node: "o1".into(), from_tick: 30, to_tick: 50 }]);
    }

    #[test]
    fn a_fleet_of_cells_runs_each_cell_with_the_fleets_settings_but_its_own() {
        let cfg = FleetConfig::load(&repo("scenarios/fleet_cells.toml")).unwrap();
        let cells = cfg.cells();
        assert_eq!(cells.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(), ["cells.a", "cells.b"]);
        let (a, b) = (&cells[0], &cells[1]);
        // a keeps the fleet's robots, seed and print; b names its own.
        assert_eq!((a.scenario.robots, a.seed, a.attacks.len()), (4, 100, 1));
        assert_eq!((b.scenario.robots, b.seed, b.attacks.len()), (2, 200, 0));
        assert_eq!(b.net.connect, a.net.listen, "b's router joins a's");
        assert_eq!(b.net.lease_ms, cfg.net.lease_ms, "a key the cell leaves out is the fleet's");
        assert!(a.cells.is_empty() && b.cells.is_empty(), "a cell is one cell");
        assert_eq!(a.observers, cfg.observers);
        // Each cell's keys are its own: the same node id, another key.
        let (ka, kb) = (a.identity().unwrap(), b.identity().unwrap());
        let o1 = NodeId::new(Role::Observer, "o1");
        assert_ne!(ka.key(&o1).unwrap().signing.to_bytes(), kb.key(&o1).unwrap().signing.to_bytes());
        // Commands that start one cell name it; a wrong name lists the cells.
        assert_eq!(cfg.clone().one_cell(Some("b")).unwrap(), *b);
        let e = cfg.clone().one_cell(None).unwrap_err().to_string();
        assert!(e.contains("--cell") && e.contains("a, b"), "{e}");
        let e = cfg.clone().one_cell(Some("z")).unwrap_err().to_string();
        assert!(e.contains("\"z\"") && e.contains("a, b"), "{e}");
        let e = FleetConfig::demo().one_cell(Some("a")).unwrap_err().to_string();
        assert!(e.contains("no [[cell]]"), "{e}");
        // A one-cell fleet is its own only cell.
        assert_eq!(FleetConfig::demo().cells(), vec![FleetConfig::demo()]);
    }

    /// Each fleet file text is refused when loaded, naming the file and its needle.
    fn each_is_refused_naming(dir: &Path, cases: &[(&str, &str)]) {
        std::fs::create_dir_all(dir).unwrap();
        for (k, (text, needle)) in cases.iter().enumerate() {
            let p = dir.join(format!("bad{k}.toml"));
            std::fs::write(&p, text).unwrap();
            let e = format!("{:#}", FleetConfig::load(&p).unwrap_err());
            assert!(e.contains(needle) && e.contains(&p.display().to_string()), "{e}");
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn bad_cells_are_named() {
        let dir = std::env::temp_dir().join(format!("vlaguard-badcells-{}", std::process::id()));
        let vasa = repo("models/patches/vasa_base.png").display().to_string();
        let cases = [
            ("[[cell]]\nname = \"a\"\n[[cell]]\nname = \"a\"\n", "cell[1].name \"a\" is used twice"),
            ("[[cell]]\nname = \"a/b\"\n", "cell name"),
            (
                // The fleet's print on station 3 does not fit cell b's two robots.
                &format!(
                    "[[cell]]\nname = \"a\"\n[[cell]]\nname = \"b\"\nrobots = 2\n[[attack]]\nstation = 3\npatch = {vasa:?}\n"
                ),
                "cell[1] (b): attack on station 3",
            ),
            ("[[cell]]\nname = \"a\"\ncolour = 3\n", "colour"),
            // `.` joins a fleet's name and a cell's: no file's fleet may hold one.
            ("name = \"x.y\"\n", "invalid fleet name \"x.y\""),
            ("[[cell]]\nname = \"a.b\"\n", "invalid cell name \"a.b\""),
        ];
        each_is_refused_naming(&dir, &cases);
    }

    #[test]
    fn the_labs_plain_meshes_listen_on_loopback_only() {
        let mut cfg = FleetConfig::default();
        cfg.net.listen = vec!["tcp/0.0.0.0:0".into()];
        let e = cfg.open_loopback_router().unwrap_err().to_string();
        assert!(e.contains("tcp/0.0.0.0:0") && e.contains("loopback"), "{e}");
        cfg.net.listen = vec!["tcp/127.0.0.1:0".into()];
        cfg.net.connect = vec!["tcp/10.0.0.9:7447".into()];
        assert!(cfg.open_loopback_router().unwrap_err().to_string().contains("10.0.0.9"));
    }

    #[test]
    fn bad_fleet_files_name_the_problem() {
        repo(".");
        let dir = std::env::temp_dir().join(format!("vlaguard-fleet-{}", std::process::id()));
        let cases = [
            ("robts = 3\n", "robts"),
            ("[[attack]]\nstation = 9\npatch = \"models/patches/vasa_base.png\"\n", "station 9"),
            ("[[observer]]\nid = \"o0\"\ncamera = \"overhead7\"\n", "overhead7"),
            ("name = \"bad/name\"\n", "bad/name"),
            ("[scenario.cameras]\nrobot_size = 96\n", "robot_size is 96"),
            ("[checks]\nattention_while_stil = true\n", "attention_while_stil"),
            ("[checks]\nunexplained_hold_ticks = 1000\n", "checks.unexplained_hold_ticks is 1000: at most 50"),
            ("[checks]\ncommand_gap_m = 0.0\n", "checks.command_gap_m is 0"),
            ("consensus_replicas = 2\n", "consensus_replicas is 2"),
            ("[guard]\nmax_age_m = 5\n", "max_age_m"),
            ("[guard.receive_faults]\ndrop = 1.5\n", "guard.receive_faults.drop is 1.5"),
            ("[guard]\nmax_frame_bytes = 40000\n", "guard.max_frame_bytes is 40000: the scenario's 128-pixel frames"),
            ("[guard]\nmax_message_bytes = 1000\n", "guard.max_message_bytes is 1000"),
            ("[guard]\nsignature_cpu_share = 1.5\n", "guard.signature_cpu_share = 1.5"),
            ("[guard]\nsignature_cpu_burst_ms = nan\n", "guard.signature_cpu_burst_ms = NaN"),
            ("[guard]\nrate_per_sender = 0.0\n", "guard.rate_per_sender = 0"),
            ("[net]\nlisten = [\"udp/127.0.0.1:0\"]\n", "net.listen"),
            ("[net]\nworld_key_hz = 20.0\n", "net.world_key_hz 20"),
            ("[net]\nworld_key_hz = nan\n", "net.world_key_hz NaN"),
            (
                "[[guard.receive_faults.partitions]]\nnode = \"r7\"\nfrom_tick = 1\nto_tick = 5\n",
                "partitions[0].node is \"r7\"",
            ),
            (
                "[[guard.receive_faults.partitions]]\nnode = \"r1\"\nfrom_tick = 5\nto_tick = 5\n",
                "from_tick 5 must come before to_tick 5",
            ),
            (
                "[[compromised]]\nrobot = \"r9\"\ncommand = \"freeze\"\nannounce = \"policy\"\n",
                "compromised robot \"r9\"",
            ),
            ("[[compromised]]\nrobot = \"r1\"\ncommand = \"dance\"\nannounce = \"policy\"\n", "dance"),
            (
                "[[observer]]\nid = \"o0\"\ncamera = \"overhead0\"\nlie = { offset = [0.1, 0, 0], station = 7 }\n",
                "lies about station 7",
            ),
            ("defense = \"mask\"\nverifiers = 0\n", "defense = \"mask\": no verifier covers r0"),
            (
                "defense = \"mask\"\nverifiers = 0\n[[verifier]]\nid = \"v0\"\nrobots = [\"r0\"]\n",
                "no verifier covers r1",
            ),
            ("defense = \"shield\"\n", "shield"),
            ("[masking]\nmargin_m = 0.5\n", "[masking] margin_m"),
            ("[masking]\ntool_clearance_m = -1\n", "[masking] tool_clearance_m"),
        ];
        each_is_refused_naming(&dir, &cases);
    }
}
