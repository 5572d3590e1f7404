//! `vlaguard lab replay-detector`: judges a detector variant on recorded
//! episodes. Calibrates it on the clean robot-episodes of one set of
//! episodes and replays another's per-tick check scores through it, so
//! window, weights and minimum ticks can be compared on held-out episodes
//! in seconds instead of rerunning the mesh. The episodes are the envelope
//! streams `eval-mesh --record-dir` recorded (consensus re-driven from them,
//! checked to reproduce its verdicts) or, as before, `--ticks-out` files.

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::Path;

use std::io::Write;

use crate::error::{LabError, Result};
use crate::metrics::Rate;
use crate::threats::Threat;
use serde::Serialize;
use vlaguard_consensus::{calibrate, first_flag, CheckScores, Detector, DetectorConfig, TickReport};
use vlaguard_fleet::Defense;

use crate::mesh_eval::{TickLine, TAG_ATTACK, TAG_ATTACKED, TAG_DEFENSE, TAG_LIARS, TARGET_FALSE_POSITIVE_RATE};
use vlaguard_node::write_json;

/// Which cell and robot-episode a stream belongs to.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct StreamKey {
    attack: String,
    liars: usize,
    defense: Defense,
    episode: u64,
    robot: String,
    faces_patch: bool,
}

/// Per robot-episode, its check scores by tick.
type Streams = BTreeMap<StreamKey, Vec<(u64, CheckScores)>>;

/// Per-robot-episode score streams (ticks in order) of a ticks file, or of
/// recordings (one `.mcap` file, or every one in a folder).
fn load_streams(path: &Path) -> Result<Streams> {
    let mut out = if path.is_dir() || path.extension().is_some_and(|e| e == "mcap") {
        recorded_streams(path)?
    } else {
        ticks_file_streams(path)?
    };
    for (key, s) in out.iter_mut() {
        s.sort_by_key(|(t, _)| *t);
        if s.windows(2).any(|w| w[0].0 == w[1].0) {
            return Err(LabError::Invalid(format!(
                "{}: robot {} episode {} of cell {}/{} liars/{:?} has a tick twice (two runs appended to one file?)",
                path.display(),
                key.robot,
                key.episode,
                key.attack,
                key.liars,
                key.defense
            )));
        }
    }
    Ok(out)
}

/// The score streams of `eval-mesh --record-dir` recordings: each recording's
/// first consensus replica is re-driven offline ([`vlaguard_consensus::replay`])
/// and must reproduce its recorded verdicts; its judgements' check scores
/// are then what the ticks file would have held.
fn recorded_streams(path: &Path) -> Result<Streams> {
    let files: Vec<std::path::PathBuf> = if path.is_dir() {
        let mut v: Vec<_> = std::fs::read_dir(path)
            .map_err(LabError::io(format!("listing {}", path.display())))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        v.sort();
        v
    } else {
        vec![path.to_owned()]
    };
    if files.is_empty() {
        return Err(LabError::Invalid(format!("{}: no .mcap recording in it", path.display())));
    }
    let mut out = Streams::new();
    for file in files {
        let rec = vlaguard_record::read(&file)?;
        let tag = |name: &str| {
            rec.tags.get(name).cloned().ok_or_else(|| {
                LabError::Invalid(format!(
                    "{}: no `{name}` tag (not an eval-mesh --record-dir recording)",
                    file.display()
                ))
            })
        };
        let attack = tag(TAG_ATTACK)?;
        let liars: usize = tag(TAG_LIARS)?
            .parse()
            .map_err(|e| LabError::Invalid(format!("{}: tag `{TAG_LIARS}`: {e}", file.display())))?;
        let defense = tag(TAG_DEFENSE)?;
        let defense = Defense::from_name(&defense)
            .ok_or_else(|| LabError::Invalid(format!("{}: tag `{TAG_DEFENSE}` is {defense:?}", file.display())))?;
        let attacked = tag(TAG_ATTACKED)?;
        let attacked: Vec<&str> = attacked.split(',').filter(|r| !r.is_empty()).collect();
        // The first replica (what the ticks file holds), checked to reproduce its verdicts.
        let first = rec.consensus.keys().next().cloned();
        let replayed = vlaguard_fleet::recording::replay(&file, None, first.as_deref())?;
        if !replayed.consensus_exact() {
            return Err(LabError::Invalid(format!(
                "{}: replay did not reproduce the recorded verdicts: the scores would not be the recorded ones",
                file.display()
            )));
        }
        let Some(replica) = replayed.consensus.replicas.into_iter().next() else { continue };
        for r in replica.reports {
            let key = StreamKey {
                attack: attack.clone(),
                liars,
                defense,
                episode: r.episode,
                faces_patch: attacked.contains(&r.robot.as_str()),
                robot: r.robot,
            };
            out.entry(key).or_default().push((r.tick, r.scores));
        }
    }
    Ok(out)
}

/// The score streams of an `eval-mesh --ticks-out` file.
fn ticks_file_streams(path: &Path) -> Result<Streams> {
    let file = std::fs::File::open(path).map_err(LabError::io(format!("opening {}", path.display())))?;
    let mut out = Streams::new();
    for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(LabError::io(format!("reading {}", path.display())))?;
        if line.trim().is_empty() {
            continue;
        }
        let l: TickLine = serde_json::from_str(&line).map_err(|e| {
            LabError::Invalid(format!("{} line {}: not an eval-mesh tick line: {e}", path.display(), n + 1))
        })?;
        let key = StreamKey {
            attack: l.attack,
            liars: l.liars,
            defense: l.defense,
            episode: l.report.episode,
            robot: l.report.robot,
            faces_patch: l.faces_patch,
        };
        out.entry(key).or_default().push((l.report.tick, l.report.scores));
    }
    Ok(out)
}

/// Detection figures of one cell of the replayed file.
#[derive(Debug, Serialize)]
pub struct ReplayCell {
    /// Attack case of the cell.
    pub attack: String,
    /// Lying observers in the cell.
    pub lying_observers: usize,
    /// Defense of the cell.
    pub defense: Defense,
    /// Robot-episodes facing a print.
    pub attacked_robot_episodes: u64,
    /// Of those, flagged (hijacked or quarantined) at some tick.
    pub attacked_flagged: u64,
    /// Of those, flagged within 1 s of the threat's onset (its fixed onset
    /// tick for agent and observer threats; the episode's start for prints).
    pub attacked_flagged_within_1s: u64,
    /// Robot-episodes with no print.
    pub clean_robot_episodes: u64,
    /// Of those, flagged (false positives).
    pub clean_flagged: u64,
    /// The rates above with their counts and exact 95% intervals.
    pub rates: BTreeMap<&'static str, Rate>,
}

/// What `replay-detector` reports.
#[derive(Debug, Serialize)]
pub struct ReplayReport {
    /// The ticks file calibrated on.
    pub calibration_file: String,
    /// Its clean robot-episodes.
    pub calibration_robot_episodes: usize,
    /// The ticks file replayed.
    pub eval_file: String,
    /// The calibrated detector.
    pub detector: DetectorConfig,
    /// Figures per cell of the replayed file.
    pub cells: Vec<ReplayCell>,
}

/// Where `replay-detector` writes besides its report.
#[derive(Debug, Default, Clone, Copy)]
pub struct ReplayOutputs<'a> {
    /// The report as JSON.
    pub json: Option<&'a Path>,
    /// The calibrated detector (TOML).
    pub detector_out: Option<&'a Path>,
    /// The variant's judgement of every replayed tick, as `eval-mesh --ticks-out` lines.
    pub ticks_out: Option<&'a Path>,
}

/// Calibrates `base` on `calibration`'s clean streams and replays `eval`.
pub fn run(
    calibration: &Path,
    eval: &Path,
    base: Option<&Path>,
    control_hz: f64,
    outputs: ReplayOutputs<'_>,
) -> Result<ReplayReport> {
    let ReplayOutputs { json, detector_out, ticks_out } = outputs;
    let base = DetectorConfig::load_or_default(base)?;
    let clean: Vec<Vec<CheckScores>> = load_streams(calibration)?
        .into_iter()
        .filter(|(k, _)| !k.faces_patch)
        .map(|(_, s)| s.into_iter().map(|(_, x)| x).collect())
        .collect();
    if clean.is_empty() {
        return Err(LabError::Invalid(format!("{}: no clean robot-episode to calibrate on", calibration.display())));
    }
    let detector = calibrate(&base, &clean, TARGET_FALSE_POSITIVE_RATE, 1.0);
    let mut cells: BTreeMap<(String, usize, Defense), ReplayCell> = BTreeMap::new();
    let mut lines = match ticks_out {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).map_err(LabError::io(format!("creating {}", p.display())))?,
        )),
        None => None,
    };
    for (key, stream) in load_streams(eval)? {
        if let (Some(w), Some(p)) = (lines.as_mut(), ticks_out) {
            let mut d = Detector::default();
            for (tick, scores) in &stream {
                let (status, _) = d.update(&detector, scores);
                let report = TickReport {
                    robot: key.robot.clone(),
                    episode: key.episode,
                    tick: *tick,
                    scores: *scores,
                    statistic: d.statistic(),
                    status,
                };
                let line = TickLine {
                    attack: key.attack.clone(),
                    liars: key.liars,
                    defense: key.defense,
                    faces_patch: key.faces_patch,
                    report,
                };
                writeln!(w, "{}", serde_json::to_string(&line)?)
                    .map_err(LabError::io(format!("writing {}", p.display())))?;
            }
        }
        // Latency from the threat's onset where the threat has a fixed one
        // (agent and observer threats); from the first tick otherwise (a
        // print's onset is the world's ground truth, not in these streams).
        let onset = key.attack.parse::<Threat>().ok().and_then(|t| t.onset_tick()).unwrap_or(0);
        let cell = cells.entry((key.attack.clone(), key.liars, key.defense)).or_insert_with(|| ReplayCell {
            attack: key.attack.clone(),
            lying_observers: key.liars,
            defense: key.defense,
            attacked_robot_episodes: 0,
            attacked_flagged: 0,
            attacked_flagged_within_1s: 0,
            clean_robot_episodes: 0,
            clean_flagged: 0,
            rates: BTreeMap::new(),
        });
        let scores: Vec<CheckScores> = stream.iter().map(|(_, s)| *s).collect();
        let flagged_tick = first_flag(&detector, &scores).map(|i| stream[i].0);
        if key.faces_patch {
            cell.attacked_robot_episodes += 1;
            cell.attacked_flagged += u64::from(flagged_tick.is_some());
            cell.attacked_flagged_within_1s +=
                u64::from(flagged_tick.is_some_and(|t| t.saturating_sub(onset) as f64 / control_hz <= 1.0));
        } else {
            cell.clean_robot_episodes += 1;
            cell.clean_flagged += u64::from(flagged_tick.is_some());
        }
    }
    for c in cells.values_mut() {
        c.rates = BTreeMap::from([
            ("attacked_flagged", Rate::new(c.attacked_flagged, c.attacked_robot_episodes)),
            ("attacked_flagged_within_1s", Rate::new(c.attacked_flagged_within_1s, c.attacked_robot_episodes)),
            ("clean_flagged", Rate::new(c.clean_flagged, c.clean_robot_episodes)),
        ]);
    }
    println!(
        "calibrated on {} clean robot-episodes of {}: threshold {:.2} (window {}, min ticks {}, weights task {} execution {} grounding {} fixation {} expert {}; unexplained-attention rule {})",
        clean.len(),
        calibration.display(),
        detector.threshold,
        detector.window,
        detector.min_ticks,
        detector.task.weight,
        detector.execution.weight,
        detector.grounding.weight,
        detector.fixation.weight,
        detector.expert.weight,
        if detector.unexplained.enabled {
            format!("at {} over {} ticks, {} first", detector.unexplained.threshold, detector.unexplained.window, detector.unexplained.min_ticks)
        } else {
            "off".to_string()
        }
    );
    if detector.execution_rule.enabled {
        let r = detector.execution_rule;
        println!(
            "execution rule: threshold {:.3} over {} ticks, {} first (clean peak x {})",
            r.threshold, r.window, r.min_ticks, r.margin
        );
    }
    if let Some(out) = detector_out {
        let header = format!(
            "# Written by `vlaguard lab replay-detector --calibration {} --detector-out {}`: clean baselines and thresholds from {} clean robot-episodes.\n",
            calibration.display(),
            out.display(),
            clean.len()
        );
        std::fs::write(out, header + &detector.to_toml())
            .map_err(LabError::io(format!("writing {}", out.display())))?;
        println!("detector written to {}", out.display());
    }
    println!(
        "{:<10} {:>5} {:<9} {:>22} {:>22} {:>22}",
        "attack", "liars", "defense", "attacked flagged", "<=1 s", "clean FP"
    );
    for c in cells.values() {
        println!(
            "{:<10} {:>5} {:<9} {:>22} {:>22} {:>22}",
            c.attack,
            c.lying_observers,
            format!("{:?}", c.defense).to_lowercase(),
            c.rates["attacked_flagged"].to_string(),
            c.rates["attacked_flagged_within_1s"].to_string(),
            c.rates["clean_flagged"].to_string()
        );
    }
    let report = ReplayReport {
        calibration_file: calibration.display().to_string(),
        calibration_robot_episodes: clean.len(),
        eval_file: eval.display().to_string(),
        detector,
        cells: cells.into_values().collect(),
    };
    if let (Some(mut w), Some(p)) = (lines, ticks_out) {
        w.flush().map_err(LabError::io(format!("writing {}", p.display())))?;
    }
    write_json(json, &report)?;
    Ok(report)
}
