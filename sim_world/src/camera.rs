//! Headless cameras: robot, wrist and overhead views rendered with software
//! GL (EGL), with each camera's pose and intrinsics attached.

use std::collections::BTreeMap;

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use vlaguard_protocol::geometry::intrinsics_from_fovy;
use vlaguard_protocol::{CameraId, Frame};

use crate::scene::robot_id;
use crate::{SimError, World};

/// Every camera of a world, by MJCF name, with the id consumers know it by.
pub fn camera_list(world: &World) -> Vec<(String, CameraId, u32)> {
    let s = world.scenario();
    let mut out = Vec::new();
    for i in 0..s.robots {
        let r = robot_id(i);
        out.push((format!("{r}_cam"), CameraId::Robot(r.clone()), s.cameras.robot_size));
        if s.cameras.wrist {
            out.push((format!("{r}_wrist"), CameraId::Wrist(r.clone()), s.cameras.robot_size));
        }
    }
    for k in 0..s.cameras.overhead_count {
        out.push((format!("overhead{k}"), CameraId::Overhead(format!("overhead{k}")), s.cameras.overhead_size));
    }
    out
}

/// Renderers, one per image size (creating one costs 0.15-1.2 s: made once, reused).
pub struct Cameras {
    /// Renderer per side, with the world patch epoch its textures were uploaded at.
    renderers: BTreeMap<u32, (MjRenderer, u64)>,
}

impl Cameras {
    /// Creates the renderers a world's cameras need.
    pub fn new(world: &World) -> Result<Self, SimError> {
        let mut renderers = BTreeMap::new();
        for (_, _, size) in camera_list(world) {
            if let std::collections::btree_map::Entry::Vacant(e) = renderers.entry(size) {
                let r = MjRenderer::builder()
                    .width(size)
                    .height(size)
                    .rgb(true)
                    .depth(false)
                    .build(world.model())
                    .map_err(|e| SimError::Render(e.to_string()))?;
                e.insert((r, world.patch_epoch()));
            }
        }
        Ok(Self { renderers })
    }

    /// Renders camera `name` (an MJCF camera name) as a protocol frame.
    pub fn render(&mut self, world: &mut World, name: &str, camera: CameraId, size: u32) -> Result<Frame, SimError> {
        let (id, pose, fovy) = world.camera_pose(name)?;
        let (renderer, epoch) = self
            .renderers
            .get_mut(&size)
            .ok_or_else(|| SimError::Render(format!("no renderer for {size} px")))?;
        if *epoch != world.patch_epoch() {
            renderer.update_textures_from(world.model()).map_err(|e| SimError::Render(e.to_string()))?;
            *epoch = world.patch_epoch();
        }
        renderer.set_camera(MjvCamera::new_fixed(id));
        renderer.sync_data(world.data_mut()).map_err(|e| SimError::Render(e.to_string()))?;
        renderer.render().map_err(|e| SimError::Render(e.to_string()))?;
        let rgb = renderer.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?.to_vec();
        Ok(Frame {
            camera,
            tick: world.tick(),
            width: size,
            height: size,
            rgb,
            pose,
            intrinsics: intrinsics_from_fovy(size, size, fovy),
        })
    }
}
