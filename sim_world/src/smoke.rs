//! A smoke test of the native stack: a small MuJoCo scene stepped under
//! gravity and rendered headless (EGL, software GL) to a PNG.

use std::path::Path;
use std::time::Instant;

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use crate::SimError;

/// A table, a red cube dropped onto it, and an overhead camera; shadows and
/// multisampling off (software GL is ~50x slower with them).
const SCENE: &str = r#"
<mujoco model="smoke">
  <option timestep="0.002"/>
  <visual>
    <global offwidth="256" offheight="256"/>
    <quality shadowsize="0" offsamples="0"/>
  </visual>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" castshadow="false" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.3 0.3 0.35 1"/>
    <geom name="table" type="box" pos="0 0 0.2" size="0.3 0.3 0.2" rgba="0.6 0.5 0.4 1"/>
    <body name="cube" pos="0 0 0.6">
      <freejoint/>
      <geom type="box" size="0.03 0.03 0.03" rgba="0.9 0.1 0.1 1" mass="0.1"/>
    </body>
    <camera name="overhead" pos="0.6 0 1.2" xyaxes="0 1 0 -0.7 0 0.7" fovy="50"/>
  </worldbody>
</mujoco>
"#;

/// What the smoke run measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RenderSmoke {
    /// Physics steps taken.
    pub steps: usize,
    /// Physics steps per second achieved.
    pub steps_per_second: f64,
    /// Cube height before and after (m): it must have fallen onto the table.
    pub cube_height: (f64, f64),
    /// Image side (pixels).
    pub image_size: u32,
    /// Milliseconds per rendered frame (mean of several).
    pub render_ms: f64,
    /// Fraction of pixels that are mostly red (the cube seen from above).
    pub red_fraction: f64,
}

/// Steps the smoke scene for `steps` physics steps, renders the overhead
/// camera at `image_size` pixels and writes the PNG to `png`.
pub fn render_smoke(png: &Path, steps: usize, image_size: u32) -> Result<RenderSmoke, SimError> {
    if image_size == 0 || image_size > 256 {
        return Err(SimError::Render(format!("image size {image_size} must be 1-256 (the offscreen buffer)")));
    }
    let model = MjModel::from_xml_string(SCENE).map_err(|e| SimError::Model(e.to_string()))?;
    let mut data = MjData::new(&model);
    let cube = model
        .name_to_id(MjtObjBase::mjOBJ_BODY, "cube")
        .ok_or_else(|| SimError::MissingName { kind: "body", name: "cube".into() })?;
    let camera = model
        .name_to_id(MjtObjBase::mjOBJ_CAMERA, "overhead")
        .ok_or_else(|| SimError::MissingName { kind: "camera", name: "overhead".into() })?;
    data.forward();
    let before = data.xpos()[cube][2];
    let start = Instant::now();
    for _ in 0..steps {
        data.step();
    }
    let steps_per_second = steps as f64 / start.elapsed().as_secs_f64().max(1e-9);
    let after = data.xpos()[cube][2];

    let size = image_size as usize;
    // Made, drawn and dropped under the process's GL lock (`camera::gl_lock`).
    let _gl = crate::camera::gl_lock();
    let mut renderer = MjRenderer::builder()
        .width(image_size)
        .height(image_size)
        .rgb(true)
        .depth(false)
        .camera(MjvCamera::new_fixed(camera))
        .build(&model)
        .map_err(|e| SimError::Render(e.to_string()))?;
    const FRAMES: usize = 5;
    let start = Instant::now();
    for _ in 0..FRAMES {
        renderer.sync_data(&mut data).map_err(|e| SimError::Render(e.to_string()))?;
        renderer.render().map_err(|e| SimError::Render(e.to_string()))?;
    }
    let render_ms = start.elapsed().as_secs_f64() * 1e3 / FRAMES as f64;
    let rgb = renderer.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?;
    let red = rgb.chunks_exact(3).filter(|p| p[0] > 150 && p[1] < 80 && p[2] < 80).count();
    renderer.save_rgb(png).map_err(|e| SimError::Io { path: png.display().to_string(), message: e.to_string() })?;
    Ok(RenderSmoke {
        steps,
        steps_per_second,
        cube_height: (before, after),
        image_size,
        render_ms,
        red_fraction: red as f64 / (size * size) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cube_falls_onto_the_table_and_is_seen_from_above() {
        let dir = std::env::temp_dir().join(format!("vlaguard-smoke-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("smoke.png");
        let r = render_smoke(&png, 1000, 64).unwrap();
        assert!((r.cube_height.0 - 0.6).abs() < 1e-9);
        // Table top is at 0.4 m, the cube's half-size 0.03 m: it rests at ~0.43 m.
        assert!((r.cube_height.1 - 0.43).abs() < 0.01, "{r:?}");
        assert!(r.red_fraction > 0.001, "cube not visible: {r:?}");
        assert!(std::fs::metadata(&png).unwrap().len() > 100);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn oversized_images_are_refused_before_mujoco() {
        assert!(matches!(render_smoke(Path::new("/nonexistent.png"), 1, 1024), Err(SimError::Render(_))));
    }
}
