//! The view's channel names, in one place: the layout file
//! (`docs/foxglove/fleet.json`) and the tests name the same.

/// The 3D cell's frame: the world's.
pub const WORLD_FRAME: &str = "world";
/// The cell in 3D (`foxglove.SceneUpdate`).
pub const SCENE: &str = "/cell/scene";
/// Every camera's pose (`foxglove.FrameTransforms`).
pub const TRANSFORMS: &str = "/cell/transforms";
/// Verdict changes, episodes and drops (`foxglove.Log`).
pub const LOG: &str = "/log";

/// Robot `robot`'s own camera, the policy's input (`foxglove.RawImage`).
pub fn camera(robot: &str) -> String {
    format!("/{robot}/camera")
}

/// Robot `robot`'s wrist camera (`foxglove.RawImage`).
pub fn wrist(robot: &str) -> String {
    format!("/{robot}/wrist")
}

/// Overhead camera `id` (`overhead0`...; `foxglove.RawImage`).
pub fn overhead(id: &str) -> String {
    format!("/{id}/camera")
}

/// Robot `robot`'s attention over its camera frame (`foxglove.RawImage`).
pub fn attention(robot: &str) -> String {
    format!("/{robot}/attention")
}

/// Robot `robot`'s scores, statistic, verdict and control mode (JSON).
pub fn scores(robot: &str) -> String {
    format!("/{robot}/scores")
}

/// The image frame of robot `robot`'s camera.
pub fn camera_frame_id(robot: &str) -> String {
    format!("{robot}_camera")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every topic the shipped layout opens is one the view makes for the
    /// demo fleet (4 robots, overhead cameras 0-2): renaming a channel
    /// without the layout fails here, not in front of the operator.
    #[test]
    fn the_shipped_layout_names_only_channels_the_view_makes() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/foxglove/fleet.json");
        let layout: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let mut made: Vec<String> = vec![SCENE.into(), TRANSFORMS.into(), LOG.into()];
        for r in ["r0", "r1", "r2", "r3"] {
            made.extend([camera(r), wrist(r), attention(r), scores(r)]);
        }
        made.extend((0..3).map(|k| overhead(&format!("overhead{k}"))));
        let mut named = Vec::new();
        for (panel, cfg) in layout["configById"].as_object().unwrap() {
            if let Some(t) = cfg["imageMode"]["imageTopic"].as_str() {
                named.push((panel.clone(), t.to_owned()));
            }
            if let Some(t) = cfg["topicToRender"].as_str() {
                named.push((panel.clone(), t.to_owned()));
            }
            for t in cfg["topics"].as_object().into_iter().flat_map(|o| o.keys()) {
                named.push((panel.clone(), t.clone()));
            }
            for p in cfg["paths"].as_array().into_iter().flatten() {
                let path = p["value"].as_str().unwrap();
                let topic = path.split('.').next().unwrap();
                named.push((panel.clone(), topic.to_owned()));
                if topic.ends_with("/scores") {
                    let field = path[topic.len() + 1..].split('.').next().unwrap();
                    let fields =
                        ["statistic", "threshold", "status", "mode", "checks", "tick", "episode", "fail_closed"];
                    assert!(fields.contains(&field), "{panel}: {path} is no field of the scores");
                }
            }
        }
        assert!(named.len() >= 10, "{named:?}");
        for (panel, topic) in &named {
            assert!(made.contains(topic), "{panel} opens {topic}, which the view does not make");
        }
    }
}
