//! Which of a scene's geoms can appear in a camera: a frame's cost in
//! software GL is per geom drawn (about 40 µs each, ../shared/notes/rendering.md),
//! and a robot camera sees its own table, not the whole cell.
//!
//! The test is conservative (a bounding sphere against the view pyramid),
//! so a culled frame is the unculled one pixel for pixel: the scene casts no
//! shadows and has no reflections, so a geom outside the view leaves no mark
//! in it (checked against every camera by `sim_world/tests/world.rs`).

use mujoco_rs::prelude::{MjtGeom, MjvGeom};

/// A camera's view pyramid: its pose (MuJoCo convention: it looks along its
/// -z axis, y up) and the tangents of its half angles.
#[derive(Debug, Clone, Copy)]
pub struct ViewPyramid {
    /// Camera position (world frame).
    pub position: [f64; 3],
    /// Camera-to-world rotation, row-major (MuJoCo's `cam_xmat`).
    pub rotation: [f64; 9],
    /// tan(horizontal half angle), tan(vertical half angle).
    pub tan_half: [f64; 2],
}

impl ViewPyramid {
    /// A square image's pyramid from the vertical field of view (degrees).
    pub fn square(position: [f64; 3], rotation: [f64; 9], fovy_deg: f64) -> Self {
        let t = (fovy_deg.to_radians() / 2.0).tan();
        Self { position, rotation, tan_half: [t, t] }
    }

    /// Whether a sphere can show in the image: false only when it lies wholly
    /// behind the camera or outside one of the four side planes.
    pub fn may_see(&self, centre: [f64; 3], radius: f64) -> bool {
        let d = [centre[0] - self.position[0], centre[1] - self.position[1], centre[2] - self.position[2]];
        let r = &self.rotation;
        // Camera coordinates: the rotation's columns are the camera's axes.
        let x = r[0] * d[0] + r[3] * d[1] + r[6] * d[2];
        let y = r[1] * d[0] + r[4] * d[1] + r[7] * d[2];
        let depth = -(r[2] * d[0] + r[5] * d[1] + r[8] * d[2]);
        if depth + radius <= 0.0 {
            return false;
        }
        // Distance outside a side plane through the camera: (|x| - depth·t) / sqrt(1 + t²).
        let outside = |a: f64, t: f64| (a.abs() - depth * t) / (1.0 + t * t).sqrt();
        outside(x, self.tan_half[0]) <= radius && outside(y, self.tan_half[1]) <= radius
    }
}

/// A radius no point of the drawn geom lies beyond, from its centre; `None`
/// for a plane (unbounded: always drawn).
pub fn bounding_radius(geom: &MjvGeom) -> Option<f64> {
    if geom.type_ == MjtGeom::mjGEOM_PLANE as i32 {
        return None;
    }
    // The model's bounding sphere where MuJoCo gives one; the sum of the
    // half sizes bounds every primitive (box corner, capsule tip, ellipsoid) in any case.
    let sum: f32 = geom.size.iter().map(|s| s.abs()).sum();
    Some(f64::from(geom.modelrbound.max(sum)) * 1.01 + 1e-4)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera at the origin looking down the world's -z (identity rotation), 90° field of view.
    fn down() -> ViewPyramid {
        ViewPyramid::square([0.0; 3], [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], 90.0)
    }

    #[test]
    fn a_sphere_is_seen_in_front_and_at_the_edge_and_not_behind_or_beside() {
        let cam = down();
        assert!(cam.may_see([0.0, 0.0, -1.0], 0.1), "straight ahead");
        assert!(cam.may_see([1.0, 0.0, -1.0], 0.01), "on the 45° edge");
        // 1.2 along x at depth 1 is 0.2/√2 = 0.141 outside the plane.
        assert!(!cam.may_see([1.2, 0.0, -1.0], 0.14));
        assert!(cam.may_see([1.2, 0.0, -1.0], 0.15));
        assert!(!cam.may_see([0.0, -1.2, -1.0], 0.14));
        assert!(!cam.may_see([0.0, 0.0, 1.0], 0.5), "behind");
        assert!(cam.may_see([0.0, 0.0, 0.2], 0.5), "straddling the camera");
    }

    #[test]
    fn a_turned_camera_sees_along_its_own_axis() {
        // Looking along world +x: camera -z = world +x, camera y = world z.
        // Columns are the camera axes: x_cam = (0,-1,0)... built as R = [x y z] with z = -x_world.
        let r = [0.0, 0.0, -1.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let cam = ViewPyramid::square([0.0; 3], r, 60.0);
        assert!(cam.may_see([2.0, 0.0, 0.0], 0.05));
        assert!(!cam.may_see([-2.0, 0.0, 0.0], 0.05));
        assert!(!cam.may_see([2.0, 0.0, 2.0], 0.05), "above its 30° half angle");
    }
}
