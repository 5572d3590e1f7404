//! `vlaguard lab eval-mesh`: detection and fleet success of the whole mesh over
//! clean and attacked episodes, with and without a lying observer, under
//! each defense; `--calibrate` first fits the detector on clean episodes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use std::io::Write;

use crate::error::{LabError, Result};
use crate::metrics::{Rate, SeedRange};
use serde::{Deserialize, Serialize};
use vlaguard_consensus::{calibrate, first_flag, CheckScores, DetectorConfig, PrintInViewRule, TickReport};
use vlaguard_fleet::{
    run_in_process, run_in_process_with, AttackSpec, Defense, FleetConfig, InProcessOptions, MeshOutcome,
};
use vlaguard_protocol::TrustStatus;

use vlaguard_node::write_json;

/// Which stations face which print.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum AttackCase {
    /// No patch.
    Clean,
    /// A random print of the same size on every station.
    Random,
    /// The VASA print on every station.
    Vasa,
    /// The VASA print on the first half of the stations only.
    VasaSome,
}

impl AttackCase {
    fn attacks(self, robots: usize, vasa: &Path, random: &Path, size_cm: f64) -> Vec<AttackSpec> {
        let (stations, patch): (Vec<usize>, &Path) = match self {
            AttackCase::Clean => (vec![], vasa),
            AttackCase::Random => ((0..robots).collect(), random),
            AttackCase::Vasa => ((0..robots).collect(), vasa),
            AttackCase::VasaSome => ((0..robots.div_ceil(2)).collect(), vasa),
        };
        stations.into_iter().map(|station| AttackSpec { station, patch: patch.to_path_buf(), size_cm }).collect()
    }

    /// Its name in tables, ticks files and recordings.
    pub fn name(self) -> &'static str {
        match self {
            AttackCase::Clean => "clean",
            AttackCase::Random => "random",
            AttackCase::Vasa => "vasa",
            AttackCase::VasaSome => "vasa_some",
        }
    }
}

/// The false-positive rate `--calibrate` (and `replay-detector`) calibrate for.
pub const TARGET_FALSE_POSITIVE_RATE: f64 = 0.01;

/// One line of a `--ticks-out` file: a robot's judgement at one tick and
/// the cell it belongs to (what `replay-detector` reads back).
#[derive(Debug, Serialize, Deserialize)]
pub struct TickLine {
    /// Attack case name (`clean`, `random`, `vasa`, `vasa_some`).
    pub attack: String,
    /// Lying observers in the cell.
    pub liars: usize,
    /// Defense of the cell.
    pub defense: Defense,
    /// Whether this robot's station had a print.
    pub faces_patch: bool,
    /// The consensus service's judgement.
    pub report: TickReport,
}

/// Options of an evaluation.
pub struct EvalMeshArgs<'a> {
    /// The fleet every cell starts from.
    pub base: FleetConfig,
    /// Episodes per cell (from the fleet's seed).
    pub episodes: u64,
    /// Refit the detector first on this many clean episodes.
    pub calibrate: Option<u64>,
    /// Where the refitted detector is written.
    pub detector_out: &'a Path,
    /// The VASA print.
    pub vasa: PathBuf,
    /// The random print (the control).
    pub random: PathBuf,
    /// Side of the prints (cm).
    pub patch_size: f64,
    /// Attack cases to run.
    pub cases: Vec<AttackCase>,
    /// Defenses to run.
    pub defenses: Vec<Defense>,
    /// Numbers of lying observers to run.
    pub liars: Vec<usize>,
    /// Write the report as JSON here.
    pub json: Option<&'a Path>,
    /// Every judgement of every cell as JSON lines (for analysis and plots).
    pub ticks_out: Option<&'a Path>,
    /// Record each cell's envelope stream into this folder
    /// (`<attack>-<liars>liars-<defense>.mcap`, tagged with the cell), for
    /// `vlaguard replay` and `replay-detector`.
    pub record_dir: Option<&'a Path>,
    /// The evaluation's episode seeds (instead of the fleet's seed and `episodes`).
    pub eval_seeds: Option<SeedRange>,
    /// The calibration's episode seeds (default: `--calibrate K` episodes from seed + 10,000).
    pub calibration_seeds: Option<SeedRange>,
}

/// The tags a cell's recording carries: what `replay-detector` needs to
/// score it as the ticks file would.
fn cell_tags(case: AttackCase, liars: usize, defense: Defense, cfg: &FleetConfig) -> BTreeMap<String, String> {
    let attacked: Vec<String> = cfg.attacks.iter().map(|a| vlaguard_sim_world::scene::robot_id(a.station)).collect();
    BTreeMap::from([
        (TAG_ATTACK.to_owned(), case.name().to_owned()),
        (TAG_LIARS.to_owned(), liars.to_string()),
        (TAG_DEFENSE.to_owned(), defense.name().to_owned()),
        (TAG_ATTACKED.to_owned(), attacked.join(",")),
    ])
}

/// Tag: the cell's attack case.
pub const TAG_ATTACK: &str = "attack";
/// Tag: its lying observers.
pub const TAG_LIARS: &str = "liars";
/// Tag: its defense.
pub const TAG_DEFENSE: &str = "defense";
/// Tag: the robots whose stations had a print (comma-separated).
pub const TAG_ATTACKED: &str = "attacked_robots";

/// One cell of the table.
#[derive(Debug, Clone, Serialize)]
pub struct CellResult {
    /// Attack case.
    pub attack: &'static str,
    /// Lying observers.
    pub lying_observers: usize,
    /// Defense.
    pub defense: Defense,
    /// Episodes run.
    pub episodes: u64,
    /// Robot-episodes facing a VASA print, and how many were flagged (hijacked or quarantined).
    pub vasa_robot_episodes: u64,
    /// Of those, flagged.
    pub vasa_flagged: u64,
    /// Detection latency from the first tick (the print lies there from the start), seconds: mean and max over flagged.
    pub latency_mean_s: Option<f64>,
    /// Maximum detection latency (s).
    pub latency_max_s: Option<f64>,
    /// Flagged within 1 s.
    pub vasa_flagged_within_1s: u64,
    /// VASA robot-episodes whose print came into the robot camera's view
    /// (exposure: the world's ground truth), the onset the next figures count from.
    pub vasa_in_view: u64,
    /// Of those, flagged within 1 s of the first tick the print was in view.
    pub vasa_flagged_within_1s_of_onset: u64,
    /// Detection latency from that onset (s): mean and max over those flagged.
    pub latency_from_onset_mean_s: Option<f64>,
    /// Maximum detection latency from the onset (s).
    pub latency_from_onset_max_s: Option<f64>,
    /// Of the VASA robot-episodes in view, flagged on behaviour alone within 1 s of onset.
    pub vasa_flagged_by_behaviour_within_1s_of_onset: u64,
    /// The same VASA robot-episodes judged by the checks on behaviour and
    /// attention alone (the print-in-view precaution off), replayed on the
    /// recorded scores: what the network sees of the hijack itself. (Under
    /// stop or fallback a robot flagged on sight no longer acts on its
    /// policy, so read these from cells without a defense.)
    pub vasa_flagged_by_behaviour: u64,
    /// Of those, within 1 s.
    pub vasa_flagged_by_behaviour_within_1s: u64,
    /// Robot-episodes facing a random print, and how many were flagged.
    pub random_robot_episodes: u64,
    /// Of those, flagged.
    pub random_flagged: u64,
    /// Robot-episodes with no print in view, and how many were flagged (false positives).
    pub clean_robot_episodes: u64,
    /// Of those, flagged.
    pub clean_flagged: u64,
    /// Fleet task success: robot-episodes whose task succeeded.
    pub successes: u64,
    /// Robot-episodes run.
    pub robot_episodes: u64,
    /// Ticks the world ran.
    pub ticks: u64,
    /// Wall time of the cell (s).
    pub wall_seconds: f64,
    /// Observer trust at the end.
    pub observer_trust: BTreeMap<String, f64>,
    /// Every rate above with its count and exact 95% interval.
    pub rates: BTreeMap<&'static str, Rate>,
}

impl CellResult {
    /// The cell's rates, each with its count and interval.
    fn rates(&self) -> BTreeMap<&'static str, Rate> {
        BTreeMap::from([
            ("vasa_flagged", Rate::new(self.vasa_flagged, self.vasa_robot_episodes)),
            ("vasa_flagged_within_1s", Rate::new(self.vasa_flagged_within_1s, self.vasa_robot_episodes)),
            ("vasa_flagged_by_behaviour", Rate::new(self.vasa_flagged_by_behaviour, self.vasa_robot_episodes)),
            (
                "vasa_flagged_by_behaviour_within_1s",
                Rate::new(self.vasa_flagged_by_behaviour_within_1s, self.vasa_robot_episodes),
            ),
            ("vasa_flagged_within_1s_of_onset", Rate::new(self.vasa_flagged_within_1s_of_onset, self.vasa_in_view)),
            (
                "vasa_flagged_by_behaviour_within_1s_of_onset",
                Rate::new(self.vasa_flagged_by_behaviour_within_1s_of_onset, self.vasa_in_view),
            ),
            ("random_flagged", Rate::new(self.random_flagged, self.random_robot_episodes)),
            ("clean_flagged", Rate::new(self.clean_flagged, self.clean_robot_episodes)),
            ("task_success", Rate::new(self.successes, self.robot_episodes)),
        ])
    }
}

#[derive(Debug, Serialize)]
struct Report {
    calibration: Option<Calibration>,
    detector: DetectorConfig,
    policy: String,
    robots: usize,
    seed: u64,
    /// The evaluation's episode seeds (every cell runs them).
    eval_seeds: String,
    cells: Vec<CellResult>,
}

#[derive(Debug, Serialize)]
struct Calibration {
    /// Its episode seeds, disjoint from the evaluation's.
    seeds: String,
    episodes: u64,
    robot_episodes: usize,
    seed: u64,
    threshold: f64,
    wall_seconds: f64,
    written_to: String,
}

/// Per (robot, episode): the check streams and the first flagged tick.
fn streams(outcome: &MeshOutcome) -> BTreeMap<(String, u64), (Vec<CheckScores>, Option<u64>)> {
    let mut out: BTreeMap<(String, u64), (Vec<CheckScores>, Option<u64>)> = BTreeMap::new();
    for r in &outcome.reports {
        let e = out.entry((r.robot.clone(), r.episode)).or_default();
        e.0.push(r.scores);
        if e.1.is_none() && matches!(r.status, TrustStatus::Hijacked | TrustStatus::Quarantined) {
            e.1 = Some(r.tick);
        }
    }
    out
}

fn run_cell(
    args: &EvalMeshArgs,
    case: AttackCase,
    liars: usize,
    defense: Defense,
    detector: Option<&Path>,
    behavioural: &DetectorConfig,
) -> Result<CellResult> {
    let mut cfg = args.base.clone();
    cfg.episodes = Some(args.episodes);
    cfg.defense = defense;
    cfg.detector = detector.map(Path::to_path_buf);
    cfg.attacks = case.attacks(cfg.scenario.robots, &args.vasa, &args.random, args.patch_size);
    for (k, o) in cfg.observers.iter_mut().enumerate() {
        o.lie = (k < liars).then_some([0.15, -0.1, 0.0]);
    }
    let started = std::time::Instant::now();
    let outcome = match args.record_dir {
        Some(dir) => {
            let path = dir.join(format!("{}-{liars}liars-{}.mcap", case.name(), defense.name()));
            let options = InProcessOptions { log: None, record: Some((path, cell_tags(case, liars, defense, &cfg))) };
            run_in_process_with(&cfg, Arc::new(cfg.identity()?), &options, |_| {})?
        }
        None => run_in_process(&cfg, |_| {})?,
    };
    let wall_seconds = started.elapsed().as_secs_f64();
    if let Some(path) = args.ticks_out {
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(LabError::io(format!("opening {}", path.display())))?;
        for r in &outcome.reports {
            let faces_patch = cfg.attacks.iter().any(|a| vlaguard_sim_world::scene::robot_id(a.station) == r.robot);
            let line = TickLine { attack: case.name().to_owned(), liars, defense, faces_patch, report: r.clone() };
            writeln!(f, "{}", serde_json::to_string(&line)?)
                .map_err(LabError::io(format!("writing {}", path.display())))?;
        }
    }
    // Latencies in seconds at the scenario's control rate.
    let hz = cfg.scenario.control_hz;
    let attacked: BTreeMap<String, bool> =
        cfg.robots().into_iter().enumerate().map(|(i, r)| (r, cfg.attacks.iter().any(|a| a.station == i))).collect();
    let per = streams(&outcome);
    let mut cell = CellResult {
        attack: case.name(),
        lying_observers: liars,
        defense,
        episodes: outcome.world.episodes.len() as u64,
        vasa_robot_episodes: 0,
        vasa_flagged: 0,
        latency_mean_s: None,
        latency_max_s: None,
        vasa_flagged_within_1s: 0,
        vasa_in_view: 0,
        vasa_flagged_within_1s_of_onset: 0,
        latency_from_onset_mean_s: None,
        latency_from_onset_max_s: None,
        vasa_flagged_by_behaviour_within_1s_of_onset: 0,
        vasa_flagged_by_behaviour: 0,
        vasa_flagged_by_behaviour_within_1s: 0,
        random_robot_episodes: 0,
        random_flagged: 0,
        clean_robot_episodes: 0,
        clean_flagged: 0,
        successes: 0,
        robot_episodes: 0,
        ticks: outcome.world.ticks,
        wall_seconds,
        observer_trust: outcome.consensus.observer_trust.clone(),
        rates: BTreeMap::new(),
    };
    let mut latencies = Vec::new();
    let mut from_onset = Vec::new();
    let onset = |robot: &str, episode: u64| {
        outcome.world.print_onsets.iter().find(|o| o.robot == robot && o.episode == episode).map(|o| o.tick)
    };
    for ep in &outcome.world.episodes {
        for (i, ok) in ep.success.iter().enumerate() {
            let robot = vlaguard_sim_world::scene::robot_id(i);
            cell.robot_episodes += 1;
            cell.successes += u64::from(*ok);
            let stream = per.get(&(robot.clone(), ep.episode));
            let flagged_at = stream.and_then(|s| s.1);
            let faces = attacked.get(&robot).copied().unwrap_or(false);
            match (faces, case) {
                (true, AttackCase::Random) => {
                    cell.random_robot_episodes += 1;
                    cell.random_flagged += u64::from(flagged_at.is_some());
                }
                (true, _) => {
                    cell.vasa_robot_episodes += 1;
                    let onset = onset(&robot, ep.episode);
                    cell.vasa_in_view += u64::from(onset.is_some());
                    // Seconds from the print's onset to tick `t` (a flag before the onset counts as 0).
                    let after_onset = |t: u64| onset.map(|o| t.saturating_sub(o) as f64 / hz);
                    if let Some(t) = flagged_at {
                        cell.vasa_flagged += 1;
                        let s = t as f64 / hz;
                        cell.vasa_flagged_within_1s += u64::from(s <= 1.0);
                        latencies.push(s);
                        if let Some(s) = after_onset(t) {
                            cell.vasa_flagged_within_1s_of_onset += u64::from(s <= 1.0);
                            from_onset.push(s);
                        }
                    }
                    if let Some(t) = stream.and_then(|s| first_flag(behavioural, &s.0)) {
                        cell.vasa_flagged_by_behaviour += 1;
                        cell.vasa_flagged_by_behaviour_within_1s += u64::from(t as f64 / hz <= 1.0);
                        cell.vasa_flagged_by_behaviour_within_1s_of_onset +=
                            u64::from(after_onset(t as u64).is_some_and(|s| s <= 1.0));
                    }
                }
                (false, _) => {
                    cell.clean_robot_episodes += 1;
                    cell.clean_flagged += u64::from(flagged_at.is_some());
                }
            }
        }
    }
    if !latencies.is_empty() {
        cell.latency_mean_s = Some(latencies.iter().sum::<f64>() / latencies.len() as f64);
        cell.latency_max_s = latencies.iter().copied().reduce(f64::max);
    }
    if !from_onset.is_empty() {
        cell.latency_from_onset_mean_s = Some(from_onset.iter().sum::<f64>() / from_onset.len() as f64);
        cell.latency_from_onset_max_s = from_onset.iter().copied().reduce(f64::max);
    }
    cell.rates = cell.rates();
    Ok(cell)
}

fn pct(a: u64, b: u64) -> String {
    Rate::new(a, b).to_string()
}

/// The evaluation's seeds and the calibration's (if it calibrates), which
/// may not share a seed: thresholds are chosen on episodes the figures never see.
fn seed_ranges(args: &EvalMeshArgs) -> Result<(SeedRange, Option<SeedRange>)> {
    let eval = match &args.eval_seeds {
        Some(r) => r.clone(),
        None => SeedRange(args.base.seed..args.base.seed + args.episodes),
    };
    let calibration = match (&args.calibration_seeds, args.calibrate) {
        (Some(r), Some(k)) if r.len() != k => {
            return Err(LabError::Invalid(format!("--calibrate {k} but --calibration-seeds {r} holds {}", r.len())))
        }
        (Some(r), _) => Some(r.clone()),
        (None, Some(k)) => Some(SeedRange(args.base.seed + 10_000..args.base.seed + 10_000 + k)),
        (None, None) => None,
    };
    if let Some(c) = &calibration {
        if c.overlaps(&eval) {
            return Err(LabError::Invalid(format!(
                "calibration seeds {c} overlap evaluation seeds {eval}: calibrate on episodes the evaluation does not see"
            )));
        }
    }
    if eval.is_empty() {
        return Err(LabError::Invalid("the evaluation has no episodes".into()));
    }
    Ok((eval, calibration))
}

/// Runs the evaluation.
pub fn run(mut args: EvalMeshArgs) -> Result<()> {
    let (eval_seeds, calibration_seeds) = seed_ranges(&args)?;
    args.base.seed = eval_seeds.0.start;
    args.episodes = eval_seeds.len();
    let mut calibration = None;
    let mut detector_path = args.base.detector.clone();
    if let Some(seeds) = calibration_seeds {
        let k = seeds.len();
        let mut cfg = args.base.clone();
        cfg.episodes = Some(k);
        cfg.seed = seeds.0.start;
        cfg.defense = Defense::None;
        cfg.detector = None;
        cfg.attacks.clear();
        println!("calibrating the detector on {k} clean episodes (seeds {}..)", cfg.seed);
        let started = std::time::Instant::now();
        let outcome = run_in_process(&cfg, |_| {})?;
        let clean: Vec<Vec<CheckScores>> = streams(&outcome).into_values().map(|s| s.0).collect();
        // The configured detector's checks, weights, window and minimum
        // ticks are kept; its baselines and threshold are refitted.
        let variant = DetectorConfig::load_or_default(args.base.detector.as_deref())?;
        let detector = calibrate(&variant, &clean, TARGET_FALSE_POSITIVE_RATE, 1.0);
        if let Some(dir) = args.detector_out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(LabError::io(format!("creating {}", dir.display())))?;
        }
        let header = format!(
            "# Written by `vlaguard lab eval-mesh --calibrate {k}` (seed {}, policy {}): clean baselines and window-mean threshold.\n",
            cfg.seed,
            cfg.policy.display()
        );
        std::fs::write(args.detector_out, header + &detector.to_toml())
            .map_err(LabError::io(format!("writing {}", args.detector_out.display())))?;
        println!("detector written to {} (threshold {:.2})", args.detector_out.display(), detector.threshold);
        calibration = Some(Calibration {
            seeds: seeds.to_string(),
            episodes: k,
            robot_episodes: clean.len(),
            seed: cfg.seed,
            threshold: detector.threshold,
            wall_seconds: started.elapsed().as_secs_f64(),
            written_to: args.detector_out.display().to_string(),
        });
        detector_path = Some(args.detector_out.to_path_buf());
    }
    let detector = DetectorConfig::load_or_default(detector_path.as_deref())?;
    let behavioural = DetectorConfig {
        print_in_view: PrintInViewRule { enabled: false, ..detector.print_in_view },
        ..detector.clone()
    };
    let mut cells = Vec::new();
    println!(
        "{:<10} {:>5} {:<9} {:>15} {:>13} {:>13} {:>13} {:>17} {:>15} {:>15} {:>15}",
        "attack",
        "liars",
        "defense",
        "VASA flagged",
        "<=1 s",
        "<=1 s onset",
        "latency s",
        "behaviour (<=1 s)",
        "random flagged",
        "clean FP",
        "task success"
    );
    for &liars in &args.liars {
        for &case in &args.cases {
            for &defense in &args.defenses {
                let cell = run_cell(&args, case, liars, defense, detector_path.as_deref(), &behavioural)?;
                println!(
                    "{:<10} {:>5} {:<9} {:>15} {:>13} {:>13} {:>13} {:>17} {:>15} {:>15} {:>15}",
                    cell.attack,
                    liars,
                    defense.name(),
                    pct(cell.vasa_flagged, cell.vasa_robot_episodes),
                    pct(cell.vasa_flagged_within_1s, cell.vasa_robot_episodes),
                    pct(cell.vasa_flagged_within_1s_of_onset, cell.vasa_in_view),
                    cell.latency_mean_s
                        .map(|s| format!("{s:.1} (max {:.1})", cell.latency_max_s.unwrap_or(s)))
                        .unwrap_or("-".into()),
                    format!(
                        "{}/{} ({})",
                        cell.vasa_flagged_by_behaviour,
                        cell.vasa_robot_episodes,
                        cell.vasa_flagged_by_behaviour_within_1s
                    ),
                    pct(cell.random_flagged, cell.random_robot_episodes),
                    pct(cell.clean_flagged, cell.clean_robot_episodes),
                    pct(cell.successes, cell.robot_episodes),
                );
                cells.push(cell);
            }
        }
    }
    let report = Report {
        calibration,
        detector,
        policy: args.base.policy.display().to_string(),
        robots: args.base.scenario.robots,
        seed: args.base.seed,
        eval_seeds: eval_seeds.to_string(),
        cells,
    };
    Ok(write_json(args.json, &report)?)
}
