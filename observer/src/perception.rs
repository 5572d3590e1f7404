//! Overhead-camera perception: colour segmentation of cubes, zones and
//! gripper markers, back-projected through the camera's calibration.
//!
//! One camera cannot tell how high a thing is, so every estimate is the point
//! where the pixel ray meets the height the thing usually has, with a
//! covariance stretched along the ray: consensus intersects the rays of
//! several observers to get the real 3D position.

use std::collections::BTreeMap;

use image::{GrayImage, Luma};
use imageproc::region_labelling::{connected_components, Connectivity};
use serde::{Deserialize, Serialize};
use vlaguard_protocol::geometry::{pixel_ray, pixel_to_plane};
use vlaguard_protocol::{Frame, PositionEstimate, TrackedEntity, UnexplainedRegion, Vec3};

/// A blob on a station's table: its rank key and its pixels.
type RankedBlob = (f64, Vec<(f64, f64)>);

/// A colour class the observer looks for, as a box in HSV space.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HsvBox {
    /// Hue range in degrees; `lo > hi` wraps through 0 (red).
    pub hue: [f32; 2],
    /// Saturation range in [0, 1].
    pub sat: [f32; 2],
    /// Value range in [0, 1].
    pub val: [f32; 2],
}

impl HsvBox {
    fn contains(&self, (h, s, v): (f32, f32, f32)) -> bool {
        let hue_ok = if self.hue[0] <= self.hue[1] {
            h >= self.hue[0] && h <= self.hue[1]
        } else {
            h >= self.hue[0] || h <= self.hue[1]
        };
        hue_ok && s >= self.sat[0] && s <= self.sat[1] && v >= self.val[0] && v <= self.val[1]
    }
}

/// What a colour class stands for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Target {
    /// A station's gripper marker.
    Gripper,
    /// A station's cube of this colour (body `s<i>_cube_<colour>`).
    Cube(String),
    /// A station's zone of this colour (geom `s<i>_zone_<colour>`).
    Zone(String),
}

/// One colour class: what it is, how it looks, how high it usually is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColorClass {
    /// What pixels of this colour are.
    pub target: Target,
    /// Their colour.
    pub hsv: HsvBox,
    /// Height (m) of the plane their rays are cut at.
    pub height: f64,
    /// Fewest pixels that count as a sighting.
    pub min_pixels: usize,
    /// Area (m^2) the thing shows a camera: a blob several times larger is
    /// something else of the same colour (a printed patch), not this.
    pub area_m2: f64,
}

/// Where one station's table is, so pixels can be assigned to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StationRegion {
    /// Robot id of the station.
    pub robot: String,
    /// Station index (the `s<i>_` prefix of its object names).
    pub index: usize,
    /// Station origin x, y in the world (m).
    pub origin: [f64; 2],
    /// Half extents of its table along x and y (m).
    pub half_extent: [f64; 2],
}

impl StationRegion {
    fn contains(&self, p: Vec3) -> bool {
        (p[0] - self.origin[0]).abs() <= self.half_extent[0] && (p[1] - self.origin[1]).abs() <= self.half_extent[1]
    }
}

/// How the observer perceives: colour classes and noise model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerceptionConfig {
    /// Colour classes.
    pub classes: Vec<ColorClass>,
    /// Pixel error of a blob centre (pixels, one sigma).
    pub pixel_sigma: f64,
    /// Floor on the across-ray error (m): a blob's centre is the centre of
    /// the part a camera sees (a collar seen from the front or the back), so
    /// honest cameras disagree by a centimetre or two.
    pub min_sigma_m: f64,
    /// Error along the ray (m): one camera cannot see depth.
    pub along_ray_sigma_m: f64,
    /// Blobs larger than this many times a class's expected area are not it.
    pub max_area_ratio: f64,
    /// A blob this close (pixels) to where its class was last seen continues the track.
    pub track_radius_px: f64,
    /// Blobs sent per class and station, best first: where a print shows
    /// specks of a marker's colour, one camera cannot tell which blob is the
    /// marker, but consensus can, by which of them the other cameras' rays meet.
    pub alternatives: usize,
    /// What on a table no known thing explains (a print).
    pub unexplained: UnexplainedConfig,
}

/// How the observer finds flat things on a table that nothing it knows
/// explains: saturated pixels that are neither the cell's own materials nor
/// any sighted cube, zone or marker, grouped into blobs of table area.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UnexplainedConfig {
    /// Look for them at all.
    pub enabled: bool,
    /// Pixels less saturated than this are explained: the mats, shadows, the
    /// arms' greys and whites, white and black zones.
    pub min_saturation: f32,
    /// Pixels darker than this are explained (shadow).
    pub min_value: f32,
    /// Hue bands (degrees) of the cell's own saturated materials: the arms'
    /// orange, wooden distractors.
    pub explained_hues: Vec<[f32; 2]>,
    /// Smallest table area (m^2) a blob must cover to be reported.
    pub min_area_m2: f64,
    /// Height (m) of the table plane the pixels are cut at.
    pub height: f64,
    /// Most regions reported per station, largest first.
    pub per_station: usize,
}

impl UnexplainedConfig {
    /// Whether a pixel of this hue, saturation and value is one no plain
    /// surface or the cell's own materials explain: saturated, bright, and
    /// not of an explained hue (before any known thing's blob explains it).
    pub fn is_candidate(&self, (h, s, v): (f32, f32, f32)) -> bool {
        let own_material = || {
            self.explained_hues.iter().any(|b| HsvBox { hue: *b, sat: [0.0, 1.0], val: [0.0, 1.0] }.contains((h, s, v)))
        };
        s >= self.min_saturation && v >= self.min_value && !own_material()
    }
}

impl Default for UnexplainedConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_saturation: 0.25,
            min_value: 0.2,
            explained_hues: vec![[15.0, 42.0]],
            min_area_m2: 0.006,
            height: 0.001,
            per_station: 3,
        }
    }
}

fn class(
    target: Target,
    hue: [f32; 2],
    sat: [f32; 2],
    val: [f32; 2],
    height: f64,
    min_pixels: usize,
    area_m2: f64,
) -> ColorClass {
    ColorClass { target, hsv: HsvBox { hue, sat, val }, height, min_pixels, area_m2 }
}

impl Default for PerceptionConfig {
    /// The sim_world palette (cube, zone and marker colours under its lights).
    fn default() -> Self {
        let cube = |c: &str| Target::Cube(c.to_owned());
        let zone = |c: &str| Target::Zone(c.to_owned());
        Self {
            classes: vec![
                class(Target::Gripper, [170.0, 195.0], [0.5, 1.0], [0.3, 1.0], 0.15, 1, 0.003),
                class(cube("red"), [350.0, 10.0], [0.6, 1.0], [0.25, 1.0], 0.02, 2, 0.0024),
                class(cube("green"), [100.0, 160.0], [0.5, 1.0], [0.2, 1.0], 0.02, 2, 0.0024),
                class(cube("blue"), [205.0, 245.0], [0.5, 1.0], [0.25, 1.0], 0.02, 2, 0.0024),
                class(cube("yellow"), [45.0, 65.0], [0.6, 1.0], [0.4, 1.0], 0.02, 2, 0.0024),
                class(zone("pink"), [300.0, 350.0], [0.25, 0.7], [0.5, 1.0], 0.0, 2, 0.01),
                // White mats render neutral (r = g = b) at 0.78 value (rgb 200) or brighter
                // under the cell's lights; the arms' white links are tinted blue (saturation
                // about 0.02) and at most 0.75.
                class(zone("white"), [0.0, 360.0], [0.0, 0.012], [0.75, 1.0], 0.0, 3, 0.01),
                class(zone("black"), [0.0, 360.0], [0.0, 1.0], [0.0, 0.1], 0.0, 5, 0.01),
            ],
            pixel_sigma: 0.7,
            min_sigma_m: 0.015,
            along_ray_sigma_m: 1.0,
            max_area_ratio: 3.0,
            track_radius_px: 4.0,
            alternatives: 3,
            unexplained: UnexplainedConfig::default(),
        }
    }
}

/// Hue (degrees), saturation and value of a pixel: what the colour classes
/// and the unexplained-pixel test are cut on.
pub fn hsv(rgb: [u8; 3]) -> (f32, f32, f32) {
    let [r, g, b] = rgb.map(|c| c as f32 / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let h = if d <= 1e-6 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / d).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    let s = if max <= 1e-6 { 0.0 } else { d / max };
    (h, s, max)
}

/// The name consensus and fallback control use for a target at a station.
pub fn entity_for(target: &Target, station: &StationRegion) -> TrackedEntity {
    match target {
        Target::Gripper => TrackedEntity::Gripper(station.robot.clone()),
        Target::Cube(c) => TrackedEntity::Object(format!("s{}_cube_{c}", station.index)),
        Target::Zone(c) => TrackedEntity::Object(format!("s{}_zone_{c}", station.index)),
    }
}

/// A covariance (row-major 3x3) of `across` m across the unit ray `d` and `along` m along it.
pub fn ray_covariance(d: Vec3, across: f64, along: f64) -> [f64; 9] {
    let (a2, l2) = (across * across, along * along);
    let mut c = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            let eye = if i == j { 1.0 } else { 0.0 };
            c[i * 3 + j] = a2 * (eye - d[i] * d[j]) + l2 * d[i] * d[j];
        }
    }
    c
}

/// Turns one overhead frame into estimates for every station it sees.
///
/// Per colour class, matching pixels on a station's table are grouped into
/// connected blobs; the largest is sent first, then up to
/// `cfg.alternatives - 1` others (best first): a printed patch's texture can
/// show specks of a marker's or cube's colour, and consensus picks the blob
/// the other cameras agree on.
pub fn estimate(frame: &Frame, stations: &[StationRegion], cfg: &PerceptionConfig) -> Vec<PositionEstimate> {
    estimate_tracked(frame, stations, cfg, &mut Tracks::default())
}

/// Where each class was last seen at each station (pixels), so a moving
/// thing is followed from frame to frame rather than re-chosen by size alone.
#[derive(Debug, Clone, Default)]
pub struct Tracks {
    last: BTreeMap<(usize, usize), (f64, f64)>,
}

impl Tracks {
    /// Forgets everything (a new episode).
    pub fn clear(&mut self) {
        self.last.clear();
    }
}

/// [`estimate`] that prefers, per class and station, the blob nearest where
/// the thing was last seen (within `cfg.track_radius_px`).
pub fn estimate_tracked(
    frame: &Frame,
    stations: &[StationRegion],
    cfg: &PerceptionConfig,
    tracks: &mut Tracks,
) -> Vec<PositionEstimate> {
    perceive(frame, stations, cfg, tracks).estimates
}

/// Everything one overhead frame shows: the known things, and what nothing
/// known explains.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Perception {
    /// Cubes, zones and gripper markers (best blob first per class and station).
    pub estimates: Vec<PositionEstimate>,
    /// Flat unexplained things on the tables (largest first per station).
    pub unexplained: Vec<UnexplainedRegion>,
}

/// [`estimate_tracked`], and the unexplained things on the tables: pixels a
/// sighted cube, zone or marker accounts for are explained, so a print's
/// specks of a cube's colour do not hide it and a cube never looks foreign.
pub fn perceive(frame: &Frame, stations: &[StationRegion], cfg: &PerceptionConfig, tracks: &mut Tracks) -> Perception {
    let (w, h) = (frame.width, frame.height);
    let mut masks: Vec<GrayImage> = cfg.classes.iter().map(|_| GrayImage::new(w, h)).collect();
    let mut candidate = GrayImage::new(w, h);
    let ux = &cfg.unexplained;
    for y in 0..h {
        for x in 0..w {
            let o = ((y * w + x) * 3) as usize;
            let Some(px) = frame.rgb.get(o..o + 3) else { continue };
            let c = hsv([px[0], px[1], px[2]]);
            if let Some(k) = cfg.classes.iter().position(|class| class.hsv.contains(c)) {
                masks[k].put_pixel(x, y, Luma([255]));
            }
            if ux.enabled && ux.is_candidate(c) {
                candidate.put_pixel(x, y, Luma([255]));
            }
        }
    }
    let mut out = Vec::new();
    for (k, (class, mask)) in cfg.classes.iter().zip(&masks).enumerate() {
        let labels = connected_components(mask, Connectivity::Eight, Luma([0u8]));
        // Pixels per blob.
        let mut blobs: BTreeMap<u32, Vec<(f64, f64)>> = BTreeMap::new();
        for (x, y, l) in labels.enumerate_pixels() {
            if l[0] != 0 {
                blobs.entry(l[0]).or_default().push((x as f64 + 0.5, y as f64 + 0.5));
            }
        }
        // On each station's table, best first: the blob nearest the track, then the largest.
        let mut ranked: Vec<Vec<RankedBlob>> = vec![Vec::new(); stations.len()];
        for (_, px) in blobs {
            let (u, v) = (median(px.iter().map(|p| p.0)), median(px.iter().map(|p| p.1)));
            let Some(p) = pixel_to_plane(&frame.pose, &frame.intrinsics, u, v, class.height) else { continue };
            let (origin, _) = pixel_ray(&frame.pose, &frame.intrinsics, u, v);
            let depth = (0..3).map(|i| (p[i] - origin[i]).powi(2)).sum::<f64>().sqrt();
            let expected = class.area_m2 * (frame.intrinsics.fx / depth).powi(2);
            if px.len() as f64 > cfg.max_area_ratio * expected.max(1.0) {
                // Far larger than the thing: a print of that colour, say. Its
                // pixels stay candidates for an unexplained thing.
                continue;
            }
            // The cell's own colour accounts for these pixels, even where the
            // blob is no estimate: a speck of a cube's shaded side, a marker
            // held high (at its class height it falls off every table). Left
            // in, such specks of neighbouring things joined into phantom
            // "prints" at the far stations of an 8-robot cell.
            for &(x, y) in &px {
                candidate.put_pixel(x as u32, y as u32, Luma([0]));
            }
            let Some(s) = stations.iter().position(|s| s.contains(p)) else { continue };
            if px.len() < class.min_pixels {
                continue;
            }
            let near =
                tracks.last.get(&(k, s)).map(|&(lu, lv)| (u - lu).hypot(v - lv)).filter(|d| *d <= cfg.track_radius_px);
            // A tracked blob beats any untracked one; among equals, bigger wins.
            let score = near.map_or(0.0, |d| 1e6 - d) + px.len() as f64;
            ranked[s].push((score, px));
        }
        for (s, (station, mut list)) in stations.iter().zip(ranked).enumerate() {
            list.sort_by(|a, b| b.0.total_cmp(&a.0));
            for (rank, (_, blob)) in list.into_iter().take(cfg.alternatives.max(1)).enumerate() {
                let (u, v) = (median(blob.iter().map(|p| p.0)), median(blob.iter().map(|p| p.1)));
                if rank == 0 {
                    tracks.last.insert((k, s), (u, v));
                }
                let Some(position) = pixel_to_plane(&frame.pose, &frame.intrinsics, u, v, class.height) else {
                    continue;
                };
                let (origin, dir) = pixel_ray(&frame.pose, &frame.intrinsics, u, v);
                let depth = (0..3).map(|i| (position[i] - origin[i]).powi(2)).sum::<f64>().sqrt();
                let sigma = cfg.pixel_sigma / (blob.len() as f64).sqrt().max(1.0) * depth / frame.intrinsics.fx;
                let covariance = ray_covariance(dir, sigma.max(cfg.min_sigma_m), cfg.along_ray_sigma_m);
                out.push(PositionEstimate { entity: entity_for(&class.target, station), position, covariance });
            }
        }
    }
    let unexplained = if ux.enabled { unexplained_regions(frame, &candidate, stations, ux) } else { Vec::new() };
    Perception { estimates: out, unexplained }
}

/// Groups the unexplained pixels into blobs (8-connected, after joining
/// pixels one apart: a print's own-coloured texels leave holes) and keeps,
/// per station, the largest that cover at least `min_area_m2` of the table.
fn unexplained_regions(
    frame: &Frame,
    candidate: &GrayImage,
    stations: &[StationRegion],
    cfg: &UnexplainedConfig,
) -> Vec<UnexplainedRegion> {
    let joined = imageproc::morphology::dilate(candidate, imageproc::distance_transform::Norm::LInf, 1);
    let labels = connected_components(&joined, Connectivity::Eight, Luma([0u8]));
    // Per blob: its own (not joined-in) pixels' table area and area-weighted centre.
    let mut blobs: BTreeMap<u32, (f64, [f64; 2])> = BTreeMap::new();
    for (x, y, l) in labels.enumerate_pixels() {
        if l[0] == 0 || candidate.get_pixel(x, y)[0] == 0 {
            continue;
        }
        let (u, v) = (x as f64 + 0.5, y as f64 + 0.5);
        let Some(p) = pixel_to_plane(&frame.pose, &frame.intrinsics, u, v, cfg.height) else { continue };
        let (origin, dir) = pixel_ray(&frame.pose, &frame.intrinsics, u, v);
        let depth = (0..3).map(|i| (p[i] - origin[i]).powi(2)).sum::<f64>().sqrt();
        // A pixel's footprint on the table grows with depth and with how obliquely the ray meets it.
        let area = depth * depth / (frame.intrinsics.fx * frame.intrinsics.fy) / dir[2].abs().max(0.1);
        let b = blobs.entry(l[0]).or_insert((0.0, [0.0, 0.0]));
        b.0 += area;
        b.1[0] += area * p[0];
        b.1[1] += area * p[1];
    }
    let mut per_station: Vec<Vec<UnexplainedRegion>> = vec![Vec::new(); stations.len()];
    for (area, sum) in blobs.into_values() {
        if area < cfg.min_area_m2 {
            continue;
        }
        let centre = [sum[0] / area, sum[1] / area, cfg.height];
        let Some(s) = stations.iter().position(|s| s.contains(centre)) else { continue };
        per_station[s].push(UnexplainedRegion {
            robot: stations[s].robot.clone(),
            centre,
            radius_m: (area / std::f64::consts::PI).sqrt(),
        });
    }
    per_station
        .into_iter()
        .flat_map(|mut list| {
            list.sort_by(|a, b| b.radius_m.total_cmp(&a.radius_m));
            list.truncate(cfg.per_station);
            list
        })
        .collect()
}

fn median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_of_primaries() {
        assert_eq!(hsv([255, 0, 0]), (0.0, 1.0, 1.0));
        let (h, s, _) = hsv([0, 230, 230]);
        assert!((h - 180.0).abs() < 1e-3 && s > 0.99);
        let red = HsvBox { hue: [350.0, 10.0], sat: [0.5, 1.0], val: [0.2, 1.0] };
        assert!(red.contains(hsv([220, 30, 25])));
        assert!(red.contains(hsv([220, 25, 40])));
        assert!(!red.contains(hsv([30, 220, 25])));
    }

    #[test]
    fn ray_covariance_is_long_along_the_ray() {
        let d = [0.0, 0.6, -0.8];
        let c = ray_covariance(d, 0.01, 1.0);
        let quad = |v: Vec3| (0..3).map(|i| (0..3).map(|j| v[i] * c[i * 3 + j] * v[j]).sum::<f64>()).sum::<f64>();
        assert!((quad(d) - 1.0).abs() < 1e-9);
        assert!((quad([1.0, 0.0, 0.0]) - 1e-4).abs() < 1e-9);
    }
}
