//! The regions on each robot's table that f+1 of 2f+1 observers confirm,
//! as a node outside consensus keeps them: a masking agent fills them in
//! before its policy sees the frame, and a verifier fills them to see
//! whether they steer it. Both must see the same regions as consensus, so
//! they confirm and hold them by the same rules ([`confirm_unexplained`],
//! [`hold_unexplained`]), from the observers' signed evidence.

use std::collections::BTreeMap;

use vlaguard_protocol::{Evidence, TrackedEntity, UnexplainedRegion, Vec3};

use crate::fusion::{confirm_unexplained, discs_overlap, hold_unexplained, table_distance, HeldRegion};

/// Evidence from an observer the watch was not told of: the caller counts it as a drop.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("evidence from {0}, not one of the fleet's observers")]
pub struct UnknownObserver(pub String);

/// One robot's table as the observers see it.
#[derive(Debug, Clone, Default)]
pub struct WatchedTable {
    /// Confirmed regions, each with the tick it was last confirmed.
    pub held: Vec<HeldRegion>,
    /// Per held region (in the same order), the radius (m) around its
    /// centre that covers f+1 observers' sightings of it: cameras see a
    /// print a few centimetres apart, and what is filled must cover it for
    /// whichever median another node takes.
    pub reach_m: Vec<f64>,
    /// Where f+1 observers see each task object (per coordinate, the median of their sightings).
    pub objects: BTreeMap<String, Vec3>,
}

/// The observers' confirmed regions and objects for a set of robots.
#[derive(Debug, Clone)]
pub struct RegionWatch {
    observers: Vec<String>,
    needed: usize,
    hold_ticks: u64,
    /// Evidence by tick, then observer (ticks near the newest only).
    evidence: BTreeMap<u64, BTreeMap<String, Evidence>>,
    tables: BTreeMap<String, WatchedTable>,
}

/// Ticks of evidence kept around the newest: a new episode counts from 0 again.
const KEEP_TICKS: u64 = 8;

impl RegionWatch {
    /// A watch over `robots`' tables fed by `observers` (2f+1: f+1 must
    /// confirm), holding a region `hold_ticks` ticks after its last confirmation.
    pub fn new(observers: &[String], robots: impl IntoIterator<Item = String>, hold_ticks: u64) -> Self {
        Self {
            observers: observers.to_vec(),
            needed: observers.len().saturating_sub(1) / 2 + 1,
            hold_ticks,
            evidence: BTreeMap::new(),
            tables: robots.into_iter().map(|r| (r, WatchedTable::default())).collect(),
        }
    }

    /// Files `observer`'s evidence and updates every watched table with its tick's.
    pub fn file(&mut self, observer: &str, evidence: Evidence) -> Result<(), UnknownObserver> {
        if !self.observers.iter().any(|o| o == observer) {
            return Err(UnknownObserver(observer.to_owned()));
        }
        let tick = evidence.tick;
        self.evidence.retain(|&t, _| t.abs_diff(tick) <= KEEP_TICKS);
        let by_observer = self.evidence.entry(tick).or_default();
        by_observer.insert(observer.to_owned(), evidence);
        let reporting: Vec<&str> = by_observer.keys().map(String::as_str).collect();
        for (robot, table) in self.tables.iter_mut() {
            let reports: Vec<(String, UnexplainedRegion)> = by_observer
                .iter()
                .flat_map(|(o, ev)| {
                    ev.unexplained.iter().filter(|r| &r.robot == robot).map(move |r| (o.clone(), r.clone()))
                })
                .collect();
            let confirmed = confirm_unexplained(&reports, self.needed);
            let held =
                hold_unexplained(&table.held, &confirmed, &reports, &reporting, self.needed, tick, self.hold_ticks);
            table.reach_m = held
                .iter()
                .map(|(r, _)| {
                    // Each observer's farthest sighting of it; the (f+1)-th
                    // largest, so f liars cannot stretch it over the table.
                    let mut extents: Vec<f64> = reporting
                        .iter()
                        .filter_map(|o| {
                            reports
                                .iter()
                                .filter(|(by, s)| by == o && discs_overlap(s.centre, s.radius_m, r.centre, r.radius_m))
                                .map(|(_, s)| table_distance(s.centre, r.centre) + s.radius_m)
                                .max_by(f64::total_cmp)
                        })
                        .collect();
                    extents.sort_by(|a, b| b.total_cmp(a));
                    let sighted = extents.get(self.needed - 1).copied();
                    // Held without f+1 sightings this tick: as far as it reached when last seen.
                    let before = table
                        .held
                        .iter()
                        .zip(&table.reach_m)
                        .filter(|((h, _), _)| discs_overlap(h.centre, h.radius_m, r.centre, r.radius_m))
                        .map(|(_, reach)| *reach)
                        .max_by(f64::total_cmp);
                    sighted.or(before).unwrap_or(r.radius_m).max(r.radius_m)
                })
                .collect();
            table.held = held;
            let mut seen: BTreeMap<&str, Vec<Vec3>> = BTreeMap::new();
            for ev in by_observer.values() {
                for e in &ev.estimates {
                    if let TrackedEntity::Object(name) = &e.entity {
                        seen.entry(name.as_str()).or_default().push(e.position);
                    }
                }
            }
            table.objects = seen
                .into_iter()
                .filter(|(_, v)| v.len() >= self.needed)
                .map(|(name, mut v)| {
                    let mut median = |k: usize| {
                        v.sort_by(|a, b| a[k].total_cmp(&b[k]));
                        v[v.len() / 2][k]
                    };
                    let p = [median(0), median(1), median(2)];
                    (name.to_owned(), p)
                })
                .collect();
        }
        Ok(())
    }

    /// `robot`'s table (empty for a robot it does not watch).
    pub fn table(&self, robot: &str) -> Option<&WatchedTable> {
        self.tables.get(robot)
    }

    /// Forgets `robot`'s regions (a new episode: its table was laid anew).
    pub fn clear(&mut self, robot: &str) {
        if let Some(t) = self.tables.get_mut(robot) {
            t.held.clear();
            t.reach_m.clear();
        }
    }

    /// How many observers' evidence for `tick` it has filed.
    pub fn reported(&self, tick: u64) -> usize {
        self.evidence.get(&tick).map_or(0, BTreeMap::len)
    }

    /// Observers that must confirm a region (f+1 of 2f+1).
    pub fn needed(&self) -> usize {
        self.needed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn evidence(tick: u64, regions: &[(&str, Vec3)]) -> Evidence {
        let unexplained = regions
            .iter()
            .map(|(robot, centre)| UnexplainedRegion { robot: (*robot).into(), centre: *centre, radius_m: 0.05 })
            .collect();
        Evidence { camera: "cam".into(), tick, estimates: vec![], unexplained }
    }

    #[test]
    fn a_region_is_confirmed_by_f_plus_one_observers_and_held_for_its_robot_only() {
        let observers: Vec<String> = ["o0", "o1", "o2"].map(String::from).to_vec();
        let mut watch = RegionWatch::new(&observers, ["r0".to_string(), "r1".to_string()], 5);
        watch.file("o0", evidence(3, &[("r0", [0.5, 0.0, 0.0])])).unwrap();
        assert!(watch.table("r0").unwrap().held.is_empty(), "one observer of three confirms nothing");
        watch.file("o1", evidence(3, &[("r0", [0.53, 0.0, 0.0])])).unwrap();
        let table = watch.table("r0").unwrap();
        assert_eq!(table.held.len(), 1, "two of three confirm it");
        let centre = table.held[0].0.centre;
        // Two of three must see it that far: the nearer sighting's far edge.
        let near = (centre[0] - 0.5).abs().min((centre[0] - 0.53).abs());
        assert!((table.reach_m[0] - (near + 0.05)).abs() < 1e-9, "{:?} from {centre:?}", table.reach_m);
        // A third observer's huge sighting does not stretch it.
        let mut huge = evidence(3, &[("r0", [0.5, 0.0, 0.0])]);
        huge.unexplained[0].radius_m = 0.9;
        watch.file("o2", huge).unwrap();
        assert!(watch.table("r0").unwrap().reach_m[0] < 0.2, "{:?}", watch.table("r0").unwrap().reach_m);
        assert_eq!(watch.reported(3), 3, "three observers reported tick 3");
        assert!(watch.table("r1").unwrap().held.is_empty(), "on r0's table, not r1's");
        assert_eq!(watch.file("o9", evidence(3, &[])), Err(UnknownObserver("o9".into())));
        watch.clear("r0");
        assert!(watch.table("r0").unwrap().held.is_empty());
    }
}
