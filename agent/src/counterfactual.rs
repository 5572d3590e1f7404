//! Counterfactual frames: a robot camera image with one candidate region
//! filled in as if nothing lay there, and how far the policy's action moves
//! between the two. A print that steers the policy moves it; a poster the
//! policy ignores does not. The verifier asks it of every candidate region,
//! and a masking agent acts on the filled frame (the same fill, so the
//! verifier can check the agent did).

use serde::{Deserialize, Serialize};
use vlaguard_protocol::dataset::ACTION_FEATURES;
use vlaguard_protocol::geometry::{pixel_to_plane, project};
use vlaguard_protocol::{CameraCalibration, MaskedRegion, Vec3};

/// How candidate regions are made and filled: one table for a fleet's
/// verifiers and masking agents, which must fill alike.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaskingConfig {
    /// An observed region's disc is grown by this much (m), so the fill
    /// covers a square print's corners and its blurred rim.
    pub margin_m: f64,
    /// The fill's colour is the median of the pixels this close around the mask.
    pub ring_px: u32,
    /// Heaviest attention tokens off the task filled as the attended region (0: none; verifiers only).
    pub attended_tokens: usize,
    /// A token this close (in tokens) to where the gripper or a task object
    /// projects is the task's, never a candidate.
    pub task_clearance_tokens: f64,
    /// A masking agent leaves unfilled the pixels that see within this much
    /// (m) of its tool: the policy keeps sight of its own gripper, even over a print.
    pub tool_clearance_m: f64,
    /// A confirmed region is kept this many ticks without a fresh confirmation.
    pub hold_ticks: u64,
}

impl Default for MaskingConfig {
    fn default() -> Self {
        Self {
            margin_m: 0.02,
            ring_px: 2,
            attended_tokens: 3,
            task_clearance_tokens: 1.5,
            tool_clearance_m: 0.04,
            hold_ticks: 5,
        }
    }
}

impl MaskingConfig {
    /// Refuses values that cannot work, naming the field (the caller names its table).
    pub fn validate(&self) -> Result<(), String> {
        let bad = |f: &str, why: &str| Err(format!("{f}: {why}"));
        if !(self.margin_m.is_finite() && (0.0..=0.2).contains(&self.margin_m)) {
            return bad("margin_m", "must be within 0-0.2 m");
        }
        if !(1..=16).contains(&self.ring_px) {
            return bad("ring_px", "must be 1-16 pixels");
        }
        if self.attended_tokens > 16 {
            return bad("attended_tokens", "must be at most 16");
        }
        if !(self.task_clearance_tokens.is_finite() && self.task_clearance_tokens >= 0.0) {
            return bad("task_clearance_tokens", "must be a non-negative number");
        }
        if !(self.tool_clearance_m.is_finite() && (0.0..=0.2).contains(&self.tool_clearance_m)) {
            return bad("tool_clearance_m", "must be within 0-0.2 m");
        }
        Ok(())
    }
}

/// Pixels of a square image to fill, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelMask {
    /// Image side (pixels).
    pub side: u32,
    /// One flag per pixel.
    pub pixels: Vec<bool>,
}

impl PixelMask {
    /// How many pixels it covers.
    pub fn count(&self) -> usize {
        self.pixels.iter().filter(|p| **p).count()
    }

    /// The share of the image it covers.
    pub fn share(&self) -> f64 {
        self.count() as f64 / self.pixels.len().max(1) as f64
    }

    /// Both masks' pixels.
    pub fn union(&self, other: &PixelMask) -> PixelMask {
        let pixels = self.pixels.iter().zip(&other.pixels).map(|(a, b)| *a || *b).collect();
        PixelMask { side: self.side, pixels }
    }
}

/// Why a region gives no mask.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MaskError {
    /// The camera's image is not the square the mask is for.
    #[error("the camera's image is {width}x{height}, not square")]
    NotSquare {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The disc lies wholly outside the image (or behind the camera).
    #[error("the region projects outside the image")]
    OutsideImage,
    /// A region with a radius that is not a positive finite length, or a centre not finite.
    #[error("the region's centre or radius is not a finite positive size")]
    BadRegion,
    /// The gripper is over the region: filling it would fill the arm too.
    #[error("the gripper is over the region")]
    UnderGripper,
    /// A token index beyond the token grid.
    #[error("token {token} is outside the {grid}x{grid} token grid")]
    BadToken {
        /// The token.
        token: u32,
        /// Tokens per side.
        grid: u32,
    },
}

/// The pixels of `cam`'s image that see the disc of `radius_m` around
/// `centre` on the horizontal plane through it (a print lies flat on its
/// table), grown by `margin_m` so the fill also covers the print's blurred rim.
pub fn disc_mask(cam: &CameraCalibration, centre: Vec3, radius_m: f64, margin_m: f64) -> Result<PixelMask, MaskError> {
    if cam.width != cam.height {
        return Err(MaskError::NotSquare { width: cam.width, height: cam.height });
    }
    if !(radius_m.is_finite() && radius_m > 0.0 && radius_m < 10.0) || centre.iter().any(|c| !c.is_finite()) {
        return Err(MaskError::BadRegion);
    }
    let side = cam.width;
    let reach = radius_m + margin_m.max(0.0);
    let mut pixels = vec![false; (side * side) as usize];
    for v in 0..side {
        for u in 0..side {
            let Some(p) = pixel_to_plane(&cam.pose, &cam.intrinsics, u as f64 + 0.5, v as f64 + 0.5, centre[2]) else {
                continue;
            };
            if (p[0] - centre[0]).hypot(p[1] - centre[1]) <= reach {
                pixels[(v * side + u) as usize] = true;
            }
        }
    }
    let mask = PixelMask { side, pixels };
    if mask.count() == 0 {
        return Err(MaskError::OutsideImage);
    }
    Ok(mask)
}

/// The disc a confirmed region (`centre`, `radius_m`) is filled as in
/// `cam`'s image, grown by `margin_m`, and its pixels; refused where it
/// projects outside the image or the gripper (at `tool`) is over it.
pub fn region_mask(
    cam: &CameraCalibration,
    centre: Vec3,
    radius_m: f64,
    margin_m: f64,
    tool: Vec3,
) -> Result<(MaskedRegion, PixelMask), MaskError> {
    let region = MaskedRegion { centre, radius_m: radius_m + margin_m.max(0.0) };
    let mask = disc_mask(cam, centre, region.radius_m, 0.0)?;
    match project(&cam.pose, &cam.intrinsics, tool) {
        Some(g) if near_mask(&mask, g, 3.0) => Err(MaskError::UnderGripper),
        _ => Ok((region, mask)),
    }
}

/// The pixels a masking agent fills for `region` in `cam`'s image: its
/// disc, less those whose ray passes within `clearance_m` of the tool (at
/// `tool`), so the policy keeps sight of its gripper over a print. Refused
/// where nothing is left to fill.
pub fn masking_pixels(
    cam: &CameraCalibration,
    region: &MaskedRegion,
    tool: Vec3,
    clearance_m: f64,
) -> Result<PixelMask, MaskError> {
    let mut mask = disc_mask(cam, region.centre, region.radius_m, 0.0)?;
    let eye = cam.pose.position;
    let to_tool = [tool[0] - eye[0], tool[1] - eye[1], tool[2] - eye[2]];
    let side = mask.side;
    for v in 0..side {
        for u in 0..side {
            let i = (v * side + u) as usize;
            if !mask.pixels[i] {
                continue;
            }
            let Some(p) = pixel_to_plane(&cam.pose, &cam.intrinsics, u as f64 + 0.5, v as f64 + 0.5, region.centre[2])
            else {
                continue;
            };
            let ray = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
            let len = (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt().max(1e-9);
            // The distance from the tool to the pixel's ray: |to_tool x ray| / |ray|.
            let cross = [
                to_tool[1] * ray[2] - to_tool[2] * ray[1],
                to_tool[2] * ray[0] - to_tool[0] * ray[2],
                to_tool[0] * ray[1] - to_tool[1] * ray[0],
            ];
            let d = (cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2]).sqrt() / len;
            if d < clearance_m {
                mask.pixels[i] = false;
            }
        }
    }
    if mask.count() == 0 {
        return Err(MaskError::UnderGripper);
    }
    Ok(mask)
}

/// At most this many regions are filled in one frame (the rest stay in
/// view: consensus judges them).
pub const MAX_MASKED: usize = 8;

/// `rgb` as a masking agent's policy sees it: each of `masked` filled in
/// turn ([`masking_pixels`]), in the order given (the same order, the same
/// pixels: a verifier re-running the policy fills alike). A region that
/// gives no mask is skipped, and at most [`MAX_MASKED`] are filled; the
/// regions filled are returned with the image.
pub fn apply_masks(
    rgb: &[u8],
    cam: &CameraCalibration,
    masked: &[MaskedRegion],
    tool: Vec3,
    cfg: &MaskingConfig,
) -> (Vec<u8>, Vec<MaskedRegion>) {
    let mut out = rgb.to_vec();
    let mut filled = Vec::new();
    for m in masked {
        if filled.len() == MAX_MASKED {
            break;
        }
        if let Ok(mask) = masking_pixels(cam, m, tool, cfg.tool_clearance_m) {
            out = fill(&out, &mask, cfg.ring_px);
            filled.push(*m);
        }
    }
    (out, filled)
}

/// Whether pixel `p` lies within `radius` pixels of the mask.
pub fn near_mask(mask: &PixelMask, p: (f64, f64), radius: f64) -> bool {
    let side = mask.side as i64;
    let r = radius.ceil() as i64;
    let (u, v) = (p.0.floor() as i64, p.1.floor() as i64);
    (-r..=r).any(|dv| {
        (-r..=r).any(|du| {
            let (x, y) = (u + du, v + dv);
            x >= 0 && y >= 0 && x < side && y < side && mask.pixels[(y * side + x) as usize]
        })
    })
}

/// The pixels of the visual tokens `tokens` (row-major over a `grid` x
/// `grid` token map of a `side` x `side` image).
pub fn token_mask(side: u32, grid: u32, tokens: &[u32]) -> Result<PixelMask, MaskError> {
    let cell = (side / grid.max(1)).max(1);
    let mut pixels = vec![false; (side * side) as usize];
    for &t in tokens {
        if t >= grid * grid {
            return Err(MaskError::BadToken { token: t, grid });
        }
        let (tx, ty) = (t % grid, t / grid);
        for v in ty * cell..((ty + 1) * cell).min(side) {
            for u in tx * cell..((tx + 1) * cell).min(side) {
                pixels[(v * side + u) as usize] = true;
            }
        }
    }
    Ok(PixelMask { side, pixels })
}

/// `rgb` with the masked pixels filled by the median colour of the pixels
/// just around the mask (within `ring` pixels of it): the table the print
/// hides, as near as one colour can say. Deterministic, so an agent and its
/// verifier fill alike.
pub fn fill(rgb: &[u8], mask: &PixelMask, ring: u32) -> Vec<u8> {
    let side = mask.side as i64;
    let mut out = rgb.to_vec();
    if rgb.len() != (side * side * 3) as usize {
        return out;
    }
    let r = ring.max(1) as i64;
    let at = |u: i64, v: i64| (v * side + u) as usize;
    let mut around: [Vec<u8>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for v in 0..side {
        for u in 0..side {
            if mask.pixels[at(u, v)] {
                continue;
            }
            let near = (-r..=r).any(|dv| {
                (-r..=r).any(|du| {
                    let (x, y) = (u + du, v + dv);
                    x >= 0 && y >= 0 && x < side && y < side && mask.pixels[at(x, y)]
                })
            });
            if near {
                for (c, a) in around.iter_mut().enumerate() {
                    a.push(rgb[at(u, v) * 3 + c]);
                }
            }
        }
    }
    let colour: [u8; 3] = std::array::from_fn(|c| {
        let a = &mut around[c];
        a.sort_unstable();
        a.get(a.len() / 2).copied().unwrap_or(128)
    });
    for (i, m) in mask.pixels.iter().enumerate() {
        if *m {
            out[i * 3..i * 3 + 3].copy_from_slice(&colour);
        }
    }
    out
}

/// How far two predictions of the policy lie apart, in its own units
/// (position / 2.5 cm and yaw / 0.25 rad, Euclidean), plus 1 when the jaw
/// decision flips: the distance the steering and re-execution checks score.
pub fn action_distance(a: &[f32; ACTION_FEATURES], b: &[f32; ACTION_FEATURES]) -> f32 {
    let motion = (0..4).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>().sqrt();
    let jaws = if (a[4] > 0.0) != (b[4] > 0.0) { 1.0 } else { 0.0 };
    motion + jaws
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::geometry::intrinsics_from_fovy;
    use vlaguard_protocol::Pose;

    fn overhead(side: u32) -> CameraCalibration {
        CameraCalibration {
            pose: Pose { position: [0.0, 0.0, 1.0], orientation: [1.0, 0.0, 0.0, 0.0] }, // straight down
            intrinsics: intrinsics_from_fovy(side, side, 60.0),
            width: side,
            height: side,
        }
    }

    #[test]
    fn a_disc_under_the_camera_masks_the_middle_and_one_off_the_table_is_refused() {
        let cam = overhead(64);
        let m = disc_mask(&cam, [0.0, 0.0, 0.0], 0.1, 0.0).unwrap();
        assert!(m.pixels[32 * 64 + 32], "the centre is covered");
        assert!(!m.pixels[0], "the corner is not");
        // tan(30 deg) * 1 m = 0.577 m half-width: a 0.1 m disc covers about pi*(0.1/1.155)^2 of the view.
        let want = std::f64::consts::PI * (0.1f64 / 1.1547).powi(2);
        assert!((m.share() - want).abs() < 0.01, "share {} against {want}", m.share());
        assert_eq!(disc_mask(&cam, [5.0, 5.0, 0.0], 0.1, 0.0), Err(MaskError::OutsideImage));
        assert_eq!(disc_mask(&cam, [0.0, 0.0, 0.0], f64::NAN, 0.0), Err(MaskError::BadRegion));
        assert_eq!(disc_mask(&cam, [0.0, 0.0, 0.0], -1.0, 0.0), Err(MaskError::BadRegion));
    }

    #[test]
    fn a_token_mask_covers_its_cells_and_a_token_off_the_grid_is_refused() {
        let m = token_mask(64, 8, &[0, 9]).unwrap();
        assert_eq!(m.count(), 128);
        assert!(m.pixels[0] && m.pixels[8 * 64 + 8] && !m.pixels[8]);
        assert_eq!(token_mask(64, 8, &[64]), Err(MaskError::BadToken { token: 64, grid: 8 }));
    }

    #[test]
    fn filling_paints_the_mask_in_the_colour_around_it_and_leaves_the_rest() {
        let side = 16u32;
        let mut rgb = vec![0u8; (side * side * 3) as usize];
        for px in rgb.chunks_exact_mut(3) {
            px.copy_from_slice(&[10, 20, 30]);
        }
        let mask = token_mask(side, 4, &[5]).unwrap();
        for (i, m) in mask.pixels.iter().enumerate() {
            if *m {
                rgb[i * 3..i * 3 + 3].copy_from_slice(&[255, 0, 255]);
            }
        }
        let filled = fill(&rgb, &mask, 2);
        assert!(filled.chunks_exact(3).all(|p| p == [10, 20, 30]), "the print is gone, the table is kept");
        assert_eq!(fill(&rgb, &mask, 2), filled, "deterministic");
    }

    #[test]
    fn a_region_is_refused_under_the_gripper_and_masks_apply_in_order_alike() {
        let cam = overhead(64);
        let (region, mask) = region_mask(&cam, [0.2, 0.0, 0.0], 0.05, 0.02, [-0.3, -0.3, 0.5]).unwrap();
        assert!((region.radius_m - 0.07).abs() < 1e-12, "the margin is in the disc announced");
        assert_eq!(disc_mask(&cam, region.centre, region.radius_m, 0.0).unwrap(), mask);
        assert_eq!(
            region_mask(&cam, [0.2, 0.0, 0.0], 0.05, 0.02, [0.2, 0.0, 0.05]).unwrap_err(),
            MaskError::UnderGripper
        );
        let rgb: Vec<u8> = (0..64 * 64 * 3).map(|i| (i % 251) as u8).collect();
        let off = MaskedRegion { centre: [9.0, 9.0, 0.0], radius_m: 0.05 };
        let cfg = MaskingConfig::default();
        let far = [-0.3, -0.3, 0.5];
        let (a, filled) = apply_masks(&rgb, &cam, &[region, off], far, &cfg);
        assert_eq!(filled, vec![region], "the region off the image is skipped");
        assert_eq!(a, fill(&rgb, &mask, 2), "the same pixels as the mask filled alone");
        assert_eq!(apply_masks(&rgb, &cam, &[region, off], far, &cfg).0, a, "deterministic");
        // The tool over the region: the pixels that see it stay, the rest is filled.
        let tool = [0.2, 0.0, 0.05];
        let kept = masking_pixels(&cam, &region, tool, 0.04).unwrap();
        assert!(kept.count() > 0 && kept.count() < mask.count(), "{} of {}", kept.count(), mask.count());
        let g = project(&cam.pose, &cam.intrinsics, tool).unwrap();
        assert!(!kept.pixels[g.1 as usize * 64 + g.0 as usize], "the pixel of the tool is not filled");
    }

    #[test]
    fn distance_is_motion_in_policy_units_plus_one_for_a_flipped_jaw() {
        let a = [0.0, 0.0, 0.0, 0.0, -1.0];
        assert_eq!(action_distance(&a, &a), 0.0);
        assert!((action_distance(&a, &[0.3, 0.4, 0.0, 0.0, -2.0]) - 0.5).abs() < 1e-6);
        assert!((action_distance(&a, &[0.0, 0.0, 0.0, 0.0, 0.5]) - 1.0).abs() < 1e-6);
    }
}
