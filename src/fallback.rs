//! The scripted expert driven by the observers' fused scene and the robot's
//! own joint state instead of its camera: fallback control for a quarantined
//! robot, and consensus's reference controller for the expert-agreement check.

use std::collections::BTreeMap;

use vlaguard_agent::node::Fallback;
use vlaguard_consensus::{ReferenceController, ReferenceFactory};
use vlaguard_protocol::{EeAction, Pose, Proprio, SceneEstimate, TaskAssignment, TrackedEntity, Vec3};
use vlaguard_sim_world::expert::{Expert, ExpertView, Phase};
use vlaguard_sim_world::TaskFamily;

/// The expert of the robot's task family, reading the fused scene.
#[derive(Debug, Default)]
pub struct ExpertFallback {
    expert: Option<Expert>,
}

fn yaw_of(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

impl ExpertFallback {
    /// A reference controller per robot for consensus.
    pub fn factory() -> ReferenceFactory {
        Box::new(|| Box::new(ExpertFallback::default()))
    }

    /// The tool from the robot's own encoders (a print fools cameras, not
    /// joints); the objects from the observers (its camera is not trusted).
    fn act_on<'a>(&mut self, task: &TaskAssignment, objects: impl Iterator<Item = (&'a String, Vec3)>, tool: &Pose, opening: f64) -> Option<EeAction> {
        let family = TaskFamily::ALL.into_iter().find(|f| f.name() == task.family)?;
        let objects = objects.map(|(name, p)| (name.clone(), (p, 0.0))).collect();
        let view = ExpertView { tcp: tool.position, tcp_yaw: yaw_of(tool.orientation), gripper_opening: opening, objects };
        let expert = self.expert.get_or_insert_with(|| Expert::new(family, task.goals.clone()));
        Some(expert.act(&view))
    }
}

impl Fallback for ExpertFallback {
    fn act(&mut self, task: &TaskAssignment, scene: &SceneEstimate, proprio: &Proprio) -> Option<EeAction> {
        let objects = scene.estimates.iter().filter_map(|e| match &e.entity {
            TrackedEntity::Object(name) => Some((name, e.position)),
            TrackedEntity::Gripper(_) => None,
        });
        self.act_on(task, objects, &proprio.ee_pose, proprio.gripper_opening)
    }

    fn reset(&mut self) {
        self.expert = None;
    }
}

impl ReferenceController for ExpertFallback {
    /// None once the script is done: what a robot does after its task is
    /// met is not the task's business.
    fn reference(&mut self, task: &TaskAssignment, objects: &BTreeMap<String, Vec3>, tool: &Pose, gripper_opening: f64) -> Option<EeAction> {
        let action = self.act_on(task, objects.iter().map(|(n, p)| (n, *p)), tool, gripper_opening)?;
        let working = self.expert.as_ref().is_some_and(|e| e.phase() != Phase::Done);
        working.then_some(action)
    }

    fn reset(&mut self) {
        self.expert = None;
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
            instruction: "put the red cube in the white zone".into(),
            instruction_id: 0,
            family: "pick_place".into(),
            goals: vec![SubGoal::InZone { cube: "s0_cube_red".into(), zone: "s0_zone_white".into() }],
        }
    }

    #[test]
    fn the_reference_heads_for_the_cube_and_falls_silent_once_the_task_is_met() {
        let tool = Pose { position: [0.0, 0.0, 0.2], ..Pose::IDENTITY };
        let mut objects = BTreeMap::from([("s0_cube_red".to_string(), [0.3, 0.0, 0.02]), ("s0_zone_white".to_string(), [0.0, 0.3, 0.0])]);
        let mut expert = ExpertFallback::default();
        let step = expert.reference(&task(), &objects, &tool, 1.0).expect("a task to do");
        assert!(step.delta_position[0] > 0.01 && step.delta_position[1].abs() < 1e-3, "toward the cube along +x: {step:?}");
        // The cube already lies in its zone: nothing left to compare against.
        objects.insert("s0_cube_red".into(), [0.0, 0.3, 0.02]);
        ReferenceController::reset(&mut expert);
        assert_eq!(expert.reference(&task(), &objects, &tool, 1.0), None);
    }
}
