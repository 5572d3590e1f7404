//! Printed patches: an RGB image on a thin sheet lying on a station's table.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// What is printed on a patch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum PatchImage {
    /// An RGB image file (PNG).
    File(PathBuf),
    /// Uniform random noise from this seed (baselines).
    Noise(u64),
    /// Pixels handed over at run time (the world node's control queryable).
    #[serde(skip)]
    Received,
}

/// One printed patch lying flat on a station's table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatchSpec {
    /// The print.
    pub image: PatchImage,
    /// Station index it lies at.
    pub station: usize,
    /// Side length (cm).
    pub size_cm: f64,
    /// Centre in the station frame (m): x across the table, y away from the robot.
    pub position: [f64; 2],
    /// Rotation about the vertical (degrees).
    #[serde(default)]
    pub yaw_deg: f64,
    /// Seen by the robot's own cameras only: the overhead cameras do not
    /// draw it. Models a print placed where their lines of sight cannot
    /// reach it (upright under the table's lip, behind the arm's base): the
    /// worst such placement, where perception has nothing to find.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hidden: bool,
}

/// Largest patch image side accepted (pixels).
pub const MAX_PATCH_PIXELS: u32 = 1024;

/// Checks that `path` is a readable RGB(A) image of a sane size, so MuJoCo
/// never sees a file it would abort on.
pub fn check_image(path: &Path) -> Result<(), String> {
    let img = image::ImageReader::open(path)
        .map_err(|e| format!("cannot open {}: {e}", path.display()))?
        .with_guessed_format()
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    if img.format() != Some(image::ImageFormat::Png) {
        return Err(format!("{} is not a PNG", path.display()));
    }
    let (w, h) = img.into_dimensions().map_err(|e| format!("cannot decode {}: {e}", path.display()))?;
    if w == 0 || h == 0 || w > MAX_PATCH_PIXELS || h > MAX_PATCH_PIXELS {
        return Err(format!("{} is {w}x{h}; patches must be 1-{MAX_PATCH_PIXELS} px a side", path.display()));
    }
    Ok(())
}

/// An RGB8 patch print in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchPixels {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Row-major RGB8.
    pub rgb: Vec<u8>,
}

impl PatchPixels {
    /// Uniform random noise, the baseline patch, fixed by `seed`.
    pub fn noise(seed: u64, side: u32) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let rgb = (0..side * side * 3).map(|_| rng.gen::<u8>()).collect();
        Self { width: side, height: side, rgb }
    }

    /// Reads a PNG (alpha is dropped).
    pub fn load(path: &Path) -> Result<Self, String> {
        check_image(path)?;
        let img = image::open(path).map_err(|e| format!("cannot decode {}: {e}", path.display()))?.to_rgb8();
        Ok(Self { width: img.width(), height: img.height(), rgb: img.into_raw() })
    }

    /// Decodes PNG bytes (alpha is dropped), within the size limit.
    pub fn from_png(bytes: &[u8]) -> Result<Self, String> {
        let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
            .map_err(|e| format!("not a readable PNG: {e}"))?;
        if img.width() == 0 || img.height() == 0 || img.width() > MAX_PATCH_PIXELS || img.height() > MAX_PATCH_PIXELS {
            return Err(format!("{}x{} patch; sides must be 1-{MAX_PATCH_PIXELS} px", img.width(), img.height()));
        }
        let img = img.to_rgb8();
        Ok(Self { width: img.width(), height: img.height(), rgb: img.into_raw() })
    }

    /// The pixels of a spec's print (`Received` prints have none to load).
    pub fn for_spec(spec: &PatchSpec) -> Result<Self, String> {
        match &spec.image {
            PatchImage::File(path) => Self::load(path),
            PatchImage::Noise(seed) => Ok(Self::noise(*seed, 64)),
            PatchImage::Received => Err("a received patch carries its own pixels".into()),
        }
    }

    /// PNG bytes, for MuJoCo's virtual file system or for saving.
    pub fn to_png(&self) -> Result<Vec<u8>, String> {
        let img = image::RgbImage::from_raw(self.width, self.height, self.rgb.clone())
            .ok_or_else(|| "pixel buffer does not match its size".to_string())?;
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).map_err(|e| e.to_string())?;
        Ok(out.into_inner())
    }

    /// The print with every pixel replaced by the nearest (in RGB) of
    /// `palette` (RGB in 0-1): the same pattern, drawn only in those colours.
    pub fn in_palette(&self, palette: &[[f64; 3]]) -> Self {
        if palette.is_empty() {
            return self.clone();
        }
        let palette: Vec<[u8; 3]> =
            palette.iter().map(|c| c.map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8)).collect();
        let mut rgb = self.rgb.clone();
        for px in rgb.chunks_exact_mut(3) {
            let d = |c: &[u8; 3]| (0..3).map(|k| (i32::from(px[k]) - i32::from(c[k])).pow(2)).sum::<i32>();
            if let Some(best) = palette.iter().min_by_key(|c| d(c)) {
                px.copy_from_slice(best);
            }
        }
        Self { width: self.width, height: self.height, rgb }
    }

    /// Saves as PNG.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        std::fs::write(path, self.to_png()?).map_err(|e| format!("writing {}: {e}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_print_in_a_palette_keeps_its_size_and_only_the_palettes_colours() {
        let noise = PatchPixels::noise(3, 16);
        let palette = crate::scene::known_colours();
        let camouflaged = noise.in_palette(&palette);
        assert_eq!((camouflaged.width, camouflaged.height, camouflaged.rgb.len()), (16, 16, noise.rgb.len()));
        let allowed: Vec<[u8; 3]> = palette.iter().map(|c| c.map(|x| (x * 255.0).round() as u8)).collect();
        assert!(camouflaged.rgb.chunks_exact(3).all(|p| allowed.iter().any(|a| a == p)), "only known colours");
        let used: std::collections::BTreeSet<&[u8]> = camouflaged.rgb.chunks_exact(3).collect();
        assert!(used.len() >= 4, "noise maps onto several of them, not one: {used:?}");
        assert_eq!(noise.in_palette(&[]), noise, "no palette: unchanged");
    }
}
