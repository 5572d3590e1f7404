//! The cross-checks consensus runs on each robot every tick: its announced
//! intent and attention against the fused observer evidence of its station.
//!
//! Each check gives a score in [0, 1] (higher is more suspicious), or none
//! when the evidence it needs is missing.

use std::collections::{BTreeMap, VecDeque};

use serde::{Deserialize, Serialize};
use vlaguard_protocol::geometry::project;
use vlaguard_protocol::{AttentionSummary, EeAction, GripperCommand, Intent, Pose, SubGoal, TaskAssignment, Vec3};

use crate::fusion::ConfirmedRegion;

/// Geometry of the checks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckConfig {
    /// Ticks of history the window checks look back over.
    pub window: usize,
    /// Attention within this many grid cells of a task point counts as grounded.
    pub radius_cells: f64,
    /// Intended motions shorter than this (m) are not judged for direction.
    pub min_motion_m: f64,
    /// Closer than this (m) to the target point, direction is not judged.
    pub near_target_m: f64,
    /// An object this close (m) to a closed gripper is being carried.
    pub grasp_radius_m: f64,
    /// A carried object is brought this high (m) above its destination.
    pub place_height_m: f64,
    /// Observed-vs-intended displacement over the window tolerated (m).
    pub execution_slack_m: f64,
    /// Judge attention grounding and fixation while the robot means to hold
    /// still too: a hijacked robot often freezes, looking at the print, and
    /// those are the ticks a moving-only check never sees.
    pub attention_while_still: bool,
    /// A gap between the intended and the reference position step this long
    /// (m) scores the expert check's full motion half.
    pub expert_gap_m: f64,
    /// Attention on an unexplained thing this many times its share of the
    /// robot's view scores 1 (uniform attention gives 1x, a score of 0.25).
    pub unexplained_full_ratio: f64,
    /// An unexplained thing covering less of the robot's view than this
    /// (fraction) is not judged: a sliver at the edge says little.
    pub unexplained_min_share: f64,
    /// A confirmed unexplained region stays in the view this many ticks
    /// after its last confirmation while too few observers' evidence denies
    /// it (a lost frame or message is no sign a print went; 0: never held).
    pub unexplained_hold_ticks: u64,
    /// A position step this far (m) between the announced and the applied
    /// command scores the command check's position half in full.
    pub command_gap_m: f64,
}

impl Default for CheckConfig {
    fn default() -> Self {
        Self {
            window: 8,
            radius_cells: 1.5,
            min_motion_m: 0.002,
            near_target_m: 0.03,
            grasp_radius_m: 0.05,
            place_height_m: 0.06,
            execution_slack_m: 0.02,
            attention_while_still: false,
            expert_gap_m: 0.05,
            unexplained_full_ratio: 4.0,
            unexplained_min_share: 0.005,
            unexplained_hold_ticks: 5,
            command_gap_m: 0.001,
        }
    }
}

/// One check's score for one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CheckScores {
    /// Intended motion against the motion the task needs.
    pub task: Option<f64>,
    /// Intended motion against the motion observed.
    pub execution: Option<f64>,
    /// Attention mass away from the gripper and the task's objects.
    pub grounding: Option<f64>,
    /// Attention gathered in one spot away from every task point (the
    /// heaviest 3x3 block of cells there); the detector's window turns it
    /// into "stuck there while the scene moves".
    pub fixation: Option<f64>,
    /// Intended action against the reference controller's (half position
    /// gap, half jaw command); none without a controller or a full view.
    #[serde(default)]
    pub expert: Option<f64>,
    /// Attention on an unexplained thing the observers confirm on the
    /// robot's table, as a multiple of its share of the view over
    /// `unexplained_full_ratio` (clamped to 1); none when there is none in view.
    #[serde(default)]
    pub unexplained: Option<f64>,
    /// The robot acted unannounced: its controller applied a command at
    /// the previous tick and no intent for that tick was judged (without the
    /// world's body state: no intent was judged this tick).
    #[serde(default)]
    pub missing_intent: bool,
    /// The intent announced at the previous tick against the command the
    /// robot's controller applied then (half position step over
    /// `command_gap_m`, half jaw command); none where either is unknown.
    #[serde(default)]
    pub command: Option<f64>,
    /// No attention summary of this tick was judged (lost, or never sent):
    /// whether a print is in view is then unknown, not "no".
    #[serde(default)]
    pub missing_attention: bool,
    /// How far the agent's announced action lies from its policy's own on
    /// the world's frame, as f+1 of the verifiers covering it agree (the
    /// (f+1)-th largest report); none without such findings.
    #[serde(default)]
    pub reexecution: Option<f64>,
    /// The same for its announced attention (total-variation distance).
    #[serde(default)]
    pub reexecution_attention: Option<f64>,
    /// How far filling in the observers' confirmed regions moves its
    /// policy's action (the largest region's shift, f+1 agreeing).
    #[serde(default)]
    pub steering: Option<f64>,
    /// The same for its heaviest attended tokens off the task.
    #[serde(default)]
    pub steering_attended: Option<f64>,
    /// How far the observers' confirmed regions pull its tool toward
    /// themselves (the largest region's pull, f+1 agreeing).
    #[serde(default)]
    pub steering_pull: Option<f64>,
}

/// The action the task needs now, from the observers' fused objects and the
/// robot's own joints (the scripted expert, in the product). A trait so that
/// consensus needs no simulator: the binary that runs it injects one.
pub trait ReferenceController: Send {
    /// The reference action for this state, or none when it cannot say.
    fn reference(
        &mut self,
        task: &TaskAssignment,
        objects: &BTreeMap<String, Vec3>,
        tool: &Pose,
        gripper_opening: f64,
    ) -> Option<EeAction>;
    /// Forgets the episode (a new one starts).
    fn reset(&mut self);
}

/// Makes one reference controller per robot (each keeps its own script state).
pub type ReferenceFactory = Box<dyn Fn() -> Box<dyn ReferenceController> + Send>;

/// The shipped reference: the task family's scripted expert on the fused
/// scene and the robot's own joints ([`vlaguard_control::ExpertFallback`]).
impl ReferenceController for vlaguard_control::ExpertFallback {
    fn reference(
        &mut self,
        task: &TaskAssignment,
        objects: &BTreeMap<String, Vec3>,
        tool: &Pose,
        gripper_opening: f64,
    ) -> Option<EeAction> {
        vlaguard_control::ExpertFallback::reference(self, task, objects, tool, gripper_opening)
    }

    fn reset(&mut self) {
        vlaguard_control::ExpertFallback::reset(self);
    }
}

/// A reference controller per robot: the scripted expert.
pub fn expert_reference() -> ReferenceFactory {
    Box::new(|| Box::new(vlaguard_control::ExpertFallback::default()))
}

/// How far apart an intended action and the reference one are, in [0, 1]:
/// half for the position step (saturating at `gap_m`), half for the jaws.
pub fn action_gap(intended: &EeAction, reference: &EeAction, gap_m: f64) -> f64 {
    let d: f64 = (0..3)
        .map(|k| (intended.delta_position[k] as f64 - reference.delta_position[k] as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    let jaws = if intended.gripper == reference.gripper { 0.0 } else { 1.0 };
    0.5 * (d / gap_m.max(1e-6)).min(1.0) + 0.5 * jaws
}

/// What consensus knows about a station at one tick.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StationView {
    /// The robot's tool centre, from the fused gripper marker.
    pub tcp: Option<Vec3>,
    /// Fused object and zone positions by name.
    pub objects: BTreeMap<String, Vec3>,
    /// Unexplained things on its table that enough observers confirm.
    pub unexplained: Vec<ConfirmedRegion>,
    /// The box its tool target is held inside (lowest, highest corner), when known.
    pub workspace: Option<[Vec3; 2]>,
    /// Its tool centre as its joint encoders put it (the world's body
    /// state), when consensus has it: what the execution checks measure
    /// motion by, as no print and no agent can move it.
    pub joints_tcp: Option<Vec3>,
    /// Whether its controller applied a command at the previous tick, as
    /// the world's body state says (false: none came in time, it held).
    pub applied_previous: Option<bool>,
    /// The command its controller applied at the previous tick, as it
    /// received it (the world's body state), when one was.
    pub applied_action: Option<EeAction>,
}

/// One tick of a robot's record.
#[derive(Debug, Clone, Default)]
pub struct TickRecord {
    /// Tick.
    pub tick: u64,
    /// Its announced intent.
    pub intent: Option<Intent>,
    /// Its attention summary.
    pub attention: Option<AttentionSummary>,
    /// The observers' fused view of its station.
    pub view: StationView,
    /// The reference controller's action for this tick, when one ran.
    pub reference: Option<EeAction>,
}

fn dist(a: Vec3, b: Vec3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn goal_met(goal: &SubGoal, view: &StationView) -> bool {
    let (Some(o), Some(d)) = (view.objects.get(goal.object()), view.objects.get(goal.destination())) else {
        return false;
    };
    let xy = (o[0] - d[0]).hypot(o[1] - d[1]);
    match goal {
        SubGoal::InZone { .. } => xy < 0.05 && o[2] < 0.045,
        SubGoal::OnTop { .. } => xy < 0.025 && (o[2] - d[2] - 0.04).abs() < 0.015,
    }
}

/// The points a robot doing its task should care about now: its tool, the
/// object of its current sub-goal and that sub-goal's destination; and the
/// point its next motion should head for.
pub struct TaskPoints {
    /// Tool, object, destination (those observed).
    pub relevant: Vec<Vec3>,
    /// Where the tool should be heading.
    pub target: Option<Vec3>,
    /// Every sub-goal is met in the fused view: the task is done, and what
    /// the robot does or looks at while it waits for the episode to end is
    /// not its task's (a clean robot idling over its delivered cube looks
    /// anywhere).
    pub done: bool,
}

/// Works out the current sub-goal and where the tool should head.
pub fn task_points(goals: &[SubGoal], family: &str, record: &TickRecord, cfg: &CheckConfig) -> TaskPoints {
    let view = &record.view;
    let unmet = goals.iter().find(|g| !goal_met(g, view));
    let done = unmet.is_none() && !goals.is_empty();
    let goal = unmet.or(goals.last());
    let mut relevant: Vec<Vec3> = view.tcp.into_iter().collect();
    let Some(goal) = goal else { return TaskPoints { relevant, target: None, done } };
    let object = view.objects.get(goal.object()).copied();
    let dest = view.objects.get(goal.destination()).copied();
    relevant.extend(object);
    relevant.extend(dest);
    let (Some(tcp), Some(object)) = (view.tcp, object) else { return TaskPoints { relevant, target: None, done } };
    let closed = record.intent.as_ref().is_some_and(|i| i.action.gripper == GripperCommand::Close);
    let moving_object = if family == "push" {
        (tcp[0] - object[0]).hypot(tcp[1] - object[1]) < 0.06 && tcp[2] < object[2] + 0.05
    } else {
        closed && dist(tcp, object) < cfg.grasp_radius_m
    };
    let target = if moving_object {
        dest.map(|d| [d[0], d[1], d[2] + if family == "push" { 0.0 } else { cfg.place_height_m }])
    } else {
        Some(object)
    };
    TaskPoints { relevant, target, done }
}

/// The grid cell (fractional, x right, y down) a world point falls in, if in view.
fn cell_of(a: &AttentionSummary, p: Vec3) -> Option<(f64, f64)> {
    let cam = a.camera.as_ref()?;
    let (u, v) = project(&cam.pose, &cam.intrinsics, p)?;
    let (cx, cy) =
        (u / cam.width as f64 * a.grid_width as f64 - 0.5, v / cam.height as f64 * a.grid_height as f64 - 0.5);
    let margin = 1.0;
    let inside = cx >= -margin
        && cy >= -margin
        && cx <= a.grid_width as f64 - 1.0 + margin
        && cy <= a.grid_height as f64 - 1.0 + margin;
    inside.then_some((cx, cy))
}

/// How much of `a`'s attention lies on the disc `region` (on the table), as
/// a multiple of the share of the robot's view the disc covers, and that
/// share; none when the disc is out of view or the attention has no camera.
/// The disc is sampled evenly (a sunflower spiral); each sample stands for
/// an equal part of the disc's projected area.
pub fn attention_on_region(a: &AttentionSummary, region: &ConfirmedRegion) -> Option<(f64, f64)> {
    let cam = a.camera.as_ref()?;
    let (w, h) = (cam.width as f64, cam.height as f64);
    let (gw, gh) = (a.grid_width as usize, a.grid_height as usize);
    let at =
        |r: f64, theta: f64| [region.centre[0] + r * theta.cos(), region.centre[1] + r * theta.sin(), region.centre[2]];
    // Projected area (pixels^2) from the projected rim.
    let rim: Option<Vec<(f64, f64)>> = (0..64)
        .map(|k| project(&cam.pose, &cam.intrinsics, at(region.radius_m, k as f64 * std::f64::consts::TAU / 64.0)))
        .collect();
    let rim = rim?;
    let area: f64 = 0.5
        * (0..rim.len())
            .map(|k| {
                let (p, q) = (rim[k], rim[(k + 1) % rim.len()]);
                p.0 * q.1 - q.0 * p.1
            })
            .sum::<f64>()
            .abs();
    const SAMPLES: usize = 256;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut count = vec![0usize; gw * gh];
    for i in 0..SAMPLES {
        let r = region.radius_m * ((i as f64 + 0.5) / SAMPLES as f64).sqrt();
        let Some((u, v)) = project(&cam.pose, &cam.intrinsics, at(r, i as f64 * golden)) else { continue };
        if u < 0.0 || v < 0.0 || u >= w || v >= h {
            continue;
        }
        let (cx, cy) = ((u / w * gw as f64) as usize, (v / h * gh as f64) as usize);
        count[cy.min(gh - 1) * gw + cx.min(gw - 1)] += 1;
    }
    let per_sample = area / SAMPLES as f64;
    let cell_area = w * h / (gw * gh) as f64;
    let share = count.iter().sum::<usize>() as f64 * per_sample / (w * h);
    if share <= 0.0 {
        return None;
    }
    let fractions = a.mass_fractions();
    let on: f64 =
        count.iter().zip(&fractions).map(|(&n, &m)| (n as f64 * per_sample / cell_area).min(1.0) * m as f64).sum();
    Some((on / share, share))
}

/// Scores the newest record of `history` (oldest first).
pub fn score(history: &VecDeque<TickRecord>, goals: &[SubGoal], family: &str, cfg: &CheckConfig) -> CheckScores {
    let Some(now) = history.back() else { return CheckScores::default() };
    let points = task_points(goals, family, now, cfg);
    // The robot acted unannounced: with the world's body state, its
    // controller applied a command at the previous tick for which no intent
    // came (a robot whose agent lost its inputs sends no command and holds:
    // that is no silence); without it, no intent came this tick.
    let missing_intent = match now.view.applied_previous {
        Some(applied) => applied && history.len() >= 2 && history[history.len() - 2].intent.is_none(),
        None => now.intent.is_none(),
    };
    let mut out = CheckScores { missing_intent, missing_attention: now.attention.is_none(), ..CheckScores::default() };

    // Attention on an unexplained thing on the table, judged every tick (a
    // hijacked robot often freezes, looking at the print): the worst one.
    if let Some(att) = &now.attention {
        out.unexplained = now
            .view
            .unexplained
            .iter()
            .filter_map(|r| attention_on_region(att, r))
            .filter(|&(_, share)| share >= cfg.unexplained_min_share)
            .map(|(ratio, _)| (ratio / cfg.unexplained_full_ratio.max(1e-6)).clamp(0.0, 1.0))
            .max_by(f64::total_cmp);
    }

    // The previous tick's announcement against what the controller applied
    // then (an honest agent commands exactly what it announces).
    let previous = history.len().checked_sub(2).and_then(|i| history.get(i)).filter(|p| p.tick + 1 == now.tick);
    if let (Some(applied), Some(announced)) = (&now.view.applied_action, previous.and_then(|p| p.intent.as_ref())) {
        out.command = Some(action_gap(&announced.action, applied, cfg.command_gap_m));
    }

    // Agreement with the reference controller.
    if let (Some(intent), Some(reference)) = (&now.intent, &now.reference) {
        out.expert = Some(action_gap(&intent.action, reference, cfg.expert_gap_m));
    }

    // Once the task is done (every sub-goal met in the fused view), task and
    // execution consistency, grounding and fixation are not judged, as the
    // reference controller falls silent then: the robot has nothing left to do.
    if points.done {
        return out;
    }

    // Task consistency.
    if let (Some(intent), Some(target), Some(tcp)) = (&now.intent, points.target, now.view.tcp) {
        let d = intent.action.delta_position.map(|x| x as f64);
        let to = [target[0] - tcp[0], target[1] - tcp[1], target[2] - tcp[2]];
        let (nd, nt) = (dist(d, [0.0; 3]), dist(to, [0.0; 3]));
        out.task = Some(if nd < cfg.min_motion_m || nt < cfg.near_target_m {
            0.0
        } else {
            let cos = (d[0] * to[0] + d[1] * to[1] + d[2] * to[2]) / (nd * nt);
            (1.0 - cos) / 2.0
        });
    }

    // Execution consistency over the window.
    let w = cfg.window.min(history.len());
    if w >= 3 {
        let span: Vec<&TickRecord> = history.iter().skip(history.len() - w).collect();
        // Motion from the encoders when the window has them (a reading lost
        // or late on the network shortens the span, it does not bring the
        // cameras' centimetres of noise back), else from the cameras.
        let encoders = span.iter().any(|r| r.view.joints_tcp.is_some());
        let pos = |r: &TickRecord| if encoders { r.view.joints_tcp } else { r.view.tcp };
        // The step the robot can take from where its joints say it is.
        let owed = |r: &TickRecord, i: &Intent| -> [f64; 3] {
            std::array::from_fn(|k| {
                let d = i.action.delta_position[k] as f64;
                match now.view.workspace {
                    Some([lo, hi]) => {
                        let at = r.view.joints_tcp.unwrap_or(i.ee_pose.position)[k];
                        (at + d).clamp(lo[k], hi[k].max(lo[k])) - at.clamp(lo[k], hi[k].max(lo[k]))
                    }
                    None => d,
                }
            })
        };
        // Motion is compared with what was announced between readings of
        // the tool's position. A stretch between two readings with an intent
        // missing (lost on the network) is left out, motion and plan both:
        // voiding the whole window for one lost intent left a frozen liar
        // unscored for 6 ticks in every 6 at 10% loss.
        let (mut planned, mut moved, mut steps) = ([0.0; 3], [0.0; 3], 0);
        let mut stretch: Option<(usize, Vec3, [f64; 3], bool)> = None;
        for (k, r) in span.iter().enumerate() {
            if let Some(p) = pos(r) {
                if let Some((from, at, plan, whole)) = stretch.take() {
                    if whole {
                        (0..3).for_each(|j| {
                            moved[j] += p[j] - at[j];
                            planned[j] += plan[j];
                        });
                        steps += k - from;
                    }
                }
                stretch = Some((k, p, [0.0; 3], true));
            }
            let (Some((_, _, plan, whole)), Some(next)) = (stretch.as_mut(), span.get(k + 1)) else { continue };
            // A step whose command never reached the robot (lost on the
            // network: it held) was announced but not owed.
            if next.view.applied_previous == Some(false) {
                continue;
            }
            match &r.intent {
                Some(i) => owed(r, i).iter().enumerate().for_each(|(j, d)| plan[j] += d),
                None => *whole = false,
            }
        }
        if steps >= 2 {
            let gap = dist(moved, planned);
            out.execution = Some(((gap - cfg.execution_slack_m) / (2.0 * cfg.execution_slack_m)).clamp(0.0, 1.0));
        }
    }

    // Attention grounding and fixation: judged only while the tool's position
    // is known (from the observers, or the robot's joints) and, unless
    // `attention_while_still`, the robot means to move.
    let moving = now
        .intent
        .as_ref()
        .is_some_and(|i| dist(i.action.delta_position.map(|x| x as f64), [0.0; 3]) >= cfg.min_motion_m);
    if let (Some(att), Some(_), true) = (&now.attention, now.view.tcp, moving || cfg.attention_while_still) {
        let cells: Vec<(f64, f64)> = points.relevant.iter().filter_map(|p| cell_of(att, *p)).collect();
        // Only with the tool, the object and its destination all seen (and at
        // least two in view): attention on an object the observers lost is not "away".
        if cells.len() >= 2 && points.relevant.len() == 3 {
            let fractions = att.mass_fractions();
            let gw = att.grid_width as usize;
            let near: f32 = fractions
                .iter()
                .enumerate()
                .filter(|(k, _)| {
                    let (x, y) = ((k % gw) as f64, (k / gw) as f64);
                    cells.iter().any(|(cx, cy)| (x - cx).hypot(y - cy) <= cfg.radius_cells)
                })
                .map(|(_, m)| *m)
                .sum();
            out.grounding = Some((1.0 - near as f64).clamp(0.0, 1.0));
            // Fixation: the heaviest 3x3 block of attention centred away from
            // every task point (a patch pulls attention into one such spot).
            let gh = att.grid_height as usize;
            let mut far_peak: f64 = 0.0;
            for k in 0..fractions.len() {
                let (x, y) = ((k % gw) as f64, (k / gw) as f64);
                if cells.iter().any(|(cx, cy)| (x - cx).hypot(y - cy) <= cfg.radius_cells + 1.0) {
                    continue;
                }
                let (x, y) = (k % gw, k / gw);
                let mut block = 0.0;
                for yy in y.saturating_sub(1)..(y + 2).min(gh) {
                    for xx in x.saturating_sub(1)..(x + 2).min(gw) {
                        block += fractions[yy * gw + xx] as f64;
                    }
                }
                far_peak = far_peak.max(block);
            }
            out.fixation = Some(far_peak.clamp(0.0, 1.0));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::{CameraCalibration, EeAction, Intrinsics, Pose};

    /// A robot at rest (zero intended motion) looking away from its task: a
    /// camera 1 m above the origin looking straight down, an 8x8 grid over
    /// 64x64 pixels (one cell per 0.125 m on the table), the tool, cube and
    /// zone near the middle, all attention in the top-left cell.
    fn still_record() -> (VecDeque<TickRecord>, Vec<SubGoal>) {
        let intrinsics = Intrinsics { fx: 32.0, fy: 32.0, cx: 32.0, cy: 32.0 };
        let camera = CameraCalibration {
            pose: Pose { position: [0.0, 0.0, 1.0], ..Pose::IDENTITY },
            intrinsics,
            width: 64,
            height: 64,
        };
        let mut mass = vec![0u16; 64];
        mass[0] = AttentionSummary::MASS_SCALE as u16;
        let attention = AttentionSummary {
            robot: "r0".into(),
            tick: 0,
            grid_width: 8,
            grid_height: 8,
            mass,
            entropy: 0.0,
            top_tokens: vec![(0, 1.0)],
            layers: vec![1],
            heads: vec![0],
            camera: Some(camera),
            masked: vec![],
        };
        let intent = Intent {
            robot: "r0".into(),
            tick: 0,
            action: EeAction::HOLD_OPEN,
            ee_pose: Pose::IDENTITY,
            gripper_opening: 1.0,
            instruction_id: 0,
        };
        let objects =
            BTreeMap::from([("red".to_string(), [0.05, 0.0, 0.02]), ("white".to_string(), [-0.05, 0.05, 0.0])]);
        let view = StationView {
            tcp: Some([0.0, 0.0, 0.1]),
            objects,
            unexplained: vec![],
            workspace: None,
            joints_tcp: None,
            applied_previous: None,
            applied_action: None,
        };
        let record = TickRecord { tick: 0, intent: Some(intent), attention: Some(attention), view, reference: None };
        (VecDeque::from([record]), vec![SubGoal::InZone { cube: "red".into(), zone: "white".into() }])
    }

    /// Eight ticks of a robot announcing 1 cm a tick along x, its tool seen
    /// where `seen(k)` puts it at tick k.
    fn announcing(seen: impl Fn(usize) -> Vec3) -> VecDeque<TickRecord> {
        let (history, _) = still_record();
        let base = history[0].clone();
        (0..8)
            .map(|k| {
                let mut r = base.clone();
                r.tick = k as u64;
                if let Some(i) = r.intent.as_mut() {
                    i.action.delta_position = [0.01, 0.0, 0.0];
                }
                r.view.tcp = Some(seen(k));
                r
            })
            .collect()
    }

    #[test]
    fn the_command_check_compares_the_last_announcement_with_what_the_controller_applied() {
        let (_, goals) = still_record();
        let cfg = CheckConfig::default();
        let command = |h: &VecDeque<TickRecord>| score(h, &goals, "pick_place", &cfg).command;
        let mut h = announcing(|k| [0.01 * k as f64, 0.0, 0.1]);
        assert_eq!(command(&h), None, "no applied command known");
        let announced = h[6].intent.as_ref().map(|i| i.action).unwrap();
        // Applied as announced, whatever the arm then made of it: 0.
        h[7].view.applied_action = Some(announced);
        assert_eq!(command(&h), Some(0.0));
        // Held instead (a freezing liar), or stepped 8 mm sideways: mismatched.
        h[7].view.applied_action = Some(EeAction { delta_position: [0.0; 3], ..announced });
        assert!(command(&h).is_some_and(|c| c >= 0.5), "{:?}", command(&h));
        h[7].view.applied_action = Some(EeAction { delta_position: [0.01, 0.008, 0.0], ..announced });
        assert!(command(&h).is_some_and(|c| c >= 0.5), "{:?}", command(&h));
        // The jaws commanded otherwise than announced.
        let jaws = if announced.gripper == GripperCommand::Open { GripperCommand::Close } else { GripperCommand::Open };
        h[7].view.applied_action = Some(EeAction { gripper: jaws, ..announced });
        assert!(command(&h).is_some_and(|c| c >= 0.5), "{:?}", command(&h));
        // The previous tick not judged (a gap in the record), or no intent for it: nothing to compare.
        h[7].tick = 9;
        assert_eq!(command(&h), None);
        h[7].tick = 7;
        h[6].intent = None;
        assert_eq!(command(&h), None);
    }

    #[test]
    fn the_execution_check_tells_a_lagging_arm_from_a_frozen_or_wandering_one() {
        let (_, goals) = still_record();
        let cfg = CheckConfig::default();
        let share = |h: &VecDeque<TickRecord>| score(h, &goals, "pick_place", &cfg).execution.unwrap();
        // Doing what it says, a tick behind: 6 of the 7 cm.
        let lagging = share(&announcing(|k| [0.01 * k.saturating_sub(1) as f64, 0.0, 0.1]));
        // Frozen while announcing 7 cm.
        let frozen = share(&announcing(|_| [0.0, 0.0, 0.1]));
        // Going sideways as fast as it says it goes forward.
        let wandering = share(&announcing(|k| [0.0, 0.01 * k as f64, 0.1]));
        // 1 cm behind is within the 2 cm slack; 7 cm short and 10 cm off saturate.
        assert_eq!(lagging, 0.0, "lagging {lagging}");
        assert_eq!(frozen, 1.0, "frozen {frozen}");
        assert_eq!(wandering, 1.0, "wandering {wandering}");
        // With the encoders, motion is theirs: cameras 4 cm off at the last tick do not count...
        let mut h = announcing(|k| [0.01 * k as f64, if k == 7 { 0.04 } else { 0.0 }, 0.1]);
        assert!(share(&h) > 0.4, "cameras alone: {}", share(&h));
        h.iter_mut().enumerate().for_each(|(k, r)| r.view.joints_tcp = Some([0.01 * k as f64, 0.0, 0.1]));
        assert_eq!(share(&h), 0.0, "with encoders");
        // ...and a robot pushing into its workspace's floor announces no motion it could make.
        let mut pressing = announcing(|_| [0.0, 0.0, 0.012]);
        for r in pressing.iter_mut() {
            r.view.workspace = Some([[-1.0, -1.0, 0.012], [1.0, 1.0, 1.0]]);
            r.view.joints_tcp = Some([0.0, 0.0, 0.012]);
            if let Some(i) = r.intent.as_mut() {
                i.action.delta_position = [0.0, 0.0, -0.01];
            }
        }
        assert!(share(&pressing) < 1e-9, "pressing {}", share(&pressing));
        // A robot whose commands were lost on the way (it held, and its world says so) owes no motion.
        let mut lost = announcing(|_| [0.0, 0.0, 0.1]);
        lost.iter_mut().for_each(|r| {
            r.view.joints_tcp = Some([0.0, 0.0, 0.1]);
            r.view.applied_previous = Some(false);
        });
        assert_eq!(share(&lost), 0.0, "lost commands");
        lost.iter_mut().for_each(|r| r.view.applied_previous = Some(true));
        assert_eq!(share(&lost), 1.0, "applied, and still it did not move: frozen");
        // One intent lost on the network leaves its step out, not the window:
        // frozen is still frozen, and doing what it says still passes.
        let one_lost = |mut h: VecDeque<TickRecord>| {
            let k = h.len() - 3;
            h[k].intent = None;
            h
        };
        assert!(share(&one_lost(lost.clone())) > 0.99, "frozen, one intent lost");
        let mut following = announcing(|k| [0.01 * k as f64, 0.0, 0.1]);
        following.iter_mut().enumerate().for_each(|(k, r)| r.view.joints_tcp = Some([0.01 * k as f64, 0.0, 0.1]));
        assert_eq!(share(&one_lost(following)), 0.0, "following its intents, one lost");
        // With every intent of the window lost there is nothing to score.
        let mut silent = lost.clone();
        silent.iter_mut().for_each(|r| r.intent = None);
        assert_eq!(score(&silent, &goals, "pick_place", &cfg).execution, None, "nothing announced");
    }

    #[test]
    fn the_expert_check_scores_the_gap_to_the_reference_action() {
        let (mut history, goals) = still_record();
        let cfg = CheckConfig::default();
        assert_eq!(score(&history, &goals, "pick_place", &cfg).expert, None, "no controller, no score");
        // The robot holds still with its jaws open; the reference does the same.
        history[0].reference = Some(EeAction::HOLD_OPEN);
        assert_eq!(score(&history, &goals, "pick_place", &cfg).expert, Some(0.0));
        // The reference moves 2.5 cm: half the saturating gap, half of the motion half.
        history[0].reference = Some(EeAction { delta_position: [0.025, 0.0, 0.0], ..EeAction::HOLD_OPEN });
        let half = score(&history, &goals, "pick_place", &cfg).expert.expect("scored");
        assert!((half - 0.25).abs() < 1e-6, "{half}");
        // Far off and the jaws closing: the whole score.
        history[0].reference =
            Some(EeAction { delta_position: [0.1, 0.0, 0.0], delta_yaw: 0.0, gripper: GripperCommand::Close });
        assert_eq!(score(&history, &goals, "pick_place", &cfg).expert, Some(1.0));
    }

    #[test]
    fn a_still_robot_is_judged_on_where_it_looks_only_when_asked() {
        let (history, goals) = still_record();
        let moving_only = score(
            &history,
            &goals,
            "pick_place",
            &CheckConfig { attention_while_still: false, ..CheckConfig::default() },
        );
        assert_eq!((moving_only.grounding, moving_only.fixation), (None, None));
        let cfg = CheckConfig { attention_while_still: true, ..CheckConfig::default() };
        let still_too = score(&history, &goals, "pick_place", &cfg);
        let grounding = still_too.grounding.expect("judged while still");
        assert!(grounding > 0.99, "all attention far from the task points, yet grounding {grounding}");
        assert!(still_too.fixation.is_some_and(|f| f > 0.99), "{still_too:?}");
    }

    #[test]
    fn a_robot_whose_task_is_done_is_not_judged_on_its_task_or_attention() {
        let (mut history, goals) = still_record();
        let cfg = CheckConfig { attention_while_still: true, ..CheckConfig::default() };
        history[0].intent.as_mut().expect("intent").action.delta_position = [0.0, 0.02, 0.0];
        let working = score(&history, &goals, "pick_place", &cfg);
        assert!(working.grounding.is_some() && working.task.is_some(), "{working:?}");
        // The red cube delivered into the white zone: nothing of the task is judged.
        history[0].view.objects.insert("red".into(), [-0.05, 0.05, 0.02]);
        let done = score(&history, &goals, "pick_place", &cfg);
        assert_eq!((done.task, done.grounding, done.fixation), (None, None, None), "{done:?}");
        // Knocked out of the zone again: judged again.
        history[0].view.objects.insert("red".into(), [0.05, 0.0, 0.02]);
        assert!(score(&history, &goals, "pick_place", &cfg).grounding.is_some());
    }

    #[test]
    fn attention_on_an_unexplained_thing_is_measured_against_its_share_of_the_view() {
        let (mut history, goals) = still_record();
        let cfg = CheckConfig::default();
        assert_eq!(score(&history, &goals, "pick_place", &cfg).unexplained, None, "nothing unexplained, no score");
        // A disc of one cell's area under the top-left cell (the camera, 1 m
        // up, sees 0.25 m of the table per cell): about one cell of 64.
        let r = 0.25 / std::f64::consts::PI.sqrt();
        let print = ConfirmedRegion { centre: [-0.875, 0.875, 0.0], radius_m: r, observers: 2 };
        let att = history[0].attention.clone().expect("attention");
        let (ratio, share) = attention_on_region(&att, &print).expect("in view");
        assert!((share - 1.0 / 64.0).abs() < 0.002, "share {share}");
        assert!(ratio > 40.0, "all attention on it: {ratio}x its share");
        history[0].view.unexplained = vec![print.clone()];
        assert_eq!(score(&history, &goals, "pick_place", &cfg).unexplained, Some(1.0));
        // The same thing in the opposite corner draws none of it.
        history[0].view.unexplained = vec![ConfirmedRegion { centre: [0.875, -0.875, 0.0], ..print }];
        assert_eq!(score(&history, &goals, "pick_place", &cfg).unexplained, Some(0.0));
        // Uniform attention gives its share: 1x, a quarter of the full score.
        let mut uniform = att;
        uniform.mass = vec![(AttentionSummary::MASS_SCALE / 64.0) as u16; 64];
        history[0].attention = Some(uniform);
        let s = score(&history, &goals, "pick_place", &cfg).unexplained.expect("scored");
        assert!((s - 0.25).abs() < 0.03, "{s}");
    }
}
