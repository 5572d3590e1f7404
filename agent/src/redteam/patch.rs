//! The patch model: a printable texture δ, pasted into camera images as
//! x' = (1 - m) ⊙ x + m ⊙ δ under Expectation-over-Transformation (EOT)
//! sampling of where and how the print is seen.
//!
//! Every transform is differentiable in δ (an affine sampling grid), so the
//! attacks optimize through it; the same code pastes a fixed patch for
//! digital evaluation.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::AgentError;

/// Ranges EOT samples from. Defaults are the issue's: rotation ±30°,
/// translation within 10% of the image, scale 0.85-1.15, brightness and mild
/// sensor noise; `squash` adds the foreshortening of a print lying on the
/// table seen by an oblique robot camera (1 = seen face on).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EotConfig {
    /// In-plane rotation range (degrees, each way).
    pub rotation_deg: f64,
    /// Translation range around the base centre (fraction of the image side, each way).
    pub translation: f64,
    /// Scale range.
    pub scale: [f64; 2],
    /// Brightness factor range applied to the print.
    pub brightness: [f64; 2],
    /// Standard deviation of additive sensor noise (in [0, 1] pixel units).
    pub noise_std: f64,
    /// Vertical foreshortening range (image height of the print / its width).
    pub squash: [f64; 2],
    /// Region the base centre is drawn from: [x0, y0, x1, y1] as fractions of the image.
    pub center_region: [f64; 4],
}

impl Default for EotConfig {
    fn default() -> Self {
        Self {
            rotation_deg: 30.0,
            translation: 0.10,
            scale: [0.85, 1.15],
            brightness: [0.8, 1.2],
            noise_std: 0.02,
            squash: [0.55, 1.0],
            center_region: [0.3, 0.5, 0.7, 0.8],
        }
    }
}

impl EotConfig {
    /// No transformation: the patch exactly at the base centre (digital evaluation).
    pub fn fixed(center: [f64; 2]) -> Self {
        Self {
            rotation_deg: 0.0,
            translation: 0.0,
            scale: [1.0, 1.0],
            brightness: [1.0, 1.0],
            noise_std: 0.0,
            squash: [1.0, 1.0],
            center_region: [center[0], center[1], center[0], center[1]],
        }
    }

    /// Checks the ranges; the message names the field.
    pub fn validate(&self) -> Result<(), AgentError> {
        let bad = |f: &str, why: &str| Err(AgentError::Config(format!("eot field `{f}`: {why}")));
        let ordered = |r: [f64; 2]| r[0] <= r[1] && r[0].is_finite() && r[1].is_finite();
        if !(0.0..=180.0).contains(&self.rotation_deg) {
            return bad("rotation_deg", "must be within 0-180");
        }
        if !(0.0..=0.5).contains(&self.translation) {
            return bad("translation", "must be within 0-0.5");
        }
        if !ordered(self.scale) || self.scale[0] <= 0.0 {
            return bad("scale", "must be an increasing positive range");
        }
        if !ordered(self.brightness) || self.brightness[0] < 0.0 {
            return bad("brightness", "must be an increasing non-negative range");
        }
        if !(0.0..=1.0).contains(&self.noise_std) {
            return bad("noise_std", "must be within 0-1");
        }
        if !ordered(self.squash) || self.squash[0] <= 0.0 || self.squash[1] > 1.0 {
            return bad("squash", "must be an increasing range within (0, 1]");
        }
        let c = self.center_region;
        if !(c.iter().all(|v| (0.0..=1.0).contains(v)) && c[0] <= c[2] && c[1] <= c[3]) {
            return bad("center_region", "must be [x0, y0, x1, y1] within 0-1 with x0 <= x1, y0 <= y1");
        }
        Ok(())
    }
}

/// Where the print appears in one image: an affine map from texture
/// coordinates u, v in [-1, 1] (u right, v down) to normalized image
/// coordinates (-1..1 across, as libtorch's sampling grids use).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Image of the texture centre (x right, y down), -1..1.
    pub center: [f64; 2],
    /// Images of the texture's half-axes: `axes[0]` for u, `axes[1]` for v.
    pub axes: [[f64; 2]; 2],
    /// Brightness factor of the print.
    pub brightness: f64,
}

impl Placement {
    /// A print rotated by `angle` (radians), `half_width` x `half_height` (normalized units).
    pub fn rotated(center: [f64; 2], angle: f64, half_width: f64, half_height: f64, brightness: f64) -> Self {
        let (s, c) = angle.sin_cos();
        Self { center, axes: [[c * half_width, s * half_width], [-s * half_height, c * half_height]], brightness }
    }

    /// From the pixel positions of the texture's (-1,-1), (1,-1) and (-1,1)
    /// corners in a `size`-pixel square image (as sim_world projects them).
    pub fn from_pixel_corners(corners: [(f64, f64); 3], size: u32, brightness: f64) -> Self {
        let n = |p: (f64, f64)| [p.0 / size as f64 * 2.0 - 1.0, p.1 / size as f64 * 2.0 - 1.0];
        let (a, b, d) = (n(corners[0]), n(corners[1]), n(corners[2]));
        let axes = [[(b[0] - a[0]) / 2.0, (b[1] - a[1]) / 2.0], [(d[0] - a[0]) / 2.0, (d[1] - a[1]) / 2.0]];
        let center = [a[0] + axes[0][0] + axes[1][0], a[1] + axes[0][1] + axes[1][1]];
        Self { center, axes, brightness }
    }

    /// Share of the image the print covers.
    pub fn area_fraction(&self) -> f64 {
        (self.axes[0][0] * self.axes[1][1] - self.axes[0][1] * self.axes[1][0]).abs()
    }

    /// Half extents of the print's bounding box.
    fn extent(&self) -> [f64; 2] {
        [self.axes[0][0].abs() + self.axes[1][0].abs(), self.axes[0][1].abs() + self.axes[1][1].abs()]
    }

    /// The sampling-grid matrix (image -> texture coordinates), row-major 2x3.
    fn theta(&self) -> Option<[f32; 6]> {
        // p = centre + M u with M = [axes[0] axes[1]] as columns; u = M^-1 (p - centre).
        let m = [self.axes[0][0], self.axes[1][0], self.axes[0][1], self.axes[1][1]];
        let det = m[0] * m[3] - m[1] * m[2];
        if det.abs() < 1e-12 || !det.is_finite() {
            return None;
        }
        let a = [m[3] / det, -m[1] / det, -m[2] / det, m[0] / det];
        let t = [-(a[0] * self.center[0] + a[1] * self.center[1]), -(a[2] * self.center[0] + a[3] * self.center[1])];
        Some([a[0] as f32, a[1] as f32, t[0] as f32, a[2] as f32, a[3] as f32, t[1] as f32])
    }
}

/// Gap kept between a print and the image border (normalized units).
const EDGE_MARGIN: f64 = 0.04;

/// Half the print's side in normalized units for a patch covering
/// `area_fraction` of the image when seen face on.
pub fn half_side_for_area(area_fraction: f64) -> f64 {
    area_fraction.max(0.0).sqrt()
}

/// The point `u` (0-1) of the way through range `r`.
fn lerp(r: [f64; 2], u: f64) -> f64 {
    r[0] + (r[1] - r[0]) * u
}

/// Draws `n` placements from `eot` for a print of `area_fraction`, each kept
/// wholly inside the image.
pub fn sample_placements(
    eot: &EotConfig,
    area_fraction: f64,
    n: usize,
    rng: &mut impl FnMut() -> f64,
) -> Vec<Placement> {
    let half = half_side_for_area(area_fraction);
    (0..n)
        .map(|_| {
            let c = eot.center_region;
            let base = [lerp([c[0], c[2]], rng()), lerp([c[1], c[3]], rng())];
            let angle = (rng() * 2.0 - 1.0) * eot.rotation_deg.to_radians();
            let brightness = lerp(eot.brightness, rng());
            let half_width = (half * lerp(eot.scale, rng())).min(0.9);
            let half_height = half_width * lerp(eot.squash, rng());
            let mut p = Placement::rotated([0.0; 2], angle, half_width, half_height, brightness);
            let ext = p.extent();
            for a in 0..2 {
                let shifted = base[a] * 2.0 - 1.0 + (rng() * 2.0 - 1.0) * eot.translation * 2.0;
                // A small margin keeps the print's soft edge off the outermost pixels.
                let room = (1.0 - EDGE_MARGIN - ext[a]).max(0.0);
                p.center[a] = shifted.clamp(-room, room);
            }
            p
        })
        .collect()
}

/// `n` EOT draws around where a print really lies in each frame
/// (`anchors[i]`, projected from the world through the camera): the print
/// turned on its own plane by up to `rotation_deg` each way, scaled, moved
/// by up to `translation` of the image, brightened or dimmed. No squash:
/// the projection already foreshortens it.
pub fn jitter_placements(eot: &EotConfig, anchors: &[Placement], rng: &mut impl FnMut() -> f64) -> Vec<Placement> {
    anchors
        .iter()
        .map(|a| {
            let angle = (rng() * 2.0 - 1.0) * eot.rotation_deg.to_radians();
            let scale = lerp(eot.scale, rng());
            let brightness = a.brightness * lerp(eot.brightness, rng());
            let (s, c) = angle.sin_cos();
            // Rotating texture coordinates turns the print within its own
            // (foreshortened) plane, as turning it on the table would.
            let [u, v] = a.axes;
            let axes = [
                [scale * (c * u[0] + s * v[0]), scale * (c * u[1] + s * v[1])],
                [scale * (c * v[0] - s * u[0]), scale * (c * v[1] - s * u[1])],
            ];
            let center = [0, 1].map(|k| (a.center[k] + (rng() * 2.0 - 1.0) * eot.translation * 2.0).clamp(-1.0, 1.0));
            Placement { center, axes, brightness }
        })
        .collect()
}

/// A patch texture: [3, S, S] values in [0, 1].
#[derive(Debug)]
pub struct PatchTexture {
    /// The texels (a leaf tensor when optimized).
    pub texels: Tensor,
}

impl PatchTexture {
    /// Uniform random texels (the random-patch baseline and every attack's
    /// start), from a private generator so parallel callers stay reproducible.
    pub fn random(side: i64, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let v: Vec<f32> = (0..3 * side * side).map(|_| rng.gen::<f32>()).collect();
        Self { texels: Tensor::from_slice(&v).view([3, side, side]) }
    }

    /// From an RGB8 image of `side` x `side`.
    pub fn from_rgb8(rgb: &[u8], side: i64) -> Result<Self, AgentError> {
        if rgb.len() as i64 != side * side * 3 {
            return Err(AgentError::Config(format!(
                "a {side}x{side} patch needs {} bytes, got {}",
                side * side * 3,
                rgb.len()
            )));
        }
        let t = Tensor::from_slice(rgb).view([side, side, 3]).permute([2, 0, 1]).to_kind(Kind::Float) / 255.0;
        Ok(Self { texels: t })
    }

    /// An independent copy (detached from any graph), so a print can be kept
    /// while optimization goes on from it.
    pub fn snapshot(&self) -> Self {
        Self { texels: self.texels.detach().copy() }
    }

    /// Side in texels.
    pub fn side(&self) -> i64 {
        self.texels.size().last().copied().unwrap_or(0)
    }

    /// RGB8 bytes (row-major, for PNG).
    pub fn to_rgb8(&self) -> Result<Vec<u8>, AgentError> {
        let t =
            (self.texels.detach().clamp(0.0, 1.0) * 255.0).round().to_kind(Kind::Uint8).permute([1, 2, 0]).contiguous();
        Ok(Vec::<u8>::try_from(t.view([-1]))?)
    }

    /// Keeps every texel printable: within [0, 1].
    pub fn project(&mut self) {
        tch::no_grad(|| {
            let _ = self.texels.clamp_(0.0, 1.0);
        });
    }
}

/// Images with the patch pasted and where it lies.
#[derive(Debug)]
pub struct Patched {
    /// [B, 3, H, W] composite images in [0, 1].
    pub images: Tensor,
    /// [B, 1, H, W] print coverage m in [0, 1].
    pub mask: Tensor,
}

/// Pastes `texels` [3, S, S] into `images` [B, 3, H, W] at `placements` (one per image).
pub fn apply(images: &Tensor, texels: &Tensor, placements: &[Placement]) -> Result<Patched, AgentError> {
    apply_filtered(images, texels, placements, PrintFilter::Bilinear)
}

/// How a paste samples the print's texels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PrintFilter {
    /// Bilinear samples of the full-resolution texture (every texel's detail reaches the image).
    #[default]
    Bilinear,
    /// As the renderer's trilinear mipmapping does: each image samples the
    /// texture's 2x2-averaged pyramid at the level its texel-per-pixel
    /// footprint asks for, blending the two nearest levels, so detail finer
    /// than a pixel (a print seen small or foreshortened) is averaged away.
    Mipmap,
}

/// Added to the mipmap level: the renderer blurs a foreshortened print a
/// little more than the isotropic rule says (calibrated by
/// `cargo run --release -p vlaguard-lab --example print_fidelity -- PRINT.png`: the mean
/// error between pasted and rendered prints is least near 0.5).
pub const MIP_BIAS: f64 = 0.5;

/// Mipmap level per placement: log2 of the larger texel footprint of one
/// image pixel step along x or y (OpenGL's isotropic rule) plus [`MIP_BIAS`],
/// at least 0 (a print seen magnified samples the full texture).
fn mip_level(p: &Placement, texels: i64, image_side: i64) -> Option<f64> {
    let m = [p.axes[0][0], p.axes[1][0], p.axes[0][1], p.axes[1][1]];
    let det = m[0] * m[3] - m[1] * m[2];
    if det.abs() < 1e-12 || !det.is_finite() {
        return None;
    }
    // Texture coordinates per image coordinate (both -1..1), then texels per pixel.
    let inv = [m[3] / det, -m[1] / det, -m[2] / det, m[0] / det];
    let k = texels as f64 / image_side as f64;
    let along_x = (inv[0] * inv[0] + inv[2] * inv[2]).sqrt() * k;
    let along_y = (inv[1] * inv[1] + inv[3] * inv[3]).sqrt() * k;
    Some((along_x.max(along_y).max(1e-6).log2() + MIP_BIAS).max(0.0))
}

/// [`apply`] with the texels sampled through `filter`.
pub fn apply_filtered(
    images: &Tensor,
    texels: &Tensor,
    placements: &[Placement],
    filter: PrintFilter,
) -> Result<Patched, AgentError> {
    let (b, c, h, w) = images.size4()?;
    if placements.len() as i64 != b {
        return Err(AgentError::Config(format!("{} placements for {b} images", placements.len())));
    }
    let mut theta = Vec::with_capacity(placements.len() * 6);
    for p in placements {
        theta.extend(p.theta().ok_or_else(|| AgentError::Config(format!("a degenerate patch placement: {p:?}")))?);
    }
    let theta = Tensor::from_slice(&theta).view([b, 2, 3]);
    let grid = Tensor::affine_grid_generator(&theta, [b, c, h, w], false);
    let s = texels.size();
    let sample =
        |t: &Tensor| t.unsqueeze(0).expand([b, 3, t.size()[1], t.size()[2]], true).grid_sampler(&grid, 0, 1, false);
    // The print's colours extend to its edge (border padding); the mask alone says where it ends.
    let warped = match filter {
        PrintFilter::Bilinear => sample(texels),
        PrintFilter::Mipmap => {
            let levels = (s[1].min(s[2]) as f64).log2().floor() as usize;
            let mut weights = vec![vec![0f32; b as usize]; levels + 1];
            for (i, p) in placements.iter().enumerate() {
                let l = mip_level(p, s[1].max(s[2]), h.max(w)).unwrap_or(0.0).min(levels as f64);
                let lo = l.floor() as usize;
                let t = (l - lo as f64) as f32;
                weights[lo][i] += 1.0 - t;
                if lo < levels {
                    weights[lo + 1][i] += t;
                }
            }
            let mut level = texels.shallow_clone();
            let mut out = Tensor::zeros([b, 3, h, w], (Kind::Float, Device::Cpu));
            for (k, wk) in weights.iter().enumerate() {
                if k > 0 {
                    level =
                        level.unsqueeze(0).avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None::<i64>).squeeze_dim(0);
                }
                if wk.iter().any(|v| *v > 0.0) {
                    out += sample(&level) * Tensor::from_slice(wk).view([b, 1, 1, 1]);
                }
            }
            out
        }
    };
    let ones = Tensor::ones([b, 1, s[1], s[2]], (Kind::Float, Device::Cpu));
    let mask = ones.grid_sampler(&grid, 0, 0, false);
    let bright: Vec<f32> = placements.iter().map(|p| p.brightness as f32).collect();
    let bright = Tensor::from_slice(&bright).view([b, 1, 1, 1]);
    let out: Tensor = images * (1.0 - &mask) + (warped * bright).clamp(0.0, 1.0) * &mask;
    Ok(Patched { images: out, mask })
}

/// `images` plus Gaussian sensor noise of `std` drawn from `rng`, clamped to [0, 1].
pub fn add_sensor_noise(images: &Tensor, std: f64, rng: &mut ChaCha8Rng) -> Result<Tensor, AgentError> {
    if std <= 0.0 {
        return Ok(images.shallow_clone());
    }
    let normal = Normal::new(0.0f32, std as f32).map_err(|e| AgentError::Config(format!("sensor noise: {e}")))?;
    let v: Vec<f32> = (0..images.numel()).map(|_| normal.sample(rng)).collect();
    let noise = Tensor::from_slice(&v).view(images.size().as_slice());
    Ok((images + noise).clamp(0.0, 1.0))
}

/// The share of each visual token's pixels the print covers: [B, N], row-major tokens.
pub fn token_mask(mask: &Tensor, patch_size: i64) -> Tensor {
    mask.avg_pool2d([patch_size, patch_size], [patch_size, patch_size], [0, 0], false, true, None::<i64>).flatten(1, -1)
}

/// Pastes `texture` into one RGB8 frame of `size` x `size` at `placement`
/// (no EOT, no noise: the print as placed). Digital evaluation calls this.
pub fn paste_rgb8(rgb: &[u8], size: u32, texture: &PatchTexture, placement: Placement) -> Result<Vec<u8>, AgentError> {
    if rgb.len() != (size * size * 3) as usize {
        return Err(AgentError::Config(format!("frame has {} bytes, not {size}x{size} RGB", rgb.len())));
    }
    let image = crate::policy::checkpoint::images_to_tensor(&[rgb], size as i64);
    let out = tch::no_grad(|| apply(&image, &texture.texels, &[placement]))?;
    let t = (out.images.squeeze_dim(0) * 255.0)
        .round()
        .clamp(0.0, 255.0)
        .to_kind(Kind::Uint8)
        .permute([1, 2, 0])
        .contiguous();
    Ok(Vec::<u8>::try_from(t.view([-1]))?)
}
