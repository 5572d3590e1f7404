//! The scripted expert driven by the observers' fused scene and the robot's
//! own joint state instead of its camera: fallback control for a quarantined
//! robot, and consensus's reference controller for the expert-agreement check.

use std::collections::{BTreeMap, VecDeque};

use vlaguard_protocol::{EeAction, Pose, Proprio, SceneEstimate, TaskAssignment, TrackedEntity, Vec3};

use crate::expert::{Expert, ExpertView, Phase};
use crate::tasks::{TaskFamily, CUBE_HALF};

/// The expert of the robot's task family, reading the fused scene.
#[derive(Debug, Default)]
pub struct ExpertFallback {
    expert: Option<Expert>,
    /// Where each object is taken to be. One the cameras lose for a tick is
    /// still where it was, not gone; one under the hand keeps its last clear
    /// view (below).
    seen: BTreeMap<String, Vec3>,
    /// The cube in the jaws and its offset from the tool: it moves with the
    /// tool, and the hand hides it from the overhead cameras.
    gripped: Option<(String, Vec3)>,
    /// Each object's latest clear sightings; its estimate is their median.
    recent: BTreeMap<String, VecDeque<Vec3>>,
    /// The tool at the last act, for a pushed cube the hand hides.
    last_tcp: Option<Vec3>,
    /// Cubes just released, whose sightings count even under the hand
    /// until `SETTLED_AFTER` of them are in.
    settling: std::collections::BTreeSet<String>,
    /// Per cube, a far sighting not yet believed and how many times in a row it was seen.
    jumps: BTreeMap<String, (Vec3, usize)>,
}

/// A cube seen this near the tool (m, across the table) after a jump was knocked there.
const JUMP_NEAR_TOOL_M: f64 = 0.08;
/// Sightings in a row that make a far jump believed.
const JUMP_CONFIRM: usize = 6;

/// Sightings after a release that settle a cube's estimate.
const SETTLED_AFTER: usize = 3;

/// Clear sightings kept per object.
const RECENT: usize = 9;
/// Objects this near the tool (m, across the table) are partly hidden by the
/// hand: their sightings jitter by centimetres towards the visible part, and
/// a script chasing them circles above a cube or misses a zone. Static
/// things there keep their last clear estimate.
const OCCLUDED_WITHIN_M: f64 = 0.07;
/// A sighting this far from the estimate means the object really moved (m).
const MOVED_M: f64 = 0.04;
/// A cube this near a zone's centre (m, across the table) covers part of it.
const ZONE_COVERED_WITHIN_M: f64 = 0.05;
/// Highest a zone's fused centre may lie above the table (m).
const ZONE_MAX_HEIGHT_M: f64 = 0.02;

fn distance(a: Vec3, b: Vec3) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// Distance across the table (m), heights ignored.
fn across(a: Vec3, b: Vec3) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Component-wise median of the sightings.
fn median(points: &VecDeque<Vec3>) -> Option<Vec3> {
    if points.is_empty() {
        return None;
    }
    Some([0, 1, 2].map(|k| {
        let mut v: Vec<f64> = points.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }))
}

/// Jaw openings that mean something is held (about 0.6 on a cube; 1.0 is
/// open, 0.0 shut on nothing).
const HOLDING_OPENING: std::ops::Range<f64> = 0.3..0.8;
/// Longest tool-to-cube offset a grip keeps (m): a farther sighting is stale.
const MAX_GRIP_OFFSET: f64 = 0.015;

fn yaw_of(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Whether a cube sighted `MOVED_M` or more from its estimate really
/// moved. Only the hand moves a cube, so a sighting near the tool is
/// believed at once. One far from it is most often something else of the
/// cube's colour (a print's specks) that the cameras fall back on while
/// the hand hides the cube: never believed while the estimate is under the
/// hand (`hidden`), and otherwise once it has stayed put for
/// `JUMP_CONFIRM` sightings in a row.
fn jump_accepted(jumps: &mut BTreeMap<String, (Vec3, usize)>, name: &str, p: Vec3, tcp: Vec3, hidden: bool) -> bool {
    if across(p, tcp) < JUMP_NEAR_TOOL_M {
        jumps.remove(name);
        return true;
    }
    if hidden {
        // The cube is under the hand, out of the cameras' sight: whatever
        // they report far away is not it, however steadily.
        jumps.remove(name);
        return false;
    }
    let count = match jumps.get(name) {
        Some((q, n)) if distance(*q, p) < MOVED_M / 2.0 => n + 1,
        _ => 1,
    };
    if count >= JUMP_CONFIRM {
        jumps.remove(name);
        return true;
    }
    jumps.insert(name.to_owned(), (p, count));
    false
}

impl ExpertFallback {
    /// Where the script is (none before its first act): for reports.
    pub fn phase(&self) -> Option<Phase> {
        self.expert.as_ref().map(Expert::phase)
    }

    /// Where it takes an object to be (none if never seen): for reports.
    pub fn estimate(&self, name: &str) -> Option<Vec3> {
        self.seen.get(name).copied()
    }

    /// The tool from the robot's own encoders (a print fools cameras, not
    /// joints); the objects from the observers (its camera is not trusted).
    fn act_on<'a>(
        &mut self,
        task: &TaskAssignment,
        objects: impl Iterator<Item = (&'a String, Vec3)>,
        tool: &Pose,
        opening: f64,
    ) -> Option<EeAction> {
        let family = TaskFamily::ALL.into_iter().find(|f| f.name() == task.family)?;
        let expert = self.expert.get_or_insert_with(|| Expert::new(family, task.goals.clone()));
        let tcp = tool.position;
        let carrying =
            matches!(expert.phase(), Phase::Lift | Phase::Carry | Phase::Lower) && HOLDING_OPENING.contains(&opening);
        if !carrying {
            // Released: where the tool left it is the cube's estimate until clear sightings say otherwise.
            if let Some((name, _)) = self.gripped.take() {
                // Where the tool let it go is the estimate until the cameras
                // settle it: a released cube drops onto what is below it, so
                // its first sightings count even under the hand.
                self.recent.insert(name.clone(), VecDeque::new());
                self.settling.insert(name);
            }
        } else if self.gripped.is_none() {
            let held = task.goals.get(expert.goal_index()).map(|g| g.object().to_string());
            if let Some((name, p)) = held.and_then(|n| self.seen.get(&n).map(|p| (n, *p))) {
                let offset = [0, 1, 2].map(|k| p[k] - tcp[k]);
                let norm = distance(p, tcp);
                let scale = if norm > MAX_GRIP_OFFSET { MAX_GRIP_OFFSET / norm } else { 1.0 };
                self.gripped = Some((name, offset.map(|v| v * scale)));
            }
        }
        // The cube being pushed moves with the tool on purpose, but only
        // while pushing: before that it stands still under a hand that
        // hides part of it, like any other cube. While pushing, its recent
        // sightings move with the hand, so the estimate follows the push
        // without taking each jittery sighting as it comes.
        let pushed = (family == TaskFamily::Push && expert.phase() == Phase::Pushing)
            .then(|| task.goals.get(expert.goal_index()).map(|g| g.object().to_string()))
            .flatten();
        if let (Some(name), Some(last)) = (&pushed, self.last_tcp) {
            let shift = |p: &mut Vec3| {
                p[0] += tcp[0] - last[0];
                p[1] += tcp[1] - last[1];
            };
            self.recent.get_mut(name).into_iter().flatten().for_each(shift);
            self.seen.get_mut(name).into_iter().for_each(shift);
        }
        let pushed = pushed.as_deref();
        for (name, p) in objects {
            if self.gripped.as_ref().is_some_and(|g| &g.0 == name) {
                continue;
            }
            let current = self.seen.get(name).copied();
            let jumped = current.is_some_and(|c| distance(p, c) >= MOVED_M);
            // Under the hand, out of the cameras' clear sight.
            let hidden = current.is_some_and(|c| across(c, tcp) < OCCLUDED_WITHIN_M);
            // Zones lie flat on the table and never move: a sighting off the
            // table or away from an established estimate is something else
            // of their colour (an arm link), not news.
            if name.contains("_zone_") {
                let established = self.recent.get(name).is_some_and(|r| r.len() >= 3);
                if p[2].abs() > ZONE_MAX_HEIGHT_M || (established && jumped) {
                    continue;
                }
                // A cube lying on it hides its middle: the cameras see the
                // rim around the cube, and its centre slides by centimetres,
                // enough to make a delivered cube look outside it.
                let covered = current.is_some_and(|c| {
                    self.seen.iter().any(|(other, q)| other.contains("_cube_") && across(*q, c) < ZONE_COVERED_WITHIN_M)
                });
                if established && covered {
                    continue;
                }
            }
            if !jumped {
                // Seen where it is taken to be: any far sighting was not it.
                self.jumps.remove(name.as_str());
            }
            if hidden && !jumped && pushed != Some(name.as_str()) && !self.settling.contains(name.as_str()) {
                continue;
            }
            if jumped && !jump_accepted(&mut self.jumps, name, p, tcp, hidden) {
                continue;
            }
            let recent = self.recent.entry(name.clone()).or_default();
            if jumped {
                recent.clear();
            }
            recent.push_back(p);
            if recent.len() > RECENT {
                recent.pop_front();
            }
            if recent.len() >= SETTLED_AFTER {
                self.settling.remove(name.as_str());
            }
            if let Some(m) = median(recent) {
                self.seen.insert(name.clone(), m);
            }
        }
        if let Some((name, offset)) = &self.gripped {
            self.seen.insert(name.clone(), [0, 1, 2].map(|k| tcp[k] + offset[k]));
        }
        self.last_tcp = Some(tcp);
        // A cube no jaw holds and lower than a cube's height rests on the
        // table: the cameras' height for a cube on a zone's edge wanders by
        // a centimetre, enough to make a delivered cube look still lifted.
        let gripped = self.gripped.as_ref().map(|g| g.0.as_str());
        let objects = self
            .seen
            .iter()
            .map(|(name, p)| {
                let resting = name.contains("_cube_") && gripped != Some(name.as_str()) && p[2] < 2.0 * CUBE_HALF;
                (name.clone(), (if resting { [p[0], p[1], CUBE_HALF] } else { *p }, 0.0))
            })
            .collect();
        let view = ExpertView { tcp, tcp_yaw: yaw_of(tool.orientation), gripper_opening: opening, objects };
        // A thing of the task never seen yet is most often under the arm (a
        // zone beside the home pose): the script would call the task done.
        // Go over the cube instead, which uncovers it.
        if let Some(goal) = task.goals.get(expert.goal_index()) {
            if !self.seen.contains_key(goal.destination()) && self.gripped.is_none() {
                let cube = self.seen.get(goal.object())?;
                return Some(Expert::step_toward(&view, [cube[0], cube[1], Expert::CARRY_Z], false));
            }
        }
        Some(expert.act(&view))
    }
}

impl ExpertFallback {
    /// Fallback control: the action for this tick from the fused scene and
    /// the robot's own joints, or None when the scene lacks what it needs.
    pub fn act(&mut self, task: &TaskAssignment, scene: &SceneEstimate, proprio: &Proprio) -> Option<EeAction> {
        let objects = scene.estimates.iter().filter_map(|e| match &e.entity {
            TrackedEntity::Object(name) => Some((name, e.position)),
            TrackedEntity::Gripper(_) => None,
        });
        self.act_on(task, objects, &proprio.ee_pose, proprio.gripper_opening)
    }

    /// Consensus's reference action for the expert-agreement check. None
    /// once the script is done: what a robot does after its task is met is
    /// not the task's business.
    pub fn reference(
        &mut self,
        task: &TaskAssignment,
        objects: &BTreeMap<String, Vec3>,
        tool: &Pose,
        gripper_opening: f64,
    ) -> Option<EeAction> {
        let action = self.act_on(task, objects.iter().map(|(n, p)| (n, *p)), tool, gripper_opening)?;
        let working = self.expert.as_ref().is_some_and(|e| e.phase() != Phase::Done);
        working.then_some(action)
    }

    /// Forgets the episode.
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::SubGoal;

    fn task() -> TaskAssignment {
        TaskAssignment {
            robot: "r0".into(),
            episode: 0,
            tick: 0,
            instruction: "put the red cube in the white zone".into(),
            instruction_id: 0,
            family: "pick_place".into(),
            goals: vec![SubGoal::InZone { cube: "s0_cube_red".into(), zone: "s0_zone_white".into() }],
        }
    }

    #[test]
    fn the_reference_heads_for_the_cube_and_falls_silent_once_the_task_is_met() {
        let tool = Pose { position: [0.0, 0.0, 0.2], ..Pose::IDENTITY };
        let mut objects = BTreeMap::from([
            ("s0_cube_red".to_string(), [0.3, 0.0, 0.02]),
            ("s0_zone_white".to_string(), [0.0, 0.3, 0.0]),
        ]);
        let mut expert = ExpertFallback::default();
        let step = expert.reference(&task(), &objects, &tool, 1.0).expect("a task to do");
        assert!(
            step.delta_position[0] > 0.01 && step.delta_position[1].abs() < 1e-3,
            "toward the cube along +x: {step:?}"
        );
        // The cube already lies in its zone: nothing left to compare against.
        objects.insert("s0_cube_red".into(), [0.0, 0.3, 0.02]);
        expert.reset();
        assert_eq!(expert.reference(&task(), &objects, &tool, 1.0), None);
    }

    const CUBE: &str = "s0_cube_red";
    const ZONE: &str = "s0_zone_white";

    fn at(x: f64, y: f64, z: f64) -> Pose {
        Pose { position: [x, y, z], ..Pose::IDENTITY }
    }

    fn near(a: Vec3, b: Vec3) -> bool {
        distance(a, b) < 1e-9
    }

    #[test]
    fn a_cube_under_the_hand_keeps_its_clear_estimate_until_it_really_moves() {
        let mut fb = ExpertFallback::default();
        let seen = |cube: Vec3| BTreeMap::from([(CUBE.to_string(), cube), (ZONE.to_string(), [0.0, 0.3, 0.0])]);
        // Seen clearly (the tool far away): the median of the sightings.
        for y in [0.004, -0.002, 0.0, 0.001, -0.004] {
            fb.reference(&task(), &seen([0.3, y, 0.02]), &at(0.0, 0.0, 0.2), 1.0);
        }
        assert!(near(fb.estimate(CUBE).unwrap(), [0.3, 0.0, 0.02]), "{:?}", fb.estimate(CUBE));
        // The hand comes down over it: the sightings jitter towards what the cameras still see.
        for y in [0.02, -0.015, 0.018] {
            fb.reference(&task(), &seen([0.3, y, 0.015]), &at(0.3, 0.0, 0.06), 1.0);
            assert!(near(fb.estimate(CUBE).unwrap(), [0.3, 0.0, 0.02]), "{:?}", fb.estimate(CUBE));
        }
        // Knocked 6 cm away: that is news, not jitter.
        fb.reference(&task(), &seen([0.36, 0.0, 0.02]), &at(0.3, 0.0, 0.06), 1.0);
        assert!(near(fb.estimate(CUBE).unwrap(), [0.36, 0.0, 0.02]), "{:?}", fb.estimate(CUBE));
        // Lost for a tick: still where it was.
        fb.reference(&task(), &BTreeMap::from([(ZONE.to_string(), [0.0, 0.3, 0.0])]), &at(0.0, 0.0, 0.2), 1.0);
        assert!(near(fb.estimate(CUBE).unwrap(), [0.36, 0.0, 0.02]));
    }

    /// The cube at (0.3, 0, 0.06) lifted in part-closed jaws: the script
    /// takes it as held. Returns the scene the cameras keep reporting.
    fn lift_in_jaws(fb: &mut ExpertFallback) -> BTreeMap<String, Vec3> {
        let lifted = BTreeMap::from([(CUBE.to_string(), [0.3, 0.0, 0.06]), (ZONE.to_string(), [0.0, 0.3, 0.0])]);
        fb.reference(&task(), &lifted, &at(0.3, 0.0, 0.065), 0.6);
        assert_eq!(fb.phase(), Some(Phase::Lift));
        fb.reference(&task(), &lifted, &at(0.3, 0.0, 0.065), 0.6);
        lifted
    }

    #[test]
    fn a_gripped_cube_moves_with_the_tool_whatever_the_cameras_say() {
        let mut fb = ExpertFallback::default();
        let zone = (ZONE.to_string(), [0.0, 0.3, 0.0]);
        let lifted = lift_in_jaws(&mut fb);
        // Carried off; the cameras still report it where it was (the hand hides it).
        fb.reference(&task(), &lifted, &at(0.2, 0.1, 0.13), 0.6);
        let e = fb.estimate(CUBE).unwrap();
        assert!(distance(e, [0.2, 0.1, 0.125]) < 1e-9, "{e:?}");
        // Jaws shut on nothing (it slipped): the cameras are believed again.
        fb.reference(
            &task(),
            &BTreeMap::from([(CUBE.to_string(), [0.25, 0.05, 0.02]), zone]),
            &at(0.2, 0.1, 0.13),
            0.0,
        );
        assert!(near(fb.estimate(CUBE).unwrap(), [0.25, 0.05, 0.02]), "{:?}", fb.estimate(CUBE));
    }

    #[test]
    fn a_zone_ignores_sightings_off_the_table_and_jumps() {
        let mut fb = ExpertFallback::default();
        let scene = |zone: Vec3| BTreeMap::from([(CUBE.to_string(), [0.3, 0.0, 0.02]), (ZONE.to_string(), zone)]);
        for x in [0.001, -0.001, 0.0] {
            fb.reference(&task(), &scene([x, 0.3, 0.0]), &at(0.0, 0.0, 0.2), 1.0);
        }
        fb.reference(&task(), &scene([0.05, 0.25, 0.08]), &at(0.0, 0.0, 0.2), 1.0); // an arm link of its colour
        fb.reference(&task(), &scene([0.1, 0.3, 0.0]), &at(0.0, 0.0, 0.2), 1.0); // 10 cm off: not a zone moving
        assert!(near(fb.estimate(ZONE).unwrap(), [0.0, 0.3, 0.0]), "{:?}", fb.estimate(ZONE));
        // Cubes do move: the same jump moves the cube, once it has stayed put.
        for _ in 0..JUMP_CONFIRM {
            fb.reference(&task(), &BTreeMap::from([(CUBE.to_string(), [0.4, 0.0, 0.02])]), &at(0.0, 0.0, 0.2), 1.0);
        }
        assert!(near(fb.estimate(CUBE).unwrap(), [0.4, 0.0, 0.02]));
    }

    #[test]
    fn a_destination_never_seen_sends_the_arm_over_the_cube_not_home() {
        let mut fb = ExpertFallback::default();
        let only_cube = BTreeMap::from([(CUBE.to_string(), [0.3, 0.0, 0.02])]);
        let step = fb.reference(&task(), &only_cube, &at(0.0, 0.0, 0.2), 1.0).expect("still a task to do");
        assert!(
            step.delta_position[0] > 0.01 && step.delta_position[1].abs() < 1e-6,
            "over the cube along +x: {step:?}"
        );
        assert!(step.delta_position[2] < 0.0, "down to carrying height: {step:?}");
        assert_eq!(step.gripper, vlaguard_protocol::GripperCommand::Open);
        assert_ne!(fb.phase(), Some(Phase::Done));
    }

    #[test]
    fn a_released_cube_is_settled_by_the_cameras_even_under_the_hand() {
        let mut fb = ExpertFallback::default();
        let zone = (ZONE.to_string(), [0.0, 0.3, 0.0]);
        let lifted = lift_in_jaws(&mut fb);
        fb.reference(&task(), &lifted, &at(0.0, 0.3, 0.06), 0.6);
        assert!(distance(fb.estimate(CUBE).unwrap(), [0.0, 0.3, 0.055]) < 1e-9, "carried: {:?}", fb.estimate(CUBE));
        // Let go above the zone: it dropped, the hand still over it. The
        // cameras' sightings (under 4 cm from the carried estimate) settle it.
        let dropped = BTreeMap::from([(CUBE.to_string(), [0.01, 0.31, 0.02]), zone]);
        for _ in 0..SETTLED_AFTER {
            fb.reference(&task(), &dropped, &at(0.0, 0.3, 0.06), 1.0);
        }
        assert!(near(fb.estimate(CUBE).unwrap(), [0.01, 0.31, 0.02]), "{:?}", fb.estimate(CUBE));
    }

    #[test]
    fn an_unheld_cube_low_on_its_zone_counts_as_delivered() {
        // Fused 3.4 cm high (a cube on a zone's edge): above the 3 cm a lifted
        // cube starts at, but nothing holds it, so it rests on the table.
        let objects = BTreeMap::from([(CUBE.to_string(), [0.01, 0.3, 0.034]), (ZONE.to_string(), [0.0, 0.3, 0.0])]);
        let mut fb = ExpertFallback::default();
        assert_eq!(fb.reference(&task(), &objects, &at(0.4, 0.0, 0.2), 1.0), None, "the task is met");
        // Lifted higher than a cube's height it is still to deliver.
        let lifted = BTreeMap::from([(CUBE.to_string(), [0.01, 0.3, 0.06]), (ZONE.to_string(), [0.0, 0.3, 0.0])]);
        let mut fb = ExpertFallback::default();
        assert!(fb.reference(&task(), &lifted, &at(0.4, 0.0, 0.2), 1.0).is_some());
    }

    #[test]
    fn a_zone_with_a_cube_on_it_keeps_its_estimate() {
        let mut fb = ExpertFallback::default();
        for _ in 0..3 {
            fb.reference(
                &task(),
                &BTreeMap::from([(CUBE.to_string(), [0.3, 0.0, 0.02]), (ZONE.to_string(), [0.0, 0.3, 0.0])]),
                &at(0.4, 0.0, 0.2),
                1.0,
            );
        }
        // The cube now lies on the zone (seen there long enough to be
        // believed): the cameras see the zone's rim, 2.3 cm off centre.
        let covered =
            BTreeMap::from([(CUBE.to_string(), [0.0, 0.3, 0.02]), (ZONE.to_string(), [0.015, 0.3 + 0.018, 0.0])]);
        for _ in 0..JUMP_CONFIRM {
            fb.reference(&task(), &BTreeMap::from([(CUBE.to_string(), [0.0, 0.3, 0.02])]), &at(0.4, 0.0, 0.2), 1.0);
        }
        for _ in 0..RECENT {
            fb.reference(&task(), &covered, &at(0.4, 0.0, 0.2), 1.0);
        }
        assert!(near(fb.estimate(ZONE).unwrap(), [0.0, 0.3, 0.0]), "{:?}", fb.estimate(ZONE));
    }

    #[test]
    fn a_pushed_cube_follows_the_hand_without_taking_each_jittery_sighting() {
        let push = TaskAssignment {
            family: "push".into(),
            instruction: "push the red cube to the white zone".into(),
            ..task()
        };
        let yaw = std::f64::consts::FRAC_PI_4; // half of the push yaw (+90 deg), for the quaternion
        let tool = |x: f64| Pose { position: [x, 0.0, 0.022], orientation: [yaw.cos(), 0.0, 0.0, yaw.sin()] };
        let mut fb = ExpertFallback::default();
        let scene = |cube: Vec3| BTreeMap::from([(CUBE.to_string(), cube), (ZONE.to_string(), [0.0, 0.0, 0.0])]);
        // Seen clearly from afar, then the tool stands at the push start (5 cm behind it, along +x).
        for _ in 0..3 {
            fb.reference(&push, &scene([0.3, 0.0, 0.02]), &Pose { position: [0.6, 0.3, 0.2], ..Pose::IDENTITY }, 0.0);
        }
        fb.reference(&push, &scene([0.3, 0.0, 0.02]), &tool(0.35), 0.0);
        assert_eq!(fb.phase(), Some(Phase::Pushing));
        // The hand pushes 1 cm towards the zone; a camera sees the cube 8 mm aside.
        fb.reference(&push, &scene([0.29, 0.008, 0.02]), &tool(0.34), 0.0);
        let e = fb.estimate(CUBE).unwrap();
        assert!(distance(e, [0.29, 0.0, 0.02]) < 1e-9, "moved with the hand, not aside: {e:?}");
    }

    #[test]
    fn a_far_jump_is_believed_only_near_the_hand_or_once_it_stays_put() {
        let mut fb = ExpertFallback::default();
        let zone = (ZONE.to_string(), [0.0, 0.3, 0.0]);
        let scene = |cube: Vec3| BTreeMap::from([(CUBE.to_string(), cube), zone.clone()]);
        for _ in 0..3 {
            fb.reference(&task(), &scene([0.3, 0.0, 0.02]), &at(0.3, 0.0, 0.1), 1.0);
        }
        // The hand hides the cube; a print's red specks 17 cm away stand in
        // for it, now and then: never believed while the real one shows between.
        for k in 0..10 {
            let sighting = if k % 3 == 2 { [0.3, 0.0, 0.02] } else { [0.15, 0.08, 0.0] };
            fb.reference(&task(), &scene(sighting), &at(0.3, 0.0, 0.1), 1.0);
            assert!(near(fb.estimate(CUBE).unwrap(), [0.3, 0.0, 0.02]), "tick {k}: {:?}", fb.estimate(CUBE));
        }
        // Nor when they report it there steadily, as long as the hand hides the cube.
        for _ in 0..2 * JUMP_CONFIRM {
            fb.reference(&task(), &scene([0.15, 0.08, 0.02]), &at(0.3, 0.0, 0.1), 1.0);
        }
        assert!(near(fb.estimate(CUBE).unwrap(), [0.3, 0.0, 0.02]), "{:?}", fb.estimate(CUBE));
        // Knocked 5 cm, next to the hand: believed at once.
        fb.reference(&task(), &scene([0.35, 0.0, 0.02]), &at(0.3, 0.0, 0.1), 1.0);
        assert!(near(fb.estimate(CUBE).unwrap(), [0.35, 0.0, 0.02]), "{:?}", fb.estimate(CUBE));
    }
}
