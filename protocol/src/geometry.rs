//! Pinhole camera geometry shared by every node that reasons about images:
//! the world projects patches into robot views, observers back-project what
//! they see, consensus projects observed positions into a robot's view.
//!
//! Cameras follow MuJoCo's convention: x right, y up, looking along -z.

use crate::messages::{Intrinsics, Pose, Vec3};

fn rotate(q: [f64; 4], v: Vec3) -> Vec3 {
    // v' = q v q*, q = (w, x, y, z).
    let [w, x, y, z] = q;
    let t = [2.0 * (y * v[2] - z * v[1]), 2.0 * (z * v[0] - x * v[2]), 2.0 * (x * v[1] - y * v[0])];
    [
        v[0] + w * t[0] + (y * t[2] - z * t[1]),
        v[1] + w * t[1] + (z * t[0] - x * t[2]),
        v[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

fn conjugate(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Intrinsics of a square-pixel camera of `width` x `height` pixels with vertical field of view `fovy_deg`.
pub fn intrinsics_from_fovy(width: u32, height: u32, fovy_deg: f64) -> Intrinsics {
    let f = (height as f64 / 2.0) / (fovy_deg.to_radians() / 2.0).tan();
    Intrinsics { fx: f, fy: f, cx: width as f64 / 2.0, cy: height as f64 / 2.0 }
}

/// Projects a world point into pixel coordinates (u right, v down; pixel
/// centres at +0.5); `None` when the point is behind the camera.
pub fn project(pose: &Pose, k: &Intrinsics, point: Vec3) -> Option<(f64, f64)> {
    let rel = [point[0] - pose.position[0], point[1] - pose.position[1], point[2] - pose.position[2]];
    let c = rotate(conjugate(pose.orientation), rel);
    let depth = -c[2];
    if depth <= 1e-6 {
        return None;
    }
    Some((k.cx + k.fx * c[0] / depth, k.cy - k.fy * c[1] / depth))
}

/// The world ray through pixel (u, v): origin and unit direction.
pub fn pixel_ray(pose: &Pose, k: &Intrinsics, u: f64, v: f64) -> (Vec3, Vec3) {
    let d = [(u - k.cx) / k.fx, -(v - k.cy) / k.fy, -1.0];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let dir = rotate(pose.orientation, [d[0] / n, d[1] / n, d[2] / n]);
    (pose.position, dir)
}

/// Where the ray through pixel (u, v) meets the horizontal plane z = `height`.
pub fn pixel_to_plane(pose: &Pose, k: &Intrinsics, u: f64, v: f64, height: f64) -> Option<Vec3> {
    let (o, d) = pixel_ray(pose, k, u, v);
    if d[2].abs() < 1e-9 {
        return None;
    }
    let t = (height - o[2]) / d[2];
    (t > 0.0).then(|| [o[0] + t * d[0], o[1] + t * d[1], height])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_and_back_project_agree() {
        // A camera 2 m up looking straight down (identity looks along -z).
        let pose = Pose { position: [0.3, -0.2, 2.0], orientation: [1.0, 0.0, 0.0, 0.0] };
        let k = intrinsics_from_fovy(128, 128, 60.0);
        let p = [0.5, 0.1, 0.02];
        let (u, v) = project(&pose, &k, p).unwrap();
        let back = pixel_to_plane(&pose, &k, u, v, 0.02).unwrap();
        for i in 0..3 {
            assert!((back[i] - p[i]).abs() < 1e-9, "{back:?} vs {p:?}");
        }
        // +x world is image right, +y world is image up for this camera.
        assert!(u > k.cx && v < k.cy);
        assert!(project(&pose, &k, [0.0, 0.0, 3.0]).is_none());
    }
}
