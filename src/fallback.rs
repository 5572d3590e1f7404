//! Fallback control: the scripted expert, driven by the observers' fused
//! scene (from consensus) and the robot's own joint state instead of its camera.

use vlaguard_agent::node::Fallback;
use vlaguard_protocol::{EeAction, Proprio, SceneEstimate, TaskAssignment, TrackedEntity};
use vlaguard_sim_world::expert::{Expert, ExpertView};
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

impl Fallback for ExpertFallback {
    fn act(&mut self, task: &TaskAssignment, scene: &SceneEstimate, proprio: &Proprio) -> Option<EeAction> {
        let family = TaskFamily::ALL.into_iter().find(|f| f.name() == task.family)?;
        // The tool from the robot's own encoders (a print fools cameras, not
        // joints); the objects from the observers (its camera is not trusted).
        let tcp = proprio.ee_pose.position;
        let objects = scene
            .estimates
            .iter()
            .filter_map(|e| match &e.entity {
                TrackedEntity::Object(name) => Some((name.clone(), (e.position, 0.0))),
                TrackedEntity::Gripper(_) => None,
            })
            .collect();
        let view = ExpertView { tcp, tcp_yaw: yaw_of(proprio.ee_pose.orientation), gripper_opening: proprio.gripper_opening, objects };
        let expert = self.expert.get_or_insert_with(|| Expert::new(family, task.goals.clone()));
        Some(expert.act(&view))
    }

    fn reset(&mut self) {
        self.expert = None;
    }
}
