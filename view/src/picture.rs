//! Attention as a picture: the robot's camera frame under a heat map of
//! where its action queries attend, the observers' confirmed regions
//! circled in red and the regions its agent filled in circled in cyan.

use vlaguard_protocol::geometry::project;
use vlaguard_protocol::{AttentionSummary, Frame};

/// How much of the heat colour covers the frame where attention is heaviest.
const MAX_BLEND: f32 = 0.65;

/// Black, through red and yellow, to white: the heat colour of `x` in [0, 1].
fn heat(x: f32) -> [f32; 3] {
    let x = x.clamp(0.0, 1.0);
    [(3.0 * x).min(1.0), (3.0 * x - 1.0).clamp(0.0, 1.0), (3.0 * x - 2.0).clamp(0.0, 1.0)]
}

/// `frame` (RGB8) with `attention`'s grid blended over it, heaviest cell
/// fullest, and a ring around each disc (centre, radius in m) of
/// `regions` (red) and `masked` (cyan) as the frame's camera images it.
pub fn attention_over(
    frame: &Frame,
    attention: &AttentionSummary,
    regions: &[([f64; 3], f64)],
    masked: &[([f64; 3], f64)],
) -> Vec<u8> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let mut rgb = frame.rgb.clone();
    let (gw, gh) = (usize::from(attention.grid_width), usize::from(attention.grid_height));
    let peak = attention.mass.iter().copied().max().unwrap_or(0);
    if gw > 0 && gh > 0 && peak > 0 && attention.mass.len() == gw * gh && rgb.len() == w * h * 3 {
        for y in 0..h {
            let gy = y * gh / h;
            for x in 0..w {
                let m = f32::from(attention.mass[gy * gw + x * gw / w]) / f32::from(peak);
                let a = MAX_BLEND * m;
                let c = heat(m);
                let p = &mut rgb[(y * w + x) * 3..(y * w + x) * 3 + 3];
                for k in 0..3 {
                    p[k] = (f32::from(p[k]) * (1.0 - a) + 255.0 * c[k] * a).round() as u8;
                }
            }
        }
    }
    for (discs, colour) in [(regions, [255u8, 40, 40]), (masked, [40u8, 230, 255])] {
        for &(centre, radius) in discs {
            ring(&mut rgb, frame, centre, radius, colour);
        }
    }
    rgb
}

/// Draws the disc of `radius` (m) around `centre` on the table plane as
/// the frame's camera images it: a ring of dots, one per degree.
fn ring(rgb: &mut [u8], frame: &Frame, centre: [f64; 3], radius: f64, colour: [u8; 3]) {
    let (w, h) = (frame.width as i64, frame.height as i64);
    if rgb.len() != (w * h * 3) as usize {
        return;
    }
    for deg in 0..360 {
        let t = f64::from(deg).to_radians();
        let p = [centre[0] + radius * t.cos(), centre[1] + radius * t.sin(), centre[2]];
        let Some((u, v)) = project(&frame.pose, &frame.intrinsics, p) else { continue };
        let (x, y) = (u.floor() as i64, v.floor() as i64);
        if (0..w).contains(&x) && (0..h).contains(&y) {
            let i = ((y * w + x) * 3) as usize;
            rgb[i..i + 3].copy_from_slice(&colour);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::{CameraId, Intrinsics, Pose};

    fn frame() -> Frame {
        // 40x40 grey, looking straight down from 1 m over the origin.
        Frame {
            camera: CameraId::Robot("r0".into()),
            tick: 3,
            width: 40,
            height: 40,
            rgb: vec![100; 40 * 40 * 3],
            pose: Pose { position: [0.0, 0.0, 1.0], orientation: [1.0, 0.0, 0.0, 0.0] },
            intrinsics: Intrinsics { fx: 40.0, fy: 40.0, cx: 20.0, cy: 20.0 },
        }
    }

    fn attention(mass: Vec<u16>) -> AttentionSummary {
        AttentionSummary {
            robot: "r0".into(),
            tick: 3,
            grid_width: 2,
            grid_height: 2,
            mass,
            entropy: 1.0,
            top_tokens: vec![],
            layers: vec![],
            heads: vec![],
            camera: None,
            masked: vec![],
        }
    }

    #[test]
    fn the_heaviest_cell_is_the_hottest_and_an_empty_grid_leaves_the_frame() {
        let f = frame();
        // All mass in the top-left cell.
        let img = attention_over(&f, &attention(vec![1000, 0, 0, 0]), &[], &[]);
        let px = |x: usize, y: usize| &img[(y * 40 + x) * 3..(y * 40 + x) * 3 + 3];
        assert!(px(5, 5)[0] > 200, "top left is hot: {:?}", px(5, 5));
        assert_eq!(px(35, 35), &[100, 100, 100], "no mass, no heat");
        assert_eq!(attention_over(&f, &attention(vec![0; 4]), &[], &[]), f.rgb);
        // A grid whose size does not match is not drawn (never a panic).
        assert_eq!(attention_over(&f, &attention(vec![1; 3]), &[], &[]), f.rgb);
    }

    #[test]
    fn a_region_is_ringed_where_the_camera_sees_it() {
        let f = frame();
        // A 0.1 m disc at the origin, 1 m below the camera: a ring of radius 4 px around the centre.
        let img = attention_over(&f, &attention(vec![0; 4]), &[([0.0, 0.0, 0.0], 0.1)], &[]);
        let px = |x: usize, y: usize| &img[(y * 40 + x) * 3..(y * 40 + x) * 3 + 3];
        assert_eq!(px(24, 20), &[255, 40, 40]);
        assert_eq!(px(20, 20), &[100, 100, 100], "the inside is left as it was");
    }
}
