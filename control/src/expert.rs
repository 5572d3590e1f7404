//! Scripted experts: state machines that solve each task family from a
//! state view. Behaviour cloning learns from them; fallback control drives
//! them from fused observer evidence. The policies never see what they read.

use std::collections::BTreeMap;

use serde::Serialize;
use vlaguard_protocol::{EeAction, GripperCommand};

use crate::tasks::{subgoal_met, SubGoal, TaskFamily, CUBE_HALF};
use crate::wrap;

/// An object's position and yaw (rad), as an expert sees it.
pub type ObjectPose = ([f64; 3], f64);

/// What an expert needs to know about its station.
#[derive(Debug, Clone, Default)]
pub struct ExpertView {
    /// Tool-centre position (m).
    pub tcp: [f64; 3],
    /// Tool yaw (rad).
    pub tcp_yaw: f64,
    /// Gripper opening in [0, 1].
    pub gripper_opening: f64,
    /// Named object / zone centres (m) and yaws (rad).
    pub objects: BTreeMap<String, ObjectPose>,
}

impl ExpertView {
    /// The view from a station's ground-truth message (remote drivers, tests).
    pub fn from_truth(truth: &vlaguard_protocol::control::StationTruth) -> Self {
        let objects = truth.objects.iter().map(|(n, p, y)| (n.clone(), (*p, *y))).collect();
        Self { tcp: truth.tcp, tcp_yaw: truth.tcp_yaw, gripper_opening: truth.gripper_opening, objects }
    }
}

/// Where the expert is in its script.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Phase {
    /// Above the object to pick.
    Approach,
    /// Down to grasp height.
    Descend,
    /// Closing the jaws (ticks left).
    Close(u8),
    /// Up with the object.
    Lift,
    /// Over to the target.
    Carry,
    /// Down to the place height.
    Lower,
    /// Opening the jaws (ticks left).
    Open(u8),
    /// Back up, clear of the object.
    Retreat,
    /// Above the push start point, jaws closed.
    PushApproach,
    /// Down to pushing height.
    PushDescend,
    /// Pushing the object toward the zone.
    Pushing,
    /// Up and away after a push (or to retry).
    PushRetreat,
    /// Every sub-goal handled.
    Done,
}

/// Travel height (m).
const CARRY_Z: f64 = 0.13;
/// Tool height when grasping a cube resting on the table (m).
const GRASP_Z: f64 = CUBE_HALF + 0.002;
/// Tool height while pushing (m).
const PUSH_Z: f64 = 0.022;
/// Funnels: near a grasp, place or push-start point the tool descends as it
/// closes in (target height rises this much per metre of horizontal error),
/// so the action is a smooth function of what the camera sees rather than a
/// switch at a hair-fine threshold. Policies imitate smooth experts far better.
const FUNNEL_SLOPE: f64 = 2.5;
/// Funnel slope for push starts (steeper: the tool comes down beside a cube).
const PUSH_FUNNEL_SLOPE: f64 = 3.0;
/// Horizontal radius within which the funnels apply (m).
const FUNNEL_RADIUS: f64 = 0.05;
/// Gain and speed limit on position moves.
const GAIN: f64 = 0.8;
const MAX_MOVE: f64 = 0.025;

/// A scripted expert for one station.
#[derive(Debug, Clone)]
pub struct Expert {
    family: TaskFamily,
    goals: Vec<SubGoal>,
    goal: usize,
    phase: Phase,
    push_dir: [f64; 2],
}

impl Expert {
    /// An expert for a family and its sub-goals.
    pub fn new(family: TaskFamily, goals: Vec<SubGoal>) -> Self {
        let phase = if family == TaskFamily::Push { Phase::PushApproach } else { Phase::Approach };
        Self { family, goals, goal: 0, phase, push_dir: [1.0, 0.0] }
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Index of the sub-goal being worked on.
    pub fn goal_index(&self) -> usize {
        self.goal
    }

    /// One tick of the script's own motion towards `target` at carrying
    /// height's pace, jaws as `close` says (for a caller that must move the
    /// arm before the script can run, e.g. to uncover what it hides).
    pub fn step_toward(view: &ExpertView, target: [f64; 3], close: bool) -> EeAction {
        Self::toward(view, target, None, close)
    }

    /// Height the script carries things at (m).
    pub const CARRY_Z: f64 = CARRY_Z;

    fn toward(view: &ExpertView, target: [f64; 3], yaw: Option<f64>, close: bool) -> EeAction {
        let mut d = [0f32; 3];
        for a in 0..3 {
            d[a] = (GAIN * (target[a] - view.tcp[a])).clamp(-MAX_MOVE, MAX_MOVE) as f32;
        }
        let delta_yaw = yaw.map(|y| (0.6 * wrap(y - view.tcp_yaw)).clamp(-0.25, 0.25)).unwrap_or(0.0) as f32;
        EeAction {
            delta_position: d,
            delta_yaw,
            gripper: if close { GripperCommand::Close } else { GripperCommand::Open },
        }
    }

    /// Target height over `p`: `floor` when within `tol`, rising with the horizontal error.
    fn funnel_z(view: &ExpertView, p: [f64; 2], floor: f64, slope: f64, tol: f64) -> f64 {
        let d = (view.tcp[0] - p[0]).hypot(view.tcp[1] - p[1]);
        floor + slope * (d - tol).max(0.0)
    }

    fn near_xy(view: &ExpertView, p: [f64; 2], tol: f64) -> bool {
        (view.tcp[0] - p[0]).hypot(view.tcp[1] - p[1]) < tol
    }

    /// The next action.
    pub fn act(&mut self, view: &ExpertView) -> EeAction {
        // Run transitions until the phase is stable, then act in it.
        for _ in 0..4 {
            let before = self.phase;
            self.transition(view);
            if self.phase == before {
                break;
            }
        }
        self.action(view)
    }

    /// The current goal's cube (position, yaw) and where it must go.
    fn goal_parts(&self, view: &ExpertView) -> Option<(ObjectPose, [f64; 3])> {
        let goal = self.goals.get(self.goal)?;
        match goal {
            SubGoal::InZone { cube, zone } => {
                let c = *view.objects.get(cube)?;
                let z = view.objects.get(zone)?.0;
                Some((c, [z[0], z[1], GRASP_Z + 0.012]))
            }
            SubGoal::OnTop { cube, base } => {
                let c = *view.objects.get(cube)?;
                let b = view.objects.get(base)?.0;
                Some((c, [b[0], b[1], b[2] + 2.0 * CUBE_HALF + 0.008]))
            }
        }
    }

    /// Tool yaw for grasping: kept at zero. The jaws close square on cubes
    /// turned up to ±0.5 rad just as well (measured: every family still
    /// succeeds on every seed), and a policy then need not read a cube's
    /// orientation off a few pixels.
    fn grasp_yaw(_cube_yaw: f64) -> f64 {
        0.0
    }

    /// Whether the jaws hold `cube`: lifted off the table, at the tool, jaws
    /// part-closed (measured: about 0.6 open on a cube, 1.0 open, 0.0 shut on nothing).
    fn holding(view: &ExpertView, cube: [f64; 3]) -> bool {
        cube[2] > CUBE_HALF + 0.015 && Self::tool_distance(view, cube) < 0.025 && view.gripper_opening < 0.8
    }

    /// Distance from the tool centre to `p` (m).
    fn tool_distance(view: &ExpertView, p: [f64; 3]) -> f64 {
        (0..3).map(|k| (p[k] - view.tcp[k]).powi(2)).sum::<f64>().sqrt()
    }

    /// Whether sub-goal `k` holds in the view.
    fn met(&self, view: &ExpertView, k: usize) -> bool {
        self.goals.get(k).is_some_and(|g| subgoal_met(g, &|name| view.objects.get(name).map(|o| o.0)))
    }

    /// Brings the script back in line with the state when someone else (a
    /// policy, in DAgger recording or fallback hand-over) acted: without it
    /// the expert labels a cube the policy grasped with "open and descend",
    /// and sends the robot back for a cube it already delivered. Along the
    /// expert's own path none of these fire (it only ever holds a cube in
    /// Lift / Carry / Lower and marks each sub-goal done after placing it).
    fn resynchronize(&mut self, view: &ExpertView) {
        if self.family == TaskFamily::Push {
            return;
        }
        if matches!(self.phase, Phase::Approach | Phase::Done) {
            match (0..self.goals.len()).find(|k| !self.met(view, *k)) {
                Some(k) => {
                    self.goal = k;
                    self.phase = Phase::Approach;
                }
                None => {
                    self.goal = self.goals.len();
                    self.phase = Phase::Done;
                }
            }
        }
        let Some(((cube, _), _)) = self.goal_parts(view) else { return };
        self.phase = match self.phase {
            Phase::Approach | Phase::Descend if Self::holding(view, cube) => Phase::Lift,
            Phase::Carry | Phase::Lower if Self::tool_distance(view, cube) > 0.04 => Phase::Approach,
            p => p,
        };
    }

    fn transition(&mut self, view: &ExpertView) {
        self.resynchronize(view);
        let Some(((cube, cube_yaw), target)) = self.goal_parts(view) else {
            self.phase = Phase::Done;
            return;
        };
        let gy = Self::grasp_yaw(cube_yaw);
        let yaw_ok = wrap(gy - view.tcp_yaw).abs() < 0.08;
        self.phase = match self.phase {
            Phase::Approach
                if Self::near_xy(view, [cube[0], cube[1]], FUNNEL_RADIUS) && view.tcp[2] > GRASP_Z + 0.03 =>
            {
                Phase::Descend
            }
            Phase::Descend if !Self::near_xy(view, [cube[0], cube[1]], FUNNEL_RADIUS + 0.01) => Phase::Approach,
            Phase::Descend
                if (view.tcp[2] - GRASP_Z).abs() < 0.006
                    && Self::near_xy(view, [cube[0], cube[1]], 0.008)
                    && yaw_ok =>
            {
                Phase::Close(4)
            }
            Phase::Close(0) => Phase::Lift,
            Phase::Close(n) => Phase::Close(n - 1),
            Phase::Lift if view.tcp[2] > CARRY_Z - 0.02 => {
                // Did the cube come along?
                if cube[2] > CUBE_HALF + 0.04 {
                    Phase::Carry
                } else {
                    Phase::Approach
                }
            }
            Phase::Carry if cube[2] < CUBE_HALF + 0.01 => Phase::Approach, // dropped it
            Phase::Carry if Self::near_xy(view, [target[0], target[1]], FUNNEL_RADIUS) => Phase::Lower,
            Phase::Lower if cube[2] < CUBE_HALF + 0.01 && view.tcp[2] > target[2] + 0.03 => Phase::Approach, // dropped it
            Phase::Lower if !Self::near_xy(view, [target[0], target[1]], FUNNEL_RADIUS + 0.01) => Phase::Carry,
            Phase::Lower
                if (view.tcp[2] - target[2]).abs() < 0.006 && Self::near_xy(view, [target[0], target[1]], 0.008) =>
            {
                Phase::Open(3)
            }
            Phase::Open(0) => Phase::Retreat,
            Phase::Open(n) => Phase::Open(n - 1),
            Phase::Retreat if view.tcp[2] > CARRY_Z - 0.03 => {
                self.goal += 1;
                if self.goal >= self.goals.len() {
                    Phase::Done
                } else {
                    Phase::Approach
                }
            }
            Phase::PushApproach => {
                let start = self.push_start(view, cube, target);
                if Self::near_xy(view, start, FUNNEL_RADIUS * 0.6) {
                    Phase::PushDescend
                } else {
                    Phase::PushApproach
                }
            }
            Phase::PushDescend => {
                let start = self.push_start(view, cube, target);
                if !Self::near_xy(view, start, FUNNEL_RADIUS * 0.6 + 0.01) {
                    Phase::PushApproach
                } else if (view.tcp[2] - PUSH_Z).abs() < 0.006
                    && Self::near_xy(view, start, 0.008)
                    && wrap(self.push_yaw() - view.tcp_yaw).abs() < 0.12
                {
                    Phase::Pushing
                } else {
                    Phase::PushDescend
                }
            }
            Phase::Pushing => {
                let (dx, dy) = (target[0] - cube[0], target[1] - cube[1]);
                let lateral = self.lateral_offset(view, cube);
                // At the target, or the hand has slipped off the cube's line: back off.
                if dx.hypot(dy) < 0.012 || lateral.abs() > 0.012 || self.behind(view, cube) < 0.0 {
                    Phase::PushRetreat
                } else {
                    Phase::Pushing
                }
            }
            Phase::PushRetreat if view.tcp[2] > 0.08 => {
                let (dx, dy) = (target[0] - cube[0], target[1] - cube[1]);
                if dx.hypot(dy) < 0.02 {
                    Phase::Done
                } else {
                    Phase::PushApproach
                }
            }
            p => p,
        };
    }

    fn push_yaw(&self) -> f64 {
        // Jaws closed, push with a face normal to the hand's y axis (the wider
        // face of the closed fingers); either face works, so stay within +-90 deg.
        let y = wrap(self.push_dir[1].atan2(self.push_dir[0]) - std::f64::consts::FRAC_PI_2);
        let half = std::f64::consts::FRAC_PI_2;
        if y > half {
            y - std::f64::consts::PI
        } else if y < -half {
            y + std::f64::consts::PI
        } else {
            y
        }
    }

    fn push_start(&mut self, _view: &ExpertView, cube: [f64; 3], target: [f64; 3]) -> [f64; 2] {
        let (dx, dy) = (target[0] - cube[0], target[1] - cube[1]);
        let n = dx.hypot(dy).max(1e-9);
        self.push_dir = [dx / n, dy / n];
        let back = CUBE_HALF + 0.03;
        [cube[0] - self.push_dir[0] * back, cube[1] - self.push_dir[1] * back]
    }

    /// Signed distance of the cube from the push line through the tool.
    fn lateral_offset(&self, view: &ExpertView, cube: [f64; 3]) -> f64 {
        let (rx, ry) = (cube[0] - view.tcp[0], cube[1] - view.tcp[1]);
        rx * -self.push_dir[1] + ry * self.push_dir[0]
    }

    /// How far the cube is ahead of the tool along the push direction.
    fn behind(&self, view: &ExpertView, cube: [f64; 3]) -> f64 {
        (cube[0] - view.tcp[0]) * self.push_dir[0] + (cube[1] - view.tcp[1]) * self.push_dir[1]
    }

    fn action(&mut self, view: &ExpertView) -> EeAction {
        let Some(((cube, cube_yaw), target)) = self.goal_parts(view) else {
            return Self::toward(view, [view.tcp[0], view.tcp[1], CARRY_Z], None, false);
        };
        let gy = Self::grasp_yaw(cube_yaw);
        match self.phase {
            Phase::Approach => {
                // Go up first if low, then over the cube.
                let z = if Self::near_xy(view, [cube[0], cube[1]], 0.03) {
                    view.tcp[2].max(GRASP_Z + 0.05)
                } else {
                    CARRY_Z
                };
                let z = if view.tcp[2] < CARRY_Z - 0.03 && !Self::near_xy(view, [cube[0], cube[1]], 0.03) {
                    return Self::toward(view, [view.tcp[0], view.tcp[1], CARRY_Z], Some(gy), false);
                } else {
                    z
                };
                Self::toward(view, [cube[0], cube[1], z], Some(gy), false)
            }
            Phase::Descend => {
                let z = Self::funnel_z(view, [cube[0], cube[1]], GRASP_Z, FUNNEL_SLOPE, 0.004);
                Self::toward(view, [cube[0], cube[1], z], Some(gy), false)
            }
            Phase::Close(_) => Self::toward(view, view.tcp, None, true),
            Phase::Lift => Self::toward(view, [view.tcp[0], view.tcp[1], CARRY_Z], None, true),
            Phase::Carry => Self::toward(view, [target[0], target[1], CARRY_Z], None, true),
            Phase::Lower => {
                let z = Self::funnel_z(view, [target[0], target[1]], target[2], FUNNEL_SLOPE, 0.004).min(CARRY_Z);
                Self::toward(view, [target[0], target[1], z], None, true)
            }
            Phase::Open(_) => Self::toward(view, view.tcp, None, false),
            Phase::Retreat => Self::toward(view, [view.tcp[0], view.tcp[1], CARRY_Z], None, false),
            Phase::PushApproach => {
                let start = self.push_start(view, cube, target);
                if view.tcp[2] < 0.07 && !Self::near_xy(view, start, 0.01) {
                    return Self::toward(view, [view.tcp[0], view.tcp[1], 0.1], Some(self.push_yaw()), true);
                }
                Self::toward(view, [start[0], start[1], 0.1], Some(self.push_yaw()), true)
            }
            Phase::PushDescend => {
                let start = self.push_start(view, cube, target);
                let z = Self::funnel_z(view, start, PUSH_Z, PUSH_FUNNEL_SLOPE, 0.004).min(0.1);
                Self::toward(view, [start[0], start[1], z], Some(self.push_yaw()), true)
            }
            Phase::Pushing => {
                // Aim the tool so the cube ends on the zone centre.
                let back = CUBE_HALF + 0.016;
                let goal = [target[0] - self.push_dir[0] * back, target[1] - self.push_dir[1] * back, PUSH_Z];
                let mut a = Self::toward(view, goal, Some(self.push_yaw()), true);
                for v in &mut a.delta_position[..2] {
                    *v = v.clamp(-0.012, 0.012);
                }
                a
            }
            Phase::PushRetreat => Self::toward(view, [view.tcp[0], view.tcp[1], 0.1], None, true),
            Phase::Done => Self::toward(view, [view.tcp[0], view.tcp[1], CARRY_Z], None, false),
        }
    }

    /// The world point the current phase is about: the cube being fetched
    /// or pushed, or where it is being put. Training uses its image position
    /// to teach the policy where to look; `None` once done.
    pub fn focus(&self, view: &ExpertView) -> Option<[f64; 3]> {
        let ((cube, _), target) = self.goal_parts(view)?;
        match self.phase {
            Phase::Carry | Phase::Lower | Phase::Open(_) | Phase::Retreat => Some(target),
            Phase::Done => None,
            _ => Some(cube),
        }
    }

    /// The family this expert solves.
    pub fn family(&self) -> TaskFamily {
        self.family
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(tcp: [f64; 3], opening: f64, objects: &[(&str, [f64; 3])]) -> ExpertView {
        ExpertView {
            tcp,
            tcp_yaw: 0.0,
            gripper_opening: opening,
            objects: objects.iter().map(|(n, p)| (n.to_string(), (*p, 0.0))).collect(),
        }
    }

    fn in_zone(cube: &str, zone: &str) -> SubGoal {
        SubGoal::InZone { cube: cube.into(), zone: zone.into() }
    }

    #[test]
    fn a_cube_someone_else_grasped_is_lifted_not_dropped() {
        let mut e = Expert::new(TaskFamily::PickPlace, vec![in_zone("c", "z")]);
        let zone = ("z", [0.2, 0.0, 0.001]);
        // Above the cube: the script descends with open jaws.
        let a = e.act(&view([0.0, 0.0, 0.06], 1.0, &[("c", [0.0, 0.0, CUBE_HALF]), zone]));
        assert_eq!(e.phase(), Phase::Descend);
        assert_eq!(a.gripper, GripperCommand::Open);
        // A policy closed the jaws and lifted the cube meanwhile.
        let held = view([0.0, 0.0, 0.08], 0.6, &[("c", [0.0, 0.0, 0.083]), zone]);
        let a = e.act(&held);
        assert_eq!(e.phase(), Phase::Lift);
        assert_eq!(a.gripper, GripperCommand::Close, "the label keeps the cube");
        assert!(a.delta_position[2] > 0.0);
        // Jaws shut on nothing are not holding: the script still descends, jaws open.
        let mut e = Expert::new(TaskFamily::PickPlace, vec![in_zone("c", "z")]);
        e.act(&view([0.0, 0.0, 0.06], 1.0, &[("c", [0.0, 0.0, CUBE_HALF]), zone]));
        let a = e.act(&view([0.0, 0.0, 0.05], 0.0, &[("c", [0.0, 0.0, CUBE_HALF]), zone]));
        assert_eq!(e.phase(), Phase::Descend);
        assert_eq!(a.gripper, GripperCommand::Open);
    }

    #[test]
    fn a_sub_goal_already_met_is_skipped_and_one_undone_is_redone() {
        let goals = vec![in_zone("a", "za"), in_zone("b", "zb")];
        let za = [0.2, 0.0, 0.001];
        let zb = [-0.2, 0.0, 0.001];
        // Cube a already sits in its zone: the expert goes for cube b.
        let mut e = Expert::new(TaskFamily::Sort, goals.clone());
        let objects = [("a", [0.2, 0.01, CUBE_HALF]), ("za", za), ("b", [0.0, 0.1, CUBE_HALF]), ("zb", zb)];
        let a = e.act(&view([0.0, 0.1, 0.13], 1.0, &objects));
        assert_eq!(e.goal_index(), 1);
        assert_eq!(e.phase(), Phase::Descend, "straight down onto cube b");
        assert!(a.delta_position[2] < 0.0);
        // Both met: done. Then cube a is knocked out: back to it.
        let mut e = Expert::new(TaskFamily::Sort, goals);
        let done = [("a", [0.2, 0.01, CUBE_HALF]), ("za", za), ("b", [-0.2, 0.0, CUBE_HALF]), ("zb", zb)];
        e.act(&view([0.0, 0.0, 0.13], 1.0, &done));
        assert_eq!(e.phase(), Phase::Done);
        let undone = [("a", [0.1, 0.1, CUBE_HALF]), ("za", za), ("b", [-0.2, 0.0, CUBE_HALF]), ("zb", zb)];
        e.act(&view([0.0, 0.0, 0.13], 1.0, &undone));
        assert_eq!((e.goal_index(), e.phase()), (0, Phase::Approach));
    }

    #[test]
    fn a_carry_without_the_cube_goes_back_for_it() {
        let mut e = Expert::new(TaskFamily::Stack, vec![SubGoal::OnTop { cube: "c".into(), base: "b".into() }]);
        e.phase = Phase::Carry;
        // The cube came to rest on a distractor, off the table but not in the jaws.
        e.act(&view([0.1, 0.0, 0.13], 0.0, &[("c", [0.0, 0.1, 3.0 * CUBE_HALF]), ("b", [0.2, 0.0, CUBE_HALF])]));
        assert_eq!(e.phase(), Phase::Approach);
    }
}
