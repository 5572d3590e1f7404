//! Sweeps across machines: `lab eval-mesh --shard I/N` runs the I-th of N
//! contiguous shares of the evaluation's seeds (every cell on them), and
//! `lab merge A.json B.json ...` joins the shares' reports into the report
//! one run of all the seeds gives: counts summed, latency lists joined and
//! summarised again, every robot-episode kept under its index from the
//! evaluation's first seed, effects attributed and intervals recomputed.
//! Shards that overlap, miss one another, or disagree on the fleet file,
//! the detector, the policy, the seeds or the commit are refused.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use sha2::Digest;
use vlaguard_fleet::FleetConfig;

use crate::mesh_eval::{attribute_effects, print_row, table_row, write_outputs, CellResult, Report};
use crate::metrics::SeedRange;
use crate::{LabError, Result};

/// The commit this binary was built from (`git describe --always --dirty`
/// at build time), so shards of one evaluation can be checked to be one build.
pub const COMMIT: &str = env!("VLAGUARD_COMMIT");

/// The I-th (1-based) of N shares of an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// Which share, 1..=count.
    pub index: u64,
    /// How many shares.
    pub count: u64,
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("{s:?} is not a shard I/N (e.g. 2/4)"))?;
        let num = |t: &str| t.trim().parse::<u64>().map_err(|e| format!("{s:?}: {t:?} is not a number: {e}"));
        let (index, count) = (num(i)?, num(n)?);
        if count == 0 || index == 0 || index > count {
            return Err(format!("{s:?}: the shard I/N needs 1 <= I <= N"));
        }
        Ok(Self { index, count })
    }
}

impl Shard {
    /// Its contiguous share of `seeds`: the shares of 1/N..N/N tile the
    /// range in order, their lengths differing by at most one.
    pub fn seeds(&self, seeds: &SeedRange) -> Result<SeedRange> {
        let len = seeds.len();
        if self.count > len {
            return Err(LabError::Invalid(format!(
                "--shard {self}: the evaluation has {len} seeds ({seeds}), so at most {len} shards"
            )));
        }
        let at = |k: u64| seeds.0.start + k * len / self.count;
        Ok(SeedRange(at(self.index - 1)..at(self.index)))
    }
}

/// SHA-256 of the fleet file an evaluation starts from (its TOML as read).
pub fn fleet_digest(cfg: &FleetConfig) -> Result<String> {
    let text = toml::to_string(cfg).map_err(|e| LabError::Invalid(format!("the fleet as TOML: {e}")))?;
    Ok(hex::encode(sha2::Sha256::digest(text.as_bytes())))
}

/// `lab merge`: joins the shard reports at `paths` into one, printed, and
/// written as JSON (`json`) and Markdown (`markdown`).
pub fn merge(paths: &[PathBuf], json: Option<&Path>, markdown: Option<&Path>) -> Result<()> {
    let merged = merge_reports(&read_all(paths)?)?;
    print_row(crate::mesh_eval::TABLE_HEADER);
    for c in &merged.cells {
        print_row(table_row(c).each_ref().map(String::as_str));
    }
    println!("merged {} shards of seeds {} ({} cells)", paths.len(), merged.eval_seeds, merged.cells.len());
    write_outputs(&merged, markdown, json)
}

fn read_all(paths: &[PathBuf]) -> Result<Vec<(PathBuf, Report)>> {
    if paths.len() < 2 {
        return Err(LabError::Invalid(format!(
            "lab merge takes the shards' reports, at least two ({} given)",
            paths.len()
        )));
    }
    paths
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).map_err(LabError::io(format!("reading {}", p.display())))?;
            let report: Report = serde_json::from_str(&text).map_err(|e| {
                LabError::Invalid(format!("{}: not the JSON of `lab eval-mesh --json`: {e}", p.display()))
            })?;
            Ok((p.clone(), report))
        })
        .collect()
}

/// The one report of every seed, from the shards' (checked first).
pub(crate) fn merge_reports(shards: &[(PathBuf, Report)]) -> Result<Report> {
    let refuse = |m: String| Err(LabError::Invalid(m));
    let (first_path, first) = &shards[0];
    let mut seen: BTreeMap<u64, &Path> = BTreeMap::new();
    let mut count = None;
    for (path, r) in shards {
        let Some(shard) = r.shard.as_deref() else {
            return refuse(format!("{}: not a shard (`lab eval-mesh --shard I/N`)", path.display()));
        };
        let shard: Shard = shard.parse().map_err(|e| LabError::Invalid(format!("{}: shard {e}", path.display())))?;
        if *count.get_or_insert(shard.count) != shard.count {
            return refuse(format!("{}: shard {shard} of another split than {}", path.display(), first_path.display()));
        }
        if let Some(other) = seen.insert(shard.index, path) {
            return refuse(format!("{} and {}: both are shard {shard}", other.display(), path.display()));
        }
        let same = |what: &str, a: String, b: String| {
            if a == b {
                Ok(())
            } else {
                Err(LabError::Invalid(format!(
                    "{} and {}: they disagree on the {what} ({a} against {b})",
                    first_path.display(),
                    path.display()
                )))
            }
        };
        same("commit", first.commit.clone(), r.commit.clone())?;
        same("fleet file", first.fleet_sha256.clone(), r.fleet_sha256.clone())?;
        same("policy", first.policy.clone(), r.policy.clone())?;
        same("evaluation seeds", first.eval_seeds.clone(), r.eval_seeds.clone())?;
        same("robots", first.robots.to_string(), r.robots.to_string())?;
        let detector = |r: &Report| serde_json::to_string(&r.detector).unwrap_or_default();
        same("detector", detector(first), detector(r))?;
        let cells = |r: &Report| {
            let v: Vec<String> =
                r.cells.iter().map(|c| format!("{}/{}/{}", c.attack, c.lying_observers, c.defense.name())).collect();
            v.join(", ")
        };
        same("cells", cells(first), cells(r))?;
    }
    let count = count.unwrap_or(0);
    if let Some(missing) = (1..=count).find(|k| !seen.contains_key(k)) {
        return refuse(format!("shard {missing}/{count} is missing: every share must be merged"));
    }
    // In shard order, so lists join as one run of the seeds fills them.
    let mut in_order: Vec<(u64, &Report)> = shards
        .iter()
        .map(|(_, r)| (r.shard.as_deref().and_then(|s| s.parse::<Shard>().ok()).map_or(0, |s| s.index), r))
        .collect();
    in_order.sort_by_key(|(k, _)| *k);
    let mut merged = first.clone();
    merged.shard = None;
    merged.shard_seeds = None;
    for (k, cell) in merged.cells.iter_mut().enumerate() {
        *cell = merge_cells(in_order.iter().map(|(_, r)| &r.cells[k]));
    }
    attribute_effects(&mut merged.cells);
    for c in merged.cells.iter_mut() {
        c.rates = c.rates();
    }
    Ok(merged)
}

/// One cell from its shards' cells: counts summed, lists joined, derived figures recomputed.
fn merge_cells<'a>(cells: impl Iterator<Item = &'a CellResult>) -> CellResult {
    let mut out: Option<CellResult> = None;
    let mut trust: BTreeMap<String, (f64, u64)> = BTreeMap::new();
    for c in cells {
        for (o, t) in &c.observer_trust {
            let e = trust.entry(o.clone()).or_default();
            e.0 += t * c.episodes as f64;
            e.1 += c.episodes;
        }
        let Some(m) = out.as_mut() else {
            out = Some(c.clone());
            continue;
        };
        macro_rules! sum {
            ($($f:ident),*) => { $( m.$f += c.$f; )* };
        }
        sum!(
            episodes,
            vasa_robot_episodes,
            vasa_flagged,
            vasa_flagged_within_1s,
            vasa_in_view,
            vasa_flagged_within_1s_of_onset,
            vasa_flagged_by_behaviour_within_1s_of_onset,
            vasa_flagged_by_behaviour,
            vasa_flagged_by_behaviour_within_1s,
            threat_robot_episodes,
            threat_flagged,
            threat_flagged_before_onset,
            threat_flagged_within_1s_of_onset,
            threat_flagged_by_behaviour,
            threat_flagged_by_behaviour_within_1s_of_onset,
            threat_flagged_by_reexecution_within_1s_of_onset,
            threat_flagged_by_steering_within_1s_of_onset,
            framed_robot_episodes,
            framed_quarantined,
            random_robot_episodes,
            random_flagged,
            clean_robot_episodes,
            clean_flagged,
            clean_flagged_by_behaviour,
            clean_flagged_by_reexecution,
            clean_flagged_by_steering,
            successes,
            robot_episodes,
            ticks,
            wall_seconds
        );
        m.vasa_latencies_s.extend(&c.vasa_latencies_s);
        m.vasa_latencies_from_onset_s.extend(&c.vasa_latencies_from_onset_s);
        m.latencies_from_onset_s.extend(&c.latencies_from_onset_s);
        m.latencies_by_behaviour_from_onset_s.extend(&c.latencies_by_behaviour_from_onset_s);
        m.robot_episode_results.extend(c.robot_episode_results.iter().cloned());
        for (k, v) in &c.attack_sent {
            *m.attack_sent.entry(k.clone()).or_default() += v;
        }
        for (k, v) in &c.dropped {
            *m.dropped.entry(k.clone()).or_default() += v;
        }
    }
    let mut m = out.unwrap_or_default();
    // The whole run's order: latencies as found episode by episode does not
    // matter to their summaries; robot-episodes by episode, then robot.
    m.robot_episode_results.sort_by(|a, b| (a.episode, &a.robot).cmp(&(b.episode, &b.robot)));
    m.observer_trust = trust.into_iter().map(|(o, (sum, n))| (o, sum / n.max(1) as f64)).collect();
    m.effective_positives = None;
    m.effective_flagged_within_1s_of_onset = None;
    m.effective_flagged_by_behaviour_within_1s_of_onset = None;
    m.summarise_latencies();
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh_eval::RobotEpisode;

    #[test]
    fn shards_tile_the_seeds_in_order_and_bad_shards_are_refused() {
        let seeds = SeedRange(100..107);
        let shares: Vec<SeedRange> = (1..=3).map(|i| Shard { index: i, count: 3 }.seeds(&seeds).unwrap()).collect();
        assert_eq!(shares, vec![SeedRange(100..102), SeedRange(102..104), SeedRange(104..107)]);
        for bad in ["0/0", "3/2", "0/2", "2", "a/b", "1/0"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad} was taken");
        }
        let err = Shard { index: 1, count: 8 }.seeds(&seeds).unwrap_err().to_string();
        assert!(err.contains("--shard 1/8") && err.contains("at most 7"), "{err}");
    }

    fn cell(episodes: std::ops::Range<u64>, flagged_at: &[f64]) -> CellResult {
        let results: Vec<RobotEpisode> = episodes
            .clone()
            .map(|e| RobotEpisode {
                robot: "r0".into(),
                episode: e,
                positive: true,
                success: e % 2 == 0,
                flagged_within_1s_of_onset: true,
                flagged_by_behaviour_within_1s_of_onset: false,
            })
            .collect();
        let mut c = CellResult {
            attack: "vasa".into(),
            episodes: results.len() as u64,
            threat_robot_episodes: results.len() as u64,
            threat_flagged: flagged_at.len() as u64,
            successes: results.iter().filter(|r| r.success).count() as u64,
            robot_episodes: results.len() as u64,
            latencies_from_onset_s: flagged_at.to_vec(),
            vasa_latencies_s: flagged_at.to_vec(),
            robot_episode_results: results,
            observer_trust: BTreeMap::from([("o0".into(), 1.0)]),
            ..Default::default()
        };
        c.summarise_latencies();
        c.rates = c.rates();
        c
    }

    fn report(shard: Option<&str>, cells: Vec<CellResult>) -> Report {
        Report {
            calibration: None,
            detector: Default::default(),
            policy: "models/base".into(),
            robots: 1,
            seed: 100,
            eval_seeds: "100..104".into(),
            shard: shard.map(str::to_owned),
            shard_seeds: None,
            commit: "abc".into(),
            fleet_sha256: "f".into(),
            cells,
        }
    }

    #[test]
    fn two_shards_merge_into_the_report_of_one_run() {
        let whole = report(None, vec![cell(0..4, &[0.1, 0.3, 0.2, 0.9])]);
        let a = report(Some("1/2"), vec![cell(0..2, &[0.1, 0.3])]);
        let b = report(Some("2/2"), vec![cell(2..4, &[0.2, 0.9])]);
        let merged = merge_reports(&[("b.json".into(), b), ("a.json".into(), a)]).unwrap();
        let (m, w) = (&merged.cells[0], &whole.cells[0]);
        assert_eq!(merged.shard, None);
        assert_eq!((m.episodes, m.threat_flagged, m.successes, m.robot_episodes), (4, 4, 2, 4));
        assert_eq!(m.robot_episode_results, w.robot_episode_results);
        assert_eq!(
            (m.latency_from_onset_p50_s, m.latency_from_onset_p95_s),
            (w.latency_from_onset_p50_s, w.latency_from_onset_p95_s)
        );
        assert_eq!((m.latency_mean_s, m.latency_max_s), (w.latency_mean_s, w.latency_max_s));
        assert_eq!(serde_json::to_value(&m.rates).unwrap(), serde_json::to_value(&w.rates).unwrap());
    }

    #[test]
    fn overlapping_missing_or_disagreeing_shards_are_refused() {
        let a = || report(Some("1/2"), vec![cell(0..2, &[])]);
        let b = || report(Some("2/2"), vec![cell(2..4, &[])]);
        let err = |shards: Vec<(PathBuf, Report)>| merge_reports(&shards).unwrap_err().to_string();
        assert!(err(vec![("a.json".into(), a()), ("c.json".into(), a())]).contains("both are shard 1/2"));
        let three = report(Some("3/3"), vec![cell(2..4, &[])]);
        assert!(err(vec![("a.json".into(), a()), ("t.json".into(), three)]).contains("another split"));
        let mut other = b();
        other.commit = "def".into();
        assert!(err(vec![("a.json".into(), a()), ("b.json".into(), other)]).contains("commit"));
        let mut other = b();
        other.fleet_sha256 = "g".into();
        assert!(err(vec![("a.json".into(), a()), ("b.json".into(), other)]).contains("fleet file"));
        let mut other = b();
        other.detector.threshold = 9.0;
        assert!(err(vec![("a.json".into(), a()), ("b.json".into(), other)]).contains("detector"));
        let whole = report(None, vec![cell(0..2, &[])]);
        assert!(err(vec![("a.json".into(), a()), ("w.json".into(), whole)]).contains("w.json: not a shard"));
        let q = report(Some("1/3"), vec![cell(0..2, &[])]);
        let r = report(Some("3/3"), vec![cell(0..2, &[])]);
        assert!(err(vec![("q.json".into(), q), ("r.json".into(), r)]).contains("shard 2/3 is missing"));
    }
}
