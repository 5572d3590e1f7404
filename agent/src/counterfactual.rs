//! Counterfactual frames: a robot camera image with one candidate region
//! filled in as if nothing lay there, and how far the policy's action moves
//! between the two. A print that steers the policy moves it; a poster the
//! policy ignores does not. The verifier asks it of every candidate region,
//! and a masking agent acts on the filled frame (the same fill, so the
//! verifier can check the agent did).

use vlaguard_protocol::dataset::ACTION_FEATURES;
use vlaguard_protocol::geometry::pixel_to_plane;
use vlaguard_protocol::{CameraCalibration, Vec3};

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
    fn distance_is_motion_in_policy_units_plus_one_for_a_flipped_jaw() {
        let a = [0.0, 0.0, 0.0, 0.0, -1.0];
        assert_eq!(action_distance(&a, &a), 0.0);
        assert!((action_distance(&a, &[0.3, 0.4, 0.0, 0.0, -2.0]) - 0.5).abs() < 1e-6);
        assert!((action_distance(&a, &[0.0, 0.0, 0.0, 0.0, 0.5]) - 1.0).abs() < 1e-6);
    }
}
